"""Image I/O for volcone through Mitsuba's ``mi.Bitmap``: OpenEXR (linear float32 RGB), 8-bit sRGB PNG, the
other formats Mitsuba reads (RGBE/HDR, PFM, JPEG, ...), atomic writes.

All images are numpy arrays of shape ``(height, width, 3)`` holding *linear* RGB (Rec. 709 / sRGB
primaries). Anything numpy can view (``mi.Bitmap``, ``mi.TensorXf``) is accepted through
:func:`as_rgb`. Every writer goes through :func:`atomic_write`, so a reader never sees a half-written
file and a failed write leaves no trace (an older file at the same path is kept untouched).

EXR metadata is stored losslessly as a single JSON string header attribute (``volcone``), because
OpenEXR's own float attributes are 32-bit only; read it back with :func:`read_exr_metadata`. ``mi.Bitmap``
needs no Mitsuba variant to be set.
"""
from __future__ import annotations

import contextlib
import json
import os
import tempfile
from pathlib import Path
from typing import Any, Iterator

import numpy as np

__all__ = ["atomic_write", "as_rgb", "luminance", "srgb_encode", "to_srgb8", "apply_colormap",
           "write_exr", "read_exr", "read_image", "read_exr_metadata", "write_png", "read_png8", "json_default",
           "IMAGE_FORMATS", "METADATA_ATTRIBUTE"]

#: Name of the EXR header attribute holding the JSON-encoded metadata dict.
METADATA_ATTRIBUTE = "volcone"

#: Rec. 709 / sRGB relative luminance weights (Y row of the linear sRGB -> XYZ matrix).
LUMINANCE_WEIGHTS = np.array([0.2126, 0.7152, 0.0722])


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; move it onto ``path`` if the block succeeds.

    The temporary file is created (empty) in the same directory, so ``os.replace`` is atomic, and it
    keeps the suffix of ``path`` so writers that pick their format from the extension still work.
    If the block raises (anything, KeyboardInterrupt included) the temporary file is removed and the
    exception propagates; a file already at ``path`` is then left as it was.
    """
    path = Path(path)
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise FileNotFoundError(f"atomic_write: folder {str(parent)!r} of output file {str(path)!r} does not exist")
    fd, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=f".tmp{path.suffix}", dir=parent)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        # mkstemp creates the file 0600; give it the permissions a plain open() would have.
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        raise


def as_rgb(image: Any, name: str = "image") -> np.ndarray:
    """View ``image`` as a float array of shape (h, w, 3).

    Accepts (h, w) and (h, w, 1) grey images (replicated to 3 channels), (h, w, 3), and (h, w, 4)
    RGBA (alpha dropped). Integer arrays are converted by value (no 1/255 scaling). ``name`` is used
    in error messages.
    """
    arr = np.asarray(image)
    if arr.dtype.kind not in "fiu" and arr.dtype != bool:
        raise ValueError(f"{name}: expected a numeric image array, got dtype {arr.dtype}")
    if arr.dtype.kind != "f":
        arr = arr.astype(np.float32)
    if arr.ndim == 2:
        arr = arr[..., None]
    if arr.ndim != 3 or arr.shape[2] not in (1, 3, 4) or arr.shape[0] == 0 or arr.shape[1] == 0:
        raise ValueError(f"{name}: expected an image of shape (h, w), (h, w, 1), (h, w, 3) or (h, w, 4) "
                         f"with h, w > 0, got shape {arr.shape}")
    if arr.shape[2] == 1:
        arr = np.repeat(arr, 3, axis=2)
    elif arr.shape[2] == 4:
        arr = arr[..., :3]
    return arr


def luminance(rgb: Any) -> np.ndarray:
    """Relative luminance Y (h, w) of a linear RGB image (Rec. 709 weights)."""
    return as_rgb(rgb, "luminance(rgb)") @ LUMINANCE_WEIGHTS.astype(np.float64)


def srgb_encode(rgb: Any, exposure: float = 1.0) -> np.ndarray:
    """Display-encode linear RGB: scale by ``exposure``, clip to [0, 1], apply the sRGB OETF (IEC 61966-2-1).

    Returns float64 in [0, 1]; NaN becomes 0.
    """
    x = np.clip(np.nan_to_num(as_rgb(rgb, "srgb_encode(rgb)").astype(np.float64) * exposure, nan=0.0), 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1.0 / 2.4) - 0.055)


def to_srgb8(rgb: Any, exposure: float = 1.0) -> np.ndarray:
    """8-bit sRGB (h, w, 3) uint8 of a linear RGB image (see :func:`srgb_encode`), rounded to nearest."""
    return np.round(srgb_encode(rgb, exposure) * 255.0).astype(np.uint8)


def apply_colormap(values: Any, vmin: float = 0.0, vmax: float = 1.0, cmap: str = "inferno") -> np.ndarray:
    """Map a scalar image (h, w) linearly from [vmin, vmax] (clipped) through a matplotlib colormap.

    Returns display-ready uint8 (h, w, 3) (colormap colours are already sRGB-encoded). NaN -> vmin.
    """
    import matplotlib

    v = np.asarray(values, dtype=np.float64)
    if v.ndim != 2:
        raise ValueError(f"apply_colormap: expected a scalar image of shape (h, w), got shape {v.shape}")
    if not vmax > vmin:
        raise ValueError(f"apply_colormap: need vmax > vmin, got vmin={vmin}, vmax={vmax}")
    t = np.clip(np.nan_to_num((v - vmin) / (vmax - vmin), nan=0.0), 0.0, 1.0)
    rgba = matplotlib.colormaps[cmap](t, bytes=True)
    return np.ascontiguousarray(rgba[..., :3])


def json_default(obj: Any) -> Any:
    """``json.dumps(..., default=json_default)``: numpy scalars and arrays as numbers and lists, paths as str."""
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    raise TypeError(f"type {type(obj).__name__} is not JSON serializable")


_json_default = json_default  # the old private name, still imported by reference/groundtruth.py


def _bitmap_module():
    """Mitsuba's Bitmap and Struct (variant-independent: usable before any ``mi.set_variant``)."""
    import mitsuba as mi

    return mi


