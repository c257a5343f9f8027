"""What the peer cone integrators (``cone_mc``, ``voxel_cone``) share with ``gaussian_cone``.

They read a scene exactly as ``gaussian_cone`` does (:mod:`.scene_lighting`) and march the primary ray as
its ``shading="steps"`` mode does; only the transmittance toward the lights differs. This module holds
that common part, as plain functions (no Mitsuba base class, so that the per-variant reload done by
:func:`volcone.integrators.register_integrators` only needs to reload the plugin module itself):

- :class:`Params`: parameter reading with errors that name the plugin and the parameter;
- :func:`read_scene`: the medium grid, lights, ambient lobes and distances of a scene (:class:`SceneSetup`);
- :func:`primary_march`: the primary ray march, step ``step_size`` voxels, front-to-back compositing;
- :func:`inscattered_by_cones`: the AO cone, sphere cones and sun cones of ``gaussian_cone._inscattered``,
  with the cone transmittance supplied by the caller.
"""
from __future__ import annotations

import hashlib
import math

import drjit as dr
import mitsuba as mi
import numpy as np

from .scene_lighting import (UnsupportedSceneError, ambient_lobes, check_grid_alignment, medium_grid,
                             scene_lights)

#: Where a primary step is shaded: its centre (``gaussian_cone``'s paper/improved presets), the expected
#: scattering depth inside it (its accurate preset), or a point drawn from the step's own scattering
#: density with the extinction linear across the step (what a Monte Carlo reference needs; see
#: :func:`primary_march`).
SHADE_AT = ("centre", "expected", "sampled")


class Params:
    """Read a plugin's properties; a bad value raises ValueError naming ``plugin: name=value`` and what is accepted."""

    def __init__(self, props: mi.Properties, plugin: str):
        self.props, self.plugin = props, plugin

    def int(self, name, default, lo=None, hi=None, allowed=None):
        v = self.props.get(name, default)
        if isinstance(v, float) and v.is_integer():
            v = int(v)
        ok = isinstance(v, int) and not isinstance(v, bool)
        ok = ok and (allowed is None or v in allowed) and (lo is None or v >= lo) and (hi is None or v <= hi)
        if not ok:
            acc = (f"one of {list(allowed)}" if allowed else
                   f"an integer in [{'-inf' if lo is None else lo}, {'inf' if hi is None else hi}]")
            raise ValueError(f"{self.plugin}: {name}={v!r}; accepted: {acc}")
        return v

    def float(self, name, default, lo=-math.inf, hi=math.inf, lo_open=False):
        v = self.props.get(name, default)
        try:
            f = float(v)
        except (TypeError, ValueError):
            raise ValueError(f"{self.plugin}: {name}={v!r} is not a number") from None
        if math.isnan(f) or f < lo or f > hi or (lo_open and f == lo):
            raise ValueError(f"{self.plugin}: {name}={v!r}; accepted: a number in {'(' if lo_open else '['}"
                             f"{lo}, {hi}]")
        return f

    def choice(self, name, default, allowed):
        v = self.props.get(name, default)
        if v not in allowed:
            raise ValueError(f"{self.plugin}: {name}={v!r}; accepted: {', '.join(repr(a) for a in allowed)}")
        return v

    def bool(self, name, default):
        v = self.props.get(name, default)
        if not isinstance(v, bool):
            raise ValueError(f"{self.plugin}: {name}={v!r}; accepted: true or false")
        return v


def read_march_params(obj, p: Params, *, shade_at: str, max_step_depth: float | None = 0.5,
                      sphere_cones_min: int = 1) -> None:
    """The parameters every cone-style integrator here shares: distances, primary march, sky cones."""
    obj.occlusion_distance = p.float("occlusion_distance", -1.0)
    obj.shadow_distance = p.float("shadow_distance", -1.0)
    obj.step_size = p.float("step_size", 0.5, lo=1e-3, hi=64.0)
    obj.termination = p.float("termination", 0.01, lo=0.0, hi=1.0)
    if max_step_depth is not None:
        obj.max_step_depth = p.float("max_step_depth", max_step_depth, lo=1e-3, hi=math.inf)
    obj.shade_at = p.choice("shade_at", shade_at, SHADE_AT)
    obj.sphere_cones = p.int("sphere_cones", 8, lo=sphere_cones_min, hi=64)
    obj.hide_emitters = p.bool("hide_emitters", False)


