"""Figure helpers: renders side by side at native resolution, with signed-difference maps against a reference.

Uses matplotlib's object API (``matplotlib.figure.Figure``, Agg/PDF/SVG canvases), never pyplot, so it
needs no display and keeps no global figure state.
"""
from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from volcone.images import LUMINANCE_WEIGHTS, as_rgb, atomic_write, to_srgb8

from . import metrics
from .groundtruth import object_mask

__all__ = ["side_by_side", "panel_titles", "signed_relative_difference", "relative_noise_map", "symmetric_scale"]

_FORMATS = {".png": "png", ".pdf": "pdf", ".svg": "svg"}
DPI = 100            # output pixels per inch: the layout below is in output pixels
MIN_COLUMN_PX = 200  # a column is at least this wide (room for its title); a smaller image is centred in it
PAD_PX = 10
TITLE_PX = (36, 18)  # room above the images of row 1 (two lines) and row 2 (one line)
COLORBAR_PX = 90     # the colorbar and its labels, right of row 2
DIFF_CMAP = "RdBu_r"  # diverging: blue = darker than the reference, white = equal, red = brighter
SCALE_PERCENTILE = 99.0


def signed_relative_difference(a: Any, ref: Any) -> np.ndarray:
    """(h, w) luminance of ``a - ref`` divided by mean(ref) (over pixels and channels, as the relative RMSE):
    positive where ``a`` is brighter than the reference."""
    x, r = as_rgb(a, "signed_relative_difference: image"), as_rgb(ref, "signed_relative_difference: reference")
    if x.shape != r.shape:
        raise ValueError(f"signed_relative_difference: image has shape {x.shape}, reference {r.shape}")
    return (np.asarray(x, np.float64) - r) @ LUMINANCE_WEIGHTS / metrics._mean_ref(r)


def relative_noise_map(ref: Any, ref_stderr: Any) -> np.ndarray:
    """(h, w) the reference's own standard error per pixel, luminance / mean(ref): the size of the
    difference a perfect method would still show against this reference (channels taken as fully
    correlated, as they are for grey media: the luminance of the per-channel errors)."""
    r, s = as_rgb(ref, "relative_noise_map: reference"), as_rgb(ref_stderr, "relative_noise_map: ref_stderr")
    if s.shape != r.shape:
        raise ValueError(f"relative_noise_map: ref_stderr has shape {s.shape}, reference {r.shape}")
    return np.abs(np.asarray(s, np.float64)) @ LUMINANCE_WEIGHTS / metrics._mean_ref(r)


def _nice_ceil(x: float) -> float:
    """The smallest of 1, 1.5, 2, 2.5, 3, 4, 5, 6, 8 x 10^k that is >= x (x > 0): a scale that reads cleanly
    on a colorbar, at most 1.5x x."""
    k = math.floor(math.log10(x))
    for m in (1.0, 1.5, 2.0, 2.5, 3.0, 4.0, 5.0, 6.0, 8.0, 10.0):
        if m * 10.0 ** k >= x * (1 - 1e-12):
            return m * 10.0 ** k
    return 10.0 ** (k + 1)


def symmetric_scale(diffs: Sequence[np.ndarray], mask: np.ndarray | None = None,
                    percentile: float = SCALE_PERCENTILE) -> float:
    """One symmetric colour scale (maps on [-s, s]) for a figure's signed-difference maps ``diffs``.

    Each map's ``percentile`` of |diff| on ``mask`` (the object; all pixels where None or empty); s is the
    geometric mean of the smallest and the largest of these, rounded up to a round number
    (:func:`_nice_ceil`): with errors that differ by a factor r between the best and the worst method, the
    best one's large errors reach 1/sqrt(r) of the scale (not a flat colour) and the worst one's sqrt(r)
    times it (saturated only where its error is that much larger). All-zero maps give 1e-3.
    """
    if len(diffs) == 0:
        raise ValueError("symmetric_scale: no difference maps")
    p = [_percentile(d, mask, percentile) for d in diffs]
    s = math.sqrt(min(p) * max(p))
    return _nice_ceil(s) if s > 0 and math.isfinite(s) else 1e-3


