"""integrators/lighting.py: the systematic choice of sphere cones and its probabilities, and the image it
gives under a sky image (unbiased against every cone, less noisy than choosing by the lobe's weights)."""
import numpy as np
import pytest

from helpers import config_scene, render_with


def test_systematic_pick_draws_each_item_with_its_probability():
    """Over t uniform in [0, 1), item k comes out for a fraction p_k of t, returned with its own p_k; the
    probabilities differ per lane."""
    import drjit as dr
    import mitsuba as mi

    from volcone.integrators.lighting import systematic_pick

    n_t = 4000
    t = (np.arange(n_t) + 0.5) / n_t
    lanes = np.array([[0.5, 0.25, 0.125, 0.125], [0.1, 0.0, 0.6, 0.3]])
    for p in lanes:
        k, pk = systematic_pick([mi.Float(np.full(n_t, x, np.float32)) for x in p], mi.Float(t))
        dr.eval(k, pk)
        k, pk = np.array(k), np.array(pk)
        np.testing.assert_allclose(np.bincount(k, minlength=len(p)) / n_t, p, atol=1e-3)
        np.testing.assert_allclose(pk, p[k], rtol=1e-6)
        assert np.all(k < len(p))


def test_pick_in_strata_draws_one_item_per_stratum_in_proportion_within_it():
    """Strata of q consecutive items (the last shorter): over u uniform, stratum j's item k comes out for a
    fraction p_k / sum of its stratum's p, returned with that probability; a stratum all of whose p are 0
    draws uniformly."""
    import drjit as dr
    import mitsuba as mi

    from volcone.integrators.lighting import pick_in_strata

    n_u = 3000
    u = mi.Float((np.arange(n_u) + 0.5) / n_u)
    p = np.array([0.3, 0.1, 0.2, 0.0, 0.0, 0.0, 0.25, 0.15])
    picks = pick_in_strata([mi.Float(np.full(n_u, x, np.float32)) for x in p], 3, u)
    assert len(picks) == 3
    for g0, (k, pk) in zip((0, 3, 6), picks):
        dr.eval(k, pk)
        k, pk = np.array(k), np.array(pk)
        g = p[g0:g0 + 3]
        want = g / g.sum() if g.sum() > 0 else np.full(len(g), 1 / len(g))
        assert np.all((k >= g0) & (k < g0 + len(g)))
        np.testing.assert_allclose(np.bincount(k - g0, minlength=len(g)) / n_u, want, atol=1e-3)
        np.testing.assert_allclose(pk, want[k - g0], rtol=1e-5)


def _selection(scene):
    import mitsuba as mi

    from volcone.integrators.gaussian_setup import prepare

    integ = mi.load_dict({"type": "gaussian_cone"})
    mi.render(scene, integrator=integ, spp=1)
    lt = prepare(integ, scene).lighting
    frame = mi.Frame3f(mi.Vector3f(np.float32([0.0, 0.6, -0.8]), np.float32([0.0, 0.0, 0.6]),
                                   np.float32([1.0, 0.8, 0.0])))
    return lt, [np.array(p) for p in lt.sphere_selection(frame, mi.Bool(True))]


def test_sphere_selection_sums_to_one_and_follows_the_sky():
    """Under a constant sky the probabilities are the lobe's weights (the isotropic lobe's Fibonacci cells
    hold 0.12-0.13 of it each); under the clear sky image of
    configs/bonsai_sky.toml they sum to 1, differ from cone to cone and none is below the floor."""
    from volcone.integrators.lighting import SELECTION_FLOOR

    lt, p = _selection(config_scene("bonsai_moderate", res=4, volume={"downsample": 8}))
    w = np.asarray(lt.lobes.sphere_weights) / sum(lt.lobes.sphere_weights)
    np.testing.assert_allclose(np.stack([np.broadcast_to(x, 3) for x in p]), np.repeat(w[:, None], 3, 1),
                               rtol=1e-6)
    lt, p = _selection(config_scene("bonsai_sky", res=4, volume={"downsample": 8}))
    p = np.stack(p)
    np.testing.assert_allclose(p.sum(0), 1.0, rtol=1e-5)
    assert np.all(p >= SELECTION_FLOOR * w[:, None] * (1 - 1e-5))
    assert np.all(p.max(0) > 1.5 * p.min(0))


