"""Rendering a config with any integrator, with honest timings (first render vs warm), and its reference."""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from .config import Config


@dataclass
class Timed:
    image: np.ndarray  # (h, w, 3) float32 linear RGB
    seconds: float


def _render_once(scene, integrator, spp: int, seed: int) -> Timed:
    import drjit as dr
    import mitsuba as mi

    t0 = time.perf_counter()
    img = mi.render(scene, integrator=integrator, spp=spp, seed=seed)
    dr.eval(img)
    dr.sync_thread()
    img = np.array(img, dtype=np.float32)[..., :3]
    return Timed(img, time.perf_counter() - t0)


def render_config(cfg: Config, integrator: str = "gaussian_cone", spp: int = 4, resolution=None,
                  params: dict | None = None, seed: int = 0, warm_runs: int = 1):
    """Render ``cfg``; return (image, first_seconds, warm_seconds or None).

    The first render includes scene set-up, the integrator's precomputation and kernel compilation; the
    warm render repeats it with the same inputs (Dr.Jit's kernel cache and the integrator's caches hot).
    """
    import mitsuba as mi

    from .scene import integrator_dict, load_scene

    scene = load_scene(cfg, spp=spp, resolution=resolution, integrator=None)
    integ = mi.load_dict(integrator_dict(cfg, integrator, **(params or {})))
    first = _render_once(scene, integ, spp, seed)
    warm = None
    for _ in range(warm_runs):
        warm = _render_once(scene, integ, spp, seed)
    return first.image, first.seconds, (warm.seconds if warm else None)


def reference_payload(cfg: Config, resolution) -> dict:
    """Everything that changes volpath's image of a config (the cone parameters do not)."""
    d = cfg.to_dict()
    d.pop("cone", None)
    d.pop("reference", None)
    d.pop("description", None)
    d.pop("paper", None)
    d["camera"]["resolution"] = list(resolution)
    d["camera"].pop("sampler", None)  # references always use the independent sampler
    return d


def reference_for(cfg: Config, resolution=None, max_spp=None, spp_per_batch=None, target_rel_noise=None,
                  max_time_s=None, progress=True, cache_root=None):
    """The cached volpath (max_depth=2) reference of ``cfg`` (rendered or continued as needed)."""
    from .paths import cache_dir
    from .reference.groundtruth import render_reference
    from .scene import load_scene

    res = tuple(resolution or cfg.camera["resolution"])
    r = cfg.reference
    return render_reference(
        lambda: load_scene(cfg, spp=1, resolution=res, integrator=None, sampler="independent"),
        reference_payload(cfg, res),
        cache_root=cache_root or (cache_dir() / "reference"),
        spp_per_batch=spp_per_batch or r["spp_per_batch"], max_spp=max_spp or r["max_spp"],
        target_rel_noise=(target_rel_noise if target_rel_noise is not None else (r["target_rel_noise"] or None)),
        max_time_s=max_time_s, hide_emitters=bool(cfg.lighting["hide_emitters"]), progress=progress)
