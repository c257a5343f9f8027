"""Opaque surfaces beside the medium (a floor, a mesh, a cut plane): finding them, the camera ray's first hit,
and their direct lighting through the medium with Gaussian cones.

What ``volpath`` with ``max_depth=2`` computes for a surface point x with normal n seen from wo is direct
lighting only (one bounce):

    L(x, wo) = sum_suns E_s f(wo, l_s) cos(n, l_s) T(x, l_s) V(x, l_s)
             + int_{H^2(n)} f(wo, w) cos(n, w) L_env(w) T(x, w) V(x, w) dw

T the medium's transmittance, V the visibility of other surfaces. Here T toward a sun is the paper's
Gaussian cone of the sun's angular radius from x, and the hemisphere integral is ``n_sky`` cones of equal
cosine-weighted measure pi / n_sky (annuli of the projected unit disk, turned by a random angle and
jittered in radius per pixel sample), each cone's T times L_env and the BSDF along its axis; by default
(``sky_sub_cones`` 1) a cone is one sub-cone of its split table along that axis, so that its directions keep
the cells' measure (three sub-cones about the axis reach beyond the horizon). The apex is
the surface point, usually outside the medium's box: the cone's near field runs where its direction is
inside the box, and its Gaussians see the box's filtered extinction (zero far from it). V is a hard
ray test against the other surfaces (Mitsuba's own ``ray_test``) along a direction drawn inside the cone
(the sun's disk, the sky cone's axis), so that a penumbra cast by a surface is sampled, not thresholded.
The BSDF enters through ``eval`` toward the cone axis: exact for ``diffuse`` (f constant over the cone), an
approximation for glossy BSDFs, whose lobe is then sampled at the sky cones' axes only.

The medium's own cones (its AO, sphere and shadow cones from points in the volume) are occluded by the
surfaces with the same hard ray test, along a direction drawn inside the cone when the cone is sampled
(``cone_sampling``), else along its axis: :meth:`SurfaceLighting.occluding` wraps the integrator's cone_T.
A sphere cone (41 degrees wide) tests each of its sub-cones along its own sampled direction
(``sphere_visibility``): one test for the whole cone, averaged apart from its transmittance, darkened a
body lying on a floor, whose cones toward the floor are both hidden and, beside it, dense.

Surfaces inside the medium's box (a cut plane, an isosurface mesh) need nothing else: the camera ray's
march ends at the first one; a volume point's cone is multiplied by the ray test along its sampled
direction, and a surface point's cones start at the point, in the medium. The approximation: a cone's
visibility V and its transmittance T are averaged apart, <V><T> for <V T> (the part of the medium hidden
behind the surface still attenuates the cone's Gaussians where the ray test passes), and without
``cone_sampling`` V is a step at the cone's axis. Measured against volpath (tests/test_surfaces.py): a
plane through a dense core under a sky, the core's mean -0.9 % (+12 % without the ray test); a ball above
it under sky and sun, +0.1 % (+18 %); configs/engine_cut.toml in the README.

Supported: any Mitsuba shape (rectangle, disk, sphere, cube, obj, ply, ...) whose BSDF reflects only
diffusely or glossily (``diffuse``, ``roughplastic``, ``roughconductor``, ``principled`` without
transmission, ``twosided`` of these, ...). Refused by name: BSDFs with a delta lobe (``conductor``,
``plastic``, ``dielectric``: a mirror image of the sky needs a second bounce), with transmission, ``null``
(the shape would be invisible to volpath), shapes that emit, and exterior media.
"""
from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi
import numpy as np

from .cone_kernels import DeviceTables, _frac, cell_directions, cone_transmittance
from .env_filter import needs_prefilter
from .gaussian_setup import add_table, table_options
from .keys import content_key, plugin_key
from .lighting import mix_with_floor, pick_in_strata, stratum_choice
from .medium import opaque
from .scene_lighting import UnsupportedSceneError

