"""cone_mc: the Monte Carlo cone reference against closed forms (homogeneous slabs) and against volpath."""
import math

import numpy as np
import pytest
from scipy import integrate

from slab import load_slab, slab_ao_closed_form, slab_scene, slab_shadow_closed_form
from helpers import VOLPATH, config_scene, error_chain as _chain, render_with


def _assert_mean_close(img, expected, rel_bias, what):
    """Pixels are independent estimates of one value: |mean - expected| within 4 standard errors + bias."""
    v = img[..., 0].ravel()  # grey scenes: the channels are equal
    se = v.std(ddof=1) / math.sqrt(v.size)
    print(f"{what}: ratio {v.mean() / expected:.4f} (stderr {se / expected:.4f})")
    assert abs(v.mean() - expected) <= 4 * se + rel_bias * expected


def _slab_isotropic_ambient(sigma_t, thickness, albedo):
    """Isotropic phase under a constant sky of radiance 1, seen head-on: light enters through both faces."""
    def ambient(s):  # (1/4 pi) int T dw = 1/2 int_0^1 (e^{-sigma s / mu} + e^{-sigma (d - s) / mu}) dmu
        return 0.5 * integrate.quad(lambda m: math.exp(-sigma_t * s / m) + math.exp(-sigma_t * (thickness - s) / m),
                                    1e-9, 1.0)[0]

    return albedo * integrate.quad(lambda s: sigma_t * math.exp(-sigma_t * s) * ambient(s), 0, thickness)[0]


@pytest.mark.parametrize("tau,d,half_angle", [(0.2, 10.0, 20.0), (1.0, 10.0, 5.0), (0.05, 20.0, 20.0)])
def test_slab_ao_converges_to_closed_form(tau, d, half_angle):
    """The cone_phase lobe, cosine-weighted rays: unbiased (the medium is homogeneous, the march exact)."""
    scene = slab_scene(tau, d, 0.8, "ao", half_angle, res=8)
    img = render_with("cone_mc", scene, spp=16, rays=64, hide_emitters=True)
    _assert_mean_close(img, slab_ao_closed_form(tau, d, 0.8, half_angle), 0.01, f"AO slab tau={tau} d={d}")


@pytest.mark.parametrize("tau", [0.05, 0.2, 1.0])
def test_slab_shadow_cone_light_and_directional(tau):
    """A 2-degree cone_light (uniform rays in its cone) and a directional light (one ray): the closed form."""
    cf = slab_shadow_closed_form(tau, 10.0, 0.8)
    img = render_with("cone_mc", slab_scene(tau, 10.0, 0.8, "shadow", res=8), spp=16, rays=16, hide_emitters=True)
    _assert_mean_close(img, cf, 0.01, f"cone_light slab tau={tau}")
    sun = {"sun": {"type": "directional", "direction": [0, 0, -1], "irradiance": 4 * math.pi}}
    img = render_with("cone_mc", load_slab(tau, 10.0, 0.8, {"type": "isotropic"}, sun), spp=16, hide_emitters=True)
    _assert_mean_close(img, cf, 0.005, f"directional slab tau={tau}")


@pytest.mark.parametrize("tau", [0.2, 1.0])
@pytest.mark.parametrize("w", [0.6, 1.0])
def test_slab_sphere_rays_isotropic_and_blendphase(tau, w):
    """Under a sky: the sphere-stratified rays for the isotropic part (w = 1: a plain isotropic phase), plus
    the cone lobe for blendphase(cone_phase, isotropic) of isotropic weight w."""
    phase = {"type": "isotropic"} if w == 1.0 else {
        "type": "blendphase", "weight": w, "phase_0": {"type": "cone_phase", "half_angle": 20.0},
        "phase_1": {"type": "isotropic"}}
    scene = load_slab(tau, 10.0, 0.8, phase, {"sky": {"type": "constant", "radiance": 1.0}})
    cf = w * _slab_isotropic_ambient(tau, 10.0, 0.8) + (1 - w) * slab_ao_closed_form(tau, 10.0, 0.8, 20.0)
    _assert_mean_close(render_with("cone_mc", scene, spp=8, rays=8, hide_emitters=True), cf, 0.01,
                       f"w={w} slab tau={tau}")


