"""Image error metrics between a test render ``a`` and a reference ``ref``.

Images are linear RGB float arrays (h, w, 3) (anything :func:`volcone.images.as_rgb` accepts).
Every metric is computed in float64; "mean" is over all pixels *and* channels unless stated.

Choices (fixed so that numbers are comparable across runs):

- ``ssim``: Wang et al. 2004 on the *linear luminance* Y (Rec. 709 weights), Gaussian window
  sigma = 1.5 px truncated to 11 x 11 (``scipy.ndimage.gaussian_filter``, reflective borders), K1 = 0.01,
  K2 = 0.03, population (not sample) covariances, data range L = max luminance of ``ref``; the SSIM map
  is averaged over the pixels at least 5 px from the border (all pixels for images smaller than 11 px),
  as scikit-image does with ``gaussian_weights=True, use_sample_covariance=False``.
- ``flip``: mean LDR-FLIP (``flip_evaluator`` defaults: 67.02 pixels per degree, i.e. a 0.7 m wide
  3840 px display seen from 0.7 m) of the images *as displayed*:
  clipped to [0, 1] and sRGB-encoded (exposure 1), which is also how the PNGs are written.
- ``ciede2000``: mean CIEDE2000 of the displayed colours: linear sRGB clipped to [0, 1] -> XYZ (D65) ->
  CIE L*a*b* (D65, L* in [0, 100]) with colour-science.
- ``noise_corrected_rmse``: the reference is itself a Monte Carlo estimate ``ref_hat`` with per-pixel
  standard error ``s``. For an unbiased reference independent of ``a``,
  E[(a - ref_hat)^2] = (a - ref)^2 + Var(ref_hat), so mean(s^2) is subtracted from the measured MSE
  to estimate the error against the noise-free reference (clamped at 0).
"""
from __future__ import annotations

from typing import Any

import numpy as np

from volcone.images import LUMINANCE_WEIGHTS, as_rgb, srgb_encode

__all__ = ["rmse", "relative_rmse", "psnr", "ssim", "flip", "flip_map", "ciede2000", "noise_corrected_rmse",
           "relative_noise_corrected_rmse", "relative_noise_corrected_rmse_on", "relative_bias_on",
           "relative_error_map", "all_metrics"]

SSIM_SIGMA = 1.5
SSIM_TRUNCATE = 3.5  # radius int(3.5 * 1.5 + 0.5) = 5 px -> 11 x 11 window, as Wang et al.
SSIM_K1, SSIM_K2 = 0.01, 0.03


def _pair(a: Any, ref: Any) -> tuple[np.ndarray, np.ndarray]:
    """Both images as float64 (h, w, 3); same shape and finite, else ValueError."""
    a_arr, r_arr = np.asarray(a), np.asarray(ref)
    if a_arr.shape != r_arr.shape:
        raise ValueError(f"image shapes differ: test image has shape {a_arr.shape}, reference has shape "
                         f"{r_arr.shape}; both must be the same (h, w, 3)")
    a_arr = as_rgb(a_arr, "test image").astype(np.float64)
    r_arr = as_rgb(r_arr, "reference").astype(np.float64)
    for name, x in (("test image", a_arr), ("reference", r_arr)):
        bad = np.count_nonzero(~np.isfinite(x))
        if bad:
            raise ValueError(f"{name} has {bad} non-finite (NaN/inf) values; metrics need finite images")
    return a_arr, r_arr


def _mean_ref(r: np.ndarray) -> float:
    m = float(r.mean())
    if not m > 0.0:
        raise ValueError(f"relative metric: the reference mean is {m}, must be > 0 to normalize by it")
    return m


def _stderr_like(ref_stderr: Any, r: np.ndarray) -> np.ndarray:
    s = np.asarray(ref_stderr, dtype=np.float64)
    if s.ndim == 2:
        s = s[..., None]
    if s.ndim != 3 or s.shape[:2] != r.shape[:2] or s.shape[2] not in (1, 3):
        raise ValueError(f"ref_stderr has shape {np.shape(ref_stderr)}, reference has shape {r.shape}; "
                         "ref_stderr must be (h, w, 3), (h, w, 1) or (h, w)")
    if not np.all(np.isfinite(s)) or np.any(s < 0):
        raise ValueError("ref_stderr must be finite and >= 0 everywhere")
    return np.broadcast_to(s, r.shape)


