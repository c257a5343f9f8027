"""Scalar volumes: loading (catalog data sets, raw, NRRD, NumPy, Mitsuba ``.vol``, NIfTI, MetaImage, DICOM
series), checks and resizing.

Conventions used throughout volcone:

- ``Volume.data`` has NumPy shape ``(z, y, x)`` (x fastest in memory, as in the raw files and in
  ``mi.VolumeGrid``); every *index or size given by the user* is in ``(x, y, z)`` order (``dims_xyz``,
  ``spacing_xyz``, voxel indices in error messages).
- Voxels are cell-centred: voxel ``i`` covers ``[i, i+1) * spacing`` along its axis, so the volume spans
  ``[0, dims * spacing]`` in world units, which is how Mitsuba's ``gridvolume`` maps a grid onto its box.
- Scalar values stay in the data set's raw units (0..255 for uint8); transfer functions
  (:mod:`volcone.transfer`) map raw values.
"""
from __future__ import annotations

import gzip
import json
import os
import struct
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .paths import data_dir as _default_data_dir

#: dtype names accepted for headerless raw files.
RAW_DTYPES = ("uint8", "uint16", "int16", "uint32", "int32", "float32", "float64")
#: file name endings :func:`load_volume` understands (checked in this order).
EXTENSIONS = (".raw.gz", ".raw", ".nrrd", ".nhdr", ".npy", ".vol", ".nii.gz", ".nii", ".mhd", ".mha")
#: of these, the formats whose index axes are turned to RAS+ from the orientation in the file
ORIENTED = (".nii.gz", ".nii", ".mhd", ".mha")

_VOL_HEADER = struct.Struct("<3sBiiiii6f")  # 'VOL', version, encoding, xres, yres, zres, channels, bbox
_VOL_VERSION = 3
_VOL_FLOAT32 = 1


@dataclass
class Volume:
    """A scalar volume on a regular grid.

    ``data``: array of shape ``(z, y, x)``, the file's dtype kept (or float32 after resizing a float
    volume); ``spacing_xyz``: world units per voxel along x, y, z; ``name``: short name (catalog key or
    file stem); ``source``: the path it was read from, or a description of how it was made.
    """

    data: np.ndarray
    spacing_xyz: tuple[float, float, float] = (1.0, 1.0, 1.0)
    name: str = ""
    source: str = ""

    def __post_init__(self):
        self.data = np.asarray(self.data)
        if self.data.ndim != 3:
            raise ValueError(f"Volume {self.name or self.source!r}: data must be 3D with shape (z, y, x), "
                             f"got shape {self.data.shape}")
        self.spacing_xyz = _check_spacing(self.spacing_xyz, self.name or self.source or "Volume")

    @property
    def dims_xyz(self) -> tuple[int, int, int]:
        """Voxel counts along x, y, z."""
        z, y, x = self.data.shape
        return int(x), int(y), int(z)

    @property
    def world_size_xyz(self) -> tuple[float, float, float]:
        """Extent of the volume in world units along x, y, z (dims x spacing)."""
        return tuple(float(n * s) for n, s in zip(self.dims_xyz, self.spacing_xyz))


# --------------------------------------------------------------------------------------------------
# Argument checks
# --------------------------------------------------------------------------------------------------

def _check_spacing(spacing, where: str) -> tuple[float, float, float]:
    try:
        s = tuple(float(v) for v in spacing)
    except TypeError:
        s = ()
    if len(s) != 3 or not all(np.isfinite(v) and v > 0 for v in s):
        raise ValueError(f"{where}: spacing must be 3 positive finite numbers (x, y, z world units per "
                         f"voxel), got {spacing!r}")
    return s


def _check_dims(dims, where: str) -> tuple[int, int, int]:
    try:
        d = tuple(int(v) for v in dims)
        ok = len(d) == 3 and all(v > 0 and v == float(w) for v, w in zip(d, dims))
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise ValueError(f"{where}: dims must be 3 positive integers (x, y, z voxel counts), got {dims!r}")
    return d


