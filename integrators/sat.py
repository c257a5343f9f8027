"""Extinction-based shading with a 3D summed-area table (Schlegel, Makhinya & Pajarola 2011), a peer method.

METHOD.md section 4: optical depth is a sum, so a summed-area table (SAT) of the extinction gives the
integral of sigma_t over any axis-aligned box from its 8 corners. Ambient occlusion averages the optical
depth over concentric cubic shells around the shading point; soft shadows cover the cone toward a light
with a sequence of axis-aligned cuboids along the light's dominant axis. Both exponentiate the summed
optical depth once: exp(-sum), not a mean of transmittances.

The primary march, the scene reading and the compositing are those of ``gaussian_cone`` with
``shading="steps"`` (this class derives from it and replaces only the lighting); only the transmittance
toward the lights differs.
"""
from __future__ import annotations

import contextlib
import math

import drjit as dr
import mitsuba as mi
import numpy as np

from .cone_kernels import Box, opaque
from .gaussian_cone import GaussianConeIntegrator
from .occupancy import Occupancy
from .scene_lighting import UnsupportedSceneError, ambient_lobes, check_grid_alignment, medium_grid, scene_lights

#: E[1 / max_k |w_k|] over uniform directions w: the mean chord of a unit-thickness cubic shell seen from its
#: centre, (6 / 4 pi) * int_{[-1,1]^2} du dv / (1 + u^2 + v^2). With it the shell sum below is exact for a
#: homogeneous medium: sum_i mean_i * c * dr = the direction-averaged optical depth out to the last shell.
CUBE_MEAN_CHORD = 1.2213748039031693

TAU_OPAQUE = 30.0  # a shadow march that has gathered this optical depth (T < 1e-13) stops


# ---------------------------------------------------------------- shared by sat and slice_dos


def param_int(props, plugin, name, default, lo=None, hi=None, allowed=None):
    """An integer parameter, checked; the error names the plugin, the parameter and what is accepted."""
    v = props.get(name, default)
    if isinstance(v, float) and v.is_integer():
        v = int(v)
    ok = isinstance(v, int) and not isinstance(v, bool)
    ok = ok and (allowed is None or v in allowed) and (lo is None or v >= lo) and (hi is None or v <= hi)
    if not ok:
        acc = f"one of {list(allowed)}" if allowed else f"an integer in [{lo}, {hi}]"
        raise ValueError(f"{plugin}: {name}={v!r}; accepted: {acc}")
    return v


def param_float(props, plugin, name, default, lo=-math.inf, hi=math.inf, lo_open=False):
    """A float parameter in [lo, hi] (or (lo, hi] with lo_open); the error names plugin and parameter."""
    v = props.get(name, default)
    try:
        v = float(v)
    except (TypeError, ValueError):
        raise ValueError(f"{plugin}: {name}={v!r} is not a number") from None
    if math.isnan(v) or v < lo or v > hi or (lo_open and v == lo):
        raise ValueError(f"{plugin}: {name}={v!r}; accepted: a number in {'(' if lo_open else '['}{lo}, {hi}]")
    return v


@contextlib.contextmanager
def scene_errors(plugin: str):
    """Re-raise scene_lighting's refusals (worded for gaussian_cone) under this plugin's name."""
    try:
        yield
    except UnsupportedSceneError as e:
        msg = str(e)
        if msg.startswith("gaussian_cone:"):
            msg = plugin + ":" + msg[len("gaussian_cone:"):]
        raise UnsupportedSceneError(msg) from e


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

    def __init__(self, grid, box: Box):
        sat = build_sat(grid.sigma_t)
        self.max_value = float(sat[-1, -1, -1])
        self.data = mi.Float64(sat.ravel())
        self.n_xyz = grid.dims_xyz
        self.n = [dr.opaque(mi.UInt32, n) for n in self.n_xyz]
        self.nf = [dr.opaque(mi.Float64, float(n)) for n in self.n_xyz]
        self.lo = [dr.opaque(mi.Float64, v) for v in box.min_xyz]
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


class _Setup:
    """What one render needs: medium, lights, box, SAT, occupancy (for the shared primary march)."""


