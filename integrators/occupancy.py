"""A coarse grid of block maxima of the extinction (a majorant grid): empty-space leaping, and long steps
where a block's majorant says the optical depth across it is small."""
from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
from scipy import ndimage

from .medium import Box, opaque


def _dilated_blocks(sigma_t: np.ndarray, block: int, dilate, reduce) -> np.ndarray:
    a = dilate(sigma_t, size=3, mode="nearest")
    pad = [(0, (-n) % block) for n in a.shape]
    a = np.pad(a, pad, mode="edge")
    z, y, x = (n // block for n in a.shape)
    return reduce(a.reshape(z, block, y, block, x, block), axis=(1, 3, 5))


def block_max(sigma_t: np.ndarray, block: int) -> np.ndarray:
    """Max of sigma_t (z, y, x) over blocks of block^3 voxels, dilated by one voxel first: the trilinear
    lookups of a block reach half a voxel beyond it."""
    return _dilated_blocks(sigma_t, block, ndimage.maximum_filter, np.max)


def block_min(sigma_t: np.ndarray, block: int) -> np.ndarray:
    """Min of sigma_t over the same dilated blocks as :func:`block_max`."""
    return _dilated_blocks(sigma_t, block, ndimage.minimum_filter, np.min)


class Occupancy:
    """Block maxima over the medium's box; ``empty_exit`` says whether a ray is in an empty block, and where
    it leaves it."""

    def __init__(self, sigma_t: np.ndarray, box: Box, block: int = 8):
        self.box = box
        z, y, x = sigma_t.shape
        bm = block_max(sigma_t, block)
        self.nb = (bm.shape[2], bm.shape[1], bm.shape[0])
        world = np.subtract(box.max_xyz, box.min_xyz)
        self.cell = tuple(float(w) * block / n for w, n in zip(world, (x, y, z)))
        self.empty_fraction = float(np.mean(bm <= 0))
        self.data = mi.Float(bm.astype(np.float32).ravel())
        self.cell_dev = mi.Vector3f(*(opaque(c) for c in self.cell))
        # how far past a block's faces its majorant still bounds the trilinear extinction (the block maxima
        # are dilated by one voxel): half the smallest voxel
        self.reach = opaque(0.5 * min(float(w) / n for w, n in zip(world, (x, y, z))))

    def empty_exit(self, ray, t, active):
        """(whether ray(t) is in an empty block, where the ray leaves that block)."""
        m, t_exit = self.block(ray, t, active)
        return active & (m <= 0), t_exit

    def block(self, ray, t, active):
        """(the extinction majorant of the block holding ray(t) (world^-1), where the ray leaves the block)."""
        p = ray(t)
        u = (p - self.box.lo) / self.cell_dev
        idx = [dr.clip(mi.Int32(dr.floor(u[k])), 0, self.nb[k] - 1) for k in range(3)]
        flat = mi.UInt32(idx[0] + self.nb[0] * (idx[1] + self.nb[1] * idx[2]))
        majorant = dr.gather(mi.Float, self.data, flat, active)
        lo = self.box.lo + mi.Vector3f(mi.Float(idx[0]), mi.Float(idx[1]), mi.Float(idx[2])) * self.cell_dev
        _, _, t_exit = mi.BoundingBox3f(lo, lo + self.cell_dev).ray_intersect(ray)
        return majorant, dr.maximum(t_exit, t)
