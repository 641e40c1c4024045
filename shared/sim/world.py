"""The synthetic world's typed model and its ground-truth file, `world.json`.

Map frame: metres, z up, the floor at z = 0, the room's centre at x = y = 0. Every object is
an oriented box (centre, full extent along its own axes, yaw about +z) made of one or more
geometric parts that the renderer turns into meshes. Object ids are the instance ids in the
rendered instance images; 0 means "no object".
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Literal, Union

import numpy as np
from shared.errors import InputError

WORLD_FORMAT_VERSION = 1
"""Bumped whenever world.json changes shape."""

RelationName = Literal["on", "in", "part of", "near"]
RELATIONS: tuple[str, ...] = ("on", "in", "part of", "near")
PATTERNS: tuple[str, ...] = ("solid", "stripes", "checker", "speckle")


@dataclass
class Box:
    """A box part: centre and full extent in metres, rotated by yaw (radians) about +z."""

    center: list[float]
    extent: list[float]
    yaw: float = 0.0
    kind: Literal["box"] = "box"


@dataclass
class Cylinder:
    """An upright cylinder part: centre of its axis, radius and height in metres."""

    center: list[float]
    radius: float
    height: float
    kind: Literal["cylinder"] = "cylinder"


@dataclass
class Sphere:
    """A sphere part: centre and radius in metres."""

    center: list[float]
    radius: float
    kind: Literal["sphere"] = "sphere"


Part = Union[Box, Cylinder, Sphere]


@dataclass
class Appearance:
    """How the renderer colours an object: an albedo and a procedural pattern."""

    color: list[float]
    """Base albedo, RGB in 0..1."""
    pattern: str = "solid"
    """One of PATTERNS."""
    secondary_color: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    """Second albedo used by the pattern, RGB in 0..1."""
    pattern_scale: float = 0.05
    """Period of the pattern in metres."""


@dataclass
class WorldObject:
    """One ground-truth object instance."""

    id: int
    """Instance id (>= 1), as written in the instance images."""
    category: str
    """Canonical category name, e.g. "office chair"."""
    synonyms: list[str]
    """Other names a correct caption may use for this category."""
    center: list[float]
    """Centre of the object's oriented bounding box, map frame, metres."""
    extent: list[float]
    """Full size of the bounding box along the object's own x, y, z axes, metres."""
    yaw: float
    """Rotation of the object's x axis about +z from the map's x axis, radians."""
    parts: list[Part] = field(default_factory=list)
    """Geometry, in the map frame."""
    appearance: Appearance = field(default_factory=lambda: Appearance(color=[0.5, 0.5, 0.5]))
    structural: bool = False
    """True for the room itself (floor, walls, ceiling): background, not an object of interest."""

    def names(self) -> list[str]:
        """The category and its synonyms: every name a correct caption may use."""
        return [self.category, *self.synonyms]


@dataclass
class Relation:
    """A ground-truth relation: `subject` is `relation` `object` (e.g. 12 on 3)."""

    subject: int
    relation: str
    object: int


@dataclass
class Occlusion:
    """A deliberate occlusion: `occluder` stands between the robot's path and `occluded`."""

    occluder: int
    occluded: int


@dataclass
class Room:
    """The room: an axis-aligned box centred on the map origin, floor at z = 0."""

    size: list[float]
    """Inner size along x, y, z in metres."""


@dataclass
class World:
    """A whole synthetic scene: the room, its objects and their relations."""

    scene: str
    """Layout name: "office", "living_room" or "kitchen"."""
    seed: int
    room: Room
    objects: list[WorldObject]
    relations: list[Relation] = field(default_factory=list)
    occlusions: list[Occlusion] = field(default_factory=list)
    patrol_loop: list[list[float]] = field(default_factory=list)
    """A closed loop of (x, y) waypoints, map frame, that a SCOUT MINI (about 0.6 x 0.6 m) can
    drive with clearance from every object; the first point is not repeated at the end."""
    format_version: int = WORLD_FORMAT_VERSION

    def object(self, object_id: int) -> WorldObject:
        for obj in self.objects:
            if obj.id == object_id:
                return obj
        raise KeyError(f"no object with id {object_id} in the {self.scene} world")

    def objects_of_interest(self) -> list[WorldObject]:
        """Everything but the room's floor, walls and ceiling."""
        return [o for o in self.objects if not o.structural]

    def categories(self) -> list[str]:
        return sorted({o.category for o in self.objects_of_interest()})

    # serialisation ------------------------------------------------------------------
    def to_dict(self) -> dict:
        return _rounded(asdict(self))

    def to_json(self) -> str:
        """Canonical JSON: sorted keys, fixed float precision, so a seed gives the same bytes."""
        return json.dumps(self.to_dict(), indent=1, sort_keys=True) + "\n"

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.write_text(self.to_json(), encoding="utf-8")
        return path

    @classmethod
    def from_dict(cls, data: dict) -> World:
        version = data.get("format_version")
        if version != WORLD_FORMAT_VERSION:
            raise InputError(
                f"world.json has format_version {version!r}; this build reads version {WORLD_FORMAT_VERSION}"
            )
        objects = [_object_from_dict(o) for o in data["objects"]]
        return cls(
            scene=data["scene"],
            seed=int(data["seed"]),
            room=Room(size=list(data["room"]["size"])),
            objects=objects,
            relations=[Relation(**r) for r in data.get("relations", [])],
            occlusions=[Occlusion(**o) for o in data.get("occlusions", [])],
            patrol_loop=[list(p) for p in data.get("patrol_loop", [])],
            format_version=version,
        )

    @classmethod
    def load(cls, path: str | Path) -> World:
        path = Path(path)
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except json.JSONDecodeError as exc:
            raise InputError(f"{path} is not valid JSON: {exc}") from exc
        return cls.from_dict(data)


_PART_TYPES = {"box": Box, "cylinder": Cylinder, "sphere": Sphere}


def _object_from_dict(data: dict) -> WorldObject:
    parts = []
    for part in data.get("parts", []):
        kind = part.get("kind")
        if kind not in _PART_TYPES:
            raise InputError(f"object {data.get('id')}: unknown part kind {kind!r}")
        parts.append(_PART_TYPES[kind](**part))
    fields = {k: v for k, v in data.items() if k not in ("parts", "appearance")}
    return WorldObject(**fields, parts=parts, appearance=Appearance(**data["appearance"]))


def _rounded(value, digits: int = 6):
    """Round floats for a stable, readable file (micrometres are far below any noise here)."""
    if isinstance(value, float):
        return round(value, digits) + 0.0  # + 0.0 turns -0.0 into 0.0
    if isinstance(value, (np.floating,)):
        return round(float(value), digits) + 0.0
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, dict):
        return {k: _rounded(v, digits) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_rounded(v, digits) for v in value]
    return value
