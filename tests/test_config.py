"""Scene configs (volcone.config): every shipped config loads; bad input is refused with a message that
names the file and the field; defaults and Config.replace."""
import copy
import math
import tomllib

import pytest

from volcone import procedural
from volcone.config import (DEFAULTS, LIGHTING_MODELS, Config, ConfigError, from_dict, list_configs,
                            load_config)
from volcone.paths import configs_dir
from volcone.volumes import catalog

SRC = "my_scene.toml"
BASE = {"volume": {"dataset": "engine"}}


def with_(table: str, **kv) -> dict:
    d = copy.deepcopy(BASE)
    d.setdefault(table, {}).update(kv)
    return d


# ---------------------------------------------------------------- shipped configs

CONFIG_FILES = sorted(configs_dir().glob("*.toml"))


def test_list_configs_matches_files():
    assert len(CONFIG_FILES) >= 8
    assert list_configs() == [p.stem for p in CONFIG_FILES]


@pytest.mark.parametrize("path", CONFIG_FILES, ids=lambda p: p.stem)
def test_shipped_config_loads(path):
    cfg = load_config(path.stem)
    raw = tomllib.loads(path.read_text())
    assert isinstance(cfg, Config)
    assert cfg.name == raw.get("name", path.stem)
    assert cfg.source == str(path)
    # by path gives the same config
    assert load_config(path) == cfg
    # every table is complete (defaults filled in) and the file's own values are kept
    for t, defaults in DEFAULTS.items():
        if t != "cone":
            assert set(getattr(cfg, t)) == set(defaults), t
        for k, v in raw.get(t, {}).items():
            got = getattr(cfg, t)[k]
            if isinstance(v, (int, float)) and not isinstance(v, bool):
                assert got == pytest.approx(v), (t, k)
            else:
                assert got == v, (t, k)
    assert cfg.lighting["model"] in LIGHTING_MODELS
    # the volume it names exists: a catalog data set or a procedural generator
    ds = cfg.volume["dataset"]
    assert ds in catalog() or ds in procedural.GENERATORS
    assert cfg.cone.get("split") in (1, 3, 7)


def test_load_config_unknown_name_lists_known():
    with pytest.raises(ConfigError, match="no_such_scene") as e:
        load_config("no_such_scene")
    assert "engine" in str(e.value) and "vis_male" in str(e.value)


def test_load_config_bad_toml_names_file(tmp_path):
    p = tmp_path / "broken.toml"
    p.write_text("[camera\nfov = 3\n")
    with pytest.raises(ConfigError, match="not valid TOML") as e:
        load_config(p)
    assert str(p) in str(e.value)


def test_load_config_bad_field_names_file_and_field(tmp_path):
    p = tmp_path / "bad_fov.toml"
    p.write_text('[volume]\ndataset = "engine"\n[camera]\nfov = 200.0\n')
    with pytest.raises(ConfigError) as e:
        load_config(p)
    msg = str(e.value)
    assert str(p) in msg and "[camera] fov" in msg and "200" in msg


# ---------------------------------------------------------------- defaults


def test_defaults_filled_and_not_shared():
    cfg = from_dict(copy.deepcopy(BASE), SRC)
    assert cfg.name == "my_scene"  # from the file name when the config has none
    assert cfg.camera["resolution"] == [512, 512]
    assert cfg.lighting["sun_irradiance"] == pytest.approx(4 * math.pi)
    assert cfg.volume["downsample"] == 1 and cfg.volume["file"] is None
    cfg.camera["up"][2] = 5.0
    cfg.camera["resolution"].append(3)
    assert DEFAULTS["camera"]["up"] == [0.0, 0.0, 1.0]
    assert DEFAULTS["camera"]["resolution"] == [512, 512]
    assert from_dict(copy.deepcopy(BASE), SRC).camera["up"] == [0.0, 0.0, 1.0]