#: number of cones of the cosine-weighted hemisphere above a surface point (each pi / n of its measure)
SKY_CONES = 12
#: step of the azimuth from one sky annulus to the next (the golden angle, in turns): a Fibonacci spiral
GOLDEN = 0.6180339887498949
#: BSDF lobes a direct-lighting estimate toward cone axes cannot represent
REFUSED_FLAGS = ("Null", "DeltaReflection", "DeltaTransmission", "DiffuseTransmission", "GlossyTransmission")
SUPPORTED_TEXT = ("supported: any shape with a BSDF of diffuse or glossy reflection only (diffuse, roughplastic, "
                  "roughconductor, principled without transmission, twosided of these)")


def _name(shape) -> str:
    return f"{shape.id() or '(unnamed)'!r} ({shape.class_name()})"


def surface_shapes(scene, plugin: str) -> list:
    """The scene's shapes besides the medium's (those without an interior medium), each checked: a BSDF that
    reflects diffusely or glossily only, no emitter, no exterior medium. Refusals name the shape."""
    out = []
    refused = [getattr(mi.BSDFFlags, f) for f in REFUSED_FLAGS]
    for s in scene.shapes():
        if s.interior_medium() is not None:
            continue
        if s.is_emitter():
            raise UnsupportedSceneError(f"{plugin}: shape {_name(s)} is an area emitter; supported emitters: "
                                        "constant, envmap, directional, cone_light")
        if s.exterior_medium() is not None:
            raise UnsupportedSceneError(f"{plugin}: shape {_name(s)} has an exterior medium; only the medium's "
                                        "cube may hold a medium (as its interior)")
        bsdf = s.bsdf()
        flags = int(bsdf.flags())
        bad = [n for n, f in zip(REFUSED_FLAGS, refused) if flags & int(f)]
        if bad:
            raise UnsupportedSceneError(f"{plugin}: shape {_name(s)} has BSDF {bsdf.class_name()} with "
                                        f"{', '.join(bad)} lobes, which direct lighting toward cone axes cannot "
                                        f"shade; {SUPPORTED_TEXT}; render it with `volpath`")
        out.append(s)
    return out


def sky_direction(k, n_cones: int, u):
    """Direction (local frame, z = normal) of the k-th of ``n_cones`` sky cones: the k-th annulus of equal
    area of the unit disk (r^2 in [k, k + 1] / n), lifted to the hemisphere (cosine-weighted), at the
    jittered radius u[0] and the azimuth of a Fibonacci spiral turned by u[1]."""
    kf = mi.Float(k)
    r2 = (kf + u[0]) * opaque(1.0 / n_cones)
    phi = (2 * math.pi) * (u[1] + kf * GOLDEN)
    s, c = dr.sincos(phi)
    r = dr.sqrt(r2)
    return mi.Vector3f(r * c, r * s, dr.safe_sqrt(1 - r2))


def sky_half_angle_deg(n_cones: int) -> float:
    """Half-angle of the sky cones (degrees), half that of a cone of a cell's mean solid angle 2 pi / n.

    The cells have equal cosine-weighted measure pi / n: the cone covering the central one (pi sin^2 = pi / n)
    has asin(1 / sqrt n), 16.8 degrees for 12; the cone of the cells' mean solid angle has acos(1 - 1 / n),
    23.6 degrees. Each axis is jittered over its cell, so the estimate is unbiased for a thin cone (a ray)
    and the width only trades noise for a blur of the hemisphere's cosine weighting: the cone prefilters
    inside its cell, with half the latter angle (11.8 degrees). Measured on the floor under a homogeneous
    slab against 2 E_3(tau) (12 cones, 4 x 64 spp): at tau 0.5 / 2 +0.05 % / +0.4 % at 3 degrees,
    -0.1 % / +1.5 % at 11.8, -0.6 % / +1.4 % at 16.8, -1.3 % / +2.9 % at 23.6; engine_floor's floor error
    against its reference is the same (0.0095-0.0096 at 128x128) from 6 to 16.8 degrees."""
    return 0.5 * math.degrees(math.acos(1 - 1 / n_cones))


