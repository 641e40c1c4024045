"""Re-shot: render an object's fused point cloud from its best virtual camera (paper section 3.2).

The passive crops of an object may be occluded or seen from an awkward angle. The fused cloud is
free of both, so we score candidate cameras on a hemisphere around it (`reshot_views`: S_vis,
S_horiz, S_prior and their weighted sum), render the best one by point splatting
(`reshot_render`), and caption that image. The top-k views are also rendered for review, as in
the paper's supplementary figure (set `render_top_k` False to render only the captioned one).

    result = reshoot(obj.points, obj.colors, prior_directions_of(obj.crops), ReshotConfig())
    result.best.rgb, result.best.camera, result.best.to_image_query()

Per-point labels (simulation only) are splatted alongside the colours into an instance image
that a simulated VLM reads; real captures pass none.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from backend.mapping.objects import Crop, MapObject
from backend.types import ImageQuery, RenderedPixels
from backend.semantics.reshot_render import SplatImage, render_points, splat_radius_for
from backend.semantics.reshot_views import (
    GRAVITY,
    ObjectFraming,
    ReshotConfig,
    ViewScores,
    candidate_directions,
    score_views,
    validate_points,
    validate_prior_directions,
)
from shared.camera import CameraIntrinsics
from shared.se3 import Pose

__all__ = [
    "GRAVITY",
    "CandidateView",
    "RenderedView",
    "ReshotConfig",
    "ReshotResult",
    "ViewScores",
    "candidate_directions",
    "prior_directions_of",
    "render_view",
    "reshoot",
    "reshoot_map_object",
    "score_views",
]


@dataclass(frozen=True, eq=False)
class CandidateView:
    """One scored candidate camera."""

    index: int
    """Position in the candidate list (the Fibonacci lattice order)."""
    direction: np.ndarray
    """Unit viewing direction v, camera centre -> object centre, map frame."""
    camera: Pose
    """T_map_camera, optical convention (x right, y down, z forward)."""
    s_vis: float
    """Visible share of the object's points, 0..1."""
    s_horiz: float
    """1 - |v . g|."""
    s_prior: float
    """(1 + v . f) / 2, or 0.5 without a prior."""
    score: float
    """alpha_vis S_vis + alpha_horiz S_horiz + alpha_prior S_prior."""


@dataclass(eq=False)
class RenderedView:
    """A candidate view rendered by point splatting."""

    view: CandidateView
    intrinsics: CameraIntrinsics
    """The re-shot camera's intrinsics (`camera` is `view.camera`)."""
    rgb: np.ndarray
    """H x W x 3 uint8."""
    mask: np.ndarray
    """H x W bool: pixels the object's points cover."""
    depth: np.ndarray
    """H x W float32 metres, 0 where uncovered."""
    point_index: np.ndarray
    """H x W int32: which of the object's points each pixel shows, -1 where uncovered."""
    splat_radius_px: int
    """Disc radius the points were splatted with, pixels."""

    @property
    def camera(self) -> Pose:
        return self.view.camera

    def to_image_query(self, object_id: int | None = None) -> ImageQuery:
        """The re-shot as a captioner sees it; `object_id`, the rendered object's, names where its pixels came from."""
        source = RenderedPixels(object_id, self.point_index) if object_id is not None else None
        return ImageQuery(rgb=self.rgb, source=source, mask=self.mask, kind="reshot")


@dataclass(eq=False)
class ReshotResult:
    """Every candidate's scores, the top-k views best first, and their renders."""

    scores: ViewScores
    """The arrays behind `candidates` (directions, S_vis, S_horiz, S_prior, score, framing)."""
    candidates: list[CandidateView]
    """All candidates, in lattice order."""
    top_views: list[CandidateView]
    """The `top_k_views` best candidates, best first."""
    rendered: list[RenderedView]
    """Renders of `top_views` (all of them, or only the best when `render_top_k` is False), best first."""

    @property
    def best(self) -> RenderedView:
        """The re-shot that is captioned: the render of the highest-scoring view."""
        return self.rendered[0]

    @property
    def framing(self) -> ObjectFraming:
        return self.scores.framing


def prior_directions_of(crops: Sequence[Crop]) -> np.ndarray:
    """M x 3 viewing directions of an object's crops (the prior f is their normalised mean)."""
    if not crops:
        return np.zeros((0, 3))
    return np.stack([np.asarray(crop.view_direction, dtype=float).reshape(3) for crop in crops])


