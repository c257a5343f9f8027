"""Volume loaders, .vol I/O (checked against Mitsuba's own reader), checks and resizing."""
import gzip
import os
import struct

import numpy as np
import pytest

from volcone import volumes as V
from volcone.paths import data_dir


def _ramp(shape, dtype=np.float32):
    """(z, y, x) array whose value encodes its index: 100 z + 10 y + x (distinct, order-revealing)."""
    z, y, x = np.indices(shape)
    return (100 * z + 10 * y + x).astype(dtype)


@pytest.fixture(scope="module")
def engine():
    return V.load_dataset("engine")


@pytest.fixture(scope="module")
def mi():
    """Mitsuba with a variant set (conftest sets llvm_ad_rgb; set one here too when run alone)."""
    import mitsuba

    if mitsuba.variant() is None:
        from volcone.backend import ensure_llvm

        ensure_llvm()
        mitsuba.set_variant("llvm_ad_rgb")
    return mitsuba


# ---------------------------------------------------------------------------------------------- Volume

def test_volume_properties():
    v = V.Volume(np.zeros((4, 3, 2), np.uint8), (0.5, 2.0, 1.5), "t", "test")
    assert v.dims_xyz == (2, 3, 4)
    assert v.world_size_xyz == (1.0, 6.0, 6.0)
    with pytest.raises(ValueError, match="3D"):
        V.Volume(np.zeros((4, 3)), (1, 1, 1))
    with pytest.raises(ValueError, match="spacing"):
        V.Volume(np.zeros((2, 2, 2)), (1, 0, 1))


# ---------------------------------------------------------------------------------------------- raw

@pytest.mark.parametrize("dtype", V.RAW_DTYPES)
@pytest.mark.parametrize("byte_order", ["little", "big"])
def test_raw_roundtrip(tmp_path, dtype, byte_order):
    a = _ramp((3, 4, 5), dtype)
    p = tmp_path / "v.raw"
    p.write_bytes(a.astype(np.dtype(dtype).newbyteorder("<" if byte_order == "little" else ">")).tobytes())
    v = V.load_volume(p, dims=(5, 4, 3), dtype=dtype, byte_order=byte_order, spacing=(1, 2, 3))
    assert v.data.dtype == np.dtype(dtype) and v.data.dtype.isnative
    np.testing.assert_array_equal(v.data, a)
    assert v.dims_xyz == (5, 4, 3) and v.spacing_xyz == (1.0, 2.0, 3.0)
    assert v.name == "v" and v.source == str(p)
    # x fastest: the byte offset of voxel (x, y, z) is x + 5 (y + 4 z)
    flat = np.frombuffer(p.read_bytes(), np.dtype(dtype).newbyteorder("<" if byte_order == "little" else ">"))
    assert v.data[2, 1, 3] == flat[3 + 5 * (1 + 4 * 2)]


def test_raw_gz_roundtrip(tmp_path):
    a = _ramp((6, 2, 7), np.uint16)
    p = tmp_path / "v.raw.gz"
    with gzip.open(p, "wb") as f:
        f.write(a.tobytes())
    v = V.load_volume(p, dims=(7, 2, 6), dtype="uint16")
    np.testing.assert_array_equal(v.data, a)
    assert v.spacing_xyz == (1.0, 1.0, 1.0) and v.name == "v"


@pytest.mark.parametrize("delta", [-1, +1, -24])
@pytest.mark.parametrize("gz", [False, True])
def test_raw_wrong_size(tmp_path, delta, gz):
    expected = 4 * 3 * 2 * 2  # uint16
    payload = bytes(expected + delta)
    p = tmp_path / ("bad.raw.gz" if gz else "bad.raw")
    if gz:
        with gzip.open(p, "wb") as f:
            f.write(payload)
    else:
        p.write_bytes(payload)
    with pytest.raises(ValueError) as e:
        V.load_volume(p, dims=(4, 3, 2), dtype="uint16")
    msg = str(e.value)
    assert str(p) in msg and str(expected) in msg and str(expected + delta) in msg


def test_raw_truncated_gzip_stream(tmp_path):
    src = tmp_path / "ok.raw.gz"
    with gzip.open(src, "wb") as f:
        f.write(np.random.default_rng(0).integers(0, 255, 4096, dtype=np.uint8).tobytes())
    p = tmp_path / "cut.raw.gz"
    p.write_bytes(src.read_bytes()[:-20])
    with pytest.raises(ValueError, match="cut.raw.gz"):
        V.load_volume(p, dims=(16, 16, 16), dtype="uint8")


