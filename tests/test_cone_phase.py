"""Tests of the ``cone_phase`` phase function: closed form, normalization, sampling statistics, errors."""
import math
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from scipy import stats

import drjit as dr
import mitsuba as mi

# Incident directions (toward the eye): a pole, a generic tilt, and one near the equator of the x axis.
WI_LIST = [(0.0, 0.0, 1.0), (0.48, -0.6, 0.64), (-0.96, 0.28, 0.0)]


def _unit(v):
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v)


def _frame(n):
    """An orthonormal basis (s, t, n) built here, independently of Mitsuba's Frame3f."""
    n = _unit(n)
    a = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    s = _unit(np.cross(n, a))
    return s, np.cross(n, s), n


def _phase(half_angle):
    return mi.load_dict({"type": "cone_phase", "half_angle": half_angle})


def _interaction(wi, n):
    mei = dr.zeros(mi.MediumInteraction3f, n)
    mei.wi = mi.Vector3f(*[float(c) for c in wi])
    mei.sh_frame = mi.Frame3f(mei.wi)
    return mei


def _eval_pdf(phase, wi, wo):
    """Phase value (RGB) and pdf for directions ``wo`` of shape (n, 3)."""
    wo = np.asarray(wo, dtype=np.float32)
    mei = _interaction(wi, len(wo))
    val, pdf = phase.eval_pdf(mi.PhaseFunctionContext(None), mei, mi.Vector3f(wo[:, 0], wo[:, 1], wo[:, 2]))
    return np.array(val).T, np.array(pdf)


def _sample(phase, wi, n, seed):
    rng = mi.PCG32(n, seed)
    s1 = rng.next_float32()
    s2 = mi.Point2f(rng.next_float32(), rng.next_float32())
    wo, weight, pdf = phase.sample(mi.PhaseFunctionContext(None), _interaction(wi, n), s1, s2)
    return np.array(wo).T.astype(np.float64), np.array(weight).T, np.array(pdf)


def _cone_directions(wi, theta, phi):
    """Directions at polar angle ``theta`` (rad) about ``wi`` and azimuth ``phi``, shape (len, 3)."""
    s, t, n = _frame(wi)
    st = np.sin(theta)[:, None]
    return st * (np.cos(phi)[:, None] * s + np.sin(phi)[:, None] * t) + np.cos(theta)[:, None] * n


@pytest.mark.parametrize("half_angle", [1.0, 10.0, 45.0, 89.5])
@pytest.mark.parametrize("wi", WI_LIST)
def test_integrates_to_one_and_matches_closed_form(half_angle, wi):
    """Gauss-Legendre quadrature over the whole sphere, split at the cone edge (the one discontinuity)."""
    alpha = math.radians(half_angle)
    x, w = np.polynomial.legendre.leggauss(48)
    n_phi = 24
    phi = (np.arange(n_phi) + 0.5) * 2 * math.pi / n_phi
    phase = _phase(half_angle)
    total = {}
    for name, (a, b) in {"inside": (0.0, alpha), "outside": (alpha, math.pi)}.items():
        theta = 0.5 * (b - a) * x + 0.5 * (b + a)
        tt, pp = np.meshgrid(theta, phi, indexing="ij")
        wo = _cone_directions(wi, tt.ravel(), pp.ravel())
        val, pdf = _eval_pdf(phase, wi, wo)
        weights = (0.5 * (b - a) * w[:, None] * np.sin(theta)[:, None] * np.full(n_phi, 2 * math.pi / n_phi))
        total[name] = float(np.sum(pdf * weights.ravel()))
        assert np.allclose(val, pdf[:, None], rtol=0, atol=0), "value must equal pdf in every channel"
        if name == "inside":
            expected = np.cos(tt.ravel()) / (math.pi * math.sin(alpha) ** 2)
            assert np.allclose(pdf, expected, rtol=2e-5)
    assert total["outside"] == 0.0
    assert abs(total["inside"] - 1.0) < 2e-5


@pytest.mark.parametrize("half_angle", [10.0, 45.0, 89.5])
def test_integral_on_a_grid_not_aligned_with_wi(half_angle):
    """Midpoint rule on a global (cos theta, phi) grid: no knowledge of the cone's position."""
    wi = WI_LIST[1]
    n_mu, n_phi = 1000, 2000
    mu = -1 + (np.arange(n_mu) + 0.5) * 2 / n_mu
    phi = (np.arange(n_phi) + 0.5) * 2 * math.pi / n_phi
    mm, pp = np.meshgrid(mu, phi, indexing="ij")
    sin_t = np.sqrt(1 - mm ** 2)
    wo = np.stack([sin_t * np.cos(pp), sin_t * np.sin(pp), mm], axis=-1).reshape(-1, 3)
    _, pdf = _eval_pdf(_phase(half_angle), wi, wo)
    integral = pdf.astype(np.float64).sum() * (2 / n_mu) * (2 * math.pi / n_phi)
    assert abs(integral - 1.0) < 2e-3