def _check_factor(factor, name: str) -> int:
    if isinstance(factor, bool) or not isinstance(factor, (int, np.integer)) or factor < 1:
        raise ValueError(f"{name}: factor must be a positive integer, got {factor!r}")
    return int(factor)


# --------------------------------------------------------------------------------------------------
# Catalog data sets
# --------------------------------------------------------------------------------------------------

def catalog(data_dir: str | os.PathLike | None = None) -> dict[str, dict]:
    """The data-set catalog (``catalog.json`` in :func:`volcone.paths.data_dir`), keyed by short name."""
    root = Path(data_dir) if data_dir is not None else _default_data_dir()
    path = root / "catalog.json"
    if not path.is_file():
        raise FileNotFoundError(f"no catalog.json in {root}")
    with open(path, encoding="utf-8") as f:
        return json.load(f)


def dataset_entry(name: str, data_dir: str | os.PathLike | None = None) -> tuple[str, dict]:
    """``(key, entry)`` of a catalog data set, by key (``"vis_male"``) or display name
    (``"Head (Visible Male)"``), both case-insensitive."""
    cat = catalog(data_dir)
    wanted = str(name).strip().lower()
    for key, entry in cat.items():
        if wanted in (key.lower(), str(entry.get("name", "")).lower()):
            return key, entry
    known = ", ".join(f"{k} ({e.get('name', k)})" for k, e in sorted(cat.items()))
    raise ValueError(f"unknown data set {name!r}; known data sets: {known}")


def load_dataset(name: str, data_dir: str | os.PathLike | None = None) -> Volume:
    """Load a catalog data set (e.g. ``"engine"``, ``"vis_male"``, ``"Engine"``) with its spacing."""
    root = Path(data_dir) if data_dir is not None else _default_data_dir()
    key, entry = dataset_entry(name, root)
    path = root / key / entry["file"]
    if not path.is_file() and (root / entry["file"]).is_file():
        path = root / entry["file"]
    vol = load_volume(path, dims=entry["dims_xyz"], dtype=entry["dtype"],
                      spacing=entry.get("spacing_xyz", (1, 1, 1)))
    vol.name = key
    return vol


# --------------------------------------------------------------------------------------------------
# Loading files
# --------------------------------------------------------------------------------------------------

def _extension(path: Path) -> str:
    lower = path.name.lower()
    for ext in EXTENSIONS:
        if lower.endswith(ext):
            return ext
    raise ValueError(f"{path}: unknown volume file extension; accepted: {', '.join(EXTENSIONS)}, or a folder "
                     "of one DICOM series")


def is_volume_path(path: str | os.PathLike) -> bool:
    """Whether ``path`` names a volume :func:`load_volume` reads: a file with one of :data:`EXTENSIONS`, or
    an existing folder (a DICOM series)."""
    p = Path(path)
    return p.is_dir() or any(p.name.lower().endswith(ext) for ext in EXTENSIONS)