@pytest.fixture(scope="module")
def sky_runs():
    """bonsai_sky at 24x24 (its volume downsampled 8x), 4 renders of 16 spp per set of parameters, cached for
    this module's tests: ``sky_runs(**params)`` -> (4, h, w, c). The sampling the pilot would choose is
    fixed (8 sphere cones, stride 4, 2 points, unless given): the tests compare the noise of other options at
    one setting (8 cones, not the default's 16: the subsets' code is the same, at half the cost)."""
    scene = config_scene("bonsai_sky", res=24, volume={"downsample": 8})
    done = {}

    def runs(**kw):
        kw = {"sphere_cones": 8, "sphere_stride": 4, "shading_points": 2, **kw}
        key = tuple(sorted(kw.items()))
        if key not in done:
            done[key] = np.stack([render_with("gaussian_cone", scene, spp=16, seed=s, hide_emitters=True, **kw)
                                  for s in range(4)])
        return done[key]
    return runs


def _assert_same_image(runs, every):
    """The renders ``runs`` (n, h, w, c) have the expectation of ``every``'s: means within 0.5 %, at most 2 %
    of the pixels 4 standard deviations apart."""
    assert abs(runs.mean() / every.mean() - 1) < 0.005, (runs.mean(), every.mean())
    a, b = every.mean(0), runs.mean(0)
    sd = np.sqrt((every.var(0, ddof=1) + runs.var(0, ddof=1)) / len(every)) + 1e-6 * a.max()
    assert np.mean(np.abs(a - b) > 4 * sd) < 0.02


@pytest.mark.slow
def test_sphere_cones_chosen_by_the_sky_are_unbiased_and_less_noisy(sky_runs):
    """bonsai_sky (a sky image with its sun taken out), downsampled: two of the eight sphere cones per
    shading point chosen by the sky's radiance give the image of all eight (means within 0.5 %, at most 2 %
    of the pixels 4 standard deviations apart), with less pixel noise than two chosen by the lobe's
    weights alone (measured 0.87x the pixel variance here; at 128x128, 16 spp, the error 0.0343 -> 0.0304)."""
    every, sky, weight = sky_runs(sphere_stride=1), sky_runs(), sky_runs(ambient_selection="weight")
    _assert_same_image(sky, every)
    ratio = sky.var(0, ddof=1).mean() / weight.var(0, ddof=1).mean()
    print(f"pixel variance, chosen by the sky / by the weights: {ratio:.3f}")
    assert ratio < 0.92


@pytest.mark.slow
def test_the_sphere_cones_control_variate_is_unbiased(sky_runs):
    """``sphere_control``: every sphere cone's coarse pilot plus the drawn cones' difference to it, weighted
    by their inverse probabilities, gives the image of all eight cones (bonsai_sky downsampled, as above:
    means within 0.5 %, at most 2 % of the pixels 4 standard deviations apart), and is not noisier than
    the subsets alone (its pixel variance printed; on marschner_lobb_sk1 at 128x128 the error at 16 spp
    0.0344 -> 0.0259). With the pyramid's finest level filtered, where it lowers the variance (0.93x); with
    the unfiltered one (the default since session 25) it does not (1.03x, measured), but stays unbiased."""
    every, cv, plain = (sky_runs(pyramid_level0="filtered", **kw)
                        for kw in ({"sphere_stride": 1}, {"sphere_control": True}, {}))
    _assert_same_image(cv, every)
    _assert_same_image(sky_runs(sphere_control=True), sky_runs(sphere_stride=1))
    ratio = cv.var(0, ddof=1).mean() / plain.var(0, ddof=1).mean()
    print(f"pixel variance, with the control variate / without: {ratio:.3f}")
    assert ratio < 1.0
