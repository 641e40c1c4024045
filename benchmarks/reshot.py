"""Benchmark of the re-shot: scoring the 64 candidate views and rendering the best one.

    python -m benchmarks.reshot [--repeats 7] [--sizes 5000 20000 100000]

Each cloud is a seeded random sample of a box surface (1.2 x 0.6 x 0.8 m, one colour per face),
seen in its crops from one side. Reported per size, as the median of the repeats after one
warm-up run (milliseconds):

- score: `score_views` for the 64 candidates (projection, z-buffer, the three scores);
- render best: splatting the best view at the configured image size (320 x 320 by default),
  spacing estimate included;
- reshoot: the whole entry point, scoring plus rendering the top-4 views for review.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from dataclasses import dataclass
from statistics import median

import numpy as np

from backend.semantics.reshot import ReshotConfig, reshoot, score_views
from backend.semantics.reshot import render_view as render_candidate
from benchmarks.machine import describe_machine

PRIOR_DIRECTIONS = np.array([[0.1, 1.0, -0.3], [-0.2, 1.0, -0.25], [0.0, 1.0, -0.35]])


@dataclass
class SizeResult:
    n_points: int
    visibility_resolution: int
    score_ms: float
    render_ms: float
    reshoot_ms: float
    splat_radius_px: int


def box_cloud(n_points: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Points spread over a box's faces in proportion to their areas, one colour per face."""
    rng = np.random.default_rng(seed)
    half = np.array([0.6, 0.3, 0.4])
    areas = np.array([half[1] * half[2], half[0] * half[2], half[0] * half[1]]).repeat(2)
    face = rng.choice(6, size=n_points, p=areas / areas.sum())
    points = rng.uniform(-half, half, size=(n_points, 3))
    axis, sign = face // 2, np.where(face % 2 == 0, 1.0, -1.0)
    points[np.arange(n_points), axis] = sign * half[axis]
    palette = rng.uniform(0.1, 0.9, size=(6, 3)).astype(np.float32)
    return points, palette[face]


def timed(function: Callable[[], object], repeats: int) -> float:
    function()
    samples = []
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        samples.append(time.perf_counter() - start)
    return median(samples) * 1e3


def run_size(n_points: int, repeats: int, config: ReshotConfig) -> SizeResult:
    points, colors = box_cloud(n_points, seed=n_points)
    scores = score_views(points, PRIOR_DIRECTIONS, config)
    result = reshoot(points, colors, PRIOR_DIRECTIONS, config)
    best = result.top_views[0]
    return SizeResult(
        n_points=n_points,
        visibility_resolution=scores.visibility_resolution,
        score_ms=timed(lambda: score_views(points, PRIOR_DIRECTIONS, config), repeats),
        render_ms=timed(lambda: render_candidate(points, colors, best, scores.framing, config), repeats),
        reshoot_ms=timed(lambda: reshoot(points, colors, PRIOR_DIRECTIONS, config), repeats),
        splat_radius_px=result.best.splat_radius_px,
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7, help="timed runs per measurement (after one warm-up)")
    parser.add_argument("--sizes", type=int, nargs="+", default=[5000, 20000, 100000], help="cloud sizes, points")
    args = parser.parse_args()
    if args.repeats < 1 or any(n < 1 for n in args.sizes):
        raise SystemExit(f"--repeats and --sizes must be positive, got {args.repeats} and {args.sizes}")
    config = ReshotConfig()
    print(f"machine: {describe_machine()}")
    print(
        f"re-shot: {config.n_views} candidate views, image {config.image_width} x {config.image_height}, "
        f"top {config.top_k_views} rendered by `reshoot`; median of {args.repeats} runs, milliseconds"
    )
    header = f"| points | vis. buffer | score {config.n_views} views | render best | reshoot (score + top-{config.top_k_views}) | splat r |"
    print(header)
    print("|" + "|".join("---" for _ in range(header.count("|") - 1)) + "|")
    for n_points in args.sizes:
        r = run_size(n_points, args.repeats, config)
        print(
            f"| {r.n_points} | {r.visibility_resolution} px | {r.score_ms:.1f} | {r.render_ms:.1f} | "
            f"{r.reshoot_ms:.1f} | {r.splat_radius_px} px |"
        )


if __name__ == "__main__":
    main()
