"""volpath_grid: unbiased against closed forms and against volpath (max_depth=2) on scenes that use every
emitter and phase function of the project, with the power to see a 1 % bias; and its refusals.

Statistics: pixels are independent (box filter, independent sampler), so an image mean's standard error is
the pixel-to-pixel spread (closed forms: every pixel has the same expectation) or the per-pixel batch spread
(against volpath). Each test asserts the standard error is small enough to detect a 1 % bias at 4 standard
errors before it asserts agreement.
"""
import math

import numpy as np
import pytest

import mitsuba as mi

from helpers import error_chain
from slab import head_on_camera, slab_ao_closed_form, slab_dict

POWER = 0.0025  # standard error (relative) needed to detect a 1 % bias at 4 standard errors


def _render_batches(scene, integrator, spp, batches, seed0=0):
    imgs = [np.array(mi.render(scene, integrator=integrator, spp=spp, seed=seed0 + i), np.float64)[..., :3]
            for i in range(batches)]
    return np.stack(imgs)


def T():
    return mi.ScalarTransform4f()


def _grid(**kw):
    return mi.load_dict({"type": "volpath_grid", **kw})


# ------------------------------------------------------------------------------ closed forms

def _layered_scene(profile, spacing, albedo=0.8, res=16, hide_emitters=True, block_size=2):
    """A wide box of horizontal layers (sigma_t per world unit ``profile`` along z, voxels ``spacing`` thick),
    a directional sun straight above, isotropic phase, seen from straight above."""
    nz = len(profile)
    g = np.repeat(np.asarray(profile, np.float32)[:, None, None], 4, 1).repeat(4, 2)
    half_w, h = 200.0, nz * spacing
    return mi.load_dict({
        "type": "scene", "sensor": head_on_camera(res),
        "box": {"type": "cube", "to_world": T().scale([half_w, half_w, h / 2]), "bsdf": {"type": "null"},
                "interior": {"type": "heterogeneous", "albedo": albedo, "phase": {"type": "isotropic"},
                             "sigma_t": {"type": "gridvolume", "grid": mi.VolumeGrid(g[..., None]),
                                         "to_world": T().translate([-half_w, -half_w, -h / 2])
                                         @ T().scale([2 * half_w, 2 * half_w, h])}}},
        "sun": {"type": "directional", "direction": [0, 0, -1], "irradiance": 4 * math.pi},
    }), _grid(hide_emitters=hide_emitters, block_size=block_size)


def test_layers_closed_form():
    """Sun and eye on one vertical: L = albedo (1 - exp(-2 tau)) / 2 for any profile sigma_t(z), with tau the
    layer's optical depth (trilinear interpolation of cell-centred samples: spacing x their sum)."""
    rng = np.random.default_rng(5)
    profile = np.concatenate([np.zeros(3), rng.uniform(0, 3, 6), [40.0, 0.0, 0.0], rng.uniform(0, 0.5, 5)])
    spacing = 0.1
    tau = spacing * profile.sum()
    scene, integ = _layered_scene(profile, spacing)
    img = _render_batches(scene, integ, 512, 1)[0]
    want = 0.8 * (1 - math.exp(-2 * tau)) / 2
    got, se = img.mean(), img.std() / math.sqrt(img.size)
    assert se / want < POWER, se / want
    assert abs(got - want) < 4 * se + 1e-4 * want, (got, want, se)


@pytest.mark.parametrize("sigma_t,hide", [(0.3, True), (3.0, False)])
def test_slab_ao_closed_form(sigma_t, hide):
    """A homogeneous slab under a sky with cone_phase (the AO model): environment sampling, phase sampling and
    MIS; with hide_emitters off, plus the sky seen through the slab, exp(-sigma_t H)."""
    thickness, albedo = 2.0, 0.7
    phase = {"type": "cone_phase", "half_angle": 30.0}
    scene = mi.load_dict(slab_dict(sigma_t, thickness, albedo, phase, {"sky": {"type": "constant", "radiance": 1.0}},
                                   sensor=head_on_camera(16)))
    img = _render_batches(scene, _grid(hide_emitters=hide), 512, 1)[0]
    want = slab_ao_closed_form(sigma_t, thickness, albedo, 30.0) + (0.0 if hide else math.exp(-sigma_t * thickness))
    got, se = img.mean(), img.std() / math.sqrt(img.size)
    assert se / want < POWER, se / want
    assert abs(got - want) < 4 * se + 1e-4 * want, (got, want, se)


