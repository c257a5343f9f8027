"""Tests of the Gaussian-cone sample table (integrators/cone_table.py) against METHOD.md 1.3-1.7."""
import math

import numpy as np
import pytest

from volcone.integrators.cone_table import (PARENT_INDEX, ROW_FIELDS, amplitude_factor, build_cone_table,
                                            inherit, optical_depth_uniform)

# METHOD 1.6 table: (theta, split, L) -> samples, {state: count}, (min level, max level)
METHOD_ROWS = [
    ((20.0, 3, 207.6), 15, {1: 1, 3: 14, 7: 0}, (0, 5)),
    ((25.0, 7, 207.6), 17, {1: 1, 3: 2, 7: 14}, (0, 5)),
    ((2.0, 1, 332.6), 51, {1: 51, 3: 0, 7: 0}, (0, 3)),
    ((0.5, 1, 332.6), 113, {1: 113, 3: 0, 7: 0}, (0, 1)),
]
PRESETS = [r[0] for r in METHOD_ROWS] + [(15.0, 7, 423.5), (10.0, 3, 268.84), (30.0, 3, 221.7), (80.0, 7, 100.0)]


@pytest.mark.parametrize("args,n,counts,levels", METHOD_ROWS)
def test_method_sample_counts(args, n, counts, levels):
    t = build_cone_table(*args, sigma0=1.0, initial_step=3.0)
    assert t.n_samples == n
    assert t.counts == counts
    assert (int(t.level.min()), int(t.level.max())) == levels
    assert t.position[-1] >= args[2] > t.position[-2]  # stops at the first sample at/past L


@pytest.mark.parametrize("args", PRESETS)
def test_rule_invariants(args):
    theta, split, L = args
    t = build_cone_table(theta, split, L)
    pos, sig, n = t.position, t.sigma, t.n_cones
    assert pos[0] == 3.0 and np.all(np.diff(pos) > 0)
    assert np.all(np.diff(t.level) >= 0) and np.all(np.diff(n) >= 0)
    assert set(np.unique(n)) <= {1, 3, 7} and n.max() <= split
    # spacing d sigma_a + d sigma_b; sigma = sigma0 2^level
    np.testing.assert_allclose(np.diff(pos), 1.25 * (sig[:-1] + sig[1:]), rtol=0, atol=1e-12)
    np.testing.assert_allclose(sig, 2.0 ** t.level)
    # radius of the sub-cone in its state; accepted only if r <= 2 sigma
    div = {1: 1.0, 3: 1 + 2 / math.sqrt(3), 7: 3.01}
    th_eff = np.radians(theta) / np.array([div[k] for k in n])
    np.testing.assert_allclose(t.radius, pos * np.tan(th_eff), rtol=1e-12)
    assert np.all(t.radius <= 2.0 * sig * (1 + 1e-12))
    # a level only goes up if the previous level failed at that candidate: r > 2 sigma_old = sigma_new
    up = np.flatnonzero(np.diff(t.level) > 0) + 1
    assert np.all(t.radius[up] > sig[up] * (1 - 1e-12))
    # p_r = erf, amplitude = 2 (p_r sigma / r)^2 (1.3), within the level range of 1.3
    from scipy.special import erf
    np.testing.assert_allclose(t.p_r, erf(t.radius / (sig * math.sqrt(2))), rtol=1e-12)
    np.testing.assert_allclose(t.amplitude, 2 * (t.p_r * sig / t.radius) ** 2, rtol=1e-10)
    a_min, a_one = amplitude_factor(2.0, 1.0), amplitude_factor(1.0, 1.0)  # 0.4560, 0.9316
    assert np.all(t.amplitude >= a_min * (1 - 1e-12)) and np.all(t.amplitude <= 4 / math.pi)
    assert np.all((t.amplitude[up] >= a_min * (1 - 1e-12)) & (t.amplitude[up] < a_one))
    # weights: h_0 = 0.5 sigma0 sqrt(2 pi), h_j = Delta_{j-1}/2, so sum_{j>=1} h_j = (p_last - p_0)/2
    assert t.weight[0] == pytest.approx(0.5 * math.sqrt(2 * math.pi))
    np.testing.assert_allclose(t.weight[1:], 0.5 * np.diff(pos))
    assert t.weight[1:].sum() == pytest.approx(0.5 * (pos[-1] - pos[0]))
    assert t.step[-1] == 0 and np.allclose(pos[0] + np.concatenate([[0], np.cumsum(t.step[:-1])]), pos)


def test_first_split_level_change_interval():
    """METHOD 1.5: the first level-1 interval is 1.25 sigma + 2.5 sigma = 3.75; its h is 1.875."""
    t = build_cone_table(20.0, 3, 207.6)
    j = int(np.flatnonzero(t.level == 1)[0])
    assert t.position[j] - t.position[j - 1] == pytest.approx(3.75)
    assert t.weight[j] == pytest.approx(1.875)


def test_amplitude_values_method_table():
    """The r/sigma -> tau'/tau_s table of METHOD 1.3 and the r -> 0 limit 4/pi."""
    rs = np.array([0.05, 0.25, 0.5, 1.0, 1.5, 2.0])
    expected = np.array([1.272, 1.247, 1.173, 0.932, 0.667, 0.456])
    np.testing.assert_allclose(amplitude_factor(rs, 1.0), expected, atol=6e-4)
    assert amplitude_factor(0.0, 1.0) == pytest.approx(4 / math.pi, rel=1e-12)
    assert amplitude_factor(1e-9, 1.0) == pytest.approx(4 / math.pi, rel=1e-12)
    # zero initial step: the first sample has r = 0
    t = build_cone_table(20.0, 3, 50.0, initial_step=0.0)
    assert t.radius[0] == 0 and t.amplitude[0] == pytest.approx(4 / math.pi)


