"""Ground-truth instance labels of map points, from the synthetic world's geometry (simulation only).

A re-shot is rendered from an object's fused points, so what it "shows" in each pixel is whatever
those points really are: a fused object that swallowed part of its neighbour shows that
neighbour. The simulated VLM reads re-shots through these labels.

Each point gets the instance id of the nearest surface of the world: the triangle meshes of every
object's parts (built by the synthetic renderer's own mesh builder, so labels and rendered
instance images come from the same surfaces), including the room's floor, walls and ceiling,
which are structural objects of the world with ids of their own. A point farther than
`max_distance_m` from every surface (a flying pixel, a depth outlier) gets 0, "nothing".

Map points are in the map frame, which drifts from the world's with the odometry (the
simulated LIO drifts about 1 cm per sqrt(metre): a copy of an object fused late in a lap can
sit 10-15 cm from where the world has it). Labelled where they lie, such a copy's points
would take the neighbouring surface's id or none, and its re-shot would "show" something it
does not. `label_object` therefore first finds the object's drift offset, a translation-only
ICP of its points against the surfaces of the world object it was mostly observed as (its
ground-truth votes; bounded by `max_drift_m`), and labels the shifted points against every
surface: an impure object's swallowed neighbour drifted with it and is still labelled as
that neighbour.
"""

from __future__ import annotations

import numpy as np

from backend.mapping.alignment import translation_icp
from shared.sim.render import RenderConfig, part_mesh
from shared.sim.world import World

DEFAULT_MAX_DISTANCE_M = 0.05
"""Default largest point-to-surface distance, metres, for a point to take that surface's id: a few
times the D435's depth error at room distances, well under the gap between separate objects."""
DEFAULT_MAX_DRIFT_M = 0.3
"""Largest drift offset `label_object` accepts, metres: about three times the simulated LIO's
drift after one lap (one sigma about 6 cm over 35 m)."""
_ICP_POINTS = 1500
_ICP_ITERATIONS = 30
_ICP_TOLERANCE_M = 5e-4


def _import_open3d():
    try:
        import open3d
    except ImportError as exc:  # pragma: no cover - depends on the installation
        raise ImportError(
            "labelling map points from the synthetic world needs Open3D; install it with: pip install 'rag3dsg[sim]'"
        ) from exc
    return open3d


class WorldLabeler:
    """The world's surfaces in one Open3D RaycastingScene: build once, then label many point sets."""

    def __init__(self, world: World, render_config: RenderConfig | None = None) -> None:
        o3d = _import_open3d()
        self._o3d = o3d
        self.world = world
        # The renderer's mesh settings (cylinder and sphere resolution), so labels match the
        # surfaces seen in the rendered instance images.
        config = render_config if render_config is not None else RenderConfig()
        self._render_config = config
        self._objects = {obj.id: obj for obj in world.objects}
        self._instance_scenes: dict = {}
        self._scene = o3d.t.geometry.RaycastingScene()
        instance_of_geometry = {geometry_id: obj.id for obj in world.objects for geometry_id in self._add_parts(self._scene, obj)}
        if not instance_of_geometry:
            raise ValueError(f"the {world.scene} world has no object parts to label points with")
        self._instance_of_geometry = np.zeros(max(instance_of_geometry) + 1, dtype=np.int64)
        for geometry_id, object_id in instance_of_geometry.items():
            self._instance_of_geometry[geometry_id] = object_id

    def nearest(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per point: the instance id of the nearest surface and the distance to it in metres."""
        points = _checked_points(points)
        if len(points) == 0:
            return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.float64)
        query = self._o3d.core.Tensor(points.astype(np.float32))
        result = self._scene.compute_closest_points(query)
        closest = result["points"].numpy().astype(np.float64)
        geometry = result["geometry_ids"].numpy().astype(np.int64)
        distance = np.linalg.norm(closest - points, axis=1)
        return self._instance_of_geometry[geometry], distance

    def label(self, points: np.ndarray, max_distance_m: float = DEFAULT_MAX_DISTANCE_M) -> np.ndarray:
        """N int64 ids: the instance of the nearest surface, 0 beyond `max_distance_m` metres."""
        if not max_distance_m > 0:
            raise ValueError(f"max_distance_m must be > 0 metres, got {max_distance_m!r}")
        ids, distance = self.nearest(points)
        ids[distance > max_distance_m] = 0
        return ids

    def _add_parts(self, scene, obj) -> list[int]:
        """Mesh `obj`'s parts into `scene`; returns their geometry ids."""
        tensor = self._o3d.core.Tensor
        ids = []
        for part in obj.parts:
            vertices, triangles = part_mesh(self._o3d, part, self._render_config, obj.id)
            ids.append(int(scene.add_triangles(tensor(vertices), tensor(triangles))))
        return ids

    def _instance_scene(self, instance: int):
        """A scene holding one world object's surfaces (built on first use, then kept)."""
        scene = self._instance_scenes.get(instance)
        if scene is None:
            obj = self._objects.get(instance)
            if obj is None:
                raise ValueError(f"instance {instance} is not an object of the {self.world.scene} world")
            scene = self._o3d.t.geometry.RaycastingScene()
            self._add_parts(scene, obj)
            self._instance_scenes[instance] = scene
        return scene

    def drift_offset(self, points: np.ndarray, instance: int, max_drift_m: float = DEFAULT_MAX_DRIFT_M) -> np.ndarray:
        """The translation (3,) that best lays `points` onto the surfaces of world object
        `instance` (the object they were mostly observed as): point-to-point ICP, translation only,
        from zero. Aligning to that object alone keeps a large neighbour (the table under a bowl)
        from pulling the points onto itself. Each step is the mean residual of the points within
        `max_drift_m` of the object; the offset is at most `max_drift_m` metres long (clipped)."""
        points = _checked_points(points)
        scene = self._instance_scene(int(instance))

        def closest_points(query: np.ndarray) -> np.ndarray:
            result = scene.compute_closest_points(self._o3d.core.Tensor(query.astype(np.float32)))
            return result["points"].numpy().astype(np.float64)

        return translation_icp(points, closest_points, max_drift_m, max_points=_ICP_POINTS,
                               iterations=_ICP_ITERATIONS, tolerance_m=_ICP_TOLERANCE_M)

    def label_object(self, points: np.ndarray, instance: int | None, max_distance_m: float = DEFAULT_MAX_DISTANCE_M,
                     max_drift_m: float = DEFAULT_MAX_DRIFT_M) -> np.ndarray:
        """`label` of one fused object's points after removing its drift offset against world
        object `instance` (module docs); None or 0 (no ground truth): labelled where they lie."""
        points = _checked_points(points)
        if instance:
            points = points + self.drift_offset(points, instance, max_drift_m)
        return self.label(points, max_distance_m)


def label_points(points: np.ndarray, world: World, max_distance_m: float = DEFAULT_MAX_DISTANCE_M) -> np.ndarray:
    """N x 3 map-frame points -> N int64 ground-truth instance ids (0 = no surface within
    `max_distance_m` metres). Builds the world's surfaces each call: label many point sets
    with one `WorldLabeler` instead."""
    return WorldLabeler(world).label(points, max_distance_m)


def _checked_points(points: np.ndarray) -> np.ndarray:
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must be N x 3, got shape {points.shape}")
    if not np.all(np.isfinite(points)):
        raise ValueError(f"points must be finite; {int((~np.isfinite(points)).any(axis=1).sum())} rows are not")
    return points
