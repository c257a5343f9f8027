"""sat (Schlegel et al. 2011 extinction-based shading): SAT box sums, the slab against its own model and the
closed form, shadows, refusals, a real config."""
import math

import numpy as np
import pytest

from slab import centre_value, slab_ao_closed_form, slab_scene, slab_shadow_closed_form
from helpers import config_scene, error_chain as _chain, render_with


# ---------------------------------------------------------------- the table


def _device_box_integrals(sigma, spacing, box_min, lo, hi):
    import mitsuba as mi

    from volcone.integrators.sat import DeviceSAT

    class Grid:
        sigma_t = sigma
        dims_xyz = (sigma.shape[2], sigma.shape[1], sigma.shape[0])
        spacing_xyz = spacing

    Grid.box_min = box_min
    sat = DeviceSAT(Grid)
    return np.array(sat.box_integral([mi.Float64(lo[:, k]) for k in range(3)],
                                     [mi.Float64(hi[:, k]) for k in range(3)]))


def test_box_integral_matches_direct_overlap_sum():
    """Arbitrary (sub-voxel, partly outside) boxes on an anisotropic grid: exact to rounding."""
    from volcone.integrators.sat import box_integral_numpy, build_sat

    rng = np.random.default_rng(0)
    sigma = rng.random((5, 6, 7)).astype(np.float32)
    spacing, box_min = (1.0, 2.0, 0.5), (-1.0, -2.0, 0.0)
    s = build_sat(sigma)
    assert s.shape == (6, 7, 8) and s.dtype == np.float64
    assert s[-1, -1, -1] == pytest.approx(float(sigma.astype(np.float64).sum()), rel=1e-12)
    ext = np.array([7.0, 12.0, 2.5])
    lo = np.array(box_min) - 0.3 * ext + rng.random((200, 3)) * 1.1 * ext
    hi = lo + rng.random((200, 3)) * 0.6 * ext
    got = _device_box_integrals(sigma, spacing, box_min, lo, hi)
    want = np.array([box_integral_numpy(sigma, spacing, box_min, a, b) for a, b in zip(lo, hi)])
    np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-10)
    assert np.count_nonzero(want == 0) > 0 and np.count_nonzero(want) > 100  # both cases were probed


def test_float64_keeps_small_boxes_in_a_large_volume():
    """A one-voxel box at the far corner of a 96^3 volume of extinction 50: float32 prefix sums (~4e7) would
    lose it (error ~ 4e7 * 6e-8 * 8 corners); the float64 table gets it to 1e-9."""
    sigma = np.full((96, 96, 96), 50.0, np.float32)
    sigma[-1, -1, -1] = 0.25
    lo = np.array([[95.0, 95.0, 95.0], [94.5, 95.25, 95.0]])
    hi = lo + np.array([[1.0, 1.0, 1.0], [0.5, 0.5, 0.25]])
    got = _device_box_integrals(sigma, (1.0, 1.0, 1.0), (0.0, 0.0, 0.0), lo, hi)
    np.testing.assert_allclose(got, [0.25, 50.0 * 0.5 * 0.5 * 0.25], rtol=1e-9)


