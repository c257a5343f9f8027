"""gaussian_cone: exact cases, closed forms, refusals, determinism."""
import math

import numpy as np
import pytest

from slab import centre_value, half_space_scene, slab_ao_closed_form, slab_scene, slab_shadow_closed_form
from helpers import VOLPATH, camera_inside_scene, config_scene, error_chain as _chain, render_with

PRESETS = ("paper", "improved", "sampled", "accurate")


@pytest.mark.parametrize("preset", PRESETS)
def test_empty_medium_gives_exactly_the_background(preset):
    scene = slab_scene(sigma_t=0.0, model="ao")
    np.testing.assert_array_equal(render_with("gaussian_cone", scene, preset=preset, hide_emitters=False), 1.0)
    np.testing.assert_array_equal(render_with("gaussian_cone", scene, preset=preset, hide_emitters=True), 0.0)


@pytest.mark.parametrize("tau,d", [(0.2, 10.0), (0.05, 20.0), (1.0, 10.0)])
def test_homogeneous_slab_ao_against_closed_form(tau, d):
    """Measured (README): paper +33..+86 % (the isolated-Gaussian normalization and the 3 sigma_0 gap);
    accurate within 8 % for half-angles up to 20 degrees."""
    for ha in (5.0, 20.0):
        cf = slab_ao_closed_form(tau, d, 0.8, ha)
        scene = slab_scene(tau, d, 0.8, "ao", ha)
        ratios = {p: centre_value(render_with("gaussian_cone", scene, preset=p, hide_emitters=True)) / cf
                  for p in PRESETS}
        print(f"slab tau={tau} d={d} half-angle={ha}: ratio to closed form {ratios}")
        assert abs(ratios["accurate"] - 1) < 0.10
        assert 1.2 < ratios["paper"] < 2.0  # the paper's known under-occlusion of uniform media (METHOD 3.2)
        assert all(0 < r < 2.5 for r in ratios.values())


@pytest.mark.parametrize("tau", [0.05, 0.2, 1.0])
def test_homogeneous_slab_shadow_against_closed_form(tau):
    cf = slab_shadow_closed_form(tau, 10.0, 0.8)
    got = centre_value(render_with("gaussian_cone", slab_scene(tau, 10.0, 0.8, "shadow"), preset="accurate",
                                   hide_emitters=True))
    assert abs(got / cf - 1) < 0.08


def test_ao_factor_never_exceeds_the_unoccluded_value():
    """With AO = 1 a slab gives albedo (1 - e^{-tau d}); the cone can only take light away."""
    for p in PRESETS:
        v = centre_value(render_with("gaussian_cone", slab_scene(0.5, 10.0, 0.8, "ao", 20.0), preset=p,
                                     hide_emitters=True))
        assert 0 < v <= 0.8 * (1 - math.exp(-5.0)) + 1e-6


def test_denser_never_brighter_per_unit_scattering():
    """Doubling sigma_t and halving albedo keeps the scattering coefficient but adds extinction: darker."""
    a = centre_value(render_with("gaussian_cone", slab_scene(0.2, 10.0, 0.8, "ao", 20.0), hide_emitters=True))
    b = centre_value(render_with("gaussian_cone", slab_scene(0.4, 10.0, 0.4, "ao", 20.0), hide_emitters=True))
    assert b < a


def test_same_seed_same_image_and_finite():
    scene = config_scene("bonsai", volume={"downsample": 8})
    a = render_with("gaussian_cone", scene, seed=3)
    b = render_with("gaussian_cone", scene, seed=3)
    np.testing.assert_array_equal(a, b)
    assert np.all(np.isfinite(a)) and a.min() >= 0 and a.max() > 0


