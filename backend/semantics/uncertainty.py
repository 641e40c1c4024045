"""Re-shot guided caption uncertainty (paper section 3.2): similarities, KMeans consensus, reliability.

For an object with crop captions c_1..c_n (best crop first) and a re-shot caption c_r:

    s_i   = cos(T(c_r), T(c_i))                 T: a text encoder (MiniLM by default)
    labels = KMeans(K).fit(s)                   one-dimensional, scikit-learn
    consensus cluster = the cluster of highest mean s
    s_hat = mean of s over the consensus cluster     (the reliability score)

The consensus captions (the crop captions in that cluster) and c_r then go to a CaptionMerger.

How many clusters: K_eff = min(`n_clusters`, number of distinct similarities), values equal to
`distinct_decimals` decimals counting as one. So:
- 0 crop captions: nothing to cluster; no consensus captions and reliability 0.0 (nothing
  corroborates the reference caption, so the object ranks among the least reliable).
- 1 crop caption: one cluster; the consensus is that caption and s_hat = s_1.
- 2 crop captions with different similarities: two clusters of one each; the consensus is the
  more similar caption and s_hat its similarity.
- all similarities equal (any n): one cluster holding every caption; s_hat = that similarity.
- otherwise K_eff = min(K, distinct) >= 2 clusters as KMeans finds them; with K = 3 and three
  distinct values every distinct value is its own cluster.
Cluster labels are renumbered so that 0 is the consensus cluster and larger labels have lower
means. KMeans runs with a fixed `random_state` and `n_init`, so the same input gives the same
answer.

Ablations and the baseline:
- `consensus_without_reshot` ("without re-shot"): the reference is the medoid crop caption, the
  one with the highest mean similarity to the other crop captions (ties: the earlier, more
  confident crop); the other crop captions are then clustered by their similarity to it, exactly
  as above with the medoid in the re-shot caption's place. One crop caption therefore gives no
  consensus captions and reliability 0.0.
- `passive_majority_caption` (the paper's passive VLM baseline): the most frequent caption among
  the top-3 crops, compared after `lexicon.normalize`; ties go to the caption whose first
  occurrence is the most confident crop.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from typing import Callable, Literal, Optional, Protocol

import numpy as np

from backend.semantics.lexicon import normalize
from backend.types import INVALID_CAPTION
from shared.errors import ConfigError


class TextEncoding(Protocol):
    def encode(self, texts: list[str]) -> np.ndarray: ...


@dataclass
class UncertaintyConfig:
    """KMeans consensus over caption similarities."""

    n_clusters: int = 3
    """K of the paper's KMeans over the similarities (fewer when there are fewer distinct values)."""
    n_init: int = 10
    """KMeans restarts (scikit-learn `n_init`); fixed so the answer does not depend on the library default."""
    random_state: int = 0
    """Seed of KMeans' centroid initialisation, for determinism."""
    distinct_decimals: int = 6
    """Similarities equal to this many decimals count as one value when choosing K."""

    def __post_init__(self) -> None:
        if self.n_clusters < 1:
            raise ConfigError(f"n_clusters must be >= 1, got {self.n_clusters}")
        if self.n_init < 1:
            raise ConfigError(f"n_init must be >= 1, got {self.n_init}")
        if self.distinct_decimals < 0:
            raise ConfigError(f"distinct_decimals must be >= 0, got {self.distinct_decimals}")


@dataclass
class CaptionConsensus:
    """The outcome of the uncertainty estimate for one object."""

    crop_captions: list[str]
    """The crop captions compared, best crop first (without the medoid in the no-re-shot ablation)."""
    reference_caption: str
    """The caption they were compared against: the re-shot caption, or the medoid crop caption."""
    reference: Literal["reshot", "medoid"]
    """Which kind of reference it is."""
    similarities: np.ndarray
    """n float64: cosine similarity of each crop caption to the reference."""
    labels: np.ndarray
    """n int: cluster of each crop caption; 0 is the consensus cluster, higher labels have lower means."""
    consensus_indices: tuple[int, ...]
    """Indices into `crop_captions` of the consensus cluster, ascending."""
    reliability: float
    """s_hat: the mean similarity of the consensus cluster (0.0 with no crop captions)."""

    @property
    def consensus_captions(self) -> list[str]:
        return [self.crop_captions[i] for i in self.consensus_indices]

    @property
    def reshot_caption(self) -> Optional[str]:
        """The re-shot caption, or None in the no-re-shot ablation."""
        return self.reference_caption if self.reference == "reshot" else None

    @property
    def uncertainty(self) -> float:
        """1 - s_hat, the paper's ranking key for object-level RAG."""
        return 1.0 - self.reliability


