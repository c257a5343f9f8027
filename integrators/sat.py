"""Extinction-based shading with a 3D summed-area table (Schlegel, Makhinya & Pajarola 2011), a peer method.

METHOD.md section 4: optical depth is a sum, so a summed-area table (SAT) of the extinction gives the
integral of sigma_t over any axis-aligned box from its 8 corners. Ambient occlusion averages the optical
depth over concentric cubic shells around the shading point; soft shadows cover the cone toward a light
with a sequence of axis-aligned cuboids along the light's dominant axis. Both exponentiate the summed
optical depth once: exp(-sum), not a mean of transmittances.

The scene reading, the primary march and the compositing are those of ``gaussian_cone`` with
``shading="steps"``, shared through :mod:`.march` and :mod:`.lighting`; only the transmittance toward the lights differs.
"""
from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi
import numpy as np

from .base import VolconeIntegrator
from .march import SHADE_AT, primary_radiance
from .medium import TAU_OPAQUE
from .scene_lighting import UnsupportedSceneError

_PLUGIN = "sat"

#: E[1 / max_k |w_k|] over uniform directions w: the mean chord of a unit-thickness cubic shell seen from its
#: centre, (6 / 4 pi) * int_{[-1,1]^2} du dv / (1 + u^2 + v^2). With it the shell sum below is exact for a
#: homogeneous medium: sum_i mean_i * c * dr = the direction-averaged optical depth out to the last shell.
CUBE_MEAN_CHORD = 1.2213748039031693



# ---------------------------------------------------------------- the table (host)


def build_sat(sigma_t: np.ndarray) -> np.ndarray:
    """Summed-area table of sigma_t (z, y, x): S[k, j, i] = sum of the voxels with z < k, y < j, x < i.

    Float64 throughout, shape (z+1, y+1, x+1). Trilinear interpolation of S at continuous voxel
    coordinates is the exact integral of the piecewise-constant (nearest) extinction over [0, u]^3, so box
    integrals need no rounding to whole voxels.
    """
    s = np.asarray(sigma_t, np.float64)
    out = np.zeros(tuple(n + 1 for n in s.shape), np.float64)
    out[1:, 1:, 1:] = s.cumsum(0).cumsum(1).cumsum(2)
    return out


def box_integral_numpy(sigma_t, spacing_xyz, box_min, lo, hi) -> float:
    """Reference (no SAT): integral of the nearest-voxel extinction over the world box [lo, hi] by overlap."""
    s = np.asarray(sigma_t, np.float64)
    w = []
    for k, n in enumerate((s.shape[2], s.shape[1], s.shape[0])):
        edges = box_min[k] + spacing_xyz[k] * np.arange(n + 1)
        w.append(np.clip(np.minimum(edges[1:], hi[k]) - np.maximum(edges[:-1], lo[k]), 0, None))
    return float(np.einsum("zyx,x,y,z->", s, w[0], w[1], w[2]))