def side_by_side(images: Sequence[Any], labels: Sequence[str], out_path: str | os.PathLike,
                 reference: Any | None = None, ref_stderr: Any | None = None,
                 exposure: float = 1.0, error_vmax: float | None = None,
                 times: Sequence[float | None] | None = None) -> None:
    """Write a figure of ``images`` (linear RGB, shown sRGB-encoded at ``exposure``) in a row, one image
    pixel per output pixel (PNG at :data:`DPI`).

    ============  =========================================================================================
    Parameter     Meaning
    ============  =========================================================================================
    images        Linear RGB images, all of one shape. One that equals ``reference`` is the reference panel.
    labels        One title per image (the method).
    out_path      .png, .pdf or .svg; written atomically.
    reference     Optional: adds each panel's relative RMSE to its title (noise-corrected,
                  :func:`~volcone.reference.metrics.relative_noise_corrected_rmse`, with ``ref_stderr``) and a
                  second row of signed differences (:func:`signed_relative_difference`) on one symmetric
                  diverging scale for the whole figure (:func:`symmetric_scale`, stated on the colorbar).
    ref_stderr    The reference's per-pixel standard error: the reference panel's second row then shows the
                  reference's own noise (:func:`relative_noise_map`) on the same scale.
    exposure      Display exposure of the renders.
    error_vmax    The scale s of the difference maps ([-s, s]); None: chosen from the data.
    times         Optional seconds per image (None where unknown), shown in the titles.
    ============  =========================================================================================
    """
    from matplotlib.figure import Figure

    out_path = Path(out_path)
    fmt = _FORMATS.get(out_path.suffix.lower())
    if fmt is None:
        raise ValueError(f"side_by_side: output {str(out_path)!r} must end in one of {sorted(_FORMATS)}")
    if len(images) == 0 or len(images) != len(labels):
        raise ValueError(f"side_by_side: need one label per image and at least one image, got {len(images)} "
                         f"images and {len(labels)} labels")
    if times is not None and len(times) != len(images):
        raise ValueError(f"side_by_side: times has {len(times)} entries for {len(images)} images")
    if error_vmax is not None and not error_vmax > 0:
        raise ValueError(f"side_by_side: error_vmax must be > 0 (or None: from the data), got {error_vmax!r}")
    imgs = [as_rgb(im, f"side_by_side: image {i} ({labels[i]!r})") for i, im in enumerate(images)]
    shapes = {im.shape for im in imgs}
    if len(shapes) != 1:
        raise ValueError(f"side_by_side: all images must have the same shape, got {[im.shape for im in imgs]}")
    if reference is not None:
        reference = as_rgb(reference, "side_by_side: reference")
        if reference.shape != imgs[0].shape:
            raise ValueError(f"side_by_side: reference has shape {reference.shape}, images have shape "
                             f"{imgs[0].shape}")
    if ref_stderr is not None and reference is None:
        raise ValueError("side_by_side: ref_stderr given without a reference")

    is_ref = [_is_reference(im, reference) for im in imgs]
    titles = panel_titles(imgs, labels, reference, ref_stderr, times)

    h, w = imgs[0].shape[:2]
    n, rows = len(imgs), 1 if reference is None else 2
    col = max(w, MIN_COLUMN_PX)
    fig_w = PAD_PX + n * (col + PAD_PX) + (COLORBAR_PX if rows == 2 else 0)
    fig_h = PAD_PX + sum(TITLE_PX[r] + h + PAD_PX for r in range(rows))
    fig = Figure(figsize=(fig_w / DPI, fig_h / DPI), dpi=DPI)

    def axes_at(row, i):
        """Axes of exactly w x h output pixels at integer offsets: image pixels map 1:1."""
        x = PAD_PX + i * (col + PAD_PX) + (col - w) // 2
        top = PAD_PX + sum(TITLE_PX[r] + h + PAD_PX for r in range(row)) + TITLE_PX[row]
        ax = fig.add_axes((x / fig_w, 1.0 - (top + h) / fig_h, w / fig_w, h / fig_h))
        ax.set_axis_off()
        return ax

    for i, (im, title) in enumerate(zip(imgs, titles)):
        ax = axes_at(0, i)
        ax.imshow(to_srgb8(im, exposure), interpolation="none", aspect="auto")
        ax.set_title(title, fontsize=8.5, pad=3)
    if reference is None:
        _save(fig, out_path, fmt)
        return

    diffs = [signed_relative_difference(im, reference) for im, r in zip(imgs, is_ref) if not r]
    mask = object_mask(reference)
    s = float(error_vmax) if error_vmax is not None else symmetric_scale(diffs or [np.zeros((h, w))], mask)
    mappable, k = None, 0
    for i, r in enumerate(is_ref):
        ax = axes_at(1, i)
        if r and ref_stderr is None:
            ax.set_title("(the reference)", fontsize=8, pad=3)
            continue
        if r:
            v, title = relative_noise_map(reference, ref_stderr), "reference's own noise: stderr / mean"
        else:
            v, title = diffs[k], f"{SCALE_PERCENTILE:g}th pct. |diff| {_percentile(diffs[k], mask):.3g}"
            k += 1
        mappable = ax.imshow(v, cmap=DIFF_CMAP, vmin=-s, vmax=s, interpolation="none", aspect="auto")
        ax.set_title(title, fontsize=8, pad=3)
    if mappable is not None:
        top = PAD_PX + TITLE_PX[0] + h + PAD_PX + TITLE_PX[1]
        x = fig_w - COLORBAR_PX + 4
        cax = fig.add_axes((x / fig_w, 1.0 - (top + h) / fig_h, 12 / fig_w, h / fig_h))
        cbar = fig.colorbar(mappable, cax=cax, extend="both")
        cbar.set_label(f"(image - ref.) / mean(ref.), luminance\nscale ±{s:g}", fontsize=7.5)
        cbar.ax.tick_params(labelsize=7)
    _save(fig, out_path, fmt)


