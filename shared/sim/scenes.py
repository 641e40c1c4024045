"""Procedural indoor scenes with ground truth: `generate_world(scene, seed)`.

Each layout puts furniture against the walls and in a centre island, leaving a ring free for
the patrol loop (a rounded rectangle inset from the walls), then dresses the furniture with
small objects (on tops, in shelves and bowls) until the world holds a seed-drawn number of
objects of interest. Relations are ground truth by construction ("on", "in", "part of") or by
measurement ("near"). Relations never involve the room's floor, walls or ceiling: they are
background that the backend prunes, and "everything is on the floor" says nothing.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from shared.sim.catalog import draw_appearance
from shared.sim.geometry import box_distance, far_apart
from shared.sim.scene_builder import SceneBuilder
from shared.sim.world import Box, Relation, Room, World
from shared.errors import ConfigError

SCENES: tuple[str, ...] = ("office", "living_room", "kitchen")
"""The layouts `generate_world` knows."""


@dataclass
class SceneConfig:
    """How a synthetic scene is drawn. Lengths in metres, angles in radians."""

    min_objects: int = 20
    """Fewest objects of interest (everything but floor, walls, ceiling) in a world."""
    max_objects: int = 60
    """Most objects of interest in a world."""
    room_width_m: tuple[float, float] = (7.5, 9.5)
    """Range of the room's inner size along x."""
    room_depth_m: tuple[float, float] = (6.5, 8.0)
    """Range of the room's inner size along y."""
    room_height_m: tuple[float, float] = (2.6, 3.0)
    """Range of the room's inner height."""
    wall_thickness_m: float = 0.15
    """Thickness of walls, floor slab and ceiling slab (they sit just outside the inner size)."""
    loop_inset_m: float = 1.5
    """Distance from the inner wall faces to the patrol loop: the corridor the robot drives in."""
    loop_corner_radius_m: float = 1.0
    """Corner radius of the loop; at the 1 rad/s yaw-rate limit the robot takes corners at up to this many m/s."""
    waypoint_spacing_m: float = 0.4
    """Distance between consecutive patrol-loop waypoints."""
    robot_clearance_m: float = 0.45
    """Least distance from the loop (the robot's centre) to any object's footprint."""
    wall_clearance_m: float = 0.5
    """Least distance from the loop to the inner wall faces."""
    placement_margin_m: float = 0.1
    """Extra clearance kept when placing objects, so small changes cannot break the bounds above."""
    near_distance_m: float = 0.5
    """Two objects of interest whose boxes are this close or closer, and not otherwise related, are "near"."""
    min_color_contrast: float = 0.2
    """Least RGB distance between the base colours of neighbouring objects of different categories."""
    camera_height_m: float = 1.05
    """Camera height above the floor, used to place deliberate occluders."""
    camera_pitch_rad: float = float(np.deg2rad(10.0))
    """Camera pitch below the horizon."""
    camera_hfov_rad: float = float(np.deg2rad(69.0))
    """Camera horizontal field of view (D435 colour)."""
    camera_vfov_rad: float = float(np.deg2rad(42.0))
    """Camera vertical field of view."""
    max_view_distance_m: float = 6.0
    """Farthest a waypoint counts as seeing an object."""
    min_occlusion_fraction: float = 0.6
    """Share of the waypoints that see an occluded object whose line of sight its occluder must block."""

    def __post_init__(self) -> None:
        if not 1 <= self.min_objects <= self.max_objects:
            raise ConfigError(f"need 1 <= min_objects <= max_objects, got {self.min_objects} and {self.max_objects}")
        for name in ("room_width_m", "room_depth_m", "room_height_m"):
            lo, hi = getattr(self, name)
            if not 0 < lo <= hi:
                raise ConfigError(f"{name} must be an increasing positive range, got {(lo, hi)}")
        if self.loop_inset_m < self.wall_clearance_m:
            raise ConfigError(f"loop_inset_m {self.loop_inset_m} is below wall_clearance_m {self.wall_clearance_m}")
        inner = min(self.room_width_m[0], self.room_depth_m[0]) - 2 * self.loop_inset_m
        if not 0 < self.loop_corner_radius_m <= inner / 2:
            raise ConfigError(f"loop_corner_radius_m {self.loop_corner_radius_m} must be in (0, {inner / 2:.2f}] for these rooms")
        if self.waypoint_spacing_m <= 0:
            raise ConfigError(f"waypoint_spacing_m must be positive, got {self.waypoint_spacing_m}")


def patrol_loop(width: float, depth: float, inset: float, radius: float, spacing: float) -> np.ndarray:
    """Waypoints (N x 2), counter-clockwise and evenly spaced, on a rounded rectangle inset from the walls.

    It starts in the middle of the south side; the first point is not repeated at the end.
    """
    hx, hy = width / 2 - inset - radius, depth / 2 - inset - radius
    if hx < 0 or hy < 0:
        raise ConfigError(f"a {width} x {depth} m room is too small for a loop inset {inset} m with corner radius {radius} m")
    # Pieces in order: (start point, direction) for straights, (arc centre, start angle) for arcs.
    straights = [((0.0, -hy - radius), (1, 0), hx), ((hx + radius, -hy), (0, 1), 2 * hy), ((hx, hy + radius), (-1, 0), 2 * hx),
                 ((-hx - radius, hy), (0, -1), 2 * hy), ((-hx, -hy - radius), (1, 0), hx)]
    arcs = [((hx, -hy), -np.pi / 2), ((hx, hy), 0.0), ((-hx, hy), np.pi / 2), ((-hx, -hy), np.pi)]
    pieces = []
    for k, (start, direction, length) in enumerate(straights):
        pieces.append(("line", np.asarray(start), np.asarray(direction, dtype=float), length))
        if k < 4:
            pieces.append(("arc", np.asarray(arcs[k][0]), arcs[k][1], radius * np.pi / 2))
    total = sum(p[3] for p in pieces)
    n = max(8, int(round(total / spacing)))
    out = []
    for s in np.arange(n) * total / n:
        for kind, a, b, length in pieces:
            if s <= length + 1e-12:
                break
            s -= length
        if kind == "line":
            out.append(a + b * s)
        else:
            angle = b + s / radius
            out.append(a + radius * np.array([np.cos(angle), np.sin(angle)]))
    return np.asarray(out)


