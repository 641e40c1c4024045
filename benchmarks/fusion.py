"""Benchmark of object fusion: dynamic downsampling (Algorithm 1) against the fixed-voxel
ConceptGraphs-style baseline, on the same capture in one run.

    python -m benchmarks.fusion CAPTURE [--stride 1] [--max-frames 0] [--delta-samples 0.015 0.02]
                                        [--max-points-per-object 20000]

CAPTURE is a simulated capture (edge agent on the synthetic world), mapped with the simulated
providers so that recall can be scored. Each method runs in a fresh child process, one after
the other, so that peak memory is its own. Reported per method:

- fusion seconds per frame: fusion plus maintenance, what the paper times as the fusion phase;
- local extraction seconds per frame: back-projection, outlier removal and downsampling with the
  method's voxel (dynamic or fixed), the other half of the method's cost;
- peak resident memory of the child and its growth over the resident memory after imports;
- points held in the map at the end, nearest-neighbour tests, merges and new objects;
- recall and duplicates against the ground truth.

Baselines: 2.5 cm voxels (ConceptGraphs' base_mapping config) and 1 cm voxels (its
rerun_realtime_mapping config, the voxel the paper's voxel table measures reductions against).
`--max-points-per-object` sets the cap on a global object's points for every method (the
product's default is 20000; 0 removes it, as in ConceptGraphs and the paper, where only the
voxel bounds a cloud). `--delta-samples` adds dynamic runs with other base constants (the
paper's default is 0.01 m; its hyperparameter study sweeps 0.008 to 0.030 m), to show the
speed-accuracy trade-off.
"""

from __future__ import annotations

import argparse
import multiprocessing
import resource
import tempfile
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

from benchmarks.machine import describe_machine

METHODS = {
    "dynamic (delta_sample 0.01)": ("dynamic", 0.01),
    "fixed voxel 2.5 cm": ("fixed_voxel", 0.025),
    "fixed voxel 1 cm": ("fixed_voxel", 0.01),
}
"""name -> (fusion method, metres: delta_sample for "dynamic", the voxel edge for "fixed_voxel")."""


def methods(extra_delta_samples: list[float]) -> dict[str, tuple[str, float]]:
    """The compared methods: ours at the paper's default, the two baselines, then ours at each extra delta_sample."""
    chosen = dict(METHODS)
    for delta in extra_delta_samples:
        if not delta > 0:
            raise SystemExit(f"--delta-samples must be positive metres, got {delta}")
        chosen[f"dynamic (delta_sample {delta:g})"] = ("dynamic", delta)
    return chosen


@dataclass
class MethodResult:
    name: str
    method: str
    """The fusion method: "dynamic" or "fixed_voxel"."""
    frames: int
    fusion_s_per_frame: float
    extraction_s_per_frame: float
    peak_rss_mb: float
    rss_growth_mb: float
    points: int
    objects: int
    nn_tests: int
    merged: int
    created: int
    summary: str
    recall: float
    duplicates: int


def _rss_mb() -> float:
    with open("/proc/self/status") as status:
        for line in status:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return float("nan")