class SceneSetup:
    """What a scene asks of a cone integrator, on the host (numpy, floats) and as opaque device arrays.

    grid (MediumGrid), medium, env (emitter or None), suns ([Sun]), lobes (AmbientLobes or None),
    box_min / box_max (tuples, world), voxel (smallest grid spacing, world), step (primary step, world),
    L_ao / L_sh (cone lengths, world), sph_dir / sph_w (sphere-cone directions and weights, device).
    """


def _renamed(e: Exception, plugin: str) -> UnsupportedSceneError:
    # scene_lighting's messages name gaussian_cone; the caller is another plugin
    return UnsupportedSceneError(str(e).replace("gaussian_cone:", f"{plugin}:", 1))


def read_scene(scene, plugin: str, *, step_size: float, occlusion_distance: float, shadow_distance: float,
               sphere_cones: int, extra=()) -> tuple[str, callable]:
    """(key, build): ``key`` changes whenever the scene's medium, lights or ``extra`` change; ``build()``
    returns the :class:`SceneSetup` (run it only when the key differs from the cached one)."""
    try:
        grid = medium_grid(scene)
        env, suns = scene_lights(scene)
    except UnsupportedSceneError as e:
        raise _renamed(e, plugin) from e
    h = hashlib.sha1(grid.sigma_t.tobytes())
    h.update(repr((grid.box_min, grid.box_max, step_size, occlusion_distance, shadow_distance, sphere_cones,
                   [(s.to_light, s.half_angle_deg, s.power) for s in suns], env is not None,
                   id(grid.medium), id(grid.medium.phase_function()), tuple(extra))).encode())

    def build() -> SceneSetup:
        try:
            check_grid_alignment(grid)
            lobes = ambient_lobes(grid.medium, sphere_cones) if env is not None else None
        except UnsupportedSceneError as e:
            raise _renamed(e, plugin) from e
        b = SceneSetup()
        b.grid, b.medium, b.env, b.suns, b.lobes = grid, grid.medium, env, suns, lobes
        b.box_min, b.box_max = grid.box_min, grid.box_max
        b.voxel = float(min(grid.spacing_xyz))
        b.step = step_size * b.voxel
        b.L_ao = occlusion_distance if occlusion_distance >= 0 else grid.diagonal
        b.L_sh = shadow_distance if shadow_distance >= 0 else grid.diagonal
        b.sph_dir = b.sph_w = None
        if lobes is not None and lobes.sphere_weights:
            d = np.asarray(lobes.sphere_dirs, np.float32)
            b.sph_dir = [mi.Float(d[:, k]) for k in range(3)]
            b.sph_w = mi.Float(np.asarray(lobes.sphere_weights, np.float32))
            for v in b.sph_dir + [b.sph_w]:
                dr.make_opaque(v)
        return b

    return h.hexdigest(), build


# ---------------------------------------------------------------- kernel helpers


def exit_distance(b: SceneSetup, p, d):
    """Distance (world) from p along d to the edge of the medium's box (0 if outside)."""
    bbox = mi.BoundingBox3f(mi.ScalarPoint3f(b.box_min), mi.ScalarPoint3f(b.box_max))
    _, _, t1 = bbox.ray_intersect(mi.Ray3f(p, d))
    return dr.maximum(t1, 0.0)


def env_radiance(b: SceneSetup, d, active):
    """Radiance of the environment emitter arriving from direction d (travelling along -d)."""
    si = dr.zeros(mi.SurfaceInteraction3f)
    si.wi = -d
    return b.env.eval(si, active)


def phase_value(b: SceneSetup, p, wi, wo, active):
    """The medium's phase function toward wo (1/sr, Spectrum) for light leaving toward wi."""
    mei = dr.zeros(mi.MediumInteraction3f)
    mei.p, mei.wi = p, wi
    mei.sh_frame = mi.Frame3f(wi)
    return b.medium.phase_function().eval_pdf(mi.PhaseFunctionContext(None), mei, wo, active)[0]


