"""Local extraction: one frame's 2D segments lifted to 3D local objects (paper section 3.1.1).

mask (optionally eroded) -> pixels with valid depth in [min_depth_m, max_depth_m]
-> back-projection with the intrinsics -> map frame with T_map_camera -> outlier removal
-> dynamic downsampling -> a cap on the point count (`max_points`) -> LocalObject with its Crop.

Outlier removal keeps the largest DBSCAN cluster by default, as ConceptGraphs does. Masks
that bleed over an object's silhouette pick up a second, dense surface behind it (a wall, the
table top); statistical or radius outlier removal keeps such a blob because it is locally
dense, while clustering splits it off. To bound DBSCAN's cost (its neighbourhoods grow with
the cube of eps over the cell size on noisy, thick surfaces, and raw masks hold up to ~300k
pixels), it runs on the occupied cells of a voxel grid, and cells carry their pixel counts so
"largest" means most pixels. The grid is coarser than the object's dynamic voxel:
`dbscan_cell_eps_fraction` of eps (default eps / 2, i.e. 2 voxels), so the centroids of
neighbouring occupied cells stay within eps of each other and a gap wider than eps still
separates clusters. Cells of a whole eps are faster still but break up sparse surfaces
(neighbouring centroids end up just beyond eps). Measured on a 30 s office capture (2 cores,
first 40 frames at stride 5) DBSCAN on cells of one voxel took 0.36 s per segment, on cells
of eps / 2 28 ms, with the same recall. Open3D's statistical and radius filters run on the cells of the dynamic voxel.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from typing import Literal

import numpy as np

from backend.ingest.posed_frame import PosedFrame
from backend.mapping.downsample import SampleConfig, cap_points, downsample, draw_seed
from backend.mapping.objects import Crop, LocalObject, SegmentRef
from backend.perception.base import Detection
from shared.errors import ConfigError


@dataclass
class LocalExtractionConfig:
    """How a frame's segments become 3D local objects."""

    min_depth_m: float = 0.1
    """Pixels nearer than this (metres) are dropped (the D435 reports no valid depth below ~0.1 m)."""
    max_depth_m: float = 4.0
    """Pixels farther than this (metres) are dropped: D435 depth error grows with the square of range
    (about 6.6 cm RMS at 4 m, 10 cm at 5 m, against nearest-neighbour radii of 1-2 cm)."""
    mask_erosion_px: int = 1
    """Erode each mask by this many pixels first, dropping mixed-depth pixels on silhouettes."""
    min_points: int = 16
    """Segments with fewer points after filtering and downsampling are skipped (ConceptGraphs: 16)."""
    outlier_method: Literal["dbscan", "statistical", "radius", "none"] = "dbscan"
    """"dbscan" keeps the largest cluster; "statistical"/"radius" are Open3D's filters; "none" keeps all."""
    dbscan_eps_voxels: float = 4.0
    """DBSCAN neighbourhood radius in voxels (ConceptGraphs: eps 0.1 m at 0.025 m voxels = 4)."""
    dbscan_min_eps_m: float = 0.02
    """Lower bound on the DBSCAN radius, metres, so far (sparse) pixels still connect."""
    dbscan_min_points: int = 3
    """DBSCAN core-point neighbour count, counted in grid cells."""
    dbscan_cell_eps_fraction: float = 0.5
    """DBSCAN runs on grid cells of this fraction of eps (0.5: cells of eps / 2); smaller is finer and slower."""
    statistical_neighbors: int = 20
    """Neighbours for Open3D's remove_statistical_outlier."""
    statistical_std_ratio: float = 2.0
    """Cells farther than mean + this many standard deviations are removed (statistical)."""
    radius_m: float = 0.05
    """Search radius, metres, for Open3D's remove_radius_outlier."""
    radius_min_points: int = 5
    """Cells with fewer neighbours within radius_m are removed (radius)."""
    max_mask_pixels: int = 30000
    """Masks with more valid pixels are sampled on a regular pixel grid down to about this many before
    back-projection (0 = all): a wall or floor fills 10^5 pixels that its coarse dynamic voxel averages away."""
    max_points: int = 5000
    """Cap on a local object's points after downsampling, a seeded random subset (0 = no cap; ConceptGraphs: 5000)."""
    seed: int = 0
    """Seed of that random subset (with the frame and segment index)."""
    keep_crop_pixels: bool = True
    """Keep each crop's RGB pixels and mask (False keeps only its box)."""
    crop_padding_px: int = 10
    """Grow the crop region by this many pixels each side (clamped to the image)."""

    def __post_init__(self) -> None:
        if not 0 <= self.min_depth_m < self.max_depth_m:
            raise ConfigError(
                f"need 0 <= min_depth_m < max_depth_m, got min_depth_m={self.min_depth_m}, max_depth_m={self.max_depth_m}"
            )
        if self.outlier_method not in ("dbscan", "statistical", "radius", "none"):
            raise ConfigError(f"unknown outlier_method {self.outlier_method!r}")
        if not 0.0 < self.dbscan_cell_eps_fraction <= 1.0:
            raise ConfigError(f"LocalExtractionConfig.dbscan_cell_eps_fraction must be in (0, 1], got {self.dbscan_cell_eps_fraction}")
        for name in ("mask_erosion_px", "min_points", "crop_padding_px", "max_points", "max_mask_pixels"):
            if getattr(self, name) < 0:
                raise ConfigError(f"LocalExtractionConfig.{name} must be >= 0, got {getattr(self, name)}")