def run_method(name: str, method: tuple[str, float], capture: Path, stride: int, max_frames: int,
               out: Path, max_points_per_object: int) -> MethodResult:
    """One method in this (fresh) process."""
    from backend.eval.mapping_metrics import evaluate_mapping
    from backend.ingest.capture_reader import CaptureReaderConfig
    from backend.mapping.baseline import FixedVoxelConfig
    from backend.mapping.downsample import SampleConfig
    from backend.mapping.fusion import FusionConfig
    from backend.pipeline import MapConfig, build_map
    from backend.simulated.configs import SimulatedEmbedderConfig, SimulatedSegmenterConfig
    import open3d  # noqa: F401  (imported before the baseline RSS is read, as the run needs it)

    kind, metres = method
    if kind == "dynamic":
        fusion = FusionConfig(sample=SampleConfig(delta_sample=metres), max_points_per_object=max_points_per_object)
    else:
        fusion = FusionConfig(method=kind, fixed_voxel=FixedVoxelConfig(voxel_m=metres),
                              max_points_per_object=max_points_per_object)
    config = MapConfig(capture=capture, out=out, ingest=CaptureReaderConfig(frame_stride=stride, max_frames=max_frames),
                       fusion=fusion)
    config.perception.segmenter = SimulatedSegmenterConfig()
    config.perception.embedder = SimulatedEmbedderConfig()
    config.viz.enabled = False
    rss_after_imports = _rss_mb()
    result = build_map(config)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    metrics = evaluate_mapping(result.objects, result.simulation)
    stats = result.fusion_stats
    return MethodResult(
        name=name,
        method=kind,
        frames=result.frames,
        fusion_s_per_frame=result.seconds_per_stage.get("fusion", 0.0) / result.frames,
        extraction_s_per_frame=result.seconds_per_stage.get("local extraction", 0.0) / result.frames,
        peak_rss_mb=peak,
        rss_growth_mb=peak - rss_after_imports,
        points=sum(len(o.points) for o in result.objects),
        objects=len(result.objects),
        nn_tests=stats.nn_tests,
        merged=stats.merged,
        created=stats.created,
        summary=metrics.summary(),
        recall=metrics.recall,
        duplicates=metrics.duplicates,
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=" ".join(__doc__.split("\n\n")[0].split()))
    parser.add_argument("capture", type=Path)
    parser.add_argument("--max-frames", type=int, default=0, help="0 = the whole capture")
    parser.add_argument("--stride", type=int, default=1)
    parser.add_argument("--delta-samples", type=float, nargs="*", default=[],
                        help="extra dynamic runs with these delta_sample values, metres")
    parser.add_argument("--max-points-per-object", type=int, default=None,
                        help="cap on a global object's points for every method (default: the product's; 0 = no cap)")
    options = parser.parse_args()
    chosen = methods(options.delta_samples)
    from backend.mapping.fusion import FusionConfig

    cap = FusionConfig().max_points_per_object if options.max_points_per_object is None else options.max_points_per_object
    if cap < 0:
        raise SystemExit(f"--max-points-per-object must be >= 0 (0 = no cap), got {cap}")
    print(f"machine: {describe_machine()}")
    print(f"cap on a global object's points: {cap or 'none'}")
    rows: list[MethodResult] = []
    context = multiprocessing.get_context("spawn")
    with tempfile.TemporaryDirectory() as tmp:
        for i, (name, method) in enumerate(chosen.items()):
            with ProcessPoolExecutor(max_workers=1, mp_context=context) as pool:
                row = pool.submit(run_method, name, method, options.capture, options.stride, options.max_frames,
                                  Path(tmp) / str(i), cap).result()
            rows.append(row)
            print(f"{name}: {row.frames} frames, fusion {1000 * row.fusion_s_per_frame:.1f} ms/frame, local extraction "
                  f"{1000 * row.extraction_s_per_frame:.1f} ms/frame, peak RSS {row.peak_rss_mb:.0f} MB "
                  f"(+{row.rss_growth_mb:.0f} MB over imports), {row.points} points in {row.objects} objects, "
                  f"{row.nn_tests} nn tests, {row.merged} merges, {row.created} new objects; {row.summary}", flush=True)
    baselines = [row for row in rows if row.method == "fixed_voxel"]
    for dynamic in (row for row in rows if row.method == "dynamic"):
        for row in baselines:
            print(f"{dynamic.name} against {row.name}: fusion {row.fusion_s_per_frame / dynamic.fusion_s_per_frame:.2f}x faster, "
                  f"fusion + extraction {(row.fusion_s_per_frame + row.extraction_s_per_frame) / (dynamic.fusion_s_per_frame + dynamic.extraction_s_per_frame):.2f}x, "
                  f"peak memory growth {row.rss_growth_mb / max(dynamic.rss_growth_mb, 1e-9):.2f}x, "
                  f"recall {dynamic.recall:.3f} vs {row.recall:.3f}")


if __name__ == "__main__":
    main()
