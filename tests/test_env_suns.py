"""Suns taken out of an environment map (integrators/env_suns.py): what is found, and that no light is lost."""
from __future__ import annotations

import math

import numpy as np
import pytest

from volcone.integrators.env_filter import latlong_directions
from volcone.integrators.env_suns import SUN_MAX_HALF_ANGLE_DEG, split_suns

W, H = 512, 256


def _grid():
    d, om = latlong_directions(W, H)
    return d, om


def _gradient():
    v = (np.arange(H) + 0.5) / H
    return np.broadcast_to((0.3 + 0.7 * (1 - v))[:, None, None] * np.array([0.6, 0.8, 1.0]), (H, W, 3)).copy()


def _blob(d, centre, sigma_deg, peak):
    """A Gaussian blob of radiance about a unit direction: (h, w) weights."""
    ang = np.degrees(np.arccos(np.clip(d @ np.asarray(centre) / np.linalg.norm(centre), -1, 1)))
    return peak * np.exp(-0.5 * (ang / sigma_deg) ** 2)


def _power(L, om):
    return (L * om[..., None]).sum((0, 1))


def test_a_smooth_sky_has_no_sun():
    d, om = _grid()
    L = _gradient()
    res, suns = split_suns(L, d, om)
    assert suns == [] and np.array_equal(res, L)


def test_a_hazy_sun_is_found_where_it_is_as_wide_as_it_is_and_keeps_the_light():
    d, om = _grid()
    centre = np.array([0.4, -0.3, 0.6])
    centre = centre / np.linalg.norm(centre)
    blob = _blob(d, centre, 1.5, 500.0)
    L = _gradient() + blob[..., None] * np.array([1.0, 0.9, 0.7])
    res, suns = split_suns(L, d, om)
    assert len(suns) == 1
    s = suns[0]
    assert math.degrees(math.acos(min(1.0, float(np.dot(s.to_light, centre))))) < 0.2
    # a Gaussian of sigma 1.5 degrees has <angle^2> = 2 sigma^2: the uniform disk of that moment is 2 sigma wide
    # (its tails below the threshold stay in the sky)
    assert 2.4 < s.half_angle_deg < 3.1, s.half_angle_deg
    np.testing.assert_allclose(_power(res, om) + np.asarray(s.power), _power(L, om), rtol=1e-9)
    assert np.all(res >= 0) and res.max() < 30 * np.median(res)  # the sky keeps no bright spot
    assert s.power[2] < s.power[0]  # the sun's colour is the blob's


def test_a_sun_across_the_seam_is_one_sun():
    d, om = _grid()
    centre = np.array([-1.0, 0.0, 0.2])  # phi = pi: the lat-long seam
    L = _gradient() + _blob(d, centre / np.linalg.norm(centre), 1.0, 800.0)[..., None]
    _, suns = split_suns(L, d, om)
    assert len(suns) == 1
    assert float(np.dot(suns[0].to_light, centre / np.linalg.norm(centre))) > math.cos(math.radians(0.3))


def test_wide_or_faint_bright_regions_stay_in_the_sky():
    d, om = _grid()
    wide = _gradient() + _blob(d, [0, 0, 1], 12.0, 200.0)[..., None]  # reaches past the largest sun
    faint = _gradient()
    faint[10, 40] += 50.0  # brighter than the threshold, but a negligible part of the sky's power
    for L in (wide, faint):
        res, suns = split_suns(L, d, om)
        assert suns == [] and np.array_equal(res, L)
    assert SUN_MAX_HALF_ANGLE_DEG < 3 * 12.0


def test_two_suns_are_two_suns():
    d, om = _grid()
    a, b = np.array([0.0, 1.0, 0.3]), np.array([0.5, -0.5, 0.5])
    blobs = _blob(d, a / np.linalg.norm(a), 1.0, 400.0) + _blob(d, b / np.linalg.norm(b), 1.0, 800.0)
    L = _gradient() + blobs[..., None]
    res, suns = split_suns(L, d, om)
    assert len(suns) == 2
    np.testing.assert_allclose(_power(res, om) + sum(np.asarray(s.power) for s in suns), _power(L, om), rtol=1e-9)


@pytest.mark.parametrize("texel", [(300, 900), (5, 17)])
def test_a_sun_of_one_texel_of_a_sharp_map_is_as_small_as_the_map_allows(texel):
    """A 2048 x 1024 sky with its sun in one texel (0.18 degrees; near the pole too): found on the 1024 x 512
    grid with its half-angle below half a degree and its power (the environment read through Mitsuba)."""
    import mitsuba as mi

    from volcone.integrators.env_filter import SOURCE_RES
    from volcone.integrators.env_suns import env_without_suns

    img = np.repeat(np.repeat(_gradient()[::2, ::2], 8, 0), 8, 1).astype(np.float32)  # (1024, 2048)
    th = (texel[0] + 0.5) / 1024 * math.pi
    omega = (2 * math.pi / 2048) * (math.pi / 1024) * math.sin(th)
    img[texel] += 3.0 / omega  # a power of 3: about a third of the sky's
    # turned so that the map's pole is world +z, the grids' (Mitsuba's own is +y)
    env = mi.load_dict({"type": "envmap", "bitmap": mi.Bitmap(img),
                        "to_world": mi.ScalarTransform4f().rotate([1, 0, 0], -90)})
    res, suns = env_without_suns(env)
    assert res.shape == (SOURCE_RES[1], SOURCE_RES[0], 3)
    assert len(suns) == 1 and suns[0].half_angle_deg < 0.5, suns
    # the sun's power is the texel's radiance over its solid angle (Mitsuba's envmap interpolates bilinearly)
    assert np.mean(suns[0].power) == pytest.approx(3.0, rel=0.25)