def _robust_voxel(points: np.ndarray, sample: SampleConfig) -> float:
    """The sample voxel for the 1st-99th percentile box, so a few stray pixels do not coarsen it."""
    if sample.fixed_voxel_m is not None:
        return float(sample.fixed_voxel_m)
    lo, hi = np.percentile(points, [1.0, 99.0], axis=0)
    return max(float(sample.delta_sample * np.sqrt(np.linalg.norm(hi - lo))), sample.min_voxel_m, 1e-4)


def _voxel_cells(points: np.ndarray, voxel: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(cell of each point, cell centroids, pixel count per cell) on a grid of edge `voxel`."""
    keys = np.floor((points - points.min(axis=0)) / voxel).astype(np.int64)
    span = keys.max(axis=0) + 1
    flat = (keys[:, 0] * span[1] + keys[:, 1]) * span[2] + keys[:, 2]
    _, cell, counts = np.unique(flat, return_inverse=True, return_counts=True)
    centroids = np.stack([np.bincount(cell, points[:, a], len(counts)) for a in range(3)], axis=1) / counts[:, None]
    return cell, centroids, counts


def largest_cluster_mask(points: np.ndarray, eps: float, min_points: int, cell: float) -> np.ndarray:
    """Points in the DBSCAN cluster holding most points, clustering the occupied cells of a grid
    of edge `cell` metres (cells weighted by their point counts); all False when all is noise."""
    import open3d as o3d

    if len(points) == 0:
        return np.zeros(0, dtype=bool)
    point_cell, centroids, counts = _voxel_cells(points, cell)
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(centroids))
    labels = np.asarray(cloud.cluster_dbscan(eps=eps, min_points=min_points, print_progress=False))
    clustered = labels >= 0
    if not clustered.any():
        return np.zeros(len(points), dtype=bool)
    points_per_label = np.bincount(labels[clustered], weights=counts[clustered])
    return (labels == int(np.argmax(points_per_label)))[point_cell]


def inlier_mask(points: np.ndarray, voxel: float, config: LocalExtractionConfig) -> np.ndarray:
    """Boolean mask of the points `config.outlier_method` keeps (computed on grid cells)."""
    if config.outlier_method == "none" or len(points) < 2:
        return np.ones(len(points), dtype=bool)
    if config.outlier_method == "dbscan":
        eps = max(config.dbscan_eps_voxels * voxel, config.dbscan_min_eps_m)
        cell = max(voxel, eps * config.dbscan_cell_eps_fraction)
        return largest_cluster_mask(points, eps, config.dbscan_min_points, cell)
    import open3d as o3d

    cell, centroids, counts = _voxel_cells(points, voxel)
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(centroids))
    if config.outlier_method == "statistical":
        _, kept = cloud.remove_statistical_outlier(config.statistical_neighbors, config.statistical_std_ratio)
    else:
        _, kept = cloud.remove_radius_outlier(config.radius_min_points, config.radius_m)
    keep_cells = np.zeros(len(counts), dtype=bool)
    keep_cells[np.asarray(kept, dtype=np.int64)] = True
    return keep_cells[cell]


def _erode(mask: np.ndarray, pixels: int) -> np.ndarray:
    if pixels <= 0:
        return mask
    from scipy.ndimage import binary_erosion

    return binary_erosion(mask, iterations=pixels, border_value=0)


def _crop(frame: PosedFrame, det: Detection, centroid: np.ndarray, config: LocalExtractionConfig) -> Crop:
    height, width = det.mask.shape
    x0, y0, x1, y1 = det.box_xyxy
    pad = config.crop_padding_px
    box = (max(0, x0 - pad), max(0, y0 - pad), min(width, x1 + pad), min(height, y1 + pad))
    direction = centroid - frame.T_map_camera.translation
    norm = float(np.linalg.norm(direction))
    view = direction / norm if norm > 0 else np.array([0.0, 0.0, 1.0])
    image = mask = None
    if config.keep_crop_pixels:
        image = frame.rgb[box[1] : box[3], box[0] : box[2]].copy()
        mask = det.mask[box[1] : box[3], box[0] : box[2]].copy()
    return Crop(frame.index, frame.stamp_ns, box, float(det.confidence), view, image, mask, det.label)


def extract_local_objects(
    frame: PosedFrame,
    detections: list[Detection],
    config: LocalExtractionConfig,
    sample: SampleConfig,
    skipped: Counter | None = None,
) -> list[LocalObject]:
    """Lift a frame's segments to map-frame local objects; segments left with too few points are skipped.

    `Crop.box_xyxy` is the cropped region: the detection box grown by `crop_padding_px` and
    clamped to the image. `Crop.view_direction` points from the camera centre to the object's
    centroid (mean of its points), in the map frame. `skipped` counts the segments left out, by reason.
    """
    skipped = skipped if skipped is not None else Counter()
    height, width = frame.depth_m.shape
    if frame.rgb.shape[:2] != (height, width):
        raise ValueError(f"frame {frame.index}: rgb is {frame.rgb.shape[:2]} but depth is {(height, width)}")
    depth = np.asarray(frame.depth_m, dtype=np.float64)
    valid_depth = np.isfinite(depth) & (depth >= config.min_depth_m) & (depth <= config.max_depth_m)
    result: list[LocalObject] = []
    for index, det in enumerate(detections):
        if det.mask.shape != (height, width):
            raise ValueError(f"frame {frame.index}, detection {index}: mask is {det.mask.shape}, image is {(height, width)}")
        if det.embedding is None:
            raise ValueError(f"frame {frame.index}, detection {index} has no embedding (run an Embedder first)")
        embedding = np.asarray(det.embedding, dtype=np.float32)
        norm = float(np.linalg.norm(embedding))
        if not np.isfinite(norm) or norm == 0.0:
            raise ValueError(f"frame {frame.index}, detection {index}: embedding norm is {norm}")
        x0, y0, x1, y1 = (int(v) for v in det.box_xyxy)
        # Work inside the box (plus the erosion margin): masks are small next to the frame.
        m = config.mask_erosion_px + 1
        bx0, by0, bx1, by1 = max(0, x0 - m), max(0, y0 - m), min(width, x1 + m), min(height, y1 + m)
        window = _erode(np.asarray(det.mask[by0:by1, bx0:bx1], dtype=bool), config.mask_erosion_px)
        window &= valid_depth[by0:by1, bx0:bx1]
        vs, us = np.nonzero(window)
        if len(us) < max(config.min_points, 1):
            skipped["segment with too few pixels of usable depth"] += 1
            continue
        if config.max_mask_pixels and len(us) > config.max_mask_pixels:
            step = int(np.ceil(np.sqrt(len(us) / config.max_mask_pixels)))
            on_grid = (vs % step == 0) & (us % step == 0)
            vs, us = vs[on_grid], us[on_grid]
        us, vs = us + bx0, vs + by0
        points = frame.T_map_camera.apply(frame.intrinsics.backproject(us, vs, depth[vs, us]))
        colors = frame.rgb[vs, us].astype(np.float32) / 255.0
        voxel = _robust_voxel(points, sample)
        keep = inlier_mask(points, voxel, config)
        points, colors = points[keep], colors[keep]
        if len(points) < max(config.min_points, 1):
            skipped["segment with too few points after outlier removal"] += 1
            continue
        points, colors, _ = downsample(points, colors, sample)
        if len(points) < max(config.min_points, 1):
            skipped["segment with too few points after downsampling"] += 1
            continue
        points, colors = cap_points(points, colors, config.max_points, draw_seed(config.seed, frame.index, index))
        crop = _crop(frame, det, points.mean(axis=0), config)
        result.append(
            LocalObject(points, colors, embedding / norm, crop, SegmentRef(int(frame.stamp_ns), index), label=det.label)
        )
    return result