def test_trackers_finite_next_to_empty_blocks():
    """Regression (NaN samples on synthetic_bars, vis_male_moderate): leaving a block without a collision, the
    optical depth left, tau - rate x length, can round below 0; the next empty block's tau / 0 was then a
    collision at -inf (a NaN transmittance, a lost or NaN scattering point). Blocks of a majorant far above the
    medium (many tentative collisions, far along the ray: large rounding) alternate with empty ones, where both
    trackers skip the medium: the expectations are exp(-sigma_t x the non-empty length) and 1 minus it."""
    import drjit as dr

    from volcone.integrators.volpath_grid import GridSetup, _delta_track, _ratio_track

    nb, maj, sigma_t, n = 1024, 64.0, 2.0**-10, 4000  # 1 - sigma_t / maj exact in float32: no rounding drift
    bounds = np.zeros(nb, np.float32)
    bounds[::2] = maj
    g = GridSetup(medium=mi.load_dict({"type": "homogeneous", "sigma_t": sigma_t, "albedo": 0.5}),
                  box_min=(0.0, 0.0, 0.0), box_max=(float(nb), 1.0, 1.0), block_world=(1.0, 1.0, 1.0),
                  n_blocks=(nb, 1, 1), majorant=mi.Float(bounds), minorant=mi.Float(np.zeros(nb, np.float32)),
                  env=None, max_optical_depth=maj * nb)
    sampler = mi.load_dict({"type": "independent"})
    sampler.seed(0, n)
    o, d = mi.Point3f(0.0, 0.5, 0.5) + dr.zeros(mi.Vector3f, n), mi.Vector3f(1.0, 0.0, 0.0)
    want = math.exp(-sigma_t * nb / 2)
    tr = np.array(_ratio_track(g, sampler, o, d, mi.Float(nb), mi.Bool(True)))
    assert np.all(np.isfinite(tr)), np.sum(~np.isfinite(tr))
    assert abs(tr.mean() - want) < 4 * tr.std() / math.sqrt(n) + 1e-4, (tr.mean(), want)
    hit, t = (np.array(x) for x in _delta_track(g, sampler, o, d, mi.Float(0.0), mi.Float(nb), mi.Bool(True)))
    assert np.all(np.isfinite(t)) and np.all((t[hit] >= 0) & (t[hit] <= nb))
    assert abs(hit.mean() - (1 - want)) < 4 * math.sqrt(want * (1 - want) / n), (hit.mean(), 1 - want)


# ------------------------------------------------------------------------------ against volpath

def _blob_grid(n=24, seed=2, peak=20.0):
    """A smooth random density with empty space around it and a core of ``peak`` per unit (a 2-unit box)."""
    from scipy.ndimage import gaussian_filter

    rng = np.random.default_rng(seed)
    g = gaussian_filter(rng.random((n, n, n)), 2.0)
    g = np.clip((g - g.mean()) / g.std(), 0, None) ** 2
    return (g / g.max() * peak).astype(np.float32)


def _blob_scene(kind, res=12):
    """The blob in a unit cube seen obliquely. ``both``: sky + cone_light + blendphase(cone_phase, isotropic)
    (the project's AO + shadows model); ``envmap``: an envmap + directional sun + hg phase; ``lamps``: a point
    light and a spot, isotropic phase."""
    if kind == "lamps":
        phase = {"type": "isotropic"}
        emitters = {"lamp": {"type": "point", "position": [1.2, -1.6, 1.4], "intensity": 12.0},
                    "spot": {"type": "spot", "cutoff_angle": 25.0, "intensity": 20.0,
                             "to_world": T().look_at(origin=[-2.0, 1.5, 2.0], target=[0, 0, 0], up=[0, 0, 1])}}
    elif kind == "both":
        phase = {"type": "blendphase", "weight": 0.5, "phase_0": {"type": "cone_phase", "half_angle": 20.0},
                 "phase_1": {"type": "isotropic"}}
        emitters = {"sky": {"type": "constant", "radiance": {"type": "rgb", "value": [0.6, 0.8, 1.0]}},
                    "sun": {"type": "cone_light", "direction": [-0.4, 0.6, -0.7], "half_angle": 3.0,
                            "irradiance": {"type": "rgb", "value": [8.0, 7.0, 6.0]}}}
    else:
        rng = np.random.default_rng(1)
        env = rng.uniform(0.2, 3.0, (8, 16, 3)).astype(np.float32)
        phase = {"type": "hg", "g": 0.4}
        emitters = {"env": {"type": "envmap", "bitmap": mi.Bitmap(env)},
                    "sun": {"type": "directional", "direction": [0.3, -0.5, -0.8], "irradiance": 3.0}}
    rng = np.random.default_rng(9)
    albedo = rng.uniform(0.3, 1.0, (24, 24, 24, 3)).astype(np.float32)
    to_grid = T().translate([-1, -1, -1]) @ T().scale(2)
    return mi.load_dict({
        "type": "scene",
        "sensor": {"type": "perspective", "fov": 40.0,
                   "to_world": T().look_at(origin=[3.0, 2.0, 1.5], target=[0, 0, 0], up=[0, 0, 1]),
                   "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent", "sample_count": 1}},
        "box": {"type": "cube", "bsdf": {"type": "null"},
                "interior": {"type": "heterogeneous", "phase": phase,
                             "sigma_t": {"type": "gridvolume", "grid": mi.VolumeGrid(_blob_grid()[..., None]),
                                         "to_world": to_grid},
                             "albedo": {"type": "gridvolume", "grid": mi.VolumeGrid(albedo), "to_world": to_grid}}},
        **emitters})


