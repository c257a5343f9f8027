"""The environment prefiltered per cone (integrators/env_filter.py), and gaussian_cone under skies with a sun."""
from __future__ import annotations

import math

import numpy as np
import pytest

from helpers import VOLPATH, render_with


def _sky(sun: bool, W=256, H=128):
    """A lat-long sky: a blue gradient, with a hazy sun of about 1.5 texels' radius (~2 degrees) if asked."""
    import mitsuba as mi

    return mi.Bitmap(_sky_image(sun, W, H))


def _sky_image(sun: bool, W=256, H=128):
    v = (np.arange(H) + 0.5) / H
    img = np.zeros((H, W, 3), np.float32)
    img[:] = (0.3 + 0.7 * (1 - v))[:, None, None] * np.array([0.6, 0.8, 1.0])
    if sun:
        yy, xx = np.mgrid[0:H, 0:W]
        img += (300.0 * np.exp(-((yy - 35) ** 2 + (xx - 70) ** 2) / (2 * 1.5 ** 2)))[..., None].astype(np.float32)
    return img


def _env(sun: bool):
    import mitsuba as mi

    return mi.load_dict({"type": "envmap", "bitmap": _sky(sun), "to_world": mi.ScalarTransform4f().rotate([1, 0, 0], -90)})


@pytest.mark.parametrize("kind,half_angle", [("uniform", 41.4), ("cosine", 20.0), ("uniform", 3.0)])
def test_prefilter_preserves_the_environment_energy(kind, half_angle):
    from volcone.integrators.env_filter import SOURCE_RES, _env_on_grid, latlong_directions, prefilter

    env = _env(True)
    src = _env_on_grid(env, *SOURCE_RES)
    _, om = latlong_directions(*SOURCE_RES)
    f = prefilter(env, half_angle, kind)
    _, om2 = latlong_directions(f.shape[1], f.shape[0])
    total = (src * om[..., None]).sum((0, 1))
    np.testing.assert_allclose((f * om2[..., None]).sum((0, 1)), total, rtol=0.01)
    if half_angle > 10:
        assert f.max() < 0.1 * src.max()  # the sun is spread over the kernel


def test_filtered_constant_is_constant_and_lookup_wraps():
    import drjit as dr
    import mitsuba as mi

    from volcone.integrators.env_filter import FilteredEnvironment

    img = np.full((16, 32, 3), 0.7)
    img[..., 0] = np.linspace(0, 1, 32)[None]  # a ramp in phi: continuous across the seam by construction
    fe = FilteredEnvironment(img)
    phi = np.linspace(-math.pi, math.pi, 101)
    d = mi.Vector3f(np.cos(phi).astype(np.float32), np.sin(phi).astype(np.float32), np.zeros(101, np.float32))
    c = np.array(fe.eval(d))
    assert np.allclose(c[1], 0.7, atol=1e-6) and np.all(np.isfinite(c))
    dr.eval()


def _blob_scene(sun: bool, phase: dict, res=24):
    import mitsuba as mi

    T = mi.ScalarTransform4f
    n = 24
    c = (np.arange(n) + 0.5) / n
    z, y, x = np.meshgrid(c, c, c, indexing="ij")
    r = np.sqrt((x - .5) ** 2 + (y - .5) ** 2 + (z - .5) ** 2)
    grid = np.where(r < 0.42, 12.0 * (1.1 - r), 0.0).astype(np.float32)
    return mi.load_dict({
        "type": "scene", "env": {"type": "envmap", "bitmap": _sky(sun), "to_world": T().rotate([1, 0, 0], -90)},
        "sensor": {"type": "perspective", "fov": 40,
                   "to_world": T().look_at(origin=[0, -4.2, 1.2], target=[0, 0, 0], up=[0, 0, 1]),
                   "film": {"type": "hdrfilm", "width": res, "height": res, "pixel_format": "rgb"},
                   "sampler": {"type": "independent"}},
        "vol": {"type": "cube", "bsdf": {"type": "null"},
                "interior": {"type": "heterogeneous", "albedo": 0.8, "phase": phase,
                             "sigma_t": {"type": "gridvolume", "grid": mi.VolumeGrid(grid[..., None]),
                                         "to_world": T().translate([-1, -1, -1]) @ T().scale(2)}}}})


