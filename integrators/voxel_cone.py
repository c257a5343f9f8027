"""Classic voxel cone tracing (Crassin et al. 2011; single-GPU Shih et al. 2016) of AO and soft shadows."""
from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi
import numpy as np

from .base import VolconeIntegrator
from .keys import content_key
from .march import primary_radiance, read_march_params

_PLUGIN = "voxel_cone"
MIPMAP_MODES = ("opacity", "extinction")
#: voxels evaluated per device call while voxelizing the medium
_CHUNK = 1 << 22


def voxel_grid(world_xyz, base_voxel: float):
    """Level-0 dims (x, y, z) and voxel size per axis (world) for near-cubic voxels of ``base_voxel``."""
    world = np.asarray(world_xyz, np.float64)
    dims = np.maximum(1, np.ceil(np.round(world / base_voxel, 9))).astype(np.int64)
    return dims, world / dims


def build_mipmap(values: np.ndarray) -> list[np.ndarray]:
    """Box-filtered mip chain of a (z, y, x) array: each level averages 2x2x2 voxels of the previous one.

    Odd dimensions are padded with zeros (the medium is empty outside its box), so level l has voxels of
    exactly 2^l times the level-0 size, anchored at the box's min corner; the chain ends at 1 voxel.
    """
    if not isinstance(values, np.ndarray) or values.ndim != 3 or values.size == 0:
        raise ValueError(f"{_PLUGIN}.build_mipmap: values must be a non-empty 3D array (z, y, x), got "
                         f"{getattr(values, 'shape', type(values))}")
    levels = [np.ascontiguousarray(values, np.float32)]
    while max(levels[-1].shape) > 1:
        a = levels[-1].astype(np.float64)
        pad = [(0, n % 2) for n in a.shape]
        a = np.pad(a, pad)
        z, y, x = (n // 2 for n in a.shape)
        levels.append(a.reshape(z, 2, y, 2, x, 2).mean(axis=(1, 3, 5)).astype(np.float32))
    return levels


class VoxelConeIntegrator(VolconeIntegrator):
    r"""
    .. _integrator-voxel_cone:

    Voxel cone tracing (:monosp:`voxel_cone`)
    -----------------------------------------

    .. pluginparameters::

     * - mipmap
       - |string|
       - What the box-filtered mipmap holds: ``opacity`` (classic VCT: per-voxel opacity
         alpha_0 = 1 - exp(-sigma_t v_0), 2x2x2 averages, step-corrected at lookup) or ``extinction``
         (sigma_t averages, alpha = 1 - exp(-sigma step) at lookup). (Default: ``opacity``)
     * - step_factor
       - |float|
       - Step along the cone axis as a multiple of the cone's diameter at the step's start, never less
         than ``min_step``. (Default: 1.0)
     * - min_step
       - |float|
       - Smallest step along the cone axis, in level-0 voxels (classic VCT: one). (Default: 1.0)
     * - initial_step
       - |float|
       - Distance from the apex to the start of the march, in level-0 voxels; nothing is sampled in
         between (classic VCT offsets its surface cones by about a voxel; 0 lets the medium at the shading
         point occlude, as in ``volpath``). (Default: 0)
     * - mip_resolution
       - |int|
       - Voxels along the longest axis of the mipmap's level 0; 0: near-cubic voxels of the medium
         grid's smallest spacing. (Default: 0)
     * - cone_termination
       - |float|
       - A cone stops once its transmittance falls below this. (Default: 0.01)
     * - occlusion_distance
       - |float|
       - Length of the AO cones in world units; negative: to the edge of the medium's box (what
         ``volpath`` computes). The paper uses 0.5 x the box diagonal. (Default: -1)
     * - shadow_distance
       - |float|
       - Length of the shadow cones in world units; negative: to the box edge. (Default: -1)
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
         mean scattering depth in the step: its improved preset) or ``sampled`` (see ``cone_mc``).
         (Default: ``expected``)
     * - sphere_cones
       - |int|
       - Number of cones covering the sphere for isotropic / hg lobes under an environment emitter. (Default: 8)
     * - hide_emitters
       - |bool|
       - Hide the environment seen directly through the medium. (Default: false)

    A peer method of ``gaussian_cone`` that reads the same scenes, marches the primary ray the same way
    and lights it with the same cones (the ``cone_phase`` lobe's cone toward the eye, sphere cones for the
    rest of the phase function, a cone toward each sun weighted by the phase function toward it); only the
    transmittance of a cone differs.

    The mipmap is built once on the host. Level 0 is the medium's extinction sampled at near-cubic voxels
    of size v_0 (box-averaged where they are coarser than the grid); level l averages 2x2x2 voxels of
    level l - 1, voxel size v_l = 2^l v_0. A cone of half-angle theta, diameter d(s) = 2 s tan(theta), is
    marched along its axis from ``initial_step`` v_0 (default 0: the medium at the shading point occludes,
    as in ``volpath``) with steps Delta = max(``step_factor`` d(s), ``min_step`` v_0). Each step samples the
    mipmap once at its centre, at the level lambda = log2(max(d, v_0) / v_0), with quadrilinear
    interpolation (trilinear in levels floor(lambda) and floor(lambda) + 1, then linear in lambda), and
    composites front to back, T *= 1 - alpha, with alpha = 1 - (1 - a)^(Delta / (v_0 2^lambda)) (opacity)
    or 1 - exp(-a Delta) (extinction), until the box edge, the cone length or T < ``cone_termination``.

    What it approximates: the cone's transparency as that of one ray along its axis through a medium
    blurred to the cone's footprint, one sample per footprint-sized step.

    - ``opacity``: the average of fine opacities is the coverage of a screen one level-0 voxel thick, so
      a coarse voxel of a homogeneous medium keeps alpha_0 instead of 1 - (1 - alpha_0)^(2^l): after the
      step correction its extinction is sigma_t / 2^lambda. Uniform or thick semi-transparent media leak
      light, the more the wider the cone (measured on a homogeneous slab: README/tests). Partial
      coverage by opaque material is what it models best (Crassin's surfaces).
    - ``extinction``: exact for homogeneous media; for partial coverage it exponentiates the mean optical
      depth over the footprint (exp(-mean tau) <= mean exp(-tau)): over-occlusion, like the paper's cone
      (METHOD.md 3.1).
    - Both: a footprint-sized box filter instead of the cone's own cross-section, the zero-padded box
      edge blurred into coarse levels, no cone splitting; cost independent of the cone length's detail.
    """

    plugin = _PLUGIN

    def __init__(self, props: mi.Properties):
        super().__init__(props)
        p = self.params
        self.mipmap = p.choice("mipmap", "opacity", MIPMAP_MODES)
        self.step_factor = p.float("step_factor", 1.0, lo=1e-2, hi=16.0)
        self.min_step = p.float("min_step", 1.0, lo=1e-2, hi=64.0)
        self.mip_resolution = p.int("mip_resolution", 0, lo=0, hi=4096)
        if self.mip_resolution == 1:
            raise ValueError(f"{_PLUGIN}: mip_resolution=1; accepted: 0 (the grid's spacing) or an integer >= 2")
        self.cone_termination = p.float("cone_termination", 0.01, lo=0.0, hi=1.0)
        self.initial_step = p.float("initial_step", 0.0, lo=0.0, hi=1e4)
        read_march_params(self, p, shade_at="expected", sphere_cones_min=2)

    def to_string(self):
        return (f"VoxelConeIntegrator[mipmap={self.mipmap}, step_factor={self.step_factor}, "
                f"step_size={self.step_size}, shade_at={self.shade_at}]")

    # ------------------------------------------------------------ precomputation

    def _prepare(self, scene):
        """The scene's lighting, with the mip chain of its medium (cached on the grid's content)."""
        lt = self.scene_lighting(scene, occlusion_distance=self.occlusion_distance,
                                 shadow_distance=self.shadow_distance, sphere_cones=self.sphere_cones)
        g = lt.grid
        lt.mip = self.cached("mipmap", content_key(g.key, self.mipmap, self.mip_resolution),
                             lambda: self._build_mip(lt))
        return lt

    def _build_mip(self, lt):
        world = np.subtract(lt.grid.box_max, lt.grid.box_min)
        base = float(world.max()) / self.mip_resolution if self.mip_resolution else lt.voxel
        dims, vox = voxel_grid(world, base)
        sigma0 = self._voxelize(lt, dims, vox)
        v0 = float(np.prod(vox) ** (1.0 / 3.0))  # nominal level-0 voxel (near-cubic)
        if self.mipmap == "opacity":
            sigma0 = -np.expm1(-sigma0.astype(np.float64) * v0)
        levels = build_mipmap(sigma0)
        m = _Mip()
        m.box_min = lt.grid.box_min
        m.v0, m.n_levels = v0, len(levels)
        m.mip = mi.Float(np.concatenate([lv.ravel() for lv in levels]).astype(np.float32))
        sizes = np.array([lv.size for lv in levels], np.int64)
        m.lvl_off = mi.UInt32(np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.uint32))
        shapes = np.array([lv.shape[::-1] for lv in levels], np.int64)  # (x, y, z) per level
        m.lvl_n = [mi.Int32(shapes[:, k].astype(np.int32)) for k in range(3)]
        scale = 2.0 ** np.arange(len(levels))
        m.lvl_inv_vox = [mi.Float((1.0 / (vox[k] * scale)).astype(np.float32)) for k in range(3)]
        for v in [m.mip, m.lvl_off] + m.lvl_n + m.lvl_inv_vox:
            dr.make_opaque(v)
        m.mip_levels = levels
        return m

    @staticmethod
    def _voxelize(b, dims, vox) -> np.ndarray:
        """Mean extinction of the medium in each level-0 voxel, (z, y, x) float64, from its own lookups."""
        grid = b.grid
        box_min = grid.box_min
        if tuple(int(n) for n in dims) == grid.dims_xyz:
            return grid.sigma_t.astype(np.float64)  # the voxel centres are the grid's own samples
        sub = np.maximum(1, np.ceil(np.asarray(vox) / np.asarray(grid.spacing_xyz) - 1e-6)).astype(np.int64)
        fine = dims * sub
        axes = [box_min[k] + (np.arange(fine[k]) + 0.5) * (vox[k] / sub[k]) for k in range(3)]
        out = np.empty((fine[2], fine[1], fine[0]), np.float64)
        per_z = max(1, _CHUNK // int(fine[0] * fine[1]))
        yy, xx = np.meshgrid(axes[1], axes[0], indexing="ij")
        for z0 in range(0, int(fine[2]), per_z):
            zs = axes[2][z0:z0 + per_z]
            n = len(zs) * xx.size
            mei = dr.zeros(mi.MediumInteraction3f, n)
            mei.p = mi.Point3f(np.tile(xx.ravel(), len(zs)).astype(np.float32),
                               np.tile(yy.ravel(), len(zs)).astype(np.float32),
                               np.repeat(zs, xx.size).astype(np.float32))
            _, _, sig = b.medium.get_scattering_coefficients(mei)
            s = np.array(sig[0], np.float64)
            out[z0:z0 + len(zs)] = np.broadcast_to(s, (n,)).reshape(len(zs), fine[1], fine[0])
        return out.reshape(dims[2], sub[2], dims[1], sub[1], dims[0], sub[0]).mean(axis=(1, 3, 5))

    # ------------------------------------------------------------ kernel pieces

    @staticmethod
    def _fetch(lt, level, p):
        """Trilinear lookup of mip level ``level`` (UInt32) at world point p, clamp-to-edge.

        The cones stop at the box edge, so clamping only affects the outer half texel of level 0 (which
        then reads the medium's own edge value, as its gridvolume does); the zero padding of coarse levels
        is inside their texels (their share of empty space), not added by the lookup."""
        b = lt.mip
        off = dr.gather(mi.UInt32, b.lvl_off, level)
        n = [dr.gather(mi.Int32, b.lvl_n[k], level) for k in range(3)]
        idx = []
        for k in range(3):
            u = (p[k] - b.box_min[k]) * dr.gather(mi.Float, b.lvl_inv_vox[k], level) - 0.5
            fl = dr.floor(u)
            f = u - fl
            i0 = mi.Int32(fl)
            idx.append([(mi.UInt32(dr.clip(i, 0, n[k] - 1)), w) for i, w in ((i0, 1 - f), (i0 + 1, f))])
        nx, nxy = mi.UInt32(n[0]), mi.UInt32(n[0] * n[1])
        acc = mi.Float(0.0)
        for iz, wz in idx[2]:
            for iy, wy in idx[1]:
                base = off + iy * nx + iz * nxy
                for ix, wx in idx[0]:
                    acc += wz * wy * wx * dr.gather(mi.Float, b.mip, base + ix)
        return acc

    def _cone_T(self, b, p, axis, half_angle_deg, max_dist, active):
        """Front-to-back transparency of one cone along its axis (see the class docstring)."""
        grow = 2.0 * math.tan(math.radians(half_angle_deg))  # diameter per unit distance
        v0, top = b.mip.v0, float(b.mip.n_levels - 1)
        min_step = self.min_step * v0
        sf = self.step_factor
        tau_max = -math.log(max(self.cone_termination, 1e-30))
        opacity = self.mipmap == "opacity"

        def cond(s, tau):
            return active & (s < max_dist) & (tau < tau_max)

        def body(s, tau):
            step = dr.minimum(dr.maximum(sf * grow * s, min_step), max_dist - s)
            c = s + 0.5 * step
            lod = dr.clip(dr.log2(dr.maximum(grow * c, v0) / v0), 0.0, top)
            l0 = dr.floor(lod)
            lo = mi.UInt32(l0)
            hi = dr.minimum(lo + 1, mi.UInt32(top))
            q = p + c * axis
            a = dr.lerp(self._fetch(b, lo, q), self._fetch(b, hi, q), lod - l0)
            if opacity:  # alpha = 1 - (1 - a)^(step / voxel of the level)
                d_tau = -dr.log(dr.maximum(1 - a, 1e-30)) * step / (v0 * dr.exp2(lod))
            else:
                d_tau = dr.maximum(a, 0.0) * step
            return s + step, tau + d_tau

        s0 = mi.Float(self.initial_step * v0)  # nothing is sampled in [0, s0]
        _, tau = dr.while_loop((s0, mi.Float(0.0)), cond, body, labels=("s", "tau"), label="vct")
        return dr.exp(-tau)

    # ------------------------------------------------------------ render

    def sample(self, scene, sampler, ray, medium=None, active=True):
        b = self._prepare(scene)

        def inscattered(p, wi, lit, _sampler):
            def cone_T(_kind, p, axis, half_angle_deg, max_dist, active):  # to where the axis leaves the box
                return self._cone_T(b, p, axis, half_angle_deg, b.box.ray_length(p, axis, max_dist), active)
            return b.inscattered(p, wi, lit, cone_T)

        L = primary_radiance(b, sampler, ray, active, inscattered, step=self.step_size * b.voxel,
                             termination=self.termination, shade_at=self.shade_at,
                             max_step_depth=self.max_step_depth, hide_emitters=self.hide_emitters, medium=medium)
        return L, mi.Bool(True), []


class _Mip:
    """The mip chain on the device: flat levels, per-level offsets, sizes and inverse voxel sizes."""


__all__ = ["VoxelConeIntegrator", "build_mipmap", "voxel_grid", "MIPMAP_MODES"]
