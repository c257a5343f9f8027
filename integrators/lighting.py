"""The single-scattering lighting of a point in the medium, written once for every cone integrator.

At a shading point p seen from direction wi, the radiance scattered toward wi per unit albedo is

    S(p, wi) = w_c L_env(wi) T_ao(p, wi)                       the cone_phase lobe: the AO cone toward the eye
             + sum_k w_k L_env(d_k) T_sph(p, d_k)              the rest of the phase function: a sphere of cones
             + sum_suns P_s p(wi, l_s) T_sun(p, l_s)           one shadow cone per sun, weighted by the phase
             + sum_lights L_j(p) p(wi, l_j) T_j(p, l_j)        one toward each light at a point, to the light

(:class:`~.scene_lighting.AmbientLobes` holds w_c and the sphere cones d_k, w_k; a :class:`~.scene_lighting.Sun`
holds l_s and P_s, its radiance integrated over its solid angle; a :class:`~.scene_lighting.PointLight`'s
emitter gives l_j, its distance and L_j(p), the radiance arriving unoccluded). The integrators differ only in the cone
transmittance T, which they pass in as a callback ``cone_T(kind, p, axis, half_angle_deg, max_dist, active)``,
``kind`` being ``"ao"``, ``"sphere"``, ``"sun<i>"`` or ``"light<j>"`` and ``max_dist`` the cone's length, the
occlusion or shadow distance, or the distance to a light at a point if shorter (the callback ends the cone at the medium's box: gaussian_cone each sub-cone where its own
direction leaves it); pbrt-v4's majorant march with its callback is the model. Cones are only traced where
they can matter: none of length 0 (the light is then unoccluded), none toward a sun where the phase
function is zero.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import drjit as dr
import mitsuba as mi
import numpy as np

from .medium import Box, opaque
from .scene_lighting import (AmbientLobes, MediumGrid, PointLight, Sun, UnsupportedSceneError, medium_grid,
                             scene_lights)


#: the share of an ambient cone's selection probability (sphere cones, a surface's sky cones) that goes by the
#: lobe's weights alone, whatever the sky
SELECTION_FLOOR = 0.1


def systematic_pick(p_k: list, t):
    """The index k (UInt32) with P_k <= t < P_(k+1), P_k = p_0 + ... + p_(k-1), and its p_k (per lane; t in
    [0, 1)): for t uniform, item k drawn with probability p_k (the inverse of the cumulative sum)."""
    k, pk, cdf = mi.UInt32(0), p_k[0], mi.Float(0.0)
    for i in range(1, len(p_k)):
        cdf = cdf + p_k[i - 1]
        past = t >= cdf
        k, pk = dr.select(past, i, k), dr.select(past, p_k[i], pk)
    return k, pk


def pick_in_strata(p_k: list, q: int, u) -> list:
    """One item per stratum of ``q`` consecutive items (the last may hold fewer), drawn from u (uniform in
    [0, 1), per lane) in proportion to ``p_k`` within it (:func:`systematic_pick`): [(index (UInt32), its
    probability within its stratum)]."""
    out = []
    for g0 in range(0, len(p_k), q):
        g = p_k[g0:g0 + q]
        total = g[0]
        for x in g[1:]:
            total = total + x
        ok = total > 0  # a stratum of cones that all weigh 0: any of them, each adding 0
        k, pk = systematic_pick([dr.select(ok, x / total, 1.0 / len(g)) for x in g], u)
        out.append((k + g0, pk))
    return out


def item_at(values: list, j):
    """``values[j]`` per lane for a JIT index ``j`` (UInt32, e.g. a loop variable): a chain of selects over the
    few values a Python list holds."""
    out = values[0]
    for i in range(1, len(values)):
        out = dr.select(j == i, values[i], out)
    return out


def stratum_choice(picks: list, j):
    """The pick of stratum ``j`` (UInt32, a loop variable) among :func:`pick_in_strata`'s ``picks``."""
    return item_at([k for k, _ in picks], j), item_at([pk for _, pk in picks], j)


def mix_with_floor(a: list, base: list) -> list:
    """Probabilities in proportion to ``a`` (>= 0, per lane), mixed with ``base`` (probabilities) by
    :data:`SELECTION_FLOOR`; ``base`` alone where every ``a`` is 0."""
    A = a[0]
    for x in a[1:]:
        A = A + x
    lit = A > 0
    scale = dr.select(lit, (1 - SELECTION_FLOOR) / A, 0.0)
    floor = dr.select(lit, SELECTION_FLOOR, 1.0)
    return [x * scale + floor * b for x, b in zip(a, base)]


