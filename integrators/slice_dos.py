"""Directional occlusion shading (Schott et al. 2009), a peer method, emulated slice by slice in a ray caster.

The original renders view-aligned slices front to back with two ping-pong occlusion buffers: every
fragment of slice k is composited with the occlusion read at its own pixel, and the next occlusion buffer
is the previous one averaged over a disk of radius slice_distance * tan(theta) around the pixel, times the
fragment's transparency (METHOD.md section 4; the authors' re-implementation ``sbtmdos/evaluationslice.frag``).
The blur couples neighbouring pixels, so this cannot be a per-ray ``sample``: ``render`` steps all primary
rays of the image in lockstep, one slice plane (perpendicular to the view axis) per step, and keeps the
occlusion buffer as an image on the device.
"""
from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi
import numpy as np

from .base import VolconeIntegrator
from .medium import R2 as _R2
from .medium import one_minus_exp
from .scene_lighting import UnsupportedSceneError

_PLUGIN = "slice_dos"


def disk_taps(n: int) -> np.ndarray:
    """n x n equal-weight points covering the unit disk: a cell-centred grid through the concentric map.

    Schott et al. average the previous buffer over a disk; the re-implementation uses the square grid
    itself. The concentric map (Shirley & Chiu) keeps the grid's equal weights and uniform density; each
    ring of cells sits at its RMS radius, so that the taps' second moment is the disk's (1/2) for even n.
    """
    u = (np.arange(n) + 0.5) / n * 2 - 1
    a, b = np.meshgrid(u, u, indexing="xy")
    a, b = a.ravel(), b.ravel()
    big = np.abs(a) > np.abs(b)
    r = np.where(big, a, b)
    h = 1.0 / n  # half a cell
    r = np.sign(r) * np.where(r == 0, 0.0, np.sqrt(r * r + h * h))  # sqrt(((|r|-h)^2 + (|r|+h)^2) / 2)
    safe_a = np.where(a == 0, 1e-30, a)
    safe_b = np.where(b == 0, 1e-30, b)
    phi = np.where(big, (math.pi / 4) * (b / safe_a), math.pi / 2 - (math.pi / 4) * (a / safe_b))
    return np.stack([r * np.cos(phi), r * np.sin(phi)], 1)


def frame_offsets(spp: int, seed: int) -> np.ndarray:
    """(spp, 3) per-frame sub-pixel offsets (x, y) and slice-plane offset, in [0, 1).

    One offset per frame for all its pixels, so that each frame stays a regular image grid for the blur.
    spp = 1 gives pixel centres and mid-slice planes; more frames use the R2 sequence (and the van der
    Corput sequence for the slices), shifted by a hash of the seed.
    """
    if spp == 1 and seed == 0:
        return np.array([[0.5, 0.5, 0.5]])
    rng = np.random.default_rng(seed)
    shift = rng.random(3) if seed else np.full(3, 0.5)
    j = np.arange(spp)
    xy = (shift[:2] + np.outer(j, _R2)) % 1.0
    vdc = np.array([int(f"{i:032b}"[::-1], 2) / 2.0 ** 32 for i in j])
    return np.column_stack([xy, (vdc + shift[2]) % 1.0])


def disk_blur(buf, x, y, frame_base, w: int, h: int, rx, ry, taps: np.ndarray):
    """Mean of bilinear lookups of ``buf`` (one image per frame, row-major) at (x, y) + (rx, ry) * tap.

    x, y: pixel indices (Float) of each lane; frame_base: index of its frame's first pixel (UInt32); rx, ry:
    disk radius in pixels per axis (Float per lane). Clamp to edge at the image border.
    """
    acc = mi.Float(0.0)
    for tx, ty in taps:
        u = dr.clip(x + rx * float(tx), 0.0, w - 1.0)
        v = dr.clip(y + ry * float(ty), 0.0, h - 1.0)
        x0, y0 = dr.floor(u), dr.floor(v)
        fx, fy = u - x0, v - y0
        i0 = mi.UInt32(x0)
        j0 = mi.UInt32(y0)
        i1 = dr.minimum(i0 + 1, w - 1)
        j1 = dr.minimum(j0 + 1, h - 1)
        r0 = frame_base + j0 * w
        r1 = frame_base + j1 * w
        top = dr.lerp(dr.gather(mi.Float, buf, r0 + i0), dr.gather(mi.Float, buf, r0 + i1), fx)
        bot = dr.lerp(dr.gather(mi.Float, buf, r1 + i0), dr.gather(mi.Float, buf, r1 + i1), fx)
        acc += dr.lerp(top, bot, fy)
    return acc * (1.0 / len(taps))


