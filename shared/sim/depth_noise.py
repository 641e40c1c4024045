"""A RealSense D435-like depth error model, applied to a rendered noiseless z-depth image.

What it models, in the order it is applied:

1. Occlusion shadow: the D435 matches its left imager against a right imager `baseline_m`
   further along +x. Background just left of a foreground object is seen by the reference
   imager but hidden from the right one, so it has no depth. Here the rendered camera stands
   in for the reference imager (the colour/depth alignment offset is ignored).
2. Holes at depth edges: stereo matching fails where the correlation window straddles a depth
   discontinuity; pixels within `edge_band_px` of a relative jump above `edge_threshold` are
   invalid.
3. Range noise: Gaussian subpixel disparity error, so the depth RMS error grows with the square
   of the distance: sigma(z) = z^2 * subpixel_rms_px / (stereo_focal_px * baseline_m).
4. Range limits: measured depth outside [min_range_m, max_range_m] is invalid.
5. Random dropout of a small fraction of the remaining pixels.
6. Quantisation to uint16 millimetres, 0 = invalid (what the D435 driver publishes).

It does not model spatially correlated noise, the IR projector pattern, multipath or
reflective/transparent surfaces, temporal filtering, or the "flying pixels" a real D435 smears
across edges (they are removed here instead, as the driver's filters mostly do).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from shared.errors import ConfigError

UINT16_MAX_MM = 65535
"""Largest depth a uint16 millimetre image can hold; farther depth is written as invalid (0)."""

_GAUSSIAN_TABLE: np.ndarray | None = None
_LOOKUP_CHUNK = 1 << 16


def standard_normal_fast(
    rng: np.random.Generator, shape: tuple[int, ...], out: np.ndarray | None = None
) -> np.ndarray:
    """float32 standard normal samples by inverse-CDF lookup of 16-bit uniform integers.

    About 3x faster than `Generator.standard_normal` for image-sized draws (it dominates the
    render time otherwise). The table holds the 65536 mid-quantiles, so samples are truncated
    at +-4.3 sigma, which loses about 0.002% of the variance; plenty for sensor noise.
    `out` (float32, C-contiguous, of `shape`) receives the samples when given.
    """
    global _GAUSSIAN_TABLE
    if _GAUSSIAN_TABLE is None:
        from scipy.special import ndtri

        levels = 1 << 16
        _GAUSSIAN_TABLE = ndtri((np.arange(levels, dtype=np.float64) + 0.5) / levels).astype(np.float32)
    codes = rng.integers(0, 1 << 16, size=shape, dtype=np.uint16).reshape(-1)
    if out is None:
        out = np.empty(shape, dtype=np.float32)
    elif out.shape != tuple(shape) or out.dtype != np.float32 or not out.flags.c_contiguous:
        raise ValueError(f"out must be a C-contiguous float32 array of shape {tuple(shape)}, got {out.shape} {out.dtype}")
    flat = out.reshape(-1)
    # In chunks: numpy converts the indices to intp first, and a chunk's copy stays in cache.
    for start in range(0, codes.size, _LOOKUP_CHUNK):
        stop = start + _LOOKUP_CHUNK
        np.take(_GAUSSIAN_TABLE, codes[start:stop], out=flat[start:stop], mode="clip")
    return out


@dataclass
class DepthNoiseConfig:
    """A D435-like depth error model at 640x480 (defaults from the D435 datasheet figures)."""

    enabled: bool = True
    """False: depth_mm is the noiseless depth rounded to millimetres (for tests)."""
    subpixel_rms_px: float = 0.08
    """RMS disparity matching error in pixels (D435 datasheet: about 0.08 at 640x480)."""
    stereo_focal_px: float = 385.0
    """Focal length of the D435 infrared imagers at 640x480, pixels (not the colour camera's)."""
    baseline_m: float = 0.050
    """Distance between the two infrared imagers, metres (D435: 50 mm)."""
    min_range_m: float = 0.28
    """Closest measurable depth, metres (D435 minimum Z at 640x480); nearer is invalid."""
    max_range_m: float = 10.0
    """Farthest depth reported, metres; farther is invalid."""
    edge_threshold: float = 0.05
    """Relative jump |z1 - z2| / min(z1, z2) between neighbouring pixels that counts as a depth
    edge. 0.05 stays clear of a floor seen at grazing angles (about 1.5% per pixel at 10 m)."""
    edge_band_px: int = 2
    """Invalid band on each side of a depth edge, pixels (0 disables edge holes)."""
    occlusion_shadow: bool = True
    """Invalidate background left of foreground objects that the right imager cannot see."""
    dropout_fraction: float = 0.002
    """Fraction of otherwise valid pixels randomly set invalid."""

    def __post_init__(self) -> None:
        for name in ("subpixel_rms_px", "stereo_focal_px", "baseline_m", "min_range_m", "max_range_m"):
            value = getattr(self, name)
            if not value > 0:
                raise ConfigError(f"DepthNoiseConfig.{name} must be > 0, got {value!r}")
        if not self.max_range_m > self.min_range_m:
            raise ConfigError(
                f"DepthNoiseConfig.max_range_m ({self.max_range_m}) must exceed min_range_m ({self.min_range_m})"
            )
        if not self.edge_threshold > 0:
            raise ConfigError(f"DepthNoiseConfig.edge_threshold must be > 0, got {self.edge_threshold!r}")
        if int(self.edge_band_px) != self.edge_band_px or self.edge_band_px < 0:
            raise ConfigError(f"DepthNoiseConfig.edge_band_px must be an integer >= 0, got {self.edge_band_px!r}")
        if not 0.0 <= self.dropout_fraction < 1.0:
            raise ConfigError(f"DepthNoiseConfig.dropout_fraction must be in [0, 1), got {self.dropout_fraction!r}")

    def depth_rms_m(self, depth_m: np.ndarray | float) -> np.ndarray | float:
        """Depth RMS error in metres at z-depth `depth_m`: z^2 * subpixel / (focal * baseline)."""
        return np.square(depth_m) * self.subpixel_rms_px / (self.stereo_focal_px * self.baseline_m)


def quantize_mm(depth_m: np.ndarray) -> np.ndarray:
    """Metres to uint16 millimetres, rounded; 0 stays 0 and depth beyond 65.535 m becomes 0."""
    mm = np.multiply(np.asarray(depth_m), 1000.0, dtype=np.float64)
    np.rint(mm, out=mm)
    mm[~(mm <= UINT16_MAX_MM)] = 0  # also catches NaN
    return mm.astype(np.uint16)


def depth_edge_mask(depth_m: np.ndarray, threshold: float, band_px: int) -> np.ndarray:
    """Pixels within `band_px` of a neighbour-to-neighbour relative depth jump above `threshold`.

    A pixel with no depth (0) next to one with depth counts as an edge: rays that miss the
    scene see "infinitely far" background.
    """
    z = np.asarray(depth_m, dtype=np.float32)
    edge = np.zeros(z.shape, dtype=np.uint8)
    if band_px <= 0:
        return edge.view(bool)
    # cv2.compare writes 255 for true, hence the conversion to bool at the end.
    for a, b, near_a, near_b in (
        (z[:, :-1], z[:, 1:], edge[:, :-1], edge[:, 1:]),
        (z[:-1, :], z[1:, :], edge[:-1, :], edge[1:, :]),
    ):
        jump = cv2.compare(cv2.absdiff(a, b), cv2.multiply(cv2.min(a, b), float(threshold)), cv2.CMP_GT)
        near_a |= jump
        near_b |= jump
    # The jump already marks one pixel on each side; grow it to band_px per side (a square
    # dilation; outside the image counts as no edge).
    if band_px > 1:
        size = 2 * band_px - 1
        edge = cv2.dilate(edge, cv2.getStructuringElement(cv2.MORPH_RECT, (size, size)))
    return edge.astype(bool)


def occlusion_shadow_mask(depth_m: np.ndarray, focal_px: float, baseline_m: float) -> np.ndarray:
    """Pixels whose surface point the right imager (`baseline_m` along +x) cannot see.

    In a rectified pair the point at column u with disparity d(u) = focal * baseline / z lands
    at column s(u) = u - d(u) in the right image. It is hidden there when some pixel further
    right lands at or left of s(u): that pixel is nearer and covers it. One reverse running
    minimum per row finds them all.
    """
    z = np.asarray(depth_m, dtype=np.float32)
    height, width = z.shape
    surface = z > 0
    right_column = np.zeros((height, width), dtype=np.float32)
    np.divide(np.float32(focal_px * baseline_m), z, out=right_column, where=surface)
    np.subtract(np.arange(width, dtype=np.float32), right_column, out=right_column)
    # Minimum over the pixels strictly to the right of each pixel (none for the last column).
    nearest_right = np.minimum.accumulate(right_column[:, :0:-1], axis=1)[:, ::-1]
    # The margin keeps surfaces seen almost edge-on by the right imager from flickering.
    hidden = np.zeros((height, width), dtype=bool)
    np.less(nearest_right, right_column[:, :-1] - np.float32(1e-3), out=hidden[:, :-1])
    hidden &= surface
    return hidden


def apply_depth_noise(
    depth_m: np.ndarray,
    config: DepthNoiseConfig,
    image_focal_px: float,
    rng: np.random.Generator | None,
) -> np.ndarray:
    """Noisy uint16 millimetre depth from a noiseless z-depth image (0 = no surface).

    `image_focal_px` is the focal length of the image `depth_m` was rendered with; it sizes the
    occlusion shadow in that image's pixels. With `rng` None or `config.enabled` False the
    result is the noiseless depth rounded to millimetres. The random draws are always the same
    full-image arrays in the same order, so one rng state gives one result.
    """
    z = np.asarray(depth_m, dtype=np.float32)
    if z.ndim != 2:
        raise ValueError(f"depth_m must be an H x W image, got shape {z.shape}")
    if rng is None or not config.enabled:
        return quantize_mm(z)

    invalid = depth_edge_mask(z, config.edge_threshold, int(config.edge_band_px))
    if config.occlusion_shadow:
        invalid |= occlusion_shadow_mask(z, image_focal_px, config.baseline_m)

    # Gaussian error on the disparity, the quantity stereo matching actually measures.
    focal_baseline = np.float32(config.stereo_focal_px * config.baseline_m)
    error = standard_normal_fast(rng, z.shape)
    error *= np.float32(config.subpixel_rms_px)
    invalid |= rng.random(z.shape, dtype=np.float32) < config.dropout_fraction
    with np.errstate(divide="ignore", invalid="ignore"):
        disparity = np.divide(focal_baseline, z)
        disparity += error
        noisy = np.divide(focal_baseline, disparity, out=disparity)
    # The range check also rejects every non-positive disparity (negative or infinite depth)
    # and z = 0 (no surface: infinite disparity, depth 0).
    invalid |= ~((noisy >= config.min_range_m) & (noisy <= config.max_range_m))
    np.copyto(noisy, np.float32(0.0), where=invalid)
    return quantize_mm(noisy)
