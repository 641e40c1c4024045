"""Which way is up in a dataset's world frame, and the rotation that makes it the map's +z.

The backend's map frame is z up: the re-shot's S_horiz and the geometric relation rules read
gravity as -z. Public datasets keep their own world frames. 7-Scenes' is the first camera's
(KinectFusion), so y points roughly down, tilted by however that camera was pitched; TUM's is
the motion-capture room's; Replica's and ScanNet's are their meshes'. A converter therefore
rotates every pose by one rotation R (`UpAlignment.T_map_dataset`) chosen by `ConvertConfig.up`:

- "auto" (default) estimates up from the camera trajectory and refines it with the largest
  level plane in the depth, below;
- "trajectory" uses the trajectory's estimate alone;
- "keep" writes the dataset's frame as it is (for data already z up);
- "+x", "-x", "+y", "-y", "+z", "-z" names the dataset axis that points up.

R is the smallest rotation taking that up direction onto +z, so headings change as little as
they can. Translations are rotated with it; the map origin stays the dataset's origin.

How "auto" estimates up. Handheld and robot-mounted cameras are held with little roll, so each
camera's x axis (image right) is nearly horizontal whatever its pitch (pitch turns about x).
Up is then the direction most nearly perpendicular to all of them: the eigenvector of the
smallest eigenvalue of the mean of x x^T, signed to agree with the cameras' mean image-up
direction (-y). That needs the camera to have turned: with every x axis along one direction
there is a whole plane of perpendiculars. When the middle eigenvalue is below
`MIN_TURN_EIGENVALUE`, or not `MIN_EIGENVALUE_RATIO` times the smallest, the estimate falls back
to the mean image-up with its component along the common x axis removed; that keeps the
trajectory's mean pitch as an error, and the note says so.

A camera held with a steady roll tilts that estimate by the roll. "auto" then fits planes
(seeded RANSAC, backend/geometry.py) to depth points of a sample of frames and takes the normal of the largest plane
within `PLANE_SEARCH_DEG` of the trajectory's up (indoors: a floor, a worktop, a table top),
provided it holds at least `MIN_PLANE_SHARE` of the points; otherwise the trajectory's estimate
stands. Measured on the 200 frames of 7-Scenes redkitchen: the trajectory's estimate lies 5
degrees from the normals of the two largest horizontal planes, the mean image-up alone 22 to 26
degrees (the camera looks down by about 23 degrees).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from backend.geometry import largest_level_plane
from shared.se3 import Pose
from shared.errors import ConfigError, InputError

UP_CHOICES = ("auto", "trajectory", "keep", "+x", "-x", "+y", "-y", "+z", "-z")
"""Values of `ConvertConfig.up`."""
MIN_TURN_EIGENVALUE = 0.01
"""Middle eigenvalue of mean(x x^T) below which the camera counts as never having turned
(its x axes stay within about 8 degrees of one direction)."""
MIN_EIGENVALUE_RATIO = 4.0
"""The middle eigenvalue must be this many times the smallest for the smallest's eigenvector
to be a well-defined up (rolled cameras spread the x axes into a cone instead)."""
PLANE_SEARCH_DEG = 15.0
"""A plane refines the trajectory's up only if its normal is within this angle of it."""
MIN_PLANE_SHARE = 0.05
"""... and it holds at least this share of the sampled depth points."""
PLANE_DISTANCE_M = 0.02
"""RANSAC inlier distance of the plane fit, metres."""
MAX_PLANES = 8
"""Planes peeled off the sampled points, largest first, before giving up on a level one."""
_AXES = {"x": 0, "y": 1, "z": 2}


@dataclass(frozen=True)
class UpAlignment:
    """The dataset's up direction and the rotation that writes it as the map's +z."""

    up_in_dataset: np.ndarray
    """Unit vector: up, in the dataset's world frame."""
    T_map_dataset: Pose
    """Rotation only (zero translation): dataset world frame -> the capture's map frame."""
    method: str
    """How up was found: "keep", "axis", "trajectory", "trajectory, no turn", or either of the
    last two followed by ", level plane" when a plane refined it."""

    @property
    def angle_deg(self) -> float:
        """How far the dataset frame is rotated, degrees."""
        return float(np.degrees(self.T_map_dataset.rotation.magnitude()))

    def note(self) -> str:
        up = ", ".join(f"{v:+.3f}" for v in self.up_in_dataset)
        text = f"map frame: up in the dataset's frame is ({up}) ({self.method}), rotated by {self.angle_deg:.1f} deg onto +z"
        if self.method == "trajectory, no turn":
            text += "; the camera never turned, so its mean pitch is left in the estimate (pass --up=AXIS if it is known)"
        return text


