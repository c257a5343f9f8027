"""Gaussian cone tracing of directional ambient occlusion and soft shadows (Campagnolo & Celes 2019)."""
from __future__ import annotations

import hashlib
import math

import drjit as dr
import mitsuba as mi
import numpy as np

from .cone_kernels import R2, Box, DevicePyramid, DeviceTables, cone_transmittance, extinction, opaque
from .light_cache import LightCache
from .occupancy import Occupancy
from .pyramid import build_pyramid
from .scene_lighting import (UnsupportedSceneError, ambient_lobes, check_grid_alignment, medium_grid,
                             scene_lights)

PRESETS = {
    # METHOD.md 1.2-1.12 as published: opacity-space filtering, isolated-Gaussian normalization, gap of
    # 3 sigma_0 before the first sample (nothing sampled there), lighting at every primary step, no
    # darkness knob (user weight 1).
    "paper": dict(pyramid_mode="opacity", initial_step=3.0, amplitude="paper", near_field=0.0,
                  analytic_first=True, termination=0.01, shading="steps", max_step_depth=math.inf,
                  split_near_field=False),
    # The paper, plus (1) an unfiltered march of the medium's own extinction from the apex until the cone's
    # radius reaches 2 sigma_0 (at least 3 sigma_0 out), along each sub-cone's axis: the self-occlusion that
    # the gap drops, without the over-wide sigma_0 blur near the apex; (2) primary and near-field steps of
    # at most 0.5 optical depth, shaded at the expected scattering depth: dense surfaces are thinner than
    # a voxel. Measured against volpath it cuts the paper's error 5-9x (README, Accuracy).
    "improved": dict(pyramid_mode="opacity", initial_step=3.0, amplitude="paper", near_field=2.0,
                     analytic_first=False, termination=0.01, shading="steps", max_step_depth=0.5,
                     split_near_field=True),
    # The default. The improved cone with three changes that address METHOD 3.1 / 3.2, and the lighting
    # evaluated at 2 points per pixel sample at stratified quantiles of the primary ray's scattering
    # distribution T(t) sigma_t(t) instead of at every primary step (unbiased in depth for any number of
    # points; its cost no longer grows with the steps through matter):
    # (1) unit amplitude: a uniform medium gets its own optical depth (the paper's 2 (p_r sigma / r)^2 is
    #     0.46-1.27 of it); (2) r_c = 4 sigma instead of 2 sigma: every Gaussian's 2 sigma support stays
    #     inside its (sub-)cone, so a surface the cone passes by does not leak into it (the darkening of
    #     oblique surfaces); (3) each sub-cone's near field along a random direction of its cell of the
    #     cone, the split pattern turned by a random angle: the unfiltered near field is then an unbiased
    #     estimate and the split's fixed directions become noise; it reaches at least 8 sigma_0 out, so that
    #     a wide cone's paths through the medium around the apex are sampled rather than represented by the
    #     sub-cone axes (a homogeneous slab is then exact at any half-angle). Measured against volpath: the
    #     lowest error of the presets at about the paper's time or less (README, Accuracy).
    "sampled": dict(pyramid_mode="opacity", initial_step=3.0, amplitude="unit", near_field=2.0,
                    analytic_first=False, termination=0.01, shading="sampled", shading_points=2,
                    max_step_depth=0.5, split_near_field=True, r_sigma=4.0, cone_sampling=True, near_min=8.0),
    # Experimental (METHOD.md 3): extinction-space filtering with unit amplitude (exact for homogeneous
    # media), the near field, and one shading point per pixel sample drawn from the primary ray's own
    # scattering distribution T(t) sigma_t(t), as volpath does.
    "accurate": dict(pyramid_mode="extinction", initial_step=0.0, amplitude="unit", near_field=2.0,
                     analytic_first=False, termination=1e-3, shading="sampled", max_step_depth=0.5,
                     split_near_field=True),
}


class _Setup:
    """What one render needs on the device: medium, lights, pyramid, tables, occupancy, light cache."""


