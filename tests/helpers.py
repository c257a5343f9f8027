"""Helpers shared by the tests: rendering with a named integrator, scenes of the configs, error chains."""
from __future__ import annotations

import numpy as np

#: volpath as the single-scattering ground truth (max_depth 2 = one scattering event, emitters hidden)
VOLPATH = {"type": "volpath", "max_depth": 2, "hide_emitters": True}


def exception_chain(exc) -> list[BaseException]:
    """An exception and its causes, outermost first (mi.render wraps a plugin's own error)."""
    out = []
    while exc is not None and exc not in out:
        out.append(exc)
        exc = exc.__cause__ or exc.__context__
    return out


def error_chain(exc) -> str:
    """All messages of an exception and its causes, joined."""
    return " | ".join(str(e) for e in exception_chain(exc))


def render_with(integrator, scene, spp=4, seed=0, **params) -> np.ndarray:
    """Render `scene` with `integrator`: (h, w, 3) float64.

    `integrator`: a plugin name or a plugin dict (loaded with `params` added), or a loaded integrator (then
    `params` must be empty; a test that inspects the integrator's caches keeps it across renders).
    """
    import mitsuba as mi

    if isinstance(integrator, (str, dict)):
        d = {"type": integrator} if isinstance(integrator, str) else dict(integrator)
        integrator = mi.load_dict({**d, **params})
    elif params:
        raise TypeError(f"render_with: parameters {sorted(params)} given with an already loaded integrator")
    return np.array(mi.render(scene, integrator=integrator, spp=spp, seed=seed), np.float64)[..., :3]


def config_scene(config, res=16, **tables):
    """The scene of a config (a name under configs/ or a Config) at res x res without an integrator, with
    some of its tables updated (Config.replace), e.g. ``config_scene("bonsai", volume={"downsample": 8})``."""
    from volcone.config import load_config
    from volcone.scene import load_scene

    cfg = load_config(config) if isinstance(config, str) else config
    return load_scene(cfg.replace(**tables) if tables else cfg, resolution=(res, res), integrator=None)


def camera_inside_scene(sensor_in_medium: bool):
    """A camera inside a moderately dense cube of fog (AO model: a cone_phase lobe, a constant sky), with the
    fog as the sensor's ``medium`` or without one (Mitsuba's rays then leave the cube through a face)."""
    import mitsuba as mi

    T = mi.ScalarTransform4f
    g = np.full((16, 16, 16, 1), 2.0, np.float32)
    med = {"type": "heterogeneous", "albedo": 0.8, "phase": {"type": "cone_phase", "half_angle": 20.0},
           "sigma_t": {"type": "gridvolume", "grid": mi.VolumeGrid(g),
                       "to_world": T().translate([-1, -1, -1]) @ T().scale(2)}}
    sensor = {"type": "perspective", "fov": 60,
              "to_world": T().look_at(origin=[0.2, -0.5, 0.1], target=[0, 1, 0], up=[0, 0, 1]),
              "film": {"type": "hdrfilm", "width": 8, "height": 8, "rfilter": {"type": "box"}},
              "sampler": {"type": "independent", "sample_count": 1}}
    if sensor_in_medium:
        sensor["medium"] = {"type": "ref", "id": "fog"}
    return mi.load_dict({"type": "scene", "fog": med, "sensor": sensor,
                         "sky": {"type": "constant", "radiance": 1.0},
                         "box": {"type": "cube", "bsdf": {"type": "null"}, "interior": {"type": "ref", "id": "fog"}}})
