"""Gaussian cone tracing of directional ambient occlusion and soft shadows (Campagnolo & Celes 2019)."""
from __future__ import annotations

import hashlib
import math

import drjit as dr
import mitsuba as mi
import numpy as np

from .cone_table import build_cone_table
from .pyramid import build_pyramid
from .scene_lighting import (UnsupportedSceneError, ambient_lobes, check_grid_alignment, medium_grid,
                             scene_lights)

PRESETS = {
    # METHOD.md 1.2-1.12 as published: opacity-space filtering, isolated-Gaussian normalization, gap of
    # 3 sigma_0 before the first sample (nothing sampled there), shading at the step centre, no darkness knob.
    "paper": dict(pyramid_mode="opacity", initial_step=3.0, amplitude="paper", near_field=0.0,
                  analytic_first=True, shade_at="centre", termination=0.01, shading="steps"),
    # The paper, plus an unfiltered march of the medium's own extinction from the apex until the cone's
    # radius reaches 2 sigma_0 (at least 3 sigma_0 out): the self-occlusion that the gap drops, without the
    # over-wide sigma_0 blur near the apex. Measured against volpath it roughly halves the paper's error.
    "improved": dict(pyramid_mode="opacity", initial_step=3.0, amplitude="paper", near_field=2.0,
                     analytic_first=False, shade_at="centre", termination=0.01, shading="steps"),
    # Experimental (METHOD.md 3): filtering in extinction space with unit amplitude, which is exact for
    # homogeneous media; an unfiltered march of the medium's own extinction while the cone is thinner
    # than `near_field` sigma_0 in radius (the self-occlusion that the gap drops); the shading point of a
    # primary step at the expected scattering depth inside it (dense surfaces are thinner than a step), or
    # (shading="sampled") one shading point per pixel sample drawn from the primary ray's own scattering
    # distribution, as volpath does, so that the lighting is evaluated where light actually scatters.
    "accurate": dict(pyramid_mode="extinction", initial_step=0.0, amplitude="unit", near_field=2.0,
                     analytic_first=False, shade_at="expected", termination=1e-3, shading="sampled"),
}

_SPLIT_TILT = {3: 1.0 - 1.0 / 2.1547, 7: 1.0 - 1.0 / 3.01}  # tilt / theta, METHOD 1.7


class _Buffers:
    """Device arrays of one precomputation: the pyramid and the concatenated cone tables."""