def test_raw_bad_arguments(tmp_path):
    p = tmp_path / "v.raw"
    p.write_bytes(bytes(8))
    for bad in ("uint7", "int8", "complex64", None):
        with pytest.raises(ValueError, match="accepted: uint8, uint16"):
            V.load_volume(p, dims=(2, 2, 2), dtype=bad)
    with pytest.raises(ValueError, match="dims"):
        V.load_volume(p, dtype="uint8")
    with pytest.raises(ValueError, match="dims"):
        V.load_volume(p, dims=(2, 2), dtype="uint8")
    with pytest.raises(ValueError, match="dims"):
        V.load_volume(p, dims=(2, 2, 0), dtype="uint8")
    with pytest.raises(ValueError, match="byte_order"):
        V.load_volume(p, dims=(2, 2, 2), dtype="uint8", byte_order="middle")
    with pytest.raises(ValueError, match="spacing"):
        V.load_volume(p, dims=(2, 2, 2), dtype="uint8", spacing=(1, -1, 1))


def test_unknown_extension_and_missing_file(tmp_path):
    p = tmp_path / "v.tiff"
    p.write_bytes(bytes(8))
    with pytest.raises(ValueError) as e:
        V.load_volume(p)
    assert "v.tiff" in str(e.value) and ".raw.gz" in str(e.value) and ".nrrd" in str(e.value)
    missing = tmp_path / "nope.raw"
    with pytest.raises(FileNotFoundError, match="nope.raw"):
        V.load_volume(missing, dims=(2, 2, 2), dtype="uint8")


# ---------------------------------------------------------------------------------------------- npy, nrrd

def test_npy(tmp_path):
    a = _ramp((3, 4, 5), np.int16)
    np.save(tmp_path / "a.npy", a)
    v = V.load_volume(tmp_path / "a.npy", spacing=(2, 2, 2))
    np.testing.assert_array_equal(v.data, a)
    assert v.data.dtype == np.int16 and v.spacing_xyz == (2.0, 2.0, 2.0)
    np.save(tmp_path / "b.npy", a[..., None])
    np.testing.assert_array_equal(V.load_volume(tmp_path / "b.npy").data, a)
    np.save(tmp_path / "c.npy", np.stack([a, a], -1))
    with pytest.raises(ValueError, match="c.npy"):
        V.load_volume(tmp_path / "c.npy")
    with pytest.raises(ValueError, match="dims"):
        V.load_volume(tmp_path / "a.npy", dims=(3, 4, 5))  # that is (z, y, x): wrong


def test_nrrd_hand_written_header(tmp_path):
    """A NRRD written byte by byte (independent of pynrrd): axes are listed fastest (x) first."""
    a = _ramp((2, 3, 4), np.uint16)
    header = ("NRRD0004\ntype: uint16\ndimension: 3\nsizes: 4 3 2\nencoding: raw\nendian: big\n"
              "spacings: 0.5 1 2\n\n").encode()
    p = tmp_path / "h.nrrd"
    p.write_bytes(header + a.astype(">u2").tobytes())
    v = V.load_volume(p)
    np.testing.assert_array_equal(v.data, a)
    assert v.data.dtype == np.uint16 and v.data.dtype.isnative
    assert v.spacing_xyz == (0.5, 1.0, 2.0) and v.dims_xyz == (4, 3, 2)


def test_nrrd_pynrrd_space_directions(tmp_path):
    import nrrd

    a = _ramp((5, 3, 4), np.float32)
    p = tmp_path / "s.nrrd"
    dirs = np.array([[0.0, 0.7, 0.0], [0.3, 0.0, 0.0], [0.0, 0.0, -1.25]])  # rotated, one flipped axis
    nrrd.write(str(p), np.ascontiguousarray(a.transpose(2, 1, 0)),  # pynrrd's default (x, y, z) order
               header={"space": "right-anterior-superior", "space directions": dirs})
    v = V.load_volume(p)
    np.testing.assert_array_equal(v.data, a)
    assert v.spacing_xyz == pytest.approx((0.7, 0.3, 1.25))
    assert V.load_volume(p, spacing=(1, 1, 1)).spacing_xyz == (1.0, 1.0, 1.0)


