"""The marches of integrators/march.py against closed forms in a homogeneous medium."""
from __future__ import annotations

import math

import numpy as np
import pytest
from helpers import camera_inside_scene, render_with


def _medium(sigma_t: float):
    import mitsuba as mi

    return mi.load_dict({"type": "homogeneous", "sigma_t": sigma_t, "albedo": 0.5})


@pytest.mark.parametrize("sigma,length,kappa", [(0.7, 3.0, None), (5.0, 2.0, 0.5), (0.01, 10.0, 0.5)])
def test_optical_depth_of_a_homogeneous_segment(sigma, length, kappa):
    import drjit as dr
    import mitsuba as mi

    from volcone.integrators.march import optical_depth
    from volcone.integrators.medium import opaque

    ray = mi.Ray3f(mi.Point3f(0, 0, 0), mi.Vector3f(0, 0, 1))
    t, tau, _, found = optical_depth(_medium(sigma), ray, mi.Float(0.0), mi.Float(length), mi.Bool(True),
                                     step=0.3, tau_max=1e4, kappa=None if kappa is None else opaque(kappa))
    dr.eval(t, tau)
    assert float(tau[0]) == pytest.approx(sigma * length, rel=1e-5)
    assert float(t[0]) == pytest.approx(length, rel=1e-6) and not bool(found[0])


@pytest.mark.parametrize("tau_star", [0.05, 0.9, 2.5])
def test_optical_depth_stops_where_the_target_depth_is_reached(tau_star):
    import mitsuba as mi

    from volcone.integrators.march import optical_depth

    sigma = 1.3
    ray = mi.Ray3f(mi.Point3f(0, 0, 0), mi.Vector3f(0, 0, 1))
    _, _, x, found = optical_depth(_medium(sigma), ray, mi.Float(0.0), mi.Float(10.0), mi.Bool(True), step=0.4,
                                   tau_max=1e4, tau_star=mi.Float(tau_star))
    assert bool(found[0])
    assert float(x[0]) == pytest.approx(tau_star / sigma, rel=1e-4)


def test_quantile_shading_is_the_single_scattering_integral():
    """Constant inscattered radiance 1: L = albedo (1 - e^{-tau}) for any number of points."""
    import drjit as dr
    import mitsuba as mi

    from volcone.integrators.march import march_quantiles

    sigma, length = 0.8, 2.0
    ray = mi.Ray3f(mi.Point3f(0, 0, 0), mi.Vector3f(0, 0, 1))
    for k in (1, 3):
        L, T = march_quantiles(_medium(sigma), ray, mi.Float(0.0), mi.Float(length), mi.Bool(True),
                               mi.Float(0.37), lambda p, wi, lit, k: mi.Color3f(1.0), n_points=k, step=0.25,
                               termination=1e-6)
        dr.eval(L, T)
        assert float(T[0]) == pytest.approx(math.exp(-sigma * length), rel=1e-5)
        assert np.array(L)[0, 0] == pytest.approx(0.5 * (1 - math.exp(-sigma * length)), rel=1e-5)


def test_quantile_points_in_proportion_to_the_rays_opacity():
    """K = ceil(n_points (1 - T)) points, at least one: a radiance of 1 at the first point only gives
    L = albedo (1 - T) / K, and the integral is still exact with a radiance of 1 at every point."""
    import drjit as dr
    import mitsuba as mi

    from volcone.integrators.march import march_quantiles

    ray = mi.Ray3f(mi.Point3f(0, 0, 0), mi.Vector3f(0, 0, 1))
    for sigma, k_max, k_expected in ((0.05, 4, 1), (0.2, 4, 2), (0.5, 4, 3), (3.0, 4, 4), (0.05, 1, 1),
                                     (3.0, 2, 2)):
        alpha = 1 - math.exp(-sigma * 2.0)
        for first_only, want in ((True, 0.5 * alpha / k_expected), (False, 0.5 * alpha)):
            L, _ = march_quantiles(_medium(sigma), ray, mi.Float(0.0), mi.Float(2.0), mi.Bool(True), mi.Float(0.37),
                                   lambda p, wi, lit, k: mi.Color3f(dr.select(k == 0, 1.0, 0.0) if first_only
                                                                    else 1.0),
                                   n_points=k_max, step=0.25, termination=1e-6)
            assert np.array(L)[0, 0] == pytest.approx(want, rel=1e-5), (sigma, k_max, first_only)


