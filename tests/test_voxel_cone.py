"""voxel_cone: the box mipmap, its lookups, exact cases and the measured bias on homogeneous slabs."""

import numpy as np
import pytest

from slab import centre_value, slab_ao_closed_form, slab_scene, slab_shadow_closed_form
from helpers import config_scene, error_chain as _chain, render_with


def test_mipmap_is_a_zero_padded_box_filter():
    from volcone.integrators.voxel_cone import build_mipmap

    rng = np.random.default_rng(3)
    a = rng.random((5, 6, 7)).astype(np.float32)
    levels = build_mipmap(a)
    assert [lv.shape for lv in levels] == [(5, 6, 7), (3, 3, 4), (2, 2, 2), (1, 1, 1)]
    padded = np.zeros((8, 8, 8))
    padded[:5, :6, :7] = a
    for l, lv in enumerate(levels):  # voxel (z, y, x) of level l: the mean of its 2^l cube of level 0
        k = 2 ** l
        for z, y, x in [(0, 0, 0), tuple(n - 1 for n in lv.shape)]:
            want = padded[z * k:(z + 1) * k, y * k:(y + 1) * k, x * k:(x + 1) * k].mean()
            assert lv[z, y, x] == pytest.approx(want, rel=1e-5)
    with pytest.raises(ValueError, match="voxel_cone.build_mipmap: values"):
        build_mipmap(np.zeros((2, 2)))


def test_level0_lookup_is_the_media_own_trilinear_lookup():
    """Cubic grid: level 0 holds the grid itself, and the kernel's fetch equals the medium's lookup."""
    import drjit as dr
    import mitsuba as mi

    rng = np.random.default_rng(1)
    grid = rng.random((6, 5, 4)).astype(np.float32) * 2
    T = mi.ScalarTransform4f
    scene = mi.load_dict({
        "type": "scene", "sky": {"type": "constant"},
        "sensor": {"type": "perspective", "film": {"type": "hdrfilm", "width": 2, "height": 2}},
        "vol": {"type": "cube", "bsdf": {"type": "null"}, "to_world": T().scale([2.0, 2.5, 3.0]),
                "interior": {"type": "heterogeneous", "phase": {"type": "cone_phase", "half_angle": 20.0},
                             "sigma_t": {"type": "gridvolume", "grid": mi.VolumeGrid(grid[..., None]),
                                         "to_world": T().translate([-2.0, -2.5, -3.0]) @ T().scale([4.0, 5.0, 6.0])}}}})
    integ = mi.load_dict({"type": "voxel_cone", "mipmap": "extinction"})
    b = integ._prepare(scene)
    np.testing.assert_array_equal(b.mip.mip_levels[0], grid)
    p = rng.uniform([-2, -2.5, -3], [2, 2.5, 3], (500, 3)).astype(np.float32)
    pts = mi.Point3f(p[:, 0], p[:, 1], p[:, 2])
    mei = dr.zeros(mi.MediumInteraction3f, len(p))
    mei.p = pts
    want = np.array(b.medium.get_scattering_coefficients(mei)[2])[0]
    got = np.array(integ._fetch(b, mi.UInt32(0), pts))
    np.testing.assert_allclose(got, want, atol=1e-5)


def test_empty_medium_gives_exactly_the_background():
    scene = slab_scene(sigma_t=0.0, model="ao", res=4)
    for mode in ("opacity", "extinction"):
        np.testing.assert_array_equal(render_with("voxel_cone", scene, mipmap=mode, hide_emitters=False), 1.0)
        np.testing.assert_array_equal(render_with("voxel_cone", scene, mipmap=mode, hide_emitters=True), 0.0)


# Homogeneous slab, AO cone of 20 deg toward the eye, level-0 voxels of 2 world units (mip_resolution=200
# on the 400-wide slab), so that the cones reach mip levels 2-4. Measured ratio to the closed form (default
# primary march: steps of at most 0.5 optical depth shaded at the expected depth): opacity 1.075 (tau 0.2,
# d 10), 1.324 (0.05, 40), 1.251 (0.1, 40), 1.041 (0.05, 40, 5 deg); extinction 1.030, 1.032, 1.016, 0.993.
# Opacity averaging leaks light in uniform media (a coarse voxel keeps the opacity of one level-0 voxel:
# extinction / 2^level); extinction averaging is exact there and differs only by tracing the axis instead
# of the cone and by the step quadrature.
SLAB_CASES = [  # tau, thickness, half-angle, (lo, hi) for opacity, (lo, hi) for extinction
    (0.2, 10.0, 20.0, (1.03, 1.13), (0.97, 1.07)),
    (0.05, 40.0, 20.0, (1.22, 1.45), (0.97, 1.07)),
    (0.1, 40.0, 20.0, (1.15, 1.36), (0.96, 1.06)),
]


