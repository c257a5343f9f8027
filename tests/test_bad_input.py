"""Bad input at every entry point (issue 6): volume files, configs, XML parameters, scene contents and the
CLI give an error that says what was wrong and what is accepted (not a traceback from inside Dr.Jit), and a
failed or killed run leaves no partial output; a killed reference run resumes.
"""
from __future__ import annotations

import gzip
import json
import os
import re
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from helpers import VOLPATH, exception_chain as chain, render_with
from volcone import volumes as V
from volcone.config import ConfigError, from_dict, load_config


def plugin_error(exc) -> str:
    """The plugin's own ValueError message, also when Mitsuba wrapped it (as the cause, or as text)."""
    for e in chain(exc):
        if isinstance(e, ValueError):
            return str(e)
    for e in chain(exc):
        found = re.findall(r"\w*(?:ValueError|SceneError|ConfigError): (.+)", str(e))
        if found:
            return found[-1]
    return ""


def mitsuba_message(exc) -> str:
    return " ".join(str(e) for e in chain(exc))


# ---------------------------------------------------------------- volume files

TF = {"kind": "opacity", "values": [0, 100, 255], "alpha": [0.0, 0.2, 0.9], "color": [0.8, 0.8, 0.8]}
DIMS = (6, 5, 4)  # x, y, z
NAN_AT = (2, 1, 3)  # x, y, z of the first bad voxel


def _floats_with(bad):
    a = np.linspace(0, 255, np.prod(DIMS), dtype=np.float32).reshape(DIMS[::-1])
    x, y, z = NAN_AT
    a[z, y, x] = bad
    a[3, 4, 5] = bad  # a later one, in memory order
    return a


def _write(path: Path, data: bytes) -> Path:
    path.write_bytes(data)
    return path


def _npy(path, arr):
    np.save(path, arr)
    return path


def _nrrd(path, arr):
    import nrrd

    nrrd.write(str(path), arr, index_order="C")
    return path


# (id, writer(tmp) -> (file, config [volume] extras), words the message must hold)
FILE_CASES = [
    ("raw-truncated", lambda t: (_write(t / "v.raw", bytes(110)), {"dims": list(DIMS), "dtype": "uint8"}),
     ["size mismatch", "120 bytes", "110"]),
    ("raw-too-long", lambda t: (_write(t / "v.raw", bytes(121)), {"dims": list(DIMS), "dtype": "uint8"}),
     ["size mismatch", "120 bytes", "121"]),
    ("raw-mis-sized-dims", lambda t: (_write(t / "v.raw", bytes(120)), {"dims": [6, 5, 5], "dtype": "uint8"}),
     ["size mismatch", "150 bytes", "120"]),
    ("raw-gz-truncated", lambda t: (_write(t / "v.raw.gz", gzip.compress(os.urandom(120))[:40]),
                                    {"dims": list(DIMS), "dtype": "uint8"}), ["truncated gzip", "120 bytes"]),
    ("raw-dtype-float16", lambda t: (_write(t / "v.raw", bytes(240)), {"dims": list(DIMS), "dtype": "float16"}),
     ["float16", "accepted", "uint8", "float32"]),
    ("raw-dtype-unknown", lambda t: (_write(t / "v.raw", bytes(120)), {"dims": list(DIMS), "dtype": "banana"}),
     ["banana", "accepted", "uint16"]),
    ("raw-no-dims", lambda t: (_write(t / "v.raw", bytes(120)), {"dtype": "uint8"}), ["needs dims"]),
    ("raw-zero-dims", lambda t: (_write(t / "v.raw", bytes(120)), {"dims": [0, 5, 4], "dtype": "uint8"}),
     ["dims", "positive integers"]),
    ("raw-float32-nan", lambda t: (_write(t / "v.raw", _floats_with(np.nan).tobytes()),
                                   {"dims": list(DIMS), "dtype": "float32"}), ["NaN", "(2, 1, 3)", "2 voxel"]),
    ("raw-float32-inf", lambda t: (_write(t / "v.raw", _floats_with(np.inf).tobytes()),
                                   {"dims": list(DIMS), "dtype": "float32"}), ["infinite", "(2, 1, 3)"]),
    ("raw-bad-byte-order", lambda t: (_write(t / "v.raw", bytes(240)),
                                      {"dims": list(DIMS), "dtype": "uint16", "byte_order": "middle"}),
     ["byte_order", "'little' or 'big'"]),
    ("npy-nan", lambda t: (_npy(t / "v.npy", _floats_with(np.nan)), {}), ["NaN", "(2, 1, 3)"]),
    ("npy-complex", lambda t: (_npy(t / "v.npy", np.zeros(DIMS[::-1], np.complex64)), {}),
     ["complex64", "accepted", "real"]),
    ("npy-object", lambda t: (_npy(t / "v.npy", np.full(DIMS[::-1], None, object)), {}),
     ["not a readable .npy", "accepted"]),
    ("npy-garbage", lambda t: (_write(t / "v.npy", b"not a numpy file at all"), {}), ["not a readable .npy"]),
    ("npy-truncated", lambda t: (_write(t / "v.npy", _npy(t / "x.npy", _floats_with(0)).read_bytes()[:-9]), {}),
     ["not a readable .npy"]),
    ("npy-2d", lambda t: (_npy(t / "v.npy", np.zeros((4, 5), np.float32)), {}), ["(z, y, x)", "(4, 5)"]),
    ("npy-dims-mismatch", lambda t: (_npy(t / "v.npy", np.zeros(DIMS[::-1], np.float32)), {"dims": [4, 5, 6]}),
     ["6x5x4", "expected"]),
    ("nrrd-garbage", lambda t: (_write(t / "v.nrrd", b"NRRD0004\ntype: banana\n\n\x00\x01"), {}),
     ["not a readable NRRD"]),
    ("nrrd-nan", lambda t: (_nrrd(t / "v.nrrd", _floats_with(np.nan)), {}), ["NaN", "(2, 1, 3)"]),
    ("vol-truncated", lambda t: (_write(t / "v.vol", V.write_vol(t / "x.vol", np.ones(DIMS[::-1], np.float32))
                                        .read_bytes()[:-7]), {}), ["size mismatch"]),
    ("vol-nan", lambda t: (V.write_vol(t / "v.vol", _floats_with(np.nan)), {}), ["NaN", "(2, 1, 3)"]),
    ("unknown-extension", lambda t: (_write(t / "v.tif", bytes(120)), {}), ["unknown volume file extension", ".raw"]),
    ("missing-file", lambda t: (t / "nope.raw", {"dims": list(DIMS), "dtype": "uint8"}), ["not found"]),
]


