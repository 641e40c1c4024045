"""One text embedding per scene-graph node, saved beside graph.json as `node_embeddings.npz`.

What is embedded is the node's final caption (`node_text`), as it stands in graph.json; the
encoder is the run's own text space:

| the build's embedder  | node encoder                            | spec kind |
| --------------------- | --------------------------------------- | --------- |
| "clip"                | CLIP's text tower (same model, weights) | "clip"    |
| anything else         | all-MiniLM-L6-v2 (384-d)                | "minilm"  |

so a query (backend/graph/query.py) is encoded by the same encoder, rebuilt from the spec the
file records. The file (numpy .npz, no pickles):

    ids      N int64         node ids, in graph.json's order
    vectors  N x dim float32 unit rows
    texts    N str           what was embedded for each node
    encoder  str             the EncoderSpec as JSON: kind, name, dim, model_name, pretrained, path, device
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Optional

import numpy as np

from backend.graph.scene_graph import Node, SceneGraph
from backend.models import ModelsConfig, TextEncoderConfig
from backend.perception.embedding import MINILM_DIM, TextEncoding
from shared.atomic_file import atomic_path
from shared.errors import InputError

NODE_EMBEDDINGS = "node_embeddings.npz"
"""The file name in the run directory."""
MINILM_NAME = "all-MiniLM-L6-v2"


@dataclass(frozen=True)
class EncoderSpec:
    """Which text encoder made a run's node embeddings, enough to rebuild it for a query."""

    kind: str
    """"minilm" or "clip"."""
    name: str
    """A readable name ("all-MiniLM-L6-v2", "open_clip ViT-H-14")."""
    dim: int
    """Length of each vector."""
    model_name: str = ""
    """CLIP: the open_clip architecture."""
    pretrained: str = ""
    """CLIP: open_clip's pretrained tag (used when `path` is empty)."""
    path: str = ""
    """MiniLM: the local model directory the build named; CLIP: its checkpoint file; "" for the defaults."""
    device: str = "cpu"
    """torch device the build ran the encoder on."""

    def to_json(self) -> str:
        return json.dumps(asdict(self), sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> EncoderSpec:
        data = json.loads(text)
        if data.get("kind") not in ("minilm", "clip"):
            raise ValueError(f"unknown encoder kind {data.get('kind')!r}")
        return cls(**data)


def minilm_spec(config: Optional[TextEncoderConfig] = None) -> EncoderSpec:
    config = config or TextEncoderConfig()
    return EncoderSpec("minilm", MINILM_NAME, MINILM_DIM, path=config.path or "", device=config.device)


def spec_for_build(embedder_config: object, models: ModelsConfig) -> EncoderSpec:
    """The node encoder of a build whose perception embedder is `embedder_config` (see the module docs)."""
    if getattr(embedder_config, "kind", None) != "clip":
        return minilm_spec(models.minilm)
    from backend.models import clip_checkpoint

    checkpoint = clip_checkpoint(models)
    return EncoderSpec("clip", f"open_clip {embedder_config.model_name}", 0, model_name=embedder_config.model_name,
                       pretrained=embedder_config.pretrained, path=str(checkpoint) if checkpoint else "",
                       device=embedder_config.device)


class ClipTextEncoder:
    """CLIP's text tower as a `TextEncoding` (unit rows)."""

    def __init__(self, spec: EncoderSpec, models: Optional[ModelsConfig] = None):
        from backend.perception.clip import ClipConfig, ClipEmbedder

        models = models or ModelsConfig()
        if not models.clip_checkpoint and spec.path:
            models = replace(models, clip_checkpoint=spec.path)
        config = ClipConfig(model_name=spec.model_name, pretrained=spec.pretrained, device=spec.device)
        self._clip = ClipEmbedder(config, models)
        self.dim = self._clip.dim

    def encode(self, texts: list[str]) -> np.ndarray:
        if not texts:
            return np.zeros((0, self.dim), dtype=np.float32)
        vectors = self._clip.encode_text(list(texts))
        self.dim = vectors.shape[1]
        return vectors


def load_encoder(spec: EncoderSpec, models: Optional[ModelsConfig] = None) -> TextEncoding:
    """The encoder `spec` names; `models` overrides where its weights are (--models.minilm.path,
    --models.clip-checkpoint), else the path the build recorded, else the defaults."""
    models = models or ModelsConfig()
    if spec.kind == "clip":
        return ClipTextEncoder(spec, models)
    from backend.perception.embedding import TextEncoder

    minilm = models.minilm if models.minilm.path or not spec.path else replace(models.minilm, path=spec.path)
    return TextEncoder(minilm)


def node_text(node: Node) -> str:
    """What a node is found by: its final caption."""
    return node.caption


@dataclass
class NodeEmbeddings:
    ids: np.ndarray
    """N int64 node ids."""
    vectors: np.ndarray
    """N x dim float32 unit rows."""
    texts: list[str]
    spec: EncoderSpec

    def matches(self, graph: SceneGraph) -> bool:
        """True when these are the embeddings of `graph`'s nodes as they are now (ids and texts)."""
        return [int(i) for i in self.ids] == [n.id for n in graph.nodes] and \
            self.texts == [node_text(n) for n in graph.nodes]

    def save(self, path: Path) -> Path:
        """Write atomically: a failed write leaves an earlier file as it was."""
        path = Path(path)
        with atomic_path(path) as tmp, open(tmp, "wb") as f:
            np.savez(f, ids=np.asarray(self.ids, dtype=np.int64), vectors=np.asarray(self.vectors, dtype=np.float32),
                     texts=np.asarray(self.texts, dtype=str), encoder=np.asarray(self.spec.to_json()))
        return path

    @classmethod
    def load(cls, path: Path) -> NodeEmbeddings:
        try:
            with np.load(Path(path), allow_pickle=False) as data:
                ids, vectors = data["ids"].astype(np.int64), data["vectors"].astype(np.float32)
                texts, spec = [str(t) for t in data["texts"]], EncoderSpec.from_json(str(data["encoder"]))
        except (OSError, KeyError, ValueError, TypeError) as exc:
            raise InputError(f"{path}: not a readable node embedding file ({exc})") from exc
        if vectors.ndim != 2 or len(vectors) != len(ids) or len(texts) != len(ids) or vectors.shape[1] != spec.dim:
            raise InputError(f"{path}: {len(ids)} ids, {len(texts)} texts and a {vectors.shape} matrix do not fit "
                             f"a {spec.dim}-d encoder")
        norms = np.linalg.norm(vectors, axis=1)
        if not np.all(np.isfinite(norms)) or np.any(norms == 0):
            raise InputError(f"{path}: holds zero or non-finite vectors")
        return cls(ids, vectors / norms[:, None], texts, spec)


def embed_nodes(graph: SceneGraph, encoder: TextEncoding, spec: EncoderSpec) -> NodeEmbeddings:
    """Encode every node's text (see `node_text`); the spec's dim becomes the encoder's."""
    texts = [node_text(n) for n in graph.nodes]
    vectors = np.asarray(encoder.encode(texts), dtype=np.float32)
    dim = vectors.shape[1] if texts else int(encoder.dim)
    vectors = vectors.reshape(len(texts), dim)  # a graph without nodes still gets its (empty) file
    return NodeEmbeddings(np.array([n.id for n in graph.nodes], dtype=np.int64), vectors, texts, replace(spec, dim=dim))


def save_node_embeddings(graph: SceneGraph, run_dir: Path, embedder_config: object, models: ModelsConfig,
                         minilm: Optional[TextEncoding] = None) -> Path:
    """RUN/node_embeddings.npz for a build: `minilm` is the build's MiniLM encoder, reused when the
    node encoder is MiniLM (loading it again costs seconds)."""
    spec = spec_for_build(embedder_config, models)
    encoder = minilm if spec.kind == "minilm" and minilm is not None else load_encoder(spec, models)
    return embed_nodes(graph, encoder, spec).save(Path(run_dir) / NODE_EMBEDDINGS)