def _sharp_sky():
    """The gradient sky on a 1024 x 512 map with a sun of 3 x 3 texels (about half a degree) 35 degrees from the
    zenith: the sun carries about a third of the sky's power."""
    import mitsuba as mi

    img = np.repeat(np.repeat(_sky_image(False), 4, 0), 4, 1)
    img[140:143, 280:283] += 2e4
    return mi.Bitmap(img)


# Measured (24x24, volpath 2 x 512 spp, gaussian_cone 64 spp; relative RMSE on the object): hazy sun, iso
# 0.022 with its sun taken out of the sky (`env_suns`) and the sky read per sub-cone (`sphere_radiance`),
# 0.036 read per cone, 0.094 with the sun lit through the sphere cones, 0.40 on the cone axes (`env_prefilter`
# false); hg(0.4) 0.039 / 0.119 / 0.43 (its sky read per cone); the half-degree sun 0.018 against 0.21 lit
# through the sphere cones. The gradient sky without a sun (session 5): iso 0.048, hg 0.053.
@pytest.mark.slow
@pytest.mark.parametrize("sky,phase,limit", [("hazy", {"type": "isotropic"}, 0.06), ("hazy", {"type": "hg", "g": 0.4}, 0.065),
                                              ("sharp", {"type": "isotropic"}, 0.05)], ids=["hazy-iso", "hazy-hg", "sharp-iso"])
def test_sky_with_a_sun_against_volpath(sky, phase, limit, monkeypatch):
    import sys

    if sky == "sharp":
        monkeypatch.setattr(sys.modules[__name__], "_sky", lambda sun: _sharp_sky())
    scene = _blob_scene(True, phase)
    a = render_with(VOLPATH, scene, spp=512, seed=1)
    b = render_with(VOLPATH, scene, spp=512, seed=2)
    ref = 0.5 * (a + b)
    fg = ref.mean(-1) > 0.02 * np.percentile(ref.mean(-1), 99)
    m = ref[fg].mean()
    noise = np.sqrt((((a - b) / 2)[fg] ** 2).mean()) / m  # the reference's own relative noise
    assert noise < 0.035, noise

    def err(img):
        return np.sqrt(max(((img - ref)[fg] ** 2).mean() - noise ** 2 * m ** 2, 0.0)) / m

    with_suns = render_with("gaussian_cone", scene, spp=64, seed=3, hide_emitters=True)
    through_cells = render_with("gaussian_cone", scene, spp=64, seed=3, hide_emitters=True, env_suns=False)
    errs = (err(with_suns), err(through_cells))
    print(f"{sky} {phase['type']}: with its sun {errs[0]:.4f}, through the sphere cones {errs[1]:.4f} "
          f"(reference noise {noise:.4f})")
    assert errs[0] < limit and abs(with_suns[fg].mean() / m - 1) < 0.03, errs
    assert errs[1] > 2 * errs[0], errs  # the sun's shadow is what its own cone gives
    if sky == "hazy" and phase["type"] == "isotropic":
        on_axis = render_with("gaussian_cone", scene, spp=64, seed=3, hide_emitters=True, env_prefilter=False)
        assert err(on_axis) > 4 * errs[0]  # the sun on a few cone axes is what the filter removes
        per_cone = render_with("gaussian_cone", scene, spp=64, seed=3, hide_emitters=True, sphere_radiance="cone")
        assert err(per_cone) > 1.3 * errs[0]  # the sky's light and its transmittance vary together in a cell
