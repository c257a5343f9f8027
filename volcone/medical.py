"""Readers of the volume formats of CT and MRI: NIfTI (nibabel), MetaImage (.mhd / .mha) and DICOM series
(pydicom, the optional extra ``volcone[dicom]``).

Every reader returns the voxels with their index axes turned to **RAS+** and the spacing per axis in the
file's units (mm):

- the world frame is RAS+ (NIfTI's, nibabel's canonical): +x = patient's left to right, +y = posterior to
  anterior, +z = inferior to superior; DICOM and MetaImage store LPS+ and are converted;
- the axes are permuted and flipped to the closest RAS+ axes (``nibabel.as_closest_canonical``'s rule); an
  oblique rotation (a tilted gantry) is not resampled, only its nearest axes are taken;
- the data array is (z, y, x) as everywhere in volcone, so ``camera.up = [0, 0, 1]`` looks at a patient
  standing upright.
"""
from __future__ import annotations

import zlib
from pathlib import Path

import numpy as np

#: MetaImage element types and their NumPy dtypes.
MET_TYPES = {"MET_UCHAR": "u1", "MET_CHAR": "i1", "MET_USHORT": "u2", "MET_SHORT": "i2", "MET_UINT": "u4",
             "MET_INT": "i4", "MET_ULONG_LONG": "u8", "MET_LONG_LONG": "i8", "MET_FLOAT": "f4",
             "MET_DOUBLE": "f8"}
_LPS_TO_RAS = np.diag([-1.0, -1.0, 1.0])


def to_ras(data_xyz: np.ndarray, axes_ras: np.ndarray, spacing_xyz, where: str):
    """Permute and flip ``data_xyz`` (index order x, y, z) so that its axes run along +R, +A, +S.

    ``axes_ras``: 3x3, column j the RAS direction of index axis j (any length). Returns the array as
    (z, y, x), C-contiguous, and the spacing per new axis (x, y, z).
    """
    from nibabel.orientations import apply_orientation, axcodes2ornt, io_orientation, ornt_transform

    m = np.asarray(axes_ras, dtype=np.float64)
    if m.shape != (3, 3) or not np.all(np.isfinite(m)) or abs(np.linalg.det(m)) < 1e-12:
        raise ValueError(f"{where}: the axis directions are degenerate ({m.tolist()}); accepted: 3 independent "
                         "direction vectors")
    affine = np.eye(4)
    affine[:3, :3] = m / np.linalg.norm(m, axis=0)
    ornt = io_orientation(affine)
    tr = ornt_transform(ornt, axcodes2ornt("RAS"))
    out = apply_orientation(data_xyz, tr)
    spacing = [0.0, 0.0, 0.0]
    for j, (new_axis, _) in enumerate(tr):
        spacing[int(new_axis)] = float(spacing_xyz[j])
    return np.ascontiguousarray(out.transpose(2, 1, 0)), tuple(spacing)


# ---------------------------------------------------------------- NIfTI


def read_nifti(path: Path):
    """A NIfTI-1/2 file (``.nii`` / ``.nii.gz``): (data (z, y, x) in RAS+, spacing (x, y, z)).

    The voxel-to-world affine (the sform, else the qform) gives the orientation; its column norms the
    spacing. A 4D file with one volume is taken as 3D; more volumes are refused. The scaling
    ``scl_slope``/``scl_inter`` is applied (float32) when the header sets it.
    """
    try:
        import nibabel as nib
    except ImportError:  # a dependency: only missing in a broken install
        raise ValueError(f"{path}: reading NIfTI needs nibabel (pip install nibabel)") from None
    try:
        img = nib.load(str(path))
    except Exception as e:  # ImageFileError, EOFError, gzip errors ...
        raise ValueError(f"{path}: not a readable NIfTI file ({type(e).__name__}: {e})") from None
    shape = img.shape
    if len(shape) == 4 and shape[3] == 1:
        img = img.slicer[..., 0]
    elif len(shape) != 3:
        raise ValueError(f"{path}: a NIfTI volume must be 3D (or 4D with one volume), got shape {shape}")
    slope, inter = img.dataobj.slope, img.dataobj.inter
    scaled = not (slope in (1, None) or np.isnan(slope)) or not (inter in (0, None) or np.isnan(inter))
    data = np.asanyarray(img.dataobj, dtype=np.float32 if scaled else None)
    affine = img.affine
    spacing = np.linalg.norm(affine[:3, :3], axis=0)
    return to_ras(np.asarray(data), affine[:3, :3], spacing, str(path))


