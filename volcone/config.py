"""Scene configs: one TOML file per scene (volume, transfer function, camera, lights, phase, cone parameters).

A config is plain data; :mod:`volcone.scene` turns it into a Mitsuba scene. Every field is checked here,
so a typo or a wrong type gives an error that names the file and the field instead of a Dr.Jit traceback.
"""
from __future__ import annotations

import copy
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .paths import configs_dir

LIGHTING_MODELS = ("ao", "shadow", "both")

# Defaults; every key that a config may hold appears here (unknown keys are refused).
DEFAULTS: dict[str, dict[str, Any]] = {
    "volume": {"dataset": None, "file": None, "dims": None, "dtype": None, "spacing": None,
               "byte_order": "little", "resample": None, "downsample": 1},
    "transfer": {"kind": "opacity", "values": None, "alpha": None, "extinction": None, "color": None,
                 "density_scale": 1.0, "name": "",
                 # instead of the points: a ParaView colour-map / opacity JSON (path relative to the config),
                 # its preset name and its Scalar Opacity Unit Distance; or auto = true (from the histogram)
                 "paraview": None, "paraview_name": None, "unit_distance": 1.0, "auto": False},
    "camera": {"azimuth": 30.0, "elevation": 20.0, "distance": 2.4, "fov": 35.0, "up": [0.0, 0.0, 1.0],
               "resolution": [512, 512], "target": [0.0, 0.0, 0.0], "sampler": "multijitter"},
    "lighting": {"model": "ao", "ambient": 1.0, "ao_half_angle": 20.0, "sun_direction": [-0.5, -0.3, -1.0],
                 "sun_half_angle": 2.0, "sun_irradiance": 4.0 * math.pi, "cone_weight": 0.5,
                 "hide_emitters": True,
                 # instead of the sun: a `point` light here (box radii from the box's centre), its intensity
                 # such that the irradiance at the centre is sun_irradiance
                 "point_light": None,
                 # "clear": instead of the constant ambient and the sun, a clear sky image holding the sun
                 # (volcone/sky.py; model "both"): its mean radiance above the horizon `ambient`, the sun's
                 # disk of `sun_half_angle` and `sun_irradiance` in it, toward -sun_direction
                 "sky": "constant"},
    "cone": {},  # passed through to the gaussian_cone integrator as XML parameters
    "reference": {"spp_per_batch": 64, "max_spp": 4096, "target_rel_noise": 0.0},
    # opaque diffuse surfaces beside the medium (gaussian_cone and volpath render them): a floor under the
    # box, normal to camera.up, `floor_gap` below it and `floor_size` wide (both x the box's largest side);
    # a mesh (OBJ or PLY, world units, relative to the config's folder)
    "surfaces": {"floor": False, "floor_gap": 0.05, "floor_size": 4.0, "floor_albedo": 0.5,
                 "mesh": None, "mesh_albedo": 0.5},
}
#: the sky of [lighting] sky: Mitsuba's `constant` (radiance `ambient`), or a clear sky image with the sun in it
SKIES = ("constant", "clear")
# Mitsuba's samplers, for the renders of the approximations; volpath references always use "independent"
SAMPLERS = ("independent", "stratified", "multijitter", "orthogonal", "ldsampler")
TOP_KEYS = ("name", "description", "paper") + tuple(DEFAULTS)


class ConfigError(ValueError):
    """A config file or table is invalid; the message names the file and the field."""


@dataclass
class Config:
    name: str
    volume: dict
    transfer: dict
    camera: dict
    lighting: dict
    cone: dict
    reference: dict
    surfaces: dict = field(default_factory=lambda: copy.deepcopy(DEFAULTS["surfaces"]))
    description: str = ""
    paper: dict = field(default_factory=dict)
    source: str = "<dict>"

    def to_dict(self) -> dict:
        d = {k: copy.deepcopy(getattr(self, k)) for k in ("name", "description", "paper") + tuple(DEFAULTS)}
        return d

    def replace(self, **tables) -> "Config":
        """A copy with some tables updated, e.g. ``cfg.replace(camera={'resolution': [64, 64]})``."""
        d = self.to_dict()
        for k, v in tables.items():
            if isinstance(v, dict) and isinstance(d.get(k), dict):
                d[k].update(v)
            else:
                d[k] = v
        return from_dict(d, self.source)