def test_numbers_are_normalized():
    cfg = from_dict({"volume": {"dataset": "engine", "resample": [16.0, 16, 8], "downsample": 2.0},
                     "camera": {"azimuth": 30, "fov": 40}, "reference": {"max_spp": 128.0}}, SRC)
    assert cfg.volume["resample"] == [16, 16, 8] and all(type(x) is int for x in cfg.volume["resample"])
    assert type(cfg.volume["downsample"]) is int and cfg.volume["downsample"] == 2
    assert type(cfg.camera["azimuth"]) is float and type(cfg.camera["fov"]) is float
    assert type(cfg.reference["max_spp"]) is int


def test_file_instead_of_dataset():
    cfg = from_dict({"volume": {"file": "vol.npy"}}, SRC)
    assert cfg.volume["file"] == "vol.npy" and cfg.volume["dataset"] is None


@pytest.mark.parametrize("table,key,value", [
    ("camera", "fov", 179.0), ("camera", "fov", 0.5), ("camera", "elevation", 89.9),
    ("camera", "elevation", -89.9), ("camera", "resolution", [1, 1]), ("camera", "resolution", (16384, 8)),
    ("lighting", "ao_half_angle", 89.99), ("lighting", "ao_half_angle", 0.01),
    ("lighting", "sun_half_angle", 0.0), ("lighting", "cone_weight", 0.0), ("lighting", "cone_weight", 1.0),
    ("lighting", "ambient", 0.0), ("volume", "downsample", 64), ("volume", "spacing", [0.5, 1, 2]),
])
def test_edge_values_accepted(table, key, value):
    cfg = from_dict(with_(table, **{key: value}), SRC)
    got = getattr(cfg, table)[key]
    if isinstance(value, (list, tuple)):
        assert list(got) == pytest.approx(list(value))
    else:
        assert got == value


# ---------------------------------------------------------------- refusals