class DeviceSAT:
    """The SAT on the device (Float64) and the box integral of sigma_t from it."""

    def __init__(self, grid):
        sat = build_sat(grid.sigma_t)
        self.max_value = float(sat[-1, -1, -1])
        self.data = mi.Float64(sat.ravel())
        self.n_xyz = grid.dims_xyz
        self.n = [dr.opaque(mi.UInt32, n) for n in self.n_xyz]
        self.nf = [dr.opaque(mi.Float64, float(n)) for n in self.n_xyz]
        self.lo = [dr.opaque(mi.Float64, float(v)) for v in grid.box_min]
        sp = grid.spacing_xyz
        self.inv_sp = [dr.opaque(mi.Float64, 1.0 / v) for v in sp]
        self.voxel_volume = dr.opaque(mi.Float64, float(np.prod(sp)))
        self.nbytes = int(sat.nbytes)

    def _corner(self, u):
        """S at continuous voxel coordinates u (3 Float64): trilinear, so exact for box integrals."""
        i0, f = [], []
        for k in range(3):
            uk = dr.clip(u[k], 0.0, self.nf[k])
            a = dr.minimum(mi.UInt32(uk), self.n[k] - 1)
            i0.append(a)
            f.append(uk - mi.Float64(a))
        sx = self.n[0] + 1
        sxy = sx * (self.n[1] + 1)
        base = i0[0] + i0[1] * sx + i0[2] * sxy
        acc = mi.Float64(0.0)
        for dz in (0, 1):
            wz = f[2] if dz else 1.0 - f[2]
            for dy in (0, 1):
                wy = wz * (f[1] if dy else 1.0 - f[1])
                row = base + dy * sx + dz * sxy
                v0 = dr.gather(mi.Float64, self.data, row)
                v1 = dr.gather(mi.Float64, self.data, row + 1)
                acc += wy * dr.lerp(v0, v1, f[0])
        return acc

    def box_integral(self, lo, hi):
        """Integral of sigma_t (world units) over the world boxes [lo, hi] (3 Float64 each); 0 outside."""
        ul = [(lo[k] - self.lo[k]) * self.inv_sp[k] for k in range(3)]
        uh = [(hi[k] - self.lo[k]) * self.inv_sp[k] for k in range(3)]
        acc = mi.Float64(0.0)
        for cx in (0, 1):
            for cy in (0, 1):
                for cz in (0, 1):
                    c = self._corner([uh[0] if cx else ul[0], uh[1] if cy else ul[1], uh[2] if cz else ul[2]])
                    acc += c if (cx + cy + cz) % 2 == 1 else -c  # inclusion-exclusion, + at hi
        return acc * self.voxel_volume


# ---------------------------------------------------------------- shadow cuboids (host geometry)


def cuboid_geometry(to_light, half_angle_deg: float) -> dict:
    """The cone toward a distant light as cuboids along its dominant axis (METHOD 4; host constants).

    Returns the dominant axis ``k``, its sign, 1/|d_k| (ray length per unit of axial distance) and, per
    secondary axis j, the cross-section (lo, hi) per unit axial distance: the tangents of the cone's two
    edge rays in the (j, k) plane, as in the authors' re-implementation (rc1pextbsd).
    """
    d = np.asarray(to_light, float)
    d = d / np.linalg.norm(d)
    k = int(np.argmax(np.abs(d)))
    th = math.radians(half_angle_deg)
    out = {"axis": k, "sign": 1.0 if d[k] > 0 else -1.0, "len_per_axial": 1.0 / abs(d[k]), "cross": {}}
    for j in range(3):
        if j == k:
            continue
        phi = math.atan2(d[j], abs(d[k]))
        out["cross"][j] = (math.tan(phi - th), math.tan(phi + th))
    return out


