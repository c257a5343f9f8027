"""Object-space light cache (METHOD 1.11): lighting factors at the voxel centres of a 3D grid over the box,
read back with trilinear lookups during the march."""
from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from .medium import Box


def cache_dims(box: Box, resolution: int) -> tuple[int, int, int]:
    """(x, y, z) voxels: `resolution` along the longest axis, nearly cubic voxels."""
    world = np.subtract(box.max_xyz, box.min_xyz)
    return tuple(int(max(2, np.ceil(resolution * w / world.max()))) for w in world)


class LightCache:
    """A grid of voxel centres over the box; ``build(fn, channels)`` fills a trilinear texture from
    ``fn(points, active) -> list of channel Floats``, evaluated only where ``occupied(points)`` holds."""

    def __init__(self, box: Box, resolution: int):
        self.box = box
        self.dims = cache_dims(box, resolution)
        nx, ny, nz = self.dims
        i = dr.arange(mi.UInt32, nx * ny * nz)
        ix, iy, iz = i % nx, (i // nx) % ny, i // (nx * ny)
        u = mi.Vector3f((mi.Float(ix) + 0.5) / nx, (mi.Float(iy) + 0.5) / ny, (mi.Float(iz) + 0.5) / nz)
        self.points = self.box.lo + u * (self.box.hi - self.box.lo)
        self.textures = {}

    def build(self, name, fn, channels: int, active):
        vals = fn(self.points, active)
        data = dr.zeros(mi.Float, dr.width(self.points) * channels)
        idx = dr.arange(mi.UInt32, dr.width(self.points))
        for c in range(channels):
            dr.scatter(data, vals[c], idx * channels + c)
        nx, ny, nz = self.dims
        tensor = mi.TensorXf(data, shape=(nz, ny, nx, channels))
        tex = mi.Texture3f(tensor, use_accel=False, filter_mode=dr.FilterMode.Linear,
                           wrap_mode=dr.WrapMode.Clamp)
        self.textures[name] = tex
        return tex

    def lookup(self, name, p):
        u = (p - self.box.lo) / (self.box.hi - self.box.lo)
        return self.textures[name].eval(u)

    @property
    def nbytes(self) -> int:
        nx, ny, nz = self.dims
        return sum(nx * ny * nz * t.tensor().shape[-1] * 4 for t in self.textures.values())
