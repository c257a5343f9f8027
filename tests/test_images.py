"""EXR/PNG/HDR I/O (through mi.Bitmap) and atomic writes of volcone.images."""
import os

import numpy as np
import pytest

from volcone import images


def _listing(d):
    return sorted(os.listdir(d))


def test_exr_round_trip_is_bit_exact(tmp_path):
    rng = np.random.default_rng(1)
    rgb = (rng.standard_normal((7, 5, 3)) * 1e3).astype(np.float32)
    rgb[0, 0] = [0.0, -0.0, np.float32(1e-40)]  # zero, negative zero, subnormal
    rgb[1, 1] = [np.finfo(np.float32).max, np.finfo(np.float32).tiny, 1.0 + np.finfo(np.float32).eps]
    p = tmp_path / "a.exr"
    images.write_exr(p, rgb)
    back = images.read_exr(p)
    assert back.dtype == np.float32 and back.shape == (7, 5, 3)
    assert np.array_equal(back.view(np.uint32), rgb.view(np.uint32))  # bit-exact, channel order kept
    assert _listing(tmp_path) == ["a.exr"]  # no temp file left


def test_exr_metadata_round_trip_is_lossless(tmp_path):
    meta = {"spp": 4096, "scene": "bonsai", "sigma": 0.1, "seed": np.int64(7), "eps": np.float32(0.5),
            "flags": [1, 2, 3], "nested": {"a": None, "b": True}}
    p = tmp_path / "m.exr"
    images.write_exr(p, np.ones((2, 3, 3), np.float32), meta)
    got = images.read_exr_metadata(p)
    assert got == {"spp": 4096, "scene": "bonsai", "sigma": 0.1, "seed": 7, "eps": 0.5, "flags": [1, 2, 3],
                   "nested": {"a": None, "b": True}}
    images.write_exr(p, np.ones((2, 3, 3), np.float32))
    assert images.read_exr_metadata(p) == {}


def test_exr_accepts_grey_and_rgba_and_reads_mitsuba_files(tmp_path):
    import mitsuba as mi

    if mi.variant() is None:  # conftest normally sets it
        mi.set_variant("scalar_rgb")
    grey = np.arange(6, dtype=np.float32).reshape(2, 3)
    images.write_exr(tmp_path / "g.exr", grey)
    assert np.array_equal(images.read_exr(tmp_path / "g.exr"), np.repeat(grey[..., None], 3, axis=2))
    rgba = np.random.default_rng(2).random((3, 2, 4)).astype(np.float32)
    images.write_exr(tmp_path / "rgba.exr", rgba)
    assert np.array_equal(images.read_exr(tmp_path / "rgba.exr"), rgba[..., :3])
    # A file written by Mitsuba itself (PIZ, its own channel layout) and a Bitmap as input.
    rgb = np.random.default_rng(3).random((4, 6, 3)).astype(np.float32)
    bmp = mi.Bitmap(rgb)
    bmp.write(str(tmp_path / "mi.exr"))
    assert np.array_equal(images.read_exr(tmp_path / "mi.exr"), rgb)
    images.write_exr(tmp_path / "from_bitmap.exr", bmp)
    assert np.array_equal(images.read_exr(tmp_path / "from_bitmap.exr"), rgb)


def test_exr_bad_input_raises_value_error(tmp_path):
    with pytest.raises(ValueError, match=r"shape \(2, 3, 2\)"):
        images.write_exr(tmp_path / "x.exr", np.zeros((2, 3, 2), np.float32))
    with pytest.raises(ValueError, match="metadata"):
        images.write_exr(tmp_path / "x.exr", np.zeros((2, 3, 3), np.float32), {"bad": object()})
    assert _listing(tmp_path) == []
    (tmp_path / "junk.exr").write_bytes(b"not an exr file")
    with pytest.raises(ValueError, match="junk.exr"):
        images.read_exr(tmp_path / "junk.exr")
    with pytest.raises(FileNotFoundError, match="missing.exr"):
        images.read_exr(tmp_path / "missing.exr")


def test_atomic_write_leaves_nothing_when_the_writer_raises(tmp_path):
    target = tmp_path / "out.bin"
    with pytest.raises(RuntimeError, match="boom"):
        with images.atomic_write(target) as tmp:
            assert tmp.parent == tmp_path and tmp.suffix == ".bin"
            tmp.write_bytes(b"partial")
            raise RuntimeError("boom")
    assert _listing(tmp_path) == []
    # An existing file survives a failed rewrite untouched; a successful one replaces it.
    target.write_bytes(b"old")
    with pytest.raises(KeyboardInterrupt):
        with images.atomic_write(target) as tmp:
            tmp.write_bytes(b"new but broken")
            raise KeyboardInterrupt
    assert target.read_bytes() == b"old" and _listing(tmp_path) == ["out.bin"]
    with images.atomic_write(target) as tmp:
        tmp.write_bytes(b"new")
    assert target.read_bytes() == b"new" and _listing(tmp_path) == ["out.bin"]
    umask = os.umask(0)
    os.umask(umask)
    assert (target.stat().st_mode & 0o777) == (0o666 & ~umask)