def test_refuses_unsupported_emitter_by_name():
    import mitsuba as mi

    d = {"type": "scene", "slab": {"type": "cube", "bsdf": {"type": "null"},
                                   "interior": {"type": "homogeneous", "sigma_t": 1.0}},
         "lamp": {"type": "projector", "irradiance": 1.0},
         "sensor": {"type": "perspective", "film": {"type": "hdrfilm", "width": 4, "height": 4}}}
    scene = mi.load_dict(d)
    with pytest.raises(Exception) as e:
        render_with("gaussian_cone", scene)
    assert "emitter plugin 'Projector'" in _chain(e.value) and "point, spot" in _chain(e.value)


def test_refuses_scene_without_medium():
    import mitsuba as mi

    scene = mi.load_dict({"type": "scene", "sky": {"type": "constant"},
                          "sensor": {"type": "perspective", "film": {"type": "hdrfilm", "width": 4, "height": 4}}})
    with pytest.raises(Exception) as e:
        render_with("gaussian_cone", scene)
    assert "no shape with an interior medium" in _chain(e.value)


@pytest.mark.parametrize("params,word", [({"split": 2}, "split"), ({"preset": "fast"}, "preset"),
                                         ({"step_size": -1.0}, "step_size"), ({"shading": "x"}, "shading"),
                                         ({"shading_points": -1}, "shading_points"), ({"r_sigma": 0.1}, "r_sigma"),
                                         ({"r_sigma": 40.0}, "r_sigma"),
                                         ({"near_min": -1.0}, "near_min"), ({"shading_points": 2.5}, "shading_points"),
                                         ({"sample_spacing": 0.1}, "sample_spacing"),
                                         ({"sample_spacing": 100.0}, "sample_spacing")])
def test_bad_parameters_name_the_parameter(params, word):
    import mitsuba as mi

    with pytest.raises(Exception) as e:
        mi.load_dict({"type": "gaussian_cone", **params})
    assert f"gaussian_cone: {word}=" in _chain(e.value)


@pytest.mark.slow
def test_isotropic_lobe_under_the_sky_uses_sphere_cones():
    """Full-sphere AO of a homogeneous cube against volpath (measured: +15 % with 8 sphere cones)."""
    import mitsuba as mi

    d = {"type": "scene",
         "cube": {"type": "cube", "bsdf": {"type": "null"},
                  "interior": {"type": "homogeneous", "sigma_t": 0.5, "albedo": 0.8, "phase": {"type": "isotropic"}}},
         "sky": {"type": "constant"},
         "sensor": {"type": "perspective", "to_world": mi.ScalarTransform4f().look_at(origin=[0, 0, 5],
                                                                                    target=[0, 0, 0], up=[0, 1, 0]),
                    "film": {"type": "hdrfilm", "width": 4, "height": 4}}}
    scene = mi.load_dict(d)
    gc = render_with("gaussian_cone", scene, spp=16, hide_emitters=True).mean()
    vp = render_with(VOLPATH, scene, spp=4096).mean()
    print(f"isotropic sky: gaussian_cone {gc:.4f}, volpath {vp:.4f}")
    assert abs(gc / vp - 1) < 0.2


def _sun_in_lobe(zenith_deg, sigma, thickness, lobe_deg, sun_deg, n=256):
    """<f(wo) e^{-sigma s / cos wo}> over the sun's disk, integrated over the depth s of a slab seen from
    straight above (up to the factors that do not depend on the sun's zenith angle): the cone_phase value
    f = cos / (pi sin^2 lobe) inside the lobe about the vertical, 0 outside, the sun's radiance uniform over
    its disk (cos uniform in [cos sun_deg, 1])."""
    g, b, a = math.radians(zenith_deg), math.radians(sun_deg), math.radians(lobe_deg)
    ct = 1 - (np.arange(n) + 0.5) / n * (1 - math.cos(b))
    ph = (np.arange(2 * n) + 0.5) / (2 * n) * 2 * math.pi
    CT, PH = np.meshgrid(ct, ph, indexing="ij")
    st = np.sqrt(1 - CT ** 2)
    wz = CT * math.cos(g) - st * np.cos(PH) * math.sin(g)  # the direction's z, the disk about zenith g
    f = np.where(wz > math.cos(a), wz, 0.0)
    s = (np.arange(200) + 0.5) / 200 * thickness
    return float(sum(sigma * math.exp(-sigma * x) * np.mean(f * np.exp(-sigma * x / np.maximum(wz, 1e-6)))
                     for x in s))