@pytest.mark.parametrize("tau,d,ha,band_op,band_ext", SLAB_CASES)
def test_homogeneous_slab_ao_bias(tau, d, ha, band_op, band_ext):
    cf = slab_ao_closed_form(tau, d, 0.8, ha)
    scene = slab_scene(tau, d, 0.8, "ao", ha, res=2)
    r = {m: centre_value(render_with("voxel_cone", scene, spp=4, mipmap=m, mip_resolution=200, hide_emitters=True))
         / cf for m in ("opacity", "extinction")}
    print(f"voxel_cone slab tau={tau} d={d} half-angle={ha}: ratio to closed form {r}")
    assert band_op[0] < r["opacity"] < band_op[1]
    assert band_ext[0] < r["extinction"] < band_ext[1]
    assert r["opacity"] > r["extinction"]  # opacity averaging can only leak in a uniform medium


def test_opacity_leak_grows_with_the_number_of_levels():
    """Finer level-0 voxels put the same cone on coarser levels: more light leaks (opacity mipmap)."""
    scene = slab_scene(0.05, 40.0, 0.8, "ao", 20.0, res=2)
    v = [centre_value(render_with("voxel_cone", scene, mip_resolution=n, hide_emitters=True)) for n in (50, 100, 200)]
    assert v[0] < v[1] < v[2]


@pytest.mark.parametrize("tau", [0.05, 0.2, 1.0])
def test_homogeneous_slab_shadow(tau):
    """A 2-degree sun stays on levels 0-1: both modes are the closed form up to the 1-voxel cone step and
    the primary march (measured 0.9998, 0.992, 0.991; with fixed steps shaded at their centre, as
    gaussian_cone's paper preset, the dense slab gives 0.73)."""
    cf = slab_shadow_closed_form(tau, 10.0, 0.8)
    scene = slab_scene(tau, 10.0, 0.8, "shadow", res=2)
    for mode in ("opacity", "extinction"):
        r = centre_value(render_with("voxel_cone", scene, spp=4, mipmap=mode, hide_emitters=True)) / cf
        assert abs(r - 1) < 0.03, (mode, r)


def test_dense_slab_shadow_with_sampled_shading():
    """With the shading point drawn inside each primary step the dense slab is unbiased too (noise 1.4 %)."""
    r = centre_value(render_with("voxel_cone", slab_scene(1.0, 10.0, 0.8, "shadow", res=8), spp=16,
                                 shade_at="sampled", hide_emitters=True)) / slab_shadow_closed_form(1.0, 10.0, 0.8)
    assert abs(r - 1) < 0.06


def test_finite_and_deterministic_on_a_mixed_scene():
    """bonsai: blendphase under a sky (AO cone + sphere cones) plus a sun, both mipmaps."""
    scene = config_scene("bonsai", res=8, volume={"downsample": 8})
    for mode in ("opacity", "extinction"):
        a = render_with("voxel_cone", scene, spp=2, seed=1, mipmap=mode)
        np.testing.assert_array_equal(a, render_with("voxel_cone", scene, spp=2, seed=1, mipmap=mode))
        assert np.all(np.isfinite(a)) and a.min() >= 0 and a.max() > 0


def test_refusals_name_the_plugin():
    import mitsuba as mi

    scene = mi.load_dict({"type": "scene", "sky": {"type": "constant"},
                          "sensor": {"type": "perspective", "film": {"type": "hdrfilm", "width": 4, "height": 4}}})
    with pytest.raises(Exception) as e:
        render_with("voxel_cone", scene)
    assert "voxel_cone: the scene has no shape with an interior medium" in _chain(e.value)


@pytest.mark.parametrize("params,word", [({"mipmap": "sat"}, "mipmap"), ({"step_factor": 0.0}, "step_factor"),
                                         ({"mip_resolution": 1}, "mip_resolution"), ({"min_step": -1.0}, "min_step"),
                                         ({"shade_at": "x"}, "shade_at"), ({"cone_termination": -0.5}, "cone_termination")])
def test_bad_parameters_name_the_parameter(params, word):
    import mitsuba as mi

    with pytest.raises(Exception) as e:
        mi.load_dict({"type": "voxel_cone", **params})
    assert f"voxel_cone: {word}=" in _chain(e.value)