def _coefficients(b: SceneSetup, p, active):
    """(sigma_s (Spectrum), sigma_t (Float)) of the medium at p, per world unit."""
    mei = dr.zeros(mi.MediumInteraction3f)
    mei.p = p
    sigma_s, _, sigma_t = b.medium.get_scattering_coefficients(mei, active)
    return sigma_s, sigma_t[0]


def _one_minus_exp(x):
    """1 - e^{-x} for x >= 0 without cancellation."""
    return dr.select(x > 1e-4, 1 - dr.exp(-x), x * (1 - 0.5 * x))


def primary_march(b: SceneSetup, sampler, ray, active, inscattered, *, termination: float, hide_emitters: bool,
                  shade_at: str = "centre", max_step_depth: float = math.inf):
    """``gaussian_cone``'s ``shading="steps"`` march: L = sum_k T_k (1 - e^{-tau_k}) albedo_k S(x_k).

    Steps of ``b.step`` from a jittered grid tile [t0, t1] of the box (the first ends at t0 + u h, u from
    the sampler). With a finite ``max_step_depth`` a step is shortened so that its optical depth stays
    below that value (sigma_t probed at its start and middle, as ``gaussian_cone`` does), and the next
    step continues toward the same grid point. The march stops once T < ``termination``.
    ``inscattered(p, wi, active, sampler)`` is the radiance scattered toward wi per unit albedo at the
    shading point x_k; the sampler is part of the loop state, so it may draw from it. The environment seen
    through the box is added unless ``hide_emitters``.

    ``shade_at`` (:data:`SHADE_AT`): ``centre`` and ``expected`` read sigma_t and albedo at the step centre
    (tau_k = sigma_t h_k) and light the centre or the mean scattering depth of that constant-extinction
    step, as ``gaussian_cone`` does. ``sampled`` reads sigma_t at the step ends, takes it linear in between
    (trapezoid tau_k) and lights a point drawn from that step's scattering density sigma(t) T(t), with the
    albedo there: in dense media the scattering point then stays near the material's front, where a
    constant-extinction step misplaces it (measured: +15 % on a coarse opaque volume at 0.5 voxel steps).
    Returns the radiance (Color3f).
    """
    ray = mi.Ray3f(ray)
    bbox = mi.BoundingBox3f(mi.ScalarPoint3f(b.box_min), mi.ScalarPoint3f(b.box_max))
    hit, t0, t1 = bbox.ray_intersect(ray)
    t0 = dr.maximum(t0, 0.0)
    active = mi.Bool(active) & hit & (t1 > t0)
    h = b.step
    h_min = 1e-3 * h
    adaptive = math.isfinite(max_step_depth)
    kappa = float(max_step_depth) if adaptive else 1.0
    first = t0 + sampler.next_1d(active) * h
    wi = -ray.d
    sampled = shade_at == "sampled"

    def cond(a, grid, sig_a, T, L, sampler):
        return active & (a < t1) & (T > termination)

    def body(a, grid, sig_a, T, L, sampler):
        end = dr.minimum(grid, t1)
        seg = end - a
        if adaptive:
            s0 = sig_a if sampled else _coefficients(b, ray(a), active)[1]
            seg = dr.minimum(seg, kappa / dr.maximum(s0, 1e-30))
            seg = dr.minimum(seg, kappa / dr.maximum(_coefficients(b, ray(a + 0.5 * seg), active)[1], 1e-30))
            seg = dr.maximum(seg, dr.minimum(h_min, end - a))
        e = dr.select(seg >= end - a, end, a + seg)
        seg = e - a
        if sampled:
            sig_b = _coefficients(b, ray(e), active)[1]
            tau = 0.5 * (sig_a + sig_b) * seg
            one_minus = _one_minus_exp(tau)
            lit = active & (tau > 0)
            # invert the optical depth sig_a x + k x^2 / 2 = tau*, tau* ~ e^{-tau} on [0, tau]
            tau_s = -dr.log(dr.maximum(1 - sampler.next_1d(lit) * one_minus, 1e-30))
            k = (sig_b - sig_a) / dr.maximum(seg, 1e-30)
            den = sig_a + dr.safe_sqrt(sig_a * sig_a + 2 * k * tau_s)
            x = dr.select(den > 0, 2 * tau_s / dr.maximum(den, 1e-30), 0.5 * seg)
            p_shade = ray(a + dr.clip(x, 0.0, seg))
            sigma_s, st = _coefficients(b, p_shade, lit)
        else:
            sig_b = sig_a
            sigma_s, st = _coefficients(b, ray(0.5 * (a + e)), active)
            tau = st * seg
            one_minus = _one_minus_exp(tau)
            lit = active & (tau > 0)
            if shade_at == "centre":
                p_shade = ray(0.5 * (a + e))
            else:  # mean scattering depth in a step of constant extinction, from its start
                depth = dr.select(tau > 1e-3, 1 / dr.maximum(st, 1e-30)
                                  - seg * dr.exp(-tau) / dr.maximum(one_minus, 1e-30), 0.5 * seg)
                p_shade = ray(a + depth)
        albedo = dr.select(st > 0, sigma_s / dr.maximum(st, 1e-30), 0.0)
        lit &= dr.max(albedo) > 0
        S = inscattered(p_shade, wi, lit, sampler)
        L = L + dr.select(lit, T * one_minus * albedo * S, 0.0)
        grid = dr.select(e >= grid, grid + h, grid)
        return e, grid, sig_b, T * dr.exp(-tau), L, sampler

    sig0 = _coefficients(b, ray(t0), active)[1] if sampled else mi.Float(0.0)
    _, _, _, T, L, _ = dr.while_loop((t0, first, sig0, mi.Float(1.0), mi.Color3f(0.0), sampler), cond, body,
                                     labels=("a", "grid", "sig_a", "T", "L", "sampler"), label="primary")
    if b.env is not None and not hide_emitters:
        L += dr.select(hit, T, 1.0) * env_radiance(b, ray.d, mi.Bool(True))
    return L