def test_failing_exr_and_png_writers_leave_nothing(tmp_path, monkeypatch):
    import types

    import mitsuba as mi

    class BrokenBitmap:
        PixelFormat, FileFormat = mi.Bitmap.PixelFormat, mi.Bitmap.FileFormat

        def __init__(self, *a):
            self._props = {}

        def metadata(self):
            return self._props

        def set_srgb_gamma(self, value):
            pass

        def write(self, filename, *a):
            with open(filename, "wb") as f:
                f.write(b"half an EXR")
            raise RuntimeError("disk full")

    monkeypatch.setattr(images, "_bitmap_module", lambda: types.SimpleNamespace(Bitmap=BrokenBitmap))
    with pytest.raises(RuntimeError, match="disk full"):
        images.write_exr(tmp_path / "a.exr", np.zeros((2, 2, 3), np.float32))
    assert _listing(tmp_path) == []
    with pytest.raises(FileNotFoundError, match="does not exist"):
        images.write_png(tmp_path / "nope" / "a.png", np.zeros((2, 2, 3), np.float32))


def test_to_srgb8_matches_the_srgb_oetf():
    # Closed-form sRGB OETF values: 0 -> 0, 1 -> 255, 0.5 -> 1.055 * 0.5^(1/2.4) - 0.055 = 0.735357 -> 188,
    # 0.002 (linear segment) -> 12.92 * 0.002 * 255 = 6.59 -> 7; 0.18 -> 0.461356 -> 118.
    lin = np.array([[[0.0, 1.0, 0.5], [0.002, 0.18, 2.0]]], np.float32)
    assert images.to_srgb8(lin).tolist() == [[[0, 255, 188], [7, 118, 255]]]
    # Negative and NaN -> 0; 0.25 -> 0.537099 -> 137; exposure scales before encoding.
    assert images.to_srgb8(np.array([[[-1.0, np.nan, 0.25]]])).tolist() == [[[0, 0, 137]]]
    assert images.to_srgb8(np.array([[[0.25, 0.25, 0.25]]]), exposure=2.0).tolist() == [[[188, 188, 188]]]


def _png_pixels(path):
    """A PNG's pixels read by Pillow (an independent reader)."""
    from PIL import Image

    with Image.open(path) as im:
        return np.asarray(im.convert("RGB"))


def test_png_round_trip(tmp_path):
    lin = np.random.default_rng(4).random((5, 4, 3)).astype(np.float32)
    images.write_png(tmp_path / "a.png", lin)
    assert np.array_equal(_png_pixels(tmp_path / "a.png"), images.to_srgb8(lin))
    u8 = np.random.default_rng(5).integers(0, 256, (3, 2, 3), dtype=np.uint8)
    images.write_png(tmp_path / "b.png", u8)
    assert np.array_equal(_png_pixels(tmp_path / "b.png"), u8)
    assert _listing(tmp_path) == ["a.png", "b.png"]
    assert np.array_equal(images.read_png8(tmp_path / "b.png"), u8)
    # read_image linearizes 8-bit sRGB: the inverse of the OETF, to 8-bit rounding
    back = images.read_image(tmp_path / "a.png")
    assert back.dtype == np.float32 and np.allclose(back, lin, atol=0.01)


def test_apply_colormap_endpoints():
    import matplotlib

    cm = matplotlib.colormaps["inferno"]
    out = images.apply_colormap(np.array([[0.0, 0.5, 1.0, 7.0]]), 0.0, 1.0)
    assert out.dtype == np.uint8 and out.shape == (1, 4, 3)
    assert np.array_equal(out[0, 0], cm(0.0, bytes=True)[:3]) and np.array_equal(out[0, 3], cm(1.0, bytes=True)[:3])
    assert np.array_equal(out[0, 2], out[0, 3])  # clipped at vmax


def test_hdr_and_pfm_read_as_linear_rgb(tmp_path):
    import mitsuba as mi

    rgb = np.random.default_rng(6).random((3, 4, 3)).astype(np.float32) * 4
    mi.Bitmap(rgb).write(str(tmp_path / "a.hdr"))
    mi.Bitmap(rgb).write(str(tmp_path / "a.pfm"))
    # RGBE: 8-bit mantissas with an exponent shared by the pixel's channels
    assert np.all(np.abs(images.read_image(tmp_path / "a.hdr") - rgb) <= rgb.max(-1, keepdims=True) / 64)
    assert np.array_equal(images.read_image(tmp_path / "a.pfm"), rgb)
    (tmp_path / "junk.png").write_bytes(b"not a png")
    with pytest.raises(ValueError, match=r"junk\.png.*accepted: OpenEXR, PNG"):
        images.read_image(tmp_path / "junk.png")