def lattice_shifts(u, n: int) -> list:
    """n samples from one: its first two values u shifted by the points (j / n, {j GOLDEN}) of a lattice,
    modulo 1 (u itself first), any further value (a split cone's turn) by j / n. For u uniform each is
    uniform, and together they cover the square evenly."""
    if u is None or n == 1:
        return [u]
    return [[_frac(u[0] + j / n), _frac(u[1] + (j * GOLDEN) % 1.0)] + [_frac(v + j / n) for v in u[2:]]
            for j in range(n)]


def in_cone(axis, half_angle_deg, sample):
    """The direction of a cone that a visibility ray follows: with a 2D ``sample``, the one a cone that
    never splits marches along (:func:`.cone_kernels.cell_directions` with n = 1: the concentric map of
    the sample to the cone's disk), else the axis."""
    if sample is None or not half_angle_deg:
        return axis
    return cell_directions(mi.Frame3f(axis), math.radians(half_angle_deg), 1, sample, None)[0]


class SurfaceLighting:
    """The surfaces of one scene on the device: their own scene (for ray tests, without the medium's cube),
    the cones traced from a surface point, and their direct lighting. See the module docstring."""

    def __init__(self, surf_scene, lighting, tables, cone_T, *, n_sky: int, sun_half_angles: list,
                 sky_half_angle_deg: float, reach_max: float, sun_samples: int = 1, light_half_angle: float = 0.1,
                 sky_sub_cones: int = 3):
        self.scene, self.lighting, self.tables, self.cone_T = surf_scene, lighting, tables, cone_T
        self.n_sky, self.sun_half_angles, self.sky_half_angle_deg = n_sky, sun_half_angles, sky_half_angle_deg
        box = lighting.box
        c = 0.5 * (np.array(box.min_xyz) + np.array(box.max_xyz))
        self.centre = mi.Point3f(*(opaque(x) for x in c))
        self.radius = float(0.5 * np.linalg.norm(np.subtract(box.max_xyz, box.min_xyz)))
        self.reach_max, self.sun_samples, self.light_half_angle = reach_max, sun_samples, light_half_angle
        self.sky_sub_cones = sky_sub_cones

    # ------------------------------------------------------------ rays

    def first_hit(self, ray, active):
        """The camera ray's first surface (SurfaceInteraction3f; t = inf where none)."""
        return self.scene.ray_intersect(ray, mi.RayFlags.All, mi.Bool(active))

    def visible(self, origin_ray, active):
        """True where the ray (to its maxt) meets no surface, False where inactive: the result masks the
        cones traced behind it (``ray_test`` is False on inactive lanes, whose cones were traced for nothing:
        engine_cut 1.38x the time, scratch)."""
        active = mi.Bool(active)
        return active & ~self.scene.ray_test(origin_ray, active)

    def visible_within(self, ray, dist, active):
        """:meth:`visible` along ``ray`` up to (just short of) ``dist``: toward a light at a point, which a
        surface beyond it does not hide."""
        ray.maxt = dist * opaque(1 - 1e-4)
        return self.visible(ray, active)

    def occluding(self, cone_T, sample=None, sphere_sub_cones=False):
        """The medium's cone_T(kind, p, axis, half_angle_deg, max_dist, active) times the surfaces' hard
        visibility along the cone (a direction drawn inside it with ``sample``, else its axis); with
        ``sphere_sub_cones`` a sphere cone's sub-cones each by a ray test along its own direction."""
        def T(kind, p, axis, half_angle_deg, max_dist, active, **kw):
            if kind.startswith("light"):  # a light at a point: a surface beyond it hides nothing
                seen = self.visible_within(mi.Ray3f(p, axis), max_dist, active)
                return dr.select(seen, cone_T(kind, p, axis, half_angle_deg, max_dist, seen), 0.0)
            if sphere_sub_cones and sample is not None and kind == "sphere":
                return cone_T(kind, p, axis, half_angle_deg, max_dist, active,
                              visible=lambda d: self.visible(mi.Ray3f(p, d), active), **kw)
            # the ray test first: a cone the surfaces hide is not traced
            seen = self.visible(mi.Ray3f(p, in_cone(axis, half_angle_deg, sample)), active)
            return dr.select(seen, cone_T(kind, p, axis, half_angle_deg, max_dist, seen, **kw), 0.0)
        return T

    def reach(self, p, axis, half_angle_deg, active):
        """How far a cone from p must run to cover the medium's box: from outside the box, to the far side
        of the box's bounding sphere if the cone meets that sphere, else 0 (world); from inside, the cone
        ends at the box's edge (:func:`.cone_kernels.cone_transmittance`)."""
        v = self.centre - p
        dist = dr.norm(v)
        R = opaque(self.radius)
        cos_a = dr.dot(axis, v) / dr.maximum(dist, 1e-30)
        lim = opaque(math.radians(half_angle_deg)) + dr.asin(dr.minimum(R / dr.maximum(dist, 1e-30), 1.0))
        meets = (dist <= R) | (dr.acos(dr.clip(cos_a, -1.0, 1.0)) <= dr.minimum(lim, math.pi))
        # from inside the box the cone itself ends each sub-cone where it leaves the box, as the medium's
        # own cones do (the sphere's far side is up to twice as far, and the Gaussians there see nothing:
        # engine_cut 0.83x the time at the axis' exit, its error at 256 spp unchanged, scratch)
        return dr.select(active & meets, dr.minimum(dist + R, opaque(self.reach_max)), 0.0)

    # ------------------------------------------------------------ shading

    def radiance(self, si, active, u, sample=None, subset=None, by_radiance=True):
        """Radiance leaving the surface point ``si`` toward the camera (``si.wi``): direct lighting by each
        sun and by the environment, through the medium (cones) and the other surfaces (ray tests).

        ``u``: a 2D uniform sample per lane (turns and jitters the sky cones); ``sample``: the cones' own 2D
        sample (``cone_sampling``) or None; ``subset`` (u (Float, uniform in [0, 1)), q (int)): trace
        one of each q consecutive sky cones, drawn from u in proportion to the probabilities of
        :meth:`sky_selection` (``by_radiance``) within them, each weighted by its inverse probability there
        (unbiased)."""
        active = mi.Bool(active) & si.is_valid()
        lt = self.lighting
        bsdf, ctx = si.bsdf(), mi.BSDFContext()
        L = mi.Color3f(0.0)
        for i, s in enumerate(lt.suns):
            d = mi.Vector3f(*(opaque(c) for c in s.to_light))
            f = bsdf.eval(ctx, si, si.to_local(d), active)  # f cos, 0 below the surface
            lit = active & (dr.max(f) > 0)
            ha = self.sun_half_angles[i]
            reach = self.reach(si.p, d, ha, lit)
            T = mi.Float(0.0)
            dirs = lattice_shifts(sample, self.sun_samples)  # the axis alone without a sample
            for u_j in dirs:
                seen = self.visible(si.spawn_ray(in_cone(d, s.half_angle_deg, u_j)), lit)
                T += dr.select(seen, self.cone_T(f"surface_sun{i}", si.p, d, reach, seen, u_j), 0.0)
            T *= opaque(1.0 / len(dirs))
            # a plane facing the sun receives E = L pi sin^2 = power (1 + cos) / 2 (Sun.power is L x solid angle)
            E = mi.Color3f(*(opaque(c * (1 + math.cos(math.radians(s.half_angle_deg))) / 2) for c in s.power))
            L += dr.select(lit, E * f * T, 0.0)
        for j, light in enumerate(lt.lights):
            d, dist, Li = lt.toward_light(light, si.p, active)
            f = bsdf.eval(ctx, si, si.to_local(d), active)
            lit = active & (dr.max(f * Li) > 0)
            lit &= self.visible_within(si.spawn_ray(d), dist, lit)
            reach = dr.minimum(self.reach(si.p, d, self.light_half_angle, lit), dist)
            T = self.cone_T(f"surface_light{j}", si.p, d, reach, lit, None)
            L += dr.select(lit, Li * f * T, 0.0)
        if lt.env is None:
            return L
        n = dr.select(si.wi.z < 0, -si.sh_frame.n, si.sh_frame.n)  # the side the camera sees
        frame = mi.Frame3f(n)
        cell = opaque(math.pi / self.n_sky)  # each cone's cosine-weighted measure

        def lit_by(k, w):  # w x the sky cone k's radiance toward the camera
            d_loc = sky_direction(k, self.n_sky, u)
            d = frame.to_world(d_loc)
            f = bsdf.eval(ctx, si, si.to_local(d), active)
            lit = active & (dr.max(f) > 0)
            lit &= self.visible(si.spawn_ray(d), lit)
            # the axis is a random direction of its cell: its near field needs no direction drawn in the cone;
            # with one sub-cone it runs along the axis itself (the cells' measure, exact on a slab: sub-cones
            # turned about it reach beyond the horizon, +2.5 % on the floor under a slab of depth 2)
            T = self.cone_T("surface_sky", si.p, d, self.reach(si.p, d, self.sky_half_angle_deg, lit), lit, None,
                            axis_only=self.sky_sub_cones == 1)
            f_over_cos = f / dr.maximum(d_loc.z, 1e-6)  # the cell's pi / n is cosine-weighted already
            return dr.select(lit, w * f_over_cos * lt.cone_radiance("surface_sky", d, lit) * T, 0.0)

        if subset is None:  # every cone
            _, L = dr.while_loop((mi.UInt32(0), L), lambda k, L: active & (k < self.n_sky),
                                 lambda k, L: (k + 1, L + lit_by(k, cell)), labels=("k", "L"), label="sky_cones")
            return L
        u_sel, q = subset
        # one cone per stratum of q consecutive cones (annuli from the normal outward), in proportion to the
        # sky's mean over each within it (as the sphere of cones' subsets, lighting.Lighting.ambient), each
        # weighted by its inverse probability there
        picks = pick_in_strata(self.sky_selection(frame, u, active, by_radiance), q, u_sel)
        m = len(picks)

        def body(j, L):
            k, pk = stratum_choice(picks, j)
            return j + 1, L + lit_by(k, cell / pk)

        _, L = dr.while_loop((mi.UInt32(0), L), lambda j, L: active & (j < m), body, labels=("j", "L"),
                             label="sky_cones")
        return L

    def sky_selection(self, frame, u, active, by_radiance=True) -> list:
        """Per sky cone (in ``frame``, jittered by ``u``), its probability of being traced: 1 / n, or with
        ``by_radiance`` in proportion to the luminance of the sky's mean over it, mixed with 1 / n
        (:data:`~.lighting.SELECTION_FLOOR`)."""
        lt, n = self.lighting, self.n_sky
        base = [mi.Float(opaque(1.0 / n)) for _ in range(n)]
        if not by_radiance or "surface_sky" not in lt.filtered:
            return base
        a = [mi.luminance(lt.cone_radiance("surface_sky", frame.to_world(sky_direction(k, n, u)), active))
             for k in range(n)]
        return mix_with_floor(a, base)