class GaussianConeIntegrator(mi.SamplingIntegrator):
    r"""
    .. _integrator-gaussian_cone:

    Gaussian cone tracing (:monosp:`gaussian_cone`)
    -----------------------------------------------

    .. pluginparameters::

     * - preset
       - |string|
       - ``paper`` (faithful to Campagnolo & Celes 2019, METHOD.md), ``improved`` (the paper plus an
         unfiltered near field at the apex and adaptive primary steps), ``sampled`` (the improved cone with
         unit amplitude, r_c = 4 sigma, a sampled near field and stratified shading points; the most
         accurate and the fastest, see README) or ``accurate`` (experimental). (Default: ``sampled``)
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
       - The primary march stops once the transmittance from the eye falls below this. (Default: preset's)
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
     * - max_step_depth
       - |float|
       - Shorten a primary step so that its optical depth stays below this, and shade it at the expected
         scattering depth inside it; ``inf``: fixed steps shaded at their middle (the paper). (Default: preset's)
     * - split_near_field
       - |bool|
       - For a split cone, march the near field along each sub-cone's axis and trace the table in the final
         split state, instead of along the cone's axis. (Default: preset's)
     * - r_sigma
       - |float|
       - Level threshold of the sample table, r_c = r_sigma sigma (METHOD 1.6): a sample's Gaussian width
         sigma is at least r / r_sigma for a (sub-)cone radius r. The paper: 2; 4 keeps every Gaussian's
         2 sigma support inside its cone. (Default: preset's)
     * - cone_sampling
       - |bool|
       - With ``shading=sampled``: turn the split pattern by a random angle per evaluation and march each
         sub-cone's near field along a random direction of its cell of the cone (cosine-weighted), instead
         of its axis. (Default: preset's)
     * - near_min
       - |float|
       - The near field reaches at least this many sigma_0 from the apex, whatever the half-angle. (Default:
         preset's: 3, so that the first Gaussian sample does not reach back over the apex)
     * - near_step
       - |float|
       - Largest step of the near-field march, in voxels (dense matter shortens it, see max_step_depth). (Default: 1)
     * - shading
       - |string|
       - ``steps``: evaluate the cones at every step of the primary march and composite (the paper);
         ``sampled``: march the primary ray for its optical depth only, then evaluate the cones at
         ``shading_points`` scattering points per pixel sample, at stratified quantiles of T(t) sigma_t(t),
         each weighted (1 - T) / K. (Default: preset's)
     * - shading_points
       - |int|
       - K, the number of shading points per pixel sample with ``shading=sampled``: 1..256. (Default: preset's)
     * - pyramid_mode
       - |string|
       - ``opacity`` (the paper: filter 1 - exp(-tau), then -ln(1 - .)) or ``extinction`` (filter tau
         itself). (Default: preset's)
     * - amplitude
       - |string|
       - Per-sample factor: ``paper`` (2 (p_r sigma / r)^2) or ``unit`` (exact for homogeneous media).
         (Default: preset's)
     * - light_cache
       - |int|
       - Object space (METHOD 1.11): evaluate the cones at the voxel centres of a grid with this many voxels
         along the box's longest axis and read them back trilinearly; 0: image space (every shading point
         traces its own cones). The shadow cache depends on light and medium only and is reused across
         camera moves; the AO cache follows the eye. (Default: 0)
     * - empty_space_block
       - |int|
       - Leap over empty blocks of this many voxels in the primary march; 0 disables. (Default: 8)
     * - sphere_cones
       - |int|
       - Number of cones covering the sphere for isotropic / hg lobes under an environment emitter. (Default: 8)
     * - shadow_min_angle
       - |float|
       - Half-angle in degrees of the cone traced toward a ``directional`` (delta) light. (Default: 0.1)
     * - emission_absorption
       - |bool|
       - No lighting at all (in-scattered radiance 1): the emission-absorption floor of the benchmark. (Default: false)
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
    cannot represent with an error that names the plugin. Only what the scene needs is computed: no AO
    cones without an environment emitter, no shadow cone where the phase function is zero toward the light,
    no lighting where the extinction or the albedo is zero, no marching through empty blocks.
    """

    def __init__(self, props: mi.Properties):
        super().__init__(props)
        self.preset = props.get("preset", "sampled")
        if self.preset not in PRESETS:
            raise ValueError(f"gaussian_cone: preset={self.preset!r}; accepted: {sorted(PRESETS)}")
        pre = PRESETS[self.preset]
        self.split = self._int(props, "split", 3, (1, 3, 7))
        self.shadow_split = self._int(props, "shadow_split", 1, (1, 3, 7))
        # a finite length, or negative for "to the edge of the box" (infinity is refused: use -1)
        self.occlusion_distance = self._float(props, "occlusion_distance", -1.0, hi=1e30)
        self.shadow_distance = self._float(props, "shadow_distance", -1.0, hi=1e30)
        self.step_size = self._float(props, "step_size", 0.5, lo=1e-3, hi=64)
        self.termination = self._float(props, "termination", pre["termination"], lo=0.0, hi=1.0)
        self.pyramid_resolution = self._int(props, "pyramid_resolution", 0)
        if self.pyramid_resolution < 0 or 0 < self.pyramid_resolution < 2:
            raise ValueError(f"gaussian_cone: pyramid_resolution={self.pyramid_resolution}; accepted: 0 (native) "
                             "or an integer >= 2")
        self.initial_step = self._float(props, "initial_step", pre["initial_step"], lo=0.0, hi=1e4)
        self.near_field = self._float(props, "near_field", pre["near_field"], lo=0.0, hi=64.0)
        self.near_step = self._float(props, "near_step", 1.0, lo=1e-2, hi=16.0)
        self.r_sigma = self._float(props, "r_sigma", pre.get("r_sigma", 2.0), lo=0.5, hi=16.0)
        self.near_min = self._float(props, "near_min", pre.get("near_min", 3.0), lo=0.0, hi=256.0)
        self.sphere_cones = self._int(props, "sphere_cones", 8)
        if not 2 <= self.sphere_cones <= 64:
            raise ValueError(f"gaussian_cone: sphere_cones={self.sphere_cones}; accepted: 2..64")
        self.shadow_min_angle = self._float(props, "shadow_min_angle", 0.1, lo=1e-3, hi=45.0)
        self.light_cache = self._int(props, "light_cache", 0)
        if self.light_cache < 0 or 0 < self.light_cache < 2 or self.light_cache > 1024:
            raise ValueError(f"gaussian_cone: light_cache={self.light_cache}; accepted: 0 (image space) or 2..1024")
        self.empty_space_block = self._int(props, "empty_space_block", 8)
        if self.empty_space_block < 0 or self.empty_space_block > 256:
            raise ValueError(f"gaussian_cone: empty_space_block={self.empty_space_block}; accepted: 0..256")
        self.max_step_depth = self._float(props, "max_step_depth", pre["max_step_depth"], lo=1e-3)
        self.split_near_field = bool(props.get("split_near_field", pre["split_near_field"]))
        self.shading = props.get("shading", pre["shading"])
        if self.shading not in ("steps", "sampled"):
            raise ValueError(f"gaussian_cone: shading={self.shading!r}; accepted: 'steps' (light every primary "
                             "step, the paper) or 'sampled' (one scattering point per pixel sample)")
        self.shading_points = self._int(props, "shading_points", pre.get("shading_points", 1))
        if not 1 <= self.shading_points <= 256:
            raise ValueError(f"gaussian_cone: shading_points={self.shading_points}; accepted: 1..256")
        self.cone_sampling = bool(props.get("cone_sampling", pre.get("cone_sampling", False)))
        self.emission_absorption = bool(props.get("emission_absorption", False))
        self.hide_emitters = bool(props.get("hide_emitters", False))
        self.pyramid_mode = props.get("pyramid_mode", pre["pyramid_mode"])
        if self.pyramid_mode not in ("opacity", "extinction"):
            raise ValueError(f"gaussian_cone: pyramid_mode={self.pyramid_mode!r}; accepted: 'opacity' (the paper: "
                             "filter 1 - exp(-tau), then -ln(1 - .)) or 'extinction' (filter tau itself)")
        self.amplitude = props.get("amplitude", pre["amplitude"])
        if self.amplitude not in ("paper", "unit"):
            raise ValueError(f"gaussian_cone: amplitude={self.amplitude!r}; accepted: 'paper' (2 (p_r sigma / r)^2, "
                             "the isolated-Gaussian normalization) or 'unit' (exact for homogeneous media)")
        self.analytic_first = pre["analytic_first"]
        self._caches = {}
        # how often each precomputation ran: the tests check that unchanged inputs reuse them
        self.stats = {"pyramid": 0, "tables": 0, "shadow_cache": 0, "ao_cache": 0}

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
                f"shadow_split={self.shadow_split}, step_size={self.step_size}, light_cache={self.light_cache}]")

    # ------------------------------------------------------------ precomputation (host, cached)

    def _cached(self, kind: str, key: str, build):
        slot = self._caches.get(kind)
        if slot is not None and slot[0] == key:
            return slot[1]
        value = build()
        self._caches[kind] = (key, value)
        if kind in self.stats:
            self.stats[kind] += 1
        return value

    @staticmethod
    def _key(*parts) -> str:
        h = hashlib.sha1()
        for p in parts:
            h.update(p.tobytes() if isinstance(p, np.ndarray) else repr(p).encode())
        return h.hexdigest()

    def _eye(self, scene):
        """(eye position or None, forward direction) of the scene's first sensor, in world space."""
        sensor = scene.sensors()[0]
        m = np.array(mi.traverse(sensor)["to_world"].matrix, dtype=float).reshape(4, 4)
        fwd = m[:3, 2] / np.linalg.norm(m[:3, 2])
        if "Orthographic" in sensor.class_name():
            return None, fwd
        return m[:3, 3], fwd

    def _prepare(self, scene) -> _Setup:
        grid = medium_grid(scene)
        env, suns = scene_lights(scene)
        b = _Setup()
        b.grid, b.env, b.suns, b.medium = grid, env, suns, grid.medium
        b.box = Box(grid.box_min, grid.box_max)
        b.step = self.step_size * float(min(grid.spacing_xyz))
        b.lobes = None
        if env is not None and not self.emission_absorption:
            phase = grid.medium.phase_function()
            b.lobes = self._cached("lobes", self._key(id(phase), str(phase), self.sphere_cones),
                                   lambda: ambient_lobes(grid.medium, self.sphere_cones))
        medium_key = self._key(grid.sigma_t, grid.box_min, grid.box_max, self.pyramid_resolution,
                               self.pyramid_mode)

        def build_pyr():
            check_grid_alignment(grid)
            world = np.subtract(grid.box_max, grid.box_min)
            base_voxel = (float(world.max()) / self.pyramid_resolution if self.pyramid_resolution
                          else float(min(grid.spacing_xyz)))
            # the paper filters the opacity of one world unit (its TF alpha is per unit length), which makes
            # the image depend on the scene's units; the other presets filter the opacity of one base voxel
            # (the same for unit-spacing data, and independent of the units)
            pyr = build_pyramid(grid.sigma_t, grid.spacing_xyz, base_voxel=base_voxel, mode=self.pyramid_mode,
                                opacity_length=1.0 if self.preset == "paper" else base_voxel)
            occ = Occupancy(grid.sigma_t, b.box, self.empty_space_block) if self.empty_space_block else None
            return DevicePyramid(pyr, b.box), occ

        b.pyr, b.occ = self._cached("pyramid", medium_key, build_pyr)

        diag = grid.diagonal
        # nothing occludes beyond the box: a longer cone than its diagonal traces nothing more
        b.L_ao = min(self.occlusion_distance, diag) if self.occlusion_distance >= 0 else diag
        b.L_sh = min(self.shadow_distance, diag) if self.shadow_distance >= 0 else diag
        lob = b.lobes
        wanted = []
        if lob is not None and lob.cone_weight > 0 and b.L_ao > 0:
            wanted.append(("ao", lob.cone_half_angle_deg, self.split, b.L_ao))
        if lob is not None and lob.sphere_weights and b.L_ao > 0:
            wanted.append(("sphere", lob.sphere_half_angle_deg, 3, b.L_ao))
        if not self.emission_absorption and b.L_sh > 0:
            for i, s in enumerate(suns):
                wanted.append((f"sun{i}", max(s.half_angle_deg, self.shadow_min_angle), self.shadow_split, b.L_sh))
        table_key = self._key(medium_key, wanted, self.initial_step, self.near_field, self.amplitude,
                              self.analytic_first, self.near_step, self.r_sigma, self.near_min)

        def build_tables():
            t = DeviceTables()
            near_step = self.near_step * float(min(grid.spacing_xyz))
            for name, ha, split, length in wanted:
                t.add(name, ha, split, length, b.pyr.sigma0, b.pyr.n_levels, self.initial_step * b.pyr.sigma0,
                      self.near_field, self.amplitude, self.analytic_first, near_step, self.r_sigma,
                      self.near_min)
            return t.upload()

        b.tables = self._cached("tables", table_key, build_tables)
        if lob is not None and lob.sphere_weights:
            d = np.asarray(lob.sphere_dirs, np.float32)
            b.sph_dir = [mi.Float(d[:, k]) for k in range(3)]
            b.sph_w = mi.Float(np.asarray(lob.sphere_weights, np.float32))
        b.cache = None
        if self.light_cache and not self.emission_absorption:
            b.cache = self._light_caches(scene, b, table_key)
        return b

    def _light_caches(self, scene, b, table_key):
        cache_key = self._key(table_key, self.light_cache)
        cache = self._cached("light_cache_grid", cache_key, lambda: LightCache(b.box, self.light_cache))
        occupied = self._occupied(b, cache.points)
        suns = [i for i in range(len(b.suns)) if f"sun{i}" in b.tables.specs]
        b.cached_suns = suns
        if suns:
            def build_shadow():
                def fn(p, active):
                    out = []
                    for i in suns:
                        d = mi.Vector3f(*b.suns[i].to_light)
                        dist = dr.minimum(b.box.exit_distance(p, d), opaque(b.L_sh))
                        out.append(self._cone(b, f"sun{i}", b.medium, p, d, dist, active))
                    return out
                tex = cache.build("shadow", fn, len(suns), occupied)
                dr.eval(tex.tensor())
                return tex
            self._cached("shadow_cache", self._key(cache_key, [(s.to_light, s.half_angle_deg) for s in b.suns]),
                         build_shadow)
        if b.env is not None and b.lobes is not None and (b.lobes.cone_weight > 0 or b.lobes.sphere_weights):
            eye, fwd = self._eye(scene)

            def build_ao():
                def fn(p, active):
                    wi = dr.normalize(mi.Point3f(*map(float, eye)) - p) if eye is not None else \
                        mi.Vector3f(*map(float, -fwd))
                    a = self._ambient(b, p, wi, active)
                    return [a[0], a[1], a[2]]
                tex = cache.build("ambient", fn, 3, occupied)
                dr.eval(tex.tensor())
                return tex
            self._cached("ao_cache", self._key(cache_key, None if eye is None else eye.tolist(), fwd.tolist(),
                                               id(b.env)), build_ao)
        return cache

    @staticmethod
    def _occupied(b, p):
        """Cache points whose block holds any extinction: only they get cones."""
        if b.occ is None:
            return mi.Bool(True)
        empty, _ = b.occ.empty_exit(mi.Ray3f(p, mi.Vector3f(1, 0, 0)), mi.Float(0.0), mi.Bool(True))
        return ~empty

    # ------------------------------------------------------------ lighting (traced into the kernel)

    def _cone(self, b, name, medium, p, axis, max_dist, active, sample=None):
        kappa = opaque(self.max_step_depth) if math.isfinite(self.max_step_depth) else None
        return cone_transmittance(b.pyr, b.tables, name, medium, p, axis, max_dist, active, kappa,
                                  self.split_near_field, b.occ, sample)

    def _env_radiance(self, b, d, active):
        si = dr.zeros(mi.SurfaceInteraction3f)
        si.wi = -d
        return b.env.eval(si, active)

    def _ambient(self, b, p, wi, active, sample=None):
        """Radiance from the environment scattered toward wi per unit albedo: AO cone + sphere cones."""
        S = mi.Color3f(0.0)
        L_ao = opaque(b.L_ao)
        if "ao" in b.tables.specs:
            dist = dr.minimum(b.box.exit_distance(p, wi), L_ao)
            T = self._cone(b, "ao", b.medium, p, wi, dist, active, sample)
            S += opaque(b.lobes.cone_weight) * self._env_radiance(b, wi, active) * T
        elif b.lobes.cone_weight > 0:  # occlusion_distance = 0: nothing occludes
            S += opaque(b.lobes.cone_weight) * self._env_radiance(b, wi, active)
        if "sphere" in b.tables.specs:
            frame = mi.Frame3f(wi)
            n = dr.opaque(mi.UInt32, len(b.lobes.sphere_weights))

            def cond(k, S):
                return active & (k < n)

            def body(k, S):
                d = frame.to_world(mi.Vector3f(*(dr.gather(mi.Float, b.sph_dir[c], k) for c in range(3))))
                dist = dr.minimum(b.box.exit_distance(p, d), L_ao)
                T = self._cone(b, "sphere", b.medium, p, d, dist, active, sample)
                return k + 1, S + dr.gather(mi.Float, b.sph_w, k) * self._env_radiance(b, d, active) * T

            _, S = dr.while_loop((mi.UInt32(0), S), cond, body, labels=("k", "S"), label="sphere_cones")
        elif b.lobes.sphere_weights:  # occlusion_distance = 0: the unoccluded sky, direction by direction
            frame = mi.Frame3f(wi)
            for k, w in enumerate(b.lobes.sphere_weights):
                S += opaque(w) * self._env_radiance(b, frame.to_world(mi.Vector3f(*b.lobes.sphere_dirs[k])), active)
        return S

    def _inscattered(self, b, p, wi, active, sample=None):
        """Radiance scattered toward wi at p per unit albedo: lobes x lights x cone transmittance."""
        if self.emission_absorption:
            return mi.Color3f(1.0)
        S = mi.Color3f(0.0)
        if b.env is not None:
            if b.cache is not None and "ambient" in b.cache.textures:
                a = b.cache.lookup("ambient", p)
                S += mi.Color3f(a[0], a[1], a[2])
            else:
                S += self._ambient(b, p, wi, active, sample)
        suns = list(range(len(b.suns)))
        if suns:
            ctx = mi.PhaseFunctionContext(None)
            mei = dr.zeros(mi.MediumInteraction3f)
            mei.p, mei.wi = p, wi
            mei.sh_frame = mi.Frame3f(wi)
            phase = b.medium.phase_function()
            cached = b.cache.lookup("shadow", p) if b.cache is not None and "shadow" in b.cache.textures else None
            slot = {i: k for k, i in enumerate(getattr(b, "cached_suns", []))}
            L_sh = opaque(b.L_sh)
            for k, i in enumerate(suns):
                s = b.suns[i]
                d = mi.Vector3f(*(opaque(c) for c in s.to_light))
                pv = phase.eval_pdf(ctx, mei, d, active)[0]
                lit = active & (dr.max(pv) > 0)  # no shadow cone where the phase function is zero
                if f"sun{i}" not in b.tables.specs:  # shadow_distance = 0: unshadowed
                    T = mi.Float(1.0)
                elif cached is not None:
                    T = cached[slot[i]]
                else:
                    dist = dr.minimum(b.box.exit_distance(p, d), L_sh)
                    T = self._cone(b, f"sun{i}", b.medium, p, d, dist, lit, sample)
                power = mi.Color3f(*(opaque(c) for c in s.power))
                S += dr.select(lit, power * pv * T, 0.0)
        return S

    # ------------------------------------------------------------ primary ray

    def _leap(self, b, ray, t, active, h):
        """t moved on by whole steps toward the exit of an empty block (or unchanged).

        Whole steps keep the jittered phase of the march: landing on block faces would align the samples of
        every pixel sample, which biases a coarse march."""
        if b.occ is None:
            return t
        empty, t_exit = b.occ.empty_exit(ray, t, active)
        return dr.select(empty, t + dr.floor((t_exit - t) / h) * h, t)

    def sample(self, scene, sampler, ray, medium=None, active=True):
        b = self._prepare(scene)
        ray = mi.Ray3f(ray)
        hit, t0, t1 = b.box.bbox().ray_intersect(ray)
        t0 = dr.maximum(t0, 0.0)
        active = mi.Bool(active) & hit & (t1 > t0)
        if self.shading == "sampled":
            L, T_out = self._sample_scattering_point(b, sampler, ray, t0, t1, active)
        else:
            L, T_out = self._march_steps(b, sampler, ray, t0, t1, active)
        if b.env is not None and not self.hide_emitters:
            L += dr.select(active, T_out, 1.0) * self._env_radiance(b, ray.d, mi.Bool(True))
        return L, mi.Bool(True), []

    def _march_steps(self, b, sampler, ray, t0, t1, active):
        """The paper's march: lighting at every step, composited front to back (METHOD 1.10).

        Steps of `step_size` voxels from a jittered start tile [t0, t1]. With ``max_step_depth`` a step is
        shortened so that its optical depth stays below that value, and its shading point is the expected
        depth of a scattering event inside it: a dense surface is thinner than a voxel, and lighting
        evaluated at the middle of an opaque step is lighting from inside the material (the AO cone toward
        the eye then runs back through the very layer in which the light scattered)."""
        h = opaque(b.step)
        thr = opaque(self.termination)
        adaptive = math.isfinite(self.max_step_depth)
        kappa = opaque(self.max_step_depth if adaptive else 1.0)
        h_min = opaque(1e-3 * b.step)
        wi = -ray.d

        def sigma(t, act):
            mei = dr.zeros(mi.MediumInteraction3f)
            mei.p = ray(t)
            mei.wi = wi
            sigma_s, _, sigma_t = b.medium.get_scattering_coefficients(mei, act)
            return sigma_s, sigma_t[0]

        def cond(t, t_grid, T, L):
            return active & (t < t1) & (T > thr)

        def body(t, t_grid, T, L):
            t_leap = self._leap(b, ray, t, active, h)
            t_grid = dr.select(t_leap > t, t_leap + h, t_grid)
            t = t_leap
            end = dr.minimum(t_grid, t1)
            seg = end - t
            if adaptive:
                _, s0 = sigma(t, active)
                seg = dr.minimum(seg, kappa / dr.maximum(s0, 1e-30))
                _, s1 = sigma(t + 0.5 * seg, active)
                seg = dr.minimum(seg, kappa / dr.maximum(s1, 1e-30))
            seg = dr.maximum(seg, dr.minimum(h_min, end - t))
            sigma_s, st = sigma(t + 0.5 * seg, active)
            albedo = sigma_s / dr.maximum(st, 1e-30)
            att = dr.exp(-st * seg)
            lit = active & (seg > 0) & (st > 0) & (dr.max(albedo) > 0)  # no lighting where nothing scatters
            if adaptive:
                x = st * seg
                depth = dr.select(x > 1e-3, 1 / dr.maximum(st, 1e-30) - seg * att / dr.maximum(1 - att, 1e-30),
                                  0.5 * seg)
            else:
                depth = 0.5 * seg
            S = self._inscattered(b, ray(t + depth), wi, lit)
            L = L + dr.select(lit, T * (1 - att) * albedo * S, 0.0)
            t_next = t + seg
            t_grid = dr.select(t_next >= t_grid, t_grid + h, t_grid)
            return t_next, t_grid, T * att, L

        # the first step ends at the jittered grid point, so that the steps tile [t0, t1]
        t_grid = t0 + sampler.next_1d(active) * h
        state = (mi.Float(t0), t_grid, mi.Float(1.0), mi.Color3f(0.0))
        t, _, T, L = dr.while_loop(state, cond, body, labels=("t", "t_grid", "T", "L"), label="primary")
        return L, T

    def _optical_depth_march(self, b, ray, t0, t1, active, tau_star=None, tau0=None):
        """March optical depth from t0 (where it is tau0); with tau_star, stop where it is reached.

        Simpson steps of ``step_size`` voxels from t0, shortened (with ``max_step_depth``) so that a step's
        optical depth stays below that value, empty blocks leapt over by whole steps. Returns (t, tau, x, found):
        the start of the step in which tau_star is reached, the optical depth there, the point inside the
        step where it is reached (the extinction taken as the parabola through the step's three values), and
        whether it was; or the end of the march. Resuming from the returned start repeats the same steps."""
        h = opaque(b.step)
        tau_max = opaque(-math.log(max(self.termination, 1e-12)))
        adaptive = math.isfinite(self.max_step_depth)
        kappa = opaque(self.max_step_depth if adaptive else 1.0)
        h_min = opaque(1e-3 * b.step)

        def sig(t):
            return extinction(b.medium, ray(t), active)

        def cond(t, tau, s_a, x_t, done):
            return active & ~done & (t < t1) & (tau < tau_max)

        def body(t, tau, s_a, x_t, done):
            t_leap = self._leap(b, ray, t, active, h)
            s_a = dr.select(t_leap > t, sig(t_leap), s_a)
            t = t_leap
            seg = dr.maximum(dr.minimum(h, t1 - t), 0.0)
            if adaptive:
                seg = dr.minimum(seg, kappa / dr.maximum(s_a, 1e-30))
                seg = dr.minimum(seg, kappa / dr.maximum(sig(t + 0.5 * seg), 1e-30))
                seg = dr.maximum(seg, dr.minimum(h_min, t1 - t))
            s_m, s_b = sig(t + 0.5 * seg), sig(t + seg)
            d_tau = seg * (s_a + 4 * s_m + s_b) / 6
            if tau_star is None:
                return t + seg, tau + d_tau, s_b, x_t, mi.Bool(False)
            done = (tau + d_tau >= tau_star) & (seg > 0)
            # invert tau(x) = int_0^x q, q the parabola through (0, s_a), (seg/2, s_m), (seg, s_b): Newton
            inv = 1 / dr.maximum(seg, 1e-30)
            c = 2 * (s_a + s_b - 2 * s_m) * inv * inv
            bq = (s_b - s_a) * inv - c * seg
            want = tau_star - tau
            x = seg * dr.clip(want / dr.maximum(d_tau, 1e-30), 0.0, 1.0)
            for _ in range(2):
                f = x * (s_a + x * (0.5 * bq + x * c / 3)) - want
                q = s_a + x * (bq + x * c)
                x = dr.clip(x - f / dr.maximum(q, 1e-6 * (s_a + s_m + s_b) + 1e-30), 0.0, seg)
            return dr.select(done, t, t + seg), dr.select(done, tau, tau + d_tau), \
                dr.select(done, s_a, s_b), t + x, done

        state = (mi.Float(t0), mi.Float(0.0) if tau0 is None else mi.Float(tau0), sig(mi.Float(t0)),
                 mi.Float(t0), mi.Bool(False))
        t, tau, _, x_t, done = dr.while_loop(state, cond, body, labels=("t", "tau", "s_a", "x_t", "done"),
                                             label="primary_tau")
        return t, tau, x_t, done

    def _sample_scattering_point(self, b, sampler, ray, t0, t1, active):
        """``shading_points`` lighting evaluations per pixel sample, at depths drawn from T(t) sigma_t(t).

        The primary ray's scattering distribution in the box has the CDF (1 - T(t)) / (1 - T_tot); the K
        points sit at its quantiles (k + xi) / K with one uniform xi per pixel sample (stratified), each
        weighted (1 - T_tot) / K: an unbiased estimate of the single-scattering integral for any K, whose
        points follow the opacity rather than a fixed step, so that a dense surface is lit where light
        scatters in it and empty or transparent stretches cost nothing. The march toward each quantile
        resumes where the previous one stopped."""
        _, tau_tot, _, _ = self._optical_depth_march(b, ray, t0, t1, active)
        T_tot = dr.exp(-tau_tot)
        opacity = 1 - T_tot
        xi = sampler.next_1d(active)
        u0 = sampler.next_2d(active) if self.cone_sampling else None
        n = dr.opaque(mi.UInt32, self.shading_points)
        inv_n = opaque(1.0 / self.shading_points)
        wi = -ray.d
        go = active & (T_tot < 1)

        def cond(k, t, tau, L):
            return go & (k < n)

        def body(k, t, tau, L):
            u = dr.minimum((mi.Float(k) + xi) * inv_n, 0.99999994)  # a stratified sampler may give xi = 1
            tau_star = -dr.log(dr.maximum(1 - u * opacity, 1e-30))
            # resumes at the start of the step in which the previous quantile was found
            t, tau, t_s, found = self._optical_depth_march(b, ray, t, t1, go, tau_star, tau)
            mei = dr.zeros(mi.MediumInteraction3f)
            mei.p = ray(t_s)
            sigma_s, _, sigma_t = b.medium.get_scattering_coefficients(mei, go)
            albedo = sigma_s / dr.maximum(sigma_t[0], 1e-30)
            lit = go & found & (sigma_t[0] > 0) & (dr.max(albedo) > 0)
            # the cones' 2D sample: the R2 sequence over the points of one pixel sample
            u = None if u0 is None else [u0[c] + mi.Float(k) * R2[c] for c in range(2)]
            S = self._inscattered(b, mei.p, wi, lit, u)
            return k + 1, t, tau, L + dr.select(lit, opacity * inv_n * albedo * S, 0.0)

        state = (mi.UInt32(0), mi.Float(t0), mi.Float(0.0), mi.Color3f(0.0))
        _, _, _, L = dr.while_loop(state, cond, body, labels=("k", "t", "tau", "L"), label="shading_points")
        return L, T_tot

    def aov_names(self):
        return []

    def traverse(self, callback):
        pass


__all__ = ["GaussianConeIntegrator", "PRESETS", "UnsupportedSceneError"]