# ---------------------------------------------------------------- MetaImage


def _meta_header(path: Path) -> tuple[dict, int]:
    """The ``Key = Value`` lines of a MetaImage header and the byte offset after ``ElementDataFile``."""
    raw = path.read_bytes() if path.suffix.lower() == ".mhd" else path.open("rb").read(1 << 16)
    header, offset = {}, 0
    for line in raw.split(b"\n"):
        offset += len(line) + 1
        text = line.decode("latin-1").strip()
        if not text:
            continue
        if "=" not in text:
            raise ValueError(f"{path}: not a MetaImage header (line {text[:40]!r} has no '=')")
        k, v = (s.strip() for s in text.split("=", 1))
        header[k] = v
        if k == "ElementDataFile":
            return header, offset
    raise ValueError(f"{path}: MetaImage header without ElementDataFile")


def read_metaimage(path: Path):
    """A MetaImage volume (``.mhd`` + data file, or ``.mha`` with the data inline): (data (z, y, x) in RAS+,
    spacing (x, y, z)).

    Reads ``NDims`` 3, ``DimSize``, ``ElementType`` (MET_UCHAR ... MET_DOUBLE), ``ElementSpacing``,
    ``BinaryDataByteOrderMSB``, ``CompressedData`` (zlib), ``HeaderSize`` and ``TransformMatrix`` (the
    directions of the index axes in LPS+, as ITK writes them); one channel only.
    """
    h, offset = _meta_header(path)
    where = str(path)
    try:
        ndims = int(h.get("NDims", "0"))
        dims = [int(v) for v in h["DimSize"].split()]
    except (KeyError, ValueError):
        raise ValueError(f"{where}: MetaImage header needs NDims = 3 and DimSize = X Y Z") from None
    if ndims != 3 or len(dims) != 3 or min(dims) < 1:
        raise ValueError(f"{where}: a MetaImage volume must be 3D (NDims = 3, DimSize = X Y Z), got NDims = "
                         f"{h.get('NDims')}, DimSize = {h.get('DimSize')}")
    etype = h.get("ElementType", "")
    if etype not in MET_TYPES:
        raise ValueError(f"{where}: ElementType {etype!r} is not accepted; accepted: {', '.join(MET_TYPES)}")
    if int(h.get("ElementNumberOfChannels", "1")) != 1:
        raise ValueError(f"{where}: {h['ElementNumberOfChannels']} channels per voxel; accepted: 1 (a scalar volume)")
    msb = (h.get("BinaryDataByteOrderMSB") or h.get("ElementByteOrderMSB") or "False").lower() == "true"
    dtype = np.dtype(MET_TYPES[etype]).newbyteorder(">" if msb else "<")
    spacing = [float(v) for v in (h.get("ElementSpacing") or h.get("ElementSize") or "1 1 1").split()]
    matrix = [float(v) for v in h.get("TransformMatrix", "1 0 0 0 1 0 0 0 1").split()]
    if len(spacing) != 3 or len(matrix) != 9:
        raise ValueError(f"{where}: ElementSpacing needs 3 numbers and TransformMatrix 9")
    data_file = h["ElementDataFile"]
    if data_file.upper() == "LOCAL":
        src, start = path, offset
    elif data_file.upper() == "LIST" or "%" in data_file:
        raise ValueError(f"{where}: ElementDataFile = {data_file}: slice lists are not supported; accepted: "
                         "LOCAL or one data file")
    else:
        src, start = path.parent / data_file, 0
        if not src.is_file():
            raise FileNotFoundError(f"{where}: its data file {str(src)!r} does not exist")
    n = int(np.prod(dims, dtype=np.int64))
    need = n * dtype.itemsize
    compressed = h.get("CompressedData", "False").lower() == "true"
    header_size = int(h.get("HeaderSize", "0"))
    if compressed:
        with open(src, "rb") as f:
            f.seek(start + max(header_size, 0))
            try:
                buf = zlib.decompress(f.read())
            except zlib.error as e:
                raise ValueError(f"{where}: corrupt zlib data ({e})") from None
        if len(buf) != need:
            raise ValueError(f"{where}: size mismatch: DimSize {dims} x {etype} need {need} bytes, the "
                             f"decompressed data has {len(buf)}")
        flat = np.frombuffer(buf, dtype=dtype)
    else:
        size = src.stat().st_size
        start = size - need if header_size == -1 else start + header_size
        if start < 0 or size - start != need:
            raise ValueError(f"{where}: size mismatch: DimSize {dims} x {etype} need {need} bytes, {src.name} "
                             f"has {size - start} after the header")
        flat = np.memmap(src, dtype=dtype, mode="r", offset=start, shape=(n,))
    data_xyz = np.asarray(flat).reshape(dims[::-1]).transpose(2, 1, 0).astype(dtype.newbyteorder("="))
    axes_lps = np.array(matrix).reshape(3, 3).T  # row i of TransformMatrix: the direction of index axis i
    return to_ras(data_xyz, _LPS_TO_RAS @ axes_lps, spacing, where)