def _file_config(tmp_path, path, extra):
    toml = tmp_path / "vol.toml"
    table = {"file": str(path), **extra}
    vol = "\n".join(f"{k} = {json.dumps(v)}" for k, v in table.items())
    tf = "\n".join(f"{k} = {json.dumps(v)}" for k, v in TF.items())
    toml.write_text(f"[volume]\n{vol}\n\n[transfer]\n{tf}\n\n[camera]\nresolution = [4, 4]\n")
    return toml


@pytest.mark.parametrize("case,writer,words", FILE_CASES, ids=[c[0] for c in FILE_CASES])
def test_bad_volume_files_name_the_file_and_what_is_accepted(tmp_path, case, writer, words):
    """Through a config (the user's entry point): a ValueError naming the file; nothing reaches Mitsuba."""
    from volcone.scene import scene_dict

    path, extra = writer(tmp_path)
    toml = _file_config(tmp_path, path, extra)
    with pytest.raises((ValueError, FileNotFoundError)) as e:
        scene_dict(load_config(toml), integrator=None)
    msg = str(e.value)
    assert path.name in msg or (str(toml) in msg and "[volume]" in msg), msg  # the data file, or the config
    for w in words:
        assert w in msg, (w, msg)


def test_negative_raw_values_are_data_not_errors(tmp_path):
    """int16 CT data (Hounsfield units) is negative: loaded as is, mapped by the transfer function."""
    a = np.arange(-60, 60, dtype=np.int16).reshape(DIMS[::-1])
    p = _write(tmp_path / "ct.raw", a.tobytes())
    vol = V.load_volume(p, dims=DIMS, dtype="int16")
    np.testing.assert_array_equal(vol.data, a)
    from volcone.transfer import TransferFunction

    tf = TransferFunction.from_dict({"values": [-60, 0, 60], "extinction": [0, 1, 2], "color": [1, 1, 1]})
    sig, _ = tf.apply(vol)
    assert sig.min() == 0 and sig.max() == pytest.approx(1 + 59 / 60, rel=1e-6)


def test_transfer_function_refuses_non_finite_scalars_naming_the_voxel():
    from volcone.transfer import TransferFunction

    tf = TransferFunction.from_dict(TF)
    with pytest.raises(ValueError, match=r"infinite.*\(x, y, z\) = \(2, 1, 3\)"):
        tf.apply(_floats_with(np.inf))
    with pytest.raises(ValueError, match=r"complex"):
        tf.apply(np.zeros((2, 2, 2), np.complex64))