def test_of_many_suns_the_most_powerful_are_kept_and_the_rest_stays_in_the_sky():
    d, om = _grid()
    L = _gradient()
    centres = [np.array([math.cos(a), math.sin(a), 0.3]) for a in np.linspace(0, 2 * math.pi, 6, endpoint=False)]
    for k, c in enumerate(centres):
        L = L + _blob(d, c / np.linalg.norm(c), 1.0, 300.0 * (k + 1))[..., None]
    res, suns = split_suns(L, d, om, max_count=4)
    assert len(suns) == 4
    kept = sorted(int(np.argmax([np.dot(s.to_light, c / np.linalg.norm(c)) for c in centres])) for s in suns)
    assert kept == [2, 3, 4, 5]
    np.testing.assert_allclose(_power(res, om) + sum(np.asarray(s.power) for s in suns), _power(L, om), rtol=1e-9)
    assert res.max() > 100  # the two faintest stay in the sky


def _cap_power(env, centre, radius_deg, n=400, m=720) -> float:
    """The luminance x solid angle of the environment (read through Mitsuba, as volpath sees it) within
    ``radius_deg`` of ``centre``, on a fine polar grid about it."""
    import drjit as dr
    import mitsuba as mi

    from volcone.integrators.env_suns import _LUMA

    c = np.asarray(centre, float) / np.linalg.norm(centre)
    x = np.cross(c, [1.0, 0.0, 0.0] if abs(c[0]) < 0.9 else [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(c, x)
    th = (np.arange(n) + 0.5) / n * math.radians(radius_deg)
    ph = (np.arange(m) + 0.5) / m * 2 * math.pi
    T, P = np.meshgrid(th, ph, indexing="ij")
    d = np.sin(T)[..., None] * (np.cos(P)[..., None] * x + np.sin(P)[..., None] * y) + np.cos(T)[..., None] * c
    d = d.reshape(-1, 3).astype(np.float32)
    si = dr.zeros(mi.SurfaceInteraction3f, len(d))
    si.wi = -mi.Vector3f(d[:, 0], d[:, 1], d[:, 2])
    Y = np.array(env.eval(si)).T @ _LUMA
    return float((Y * (np.sin(T) * (th[1] - th[0]) * (ph[1] - ph[0])).ravel()).sum())


@pytest.mark.parametrize("elevation_deg", [5.0, 9.0, 30.0, 89.9])
def test_a_low_or_high_sun_is_one_sun_with_the_power_of_the_sky_there(elevation_deg):
    """The clear sky (volcone/sky.py) with a one-degree sun. Low over the horizon its circumsolar aureole is
    above the threshold too, and sun and aureole together reach past the largest sun (16 degrees at 9
    degrees up): the disk alone is found at a higher threshold and the aureole stays in the sky (before, no
    sun was found, and the sphere cones lit it through their sub-cones' prefiltered sky: hydrogen_atom_sk1
    of ``volcone sweep --skies`` 0.22 relative RMSE at 16 spp). At the zenith, the map's pole, the texels'
    sub-samples are weighted by their solid angles (a plain mean: 1.13x the power there). Either way the
    sun's power is that of the environment within a degree of its disk, as Mitsuba reads it (its bilinear
    lookup halves a sun at the pole: volpath sees that too), less the aureole there."""
    import mitsuba as mi

    from volcone.integrators.env_suns import env_without_suns
    from volcone.scene import _clear_sky_dict

    el, az = math.radians(elevation_deg), 0.6
    to_sun = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
    li = {"sun_direction": list(-to_sun), "ambient": 1.0, "sun_half_angle": 1.0, "sun_irradiance": 4 * math.pi * 0.8}
    env = mi.load_dict(_clear_sky_dict(li, (0.0, 0.0, 1.0)))
    res, suns = env_without_suns(env)
    assert len(suns) == 1, suns
    s = suns[0]
    assert math.degrees(math.acos(min(1.0, float(np.dot(s.to_light, to_sun))))) < 0.3
    assert 0.8 < s.half_angle_deg < 1.6, s.half_angle_deg
    assert 0.95 < np.mean(s.power) / _cap_power(env, to_sun, 2.0) < 1.0
    assert res.max() < 0.05 * np.mean(s.power) / (math.pi * math.radians(1.0) ** 2)  # no disk left in the sky


def test_a_sun_in_a_wide_glow_is_taken_out_and_the_glow_stays():
    """A compact sun in a wide bright glow that the threshold joins to it: the sun alone is a sun, its power
    the light above its own threshold, the glow the sky's; the light is all kept."""
    d, om = _grid()
    c = np.array([0.3, 0.5, 0.4])
    c = c / np.linalg.norm(c)
    glow = _blob(d, c, 10.0, 40.0)
    sun = _blob(d, c, 0.6, 5000.0)
    L = _gradient() + (glow + sun)[..., None]
    res, suns = split_suns(L, d, om)
    assert len(suns) == 1 and suns[0].half_angle_deg < 3.0, suns
    sun_power = (sun * om).sum()
    assert np.mean(suns[0].power) == pytest.approx(sun_power, rel=0.15)
    np.testing.assert_allclose(_power(res, om) + np.asarray(suns[0].power), _power(L, om), rtol=1e-9)