def test_empty_medium_gives_exactly_the_background():
    scene = slab_scene(sigma_t=0.0, model="ao", res=4)
    np.testing.assert_array_equal(render_with("cone_mc", scene, hide_emitters=False), 1.0)
    np.testing.assert_array_equal(render_with("cone_mc", scene, hide_emitters=True), 0.0)


@pytest.mark.slow
def test_converges_to_volpath_on_a_real_volume():
    """vis_male (opaque bone, AO), 8x downsampled, 16x16, against volpath (max_depth 2, 2 seeds x 64 spp).

    Measured (noise-corrected relative RMSE against this small reference, 3 reference seeds; against a
    2048 spp one in brackets): rays 4 at 4 spp 0.40-0.45 (0.38-0.43); defaults (16 rays, 0.5 voxel ray
    and primary steps, max_step_depth 0.5) at 16 spp 0.20-0.26 (0.19-0.23, mean +5 %: the 0.5 voxel ray
    steps through ~18 optical depths per step); 0.1 voxel steps at 16 spp 0.11-0.16 (0.14-0.15; 0.08-0.09
    at 32 spp, mean within 1 %). Thresholds: the largest measured value x 1.3.
    """
    from volcone.reference.metrics import relative_noise_corrected_rmse

    scene = config_scene("vis_male", volume={"downsample": 8})
    a, b = (render_with(VOLPATH, scene, spp=64, seed=s) for s in (11, 12))
    ref, ref_se = 0.5 * (a + b), 0.5 * np.abs(a - b)
    assert np.sqrt(np.mean(ref_se ** 2)) / ref.mean() < 0.25

    def err(spp, **params):
        img = render_with("cone_mc", scene, spp=spp, seed=3, hide_emitters=True, **params)
        assert np.all(np.isfinite(img)) and img.min() >= 0
        return relative_noise_corrected_rmse(img, ref, ref_se)

    coarse = err(4, rays=4)
    default = err(16)
    fine = err(16, ray_step=0.1, step_size=0.1)
    print(f"cone_mc vs volpath, rel RMSE (noise-corrected): rays 4 @ 4 spp {coarse:.3f}, defaults @ 16 spp "
          f"{default:.3f}, 0.1 voxel steps @ 16 spp {fine:.3f}")
    assert fine < default < coarse
    assert default < 0.34
    assert fine < 0.21


def test_same_seed_same_image_and_finite_on_a_mixed_scene():
    """bonsai: blendphase under a sky plus a sun (every kind of ray), tiny."""
    scene = config_scene("bonsai", res=6, volume={"downsample": 8})
    a = render_with("cone_mc", scene, spp=1, seed=3, rays=2)
    b = render_with("cone_mc", scene, spp=1, seed=3, rays=2)
    np.testing.assert_array_equal(a, b)
    assert np.all(np.isfinite(a)) and a.min() >= 0 and a.max() > 0
    assert not np.array_equal(a, render_with("cone_mc", scene, spp=1, seed=4, rays=2))


def test_refusals_name_the_plugin():
    import mitsuba as mi

    scene = mi.load_dict({"type": "scene", "slab": {"type": "cube", "bsdf": {"type": "null"},
                                                    "interior": {"type": "homogeneous", "sigma_t": 1.0}},
                          "lamp": {"type": "point", "position": [0, 0, 5]},
                          "sensor": {"type": "perspective", "film": {"type": "hdrfilm", "width": 4, "height": 4}}})
    with pytest.raises(Exception) as e:
        render_with("cone_mc", scene)
    assert "cone_mc: emitter plugin" in _chain(e.value)


@pytest.mark.parametrize("params,word", [({"rays": 0}, "rays"), ({"ray_step": -1.0}, "ray_step"),
                                         ({"shade_at": "x"}, "shade_at"), ({"step_size": 0.0}, "step_size"),
                                         ({"ray_termination": 2.0}, "ray_termination")])
def test_bad_parameters_name_the_parameter(params, word):
    import mitsuba as mi

    with pytest.raises(Exception) as e:
        mi.load_dict({"type": "cone_mc", **params})
    assert f"cone_mc: {word}=" in _chain(e.value)