def test_unknown_data_set_lists_the_known_ones():
    from volcone.scene import scene_dict

    cfg = load_config("engine").replace(volume={"dataset": "no_such_volume"})
    with pytest.raises(ValueError) as e:
        scene_dict(cfg, integrator=None)
    msg = str(e.value)
    assert "unknown data set 'no_such_volume'" in msg and "engine (Engine)" in msg and "vis_male" in msg


# ---------------------------------------------------------------- configs

ENGINE = '[volume]\ndataset = "engine"\n'
CONFIG_CASES = [  # (TOML text, what the message must say after the file name)
    (ENGINE + "[camera]\nfov = nan", "[camera] fov: expected a finite number, got nan"),
    (ENGINE + "[camera]\nresolution = [16.5, 16]", "[camera] resolution: expected [width, height], integers"),
    (ENGINE + "[camera]\nzoom = 2", "unknown key(s) ['zoom'] in [camera]; accepted"),
    (ENGINE + "[lighting]\nao_half_angle = 90.0",
     "[lighting] ao_half_angle: 90.0 is outside the accepted range (0, 90)"),
    (ENGINE + "[lighting]\nsun_half_angle = -1.0", "[lighting] sun_half_angle: -1.0 is outside the accepted range"),
    (ENGINE + '[lighting]\nmodel = "sun"', "[lighting] model: 'sun'; accepted: ['ao', 'shadow', 'both']"),
    (ENGINE + "[lighting]\nsun_direction = [0, 0, 0]", "[lighting] sun_direction: must not be the zero vector"),
    (ENGINE + "[reference]\nmax_spp = 0", "[reference] max_spp: 0 is outside the accepted range"),
    ("[volume]\ndataset = 3", "[volume] dataset: expected a non-empty string"),
    ('[volume]\nfile = ["a.raw"]', "[volume] file: expected a non-empty string"),
    ("[volume]\n", "[volume] needs exactly one of 'dataset'"),
    (ENGINE + 'byte_order = "middle"', "[volume] byte_order: 'middle'; accepted: 'little' or 'big'"),
    (ENGINE + "resample = [0, 16, 16]", "[volume] resample: 0 is outside the accepted range"),
    (ENGINE + "spacing = [1, 1, inf]", "[volume] spacing: expected 3 finite positive numbers"),
    (ENGINE + "downsample = 0", "[volume] downsample: 0 is outside the accepted range"),
    ("name = ", "not valid TOML"),
]


@pytest.mark.parametrize("toml,words", CONFIG_CASES, ids=[c[1][:40] for c in CONFIG_CASES])
def test_bad_config_fields_name_the_file_and_field(tmp_path, toml, words):
    p = tmp_path / "bad.toml"
    p.write_text(toml + "\n")
    with pytest.raises(ConfigError) as e:
        load_config(p)
    assert str(p) in str(e.value) and words in str(e.value), str(e.value)


@pytest.mark.parametrize("transfer,words", [
    ({"alpha": [0.0, 0.2, 1.5]}, ["[transfer]", "'alpha'", "[0, 1]"]),
    ({"values": [0, 100, 100]}, ["[transfer]", "'values'", "strictly increasing"]),
    ({"color": [0.8, 0.8, 1.2]}, ["[transfer]", "'color'", "[0, 1]"]),
    ({"kind": "extinction", "alpha": None, "extinction": [0.0, 1e300, 1e300]}, ["density_scale", "float32"]),
    ({"density_scale": 1e300}, ["density_scale", "overflows float32"]),
    ({"kind": "density"}, ["'kind'", "accepted: opacity, extinction"]),
], ids=["alpha>1", "values-not-increasing", "color>1", "extinction-overflows", "density-scale-overflows",
        "unknown-kind"])
def test_bad_transfer_functions_name_the_field(transfer, words):
    from volcone.scene import scene_dict

    tf = {**TF, **transfer}
    cfg = from_dict({"volume": {"dataset": "engine", "resample": [4, 4, 2]},
                     "transfer": {k: v for k, v in tf.items() if v is not None}}, "tf.toml")
    with pytest.raises(ValueError) as e:
        scene_dict(cfg, integrator=None)
    assert str(e.value).startswith("tf.toml: [transfer]"), str(e.value)
    for w in words:
        assert w in str(e.value), (w, str(e.value))


def test_caller_grids_are_checked_by_scene_dict():
    from volcone.scene import scene_dict

    cfg = load_config("engine")
    sig = np.ones((2, 3, 4), np.float32)
    with pytest.raises(ValueError, match=r"albedo must have shape \(2, 3, 4, 3\)"):
        scene_dict(cfg, grids=(sig, np.ones((2, 3, 4), np.float32), (1, 1, 1)))
    with pytest.raises(ValueError, match=r"albedo must lie in \[0, 1\].*\(x, y, z\) = \(3, 0, 1\), channel 2"):
        alb = np.ones(sig.shape + (3,), np.float32)
        alb[1, 0, 3, 2] = 1.5
        scene_dict(cfg, grids=(sig, alb, (1, 1, 1)))
    with pytest.raises(ValueError, match=r"world size"):
        scene_dict(cfg, grids=(sig, np.ones(sig.shape + (3,), np.float32), (1, 0, 1)))