# ---------------------------------------------------------------------------------------------- .vol

def test_vol_roundtrip_and_header(tmp_path):
    rng = np.random.default_rng(1)
    a = rng.random((3, 4, 5, 2), dtype=np.float32)
    p = V.write_vol(tmp_path / "g.vol", a, (-1, 0, 2), (1, 4, 2.5))
    raw = p.read_bytes()
    # header by hand: 'VOL', version 3, encoding 1, xres yres zres, channels, bbox
    assert raw[:4] == b"VOL\x03"
    assert struct.unpack("<5i", raw[4:24]) == (1, 5, 4, 3, 2)
    assert struct.unpack("<6f", raw[24:48]) == (-1, 0, 2, 1, 4, 2.5)
    # x fastest, channels interleaved: voxel (x=4, y=1, z=2), channel 1
    off = 48 + 4 * (((2 * 4 + 1) * 5 + 4) * 2 + 1)
    assert struct.unpack("<f", raw[off:off + 4])[0] == a[2, 1, 4, 1]
    b, lo, hi = V.read_vol(p)
    np.testing.assert_array_equal(b, a)
    assert lo == (-1, 0, 2) and hi == (1, 4, 2.5)
    assert os.listdir(tmp_path) == ["g.vol"]  # no temporary file left behind

    # replaced atomically; a scalar .vol loads as a Volume with spacing = bbox extent / dims
    V.write_vol(p, a[..., 0], (0, 0, 0), (10, 2, 6))
    v = V.load_volume(p)
    np.testing.assert_array_equal(v.data, a[..., 0])
    assert v.spacing_xyz == pytest.approx((2.0, 0.5, 2.0))
    assert os.listdir(tmp_path) == ["g.vol"]
    V.write_vol(p, a)
    with pytest.raises(ValueError, match="1 channel"):
        V.load_volume(p)


def test_vol_rejects_bad_files(tmp_path):
    good = V.write_vol(tmp_path / "ok.vol", np.ones((2, 2, 2), np.float32))
    raw = good.read_bytes()
    cases = {"short.vol": raw[:-4], "long.vol": raw + bytes(4), "magic.vol": b"LOV" + raw[3:],
             "version.vol": raw[:3] + b"\x02" + raw[4:], "enc.vol": raw[:4] + struct.pack("<i", 2) + raw[8:],
             "tiny.vol": raw[:20]}
    for name, content in cases.items():
        (tmp_path / name).write_bytes(content)
        with pytest.raises(ValueError, match=name):
            V.read_vol(tmp_path / name)
    with pytest.raises(ValueError, match="shape"):
        V.write_vol(tmp_path / "x.vol", np.ones((2, 2)))


@pytest.mark.parametrize("channels", [1, 3])
def test_vol_matches_mitsuba(tmp_path, mi, channels):
    rng = np.random.default_rng(channels)
    a = rng.random((3, 5, 7, channels), dtype=np.float32)
    p = V.write_vol(tmp_path / "ours.vol", a)
    g = mi.VolumeGrid(str(p))
    assert list(g.size()) == [7, 5, 3] and g.channel_count() == channels
    mine = np.array(g).reshape(3, 5, 7, channels)
    np.testing.assert_array_equal(mine, a)
    assert g.max() == pytest.approx(float(a.max()))
    # and the other way round: a .vol written by Mitsuba from the same (z, y, x, c) array
    mi.VolumeGrid(a).write(str(tmp_path / "theirs.vol"))
    b, lo, hi = V.read_vol(tmp_path / "theirs.vol")
    np.testing.assert_array_equal(b, a)
    assert (lo, hi) == ((0, 0, 0), (1, 1, 1))


# ---------------------------------------------------------------------------------------------- data sets

def test_load_dataset_engine(engine):
    assert engine.dims_xyz == (256, 256, 128) and engine.data.shape == (128, 256, 256)
    assert engine.spacing_xyz == (1.0, 1.0, 1.0) and engine.data.dtype == np.uint8
    assert engine.name == "engine" and engine.source.endswith(".raw.gz")
    # spot check the x-fastest layout against the file's bytes
    raw = np.frombuffer(gzip.open(engine.source).read(), np.uint8)
    for x, y, z in [(0, 0, 0), (130, 77, 64), (255, 255, 127), (17, 200, 3)]:
        assert engine.data[z, y, x] == raw[x + 256 * (y + 256 * z)]
    assert V.value_range(engine) == (0.0, 255.0)
    n = V.normalized(engine)
    assert n.dtype == np.float32 and 0 <= n.min() and n.max() <= 1
    np.testing.assert_allclose(n[64, 100:110, 128], engine.data[64, 100:110, 128] / 255.0, rtol=1e-6)