@pytest.mark.parametrize("zenith", [13.5, 16.5])
def test_a_sun_at_the_edge_of_a_cone_phase_lobe_is_averaged_over_its_disk(zenith):
    """A sun of 3 degrees whose disk straddles the edge of a 15 degree cone_phase lobe (a sun behind the
    viewer, the lobe toward the eye): the slab's radiance relative to the sun at the lobe's centre is the
    disk's average of the phase function, as volpath integrates it. The phase at the sun's axis alone gave
    about cos(13.5 deg) = 0.97 and 0."""
    import mitsuba as mi

    from slab import load_slab

    def radiance(z_deg):
        z = math.radians(z_deg)
        sun = {"sun": {"type": "cone_light", "direction": [math.sin(z), 0.0, -math.cos(z)], "half_angle": 3.0,
                       "irradiance": 4 * math.pi}}
        cam = {"type": "perspective", "fov": 0.2,
               "to_world": mi.ScalarTransform4f().look_at(origin=[0, 0, 400], target=[0, 0, 0], up=[0, 1, 0]),
               "film": {"type": "hdrfilm", "width": 8, "height": 8, "rfilter": {"type": "box"}},
               "sampler": {"type": "multijitter", "sample_count": 1}}
        scene = load_slab(0.02, 10.0, 0.8, {"type": "cone_phase", "half_angle": 15.0}, sun, sensor=cam)
        return centre_value(render_with("gaussian_cone", scene, spp=64, hide_emitters=True))

    expected = _sun_in_lobe(zenith, 0.02, 10.0, 15.0, 3.0) / _sun_in_lobe(0.0, 0.02, 10.0, 15.0, 3.0)
    got = radiance(zenith) / radiance(0.0)
    print(f"\nsun {zenith} deg from a 15 degree lobe's axis: {got:.3f} of the sun at its centre, "
          f"expected {expected:.3f}")
    assert got == pytest.approx(expected, abs=0.03)


@pytest.mark.parametrize("sensor_in_medium", [False, True])
def test_a_camera_inside_the_box_follows_mitsubas_sensor_medium(sensor_in_medium):
    """A camera inside the medium's cube: without a ``medium`` on the sensor its rays leave the cube through
    a face and volpath sees nothing of the medium (Mitsuba's convention), so gaussian_cone renders nothing
    either; with the medium on the sensor both see it, and agree (AO model, a moderately dense cube)."""
    scene = camera_inside_scene(sensor_in_medium)
    gc = render_with("gaussian_cone", scene, spp=64, hide_emitters=True)
    vp = render_with(VOLPATH, scene, spp=1024, max_depth=2, hide_emitters=True)
    if not sensor_in_medium:
        assert vp.max() == 0 and gc.max() == 0
    else:
        assert vp.mean() > 0.05
        print(f"\ncamera in the medium: gaussian_cone {gc.mean():.4f}, volpath {vp.mean():.4f}")
        assert gc.mean() == pytest.approx(vp.mean(), rel=0.05)


