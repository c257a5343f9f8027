"""Figure helpers: renders side by side, optionally with error maps against a reference.

Uses matplotlib's object API (``matplotlib.figure.Figure``, Agg/PDF/SVG canvases), never pyplot, so it
needs no display and keeps no global figure state.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from volcone.images import as_rgb, atomic_write, to_srgb8

from . import metrics
from .compare import ERROR_MAP_VMAX

__all__ = ["side_by_side"]

_FORMATS = {".png": "png", ".pdf": "pdf", ".svg": "svg"}
PANEL_WIDTH_IN = 3.0


def side_by_side(images: Sequence[Any], labels: Sequence[str], out_path: str | os.PathLike,
                 reference: Any | None = None, ref_stderr: Any | None = None,
                 exposure: float = 1.0, error_vmax: float = ERROR_MAP_VMAX) -> None:
    """Write a figure with ``images`` (linear RGB, shown sRGB-encoded at ``exposure``) in a row.

    With a ``reference``, a second row shows each image's relative error map
    (:func:`~volcone.reference.metrics.relative_error_map`, 'inferno' on [0, ``error_vmax``] with a colorbar)
    titled with its relative RMSE, plus the noise-corrected one when ``ref_stderr`` is given.
    The format follows the extension of ``out_path`` (.png, .pdf or .svg); written atomically.
    """
    from matplotlib.figure import Figure

    out_path = Path(out_path)
    fmt = _FORMATS.get(out_path.suffix.lower())
    if fmt is None:
        raise ValueError(f"side_by_side: output {str(out_path)!r} must end in one of {sorted(_FORMATS)}")
    if len(images) == 0 or len(images) != len(labels):
        raise ValueError(f"side_by_side: need one label per image and at least one image, got {len(images)} "
                         f"images and {len(labels)} labels")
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

    h, w = imgs[0].shape[:2]
    n, rows = len(imgs), 1 if reference is None else 2
    panel_h = PANEL_WIDTH_IN * h / w
    fig = Figure(figsize=(PANEL_WIDTH_IN * n + (0.6 if rows == 2 else 0.0), (panel_h + 0.45) * rows),
                 layout="constrained")
    axes = np.asarray(fig.subplots(rows, n, squeeze=False))
    for ax in axes.flat:
        ax.set_axis_off()
    for ax, im, label in zip(axes[0], imgs, labels):
        ax.imshow(to_srgb8(im, exposure), interpolation="nearest")
        ax.set_title(label, fontsize=9)
    if reference is not None:
        mappable = None
        for ax, im in zip(axes[1], imgs):
            mappable = ax.imshow(metrics.relative_error_map(im, reference), cmap="inferno", vmin=0.0,
                                 vmax=error_vmax, interpolation="nearest")
            title = f"rel. RMSE {metrics.relative_rmse(im, reference):.4g}"
            if ref_stderr is not None:
                title += f" (corr. {metrics.relative_noise_corrected_rmse(im, reference, ref_stderr):.4g})"
            ax.set_title(title, fontsize=8)
        cbar = fig.colorbar(mappable, ax=list(axes[1]), shrink=0.9, extend="max")
        cbar.set_label("|error| lum. / mean(ref)", fontsize=8)
        cbar.ax.tick_params(labelsize=7)
    # About one screen pixel per image pixel, within sane limits.
    dpi = float(np.clip(w / PANEL_WIDTH_IN, 100.0, 300.0))
    with atomic_write(out_path) as tmp:
        fig.savefig(tmp, format=fmt, dpi=dpi)
