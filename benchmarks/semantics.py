"""The semantics study: a simulated VLM calibrated to two published figures, then the method's
modes predicted on worlds the calibration never saw.

    python -m benchmarks.semantics calibrate [--worlds office:7 living_room:7 kitchen:7] [--keep DIR]
    python -m benchmarks.semantics predict   [--worlds office:3 ...] [--keep DIR] [--jobs 2]
    python -m benchmarks.semantics sweep     [--worlds office:3 living_room:3 kitchen:3] [--keep DIR]

Every world is one `rag3dsg demo` lap of a (scene, seed), mapped once with the simulated segmenter
and kept under --keep (reused when it is there); the semantics stage then runs once per mode on
the same fused objects with the simulated VLM (backend/simulated/vlm.py) and is scored by the
shared scorer (backend/eval/scoring.py: strict and lenient node precision, one-to-one F1).

- `calibrate` fits the VLM's two fitted parameters (`FITTED`) so that, averaged over the
  calibration worlds, the passive mode and the re-shot-only mode reach the paper's Table 1
  figures for them (`TARGETS`, SceneFun3D object R@3 with GPT-4o, taken here as strict node
  precision). Nothing else is fitted: the method and its other modes never enter the fit.
- `predict` runs every mode, and the ConceptGraphs-style pipeline, on the held-out worlds and
  reports each figure's mean with a 95 % confidence interval over worlds (Student's t), and the
  paired margin full - passive the same way.
- `sweep` moves each parameter that was not fitted to the ends of a plausible range (`SWEEP`),
  one at a time, and reports the margin full - passive for each: how much the result depends on
  choices nobody measured.

Every figure here comes from a simulated VLM; BENCHMARKS.md reports them as such.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import tempfile
import time
from dataclasses import asdict, dataclass
from multiprocessing import get_context
from pathlib import Path

from benchmarks.machine import describe_machine

CALIBRATION_WORLDS = ("office:7", "living_room:7", "kitchen:7")
HELD_OUT_WORLDS = ("office:3", "office:11", "office:19", "living_room:3", "living_room:11", "living_room:19",
                   "kitchen:3", "kitchen:11", "kitchen:19")
SWEEP_WORLDS = ("office:3", "living_room:3", "kitchen:3")
TARGETS = {"passive": 0.677, "reshot_only": 0.594}
"""The paper's Table 1 (SceneFun3D, object R@3, GPT-4o): passive VLM 67.7, re-shot VLM alone 59.4."""
FITTED = {"passive": ("centre_sigma", 0.06, 1.5), "reshot_only": ("isolation_cost", 0.0, 1.0)}
"""Target mode -> (the parameter fitted to it, the bracket searched; the figure falls as it grows).
Passive reads camera crops, where other objects share the view and how much the middle of the
picture counts decides which object is named; the re-shot reads renders, which show the object
alone on a blank background. (Fitting the fill exponent instead cannot reach both figures: the
re-shot's figure needs an exponent near 5, at which the holes occluders leave in crops hold
passive at 0.65 or below, whatever the centre weighting.)"""
SWEEP = {
    "recognition_half_px": (25.0, 400.0),
    "fill_exponent": (0.0, 4.0),
    "clutter_exponent": (0.5, 2.0),
    "context_full_share": (0.1, 0.6),
    "base_error_prob": (0.0, 0.15),
    "unsure_share": (0.0, 0.6),
    "part_whole_share": (0.0, 0.6),
    "context_pull": (0.0, 1.0),
}
"""The parameters set by hand, each with the low and high end of the range swept (the reading
rule's foreground_min_fraction, flat-fill and silhouette settings are not swept)."""
STUDY_MODES = ("full", "passive", "reshot_only", "no_reshot", "no_rag", "random_rag", "no_uncertainty")


@dataclass
class Score:
    strict: float
    """Strict node precision (broad names do not count; abstentions count as misses)."""
    lenient: float
    """Node precision under the lenient rule (broader names count)."""
    f1: float
    """One-to-one F1 over the objects the capture showed (duplicates count against it)."""

    @classmethod
    def of(cls, metrics) -> "Score":
        """The shared scorer's figures of a simulated run's GraphMetrics (`metrics.strict`)."""
        return cls(metrics.strict["node_precision"], metrics.strict["lenient_precision"], metrics.strict["f1"])


def world_dir(root: Path, spec: str) -> Path:
    scene, seed = spec.split(":")
    return root / f"{scene}-{seed}"