@pytest.mark.slow
def test_an_eye_inside_a_dense_real_volume_sees_the_ambient_cones_far_field_right():
    """The camera inside hydrogen_atom's box (an unseen sweep draw, ``--wide --inside --seed 17``: 0.11 of
    the box from its centre, 72 degrees wide, largest optical depth 80) under a 30 degree AO cone: the mean
    within 2 % of volpath_grid's (2 x 1024 spp, its noise measured). With the pyramid's level 0 filtered by
    a one-voxel Gaussian (``pyramid_level0=filtered``, the default before) the far field's first Gaussians
    spread the dense shells into the gaps the eye looks out through: 0.943 of it (measured; 1.001 now)."""
    import mitsuba as mi
    from volcone.config import from_dict
    from volcone.scene import scene_dict

    cfg = from_dict({"name": "hydrogen_inside", "volume": {"dataset": "hydrogen_atom"},
                     "transfer": {"kind": "opacity", "auto": True, "density_scale": 1.775},
                     "camera": {"azimuth": 110.4, "elevation": 56.05, "distance": 0.1082, "fov": 72.25,
                                "up": [1.0, 0.0, 0.0], "resolution": [32, 24]},
                     "lighting": {"model": "ao", "ambient": 0.85, "ao_half_angle": 30.0, "cone_weight": 0.537},
                     "cone": {"split": 3}}, "test")

    def mean(integrator, spp, seed, sampler=None, **params):
        d = scene_dict(cfg, spp=spp, integrator=integrator, sampler=sampler)
        d["integrator"].update(params)
        return float(np.asarray(mi.render(mi.load_dict(d), seed=seed)).mean())

    refs = [mean("volpath_grid", 1024, seed, "independent") for seed in (3, 4)]
    ref, noise = float(np.mean(refs)), abs(refs[0] - refs[1]) / 2 / np.mean(refs)
    got = {level0: mean("gaussian_cone", 256, 3, pyramid_level0=level0) / ref for level0 in ("data", "filtered")}
    print(f"\neye inside hydrogen_atom, AO: gaussian_cone / volpath_grid {got} (reference noise {noise:.4f})")
    assert noise < 0.005
    assert got["data"] == pytest.approx(1.0, abs=0.02)
    assert got["filtered"] < 0.97  # the case this guards: the blur's darkening, larger than the tolerance


@pytest.mark.parametrize("split,tol", [(3, 0.05), (7, 0.02)])
def test_improved_slab_within_a_few_percent_at_any_half_angle(split, tol):
    """improved preset, optical thickness 0.5-10, half-angles 5-60 degrees (measured: split 3 within 4 %,
    split 7 within 1 %); the table is printed for the README."""
    rows = []
    for tau, d in ((0.05, 10.0), (0.2, 10.0), (1.0, 10.0)):
        for ha in (5.0, 20.0, 60.0):
            cf = slab_ao_closed_form(tau, d, 0.8, ha)
            v = centre_value(render_with("gaussian_cone", slab_scene(tau, d, 0.8, "ao", ha), preset="improved",
                                         split=split, hide_emitters=True))
            rows.append((tau, ha, v / cf))
    print(f"\nimproved split {split}: " + ", ".join(f"tau {t} {h:g} deg {r:.3f}" for t, h, r in rows))
    assert all(abs(r - 1) < tol for _, _, r in rows), rows


@pytest.mark.parametrize("split", [3, 7])
def test_sampled_slab_exact_at_any_half_angle(split):
    """sampled preset (near field along random directions of the cone's cells, at least 8 sigma_0 long):
    measured within 0.5 % for optical thickness 0.5, 2 and 10 at half-angles 5-85 degrees (0.1 % with the
    finest pyramid level unfiltered, session 25; with the near
    field of at least 3 sigma_0 the thin slab was 1.3 % off at 75 degrees and 2.8 % at 85: the far field's
    Gaussians along the sub-cone axes miss the spread of a wide cone's path lengths; along the axes, without
    cone_sampling, 7.6 % at 75 degrees with split 3)."""
    rows = []
    for tau, tol in ((0.05, 0.01), (0.2, 0.01), (1.0, 0.01)):
        for ha in (5.0, 45.0, 75.0, 85.0):
            cf = slab_ao_closed_form(tau, 10.0, 0.8, ha)
            v = centre_value(render_with("gaussian_cone", slab_scene(tau, 10.0, 0.8, "ao", ha), spp=64,
                                         preset="sampled", split=split, hide_emitters=True))
            rows.append((tau, ha, v / cf, tol))
    print(f"\nsampled split {split}: " + ", ".join(f"tau {t} {h:g} deg {r:.3f}" for t, h, r, _ in rows))
    assert all(abs(r - 1) < tol for _, _, r, tol in rows), rows
    axes = [centre_value(render_with("gaussian_cone", slab_scene(0.2, 10.0, 0.8, "ao", ha), spp=64, preset="sampled",
                                     split=split, cone_sampling=False, hide_emitters=True))
            / slab_ao_closed_form(0.2, 10.0, 0.8, ha) for ha in (45.0, 75.0)]
    print(f"the same along the sub-cone axes (cone_sampling false), tau 0.2 at 45 / 75 deg: {axes}")
    assert abs(axes[1] - 1) > abs(rows[6][2] - 1)  # the axes miss the spread of a wide cone's path lengths