def test_direct_split_1_to_7_and_sigma_scaling():
    t = build_cone_table(80.0, 7, 100.0)  # 3 tan(80/2.1547) > 2 -> straight to 7 sub-cones
    assert t.counts == {1: 0, 3: 0, 7: t.n_samples}
    # every length scales with sigma0 (levels and states unchanged)
    a, b = build_cone_table(20.0, 3, 207.6), build_cone_table(20.0, 3, 2 * 207.6, sigma0=2.0, initial_step=6.0)
    np.testing.assert_allclose(b.position, 2 * a.position)
    np.testing.assert_allclose(b.weight, 2 * a.weight)
    np.testing.assert_array_equal(b.level, a.level)
    np.testing.assert_allclose(b.amplitude, a.amplitude)
    assert optical_depth_uniform(b) == pytest.approx(2 * optical_depth_uniform(a))


def test_n_levels_max_clamps_level_only():
    a = build_cone_table(20.0, 3, 207.6)
    b = build_cone_table(20.0, 3, 207.6, n_levels_max=3)
    np.testing.assert_array_equal(b.level, np.minimum(a.level, 2))
    np.testing.assert_array_equal(b.level_clamped, a.level > 2)
    np.testing.assert_array_equal(b.position, a.position)
    assert not a.level_clamped.any() and b.n_levels == 3


def test_optical_depth_uniform_independent_sum():
    t = build_cone_table(25.0, 7, 207.6)
    # independent accumulation as in the shader: acc += (last + t) h; last = t
    acc, last = 0.0, 0.0
    for a, h in zip(t.amplitude, t.weight):
        acc += (last + 0.7 * a) * h
        last = 0.7 * a
    assert optical_depth_uniform(t, 0.7) == pytest.approx(acc, rel=1e-12)
    # with A = 1 it would be h_0 + (p_last - p_0); the paper preset underestimates tau L (METHOD 3.2)
    assert 0.6 < optical_depth_uniform(t) / 207.6 < 0.9


def test_subcone_geometry():
    th = 20.0
    t = build_cone_table(th, 7, 100.0)
    a3, a7 = th - th / (1 + 2 / math.sqrt(3)), th - th / 3.01
    assert t.subcone_tilt_deg == pytest.approx({1: 0.0, 3: a3, 7: a7})
    assert t.subcone_half_angle_deg[3] + t.subcone_tilt_deg[3] == pytest.approx(th)  # tangent to parent
    np.testing.assert_allclose(t.subcone_azimuths_deg[3], [30, 150, 270])
    np.testing.assert_allclose(t.subcone_azimuths_deg[7][1:], np.arange(0, 360, 60))
    for n in (1, 3, 7):
        d = t.subcone_directions_local[n]
        assert d.shape == (n, 3)
        np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0)
        np.testing.assert_allclose(np.degrees(np.arccos(d[:, 2])), t.subcone_tilts_deg[n], atol=1e-9)
        assert t.subcone_weights[n].sum() == pytest.approx(1.0)
    np.testing.assert_allclose(t.subcone_directions_local[3][0], [math.sin(math.radians(a3)) * math.cos(math.pi / 6),
                                                                  math.sin(math.radians(a3)) * 0.5,
                                                                  math.cos(math.radians(a3))])
    c7 = math.cos(math.radians(a7))
    np.testing.assert_allclose(t.subcone_weights[7], np.array([1] + [c7] * 6) / (1 + 6 * c7))
    # each outer 7-cone inherits from the 3-cone nearest in azimuth
    az3, az7 = t.subcone_azimuths_deg[3], t.subcone_azimuths_deg[7]
    for i, p in enumerate(PARENT_INDEX[(3, 7)]):
        if p >= 0:
            assert abs((az7[i] - az3[p] + 180) % 360 - 180) == pytest.approx(30)


def test_inherit():
    v = np.array([[1.0, 2.0, 6.0]])
    np.testing.assert_allclose(inherit(v, 3, 7), [[3.0, 1, 1, 2, 2, 6, 6]])
    np.testing.assert_allclose(inherit(np.array([5.0]), 1, 3), [5.0, 5, 5])
    np.testing.assert_allclose(inherit(np.array([5.0]), 1, 7), inherit(inherit(np.array([5.0]), 1, 3), 3, 7))
    with pytest.raises(ValueError, match="n_from"):
        inherit(np.ones(2), 3, 7)


def test_as_rows():
    t = build_cone_table(20.0, 3, 207.6)
    rows = t.as_rows()
    assert rows.dtype == np.float32 and rows.shape == (t.n_samples, len(ROW_FIELDS))
    for i, name in enumerate(ROW_FIELDS):
        np.testing.assert_allclose(rows[:, i], getattr(t, name), rtol=1e-6)
    assert t.segments == {1: (0, 1), 3: (1, 14), 7: (15, 0)}


@pytest.mark.parametrize("kwargs,name", [
    (dict(half_angle_deg=0.0), "half_angle_deg"), (dict(half_angle_deg=90.0), "half_angle_deg"),
    (dict(half_angle_deg=float("nan")), "half_angle_deg"), (dict(split=2), "split"),
    (dict(length=0.0), "length"), (dict(sigma0=-1.0), "sigma0"), (dict(initial_step=-0.1), "initial_step"),
    (dict(d_sigma=0.0), "d_sigma"), (dict(r_sigma=0.0), "r_sigma"), (dict(n_levels_max=0), "n_levels_max"),
    (dict(length=1e9), "length"),
])
def test_bad_input(kwargs, name):
    args = dict(half_angle_deg=20.0, split=3, length=100.0)
    args.update(kwargs)
    with pytest.raises(ValueError, match=name):
        build_cone_table(**args)
