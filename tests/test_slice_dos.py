"""slice_dos (Schott et al. 2009 directional occlusion, slice by slice): kernel, slab model and closed form,
the cone's blur, refusals, a real config."""
import math

import numpy as np
import pytest

from slab import centre_value, slab_ao_closed_form, slab_scene
from helpers import config_scene, error_chain as _chain, render_with


# ---------------------------------------------------------------- kernel pieces


@pytest.mark.parametrize("n", [2, 4, 8])
def test_disk_taps_are_a_uniform_disk(n):
    from volcone.integrators.slice_dos import disk_taps

    t = disk_taps(n)
    r2 = np.sum(t ** 2, 1)
    assert t.shape == (n * n, 2) and np.all(r2 <= 1 + 1e-12)
    assert np.allclose(t.mean(0), 0, atol=1e-12)
    assert abs(r2.mean() - 0.5) < 1e-12  # E|x|^2 = 1/2 for a uniform unit disk
    assert len(np.unique(np.round(np.arctan2(t[:, 1], t[:, 0]), 9))) >= min(n * n, 4 * (n - 1))


def test_disk_blur_constant_identity_and_mass():
    import mitsuba as mi

    from volcone.integrators.slice_dos import disk_blur, disk_taps

    w, h, frames = 24, 20, 2
    n = w * h * frames
    idx = np.arange(n)
    fr, pix = idx // (w * h), idx % (w * h)
    x, y = mi.Float((pix % w).astype(np.float32)), mi.Float((pix // w).astype(np.float32))
    base = mi.UInt32((fr * w * h).astype(np.uint32))
    taps = disk_taps(4)
    const = disk_blur(mi.Float(np.full(n, 0.7, np.float32)), x, y, base, w, h, mi.Float(3.0), mi.Float(2.0), taps)
    np.testing.assert_allclose(np.array(const), 0.7, rtol=1e-6)
    img = np.zeros(n, np.float32)
    img[12 + 10 * w] = 1.0  # a delta in frame 0 only
    same = np.array(disk_blur(mi.Float(img), x, y, base, w, h, mi.Float(0.0), mi.Float(0.0), taps))
    np.testing.assert_allclose(same, img, atol=1e-7)
    out = np.array(disk_blur(mi.Float(img), x, y, base, w, h, mi.Float(4.0), mi.Float(4.0), taps))
    assert abs(out.sum() - 1.0) < 1e-5 and np.all(out[w * h:] == 0)  # mass kept, frames not mixed
    ys, xs = np.divmod(np.nonzero(out[:w * h])[0], w)
    assert np.max(np.hypot(xs - 12, ys - 10)) <= 4 * math.sqrt(2) + 1e-6 and len(xs) > 20


def test_frame_offsets():
    from volcone.integrators.slice_dos import frame_offsets

    assert frame_offsets(1, 0).tolist() == [[0.5, 0.5, 0.5]]
    o = frame_offsets(16, 0)
    assert o.shape == (16, 3) and np.all((o >= 0) & (o < 1))
    assert np.allclose(np.sort(o[:, 2]), np.arange(16) / 16)  # stratified slice planes
    assert not np.allclose(frame_offsets(16, 1), o)


# ---------------------------------------------------------------- exact cases and closed forms


def test_empty_medium_gives_exactly_the_background():
    scene = slab_scene(sigma_t=0.0, model="ao")
    np.testing.assert_array_equal(render_with("slice_dos", scene, hide_emitters=False), 1.0)
    np.testing.assert_array_equal(render_with("slice_dos", scene, hide_emitters=True), 0.0)


@pytest.mark.parametrize("tau,spacing", [(0.05, 0.1), (0.2, 0.1), (1.0, 0.1), (0.2, 0.5)])
def test_homogeneous_slab_against_its_model_and_the_closed_form(tau, spacing):
    """Head-on slab: the slice recurrence gives albedo (1 - e^{-2 tau d}) / (1 + e^{-tau D}) (occlusion from
    the slices in front only, path length D per slice). Against the cone average of e^{-tau s / cos} it is
    brighter: measured +3.3 % / +6.6 % / +26 % at tau = 0.05 / 0.2 / 1 with D = 0.5 units, +30 % at tau = 0.2
    with the default spacing (D = 2.5 units on this coarse homogeneous grid)."""
    from volcone.integrators.scene_lighting import medium_grid

    scene = slab_scene(tau, 10.0, 0.8, "ao", 20.0)
    D = spacing * float(min(medium_grid(scene).spacing_xyz))
    got = centre_value(render_with("slice_dos", scene, spp=8, hide_emitters=True, slice_spacing=spacing))
    model = 0.8 * (1 - math.exp(-2 * tau * 10.0)) / (1 + math.exp(-tau * D))
    ratio = got / slab_ao_closed_form(tau, 10.0, 0.8, 20.0)
    print(f"slice_dos slab tau={tau} D={D}: render/model {got / model:.4f}, render/closed form {ratio:.3f}")
    assert abs(got / model - 1) < 0.01
    lo, hi = {(0.05, 0.1): (1.0, 1.05), (0.2, 0.1): (1.03, 1.09), (1.0, 0.1): (1.2, 1.3), (0.2, 0.5): (1.2, 1.4)}[
        (tau, spacing)]
    assert lo < ratio < hi


def test_occlusion_increases_with_density():
    """The AO factor value / (albedo (1 - e^{-tau d})) falls as tau grows."""
    f = []
    for tau in (0.02, 0.1, 0.5):
        v = centre_value(render_with("slice_dos", slab_scene(tau, 10.0, 0.8, "ao", 20.0), hide_emitters=True,
                                     slice_spacing=0.1))
        f.append(v / (0.8 * (1 - math.exp(-10.0 * tau))))
    assert 1.0 >= f[0] > f[1] > f[2] > 0, f


def _occluder_scene(half_angle, res=16):
    """An opaque, purely absorbing square plate (8 of 32 voxels wide) 18 voxels in front of a thin scattering
    layer, seen head-on by an orthographic camera (2 voxels per pixel)."""
    import mitsuba as mi

    n = 32
    sig = np.zeros((n, n, n), np.float32)
    alb = np.ones((n, n, n, 3), np.float32)
    sig[24:26, 12:20, 12:20] = 50.0  # the plate, near the camera (+z)
    alb[22:28, 11:21, 11:21] = 0.0  # with a margin: the lookups interpolate sigma_t and albedo separately
    sig[4:6, :, :] = 0.5  # the receiving layer
    T = mi.ScalarTransform4f
    to_grid = T().translate(-16.0) @ T().scale(32.0)
    return mi.load_dict({
        "type": "scene",
        "sensor": {"type": "orthographic", "to_world": T().look_at(origin=[0, 0, 100], target=[0, 0, 0], up=[0, 1, 0])
                   @ T().scale([16, 16, 1]),
                   "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}}},
        "sky": {"type": "constant", "radiance": 1.0},
        "vol": {"type": "cube", "to_world": T().scale(16.0), "bsdf": {"type": "null"},
                "interior": {"type": "heterogeneous",
                             "sigma_t": {"type": "gridvolume", "grid": mi.VolumeGrid(sig[..., None]),
                                         "to_world": to_grid},
                             "albedo": {"type": "gridvolume", "grid": mi.VolumeGrid(alb), "to_world": to_grid},
                             "phase": {"type": "cone_phase", "half_angle": half_angle}}}})


def test_wider_cone_spreads_the_occluder_further():
    """Beside the plate's silhouette the layer's occlusion spreads further with the cone angle: 5 voxels from
    the edge nothing at 5 degrees, some at 30, more at 60; behind the plate nothing is seen (it absorbs
    toward the eye too). Measured deficits there: 0 / 5 % / 12 %."""
    imgs = {a: render_with("slice_dos", _occluder_scene(a), spp=1, hide_emitters=True).mean(2)
            for a in (5.0, 30.0, 60.0)}
    clear = float(render_with("slice_dos", _occluder_scene(5.0), spp=1, hide_emitters=True).mean(2)[0, 0])  # far away
    deficit = {a: 1 - float(im[6:10, 12].mean()) / clear for a, im in imgs.items()}
    behind = {a: float(im[7:9, 7:9].mean()) for a, im in imgs.items()}
    print("slice_dos occluder: deficit 5 voxels beside the plate", deficit)
    assert all(v == 0 for v in behind.values())
    assert abs(deficit[5.0]) < 0.005
    assert 0.02 < deficit[30.0] < deficit[60.0] - 0.03


# ---------------------------------------------------------------- real config, refusals


def test_real_config_finite_and_deterministic():
    scene = config_scene("vis_male", volume={"downsample": 8})
    a = render_with("slice_dos", scene, seed=3, hide_emitters=True)
    b = render_with("slice_dos", scene, seed=3, hide_emitters=True)
    c = render_with("slice_dos", scene, seed=4, hide_emitters=True)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    assert np.all(np.isfinite(a)) and a.min() >= 0 and a.max() > 0


def test_refuses_shadows_other_phase_functions_and_sensors():
    import mitsuba as mi

    with pytest.raises(Exception) as e:
        render_with("slice_dos", slab_scene(0.2, model="shadow"))
    assert "slice_dos:" in _chain(e.value) and "impractical for shadow generation" in _chain(e.value)
    scene = slab_scene(0.2, model="ao")
    hg = {"type": "hg", "g": 0.3}
    hg_scene = mi.load_dict({"type": "scene", "sky": {"type": "constant"},
                             "slab": {"type": "cube", "bsdf": {"type": "null"},
                                      "interior": {"type": "homogeneous", "sigma_t": 1.0, "phase": hg}},
                             "sensor": {"type": "perspective", "film": {"type": "hdrfilm", "width": 4, "height": 4}}})
    with pytest.raises(Exception) as e:
        render_with("slice_dos", hg_scene)
    assert "slice_dos: the medium's phase function has mass" in _chain(e.value)
    thin = mi.load_dict({"type": "thinlens", "aperture_radius": 0.1, "focus_distance": 5.0,
                         "film": {"type": "hdrfilm", "width": 4, "height": 4}})
    with pytest.raises(Exception) as e:
        mi.render(scene, integrator=mi.load_dict({"type": "slice_dos"}), sensor=thin, spp=1)
    assert "slice_dos: sensor ThinLensCamera is not supported" in _chain(e.value)


@pytest.mark.parametrize("params,word", [({"taps": 1}, "taps"), ({"taps": 9}, "taps"),
                                         ({"slice_spacing": 0.0}, "slice_spacing"),
                                         ({"slice_spacing": "x"}, "slice_spacing")])
def test_bad_parameters_name_the_parameter(params, word):
    import mitsuba as mi

    with pytest.raises(Exception) as e:
        mi.load_dict({"type": "slice_dos", **params})
    assert f"slice_dos: {word}=" in _chain(e.value)