@pytest.mark.parametrize("config,points", [("engine", 8), ("vis_male", 4), ("bonsai", 2)])
def test_shading_points_by_the_lighting(config, points):
    """shading_points 0 (the default) without the pilot is 2 where a point traces the sphere of cones (bonsai:
    isotropic under a sky), 4 where it traces the cone_phase AO cone (vis_male), 8 where suns alone light it
    (engine): the same image as the explicit count, and another than the neighbouring counts."""
    scene = config_scene(config, volume={"downsample": 8})
    auto = render_with("gaussian_cone", scene, seed=5, pilot_pixels=0)
    np.testing.assert_array_equal(auto, render_with("gaussian_cone", scene, seed=5, shading_points=points,
                                                    pilot_pixels=0))
    for other in (points // 2, points * 2):
        assert not np.array_equal(auto, render_with("gaussian_cone", scene, seed=5, shading_points=other,
                                                    pilot_pixels=0))


def test_sample_spacing_reaches_the_cones_and_the_paper_keeps_its_own():
    """sample_spacing: the default's Gaussians 4 sigma apart (the same image as the explicit value, another
    than the paper's 2.5 sigma), the `paper` preset's 2.5 sigma as published."""
    scene = config_scene("bonsai", volume={"downsample": 8})
    auto = render_with("gaussian_cone", scene, seed=5)
    np.testing.assert_array_equal(auto, render_with("gaussian_cone", scene, seed=5, sample_spacing=4.0))
    assert not np.array_equal(auto, render_with("gaussian_cone", scene, seed=5, sample_spacing=2.5))
    paper = render_with("gaussian_cone", scene, seed=5, preset="paper")
    np.testing.assert_array_equal(paper, render_with("gaussian_cone", scene, seed=5, preset="paper",
                                                     sample_spacing=2.5))
    assert not np.array_equal(paper, render_with("gaussian_cone", scene, seed=5, preset="paper",
                                                 sample_spacing=4.0))


def test_emission_absorption_takes_the_defaults_count_of_points():
    """The benchmark's emission-absorption floor marches the same points as the default it is the floor of:
    2 on bonsai (a sphere of cones), although it traces no cone."""
    scene = config_scene("bonsai", volume={"downsample": 8})
    ea = render_with("gaussian_cone", scene, seed=5, emission_absorption=True)
    np.testing.assert_array_equal(ea, render_with("gaussian_cone", scene, seed=5, emission_absorption=True,
                                                  shading_points=2))
    assert not np.array_equal(ea, render_with("gaussian_cone", scene, seed=5, emission_absorption=True,
                                              shading_points=8))


@pytest.mark.slow
def test_sampled_shading_points_are_unbiased():
    """1 and 8 stratified shading points per pixel sample estimate the same image (a heterogeneous
    volume): their means agree within noise (measured 0.2 %), and 8 points are less noisy than 1 (measured
    0.85x: the pixel footprint and the cones' own sampling remain)."""
    scene = config_scene("bonsai", volume={"downsample": 8}, camera={"sampler": "independent"})
    one = [render_with("gaussian_cone", scene, spp=64, seed=s, shading_points=1) for s in (1, 2)]
    eight = [render_with("gaussian_cone", scene, spp=64, seed=s, shading_points=8) for s in (1, 2)]
    m1, m8 = np.mean(one), np.mean(eight)
    assert abs(m8 / m1 - 1) < 0.01, (m1, m8)
    noise = lambda a, b: np.sqrt(np.mean((a - b) ** 2))  # noqa: E731
    assert noise(*eight) < noise(*one)


@pytest.mark.slow
def test_a_subset_of_the_sphere_of_cones_is_unbiased():
    """sphere_stride 4 (two of the 8 sphere cones per shading point, the subset drawn per pixel sample) and 1
    (all 8) estimate the same image of a scene with both lobes: means within 0.5 % (measured 0.05 %), and
    at most 2 % of the pixels 4 standard deviations apart (measured 0.06 %). A sphere of 8 cones, not the
    default's 16: the same code at half the cost of tracing them all."""
    scene = config_scene("bonsai_moderate", res=24, volume={"downsample": 8})
    runs = {q: [render_with("gaussian_cone", scene, spp=64, seed=s, sphere_stride=q, sphere_cones=8,
                            hide_emitters=True)
                for s in (1, 2, 3)] for q in (1, 4)}
    m1, m4 = np.mean(runs[1]), np.mean(runs[4])
    assert abs(m4 / m1 - 1) < 0.005, (m1, m4)
    a, b = np.mean(runs[1], axis=0), np.mean(runs[4], axis=0)
    sd = np.sqrt((np.var(runs[1], axis=0, ddof=1) + np.var(runs[4], axis=0, ddof=1)) / 3) + 1e-6 * a.max()
    assert np.mean(np.abs(a - b) > 4 * sd) < 0.02


@pytest.mark.parametrize("config", ["bonsai_moderate", "bonsai_sky"])
def test_one_or_two_sub_cones_of_each_sphere_cone_are_unbiased(config):
    """sphere_sub_cones 1 and 2 (the first of each sphere cone's 3 sampled sub-cones, the split pattern
    turned at random) estimate the image of all 3, under a constant sky and under a sky image (each
    sub-cone weighted by the sky along its own direction): means within 0.5 %, and at most 2 % of the
    pixels 4 standard deviations apart."""
    import mitsuba as mi

    scene = config_scene(config, res=24, volume={"downsample": 8})
    integs = {m: mi.load_dict({"type": "gaussian_cone", "sphere_cones": 8, "sphere_stride": 4, "shading_points": 2,
                               "sphere_sub_cones": m, "hide_emitters": True}) for m in (1, 2, 3)}
    runs = {m: [render_with(integs[m], scene, spp=64, seed=s) for s in (1, 2, 3)] for m in (1, 2, 3)}
    full = np.mean(runs[3], axis=0)
    for m in (1, 2):
        assert abs(np.mean(runs[m]) / np.mean(runs[3]) - 1) < 0.005, (m, np.mean(runs[m]), np.mean(runs[3]))
        a = np.mean(runs[m], axis=0)
        sd = np.sqrt((np.var(runs[m], axis=0, ddof=1) + np.var(runs[3], axis=0, ddof=1)) / 3) + 1e-6 * full.max()
        assert np.mean(np.abs(a - full) > 4 * sd) < 0.02, m
    assert not np.array_equal(runs[1][0], runs[3][0])


@pytest.mark.slow
def test_stratified_quantiles_under_the_independent_sampler():
    """Under Mitsuba's independent sampler the pixel positions are jittered over distinct cells of the pixel
    (tests/test_render_loop.py), the quantile offset is stratified over each pixel's samples by their index
    and the integrator's other dimensions (the cones' and the sky's samples, the subsets of the sphere of
    cones) by permutations of it per pixel: the same mean as without (unbiased; measured 0.04 % apart, and
    0.05 % on a scene with both lobes, whose means over 4 seeds have 0.4 % noise), less noise (measured 0.35x
    here; 0.61x with the quantiles alone); under multijitter, which stratifies itself, nothing changes."""
    scene = config_scene("vis_male_moderate", res=32, volume={"downsample": 4}, camera={"sampler": "independent"})
    on = [render_with("gaussian_cone", scene, spp=16, seed=s, hide_emitters=True) for s in (1, 2)]
    off = [render_with("gaussian_cone", scene, spp=16, seed=s, stratify=False, hide_emitters=True) for s in (1, 2)]
    assert abs(np.mean(on) / np.mean(off) - 1) < 0.01, (np.mean(on), np.mean(off))
    noise = lambda a, b: np.sqrt(np.mean((a - b) ** 2))  # noqa: E731
    assert noise(*on) < 0.6 * noise(*off)
    both = config_scene("bonsai_moderate", res=32, volume={"downsample": 4}, camera={"sampler": "independent"})
    on = [render_with("gaussian_cone", both, spp=16, seed=s, hide_emitters=True) for s in range(4)]
    off = [render_with("gaussian_cone", both, spp=16, seed=s, stratify=False, hide_emitters=True) for s in range(4)]
    assert abs(np.mean(on) / np.mean(off) - 1) < 0.015, (np.mean(on), np.mean(off))
    assert noise(*on[:2]) < 0.6 * noise(*off[:2])
    mj = config_scene("bonsai", volume={"downsample": 8})
    np.testing.assert_array_equal(render_with("gaussian_cone", mj, spp=8, seed=3),
                                  render_with("gaussian_cone", mj, spp=8, seed=3, stratify=False))


@pytest.mark.slow
def test_oblique_dense_surface_against_closed_form():
    """A dense half-space (2.3 optical depths per voxel) seen at 0-80 degrees from its normal under AO
    (METHOD 3.1: oblique surfaces come out too dark). Prints the ratios to the closed form for the README.
    The r_c = 4 sigma of `sampled` keeps the Gaussians inside the cone: at 70 degrees it is closer to the
    closed form than the same preset with the paper's r_c = 2 sigma; with its Gaussians along the sampled
    directions, a near field to 8 sigma_0 of radius and r_c = 8 sigma, it is within 5 % up to 80 degrees
    (measured 0.992 0.998 0.995 0.988 0.976; 0.802 at 80 degrees before; with the finest level unfiltered,
    session 25: 0.991 0.999 1.000 1.001 1.020)."""
    from slab import half_space_ao_closed_form

    rows = {}
    for label, params in (("paper", {"preset": "paper"}), ("improved", {"preset": "improved"}),
                          ("sampled", {}), ("sampled r_sigma 2", {"r_sigma": 2.0})):
        rows[label] = [centre_value(render_with("gaussian_cone", half_space_scene(a), spp=16, hide_emitters=True,
                                                **params))
                       / half_space_ao_closed_form(a, 20.0) for a in (0.0, 30.0, 60.0, 70.0, 80.0)]
    print("\nhalf-space at 0/30/60/70/80 deg, ratio to closed form: "
          + "; ".join(f"{k} " + " ".join(f"{r:.3f}" for r in v) for k, v in rows.items()))
    assert all(abs(r - 1) < 0.05 for r in rows["sampled"]), rows["sampled"]  # 80 degrees included
    assert abs(rows["sampled"][3] - 1) < abs(rows["sampled r_sigma 2"][3] - 1), rows


@pytest.mark.parametrize("alpha", [60.0, 80.0])
def test_a_box_face_that_cuts_the_medium_against_closed_form(alpha):
    """A medium that fills its box up to the face the camera sees (a CT scan cut by its box), at 60 and 80
    degrees from the face's normal, under AO: within 3 % of the half-space's closed form. Each sub-cone ends
    where its own direction leaves the box; all of them ending where the axis does (as before) dropped the
    matter that the cone's lower half still crossed: 1.050 and 1.262 then, 0.983 and 0.989 now (measured)."""
    from slab import box_face_scene, half_space_ao_closed_form

    got = centre_value(render_with("gaussian_cone", box_face_scene(alpha), spp=64, hide_emitters=True))
    assert got / half_space_ao_closed_form(alpha, 20.0) == pytest.approx(1.0, abs=0.03)


def test_a_wide_ao_cone_split_3_keeps_the_gaussians_of_split_7():
    """A scene's split 3 for an AO cone from 25 degrees (where split 0 takes 7) is kept, with the far field's
    Gaussians as wide as the split-7 cone's: r_c / sigma scaled by the ratio of the sub-cones' tangents
    (1.41 at 30 degrees), so the table holds more, narrower samples than at the plain r_sigma; below 25
    degrees, for other splits and for the paper's fixed sub-cone directions (``paper``), r_sigma as given."""
    import math

    import mitsuba as mi

    from volcone.integrators.cone_kernels import DeviceTables
    from volcone.integrators.cone_table import SPLIT_DIVISOR
    from dataclasses import replace

    from volcone.integrators.gaussian_options import PRESETS, ao_r_sigma
    from volcone.integrators.gaussian_setup import add_table, prepare

    t = math.radians(30.0)
    ratio = math.tan(t / SPLIT_DIVISOR[3]) / math.tan(t / SPLIT_DIVISOR[7])
    o = replace(PRESETS["sampled"], r_sigma=16.0)
    assert o.sampled_axes and ao_r_sigma(o, 30.0, 3) == pytest.approx(16 * ratio)
    assert 1.40 < ao_r_sigma(replace(o, r_sigma=1.0), 30.0, 3) < 1.42
    assert ao_r_sigma(o, 24.9, 3) == ao_r_sigma(o, 30.0, 7) == ao_r_sigma(o, 30.0, 1) == 16.0
    assert ao_r_sigma(replace(o, sampled_axes=False), 30.0, 3) == 16.0
    integ = mi.load_dict({"type": "gaussian_cone", "split": 3, "hide_emitters": True})
    b = prepare(integ, half_space_scene(60.0, half_angle=30.0))
    ao = b.tables.specs["ao"]
    plain = DeviceTables()
    add_table(plain, integ.options, b.pyr, min(b.lighting.grid.spacing_xyz), "ao", ao.half_angle_deg, 3,
              ao.length, r_sigma=integ.options.r_sigma)
    assert ao.split == 3 and ao.n_samples > plain.specs["ao"].n_samples
    paper = mi.load_dict({"type": "gaussian_cone", "preset": "paper", "split": 3, "hide_emitters": True})
    bp = prepare(paper, half_space_scene(60.0, half_angle=30.0))
    spec = bp.tables.specs["ao"]
    kept = DeviceTables()
    add_table(kept, paper.options, bp.pyr, min(bp.lighting.grid.spacing_xyz), "ao", spec.half_angle_deg, 3,
              spec.length, r_sigma=paper.options.r_sigma)
    assert spec.n_samples == kept.specs["ao"].n_samples  # the paper's fixed directions: its r_sigma as it is


@pytest.mark.parametrize("half_angle,split", [(20.0, 3), (24.9, 3), (25.0, 7), (30.0, 7)])
def test_split_unsaid_follows_the_ao_cones_half_angle(half_angle, split):
    """split 0 (the default): 3 sub-cones below 25 degrees, 7 from 25 (a wider split-3 cone's sub-cones blur
    thin matter too far out); the image is the one of that split, and a given split is kept."""
    from volcone.integrators.gaussian_options import ao_split

    assert ao_split(0, half_angle) == split and ao_split(1, half_angle) == 1 and ao_split(3, 40.0) == 3
    scene = half_space_scene(60.0, half_angle=half_angle)
    unsaid = render_with("gaussian_cone", scene, spp=4, hide_emitters=True)
    np.testing.assert_array_equal(unsaid, render_with("gaussian_cone", scene, spp=4, hide_emitters=True, split=split))
    other = render_with("gaussian_cone", scene, spp=4, hide_emitters=True, split=10 - split)
    assert not np.array_equal(unsaid, other)
