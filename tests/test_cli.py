"""The `volcone` command, in-process through volcone.cli.main: doctor, render, compare, scene, and the
exit status 2 with a one-line message (no traceback) for bad input."""
import re

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from volcone.cli import main
from volcone.config import load_config
from volcone.images import read_exr, read_exr_metadata, read_png8, write_exr
from volcone.render import render_config

SMALL_TOML = """\
name = "tiny_engine"
description = "engine block on a 32x32x16 grid, for tests"

[volume]
dataset = "engine"
resample = [32, 32, 16]

[transfer]
kind = "opacity"
values = [0, 60, 67, 83, 90, 160, 170, 255]
alpha  = [0, 0, 0.05, 0.05, 0, 0, 0.99, 0.99]
color  = [0.8, 0.8, 0.8]

[camera]
resolution = [16, 16]

[lighting]
model = "both"

[cone]
split = 3
"""


@pytest.fixture(autouse=True)
def sandbox(tmp_path, monkeypatch):
    """Caches and default outputs (out/...) go to tmp_path, never into the repository."""
    monkeypatch.setenv("VOLCONE_CACHE", str(tmp_path / "cache"))
    monkeypatch.chdir(tmp_path)


@pytest.fixture
def small_config(tmp_path):
    p = tmp_path / "tiny_engine.toml"
    p.write_text(SMALL_TOML)
    return p


def run(capsys, *argv):
    rc = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


# ---------------------------------------------------------------- doctor


def test_doctor(capsys):
    rc, out, err = run(capsys, "doctor")
    assert rc == 0, out + err
    variant = re.search(r"^variant\s+(\S+)$", out, re.M)
    assert variant and variant.group(1) == mi.variant()
    if mi.variant().startswith("llvm"):
        llvm = re.search(r"^LLVM\s+(\S+)$", out, re.M)
        assert llvm and llvm.group(1) == ".".join(str(x) for x in dr.detail.llvm_version())
        assert int(llvm.group(1).split(".")[0]) >= 16  # Dr.Jit 1.5 aborts with older LLVMs
    assert re.search(r"^kernel\s+ok \(117\.99\d\)$", out, re.M)  # sum_i min(i, 3) sqrt(i), i < 16
    assert re.search(r"^status\s+ok$", out, re.M)


def test_doctor_kernel_value():
    """The closed form that doctor's check kernel must print."""
    assert f"{sum(min(i, 3) * i ** 0.5 for i in range(16)):.3f}" == "117.993"


# ---------------------------------------------------------------- render


def test_render_config_writes_exr_and_png(capsys, tmp_path, small_config):
    out_exr = tmp_path / "res" / "tiny.exr"
    rc, out, err = run(capsys, "render", small_config, "--spp", 2, "--seed", 3, "-o", out_exr)
    assert rc == 0, err
    assert out_exr.is_file() and out_exr.with_suffix(".png").is_file()
    assert str(out_exr) in out and "16x16" in out and "spp=2" in out
    img = read_exr(out_exr)
    assert img.shape == (16, 16, 3) and np.all(np.isfinite(img)) and img.max() > 0
    png = read_png8(out_exr.with_suffix(".png"))
    assert png.shape == (16, 16, 3) and png.dtype == np.uint8
    meta = read_exr_metadata(out_exr)
    assert meta["spp"] == 2 and meta["target"] == str(small_config) and meta["seconds"] > 0
    # the same image as rendering the config through the library, same integrator and seed
    ref, _, _ = render_config(load_config(small_config), "gaussian_cone", spp=2, seed=3, warm_runs=0)
    assert np.allclose(img, ref, rtol=1e-5, atol=1e-7)


def test_render_integrator_and_defines(capsys, tmp_path, small_config):
    args = ["render", small_config, "-i", "volpath", "--spp", 2, "--seed", 1, "--res", 8, 6]
    rc, out, err = run(capsys, *args, "-D", "max_depth=2", "-D", "rr_depth=100", "-o", tmp_path / "vp2.exr")
    assert rc == 0, err
    img = read_exr(tmp_path / "vp2.exr")
    assert img.shape == (6, 8, 3) and img.max() > 0
    assert read_exr_metadata(tmp_path / "vp2.exr")["params"] == {"max_depth": 2, "rr_depth": 100}  # integers
    ref, _, _ = render_config(load_config(small_config), "volpath", spp=2, seed=1, resolution=(8, 6),
                              params={"rr_depth": 100}, warm_runs=0)
    assert np.allclose(img, ref, rtol=1e-5, atol=1e-7)
    # the defines reach the integrator: max_depth=1 with hidden emitters sees nothing
    rc, out, err = run(capsys, *args, "-D", "max_depth=1", "-o", tmp_path / "vp1.exr")
    assert rc == 0, err
    assert np.all(read_exr(tmp_path / "vp1.exr") == 0)