def rotation_onto_z(up: np.ndarray) -> Rotation:
    """The smallest rotation taking the unit vector `up` onto +z."""
    u = np.asarray(up, dtype=float) / np.linalg.norm(up)
    z = np.array([0.0, 0.0, 1.0])
    axis = np.cross(u, z)
    sin, cos = float(np.linalg.norm(axis)), float(u @ z)
    if sin < 1e-12:
        # Already +z, or exactly -z: then any half turn about a horizontal axis will do.
        return Rotation.identity() if cos > 0 else Rotation.from_rotvec([np.pi, 0.0, 0.0])
    return Rotation.from_rotvec(axis / sin * np.arctan2(sin, cos))


def estimate_up(rotations: Sequence[Rotation]) -> tuple[np.ndarray, str]:
    """Up in the world frame from camera orientations (optical frame: x right, y down, z ahead)."""
    if len(rotations) == 0:
        raise ValueError("estimating up needs at least one camera pose")
    matrices = np.stack([r.as_matrix() for r in rotations])
    x_axes, image_up = matrices[:, :, 0], -matrices[:, :, 1]
    mean_up = image_up.mean(axis=0)
    eigenvalues, eigenvectors = np.linalg.eigh(x_axes.T @ x_axes / len(x_axes))  # ascending
    turned = eigenvalues[1] >= MIN_TURN_EIGENVALUE and eigenvalues[1] >= MIN_EIGENVALUE_RATIO * eigenvalues[0]
    if turned:
        up, method = eigenvectors[:, 0], "trajectory"
    else:
        along = eigenvectors[:, 2]
        up, method = mean_up - (mean_up @ along) * along, "trajectory, no turn"
        if np.linalg.norm(up) < 1e-9:
            raise InputError("cannot tell up from the camera trajectory (image-up lies along the cameras' x axes); "
                             "pass an axis with --up")
    up = up / np.linalg.norm(up)
    return (up if up @ mean_up >= 0 else -up), method


def level_plane_normal(points: np.ndarray, up: np.ndarray) -> np.ndarray | None:
    """The normal (signed like `up`) of the largest plane in `points` (world frame, N x 3) within
    PLANE_SEARCH_DEG of `up` and holding MIN_PLANE_SHARE of them, or None."""
    plane = largest_level_plane(points, up, PLANE_DISTANCE_M, PLANE_SEARCH_DEG, MAX_PLANES, 1000,
                                min_inliers=MIN_PLANE_SHARE * len(points))
    if plane is None:
        return None
    # RANSAC's normal comes from three points; a least-squares fit to all inliers is steadier.
    fitted = np.linalg.svd(plane.inliers - plane.inliers.mean(axis=0), full_matrices=False)[2][2]
    return fitted if fitted @ up >= 0 else -fitted


def align_up(choice: str, rotations: Sequence[Rotation],
             sample_points: Callable[[], np.ndarray] | None = None) -> UpAlignment:
    """The alignment `ConvertConfig.up = choice` asks for, given the dataset's camera orientations.
    `sample_points` gives world-frame depth points for "auto"'s plane refinement (None: no refinement)."""
    if choice not in UP_CHOICES:
        raise ConfigError(f"up must be one of {', '.join(UP_CHOICES)}, got {choice!r}")
    if choice == "keep":
        return UpAlignment(np.array([0.0, 0.0, 1.0]), Pose.identity(), "keep")
    if choice in ("auto", "trajectory"):
        up, method = estimate_up(rotations)
        if choice == "auto" and sample_points is not None:
            normal = level_plane_normal(sample_points(), up)
            if normal is not None:
                up, method = normal, method + ", level plane"
    else:
        up = np.zeros(3)
        up[_AXES[choice[1]]] = 1.0 if choice[0] == "+" else -1.0
        method = "axis"
    return UpAlignment(up, Pose(rotation_onto_z(up)), method)