# ---------------------------------------------------------------- DICOM


def read_dicom_series(folder: Path):
    """A DICOM series (one folder of single-frame slices of one series): (data (z, y, x) in RAS+, spacing).

    Slices are ordered by their position along the slice normal (``ImagePositionPatient`` projected on
    the cross product of ``ImageOrientationPatient``); spacing from ``PixelSpacing`` and the median
    distance between slices; values scaled by ``RescaleSlope``/``RescaleIntercept`` (Hounsfield units
    for CT). Needs pydicom: ``pip install 'volcone[dicom]'``.
    """
    try:
        import pydicom
    except ImportError:
        raise ValueError(f"{folder}: reading a DICOM series needs pydicom, an optional extra: "
                         "pip install 'volcone[dicom]' (or pip install pydicom)") from None
    slices = []
    for f in sorted(p for p in folder.iterdir() if p.is_file() and not p.name.startswith(".")):
        try:
            ds = pydicom.dcmread(str(f), force=f.suffix.lower() == ".dcm")
        except Exception:  # not a DICOM file (a DICOMDIR index, a text file): skipped
            continue
        if "PixelData" in ds and "ImagePositionPatient" in ds:
            slices.append(ds)
    if not slices:
        raise ValueError(f"{folder}: no DICOM image slices found (files with pixel data and "
                         "ImagePositionPatient); accepted: a folder of one DICOM series")
    series = {str(getattr(s, "SeriesInstanceUID", "")) for s in slices}
    if len(series) > 1:
        raise ValueError(f"{folder}: holds {len(series)} DICOM series; accepted: a folder of one series")
    o = np.array([float(v) for v in slices[0].ImageOrientationPatient])
    row, col = o[:3], o[3:]
    normal = np.cross(row, col)
    slices.sort(key=lambda s: float(np.dot(normal, [float(v) for v in s.ImagePositionPatient])))
    pos = np.array([np.dot(normal, [float(v) for v in s.ImagePositionPatient]) for s in slices])
    dz = float(np.median(np.diff(pos))) if len(slices) > 1 else float(getattr(slices[0], "SliceThickness", 1.0) or 1.0)
    if not dz > 0:
        raise ValueError(f"{folder}: slices share one position (ImagePositionPatient); accepted: one slice per position")
    px = [float(v) for v in getattr(slices[0], "PixelSpacing", [1.0, 1.0])]  # (between rows, between columns)
    shapes = {s.pixel_array.shape for s in slices}
    if len(shapes) != 1 or len(next(iter(shapes))) != 2:
        raise ValueError(f"{folder}: slices of different sizes or multi-frame files {sorted(shapes)}; accepted: "
                         "single-frame slices of one size")
    planes = []
    for s in slices:
        a = s.pixel_array
        slope, inter = float(getattr(s, "RescaleSlope", 1) or 1), float(getattr(s, "RescaleIntercept", 0) or 0)
        planes.append(a.astype(np.float32) * slope + inter if (slope, inter) != (1.0, 0.0) else a)
    vol_zyx = np.stack(planes)  # (slice, row, column) = (z, y, x)
    if vol_zyx.dtype.kind == "f" and np.all(vol_zyx == np.round(vol_zyx)) and np.abs(vol_zyx).max() < 32768:
        vol_zyx = vol_zyx.astype(np.int16)  # CT in integer Hounsfield units
    axes_lps = np.stack([row, col, normal], axis=1)  # columns: index x (along a row), y (down a column), z
    return to_ras(vol_zyx.transpose(2, 1, 0), _LPS_TO_RAS @ axes_lps, (px[1], px[0], dz), str(folder))


__all__ = ["read_nifti", "read_metaimage", "read_dicom_series", "to_ras", "MET_TYPES"]