@pytest.mark.parametrize("argv,words", [
    (["render", "no_such_config_xyz"], ["no_such_config_xyz", "not found", "known configs", "engine"]),
    (["render", "{cfg}", "-D", "split"], ["-D 'split'", "NAME=VALUE"]),
    (["render", "{tmp}/missing.xml"], ["missing.xml", "does not exist"]),
    (["render", "{tmp}/missing.toml"], ["missing.toml", "not found"]),
    (["scene", "no_such_config_xyz", "{tmp}/sc"], ["no_such_config_xyz", "not found"]),
    (["compare", "{tmp}/a.exr", "{tmp}/b.exr"], ["a.exr", "does not exist"]),
], ids=["unknown-config", "define-without-=", "missing-xml", "missing-toml", "scene-unknown-config",
        "compare-missing"])
def test_bad_input_exits_2_with_message(capsys, tmp_path, small_config, argv, words):
    argv = [a.format(cfg=small_config, tmp=tmp_path) for a in argv]
    before = sorted(p.name for p in tmp_path.rglob("*"))
    rc, out, err = run(capsys, *argv)
    assert rc == 2
    assert err.startswith(f"volcone {argv[0]}: error: ")
    assert err.count("\n") == 1 and "Traceback" not in err
    for w in words:
        assert w in err, (w, err)
    assert sorted(p.name for p in tmp_path.rglob("*")) == before  # nothing written


