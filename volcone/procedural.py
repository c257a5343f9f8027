"""Procedural test volumes of the paper's table: Synthetic (128^3 cubes) and SyntheticBars (512x256x256).

Values are 8-bit densities (uint8) so that the same kind of transfer function as for CT data applies.
"""
from __future__ import annotations

import numpy as np


def synthetic_cubes(n: int = 128) -> np.ndarray:
    """A (z, y, x) uint8 volume: a floor slab and a 3x3 arrangement of cubes of densities 60..250."""
    v = np.zeros((n, n, n), np.uint8)
    s = n / 128.0
    v[: max(1, int(8 * s)), :, :] = 220  # floor
    size = int(22 * s)
    for i, cx in enumerate((24, 64, 104)):
        for j, cy in enumerate((24, 64, 104)):
            h = int((20 + 14 * (i + j)) * s)
            x0, y0 = int(cx * s) - size // 2, int(cy * s) - size // 2
            v[int(8 * s): int(8 * s) + h, y0:y0 + size, x0:x0 + size] = 60 + 24 * (i * 3 + j)
    return v


def synthetic_bars(nx: int = 512, ny: int = 256, nz: int = 256) -> np.ndarray:
    """A (z, y, x) uint8 volume: a floor and a row of thin vertical bars that cast long shadows."""
    v = np.zeros((nz, ny, nx), np.uint8)
    v[: max(1, nz // 32), :, :] = 200
    w = max(1, nx // 64)
    for k, x in enumerate(range(nx // 16, nx - nx // 16, nx // 8)):
        h = int(nz * (0.4 + 0.07 * k))
        y = ny // 2
        v[: min(h, nz), y - w: y + w, x - w: x + w] = 255
    return v


GENERATORS = {
    "synthetic": (synthetic_cubes, (1.0, 1.0, 1.0), "Synthetic"),
    "synthetic_bars": (synthetic_bars, (1.0, 1.0, 1.0), "SyntheticBars"),
}