@pytest.mark.slow
@pytest.mark.parametrize("kind,hide,spp", [("both", True, 768), ("envmap", False, 128), ("lamps", True, 1024)])
def test_matches_volpath(kind, hide, spp):
    """Per-pixel z-scores of the means (channel means; both estimators' standard errors from 8 batches) and the
    image mean."""
    scene = _blob_scene(kind)
    ref = _render_batches(scene, mi.load_dict({"type": "volpath", "max_depth": 2, "hide_emitters": hide}), spp, 8,
                          seed0=100)
    got = _render_batches(scene, _grid(hide_emitters=hide), 4 * spp, 8)
    n = ref.shape[0]
    # per pixel, the channel mean: pixels are independent, a pixel's channels are not (one path carries all)
    ref, got = ref.mean(-1), got.mean(-1)
    m_r, m_g = ref.mean(0), got.mean(0)
    v_r, v_g = ref.var(0, ddof=1) / n, got.var(0, ddof=1) / n
    rel_se = math.sqrt(v_r.sum() + v_g.sum()) / m_r.size / m_r.mean()
    print(f"{kind}: grid / volpath - 1 = {m_g.mean() / m_r.mean() - 1:+.4f} (standard error {rel_se:.4f})")
    assert rel_se < POWER, rel_se
    assert abs(m_g.mean() / m_r.mean() - 1) < 4 * rel_se, (m_g.mean(), m_r.mean(), rel_se)
    z = (m_g - m_r) / np.sqrt(v_r + v_g + 1e-30)
    # 14 degrees of freedom: a t-distribution's standard deviation is 1.08, 0.9 % of it beyond 3
    assert abs(z.mean()) < 4 / math.sqrt(z.size), z.mean()
    assert 0.85 < z.std() < 1.3, z.std()
    assert np.mean(np.abs(z) > 3.5) < 0.02


@pytest.mark.slow
def test_matches_volpath_on_a_real_config():
    """engine_moderate (the Engine data set, a shadow from a cone_light; the config family whose 48x48 run
    showed +0.67 %): the image means of 32 batches of each estimator, the standard error from the spread of
    the batch means (no assumption about pixels or channels), with the power to see a 1 % bias."""
    from volcone.config import load_config
    from volcone.scene import load_scene

    cfg = load_config("engine_moderate")
    scene = load_scene(cfg, spp=1, resolution=(24, 24), integrator=None, sampler="independent")
    hide = bool(cfg.lighting["hide_emitters"])
    vol = _render_batches(scene, mi.load_dict({"type": "volpath", "max_depth": 2, "hide_emitters": hide}), 160, 32,
                          seed0=100).mean(axis=(1, 2, 3))
    grid = _render_batches(scene, _grid(hide_emitters=hide), 512, 32).mean(axis=(1, 2, 3))
    rel_se = math.hypot(vol.std(ddof=1), grid.std(ddof=1)) / math.sqrt(32) / vol.mean()
    print(f"engine_moderate: grid / volpath - 1 = {grid.mean() / vol.mean() - 1:+.4f} (standard error {rel_se:.4f})")
    assert rel_se < POWER, rel_se
    assert abs(grid.mean() / vol.mean() - 1) < 4 * rel_se, (grid.mean(), vol.mean(), rel_se)