def test_bad_config_field_exits_2(capsys, tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text(SMALL_TOML.replace("resolution = [16, 16]", "resolution = [16, 16]\nfov = 0.0"))
    rc, out, err = run(capsys, "render", p)
    assert rc == 2 and str(p) in err and "[camera] fov" in err and "Traceback" not in err


@pytest.mark.parametrize("extra", [["-D", "split=5"], ["-D", "no_such_param=1"], ["-i", "no_such_integrator"]],
                         ids=["bad-value", "unknown-param", "unknown-integrator"])
def test_bad_integrator_parameter_exits_2(capsys, tmp_path, small_config, extra):
    rc, out, err = run(capsys, "render", small_config, *extra, "-o", tmp_path / "x.exr")
    assert rc == 2 and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1


# ---------------------------------------------------------------- compare


def test_compare_prints_metrics_and_writes_error_map(capsys, tmp_path):
    ref = np.full((12, 20, 3), 0.5, np.float32)
    test = ref * np.float32(1.1)
    write_exr(tmp_path / "ref.exr", ref)
    write_exr(tmp_path / "test.exr", test)
    rc, out, err = run(capsys, "compare", tmp_path / "test.exr", tmp_path / "ref.exr")
    assert rc == 0, err
    metrics = {m.group(1): float(m.group(2)) for m in re.finditer(r"^(\w+)\s+([-+0-9.eE]+|inf|nan)\b", out, re.M)}
    # A = 1.1 B with B constant: RMSE = 0.1 * 0.5, relative RMSE = 0.1
    assert metrics["rmse"] == pytest.approx(0.05, rel=1e-4)
    assert metrics["rel_rmse"] == pytest.approx(0.1, rel=1e-4)
    assert {"psnr", "ssim", "flip", "ciede2000"} <= set(metrics)
    err_map = tmp_path / "test.error.png"
    assert f"error_map: {err_map}" in out
    png = read_png8(err_map)
    assert png.shape == (12, 20, 3) and png.dtype == np.uint8
    assert np.all(png == png[0, 0])  # a uniform 10 % error gives a uniform map

    custom = tmp_path / "maps" / "err.png"
    custom.parent.mkdir()
    rc, out, err = run(capsys, "compare", tmp_path / "ref.exr", tmp_path / "ref.exr", "--error-map", custom)
    assert rc == 0 and custom.is_file()
    assert re.search(r"^rmse\s+0\b", out, re.M)


def test_compare_shape_mismatch_exits_2(capsys, tmp_path):
    write_exr(tmp_path / "a.exr", np.zeros((4, 4, 3), np.float32))
    write_exr(tmp_path / "b.exr", np.zeros((4, 5, 3), np.float32))
    rc, out, err = run(capsys, "compare", tmp_path / "a.exr", tmp_path / "b.exr")
    assert rc == 2 and "shape" in err and "Traceback" not in err


# ---------------------------------------------------------------- scene


def test_scene_writes_xml_that_renders(capsys, tmp_path, small_config):
    folder = tmp_path / "tiny_scene"
    rc, out, err = run(capsys, "scene", small_config, folder, "--res", 8, 8, "--spp", 2)
    assert rc == 0, err
    xml = folder / "scene.xml"
    assert str(xml) in out
    assert sorted(p.name for p in folder.iterdir()) == ["albedo.vol", "scene.xml", "sigma_t.vol"]
    text = xml.read_text()
    assert '<integrator type="gaussian_cone">' in text and 'type="cone_light"' in text
    assert '<default name="resx" value="8"/>' in text and '<integer name="width" value="$resx"/>' in text

    out_exr = tmp_path / "from_xml.exr"
    rc, out, err = run(capsys, "render", xml, "-o", out_exr)
    assert rc == 0, err
    img = read_exr(out_exr)
    assert img.shape == (8, 8, 3) and np.all(np.isfinite(img)) and img.max() > 0


def test_compare_reads_png_and_prints_json(capsys, tmp_path):
    import json

    from volcone.images import write_png

    ref = np.full((6, 8, 3), 0.5, np.float32)
    write_png(tmp_path / "ref.png", ref)
    write_png(tmp_path / "same.png", ref)
    write_exr(tmp_path / "ref.exr", ref)
    rc, out, err = run(capsys, "compare", tmp_path / "same.png", tmp_path / "ref.png", "--json")
    assert rc == 0, err
    d = json.loads(out)  # one JSON object, nothing else on stdout
    assert d["rmse"] == 0 and d["psnr"] is None  # identical: infinite PSNR, JSON's null
    # a PNG against an EXR: the PNG is linearized (sRGB 8-bit: within 1/255 of the display value)
    rc, out, err = run(capsys, "compare", tmp_path / "same.png", tmp_path / "ref.exr", "--json")
    assert rc == 0, err
    assert 0 < json.loads(out)["rel_rmse"] < 0.01


def test_render_xml_parameters_resolution_and_spp(capsys, tmp_path, small_config):
    folder = tmp_path / "sc"
    rc, out, err = run(capsys, "scene", small_config, folder, "--res", 8, 6, "--spp", 3)
    assert rc == 0, err
    xml = folder / "scene.xml"
    # the scene's own sample count and film unless given
    rc, out, err = run(capsys, "render", xml, "-o", tmp_path / "a.exr")
    assert rc == 0, err
    assert read_exr(tmp_path / "a.exr").shape == (6, 8, 3) and "spp=3" in out
    assert read_exr_metadata(tmp_path / "a.exr")["spp"] == 3
    # --res and --spp applied to the XML; -D sets its $parameters (the same as mi.load_file(path, split=...))
    rc, out, err = run(capsys, "render", xml, "--res", 5, 4, "--spp", 2, "-D", "split=7", "-o", tmp_path / "b.exr")
    assert rc == 0, err
    b = read_exr(tmp_path / "b.exr")
    assert b.shape == (4, 5, 3) and "spp=2" in out
    scene = mi.load_file(str(xml), resx="5", resy="4", split="7")
    want = np.array(mi.render(scene, spp=2, seed=0), np.float32)[..., :3]
    assert np.allclose(b, want, rtol=1e-5, atol=1e-7)
    # an unknown -D name is an error that lists the scene's parameters
    rc, out, err = run(capsys, "render", xml, "-D", "no_such=5", "-o", tmp_path / "c.exr")
    assert rc == 2 and "no_such" in err and "resx=8" in err and "split=3" in err
    assert not (tmp_path / "c.exr").exists()


def test_render_foreign_xml_with_res(capsys, tmp_path, small_config):
    """A scene without volcone's <default>s: --res rewrites its film; its relative files still resolve."""
    folder = tmp_path / "sc"
    assert run(capsys, "scene", small_config, folder, "--res", 8, 8)[0] == 0
    xml = folder / "scene.xml"
    text = xml.read_text()
    for name, v in re.findall(r'<default name="(\w+)" value="([^"]*)"/>', text):
        text = text.replace(f'"${name}"', f'"{v}"')
    assert "$" not in text
    text = "\n".join(line for line in text.splitlines() if "<default " not in line)
    foreign = folder / "foreign.xml"
    foreign.write_text(text)
    out_exr = tmp_path / "f.exr"
    rc, out, err = run(capsys, "render", foreign, "--res", 6, 3, "-o", out_exr)
    assert rc == 0, err
    assert read_exr(out_exr).shape == (3, 6, 3)


def test_render_volume_file_with_the_default_transfer_function(capsys, tmp_path):
    nib = pytest.importorskip("nibabel")
    z, y, x = np.mgrid[:12, :10, :8]
    ball = ((x - 4) ** 2 + (y - 5) ** 2 + (z - 6) ** 2 < 16).astype(np.int16) * 900 - 1000  # CT-like: air -1000
    nib.save(nib.Nifti1Image(np.ascontiguousarray(ball.transpose(2, 1, 0)), np.diag([2.0, 2.0, 2.0, 1.0])),
             str(tmp_path / "scan.nii.gz"))
    rc, out, err = run(capsys, "render", tmp_path / "scan.nii.gz", "--res", 8, "--spp", 1, "-o", tmp_path / "s.exr")
    assert rc == 0, err
    img = read_exr(tmp_path / "s.exr")
    assert img.shape == (8, 8, 3) and np.all(np.isfinite(img)) and img.max() > 0


def test_variant_anywhere_on_the_line(capsys, tmp_path, small_config):
    for argv in (["-m", mi.variant(), "render", small_config], ["render", small_config, "--variant", mi.variant()],
                 ["render", small_config, "-m", mi.variant()]):
        rc, out, err = run(capsys, *argv, "--spp", 1, "--res", 4, "-o", tmp_path / "v.exr")
        assert rc == 0, (argv, err)


def test_reference_with_a_single_batch(capsys, tmp_path, small_config):
    """One batch has no noise estimate: reported as n/a, and the mean is written (it crashed)."""
    rc, out, err = run(capsys, "reference", small_config, "--res", 4, 4, "--spp", 4, "--batch", 4, "--quiet",
                       "-o", tmp_path / "ref.exr")
    assert rc == 0, err
    assert "n/a" in out and (tmp_path / "ref.exr").is_file() and (tmp_path / "ref.png").is_file()


def test_unknown_integrator_lists_the_available_ones(capsys, small_config):
    rc, out, err = run(capsys, "render", small_config, "-i", "nosuch")
    assert rc == 2 and "nosuch" in err and "available integrators" in err
    for name in ("gaussian_cone", "volpath", "path"):
        assert name in err


BAD_ARGS = [
    ["render", "{cfg}", "--res", "-5"], ["render", "{cfg}", "--res", "0", "8"], ["render", "{cfg}", "--res", "1", "2", "3"],
    ["render", "{cfg}", "--res", "99999"], ["render", "{cfg}", "--spp", "0"], ["render", "{cfg}", "--seed", "-1"],
    ["render", "{cfg}", "-s", "3"], ["render", "{cfg}", "-t", "0"], ["render", "{cfg}", "-o", "{tmp}/x.jpg"],
    ["render", "{cfg}", "-D", "=3"], ["render", "{cfg}", "-o", "{tmp}/afile/x.exr"],
    ["--variant", "scalar_rgb", "render", "{cfg}"], ["render", "{cfg}", "--variant", "llvm_ad_mono"],
    ["render", "{cfg}", "-m", "no_such_variant"], ["--variant", "cuda_ad_rgb", "render", "{cfg}"],
    ["orbit", "{cfg}", "--res", "-5"], ["orbit", "{cfg}", "--frames", "0"], ["orbit", "{cfg}", "--spp", "0"],
    ["orbit", "{cfg}", "-o", "{tmp}/x.mp4"],
    ["reference", "{cfg}", "--res", "0"], ["reference", "{cfg}", "--spp", "0"], ["reference", "{cfg}", "--noise", "-1"],
    ["reference", "{cfg}", "--max-time", "0"], ["reference", "{cfg}", "--variant", "scalar_rgb"],
    ["compare", "{tmp}/afile", "{tmp}/afile"], ["compare", "{tmp}/a.exr"],
    ["scene", "{cfg}", "{tmp}/afile"], ["scene", "{cfg}", "{tmp}/sc", "--res", "0"], ["scene", "{cfg}", "{tmp}/sc", "--spp", "0"],
    ["main", "--res", "-5"], ["main", "--res", "8", "9"], ["main", "--spp", "0"], ["main", "--ref-spp", "0"],
    ["evaluate", "--res", "-5"], ["evaluate", "--spp", "0"], ["evaluate", "--downsample", "0"],
    ["bench", "--res", "0"], ["bench", "--ref-noise", "0"], ["bench", "--spp", "0"], ["bench", "--samplers", "no_such"],
    ["bench", "--sweep", "1", "no_such_dataset"], ["bench", "--sweep", "x"], ["bench", "--skies"],
    ["figures", "--res", "abc"], ["figures", "--spp", "-2"],
    ["sweep", "no_such_dataset"], ["sweep", "--res", "0"], ["sweep", "--ref-noise", "0"], ["sweep", "--spp", "0"],
    ["sweep", "--lamps", "--skies"],
    ["doctor", "--no-such-flag"], ["no_such_command"],
]


@pytest.mark.parametrize("argv", BAD_ARGS, ids=[" ".join(a).replace("{", "").replace("}", "") for a in BAD_ARGS])
def test_every_subcommand_refuses_bad_arguments_in_one_line(capsys, tmp_path, small_config, argv):
    """Bad arguments: exit status 2, one line on stderr, no traceback, nothing written."""
    (tmp_path / "afile").write_text("x")
    argv = [a.format(cfg=small_config, tmp=tmp_path) for a in argv]
    before = sorted(p.name for p in tmp_path.rglob("*"))
    rc, out, err = run(capsys, *argv)
    assert rc == 2, (rc, out, err)
    assert "Traceback" not in err + out and err.count("\n") == 1 and "error: " in err, err
    assert sorted(p.name for p in tmp_path.rglob("*")) == before


@pytest.mark.parametrize("argv", [
    pytest.param(["render", "{cfg}", "--seed", "-1"], id="negative-seed"),
    pytest.param(["render", "{cfg}", "-o", "{tmp}/afile/x.exr"], id="output-under-a-file"),
    pytest.param(["scene", "{cfg}", "{tmp}/afile"], id="scene-folder-is-a-file"),
])
def test_cli_errors_are_one_line_not_tracebacks(capsys, tmp_path, small_config, argv):
    (tmp_path / "afile").write_text("x")
    rc, out, err = run(capsys, *[a.format(cfg=small_config, tmp=tmp_path) for a in argv])
    assert rc == 2 and "Traceback" not in err and err.count("\n") == 1, err


def test_python_dash_m_and_the_console_script_agree(tmp_path):
    import shutil
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-m", "volcone", "render", "x", "--res", "-5"], capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 2 and "--res" in r.stderr and "Traceback" not in r.stderr
    script = shutil.which("volcone")
    if script:
        r2 = subprocess.run([script, "render", "x", "--res", "-5"], capture_output=True, text=True, timeout=120)
        assert (r2.returncode, r2.stderr) == (r.returncode, r.stderr)


def test_orbit_writes_a_gif_with_one_frame_per_view(capsys, tmp_path, small_config):
    from PIL import Image

    gif = tmp_path / "o.gif"
    rc, out, err = run(capsys, "orbit", small_config, "--frames", 3, "--res", 6, 4, "--quiet", "-o", gif)
    assert rc == 0, err
    assert "3 frames at 6x4" in out and "frames/s" in out
    assert "'pyramid': 1" in out and "'grid': 1" in out  # built once for all the views
    with Image.open(gif) as im:
        assert im.size == (6, 4) and im.n_frames == 3


def test_orbit_refuses_one_that_passes_into_the_box():
    """An orbit whose circle enters the medium's (non-cubic) box at some views and not at others would
    render those views without the sensor's medium (black): refused, naming the distance."""
    import numpy as np

    from volcone.config import load_config
    from volcone.orbit import orbit
    from volcone.scene import medium_grids

    cfg = load_config("vis_male").replace(volume={"downsample": 8})
    w = np.array(medium_grids(cfg)[2], float)
    hx, hy = 0.5 * w[0], 0.5 * w[1]
    assert abs(hx - hy) > 0.05 * max(hx, hy)  # a box longer along one horizontal axis
    d = 0.5 * (hx + hy) / (0.5 * np.linalg.norm(w))  # inside the box along the shorter axis only
    c = cfg.replace(camera={"azimuth": 0.0, "elevation": 0.0, "distance": float(d), "up": [0.0, 0.0, 1.0]})
    with pytest.raises(ValueError, match=r"orbit: at camera.distance .* into and out of"):
        orbit(c, frames=4, res=4, spp=1, progress=False)