def test_load_dataset_vis_male_by_display_name():
    v = V.load_dataset("head (VISIBLE male)")
    assert v.name == "vis_male" and v.dims_xyz == (128, 256, 256)
    assert v.spacing_xyz == pytest.approx((1.57774, 0.995861, 1.00797))
    assert v.world_size_xyz == pytest.approx((128 * 1.57774, 256 * 0.995861, 256 * 1.00797))


def test_dataset_names():
    assert V.dataset_entry("Engine")[0] == "engine"
    assert V.dataset_entry("VIS_MALE")[0] == "vis_male"
    with pytest.raises(ValueError) as e:
        V.dataset_entry("teapot2")
    assert "teapot2" in str(e.value) and "engine" in str(e.value) and "vis_male" in str(e.value)
    with pytest.raises(ValueError, match="known data sets"):
        V.load_dataset("nothing", data_dir())


# ---------------------------------------------------------------------------------------------- checks

def test_check_finite():
    a = np.ones((3, 4, 5), np.float32)
    V.check_finite(a, "clean")
    V.check_finite(np.zeros((2, 2, 2), np.uint16), "ints")
    b = a.copy()
    b[2, 0, 0] = np.inf    # later in memory order
    b[1, 3, 2] = np.nan    # first bad voxel: x=2, y=3, z=1
    with pytest.raises(ValueError) as e:
        V.check_finite(b, "density.vol")
    msg = str(e.value)
    assert "density.vol" in msg and "(2, 3, 1)" in msg and "nan" in msg.lower() and "2 voxel" in msg
    c = a.copy()
    c[0, 1, 4] = -0.25
    with pytest.raises(ValueError, match=r"grid.*\(4, 1, 0\).*-0\.25"):
        V.check_finite(c, "grid")
    d = np.zeros((2, 2, 2, 3), np.float32)
    d[1, 0, 1, 2] = -np.inf
    with pytest.raises(ValueError, match=r"\(1, 0, 1\), channel 2"):
        V.check_finite(d, "albedo")
    with pytest.raises(ValueError, match="-3"):
        V.check_finite(np.full((1, 1, 2), -3, np.int16), "ints")


def test_value_range_and_normalized():
    u16 = V.Volume(np.array([[[100, 2000, 600]]], np.uint16))
    assert V.value_range(u16) == (100.0, 2000.0)
    np.testing.assert_allclose(V.normalized(u16)[0, 0], [0.0, 1.0, 500 / 1900], rtol=1e-6)
    assert V.scalars(u16).dtype == np.float32
    u8 = V.Volume(np.array([[[10, 20]]], np.uint8))
    assert V.value_range(u8) == (0.0, 255.0)
    flat = V.Volume(np.full((1, 1, 3), 7.0, np.float32))
    np.testing.assert_array_equal(V.normalized(flat), 0)


# ---------------------------------------------------------------------------------------------- resizing

def test_downsample_box_and_edge_padding():
    a = np.random.default_rng(2).random((5, 4, 7)).astype(np.float32)  # z=5, y=4, x=7: z and x odd
    v = V.Volume(a, (1.0, 2.0, 0.5), "r")
    d = V.downsample(v, 2)
    assert d.dims_xyz == (4, 2, 3) and d.spacing_xyz == (2.0, 4.0, 1.0) and d.data.dtype == np.float32
    np.testing.assert_allclose(d.data[1, 1, 2], a[2:4, 2:4, 4:6].mean(), rtol=1e-6)
    # last block in x and z: edge copies of x=6 and z=4, i.e. the mean of the real voxels in it
    np.testing.assert_allclose(d.data[2, 0, 3], a[4, 0:2, 6].mean(), rtol=1e-6)
    np.testing.assert_allclose(d.data[0, 0, 3], a[0:2, 0:2, 6].mean(), rtol=1e-6)
    u = V.downsample(V.Volume(np.array([[[1, 2], [3, 4]], [[5, 6], [7, 9]]], np.uint8)), 2)
    assert u.data.dtype == np.uint8 and u.data.item() == 5  # mean 4.625 rounded
    assert V.downsample(V.Volume(u.data), 2, keep_dtype=False).data.dtype == np.float32
    np.testing.assert_array_equal(V.downsample(v, 1).data, a)
    for bad in (0, -2, 1.5, True):
        with pytest.raises(ValueError, match="factor"):
            V.downsample(v, bad)


