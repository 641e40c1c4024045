"""The chat response cache: one small JSON file per answered request, keyed by a content hash.

The key is a SHA-256 over everything that decides the answer: the model name, the text of
every turn, the pixels of every image, temperature, max_tokens and the prompt file's name and
version. The base URL is left out on purpose, so the same model served from another host (a
second vLLM replica, a tunnel) reuses the answers. No credential is part of the key or of the
stored file.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Optional

import numpy as np

CACHE_FORMAT = 1
"""Bumped when the stored fields change; older entries are then ignored."""


@dataclass
class CachedAnswer:
    """What a cache file holds."""

    text: str
    """The model's reply."""
    prompt_tokens: int
    """Prompt tokens the original request spent."""
    completion_tokens: int
    """Completion tokens the original request spent."""
    model: str
    """The model that answered."""
    prompt: str
    """Prompt file name."""
    prompt_version: str
    """Prompt file version."""
    role: str
    """The role that asked (caption, consensus, ...)."""


def image_digest(image: np.ndarray) -> str:
    """SHA-256 of an image's shape, dtype and pixel bytes."""
    array = np.ascontiguousarray(image)
    digest = hashlib.sha256(f"{array.shape}|{array.dtype}|".encode())
    digest.update(array.tobytes())
    return digest.hexdigest()


def request_key(
    *,
    model: str,
    turns: list[dict[str, Any]],
    images: list[np.ndarray],
    temperature: float,
    max_tokens: int,
    prompt: str,
    prompt_version: str,
    extra: Optional[dict[str, Any]] = None,
) -> str:
    """The cache key of one request (hex SHA-256). `turns` are (role, text) dicts without images."""
    payload = {
        "format": CACHE_FORMAT,
        "model": model,
        "turns": turns,
        "images": [image_digest(image) for image in images],
        "temperature": float(temperature),
        "max_tokens": int(max_tokens),
        "prompt": prompt,
        "prompt_version": prompt_version,
        "extra": extra or {},
    }
    canonical = json.dumps(payload, sort_keys=True, ensure_ascii=False, separators=(",", ":"))
    return hashlib.sha256(canonical.encode("utf-8")).hexdigest()


class ResponseCache:
    """JSON files under `directory/KEY[:2]/KEY.json`; writes are atomic, so a killed run leaves no half file."""

    def __init__(self, directory: Path | str, max_bytes: Optional[int] = None):
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self.max_bytes = max_bytes
        """Entries larger than this many bytes are not read (None: no limit); an oversized one is a miss."""

    def path(self, key: str) -> Path:
        if len(key) != 64 or any(c not in "0123456789abcdef" for c in key):
            raise ValueError(f"cache key must be a hex SHA-256, got {key!r}")
        return self.directory / key[:2] / f"{key}.json"

    def get(self, key: str) -> Optional[CachedAnswer]:
        """The stored answer, or None (missing, unreadable, over `max_bytes`, or from another cache format)."""
        path = self.path(key)
        try:
            if self.max_bytes is not None and path.stat().st_size > self.max_bytes:
                return None
            stored = json.loads(path.read_text(encoding="utf-8"))
        except (FileNotFoundError, json.JSONDecodeError, UnicodeDecodeError):
            return None
        if stored.get("format") != CACHE_FORMAT:
            return None
        try:
            return CachedAnswer(**stored["answer"])
        except (KeyError, TypeError):
            return None

    def put(self, key: str, answer: CachedAnswer) -> None:
        path = self.path(key)
        path.parent.mkdir(parents=True, exist_ok=True)
        text = json.dumps({"format": CACHE_FORMAT, "key": key, "answer": asdict(answer)}, indent=1, ensure_ascii=False)
        handle, temp_name = tempfile.mkstemp(dir=path.parent, prefix=".tmp-", suffix=".json")
        try:
            with os.fdopen(handle, "w", encoding="utf-8") as out:
                out.write(text)
            os.replace(temp_name, path)
        except BaseException:
            Path(temp_name).unlink(missing_ok=True)
            raise

    def __len__(self) -> int:
        return sum(1 for _ in self.directory.glob("??/*.json"))