# ---------------------------------------------------------------- XML parameters


def _load_xml(tag, plugin, params):
    import mitsuba as mi

    return mi.load_string(f'<{tag} version="3.0.0" type="{plugin}">{params}</{tag}>')


XML_CASES = [
    ("integrator", "gaussian_cone", '<integer name="split" value="5"/>', ["split=5", "accepted", "[0, 1, 3, 7]"]),
    ("integrator", "gaussian_cone", '<string name="split" value="3"/>', ["split='3'", "accepted"]),
    ("integrator", "gaussian_cone", '<float name="split" value="3.5"/>', ["split=3.5", "accepted"]),
    ("integrator", "gaussian_cone", '<integer name="shadow_split" value="2"/>', ["shadow_split=2", "accepted"]),
    ("integrator", "gaussian_cone", '<integer name="sky_sub_cones" value="2"/>',
     ["sky_sub_cones=2", "accepted", "[1, 3]"]),
    ("integrator", "gaussian_cone", '<string name="preset" value="fast"/>', ["preset='fast'", "accepted", "paper"]),
    ("integrator", "gaussian_cone", '<float name="step_size" value="0"/>', ["step_size=0", "accepted"]),
    ("integrator", "gaussian_cone", '<float name="step_size" value="1e30"/>', ["step_size", "accepted"]),
    ("integrator", "gaussian_cone", '<float name="termination" value="1.5"/>', ["termination=1.5", "accepted"]),
    ("integrator", "gaussian_cone", '<integer name="pyramid_resolution" value="1"/>', ["pyramid_resolution=1",
                                                                                        "accepted"]),
    ("integrator", "gaussian_cone", '<integer name="sphere_cones" value="100"/>', ["sphere_cones=100", "[2, 64]"]),
    ("integrator", "gaussian_cone", '<float name="near_field" value="-1"/>', ["near_field=-1", "accepted"]),
    ("integrator", "gaussian_cone", '<float name="initial_step" value="-1"/>', ["initial_step=-1", "accepted"]),
    ("integrator", "gaussian_cone", '<float name="shadow_min_angle" value="90"/>', ["shadow_min_angle=90",
                                                                                      "accepted"]),
    ("integrator", "gaussian_cone", '<string name="shading" value="x"/>', ["shading='x'", "accepted", "steps"]),
    ("integrator", "gaussian_cone", '<float name="occlusion_distance" value="nan"/>', ["occlusion_distance=nan"]),
    pytest.param("integrator", "gaussian_cone", '<float name="occlusion_distance" value="inf"/>',
                 ["occlusion_distance", "accepted"]),
    pytest.param("integrator", "gaussian_cone", '<float name="shadow_distance" value="inf"/>',
                 ["shadow_distance", "accepted"]),
    ("phase", "cone_phase", "", ["half_angle", "required"]),
    ("phase", "cone_phase", '<float name="half_angle" value="0"/>', ["half_angle", "(0, 90)"]),
    ("phase", "cone_phase", '<float name="half_angle" value="90"/>', ["half_angle", "(0, 90)"]),
    ("phase", "cone_phase", '<float name="half_angle" value="-5"/>', ["half_angle", "(0, 90)"]),
    ("phase", "cone_phase", '<float name="half_angle" value="nan"/>', ["half_angle"]),
    ("phase", "cone_phase", '<string name="half_angle" value="x"/>', ["half_angle", "number of degrees"]),
    pytest.param("phase", "cone_phase", '<float name="half_angle" value="1e-6"/>', ["half_angle"]),
    ("emitter", "cone_light", "", ["half_angle", "required"]),
    ("emitter", "cone_light", '<float name="half_angle" value="90"/>', ["half_angle", "[0, 90)"]),
    ("emitter", "cone_light", '<float name="half_angle" value="-1"/>', ["half_angle", "[0, 90)"]),
    ("emitter", "cone_light", '<float name="half_angle" value="2"/><vector name="direction" x="0" y="0" z="0"/>',
     ["direction", "nonzero"]),
    ("emitter", "cone_light", '<float name="half_angle" value="2"/><vector name="direction" x="nan" y="0" z="1"/>',
     ["direction", "finite"]),
    ("emitter", "cone_light", '<float name="half_angle" value="2"/><texture type="checkerboard" name="irradiance"/>',
     ["irradiance", "constant"]),
    pytest.param("emitter", "cone_light", '<float name="half_angle" value="2"/><rgb name="irradiance" value="-1"/>',
                 ["irradiance"]),
    pytest.param("emitter", "cone_light", '<float name="half_angle" value="2"/><float name="irradiance" value="inf"/>',
                 ["irradiance"]),
]


