"""Image metrics of volcone.reference.metrics against hand-computed values and independent code."""
import math

import numpy as np
import pytest

from volcone.reference import metrics as M

# (1, 2, 3) test image and reference with differences 1..6 (mean of squares 91/6).
REF = np.array([[[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]])
DIFF = np.array([[[1.0, -2.0, 3.0], [-4.0, 5.0, -6.0]]])
A = REF + DIFF


def test_rmse_and_relative_rmse_of_known_differences():
    assert M.rmse(A, REF) == pytest.approx(math.sqrt(91 / 6), rel=1e-14)
    assert M.relative_rmse(A, REF) == pytest.approx(math.sqrt(91 / 6) / 3.5, rel=1e-14)  # mean(REF) = 3.5
    assert M.rmse(REF, REF) == 0.0
    x = np.full((3, 4, 3), 2.0)
    assert M.rmse(x + 0.5, x) == 0.5 and M.relative_rmse(x - 0.5, x) == 0.25


def test_psnr_formula():
    # peak defaults to max(REF) = 6: 10 log10(36 / (91/6)).
    assert M.psnr(A, REF) == pytest.approx(10 * math.log10(36 * 6 / 91), rel=1e-13)
    assert M.psnr(A, REF, peak=1.0) == pytest.approx(-10 * math.log10(91 / 6), rel=1e-13)
    x = np.full((2, 2, 3), 2.0)
    assert M.psnr(x + 0.5, x) == pytest.approx(10 * math.log10(16.0))  # 4 / 0.25
    assert M.psnr(x, x) == math.inf


def _brute_ssim_at(x, r, i, j, c1, c2, radius=5, sigma=1.5):
    """SSIM at pixel (i, j) with explicit normalized 11x11 Gaussian weights (Wang et al. 2004, eq. 13-16)."""
    k = np.arange(-radius, radius + 1)
    g = np.exp(-(k[:, None] ** 2 + k[None, :] ** 2) / (2 * sigma**2))
    g /= g.sum()
    px, pr = x[i - radius:i + radius + 1, j - radius:j + radius + 1], r[i - radius:i + radius + 1, j - radius:j + radius + 1]
    mx, mr = (g * px).sum(), (g * pr).sum()
    vx, vr = (g * (px - mx) ** 2).sum(), (g * (pr - mr) ** 2).sum()
    cxr = (g * (px - mx) * (pr - mr)).sum()
    return (2 * mx * mr + c1) * (2 * cxr + c2) / ((mx**2 + mr**2 + c1) * (vx + vr + c2))


def test_ssim_matches_windowed_definition():
    rng = np.random.default_rng(0)
    h = w = 17  # interior (cropped 5 px) is 7 x 7 pixels, whose windows never touch the border
    ref = rng.random((h, w, 3))
    a = np.clip(ref + 0.2 * rng.standard_normal((h, w, 3)), 0, None)
    y = np.array([0.2126, 0.7152, 0.0722])
    ya, yr = a @ y, ref @ y
    L = yr.max()
    c1, c2 = (0.01 * L) ** 2, (0.03 * L) ** 2
    expected = np.mean([_brute_ssim_at(ya, yr, i, j, c1, c2) for i in range(5, h - 5) for j in range(5, w - 5)])
    assert M.ssim(a, ref) == pytest.approx(expected, rel=1e-10)
    assert M.ssim(a, ref, data_range=2.0) != pytest.approx(expected, rel=1e-6)


def test_ssim_identity_noise_and_constants():
    rng = np.random.default_rng(1)
    ref = rng.random((32, 32, 3))
    assert M.ssim(ref, ref) == pytest.approx(1.0, abs=1e-12)
    values = [M.ssim(ref + s * rng.standard_normal(ref.shape), ref) for s in (0.01, 0.05, 0.2, 0.5)]
    assert all(b < a for a, b in zip(values, values[1:])) and values[0] < 1.0
    # Constant images: variances vanish, SSIM = (2 ab + C1) / (a^2 + b^2 + C1), L = max(ref) = b.
    a, b = 0.3, 0.8
    c1 = (0.01 * b) ** 2
    assert M.ssim(np.full((12, 12, 3), a), np.full((12, 12, 3), b)) == pytest.approx(
        (2 * a * b + c1) / (a * a + b * b + c1), rel=1e-12)
    # Computed on luminance: a colour shift that keeps Y leaves SSIM at 1.
    shift = np.array([0.0722, 0.0, -0.2126]) * 0.5
    assert M.ssim(ref + shift, ref) == pytest.approx(1.0, abs=1e-12)


def _lab_by_hand(rgb):
    """Linear sRGB -> XYZ (IEC 61966-2-1 matrix) -> CIE Lab with D65 white xy = (0.3127, 0.3290), Y = 1."""
    m = np.array([[0.4124, 0.3576, 0.1805], [0.2126, 0.7152, 0.0722], [0.0193, 0.1192, 0.9505]])
    xyz = np.clip(rgb, 0, 1) @ m.T
    xn, yn, zn = 0.3127 / 0.3290, 1.0, (1 - 0.3127 - 0.3290) / 0.3290

    def f(t):
        d = 6 / 29
        return np.where(t > d**3, np.cbrt(t), t / (3 * d * d) + 4 / 29)

    fx, fy, fz = f(xyz[..., 0] / xn), f(xyz[..., 1] / yn), f(xyz[..., 2] / zn)
    return np.stack([116 * fy - 16, 500 * (fx - fy), 200 * (fy - fz)], axis=-1)


def test_ciede2000_identical_and_known_pair():
    import colour

    # Sharma et al. (2005) test pair 1 checks that colour's formula is the CIEDE2000 one.
    assert colour.delta_E([50, 2.6772, -79.7751], [50, 0, -82.7485], method="CIE 2000") == pytest.approx(2.0425, abs=1e-4)
    a = np.array([[[0.2, 0.4, 0.6], [0.9, 0.1, 0.05]]])
    ref = np.array([[[0.25, 0.35, 0.6], [0.8, 0.15, 0.1]]])
    assert M.ciede2000(ref, ref) == 0.0
    expected = np.mean(colour.delta_E(_lab_by_hand(a), _lab_by_hand(ref), method="CIE 2000"))
    assert M.ciede2000(a, ref) == pytest.approx(expected, rel=1e-9)
    assert expected > 1.0
    # Out-of-range values are clipped as displayed: 2.0 is the same colour as 1.0.
    assert M.ciede2000(np.full((1, 1, 3), 2.0), np.ones((1, 1, 3))) == pytest.approx(0.0, abs=1e-9)


def test_flip_zero_for_identical_and_grows_with_error():
    import flip_evaluator

    rng = np.random.default_rng(2)
    ref = rng.random((24, 24, 3)) ** 2
    assert M.flip(ref, ref) == 0.0
    vals = [M.flip(np.clip(ref + s * rng.standard_normal(ref.shape), 0, 1), ref) for s in (0.02, 0.1, 0.4)]
    assert 0.0 < vals[0] < vals[1] < vals[2] <= 1.0
    # Inputs are the sRGB encoding of the clipped linear images (closed-form OETF here).
    a = np.clip(ref * 1.3, 0, None)

    def enc(x):
        x = np.clip(x, 0, 1)
        return np.where(x <= 0.0031308, 12.92 * x, 1.055 * x ** (1 / 2.4) - 0.055).astype(np.float32)

    _, mean, _ = flip_evaluator.evaluate(enc(ref), enc(a), "LDR")
    assert M.flip(a, ref) == pytest.approx(mean, rel=1e-5)


def test_noise_corrected_rmse_subtracts_reference_variance():
    # MSE = 91/6; stderr s = 1.5 everywhere -> sqrt(91/6 - 2.25).
    s = np.full_like(REF, 1.5)
    assert M.noise_corrected_rmse(A, REF, s) == pytest.approx(math.sqrt(91 / 6 - 2.25), rel=1e-14)
    assert M.relative_noise_corrected_rmse(A, REF, s) == pytest.approx(math.sqrt(91 / 6 - 2.25) / 3.5, rel=1e-14)
    # Per-pixel stderr: mean(s^2) over all pixels and channels; (h, w) broadcasts over channels.
    s2 = np.array([[1.0, 2.0]])
    assert M.noise_corrected_rmse(A, REF, s2) == pytest.approx(math.sqrt(91 / 6 - 2.5), rel=1e-14)
    assert M.noise_corrected_rmse(A, REF, np.full_like(REF, 10.0)) == 0.0  # clamped
    assert M.noise_corrected_rmse(A, REF, np.zeros_like(REF)) == M.rmse(A, REF)


def test_noise_corrected_rmse_recovers_error_against_noise_free_reference():
    rng = np.random.default_rng(3)
    truth = rng.random((128, 128, 3)) + 0.5
    test = truth + 0.1 * rng.choice([-1.0, 1.0], truth.shape)  # true RMSE exactly 0.1
    stderr = rng.uniform(0.1, 0.3, truth.shape)
    ref_hat = truth + stderr * rng.standard_normal(truth.shape)
    assert M.rmse(test, ref_hat) > 0.2  # naive RMSE is dominated by the reference's own noise
    assert M.noise_corrected_rmse(test, ref_hat, stderr) == pytest.approx(0.1, rel=0.05)


def test_all_metrics_keys_and_values():
    rng = np.random.default_rng(4)
    ref = rng.random((16, 16, 3)) + 0.1
    a = ref + 0.05 * rng.standard_normal(ref.shape)
    d = M.all_metrics(a, ref)
    assert set(d) == {"rmse", "rel_rmse", "psnr", "ssim", "flip", "ciede2000"}
    assert d["rmse"] == M.rmse(a, ref) and d["ssim"] == M.ssim(a, ref) and d["flip"] == M.flip(a, ref)
    s = np.full(ref.shape, 0.02)
    d = M.all_metrics(a, ref, s)
    assert set(d) >= {"rmse_corrected", "rel_rmse_corrected", "ref_rel_noise"}
    assert d["rmse_corrected"] == pytest.approx(math.sqrt(np.mean((a - ref) ** 2) - 0.02**2), rel=1e-12)
    assert d["rel_rmse_corrected"] == pytest.approx(d["rmse_corrected"] / ref.mean(), rel=1e-12)
    assert d["ref_rel_noise"] == pytest.approx(0.02 / ref.mean(), rel=1e-12)
    assert all(isinstance(v, float) for v in d.values())


def test_relative_error_map():
    ref = np.full((2, 2, 3), 2.0)
    a = ref.copy()
    a[0, 1] = [3.0, 1.0, 2.0]  # |diff| = (1, 1, 0) -> Y = 0.2126 + 0.7152
    e = M.relative_error_map(a, ref)
    assert e.shape == (2, 2) and e[0, 1] == pytest.approx((0.2126 + 0.7152) / 2.0) and e.sum() == e[0, 1]


def test_bad_input_raises_value_error():
    with pytest.raises(ValueError, match=r"\(4, 5, 3\).*\(4, 6, 3\)"):
        M.rmse(np.zeros((4, 5, 3)), np.zeros((4, 6, 3)))
    with pytest.raises(ValueError, match=r"\(4, 5, 3\).*\(5, 4, 3\)"):
        M.all_metrics(np.zeros((4, 5, 3)), np.zeros((5, 4, 3)))
    with pytest.raises(ValueError, match="non-finite"):
        M.rmse(np.full((2, 2, 3), np.nan), np.zeros((2, 2, 3)))
    with pytest.raises(ValueError, match="mean"):
        M.relative_rmse(np.ones((2, 2, 3)), np.zeros((2, 2, 3)))
    with pytest.raises(ValueError, match="ref_stderr"):
        M.noise_corrected_rmse(np.ones((2, 2, 3)), np.ones((2, 2, 3)), np.ones((3, 2, 3)))


def test_relative_bias_on_is_the_signed_error_over_the_reference_mean_on_the_object():
    ref = np.ones((4, 4, 3))
    mask = np.zeros((4, 4), bool)
    mask[:2] = True
    img = ref.copy()
    img[:2] *= 0.9
    img[2:] = 5.0  # off the object: not counted
    assert M.relative_bias_on(img, ref, mask) == pytest.approx(-0.1)
