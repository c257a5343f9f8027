"""The cached volpath (max_depth=2) ground truth of a volcone config: its cache key and its render.

This is the layer above :mod:`volcone` (volumes, configs, scenes): it builds the config's scene with the
independent sampler and hands it to :func:`volcone.reference.groundtruth.render_reference`.
"""
from __future__ import annotations

from volcone.config import DEFAULTS, Config

_LATER_TRANSFER_KEYS = ("paraview", "paraview_name", "unit_distance", "auto")
_LATER_LIGHTING_KEYS = ("point_light", "sky")

__all__ = ["reference_payload", "reference_for", "default_estimator", "scaled_keys", "object_region",
           "reference_on_object", "REGION_NOISE"]

#: the relative noise on the object of the reference that places the object of a scene whose background is
#: seen (:func:`object_region`): it only places the 2 % threshold
REGION_NOISE = 0.05


def default_estimator(cfg: Config) -> str:
    """``"grid"`` (volpath_grid: volpath's expectation, cheaper per unit of noise) where it can render ``cfg``,
    else ``"volpath"``: volpath_grid renders only the medium's cube, not a ``[surfaces]`` floor or mesh."""
    s = cfg.surfaces
    return "volpath" if (s["floor"] or s["mesh"]) else "grid"


def reference_payload(cfg: Config, resolution) -> dict:
    """Everything that changes volpath's image of a config (the cone parameters do not): the cache key's payload."""
    from volcone.scene import medium_grids, sensor_in_medium

    d = cfg.to_dict()
    d.pop("cone", None)
    d.pop("reference", None)
    d.pop("description", None)
    d.pop("paper", None)
    d["camera"]["resolution"] = list(resolution)
    d["camera"].pop("sampler", None)  # references always use the independent sampler
    if sensor_in_medium(cfg, medium_grids(cfg)[2]):  # its scene names it (before: black, and cached so)
        d["camera"]["inside_medium"] = True
    for table, keys in (("transfer", _LATER_TRANSFER_KEYS), ("lighting", _LATER_LIGHTING_KEYS)):
        for k in keys:  # keys added after references were cached: left out at their defaults,
            if d[table].get(k) == DEFAULTS[table][k]:  # so the caches of existing configs stay valid
                d[table].pop(k, None)
    return d


def scaled_keys(cfg: Config, resolution, factors, estimator: str, spp_per_batch: int | None = None) -> dict:
    """{factor: the reference key of ``cfg`` at ``factor`` times ``resolution`` (W, H)}: where a reference that
    box-downsamples to ``resolution`` would be stored (``spp_per_batch`` defaults to the config's)."""
    from .groundtruth import reference_key

    w, h = resolution
    return {f: reference_key(reference_payload(cfg, (w * f, h * f)), hide_emitters=bool(cfg.lighting["hide_emitters"]),
                             spp_per_batch=spp_per_batch or cfg.reference["spp_per_batch"], estimator=estimator)
            for f in factors}


