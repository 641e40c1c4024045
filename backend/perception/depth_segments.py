"""The embedded default segmenter ("yolox+depth"): detector boxes refined to masks with depth,
plus class-agnostic RGB-D segments for what the detector misses.

Both halves work on the same edge map. A pixel is an edge when its depth is missing, when its
depth jumps against a neighbour (a discontinuity larger than `edge_abs_m + edge_rel * z`), when
its surface normal turns against a neighbour's by more than `normal_edge_deg`, or (RGB-D segments
only) when its colour changes by more than `color_edge_lab` in CIE Lab. Regions are the connected
components of the non-edge pixels.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field, replace
from typing import ClassVar, Optional, Protocol

import cv2
import numpy as np

from backend.geometry import robust_longest_side
from backend.ingest.posed_frame import PosedFrame
from backend.models import ModelsConfig
from backend.perception.base import Detection, Segmenter
from backend.perception.mask_overlaps import SupporterSurfaceConfig, make_masks_exclusive, return_supporter_surfaces
from backend.perception.support_plane import SupportPlaneConfig, cut_support_plane
from backend.perception.yolox import BoxDetection, YoloxConfig
from shared.camera import CameraIntrinsics
from shared.errors import ConfigError


@dataclass
class EdgeConfig:
    """When two neighbouring pixels belong to different surfaces."""

    edge_abs_m: float = 0.02
    """Constant part of the depth-jump threshold, metres."""
    edge_rel: float = 0.04
    """Depth-proportional part of the depth-jump threshold (Kinect/D435 noise grows with z)."""
    normal_edge_deg: float = 35.0
    """A crease is where the surface normal turns by more than this, degrees; 0 disables."""
    smoothing_px: int = 15
    """Side of the box filter that averages depth before normals are estimated, pixels (1: off)."""
    normal_baseline_px: int = 6
    """Tangents for the normals are taken this many pixels to either side of a pixel."""

    def __post_init__(self) -> None:
        if self.smoothing_px < 1 or self.normal_baseline_px < 1:
            raise ConfigError(
                f"smoothing_px and normal_baseline_px must be >= 1, got {self.smoothing_px}, {self.normal_baseline_px}"
            )
        if self.edge_abs_m < 0 or self.edge_rel < 0:
            raise ConfigError(f"edge thresholds must be >= 0, got edge_abs_m={self.edge_abs_m}, edge_rel={self.edge_rel}")


@dataclass
class DepthRefineConfig:
    """Turning a detector box into a mask: the depth-coherent region seeded at the box centre."""

    center_fraction: float = 0.3
    """Side of the central window (fraction of the box side) whose depths seed the region."""
    depth_bin_m: float = 0.05
    """Histogram bin width for the dominant depth mode in the central window, metres."""
    near_mode_ratio: float = 0.5
    """A nearer depth mode with at least this fraction of the largest mode's count wins (see dominant_depth_mode)."""
    band_factor: float = 1.5
    """Keep pixels within band_factor x (the box's metric width/height, larger) of the seed depth."""
    min_band_m: float = 0.15
    """Smallest depth band kept around the seed depth, metres."""
    min_mask_fraction: float = 0.05
    """A refined mask covering less than this fraction of its box is dropped."""
    color_edge_lab: float = 30.0
    """Colour edges (Lab distance, see RgbdSegmentConfig) also bound the mask, e.g. a mug on a table; 0 disables."""
    edges: EdgeConfig = field(default_factory=EdgeConfig)
    """Surface-edge thresholds."""
    support: SupportPlaneConfig = field(default_factory=SupportPlaneConfig)
    """Cutting the surface a small object stands on out of its mask (see `cut_support_plane`)."""


@dataclass
class RgbdSegmentConfig:
    """Class-agnostic segments: smooth, colour-coherent connected regions not claimed by the detector."""

    min_area_px: int = 600
    """Regions with fewer pixels are dropped."""
    color_edge_lab: float = 30.0
    """Lab distance between neighbouring pixels (after a 5x5 Gaussian) that makes a colour edge; 0 disables."""
    confidence: float = 0.5
    """Confidence given to every RGB-D segment (it has no detector score)."""
    max_segments: int = 40
    """Keep at most this many segments per frame, largest first."""
    max_extent_m: float = 2.0
    """Drop a segment whose depth points span more than this, metres (longest side of their 2nd-98th
    percentile box; 0 = keep all). Such a region is a floor, a wall, or surfaces the edges did not
    separate (on the 7-Scenes kitchen's frame 0: floor, chair legs and a cabinet, 2.1 x 2.1 x 1.15 m);
    no CPU captioner names it, and fused it absorbs whatever it touches."""
    edges: EdgeConfig = field(default_factory=EdgeConfig)
    """Surface-edge thresholds."""