def test_crop():
    a = _ramp((4, 5, 6))
    v = V.Volume(a, (1, 2, 3), "r")
    c = V.crop(v, (1, 2, 0), (4, 5, 2))
    assert c.dims_xyz == (3, 3, 2) and c.spacing_xyz == v.spacing_xyz
    assert c.data[0, 0, 0] == 21 and c.data[-1, -1, -1] == 100 + 40 + 3
    for lo, hi in [((0, 0, 0), (7, 5, 4)), ((2, 0, 0), (2, 5, 4)), ((-1, 0, 0), (3, 3, 3))]:
        with pytest.raises(ValueError, match="crop"):
            V.crop(v, lo, hi)


def test_resample_to_matches_scipy():
    from scipy.ndimage import map_coordinates

    rng = np.random.default_rng(3)
    a = rng.random((6, 5, 9)).astype(np.float32)
    v = V.Volume(a, (1.0, 0.5, 2.0), "r")
    dims = (4, 11, 3)
    r = V.resample_to(v, dims)
    assert r.dims_xyz == dims and r.data.dtype == np.float32
    assert r.world_size_xyz == pytest.approx(v.world_size_xyz)
    # independent: scipy's trilinear interpolation at the new voxel centres (cell-centred, edge clamped)
    axes = [(np.arange(n) + 0.5) * (o / n) - 0.5 for n, o in zip(dims[::-1], a.shape)]
    zz, yy, xx = np.meshgrid(*axes, indexing="ij")
    ref = map_coordinates(a.astype(np.float64), [zz, yy, xx], order=1, mode="nearest")
    np.testing.assert_allclose(r.data, ref, atol=2e-6)
    np.testing.assert_array_equal(V.resample_to(v, v.dims_xyz).data, a)
    with pytest.raises(ValueError, match="dims_xyz"):
        V.resample_to(v, (4, 0, 3))


def test_resample_linear_field_exact():
    """A field linear in world position is reproduced exactly at interior sample points."""
    spacing = (0.5, 1.0, 2.0)
    z, y, x = np.indices((8, 8, 8)).astype(np.float64)
    def f(px, py, pz):
        return 1.0 + 0.3 * px - 0.2 * py + 0.1 * pz
    a = f((x + 0.5) * spacing[0], (y + 0.5) * spacing[1], (z + 0.5) * spacing[2])
    r = V.resample_to(V.Volume(a.astype(np.float32), spacing), (12, 6, 10), keep_dtype=False)
    s = r.spacing_xyz
    z2, y2, x2 = np.indices(r.data.shape).astype(np.float64)
    want = f((x2 + 0.5) * s[0], (y2 + 0.5) * s[1], (z2 + 0.5) * s[2])
    inner = (slice(1, -1),) * 3
    np.testing.assert_allclose(r.data[inner], want[inner], atol=1e-5)


def test_engine_small_version(engine):
    small = V.resample_to(V.downsample(engine, 2), (64, 64, 32))
    assert small.dims_xyz == (64, 64, 32) and small.data.dtype == np.uint8
    assert small.spacing_xyz == pytest.approx((4.0, 4.0, 4.0))
    assert small.world_size_xyz == pytest.approx(engine.world_size_xyz)
    # box means preserve the average grey level (up to rounding)
    assert abs(float(small.data.mean()) - float(engine.data.mean())) < 1.0


# ---------------------------------------------------------------- medical formats (files written here)


def _xyz(vol):
    """A Volume's data in (x, y, z) index order."""
    return vol.data.transpose(2, 1, 0)


