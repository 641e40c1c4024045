"""Layering rules, checked on the source (ARCHITECTURE.md): the backend imports nothing from
edge_agent; backend/llm/ imports no stage; the shared backend types import nothing of the backend.

The capture format both sides use lives in shared/capture/; the robot side is edge_agent/. Only
backend/demo.py, which runs the agent and the backend together, may import edge_agent.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
BACKEND_MAY_IMPORT_EDGE_AGENT = {"backend/demo.py"}


def imported_modules(source: str, filename: str) -> list[tuple[int, str]]:
    """(line, module) of every import in `source`, at any depth (functions too); relative imports skipped."""
    found = []
    for node in ast.walk(ast.parse(source, filename=filename)):
        if isinstance(node, ast.Import):
            found.extend((node.lineno, alias.name) for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            found.append((node.lineno, node.module))
    return sorted(found)


def forbidden_imports(paths: list[Path], package: str, allowed: set[str]) -> list[str]:
    """'FILE:LINE imports MODULE' for each import of `package` (or a module in it) outside `allowed`."""
    problems = []
    for path in paths:
        name = path.relative_to(REPO).as_posix() if path.is_relative_to(REPO) else str(path)
        if name in allowed:
            continue
        for line, module in imported_modules(path.read_text(encoding="utf-8"), name):
            if module == package or module.startswith(package + "."):
                problems.append(f"{name}:{line} imports {module}")
    return problems


def test_the_backend_imports_nothing_from_edge_agent():
    problems = forbidden_imports(sorted((REPO / "backend").rglob("*.py")), "edge_agent", BACKEND_MAY_IMPORT_EDGE_AGENT)
    assert not problems, "the backend must not import the robot side (use shared/):\n" + "\n".join(problems)


def test_the_rule_names_the_file_and_the_import(tmp_path):
    bad = tmp_path / "stage.py"
    bad.write_text("import numpy\n\n\ndef f():\n    from edge_agent.sinks.backfill import BackfillStore\n"
                   "import edge_agent\nfrom shared.capture.recorder import McapRecorder\n", encoding="utf-8")
    assert forbidden_imports([bad], "edge_agent", set()) == [
        f"{bad}:5 imports edge_agent.sinks.backfill", f"{bad}:6 imports edge_agent"]
    assert forbidden_imports([bad], "edge_agent", {str(bad)}) == []
    assert forbidden_imports([bad], "edge", set()) == []  # a prefix of a name is not the package


STAGES = ("ingest", "perception", "mapping", "semantics", "edges", "graph", "eval", "export", "viz")


def test_the_llm_client_imports_no_stage():
    """backend/llm/ is the lowest layer of the semantics: it may use backend/types.py and the caption
    rule beside it, never a stage (it used to take its types from backend/semantics/providers.py)."""
    paths = sorted((REPO / "backend" / "llm").rglob("*.py"))
    problems = [p for stage in STAGES for p in forbidden_imports(paths, f"backend.{stage}", set())]
    assert not problems, "backend/llm/ must not import a stage:\n" + "\n".join(problems)


def test_the_shared_types_import_nothing_from_the_backend():
    """backend/types.py and backend/caption_checks.py sit below every stage."""
    paths = [REPO / "backend" / "types.py", REPO / "backend" / "caption_checks.py"]
    problems = forbidden_imports(paths, "backend", set())
    assert not problems, "\n".join(problems)


# ground truth off the production path ---------------------------------------------------------
SIMULATION_AND_EVALUATION = ("shared/sim/", "backend/simulated/", "backend/eval/", "edge_agent/sensors/sim.py",
                             "edge_agent/sensors/sim_live.py")
"""Where the synthetic world's ground truth may be read: the world itself, its side channel and
simulated providers, evaluation, and the robot side's simulated devices (replayed, and driven live)."""
SIMULATION_ENTRY_POINTS = {"backend/demo.py", "backend/cli.py", "edge_agent/run.py", "edge_agent/config.py"}
"""`rag3dsg demo`, `rag3dsg sim` and `edge-agent run --sim SCENE` run the synthetic world (the
pipelines do not see it; edge_agent/config.py checks SCENE against the scene names)."""
GROUND_TRUTH_WORDS = re.compile(r"\b(gt_votes|point_labels|seen_pixels\w*|ground_truth_instance|majority_instance)\b"
                                r"|\.instance\b|\bWorld\b")
"""Names the ground truth used to travel under through the production types."""


def ground_truth_leaks(paths: list[Path]) -> list[str]:
    """'FILE:LINE ...' for each import of shared.sim and each ground-truth name outside simulation and evaluation."""
    problems = []
    for path in paths:
        name = path.relative_to(REPO).as_posix() if path.is_relative_to(REPO) else str(path)
        if name.startswith(SIMULATION_AND_EVALUATION) or name in SIMULATION_ENTRY_POINTS:
            continue
        source = path.read_text(encoding="utf-8")
        problems += [f"{name}:{line} imports {module}" for line, module in imported_modules(source, name)
                     if module == "shared.sim" or module.startswith("shared.sim.")]
        for number, text in enumerate(source.splitlines(), 1):
            match = GROUND_TRUTH_WORDS.search(text)
            if match:
                problems.append(f"{name}:{number} mentions {match.group(0)!r}")
    return problems


def test_no_ground_truth_outside_simulation_and_evaluation():
    """Production types carry no ground truth: the synthetic world plugs in beside the pipeline
    (backend/simulated/truth.py, keyed by frame stamp and object id)."""
    paths = sorted(p for package in ("backend", "shared", "edge_agent") for p in (REPO / package).rglob("*.py"))
    problems = ground_truth_leaks(paths)
    assert not problems, "ground truth outside simulation and evaluation:\n" + "\n".join(problems)


def test_the_ground_truth_rule_finds_a_leak(tmp_path):
    bad = tmp_path / "stage.py"
    bad.write_text("from shared.sim.world import World\n\n\ndef f(frame):\n    return frame.instance\n"
                   "votes = obj.gt_votes\nnothing_here = 'instances'\n", encoding="utf-8")
    assert ground_truth_leaks([bad]) == [f"{bad}:1 imports shared.sim.world", f"{bad}:1 mentions 'World'",
                                         f"{bad}:5 mentions '.instance'", f"{bad}:6 mentions 'gt_votes'"]
