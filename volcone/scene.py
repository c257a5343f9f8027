"""From a :class:`volcone.config.Config` to a Mitsuba scene: as a dict for ``mi.load_dict`` or as XML + .vol files.

The volume occupies the box [-W/2, W/2] (W = dims x spacing, world units) as the ``heterogeneous`` interior
medium of a ``cube`` with a ``null`` BSDF. The lighting models (see README, "The model"):

- ``ao``: ``constant`` emitter (radiance ``ambient``) and phase ``cone_phase`` (directional occlusion);
- ``shadow``: ``cone_light`` (a sun of ``sun_half_angle``) and phase ``isotropic``;
- ``both``: both emitters and a ``blendphase`` of ``cone_phase`` (weight ``cone_weight``) and ``isotropic``.
"""
from __future__ import annotations

import functools
import json
import math
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from .config import Config, ConfigError

# ---------------------------------------------------------------- grids


@functools.lru_cache(maxsize=4)
def _grids_cached(key: str):
    d = json.loads(key)
    from . import procedural, transfer, volumes

    v = d["volume"]
    src = d["source"]
    if v["dataset"] is not None and v["dataset"].lower() in procedural.GENERATORS:
        gen, spacing, name = procedural.GENERATORS[v["dataset"].lower()]
        vol = volumes.Volume(data=gen(), spacing_xyz=tuple(v["spacing"] or spacing), name=name,
                             source=f"procedural:{v['dataset']}")
    elif v["dataset"] is not None:
        vol = volumes.load_dataset(v["dataset"])
        if v["spacing"] is not None:
            vol.spacing_xyz = tuple(v["spacing"])
    else:
        path = Path(v["file"])
        if not path.is_absolute():
            path = (Path(src).parent / path) if src != "<dict>" else path
        vol = volumes.load_volume(path, dims=v["dims"], dtype=v["dtype"], spacing=v["spacing"],
                                  byte_order=v["byte_order"])
    if v["downsample"] > 1:
        vol = volumes.downsample(vol, v["downsample"])
    if v["resample"] is not None:
        vol = volumes.resample_to(vol, tuple(v["resample"]))
    tf_table = {k: val for k, val in d["transfer"].items() if val is not None}
    tf = transfer.TransferFunction.from_dict(tf_table, where=f"{src}: [transfer]")
    sigma_t, albedo = tf.apply(vol)
    return np.ascontiguousarray(sigma_t, np.float32), np.ascontiguousarray(albedo, np.float32), \
        tuple(float(s) for s in vol.world_size_xyz)


def check_grids(grids, where: str = "scene_dict(grids=...)"):
    """Validate caller-given (sigma_t, albedo, world size) before they reach Mitsuba; return them as float32."""
    from .volumes import check_finite

    try:
        sigma_t, albedo, world = grids
    except (TypeError, ValueError):
        raise ConfigError(f"{where}: expected (sigma_t, albedo, world_size), got {type(grids).__name__}") from None
    sigma_t, albedo = np.asarray(sigma_t), np.asarray(albedo)
    if sigma_t.ndim != 3 or 0 in sigma_t.shape:
        raise ConfigError(f"{where}: sigma_t must have shape (z, y, x), got {sigma_t.shape}")
    if albedo.shape != sigma_t.shape + (3,):
        raise ConfigError(f"{where}: albedo must have shape {sigma_t.shape + (3,)} (z, y, x, RGB), got {albedo.shape}")
    for name, a in (("sigma_t", sigma_t), ("albedo", albedo)):
        if not (np.issubdtype(a.dtype, np.integer) or np.issubdtype(a.dtype, np.floating)):
            raise ConfigError(f"{where}: {name} must be a real array, got dtype {a.dtype}")
    check_finite(sigma_t, f"{where}: sigma_t (extinction per world unit)")
    check_finite(albedo, f"{where}: albedo")
    if albedo.max() > 1:
        i = np.unravel_index(int(np.argmax(albedo > 1)), albedo.shape)
        raise ConfigError(f"{where}: albedo must lie in [0, 1]; the first value above 1 is {albedo[i]!r} at "
                          f"(x, y, z) = ({i[2]}, {i[1]}, {i[0]}), channel {i[3]}")
    try:
        w = [float(x) for x in world]
    except (TypeError, ValueError):
        w = []
    if len(w) != 3 or not all(math.isfinite(x) and x > 0 for x in w):
        raise ConfigError(f"{where}: world size must be 3 positive finite numbers (x, y, z), got {world!r}")
    return np.asarray(sigma_t, np.float32), np.asarray(albedo, np.float32), tuple(w)