@pytest.mark.parametrize("tag,plugin,params,words", XML_CASES)
def test_bad_xml_parameters_name_plugin_parameter_and_range(tag, plugin, params, words):
    with pytest.raises(Exception) as e:
        _load_xml(tag, plugin, params)
    msg = plugin_error(e.value)
    assert msg.startswith(plugin), mitsuba_message(e.value)[-600:]
    for w in words:
        assert w in msg, (w, msg)


def test_unknown_xml_parameter_is_named_by_mitsuba():
    with pytest.raises(RuntimeError, match=r'(?s)unreferenced property.*gaussian_cone.*"no_such"'):
        _load_xml("integrator", "gaussian_cone", '<float name="no_such" value="1"/>')


# ---------------------------------------------------------------- scene contents


def _scene(**changes):
    """A small homogeneous cube under a constant sky (cone_phase); ``changes`` replace or add top-level
    entries (None removes one); ``box`` merges into the cube, ``interior`` into its medium."""
    import mitsuba as mi

    T = mi.ScalarTransform4d
    d = {"type": "scene",
         "sensor": {"type": "perspective", "fov": 40, "to_world": T().look_at(origin=[0, -1, 4], target=[0, 0, 0],
                                                                               up=[0, 1, 0]),
                    "film": {"type": "hdrfilm", "width": 4, "height": 4, "rfilter": {"type": "box"}}},
         "box": {"type": "cube", "bsdf": {"type": "null"},
                 "interior": {"type": "homogeneous", "sigma_t": 1.0, "albedo": 0.8,
                              "phase": {"type": "cone_phase", "half_angle": 20.0}}},
         "sky": {"type": "constant", "radiance": 1.0}}
    d["box"].update(changes.pop("box", {}))
    d["box"]["interior"].update(changes.pop("interior", {}))
    if changes.pop("no_medium", False):
        d["box"].pop("interior")
    for k, v in changes.items():
        if v is None:
            d.pop(k, None)
        else:
            d[k] = v
    return mi.load_dict(d)


GC = {"type": "gaussian_cone", "hide_emitters": True}


UNSUPPORTED = [
    ("projector", lambda: _scene(lamp={"type": "projector", "irradiance": 1.0}),
     ["emitter plugin 'Projector'", "supported: constant", "point, spot"]),
    ("area-light", lambda: _scene(box={"emitter": {"type": "area"}}), ["emitter plugin 'area'", "supported"]),
    ("diffuse-bsdf", lambda: _scene(box={"bsdf": {"type": "diffuse"}}), ["BSDF", "only `null`"]),
    ("two-media", lambda: _scene(box2={"type": "sphere", "center": [3, 0, 0], "bsdf": {"type": "null"},
                                       "interior": {"type": "homogeneous", "sigma_t": 1.0}}),
     ["2 shapes with media", "exactly one"]),
    ("no-medium", lambda: _scene(no_medium=True), ["no shape with an interior medium"]),
    ("two-cone-lobes", lambda: _scene(interior={"phase": {
        "type": "blendphase", "weight": 0.5, "phase_0": {"type": "cone_phase", "half_angle": 10.0},
        "phase_1": {"type": "cone_phase", "half_angle": 30.0}}}), ["2 cone_phase lobes", "at most one"]),
    ("grid-not-on-box", lambda: _scene(interior={"type": "heterogeneous", "sigma_t": {
        "type": "gridvolume", "to_world": __import__("mitsuba").ScalarTransform4d(),  # [0, 1]^3; the box: [-1, 1]^3
        "grid": __import__("mitsuba").VolumeGrid(np.random.default_rng(0).random((4, 4, 4, 1)).astype(np.float32))}}),
     ["does not map onto its shape's bounding box", "to_world"]),
    ("rotated-grid", lambda: _rotated_grid_scene(30.0),
     ["does not map onto its shape's bounding box", "axis-aligned", "rotated or sheared grid is not supported"]),
]


def _rotated_grid_scene(deg):
    """The cube and its grid both turned about z: the medium is consistent, but not along the world axes."""
    import mitsuba as mi

    T = mi.ScalarTransform4d
    grid = mi.VolumeGrid(np.random.default_rng(0).random((4, 4, 4, 1)).astype(np.float32))
    turn = T().rotate([0, 0, 1], deg)
    return _scene(box={"to_world": turn}, interior={"type": "heterogeneous", "sigma_t": {
        "type": "gridvolume", "grid": grid, "to_world": turn @ T().translate([-1, -1, -1]) @ T().scale(2)}})