def _encode(text_encoder: TextEncoding, texts: list[str]) -> np.ndarray:
    vectors = np.asarray(text_encoder.encode(texts), dtype=np.float64)
    if vectors.ndim != 2 or vectors.shape[0] != len(texts):
        raise ValueError(f"the text encoder returned shape {vectors.shape} for {len(texts)} texts")
    norms = np.linalg.norm(vectors, axis=1, keepdims=True)
    if np.any(norms == 0):
        raise ValueError(f"the text encoder returned a zero vector for one of {texts!r}")
    return vectors / norms


def cluster_similarities(similarities: np.ndarray, config: UncertaintyConfig) -> tuple[np.ndarray, tuple[int, ...], float]:
    """KMeans over 1-D similarities -> (labels, consensus indices, reliability); see the module docs."""
    s = np.asarray(similarities, dtype=np.float64).reshape(-1)
    if not np.all(np.isfinite(s)):
        raise ValueError(f"similarities must be finite, got {s.tolist()}")
    if s.size == 0:
        return np.zeros(0, dtype=int), (), 0.0
    distinct = np.unique(np.round(s, config.distinct_decimals)).size
    k = min(config.n_clusters, distinct)
    if k == 1:
        raw = np.zeros(s.size, dtype=int)
    else:
        try:
            from sklearn.cluster import KMeans
        except ImportError as exc:
            raise ImportError("caption uncertainty needs scikit-learn: pip install 'rag3dsg[backend]'") from exc
        raw = KMeans(n_clusters=k, n_init=config.n_init, random_state=config.random_state).fit_predict(s[:, None])
    means = np.array([s[raw == c].mean() for c in range(k)])
    order = np.argsort(-means, kind="stable")  # order[new] = old
    rank = np.empty(k, dtype=int)
    rank[order] = np.arange(k)
    labels = rank[raw]
    consensus = tuple(int(i) for i in np.flatnonzero(labels == 0))
    return labels, consensus, float(s[list(consensus)].mean())


def _consensus(crop_captions: list[str], reference: str, kind: str, similarities: np.ndarray,
               config: UncertaintyConfig) -> CaptionConsensus:
    labels, consensus, reliability = cluster_similarities(similarities, config)
    return CaptionConsensus(list(crop_captions), reference, kind, np.asarray(similarities, dtype=np.float64),
                            labels, consensus, reliability)  # fmt: skip


def _check_captions(crop_captions: list[str]) -> None:
    if isinstance(crop_captions, str) or not all(isinstance(c, str) for c in crop_captions):
        raise ValueError(f"crop_captions must be a list of strings, got {crop_captions!r}")


def estimate_reliability(crop_captions: list[str], reshot_caption: str, text_encoder: TextEncoding,
                         config: Optional[UncertaintyConfig] = None) -> CaptionConsensus:
    """The paper's re-shot guided uncertainty: crop captions against the re-shot caption (module docs)."""
    config = config or UncertaintyConfig()
    _check_captions(crop_captions)
    if not isinstance(reshot_caption, str):
        raise ValueError(f"reshot_caption must be a string, got {reshot_caption!r}")
    if not crop_captions:
        return _consensus([], reshot_caption, "reshot", np.zeros(0), config)
    vectors = _encode(text_encoder, [reshot_caption, *crop_captions])
    return _consensus(crop_captions, reshot_caption, "reshot", vectors[1:] @ vectors[0], config)


def consensus_without_reshot(crop_captions: list[str], text_encoder: TextEncoding,
                             config: Optional[UncertaintyConfig] = None) -> CaptionConsensus:
    """The "without re-shot" ablation: the medoid crop caption takes the re-shot caption's place (module docs)."""
    config = config or UncertaintyConfig()
    _check_captions(crop_captions)
    if not crop_captions:
        raise ValueError("consensus_without_reshot needs at least one crop caption, got none")
    vectors = _encode(text_encoder, list(crop_captions))
    n = len(crop_captions)
    if n == 1:
        return _consensus([], crop_captions[0], "medoid", np.zeros(0), config)
    gram = vectors @ vectors.T
    mean_to_others = (gram.sum(axis=1) - np.diag(gram)) / (n - 1)
    medoid = int(np.argmax(mean_to_others))  # argmax keeps the first of equal values: the better crop
    others = [i for i in range(n) if i != medoid]
    return _consensus([crop_captions[i] for i in others], crop_captions[medoid], "medoid", gram[medoid, others], config)


def passive_majority_caption(crop_captions: list[str], top_k: int = 3,
                             key: Callable[[str], str] = normalize) -> str:
    """The passive baseline's caption: the most frequent of the first `top_k` crop captions (module docs).

    Returns the first-seen spelling of the winning caption; INVALID_CAPTION when there is none.
    """
    _check_captions(crop_captions)
    if top_k < 1:
        raise ValueError(f"top_k must be >= 1, got {top_k}")
    top = list(crop_captions[:top_k])
    if not top:
        return INVALID_CAPTION
    keys = [key(c) for c in top]
    counts = Counter(keys)
    best = max(counts.values())
    winner = next(k for k in keys if counts[k] == best)  # keys are in crop-confidence order
    return top[keys.index(winner)]