def test_cube_mean_chord_constant():
    from volcone.integrators.sat import CUBE_MEAN_CHORD

    v = np.random.default_rng(3).normal(size=(400000, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    mc = float(np.mean(1 / np.abs(v).max(1)))
    assert abs(mc - CUBE_MEAN_CHORD) < 2e-3


def test_cuboid_geometry_covers_the_cone():
    from volcone.integrators.sat import cuboid_geometry

    d = np.array([0.3, -0.5, 0.8])
    d /= np.linalg.norm(d)
    g = cuboid_geometry(d, 3.0)
    assert g["axis"] == 2 and g["sign"] == 1.0 and g["len_per_axial"] == pytest.approx(1 / d[2])
    for j, (lo, hi) in g["cross"].items():
        assert lo < d[j] / d[2] < hi  # the axis lies inside the cuboid's cross-section
    assert cuboid_geometry(-d, 3.0)["sign"] == -1.0


# ---------------------------------------------------------------- exact cases and closed forms


def test_empty_medium_gives_exactly_the_background():
    scene = slab_scene(sigma_t=0.0, model="ao")
    np.testing.assert_array_equal(render_with("sat", scene, hide_emitters=False), 1.0)
    np.testing.assert_array_equal(render_with("sat", scene, hide_emitters=True), 0.0)


def _slab_ao_model(tau, d, albedo, voxel, shells, step, weighting):
    """The method's own value for the slab, by quadrature: cube sums tau (2r)^2 * (z-overlap), shells weighted
    as documented in SATIntegrator, primary integral int tau e^{-tau s} e^{-tau_AO(s)} ds."""
    from volcone.integrators.sat import CUBE_MEAN_CHORD

    r = np.arange(1, shells + 1) * step * voxel
    s = (np.arange(2000) + 0.5) / 2000 * d
    zp = d / 2 - s[:, None]
    cube = tau * (2 * r) ** 2 * (np.minimum(zp + r, d / 2) - np.maximum(zp - r, -d / 2))
    shell = np.diff(np.concatenate([np.zeros((len(s), 1)), cube], 1), axis=1)
    if weighting == "chord":
        tau_ao = np.sum(shell / (8 * (r ** 3 - (r - step * voxel) ** 3)), 1) * CUBE_MEAN_CHORD * step * voxel
    else:
        ri = np.arange(1, shells + 1) * step
        tau_ao = np.sum(shell / voxel ** 2 / ri ** 2, 1) / (shells * step) ** 2
    return albedo * float(np.mean(tau * np.exp(-tau * s) * np.exp(-tau_ao))) * d


@pytest.mark.parametrize("weighting,tau,band", [("chord", 0.05, (0.70, 0.85)), ("chord", 0.2, (0.22, 0.31)),
                                                ("reimpl", 0.05, (0.50, 0.63)), ("reimpl", 0.2, (0.06, 0.095))])
def test_slab_ao_matches_its_model_and_over_occludes(weighting, tau, band):
    """The renderer reproduces the method's own slab value to 1 %. Against the cone_phase closed form it is
    far too dark (measured ratio 0.77 / 0.26 chord, 0.56 / 0.077 reimpl at tau = 0.05 / 0.2 per unit, d = 10,
    shells of 1 world unit): omnidirectional occlusion sees the slab behind and beside the point."""
    from volcone.integrators.scene_lighting import medium_grid

    scene = slab_scene(tau, 10.0, 0.8, "ao", 20.0)
    voxel = float(min(medium_grid(scene).spacing_xyz))
    step = 1.0 / voxel  # shells of 1 world unit
    got = centre_value(render_with("sat", scene, hide_emitters=True, shell_step=step, ao_weighting=weighting,
                                   step_size=0.05))
    model = _slab_ao_model(tau, 10.0, 0.8, voxel, 15, step, weighting)
    ratio = got / slab_ao_closed_form(tau, 10.0, 0.8, 20.0)
    print(f"sat slab AO {weighting} tau={tau}: render/model {got / model:.4f}, render/closed form {ratio:.3f}")
    assert abs(got / model - 1) < 0.01
    assert band[0] < ratio < band[1]


@pytest.mark.parametrize("tau", [0.05, 0.2, 1.0])
def test_slab_shadow_against_closed_form(tau):
    """Overhead sun: the cuboids see the laterally infinite slab exactly; only the primary march's step is
    left (step_size 0.05 voxel: within 1.5 %)."""
    got = centre_value(render_with("sat", slab_scene(tau, 10.0, 0.8, "shadow"), hide_emitters=True, step_size=0.05,
                                   shadow_step=0.1, shadow_initial_step=0.0))
    assert abs(got / slab_shadow_closed_form(tau, 10.0, 0.8) - 1) < 0.015


def test_oblique_slab_shadow_uses_the_ray_length():
    """Sun 40 degrees from the normal: optical depth tau s / cos(40) (cuboid mean x ray length), closed form
    albedo (1 - e^{-tau d (1 + 1/mu)}) / (1 + 1/mu)."""
    tau, d, mu = 0.2, 10.0, math.cos(math.radians(40.0))
    got = centre_value(render_with("sat", slab_scene(tau, d, 0.8, "shadow", sun_zenith_deg=40.0), hide_emitters=True,
                                   step_size=0.05, shadow_step=0.1, shadow_initial_step=0.0))
    k = 1 + 1 / mu
    assert abs(got / (0.8 * (1 - math.exp(-tau * d * k)) / k) - 1) < 0.015


def test_initial_gap_drops_self_shadowing():
    """With the re-implementation's gap (2 voxels = the whole 10-unit slab here) no shadow is left:
    albedo (1 - e^{-tau d}) exactly, up to the primary step."""
    tau = 0.2
    got = centre_value(render_with("sat", slab_scene(tau, 10.0, 0.8, "shadow"), hide_emitters=True, step_size=0.05))
    assert abs(got / (0.8 * (1 - math.exp(-tau * 10.0))) - 1) < 0.01


def test_occlusion_increases_with_density():
    """AO and shadow factors (value / unoccluded value albedo (1 - e^{-tau d})) fall as tau grows."""
    for model, params in (("ao", {"shell_step": 0.2}), ("shadow", {"shadow_initial_step": 0.0})):
        f = []
        for tau in (0.02, 0.1, 0.5):
            v = centre_value(render_with("sat", slab_scene(tau, 10.0, 0.8, model), hide_emitters=True, **params))
            f.append(v / (0.8 * (1 - math.exp(-10.0 * tau))))
        assert 1.0 >= f[0] > f[1] > f[2] > 0, (model, f)


# ---------------------------------------------------------------- real configs, refusals


@pytest.mark.parametrize("name", ["vis_male", "bonsai"])
def test_real_config_finite_and_deterministic(name):
    scene = config_scene(name, volume={"downsample": 8})
    a = render_with("sat", scene, seed=3, hide_emitters=True)
    b = render_with("sat", scene, seed=3, hide_emitters=True)
    np.testing.assert_array_equal(a, b)
    assert np.all(np.isfinite(a)) and a.min() >= 0 and a.max() > 0


def test_refusals_name_the_plugin():
    import mitsuba as mi

    scene = mi.load_dict({"type": "scene", "sky": {"type": "constant"},
                          "sensor": {"type": "perspective", "film": {"type": "hdrfilm", "width": 4, "height": 4}}})
    with pytest.raises(Exception) as e:
        render_with("sat", scene)
    assert "sat: the scene has no shape with an interior medium" in _chain(e.value)
    wide = slab_scene(0.2, model="shadow", sun_half_angle=50.0)
    with pytest.raises(Exception) as e:
        render_with("sat", wide)
    assert "sat: light" in _chain(e.value) and "below 45 deg" in _chain(e.value)


@pytest.mark.parametrize("params,word", [({"shells": 0}, "shells"), ({"shell_step": 0.0}, "shell_step"),
                                         ({"ao_weighting": "x"}, "ao_weighting"), ({"step_size": -1.0}, "step_size"),
                                         ({"shadow_step": "a"}, "shadow_step")])
def test_bad_parameters_name_the_parameter(params, word):
    import mitsuba as mi

    with pytest.raises(Exception) as e:
        mi.load_dict({"type": "sat", **params})
    assert f"sat: {word}=" in _chain(e.value)