def _mse(a: np.ndarray, r: np.ndarray) -> float:
    return float(np.mean(np.square(a - r)))


def rmse(a: Any, ref: Any) -> float:
    """Root mean squared error sqrt(mean((a - ref)^2)) over pixels and channels."""
    return float(np.sqrt(_mse(*_pair(a, ref))))


def relative_rmse(a: Any, ref: Any) -> float:
    """RMSE divided by mean(ref) (mean over pixels and channels)."""
    x, r = _pair(a, ref)
    return float(np.sqrt(_mse(x, r))) / _mean_ref(r)


def psnr(a: Any, ref: Any, peak: float | None = None) -> float:
    """Peak signal-to-noise ratio 10 log10(peak^2 / MSE) in dB; ``peak`` defaults to max(ref); inf if equal."""
    x, r = _pair(a, ref)
    peak = float(r.max()) if peak is None else float(peak)
    if not peak > 0.0:
        raise ValueError(f"psnr: peak must be > 0 (defaults to the reference maximum), got {peak}")
    mse = _mse(x, r)
    return float("inf") if mse == 0.0 else float(10.0 * np.log10(peak * peak / mse))


def ssim(a: Any, ref: Any, data_range: float | None = None) -> float:
    """Mean structural similarity (Wang et al. 2004) of the luminances; see the module docstring.

    ``data_range`` (L) defaults to the maximum reference luminance (1 if that is not > 0).
    """
    from scipy.ndimage import gaussian_filter

    x, r = _pair(a, ref)
    x, r = x @ LUMINANCE_WEIGHTS, r @ LUMINANCE_WEIGHTS
    if data_range is None:
        data_range = float(r.max())
        data_range = data_range if data_range > 0.0 else 1.0
    elif not data_range > 0.0:
        raise ValueError(f"ssim: data_range must be > 0, got {data_range}")
    c1, c2 = (SSIM_K1 * data_range) ** 2, (SSIM_K2 * data_range) ** 2

    def blur(img):
        return gaussian_filter(img, sigma=SSIM_SIGMA, truncate=SSIM_TRUNCATE, mode="reflect")

    mx, mr = blur(x), blur(r)
    vx = blur(x * x) - mx * mx
    vr = blur(r * r) - mr * mr
    cxr = blur(x * r) - mx * mr
    smap = ((2 * mx * mr + c1) * (2 * cxr + c2)) / ((mx * mx + mr * mr + c1) * (vx + vr + c2))
    pad = int(SSIM_TRUNCATE * SSIM_SIGMA + 0.5)
    if min(smap.shape) > 2 * pad:
        smap = smap[pad:-pad, pad:-pad]
    return float(smap.mean())


def flip_map(a: Any, ref: Any) -> np.ndarray:
    """Per-pixel LDR-FLIP error (h, w) in [0, 1] of the displayed (clipped, sRGB-encoded) images."""
    import flip_evaluator

    x, r = _pair(a, ref)
    err, _, _ = flip_evaluator.evaluate(np.ascontiguousarray(srgb_encode(r), dtype=np.float32),
                                        np.ascontiguousarray(srgb_encode(x), dtype=np.float32), "LDR",
                                        inputsRGB=True, applyMagma=False, computeMeanError=False)
    return np.asarray(err, dtype=np.float64).reshape(r.shape[:2])


def flip(a: Any, ref: Any) -> float:
    """Mean LDR-FLIP error of the displayed images (0 = identical); see the module docstring."""
    return float(flip_map(a, ref).mean())


def _lab(rgb_linear: np.ndarray) -> np.ndarray:
    import colour

    cs = colour.RGB_COLOURSPACES["sRGB"]
    xyz = colour.RGB_to_XYZ(np.clip(rgb_linear, 0.0, 1.0), cs, illuminant=cs.whitepoint,
                            chromatic_adaptation_transform=None, apply_cctf_decoding=False)
    return colour.XYZ_to_Lab(xyz, illuminant=cs.whitepoint)