class BoxDetector(Protocol):
    def detect(self, rgb: np.ndarray) -> list[BoxDetection]: ...


def depth_edges(depth_m: np.ndarray, config: EdgeConfig, intrinsics=None) -> np.ndarray:
    """H x W bool: True where a pixel is missing depth or borders another surface."""
    z = np.asarray(depth_m, dtype=np.float32)
    valid = z > 0
    edges = ~valid
    for axis in (0, 1):
        diff = np.abs(np.diff(z, axis=axis))
        near = np.minimum(np.delete(z, -1, axis=axis), np.delete(z, 0, axis=axis))
        jump = diff > config.edge_abs_m + config.edge_rel * near
        pad = [(0, 0), (0, 0)]
        pad[axis] = (1, 0)
        edges |= np.pad(jump, pad)
        pad[axis] = (0, 1)
        edges |= np.pad(jump, pad)
    if config.normal_edge_deg > 0 and intrinsics is not None:
        edges |= normal_edges(z, edges, config, intrinsics)
    return edges


def surface_normals(depth_m: np.ndarray, config: EdgeConfig, intrinsics) -> np.ndarray:
    """H x W x 3 unit normals in the camera frame (zeros where undefined).

    Consumer depth is quantised (a Kinect at 2.5 m steps by about 1 cm), so per-pixel gradients
    are noise: depth is first averaged over a smoothing_px window (holes excluded) and the
    tangents are central differences `normal_baseline_px` pixels to either side.
    """
    z = np.asarray(depth_m, dtype=np.float32)
    valid = (z > 0).astype(np.float32)
    k = config.smoothing_px
    if k > 1:
        weight = cv2.blur(valid, (k, k))
        z = np.where(weight > 0, cv2.blur(z * valid, (k, k)) / np.maximum(weight, 1e-6), 0.0).astype(np.float32)
    h, w = z.shape
    u, v = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    points = np.stack([(u - intrinsics.cx) / intrinsics.fx * z, (v - intrinsics.cy) / intrinsics.fy * z, z], axis=-1)
    b = config.normal_baseline_px
    # Edge padding makes the differences one-sided (shorter) at the image border, not zero.
    padded = np.pad(points, ((b, b), (b, b), (0, 0)), mode="edge")
    du = padded[b:-b, 2 * b :] - padded[b:-b, : -2 * b]
    dv = padded[2 * b :, b:-b] - padded[: -2 * b, b:-b]
    normals = np.cross(du, dv)
    norm = np.linalg.norm(normals, axis=-1, keepdims=True)
    return np.where(norm > 1e-12, normals / np.maximum(norm, 1e-12), 0.0).astype(np.float32)


def normal_edges(z: np.ndarray, jumps: np.ndarray, config: EdgeConfig, intrinsics) -> np.ndarray:
    """Creases: pixels whose normals `reach` px to either side differ by more than normal_edge_deg.

    reach = smoothing_px // 2 + normal_baseline_px is how far the smoothing spreads a crease, so
    the two compared normals are each computed from one side only. Near holes and depth jumps
    (`jumps`, already edges) the normals mix surfaces and are not compared.
    """
    r = config.smoothing_px // 2 + config.normal_baseline_px
    normals = surface_normals(z, config, intrinsics)
    # A normal is trusted when its whole support (r px around it) is one surface.
    corrupt = cv2.dilate(jumps.astype(np.uint8), np.ones((2 * r + 1, 2 * r + 1), np.uint8)).astype(bool)
    trusted = (np.linalg.norm(normals, axis=-1) > 0.5) & ~corrupt
    cos_limit = np.cos(np.deg2rad(config.normal_edge_deg))
    edges = np.zeros(z.shape, dtype=bool)
    if min(z.shape) <= 2 * r:
        return edges
    turn_y = ((normals[: -2 * r] * normals[2 * r :]).sum(axis=-1) < cos_limit) & trusted[: -2 * r] & trusted[2 * r :]
    turn_x = ((normals[:, : -2 * r] * normals[:, 2 * r :]).sum(axis=-1) < cos_limit) & trusted[:, : -2 * r] & trusted[:, 2 * r :]
    edges[r:-r] |= turn_y
    edges[:, r:-r] |= turn_x
    return edges