def env_radiance(env, d, active):
    """Radiance of the environment emitter arriving from direction d (travelling along -d)."""
    si = dr.zeros(mi.SurfaceInteraction3f)
    si.wi = -d
    return env.eval(si, active)


def phase_value(medium, p, wi, wo, active):
    """The medium's phase function toward wo (1/sr, Spectrum) for light leaving toward wi."""
    mei = dr.zeros(mi.MediumInteraction3f)
    mei.p, mei.wi = p, wi
    mei.sh_frame = mi.Frame3f(wi)
    return medium.phase_function().eval_pdf(mi.PhaseFunctionContext(None), mei, wo, active)[0]


@dataclass
class SceneRead:
    """The host-side reading of a scene: medium grid, environment emitter (or None), suns and lights at a point."""

    grid: MediumGrid
    env: object
    suns: list
    lights: list = field(default_factory=list)


def read_scene(scene, plugin: str, grid: MediumGrid | None = None) -> SceneRead:
    """Read the scene's medium (unless its ``grid`` is given) and lights; refusals name ``plugin``."""
    grid = grid if grid is not None else medium_grid(scene, plugin)
    env, suns, lights = scene_lights(scene, plugin)
    return SceneRead(grid, env, suns, lights)


class Lighting:
    """Lights, lobes and cone lengths of one scene, on the device; :meth:`inscattered` is S(p, wi) above.

    ``lobes``: the phase function's :class:`AmbientLobes` (None where the integrator never lights from the
    environment; :meth:`.base.VolconeIntegrator.scene_lighting` computes and caches them). ``L_ao`` / ``L_sh``: length (world) of the ambient and shadow cones, capped at the box diagonal (nothing
    occludes beyond the box); a negative distance asks for the box diagonal, as volpath sees to the box edge.
    ``env_key`` / ``emitters_key``: content keys of the environment emitter and of all the scene's emitters
    (:func:`~.keys.plugin_key`), computed once per render by :meth:`.base.VolconeIntegrator.scene_lighting`.
    """

    def __init__(self, read: SceneRead, *, occlusion_distance: float, shadow_distance: float,
                 lobes: AmbientLobes | None, filtered: dict | None = None, sky=None, env_key: str | None = None,
                 emitters_key: str | None = None):
        grid = read.grid
        self.env_key, self.emitters_key = env_key, emitters_key
        self.sky = sky  # an EnvSky: the environment's suns are among self.suns, its cones see sky.residual
        self.grid, self.medium, self.env, self.suns = grid, grid.medium, read.env, read.suns
        self.lights = list(read.lights)
        self.box = Box(grid.box_min, grid.box_max)
        self.filtered = dict(filtered or {})
        self.voxel = float(min(grid.spacing_xyz))
        self.lobes = lobes if read.env is not None else None
        diag = grid.diagonal
        self.L_ao = min(occlusion_distance, diag) if occlusion_distance >= 0 else diag
        self.L_sh = min(shadow_distance, diag) if shadow_distance >= 0 else diag
        self.sph_dir = self.sph_w = None
        if self.lobes is not None and self.lobes.sphere_weights:
            d = np.asarray(self.lobes.sphere_dirs, np.float32)
            self.sph_dir = [mi.Float(d[:, k]) for k in range(3)]
            self.sph_w = mi.Float(np.asarray(self.lobes.sphere_weights, np.float32))
            for v in self.sph_dir + [self.sph_w]:
                dr.make_opaque(v)

    # which cones a scene needs, for the integrators that precompute per-cone data (tables, caches)
    @property
    def traces_ao(self) -> bool:
        return self.lobes is not None and self.lobes.cone_weight > 0 and self.L_ao > 0

    @property
    def traces_sphere(self) -> bool:
        return self.lobes is not None and bool(self.lobes.sphere_weights) and self.L_ao > 0

    @property
    def traces_suns(self) -> bool:
        return bool(self.suns) and self.L_sh > 0

    @property
    def traces_lights(self) -> bool:
        return bool(self.lights) and self.L_sh > 0

    @staticmethod
    def toward_light(light, p, active):
        """(direction, distance, radiance arriving unoccluded) from p to a light at a point (its emitter's
        ``sample_direction``: intensity x a spot's falloff / r^2; 0 outside a spot's cone)."""
        it = dr.zeros(mi.Interaction3f)
        it.p = p
        ds, Li = light.emitter.sample_direction(it, mi.Point2f(0.5), active)
        return ds.d, ds.dist, mi.Color3f(Li)

    def env_radiance(self, d, active):
        return env_radiance(self.env, d, active)

    def cone_radiance(self, kind: str, d, active):
        """The environment's mean radiance over a cone of ``kind`` about d (its value at d if unfiltered)."""
        f = self.filtered.get(kind)
        return self.env_radiance(d, active) if f is None else f.eval(d, active)

    def sky_through(self, kind: str, p, d, half_angle_deg, length, active, cone_T):
        """The sky's radiance through the cone ``kind`` about d, times the cone's transmittance (Color3f):
        where the sky is prefiltered for its sub-cones (kind ``<kind>_sub``), along each sub-cone's direction
        with that sub-cone's own transmittance, else the sky's mean over the cone times the cone's."""
        sub = kind + "_sub"
        if sub in self.filtered:
            return cone_T(kind, p, d, half_angle_deg, length, active,
                          radiance=lambda dd: self.cone_radiance(sub, dd, active))
        return self.cone_radiance(kind, d, active) * cone_T(kind, p, d, half_angle_deg, length, active)

    def ambient(self, p, wi, active, cone_T, rotation=None, subset=None, by_radiance=True, pilot=None):
        """Radiance from the environment scattered toward wi per unit albedo: AO cone + sphere cones.

        ``rotation`` (radians, Float): turn the sphere of cones about wi by this angle, so that a random angle
        per pixel sample averages its fixed directions out. ``subset`` (u (Float, uniform in [0, 1)), q (int)):
        trace one of each q consecutive sphere cones, drawn from u in proportion to the probabilities of
        :meth:`sphere_selection` (``by_radiance``) within them (:func:`pick_in_strata`): an unbiased estimate
        of the whole sphere at 1/q of its cost. ``pilot(d)`` (with ``subset``): a cheap transmittance of the
        cone about d, whose value for every cone is added and subtracted from the drawn ones (a control
        variate: unbiased whatever the pilot, less noisy where it follows the traced cones)."""
        S = mi.Color3f(0.0)
        lob = self.lobes
        L_ao = opaque(self.L_ao)
        if lob.cone_weight > 0:
            w = opaque(lob.cone_weight)
            if not self.traces_ao:
                S += w * self.cone_radiance("ao", wi, active)
            else:
                S += w * self.sky_through("ao", p, wi, lob.cone_half_angle_deg, L_ao, active, cone_T)
        if not lob.sphere_weights:
            return S
        frame = mi.Frame3f(wi)
        if rotation is not None:
            sr, cr = dr.sincos(rotation)
            frame = mi.Frame3f(cr * frame.s + sr * frame.t, cr * frame.t - sr * frame.s, frame.n)
        if not self.traces_sphere:  # occlusion_distance = 0: the unoccluded sky, direction by direction
            for k, w in enumerate(lob.sphere_weights):
                d = frame.to_world(mi.Vector3f(*lob.sphere_dirs[k]))
                S += opaque(w) * self.cone_radiance("sphere", d, active)
            return S

        def traced(d, w):  # w x the sky through the sphere cone about d
            return w * self.sky_through("sphere", p, d, lob.sphere_half_angle_deg, L_ao, active, cone_T)

        def direction(k):
            return frame.to_world(mi.Vector3f(*(dr.gather(mi.Float, self.sph_dir[c], k) for c in range(3))))

        n_cones = len(lob.sphere_weights)
        if subset is None:  # every cone
            def body(k, S):
                return k + 1, S + traced(direction(k), dr.gather(mi.Float, self.sph_w, k))
            _, S = dr.while_loop((mi.UInt32(0), S), lambda k, S: active & (k < n_cones), body,
                                 labels=("k", "S"), label="sphere_cones")
            return S
        u, q = subset
        # one cone drawn per stratum of q consecutive cones, in proportion to p_k within it, weighted by its
        # inverse probability there: unbiased. The cones run from the eye's side to the far side, so that with
        # 8 cones and q 4 one is drawn toward the eye, where the path is clear, and one away from it, through
        # the object (drawn from all 8 at once by w_k, two would often both be far-side cones of an hg lobe:
        # its blob test's pixel noise 0.034 -> 0.026, bonsai_sky 0.0310 -> 0.0304, scratch). With p_k in
        # proportion to w_k x the sky's mean over the cone, the estimate varies only with the transmittances
        # where the sky differs from cone to cone; for an isotropic lobe under a constant sky about every q-th
        # cone (its cells hold 0.12-0.13 of the lobe each)
        picks = pick_in_strata(self.sphere_selection(frame, active, by_radiance), q, u)
        m = len(picks)
        cv = None
        if pilot is not None:  # a control variate: every cone's pilot, and the drawn ones' difference to it
            dirs = [frame.to_world(mi.Vector3f(*d)) for d in lob.sphere_dirs]
            cv = [opaque(w) * self.cone_radiance("sphere", d, active) * pilot(d)
                  for w, d in zip(lob.sphere_weights, dirs)]
            for c in cv:
                S += c

        def body_sel(j, S):
            k, pk = stratum_choice(picks, j)
            f = traced(direction(k), dr.gather(mi.Float, self.sph_w, k))
            if cv is not None:
                f = f - item_at(cv, k)
            return j + 1, S + f / pk

        _, S = dr.while_loop((mi.UInt32(0), S), lambda j, S: active & (j < m), body_sel,
                             labels=("j", "S"), label="sphere_cones")
        return S

    def sphere_selection(self, frame, active, by_radiance=True) -> list:
        """Per cone of the sphere (in ``frame``), its probability of being traced (Float per lane): w_k / sum
        w, or with ``by_radiance`` w_k x the luminance of the sky's mean radiance over the cone, normalized,
        mixed with w_k alone (:data:`SELECTION_FLOOR`: no cone goes unsampled where the sky's mean over it
        is dark and a sub-cone's direction is not). A constant sky leaves w_k alone."""
        lob = self.lobes
        W = sum(lob.sphere_weights)  # > 0: scene_lighting.ambient_lobes makes no sphere of zero weights
        base = [mi.Float(opaque(w / W)) for w in lob.sphere_weights]
        if not by_radiance or "sphere" not in self.filtered:
            return base
        a = [opaque(w) * mi.luminance(self.cone_radiance("sphere", frame.to_world(mi.Vector3f(*d)), active))
             for w, d in zip(lob.sphere_weights, lob.sphere_dirs)]
        return mix_with_floor(a, base)

    def inscattered(self, p, wi, active, cone_T, *, ambient=None, sun_T=None, rotation=None, subset=None,
                    sun_dir=None, by_radiance=True, pilot=None):
        """S(p, wi): radiance scattered toward wi at p per unit albedo (Color3f).

        ``ambient``: the ambient term already known (an object-space cache), instead of tracing it;
        ``sun_T(i)``: sun i's transmittance already known, or None to trace it; ``rotation``, ``subset``,
        ``by_radiance``, ``pilot``: see :meth:`ambient`. ``sun_dir(axis, half_angle_deg)``: a direction drawn in a
        sun's disk, at which its phase function is evaluated (None: the axis). A phase function that changes
        within the disk (the edge of a cone_phase lobe, a sharp hg) is then averaged over the sun as volpath
        sees it: at the axis alone, a sun of 3 degrees at the edge of a 15 degree lobe lit the pixels there
        0.25x (scratch)."""
        S = mi.Color3f(0.0)
        if self.env is not None:
            S += self.ambient(p, wi, active, cone_T, rotation, subset, by_radiance, pilot) if ambient is None \
                else ambient
        L_sh = opaque(self.L_sh)
        for j, light in enumerate(self.lights):
            d, dist, Li = self.toward_light(light, p, active)
            pv = phase_value(self.medium, p, wi, d, active)
            lit = active & (dr.max(pv * Li) > 0)
            T = cone_T(f"light{j}", p, d, 0.0, dr.minimum(L_sh, dist), lit) if self.traces_lights else 1.0
            S += dr.select(lit, Li * pv * T, 0.0)
        for i, s in enumerate(self.suns):
            d = mi.Vector3f(*(opaque(c) for c in s.to_light))
            wo = d if sun_dir is None or not s.half_angle_deg else sun_dir(d, s.half_angle_deg)
            pv = phase_value(self.medium, p, wi, wo, active)
            lit = active & (dr.max(pv) > 0)  # no shadow cone where the phase function is zero
            T = None if sun_T is None else sun_T(i)
            if T is None:
                T = 1.0 if not self.traces_suns else \
                    cone_T(f"sun{i}", p, d, s.half_angle_deg, L_sh, lit)
            power = mi.Color3f(*(opaque(c) for c in s.power))
            S += dr.select(lit, power * pv * T, 0.0)
        return S


__all__ = ["Lighting", "SceneRead", "read_scene", "env_radiance", "phase_value", "systematic_pick",
           "pick_in_strata", "stratum_choice", "item_at", "mix_with_floor", "SELECTION_FLOOR", "Sun", "PointLight",
           "AmbientLobes", "UnsupportedSceneError"]