# (config, words the message must contain besides the file name)
BAD = {
    "unknown top-level key": ({**BASE, "cammera": {}}, ["unknown top-level", "cammera"]),
    "unknown key in [camera]": (with_("camera", fvo=30.0), ["[camera]", "fvo"]),
    "unknown key in [lighting]": (with_("lighting", sun_dir=[0, 0, 1]), ["[lighting]", "sun_dir"]),
    "unknown key in [volume]": (with_("volume", downsampling=2), ["[volume]", "downsampling"]),
    "unknown key in [transfer]": (with_("transfer", opacity=[0, 1]), ["[transfer]", "opacity"]),
    "unknown key in [reference]": (with_("reference", spp=4), ["[reference]", "spp"]),
    "table not a table": ({**BASE, "camera": 3}, ["[camera]", "table"]),
    "paper not a table": ({**BASE, "paper": "fig. 3"}, ["paper", "table"]),
    # wrong types
    "fov a string": (with_("camera", fov="wide"), ["[camera] fov", "wide"]),
    "elevation a bool": (with_("camera", elevation=True), ["[camera] elevation"]),
    "fov NaN": (with_("camera", fov=math.nan), ["[camera] fov"]),
    "distance inf": (with_("camera", distance=math.inf), ["[camera] distance"]),
    "up a string": (with_("camera", up="001"), ["[camera] up"]),
    "up 2 numbers": (with_("camera", up=[0, 1]), ["[camera] up"]),
    "target not numbers": (with_("camera", target=["a", 0, 0]), ["[camera] target"]),
    "resolution floats": (with_("camera", resolution=[16.0, 16]), ["[camera] resolution"]),
    "resolution a string": (with_("camera", resolution="16x16"), ["[camera] resolution"]),
    "resolution 3 numbers": (with_("camera", resolution=[16, 16, 3]), ["[camera] resolution"]),
    "sampler unknown": (with_("camera", sampler="sobol"), ["[camera] sampler", "sobol", "multijitter"]),
    "ambient a string": (with_("lighting", ambient="1"), ["[lighting] ambient"]),
    "model unknown": (with_("lighting", model="sun"), ["[lighting] model", "sun", "shadow"]),
    "hide_emitters a string": (with_("lighting", hide_emitters="false"), ["[lighting] hide_emitters"]),
    "spacing 2 numbers": (with_("volume", spacing=[1, 1]), ["[volume] spacing"]),
    "spacing negative": (with_("volume", spacing=[1, -1, 1]), ["[volume] spacing", "positive"]),
    "downsample fractional": (with_("volume", downsample=2.5), ["[volume] downsample", "2.5"]),
    "resample 2 numbers": (with_("volume", resample=[16, 16]), ["[volume] resample"]),
    "resample a number": (with_("volume", resample=16), ["[volume] resample"]),
    "resample fractional": (with_("volume", resample=[16, 16, 8.5]), ["[volume] resample", "8.5"]),
    "max_spp fractional": (with_("reference", max_spp=10.5), ["[reference] max_spp"]),
    # out of range
    "fov 0": (with_("camera", fov=0.0), ["[camera] fov", "range"]),
    "fov 180": (with_("camera", fov=180.0), ["[camera] fov", "range"]),
    "fov negative": (with_("camera", fov=-10.0), ["[camera] fov"]),
    "elevation 90": (with_("camera", elevation=90.0), ["[camera] elevation", "range"]),
    "elevation -90": (with_("camera", elevation=-90.0), ["[camera] elevation"]),
    "distance 0": (with_("camera", distance=0.0), ["[camera] distance"]),
    "resolution 0": (with_("camera", resolution=[0, 16]), ["[camera] resolution", "1..16384"]),
    "resolution huge": (with_("camera", resolution=[16, 20000]), ["[camera] resolution"]),
    "ao_half_angle 0": (with_("lighting", ao_half_angle=0.0), ["[lighting] ao_half_angle"]),
    "ao_half_angle 90": (with_("lighting", ao_half_angle=90.0), ["[lighting] ao_half_angle"]),
    "sun_half_angle 90": (with_("lighting", sun_half_angle=90.0), ["[lighting] sun_half_angle"]),
    "sun_half_angle negative": (with_("lighting", sun_half_angle=-1.0), ["[lighting] sun_half_angle"]),
    "cone_weight > 1": (with_("lighting", cone_weight=1.5), ["[lighting] cone_weight"]),
    "ambient negative": (with_("lighting", ambient=-0.1), ["[lighting] ambient"]),
    "downsample 0": (with_("volume", downsample=0), ["[volume] downsample"]),
    "downsample 65": (with_("volume", downsample=65), ["[volume] downsample"]),
    "resample 0": (with_("volume", resample=[0, 16, 16]), ["[volume] resample"]),
    "target_rel_noise > 1": (with_("reference", target_rel_noise=2.0), ["[reference] target_rel_noise"]),
    # volume source
    "both dataset and file": (with_("volume", file="x.raw"), ["[volume]", "dataset", "file", "exactly one"]),
    "neither dataset nor file": ({"volume": {"spacing": [1, 1, 1]}}, ["[volume]", "dataset", "file"]),
    "no [volume] at all": ({}, ["[volume]", "dataset", "file"]),
    # zero vectors
    "zero sun direction": (with_("lighting", sun_direction=[0, 0, 0]), ["[lighting] sun_direction", "zero"]),
    "zero up": (with_("camera", up=[0.0, 0.0, 0.0]), ["[camera] up", "zero"]),
}


@pytest.mark.parametrize("case", list(BAD), ids=list(BAD))
def test_from_dict_refuses(case):
    d, words = BAD[case]
    with pytest.raises(ConfigError) as e:
        from_dict(copy.deepcopy(d), SRC)
    msg = str(e.value)
    assert isinstance(e.value, ValueError)
    assert msg.startswith(SRC + ":"), msg
    for w in words:
        assert w in msg, (w, msg)


def test_unknown_key_message_lists_accepted():
    with pytest.raises(ConfigError) as e:
        from_dict(with_("camera", fvo=30.0), SRC)
    assert "'fov'" in str(e.value) and "'elevation'" in str(e.value)


def test_not_a_table():
    with pytest.raises(ConfigError, match=r"^x\.toml: a config must be a table"):
        from_dict([1, 2], "x.toml")