def _reach_max(surf_scene, lighting) -> float:
    """Longest cone a surface point needs: from the farthest corner of the surfaces' bounds (cut to a
    sphere of 4 box diagonals about the box: the cone's Gaussians are then wider than the box) to the far
    side of the box's bounding sphere (world)."""
    box = lighting.box
    lo, hi = np.array(box.min_xyz), np.array(box.max_xyz)
    c, R = 0.5 * (lo + hi), 0.5 * float(np.linalg.norm(hi - lo))
    bb = surf_scene.bbox()
    corners = np.array([[x, y, z] for x in (bb.min[0], bb.max[0]) for y in (bb.min[1], bb.max[1])
                        for z in (bb.min[2], bb.max[2])], float)
    far = float(np.max(np.linalg.norm(corners - c, axis=1)))
    return min(far, 8 * R) + R


def surface_setup(integ, scene, b, n_sky: int = SKY_CONES):
    """The :class:`SurfaceLighting` of ``scene`` for ``integ`` (a GaussianConeIntegrator) and its set-up
    ``b``, or None where the scene holds no surface besides the medium's cube. The surfaces' own scene and
    their cones' sample tables are cached on content."""
    plugin, o = integ.plugin, integ.options
    shapes = surface_shapes(scene, plugin)
    if not shapes:
        return None
    if o.light_cache:
        raise UnsupportedSceneError(f"{plugin}: light_cache={o.light_cache} with surfaces in the scene "
                                    f"({', '.join(_name(s) for s in shapes[:4])}): the object-space caches do "
                                    "not hold the surfaces' occlusion; use light_cache=0 (image space)")
    lt = b.lighting
    key = content_key(*[plugin_key(s) for s in shapes])
    surf_scene = integ.cached("surface_scene", key,
                              lambda: mi.load_dict({"type": "scene",
                                                    **{f"surface_{i}": s for i, s in enumerate(shapes)}}))
    reach_max = _reach_max(surf_scene, lt)
    sky_ha = sky_half_angle_deg(n_sky)
    if o.env_prefilter and needs_prefilter(lt.env):  # the sky's mean over each sky cone (env_filter)
        lt.filtered["surface_sky"] = integ.prefiltered_env(lt.env, "surface_sky", sky_ha, "uniform", sky=lt.sky)
    sun_ha = [max(s.half_angle_deg, o.shadow_min_angle) for s in lt.suns]
    wanted = ([("surface_sky", sky_ha, 3)] if lt.env is not None else []) + \
        [(f"surface_sun{i}", ha, o.shadow_split) for i, ha in enumerate(sun_ha)] + \
        [(f"surface_light{j}", o.shadow_min_angle, o.shadow_split) for j, _ in enumerate(lt.lights)]
    pyr, voxel = b.pyr, lt.voxel
    table_key = content_key(key, wanted, reach_max, pyr.sigma0, pyr.n_levels, *table_options(o), o.sky_r_sigma,
                            voxel)

    def build_tables():
        t = DeviceTables()
        for name, ha, split in wanted:
            add_table(t, o, pyr, voxel, name, ha, split, reach_max,
                      o.sky_r_sigma if name == "surface_sky" else None)
        return t.upload()

    tables = integ.cached("surface_tables", table_key, build_tables)
    if o.emission_absorption:  # the benchmark floor: no lighting computation, surfaces lit unoccluded
        def cone_T(kind, p, axis, max_dist, active, sample, axis_only=False):
            return mi.Float(1.0)
    else:
        kappa = opaque(o.max_step_depth) if math.isfinite(o.max_step_depth) else None

        def cone_T(kind, p, axis, max_dist, active, sample, axis_only=False):
            # the apex may be outside the box: the near field runs inside it only (Mitsuba's grids clamp
            # their lookups to the edge voxels, volpath's medium is the cube's interior), where the
            # occupancy's blocks are the points' own, so that it leaps over empty ones
            return cone_transmittance(pyr, tables, kind, lt.medium, p, axis, max_dist, active, kappa,
                                      o.split_near_field, b.occ, sample, o.sampled_axes, outside=True,
                                      axis_only=axis_only)
    return SurfaceLighting(surf_scene, lt, tables, cone_T, n_sky=n_sky, sun_half_angles=sun_ha,
                           sky_half_angle_deg=sky_ha, reach_max=reach_max, sun_samples=o.sun_samples,
                           light_half_angle=o.shadow_min_angle, sky_sub_cones=o.sky_sub_cones)


__all__ = ["SKY_CONES", "SurfaceLighting", "surface_shapes", "surface_setup", "sky_direction"]