class SATIntegrator(GaussianConeIntegrator):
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
         half-size ``shells * shell_step``. (Default: 1)
     * - shadow_step
       - |float|
       - Length of each shadow cuboid along the light's dominant axis, in voxels (re-implementation's
         sample interval: 2). (Default: 2)
     * - shadow_initial_step
       - |float|
       - Gap before the first shadow cuboid, in voxels along the dominant axis, with nothing sampled
         (re-implementation: 2). (Default: 0)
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
     * - empty_space_block
       - |int|
       - Leap over empty blocks of this many voxels in the primary march; 0 disables. (Default: 8)
     * - sphere_cones
       - |int|
       - Directions that weight an ``envmap``'s radiance by the phase function (the occlusion itself is one
         value for all of them). (Default: 8)
     * - hide_emitters
       - |bool|
       - Hide the environment seen directly through the medium. (Default: false)

    **Ambient occlusion** (under ``constant`` / ``envmap``). Cubes of half-size r_i = i * shell_step voxels
    (i = 1..shells) are centred on the shading point; the SAT gives each cube's extinction integral, the
    difference of two consecutive cubes a shell's mean extinction. The occlusion is
    exp(-sum_i mean_i * c * (r_i - r_{i-1})) with c = :data:`CUBE_MEAN_CHORD` = 1.2214, the mean chord of a
    cubic shell of unit thickness. This is the paper's 1/r^2 weighting of the volume (the direction-averaged
    optical depth int tau(y) / (4 pi |y|^2) dV) with |y| taken as the shell's radius; it is exact for a
    homogeneous medium. The authors' re-implementation instead multiplies sum_i S_i / r_i^2 (S_i the shell's
    voxel sum) by 1 / r_n^2, i.e. about 24 / (c * shells * shell_step^2) times less optical depth (a darkness
    factor): ``sat`` uses the normalised form, so no weight needs tuning. The method is **omnidirectional**:
    the ``cone_phase`` lobe (directional occlusion toward the eye, what ``gaussian_cone`` and ``volpath``
    compute) gets the same occlusion as every other direction, including the medium behind the point and
    beside it; and it only sees medium within the outermost shell. Both are properties of the method, not
    of this implementation.

    **Shadows** (``directional`` / ``cone_light``, weighted by the phase function toward the light, as in
    ``gaussian_cone``). The cone of the light's half-angle toward it is covered by cuboids of length
    ``shadow_step`` voxels along the light's dominant axis; across it, each cuboid spans the cone's two edge
    rays in each secondary plane at the cuboid's middle (the re-implementation's construction), at least
    one voxel wide. The optical depth is sum(mean extinction x ray length through the cuboid), the
    transmittance exp(-.). Cuboids are volume-aligned, so an oblique cone is over-covered: enlarged,
    blurred shadows (METHOD 4). The march stops at the box edge or after ``shadow_distance``.

    **Precision.** The SAT is built and stored in float64 (host and device), and box corners are computed
    in float64 from the float32 shading point, so differences of large prefix sums lose no small boxes:
    float32 storage would give absolute errors of ~6e-8 x the volume's total extinction per corner.

    The primary march is ``gaussian_cone``'s (``shading="steps"``): lighting at every step, composited
    front to back, with the same scene support and refusals.
    """

    PLUGIN = "sat"

    def __init__(self, props: mi.Properties):
        mi.SamplingIntegrator.__init__(self, props)
        p = self.PLUGIN
        self.shells = param_int(props, p, "shells", 15, lo=1, hi=256)
        self.shell_step = param_float(props, p, "shell_step", 1.0, lo=0.0, hi=1e3, lo_open=True)
        self.ao_weighting = props.get("ao_weighting", "chord")
        if self.ao_weighting not in ("chord", "reimpl"):
            raise ValueError(f"{p}: ao_weighting={self.ao_weighting!r}; accepted: 'chord' (normalised, exact for "
                             "homogeneous media) or 'reimpl' (the authors' re-implementation)")
        self.shadow_step = param_float(props, p, "shadow_step", 2.0, lo=0.0, hi=1e3, lo_open=True)
        self.shadow_initial_step = param_float(props, p, "shadow_initial_step", 0.0, lo=0.0, hi=1e4)
        self.shadow_distance = param_float(props, p, "shadow_distance", -1.0)
        self.step_size = param_float(props, p, "step_size", 0.5, lo=1e-3, hi=64)
        self.termination = param_float(props, p, "termination", 0.01, lo=0.0, hi=1.0)
        self.empty_space_block = param_int(props, p, "empty_space_block", 8, lo=0, hi=256)
        self.sphere_cones = param_int(props, p, "sphere_cones", 8, lo=2, hi=64)
        self.hide_emitters = bool(props.get("hide_emitters", False))
        # what gaussian_cone's primary march reads
        self.shading = "steps"
        self.emission_absorption = False
        self.light_cache = 0
        self._caches = {}
        self.stats = {"sat": 0}

    def to_string(self):
        return (f"SATIntegrator[shells={self.shells}, shell_step={self.shell_step}, "
                f"shadow_step={self.shadow_step}, step_size={self.step_size}]")

    # ------------------------------------------------------------ precomputation (host, cached)

    def _prepare(self, scene) -> _Setup:
        with scene_errors(self.PLUGIN):
            grid = medium_grid(scene)
            env, suns = scene_lights(scene)
            lobes = ambient_lobes(grid.medium, self.sphere_cones) if env is not None else None
        b = _Setup()
        b.grid, b.env, b.suns, b.medium, b.lobes = grid, env, suns, grid.medium, lobes
        b.box = Box(grid.box_min, grid.box_max)
        voxel = float(min(grid.spacing_xyz))
        b.voxel = voxel
        b.step = self.step_size * voxel
        b.cache = None
        key = self._key(grid.sigma_t, grid.box_min, grid.box_max, self.empty_space_block)

        def build():
            with scene_errors(self.PLUGIN):
                check_grid_alignment(grid)
            occ = Occupancy(grid.sigma_t, b.box, self.empty_space_block) if self.empty_space_block else None
            return DeviceSAT(grid, b.box), occ

        b.sat, b.occ = self._cached("sat", key, build)
        b.L_sh = self.shadow_distance if self.shadow_distance >= 0 else grid.diagonal
        b.cuboids = []
        for s in suns:
            if s.half_angle_deg >= 45.0:
                raise UnsupportedSceneError(f"sat: light {s.name!r} has half-angle {s.half_angle_deg} deg; the "
                                            "cuboid construction accepts half-angles below 45 deg")
            b.cuboids.append(cuboid_geometry(s.to_light, s.half_angle_deg))
        # the environment's radiance weighted by the whole phase function (the occlusion is one value)
        b.amb_dirs = []
        if lobes is not None:
            if lobes.cone_weight > 0:
                b.amb_dirs.append((None, lobes.cone_weight))  # the cone lobe's axis: wi
            b.amb_dirs += [(d, w) for d, w in zip(lobes.sphere_dirs, lobes.sphere_weights) if w > 0]
        return b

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
                if getattr(self, "_sweep", False):
                    l_, h_ = p64[j] + dr.minimum(a * t_lo, a1 * t_lo), p64[j] + dr.maximum(a * t_hi, a1 * t_hi)
                    mid, half = 0.5 * (l_ + h_), dr.maximum(0.5 * (h_ - l_), 0.5 * sp * getattr(self, "_minw", 1.0))
                else:
                    mid = p64[j] + am * 0.5 * (t_lo + t_hi)
                    half = 0.5 * dr.maximum(am * (t_hi - t_lo), sp * getattr(self, "_minw", 1.0))  # at least one voxel across
                lo[j], hi[j] = mid - half, mid + half
            vol = (hi[0] - lo[0]) * (hi[1] - lo[1]) * (hi[2] - lo[2])
            mean = b.sat.box_integral(lo, hi) / vol
            return a1, tau + mi.Float(mean * (a1 - a) * length)

        a0 = mi.Float64(dr.opaque(mi.Float64, self.shadow_initial_step * b.voxel))
        _, tau = dr.while_loop((a0, mi.Float(0.0)), cond, body, labels=("a", "tau"), label="sat_cuboids")
        return tau

    def _inscattered(self, b, p, wi, active):
        """Radiance scattered toward wi at p per unit albedo: ambient x SAT occlusion + suns x cuboid shadows."""
        S = mi.Color3f(0.0)
        if b.amb_dirs:
            frame = mi.Frame3f(wi)
            L_amb = mi.Color3f(0.0)
            for d, w in b.amb_dirs:
                dw = wi if d is None else frame.to_world(mi.Vector3f(*(opaque(c) for c in d)))
                L_amb += opaque(w) * self._env_radiance(b, dw, active)
            S += L_amb * dr.exp(-self._ao_optical_depth(b, p, active))
        if b.suns and b.L_sh > 0:
            ctx = mi.PhaseFunctionContext(None)
            mei = dr.zeros(mi.MediumInteraction3f)
            mei.p, mei.wi = p, wi
            mei.sh_frame = mi.Frame3f(wi)
            phase = b.medium.phase_function()
            L_sh = opaque(b.L_sh)
            for s, g in zip(b.suns, b.cuboids):
                d = mi.Vector3f(*(opaque(c) for c in s.to_light))
                pv = phase.eval_pdf(ctx, mei, d, active)[0]
                lit = active & (dr.max(pv) > 0)
                dist = dr.minimum(b.box.exit_distance(p, d), L_sh)
                T = dr.exp(-self._shadow_optical_depth(b, g, p, dist, lit))
                power = mi.Color3f(*(opaque(c) for c in s.power))
                S += dr.select(lit, power * pv * T, 0.0)
        return S


__all__ = ["SATIntegrator", "CUBE_MEAN_CHORD", "build_sat", "box_integral_numpy", "cuboid_geometry", "DeviceSAT",
           "param_int", "param_float", "scene_errors"]