def inscattered_by_cones(b: SceneSetup, p, wi, active, cone_T, sun_half_angle=lambda s: s.half_angle_deg):
    """``gaussian_cone``'s lighting: the AO cone toward the eye, the sphere cones and one cone per sun.

    ``cone_T(p, axis, half_angle_deg, max_dist, active)`` returns the transmittance of one cone (Float);
    ``half_angle_deg`` is a Python float. Returns the radiance scattered toward wi per unit albedo.
    """
    S = mi.Color3f(0.0)
    lobes = b.lobes
    if b.env is not None and lobes.cone_weight > 0 and b.L_ao > 0:
        dist = dr.minimum(exit_distance(b, p, wi), b.L_ao)
        T = cone_T(p, wi, lobes.cone_half_angle_deg, dist, active)
        S += lobes.cone_weight * env_radiance(b, wi, active) * T
    if b.env is not None and b.sph_w is not None and b.L_ao > 0:
        frame = mi.Frame3f(wi)
        n = dr.opaque(mi.UInt32, len(lobes.sphere_weights))

        def cond(k, S):
            return active & (k < n)

        def body(k, S):
            d = frame.to_world(mi.Vector3f(*(dr.gather(mi.Float, b.sph_dir[c], k) for c in range(3))))
            dist = dr.minimum(exit_distance(b, p, d), b.L_ao)
            T = cone_T(p, d, lobes.sphere_half_angle_deg, dist, active)
            return k + 1, S + dr.gather(mi.Float, b.sph_w, k) * env_radiance(b, d, active) * T

        _, S = dr.while_loop((mi.UInt32(0), S), cond, body, labels=("k", "S"), label="sphere_cones")
    if b.L_sh > 0:
        for s in b.suns:
            d = mi.Vector3f(*s.to_light)
            pv = phase_value(b, p, wi, d, active)
            lit = active & (dr.max(pv) > 0)
            dist = dr.minimum(exit_distance(b, p, d), b.L_sh)
            T = cone_T(p, d, sun_half_angle(s), dist, lit)
            S += dr.select(lit, mi.Color3f(s.power) * pv * T, 0.0)
    return S


__all__ = ["SHADE_AT", "Params", "SceneSetup", "read_scene", "exit_distance", "env_radiance", "phase_value",
           "primary_march", "inscattered_by_cones", "UnsupportedSceneError"]
