"""Compare a test render with a reference render (EXR files): metrics, error map, printable table.

The error map is the per-pixel luminance of |a - ref| divided by the mean of the reference
(:func:`volcone.reference.metrics.relative_error_map`), on the fixed scale [0, ERROR_MAP_VMAX]
through matplotlib's ``inferno`` colormap (black = no error, pale yellow = ERROR_MAP_VMAX or more),
written pixel for pixel (same size as the images, no colorbar) so that it can be flipped against them.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from volcone.images import apply_colormap, read_exr, write_png

from . import metrics

__all__ = ["compare_files", "format_metrics", "stderr_sibling", "error_map_rgb8", "ERROR_MAP_VMAX"]

#: Top of the error map's colour scale: absolute luminance error of 25% of the reference mean.
ERROR_MAP_VMAX = 0.25

_DESCRIPTIONS = {
    "rmse": "root mean squared error",
    "rel_rmse": "RMSE / mean(ref)",
    "psnr": "peak SNR, dB (peak = max ref)",
    "ssim": "SSIM of luminance (1 = same)",
    "flip": "mean LDR-FLIP (0 = same)",
    "ciede2000": "mean CIEDE2000 (sRGB, D65)",
    "rmse_corrected": "RMSE, reference noise removed",
    "rel_rmse_corrected": "corrected RMSE / mean(ref)",
    "ref_rel_noise": "rms ref stderr / mean(ref)",
}


def stderr_sibling(ref_path: str | os.PathLike) -> Path:
    """Where a reference's standard-error image lives by convention: ``<stem>.stderr.exr`` beside it."""
    p = Path(ref_path)
    return p.with_name(p.stem + ".stderr.exr")


def error_map_rgb8(a: Any, ref: Any, vmax: float = ERROR_MAP_VMAX) -> np.ndarray:
    """The colormapped relative error map (h, w, 3) uint8 described in the module docstring."""
    return apply_colormap(metrics.relative_error_map(a, ref), 0.0, vmax, "inferno")


def compare_files(a_path: str | os.PathLike, b_path: str | os.PathLike, out_png: str | os.PathLike | None = None,
                  ref_stderr_path: str | os.PathLike | None = None) -> dict[str, Any]:
    """Metrics of EXR ``a_path`` (test) against EXR ``b_path`` (reference).

    The reference's standard error is read from ``ref_stderr_path`` or, if that is None, from
    :func:`stderr_sibling` of ``b_path`` when that file exists; it adds the noise-corrected metrics.
    If ``out_png`` is given the error map is written there (atomically).

    Returns :func:`~volcone.reference.metrics.all_metrics` plus the strings ``test``, ``reference``,
    ``ref_stderr`` (None if not used) and ``error_map`` (None if not written).
    """
    a, b = read_exr(a_path), read_exr(b_path)
    if a.shape != b.shape:
        raise ValueError(f"compare_files: {os.fspath(a_path)!r} has shape {a.shape} but reference "
                         f"{os.fspath(b_path)!r} has shape {b.shape}; they must match")
    if ref_stderr_path is None and stderr_sibling(b_path).is_file():
        ref_stderr_path = stderr_sibling(b_path)
    stderr = None if ref_stderr_path is None else read_exr(ref_stderr_path)
    if stderr is not None and stderr.shape != b.shape:
        raise ValueError(f"compare_files: standard error {os.fspath(ref_stderr_path)!r} has shape {stderr.shape} "
                         f"but reference {os.fspath(b_path)!r} has shape {b.shape}; they must match")
    result: dict[str, Any] = metrics.all_metrics(a, b, stderr)
    if out_png is not None:
        write_png(out_png, error_map_rgb8(a, b))
    result.update(test=os.fspath(a_path), reference=os.fspath(b_path),
                  ref_stderr=None if ref_stderr_path is None else os.fspath(ref_stderr_path),
                  error_map=None if out_png is None else os.fspath(out_png))
    return result


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float, np.number)) and not isinstance(v, bool)


def format_metrics(d: dict[str, Any]) -> str:
    """A readable table: numeric entries (known metrics first, in a fixed order, with a short
    description; 6 significant digits), then the other entries (paths) as ``key: value`` lines."""
    keys = [k for k in _DESCRIPTIONS if k in d] + [k for k in d if k not in _DESCRIPTIONS]
    nums = [(k, f"{float(d[k]):.6g}", _DESCRIPTIONS.get(k, "")) for k in keys if _is_number(d[k])]
    lines = []
    if nums:
        w0, w1 = max(len(r[0]) for r in nums), max(len(r[1]) for r in nums)
        lines += [f"{k:<{w0}}  {v:>{w1}}  {desc}".rstrip() for k, v, desc in nums]
    lines += [f"{k}: {d[k]}" for k in keys if not _is_number(d[k])]
    return "\n".join(lines)
