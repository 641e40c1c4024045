"""Benchmark of the semantics stage across synthetic worlds: the full method against the passive
baseline and the ablations, each on the same fused objects.

    python -m benchmarks.semantics [--runs office:7 office:3 kitchen:7 ...] [--keep DIR]

Each run is `rag3dsg demo` for one (scene, seed): one lap rendered at 3 Hz, recorded by the edge
agent, mapped with the simulated segmenter; then the semantics stage (simulated VLM) is run once
per `--semantics.mode` on that run's fused objects and scored against the world's ground truth.
One more column, "cg_style", maps the same capture again with the ConceptGraphs-style
fixed-voxel fusion (2.5 cm) and captions it passively: the paper's duplicate comparison is
against ConceptGraphs, whose mapping differs, while the passive mode shares our mapping.
The demo's own check (tests/test_demo.py) covers one world, office seed 7; this spreads the
claim over several, since a single lap of one world is a small sample (about 45 valid nodes: one
node is 2 points of precision). Nothing here is a pass/fail test; figures go into BENCHMARKS.md.
A run takes about 3-4 minutes on two cores.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from backend.demo import DemoConfig, demo_build_config, run_demo
from backend.baselines import conceptgraphs_style, score_semantics_modes
from backend.export.objects import load_objects
from backend.semantics.stage import MODES
from backend.simulated.truth import SimulationTruth
from benchmarks.machine import describe_machine

DEFAULT_RUNS = ("office:7", "office:3", "living_room:7", "kitchen:7", "kitchen:11")


@dataclass
class ModeScore:
    node_precision: float
    valid_nodes: int
    duplicates: int
    strict_precision: float
    """The shared scorer's (backend/eval/scoring.py): broad names do not count, abstentions do (as misses)."""
    f1: float
    """The shared scorer's one-to-one F1 over the objects the capture showed (duplicates count against it)."""


def _mode_score(m) -> ModeScore:
    return ModeScore(m.node_precision, m.valid_nodes, m.duplicates, m.strict["node_precision"], m.strict["f1"])


def score_modes(run_dir: Path) -> dict[str, ModeScore]:
    """Every semantics mode on the fused objects of one demo run."""
    objects = load_objects(run_dir / "build")
    scores = score_semantics_modes(objects, SimulationTruth.load(run_dir / "build", run_dir / "capture", objects))
    return {mode: _mode_score(m) for mode, m in scores.items()}


def score_conceptgraphs_style(run_dir: Path) -> ModeScore:
    """The same capture mapped with the fixed-voxel baseline and captioned passively."""
    config = demo_build_config()
    config.capture = run_dir / "capture"
    metrics = conceptgraphs_style(config, run_dir / "cg_style").metrics
    return _mode_score(metrics)


def print_table(table: dict[str, dict[str, ModeScore]], columns: list[str], cell, margin_of) -> None:
    """One markdown row per world: `cell(score)` per column, then full - passive by `margin_of`."""
    print("| world | " + " | ".join(columns) + " | full - passive |")
    print("|---|" + "---|" * (len(columns) + 1))
    for spec, scores in table.items():
        margin = margin_of(scores["full"]) - margin_of(scores["passive"])
        print(f"| {spec} | " + " | ".join(cell(scores[m]) for m in columns) + f" | {100 * margin:+.1f} |")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", nargs="+", default=list(DEFAULT_RUNS), help="scene:seed pairs")
    parser.add_argument("--keep", type=Path, default=None, help="keep each run's outputs under this directory")
    args = parser.parse_args(argv)
    print(describe_machine())
    root = args.keep or Path(tempfile.mkdtemp(prefix="rag3dsg-bench-semantics-"))
    table: dict[str, dict[str, ModeScore]] = {}
    for spec in args.runs:
        scene, seed = spec.split(":")
        out = root / f"{scene}-{seed}"
        started = time.perf_counter()
        _, result = run_demo(DemoConfig(out=out, scene=scene, seed=int(seed)))
        table[spec] = score_modes(out)
        table[spec]["cg_style"] = score_conceptgraphs_style(out)
        mapping = result.metrics.get("mapping", {})
        print(f"{spec}: {result.metrics['objects']} objects, recall {mapping.get('recall', float('nan')):.3f}, "
              f"mapping duplicates {mapping.get('duplicates')}, {time.perf_counter() - started:.0f} s", flush=True)
    print()
    columns = [*MODES, "cg_style"]
    print_table(table, columns, lambda m: f"{m.node_precision:.3f} ({m.duplicates})", lambda m: m.node_precision)
    means = {m: statistics.mean(table[s][m].node_precision for s in table) for m in columns}
    print("| mean | " + " | ".join(f"{means[m]:.3f}" for m in columns)
          + f" | {100 * (means['full'] - means['passive']):+.1f} |")
    print("\nCells: node precision (valid-node duplicates). Outputs under", root)
    print("\nThe same graphs by the shared scorer (as `rag3dsg eval` scores real captures):\n")
    print_table(table, columns, lambda m: f"{m.strict_precision:.3f} / {m.f1:.3f}", lambda m: m.f1)
    print("\nCells: strict node precision / one-to-one F1; the margin is in F1.")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