def _densify(loop: np.ndarray, step: float = 0.05) -> np.ndarray:
    pts = []
    for a, b in zip(loop, np.roll(loop, -1, axis=0)):
        n = max(1, int(np.ceil(np.linalg.norm(b - a) / step)))
        pts.append(a + (b - a) * (np.arange(n)[:, None] / n))
    return np.vstack(pts)


def _add_room(builder: SceneBuilder, rng: np.random.Generator) -> None:
    """Floor and ceiling slabs and four walls, just outside the room's inner size."""
    w, d, h = builder.size
    t = builder.config.wall_thickness_m
    slabs = {"floor": (0.0, -t / 2, (w + 2 * t, d + 2 * t, t)), "ceiling": (0.0, h + t / 2, (w + 2 * t, d + 2 * t, t))}
    wall_look = draw_appearance("wall", rng)
    for name, (_, z, ext) in slabs.items():
        part = Box(center=[0.0, 0.0, z], extent=list(ext))
        builder.add_structural(name, [part], part.center, ext, draw_appearance(name, rng))
    walls = [((0.0, -(d + t) / 2), (w + 2 * t, t)), ((0.0, (d + t) / 2), (w + 2 * t, t)),
             ((-(w + t) / 2, 0.0), (t, d)), (((w + t) / 2, 0.0), (t, d))]
    for (x, y), (ex, ey) in walls:
        part = Box(center=[x, y, h / 2], extent=[ex, ey, h])
        builder.add_structural("wall", [part], part.center, part.extent, wall_look)


def generate_world(scene: str, seed: int, config: SceneConfig | None = None) -> World:
    """A synthetic world for `scene` (one of SCENES); the same (scene, seed, config) gives the same world."""
    from shared.sim.layouts import LAYOUTS

    if scene not in SCENES:
        raise ConfigError(f"unknown scene {scene!r}; valid scenes: {', '.join(SCENES)}")
    config = config or SceneConfig()
    rng = np.random.default_rng([int(seed), SCENES.index(scene)])
    size = np.array([rng.uniform(*config.room_width_m), rng.uniform(*config.room_depth_m), rng.uniform(*config.room_height_m)])
    loop = patrol_loop(size[0], size[1], config.loop_inset_m, config.loop_corner_radius_m, config.waypoint_spacing_m)
    builder = SceneBuilder(size, loop, _densify(loop), config, rng)
    _add_room(builder, rng)
    LAYOUTS[scene](builder, rng)
    if not config.min_objects <= builder.count() <= config.max_objects:
        raise ConfigError(
            f"the {scene} layout with seed {seed} holds {builder.count()} objects, outside "
            f"[{config.min_objects}, {config.max_objects}]; widen the range or enlarge the room"
        )
    _separate_colours(builder, rng)
    relations = builder.relations + _near_relations(builder)
    return World(scene=scene, seed=int(seed), room=Room(size=[float(s) for s in size]), objects=builder.objects,
                 relations=relations, occlusions=builder.occlusions, patrol_loop=[[float(x), float(y)] for x, y in loop])


def _near_relations(builder: SceneBuilder) -> list[Relation]:
    """"near" for every pair of objects of interest within near_distance_m not related by on/in/part of."""
    related = {frozenset((r.subject, r.object)) for r in builder.relations}
    objs = [o for o in builder.objects if not o.structural]
    out = []
    for i, a in enumerate(objs):
        for b in objs[i + 1:]:
            if frozenset((a.id, b.id)) in related:
                continue
            if not far_apart(a, b, builder.config.near_distance_m) and box_distance(a, b) <= builder.config.near_distance_m:
                out.append(Relation(a.id, "near", b.id))
    return out


def _separate_colours(builder: SceneBuilder, rng: np.random.Generator) -> None:
    """Redraw colours until neighbours of different categories (the room included) differ by min_color_contrast."""
    need = builder.config.min_color_contrast
    done: list = [o for o in builder.objects if o.structural]
    for obj in [o for o in builder.objects if not o.structural]:
        near = builder.config.near_distance_m
        neighbours = [o for o in done if o.category != obj.category and not far_apart(o, obj, near) and box_distance(o, obj) <= near]
        colours = np.array([o.appearance.color for o in neighbours]).reshape(-1, 3)

        def contrast(c) -> float:
            return float(np.min(np.linalg.norm(colours - np.asarray(c), axis=1))) if len(colours) else np.inf

        best = obj.appearance
        for attempt in range(40):
            if contrast(best.color) >= need:
                break
            # After a few palette draws, any colour: a palette may sit too close to a neighbour's.
            trial = draw_appearance(obj.category, rng)
            if attempt >= 8:
                trial.color = [float(c) for c in rng.uniform(0.05, 0.95, size=3)]
            if contrast(trial.color) > contrast(best.color):
                best = trial
        obj.appearance = best
        done.append(obj)
