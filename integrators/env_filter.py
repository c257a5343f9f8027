"""The environment prefiltered over a cone's solid angle, as image-based lighting does.

A cone integrator lights a shading point with one cone per lobe cell and one transmittance per cone, so the
radiance it needs per cone is the environment's mean over that cone, not its value on the axis: read on the
axis, a compact bright region (a hazy sun a few texels wide) lands on a few cone axes with the weight of a
whole cell, and pixels whose axes hit it come out several times too bright (measured 2.4-5.9x on unseen
skies). :func:`prefilter` convolves the environment with the cone's kernel once per scene, on a latitude-
longitude grid of world directions, and :class:`FilteredEnvironment` reads it back bilinearly.

Kernels (``kind``): ``uniform`` over a cap of half-angle alpha (the sphere cones: each stands for a cell of
solid angle 4 pi / n), ``cosine`` about the axis within alpha (the ``cone_phase`` lobe, the paper's
cosine-weighted cone). The convolution is energy preserving: each output texel's weights over the source
directions sum to one.
"""
from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi
import numpy as np

#: source grid (width, height) on which the environment is read, supersampled 2 x 2 per texel
SOURCE_RES = (256, 128)


def latlong_directions(width: int, height: int, supersample: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """(directions (height, width, 3), solid angle of each texel (height, width)) of a lat-long grid in world
    space: u = phi / 2 pi with phi = atan2(y, x), v = theta / pi with theta from +z; with ``supersample`` s,
    directions of an s x s grid of sub-texels ((height s, width s, 3))."""
    w, h = width * supersample, height * supersample
    phi = (np.arange(w) + 0.5) / w * 2 * math.pi - math.pi
    th = (np.arange(h) + 0.5) / h * math.pi
    st, ct = np.sin(th)[:, None], np.cos(th)[:, None]
    d = np.stack(np.broadcast_arrays(st * np.cos(phi)[None], st * np.sin(phi)[None], ct), -1)
    edges = np.linspace(0, math.pi, height + 1)
    omega = (2 * math.pi / width) * (np.cos(edges[:-1]) - np.cos(edges[1:]))
    return d, np.broadcast_to(omega[:, None], (height, width)).copy()


def _env_on_grid(env, width: int, height: int, supersample: int = 2) -> np.ndarray:
    """The environment's radiance averaged over each texel of a (height, width) lat-long grid: (h, w, 3)."""
    d, _ = latlong_directions(width, height, supersample)
    flat = d.reshape(-1, 3).astype(np.float32)
    si = dr.zeros(mi.SurfaceInteraction3f, len(flat))
    si.wi = -mi.Vector3f(flat[:, 0], flat[:, 1], flat[:, 2])
    v = np.array(env.eval(si), np.float64)
    L = v.reshape(3, -1).T if v.ndim == 2 else np.repeat(v.reshape(-1, 1), 3, 1)
    s = supersample
    # each sub-texel weighted by its solid angle, sin(theta) (a plain mean is 3x off in the rows at the pole:
    # a sun at the zenith of a sky image came out 1.13x as bright as the environment there, scratch)
    w = np.sin((np.arange(height * s) + 0.5) / (height * s) * math.pi).reshape(height, s)
    wL = (L.reshape(height, s, width, s, 3) * w[:, :, None, None, None]).sum(axis=(1, 3))
    return wL / (s * w.sum(axis=1))[:, None, None]


def output_res(half_angle_deg: float) -> tuple[int, int]:
    """A lat-long resolution whose texels are at most a third of the kernel's half-angle."""
    w = int(np.clip(math.ceil(360.0 / max(half_angle_deg / 3.0, 1e-3)), 32, 256))
    return w, max(16, w // 2)


def source_grid(env, res=SOURCE_RES) -> np.ndarray:
    """The environment's radiance on a lat-long grid of ``res`` (width, height) texels, by default the
    :data:`SOURCE_RES` grid that :func:`prefilter` filters."""
    return _env_on_grid(env, *res)


def prefilter(env, half_angle_deg: float, kind: str = "uniform", res=None, chunk: int = 256) -> np.ndarray:
    """The environment (an emitter, or its :func:`source_grid`) convolved with a cone kernel: (height,
    width, 3) radiance on a lat-long grid."""
    if kind not in ("uniform", "cosine"):
        raise ValueError(f"env_filter: kind={kind!r}; accepted: 'uniform', 'cosine'")
    sw, sh = SOURCE_RES
    L = (env if isinstance(env, np.ndarray) else source_grid(env)).reshape(-1, 3)
    src, omega = latlong_directions(sw, sh)
    src, omega = src.reshape(-1, 3), omega.ravel()
    w, h = res or output_res(half_angle_deg)
    out_dirs, _ = latlong_directions(w, h)
    out_dirs = out_dirs.reshape(-1, 3)
    cos_a = math.cos(math.radians(half_angle_deg))
    # the kernel reaches at least one source texel, so that a narrow cone still sees something
    cos_a = min(cos_a, math.cos(math.pi / sh))
    out = np.empty((len(out_dirs), 3))
    for i in range(0, len(out_dirs), chunk):
        c = out_dirs[i:i + chunk] @ src.T
        k = np.where(c >= cos_a, c if kind == "cosine" else 1.0, 0.0) * omega[None]
        out[i:i + chunk] = (k @ L) / np.maximum(k.sum(1, keepdims=True), 1e-30)
    return out.reshape(h, w, 3)


class FilteredEnvironment:
    """A prefiltered environment on the device: ``eval(d, active)`` is the mean radiance of the cone about
    world direction d (Color3f)."""

    def __init__(self, image_hw3: np.ndarray):
        h, w, _ = image_hw3.shape
        # one wrapped column on each side, so that bilinear lookups are continuous across phi = +-pi
        padded = np.concatenate([image_hw3[:, -1:], image_hw3, image_hw3[:, :1]], 1).astype(np.float32)
        self.width = w
        self.tex = mi.Texture2f(mi.TensorXf(np.ascontiguousarray(padded)), use_accel=False,
                                filter_mode=dr.FilterMode.Linear, wrap_mode=dr.WrapMode.Clamp)

    def eval(self, d, active=True):
        phi = dr.atan2(d.y, d.x)
        theta = dr.safe_acos(d.z)
        u = ((phi * (0.5 / math.pi) + 0.5) * self.width + 1.0) / (self.width + 2)
        v = theta * (1.0 / math.pi)
        c = self.tex.eval(mi.Point2f(u, v), active)
        return mi.Color3f(c[0], c[1], c[2])


def needs_prefilter(env) -> bool:
    """Whether an environment emitter varies with direction (a ``constant`` one does not)."""
    return env is not None and "Constant" not in env.class_name()


__all__ = ["prefilter", "source_grid", "FilteredEnvironment", "needs_prefilter", "latlong_directions",
           "output_res"]
