"""Small vector helpers of the scene builders (numpy, float64)."""
from __future__ import annotations

import numpy as np


def unit(v, what: str = "direction") -> np.ndarray:
    """``v / |v|`` as a float64 3-vector; a zero, non-finite or not-3 vector is refused, naming ``what``."""
    v = np.asarray(v, float)
    n = float(np.linalg.norm(v)) if v.shape == (3,) else 0.0
    if not (v.shape == (3,) and np.all(np.isfinite(v)) and n > 0):
        raise ValueError(f"{what} must be a non-zero finite 3-vector, got {v!r}")
    return v / n


__all__ = ["unit"]
