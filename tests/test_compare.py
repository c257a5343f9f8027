"""compare_files / format_metrics (volcone.reference.compare) and side_by_side (volcone.reference.figures)."""
import math
import os

import numpy as np
import pytest

from volcone import images
from volcone.reference import compare, figures
from volcone.reference import metrics as M


@pytest.fixture
def pair(tmp_path):
    rng = np.random.default_rng(0)
    ref = (rng.random((12, 16, 3)) * 0.8 + 0.1).astype(np.float32)
    a = np.clip(ref + 0.05 * rng.standard_normal(ref.shape), 0, None).astype(np.float32)
    images.write_exr(tmp_path / "a.exr", a)
    images.write_exr(tmp_path / "ref.exr", ref)
    return tmp_path, a, ref


def test_compare_files_writes_png_and_returns_metrics(pair):
    d, a, ref = pair
    out = d / "err.png"
    res = compare.compare_files(d / "a.exr", d / "ref.exr", out_png=out)
    expected = M.all_metrics(a, ref)
    assert {k: res[k] for k in expected} == expected
    assert "rmse_corrected" not in res and res["ref_stderr"] is None
    assert res["test"] == os.fspath(d / "a.exr") and res["error_map"] == os.fspath(out)
    png = images.read_png8(out)
    assert png.shape == (12, 16, 3) and png.dtype == np.uint8
    # Pixel values: inferno of |a - ref| luminance / mean(ref) on [0, 0.25].
    import matplotlib

    e = (np.abs(a.astype(np.float64) - ref) @ [0.2126, 0.7152, 0.0722]) / ref.astype(np.float64).mean()
    want = matplotlib.colormaps["inferno"](np.clip(e / compare.ERROR_MAP_VMAX, 0, 1), bytes=True)[..., :3]
    assert np.array_equal(png, want)
    assert sorted(os.listdir(d)) == ["a.exr", "err.png", "ref.exr"]
    # No out_png: nothing written.
    res = compare.compare_files(d / "a.exr", d / "ref.exr")
    assert res["error_map"] is None and sorted(os.listdir(d)) == ["a.exr", "err.png", "ref.exr"]


def test_compare_files_picks_up_stderr_sibling(pair):
    d, a, ref = pair
    stderr = np.full(ref.shape, 0.01, np.float32)
    images.write_exr(compare.stderr_sibling(d / "ref.exr"), stderr)
    assert compare.stderr_sibling(d / "ref.exr") == d / "ref.stderr.exr"
    res = compare.compare_files(d / "a.exr", d / "ref.exr")
    assert res["ref_stderr"] == os.fspath(d / "ref.stderr.exr")
    assert res["rmse_corrected"] == pytest.approx(M.noise_corrected_rmse(a, ref, stderr), rel=1e-12)
    assert res["ref_rel_noise"] == pytest.approx(0.01 / ref.astype(np.float64).mean(), rel=1e-6)
    # An explicit path wins over the sibling.
    images.write_exr(d / "other.exr", 2 * stderr)
    res2 = compare.compare_files(d / "a.exr", d / "ref.exr", ref_stderr_path=d / "other.exr")
    assert res2["ref_stderr"] == os.fspath(d / "other.exr") and res2["rmse_corrected"] < res["rmse_corrected"]


def test_compare_files_shape_mismatch(pair):
    d, a, ref = pair
    images.write_exr(d / "small.exr", ref[:6])
    with pytest.raises(ValueError, match=r"small\.exr.*\(6, 16, 3\).*\(12, 16, 3\)"):
        compare.compare_files(d / "small.exr", d / "ref.exr")


def test_format_metrics_table():
    d = {"psnr": math.inf, "rmse": 0.0123456789, "custom": 3, "test": "a.exr", "ref_stderr": None}
    text = compare.format_metrics(d)
    lines = text.splitlines()
    assert lines[0].startswith("rmse") and "0.0123457" in lines[0]
    assert lines[1].startswith("psnr") and "inf" in lines[1] and "dB" in lines[1]
    assert lines[2].split()[:2] == ["custom", "3"]
    assert lines[3:] == ["test: a.exr", "ref_stderr: None"]


@pytest.mark.parametrize("ext", [".png", ".pdf"])
def test_side_by_side_writes_figure(tmp_path, ext):
    rng = np.random.default_rng(1)
    ref = rng.random((20, 30, 3)) + 0.05
    imgs = [ref + 0.01 * rng.standard_normal(ref.shape), ref * 1.1]
    out = tmp_path / f"fig{ext}"
    figures.side_by_side(imgs, ["noisy", "bright"], out, reference=ref, ref_stderr=np.full(ref.shape, 0.005))
    head = out.read_bytes()[:8]
    assert head.startswith(b"\x89PNG") if ext == ".png" else head.startswith(b"%PDF")
    assert os.listdir(tmp_path) == [out.name]


def test_side_by_side_layout_and_errors(tmp_path):
    img = np.full((20, 30, 3), 0.5)
    figures.side_by_side([img], ["one"], tmp_path / "one.png")
    figures.side_by_side([img, img], ["a", "b"], tmp_path / "two.png", reference=img)
    one, two = images.read_png8(tmp_path / "one.png"), images.read_png8(tmp_path / "two.png")
    assert two.shape[0] > 1.5 * one.shape[0] and two.shape[1] > 1.5 * one.shape[1]  # 2 rows, 2 columns
    with pytest.raises(ValueError, match="label"):
        figures.side_by_side([img], ["a", "b"], tmp_path / "x.png")
    with pytest.raises(ValueError, match="must end in"):
        figures.side_by_side([img], ["a"], tmp_path / "x.jpg")
    with pytest.raises(ValueError, match="reference has shape"):
        figures.side_by_side([img], ["a"], tmp_path / "x.png", reference=img[:10])
    assert sorted(os.listdir(tmp_path)) == ["one.png", "two.png"]