def prepare_world(root: Path, spec: str) -> Path:
    """The demo run of one world under `root`, made once (its semantics in passive mode, the cheapest:
    only the fused objects are used)."""
    from backend.demo import DemoConfig, run_demo

    out = world_dir(root, spec)
    done = out / "mapped"
    if not done.exists():
        scene, seed = spec.split(":")
        config = DemoConfig(out=out, scene=scene, seed=int(seed))
        config.build.semantics.mode = "passive"
        started = time.perf_counter()
        run_demo(config)
        done.write_text("the demo run finished; its fused objects are in build/\n", encoding="utf-8")
        print(f"{spec}: mapped in {time.perf_counter() - started:.0f} s", file=sys.stderr, flush=True)
    return out


_LOADED: dict[Path, tuple] = {}
"""A worker's loaded worlds: run directory -> (objects, truth)."""


def _world(run_dir: Path):
    from backend.export.objects import load_objects
    from backend.simulated.truth import SimulationTruth

    if run_dir not in _LOADED:
        objects = load_objects(run_dir / "build")
        _LOADED[run_dir] = (objects, SimulationTruth.load(run_dir / "build", run_dir / "capture", objects))
    return _LOADED[run_dir]


def score_world(job: tuple[Path, dict, tuple[str, ...]]) -> dict[str, Score]:
    """Modes of one world under one VLM setting ("cg_style": the ConceptGraphs-style pipeline)."""
    from backend.baselines import conceptgraphs_style, score_semantics_modes
    from backend.demo import demo_build_config
    from backend.simulated.configs import SimulatedVlmConfig

    run_dir, vlm_fields, modes = job
    config = demo_build_config()
    config.providers.vlm = SimulatedVlmConfig(**vlm_fields)
    out: dict[str, Score] = {}
    semantic_modes = [m for m in modes if m != "cg_style"]
    if semantic_modes:
        objects, truth = _world(run_dir)
        for mode, m in score_semantics_modes(objects, truth, config, modes=semantic_modes).items():
            out[mode] = Score.of(m)
    if "cg_style" in modes:
        config.capture = run_dir / "capture"
        out["cg_style"] = Score.of(conceptgraphs_style(config, run_dir / "cg_style").metrics)
    return out


class Study:
    """Worlds on disk and a pool of workers that score them."""

    def __init__(self, root: Path, worlds: list[str], jobs: int) -> None:
        self.root, self.worlds = root, worlds
        self.dirs = [prepare_world(root, spec) for spec in worlds]
        self.pool = get_context("fork").Pool(jobs) if jobs > 1 else None

    def score(self, vlm_fields: dict, modes: tuple[str, ...]) -> list[dict[str, Score]]:
        jobs = [(d, vlm_fields, modes) for d in self.dirs]
        return self.pool.map(score_world, jobs) if self.pool else [score_world(j) for j in jobs]

    def mean(self, vlm_fields: dict, mode: str) -> float:
        return statistics.mean(s[mode].strict for s in self.score(vlm_fields, (mode,)))


def mean_ci(values: list[float]) -> tuple[float, float]:
    """Mean and the half-width of its 95 % confidence interval (t over the values)."""
    mean = statistics.mean(values)
    if len(values) < 2:
        return mean, math.nan
    from scipy.stats import t

    return mean, float(t.ppf(0.975, len(values) - 1)) * statistics.stdev(values) / math.sqrt(len(values))


def fit_one(study: Study, fields: dict, mode: str, steps: int) -> tuple[float, float]:
    """Bisection of FITTED[mode]'s parameter (the figure falls as it grows) towards TARGETS[mode]."""
    name, low, high = FITTED[mode]
    best = (fields[name], study.mean(fields, mode))
    for _ in range(steps):
        middle = (low + high) / 2.0
        value = study.mean({**fields, name: middle}, mode)
        print(f"  {mode}: {name} = {middle:.4g} -> {value:.3f} (target {TARGETS[mode]:.3f})", file=sys.stderr, flush=True)
        if abs(value - TARGETS[mode]) < abs(best[1] - TARGETS[mode]):
            best = (middle, value)
        low, high = (middle, high) if value > TARGETS[mode] else (low, middle)
    return best