def color_edges(rgb: np.ndarray, threshold_lab: float) -> np.ndarray:
    lab = cv2.cvtColor(cv2.GaussianBlur(rgb, (5, 5), 0), cv2.COLOR_RGB2LAB).astype(np.float32)
    # OpenCV's 8-bit Lab scales L by 255/100; undo it so the threshold is in Lab units.
    lab[..., 0] *= 100.0 / 255.0
    edges = np.zeros(rgb.shape[:2], dtype=bool)
    dy = np.linalg.norm(np.diff(lab, axis=0), axis=-1) > threshold_lab
    dx = np.linalg.norm(np.diff(lab, axis=1), axis=-1) > threshold_lab
    edges[:-1] |= dy
    edges[:, :-1] |= dx
    return edges


def mask_box(mask: np.ndarray) -> tuple[int, int, int, int]:
    """Tight (x0, y0, x1, y1) box of a non-empty mask, x1/y1 exclusive."""
    ys, xs = np.nonzero(mask)
    return int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1


def refine_box(
    depth_m: np.ndarray,
    edges: np.ndarray,
    box_xyxy: tuple[float, float, float, float],
    intrinsics: CameraIntrinsics,
    config: DepthRefineConfig,
    up: Optional[np.ndarray] = None,
) -> Optional[np.ndarray]:
    """The mask of the object in a detector box, or None when depth cannot isolate it.

    Seeds are the central-window pixels whose depth falls in the window's dominant depth bin;
    the mask is the edge-free connected component (inside the box) holding most seeds, cut to a
    depth band around the seed depth sized by the box's metric extent; for a small object, the
    plane it stands on is then cut out (`cut_support_plane`) when `up`, the map's up direction
    in the camera frame, is given.
    """
    h, w = depth_m.shape
    x0, y0 = max(int(np.floor(box_xyxy[0])), 0), max(int(np.floor(box_xyxy[1])), 0)
    x1, y1 = min(int(np.ceil(box_xyxy[2])), w), min(int(np.ceil(box_xyxy[3])), h)
    if x1 - x0 < 2 or y1 - y0 < 2:
        return None
    z = depth_m[y0:y1, x0:x1]
    bh, bw = z.shape
    cy0, cy1 = _central(bh, config.center_fraction)
    cx0, cx1 = _central(bw, config.center_fraction)
    centre = z[cy0:cy1, cx0:cx1]
    seeds_z = centre[centre > 0]
    if seeds_z.size == 0:
        return None
    mode_lo, mode_hi = dominant_depth_mode(seeds_z, config.depth_bin_m, config.near_mode_ratio)
    seed_depth = float(np.median(seeds_z[(seeds_z >= mode_lo) & (seeds_z < mode_hi)]))
    metric_extent = max(bw, bh) * seed_depth / intrinsics.fx
    band = max(config.min_band_m, config.band_factor * metric_extent)
    inside = (~edges[y0:y1, x0:x1]) & (np.abs(z - seed_depth) <= band)
    n, labels = cv2.connectedComponents(inside.astype(np.uint8), connectivity=4)
    seed_mask = np.zeros_like(inside)
    seed_mask[cy0:cy1, cx0:cx1] = (centre >= mode_lo) & (centre < mode_hi)
    seed_labels = labels[seed_mask & inside]
    if n <= 1 or seed_labels.size == 0:
        return None
    best = np.bincount(seed_labels, minlength=n)[1:].argmax() + 1
    component = labels == best
    if up is not None and config.support.enabled and metric_extent <= config.support.max_extent_m:
        box_intrinsics = replace(intrinsics, cx=intrinsics.cx - x0, cy=intrinsics.cy - y0)
        component = cut_support_plane(z, component, seed_mask & component, box_intrinsics, up, config.support)
    if component.sum() < config.min_mask_fraction * bw * bh:
        return None
    mask = np.zeros((h, w), dtype=bool)
    mask[y0:y1, x0:x1] = component
    return mask


