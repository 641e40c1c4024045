"""Small validation helpers for the simulator's configs, and the seed-or-generator argument.

Every message names the config class and field, so a bad YAML value is found at once.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from shared.errors import ConfigError



def as_generator(rng: np.random.Generator | int) -> np.random.Generator:
    """A numpy Generator from a Generator (used as is) or an integer seed; never the global RNG."""
    if isinstance(rng, np.random.Generator):
        return rng
    if isinstance(rng, (int, np.integer)) and not isinstance(rng, bool):
        return np.random.default_rng(int(rng))
    raise TypeError(f"rng must be a numpy Generator or an integer seed, got {rng!r}")


def require_finite(owner: str, name: str, value: float) -> None:
    if not isinstance(value, (int, float, np.integer, np.floating)) or isinstance(value, bool) or not math.isfinite(value):
        raise ConfigError(f"{owner}.{name} must be a finite number, got {value!r}")


def require_positive(owner: str, name: str, value: float) -> None:
    require_finite(owner, name, value)
    if not value > 0:
        raise ConfigError(f"{owner}.{name} must be positive, got {value!r}")


def require_non_negative(owner: str, name: str, value: float) -> None:
    require_finite(owner, name, value)
    if value < 0:
        raise ConfigError(f"{owner}.{name} must be >= 0, got {value!r}")


def require_range(owner: str, name: str, value: float, low: float, high: float) -> None:
    """low <= value <= high."""
    require_finite(owner, name, value)
    if not low <= value <= high:
        raise ConfigError(f"{owner}.{name} must be in [{low}, {high}], got {value!r}")


def require_vector3(owner: str, name: str, value: Sequence[float]) -> None:
    try:
        array = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{owner}.{name} must be 3 numbers, got {value!r}") from exc
    if array.shape != (3,) or not np.isfinite(array).all():
        raise ConfigError(f"{owner}.{name} must be 3 finite numbers, got {value!r}")


def require_duration(duration_s: float) -> float:
    """A positive, finite run length in seconds."""
    require_positive("simulation", "duration_s", duration_s)
    return float(duration_s)
