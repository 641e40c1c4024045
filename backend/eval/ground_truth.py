"""Ground truth for scoring scene graphs: one typed model read from either of two files.

- The synthetic world's `world.json` (shared/sim/world.py): every object becomes a
  `GroundTruthObject`; `coco` and `frames_visible` are unknown (None) and `coco_known` is False.
- A hand-checked YAML file for real captures (e.g. tests/data/7scenes_redkitchen_gt.yaml):

      format_version: 1
      name: 7scenes-redkitchen
      objects:
        - {id: 1, category: dining table, synonyms: [table], coco: dining table, center: [x, y, z],
           extent: [dx, dy, dz], yaw: 0.0, structural: false, frames_visible: 143, checked_in_frames: [0, 60]}
      relations:
        - {subject: 5, relation: on, object: 1}

  Required per object: id (int), category (non-empty string), center and extent (three numbers
  each, extent >= 0). Optional: synonyms (list of strings, default []), yaw (radians, default 0),
  structural (default false), coco (a COCO class name or null), frames_visible (int >= 0 or
  null). Either every object gives `coco` (null allowed) or none does; when none does,
  `coco_known` is False. Other keys (checked_in_frames, notes, ...) are ignored.

Boxes are oriented: `extent` is the full size along the object's own axes, `yaw` its rotation
about +z (map frame, metres). A relation reads "subject relation object" (5 on 1).
Every problem is an `InputError` (shared/errors.py, a ValueError too) naming the file and the field.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional

import numpy as np
import yaml

from shared.errors import InputError


GT_FORMAT_VERSION = 1
"""The version of the YAML format this module reads."""
GT_RELATIONS: tuple[str, ...] = ("on", "in", "part of", "near")


@dataclass(frozen=True)
class GroundTruthObject:
    """One real object: its names and its oriented box."""

    id: int
    category: str
    """The object's name, e.g. "dining table"."""
    synonyms: tuple[str, ...]
    """Other names a correct caption may use for exactly this object."""
    center: tuple[float, float, float]
    """Box centre, map frame, metres."""
    extent: tuple[float, float, float]
    """Full box size along the object's own x, y, z axes, metres."""
    yaw: float
    """Rotation of the box's x axis about +z from the map's x axis, radians."""
    structural: bool
    """Floor, walls, ceiling: background, never an object of interest."""
    coco: Optional[str] = None
    """The COCO class the object belongs to, or None (not a COCO class, or unknown)."""
    frames_visible: Optional[int] = None
    """How many capture frames show the object, or None when unknown."""

    def names(self) -> tuple[str, ...]:
        """The category and its synonyms."""
        return (self.category, *self.synonyms)

    def grown_volume(self, margin: float) -> float:
        """Volume of the box with every face moved out by `margin` metres."""
        return float(np.prod([e + 2.0 * margin for e in self.extent]))

    def contains(self, points: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """Boolean mask of the N x 3 `points` inside the box grown by `margin` on every face."""
        return points_in_box(points, self.center, self.extent, self.yaw, margin)


def points_in_box(points: np.ndarray, center, extent, yaw: float, margin: float = 0.0) -> np.ndarray:
    """Boolean mask of the N x 3 `points` inside the box (centre, full extent along its own axes,
    `yaw` radians about +z) grown by `margin` on every face."""
    pts = np.asarray(points, dtype=float).reshape(-1, 3)
    d = pts - np.asarray(center, dtype=float)
    c, s = math.cos(yaw), math.sin(yaw)
    local_x = c * d[:, 0] + s * d[:, 1]  # rotate by -yaw into the box's own axes
    local_y = -s * d[:, 0] + c * d[:, 1]
    half = np.asarray(extent, dtype=float) / 2.0 + margin
    return (np.abs(local_x) <= half[0]) & (np.abs(local_y) <= half[1]) & (np.abs(d[:, 2]) <= half[2])


@dataclass(frozen=True)
class GroundTruthRelation:
    """"subject relation object", e.g. a cup (subject) on a table (object)."""

    subject: int
    relation: str
    """One of GT_RELATIONS."""
    object: int


@dataclass
class GroundTruth:
    """A scene's objects and relations, from world.json or the YAML format."""

    name: str
    source: str
    """The file it was read from."""
    objects: list[GroundTruthObject]
    relations: list[GroundTruthRelation] = field(default_factory=list)
    coco_known: bool = False
    """Whether the file records each object's COCO class (the YAML format with `coco` fields)."""

    def object(self, object_id: int) -> GroundTruthObject:
        for obj in self.objects:
            if obj.id == object_id:
                return obj
        raise KeyError(f"no object {object_id} in the ground truth {self.name}")

    @classmethod
    def load(cls, path: str | Path) -> GroundTruth:
        """Read a world.json or a ground-truth YAML file (told apart by content; see the module docs)."""
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"ground truth {path}: no such file")
        text = path.read_text(encoding="utf-8")
        try:
            data = json.loads(text) if path.suffix.lower() == ".json" else yaml.load(text, Loader=_YamlLoader)
        except (json.JSONDecodeError, yaml.YAMLError) as exc:
            raise InputError(f"ground truth {path}: cannot be parsed: {str(exc).splitlines()[0]}") from exc
        if not isinstance(data, dict):
            raise InputError(f"ground truth {path}: expected a mapping at the top level, got {type(data).__name__}")
        if "scene" in data and "room" in data:
            return cls.from_world_dict(data, str(path))
        return cls.from_yaml_dict(data, str(path))

    @classmethod
    def from_world_dict(cls, data: dict, source: str = "world.json") -> GroundTruth:
        """Convert a synthetic world (the dict of world.json) into ground truth."""
        from shared.sim.world import World

        try:
            world = World.from_dict(data)
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(f"ground truth {source}: not a readable world.json: {exc}") from exc
        return cls.from_world(world, source)

    @classmethod
    def from_world(cls, world, source: str = "world.json") -> GroundTruth:
        """Convert a synthetic world (shared.sim.world.World) into ground truth."""
        objects = [
            GroundTruthObject(
                id=int(o.id), category=o.category, synonyms=tuple(o.synonyms),
                center=_vec3(o.center, source, f"objects[{k}].center"),
                extent=_vec3(o.extent, source, f"objects[{k}].extent", non_negative=True),
                yaw=float(o.yaw), structural=bool(o.structural),
            )
            for k, o in enumerate(world.objects)
        ]
        relations = [GroundTruthRelation(int(r.subject), r.relation, int(r.object)) for r in world.relations]
        gt = cls(f"{world.scene}-{world.seed}", source, objects, relations, coco_known=False)
        gt._check_references()
        return gt

    @classmethod
    def from_yaml_dict(cls, data: dict, source: str = "<yaml>") -> GroundTruth:
        """Read the hand-checked YAML format (already parsed into a dict)."""
        version = data.get("format_version")
        if version != GT_FORMAT_VERSION:
            raise InputError(f"ground truth {source}: format_version must be {GT_FORMAT_VERSION}, got {version!r}")
        raw_objects = data.get("objects")
        if not isinstance(raw_objects, list) or not raw_objects:
            raise InputError(f"ground truth {source}: `objects` must be a non-empty list")
        with_coco = [isinstance(o, dict) and "coco" in o for o in raw_objects]
        if any(with_coco) and not all(with_coco):
            k = with_coco.index(False)
            raise InputError(f"ground truth {source}: objects[{k}] has no `coco` field while other objects do "
                             f"(give every object `coco`, null when it is not a COCO class)")
        objects = [_yaml_object(o, source, f"objects[{k}]") for k, o in enumerate(raw_objects)]
        raw_relations = data.get("relations") or []
        if not isinstance(raw_relations, list):
            raise InputError(f"ground truth {source}: `relations` must be a list")
        relations = [_yaml_relation(r, source, f"relations[{k}]") for k, r in enumerate(raw_relations)]
        name = data.get("name") or Path(source).stem
        gt = cls(str(name), source, objects, relations, coco_known=all(with_coco))
        gt._check_references()
        return gt

    def _check_references(self) -> None:
        ids = [o.id for o in self.objects]
        repeated = sorted({i for i in ids if ids.count(i) > 1})
        if repeated:
            raise InputError(f"ground truth {self.source}: objects: repeated ids {repeated}")
        known = set(ids)
        for k, r in enumerate(self.relations):
            for role in ("subject", "object"):
                if getattr(r, role) not in known:
                    raise InputError(f"ground truth {self.source}: relations[{k}].{role}: no object with id {getattr(r, role)}")
            if r.subject == r.object:
                raise InputError(f"ground truth {self.source}: relations[{k}]: object {r.subject} related to itself")


