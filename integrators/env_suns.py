"""Compact bright regions of an environment map (a sun in a sky image) taken out as suns, in numpy.

A cone integrator lights a point from a sky through the sphere of cones, each cone's transmittance a mean
over a cell of about 40 degrees: a sun a few degrees wide in the sky then lights through its cell's mean
transmittance, not along its own direction, and its shadows are lost (a hazy sun: 0.09-0.12 relative RMSE
against volpath, a gradient sky 0.04-0.05; README). Image-based lighting does the same as here: the sky's
light above a threshold in a compact region becomes a distant light of the region's power, direction and
angular size, traced by its own shadow cone, and the sky keeps the rest (its radiance there clipped to the
threshold, the colour kept), so that no light is counted twice or lost. A sun low over the horizon sits in
a bright aureole that the threshold joins to it: its disk is found at a higher threshold.

Units: radiance per texel (the environment's), solid angles in steradians, angles in degrees.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

__all__ = ["EnvSun", "split_suns", "env_without_suns", "SUN_RES", "SUN_THRESHOLD", "SUN_MAX_HALF_ANGLE_DEG",
           "SUN_MIN_POWER", "SUN_MAX_COUNT"]

#: the lat-long grid (width, height) on which suns are found: texels of 0.35 degrees, so that a sun's size
#: is its own down to that (a real sun is 0.27 degrees) rather than a texel of the prefilter's source grid
SUN_RES = (1024, 512)

#: a texel is part of a sun where its luminance exceeds this many times the sky's median (over solid angle)
SUN_THRESHOLD = 20.0
#: a bright region counts as a sun only if it lies within this angle (deg) of its centroid; wider ones are
#: the sky's, which the prefiltered cones already see as smooth
SUN_MAX_HALF_ANGLE_DEG = 15.0
#: and only if it carries at least this fraction of the environment's power (less is lit well enough by
#: the sphere of cones)
SUN_MIN_POWER = 0.02
#: at most this many suns, the most powerful ones (each costs a shadow cone per shading point); the others'
#: light stays in the sky
SUN_MAX_COUNT = 4

#: Rec. 709 relative luminance weights (``volcone.images.LUMINANCE_WEIGHTS``: the integrators import nothing
#: from the loaders' side)
_LUMA = np.array([0.2126, 0.7152, 0.0722])


@dataclass
class EnvSun:
    """A sun taken out of the sky: unit direction toward it, the half-angle (deg) of the uniform disk with the
    region's angular spread, and its power (RGB, radiance x solid angle: the irradiance on a plane facing it
    is power x (1 + cos half-angle) / 2)."""

    to_light: tuple
    half_angle_deg: float
    power: tuple


def _weighted_median(values: np.ndarray, weights: np.ndarray) -> float:
    order = np.argsort(values)
    c = np.cumsum(weights[order])
    return float(values[order][np.searchsorted(c, 0.5 * c[-1])])


def _components(mask: np.ndarray) -> np.ndarray:
    """Labels (h, w; 0 outside) of the connected regions of a lat-long mask, joined across the seam at
    phi = +-pi."""
    lab, n = ndimage.label(mask, structure=np.ones((3, 3)))
    parent = np.arange(n + 1)  # a region cut by the seam is one region: merge the labels that meet across it

    def root(i):
        while parent[i] != i:
            i = parent[i]
        return i

    for a, b in zip(lab[:, 0], lab[:, -1]):
        if a and b and root(a) != root(b):
            parent[root(a)] = root(b)
    return np.array([root(i) for i in range(n + 1)])[lab]


def _region_light(L, Y, m, t, omega):
    """(the light above the threshold ``t`` in region ``m``, in the texels' colour (n, 3); its luminance x
    solid angle per texel (n))."""
    excess = L[m] * (1.0 - t / Y[m])[:, None]
    return excess, (excess @ _LUMA) * omega[m]


def _about_centroid(dirs, m, w):
    """(the unit centroid of light ``w`` over region ``m``, the texels' angles from it (deg))."""
    c = (w[:, None] * dirs[m]).sum(0)
    c /= np.linalg.norm(c)
    return c, np.degrees(np.arccos(np.clip(dirs[m] @ c, -1.0, 1.0)))


def _half_angle(w, ang, omega_m) -> float:
    """The half-angle (deg) of the uniform disk with the second moment of light ``w`` at angles ``ang`` about
    its centroid, the texels' own extent counted (a region of one texel is as wide as the texel)."""
    texel = np.degrees(np.sqrt(omega_m / math.pi))
    return float(np.sqrt(2.0 * (w * (ang ** 2 + 0.5 * texel ** 2)).sum() / w.sum()))


def _cores(L, Y, m, t, dirs, omega, max_half_angle_deg):
    """[(mask, threshold)]: the compact parts of region ``m`` (above ``t``), looked for at twice the
    threshold, four times, ... where the region is wider than a sun (a low sun in its bright aureole: the two
    together reach past ``max_half_angle_deg``, the disk alone does not) or where its parts above twice the
    threshold are less than half as wide and hold half its light (a sun in a glow that is compact too)."""
    _, w = _region_light(L, Y, m, t, omega)
    _, ang = _about_centroid(dirs, m, w)
    compact = bool(ang.max() <= max_half_angle_deg)
    t2 = 2.0 * t
    if not Y[m].max() > t2:
        return [(m, t)] if compact else []
    lab = _components(m & (Y > t2))
    sub = [core for r in np.unique(lab[lab > 0])
           for core in _cores(L, Y, lab == r, t2, dirs, omega, max_half_angle_deg)]
    if not compact:
        return sub
    half = _half_angle(w, ang, omega[m])
    light, narrower = 0.0, True
    for mc, tc in sub:
        _, wc = _region_light(L, Y, mc, tc, omega)
        light += wc.sum()
        narrower &= _half_angle(wc, _about_centroid(dirs, mc, wc)[1], omega[mc]) < 0.5 * half
    return sub if sub and narrower and light >= 0.5 * w.sum() else [(m, t)]


def split_suns(L: np.ndarray, dirs: np.ndarray, omega: np.ndarray, threshold: float = SUN_THRESHOLD,
               max_half_angle_deg: float = SUN_MAX_HALF_ANGLE_DEG, min_power: float = SUN_MIN_POWER,
               max_count: int = SUN_MAX_COUNT):
    """(residual sky (h, w, 3), [EnvSun, ...]) of an environment's radiance ``L`` (h, w, 3) on a lat-long grid
    whose texels have directions ``dirs`` (h, w, 3) and solid angles ``omega`` (h, w).

    The texels brighter than ``threshold`` x the sky's median luminance form regions; a region within
    ``max_half_angle_deg`` of its power's centroid and with at least ``min_power`` of the environment's
    power becomes a sun: its light above the threshold (per texel L (1 - t / Y), Y the texel's luminance)
    is the sun's power, its direction that light's centroid, its half-angle sqrt(2 <angle^2>) about it (the
    uniform disk with the same second moment). A region wider than that, or with a much narrower core, is
    searched for compact cores at twice the threshold, four times, ... (:func:`_cores`): they are the suns,
    each with its light above its own threshold, if together they hold at least half of the region's light
    above the first one (a low sun in its aureole); else the region is a smooth bright part of the sky and
    stays in it. Of more than ``max_count`` suns the most powerful. The residual is L with the suns' light
    taken out. Without a sun the residual is L itself and the list is empty."""
    L = np.asarray(L, np.float64)
    Y = np.maximum(L @ _LUMA, 0.0)
    total = float((Y * omega).sum())
    if not total > 0:
        return L, []
    t = threshold * _weighted_median(Y.ravel(), omega.ravel())
    if not t > 0:  # a sky dark over half the sphere: the median of its bright half
        lit = Y > 0
        t = threshold * _weighted_median(Y[lit], omega[lit])
    lab = _components(Y > t)
    found = []
    for r in np.unique(lab[lab > 0]):
        region = lab == r
        cores = _cores(L, Y, region, t, dirs, omega, max_half_angle_deg)
        lights = [_region_light(L, Y, m, tc, omega) for m, tc in cores]
        if sum(w.sum() for _, w in lights) < 0.5 * _region_light(L, Y, region, t, omega)[1].sum():
            continue
        for (m, _), (excess, w) in zip(cores, lights):
            if w.sum() < min_power * total:
                continue
            c, ang = _about_centroid(dirs, m, w)
            power = tuple(float(x) for x in (excess * omega[m][:, None]).sum(0))
            found.append((float(w.sum()), m, excess,
                          EnvSun(tuple(float(x) for x in c), _half_angle(w, ang, omega[m]), power)))
    found.sort(key=lambda f: -f[0])
    residual = L.copy()
    for _, m, excess, _ in found[:max_count]:
        residual[m] -= excess
    return residual, [f[3] for f in found[:max_count]]


def _coarsen(L: np.ndarray, omega: np.ndarray, shape_hw) -> np.ndarray:
    """Mean radiance (h, w, 3) of blocks of a finer lat-long grid, weighted by the texels' solid angles."""
    h, w = shape_hw
    fy, fx = L.shape[0] // h, L.shape[1] // w
    wL = (L * omega[..., None]).reshape(h, fy, w, fx, 3).sum((1, 3))
    return wL / omega.reshape(h, fy, w, fx).sum((1, 3))[..., None]


def env_without_suns(env):
    """(the environment's radiance without its suns on :data:`.env_filter.SOURCE_RES` (h, w, 3), [EnvSun]):
    the suns found on the finer :data:`SUN_RES` grid, the rest averaged down to the prefilter's grid."""
    from .env_filter import SOURCE_RES, latlong_directions, source_grid

    L = source_grid(env, SUN_RES)
    dirs, omega = latlong_directions(*SUN_RES)
    residual, suns = split_suns(L, dirs, omega)
    return _coarsen(residual, omega, SOURCE_RES[::-1]), suns