@pytest.mark.parametrize("march", ["quantiles", "steps"])
def test_a_ray_stopped_at_the_termination_hides_what_lies_behind_it(march):
    """The transmittance a march returns is that of the whole span for the background or a surface behind
    it: e^{-tau} where the ray got through, 0 where the march stopped at the termination (its rest
    unknown). e^{-tau} at the stop, the termination itself, lit the background through a dense volume."""
    import drjit as dr
    import mitsuba as mi

    from volcone.integrators import march as M

    ray = mi.Ray3f(mi.Point3f(0, 0, 0), mi.Vector3f(0, 0, 1))
    for sigma, want in ((1.0, math.exp(-2.0)), (10.0, 0.0)):  # tau 2 through, tau 20 past the termination
        if march == "quantiles":
            _, T = M.march_quantiles(_medium(sigma), ray, mi.Float(0.0), mi.Float(2.0), mi.Bool(True),
                                     mi.Float(0.37), lambda p, wi, lit, k: mi.Color3f(1.0), n_points=2, step=0.05,
                                     termination=0.01)
        else:
            _, T = M.march_steps(_medium(sigma), ray, mi.Float(0.0), mi.Float(2.0), mi.Bool(True),
                                 mi.load_dict({"type": "independent"}).clone(),
                                 lambda p, wi, lit, s: mi.Color3f(1.0), step=0.01, termination=0.01)
        dr.eval(T)
        assert float(T[0]) == pytest.approx(want, rel=1e-3, abs=1e-7), (march, sigma)


def _grid_medium(grid):
    """A heterogeneous medium on the unit cube with extinction ``grid`` (z, y, x), albedo 0.5."""
    import mitsuba as mi

    return mi.load_dict({"type": "heterogeneous", "albedo": 0.5,
                         "sigma_t": {"type": "gridvolume", "grid": mi.VolumeGrid(grid[..., None])}})


def _blob_medium(n=24):
    """A heterogeneous medium on the unit cube: a dense ball in empty space, and its grid (z, y, x)."""
    c = (np.arange(n) + 0.5) / n
    z, y, x = np.meshgrid(c, c, c, indexing="ij")
    r = np.sqrt((x - 0.45) ** 2 + (y - 0.55) ** 2 + (z - 0.5) ** 2)
    grid = np.where(r < 0.3, 40.0 * (1.2 - r), 0.0).astype(np.float32)
    return _grid_medium(grid), grid


def _rays_across_x(spread, n=512, seed=3):
    """(rays, t0, t1): n rays from the face x = 0 of the unit cube, mostly along +x (y and z slopes uniform
    in [-spread, spread]), with where they enter (t0 >= 0) and leave it."""
    import drjit as dr
    import mitsuba as mi

    rng = np.random.default_rng(seed)
    o = rng.uniform(0, 1, (n, 3)) * [0, 1, 1]
    d = np.stack([np.ones(n), rng.uniform(-spread, spread, n), rng.uniform(-spread, spread, n)], 1)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    ray = mi.Ray3f(mi.Point3f(*o.T.astype(np.float32)), mi.Vector3f(*d.T.astype(np.float32)))
    _, t0, t1 = mi.BoundingBox3f([0, 0, 0], [1, 1, 1]).ray_intersect(ray)
    return ray, dr.maximum(t0, 0.0), t1


@pytest.mark.parametrize("majorant_step,tol", [(None, 1e-5), (0.1, 0.01)])
def test_majorant_grid_steps(majorant_step, tol):
    """Leaping and masked lookups through the majorant grid change nothing; long steps where the block
    majorant is small stay within tol of the fine march."""
    import mitsuba as mi

    from volcone.integrators.march import optical_depth
    from volcone.integrators.medium import Box, opaque
    from volcone.integrators.occupancy import Occupancy

    medium, grid = _blob_medium()
    occ = Occupancy(grid, Box((0, 0, 0), (1, 1, 1)), 4)
    ray, t0, t1 = _rays_across_x(0.3)
    kw = dict(step=0.5 / 24, tau_max=1e4, kappa=opaque(0.5))
    _, fine, _, _ = optical_depth(medium, ray, t0, t1, mi.Bool(True), **kw)
    _, got, _, _ = optical_depth(medium, ray, t0, t1, mi.Bool(True), occ=occ, majorant_step=majorant_step, **kw)
    fine, got = np.array(fine), np.array(got)
    assert fine.max() > 5 and np.mean(fine > 0) > 0.3  # the rays do cross the ball
    np.testing.assert_allclose(np.exp(-got), np.exp(-fine), atol=tol)


