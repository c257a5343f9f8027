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


def _uniform_diff_image(ref, c):
    """ref shifted so that its signed relative difference (luminance / mean(ref)) is c everywhere."""
    return ref + c * float(ref.mean())


def test_symmetric_scale_is_the_geometric_mean_of_the_extreme_percentiles_rounded_up():
    maps = [np.full((4, 4), 0.01), np.full((4, 4), -0.13), np.full((4, 4), 1.0)]
    assert figures.symmetric_scale(maps) == pytest.approx(0.1)  # sqrt(0.01 * 1.0)
    assert figures.symmetric_scale(maps[1:]) == pytest.approx(0.4)  # sqrt(0.13), rounded up
    assert figures.symmetric_scale(maps[:1]) == pytest.approx(0.01)
    mask = np.zeros((4, 4), bool)
    mask[0, 0] = True
    big_off_object = np.full((4, 4), 9.0)
    big_off_object[0, 0] = 0.035
    assert figures.symmetric_scale([big_off_object], mask) == pytest.approx(0.04)  # only the object counts
    assert figures.symmetric_scale([np.zeros((4, 4))]) > 0
    with pytest.raises(ValueError, match="no difference maps"):
        figures.symmetric_scale([])


def test_side_by_side_native_pixels_symmetric_scale_and_noise_panel(tmp_path):
    import matplotlib

    rng = np.random.default_rng(3)
    h, w = 24, 40
    ref = rng.random((h, w, 3)) * 0.5 + 0.25
    good, bad = _uniform_diff_image(ref, 0.1), _uniform_diff_image(ref, -0.3)
    stderr = np.full(ref.shape, 0.05 * float(ref.mean()))  # relative noise 0.05 per pixel
    out = tmp_path / "f.png"
    figures.side_by_side([good, bad, ref], ["good", "bad", "ref"], out, reference=ref, ref_stderr=stderr)
    png = images.read_png8(out)
    col = max(w, figures.MIN_COLUMN_PX)
    pad, (t0, t1) = figures.PAD_PX, figures.TITLE_PX
    assert png.shape == (pad + t0 + h + pad + t1 + h + pad, pad + 3 * (col + pad) + figures.COLORBAR_PX, 3)
    x = [pad + i * (col + pad) + (col - w) // 2 for i in range(3)]
    y0, y1 = pad + t0, pad + t0 + h + pad + t1
    for i, im in enumerate((good, bad, ref)):  # every render pixel exactly once, unscaled
        np.testing.assert_array_equal(png[y0:y0 + h, x[i]:x[i] + w], images.to_srgb8(im))
    # one scale for the figure: sqrt(0.1 * 0.3) -> 0.2; good at +0.1 (half-way to red), bad clipped
    # at -0.2 (full blue), the reference's noise 0.05 on the same scale
    cmap = matplotlib.colormaps[figures.DIFF_CMAP]
    for i, v in enumerate((0.1, -0.3, 0.05)):
        want = np.round(np.asarray(cmap(np.clip((v / 0.2 + 1) / 2, 0, 1))[:3]) * 255)
        got = png[y1 + h // 2, x[i] + w // 2].astype(float)
        assert np.abs(got - want).max() <= 2, (i, got, want)
    # without a stderr the reference's second panel is left white
    figures.side_by_side([good, ref], ["good", "ref"], out, reference=ref)
    png = images.read_png8(out)
    assert (png[y1:y1 + h, x[1]:x[1] + w] == 255).all()
    assert not (png[y1:y1 + h, x[0]:x[0] + w] == 255).all()


def test_side_by_side_error_vmax_fixes_the_scale(tmp_path):
    import matplotlib

    ref = np.full((16, 16, 3), 0.5)
    out = tmp_path / "f.png"
    figures.side_by_side([_uniform_diff_image(ref, 0.1)], ["a"], out, reference=ref, error_vmax=0.4)
    png = images.read_png8(out)
    col, pad, (t0, t1) = figures.MIN_COLUMN_PX, figures.PAD_PX, figures.TITLE_PX
    got = png[pad + t0 + 16 + pad + t1 + 8, pad + (col - 16) // 2 + 8].astype(float)
    want = np.round(np.asarray(matplotlib.colormaps[figures.DIFF_CMAP]((0.1 / 0.4 + 1) / 2)[:3]) * 255)
    assert np.abs(got - want).max() <= 2
    with pytest.raises(ValueError, match="error_vmax"):
        figures.side_by_side([ref], ["a"], out, reference=ref, error_vmax=0.0)
    with pytest.raises(ValueError, match="times"):
        figures.side_by_side([ref], ["a"], out, reference=ref, times=[1.0, 2.0])


def test_panel_titles_method_time_and_error():
    rng = np.random.default_rng(4)
    ref = rng.random((8, 8, 3)) + 0.1
    stderr = np.full(ref.shape, 0.01)
    a = ref * 1.2
    t = figures.panel_titles([a, ref], ["ours", "reference"], ref, stderr, times=[1.234, None])
    want = M.relative_noise_corrected_rmse(a, ref, stderr)
    assert t[0] == f"ours\n1.23 s, rel. RMSE {want:.3f}"
    assert t[1] == f"reference\nits noise {0.01 / ref.mean():.3f}"
    assert figures.panel_titles([a], ["x"], ref)[0] == f"x\nrel. RMSE {M.relative_rmse(a, ref):.3f}"
    assert figures.panel_titles([a], ["x"])[0] == "x\n"