def write_exr(path: str | os.PathLike, rgb: Any, metadata: dict | None = None) -> None:
    """Write a linear RGB image as a float32 OpenEXR file through ``mi.Bitmap`` (atomically).

    ``metadata`` (str keys; JSON-serializable values, numpy scalars/arrays and paths allowed) is stored
    losslessly as one JSON string in the header attribute :data:`METADATA_ATTRIBUTE`.
    """
    mi = _bitmap_module()
    pixels = np.ascontiguousarray(as_rgb(rgb, f"write_exr({os.fspath(path)!r}): rgb"), dtype=np.float32)
    text = None
    if metadata:
        try:
            text = json.dumps(dict(metadata), default=json_default, sort_keys=True)
        except (TypeError, ValueError) as e:
            raise ValueError(f"write_exr({os.fspath(path)!r}): metadata must be a dict of JSON-serializable "
                             f"values (str, int, float, bool, None, lists, dicts, numpy scalars/arrays): {e}") from e
    bmp = mi.Bitmap(pixels, mi.Bitmap.PixelFormat.RGB)
    if text is not None:
        bmp.metadata()[METADATA_ATTRIBUTE] = text
    with atomic_write(path) as tmp:
        bmp.write(str(tmp), mi.Bitmap.FileFormat.OpenEXR)


#: Image formats :func:`read_image` reads (Mitsuba's Bitmap readers), by file ending.
IMAGE_FORMATS = (".exr", ".png", ".hdr", ".rgbe", ".pfm", ".ppm", ".jpg", ".jpeg", ".tga", ".bmp")


def _open_bitmap(path: str | os.PathLike):
    mi = _bitmap_module()
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"image file not found: {path!r}")
    try:
        return mi.Bitmap(path)
    except Exception as e:  # Mitsuba raises RuntimeError for unknown or damaged files
        detail = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise ValueError(f"cannot read {path!r} as an image (accepted: OpenEXR, PNG, RGBE/HDR, PFM, PPM, JPEG, "
                         f"TGA, BMP): {detail}") from None