def test_long_steps_in_thin_blocks_keep_thin_sheets():
    """majorant_step's long steps (a whole number of steps, at most LONG_STEPS) through a thin medium with
    one-voxel sheets in it: the optical depth stays within 10 % per ray (steps of two voxels across a
    sheet of one) and within 1 % on average."""
    import mitsuba as mi

    from volcone.integrators.march import LONG_STEPS, optical_depth
    from volcone.integrators.medium import Box, opaque
    from volcone.integrators.occupancy import Occupancy

    n = 64
    grid = np.full((n, n, n), 0.5, np.float32)
    grid[:, :, [9, 23, 40, 51]] = 3.0  # sheets across x (z, y, x order)
    medium = _grid_medium(grid)
    occ = Occupancy(grid, Box((0, 0, 0), (1, 1, 1)), 16)
    ray, t0, t1 = _rays_across_x(0.5)
    kw = dict(step=0.5 / n, tau_max=1e4, kappa=opaque(0.5))
    _, fine, _, _ = optical_depth(medium, ray, t0, t1, mi.Bool(True), **kw)
    _, got, _, _ = optical_depth(medium, ray, t0, t1, mi.Bool(True), occ=occ, majorant_step=0.1, **kw)
    rel = np.array(got) / np.array(fine) - 1
    assert LONG_STEPS <= 8
    assert abs(rel.mean()) < 0.01 and np.abs(rel).max() < 0.1, (rel.mean(), np.abs(rel).max())


def test_quantile_marches_resume_from_checkpoints_exactly(monkeypatch):
    """The marches to the shading points resume from the first march's checkpoints: the same steps, so
    the same points and the same image, bitwise, as marching each from the previous point."""
    import drjit as dr
    import mitsuba as mi

    from volcone.integrators import march
    from volcone.integrators.medium import Box, opaque
    from volcone.integrators.occupancy import Occupancy

    medium, grid = _blob_medium()
    occ = Occupancy(grid, Box((0, 0, 0), (1, 1, 1)), 4)
    rng = np.random.default_rng(5)
    n = 512
    o = np.stack([np.zeros(n), rng.uniform(0.2, 0.8, n), rng.uniform(0.2, 0.8, n)], 1)
    d = np.stack([np.ones(n), rng.uniform(-0.3, 0.3, n), rng.uniform(-0.3, 0.3, n)], 1)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    ray = mi.Ray3f(mi.Point3f(*o.T.astype(np.float32)), mi.Vector3f(*d.T.astype(np.float32)))
    _, t0, t1 = mi.BoundingBox3f([0, 0, 0], [1, 1, 1]).ray_intersect(ray)
    t0 = dr.maximum(t0, 0.0)
    xi = mi.Float(rng.uniform(0, 1, n).astype(np.float32))

    def shade():
        pts = []

        def lit(p, wi, active, k):
            pts.append(p)
            return mi.Color3f(p.x, p.y, p.z)

        L, T = march.march_quantiles(medium, ray, t0, t1, mi.Bool(True), xi, lit, n_points=3, step=0.5 / 24,
                                     termination=0.01, kappa=opaque(0.5), occ=occ)
        dr.eval(L, T)
        return np.array(L), np.array(T)

    with_cps = shade()
    monkeypatch.setattr(march, "QUANTILE_CHECKPOINTS", 0)  # no checkpoint: each march from the previous point
    without = shade()
    assert np.count_nonzero(with_cps[0]) > n  # points were lit
    np.testing.assert_array_equal(with_cps[0], without[0])
    np.testing.assert_array_equal(with_cps[1], without[1])
    _, tau, _, _, cps = march.optical_depth(medium, ray, t0, t1, mi.Bool(True), step=0.5 / 24, tau_max=4.6,
                                            kappa=opaque(0.5), occ=occ, checkpoints=7)
    assert len(cps) == 7
    ts, taus = np.array([np.array(c[0]) for c in cps]), np.array([np.array(c[1]) for c in cps])
    reached = ts > np.array(t0)  # a checkpoint the march never got to stays at (t0, 0)
    assert reached.any() and not reached.all()  # the march stops at tau_max on some rays
    assert np.all(np.where(reached, taus, 0) <= np.array(tau) + 1e-6)
    assert np.all(np.diff(np.where(reached, ts, 1e30), axis=0)[reached[1:]] >= 0)  # in order (a leap may pass two)


@pytest.mark.parametrize("peer", ["cone_mc", "voxel_cone", "sat"])
def test_the_peers_primary_march_follows_mitsubas_sensor_medium(peer):
    """primary_radiance, the peers' march, gets the medium the camera's rays start in: a camera inside the
    cube without a ``medium`` on its sensor sees nothing of it (volpath's convention, as gaussian_cone)."""
    outside, inside = (render_with(peer, camera_inside_scene(m), spp=4, hide_emitters=True) for m in (False, True))
    assert outside.max() == 0 and inside.mean() > 0.05
