"""From a :class:`volcone.config.Config` to a Mitsuba scene: as a dict for ``mi.load_dict`` or as XML + .vol files.

The volume occupies the box [-W/2, W/2] (W = dims x spacing, world units) as the ``heterogeneous`` interior
medium of a ``cube`` with a ``null`` BSDF. The lighting models (see README, "The model"):

- ``ao``: ``constant`` emitter (radiance ``ambient``) and phase ``cone_phase`` (directional occlusion);
- ``shadow``: ``cone_light`` (a sun of ``sun_half_angle``), or a ``point`` light at ``point_light``, and phase
  ``isotropic``;
- ``both``: both emitters and a ``blendphase`` of ``cone_phase`` (weight ``cone_weight``) and ``isotropic``.
"""
from __future__ import annotations

import functools
import json
import math
import re
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from .config import Config, ConfigError
from .vectors import unit

# ---------------------------------------------------------------- grids


@functools.lru_cache(maxsize=4)
def _grids_cached(key: str):
    d = json.loads(key)
    from . import procedural, volumes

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
    tf = transfer_function(d["transfer"], vol, src)
    sigma_t, albedo = tf.apply(vol)
    return np.ascontiguousarray(sigma_t, np.float32), np.ascontiguousarray(albedo, np.float32), \
        tuple(float(s) for s in vol.world_size_xyz)


def transfer_function(table: dict, volume, source: str = "<dict>"):
    """The :class:`~volcone.transfer.TransferFunction` of a config's ``[transfer]`` table: its control points,
    a ParaView JSON (``paraview``, relative to the config's folder) or the histogram default (``auto``)."""
    from . import transfer

    where = f"{source}: [transfer]"
    t = dict(table)
    paraview, pv_name, unit, auto = (t.pop(k, None) for k in ("paraview", "paraview_name", "unit_distance", "auto"))
    if auto:
        tf = transfer.default_for(volume)
        tf.density_scale = float(t.get("density_scale", 1.0))
        return tf
    if paraview is not None:
        path = Path(paraview)
        if not path.is_absolute() and source not in ("<dict>", ""):
            path = Path(source).parent / path
        return transfer.from_paraview(path, pv_name, unit_distance=unit or 1.0,
                                      density_scale=float(t.get("density_scale", 1.0)), where=where)
    return transfer.TransferFunction.from_dict({k: v for k, v in t.items() if v is not None}, where=where)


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