class GaussianConeIntegrator(mi.SamplingIntegrator):
    r"""
    .. _integrator-gaussian_cone:

    Gaussian cone tracing (:monosp:`gaussian_cone`)
    -----------------------------------------------

    .. pluginparameters::

     * - preset
       - |string|
       - Parameter set: ``paper`` (faithful to Campagnolo & Celes 2019, METHOD.md), ``improved`` (the paper
         plus an unfiltered near field at the apex) or ``accurate`` (experimental: extinction-space
         filtering, unit amplitude, sampled shading point; see README). (Default: ``improved``)
     * - split
       - |int|
       - Cone splitting of the ambient-occlusion cone: 1, 3 or 7 sub-cones. (Default: 3)
     * - shadow_split
       - |int|
       - Cone splitting of the shadow cones: 1, 3 or 7. (Default: 1)
     * - occlusion_distance
       - |float|
       - Length of the AO cones in world units; negative: to the edge of the medium's box, which is
         what ``volpath`` computes. The paper uses 0.5 x the box diagonal. (Default: -1)
     * - shadow_distance
       - |float|
       - Length of the shadow cones in world units; negative: to the box edge (paper: 0.75 D). (Default: -1)
     * - step_size
       - |float|
       - Step of the primary ray march, in voxels of the medium grid (smallest spacing). (Default: 0.5)
     * - termination
       - |float|
       - The primary march stops once the transmittance from the eye falls below this. (Default: 0.01)
     * - pyramid_resolution
       - |int|
       - Voxels along the longest axis of the base level of the Gaussian pyramid; 0: the medium grid's own
         spacing. sigma_0 is one voxel of this level. (Default: 0)
     * - initial_step
       - |float|
       - Distance from the cone apex to its first sample, in units of sigma_0 (paper: 3). (Default: preset's)
     * - near_field
       - |float|
       - March the unfiltered extinction from the apex until the cone radius reaches this many sigma_0,
         then continue with the Gaussian samples; 0 disables it (paper). (Default: preset's)
     * - sphere_cones
       - |int|
       - Number of cones covering the sphere for isotropic / hg lobes under an environment emitter. (Default: 8)
     * - shadow_min_angle
       - |float|
       - Half-angle in degrees of the cone traced toward a ``directional`` (delta) light. (Default: 0.1)
     * - shading
       - |string|
       - ``steps``: evaluate the cones at every step of the primary march and composite (the paper);
         ``sampled``: march the primary ray for its transmittance only, then evaluate the cones once per
         pixel sample at a scattering point drawn from T(t) sigma_t(t), weighted by 1 - T. (Default: preset's)
     * - hide_emitters
       - |bool|
       - Hide the environment seen directly through the medium. (Default: false)

    The integrator reads the scene: the one medium (``heterogeneous`` with a ``gridvolume`` extinction, or
    ``homogeneous``) inside a ``cube`` with a ``null`` BSDF; its phase function (``cone_phase``,
    ``isotropic``, ``hg``, ``blendphase`` of these); and its emitters: ``constant``/``envmap`` (ambient:
    the AO cone toward the eye for a ``cone_phase`` lobe, a sphere of cones for other lobes) and
    ``directional``/``cone_light`` (a shadow cone toward each, weighted by the phase function toward it).
    It computes volpath's single-scattering solution (``max_depth=2``) of that scene, with every
    transmittance toward a light replaced by the paper's Gaussian cone transparency, and refuses what it
    cannot represent with an error that names the plugin.
    """

    def __init__(self, props: mi.Properties):
        super().__init__(props)
        self.preset = props.get("preset", "improved")
        if self.preset not in PRESETS:
            raise ValueError(f"gaussian_cone: preset={self.preset!r}; accepted: {sorted(PRESETS)}")
        pre = PRESETS[self.preset]
        self.split = self._int(props, "split", 3, (1, 3, 7))
        self.shadow_split = self._int(props, "shadow_split", 1, (1, 3, 7))
        self.occlusion_distance = self._float(props, "occlusion_distance", -1.0)
        self.shadow_distance = self._float(props, "shadow_distance", -1.0)
        self.step_size = self._float(props, "step_size", 0.5, lo=1e-3, hi=64)
        self.termination = self._float(props, "termination", pre["termination"], lo=0.0, hi=1.0)
        self.pyramid_resolution = self._int(props, "pyramid_resolution", 0)
        if self.pyramid_resolution < 0 or 0 < self.pyramid_resolution < 2:
            raise ValueError(f"gaussian_cone: pyramid_resolution={self.pyramid_resolution}; accepted: 0 (native) "
                             "or an integer >= 2")
        self.initial_step = self._float(props, "initial_step", pre["initial_step"], lo=0.0, hi=1e4)
        self.sphere_cones = self._int(props, "sphere_cones", 8)
        if not 2 <= self.sphere_cones <= 64:
            raise ValueError(f"gaussian_cone: sphere_cones={self.sphere_cones}; accepted: 2..64")
        self.shadow_min_angle = self._float(props, "shadow_min_angle", 0.1, lo=1e-3, hi=45.0)
        self.hide_emitters = props.get("hide_emitters", False)
        self.pyramid_mode = pre["pyramid_mode"]
        self.amplitude = pre["amplitude"]
        self.analytic_first = pre["analytic_first"]
        self.shade_at = pre["shade_at"]
        self.shading = props.get("shading", pre["shading"])
        if self.shading not in ("steps", "sampled"):
            raise ValueError(f"gaussian_cone: shading={self.shading!r}; accepted: 'steps' (light every primary "
                             "step, the paper) or 'sampled' (one scattering point per pixel sample)")
        self.near_field = self._float(props, "near_field", pre["near_field"], lo=0.0, hi=64.0)
        self._cache_key = None
        self._setup = None

    # ------------------------------------------------------------ parameters

    @staticmethod
    def _int(props, name, default, allowed=None):
        v = props.get(name, default)
        if isinstance(v, float) and v.is_integer():
            v = int(v)
        if not isinstance(v, int) or isinstance(v, bool) or (allowed and v not in allowed):
            acc = f"one of {list(allowed)}" if allowed else "an integer"
            raise ValueError(f"gaussian_cone: {name}={v!r}; accepted: {acc}")
        return v

    @staticmethod
    def _float(props, name, default, lo=-math.inf, hi=math.inf):
        v = props.get(name, default)
        try:
            v = float(v)
        except (TypeError, ValueError):
            raise ValueError(f"gaussian_cone: {name}={v!r} is not a number") from None
        if math.isnan(v) or v < lo or v > hi:
            raise ValueError(f"gaussian_cone: {name}={v!r}; accepted: a number in [{lo}, {hi}]")
        return v

    def to_string(self):
        return (f"GaussianConeIntegrator[preset={self.preset}, split={self.split}, "
                f"shadow_split={self.shadow_split}, step_size={self.step_size}]")

    # ------------------------------------------------------------ precomputation

    def _prepare(self, scene) -> _Buffers:
        grid = medium_grid(scene)
        env, suns = scene_lights(scene)
        h = hashlib.sha1(grid.sigma_t.tobytes())
        h.update(repr((grid.box_min, grid.box_max, self.pyramid_resolution, self.pyramid_mode,
                       self.initial_step, self.split, self.shadow_split, self.occlusion_distance,
                       self.shadow_distance, self.sphere_cones, self.shadow_min_angle, self.near_field,
                       self.amplitude, self.analytic_first,
                       [(s.to_light, s.half_angle_deg, s.power) for s in suns], env is not None,
                       id(grid.medium.phase_function()))).encode())
        key = h.hexdigest()
        if key == self._cache_key:
            return self._setup
        check_grid_alignment(grid)
        b = _Buffers()
        b.grid, b.env, b.suns, b.medium = grid, env, suns, grid.medium
        b.box_min, b.box_max = grid.box_min, grid.box_max
        b.lobes = ambient_lobes(grid.medium, self.sphere_cones) if env is not None else None
        world = np.subtract(grid.box_max, grid.box_min)
        base_voxel = (float(world.max()) / self.pyramid_resolution if self.pyramid_resolution
                      else float(min(grid.spacing_xyz)))
        pyr = build_pyramid(grid.sigma_t, grid.spacing_xyz, base_voxel=base_voxel, mode=self.pyramid_mode)
        flat, offsets, dims = pyr.flat()
        b.sigma0 = float(pyr.sigma0)
        b.pyr = mi.Float(np.asarray(flat, np.float32))
        b.lvl_off = mi.UInt32(np.asarray(offsets, np.uint32))
        dims = np.asarray(dims, np.int64).reshape(-1, 3)
        b.lvl_n = [mi.UInt32(dims[:, k].astype(np.uint32)) for k in range(3)]
        vox = np.asarray(pyr.voxel_size_xyz, np.float64).reshape(-1, 3)
        b.lvl_inv_vox = [mi.Float((1.0 / vox[:, k]).astype(np.float32)) for k in range(3)]
        sig = np.asarray(pyr.sigma, np.float64)
        b.lvl_inv2sig2 = mi.Float((0.5 / sig ** 2).astype(np.float32))
        b.n_levels = len(sig)
        b.step = self.step_size * float(min(grid.spacing_xyz))
        diag = grid.diagonal

        rows = {k: [] for k in ("pos", "level", "amp", "weight")}
        b.tables = {}

        def add_table(name, half_angle, split, length):
            near = 0.0
            if self.near_field > 0:
                # until the radius reaches near_field sigma_0, and at least 3 sigma_0 so that the first
                # Gaussian sample does not reach back over the apex
                near = min(max(self.near_field / math.tan(math.radians(half_angle)), 3.0) * b.sigma0, length)
            t = build_cone_table(half_angle, split, length, sigma0=b.sigma0,
                                 initial_step=max(self.initial_step * b.sigma0, near))
            level = np.minimum(np.asarray(t.level, np.int64), b.n_levels - 1)
            start = len(rows["pos"])
            amp = np.asarray(t.amplitude, float) if self.amplitude == "paper" else np.ones(len(level))
            weight = np.asarray(t.weight, float).copy()
            if not self.analytic_first:
                weight[0] = 0.0  # the near field (or nothing, by choice) covers [0, first sample]
            rows["pos"].extend(np.asarray(t.position, float))
            rows["level"].extend(level)
            rows["amp"].extend(amp)
            rows["weight"].extend(weight)
            n_cones = np.asarray(t.n_cones)
            end = start + len(n_cones)
            s3 = start + int(np.sum(n_cones == 1))
            s7 = s3 + int(np.sum(n_cones == 3))
            n_near = int(math.ceil(near / (0.5 * min(grid.spacing_xyz)))) if near > 0 else 0
            b.tables[name] = dict(range=(start, s3, s7, end), half_angle=half_angle, split=split,
                                  length=length, n=len(n_cones), near=near, n_near=n_near)

        L_ao = self.occlusion_distance if self.occlusion_distance >= 0 else diag
        L_sh = self.shadow_distance if self.shadow_distance >= 0 else diag
        b.L_ao, b.L_sh = L_ao, L_sh
        if b.lobes is not None and b.lobes.cone_weight > 0 and L_ao > 0:
            add_table("ao", b.lobes.cone_half_angle_deg, self.split, L_ao)
        if b.lobes is not None and b.lobes.sphere_weights and L_ao > 0:
            add_table("sphere", b.lobes.sphere_half_angle_deg, 3, L_ao)
        for i, s in enumerate(suns):
            if L_sh > 0:
                add_table(f"sun{i}", max(s.half_angle_deg, self.shadow_min_angle), self.shadow_split, L_sh)
        if rows["pos"]:
            b.t_pos = mi.Float(np.asarray(rows["pos"], np.float32))
            b.t_level = mi.UInt32(np.asarray(rows["level"], np.uint32))
            b.t_amp = mi.Float(np.asarray(rows["amp"], np.float32))
            b.t_weight = mi.Float(np.asarray(rows["weight"], np.float32))
        if b.lobes is not None and b.lobes.sphere_weights:
            d = np.asarray(b.lobes.sphere_dirs, np.float32)
            b.sph_dir = [mi.Float(d[:, k]) for k in range(3)]
            b.sph_w = mi.Float(np.asarray(b.lobes.sphere_weights, np.float32))
        for v in list(b.__dict__.values()):
            if isinstance(v, (mi.Float, mi.UInt32)):
                dr.make_opaque(v)
        b.pyramid = pyr
        self._cache_key, self._setup = key, b
        return b

    # ------------------------------------------------------------ kernel pieces

    def _tau_s(self, b, level, p):
        """Filtered extinction of the pyramid at `level` (UInt32) and world point p; 0-padded Gaussian decay."""
        bmin, bmax = mi.ScalarPoint3f(b.box_min), mi.ScalarPoint3f(b.box_max)
        q = dr.clip(p, bmin, bmax)
        fall = dr.exp(-dr.squared_norm(p - q) * dr.gather(mi.Float, b.lvl_inv2sig2, level))
        off = dr.gather(mi.UInt32, b.lvl_off, level)
        n = [dr.gather(mi.UInt32, b.lvl_n[k], level) for k in range(3)]
        i0, i1, f = [], [], []
        for k in range(3):
            u = (q[k] - b.box_min[k]) * dr.gather(mi.Float, b.lvl_inv_vox[k], level) - 0.5
            nk1 = mi.Float(n[k] - 1)
            u = dr.clip(u, 0.0, nk1)
            fl = dr.floor(u)
            a = mi.UInt32(fl)
            i0.append(a)
            i1.append(dr.minimum(a + 1, n[k] - 1))
            f.append(u - fl)
        nx, nxy = n[0], n[0] * n[1]
        acc = mi.Float(0.0)
        for cz, wz in ((i0[2], 1 - f[2]), (i1[2], f[2])):
            for cy, wy in ((i0[1], 1 - f[1]), (i1[1], f[1])):
                base = off + cy * nx + cz * nxy
                v0 = dr.gather(mi.Float, b.pyr, base + i0[0])
                v1 = dr.gather(mi.Float, b.pyr, base + i1[0])
                acc += wz * wy * dr.lerp(v0, v1, f[0])
        return acc * fall

    @staticmethod
    def _exit_distance(b, p, d):
        bbox = mi.BoundingBox3f(mi.ScalarPoint3f(b.box_min), mi.ScalarPoint3f(b.box_max))
        _, _, t1 = bbox.ray_intersect(mi.Ray3f(p, d))
        return dr.maximum(t1, 0.0)

    def _cone_transmittance(self, b, table, p, axis, max_dist, active):
        """Paper's T_Psi (METHOD 1.5-1.7): trapezoid over the sample table, split into 3/7 sub-cones."""
        t = b.tables[table]
        start, s3, s7, end = t["range"]
        theta = math.radians(t["half_angle"])
        frame = mi.Frame3f(axis)

        def sub_dir(tilt, az):
            st, ct = math.sin(tilt), math.cos(tilt)
            return frame.to_world(mi.Vector3f(st * math.cos(az), st * math.sin(az), ct))

        def run(j0, j1, dirs, acc, last, prev):
            j = mi.UInt32(dr.opaque(mi.UInt32, j0))
            j_end = dr.opaque(mi.UInt32, j1)
            n = len(dirs)

            def cond(j, acc, last, prev):
                return active & (j < j_end) & (prev < max_dist)

            def body(j, acc, last, prev):
                pos = dr.gather(mi.Float, b.t_pos, j)
                lvl = dr.gather(mi.UInt32, b.t_level, j)
                amp = dr.gather(mi.Float, b.t_amp, j)
                w = dr.gather(mi.Float, b.t_weight, j)
                acc, last = list(acc), list(last)
                for c in range(n):
                    tau = amp * self._tau_s(b, lvl, p + pos * dirs[c])
                    acc[c] = acc[c] + (last[c] + tau) * w
                    last[c] = tau
                return j + 1, tuple(acc), tuple(last), pos

            _, acc, last, prev = dr.while_loop((j, tuple(acc), tuple(last), prev), cond, body,
                                               labels=("j", "acc", "last", "prev"), label="cone")
            return list(acc), list(last), prev

        zero = mi.Float(0.0)
        tau0 = zero
        if t["n_near"] > 0:
            tau0 = self._near_field(b, p, axis, t["near"], t["n_near"], max_dist, active)
        acc, last, prev = run(start, s3, [axis], [tau0], [zero], mi.Float(0.0))
        if s7 > s3:  # 1 -> 3: each sub-cone inherits the single cone's state
            a3 = _SPLIT_TILT[3] * theta
            dirs3 = [sub_dir(a3, math.radians(az)) for az in (30.0, 150.0, 270.0)]
            acc, last, prev = run(s3, s7, dirs3, acc * 3, last * 3, prev)
        if end > s7:  # -> 7: the centre takes the mean of the three, outer pairs inherit from one each
            a7 = _SPLIT_TILT[7] * theta
            dirs7 = [axis] + [sub_dir(a7, math.radians(60.0 * k)) for k in range(6)]
            if len(acc) == 3:
                acc = [sum(acc) / 3] + [acc[k // 2] for k in range(6)]
                last = [sum(last) / 3] + [last[k // 2] for k in range(6)]
            else:
                acc, last = acc * 7, last * 7
            acc, last, prev = run(s7, end, dirs7, acc, last, prev)
        if len(acc) == 1:
            return dr.exp(-acc[0])
        if len(acc) == 3:
            return (dr.exp(-acc[0]) + dr.exp(-acc[1]) + dr.exp(-acc[2])) / 3
        c7 = math.cos(_SPLIT_TILT[7] * theta)
        outer = sum(dr.exp(-a) for a in acc[1:])
        return (dr.exp(-acc[0]) + c7 * outer) / (1 + 6 * c7)

    @staticmethod
    def _near_field(b, p, axis, near, n_near, max_dist, active):
        """Optical depth of the medium's own (unfiltered) extinction on [0, min(near, max_dist)] of the axis."""
        h = near / n_near
        k = mi.UInt32(0)
        n = dr.opaque(mi.UInt32, n_near)
        end = dr.minimum(max_dist, near)

        def cond(k, tau):
            return active & (k < n) & (mi.Float(k) * h < end)

        def body(k, tau):
            s0 = mi.Float(k) * h
            seg = dr.minimum(s0 + h, end) - s0
            mei = dr.zeros(mi.MediumInteraction3f)
            mei.p = p + (s0 + 0.5 * seg) * axis
            _, _, sig = b.medium.get_scattering_coefficients(mei, active)
            return k + 1, tau + sig[0] * seg

        _, tau = dr.while_loop((k, mi.Float(0.0)), cond, body, labels=("k", "tau"), label="near_field")
        return tau

    def _env_radiance(self, b, d, active):
        si = dr.zeros(mi.SurfaceInteraction3f)
        si.wi = -d
        return b.env.eval(si, active)

    def _inscattered(self, b, p, wi, active):
        """Radiance scattered toward wi at p per unit albedo: sum of lobes x lights x cone transmittance."""
        S = mi.Color3f(0.0)
        if b.env is not None and "ao" in b.tables:
            dist = dr.minimum(self._exit_distance(b, p, wi), b.L_ao)
            T = self._cone_transmittance(b, "ao", p, wi, dist, active)
            S += b.lobes.cone_weight * self._env_radiance(b, wi, active) * T
        if b.env is not None and "sphere" in b.tables:
            frame = mi.Frame3f(wi)
            k = mi.UInt32(0)
            n = dr.opaque(mi.UInt32, len(b.lobes.sphere_weights))

            def cond(k, S):
                return active & (k < n)

            def body(k, S):
                d = frame.to_world(mi.Vector3f(*(dr.gather(mi.Float, b.sph_dir[c], k) for c in range(3))))
                dist = dr.minimum(self._exit_distance(b, p, d), b.L_ao)
                T = self._cone_transmittance(b, "sphere", p, d, dist, active)
                return k + 1, S + dr.gather(mi.Float, b.sph_w, k) * self._env_radiance(b, d, active) * T

            _, S = dr.while_loop((k, S), cond, body, labels=("k", "S"), label="sphere_cones")
        if b.suns:
            ctx = mi.PhaseFunctionContext(None)
            mei = dr.zeros(mi.MediumInteraction3f)
            mei.p, mei.wi = p, wi
            mei.sh_frame = mi.Frame3f(wi)
            phase = b.medium.phase_function()
            for i, s in enumerate(b.suns):
                if f"sun{i}" not in b.tables:
                    continue
                d = mi.Vector3f(*s.to_light)
                pv = phase.eval_pdf(ctx, mei, d, active)[0]
                lit = active & (dr.max(pv) > 0)
                dist = dr.minimum(self._exit_distance(b, p, d), b.L_sh)
                T = self._cone_transmittance(b, f"sun{i}", p, d, dist, lit)
                S += dr.select(lit, mi.Color3f(s.power) * pv * T, 0.0)
        return S

    # ------------------------------------------------------------ render

    def sample(self, scene, sampler, ray, medium=None, active=True):
        b = self._prepare(scene)
        if self.shading == "sampled":
            return self._sample_scattering_point(b, sampler, ray, active)
        ray = mi.Ray3f(ray)
        bbox = mi.BoundingBox3f(mi.ScalarPoint3f(b.box_min), mi.ScalarPoint3f(b.box_max))
        hit, t0, t1 = bbox.ray_intersect(ray)
        t0 = dr.maximum(t0, 0.0)
        active = mi.Bool(active) & hit & (t1 > t0)
        h = b.step
        thr = self.termination
        t = t0 + sampler.next_1d(active) * h
        wi = -ray.d
        T = mi.Float(1.0)
        L = mi.Color3f(0.0)

        def cond(t, T, L):
            return active & (t - 0.5 * h < t1) & (T > thr)

        def body(t, T, L):
            seg = dr.maximum(dr.minimum(t + 0.5 * h, t1) - dr.maximum(t - 0.5 * h, t0), 0.0)
            mei = dr.zeros(mi.MediumInteraction3f)
            mei.p = ray(t)
            mei.t = t
            mei.wi = wi
            sigma_s, _, sigma_t = b.medium.get_scattering_coefficients(mei, active)
            st = sigma_t[0]
            albedo = sigma_s / dr.maximum(st, 1e-30)
            att = dr.exp(-st * seg)
            lit = active & (st > 0) & (dr.max(albedo) > 0)
            p_shade = mei.p
            if self.shade_at == "expected":
                # mean depth of a scattering event in a step of constant extinction, from the step's start
                x = st * seg
                depth = dr.select(x > 1e-3, 1 / dr.maximum(st, 1e-30) - seg * att / dr.maximum(1 - att, 1e-30),
                                  0.5 * seg)
                p_shade = ray(dr.maximum(t - 0.5 * h, t0) + depth)
            S = self._inscattered(b, p_shade, wi, lit)
            L = L + dr.select(lit, T * (1 - att) * albedo * S, 0.0)
            return t + h, T * att, L

        t, T, L = dr.while_loop((t, T, L), cond, body, labels=("t", "T", "L"), label="primary")
        if b.env is not None and not self.hide_emitters:
            L += dr.select(hit, T, 1.0) * self._env_radiance(b, ray.d, mi.Bool(True))
        return L, mi.Bool(True), []

    def _primary_march(self, b, ray, t0, t1, t_start, active, stop):
        """March optical depth from t_start; stop where `stop(tau_before, tau_after)` holds or at t1.

        Returns (t of the last step's start, step length, tau before that step, sigma_t there, tau total).
        """
        h = b.step
        tau_max = -math.log(max(self.termination, 1e-12))

        def cond(t, tau, seg, sig, done):
            return active & ~done & (t < t1) & (tau < tau_max)

        def body(t, tau, seg, sig, done):
            seg = dr.minimum(h, t1 - t)
            mei = dr.zeros(mi.MediumInteraction3f)
            mei.p = ray(t + 0.5 * seg)
            _, _, sigma_t = b.medium.get_scattering_coefficients(mei, active)
            sig = sigma_t[0]
            tau_next = tau + sig * seg
            done = stop(tau, tau_next)
            return dr.select(done, t, t + seg), dr.select(done, tau, tau_next), seg, sig, done

        state = (mi.Float(t_start), mi.Float(0.0), mi.Float(0.0), mi.Float(0.0), mi.Bool(False))
        t, tau, seg, sig, done = dr.while_loop(state, cond, body, labels=("t", "tau", "seg", "sig", "done"),
                                               label="primary_tau")
        return t, seg, tau, sig, done

    def _sample_scattering_point(self, b, sampler, ray, active):
        ray = mi.Ray3f(ray)
        bbox = mi.BoundingBox3f(mi.ScalarPoint3f(b.box_min), mi.ScalarPoint3f(b.box_max))
        hit, t0, t1 = bbox.ray_intersect(ray)
        t0 = dr.maximum(t0, 0.0)
        active = mi.Bool(active) & hit & (t1 > t0)
        # pass 1: total optical depth through the box (up to the termination depth)
        _, _, tau_tot, _, _ = self._primary_march(b, ray, t0, t1, t0, active, lambda a, c: mi.Bool(False))
        T_tot = dr.exp(-tau_tot)
        # pass 2: the point where the optical depth reaches tau*, tau* ~ T(t) sigma_t(t) restricted to the box
        u = sampler.next_1d(active)
        tau_star = -dr.log(dr.maximum(1 - u * (1 - T_tot), 1e-30))
        t, seg, tau, sig, found = self._primary_march(b, ray, t0, t1, t0, active,
                                                      lambda a, c: c >= tau_star)
        t_s = t + dr.clip((tau_star - tau) / dr.maximum(sig, 1e-30), 0.0, seg)
        mei = dr.zeros(mi.MediumInteraction3f)
        mei.p = ray(t_s)
        sigma_s, _, sigma_t = b.medium.get_scattering_coefficients(mei, active)
        albedo = sigma_s / dr.maximum(sigma_t[0], 1e-30)
        lit = active & found & (sigma_t[0] > 0) & (dr.max(albedo) > 0) & (T_tot < 1)
        S = self._inscattered(b, mei.p, -ray.d, lit)
        L = dr.select(lit, (1 - T_tot) * albedo * S, 0.0)
        if b.env is not None and not self.hide_emitters:
            L += dr.select(active, T_tot, dr.select(hit, 1.0, 1.0)) * self._env_radiance(b, ray.d, mi.Bool(True))
        return L, mi.Bool(True), []

    def aov_names(self):
        return []

    def traverse(self, callback):
        pass


__all__ = ["GaussianConeIntegrator", "PRESETS", "UnsupportedSceneError"]