def _validate_colors(colors: np.ndarray, n_points: int) -> np.ndarray:
    array = np.asarray(colors)
    if array.shape != (n_points, 3):
        raise ValueError(f"re-shot colors must be {n_points} x 3 like the points, got shape {array.shape}")
    if not np.issubdtype(array.dtype, np.floating):
        raise ValueError(f"re-shot colors must be floats in 0..1, got dtype {array.dtype}")
    if not np.all(np.isfinite(array)):
        raise ValueError("re-shot colors must be finite")
    low, high = float(array.min()), float(array.max())
    if low < -1e-6 or high > 1.0 + 1e-6:
        raise ValueError(f"re-shot colors must lie in 0..1, got values in [{low:.3g}, {high:.3g}]")
    return array


def _candidates(scores: ViewScores) -> list[CandidateView]:
    rotations = Rotation.from_matrix(scores.rotations)  # one conversion for all candidates
    positions = scores.framing.center - scores.framing.distance_m * scores.directions
    return [
        CandidateView(
            index=index,
            direction=scores.directions[index].copy(),
            camera=Pose(rotations[index], positions[index]),
            s_vis=float(scores.s_vis[index]),
            s_horiz=float(scores.s_horiz[index]),
            s_prior=float(scores.s_prior[index]),
            score=float(scores.score[index]),
        )
        for index in range(len(scores.directions))
    ]


def object_splat_radius(points: np.ndarray, framing: ObjectFraming, config: ReshotConfig) -> int:
    """The splat radius, pixels, for this object in any candidate view (all sit at the same distance)."""
    return splat_radius_for(
        points,
        framing.distance_m,
        config.intrinsics().fx,
        config.splat_radius_px,
        config.max_splat_radius_px,
        config.splat_spacing_scale,
    )


def render_view(
    points: np.ndarray,
    colors: np.ndarray,
    view: CandidateView,
    framing: ObjectFraming,
    config: ReshotConfig,
    splat_radius_px: int | None = None,
) -> RenderedView:
    """Splat the object's points into one candidate camera (inputs as validated by `reshoot`).

    splat_radius_px: None estimates it from the cloud (`object_splat_radius`).
    """
    intrinsics = config.intrinsics()
    radius = object_splat_radius(points, framing, config) if splat_radius_px is None else splat_radius_px
    image: SplatImage = render_points(
        points, colors, view.camera, intrinsics, radius, tuple(int(c) for c in config.background_rgb)
    )
    return RenderedView(
        view=view,
        intrinsics=intrinsics,
        rgb=image.rgb,
        mask=image.mask,
        depth=image.depth,
        point_index=image.point_index,
        splat_radius_px=image.splat_radius_px,
    )


def reshoot(
    points: np.ndarray,
    colors: np.ndarray,
    prior_directions: np.ndarray | None,
    config: ReshotConfig | None = None,
    directions: np.ndarray | None = None,
) -> ReshotResult:
    """Score the candidate cameras of one object and render its best views.

    points: N x 3 map frame; colors: N x 3 floats 0..1; prior_directions: M x 3 crop viewing
    directions (camera -> object), M = 0 or None for an object without crops (S_prior = 0.5).
    directions: candidate viewing directions to use instead of the Fibonacci hemisphere (then the
    top views are the best min(top_k_views, len(directions))).
    """
    config = config if config is not None else ReshotConfig()
    points = validate_points(points)
    colors = _validate_colors(colors, len(points))
    prior_directions = validate_prior_directions(prior_directions)

    scores = score_views(points, prior_directions, config, directions)
    candidates = _candidates(scores)
    ranking = scores.ranking()
    if config.view_choice == "random":
        ranking = np.random.default_rng([config.view_choice_seed, len(points)]).permutation(len(candidates))
    top_views = [candidates[int(i)] for i in ranking[: config.top_k_views]]
    to_render = top_views if config.render_top_k else top_views[:1]
    radius = object_splat_radius(points, scores.framing, config)
    rendered = [render_view(points, colors, view, scores.framing, config, radius) for view in to_render]
    return ReshotResult(scores=scores, candidates=candidates, top_views=top_views, rendered=rendered)


def reshoot_map_object(obj: MapObject, config: ReshotConfig | None = None) -> ReshotResult:
    """`reshoot` a fused object, its crops' viewing directions as the prior."""
    return reshoot(obj.points, obj.colors, prior_directions_of(obj.crops), config)
