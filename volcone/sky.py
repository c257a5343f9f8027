"""A clear sky with its sun as a lat-long environment map for Mitsuba's ``envmap``, in numpy.

The sky's luminance follows the CIE standard clear sky (type 12 of ISO 15469 / CIE S 011: Perez's
gradation phi(Z) = 1 + a exp(b / cos Z) and indicatrix f(chi) = 1 + c (exp(d chi) - exp(d pi / 2)) + e
cos^2 chi, with a, b, c, d, e = -1, -0.32, 10, -3, 0.45; Z the zenith angle of the sky element, chi its
angle to the sun), a blue zenith turning white toward the horizon and the sun; the sun is a uniform disk of
a given angular radius and irradiance; below the horizon a grey ground lit by both. Units: radiance
(the scene's), angles in degrees, directions as unit 3-vectors in world space.

The map is in Mitsuba's ``envmap`` convention: texel (row, column) of an (h, w) map holds the radiance from
the local direction (sin t sin p, cos t, -sin t cos p), t = pi (row + 0.5) / h, p = 2 pi (column + 0.5) / w
(the map's up is local +y); :func:`sky_to_world` turns local +y onto the scene's up.
"""
from __future__ import annotations

import math

import numpy as np

from .images import LUMINANCE_WEIGHTS as _LUMA
from .vectors import unit

__all__ = ["clear_sky", "sky_to_world", "texel_directions", "CIE_CLEAR"]

#: the CIE standard clear sky's (a, b, c, d, e)
CIE_CLEAR = (-1.0, -0.32, 10.0, -3.0, 0.45)
_ZENITH_RGB = np.array([0.30, 0.48, 0.90])
_HORIZON_RGB = np.array([0.80, 0.85, 0.92])
_SUN_RGB = np.array([1.0, 0.96, 0.90])


def sky_to_world(up) -> np.ndarray:
    """The 3x3 rotation whose columns are world images of the map's local x, y (= ``up``), z."""
    y = unit(up, "sky: up")
    helper = np.array([1.0, 0.0, 0.0]) if abs(y[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = unit(np.cross(y, np.cross(helper, y)))
    return np.stack([x, y, np.cross(x, y)], 1)


def _local(t, p):
    """Mitsuba's envmap direction (local frame) at polar angle t and azimuth p (radians, broadcast)."""
    st = np.sin(t)
    return np.stack(np.broadcast_arrays(st * np.sin(p), np.cos(t), -st * np.cos(p)), -1)


def texel_directions(width: int, height: int, rotation: np.ndarray):
    """(world directions (h, w, 3), solid angle of each (h, w)) of the map's texel centres."""
    t = (np.arange(height) + 0.5) / height * math.pi
    p = (np.arange(width) + 0.5) / width * 2 * math.pi
    edges = np.linspace(0, math.pi, height + 1)
    omega = (2 * math.pi / width) * (np.cos(edges[:-1]) - np.cos(edges[1:]))
    return _local(t[:, None], p[None]) @ rotation.T, np.broadcast_to(omega[:, None], (height, width)).copy()


def clear_sky(up, to_sun, width: int = 1024, height: int = 512, sky_radiance: float = 1.0,
              sun_half_angle_deg: float = 0.5, sun_irradiance: float = 4 * math.pi,
              ground_albedo: float = 0.2, supersample: int = 4) -> np.ndarray:
    """(height, width, 3) float32: the clear sky over ``up`` with its sun toward ``to_sun``.

    ``sky_radiance``: the sky's mean luminance over the upper hemisphere; ``sun_irradiance``: the sun's
    irradiance on a plane facing it (as ``cone_light``'s: its disk's radiance is E / (pi sin^2 of its
    half-angle)), exact in the map whatever its texel size (each texel holds the disk's mean over it, from
    ``supersample``^2 sub-texels); the ground's radiance is ``ground_albedo`` x (the sky's and the sun's
    irradiance on it) / pi."""
    for name, v, lo in (("width", width, 4), ("height", height, 2), ("supersample", supersample, 1)):
        if not isinstance(v, (int, np.integer)) or v < lo:
            raise ValueError(f"sky: {name} must be an integer >= {lo}, got {v!r}")
    if not 0 < sun_half_angle_deg < 30:
        raise ValueError(f"sky: sun_half_angle_deg must be in (0, 30), got {sun_half_angle_deg!r}")
    up, sun = unit(up, "sky: up"), unit(to_sun, "sky: direction to the sun")
    rot = sky_to_world(up)
    d, om = texel_directions(width, height, rot)
    cz = d @ up
    a, b, c, dd, e = CIE_CLEAR
    chi = np.arccos(np.clip(d @ sun, -1.0, 1.0))
    zs = math.acos(float(np.clip(sun @ up, -1.0, 1.0)))
    f = 1 + c * (np.exp(dd * chi) - math.exp(dd * math.pi / 2)) + e * np.cos(chi) ** 2
    f_zen = 1 + c * (math.exp(dd * zs) - math.exp(dd * math.pi / 2)) + e * math.cos(zs) ** 2
    phi = 1 + a * np.exp(b / np.maximum(cz, 0.01))
    Y = np.where(cz > 0, f * phi / (f_zen * (1 + a * math.exp(b))), 0.0)
    s = np.clip(1 - cz, 0, 1) ** 2  # toward the horizon the sky whitens
    rgb = (1 - s)[..., None] * _ZENITH_RGB + s[..., None] * _HORIZON_RGB
    rgb = rgb / (rgb @ _LUMA)[..., None]
    L = Y[..., None] * rgb
    upper = cz > 0
    L *= sky_radiance / ((L @ _LUMA)[upper] * om[upper]).sum() * (2 * math.pi)
    # the sun: each texel's mean of the disk's radiance over its sub-texels
    th = math.radians(sun_half_angle_deg)
    radiance = sun_irradiance / (math.pi * math.sin(th) ** 2)
    # sub-texels only where a texel may reach the disk (within it plus a texel's diagonal)
    reach = th + math.hypot(math.pi / height, 2 * math.pi / width)
    rows, cols = np.nonzero((d @ sun) >= math.cos(min(reach, math.pi)))
    sub = (np.arange(supersample) + 0.5) / supersample
    t = (rows[:, None, None] + sub[None, :, None]) * (math.pi / height)
    p = (cols[:, None, None] + sub[None, None, :]) * (2 * math.pi / width)
    inside = (_local(t, p) @ rot.T @ sun) >= math.cos(th)
    cover = np.zeros((height, width))
    cover[rows, cols] = (inside * np.sin(t)).sum((1, 2)) / (np.sin(t).sum((1, 2)) + 1e-30)
    if cover.sum() == 0:  # a disk smaller than every sub-texel: its power in the texel that holds it
        k = np.unravel_index(np.argmax(d @ sun), cover.shape)
        cover[k] = 2 * math.pi * (1 - math.cos(th)) / om[k]
    # the power exactly that of the disk (radiance x its solid angle), whatever the sub-texels caught of it
    cover *= 2 * math.pi * (1 - math.cos(th)) / (cover * om).sum()
    L += (radiance * cover)[..., None] * _SUN_RGB / (_SUN_RGB @ _LUMA)
    # the ground: a grey diffuse plane lit by the sky and the sun above it
    E = float(((L @ _LUMA)[upper] * (cz * om)[upper]).sum()) - \
        float((radiance * cover * om * np.maximum(cz, 0))[upper].sum()) + sun_irradiance * max(0.0, float(sun @ up))
    L[~upper] = ground_albedo * E / math.pi * np.array([1.0, 1.0, 1.0])
    return L.astype(np.float32)