def camera_pose(cfg: Config, world_size) -> tuple[list, list, list]:
    """(origin, target, up) in world units from the config's azimuth/elevation/distance about the box."""
    c = cfg.camera
    radius = 0.5 * float(np.linalg.norm(world_size))
    up = unit(c["up"], "[camera] up")
    helper = np.array([1.0, 0.0, 0.0]) if abs(up[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = unit(helper - up * np.dot(helper, up))
    v = np.cross(up, u)
    az, el = math.radians(c["azimuth"]), math.radians(c["elevation"])
    d = math.cos(el) * (math.cos(az) * u + math.sin(az) * v) + math.sin(el) * up
    target = np.asarray(c["target"], float) * radius
    origin = target + c["distance"] * radius * d
    return origin.tolist(), target.tolist(), up.tolist()


def camera_inside(origin, half) -> bool:
    """Whether the camera's ``origin`` (world units) lies inside the box of half-sides ``half`` centred at 0."""
    return bool(np.all(np.abs(np.asarray(origin, float)) < np.asarray(half, float)))


def sensor_in_medium(cfg: Config, world_size) -> bool:
    """Whether ``cfg``'s camera lies inside the medium's box of size ``world_size`` (x, y, z): its scene's
    sensor then names the medium (:func:`scene_dict`)."""
    return camera_inside(camera_pose(cfg, world_size)[0], [0.5 * float(x) for x in world_size])


def medium_dict(scene: dict) -> dict:
    """The medium's dict in a :func:`scene_dict`: the box's interior, or the top-level ``medium`` it refers
    to where the camera is inside the box."""
    inner = scene["volume"]["interior"]
    return scene[inner["id"]] if inner.get("type") == "ref" else inner


def _phase_dict(li: dict) -> dict:
    cone = {"type": "cone_phase", "half_angle": li["ao_half_angle"]}
    if li["model"] == "ao":
        return cone
    if li["model"] == "shadow":
        return {"type": "isotropic"}
    # blendphase: weight is the weight of the second lobe
    return {"type": "blendphase", "weight": 1.0 - li["cone_weight"], "phase_0": cone,
            "phase_1": {"type": "isotropic"}}


#: the lat-long size (width, height) of a config's clear sky image: texels of 0.35 degrees
SKY_RES = (1024, 512)


@functools.lru_cache(maxsize=4)
def _clear_sky_image(up: tuple, to_sun: tuple, radiance: float, sun_half_angle: float, sun_irradiance: float):
    """:func:`.sky.clear_sky` at SKY_RES, kept (read-only) for the next scene of the same config (0.2 s each)."""
    from .sky import clear_sky

    img = clear_sky(np.array(up), np.array(to_sun), *SKY_RES, sky_radiance=radiance,
                    sun_half_angle_deg=sun_half_angle, sun_irradiance=sun_irradiance)
    img.flags.writeable = False
    return img


def _clear_sky_dict(li: dict, up) -> dict:
    """A config's ``sky = "clear"``: an ``envmap`` of :func:`.sky.clear_sky` (its up the camera's), the sun in it."""
    import mitsuba as mi

    from .sky import sky_to_world

    to_sun = -unit(li["sun_direction"], "[lighting] sun_direction")
    img = np.array(_clear_sky_image(tuple(float(x) for x in up), tuple(float(x) for x in to_sun),
                                    float(li["ambient"]), float(li["sun_half_angle"]), float(li["sun_irradiance"])))
    m = np.eye(4)
    m[:3, :3] = sky_to_world(up)
    return {"type": "envmap", "bitmap": mi.Bitmap(img), "to_world": mi.ScalarTransform4d(m.tolist())}


def _emitter_dicts(li: dict, radius: float, up=(0.0, 0.0, 1.0)) -> dict:
    """The config's lights; ``radius``: half the box's diagonal (world), the unit of ``point_light``; ``up``:
    the zenith of a clear sky."""
    if li.get("sky", "constant") == "clear":
        return {"ambient": _clear_sky_dict(li, up)}
    em = {}
    if li["model"] in ("ao", "both") and li["ambient"] > 0:
        em["ambient"] = {"type": "constant", "radiance": {"type": "rgb", "value": [li["ambient"]] * 3}}
    if li["model"] not in ("shadow", "both") or not li["sun_irradiance"] > 0:
        return em
    if li.get("point_light") is not None:
        import mitsuba as mi

        pos = np.asarray(li["point_light"], float) * radius
        intensity = li["sun_irradiance"] * float(pos @ pos)  # E = I / r^2 at the box's centre
        em["sun"] = {"type": "point", "to_world": mi.ScalarTransform4d().translate(pos.tolist()),
                     "intensity": {"type": "rgb", "value": [intensity] * 3}}
    else:
        direction = unit(li["sun_direction"], "[lighting] sun_direction")
        em["sun"] = {"type": "cone_light", "direction": direction.tolist(),
                     "half_angle": li["sun_half_angle"],
                     "irradiance": {"type": "rgb", "value": [li["sun_irradiance"]] * 3}}
    return em


def surface_dicts(cfg: Config, world_size, up) -> dict:
    """The config's ``[surfaces]`` as Mitsuba shapes: a diffuse ``rectangle`` floor under the box (normal
    ``up``, ``floor_gap`` x the box's largest side below its lowest point along ``up``) and a diffuse mesh."""
    import mitsuba as mi

    su, out = cfg.surfaces, {}
    size = max(float(x) for x in world_size)
    if su["floor"]:
        n = unit(up, "[camera] up")
        below = 0.5 * float(np.dot(np.abs(n), world_size)) + su["floor_gap"] * size
        T = mi.ScalarTransform4d
        # the rectangle's +z normal onto up, its centre `below` under the box's centre
        frame = T().look_at(origin=(-below * n).tolist(), target=(-below * n + n).tolist(),
                            up=[1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
        out["floor"] = {"type": "rectangle", "to_world": frame @ T().scale([0.5 * su["floor_size"] * size] * 3),
                        "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [su["floor_albedo"]] * 3}}}
    if su["mesh"] is not None:
        path = Path(su["mesh"])
        if not path.is_absolute() and cfg.source not in ("<dict>", ""):
            path = Path(cfg.source).parent / path
        if not path.is_file():
            raise ConfigError(f"{cfg.source}: [surfaces] mesh: no file {path}")
        out["mesh"] = {"type": path.suffix.lower()[1:], "filename": str(path.resolve()),
                       "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [su["mesh_albedo"]] * 3}}}
    return out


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
    if camera_inside(origin, half):  # Mitsuba's convention: a sensor inside a medium names it, else its
        scene["medium"] = scene["volume"].pop("interior")  # rays start in vacuum and see nothing (black)
        scene["volume"]["interior"] = {"type": "ref", "id": "medium"}
        scene["sensor"]["medium"] = {"type": "ref", "id": "medium"}
    scene.update(_emitter_dicts(cfg.lighting, 0.5 * float(np.linalg.norm(w)), up))
    scene.update(surface_dicts(cfg, w, up))
    if integrator is not None:
        scene["integrator"] = integrator_dict(cfg, integrator)
    return scene


def load_scene(cfg: Config, spp: int = 4, resolution=None, integrator: str | None = "gaussian_cone",
               sampler: str | None = None):
    import mitsuba as mi

    return mi.load_dict(scene_dict(cfg, spp=spp, resolution=resolution, integrator=integrator, sampler=sampler))


# ---------------------------------------------------------------- XML

#: Tags of volcone's Python plugins, which Mitsuba's plugin manager does not know the kind of.
PLUGIN_TAGS = {"cone_phase": "phase", "cone_light": "emitter", "gaussian_cone": "integrator",
               "cone_mc": "integrator", "voxel_cone": "integrator", "sat": "integrator", "slice_dos": "integrator"}
#: The XML tag of a nested plugin by the name of the parameter that holds it, where its type does not say.
_KEY_TAGS = {"integrator": "integrator", "sensor": "sensor", "film": "film", "sampler": "sampler",
             "rfilter": "rfilter", "bsdf": "bsdf", "interior": "medium", "exterior": "medium",
             "phase": "phase", "phase_0": "phase", "phase_1": "phase", "sigma_t": "volume", "albedo": "volume"}
#: Integrator parameters the exported XML declares as ``<default>``s (settable with ``-D name=value``).
MAIN_KNOBS = {"gaussian_cone": ("preset", "split", "shadow_split"), "volpath": ("max_depth",),
              "cone_mc": ("split",), "voxel_cone": ("split",)}
#: The ``<default>`` names of the film size and the sample count, as in Mitsuba's example scenes.
RESOLUTION_PARAMS, SPP_PARAM = ("resx", "resy"), "spp"


def _plugin_tag(plugin: str, key: str) -> str:
    import mitsuba as mi

    if plugin in PLUGIN_TAGS:
        return PLUGIN_TAGS[plugin]
    kind = str(mi.PluginManager.instance().plugin_type(plugin)).split(".")[-1]
    tag = {"Shape": "shape", "BSDF": "bsdf", "Medium": "medium", "PhaseFunction": "phase", "Volume": "volume",
           "Emitter": "emitter", "Sensor": "sensor", "Film": "film", "Sampler": "sampler", "Integrator": "integrator",
           "ReconstructionFilter": "rfilter", "Texture": "texture"}.get(kind) or _KEY_TAGS.get(key)
    if tag is None:
        raise ConfigError(f"cannot write plugin {plugin!r} (parameter {key!r}) as Mitsuba XML: unknown plugin kind")
    return tag


class XmlParam:
    """A value written as ``$name`` with ``<default name="name" value="..."/>`` at the top of the scene."""

    def __init__(self, name: str, value):
        self.name, self.value = name, value


def _fmt(v) -> str:
    return repr(float(v))  # float(): numpy scalars' repr is 'np.float64(...)'


def _xml_property(name: str, v, defaults: dict) -> str:
    if isinstance(v, XmlParam):
        defaults[v.name] = v.value
        text = _xml_property(name, v.value, {})
        return re.sub(r'value="[^"]*"', f'value="${v.name}"', text, count=1)
    if isinstance(v, bool):
        return f'<boolean name="{name}" value="{str(v).lower()}"/>'
    if isinstance(v, (int, np.integer)):
        return f'<integer name="{name}" value="{int(v)}"/>'
    if isinstance(v, (float, np.floating)):
        return f'<float name="{name}" value="{_fmt(v)}"/>'
    if isinstance(v, str):
        return f'<string name="{name}" value={quoteattr(v)}/>'
    if isinstance(v, dict) and v.get("type") == "rgb":
        return f'<rgb name="{name}" value="{", ".join(_fmt(x) for x in v["value"])}"/>'
    if hasattr(v, "matrix"):  # mi.ScalarTransform4d / 4f
        m = np.array(v.matrix, dtype=np.float64).reshape(4, 4)
        return f'<transform name="{name}"><matrix value="{" ".join(_fmt(x) for x in m.ravel())}"/></transform>'
    if isinstance(v, (list, tuple)) and len(v) == 3 and all(isinstance(c, (int, float, np.number)) for c in v):
        x, y, z = (_fmt(c) for c in v)
        return f'<vector name="{name}" x="{x}" y="{y}" z="{z}"/>'
    raise ConfigError(f"cannot write parameter {name}={v!r} as Mitsuba XML")


def _xml_plugin(key: str, d: dict, indent: str, defaults: dict, top: bool = False) -> list[str]:
    tag = _plugin_tag(d["type"], key)
    ident = "" if tag in ("integrator", "sensor") and top else (f' id="{key}"' if top else f' name="{key}"')
    inner = []
    for k, v in d.items():
        if k == "type":
            continue
        if isinstance(v, dict) and v.get("type") == "ref":
            inner.append(f'{indent}    <ref name="{k}" id="{v["id"]}"/>')
        elif isinstance(v, dict) and "type" in v and v["type"] != "rgb":
            inner += _xml_plugin(k, v, indent + "    ", defaults)
        else:
            inner.append(indent + "    " + _xml_property(k, v, defaults))
    if not inner:
        return [f'{indent}<{tag} type="{d["type"]}"{ident}/>']
    return [f'{indent}<{tag} type="{d["type"]}"{ident}>'] + inner + [f"{indent}</{tag}>"]


def dict_to_xml(scene: dict, comment: str | None = None) -> str:
    """A ``mi.load_dict`` scene dict as Mitsuba XML (version 3.0.0): the same plugins, parameters and values.

    Values may be bools, ints, floats, strings, RGB dicts, 3-vectors, ``mi.ScalarTransform4*`` (written as
    their matrix, so XML and dict scenes are the same to the last bit) and :class:`XmlParam` (written as
    ``$name`` with a ``<default>``). Objects such as ``mi.VolumeGrid`` cannot be written: give such a
    volume a ``filename`` instead.
    """
    if scene.get("type") != "scene":
        raise ConfigError(f"dict_to_xml: expected a scene dict (type 'scene'), got type {scene.get('type')!r}")
    defaults: dict = {}
    body = []
    # Mitsuba's own scenes start with these; an object that others refer to (<ref id=...>) before them
    referenced = _referenced_ids(scene)
    first = [k for k in scene if k in referenced] + [k for k in ("integrator", "sensor") if k in scene]
    for k in first + [k for k in scene if k not in first]:
        v = scene[k]
        if k == "type":
            continue
        if not (isinstance(v, dict) and "type" in v):
            raise ConfigError(f"dict_to_xml: top-level entry {k!r} is not a plugin dict")
        body += _xml_plugin(k, v, "    ", defaults, top=True)
    head = ['<scene version="3.0.0">'] + ([f"    <!-- {comment} -->"] if comment else [])
    head += [f'    <default name="{n}" value={quoteattr(str(_default_text(val)))}/>' for n, val in defaults.items()]
    return "\n".join(head + body + ["</scene>", ""])


def _referenced_ids(d: dict) -> set:
    """The ids of every ``{"type": "ref", "id": ...}`` nested in the dict ``d``."""
    out = set()
    for v in d.values():
        if isinstance(v, dict):
            out |= {v["id"]} if v.get("type") == "ref" else _referenced_ids(v)
    return out


def _default_text(v) -> str:
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, (float, np.floating)):
        return _fmt(v)
    return str(v)


def integrator_option(integrator, name: str):
    """An integrator's parameter value as loaded: its attribute, or that of its ``options`` (None if neither)."""
    v = getattr(integrator, name, None)
    if v is None:
        v = getattr(getattr(integrator, "options", None), name, None)
    return v


def _knob_defaults(name: str, given: dict) -> dict:
    """The integrator's main knobs (:data:`MAIN_KNOBS`) with their values: given, else the plugin's own."""
    knobs = MAIN_KNOBS.get(name, ())
    out = {k: given[k] for k in knobs if k in given}
    missing = [k for k in knobs if k not in given]
    if missing:
        import mitsuba as mi

        try:
            obj = mi.load_dict(dict(given))
        except Exception:  # an integrator that cannot be built here: declare only what the config gives
            obj = None
        for k in missing:
            v = integrator_option(obj, k)
            if isinstance(v, (bool, int, float, str)):
                out[k] = v
    return {k: out[k] for k in knobs if k in out}


def write_scene_xml(cfg: Config, folder: str | Path, spp: int = 4, resolution=None,
                    integrator: str = "gaussian_cone") -> Path:
    """Write ``scene.xml`` with ``sigma_t.vol`` and ``albedo.vol`` into ``folder``; return the XML path.

    The XML is :func:`dict_to_xml` of :func:`scene_dict` (the dict ``load_scene`` gives Mitsuba), with the
    grids written by ``mi.VolumeGrid.write`` and referenced by file name, and ``<default>``s for the film
    size (``resx``, ``resy``), the sample count (``spp``) and the integrator's main knobs
    (:data:`MAIN_KNOBS`), so ``mi.load_file(path, spp=64)`` or ``volcone render scene.xml -D spp=64``
    change them. ``mi.load_file(path)`` renders it after ``volcone.register()``. Files are written atomically.
    """
    from .images import atomic_write

    folder = Path(folder)
    d = scene_dict(cfg, spp=spp, resolution=resolution, integrator=integrator)
    film, sampler = d["sensor"]["film"], d["sensor"]["sampler"]
    film["width"] = XmlParam(RESOLUTION_PARAMS[0], film["width"])
    film["height"] = XmlParam(RESOLUTION_PARAMS[1], film["height"])
    sampler["sample_count"] = XmlParam(SPP_PARAM, sampler["sample_count"])
    integ = d["integrator"]
    for k, v in _knob_defaults(integrator, integ).items():
        integ[k] = XmlParam(k, v)
    grids = {}
    for name in ("sigma_t", "albedo"):
        vol = medium_dict(d)[name]
        grids[name] = vol.pop("grid")
        vol["filename"] = f"{name}.vol"
    images = {}
    for key, em in d.items():
        if isinstance(em, dict) and em.get("type") == "envmap" and "bitmap" in em:
            images[f"{key}.exr"] = em.pop("bitmap")
            em["filename"] = f"{key}.exr"
    text = dict_to_xml(d, comment=f"volcone config {cfg.name} ({cfg.source})")  # before writing anything
    folder.mkdir(parents=True, exist_ok=True)
    for name, grid in grids.items():
        with atomic_write(folder / f"{name}.vol") as tmp:
            grid.write(str(tmp))
    for name, bitmap in images.items():
        with atomic_write(folder / name) as tmp:
            bitmap.write(str(tmp))
    out = folder / "scene.xml"
    with atomic_write(out) as tmp:
        Path(tmp).write_text(text)
    return out


# ---------------------------------------------------------------- reading XML scenes

_DEFAULT_RE = re.compile(r"<default\s+name\s*=\s*[\"']([^\"']+)[\"']\s+value\s*=\s*[\"']([^\"']*)[\"']")
_REF_RE = re.compile(r"\$(\w+)")


def xml_parameters(path: str | Path) -> dict:
    """The ``$name`` parameters of a Mitsuba XML file: ``{name: default value or None}`` (None: no default)."""
    text = Path(path).read_text(errors="replace")
    params = {m.group(1): m.group(2) for m in _DEFAULT_RE.finditer(text)}
    for m in _REF_RE.finditer(text):
        params.setdefault(m.group(1), None)
    return params


def load_xml_scene(path: str | Path, params: dict | None = None, resolution=None):
    """``mi.load_file(path, **params)``, with the film of the first sensor set to ``resolution`` (W, H) if given.

    Where the scene declares :data:`RESOLUTION_PARAMS` they are set; otherwise the film's width and height
    are rewritten in a copy of the XML (its relative file names made absolute), loaded from a string.
    """
    import mitsuba as mi

    path = Path(path)
    params = {k: (str(v).lower() if isinstance(v, bool) else str(v)) for k, v in (params or {}).items()}
    if resolution is None:
        return mi.load_file(str(path), **params)
    declared = xml_parameters(path)
    if all(n in declared for n in RESOLUTION_PARAMS):
        params.update(zip(RESOLUTION_PARAMS, (str(int(x)) for x in resolution)))
        return mi.load_file(str(path), **params)
    import xml.etree.ElementTree as ET

    root = ET.fromstring(path.read_text())
    film = root.find("sensor/film")
    if film is None:
        sensor = root.find("sensor")
        if sensor is None:
            raise ConfigError(f"{path}: --res needs a <sensor> in the scene, it has none")
        film = ET.SubElement(sensor, "film", {"type": "hdrfilm"})
    for name, value in zip(("width", "height"), resolution):
        el = next((e for e in film if e.get("name") == name), None)
        if el is None:
            el = ET.SubElement(film, "integer", {"name": name})
        el.tag = "integer"
        el.set("value", str(int(value)))
    for el in root.iter():  # the copy is loaded from a string: its relative file names are made absolute
        v = el.get("value") if el.get("name") == "filename" or el.tag == "include" else None
        v = el.get("filename") if el.tag == "include" else v
        if v and "$" not in v and not Path(v).is_absolute():
            el.set("filename" if el.tag == "include" else "value", str(path.parent.resolve() / v))
    return mi.load_string(ET.tostring(root, encoding="unicode"), **params)