@pytest.mark.parametrize("case,build,words", UNSUPPORTED, ids=[c[0] for c in UNSUPPORTED])
def test_unsupported_scene_contents_are_refused_by_name(case, build, words):
    scene = build()
    with pytest.raises(Exception) as e:
        render_with(GC, scene, seed=1)
    msg = plugin_error(e.value)
    assert msg.startswith("gaussian_cone:"), mitsuba_message(e.value)[-600:]
    for w in words:
        assert w in msg, (w, msg)


@pytest.mark.parametrize("integrator", ["cone_mc", "voxel_cone", "sat", "slice_dos"])
def test_the_peers_refuse_a_light_at_a_point_by_name(integrator):
    """gaussian_cone traces cones toward ``point`` and ``spot`` lights; the peer methods do not, and say so."""
    scene = _scene(lamp={"type": "point", "position": [0, 0, 5]})
    with pytest.raises(Exception) as e:
        render_with({"type": integrator}, scene, seed=1)
    msg = plugin_error(e.value)
    for w in (f"{integrator}:", "emitter plugin 'point'", "lights at a point: gaussian_cone"):
        assert w in msg, (w, msg)


@pytest.mark.parametrize("sky", [
    pytest.param({"type": "constant", "radiance": 1.0}, id="constant"),
    pytest.param({"type": "envmap", "bitmap": "ones"}, id="envmap"),
])
def test_isotropic_phase_under_an_environment_is_supported(sky):
    """Supported contents render (this crashed with numpy 'fp and xp are not of the same length' while the
    isotropic plugin's width-1 value was taken as its whole angular profile)."""
    import mitsuba as mi

    if sky.get("bitmap") == "ones":
        sky = {"type": "envmap", "bitmap": mi.Bitmap(np.ones((4, 8, 3), np.float32))}
    scene = _scene(sky=sky, interior={"phase": {"type": "isotropic"}})
    img = render_with(GC, scene, spp=16, seed=1)
    assert np.all(np.isfinite(img)) and 0 < img.mean() <= 0.8


def test_sphere_shaped_medium_is_refused_or_rendered_like_volpath():
    """gaussian_cone works on the shape's bounding box; a sphere is not its box."""
    scene = _scene(box={"type": "sphere"})
    try:
        img = render_with(GC, scene, spp=16, seed=1)
    except Exception as e:  # noqa: BLE001
        assert plugin_error(e).startswith("gaussian_cone:"), mitsuba_message(e)[-600:]
        return
    ref = render_with(VOLPATH, scene, spp=256, seed=1)
    assert abs(img.mean() / ref.mean() - 1) < 0.35, (img.mean(), ref.mean())


# ---------------------------------------------------------------- CLI

SMALL_TOML = """\
name = "tiny"
[volume]
dataset = "engine"
resample = [16, 16, 8]
[transfer]
kind = "opacity"
values = [0, 60, 255]
alpha = [0, 0, 0.9]
color = [0.8, 0.8, 0.8]
[camera]
resolution = [8, 8]
[lighting]
model = "ao"
"""


@pytest.fixture
def sandbox(tmp_path, monkeypatch):
    """Caches and default outputs go to tmp_path; returns a small config there."""
    monkeypatch.setenv("VOLCONE_CACHE", str(tmp_path / "cache"))
    monkeypatch.chdir(tmp_path)
    (tmp_path / "tiny.toml").write_text(SMALL_TOML)
    (tmp_path / "bad.xml").write_text('<scene version="3.0.0"><shape type="cube"')
    (tmp_path / "missing_vol.xml").write_text(
        '<scene version="3.0.0"><shape type="cube"><bsdf type="null"/><medium type="heterogeneous" '
        'name="interior"><volume type="gridvolume" name="sigma_t"><string name="filename" value="nope.vol"/>'
        '</volume></medium></shape></scene>')
    (tmp_path / "point.xml").write_text(
        '<scene version="3.0.0"><shape type="cube"><bsdf type="null"/><medium type="homogeneous" name="interior"/>'
        '</shape><emitter type="point"><point name="position" x="0" y="0" z="5"/></emitter>'
        '<sensor type="perspective"><film type="hdrfilm"><integer name="width" value="4"/>'
        '<integer name="height" value="4"/></film></sensor></scene>')
    (tmp_path / "unknown_data.toml").write_text(SMALL_TOML.replace('"engine"', '"no_such_volume"'))
    (tmp_path / "truncated.toml").write_text(SMALL_TOML.replace('dataset = "engine"', 'file = "t.raw"\n'
                                                                'dims = [6, 5, 4]\ndtype = "uint8"'))
    (tmp_path / "t.raw").write_bytes(bytes(100))
    (tmp_path / "notexr.exr").write_text("hello")
    (tmp_path / "afile").write_text("x")
    return tmp_path


