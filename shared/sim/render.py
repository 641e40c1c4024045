"""CPU renderer of the synthetic world: colour, z-depth and instance images by ray casting.

Every part of every object (Box, Cylinder, Sphere) becomes its own triangle mesh in one
Open3D `RaycastingScene`; one ray per pixel finds the first surface hit.

What it models:
- An ideal pinhole camera (`CameraIntrinsics`, no distortion): pixel (u, v) is the ray
  through K^-1 [u, v, 1], pixel centres at integer coordinates, one ray per pixel (no
  anti-aliasing: silhouettes are hard, one object per pixel).
- Exact z-depth along the optical axis, and the id of the object each pixel sees.
- Lambertian shading with one directional light plus an ambient term. Normals are the flat
  triangle normals for boxes and the analytic normals for cylinder sides and spheres (so curved
  parts shade smoothly although their meshes are faceted), turned to face the camera.
- Each object's albedo from its `Appearance` with a procedural pattern (solid, stripes,
  checker, speckle) evaluated in the object's own frame (its centre and yaw), so the pattern
  sticks to the object as the camera moves.
- Gaussian RGB sensor noise and a D435-like depth error model (`shared.sim.depth_noise`),
  both drawn from the caller's numpy Generator.

What it does not model: cast shadows (the light reaches every surface that faces it),
inter-reflections, specular highlights, transparency, texture filtering or mip-mapping,
motion blur, rolling shutter, lens distortion or vignetting, auto-exposure and white balance,
and the offset between the D435's colour camera and its depth reference.

Cylinders are polygons of `cylinder_resolution` sides inscribed in the true circle; their
silhouette is inside the analytic one by up to r * (1 - cos(pi / resolution)).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from shared.camera import CameraIntrinsics
from shared.se3 import Pose
from shared.sim.depth_noise import DepthNoiseConfig, apply_depth_noise, standard_normal_fast
from shared.sim.patterns import PATTERN_CODE as _PATTERN_CODE
from shared.sim.patterns import secondary_pattern_mask
from shared.sim.world import PATTERNS, Box, Cylinder, Sphere, World
from shared.errors import ConfigError

_KIND_BOX, _KIND_CYLINDER, _KIND_SPHERE = 0, 1, 2
_MAX_INSTANCE_ID = 65535
# Fraction of a pattern period by which the pattern is sampled inside the surface, so a face
# that lies exactly on a pattern cell boundary (round numbers in hand-built worlds) gets one
# cell and does not flicker with float rounding. Deliberately not a round fraction.
_PATTERN_INSET = 0.0713


@dataclass
class RenderConfig:
    """How the simulated camera sees the world."""

    intrinsics: CameraIntrinsics = field(default_factory=CameraIntrinsics)
    """Pinhole intrinsics of the rendered images (default: D435 colour stream at 640x480)."""
    light_direction: list[float] = field(default_factory=lambda: [0.3, -0.45, 1.0])
    """Direction from the scene towards the directional light, map frame (normalised here)."""
    light_intensity: float = 0.7
    """Diffuse light strength: a surface facing the light gets albedo * (ambient + intensity)."""
    ambient: float = 0.3
    """Light every surface receives regardless of its orientation, as a fraction of its albedo."""
    background_color: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    """RGB in 0..1 of pixels whose ray hits nothing."""
    rgb_noise_sigma: float = 2.0
    """Standard deviation of the Gaussian RGB sensor noise, in 8-bit levels (0 disables it)."""
    depth: DepthNoiseConfig = field(default_factory=DepthNoiseConfig)
    """The depth error model applied to depth_mm."""
    cylinder_resolution: int = 48
    """Sides of the polygon that approximates a cylinder's circle."""
    sphere_resolution: int = 24
    """Open3D's sphere mesh resolution (latitude bands; 2x as many longitude segments)."""
    raycast_threads: int = 0
    """Threads Open3D may use to cast rays; 0 lets Open3D use every core."""

    def __post_init__(self) -> None:
        k = self.intrinsics
        if k.width <= 0 or k.height <= 0:
            raise ConfigError(f"RenderConfig.intrinsics: image size must be positive, got {k.width}x{k.height}")
        if not (k.fx > 0 and k.fy > 0):
            raise ConfigError(f"RenderConfig.intrinsics: focal lengths must be > 0, got fx={k.fx}, fy={k.fy}")
        light = np.asarray(self.light_direction, dtype=float)
        if light.shape != (3,) or not np.linalg.norm(light) > 0:
            raise ConfigError(f"RenderConfig.light_direction must be a non-zero 3-vector, got {self.light_direction!r}")
        if np.asarray(self.background_color).shape != (3,):
            raise ConfigError(f"RenderConfig.background_color must be RGB, got {self.background_color!r}")
        for name in ("light_intensity", "ambient", "rgb_noise_sigma"):
            if not getattr(self, name) >= 0:
                raise ConfigError(f"RenderConfig.{name} must be >= 0, got {getattr(self, name)!r}")
        if self.cylinder_resolution < 3:
            raise ConfigError(f"RenderConfig.cylinder_resolution must be >= 3, got {self.cylinder_resolution}")
        if self.sphere_resolution < 2:
            raise ConfigError(f"RenderConfig.sphere_resolution must be >= 2, got {self.sphere_resolution}")
        if self.raycast_threads < 0:
            raise ConfigError(f"RenderConfig.raycast_threads must be >= 0, got {self.raycast_threads}")