class _YamlLoader(yaml.SafeLoader):
    """YAML 1.2 booleans: only true/false are booleans, so `relation: on` stays the string "on"."""


_YamlLoader.yaml_implicit_resolvers = {
    first: [(tag, regexp) for tag, regexp in resolvers if tag != "tag:yaml.org,2002:bool"]
    for first, resolvers in yaml.SafeLoader.yaml_implicit_resolvers.items()
}
_YamlLoader.add_implicit_resolver("tag:yaml.org,2002:bool", re.compile(r"^(?:true|True|TRUE|false|False|FALSE)$"),
                                  list("tTfF"))


def _fail(source: str, where: str, message: str) -> InputError:
    return InputError(f"ground truth {source}: {where}: {message}")


def _number(value: Any, source: str, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(float(value)):
        raise _fail(source, where, f"expected a finite number, got {value!r}")
    return float(value)


def _vec3(value: Any, source: str, where: str, non_negative: bool = False) -> tuple[float, float, float]:
    if not isinstance(value, (list, tuple)) or len(value) != 3:
        raise _fail(source, where, f"expected three numbers, got {value!r}")
    x, y, z = (_number(v, source, f"{where}[{i}]") for i, v in enumerate(value))
    if non_negative and min(x, y, z) < 0:
        raise _fail(source, where, f"sizes must be >= 0, got {list(value)}")
    return (x, y, z)


def _integer(value: Any, source: str, where: str, minimum: Optional[int] = None) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise _fail(source, where, f"expected an integer, got {value!r}")
    if minimum is not None and value < minimum:
        raise _fail(source, where, f"must be >= {minimum}, got {value}")
    return value


def _yaml_object(raw: Any, source: str, where: str) -> GroundTruthObject:
    if not isinstance(raw, dict):
        raise _fail(source, where, f"expected a mapping, got {raw!r}")
    for key in ("id", "category", "center", "extent"):
        if key not in raw:
            raise _fail(source, f"{where}.{key}", "missing")
    category = raw["category"]
    if not isinstance(category, str) or not category.strip():
        raise _fail(source, f"{where}.category", f"expected a non-empty string, got {category!r}")
    synonyms = raw.get("synonyms") or []
    if not isinstance(synonyms, list) or not all(isinstance(s, str) and s.strip() for s in synonyms):
        raise _fail(source, f"{where}.synonyms", f"expected a list of names, got {synonyms!r}")
    coco = raw.get("coco")
    if coco is not None and (not isinstance(coco, str) or not coco.strip()):
        raise _fail(source, f"{where}.coco", f"expected a COCO class name or null, got {coco!r}")
    structural = raw.get("structural", False)
    if not isinstance(structural, bool):
        raise _fail(source, f"{where}.structural", f"expected true or false, got {structural!r}")
    frames = raw.get("frames_visible")
    return GroundTruthObject(
        id=_integer(raw["id"], source, f"{where}.id"),
        category=category.strip(),
        synonyms=tuple(s.strip() for s in synonyms),
        center=_vec3(raw["center"], source, f"{where}.center"),
        extent=_vec3(raw["extent"], source, f"{where}.extent", non_negative=True),
        yaw=_number(raw.get("yaw", 0.0), source, f"{where}.yaw"),
        structural=structural,
        coco=coco.strip() if coco else None,
        frames_visible=None if frames is None else _integer(frames, source, f"{where}.frames_visible", minimum=0),
    )


def _yaml_relation(raw: Any, source: str, where: str) -> GroundTruthRelation:
    if not isinstance(raw, dict):
        raise _fail(source, where, f"expected a mapping, got {raw!r}")
    for key in ("subject", "relation", "object"):
        if key not in raw:
            raise _fail(source, f"{where}.{key}", "missing")
    relation = raw["relation"]
    if relation is True:  # `on` read by a YAML 1.1 loader (yaml.safe_load) elsewhere
        relation = "on"
    if relation not in GT_RELATIONS:
        raise _fail(source, f"{where}.relation", f"must be one of {list(GT_RELATIONS)}, got {relation!r}")
    return GroundTruthRelation(_integer(raw["subject"], source, f"{where}.subject"), relation,
                               _integer(raw["object"], source, f"{where}.object"))
