"""The scene graph of a `rag3dsg build` run directory, for the commands that read one (query, export)."""

from __future__ import annotations

from pathlib import Path

from backend.graph.scene_graph import SceneGraph
from shared.errors import InputError


def load_run_graph(run_dir: Path) -> SceneGraph:
    """RUN/graph.json; a one-line error when the run or its graph is missing or unreadable."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise FileNotFoundError(f"{run_dir}: no such run directory")
    path = run_dir / "graph.json"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file (is {run_dir} the output of `rag3dsg build`?)")
    try:
        return SceneGraph.load(path)
    except (KeyError, TypeError, ValueError) as exc:  # json.JSONDecodeError is a ValueError
        raise InputError(f"{path}: not a readable scene graph: {exc}") from exc

