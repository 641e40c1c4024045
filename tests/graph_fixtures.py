"""A small scene graph built by hand, for the query and export tests, and a run directory holding it."""

from __future__ import annotations

from pathlib import Path

from backend.graph.scene_graph import Edge, Node, SceneGraph

CAPTIONS = {1: "chair", 2: "sofa", 3: "desk", 4: "lamp", 5: "monitor", 6: "cup", 7: "wall", 8: "floor"}
BACKGROUND = {7, 8}


def small_graph() -> SceneGraph:
    """An office corner: a cup and a monitor on a desk, a lamp and a chair near it, a sofa near the
    chair; wall and floor are background. Node 2 (sofa) has a RAG anchor, node 6 (cup) a re-shot."""
    nodes = []
    for i, caption in CAPTIONS.items():
        nodes.append(Node(
            id=i, caption=caption, tag=caption, reliability=0.5 + i / 20, is_background=i in BACKGROUND,
            rag_anchor=3 if i == 2 else None, center=[float(i), -0.5 * i, 0.1 * i], extent=[0.5, 0.4, 0.3 + i / 10],
            n_points=100 * i, n_observations=i + 2, crop_captions=[caption, f"a {caption}"],
            reshot_caption=caption if i == 6 else None, consensus_caption=caption, caption_rule="passive majority"))
    edges = [
        Edge(6, 3, "on", "cup on the desk top"),
        Edge(5, 3, "on", "monitor on the desk top"),
        Edge(4, 3, "near", "lamp beside the desk"),
        Edge(1, 3, "near", "chair at the desk"),
        Edge(2, 1, "near", "sofa by the chair"),
    ]
    return SceneGraph(nodes, edges, provenance={"capture": "hand-made", "providers": {"embedder": "appearance+label"}})


def saved_run(root: Path, graph: SceneGraph | None = None) -> Path:
    """`root`/run with graph.json only (what a build before node embeddings left)."""
    run = Path(root) / "run"
    run.mkdir(parents=True, exist_ok=True)
    (graph or small_graph()).save(run / "graph.json")
    return run