def calibrate(study: Study, rounds: int, steps: int) -> dict:
    from backend.simulated.configs import SimulatedVlmConfig

    fields = asdict(SimulatedVlmConfig())
    for r in range(rounds):
        for mode in TARGETS:
            name = FITTED[mode][0]
            fields[name], _ = fit_one(study, fields, mode, steps)
    final = {mode: [s[mode].strict for s in study.score(fields, (mode,))] for mode in TARGETS}
    return {"fitted": {FITTED[m][0]: fields[FITTED[m][0]] for m in TARGETS},
            "per_world": {m: dict(zip(study.worlds, v)) for m, v in final.items()},
            "mean": {m: statistics.mean(v) for m, v in final.items()}, "targets": TARGETS}


def predict(study: Study) -> dict:
    scores = study.score({}, (*STUDY_MODES, "cg_style"))
    table = {}
    for mode in (*STUDY_MODES, "cg_style"):
        table[mode] = {metric: mean_ci([getattr(s[mode], metric) for s in scores]) for metric in ("strict", "lenient", "f1")}
    margins = {metric: mean_ci([getattr(s["full"], metric) - getattr(s["passive"], metric) for s in scores])
               for metric in ("strict", "lenient", "f1")}
    per_world = {spec: {m: asdict(s[m]) for m in s} for spec, s in zip(study.worlds, scores)}
    return {"table": table, "margin_full_minus_passive": margins, "per_world": per_world}


def sweep(study: Study) -> dict:
    def margin(fields: dict) -> float:
        scores = study.score(fields, ("full", "passive"))
        return statistics.mean(s["full"].strict - s["passive"].strict for s in scores)

    results = {"default": margin({})}
    for name, (low, high) in SWEEP.items():
        results[name] = {str(low): margin({name: low}), str(high): margin({name: high})}
        print(f"  {name}: {results[name]}", file=sys.stderr, flush=True)
    values = [results["default"], *(v for name in SWEEP for v in results[name].values())]
    results["range"] = [min(values), max(values)]
    return results


def _print_prediction(result: dict, worlds: list[str]) -> None:
    print(f"\nHeld-out worlds ({len(worlds)}): {', '.join(worlds)}. Mean ± 95 % CI over worlds.\n")
    print("| mode | strict precision | lenient precision | F1 |")
    print("|---|---|---|---|")
    for mode, row in result["table"].items():
        print(f"| {mode} | " + " | ".join(f"{m:.3f} ± {h:.3f}" for m, h in row.values()) + " |")
    m = result["margin_full_minus_passive"]
    print("| full - passive (paired) | " + " | ".join(f"{100 * v:+.1f} ± {100 * h:.1f} pts" for v, h in m.values()) + " |")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("step", choices=("calibrate", "predict", "sweep"))
    parser.add_argument("--worlds", nargs="+", default=None, help="scene:seed pairs (default: the step's own list)")
    parser.add_argument("--keep", type=Path, default=None, help="where the worlds' runs are kept and reused")
    parser.add_argument("--jobs", type=int, default=2, help="worlds scored at once")
    parser.add_argument("--rounds", type=int, default=2, help="calibrate: alternations between the two parameters")
    parser.add_argument("--steps", type=int, default=6, help="calibrate: bisection steps per parameter and round")
    parser.add_argument("--json", type=Path, default=None, help="also write the result here")
    args = parser.parse_args(argv)
    default = {"calibrate": CALIBRATION_WORLDS, "predict": HELD_OUT_WORLDS, "sweep": SWEEP_WORLDS}[args.step]
    worlds = list(args.worlds or default)
    if args.step != "calibrate" and set(worlds) & set(CALIBRATION_WORLDS):
        parser.error(f"{sorted(set(worlds) & set(CALIBRATION_WORLDS))} were used for calibration: predict on other worlds")
    root = args.keep or Path(tempfile.mkdtemp(prefix="rag3dsg-semantics-study-"))
    print(describe_machine())
    started = time.perf_counter()
    study = Study(root, worlds, args.jobs)
    if args.step == "calibrate":
        result = calibrate(study, args.rounds, args.steps)
        print(json.dumps(result, indent=2))
    elif args.step == "predict":
        result = predict(study)
        _print_prediction(result, worlds)
    else:
        result = sweep(study)
        print(f"\nMargin full - passive (strict precision) with each parameter at the ends of its range, over "
              f"{', '.join(worlds)}: default {100 * result['default']:+.1f} pts, range "
              f"{100 * result['range'][0]:+.1f} to {100 * result['range'][1]:+.1f} pts")
        for name in SWEEP:
            print(f"| {name} | " + " | ".join(f"{k}: {100 * v:+.1f}" for k, v in result[name].items()) + " |")
    print(f"\n{time.perf_counter() - started:.0f} s; worlds under {root}")
    if args.json:
        args.json.write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