@pytest.mark.parametrize("half_angle", [5.0, 30.0, 80.0])
def test_sampling_matches_pdf_chi2(half_angle):
    """Pearson chi-square on cells of equal expected probability in the frame of wi.

    Rings are equally probable under the closed-form CDF P(theta' < x) = sin^2 x / sin^2 alpha of a
    cosine-weighted cone; azimuth bins are uniform. Also: every sample lies in the cone, weight = 1, and
    the returned pdf equals eval_pdf.
    """
    wi = WI_LIST[1]
    n, n_rings, n_phi = 1 << 19, 16, 16
    alpha = math.radians(half_angle)
    wo, weight, pdf = _sample(_phase(half_angle), wi, n, seed=7)

    s, t, nz = _frame(wi)
    cos_t = wo @ nz
    assert cos_t.min() >= math.cos(alpha) - 1e-6, "a sample fell outside the cone"
    assert np.all(weight == 1.0)
    _, pdf_eval = _eval_pdf(_phase(half_angle), wi, wo)
    inside = cos_t > math.cos(alpha) + 1e-6  # away from the edge, where rounding may flip the test
    assert np.allclose(pdf[inside], pdf_eval[inside], rtol=1e-4)
    assert np.allclose(pdf, cos_t / (math.pi * math.sin(alpha) ** 2), rtol=1e-4)

    sin2 = np.clip(1 - cos_t ** 2, 0, None)
    ring = np.minimum((sin2 / math.sin(alpha) ** 2 * n_rings).astype(int), n_rings - 1)
    az = np.mod(np.arctan2(wo @ t, wo @ s), 2 * math.pi)
    sector = np.minimum((az / (2 * math.pi) * n_phi).astype(int), n_phi - 1)
    counts = np.bincount(ring * n_phi + sector, minlength=n_rings * n_phi)
    expected = np.full(n_rings * n_phi, n / (n_rings * n_phi))
    p_value = stats.chisquare(counts, expected).pvalue
    assert p_value > 1e-3, f"chi2 rejects the sampling density (p = {p_value:.2e})"


def test_chi2_detects_a_wrong_density():
    """The chi-square statistic used above rejects uniform-in-solid-angle samples for a 30 deg cone."""
    n, n_rings, n_phi = 1 << 19, 16, 16
    alpha = math.radians(30.0)
    rng = np.random.default_rng(1)
    cos_t = 1 - rng.random(n) * (1 - math.cos(alpha))  # uniform in solid angle: not cosine weighted
    ring = np.minimum(((1 - cos_t ** 2) / math.sin(alpha) ** 2 * n_rings).astype(int), n_rings - 1)
    sector = rng.integers(0, n_phi, n)
    counts = np.bincount(ring * n_phi + sector, minlength=n_rings * n_phi)
    assert stats.chisquare(counts).pvalue < 1e-6


@pytest.mark.parametrize("bad", [0.0, 90.0, -5.0, 120.0, float("nan"), "wide"])
def test_invalid_half_angle(bad):
    from volcone.plugins.cone_phase import ConePhaseFunction

    props = mi.Properties("cone_phase")
    props["half_angle"] = bad
    with pytest.raises(ValueError, match=r"half_angle.*\(0, 90\)"):
        ConePhaseFunction(props)
    # Through the loader, Mitsuba wraps the ValueError in a RuntimeError that keeps the message.
    with pytest.raises(RuntimeError, match="half_angle"):
        mi.load_dict({"type": "cone_phase", "half_angle": bad})


def test_missing_half_angle():
    with pytest.raises(RuntimeError, match="'half_angle'.*required"):
        mi.load_dict({"type": "cone_phase"})


def test_attributes_traverse_and_flags():
    phase = _phase(12.5)
    assert phase.half_angle_deg == 12.5
    assert mi.traverse(phase)["half_angle"] == 12.5
    assert mi.has_flag(phase.flags(), mi.PhaseFunctionFlags.Anisotropic)
    assert "12.5" in str(phase)
    medium = mi.load_dict({"type": "homogeneous", "phase": {"type": "cone_phase", "half_angle": 7.0}})
    assert mi.traverse(medium)["phase_function.half_angle"] == 7.0
    assert medium.phase_function().half_angle_deg == 7.0


def test_scalar_variant():
    """sample / eval_pdf agree with the closed form in scalar_rgb (run apart: one variant per process)."""
    code = textwrap.dedent("""
        import math, drjit as dr, mitsuba as mi, volcone
        mi.set_variant('scalar_rgb'); volcone.register()  # the plugins run in scalar; the CLI asks for JIT
        p = mi.load_dict({'type': 'cone_phase', 'half_angle': 20.0})
        mei = dr.zeros(mi.MediumInteraction3f)
        mei.wi = dr.normalize(mi.Vector3f(0.3, -0.2, 0.9))
        ctx = mi.PhaseFunctionContext(None)
        norm = 1 / (math.pi * math.sin(math.radians(20.0)) ** 2)
        for u in [(0.1, 0.2), (0.5, 0.5), (0.9, 0.99), (0.01, 0.7)]:
            wo, w, pdf = p.sample(ctx, mei, 0.5, mi.Point2f(*u))
            c = dr.dot(wo, mei.wi)
            assert c >= math.cos(math.radians(20.0)) - 1e-6 and dr.all(w == mi.Spectrum(1.0))
            assert abs(pdf - c * norm) < 1e-4 * norm
            val, pdf2 = p.eval_pdf(ctx, mei, wo)
            assert abs(pdf2 - pdf) < 1e-4 * norm and abs(val[0] - pdf2) < 1e-7
        assert p.eval_pdf(ctx, mei, -mei.wi)[1] == 0.0
        print('ok')
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and out.stdout.strip().endswith("ok"), out.stderr[-2000:]