@dataclass
class RenderedFrame:
    """One rendered RGB-D frame with its ground-truth instance image (all H x W)."""

    color: np.ndarray
    """H x W x 3 uint8, RGB."""
    depth_mm: np.ndarray
    """H x W uint16 z-depth in millimetres, 0 = invalid; noisy unless noise is off or rng was None."""
    depth_m: np.ndarray
    """H x W float32 noiseless z-depth along the optical axis in metres, 0 where no surface."""
    instance: np.ndarray
    """H x W uint16 object id of the surface each pixel sees, 0 = none."""


def _import_open3d():
    try:
        import open3d
    except ImportError as exc:  # pragma: no cover - depends on the installation
        raise ImportError(
            "rendering the synthetic world needs Open3D; install it with: pip install 'rag3dsg[sim]'"
        ) from exc
    return open3d


def part_mesh(o3d, part, config: RenderConfig, object_id: int) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (map frame) and triangles of one part, meshed as the renderer draws it (the
    simulation also labels map points against these surfaces: backend/semantics/world_labels.py)."""
    where = f"object {object_id}: {part.kind} part"
    center = np.asarray(part.center, dtype=float)
    if center.shape != (3,):
        raise ValueError(f"{where} has centre {part.center!r}, expected 3 numbers")
    if isinstance(part, Box):
        extent = np.asarray(part.extent, dtype=float)
        if extent.shape != (3,) or not np.all(extent > 0):
            raise ValueError(f"{where} has extent {part.extent!r}, expected 3 positive sizes")
        mesh = o3d.geometry.TriangleMesh.create_box(*extent)
        c, s = np.cos(part.yaw), np.sin(part.yaw)
        yaw = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        vertices = (np.asarray(mesh.vertices) - extent / 2.0) @ yaw.T + center
    elif isinstance(part, Cylinder):
        if not (part.radius > 0 and part.height > 0):
            raise ValueError(f"{where} has radius {part.radius!r}, height {part.height!r}; both must be > 0")
        mesh = o3d.geometry.TriangleMesh.create_cylinder(
            radius=part.radius, height=part.height, resolution=config.cylinder_resolution, split=1
        )
        vertices = np.asarray(mesh.vertices) + center
    elif isinstance(part, Sphere):
        if not part.radius > 0:
            raise ValueError(f"{where} has radius {part.radius!r}; it must be > 0")
        mesh = o3d.geometry.TriangleMesh.create_sphere(radius=part.radius, resolution=config.sphere_resolution)
        vertices = np.asarray(mesh.vertices) + center
    else:
        raise ValueError(f"object {object_id}: unknown part type {type(part).__name__}")
    return vertices.astype(np.float32), np.asarray(mesh.triangles).astype(np.uint32)


def _dot3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per-column dot product of 3 x N arrays (b may be a single 3-vector)."""
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


