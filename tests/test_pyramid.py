"""Tests of the Gaussian tau_s pyramid (integrators/pyramid.py) against METHOD.md 1.4 and direct evaluation."""
import math
import time

import numpy as np
import pytest
from scipy.ndimage import map_coordinates

from volcone.integrators.pyramid import Pyramid, build_pyramid, lookup_trilinear, measure_effective_sigma

W1 = np.exp(-0.5 * np.arange(-3, 4) ** 2)
W1 /= W1.sum()


def direct_filter(field, spacing_in_xyz, world_xyz, dims_out_xyz, sigma):
    """Independent, non-separable 343-tap evaluation: 3D trilinear fetch (clamp-to-edge), 0 outside the box."""
    k = np.arange(-3, 4)
    kx, ky, kz = (a.ravel() for a in np.meshgrid(k, k, k, indexing="ij"))
    offs = np.stack([kx, ky, kz], axis=1).astype(float)                     # (343, 3) xyz
    w = np.exp(-0.5 * np.sum(offs ** 2, axis=1))
    w /= w.sum()
    world, sp = np.asarray(world_xyz, float), np.asarray(spacing_in_xyz, float)
    vox = world / np.asarray(dims_out_xyz)
    out = np.zeros(tuple(dims_out_xyz)[::-1])
    for iz, iy, ix in np.ndindex(*out.shape):
        c = (np.array([ix, iy, iz]) + 0.5) * vox
        t = c + sigma * offs
        inside = np.all((t >= 0) & (t <= world), axis=1)
        u = t / sp - 0.5
        vals = map_coordinates(field.astype(float), [u[:, 2], u[:, 1], u[:, 0]], order=1, mode="nearest")
        out[iz, iy, ix] = np.sum(w * vals * inside)
    return out


@pytest.mark.parametrize("mode", ["opacity", "extinction"])
def test_matches_direct_343_tap(mode):
    rng = np.random.default_rng(1)
    tau = rng.exponential(0.8, size=(6, 5, 7)).astype(np.float32)       # (z, y, x)
    spacing = (1.0, 1.5, 0.75)
    pyr = build_pyramid(tau, spacing, base_voxel=1.1, mode=mode)
    world = np.array([7 * 1.0, 5 * 1.5, 6 * 0.75])
    assert pyr.box_max_xyz == pytest.approx(tuple(world))
    assert pyr.sigma0 == 1.1 and pyr.levels[0].shape == (5, 7, 7)      # ceil(world / 1.1), (z, y, x)
    field = 1.0 - np.exp(-tau.astype(float)) if mode == "opacity" else tau.astype(float)
    sp = np.array(spacing)
    for l, lv in enumerate(pyr.levels):
        dims = pyr.dims_xyz(l)
        field = direct_filter(field, sp, world, dims, 1.1 * 2 ** l)
        sp = world / np.array(dims)
        expect = -np.log(1.0 - field) if mode == "opacity" else field
        np.testing.assert_allclose(lv, expect, rtol=2e-5, atol=1e-6, err_msg=f"level {l}")
        np.testing.assert_allclose(pyr.voxel_size_xyz[l], sp)
    assert [lv.shape for lv in pyr.levels] == [(5, 7, 7), (3, 4, 4), (2, 2, 2)]


@pytest.mark.parametrize("mode,tau", [("opacity", 0.7), ("opacity", 3.0), ("extinction", 0.7)])
def test_homogeneous_keeps_tau(mode, tau):
    n = 96
    pyr = build_pyramid(np.full((n, n, n), tau, np.float32), (1.0, 1.0, 1.0), mode=mode, n_levels=3)
    margin = 0.0
    for l in range(3):
        margin += 3 * pyr.sigma[l] + 2 * pyr.voxel_size_xyz[l][0]         # support of the border effect
        v = pyr.voxel_size_xyz[l][0]
        c = (np.arange(pyr.levels[l].shape[0]) + 0.5) * v
        idx = np.flatnonzero((c > margin) & (c < n - margin))
        assert idx.size > 0
        core = pyr.levels[l][np.ix_(idx, idx, idx)]
        np.testing.assert_allclose(core, tau, rtol=2e-5)
        # and the border is lower (taps outside the box count 0)
        assert pyr.levels[l][0, 0, 0] < 0.9 * tau