def test_raw_is_memory_mapped(tmp_path):
    a = _ramp((3, 4, 5), np.uint16)
    (tmp_path / "a.raw").write_bytes(a.tobytes())
    vol = V.load_volume(tmp_path / "a.raw", dims=(5, 4, 3), dtype="uint16")
    assert np.array_equal(vol.data, a)
    assert not vol.data.flags.owndata and not vol.data.flags.writeable  # a read-only view of the mapped file
    (tmp_path / "b.raw").write_bytes(a.astype(">u2").tobytes())
    big = V.load_volume(tmp_path / "b.raw", dims=(5, 4, 3), dtype="uint16", byte_order="big")
    assert big.data.dtype == np.uint16 and big.data.dtype.isnative and np.array_equal(big.data, a)


@pytest.mark.parametrize("axes,expect", [
    # columns: the world (RAS) direction of the file's index axes i, j, k, with the voxel sizes
    (np.diag([-2.0, 3.0, 1.5]), lambda d: d[::-1, :, :]),                  # i runs to the left: flipped
    (np.array([[0, 2.0, 0], [0, 0, 3.0], [1.5, 0, 0]]), lambda d: d.transpose(1, 2, 0)),  # i = S, j = R, k = A
])
def test_nifti_spacing_and_orientation(tmp_path, axes, expect):
    nib = pytest.importorskip("nibabel")
    d = _ramp((4, 5, 6), np.int16)  # nibabel's order: (i, j, k)
    affine = np.eye(4)
    affine[:3, :3] = axes
    for name in ("a.nii", "a.nii.gz"):
        nib.save(nib.Nifti1Image(d, affine), str(tmp_path / name))
        vol = V.load_volume(tmp_path / name)
        assert np.array_equal(_xyz(vol), expect(d)) and vol.data.dtype == np.int16
        assert vol.spacing_xyz == pytest.approx((2.0, 3.0, 1.5))
    assert vol.name == "a"


def test_nifti_scaling_and_bad_files(tmp_path):
    nib = pytest.importorskip("nibabel")
    img = nib.Nifti1Image(np.ones((2, 3, 4), np.int16), np.eye(4))
    img.header.set_slope_inter(2.0, -1.0)
    nib.save(img, str(tmp_path / "s.nii"))
    assert np.all(V.load_volume(tmp_path / "s.nii").data == 1.0)  # 2 * 1 - 1
    nib.save(nib.Nifti1Image(np.ones((2, 3, 4, 2), np.int16), np.eye(4)), str(tmp_path / "t.nii"))
    with pytest.raises(ValueError, match=r"t\.nii.*3D"):
        V.load_volume(tmp_path / "t.nii")
    (tmp_path / "junk.nii.gz").write_bytes(b"junk")
    with pytest.raises(ValueError, match=r"junk\.nii\.gz.*NIfTI"):
        V.load_volume(tmp_path / "junk.nii.gz")


def _mha_header(dims, etype="MET_SHORT", spacing=(0.5, 0.7, 2.0), matrix="1 0 0 0 1 0 0 0 1", msb=False,
                compressed=False, data_file="LOCAL"):
    return ("ObjectType = Image\nNDims = 3\n"
            f"BinaryDataByteOrderMSB = {'True' if msb else 'False'}\n"
            f"CompressedData = {'True' if compressed else 'False'}\n"
            f"TransformMatrix = {matrix}\nOffset = 0 0 0\n"
            f"ElementSpacing = {' '.join(map(str, spacing))}\nDimSize = {' '.join(map(str, dims))}\n"
            f"ElementType = {etype}\nElementDataFile = {data_file}\n").encode()


def test_metaimage_inline_separate_and_compressed(tmp_path):
    import zlib

    d = _ramp((3, 4, 5), np.int16)  # (z, y, x)
    # identity TransformMatrix is LPS: x runs to the left and y to the back, both flipped to RAS
    want = d.transpose(2, 1, 0)[::-1, ::-1, :]
    (tmp_path / "a.mha").write_bytes(_mha_header((5, 4, 3)) + d.astype("<i2").tobytes())
    (tmp_path / "b.mhd").write_bytes(_mha_header((5, 4, 3), msb=True, data_file="b.raw"))
    (tmp_path / "b.raw").write_bytes(d.astype(">i2").tobytes())
    (tmp_path / "c.mha").write_bytes(_mha_header((5, 4, 3), compressed=True) + zlib.compress(d.astype("<i2").tobytes()))
    for name in ("a.mha", "b.mhd", "c.mha"):
        vol = V.load_volume(tmp_path / name)
        assert np.array_equal(_xyz(vol), want), name
        assert vol.spacing_xyz == pytest.approx((0.5, 0.7, 2.0)) and vol.data.dtype == np.int16
    # a direction matrix with x pointing right (-L) keeps that axis
    (tmp_path / "r.mha").write_bytes(_mha_header((5, 4, 3), matrix="-1 0 0 0 1 0 0 0 1") + d.astype("<i2").tobytes())
    assert np.array_equal(_xyz(V.load_volume(tmp_path / "r.mha")), d.transpose(2, 1, 0)[:, ::-1, :])