def _check_vec(where: str, v, n: int, positive=False) -> list[float]:
    try:
        if isinstance(v, (str, bytes)):  # iterable, but "111" is not [1, 1, 1]
            raise TypeError
        vals = [float(x) for x in v]
    except (TypeError, ValueError):
        raise ConfigError(f"{where}: expected a list of {n} numbers, got {v!r}") from None
    if len(vals) != n or not all(math.isfinite(x) for x in vals) or (positive and min(vals) <= 0):
        raise ConfigError(f"{where}: expected {n} finite{' positive' if positive else ''} numbers, got {v!r}")
    return vals


def _check_num(where: str, v, lo=-math.inf, hi=math.inf, lo_open=False, hi_open=False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ConfigError(f"{where}: expected a finite number, got {v!r}")
    bad = (v < lo or v > hi or (lo_open and v == lo) or (hi_open and v == hi))
    if bad:
        rng = f"{'(' if lo_open else '['}{lo}, {hi}{')' if hi_open else ']'}"
        raise ConfigError(f"{where}: {v!r} is outside the accepted range {rng}")
    return float(v)


def _check_int(where: str, v, lo: int, hi: int) -> int:
    if isinstance(v, float) and v.is_integer():
        v = int(v)
    if not isinstance(v, int) or isinstance(v, bool):
        raise ConfigError(f"{where}: expected an integer in [{lo}, {hi}], got {v!r}")
    return int(_check_num(where, v, lo, hi))


def from_dict(d: dict, source: str = "<dict>") -> Config:
    """Validate a config table and fill in the defaults."""
    if not isinstance(d, dict):
        raise ConfigError(f"{source}: a config must be a table, got {type(d).__name__}")
    unknown = set(d) - set(TOP_KEYS)
    if unknown:
        raise ConfigError(f"{source}: unknown top-level key(s) {sorted(unknown)}; accepted: {list(TOP_KEYS)}")
    tables = {}
    for t, defaults in DEFAULTS.items():
        given = d.get(t, {})
        if not isinstance(given, dict):
            raise ConfigError(f"{source}: [{t}] must be a table")
        if t != "cone":
            bad = set(given) - set(defaults)
            if bad:
                raise ConfigError(f"{source}: unknown key(s) {sorted(bad)} in [{t}]; accepted: {sorted(defaults)}")
        merged = copy.deepcopy(defaults)
        merged.update(copy.deepcopy(given))
        tables[t] = merged
    w = lambda t, k: f"{source}: [{t}] {k}"  # noqa: E731

    v = tables["volume"]
    if (v["dataset"] is None) == (v["file"] is None):
        raise ConfigError(f"{source}: [volume] needs exactly one of 'dataset' (a name from "
                          "../shared/data/catalog.json) or 'file' (a path)")
    for k in ("dataset", "file"):
        if v[k] is not None and (not isinstance(v[k], str) or not v[k].strip()):
            raise ConfigError(f"{w('volume', k)}: expected a non-empty string "
                              f"({'a data set name' if k == 'dataset' else 'a file path'}), got {v[k]!r}")
    if v["byte_order"] not in ("little", "big"):
        raise ConfigError(f"{w('volume', 'byte_order')}: {v['byte_order']!r}; accepted: 'little' or 'big' "
                          "(raw files)")
    if v["spacing"] is not None:
        v["spacing"] = _check_vec(w("volume", "spacing"), v["spacing"], 3, positive=True)
    if v["resample"] is not None:
        if not isinstance(v["resample"], (list, tuple)) or len(v["resample"]) != 3:
            raise ConfigError(f"{w('volume', 'resample')}: expected 3 integers (x, y, z), got {v['resample']!r}")
        v["resample"] = [_check_int(w("volume", "resample"), x, 1, 1 << 14) for x in v["resample"]]
    v["downsample"] = _check_int(w("volume", "downsample"), v["downsample"], 1, 64)

    t = tables["transfer"]
    if not isinstance(t["auto"], bool):
        raise ConfigError(f"{w('transfer', 'auto')}: expected true or false, got {t['auto']!r}")
    if t["paraview"] is not None and (not isinstance(t["paraview"], str) or not t["paraview"].strip()):
        raise ConfigError(f"{w('transfer', 'paraview')}: expected a path to a ParaView colour-map JSON, got "
                          f"{t['paraview']!r}")
    points = [k for k in ("values", "alpha", "extinction", "color") if t[k] is not None]
    if (t["paraview"] is not None or t["auto"]) and points:
        raise ConfigError(f"{source}: [transfer] gives {'paraview' if t['paraview'] else 'auto'} and control "
                          f"points {points}; accepted: one of them")
    if t["paraview"] is not None and t["auto"]:
        raise ConfigError(f"{source}: [transfer] gives both paraview and auto = true; accepted: one of them")
    t["unit_distance"] = _check_num(w("transfer", "unit_distance"), t["unit_distance"], 0.0, lo_open=True)

    c = tables["camera"]
    c["azimuth"] = _check_num(w("camera", "azimuth"), c["azimuth"])
    c["elevation"] = _check_num(w("camera", "elevation"), c["elevation"], -89.9, 89.9)
    c["distance"] = _check_num(w("camera", "distance"), c["distance"], 0.0, 1e6, lo_open=True)
    c["fov"] = _check_num(w("camera", "fov"), c["fov"], 0.0, 179.0, lo_open=True)
    c["up"] = _check_vec(w("camera", "up"), c["up"], 3)
    if sum(x * x for x in c["up"]) == 0:
        raise ConfigError(f"{w('camera', 'up')}: must not be the zero vector")
    c["target"] = _check_vec(w("camera", "target"), c["target"], 3)
    if c["sampler"] not in SAMPLERS:
        raise ConfigError(f"{w('camera', 'sampler')}: {c['sampler']!r}; accepted: {list(SAMPLERS)} (Mitsuba "
                          "samplers; stratified ones round the spp up to a square)")
    res = c["resolution"]
    if (not isinstance(res, (list, tuple)) or len(res) != 2
            or not all(isinstance(x, int) and not isinstance(x, bool) and 1 <= x <= 16384 for x in res)):
        raise ConfigError(f"{w('camera', 'resolution')}: expected [width, height], integers in 1..16384, got {res!r}")

    li = tables["lighting"]
    if li["model"] not in LIGHTING_MODELS:
        raise ConfigError(f"{w('lighting', 'model')}: {li['model']!r}; accepted: {list(LIGHTING_MODELS)}")
    li["ambient"] = _check_num(w("lighting", "ambient"), li["ambient"], 0.0)
    li["ao_half_angle"] = _check_num(w("lighting", "ao_half_angle"), li["ao_half_angle"], 0, 90, True, True)
    li["sun_half_angle"] = _check_num(w("lighting", "sun_half_angle"), li["sun_half_angle"], 0, 90, False, True)
    li["sun_irradiance"] = _check_num(w("lighting", "sun_irradiance"), li["sun_irradiance"], 0.0)
    li["cone_weight"] = _check_num(w("lighting", "cone_weight"), li["cone_weight"], 0.0, 1.0)
    li["sun_direction"] = _check_vec(w("lighting", "sun_direction"), li["sun_direction"], 3)
    if sum(x * x for x in li["sun_direction"]) == 0:
        raise ConfigError(f"{w('lighting', 'sun_direction')}: must not be the zero vector")
    if li["point_light"] is not None:
        li["point_light"] = _check_vec(w("lighting", "point_light"), li["point_light"], 3)
        if sum(x * x for x in li["point_light"]) == 0:
            raise ConfigError(f"{w('lighting', 'point_light')}: the box's centre; accepted: any other point "
                              "(box radii from the centre), its intensity is set by the irradiance there")
    if li["sky"] not in SKIES:
        raise ConfigError(f"{w('lighting', 'sky')}: {li['sky']!r}; accepted: {list(SKIES)}")
    if li["sky"] != "constant":
        if li["model"] != "both" or li["point_light"] is not None:
            raise ConfigError(f"{w('lighting', 'sky')}: {li['sky']!r} holds the sun in the sky image: accepted "
                              "only with model = \"both\" and no point_light")
        up = tables["camera"]["up"]
        if not 0 < li["sun_half_angle"] < 30 or sum(a * b for a, b in zip(li["sun_direction"], up)) >= 0:
            raise ConfigError(f"{w('lighting', 'sky')}: {li['sky']!r} needs the sun above the horizon (sun_direction "
                              "pointing down, against camera.up) and sun_half_angle in (0, 30) degrees")
    if not isinstance(li["hide_emitters"], bool):
        raise ConfigError(f"{w('lighting', 'hide_emitters')}: expected true or false, got {li['hide_emitters']!r}")

    r = tables["reference"]
    r["spp_per_batch"] = _check_int(w("reference", "spp_per_batch"), r["spp_per_batch"], 1, 1 << 16)
    r["max_spp"] = _check_int(w("reference", "max_spp"), r["max_spp"], 1, 1 << 24)
    r["target_rel_noise"] = _check_num(w("reference", "target_rel_noise"), r["target_rel_noise"], 0.0, 1.0)

    su = tables["surfaces"]
    if not isinstance(su["floor"], bool):
        raise ConfigError(f"{w('surfaces', 'floor')}: expected true or false, got {su['floor']!r}")
    su["floor_gap"] = _check_num(w("surfaces", "floor_gap"), su["floor_gap"], 0.0, 100.0)
    su["floor_size"] = _check_num(w("surfaces", "floor_size"), su["floor_size"], 0.0, 1e4, lo_open=True)
    for k in ("floor_albedo", "mesh_albedo"):
        su[k] = _check_num(w("surfaces", k), su[k], 0.0, 1.0)
    if su["mesh"] is not None and (not isinstance(su["mesh"], str) or
                                   not su["mesh"].lower().endswith((".obj", ".ply"))):
        raise ConfigError(f"{w('surfaces', 'mesh')}: expected the path of an .obj or .ply file, got {su['mesh']!r}")

    if not isinstance(d.get("paper", {}), dict):
        raise ConfigError(f"{source}: 'paper' must be a table, got {d['paper']!r}")
    name = d.get("name") or Path(source).stem
    return Config(name=str(name), description=str(d.get("description", "")), paper=dict(d.get("paper", {})),
                  source=source, **tables)


def load_config(name_or_path: str | Path) -> Config:
    """Load a config by path, or by name from ``configs/`` (``engine`` -> ``configs/engine.toml``)."""
    p = Path(name_or_path)
    if not p.suffix and not p.exists():
        p = configs_dir() / f"{name_or_path}.toml"
    if not p.is_file():
        known = ", ".join(sorted(x.stem for x in configs_dir().glob("*.toml")))
        raise ConfigError(f"config {str(name_or_path)!r} not found (no file {p}); known configs: {known}")
    try:
        d = tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{p}: not valid TOML: {e}") from None
    return from_dict(d, str(p))


def config_for_volume(path: str | Path, **tables) -> Config:
    """A config for a volume file (or DICOM folder) without one: the default transfer function from its
    histogram (:func:`volcone.transfer.default_for`), ambient occlusion and a sun (``model = "both"``), the
    default camera; ``tables`` update it (e.g. ``camera={"resolution": [256, 256]}``)."""
    p = Path(path)
    if not p.exists():
        raise ConfigError(f"volume {str(path)!r} does not exist")
    name = p.name
    for ext in (".nii.gz", ".raw.gz"):
        if name.lower().endswith(ext):
            name = name[: -len(ext)]
    d = {"name": Path(name).stem, "description": f"{p.name} with the default transfer function (histogram)",
         "volume": {"file": str(p.resolve())}, "transfer": {"auto": True}, "lighting": {"model": "both"}}
    for k, v in tables.items():
        d.setdefault(k, {}).update(v)
    return from_dict(d, str(p))


def list_configs() -> list[str]:
    return sorted(x.stem for x in configs_dir().glob("*.toml"))
