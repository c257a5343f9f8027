"""integrators/render_loop.py: Mitsuba's render loop in Python, with jittered pixel positions."""
from __future__ import annotations

import numpy as np
import pytest

from helpers import config_scene


@pytest.mark.parametrize("spp", [1, 2, 3, 5, 8, 12, 16, 64])
def test_jittered_offsets_are_uniform_and_fill_distinct_cells(spp):
    """Every position is uniform in its pixel (each cell of the grid as often as the others over many
    pixels, within 5 standard deviations) and a pixel's samples fall into distinct cells."""
    import drjit as dr
    import mitsuba as mi

    from volcone.integrators.render_loop import jittered_offsets, strata_grid

    pixels = 4096
    m, n = strata_grid(spp)
    assert m * n >= spp and m * n < spp + max(m, n)
    idx = dr.arange(mi.UInt32, pixels * spp)
    pixel, s = idx // spp, idx % spp
    u = mi.Point2f(0.5)
    off = jittered_offsets(pixel, s, spp, seed=7, u=u)
    x, y = np.array(off.x), np.array(off.y)
    assert x.min() > 0 and x.max() < 1 and y.min() > 0 and y.max() < 1
    cell = (np.floor(y * n) * m + np.floor(x * m)).astype(int).reshape(pixels, spp)
    assert all(len(set(c)) == spp for c in cell)
    counts = np.bincount(cell.ravel(), minlength=m * n)
    p = spp / (m * n)
    expected, sd = pixels * p, np.sqrt(pixels * p * (1 - p)) + 1e-9
    assert np.all(np.abs(counts - expected) <= 5 * sd + 1e-6), (counts, expected, sd)
    other = jittered_offsets(pixel, s, spp, seed=8, u=u)  # another seed, other cells
    assert spp == 1 or not np.array_equal(np.array(other.x), x) or not np.array_equal(np.array(other.y), y)


@pytest.mark.parametrize("spp", [4, 12, 16, 64])
def test_jittered_offsets_stratify_each_axis(spp):
    """On a full grid (m n = spp) a pixel's positions also fall into spp distinct strata of width 1 / spp
    along x and along y (the correlated multi-jitter of the sub-cells), and each axis is uniform over many
    pixels (each quarter of a stratum as often as the others, within 5 standard deviations). A uniform point
    of each cell, the rule before, fails the first: it leaves the 1D projections to chance."""
    import drjit as dr
    import mitsuba as mi

    from volcone.integrators.render_loop import jittered_offsets, strata_grid

    m, n = strata_grid(spp)
    assert m * n == spp
    pixels = 4096
    idx = dr.arange(mi.UInt32, pixels * spp)
    pixel, s = idx // spp, idx % spp
    rng = np.random.default_rng(1)
    # u kept off the sub-cells' edges, where the float32 sum may round into the next stratum
    u = mi.Point2f(*(0.001 + 0.998 * rng.random((2, pixels * spp))))
    off = jittered_offsets(pixel, s, spp, seed=5, u=u)
    for axis in (np.array(off.x), np.array(off.y)):
        strata = np.floor(axis * spp).astype(int).reshape(pixels, spp)
        assert all(len(set(c)) == spp for c in strata)
        fine = np.bincount(np.floor(axis * 4 * spp).astype(int), minlength=4 * spp)  # uniform within strata
        assert np.all(np.abs(fine - pixels / 4) <= 5 * np.sqrt(pixels / 4))


def test_strata_2d_fill_distinct_cells_independent_of_the_positions():
    """PixelStrata.uniform_2d: a pixel's samples in distinct cells of the square, in another order than the
    positions' cells (dimension 0) and than another dimension's."""
    import drjit as dr
    import mitsuba as mi

    from volcone.integrators.render_loop import PixelStrata, jittered_offsets, strata_grid

    pixels, spp = 1024, 16
    m, n = strata_grid(spp)
    idx = dr.arange(mi.UInt32, pixels * spp)
    pixel, s = idx // spp, idx % spp
    strata, u = PixelStrata(pixel, s, spp, 3), mi.Point2f(0.5)

    def cells(p):
        return (np.floor(np.array(p.y) * n) * m + np.floor(np.array(p.x) * m)).astype(int).reshape(pixels, spp)

    a, b = cells(strata.uniform_2d(u, 3)), cells(strata.uniform_2d(u, 5))
    pos = cells(jittered_offsets(pixel, s, spp, 3, u))
    assert all(len(set(c)) == spp for c in a)
    assert np.mean(a == pos) < 0.2 and np.mean(a == b) < 0.2  # 1 / 16 expected for independent ones


def test_the_python_loop_is_mitsubas_loop():
    """With the positions drawn from the sampler (jitter=False) the Python loop gives Mitsuba's image, bit for
    bit; with jitter it is what ``mi.render`` gives for gaussian_cone under ``independent`` (stratify)."""
    import mitsuba as mi

    from volcone.config import load_config
    from volcone.integrators.render_loop import render_stratified
    from volcone.scene import integrator_dict

    cfg = load_config("engine_moderate")
    scene = config_scene(cfg, res=16, volume={"downsample": 4}, camera={"sampler": "independent"})
    plain = mi.load_dict(integrator_dict(cfg, "gaussian_cone", stratify=False))
    np.testing.assert_array_equal(np.array(render_stratified(plain, scene, 0, 3, 4, jitter=False)),
                                  np.array(mi.render(scene, integrator=plain, spp=4, seed=3)))
    default = mi.load_dict(integrator_dict(cfg, "gaussian_cone"))
    np.testing.assert_array_equal(np.array(render_stratified(default, scene, 0, 3, 4)),
                                  np.array(mi.render(scene, integrator=default, spp=4, seed=3)))
    with pytest.raises(ValueError, match="gaussian_cone: .* samples in one pass"):
        render_stratified(default, scene, 0, 0, 2 ** 25)


@pytest.mark.slow
def test_jittered_positions_are_unbiased_and_less_noisy():
    """Against Mitsuba's own positions (the same integrator, jitter=False) over 6 seeds each: the image means
    agree within 4 standard errors, and the pixel noise is lower (measured 0.65x here)."""
    from volcone.config import load_config
    from volcone.integrators.render_loop import render_stratified
    from volcone.scene import integrator_dict
    import mitsuba as mi

    cfg = load_config("bonsai_moderate")
    scene = config_scene(cfg, res=24, volume={"downsample": 4}, camera={"sampler": "independent"})
    integ = mi.load_dict(integrator_dict(cfg, "gaussian_cone"))
    on = np.stack([np.array(render_stratified(integ, scene, 0, s, 8))[..., :3] for s in range(6)])
    off = np.stack([np.array(render_stratified(integ, scene, 0, 100 + s, 8, jitter=False))[..., :3]
                    for s in range(6)])
    # the mean over the image, per seed: its spread over seeds is the standard error of each side
    m_on, m_off = on.mean(axis=(1, 2, 3)), off.mean(axis=(1, 2, 3))
    se = np.sqrt(m_on.var(ddof=1) / 6 + m_off.var(ddof=1) / 6)
    assert abs(m_on.mean() - m_off.mean()) < 4 * se + 1e-4 * m_off.mean(), (m_on.mean(), m_off.mean(), se)
    noise_on, noise_off = on.std(axis=0, ddof=1).mean(), off.std(axis=0, ddof=1).mean()
    print(f"pixel noise, jittered / Mitsuba's positions: {noise_on / noise_off:.2f}")
    assert noise_on < 0.8 * noise_off

