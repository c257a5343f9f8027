"""The pilot that chooses gaussian_cone's sampling of its lighting per scene (integrators/tuning.py)."""
import numpy as np
import pytest

from helpers import config_scene, render_with


def test_the_default_is_kept_unless_a_candidate_is_clearly_cheaper_at_its_noise():
    from volcone.integrators.tuning import MARGIN, choose

    def m(v, c):
        return {"variance": v, "cost": c}

    assert choose([m(1.0, 1.0), m(0.5, 2.1), m(0.9, 1.0)]) == 0  # 1.05 and 0.9 x: within the margin
    assert choose([m(1.0, 1.0), m(0.2, 2.7), m(0.5, 1.2)]) == 1  # 0.54 x
    assert choose([m(1.0, 1.0), m(0.99 * MARGIN, 1.0)]) == 1
    assert choose([m(1.0, 1.0), m(float("inf"), 1.0)]) == 0


def test_the_pilot_grid_spreads_over_the_film_within_its_pixels():
    from volcone.integrators.tuning import pilot_grid

    assert pilot_grid((48, 32), 4096) == (1, 48, 32)  # a small film: every pixel
    for size in ((128, 128), (512, 384), (1000, 3), (4096, 4096)):
        k, nx, ny = pilot_grid(size, 4096)
        assert nx * ny <= 4096 and nx == -(-size[0] // k) and ny == -(-size[1] // k)
        assert pilot_grid(size, 4096)[0] == 1 or -(-size[0] // (k - 1)) * -(-size[1] // (k - 1)) > 4096


def test_the_candidates_vary_only_what_the_scene_leaves_free():
    from volcone.integrators.tuning import Tuning, sphere_candidates

    d = Tuning(4, 2)
    both = sphere_candidates(d, True, True)
    assert both[0] == d and len(set(both)) == len(both) == 6
    assert {c.sphere_stride for c in both} == {1, 2, 4, 8} and {c.shading_points for c in both} == {2, 4}
    assert sphere_candidates(Tuning(2, 2), False, True) == [Tuning(2, 2), Tuning(2, 4)]
    assert sphere_candidates(Tuning(4, 3), True, False) == [Tuning(4, 3), Tuning(8, 3), Tuning(2, 3), Tuning(1, 3)]
    # the sub-cones free too: one sub-cone per sphere cone, one cone per point (the cheapest), more cones or
    # more points
    subs = sphere_candidates(d, True, True, True)
    assert subs == [d, Tuning(8, 2, 1), Tuning(2, 2, 1), Tuning(1, 2, 1), Tuning(4, 4, 1), Tuning(2, 4, 1)]
    assert sphere_candidates(Tuning(2, 2), False, False, True) == [Tuning(2, 2), Tuning(2, 2, 1)]
    # a sphere of 16 cones: the free strides doubled, as many cones per point as of 8; a fixed stride kept
    d16 = Tuning(8, 2)
    assert sphere_candidates(d16, True, True, True, 2) == [d16, Tuning(16, 2, 1), Tuning(4, 2, 1), Tuning(2, 2, 1),
                                                          Tuning(8, 4, 1), Tuning(4, 4, 1)]
    assert sphere_candidates(Tuning(2, 2), False, True, False, 2) == [Tuning(2, 2), Tuning(2, 4)]


def test_the_cost_model_prices_a_sub_cone_at_a_fraction_of_a_cone():
    from volcone.integrators.tuning import COST_FIXED, Tuning, relative_cost

    full, one = relative_cost(Tuning(4, 2), 8), relative_cost(Tuning(4, 2, 1), 8)
    assert full == pytest.approx(COST_FIXED + 2 * (1.35 + 2)) and COST_FIXED < one < full
    # one sub-cone of each of 4 cones: about two cones of three
    assert relative_cost(Tuning(2, 2, 1), 8) < full < relative_cost(Tuning(1, 2, 1), 8)


@pytest.fixture(scope="module")
def sky_scene():
    """bonsai_sky (a sky image with its sun), downsampled: a scene that traces the sphere of cones."""
    return config_scene("bonsai_sky", res=24, volume={"downsample": 8})


@pytest.mark.parametrize("sampler", ["multijitter", "independent"])
def test_a_pilot_pass_estimates_the_rendered_pixels(sampler):
    """The pilot's pixels are the film's: the mean of its passes over 8 seeds at the grid's pixels (every
    2nd of a 24 x 24 film, sample positions drawn as the render draws them) agrees with the film's pixels
    (box filter) rendered with the same settings, within 4 standard deviations on all but 2 % of them and
    in the mean (whose standard error, from the seeds' spread, is 0.3 % here: a fixed 0.5 % was under
    2 of them)."""
    import mitsuba as mi

    from volcone.integrators.gaussian_cone import stride_scale
    from volcone.integrators.tuning import Tuning, pilot_grid, pilot_pass

    scene = config_scene("bonsai_sky", res=24, volume={"downsample": 8}, camera={"sampler": sampler})
    sensor = scene.sensors()[0]
    assert "Box" in str(sensor.film().rfilter())
    integ = mi.load_dict({"type": "gaussian_cone", "pilot_pixels": 0, "hide_emitters": True})
    fixed = Tuning(4 * stride_scale(integ.options.sphere_cones), 2)  # two cones per point
    assert integ.tuned(scene, sensor) == fixed  # pilot_pixels 0: the fixed defaults, no pilot
    grid = pilot_grid(sensor.film().crop_size(), 144)
    k, nx, ny = grid
    assert (k, nx, ny) == (2, 12, 12)
    stratified = integ.stratified_positions(sensor)
    assert stratified == (sampler == "independent")
    seeds = range(8)
    passes = np.stack([pilot_pass(integ, scene, sensor, grid, 16, 11 + s, fixed, stratified) for s in seeds])
    films = np.stack([render_with(integ, scene, spp=16, seed=1 + s)[k // 2::k, k // 2::k] for s in seeds])
    a, b = passes.mean(0), films.mean(0)
    per_seed = [x.reshape(len(seeds), -1).mean(1) for x in (passes, films)]
    se = np.sqrt(sum(np.var(m, ddof=1) for m in per_seed) / len(seeds))
    assert abs(a.mean() - b.mean()) < 4 * se and se < 0.01 * b.mean(), (a.mean(), b.mean(), se)
    sd = np.sqrt((passes.var(0, ddof=1) + films.var(0, ddof=1)) / len(seeds)) + 1e-6 * b.max()
    assert np.mean(np.abs(a - b) > 4 * sd) < 0.02


def test_the_pilots_variance_is_the_renders(sky_scene):
    """The pilot's variance of a pixel's 8-sample mean, from the difference of two passes, is that of the
    rendered image's pixels at 8 spp (their variance over 12 seeds, at the grid's pixels): within 25 %, in the
    mean over 4 pairs of the pilot's seeds (one pair's ratio spreads over 0.73-1.07 on this scene: the sky's
    sun, a few bright texels, makes the variance heavy-tailed)."""
    import mitsuba as mi

    from volcone.integrators.tuning import SEEDS, measure, pilot_grid

    sensor = sky_scene.sensors()[0]
    integ = mi.load_dict({"type": "gaussian_cone", "pilot_pixels": 0, "hide_emitters": True})
    grid = pilot_grid(sensor.film().crop_size(), 4096)
    fixed = integ.tuned(sky_scene, sensor)  # pilot_pixels 0: the fixed tuning, which the renders take
    pilot = np.mean([measure(integ, sky_scene, sensor, fixed, grid, False, integ.options.sphere_cones,
                             seeds=seeds)["variance"] for seeds in (SEEDS, (11, 12), (21, 22), (31, 32))])
    films = np.stack([render_with(integ, sky_scene, spp=8, seed=s) for s in range(1, 13)])
    rendered = float(films.var(0, ddof=1).mean())
    print(f"pilot variance {pilot:.3g}, rendered {rendered:.3g}")
    assert 0.75 < pilot / rendered < 1.25


def test_the_pilot_runs_once_per_scene(sky_scene):
    """The pilot runs before the first render, not again for other spp or seeds or a moved camera, again
    when the lighting changes; its choice is among its candidates, reported with their measurements; scenes
    without a sphere of cones, and options that leave nothing free, run none."""
    import mitsuba as mi

    from volcone.integrators.gaussian_cone import stride_scale
    from volcone.integrators.tuning import sphere_candidates

    integ = mi.load_dict({"type": "gaussian_cone", "hide_emitters": True})
    render_with(integ, sky_scene, spp=4, seed=1)
    render_with(integ, sky_scene, spp=16, seed=2)
    assert integ.builds["tuning"] == 1
    report = integ.tuning_report()
    candidates = integ.tuning_candidates(integ_lighting(integ, sky_scene))
    assert candidates == sphere_candidates(integ.fixed_tuning(integ_lighting(integ, sky_scene)), True, True, True,
                                           stride_scale(integ.options.sphere_cones))
    assert report["chosen"] in candidates
    assert [m["tuning"] for m in report["measured"]] == [c.label() for c in candidates]
    assert all(m["variance"] > 0 and m["cost"] > 0 for m in report["measured"])

    params = mi.traverse(sky_scene.sensors()[0])
    old = mi.Transform4f(params["to_world"])
    env = mi.traverse(sky_scene.emitters()[0])
    scale = float(env["scale"][0]) if hasattr(env["scale"], "__len__") else float(env["scale"])
    try:
        params["to_world"] = mi.Transform4f().translate([1.0, 0.0, 0.0]) @ old
        params.update()
        render_with(integ, sky_scene, spp=4, seed=1)
        assert integ.builds["tuning"] == 1
        env["scale"] = 2 * scale
        env.update()
        render_with(integ, sky_scene, spp=4, seed=1)
        assert integ.builds["tuning"] == 2
    finally:
        params["to_world"] = old
        params.update()
        env["scale"] = scale
        env.update()

    fixed = mi.load_dict({"type": "gaussian_cone", "hide_emitters": True, "sphere_stride": 2,
                          "shading_points": 2})
    render_with(fixed, sky_scene, spp=4)
    assert fixed.tuning_report() is None and "tuning" not in fixed.builds
    ao = mi.load_dict({"type": "gaussian_cone"})
    render_with(ao, config_scene("vis_male_moderate", res=16, volume={"downsample": 8}), spp=4)
    assert ao.tuning_report() is None and "tuning" not in ao.builds


@pytest.mark.parametrize("sampler", ["orthogonal", "stratified"])
def test_the_pilot_runs_under_samplers_that_round_the_sample_count(sampler):
    """Mitsuba's orthogonal and stratified samplers round a sample count to a (prime) square: the pilot's
    passes (8 spp asked, 9 kept) render at the count the sampler keeps (before session 22 they set a
    wavefront of 8 against 9 and the render failed), and the render after them is finite."""
    import mitsuba as mi

    scene = config_scene("bonsai_sky", res=16, volume={"downsample": 8}, camera={"sampler": sampler})
    integ = mi.load_dict({"type": "gaussian_cone", "hide_emitters": True, "pilot_pixels": 64})
    img = render_with(integ, scene, spp=4, seed=1)
    report = integ.tuning_report()
    assert report is not None and integ.builds["tuning"] == 1
    assert np.isfinite(img).all() and img.mean() > 0
    assert all(np.isfinite(m["variance"]) and m["variance"] > 0 for m in report["measured"])


def integ_lighting(integ, scene):
    from volcone.integrators.gaussian_setup import prepare

    return prepare(integ, scene).lighting


def test_a_call_of_sample_of_its_own_takes_the_fixed_sampling_not_the_last_renders(sky_scene):
    """``sample`` called outside ``render`` (no pilot for its scene) traces the fixed sampling, never the
    choice the pilot made for the scene rendered last: its radiance is that of ``tuning=fixed`` on the same
    samples."""
    import mitsuba as mi

    from volcone.integrators.tuning import Tuning

    integ = mi.load_dict({"type": "gaussian_cone", "hide_emitters": True})
    render_with(integ, sky_scene, spp=4, seed=1)
    chosen, fixed = integ.tuning_report()["chosen"], integ.fixed_tuning(integ_lighting(integ, sky_scene))
    n = 256
    u = np.random.default_rng(3).random((2, n))

    def radiance(tuning):
        from volcone.integrators.render_loop import sensor_ray

        sampler = mi.load_dict({"type": "independent"})
        sampler.seed(7, n)
        ray, _ = sensor_ray(sky_scene.sensors()[0], sampler, mi.Point2f(mi.Float(u[0]), mi.Float(u[1])))
        return np.array(integ.sample(sky_scene, sampler, mi.Ray3f(ray), tuning=tuning)[0], np.float64)

    own = radiance(None)
    assert np.array_equal(own, radiance(fixed)) and own.max() > 0
    other = chosen if chosen != fixed else Tuning(1, 4)
    assert not np.array_equal(own, radiance(other))