def load_volume(path: str | os.PathLike, dims=None, dtype=None, spacing=None,
                byte_order: str = "little") -> Volume:
    """Load a scalar volume, choosing the reader by file extension.

    - ``.raw`` / ``.raw.gz``: headerless, x fastest; needs ``dims`` (x, y, z) and ``dtype`` (one of
      :data:`RAW_DTYPES`); ``byte_order`` ``"little"`` or ``"big"``; the (decompressed) size must be
      exactly ``prod(dims) * itemsize`` bytes. ``spacing`` defaults to (1, 1, 1).
    - ``.nrrd`` / ``.nhdr`` (pynrrd): spacing from ``spacings`` or the norms of ``space directions``.
    - ``.npy``: a 3D array taken as (z, y, x), or 4D (z, y, x, 1).
    - ``.vol`` (Mitsuba grid, float32, one channel): spacing = bbox extent / dims.
    - ``.nii`` / ``.nii.gz`` (NIfTI, nibabel), ``.mhd`` / ``.mha`` (MetaImage), or a folder holding one DICOM
      series (pydicom, the optional extra ``volcone[dicom]``): spacing and orientation from the file, the
      index axes turned to RAS+ (see :mod:`volcone.medical`).

    For the self-describing formats, ``dims`` and ``dtype`` are optional checks against the file, and
    ``spacing``, when given, overrides the file's. Every format must hold real numbers (integer, float or
    bool voxels); NaN and infinite values are refused with the file and the first bad voxel (negative
    values are raw units, e.g. Hounsfield, and are kept).
    """
    path = Path(path)
    if spacing is not None:
        spacing = _check_spacing(spacing, f"{path}: spacing")
    if path.is_dir():
        from .medical import read_dicom_series

        data, file_spacing = read_dicom_series(path)
        return _finish(path, path.name, data, file_spacing, dims, dtype, spacing)
    ext = _extension(path)
    if not path.is_file():
        raise FileNotFoundError(f"volume file not found: {path}")

    if ext in (".raw", ".raw.gz"):
        data = _read_raw(path, dims, dtype, byte_order, gz=(ext == ".raw.gz"))
        file_spacing = (1.0, 1.0, 1.0)
    else:
        if ext in (".nrrd", ".nhdr"):
            data, file_spacing = _read_nrrd(path)
        elif ext == ".npy":
            data, file_spacing = _read_npy(path), (1.0, 1.0, 1.0)
        elif ext in (".nii", ".nii.gz"):
            from .medical import read_nifti

            data, file_spacing = read_nifti(path)
        elif ext in (".mhd", ".mha"):
            from .medical import read_metaimage

            data, file_spacing = read_metaimage(path)
        else:
            data, file_spacing = _read_vol_scalar(path)
        return _finish(path, path.name[: -len(ext)], data, file_spacing, dims, dtype, spacing)
    return _finish(path, path.name[: -len(ext)], data, file_spacing, None, None, spacing)


def _finish(path: Path, name: str, data, file_spacing, dims, dtype, spacing) -> Volume:
    """Check a self-describing file's volume against the caller's dims / dtype; refuse NaN and Inf."""
    if dims is not None:
        want = _check_dims(dims, f"{path}: dims")
        got = tuple(int(n) for n in data.shape[::-1])
        if want != got:
            raise ValueError(f"{path}: the file holds a {got[0]}x{got[1]}x{got[2]} (x, y, z) volume, "
                             f"dims={want} was expected")
    if dtype is not None and (not _is_dtype(dtype) or np.dtype(dtype) != data.dtype):
        raise ValueError(f"{path}: the file's dtype is {data.dtype}, dtype={dtype!r} was expected")
    if not (np.issubdtype(data.dtype, np.integer) or np.issubdtype(data.dtype, np.floating)
            or data.dtype == np.bool_):
        raise ValueError(f"{path}: voxels of dtype {data.dtype} are not accepted; accepted: real scalars "
                         "(unsigned or signed integers, floats, bool)")
    check_finite(data, str(path), allow_negative=True)
    return Volume(data=data, spacing_xyz=spacing if spacing is not None else file_spacing,
                  name=name, source=str(path))