def medium_grids(cfg: Config):
    """(sigma_t (z,y,x) float32 per world unit, albedo (z,y,x,3) float32, world size (x,y,z))."""
    key = json.dumps({"volume": cfg.volume, "transfer": cfg.transfer, "source": cfg.source}, sort_keys=True)
    return _grids_cached(key)


# ---------------------------------------------------------------- geometry


def _normalize(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v)


def camera_pose(cfg: Config, world_size) -> tuple[list, list, list]:
    """(origin, target, up) in world units from the config's azimuth/elevation/distance about the box."""
    c = cfg.camera
    radius = 0.5 * float(np.linalg.norm(world_size))
    up = _normalize(c["up"])
    helper = np.array([1.0, 0.0, 0.0]) if abs(up[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = _normalize(helper - up * np.dot(helper, up))
    v = np.cross(up, u)
    az, el = math.radians(c["azimuth"]), math.radians(c["elevation"])
    d = math.cos(el) * (math.cos(az) * u + math.sin(az) * v) + math.sin(el) * up
    target = np.asarray(c["target"], float) * radius
    origin = target + c["distance"] * radius * d
    return origin.tolist(), target.tolist(), up.tolist()


def _phase_dict(li: dict) -> dict:
    cone = {"type": "cone_phase", "half_angle": li["ao_half_angle"]}
    if li["model"] == "ao":
        return cone
    if li["model"] == "shadow":
        return {"type": "isotropic"}
    # blendphase: weight is the weight of the second lobe
    return {"type": "blendphase", "weight": 1.0 - li["cone_weight"], "phase_0": cone,
            "phase_1": {"type": "isotropic"}}


def _emitter_dicts(li: dict) -> dict:
    em = {}
    if li["model"] in ("ao", "both") and li["ambient"] > 0:
        em["ambient"] = {"type": "constant", "radiance": {"type": "rgb", "value": [li["ambient"]] * 3}}
    if li["model"] in ("shadow", "both") and li["sun_irradiance"] > 0:
        em["sun"] = {"type": "cone_light", "direction": _normalize(li["sun_direction"]).tolist(),
                     "half_angle": li["sun_half_angle"],
                     "irradiance": {"type": "rgb", "value": [li["sun_irradiance"]] * 3}}
    return em


def integrator_dict(cfg: Config, integrator: str = "gaussian_cone", **params) -> dict:
    d = {"type": integrator, "hide_emitters": bool(cfg.lighting["hide_emitters"])}
    if integrator == "gaussian_cone":
        d.update(cfg.cone)
    if integrator == "volpath":
        d["max_depth"] = 2
    d.update(params)
    return d


def scene_dict(cfg: Config, spp: int = 4, resolution=None, integrator: str | None = "gaussian_cone",
               grids=None, sampler: str | None = None) -> dict:
    """A dict for ``mi.load_dict`` (the variant must be set and volcone registered); ``sampler`` overrides
    the config's ``camera.sampler`` (the references use ``independent``)."""
    import mitsuba as mi

    sigma_t, albedo, world = check_grids(grids) if grids is not None else medium_grids(cfg)
    T = mi.ScalarTransform4d  # double precision, as the XML parser: dict and XML scenes render identically
    w = [float(x) for x in world]
    half = [0.5 * x for x in w]
    grid_to_world = T().translate([-h for h in half]) @ T().scale(w)
    origin, target, up = camera_pose(cfg, w)
    width, height = resolution or cfg.camera["resolution"]
    scene = {
        "type": "scene",
        "sensor": {"type": "perspective", "fov": cfg.camera["fov"], "fov_axis": "smaller",
                   "to_world": T().look_at(origin=origin, target=target, up=up),
                   "film": {"type": "hdrfilm", "width": int(width), "height": int(height),
                            "rfilter": {"type": "box"}, "pixel_format": "rgb"},
                   "sampler": {"type": sampler or cfg.camera["sampler"], "sample_count": int(spp)}},
        "volume": {"type": "cube", "to_world": T().scale(half), "bsdf": {"type": "null"},
                   "interior": {"type": "heterogeneous", "scale": 1.0,
                                "sigma_t": {"type": "gridvolume", "grid": mi.VolumeGrid(sigma_t[..., None]),
                                            "to_world": grid_to_world},
                                "albedo": {"type": "gridvolume", "grid": mi.VolumeGrid(albedo),
                                           "to_world": grid_to_world},
                                "phase": _phase_dict(cfg.lighting)}},
    }
    scene.update(_emitter_dicts(cfg.lighting))
    if integrator is not None:
        scene["integrator"] = integrator_dict(cfg, integrator)
    return scene


def load_scene(cfg: Config, spp: int = 4, resolution=None, integrator: str | None = "gaussian_cone",
               sampler: str | None = None):
    import mitsuba as mi

    return mi.load_dict(scene_dict(cfg, spp=spp, resolution=resolution, integrator=integrator, sampler=sampler))


# ---------------------------------------------------------------- XML


def _xml_value(name: str, v) -> str:
    if isinstance(v, bool):
        return f'<boolean name="{name}" value="{str(v).lower()}"/>'
    if isinstance(v, int):
        return f'<integer name="{name}" value="{v}"/>'
    if isinstance(v, float):
        return f'<float name="{name}" value="{float(v)!r}"/>'
    if isinstance(v, str):
        return f'<string name="{name}" value={quoteattr(v)}/>'
    if isinstance(v, dict) and v.get("type") == "rgb":
        return f'<rgb name="{name}" value="{", ".join(repr(float(x)) for x in v["value"])}"/>'
    if isinstance(v, (list, tuple)) and len(v) == 3:
        x, y, z = (repr(float(c)) for c in v)  # float(): numpy scalars' repr is 'np.float64(...)'
        return f'<vector name="{name}" x="{x}" y="{y}" z="{z}"/>'
    raise ConfigError(f"cannot write parameter {name}={v!r} as Mitsuba XML")


def _xml_plugin(tag: str, d: dict, indent: str, name: str | None = None) -> str:
    attrs = f' type="{d["type"]}"' + (f' name="{name}"' if name else "")
    lines = [f"{indent}<{tag}{attrs}>"]
    for k, v in d.items():
        if k == "type":
            continue
        if isinstance(v, dict) and "type" in v and v["type"] != "rgb":
            lines.append(_xml_plugin("phase", v, indent + "    ", name=k))
        else:
            lines.append(indent + "    " + _xml_value(k, v))
    lines.append(f"{indent}</{tag}>")
    return "\n".join(lines)


def write_scene_xml(cfg: Config, folder: str | Path, spp: int = 4, resolution=None,
                    integrator: str = "gaussian_cone") -> Path:
    """Write ``scene.xml`` with ``sigma_t.vol`` and ``albedo.vol`` into ``folder``; return the XML path.

    ``mi.load_file(path)`` renders it after ``volcone.register()``. Files are written atomically.
    """
    from .volumes import write_vol

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    sigma_t, albedo, world = medium_grids(cfg)
    write_vol(folder / "sigma_t.vol", sigma_t[..., None], (0, 0, 0), (1, 1, 1))
    write_vol(folder / "albedo.vol", albedo, (0, 0, 0), (1, 1, 1))
    w = [float(x) for x in world]
    half = [0.5 * x for x in w]
    origin, target, up = camera_pose(cfg, w)
    width, height = resolution or cfg.camera["resolution"]
    f = lambda v: ", ".join(repr(float(x)) for x in v)  # noqa: E731
    grid_tf = (f'<transform name="to_world"><scale value="{f(w)}"/>'
               f'<translate value="{f([-h for h in half])}"/></transform>')
    parts = ['<scene version="3.0.0">',
             f'    <!-- volcone config {cfg.name} ({cfg.source}) -->',
             _xml_plugin("integrator", integrator_dict(cfg, integrator), "    "),
             f'''    <sensor type="perspective">
        <float name="fov" value="{cfg.camera['fov']!r}"/>
        <string name="fov_axis" value="smaller"/>
        <transform name="to_world"><lookat origin="{f(origin)}" target="{f(target)}" up="{f(up)}"/></transform>
        <sampler type="{cfg.camera['sampler']}"><integer name="sample_count" value="{int(spp)}"/></sampler>
        <film type="hdrfilm"><integer name="width" value="{int(width)}"/><integer name="height" value="{int(height)}"/>
            <string name="pixel_format" value="rgb"/><rfilter type="box"/></film>
    </sensor>''',
             f'''    <shape type="cube">
        <transform name="to_world"><scale value="{f(half)}"/></transform>
        <bsdf type="null"/>
        <medium type="heterogeneous" name="interior">
            <float name="scale" value="1.0"/>
            <volume type="gridvolume" name="sigma_t"><string name="filename" value="sigma_t.vol"/>{grid_tf}</volume>
            <volume type="gridvolume" name="albedo"><string name="filename" value="albedo.vol"/>{grid_tf}</volume>
{_xml_plugin("phase", _phase_dict(cfg.lighting), " " * 12)}
        </medium>
    </shape>''']
    for name, em in _emitter_dicts(cfg.lighting).items():
        parts.append(_xml_plugin("emitter", em, "    ", name=None))
    parts.append("</scene>\n")
    from .images import atomic_write

    out = folder / "scene.xml"
    with atomic_write(out) as tmp:
        Path(tmp).write_text("\n".join(parts))
    return out