def _percentile(d: np.ndarray, mask: np.ndarray | None, percentile: float = SCALE_PERCENTILE) -> float:
    """``percentile`` of |d| on ``mask`` (all pixels where it is None or empty)."""
    use = mask is not None and np.any(mask)
    return float(np.percentile(np.abs(d[mask] if use else d), percentile))


def _is_reference(im: np.ndarray, reference) -> bool:
    return reference is not None and np.array_equal(im, reference)


def panel_titles(images: Sequence[np.ndarray], labels: Sequence[str], reference=None, ref_stderr=None,
                 times: Sequence[float | None] | None = None) -> list[str]:
    """Row 1's titles: each label over its time (``times``, seconds) and error, the relative RMSE against
    ``reference`` (noise-corrected where ``ref_stderr`` is given); the panel that is the reference states
    its own relative noise sqrt(mean(stderr^2)) / mean(ref) instead."""
    return [_title(label, None if times is None else times[i], np.asarray(im), reference, ref_stderr)
            for i, (im, label) in enumerate(zip(images, labels))]


def _title(label: str, seconds: float | None, im: np.ndarray, reference, ref_stderr) -> str:
    parts = [] if seconds is None else [f"{seconds:.3g} s"]
    if _is_reference(im, reference):
        if ref_stderr is not None:
            rms = float(np.sqrt(np.mean(np.square(np.asarray(ref_stderr, np.float64)))))
            noise = rms / metrics._mean_ref(np.asarray(reference))
            parts.append(f"its noise {noise:.3f}")
    elif reference is not None and ref_stderr is not None:
        parts.append(f"rel. RMSE {metrics.relative_noise_corrected_rmse(im, reference, ref_stderr):.3f}")
    elif reference is not None:
        parts.append(f"rel. RMSE {metrics.relative_rmse(im, reference):.3f}")
    return label + ("\n" + ", ".join(parts) if parts else "\n")


def _save(fig, out_path: Path, fmt: str) -> None:
    with atomic_write(out_path) as tmp:
        fig.savefig(tmp, format=fmt, dpi=DPI)