def _read_raw(path: Path, dims, dtype, byte_order: str, gz: bool) -> np.ndarray:
    if dims is None:
        raise ValueError(f"{path}: a raw volume needs dims=(x, y, z)")
    dims = _check_dims(dims, f"{path}: dims")
    dtype_name = np.dtype(dtype).name if dtype is not None and _is_dtype(dtype) else None
    if dtype_name not in RAW_DTYPES:
        raise ValueError(f"{path}: dtype {dtype!r} is not accepted for raw volumes; accepted: "
                         f"{', '.join(RAW_DTYPES)}")
    if byte_order not in ("little", "big"):
        raise ValueError(f"{path}: byte_order must be 'little' or 'big', got {byte_order!r}")
    file_dtype = np.dtype(dtype_name).newbyteorder("<" if byte_order == "little" else ">")
    expected = int(np.prod(dims, dtype=np.int64)) * file_dtype.itemsize
    if gz:
        try:
            with gzip.open(path, "rb") as f:
                buf = f.read()
        except (EOFError, OSError, zlib.error) as e:
            raise ValueError(f"{path}: corrupt or truncated gzip stream ({e}); expected {expected} bytes "
                             f"of {dtype_name} data for dims {dims}") from e
        actual, unit = len(buf), "bytes (decompressed)"
    else:
        actual, unit = path.stat().st_size, "bytes"
    if actual != expected:
        raise ValueError(f"{path}: size mismatch: dims {dims} x {dtype_name} need exactly {expected} bytes, "
                         f"the file has {actual} {unit}")
    z_y_x = dims[::-1]
    if gz:
        return np.frombuffer(buf, dtype=file_dtype).reshape(z_y_x).astype(np.dtype(dtype_name), copy=True)
    # mapped, not read: the pages are loaded as they are used, and a native-order file is never copied
    mapped = np.memmap(path, dtype=file_dtype, mode="r", shape=z_y_x)
    return mapped if file_dtype.isnative else mapped.astype(np.dtype(dtype_name))


def _is_dtype(dtype) -> bool:
    try:
        np.dtype(dtype)
        return True
    except (TypeError, ValueError):
        return False


def _native(a: np.ndarray) -> np.ndarray:
    """C-contiguous, native byte order, same dtype otherwise."""
    return np.ascontiguousarray(a, dtype=a.dtype.newbyteorder("="))


def _read_nrrd(path: Path) -> tuple[np.ndarray, tuple[float, float, float]]:
    import nrrd

    # index_order='C' returns the array as (slowest, ..., fastest) = (z, y, x); the header lists axes
    # fastest first (x, y, z).
    try:
        data, header = nrrd.read(str(path), index_order="C")
    except Exception as e:  # pynrrd raises NRRDError, ValueError, OSError, zlib errors ...
        raise ValueError(f"{path}: not a readable NRRD file ({type(e).__name__}: {e}); accepted: a NRRD "
                         "header with 'sizes', 'type', 'dimension' 3 (or 4 with a size-1 first axis) and "
                         "its data") from None
    if data.ndim == 4 and data.shape[-1] == 1:  # a size-1 fastest (channel) axis
        data = data[..., 0]
        axis_offset = 1
    else:
        axis_offset = 0
    if data.ndim != 3:
        raise ValueError(f"{path}: NRRD volume must be 3D (a scalar field), got shape {data.shape} "
                         "(z, y, x)")
    spacing = (1.0, 1.0, 1.0)
    if header.get("spacings") is not None:
        s = np.asarray(header["spacings"], dtype=np.float64)[axis_offset:axis_offset + 3]
        if np.all(np.isfinite(s)):
            spacing = tuple(float(v) for v in np.abs(s))
    elif header.get("space directions") is not None:
        rows = [r for r in header["space directions"]][axis_offset:axis_offset + 3]
        norms = [float(np.linalg.norm(np.asarray(r, dtype=np.float64))) for r in rows]
        if all(np.isfinite(n) and n > 0 for n in norms):
            spacing = tuple(norms)
    return _native(data), _check_spacing(spacing, f"{path}: spacing in the NRRD header")


def _read_npy(path: Path) -> np.ndarray:
    try:
        data = np.load(path, allow_pickle=False)
    except Exception as e:  # truncated or foreign files: ValueError, EOFError, OSError, UnpicklingError
        raise ValueError(f"{path}: not a readable .npy array ({type(e).__name__}: {e}); accepted: a .npy "
                         "file of a numeric array (no pickled objects) of shape (z, y, x) or (z, y, x, 1)") from None
    if not isinstance(data, np.ndarray):  # np.load returns an NpzFile for zip archives
        raise ValueError(f"{path}: holds a .npz archive, not one array; accepted: a single .npy array")
    if data.ndim == 4 and data.shape[-1] == 1:
        data = data[..., 0]
    if data.ndim != 3:
        raise ValueError(f"{path}: .npy volume must have shape (z, y, x) or (z, y, x, 1), got {data.shape}")
    return _native(data)