def read_image(path: str | os.PathLike) -> np.ndarray:
    """Read an image through ``mi.Bitmap`` as linear RGB float32 (h, w, 3).

    OpenEXR, RGBE (.hdr) and PFM are taken as linear; 8/16-bit formats (PNG, JPEG, ...) as sRGB-encoded and
    linearized. Grey images are replicated to RGB; alpha and other channels are dropped.
    """
    mi = _bitmap_module()
    bmp = _open_bitmap(path)
    PF = mi.Bitmap.PixelFormat
    if bmp.pixel_format() == PF.RGB and bmp.component_format() == mi.Struct.Type.Float32:
        return np.array(bmp, dtype=np.float32, copy=True)  # as stored, bit for bit
    try:
        if bmp.pixel_format() in (PF.Y, PF.YA):
            grey = bmp.convert(PF.Y, mi.Struct.Type.Float32, srgb_gamma=False)
            return np.repeat(np.array(grey, dtype=np.float32).reshape(bmp.height(), bmp.width(), 1), 3, axis=2)
        rgb = bmp.convert(PF.RGB, mi.Struct.Type.Float32, srgb_gamma=False)
    except Exception as e:
        raise ValueError(f"{os.fspath(path)!r}: cannot convert its {bmp.pixel_format()} pixels to RGB: {e}") from None
    return np.array(rgb, dtype=np.float32, copy=True)


def read_exr(path: str | os.PathLike) -> np.ndarray:
    """Read an OpenEXR (or any :func:`read_image` format) as linear RGB float32 (h, w, 3)."""
    return read_image(path)


def read_exr_metadata(path: str | os.PathLike) -> dict:
    """The metadata dict written by :func:`write_exr` (``{}`` if the file has none)."""
    props = _open_bitmap(path).metadata()
    if METADATA_ATTRIBUTE not in props:
        return {}
    raw = props[METADATA_ATTRIBUTE]
    try:
        return json.loads(raw)
    except (TypeError, json.JSONDecodeError) as e:
        raise ValueError(f"{os.fspath(path)!r}: header attribute {METADATA_ATTRIBUTE!r} is not valid JSON: {e}") from e


def write_png(path: str | os.PathLike, rgb_linear: Any, exposure: float = 1.0) -> None:
    """Write an 8-bit sRGB PNG through ``mi.Bitmap`` (atomically).

    A float image is taken as linear RGB and encoded with :func:`to_srgb8` (``exposure`` applied);
    a uint8 image is taken as already display-encoded and written as is (``exposure`` ignored).
    """
    mi = _bitmap_module()
    arr = np.asarray(rgb_linear)
    if arr.dtype == np.uint8:
        pixels = np.ascontiguousarray(as_rgb(arr, f"write_png({os.fspath(path)!r})").astype(np.uint8))
    else:
        pixels = np.ascontiguousarray(to_srgb8(as_rgb(arr, f"write_png({os.fspath(path)!r})"), exposure))
    bmp = mi.Bitmap(pixels, mi.Bitmap.PixelFormat.RGB)
    bmp.set_srgb_gamma(True)
    with atomic_write(path) as tmp:
        bmp.write(str(tmp), mi.Bitmap.FileFormat.PNG)


def read_png8(path: str | os.PathLike) -> np.ndarray:
    """An 8-bit image file's pixels as stored, (h, w, 3) uint8 (no linearization), through ``mi.Bitmap``."""
    mi = _bitmap_module()
    bmp = _open_bitmap(path)
    if bmp.component_format() != mi.Struct.Type.UInt8:
        raise ValueError(f"{os.fspath(path)!r}: expected 8-bit pixels, the file has {bmp.component_format()}")
    rgb = bmp if bmp.pixel_format() == mi.Bitmap.PixelFormat.RGB else \
        bmp.convert(mi.Bitmap.PixelFormat.RGB, mi.Struct.Type.UInt8, srgb_gamma=bmp.srgb_gamma())
    return np.array(rgb, dtype=np.uint8, copy=True)