class SliceDOSIntegrator(VolconeIntegrator):
    r"""
    .. _integrator-slice_dos:

    Slice-based directional occlusion shading (:monosp:`slice_dos`)
    ---------------------------------------------------------------

    .. pluginparameters::

     * - slice_spacing
       - |float|
       - Distance between consecutive view-aligned slice planes, in voxels of the medium grid (smallest
         spacing); it is also the primary sampling distance along the view axis. (Default: 0.5)
     * - taps
       - |int|
       - The occlusion buffer is averaged over taps x taps points of a disk (2..8; Schott et al. show
         2x2 to 8x8, the re-implementation defaults to 2x2). (Default: 4)
     * - hide_emitters
       - |bool|
       - Hide the environment seen directly through the medium. (Default: false)

    Scenes: one medium as for ``gaussian_cone`` whose phase function is a pure ``cone_phase`` of half-angle
    theta, lit by a ``constant`` or ``envmap`` emitter (the environment's radiance is taken along the cone
    axis, toward the eye). Lights (``directional``, ``cone_light``) are refused: the cone is tied to the
    view direction, and the method is "impractical for shadow generation" (METHOD.md 4; the tilted cones of
    Soltészová et al. 2010 are not implemented). Phase functions with mass outside the cone (isotropic,
    hg, blendphase) are refused: the method has no such term. Sensors: ``perspective`` and
    ``orthographic``.

    The emulation, per frame (one per sample per pixel, each a whole image with its own sub-pixel and slice
    offset): slice planes perpendicular to the camera's view axis f at depths z_k = z_min + (k + v) * D
    (D = ``slice_spacing``) cover the medium's box. Every pixel ray meets plane k at t_k; a slice
    represents the ray length D / (d . f) around it. With the occlusion buffer O (1 at the first slice),
    per slice and pixel:

    - L += T * (1 - a) * albedo * L_env(-d) * O, then T *= a, with a = exp(-sigma_t * D / (d . f));
    - O <- disk_mean(O) * a: the bilinear mean over ``taps`` x ``taps`` points of a disk of radius
      D tan(theta) / (d . f) (world units on the plane, converted to pixels with the plane's pixel
      footprint), times the fragment's own transparency, as in the re-implementation.

    Approximations inherent to the method: the light paths toward the eye are attenuated at the receiving
    pixel's own column, slice by slice (a path of length D instead of D / cos of its angle); occlusion is
    gathered from slices strictly in front (no self-occlusion inside a slice: with 0.5-voxel slices a dense
    surface comes out up to ~2x too bright, measured +43 % in the mean on vis_male); the repeated disk
    average spreads an occluder like a diffusion, over about sqrt(number of slices) x D tan(theta) (plus
    the numerical diffusion of the bilinear lookups, as with the GPU's filtered texture reads) instead of
    the cone's footprint distance x tan(theta); the image border clamps the buffer (occluders outside the
    image are lost); there is no early ray termination or empty space skipping (every slice of the box is
    processed). In a homogeneous slab seen head-on it gives albedo (1 - e^{-2 tau d}) / (1 + e^{-tau D})
    instead of the cone average of e^{-tau s / cos} (tests/test_slice_dos.py).

    Cost: one Dr.Jit kernel per slice over all pixels and frames, each with ``taps``^2 bilinear lookups
    (4 gathers each) of the previous buffer; independent of the medium's content.
    """

    plugin = _PLUGIN

    def __init__(self, props: mi.Properties):
        super().__init__(props)
        p = self.params
        self.slice_spacing = p.float("slice_spacing", 0.5, lo=1e-3, hi=64.0)
        self.taps = p.int("taps", 4, lo=2, hi=8)
        self.hide_emitters = p.bool("hide_emitters", False)
        self._tap_xy = disk_taps(self.taps)

    def to_string(self):
        return f"SliceDOSIntegrator[slice_spacing={self.slice_spacing}, taps={self.taps}]"

    def sample(self, scene, sampler, ray, medium=None, active=True):
        raise NotImplementedError("slice_dos: the occlusion buffer couples neighbouring pixels, so the image is "
                                  "rendered slice by slice by render(); per-ray sample() is not available "
                                  "(use mi.render)")

    # ------------------------------------------------------------ scene

    def _prepare(self, scene):
        b = self.scene_lighting(scene, occlusion_distance=-1.0, shadow_distance=-1.0, sphere_cones=8)
        if b.suns:
            names = ", ".join(f"{s.name!r}" for s in b.suns)
            raise UnsupportedSceneError(
                f"{_PLUGIN}: the scene has light(s) {names}; slice-based directional occlusion only computes "
                "ambient occlusion toward the eye and is impractical for shadow generation (METHOD.md 4); use a "
                "`constant` or `envmap` emitter only, or the `sat` / `gaussian_cone` integrators for shadows")
        if b.lobes is not None:
            rest = float(sum(b.lobes.sphere_weights))
            if b.lobes.cone_weight <= 0 or rest > 1e-3:
                raise UnsupportedSceneError(
                    f"{_PLUGIN}: the medium's phase function has mass {rest:.3g} outside a cone_phase lobe (cone "
                    f"weight {b.lobes.cone_weight:.3g}); only a pure `cone_phase` phase function is supported")
        return b

    @staticmethod
    def _camera(sensor):
        name = sensor.class_name()
        if name not in ("PerspectiveCamera", "OrthographicCamera"):
            raise UnsupportedSceneError(f"{_PLUGIN}: sensor {name} is not supported; accepted: `perspective`, "
                                        "`orthographic` (the slices need one view axis and one pixel grid)")
        m = np.array(sensor.world_transform().matrix, dtype=float).reshape(4, 4)
        c = m[:3, 3]
        f = m[:3, 2] / np.linalg.norm(m[:3, 2])
        return [float(v) for v in c], [float(v) for v in f]

    # ------------------------------------------------------------ render

    def render(self, scene, sensor=0, seed=0, spp=0, develop=True, evaluate=True):
        if not develop:
            raise ValueError("slice_dos: render(develop=False) is not supported; the image is developed by the film")
        if not dr.is_jit_v(mi.Float):
            raise ValueError(f"slice_dos: variant {mi.variant()!r} is not a JIT variant; accepted: llvm_* or cuda_*")
        if isinstance(sensor, int):
            sensor = scene.sensors()[sensor]
        b = self._prepare(scene)
        grid, env, lobes = b.grid, b.env, b.lobes
        c, f = self._camera(sensor)
        film = sensor.film()
        w, h = (int(v) for v in film.crop_size())
        spp = int(spp) if spp else int(sensor.sampler().sample_count())
        seed = int(seed)
        n_pix = w * h
        n = n_pix * spp
        if n >= 2 ** 32:
            raise ValueError(f"slice_dos: {w}x{h} pixels x {spp} spp exceed 2^32 lanes; use fewer samples")
        offs = frame_offsets(spp, seed)

        with dr.suspend_grad():
            idx = dr.arange(mi.UInt32, n)
            frame = idx // n_pix
            pix = idx - frame * n_pix
            yi = pix // w
            xi = pix - yi * w
            x, y = mi.Float(xi), mi.Float(yi)
            frame_base = frame * n_pix
            jx = dr.gather(mi.Float, mi.Float(offs[:, 0]), frame)
            jy = dr.gather(mi.Float, mi.Float(offs[:, 1]), frame)
            jz = dr.gather(mi.Float, mi.Float(offs[:, 2]), frame)
            pos_in_crop = mi.Vector2f(x + jx, y + jy)
            ray, weight = sensor.sample_ray(mi.Float(sensor.shutter_open()), mi.Float(0.5),
                                            pos_in_crop / mi.ScalarVector2f(w, h), mi.Point2f(0.5))
            fv = mi.Vector3f(*f)
            d_f = dr.dot(ray.d, fv)
            o_f = dr.dot(ray.o - mi.Point3f(*c), fv)
            inv_df = dr.rcp(d_f)
            dr.eval(ray, weight, d_f, o_f, inv_df, x, y, frame_base, jz)

            # slice planes over the box's depth range; pixel footprint on a plane at depth z: a + b z
            corners = np.array([[grid.box_min[0] if i & 1 else grid.box_max[0],
                                 grid.box_min[1] if i & 2 else grid.box_max[1],
                                 grid.box_min[2] if i & 4 else grid.box_max[2]] for i in range(8)])
            z_box = (corners - np.asarray(c)) @ np.asarray(f)
            z_min, z_max = float(z_box.min()), float(z_box.max())
            D = self.slice_spacing * b.voxel
            n_slices = max(1, int(math.ceil((z_max - z_min) / D)) + 1)
            fp = self._footprint(sensor, w, h, c, f)
            tan_t = math.tan(math.radians(lobes.cone_half_angle_deg)) if lobes is not None else 0.0
            bbox = mi.BoundingBox3f(mi.ScalarPoint3f(grid.box_min), mi.ScalarPoint3f(grid.box_max))
            medium = grid.medium
            wi = -ray.d
            L_amb = mi.Color3f(0.0)
            if env is not None:  # the cone lobe's light arrives along its axis, from the eye's side
                L_amb = float(lobes.cone_weight) * b.env_radiance(wi, mi.Bool(True))
            seg = D * inv_df
            r_world = seg * tan_t
            dr.eval(L_amb, seg, r_world)

            O = dr.full(mi.Float, 1.0, n)
            T = dr.full(mi.Float, 1.0, n)
            L = dr.zeros(mi.Color3f, n)
            dr.eval(O, T, L)
            for k in range(n_slices if env is not None else 0):
                z = dr.opaque(mi.Float, z_min) + (dr.opaque(mi.Float, float(k)) + jz - 0.5) * dr.opaque(mi.Float, D)
                t = (z - o_f) * inv_df
                p = ray(t)
                inside = (t > 0) & bbox.contains(p)
                mei = dr.zeros(mi.MediumInteraction3f)
                mei.p, mei.t, mei.wi = p, t, wi
                mei.sh_frame = mi.Frame3f(wi)
                sigma_s, _, sigma_t = medium.get_scattering_coefficients(mei, inside)
                st = dr.select(inside, sigma_t[0], 0.0)
                albedo = dr.select(inside & (st > 0), sigma_s / dr.maximum(st, 1e-30), 0.0)
                x_tau = st * seg
                a = dr.exp(-x_tau)
                one_minus_a = one_minus_exp(x_tau)
                L = L + T * one_minus_a * albedo * L_amb * O
                T = T * a
                # the disk's radius in pixels on this plane: world radius / pixel footprint at depth z
                rx = r_world / (dr.opaque(mi.Float, fp[0][0]) + dr.opaque(mi.Float, fp[0][1]) * z)
                ry = r_world / (dr.opaque(mi.Float, fp[1][0]) + dr.opaque(mi.Float, fp[1][1]) * z)
                O = disk_blur(O, x, y, frame_base, w, h, rx, ry, self._tap_xy) * a
                dr.eval(O, T, L)

            if env is not None and not self.hide_emitters:
                L = L + T * b.env_radiance(ray.d, mi.Bool(True))
            L = L * weight
            return self._develop(film, x, y, jx, jy, L)

    @staticmethod
    def _footprint(sensor, w, h, c, f):
        """Pixel size (x, y) on the plane at view depth z as (a, b) with size = a + b z (exact: affine)."""
        pos = mi.Point2f(mi.Float([0.5, 0.5 + 1.0 / w, 0.5]), mi.Float([0.5, 0.5, 0.5 + 1.0 / h]))
        ray, _ = sensor.sample_ray(mi.Float(0.0), mi.Float(0.5), pos, mi.Point2f(0.5))
        o, d = np.array(ray.o, float), np.array(ray.d, float)  # (3, 3): component x ray
        out = []
        for z in (1.0, 2.0):
            t = (z - (o.T - np.asarray(c)) @ f) / (d.T @ f)
            P = o.T + d.T * t[:, None]
            out.append((np.linalg.norm(P[1] - P[0]), np.linalg.norm(P[2] - P[0])))
        (x1, y1), (x2, y2) = out
        return (2 * x1 - x2, x2 - x1), (2 * y1 - y2, y2 - y1)

    @staticmethod
    def _develop(film, x, y, jx, jy, L):
        film.prepare([])
        block = film.create_block()
        off = mi.ScalarVector2f(film.crop_offset())
        if film.rfilter().is_box_filter():
            pos = mi.Vector2f(x, y) + off
        else:
            pos = mi.Vector2f(x + jx, y + jy) + off
        if mi.has_flag(film.flags(), mi.FilmFlags.Alpha):
            values = [L[0], L[1], L[2], mi.Float(1.0), mi.Float(1.0)]
        else:
            values = [L[0], L[1], L[2], mi.Float(1.0)]
        block.put(pos, values)
        film.put_block(block)
        return film.develop()


__all__ = ["SliceDOSIntegrator", "disk_taps", "disk_blur", "frame_offsets"]
