"""`rag3dsg query RUN "something to sit on"`: the run's nodes ranked by what they are called.

The query is encoded by the encoder that made RUN/node_embeddings.npz (backend/graph/embeddings.py
records it) and each node scores the cosine similarity of its caption's vector to the query's.
Ties keep graph.json's order. Background nodes (walls, floor, ceiling) are left out unless
`--include-background`, since a floor is "something to sit on" to a sentence encoder; then they
are ranked with the rest and marked. A run without the file (built before nodes were embedded),
or whose file no longer matches graph.json, is embedded on the fly: with the default MiniLM, or
the encoder a stale file records; one line says so. `--rerun` writes RUN/query.rrd
(backend/viz/rerun_query.py).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Optional

import numpy as np
from tyro.conf import Positional, arg

from backend.graph.embeddings import NODE_EMBEDDINGS, EncoderSpec, NodeEmbeddings, embed_nodes, load_encoder, minilm_spec
from backend.graph.run_graph import load_run_graph
from backend.graph.scene_graph import Node, SceneGraph
from backend.models import ModelsConfig
from shared.errors import ConfigError, InputError


@dataclass
class QueryConfig:
    """`rag3dsg query RUN TEXT`: find a run's nodes by a description in words."""

    run: Positional[Annotated[Path, arg(metavar="RUN")]]
    """The run directory of `rag3dsg build` (graph.json, node_embeddings.npz)."""
    text: Positional[Annotated[str, arg(metavar="TEXT")]]
    """What to look for, in words ("something to sit on")."""
    top_k: int = 5
    """How many nodes to list."""
    include_background: bool = False
    """Rank walls, floor and ceiling too (marked "background"); by default they are left out."""
    rerun: bool = False
    """Also write RUN/query.rrd, the best nodes' boxes, to open beside RUN/graph.rrd."""
    models: ModelsConfig = field(default_factory=ModelsConfig)
    """Where the query encoder's weights are when not where the build had them (--models.minilm.path,
    --models.clip-checkpoint)."""

    def __post_init__(self) -> None:
        if not self.text.strip():
            raise ConfigError("the query TEXT is empty: say what to look for, e.g. \"something to sit on\"")
        if self.top_k < 1:
            raise ConfigError(f"--top-k must be >= 1, got {self.top_k}")


@dataclass
class QueryHit:
    rank: int
    """1 for the best node."""
    node: Node
    score: float
    """Cosine similarity of the node's caption to the query, -1..1."""


@dataclass
class QueryResult:
    hits: list[QueryHit]
    encoder: str
    """The encoder's name."""
    ranked: int
    """How many nodes were ranked (background left out unless asked for)."""
    note: Optional[str] = None
    """One line when the embeddings were computed now rather than read from the run."""
    rrd: Optional[Path] = None
    """RUN/query.rrd when --rerun wrote it."""


def stored_embeddings(graph: SceneGraph, run_dir: Path, models: ModelsConfig) -> tuple[Optional[NodeEmbeddings], EncoderSpec, str]:
    """(the run's node embeddings or None when they must be computed now, the encoder to use, why not)."""
    path = Path(run_dir) / NODE_EMBEDDINGS
    if not path.is_file():
        return None, minilm_spec(models.minilm), f"{run_dir} has no {NODE_EMBEDDINGS} (built before nodes were embedded)"
    stored = NodeEmbeddings.load(path)
    if stored.matches(graph):
        return stored, stored.spec, ""
    return None, stored.spec, f"{path} does not match graph.json (rebuilt since?)"


def rank_nodes(graph: SceneGraph, embeddings: NodeEmbeddings, query_vector: np.ndarray,
               include_background: bool = False) -> list[QueryHit]:
    """Every eligible node, best first (cosine similarity; ties in graph.json's order)."""
    q = np.asarray(query_vector, dtype=np.float32).ravel()
    if q.shape[0] != embeddings.vectors.shape[1]:
        raise InputError(f"the query vector has {q.shape[0]} dimensions, the node embeddings {embeddings.vectors.shape[1]}")
    norm = float(np.linalg.norm(q))
    if norm == 0 or not np.isfinite(norm):
        raise InputError("the query encoder returned a zero vector")
    scores = embeddings.vectors @ (q / norm)
    by_id = {n.id: n for n in graph.nodes}
    order = sorted(range(len(scores)), key=lambda i: -float(scores[i]))  # sorted is stable: ties keep file order
    eligible = [i for i in order if include_background or not by_id[int(embeddings.ids[i])].is_background]
    return [QueryHit(rank, by_id[int(embeddings.ids[i])], float(scores[i])) for rank, i in enumerate(eligible, 1)]


def run_query(config: QueryConfig) -> QueryResult:
    graph = load_run_graph(config.run)
    embeddings, spec, why = stored_embeddings(graph, config.run, config.models)
    encoder = load_encoder(spec, config.models)
    note = None
    if embeddings is None:
        embeddings = embed_nodes(graph, encoder, spec)
        note = f"{why}; embedded its {len(graph.nodes)} captions with {spec.name} now"
    ranked = rank_nodes(graph, embeddings, encoder.encode([config.text])[0], config.include_background)
    result = QueryResult(ranked[: config.top_k], embeddings.spec.name, len(ranked), note)
    if config.rerun:
        from backend.viz.rerun_query import write_query_rrd

        result.rrd = write_query_rrd(Path(config.run), config.text, result.hits)
    return result


def describe(config: QueryConfig, result: QueryResult) -> list[str]:
    """The lines `rag3dsg query` prints."""
    lines = [f"{config.text!r} in {config.run} ({result.ranked} nodes ranked, {result.encoder}):"]
    if not result.hits:
        lines.append("  no nodes to rank" + ("" if config.include_background else " (try --include-background)"))
    width = max((len(h.node.caption) for h in result.hits), default=0)
    for hit in result.hits:
        x, y, z = hit.node.center
        mark = "  background" if hit.node.is_background else ""
        lines.append(f"  {hit.rank:>2}. node {hit.node.id:<5} {hit.node.caption:<{width}}  score {hit.score:.3f}  "
                     f"at x {x:.2f} y {y:.2f} z {z:.2f} m{mark}")
    if result.rrd is not None:
        graph_rrd = Path(config.run) / "graph.rrd"
        lines.append(f"wrote {result.rrd}: open it with the graph: rerun {graph_rrd} {result.rrd}"
                     if graph_rrd.is_file() else f"wrote {result.rrd}: open it with rerun {result.rrd}")
    return lines