def test_cheaper_than_volpath_on_dense_blob():
    """Not a timing: volpath_grid's transmittance and scattering need fewer medium lookups than one global
    majorant; here the block bounds of the dense blob are on average far below its maximum."""
    from volcone.integrators.volpath_grid import block_bounds

    g = _blob_grid()
    hi, lo = block_bounds(g, 4)
    assert hi.mean() < 0.3 * g.max()
    assert np.all(lo <= hi)


# ------------------------------------------------------------------------------ set-up and refusals

def test_block_bounds_contain_the_medium_lookups():
    """At random points, the medium's own trilinear sigma_t lies within its block's [min, max]."""
    import drjit as dr

    from volcone.integrators.volpath_grid import _bounds_at

    g = _grid(block_size=3)._prepare(_blob_scene("both"))
    rng = np.random.default_rng(0)
    p = rng.uniform(-1, 1, (20000, 3))
    it = dr.zeros(mi.MediumInteraction3f, len(p))
    it.p = mi.Point3f(p[:, 0], p[:, 1], p[:, 2])
    _, _, sig = g.medium.get_scattering_coefficients(it)
    sig = np.array(sig)[0]
    hi, lo = (np.array(x) for x in _bounds_at(g, it.p))
    assert np.all(sig <= hi * (1 + 1e-6)) and np.all(sig >= lo * (1 - 1e-6) - 1e-6)
    assert np.mean(hi - lo) < np.max(hi)  # the bounds are local, not the global majorant


def test_refuses_other_depths_and_parameters():
    # mi.load_dict wraps the plugin's ValueError in a RuntimeError that quotes it
    with pytest.raises((ValueError, RuntimeError), match="volpath_grid: parameter 'max_depth' = 3; accepted: 2"):
        _grid(max_depth=3)
    with pytest.raises((ValueError, RuntimeError), match="volpath_grid: parameter 'block_size' = 0"):
        _grid(block_size=0)
    with pytest.raises((ValueError, RuntimeError), match="volpath_grid: unknown parameter 'foo'"):
        _grid(foo=1)


def test_refuses_scenes_it_cannot_compute():
    d = slab_dict(1.0, 1.0, 0.5, {"type": "isotropic"}, {"sky": {"type": "constant"}})
    d["ball"] = {"type": "sphere", "radius": 0.1, "to_world": T().translate([0, 0, 300])}
    with pytest.raises(Exception) as e:
        mi.render(mi.load_dict(d), integrator=_grid(), spp=1)
    assert "volpath_grid:" in error_chain(e.value) and "cube" in error_chain(e.value)

    d = slab_dict(1.0, 1.0, 0.5, {"type": "isotropic"}, {"lamp": {"type": "projector", "irradiance": 1.0}})
    with pytest.raises(Exception) as e:
        mi.render(mi.load_dict(d), integrator=_grid(), spp=1)
    assert "volpath_grid: emitter" in error_chain(e.value) and "supported: constant" in error_chain(e.value)


def test_refuses_a_grid_that_does_not_map_onto_its_cube():
    """A sigma_t grid placed off the cube would put sigma_t above its block's majorant: refused, not biased."""
    g = _blob_grid()
    d = {"type": "scene", "sensor": head_on_camera(4),
         "box": {"type": "cube", "bsdf": {"type": "null"},
                 "interior": {"type": "heterogeneous", "phase": {"type": "isotropic"},
                              "sigma_t": {"type": "gridvolume", "grid": mi.VolumeGrid(g[..., None]),
                                          "to_world": T().translate([-0.5, -1, -1]) @ T().scale(2)}}},
         "sky": {"type": "constant"}}
    with pytest.raises(Exception) as e:
        mi.render(mi.load_dict(d), integrator=_grid(), spp=1)
    assert "does not map onto its cube" in error_chain(e.value)


def test_an_updated_grid_is_read_again():
    """Its majorant grid follows an update of sigma_t through mi.traverse: the render equals a fresh
    integrator's on the updated scene, bitwise (a stale majorant would be wrong, and biased)."""
    scene = _blob_scene("both", res=8)
    integ = mi.load_dict({"type": "volpath_grid"})
    before = np.array(mi.render(scene, integrator=integ, spp=4, seed=1))
    params = mi.traverse(scene)
    (key,) = [k for k in params.keys() if k.endswith("sigma_t.data")]
    params[key] = params[key] * 2.0
    params.update()
    after = np.array(mi.render(scene, integrator=integ, spp=4, seed=1))
    fresh = np.array(mi.render(scene, integrator=mi.load_dict({"type": "volpath_grid"}), spp=4, seed=1))
    assert not np.array_equal(before, after)
    np.testing.assert_array_equal(after, fresh)