def dominant_depth_mode(depths: np.ndarray, bin_m: float, near_ratio: float) -> tuple[float, float]:
    """The depth interval [lo, hi) of the mode that seeds a box's mask.

    Counts are pooled over three neighbouring bins so a surface straddling a bin edge counts
    once. Of the windows holding at least near_ratio x the largest count, the nearest wins: a
    detected object stands in front of what shows through it (a chair's slats, a mug's handle).
    """
    bins = np.floor(depths / bin_m).astype(np.int64)
    first = bins.min()
    counts = np.bincount(bins - first)
    pooled = np.convolve(counts, np.ones(3, dtype=np.int64), mode="same")
    candidates = np.nonzero(pooled >= near_ratio * pooled.max())[0]
    centre = int(candidates[0])
    return (first + centre - 1) * bin_m, (first + centre + 2) * bin_m


def _central(n: int, fraction: float) -> tuple[int, int]:
    half = max(int(round(n * fraction / 2)), 1)
    mid = n // 2
    return max(mid - half, 0), min(mid + half, n)


def rgbd_segments(
    frame: PosedFrame, claimed: Optional[np.ndarray], config: RgbdSegmentConfig, edges: Optional[np.ndarray] = None,
    skipped: Optional[Counter] = None,
) -> list[Detection]:
    """Class-agnostic smooth regions (walls, floor and unlabelled objects alike), label None.
    `skipped` counts the segments dropped for their extent."""
    if edges is None:
        edges = depth_edges(frame.depth_m, config.edges, frame.intrinsics)
    free = ~edges
    if config.color_edge_lab > 0:
        free &= ~color_edges(frame.rgb, config.color_edge_lab)
    if claimed is not None:
        free &= ~claimed
    n, labels, stats, _ = cv2.connectedComponentsWithStats(free.astype(np.uint8), connectivity=4)
    areas = stats[1:, cv2.CC_STAT_AREA]
    order = [i + 1 for i in np.argsort(-areas, kind="stable") if areas[i] >= config.min_area_px]
    detections = []
    for label in order[: config.max_segments]:
        if config.max_extent_m > 0 and segment_extent(frame, labels == label) > config.max_extent_m:
            if skipped is not None:
                skipped["RGB-D segment wider than max_extent_m"] += 1
            continue
        x, y, bw, bh = (int(v) for v in stats[label, :4])
        detections.append(
            Detection(
                mask=labels == label,
                box_xyxy=(x, y, x + bw, y + bh),
                confidence=config.confidence,
                label=None,
                source="rgbd-segments",
            )
        )
    return detections


