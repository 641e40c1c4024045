"""Test double standing in for backend.perception.embedding.TextEncoder: given texts -> given vectors.

Tests of the uncertainty arithmetic need exact cosine similarities, which a real sentence
encoder cannot promise. This double returns the vector the test assigned to each text (scaled
to unit length, as the real encoder's rows are) and raises KeyError for any other text, so a
test notices when code encodes something unexpected. `calls` records every batch it was given.
"""

from __future__ import annotations

import numpy as np


class FixedTextEncoder:
    def __init__(self, vectors: dict[str, np.ndarray | list[float]]):
        if not vectors:
            raise ValueError("FixedTextEncoder needs at least one text -> vector entry")
        rows = {t: np.asarray(v, dtype=np.float64) for t, v in vectors.items()}
        dims = {v.shape for v in rows.values()}
        if len(dims) != 1 or len(next(iter(dims))) != 1:
            raise ValueError(f"all vectors must be 1-D of one length, got shapes {sorted(dims)}")
        self._rows = {t: v / np.linalg.norm(v) for t, v in rows.items()}
        self.dim = next(iter(dims))[0]
        self.calls: list[list[str]] = []

    @classmethod
    def with_similarities(cls, reference: str, similarities: dict[str, float]) -> FixedTextEncoder:
        """Vectors in the plane such that cos(reference, text) is exactly the given similarity."""
        vectors: dict[str, np.ndarray] = {reference: np.array([1.0, 0.0, 0.0])}
        for i, (text, s) in enumerate(similarities.items()):
            if not -1.0 <= s <= 1.0:
                raise ValueError(f"a cosine similarity must be in [-1, 1], got {s} for {text!r}")
            side = np.sqrt(1.0 - s * s)
            # Alternate the third axis' sign so distinct texts with equal s still get distinct vectors.
            vectors[text] = np.array([s, side * np.sqrt(0.5), side * np.sqrt(0.5) * (1 if i % 2 else -1)])
        return cls(vectors)

    def encode(self, texts: list[str]) -> np.ndarray:
        self.calls.append(list(texts))
        if not texts:
            return np.zeros((0, self.dim), dtype=np.float32)
        return np.stack([self._rows[t] for t in texts]).astype(np.float32)