def ciede2000(a: Any, ref: Any) -> float:
    """Mean CIEDE2000 colour difference of the displayed colours (sRGB clipped to [0, 1], D65)."""
    import colour

    x, r = _pair(a, ref)
    return float(np.mean(colour.delta_E(_lab(x), _lab(r), method="CIE 2000")))


def noise_corrected_rmse(a: Any, ref: Any, ref_stderr: Any) -> float:
    """sqrt(max(0, MSE(a, ref) - mean(ref_stderr^2))): RMSE against the noise-free reference.

    ``ref_stderr`` is the per-pixel standard error of the Monte Carlo reference, (h, w, 3) or
    (h, w[, 1]) for all channels alike. See the module docstring for why the variance is subtracted.
    """
    x, r = _pair(a, ref)
    s = _stderr_like(ref_stderr, r)
    return float(np.sqrt(max(0.0, _mse(x, r) - float(np.mean(np.square(s))))))


def relative_noise_corrected_rmse(a: Any, ref: Any, ref_stderr: Any) -> float:
    """:func:`noise_corrected_rmse` divided by mean(ref)."""
    return noise_corrected_rmse(a, ref, ref_stderr) / _mean_ref(_pair(a, ref)[1])


def _mask(where: str, mask: Any, r: np.ndarray) -> np.ndarray:
    """``mask`` as an (h, w) bool array over the image ``r`` with at least one pixel set, else ValueError."""
    m = np.asarray(mask, bool)
    if m.shape != r.shape[:2] or not m.any():
        raise ValueError(f"{where}: mask of shape {m.shape} with {int(m.sum())} pixels "
                         f"set; accepted: an (h, w) = {r.shape[:2]} bool array with at least one")
    return m


def relative_noise_corrected_rmse_on(a: Any, ref: Any, ref_stderr: Any, mask: Any) -> float:
    """:func:`relative_noise_corrected_rmse` over the pixels where the (h, w) bool ``mask`` is true (the
    object, say), relative to the mean of the reference there."""
    x, r = _pair(a, ref)
    s = _stderr_like(ref_stderr, r)
    m = _mask("relative_noise_corrected_rmse_on", mask, r)
    return noise_corrected_rmse(x[m][None], r[m][None], s[m][None]) / _mean_ref(r[m])


def relative_bias_on(a: Any, ref: Any, mask: Any) -> float:
    """The mean signed error a - ref over the pixels where ``mask`` is true, relative to the mean of the
    reference there (the bias on the object, say)."""
    x, r = _pair(a, ref)
    m = _mask("relative_bias_on", mask, r)
    return float(np.sum(x[m] - r[m]) / np.sum(r[m]))


def relative_error_map(a: Any, ref: Any) -> np.ndarray:
    """Per-pixel luminance of |a - ref| divided by mean(ref) (h, w): the error maps' quantity."""
    x, r = _pair(a, ref)
    return np.abs(x - r) @ LUMINANCE_WEIGHTS / _mean_ref(r)


def all_metrics(a: Any, ref: Any, ref_stderr: Any | None = None) -> dict[str, float]:
    """Every metric as a dict: rmse, rel_rmse, psnr (dB), ssim, flip, ciede2000; with ``ref_stderr`` also
    rmse_corrected, rel_rmse_corrected and ref_rel_noise = sqrt(mean(stderr^2)) / mean(ref)."""
    x, r = _pair(a, ref)
    out = {"rmse": rmse(x, r), "rel_rmse": relative_rmse(x, r), "psnr": psnr(x, r), "ssim": ssim(x, r),
           "flip": flip(x, r), "ciede2000": ciede2000(x, r)}
    if ref_stderr is not None:
        s = _stderr_like(ref_stderr, r)
        out["rmse_corrected"] = noise_corrected_rmse(x, r, s)
        out["rel_rmse_corrected"] = out["rmse_corrected"] / _mean_ref(r)
        out["ref_rel_noise"] = float(np.sqrt(np.mean(np.square(s)))) / _mean_ref(r)
    return out