class Renderer:
    """Renders a `World` from camera poses. Build once per world; `render` is then cheap.

    Not thread-safe (it reuses its image-sized buffers between frames): use one Renderer per
    thread.
    """

    def __init__(self, world: World, config: RenderConfig | None = None) -> None:
        o3d = _import_open3d()
        self._o3d = o3d
        self.world = world
        self.config = config if config is not None else RenderConfig()
        cfg = self.config
        self._scene = o3d.t.geometry.RaycastingScene()

        # Per Open3D geometry id (one geometry per part): the part and the object it belongs to.
        geometry_rows: dict[int, tuple] = {}
        triangle_normals, triangle_offsets, triangle_geometry = [], [], []
        seen_ids: set[int] = set()
        for obj in world.objects:
            if not 1 <= obj.id <= _MAX_INSTANCE_ID:
                raise ValueError(f"object id {obj.id} is outside 1..{_MAX_INSTANCE_ID} (instance images are uint16)")
            if obj.id in seen_ids:
                raise ValueError(f"object id {obj.id} appears twice in the {world.scene} world")
            seen_ids.add(obj.id)
            look = obj.appearance
            if look.pattern not in _PATTERN_CODE:
                raise ValueError(f"object {obj.id}: unknown pattern {look.pattern!r}; expected one of {PATTERNS}")
            if not look.pattern_scale > 0:
                raise ValueError(f"object {obj.id}: pattern_scale must be > 0, got {look.pattern_scale!r}")
            for name, rgb in (("color", look.color), ("secondary_color", look.secondary_color)):
                if np.asarray(rgb).shape != (3,):
                    raise ValueError(f"object {obj.id}: appearance.{name} must be RGB, got {rgb!r}")
            for part in obj.parts:
                vertices, triangles = part_mesh(o3d, part, cfg, obj.id)
                geometry_id = self._scene.add_triangles(o3d.core.Tensor(vertices), o3d.core.Tensor(triangles))
                kind = {"box": _KIND_BOX, "cylinder": _KIND_CYLINDER, "sphere": _KIND_SPHERE}[part.kind]
                geometry_rows[geometry_id] = (obj, kind, part.center, len(triangles))
                corners = vertices.astype(np.float64)[triangles]
                normal = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
                normal /= np.linalg.norm(normal, axis=1, keepdims=True)
                triangle_normals.append(normal)
                triangle_offsets.append(np.einsum("ij,ij->i", normal, corners[:, 0]))
                triangle_geometry.append(np.full(len(triangles), geometry_id, dtype=np.int64))

        # Geometry rows: the last one stands for "no hit" (Open3D's INVALID_ID is clipped onto it).
        n_rows = (max(geometry_rows) + 2) if geometry_rows else 1
        self._no_hit_row = n_rows - 1
        instance = np.zeros(n_rows, dtype=np.uint16)
        self._kind = np.full(n_rows, -1, dtype=np.int8)
        self._part_center = np.zeros((n_rows, 3), dtype=np.float32)
        albedo = np.zeros((n_rows, 4), dtype=np.float32)  # RGB + padding: 16-byte rows gather fast
        self._albedo_secondary = np.zeros((n_rows, 4), dtype=np.float32)
        self._pattern = np.zeros(n_rows, dtype=np.int8)
        self._pattern_scale = np.ones(n_rows, dtype=np.float32)
        self._object_center = np.zeros((n_rows, 3), dtype=np.float32)
        self._object_yaw_cos_sin = np.zeros((n_rows, 2), dtype=np.float32)
        first_triangle = np.zeros(n_rows, dtype=np.uint32)
        n_triangles = 0
        for row in sorted(geometry_rows):
            obj, kind, part_center, count = geometry_rows[row]
            first_triangle[row] = n_triangles
            n_triangles += count
            instance[row] = obj.id
            self._kind[row] = kind
            self._part_center[row] = part_center
            albedo[row, :3] = obj.appearance.color
            self._albedo_secondary[row, :3] = obj.appearance.secondary_color
            self._pattern[row] = _PATTERN_CODE[obj.appearance.pattern]
            self._pattern_scale[row] = obj.appearance.pattern_scale
            self._object_center[row] = obj.center
            self._object_yaw_cos_sin[row] = (np.cos(obj.yaw), np.sin(obj.yaw))
        # The "no hit" row adds 0 to the primitive id, INVALID_ID, which render() folds onto the
        # last triangle row.
        self._first_triangle = first_triangle
        curved = (self._kind == _KIND_CYLINDER) | (self._kind == _KIND_SPHERE)
        self._curved = curved
        self._has_patterns = bool(np.any(self._pattern != _PATTERN_CODE["solid"]))

        # Per triangle, in the global order first_triangle[geometry] + primitive id, plus one
        # "no hit" row at the end. Flat triangles are shaded once per frame per triangle; only
        # pixels on curved or patterned parts need per-pixel work.
        self._n_triangles = n_triangles
        geometry = np.concatenate([*triangle_geometry, [self._no_hit_row]]).astype(np.int64)
        self._triangle_geometry = geometry
        self._triangle_normal = np.concatenate([*triangle_normals, np.zeros((1, 3))])
        self._triangle_plane = np.concatenate([*triangle_offsets, [0.0]])
        self._triangle_albedo = albedo[geometry]
        # Primary and secondary colour of each geometry row at 2 * row and 2 * row + 1.
        self._albedo_choice = np.stack([albedo, self._albedo_secondary], axis=1).reshape(-1, 4)
        self._triangle_instance = instance[geometry]
        self._instance = instance
        special = curved | (self._pattern != _PATTERN_CODE["solid"])
        special[self._no_hit_row] = False
        self._triangle_special = special[geometry]

        # Ray directions in the optical frame are (x(u), y(v), 1): unit z, so Open3D's hit
        # distance along them is the z-depth.
        k = cfg.intrinsics
        self._ray_x = ((np.arange(k.width, dtype=np.float64) - k.cx) / k.fx).astype(np.float32)
        self._ray_y = ((np.arange(k.height, dtype=np.float64) - k.cy) / k.fy).astype(np.float32)
        # Buffers reused by every frame: fresh image-sized arrays cost page faults each time.
        n_pixels = k.height * k.width
        self._ray_buffer = np.empty((k.height, k.width, 6), dtype=np.float32)
        self._geometry_buffer = np.empty(n_pixels, dtype=np.uint32)
        self._triangle_u32_buffer = np.empty(n_pixels, dtype=np.uint32)
        self._triangle_buffer = np.empty(n_pixels, dtype=np.intp)
        self._special_buffer = np.empty(n_pixels, dtype=bool)
        self._color_rgba_buffer = np.empty((n_pixels, 4), dtype=np.float32)
        self._color_buffer = np.empty((k.height, k.width, 3), dtype=np.float32)
        self._noise_buffer = np.empty((k.height, k.width, 3), dtype=np.float32)
        light = np.asarray(cfg.light_direction, dtype=np.float64)
        self._light = (light / np.linalg.norm(light)).astype(np.float32)
        self._background = np.zeros(4, dtype=np.float32)
        self._background[:3] = np.asarray(cfg.background_color, dtype=np.float32) * np.float32(255.0)

    # ------------------------------------------------------------------------------------
    def _fill_rays(self, T_map_camera: Pose, rays: np.ndarray) -> np.ndarray:
        """Write the H x W x 6 map-frame rays (origin, R @ (x(u), y(v), 1)) into `rays`."""
        rotation = T_map_camera.rotation.as_matrix().astype(np.float32)
        # One column at a time: much faster than broadcasting the 3-vector into strided slots.
        for axis, value in enumerate(T_map_camera.translation.astype(np.float32)):
            rays[..., axis] = value
        # An outer sum of a row term and a column term per axis: no per-pixel matrix product.
        for axis in range(3):
            row_term = (rotation[axis, 0] * self._ray_x)[None, :]
            column_term = (rotation[axis, 1] * self._ray_y + rotation[axis, 2])[:, None]
            np.add(row_term, column_term, out=rays[..., 3 + axis])
        return rays

    def rays(self, T_map_camera: Pose) -> np.ndarray:
        """H x W x 6 float32 rays (origin, direction) in the map frame for the camera whose
        optical frame has pose `T_map_camera`; pixel (u, v) is the ray through K^-1 [u, v, 1].
        The direction has unit z in the optical frame, so a hit distance along it is z-depth."""
        return self._fill_rays(T_map_camera, np.empty_like(self._ray_buffer))

    def cast(self, T_map_camera: Pose) -> dict[str, np.ndarray]:
        """Raw ray cast: Open3D's outputs (t_hit, geometry_ids, primitive_normals, ...) as numpy."""
        return self._cast(self._fill_rays(T_map_camera, self._ray_buffer))

    def _cast(self, rays: np.ndarray) -> dict[str, np.ndarray]:
        tensor = self._o3d.core.Tensor.from_numpy(rays)
        result = self._scene.cast_rays(tensor, nthreads=self.config.raycast_threads)
        return {name: value.numpy() for name, value in result.items()}

    def render(self, T_map_camera: Pose, rng: np.random.Generator | None = None) -> RenderedFrame:
        """Render the frame seen by a camera whose OPTICAL frame (x right, y down, z forward)
        has pose `T_map_camera` in the map frame. Noise is drawn from `rng` when given."""
        if not isinstance(T_map_camera, Pose):
            raise ValueError(f"T_map_camera must be a shared.se3.Pose, got {type(T_map_camera).__name__}")
        cfg = self.config
        k = cfg.intrinsics
        cast = self._cast(self._fill_rays(T_map_camera, self._ray_buffer))
        # Per-pixel arrays from here on are flat. `triangle` is each pixel's global triangle
        # index; a miss (INVALID_ID, the largest uint32) is folded onto the last row.
        geometry = np.minimum(
            cast["geometry_ids"].reshape(-1), np.uint32(self._no_hit_row), out=self._geometry_buffer
        )
        triangle = np.take(self._first_triangle, geometry, out=self._triangle_u32_buffer, mode="clip")
        triangle += cast["primitive_ids"].reshape(-1)
        np.minimum(triangle, np.uint32(self._n_triangles), out=triangle)
        np.copyto(self._triangle_buffer, triangle)
        triangle = self._triangle_buffer  # intp: numpy gathers fastest with native indices
        depth_m = cast["t_hit"].reshape(k.height, k.width)
        depth_m[np.isinf(depth_m)] = 0.0
        instance = np.take(self._triangle_instance, triangle).reshape(k.height, k.width)

        # Flat shading per triangle: which side the camera sees is the same for every pixel
        # of a planar triangle (the sign of n . (vertex - camera)), so is its Lambert term.
        origin = T_map_camera.translation.astype(np.float32)
        camera_side = self._triangle_plane - self._triangle_normal @ origin.astype(np.float64)
        facing = self._triangle_normal * np.where(camera_side > 0, -1.0, 1.0)[:, None]
        lambert = np.maximum(facing @ self._light.astype(np.float64), 0.0)
        # Per triangle: the normal turned towards the camera and the shade (ambient + Lambert).
        facing_shade = np.empty((self._n_triangles + 1, 4), dtype=np.float32)
        facing_shade[:, :3] = facing
        facing_shade[:, 3] = (cfg.ambient + cfg.light_intensity * lambert) * 255.0
        triangle_color = self._triangle_albedo * facing_shade[:, 3:]
        triangle_color[-1] = self._background
        color = np.take(triangle_color, triangle, axis=0, out=self._color_rgba_buffer, mode="clip")
        pixels = np.flatnonzero(np.take(self._triangle_special, triangle, out=self._special_buffer, mode="clip"))
        if pixels.size:
            self._shade_special(color, pixels, triangle, depth_m.reshape(-1), origin, facing_shade)

        color = cv2.cvtColor(color.reshape(k.height, k.width, 4), cv2.COLOR_RGBA2RGB, dst=self._color_buffer)
        noise = self._noise_buffer
        if rng is not None and cfg.rgb_noise_sigma > 0:
            standard_normal_fast(rng, noise.shape, out=noise)
        else:
            noise.fill(0.0)
        # Adds sigma * noise, rounds half to even and saturates to 0..255 in one pass.
        color_u8 = cv2.addWeighted(color, 1.0, noise, float(cfg.rgb_noise_sigma), 0.0, dtype=cv2.CV_8U)

        depth_mm = apply_depth_noise(depth_m, cfg.depth, k.fx, rng)
        return RenderedFrame(color=color_u8, depth_mm=depth_mm, depth_m=depth_m, instance=instance)

    # ------------------------------------------------------------------------------------
    def _shade_special(
        self,
        color: np.ndarray,
        pixels: np.ndarray,
        triangle: np.ndarray,
        depth_m: np.ndarray,
        origin: np.ndarray,
        facing_shade: np.ndarray,
    ) -> None:
        """Recolour (in place, N x 4) the pixels on curved or patterned parts: analytic normals
        on curved surfaces, the secondary colour where a pattern says so."""
        triangle = np.take(triangle, pixels)
        rows = np.take(self._triangle_geometry, triangle)
        per_pixel = np.take(facing_shade, triangle, axis=0)
        normals, shade = per_pixel[:, :3].T, per_pixel[:, 3]
        depth = np.take(depth_m, pixels)
        # The cast rays themselves, so the points lie exactly on them.
        directions = np.take(self._ray_buffer.reshape(-1, 6), pixels, axis=0)[:, 3:].T
        points = [origin[i] + depth * directions[i] for i in range(3)]

        changed = np.take(self._curved, rows)
        curved = np.flatnonzero(changed)
        if curved.size:
            self._smooth_curved(curved, normals, shade, rows, points, directions)
        secondary = self._pattern_secondary(rows, points, normals) if self._has_patterns else None
        if secondary is not None:
            changed |= secondary
        changed = np.flatnonzero(changed)
        if changed.size == 0:
            return
        choice = np.take(rows, changed) * 2
        if secondary is not None:
            choice += np.take(secondary, changed)
        albedo = np.take(self._albedo_choice, choice, axis=0)
        albedo *= np.take(shade, changed)[:, None]
        # One 16-byte item per pixel: a 1-D scatter is much faster than a row scatter.
        color.view(np.complex128)[np.take(pixels, changed), 0] = albedo.view(np.complex128)[:, 0]

    def _smooth_curved(
        self, curved: np.ndarray, normals: np.ndarray, shade: np.ndarray, rows: np.ndarray, points: list, directions: list
    ) -> None:
        """Replace (in place) the camera-facing normals and shade of cylinder sides and spheres
        by those of the analytic surface normal."""
        part_rows = np.take(rows, curved)
        center = np.take(self._part_center, part_rows, axis=0)
        radial = np.stack([np.take(points[i], curved) - center[:, i] for i in range(3)])
        # A cylinder's cap triangles have vertical normals and stay flat; its sides get the
        # horizontal radial direction.
        cylinder = np.take(self._kind, part_rows) == _KIND_CYLINDER
        radial[2, cylinder] = 0.0
        radial /= np.maximum(np.sqrt(_dot3(radial, radial)), np.float32(1e-12))
        smooth = ~(cylinder & (np.abs(np.take(normals[2], curved)) > 0.5))
        curved, radial = curved[smooth], radial[:, smooth]
        ray = np.stack([np.take(d, curved) for d in directions])
        radial *= np.where(_dot3(radial, ray) > 0, np.float32(-1.0), np.float32(1.0))
        lambert = np.maximum(_dot3(radial, self._light), np.float32(0.0))
        cfg = self.config
        shade[curved] = (np.float32(cfg.ambient) + np.float32(cfg.light_intensity) * lambert) * np.float32(255.0)
        normals[:, curved] = radial

    def _pattern_secondary(self, rows: np.ndarray, points: list, normals: np.ndarray) -> np.ndarray | None:
        """Which of the K pixels show their object's secondary colour, the object's pattern
        evaluated in its own frame (centre and yaw); None when none is patterned."""
        pattern = np.take(self._pattern, rows)
        patterned = np.flatnonzero(pattern != _PATTERN_CODE["solid"])
        if patterned.size == 0:
            return None
        part_rows = np.take(rows, patterned)
        pattern = np.take(pattern, patterned)
        scale = np.take(self._pattern_scale, part_rows)
        inv_scale = np.float32(1.0) / scale
        # Sample slightly inside the surface (against the normal that faces the camera).
        inset = np.float32(_PATTERN_INSET) * scale
        center = np.take(self._object_center, part_rows, axis=0)
        offset = [np.take(points[i], patterned) - inset * np.take(normals[i], patterned) - center[:, i] for i in range(3)]
        cos_yaw = np.take(self._object_yaw_cos_sin[:, 0], part_rows)
        sin_yaw = np.take(self._object_yaw_cos_sin[:, 1], part_rows)
        # Map frame -> object frame (rotate by -yaw about z), in units of the pattern period.
        local_x = (cos_yaw * offset[0] + sin_yaw * offset[1]) * inv_scale
        local_y = (cos_yaw * offset[1] - sin_yaw * offset[0]) * inv_scale
        local_z = offset[2] * inv_scale

        ids = np.take(self._instance, part_rows)
        secondary = secondary_pattern_mask(pattern, local_x, local_y, local_z, ids)
        on_secondary = np.zeros(rows.shape, dtype=bool)
        on_secondary[patterned] = secondary
        return on_secondary