def run_cli(capsys, *argv):
    from volcone.cli import main

    rc = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


def _files(folder):
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*") if "cache" not in p.parts)


CLI_CASES = [
    (["render", "tiny.toml", "-D", "split=5"], ["split=5", "accepted"]),
    (["render", "tiny.toml", "-D", "occlusion_distance=nan"], ["occlusion_distance=nan"]),
    (["render", "tiny.toml", "-i", "no_such_integrator"], ["no_such_integrator", "not found"]),
    (["render", "tiny.toml", "--spp", "-1"], ["--spp", "-1", ">= 1"]),
    (["render", "bad.xml"], ["bad.xml", "line 1"]),
    (["render", "missing_vol.xml"], ["nope.vol", "does not exist"]),
    (["render", "point.xml", "-i", "cone_mc"], ["emitter plugin 'point'", "supported"]),
    (["render", "unknown_data.toml"], ["unknown data set 'no_such_volume'", "known data sets"]),
    (["render", "truncated.toml"], ["t.raw", "size mismatch", "120 bytes"]),
    (["compare", "notexr.exr", "notexr.exr"], ["notexr.exr", "OpenEXR"]),
    (["reference", "no_such_config"], ["no_such_config", "known configs"]),
    (["reference", "unknown_data.toml", "--spp", "8"], ["unknown data set"]),
    (["--variant", "no_such_variant", "render", "tiny.toml"], ["no_such_variant", "llvm_ad_rgb"]),
    pytest.param(["render", "tiny.toml", "-D", "occlusion_distance=inf"], ["occlusion_distance"]),
    pytest.param(["render", "tiny.toml", "-D", "no_such=1"], ["no_such"]),
    pytest.param(["render", "tiny.toml", "--res", "0", "8"], ["--res"]),
]


@pytest.mark.parametrize("argv,words", CLI_CASES)
def test_cli_bad_input_exits_2_with_one_line_and_writes_nothing(capsys, sandbox, argv, words):
    before = _files(sandbox)
    rc, out, err = run_cli(capsys, *argv, *(["-o", "x.exr"] if argv[0] == "render" or "render" in argv else []))
    cmd = next(a for a in argv if not a.startswith("-") and a != "no_such_variant")
    assert rc == 2, (rc, err)
    assert err.startswith(f"volcone {cmd}: error: ") and err.count("\n") == 1 and "Traceback" not in err, err
    for w in words:
        assert w in err, (w, err)
    assert _files(sandbox) == before  # no partial output (no x.exr, no x.png, no temporary file)


@pytest.mark.parametrize("argv", [
    pytest.param(["render", "tiny.toml", "--seed", "-1"], id="negative-seed"),
    pytest.param(["render", "tiny.toml", "-o", "afile/x.exr"], id="output-under-a-file"),
    pytest.param(["scene", "tiny.toml", "afile"], id="scene-folder-is-a-file"),
])
def test_cli_bad_seed_and_unwritable_outputs_exit_2_without_a_traceback(capsys, sandbox, argv):
    rc, out, err = run_cli(capsys, *argv)
    assert rc == 2 and "Traceback" not in err and err.count("\n") == 1, err


@pytest.mark.parametrize("flag", ["--spp", "--batch"])
def test_cli_reference_zero_spp_is_refused(capsys, sandbox, monkeypatch, flag):
    import volcone.reference.harness

    def no_render(*a, **kw):
        raise AssertionError(f"reference_for was called with max_spp={kw.get('max_spp')}, "
                             f"spp_per_batch={kw.get('spp_per_batch')}")

    monkeypatch.setattr(volcone.reference.harness, "reference_for", no_render)
    rc, out, err = run_cli(capsys, "reference", "tiny.toml", flag, "0")
    assert rc == 2 and flag in err


def test_cli_render_zero_spp_is_refused(sandbox):
    r = subprocess.run([sys.executable, "-c", "import sys; from volcone.cli import main; "
                        "sys.exit(main(['render', 'tiny.toml', '--spp', '0', '-o', 'z.exr']))"],
                       cwd=sandbox, capture_output=True, text=True, timeout=120,
                       env={**os.environ, "VOLCONE_CACHE": str(sandbox / "cache")})
    assert r.returncode == 2 and "--spp" in r.stderr, (r.returncode, r.stderr[-500:])


