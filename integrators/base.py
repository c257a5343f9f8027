"""What every volcone integrator shares: parameter reading, a per-scene set-up cache keyed on content, and
Mitsuba's integrator stubs.

The render loop itself is Mitsuba's (``mi.SamplingIntegrator.render`` calls ``sample``); a volcone
integrator only reads its parameters in ``__init__`` and builds its per-scene device data in ``prepare``.
This module is re-run for every Mitsuba variant (:func:`volcone.integrators.register_integrators`), so that
:class:`VolconeIntegrator` derives from that variant's ``mi.SamplingIntegrator``.
"""
from __future__ import annotations

import math
from dataclasses import replace
from typing import Callable

import mitsuba as mi

from .cone_table import SPLIT_DIVISOR
from .env_filter import FilteredEnvironment, needs_prefilter, prefilter
from .env_suns import env_without_suns
from .keys import content_key, plugin_key
from .lighting import Lighting, read_scene
from .scene_lighting import EnvSky, Sun, ambient_lobes, check_grid_alignment, grid_token, medium_grid


class Params:
    """Read a plugin's properties; a bad value raises ValueError naming ``plugin: name=value`` and what is accepted."""

    def __init__(self, props: mi.Properties, plugin: str):
        self.props, self.plugin = props, plugin

    def _fail(self, name, v, accepted):
        raise ValueError(f"{self.plugin}: {name}={v!r}; accepted: {accepted}")

    def int(self, name, default, lo=None, hi=None, allowed=None):
        v = self.props.get(name, default)
        if isinstance(v, float) and v.is_integer():
            v = int(v)
        ok = isinstance(v, int) and not isinstance(v, bool)
        ok = ok and (allowed is None or v in allowed) and (lo is None or v >= lo) and (hi is None or v <= hi)
        if not ok:
            self._fail(name, v, f"one of {list(allowed)}" if allowed else
                       f"an integer in [{'-inf' if lo is None else lo}, {'inf' if hi is None else hi}]")
        return v

    def float(self, name, default, lo=-math.inf, hi=math.inf, lo_open=False):
        v = self.props.get(name, default)
        try:
            f = float(v)
        except (TypeError, ValueError):
            raise ValueError(f"{self.plugin}: {name}={v!r} is not a number") from None
        if math.isnan(f) or f < lo or f > hi or (lo_open and f == lo):
            self._fail(name, v, f"a number in {'(' if lo_open else '['}{lo}, {hi}]")
        return f

    def choice(self, name, default, allowed):
        v = self.props.get(name, default)
        if v not in allowed:
            self._fail(name, v, ", ".join(repr(a) for a in allowed))
        return v

    def bool(self, name, default):
        v = self.props.get(name, default)
        if not isinstance(v, bool):
            self._fail(name, v, "true or false")
        return v


