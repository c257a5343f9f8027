"""Monte Carlo cone transmittance: the paper's ray-traced reference (METHOD.md 2.4), as a Mitsuba integrator."""
from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi

from .base import VolconeIntegrator
from .lighting import phase_value
from .march import primary_radiance, read_march_params


class ConeMCIntegrator(VolconeIntegrator):
    r"""
    .. _integrator-cone_mc:

    Monte Carlo cone tracing (:monosp:`cone_mc`)
    --------------------------------------------

    .. pluginparameters::

     * - rays
       - |int|
       - Rays per cone and shading point (N of the paper's ground truth). (Default: 16)
     * - ray_step
       - |float|
       - Step of each ray's march through the medium, in voxels of the medium grid (smallest spacing).
         (Default: 0.5)
     * - ray_termination
       - |float|
       - A ray stops once its transmittance falls below this (the paper: 0.01). (Default: 0.001)
     * - occlusion_distance
       - |float|
       - Length of the AO rays in world units; negative: to the edge of the medium's box (what ``volpath``
         computes). The paper uses 0.5 x the box diagonal. (Default: -1)
     * - shadow_distance
       - |float|
       - Length of the shadow rays in world units; negative: to the box edge (paper: 0.75 D). (Default: -1)
     * - step_size
       - |float|
       - Step of the primary ray march, in voxels of the medium grid (smallest spacing). (Default: 0.5)
     * - termination
       - |float|
       - The primary march stops once the transmittance from the eye falls below this. (Default: 0.01)
     * - max_step_depth
       - |float|
       - Shorten a primary step so that its optical depth stays below this (as ``gaussian_cone``'s
         improved preset); ``inf``: fixed steps. (Default: 0.5)
     * - shade_at
       - |string|
       - Where a primary step is lit: ``centre`` (``gaussian_cone``'s paper preset), ``expected`` (the
         mean scattering depth in the step: its improved preset) or ``sampled`` (a point drawn from the
         step's own scattering density, extinction linear across the step: the estimate then converges
         to ``volpath``). (Default: ``sampled``)
     * - sphere_cones
       - |int|
       - Strata (equal-area bands about the eye direction) of the rays that integrate the isotropic / hg
         part of the phase function under an environment emitter; ``rays`` rays each. (Default: 8)
     * - hide_emitters
       - |bool|
       - Hide the environment seen directly through the medium. (Default: false)

    It reads a scene as ``gaussian_cone`` does (one ``heterogeneous``/``homogeneous`` medium in a ``cube``
    with a ``null`` BSDF; phase ``cone_phase``, ``isotropic``, ``hg``, ``blendphase`` of these; emitters
    ``constant``/``envmap``, ``directional``, ``cone_light``) and marches the primary ray the same way; only
    the transmittance toward the lights differs: instead of a cone approximation, each cone is integrated
    by ``rays`` Monte Carlo rays, each ray-marched through the medium's own extinction
    (``get_scattering_coefficients``) from the shading point (no gap) to the box edge or the cone length,
    with a jittered midpoint rule (exact for homogeneous media). Directions come from the sampler (fresh
    at every shading point) and are drawn from the integrand's own density:

    - the ``cone_phase`` lobe (the directional-occlusion cone toward the eye): cosine-weighted about the
      axis inside the cone, which is the lobe itself, so each ray weighs lobe mass x environment radiance
      toward it x transmittance / N (the paper's cosine-weighted average, METHOD 1.1);
    - the rest of the phase function (isotropic, hg): uniform on the sphere, stratified in ``sphere_cones``
      bands, weighted by that rest of the phase function;
    - a ``cone_light`` sun: uniform in solid angle inside its cone (its radiance is uniform), weighted by
      the phase function toward each ray; a ``directional`` light: one ray.

    The paper's ground truth draws theta and phi uniformly instead (not uniform in solid angle, METHOD
    2.4); here the estimate is unbiased for the cone integral, so with ``shade_at = sampled`` it converges
    to ``volpath`` (``max_depth = 2``) as ``rays``, spp, 1 / ``ray_step`` and 1 / ``step_size`` grow. What
    remains at finite steps is quadrature: exp(-tau) of a jittered midpoint estimate of tau is biased
    upward where a step crosses a thin dense layer (measured +5 % on an 8x downsampled opaque head at the
    default 0.5 voxel steps, within 1 % at 0.1). Cost: ``rays`` ray marches per cone and lit primary step
    (``sphere_cones`` x ``rays`` for the sphere part).
    """

    plugin = "cone_mc"

    def __init__(self, props: mi.Properties):
        super().__init__(props)
        p = self.params
        self.rays = p.int("rays", 16, lo=1, hi=4096)
        self.ray_step = p.float("ray_step", 0.5, lo=1e-3, hi=64.0)
        self.ray_termination = p.float("ray_termination", 1e-3, lo=0.0, hi=1.0)
        read_march_params(self, p, shade_at="sampled")

    def to_string(self):
        return (f"ConeMCIntegrator[rays={self.rays}, ray_step={self.ray_step}, step_size={self.step_size}, "
                f"shade_at={self.shade_at}]")

    def _prepare(self, scene):
        return self.scene_lighting(scene, occlusion_distance=self.occlusion_distance,
                                   shadow_distance=self.shadow_distance, sphere_cones=self.sphere_cones)

    # ------------------------------------------------------------ kernel pieces

    def _transmittance(self, b, sampler, p, d, dist, active):
        """exp(-int_0^dist sigma_t(p + s d) ds): midpoint rule on steps of ``ray_step`` voxels, jittered start."""
        h = self.ray_step * b.voxel
        tau_max = -math.log(max(self.ray_termination, 1e-30))
        first = sampler.next_1d(active) * h  # end of the first (partial) step

        def cond(s, e, tau):
            return active & (s < dist) & (tau < tau_max)

        def body(s, e, tau):
            e = dr.minimum(e, dist)
            mei = dr.zeros(mi.MediumInteraction3f)
            mei.p = p + (0.5 * (s + e)) * d
            _, _, sig = b.medium.get_scattering_coefficients(mei, active)
            return e, e + h, tau + sig[0] * (e - s)

        _, _, tau = dr.while_loop((mi.Float(0.0), first, mi.Float(0.0)), cond, body,
                                  labels=("s", "e", "tau"), label="mc_ray")
        return dr.exp(-tau)

    def _rays(self, n, active, sampler, ray_fn):
        """sum over k < n of ray_fn(k, sampler) (Color3f), one symbolic loop."""
        n_op = dr.opaque(mi.UInt32, n)

        def cond(k, S, sampler):
            return active & (k < n_op)

        def body(k, S, sampler):
            return k + 1, S + ray_fn(k, sampler), sampler

        _, S, _ = dr.while_loop((mi.UInt32(0), mi.Color3f(0.0), sampler), cond, body,
                                labels=("k", "S", "sampler"), label="mc_rays")
        return S

    def _inscattered(self, b, p, wi, active, sampler):
        """Radiance scattered toward wi at p per unit albedo, every light integrated by Monte Carlo rays."""
        S = mi.Color3f(0.0)
        N = self.rays
        frame = mi.Frame3f(wi)
        lobes = b.lobes
        cone_w = lobes.cone_weight if lobes is not None else 0.0
        if b.env is not None and cone_w > 0 and b.L_ao > 0:
            th = math.radians(lobes.cone_half_angle_deg)
            sin_a = math.sin(th)

            def ao_ray(k, sampler):
                disk = mi.warp.square_to_uniform_disk_concentric(sampler.next_2d(active)) * sin_a
                d = frame.to_world(mi.Vector3f(disk.x, disk.y, dr.safe_sqrt(1 - dr.squared_norm(disk))))
                T = self._transmittance(b, sampler, p, d, b.box.ray_length(p, d, b.L_ao), active)
                return (cone_w / N) * b.env_radiance(d, active) * T

            S += self._rays(N, active, sampler, ao_ray)
        if b.env is not None and b.sph_w is not None and b.L_ao > 0:
            # the phase function minus its cone_phase lobe, on the sphere in equal-area bands of z = cos
            n_bands = self.sphere_cones
            n_tot = n_bands * N
            cos_a = math.cos(math.radians(lobes.cone_half_angle_deg)) if cone_w > 0 else 2.0
            lobe_norm = cone_w / (math.pi * (1 - cos_a * cos_a)) if cone_w > 0 else 0.0

            def sphere_ray(k, sampler):
                u = sampler.next_2d(active)
                band = mi.Float(k // N)
                z = 1 - 2 * (band + u.x) / n_bands
                r = dr.safe_sqrt(1 - z * z)
                sp, cp = dr.sincos(2 * math.pi * u.y)
                d = frame.to_world(mi.Vector3f(r * cp, r * sp, z))
                pv = phase_value(b.medium, p, wi, d, active)
                if cone_w > 0:
                    pv = dr.maximum(pv - dr.select(z > cos_a, z * lobe_norm, 0.0), 0.0)
                lit = active & (dr.max(pv) > 0)
                T = self._transmittance(b, sampler, p, d, b.box.ray_length(p, d, b.L_ao), lit)
                return dr.select(lit, (4 * math.pi / n_tot) * pv * b.env_radiance(d, lit) * T, 0.0)

            S += self._rays(n_tot, active, sampler, sphere_ray)
        if b.L_sh > 0:
            for s in b.suns:
                axis = mi.Vector3f(*s.to_light)
                delta = s.half_angle_deg <= 0
                n = 1 if delta else N
                cos_s = math.cos(math.radians(s.half_angle_deg))
                sun_frame = mi.Frame3f(axis)
                power = mi.Color3f(s.power)

                def sun_ray(k, sampler, axis=axis, delta=delta, n=n, cos_s=cos_s, sun_frame=sun_frame,
                            power=power):
                    if delta:
                        d = axis
                    else:
                        d = sun_frame.to_world(mi.warp.square_to_uniform_cone(sampler.next_2d(active), cos_s))
                    pv = phase_value(b.medium, p, wi, d, active)
                    lit = active & (dr.max(pv) > 0)
                    T = self._transmittance(b, sampler, p, d, b.box.ray_length(p, d, b.L_sh), lit)
                    return dr.select(lit, (1.0 / n) * power * pv * T, 0.0)

                S += self._rays(n, active, sampler, sun_ray)
        return S

    # ------------------------------------------------------------ render

    def sample(self, scene, sampler, ray, medium=None, active=True):
        b = self._prepare(scene)
        L = primary_radiance(b, sampler, ray, active, lambda p, wi, lit, smp: self._inscattered(b, p, wi, lit, smp),
                             step=self.step_size * b.voxel, termination=self.termination, shade_at=self.shade_at,
                             max_step_depth=self.max_step_depth, hide_emitters=self.hide_emitters, medium=medium)
        return L, mi.Bool(True), []


__all__ = ["ConeMCIntegrator"]