def test_levels_halve_and_metadata():
    tau = np.zeros((10, 33, 20), np.float32)                               # z, y, x
    pyr = build_pyramid(tau, (1.0, 0.5, 2.0), base_voxel=0.5)
    world = (20.0, 16.5, 20.0)
    assert pyr.box_min_xyz == (0.0, 0.0, 0.0) and pyr.box_max_xyz == world
    dims = [pyr.dims_xyz(l) for l in range(pyr.n_levels)]
    assert dims[0] == (40, 33, 40)
    for a, b in zip(dims, dims[1:]):
        assert b == tuple(max(1, -(-d // 2)) for d in a)
    assert max(dims[-1]) <= 2 < max(dims[-2])                                # default stop
    for l in range(pyr.n_levels):
        assert pyr.voxel_size_xyz[l] == pytest.approx(tuple(w / d for w, d in zip(world, dims[l])))
        assert pyr.sigma[l] == 0.5 * 2 ** l and pyr.levels[l].dtype == np.float32
    assert build_pyramid(tau, (1.0, 0.5, 2.0), n_levels=9).dims_xyz(8) == (1, 1, 1)


@pytest.mark.parametrize("mode", ["extinction", "opacity"])
def test_delta_impulse_gives_normalized_gaussian(mode):
    n, c, amp = 15, 7, 0.3
    tau = np.zeros((n, n, n), np.float32)
    tau[c, c, c] = amp
    lv = build_pyramid(tau, (1.0, 1.0, 1.0), mode=mode, n_levels=1).levels[0]
    w3 = W1[:, None, None] * W1[None, :, None] * W1[None, None, :]
    expect = np.zeros((n, n, n))
    if mode == "extinction":
        expect[c - 3:c + 4, c - 3:c + 4, c - 3:c + 4] = amp * w3
    else:
        expect[c - 3:c + 4, c - 3:c + 4, c - 3:c + 4] = -np.log(1 - w3 * (1 - math.exp(-amp)))
    np.testing.assert_allclose(lv, expect, rtol=1e-5, atol=1e-9)
    assert W1.sum() == pytest.approx(1.0)


def test_mass_conservation_extinction():
    rng = np.random.default_rng(3)
    n = 64
    tau = np.zeros((n, n, n), np.float32)
    tau[28:36, 26:38, 30:34] = rng.uniform(0, 2, size=(8, 12, 4))
    mass = tau.astype(float).sum()                                          # unit voxels
    pyr = build_pyramid(tau, (1.0, 1.0, 1.0), mode="extinction", n_levels=3)
    for l, lv in enumerate(pyr.levels):
        m = lv.astype(float).sum() * np.prod(pyr.voxel_size_xyz[l])
        assert m == pytest.approx(mass, rel=2e-3), f"level {l}"
    # resampling base grids (smooth field: a Gaussian blob of width 3). Ratio 2 with sigma0 = 1 (the
    # paper's 256 -> 128 setup) keeps the mass. A non-integer ratio (64/60) does not, exactly: the
    # trilinear fetch at an incommensurate lattice aliases the input lattice's spectral replica
    # (sinc^2(1/h) ~ 0.4 % per axis), and the 7 taps at spacing sigma0 = h do not suppress it.
    x = np.arange(n) + 0.5
    g = np.exp(-0.5 * ((x - 31.3) / 3.0) ** 2)
    blob = (g[:, None, None] * g[None, :, None] * g[None, None, :]).astype(np.float32)
    for base, s0, rel in ((2.0, 1.0, 2e-3), (64 / 60, None, 2.5e-2)):
        pyr2 = build_pyramid(blob, (1.0, 1.0, 1.0), base_voxel=base, sigma0=s0, mode="extinction", n_levels=3)
        for l, lv in enumerate(pyr2.levels):
            m = lv.astype(float).sum() * np.prod(pyr2.voxel_size_xyz[l])
            assert m == pytest.approx(blob.astype(float).sum(), rel=rel), f"base {base} level {l}"


def test_opacity_mode_below_filtered_extinction():
    """Jensen (METHOD 1.4): -ln(1 - G*alpha) <= G*tau at level 0, with equality only for uniform tau."""
    rng = np.random.default_rng(5)
    tau = rng.exponential(1.0, size=(12, 12, 12)).astype(np.float32)
    op = build_pyramid(tau, (1.0, 1.0, 1.0), mode="opacity", n_levels=1).levels[0]
    ex = build_pyramid(tau, (1.0, 1.0, 1.0), mode="extinction", n_levels=1).levels[0]
    assert np.all(op <= ex * (1 + 1e-5) + 1e-7)
    assert np.mean(op) < 0.9 * np.mean(ex)


def test_geometric_mode_lies_between_opacity_and_extinction():
    """``geometric``: per level the geometric mean of the opacity and the extinction pyramids' tau_s (a thin
    dense sheet keeps more of its depth than opacity filtering leaves it; partial coverage less than
    extinction filtering over-counts); equal to both for a uniform medium."""
    rng = np.random.default_rng(6)
    tau = rng.exponential(1.0, size=(12, 12, 12)).astype(np.float32)
    pyr = {m: build_pyramid(tau, (1.0, 1.0, 1.0), mode=m, n_levels=2) for m in ("opacity", "extinction", "geometric")}
    for l in range(2):
        op, ex, ge = (pyr[m].levels[l] for m in ("opacity", "extinction", "geometric"))
        assert np.allclose(ge, np.sqrt(op * ex), rtol=1e-5, atol=1e-7)
        assert np.all(op <= ge * (1 + 1e-5) + 1e-7) and np.all(ge <= ex * (1 + 1e-5) + 1e-7)
    flat = build_pyramid(np.full((8, 8, 8), 0.7, np.float32), (1.0, 1.0, 1.0), mode="geometric", n_levels=1)
    assert flat.levels[0][4, 4, 4] == pytest.approx(0.7, rel=1e-4)


def _ramp_pyramid():
    nz, ny, nx = 4, 5, 6
    iz, iy, ix = np.meshgrid(np.arange(nz), np.arange(ny), np.arange(nx), indexing="ij")
    vox = (1.0, 2.0, 0.5)
    # value linear in the world position of the voxel centre
    lv = (1.0 + 0.3 * (ix + 0.5) * vox[0] - 0.2 * (iy + 0.5) * vox[1] + 0.5 * (iz + 0.5) * vox[2]).astype(np.float32)
    return Pyramid(levels=[lv], voxel_size_xyz=[vox], sigma=[1.5], sigma0=1.5, box_min_xyz=(0.0, 0.0, 0.0),
                   box_max_xyz=(6.0, 10.0, 2.0), mode="extinction")


def test_lookup_trilinear():
    pyr = _ramp_pyramid()
    lin = lambda p: 1.0 + 0.3 * p[..., 0] - 0.2 * p[..., 1] + 0.5 * p[..., 2]
    rng = np.random.default_rng(7)
    # interior (inside the hull of voxel centres): exact for a linear field
    p = rng.uniform([0.5, 1.0, 0.25], [5.5, 9.0, 1.75], size=(200, 3))
    np.testing.assert_allclose(lookup_trilinear(pyr, 0, p), lin(p), rtol=1e-6)
    # voxel centres
    lv = pyr.levels[0]
    assert lookup_trilinear(pyr, 0, [[(2 + 0.5) * 1.0, (3 + 0.5) * 2.0, (1 + 0.5) * 0.5]]) == pytest.approx(lv[1, 3, 2])
    # outer half voxel: clamp-to-edge (constant along x beyond the last centre)
    a, b = lookup_trilinear(pyr, 0, np.array([[5.6, 4.0, 1.0], [6.0, 4.0, 1.0]]))
    assert a == pytest.approx(b) and a == pytest.approx(lin(np.array([5.5, 4.0, 1.0])), rel=1e-6)
    # outside: clamped value times exp(-d^2 / (2 sigma^2))
    q = np.array([[7.0, 11.0, 1.0], [-1.0, 4.0, 3.0]])
    d2 = np.array([1.0 + 1.0, 1.0 + 1.0])
    inside = lookup_trilinear(pyr, 0, np.clip(q, 0, [6.0, 10.0, 2.0]))
    np.testing.assert_allclose(lookup_trilinear(pyr, 0, q), inside * np.exp(-d2 / (2 * 1.5 ** 2)), rtol=1e-12)
    with pytest.raises(ValueError, match="level"):
        lookup_trilinear(pyr, 1, q)


def test_flat_layout():
    rng = np.random.default_rng(11)
    pyr = build_pyramid(rng.uniform(0, 1, (9, 7, 13)).astype(np.float32), (1.0, 1.0, 1.0))
    data, offsets, dims = pyr.flat()
    assert data.dtype == np.float32 and data.size == sum(lv.size for lv in pyr.levels)
    for l, lv in enumerate(pyr.levels):
        nx, ny, nz = dims[l]
        assert lv.shape == (nz, ny, nx)
        ix, iy, iz = rng.integers(0, nx, 20), rng.integers(0, ny, 20), rng.integers(0, nz, 20)
        np.testing.assert_array_equal(data[offsets[l] + (iz * ny + iy) * nx + ix], lv[iz, iy, ix])


def test_effective_sigma():
    pyr = build_pyramid(np.zeros((8, 8, 8), np.float32), (1.0, 1.0, 1.0), n_levels=4)
    eff = [pyr.effective_sigma(l) for l in range(4)]
    np.testing.assert_allclose(eff, [1.0, math.sqrt(5), math.sqrt(21), math.sqrt(85)])
    measured = measure_effective_sigma(4)
    np.testing.assert_allclose(measured, eff, rtol=0.04)
    assert measured[3] > 1.1 * 8.0                                         # not the nominal 2^l
    with pytest.raises(ValueError, match="level"):
        pyr.effective_sigma(4)


@pytest.mark.parametrize("mode", ["opacity", "extinction", "geometric"])
def test_level0_data_is_the_extinction_and_leaves_the_levels_above(mode):
    """level0="data": level 0 is sigma_t itself on the medium's own grid, the trilinear resample of it on
    another (checked at its voxel centres), and every coarser level is the filtered pyramid's, unchanged."""
    rng = np.random.default_rng(4)
    tau = rng.exponential(2.0, size=(9, 8, 10)).astype(np.float32)
    filt = build_pyramid(tau, (1.0, 1.0, 1.0), mode=mode)
    data = build_pyramid(tau, (1.0, 1.0, 1.0), mode=mode, level0="data")
    assert data.level0 == "data" and filt.level0 == "filtered"
    np.testing.assert_allclose(data.levels[0], tau, rtol=1e-6)
    assert not np.allclose(filt.levels[0], tau, rtol=0.05)
    for a, b in zip(data.levels[1:], filt.levels[1:]):
        np.testing.assert_array_equal(a, b)
    assert data.effective_sigma(0) == 0.0 and data.effective_sigma(2) == filt.effective_sigma(2)
    coarse = build_pyramid(tau, (1.0, 1.0, 1.0), base_voxel=1.5, mode=mode, level0="data")
    nz, ny, nx = coarse.levels[0].shape
    v = coarse.voxel_size_xyz[0]
    z, y, x = np.meshgrid(*[(np.arange(n) + 0.5) * v[a] - 0.5 for n, a in ((nz, 2), (ny, 1), (nx, 0))],
                          indexing="ij")
    expect = map_coordinates(tau.astype(float), [z, y, x], order=1, mode="nearest")
    np.testing.assert_allclose(coarse.levels[0], expect, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("kwargs,name", [
    (dict(sigma_t=np.zeros((4, 4))), "sigma_t"), (dict(sigma_t=-np.ones((4, 4, 4))), "sigma_t"),
    (dict(sigma_t=np.full((4, 4, 4), np.inf)), "sigma_t"), (dict(spacing_xyz=(1.0, 0.0, 1.0)), "spacing_xyz"),
    (dict(spacing_xyz=(1.0, 1.0)), "spacing_xyz"), (dict(base_voxel=0.0), "base_voxel"),
    (dict(mode="alpha"), "mode"), (dict(n_levels=0), "n_levels"), (dict(n_levels=13), "n_levels"),
    (dict(sigma0=-1.0), "sigma0"), (dict(level0="raw"), "level0"),
])
def test_bad_input(kwargs, name):
    args = dict(sigma_t=np.zeros((4, 4, 4), np.float32), spacing_xyz=(1.0, 1.0, 1.0))
    args.update(kwargs)
    with pytest.raises(ValueError, match=name):
        build_pyramid(**args)


def test_build_time_128():
    tau = np.random.default_rng(0).exponential(0.5, size=(128, 128, 128)).astype(np.float32)
    t0 = time.perf_counter()
    pyr = build_pyramid(tau, (1.0, 1.0, 1.0))
    dt = time.perf_counter() - t0
    print(f"\nbuild_pyramid 128^3 -> {pyr.n_levels} levels: {dt:.3f} s")
    assert pyr.n_levels == 7