def reference_for(cfg: Config, resolution=None, max_spp=None, spp_per_batch=None, target_rel_noise=None,
                  max_time_s=None, progress=True, cache_root=None, estimator="volpath", noise_region="image",
                  use_committed=True):
    """The cached volpath (max_depth=2) reference of ``cfg`` (rendered or continued as needed).

    ``resolution`` (W, H) defaults to the config's; the other limits default to its ``[reference]`` table.
    ``estimator`` (``volpath`` or ``grid``) and ``noise_region`` (``image`` or ``object``) are
    :func:`~volcone.reference.groundtruth.render_reference`'s; a committed reference of the same key
    (``reference/references/``) is used when the cache has none (unless ``use_committed`` is false). Returns
    :class:`volcone.reference.groundtruth.Reference`.
    """
    from volcone.paths import cache_dir
    from volcone.scene import load_scene

    from .groundtruth import MIN_BATCHES, committed_downsampled, committed_root, render_reference

    res = tuple(resolution or cfg.camera["resolution"])
    r = cfg.reference
    spp_per_batch = spp_per_batch or r["spp_per_batch"]
    max_spp = max_spp or r["max_spp"]
    target_rel_noise = target_rel_noise if target_rel_noise is not None else (r["target_rel_noise"] or None)
    hide = bool(cfg.lighting["hide_emitters"])
    if use_committed and cache_root is None:  # a committed reference at 2x or 4x, averaged down: exact (box
        # filter) and about 2-4x less noisy than one rendered at this size
        keys = scaled_keys(cfg, res, (2, 4), estimator, spp_per_batch)
        hit = committed_downsampled(committed_root(), keys, max_spp, target_rel_noise, MIN_BATCHES, noise_region)
        if hit is not None:
            return hit
    return render_reference(
        lambda: load_scene(cfg, spp=1, resolution=res, integrator=None, sampler="independent"),
        reference_payload(cfg, res),
        cache_root=cache_root or (cache_dir() / "reference"),
        spp_per_batch=spp_per_batch, max_spp=max_spp, target_rel_noise=target_rel_noise,
        max_time_s=max_time_s, hide_emitters=hide, progress=progress,
        estimator=estimator, noise_region=noise_region, committed=committed_root() if use_committed else None)


def object_region(cfg: Config, ref_mean, resolution, estimator: str, progress=False, use_committed=True):
    """(h, w) bool: the pixels a scene's error is measured on, :func:`~.groundtruth.object_mask` of its
    reference; for a scene whose background is seen, of the same scene with the background hidden (its
    reference rendered to :data:`REGION_NOISE`): the background's own pixels (exact for any estimator,
    and bright) are otherwise most of the mask and dilute the error (two scenes of ``volcone sweep --wide
    --seed 14`` read 0.0000 at 64 spp that way)."""
    from .groundtruth import object_mask

    if cfg.lighting["hide_emitters"]:
        return object_mask(ref_mean)
    hidden = reference_for(cfg.replace(lighting={"hide_emitters": True}), resolution=resolution,
                           max_spp=1 << 16, target_rel_noise=REGION_NOISE, noise_region="object",
                           estimator=estimator, progress=progress, use_committed=use_committed)
    return object_mask(hidden.mean)


def reference_on_object(cfg: Config, resolution, ref_noise: float, progress=False, max_spp: int = 1 << 18,
                        use_committed=True):
    """(reference, mask, its noise there): ``cfg``'s reference and :func:`object_region`, the reference
    rendered on (cached) until its relative noise there is at most ``ref_noise``. The harness stops a
    reference by its noise over :func:`~.groundtruth.object_mask` of its own image: the region itself where
    the background is hidden, but for a seen background one that holds the background too, so there its
    target is lowered by the ratio of the two noises (both fall as 1 / sqrt(spp))."""
    from .groundtruth import rel_noise_on

    est = default_estimator(cfg)

    def rendered_to(target):
        return reference_for(cfg, resolution=resolution, max_spp=max_spp, target_rel_noise=target,
                             noise_region="object", estimator=est, progress=progress, use_committed=use_committed)

    ref = rendered_to(ref_noise)
    mask = object_region(cfg, ref.mean, resolution, est, progress, use_committed)  # a seen one: not ref's
    noise = rel_noise_on(ref.mean, ref.stderr, mask)
    if cfg.lighting["hide_emitters"] or ref_noise is None:  # its own stopping rule measured this region
        return ref, mask, noise
    target = ref_noise
    for _ in range(3):
        if noise is None or noise <= ref_noise or int(ref.meta["spp"]) >= max_spp:
            break
        diluted = ref.meta.get("rel_noise_fg") or target  # the noise its own stopping rule measures
        target = min(target, diluted) * 0.97 * ref_noise / noise
        ref = rendered_to(target)
        noise = rel_noise_on(ref.mean, ref.stderr, mask)
    return ref, mask, noise