class SATIntegrator(VolconeIntegrator):
    r"""
    .. _integrator-sat:

    Extinction-based shading with a summed-area table (:monosp:`sat`)
    -----------------------------------------------------------------

    .. pluginparameters::

     * - shells
       - |int|
       - Number of concentric cubic shells of the ambient occlusion (re-implementation: 15). (Default: 15)
     * - shell_step
       - |float|
       - Radius step of the shells in voxels of the medium grid (smallest spacing); the outermost shell has
         half-size ``shells * shell_step`` (re-implementation: 1). (Default: 1)
     * - ao_weighting
       - |string|
       - How the shells' extinction becomes an optical depth: ``reimpl`` (the authors' re-implementation)
         or ``chord`` (normalised; exact for homogeneous media). See below. (Default: ``reimpl``)
     * - shadow_step
       - |float|
       - Length of each shadow cuboid along the light's dominant axis, in voxels (re-implementation's
         sample interval: 2). (Default: 2)
     * - shadow_initial_step
       - |float|
       - Gap before the first shadow cuboid, in voxels along the dominant axis, with nothing sampled
         (re-implementation: 2). (Default: 2)
     * - shadow_distance
       - |float|
       - Length of the shadow cones in world units; negative: to the edge of the medium's box, which is what
         ``volpath`` computes (the re-implementation uses 0.75 x the box diagonal). (Default: -1)
     * - step_size
       - |float|
       - Step of the primary ray march, in voxels of the medium grid (smallest spacing). (Default: 0.5)
     * - termination
       - |float|
       - The primary march stops once the transmittance from the eye falls below this. (Default: 0.01)
     * - shade_at
       - |string|
       - Where a primary step is lit (:data:`.march.SHADE_AT`): ``centre`` (as ``gaussian_cone``'s
         paper/improved presets), ``expected`` or ``sampled``. (Default: ``centre``)
     * - sphere_cones
       - |int|
       - Directions that weight an ``envmap``'s radiance by the non-cone part of the phase function (the
         occlusion itself is one value for all directions). (Default: 8)
     * - hide_emitters
       - |bool|
       - Hide the environment seen directly through the medium. (Default: false)

    **Ambient occlusion** (under ``constant`` / ``envmap``; every lobe of the phase function gets it).
    Cubes of half-size r_i = i * shell_step voxels (i = 1..n, n = shells) are centred on the shading point;
    the SAT gives each cube's extinction integral I_i, and the shell between two cubes its integral
    dI_i = I_i - I_{i-1} (world units: sigma_t x volume). The occlusion is exp(-tau_AO) with

    - ``reimpl`` (``rc1pextbsd/ebs_ray_bbox_marching.comp``): tau_AO = (1 / n_s^2) sum_i S_i / i_s^2, with
      S_i = dI_i / v^2 the shell's voxel sum times the voxel length v (the re-implementation's unit: one
      voxel = one length unit), i_s = i * shell_step and n_s = n * shell_step. A 1/r^2 weighting of the
      volume with an ad-hoc overall 1/r_n^2: about 24 / (n_s^2 * 1.22) of the direction-averaged optical
      depth of a homogeneous medium (x0.09 at the defaults), and not invariant to the voxel size;
    - ``chord``: tau_AO = sum_i dI_i / V_i * c * (r_i - r_{i-1}), V_i the shell's volume and c =
      :data:`CUBE_MEAN_CHORD` = 1.2214 the mean chord of a cubic shell of unit thickness: the paper's 1/r^2
      weighting int sigma_t(y) / (4 pi |y|^2) dV (the direction-averaged optical depth out to r_n) with |y|
      taken as the shell's radius, exact for a homogeneous medium.

    The method is **omnidirectional**: the ``cone_phase`` lobe (directional occlusion toward the eye, what
    ``gaussian_cone`` and ``volpath`` compute) gets the occlusion of all directions, including the medium
    behind and beside the point, out to r_n only; and it exponentiates a mean optical depth (exp(-mean),
    never darker than the mean of transmittances it stands for). Both are properties of the method.

    **Shadows** (``directional`` / ``cone_light``, weighted by the phase function toward the light, as in
    ``gaussian_cone``). The cone of the light's half-angle toward it is covered by cuboids of length
    ``shadow_step`` voxels along the light's dominant axis, after a gap of ``shadow_initial_step``; across
    it, each cuboid spans the cone's two edge rays in each secondary plane at the cuboid's middle (the
    re-implementation's construction), at least one voxel wide. The optical depth is sum(mean extinction x
    ray length through the cuboid) (the re-implementation sums the means alone), the transmittance exp(-.).
    Cuboids are volume-aligned and at least a voxel wide, so they over-cover the cone, and their mean
    extinction is exponentiated once: enlarged, blurred, too light shadows (METHOD 4). The march stops at
    the box edge or after ``shadow_distance``.

    **Precision.** The SAT is built and stored in float64 (host and device), and box corners are computed
    in float64 from the float32 shading point, so differences of large prefix sums lose no small boxes
    (float32 storage would give absolute errors of ~6e-8 x the volume's total extinction per corner).
    Trilinear interpolation of the SAT integrates the nearest-voxel extinction exactly over any box, so
    boxes need no rounding to whole voxels; ``volpath`` sees the trilinear extinction (same mass).
    Cost: 64 float64 gathers per box (8 corners x 8 trilinear taps): ``shells`` boxes per AO evaluation,
    one per cuboid per sun.

    Scenes, primary march and refusals are ``gaussian_cone``'s (:meth:`.base.VolconeIntegrator.scene_lighting`,
    :func:`.march.primary_radiance`); lights must have half-angles below 45 degrees.
    """

    plugin = _PLUGIN

    def __init__(self, props: mi.Properties):
        super().__init__(props)
        p = self.params
        self.shells = p.int("shells", 15, lo=1, hi=256)
        self.shell_step = p.float("shell_step", 1.0, lo=0.0, hi=1e3, lo_open=True)
        self.ao_weighting = p.choice("ao_weighting", "reimpl", ("reimpl", "chord"))
        self.shadow_step = p.float("shadow_step", 2.0, lo=0.0, hi=1e3, lo_open=True)
        self.shadow_initial_step = p.float("shadow_initial_step", 2.0, lo=0.0, hi=1e4)
        self.shadow_distance = p.float("shadow_distance", -1.0)
        self.step_size = p.float("step_size", 0.5, lo=1e-3, hi=64.0)
        self.termination = p.float("termination", 0.01, lo=0.0, hi=1.0)
        self.shade_at = p.choice("shade_at", "centre", SHADE_AT)
        self.sphere_cones = p.int("sphere_cones", 8, lo=1, hi=64)
        self.hide_emitters = p.bool("hide_emitters", False)

    def to_string(self):
        return (f"SATIntegrator[shells={self.shells}, shell_step={self.shell_step}, ao_weighting={self.ao_weighting}, "
                f"shadow_step={self.shadow_step}, step_size={self.step_size}]")

    # ------------------------------------------------------------ precomputation (host, cached)

    def _prepare(self, scene):
        """The scene's lighting, with the summed-area table of its medium and one cuboid set per sun."""
        lt = self.scene_lighting(scene, occlusion_distance=-1.0, shadow_distance=self.shadow_distance,
                                 sphere_cones=self.sphere_cones)
        for s in lt.suns:
            if s.half_angle_deg >= 45.0:
                raise UnsupportedSceneError(f"{_PLUGIN}: light {s.name!r} has half-angle {s.half_angle_deg} deg; "
                                            "the cuboid construction accepts half-angles below 45 deg")
        g = lt.grid
        lt.sat = self.cached("sat", g.key, lambda: DeviceSAT(g))
        lt.cuboids = [cuboid_geometry(s.to_light, s.half_angle_deg) for s in lt.suns]
        return lt

    # ------------------------------------------------------------ lighting (traced into the kernel)

    def _ao_optical_depth(self, b, p, active):
        """sum_i mean extinction of cubic shell i x its mean chord, about p (METHOD 4)."""
        p64 = [mi.Float64(p[k]) for k in range(3)]
        dr_ = dr.opaque(mi.Float64, self.shell_step * b.voxel)
        n = dr.opaque(mi.UInt32, self.shells)
        step_vox = dr.opaque(mi.Float64, self.shell_step)
        inv_vox2 = dr.opaque(mi.Float64, 1.0 / b.voxel ** 2)

        def cond(i, inner, tau):
            return active & (i < n)

        def body(i, inner, tau):
            r = mi.Float64(i + 1) * dr_
            cube = b.sat.box_integral([c - r for c in p64], [c + r for c in p64])
            if self.ao_weighting == "chord":
                r0 = r - dr_
                w = (CUBE_MEAN_CHORD * dr_) / (8.0 * (r * r * r - r0 * r0 * r0))
            else:  # the re-implementation: voxel sums / r_i^2 (r in shell steps), all / r_n^2 at the end
                ri = mi.Float64(i + 1) * step_vox
                w = inv_vox2 / (ri * ri)
            return i + 1, cube, tau + (cube - inner) * w

        _, _, tau = dr.while_loop((mi.UInt32(0), mi.Float64(0.0), mi.Float64(0.0)), cond, body,
                                  labels=("i", "inner", "tau"), label="sat_shells")
        if self.ao_weighting == "reimpl":
            tau = tau * dr.opaque(mi.Float64, 1.0 / (self.shells * self.shell_step) ** 2)
        return mi.Float(tau)

    def _shadow_optical_depth(self, b, g, p, max_dist, active):
        """sum over cuboids along the dominant axis of mean extinction x ray length (METHOD 4)."""
        k = g["axis"]
        p64 = [mi.Float64(p[c]) for c in range(3)]
        a_max = mi.Float64(max_dist) * dr.opaque(mi.Float64, 1.0 / g["len_per_axial"])
        da = dr.opaque(mi.Float64, self.shadow_step * b.voxel)
        sign = g["sign"]
        length = dr.opaque(mi.Float64, g["len_per_axial"])
        cross = {j: tuple(dr.opaque(mi.Float64, v) for v in (lo, hi, b.grid.spacing_xyz[j]))
                 for j, (lo, hi) in g["cross"].items()}

        def cond(a, tau):
            return active & (a < a_max) & (tau < TAU_OPAQUE)

        def body(a, tau):
            a1 = dr.minimum(a + da, a_max)
            lo, hi = [None] * 3, [None] * 3
            if sign > 0:
                lo[k], hi[k] = p64[k] + a, p64[k] + a1
            else:
                lo[k], hi[k] = p64[k] - a1, p64[k] - a
            am = 0.5 * (a + a1)
            for j, (t_lo, t_hi, sp) in cross.items():
                mid = p64[j] + am * 0.5 * (t_lo + t_hi)
                half = 0.5 * dr.maximum(am * (t_hi - t_lo), sp)  # at least one voxel across
                lo[j], hi[j] = mid - half, mid + half
            vol = (hi[0] - lo[0]) * (hi[1] - lo[1]) * (hi[2] - lo[2])
            mean = b.sat.box_integral(lo, hi) / vol
            return a1, tau + mi.Float(mean * (a1 - a) * length)

        a0 = mi.Float64(dr.opaque(mi.Float64, self.shadow_initial_step * b.voxel))
        _, tau = dr.while_loop((a0, mi.Float(0.0)), cond, body, labels=("a", "tau"), label="sat_cuboids")
        return tau

    def _inscattered(self, b, p, wi, active):
        """Radiance scattered toward wi at p per unit albedo: ambient x SAT occlusion + suns x cuboid shadows.

        One occlusion value for the whole ambient term (the shells about p have no direction): every
        ambient cone gets the same transmittance."""
        T_ao = dr.exp(-self._ao_optical_depth(b, p, active)) if b.env is not None else None

        def cone_T(kind, p, axis, half_angle_deg, max_dist, active):
            if kind in ("ao", "sphere"):
                return T_ao
            dist = b.box.ray_length(p, axis, max_dist)  # to where the axis leaves the box
            return dr.exp(-self._shadow_optical_depth(b, b.cuboids[int(kind[3:])], p, dist, active))

        return b.inscattered(p, wi, active, cone_T)

    # ------------------------------------------------------------ render

    def sample(self, scene, sampler, ray, medium=None, active=True):
        b = self._prepare(scene)
        L = primary_radiance(b, sampler, ray, active, lambda p, wi, lit, smp: self._inscattered(b, p, wi, lit),
                             step=self.step_size * b.voxel, termination=self.termination, shade_at=self.shade_at,
                             hide_emitters=self.hide_emitters, medium=medium)
        return L, mi.Bool(True), []


__all__ = ["SATIntegrator", "CUBE_MEAN_CHORD", "TAU_OPAQUE", "build_sat", "box_integral_numpy", "cuboid_geometry",
           "DeviceSAT"]