class VolconeIntegrator(mi.SamplingIntegrator):
    """Base of volcone's integrators: ``plugin`` names it in every message; ``cached(kind, key, build)``
    keeps one precomputed value per kind, rebuilt only when its content key changes, and counts the builds
    (``builds``, which the tests read to check that unchanged inputs reuse the precomputation)."""

    plugin = "volcone"

    def __init__(self, props: mi.Properties):
        super().__init__(props)
        self.params = Params(props, self.plugin)
        self._cache: dict[str, tuple[str, object]] = {}
        self.builds: dict[str, int] = {}

    def cached(self, kind: str, key: str, build: Callable[[], object]):
        slot = self._cache.get(kind)
        if slot is not None and slot[0] == key:
            return slot[1]
        value = build()
        self._cache[kind] = (key, value)
        self.builds[kind] = self.builds.get(kind, 0) + 1
        return value

    def precomputed(self, kind: str, default=KeyError):
        """The value last built for ``kind`` (``default``, or KeyError, if none)."""
        if kind not in self._cache:
            if default is KeyError:
                raise KeyError(f"{self.plugin}: nothing precomputed for {kind!r} yet")
            return default
        return self._cache[kind][1]

    def export(self, kind: str):
        """The cache slot of ``kind`` (its content key and value), or None, for :meth:`adopt` by another
        integrator of the same scene (e.g. a pyramid shared between presets in a test or a benchmark)."""
        return self._cache.get(kind)

    def adopt(self, kind: str, slot) -> None:
        """Take over a slot from :meth:`export`: :meth:`cached` uses it only if its key is the one this
        integrator would build, and rebuilds otherwise."""
        if slot is not None:
            self._cache[kind] = slot

    def forget(self, kind: str) -> None:
        """Drop the cached value of ``kind``: the next render rebuilds it (e.g. a per-view cache in a benchmark)."""
        self._cache.pop(kind, None)

    def medium_grid(self, scene):
        """The scene's :class:`~.scene_lighting.MediumGrid`, read from the device (a copy, checks and a content
        hash: 0.3-0.7 s for a 256^3 grid) only when :func:`~.scene_lighting.grid_token` says it changed."""
        token = grid_token(scene, self.plugin)
        if token is None:
            return medium_grid(scene, self.plugin)
        key, pins = token
        return self.cached("grid", key, lambda: (medium_grid(scene, self.plugin), pins))[0]

    def prefiltered_env(self, env, kind: str, half_angle_deg: float, kernel: str, env_key: str | None = None,
                        sky=None):
        """The environment ``env`` prefiltered over cones of ``half_angle_deg`` (``kernel``: "cosine" or
        "uniform", :func:`~.env_filter.prefilter`) for the cones of ``kind``, cached on the environment's
        content (``env_key``, its :func:`~.keys.plugin_key` if not given) and the cone; with ``sky`` (an
        :class:`EnvSky`), its sky without the suns taken out of it."""
        key = content_key(env_key or plugin_key(env), half_angle_deg, kernel, sky is not None)
        source = env if sky is None else sky.residual
        return self.cached(f"env_{kind}", key, lambda: FilteredEnvironment(prefilter(source, half_angle_deg, kernel)))

    def env_sky(self, env, env_key: str | None = None) -> EnvSky:
        """The environment's compact bright regions taken out as suns (:func:`~.env_suns.split_suns`), cached
        on its content (``env_key``, its :func:`~.keys.plugin_key` if not given)."""
        def split():
            residual, suns = env_without_suns(env)
            return EnvSky(residual, [Sun(s.to_light, s.half_angle_deg, s.power, name=f"env_sun{k}")
                                     for k, s in enumerate(suns)])
        return self.cached("env_sky", env_key or plugin_key(env), split)

    def scene_lighting(self, scene, *, occlusion_distance: float, shadow_distance: float, sphere_cones: int,
                       prefilter_env: bool = True, env_suns: bool = False, sub_cone_radiance: bool = False):
        """The scene's :class:`~.lighting.Lighting`, read afresh (it holds the scene's own medium and
        emitters); the grid's alignment check, the phase function's decomposition into lobes and the
        environment prefiltered per kind of cone (``prefilter_env``) are cached on their content. With
        ``env_suns`` (and ``prefilter_env``), an environment map's suns are lit as suns and its cones see
        the rest of the sky (:mod:`~.env_suns`); with ``sub_cone_radiance``, a sphere cone of an isotropic
        lobe and the AO cone read the sky along each sub-cone's direction (prefiltered over half a sub-cone,
        kinds ``sphere_sub``, ``ao_sub``) and weight each sub-cone's transmittance by it."""
        read = read_scene(scene, self.plugin, self.medium_grid(scene))
        grid = read.grid
        # every emitter hashed once per render (an environment map's hash reads its whole bitmap): the caches
        # below and the integrators' own (the pilot's choice, the AO light cache) key on these
        emitters = list(scene.emitters())
        keys = [plugin_key(e) for e in emitters]
        env_key = next((k for e, k in zip(reversed(emitters), reversed(keys)) if e.is_environment()), None)
        self.cached("alignment", grid.key,
                    lambda: check_grid_alignment(grid, plugin=self.plugin))
        lobes = None
        if read.env is not None:
            lobes = self.cached("lobes", content_key(plugin_key(grid.medium.phase_function()), sphere_cones),
                                lambda: ambient_lobes(grid.medium, sphere_cones, plugin=self.plugin))
        filtered, sky = {}, None
        if prefilter_env and env_suns and needs_prefilter(read.env):
            sky = self.env_sky(read.env, env_key)
            if sky.suns:
                read = replace(read, suns=list(read.suns) + sky.suns)
            else:
                sky = None
        if prefilter_env and lobes is not None and needs_prefilter(read.env):
            kinds = []
            if lobes.cone_weight > 0:
                kinds.append(("ao", lobes.cone_half_angle_deg, "cosine"))
            if lobes.sphere_weights:
                kinds.append(("sphere", lobes.sphere_half_angle_deg, "uniform"))
            # along each sub-cone's own direction, where the lobe weighs all directions of a cell alike (the
            # sub-cones' directions are uniform in the cone; an hg lobe's cone axis is its cell's phase-weighted
            # mean direction, which the cone's mean radiance there stands for better: hg 0.4 under a hazy sun
            # 0.030 -> 0.041 per sub-cone, isotropic 0.028 -> 0.013, scratch)
            if lobes.sphere_weights and sub_cone_radiance and lobes.sphere_uniform:
                kinds.append(("sphere_sub", lobes.sphere_half_angle_deg / SPLIT_DIVISOR[3] / 2, "uniform"))
            # the AO cone's sub-cones are cosine-weighted in the cone as its lobe is: along each one's direction
            # too (bonsai_sky at 256 spp 0.0145 -> 0.0124, scratch)
            if lobes.cone_weight > 0 and sub_cone_radiance:
                kinds.append(("ao_sub", lobes.cone_half_angle_deg / SPLIT_DIVISOR[3] / 2, "uniform"))
            for kind, ha, kernel in kinds:
                filtered[kind] = self.prefiltered_env(read.env, kind, ha, kernel, env_key, sky)
        return Lighting(read, occlusion_distance=occlusion_distance, shadow_distance=shadow_distance, lobes=lobes,
                        filtered=filtered, sky=sky, env_key=env_key, emitters_key=content_key(*keys))

    def aov_names(self):
        return []

    def traverse(self, callback):
        pass


__all__ = ["Params", "VolconeIntegrator"]