def segment_extent(frame: PosedFrame, mask: np.ndarray, max_pixels: int = 4000) -> float:
    """Longest side, metres, of the 2nd-98th percentile box of a mask's depth points (camera
    frame; a regular subset of at most about `max_pixels` pixels); 0.0 without depth."""
    vs, us = np.nonzero(mask & (frame.depth_m > 0))
    if len(vs) < 2:
        return 0.0
    step = max(1, len(vs) // max_pixels)
    vs, us = vs[::step], us[::step]
    return robust_longest_side(frame.intrinsics.backproject(us, vs, frame.depth_m[vs, us]))


@dataclass
class DetectorSegmenterConfig:
    """The embedded default segmenter: YOLOX boxes refined with depth, plus RGB-D segments."""

    kind: ClassVar[str] = "yolox+depth"

    yolox: YoloxConfig = field(default_factory=YoloxConfig)
    """The detector's filtering (its ONNX file: --models.yolox-onnx, backend/models.py)."""
    refine: DepthRefineConfig = field(default_factory=DepthRefineConfig)
    """Box-to-mask refinement."""
    segments: RgbdSegmentConfig = field(default_factory=RgbdSegmentConfig)
    """Class-agnostic segments for what the detector misses."""
    rgbd_segments: bool = False
    """Add the class-agnostic RGB-D segments of what the detector missed (for a captioner that can name
    them, such as an endpoint VLM). Off by default: the CPU captioner names none of them, and on the
    7-Scenes kitchen they made 17 of 29 nodes "unknown", split labelled objects into unnamed pieces
    (1.69 nodes per object against 1.12) and fused into a 2.7 m blob, for the same recall."""
    thin_classes: list[str] = field(default_factory=lambda: ["tv", "laptop", "book", "keyboard", "cell phone", "remote"])
    """Detector classes that are slabs (thin whatever their width): their mask keeps only
    refine.min_band_m around the seed depth, not band_factor x the box's size, so the wall a
    screen hangs on or the table a laptop lies on does not join it."""
    supporter_surfaces: SupporterSurfaceConfig = field(default_factory=SupporterSurfaceConfig)
    """Before masks are made exclusive, a larger mask's level top goes back to it from the smaller
    masks that took some of it (`return_supporter_surfaces`; its plane search: refine.support)."""
    exclusive_masks: bool = True
    """A pixel covered by several refined masks goes to the smallest one (see `make_masks_exclusive`)."""
    min_kept_fraction: float = 0.3
    """With exclusive masks, a mask left with less than this fraction of its pixels is dropped."""

    def build(self, context: "BuildContext") -> "DetectorSegmenter":
        """The segmenter, its YOLOX-Nano file from the registry."""
        return DetectorSegmenter(self, models=context.models)


class DetectorSegmenter(Segmenter):
    """"yolox+depth": YOLOX-Nano boxes, each refined to its depth-coherent region, plus
    class-agnostic RGB-D segments of the pixels no detection claimed (label None)."""

    name = "yolox+depth"

    def __init__(self, config: Optional[DetectorSegmenterConfig] = None, detector: Optional[BoxDetector] = None,
                 models: Optional[ModelsConfig] = None):
        """`models`: where the YOLOX ONNX file is (the build's `models`), for the detector built when none is given."""
        self.config = config or DetectorSegmenterConfig()
        if detector is None:
            from backend.perception.yolox import YoloxDetector

            detector = YoloxDetector(self.config.yolox, models)
        self.detector = detector
        self._thin_refine = replace(self.config.refine, band_factor=0.0)  # for thin_classes
        self._skipped: Counter = Counter()

    def skipped(self) -> Counter:
        """Boxes and segments dropped so far, by reason."""
        return Counter(self._skipped)

    def segment(self, frame: PosedFrame) -> list[Detection]:
        edges = depth_edges(frame.depth_m, self.config.refine.edges, frame.intrinsics)
        box_edges = edges
        if self.config.refine.color_edge_lab > 0:
            box_edges = edges | color_edges(frame.rgb, self.config.refine.color_edge_lab)
        up = frame.T_map_camera.matrix()[:3, :3].T @ np.array([0.0, 0.0, 1.0])  # the map is z up
        refined = []
        for box in self.detector.detect(frame.rgb):
            refine = self._thin_refine if box.label in self.config.thin_classes else self.config.refine
            mask = refine_box(frame.depth_m, box_edges, box.box_xyxy, frame.intrinsics, refine, up)
            if mask is not None:
                refined.append((box, mask))
            else:
                self._skipped["detector box without a depth-coherent mask"] += 1
        if self.config.supporter_surfaces.enabled and len(refined) > 1:
            masks = return_supporter_surfaces([m for _, m in refined], frame.depth_m, frame.intrinsics, up,
                                              self.config.refine.support, self.config.supporter_surfaces)
            refined = [(box, mask) for (box, _), mask in zip(refined, masks)]
        if self.config.exclusive_masks:
            before = len(refined)
            refined = make_masks_exclusive(refined, self.config.min_kept_fraction)
            self._skipped["mask mostly another detection's (exclusive masks)"] += before - len(refined)
        detections = []
        claimed = np.zeros(frame.depth_m.shape, dtype=bool)
        for box, mask in refined:
            claimed |= mask
            detections.append(
                Detection(mask=mask, box_xyxy=mask_box(mask), confidence=box.score, label=box.label, source="yolox+depth")
            )
        if self.config.rgbd_segments:
            same_edges = self.config.segments.edges == self.config.refine.edges
            detections += rgbd_segments(frame, claimed, self.config.segments, edges if same_edges else None,
                                        self._skipped)
        return detections