def test_cone_table_passes_through():
    cfg = from_dict(with_("cone", split=7, anything_goes=1.5), SRC)
    assert cfg.cone == {"split": 7, "anything_goes": 1.5}


# ---------------------------------------------------------------- Config.replace / to_dict


def test_replace_updates_tables_and_keeps_the_rest():
    cfg = load_config("vis_male")
    small = cfg.replace(volume={"downsample": 8}, camera={"resolution": (16, 16)}, lighting={"model": "both"})
    assert small is not cfg
    assert small.volume["downsample"] == 8 and small.volume["dataset"] == "vis_male"
    assert small.camera["resolution"] == (16, 16)
    assert small.camera["fov"] == cfg.camera["fov"] and small.camera["azimuth"] == cfg.camera["azimuth"]
    assert small.lighting["model"] == "both"
    assert small.lighting["ao_half_angle"] == cfg.lighting["ao_half_angle"]
    assert small.transfer == cfg.transfer and small.cone == cfg.cone
    assert small.name == cfg.name and small.source == cfg.source
    # the original is untouched
    assert cfg.volume["downsample"] == 1 and cfg.lighting["model"] == "ao"
    assert cfg.camera["resolution"] == [512, 512]


def test_replace_scalars_and_validation():
    cfg = load_config("engine")
    assert cfg.replace(name="tiny", description="d").name == "tiny"
    assert cfg.replace(description="d").description == "d"
    with pytest.raises(ConfigError, match=r"engine\.toml: \[camera\] fov"):
        cfg.replace(camera={"fov": 0.0})
    with pytest.raises(ConfigError, match="exactly one"):
        cfg.replace(volume={"file": "x.raw"})
    assert cfg.replace(volume={"dataset": None, "file": "x.raw"}).volume["file"] == "x.raw"
    with pytest.raises(ConfigError, match="unknown top-level"):
        cfg.replace(cameras={"fov": 30.0})


def test_to_dict_round_trip():
    cfg = load_config("backpack")
    d = cfg.to_dict()
    assert from_dict(d, cfg.source) == cfg
    d["camera"]["fov"] = 1.0  # a deep copy
    assert cfg.camera["fov"] == 38.0


def test_transfer_from_paraview_or_the_histogram(tmp_path):
    import json

    import mitsuba as mi
    import numpy as np

    from volcone.config import config_for_volume
    from volcone.scene import medium_grids

    np.save(tmp_path / "v.npy", np.linspace(0, 200, 4 * 5 * 6, dtype=np.float32).reshape(4, 5, 6))
    (tmp_path / "tf.json").write_text(json.dumps([{"Name": "r", "RGBPoints": [0, 1, 0, 0, 200, 1, 0, 0],
                                                   "Points": [0, 0, 0.5, 0, 200, 0.5, 0.5, 0]}]))
    (tmp_path / "c.toml").write_text('[volume]\nfile = "v.npy"\n[transfer]\nparaview = "tf.json"\n')
    cfg = load_config(tmp_path / "c.toml")
    sigma_t, albedo, _ = medium_grids(cfg)
    assert np.all(albedo[..., 0] == 1) and np.all(albedo[..., 1:] == 0)
    assert sigma_t.max() == pytest.approx(-math.log(0.5), rel=1e-5)  # alpha 0.5 per unit at the top value
    auto = config_for_volume(tmp_path / "v.npy")
    assert auto.transfer["auto"] is True and auto.name == "v" and auto.lighting["model"] == "both"
    s2, _, _ = medium_grids(auto)
    assert s2.min() == 0 and s2.max() > 0
    assert mi.variant() is not None
    with pytest.raises(ConfigError, match=r"paraview and control points"):
        from_dict({"volume": {"file": "v.npy"}, "transfer": {"paraview": "tf.json", "values": [0, 1]}})
    with pytest.raises(ConfigError, match=r"\[transfer\] auto"):
        from_dict({"volume": {"file": "v.npy"}, "transfer": {"auto": "yes"}})
    with pytest.raises(ConfigError, match="does not exist"):
        config_for_volume(tmp_path / "missing.nii.gz")