def _read_vol_scalar(path: Path) -> tuple[np.ndarray, tuple[float, float, float]]:
    arr, lo, hi = read_vol(path)
    if arr.shape[-1] != 1:
        raise ValueError(f"{path}: a scalar volume needs 1 channel, the .vol file has {arr.shape[-1]}")
    dims = (arr.shape[2], arr.shape[1], arr.shape[0])
    extent = np.asarray(hi, dtype=np.float64) - np.asarray(lo, dtype=np.float64)
    spacing = tuple(float(e / n) for e, n in zip(extent, dims))
    if not all(np.isfinite(s) and s > 0 for s in spacing):
        raise ValueError(f"{path}: degenerate bounding box {lo}..{hi}; pass spacing= explicitly")
    return arr[..., 0], spacing


# --------------------------------------------------------------------------------------------------
# Mitsuba .vol
# --------------------------------------------------------------------------------------------------

def write_vol(path: str | os.PathLike, array, bbox_min=(0.0, 0.0, 0.0), bbox_max=(1.0, 1.0, 1.0)) -> Path:
    """Write a Mitsuba grid-volume file (``.vol`` version 3, float32), atomically.

    ``array`` has shape (z, y, x) or (z, y, x, channels); it is stored x fastest with the channels
    interleaved, which is the layout ``mi.VolumeGrid`` reads. The file is written to a temporary file in
    the same folder, then moved over ``path`` (``os.replace``), so readers never see a partial file.
    """
    path = Path(path)
    a = np.asarray(array)
    if a.ndim == 3:
        a = a[..., None]
    if a.ndim != 4 or min(a.shape) < 1:
        raise ValueError(f"write_vol({path}): array must have shape (z, y, x) or (z, y, x, channels), "
                         f"got {np.shape(array)}")
    lo = [float(v) for v in bbox_min]
    hi = [float(v) for v in bbox_max]
    if len(lo) != 3 or len(hi) != 3:
        raise ValueError(f"write_vol({path}): bbox_min and bbox_max must have 3 components each")
    z, y, x, c = a.shape
    header = _VOL_HEADER.pack(b"VOL", _VOL_VERSION, _VOL_FLOAT32, x, y, z, c, *lo, *hi)
    payload = np.ascontiguousarray(a, dtype="<f4").tobytes()
    from .images import atomic_write

    with atomic_write(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(header)
            f.write(payload)
    return path


def read_vol(path: str | os.PathLike) -> tuple[np.ndarray, tuple[float, float, float], tuple[float, float, float]]:
    """Read a Mitsuba ``.vol`` file (version 3, float32 encoding).

    Returns ``(array, bbox_min, bbox_max)`` with ``array`` float32 of shape (z, y, x, channels).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f".vol file not found: {path}")
    raw = path.read_bytes()
    if len(raw) < _VOL_HEADER.size:
        raise ValueError(f"{path}: too short for a .vol header ({len(raw)} of {_VOL_HEADER.size} bytes)")
    magic, version, encoding, x, y, z, c, *bbox = _VOL_HEADER.unpack_from(raw)
    if magic != b"VOL":
        raise ValueError(f"{path}: not a Mitsuba .vol file (starts with {raw[:3]!r}, expected b'VOL')")
    if version != _VOL_VERSION:
        raise ValueError(f"{path}: .vol version {version} is not supported; accepted: {_VOL_VERSION}")
    if encoding != _VOL_FLOAT32:
        raise ValueError(f"{path}: .vol encoding {encoding} is not supported; accepted: 1 (float32)")
    if min(x, y, z, c) < 1:
        raise ValueError(f"{path}: bad .vol resolution {x}x{y}x{z} with {c} channels")
    expected = _VOL_HEADER.size + 4 * x * y * z * c
    if len(raw) != expected:
        raise ValueError(f"{path}: size mismatch: a {x}x{y}x{z}x{c} float32 grid needs exactly {expected} "
                         f"bytes, the file has {len(raw)}")
    arr = np.frombuffer(raw, dtype="<f4", offset=_VOL_HEADER.size).reshape(z, y, x, c).astype(np.float32)
    return arr, tuple(float(v) for v in bbox[:3]), tuple(float(v) for v in bbox[3:])


# --------------------------------------------------------------------------------------------------
# Checks and values
# --------------------------------------------------------------------------------------------------

def check_finite(array, source: str, allow_negative: bool = False) -> None:
    """Raise ValueError if ``array`` (shape (z, y, x) or (z, y, x, c)) has a NaN, an Inf or a negative value.

    The message names ``source`` and the first bad voxel in memory order (x fastest), as an (x, y, z)
    index, with its value. ``allow_negative``: only NaN and infinite values are bad (raw scalars).
    """
    a = np.asarray(array)
    if a.ndim not in (3, 4):
        raise ValueError(f"{source}: expected an array of shape (z, y, x) or (z, y, x, c), got {a.shape}")
    if np.issubdtype(a.dtype, np.unsignedinteger) or a.dtype == np.bool_:
        return
    if allow_negative and not np.issubdtype(a.dtype, np.inexact):
        return
    bad = np.zeros(a.shape, bool) if allow_negative else a < 0
    if np.issubdtype(a.dtype, np.inexact):
        bad |= ~np.isfinite(a)
    if not bad.any():
        return
    flat = int(np.argmax(bad.ravel()))
    idx = np.unravel_index(flat, a.shape)
    value = a[idx]
    what = "negative" if np.isfinite(value) else ("NaN" if np.isnan(value) else "infinite")
    where = f"(x, y, z) = ({idx[2]}, {idx[1]}, {idx[0]})" + (f", channel {idx[3]}" if a.ndim == 4 else "")
    rule = ("NaN or infinite (values must be finite)" if allow_negative
            else "NaN, infinite or negative (values must be finite and >= 0)")
    raise ValueError(f"{source}: {int(bad.sum())} voxel(s) are {rule}; the first, at {where}, is {what}: "
                     f"{value!r}")


def value_range(volume: Volume) -> tuple[float, float]:
    """The natural value range: (0, 255) for uint8 volumes, else (min, max) of the data (raw units)."""
    d = volume.data
    if d.dtype == np.uint8:
        return 0.0, 255.0
    return float(np.min(d)), float(np.max(d))


def scalars(volume: Volume) -> np.ndarray:
    """The scalar values in raw units as float32, shape (z, y, x)."""
    return np.asarray(volume.data, dtype=np.float32)


def normalized(volume: Volume) -> np.ndarray:
    """The scalar values mapped to [0, 1] by :func:`value_range`, float32 (z, y, x).

    A constant volume (empty range) maps to 0. Use :func:`scalars` for the raw values.
    """
    lo, hi = value_range(volume)
    x = scalars(volume)
    if hi <= lo:
        return np.zeros_like(x)
    return np.clip((x - np.float32(lo)) / np.float32(hi - lo), 0.0, 1.0).astype(np.float32)


# --------------------------------------------------------------------------------------------------
# Resizing
# --------------------------------------------------------------------------------------------------

def _to_dtype_of(values: np.ndarray, like: np.dtype, keep_dtype: bool) -> np.ndarray:
    """Float results back to an integer source dtype (rounded, clipped), or float32."""
    if keep_dtype and np.issubdtype(like, np.integer):
        info = np.iinfo(like)
        return np.clip(np.rint(values), info.min, info.max).astype(like)
    return values.astype(np.float32)


def downsample(volume: Volume, factor: int, keep_dtype: bool = True) -> Volume:
    """Box-filter ``volume`` by an integer ``factor`` along every axis; spacing is multiplied by ``factor``.

    A size not divisible by ``factor`` is padded at the high end with copies of the edge voxels (so no data
    is dropped: the new size is ``ceil(n / factor)`` and the world size may grow by under one new voxel).
    With ``keep_dtype``, integer volumes stay integer (averages rounded to nearest); otherwise, and for
    float volumes, the result is float32.
    """
    factor = _check_factor(factor, "downsample")
    src = volume.data
    if factor == 1:
        data = src.copy()
    else:
        pad = [(0, (-n) % factor) for n in src.shape]
        a = np.pad(src, pad, mode="edge") if any(p for _, p in pad) else src
        z, y, x = (n // factor for n in a.shape)
        blocks = a.reshape(z, factor, y, factor, x, factor)
        data = _to_dtype_of(blocks.mean(axis=(1, 3, 5), dtype=np.float64), src.dtype, keep_dtype)
    return Volume(data=data, spacing_xyz=tuple(s * factor for s in volume.spacing_xyz),
                  name=f"{volume.name}_ds{factor}", source=f"downsample({volume.source!r}, {factor})")


def crop(volume: Volume, lo_xyz, hi_xyz) -> Volume:
    """The sub-volume of voxels ``lo <= index < hi`` (x, y, z voxel indices); spacing unchanged."""
    dims = volume.dims_xyz
    try:
        lo = tuple(int(v) for v in lo_xyz)
        hi = tuple(int(v) for v in hi_xyz)
    except (TypeError, ValueError):
        lo = hi = ()
    if len(lo) != 3 or len(hi) != 3 or not all(0 <= a < b <= n for a, b, n in zip(lo, hi, dims)):
        raise ValueError(f"crop({volume.name!r}): need 0 <= lo < hi <= dims per axis (x, y, z voxel indices, "
                         f"dims {dims}), got lo={lo_xyz!r}, hi={hi_xyz!r}")
    data = volume.data[lo[2]:hi[2], lo[1]:hi[1], lo[0]:hi[0]].copy()
    return Volume(data=data, spacing_xyz=volume.spacing_xyz, name=f"{volume.name}_crop",
                  source=f"crop({volume.source!r}, {lo}, {hi})")


def _linear_along(a: np.ndarray, axis: int, n_new: int) -> np.ndarray:
    """Resample ``a`` along ``axis`` to ``n_new`` cell-centred samples by linear interpolation (edge clamped)."""
    n_old = a.shape[axis]
    # centre of new cell j, in old index units: (j + 0.5) * n_old / n_new - 0.5
    t = np.clip((np.arange(n_new) + 0.5) * (n_old / n_new) - 0.5, 0.0, n_old - 1)
    i0 = np.floor(t).astype(np.intp)
    i1 = np.minimum(i0 + 1, n_old - 1)
    shape = [1] * a.ndim
    shape[axis] = n_new
    w = (t - i0).reshape(shape).astype(np.float32)
    return np.take(a, i0, axis=axis) * (1 - w) + np.take(a, i1, axis=axis) * w


def resample_to(volume: Volume, dims_xyz, keep_dtype: bool = True) -> Volume:
    """Trilinear resampling to ``dims_xyz`` voxels, keeping the world size (spacing = world size / dims).

    Sample points are the new voxel centres (cell-centred grids, edge values clamped). No prefilter: to
    shrink by a large factor, :func:`downsample` first to avoid aliasing. Integer volumes stay integer
    (rounded) with ``keep_dtype``; otherwise the result is float32.
    """
    dims = _check_dims(dims_xyz, f"resample_to({volume.name!r}): dims_xyz")
    a = volume.data.astype(np.float32)
    for axis, n_new in zip((2, 1, 0), dims):  # x, y, z
        if a.shape[axis] != n_new:
            a = _linear_along(a, axis, n_new)
    data = _to_dtype_of(a, volume.data.dtype, keep_dtype)
    spacing = tuple(w / n for w, n in zip(volume.world_size_xyz, dims))
    return Volume(data=data, spacing_xyz=spacing, name=f"{volume.name}_{dims[0]}x{dims[1]}x{dims[2]}",
                  source=f"resample_to({volume.source!r}, {dims})")