def test_metaimage_refusals(tmp_path):
    d = np.zeros((3, 4, 5), np.int16)
    (tmp_path / "short.mha").write_bytes(_mha_header((5, 4, 3)) + d.tobytes()[:-2])
    with pytest.raises(ValueError, match=r"short\.mha.*size mismatch"):
        V.load_volume(tmp_path / "short.mha")
    (tmp_path / "rgb.mha").write_bytes(_mha_header((5, 4, 3), etype="MET_RGB") + d.tobytes())
    with pytest.raises(ValueError, match=r"rgb\.mha.*MET_RGB.*accepted"):
        V.load_volume(tmp_path / "rgb.mha")
    (tmp_path / "nodata.mhd").write_bytes(_mha_header((5, 4, 3), data_file="gone.raw"))
    with pytest.raises(FileNotFoundError, match="gone.raw"):
        V.load_volume(tmp_path / "nodata.mhd")


def _write_dicom_series(folder, vol_zyx, spacing=(0.8, 0.6), dz=2.5, intercept=-1024):
    pydicom = pytest.importorskip("pydicom")
    from pydicom.dataset import Dataset, FileMetaDataset
    from pydicom.uid import CTImageStorage, ExplicitVRLittleEndian, generate_uid

    folder.mkdir()
    series = generate_uid()
    order = [2, 0, 3, 1] if len(vol_zyx) == 4 else list(range(len(vol_zyx)))  # written out of order
    for n, k in enumerate(order):
        meta = FileMetaDataset()
        meta.MediaStorageSOPClassUID, meta.MediaStorageSOPInstanceUID = CTImageStorage, generate_uid()
        meta.TransferSyntaxUID = ExplicitVRLittleEndian
        ds = Dataset()
        ds.file_meta = meta
        ds.SOPClassUID, ds.SOPInstanceUID, ds.SeriesInstanceUID = CTImageStorage, meta.MediaStorageSOPInstanceUID, series
        ds.Modality = "CT"
        ds.Rows, ds.Columns = vol_zyx.shape[1:]
        ds.SamplesPerPixel, ds.PhotometricInterpretation = 1, "MONOCHROME2"
        ds.BitsAllocated, ds.BitsStored, ds.HighBit, ds.PixelRepresentation = 16, 16, 15, 0
        ds.PixelSpacing = [spacing[0], spacing[1]]  # between rows, between columns
        ds.ImageOrientationPatient = [1, 0, 0, 0, 1, 0]
        ds.ImagePositionPatient = [0, 0, k * dz]
        ds.RescaleSlope, ds.RescaleIntercept = 1, intercept
        ds.PixelData = np.ascontiguousarray(vol_zyx[k], dtype="<u2").tobytes()
        pydicom.dcmwrite(str(folder / f"slice{n}.dcm"), ds, enforce_file_format=True)
    (folder / "notes.txt").write_text("not a DICOM file: skipped")


def test_dicom_series_folder(tmp_path):
    raw = (_ramp((4, 3, 5)) + 1000).astype(np.uint16)  # (slice, row, column)
    _write_dicom_series(tmp_path / "ct", raw)
    vol = V.load_volume(tmp_path / "ct")
    hu = raw.astype(np.int32) - 1024
    # LPS with identity orientation: columns run to the left, rows to the back: both flipped to RAS
    assert np.array_equal(_xyz(vol), hu.transpose(2, 1, 0)[::-1, ::-1, :])
    assert vol.data.dtype == np.int16  # Hounsfield units
    assert vol.spacing_xyz == pytest.approx((0.6, 0.8, 2.5)) and vol.name == "ct"
    assert V.is_volume_path(tmp_path / "ct") and V.is_volume_path("x.nii.gz") and not V.is_volume_path("x.toml")
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match=r"empty.*no DICOM image slices"):
        V.load_volume(tmp_path / "empty")