# ---------------------------------------------------------------- killed reference run

KILL_SCRIPT = textwrap.dedent("""
    import sys
    import volcone
    volcone.set_variant("llvm_ad_rgb")
    import mitsuba as mi
    from volcone.reference import groundtruth as gt

    def scene():
        T = mi.ScalarTransform4f
        return mi.load_dict({
            "type": "scene",
            "sensor": {"type": "perspective", "fov": 40,
                       "to_world": T().look_at(origin=[0, 0, 4], target=[0, 0, 0], up=[0, 1, 0]),
                       "film": {"type": "hdrfilm", "width": 32, "height": 32, "rfilter": {"type": "box"}},
                       "sampler": {"type": "independent"}},
            "sky": {"type": "constant", "radiance": {"type": "rgb", "value": 1.0}},
            "cube": {"type": "cube", "bsdf": {"type": "null"},
                     "interior": {"type": "homogeneous", "sigma_t": 2.0, "albedo": 0.8}}})

    if __name__ == "__main__":
        ref = gt.render_reference(scene, {"scene": "kill_test"}, sys.argv[1], spp_per_batch=64,
                                  max_spp=int(sys.argv[2]), progress=False)
        print("batches", ref.meta["n_batches"], flush=True)
""")


@pytest.mark.slow
def test_killed_reference_run_leaves_no_partial_output_and_resumes(tmp_path):
    from volcone.reference import groundtruth as gt

    script = tmp_path / "ref_run.py"
    script.write_text(KILL_SCRIPT)
    root = tmp_path / "cache"
    key = gt.reference_key({"scene": "kill_test"}, spp_per_batch=64)
    folder = root / key
    proc = subprocess.Popen([sys.executable, str(script), str(root), str(64 * 100_000)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        t0 = time.monotonic()
        while not (folder / gt.STATE_FILE).exists():
            assert proc.poll() is None, proc.communicate()[1].decode()[-2000:]
            assert time.monotonic() - t0 < 120, "no batch finished within 120 s"
            time.sleep(0.02)
        time.sleep(0.05)  # let it be mid-way through a later batch (or a state write)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(30)
    assert proc.returncode == -signal.SIGKILL
    names = sorted(p.name for p in folder.iterdir())
    # no finished-looking output of a run that did not finish: only the state (and the lock file)
    assert not {gt.MEAN_FILE, gt.STDERR_FILE, gt.META_FILE} & set(names), names
    assert not [n for n in names if n.endswith(".exr")], names
    with pytest.raises(gt.CacheError, match="missing"):
        gt.load_reference(folder)
    with np.load(folder / gt.STATE_FILE) as z:
        n_done = int(z["batches"].size)
    assert n_done >= 1

    # resume: two more batches in this process, on top of the killed run's batches
    ns = {"__name__": "kill_test"}
    exec(compile(KILL_SCRIPT, str(script), "exec"), ns)
    ref = gt.render_reference(ns["scene"], {"scene": "kill_test"}, root, spp_per_batch=64,
                              max_spp=64 * (n_done + 2), progress=False)
    assert ref.meta["n_batches"] == n_done + 2 and ref.complete
    # the same image as rendering all batches here: seeds 0 .. n_done + 1, each batch once
    import mitsuba as mi

    scene = ns["scene"]()
    integ = mi.load_dict(gt.integrator_dict(True))
    batches = [np.array(mi.render(scene, integrator=integ, spp=64, seed=s), np.float64)[..., :3]
               for s in range(n_done + 2)]
    np.testing.assert_allclose(ref.mean, np.mean(batches, axis=0), rtol=1e-5, atol=1e-6)
    leftovers = [n for n in os.listdir(folder) if n.startswith(".") and n != ".lock"]
    print(f"\nkilled after {n_done} batch(es); resumed to {n_done + 2}; temporary files left by the kill: "
          f"{leftovers or 'none'}")
    assert gt.load_reference(folder).meta["n_batches"] == n_done + 2


def test_resume_removes_temporary_files_of_a_killed_run(tmp_path):
    from volcone.reference import groundtruth as gt

    ns = {"__name__": "kill_test"}
    exec(compile(KILL_SCRIPT, "kill_script", "exec"), ns)
    ref = gt.render_reference(ns["scene"], {"scene": "stale"}, tmp_path, spp_per_batch=4, max_spp=4, progress=False)
    stale = ref.path / f".{gt.STATE_FILE}.killed.tmp.npz"
    stale.write_bytes(b"PK\x03\x04 half a zip")
    gt.render_reference(ns["scene"], {"scene": "stale"}, tmp_path, spp_per_batch=4, max_spp=8, progress=False)
    assert not stale.exists()
