"""What one ``gaussian_cone`` render needs on the device, built on the host and cached on its content: the
lighting, the Gaussian pyramid and the occupancy grid, the sample tables of the cones the scene needs, and
the object-space light caches (METHOD 1.11)."""
from __future__ import annotations

from dataclasses import dataclass, field

import drjit as dr
import mitsuba as mi
import numpy as np

from .cone_kernels import DevicePyramid, DeviceTables
from .gaussian_options import GaussianConeOptions, ao_r_sigma, ao_split
from .keys import content_key
from .light_cache import LightCache
from .lighting import Lighting
from .medium import Box, opaque
from .occupancy import Occupancy
from .pyramid import build_pyramid


#: the options a cone's sample table depends on, beside its name, half-angle, split and length
TABLE_OPTIONS = ("initial_step", "near_field", "amplitude", "analytic_first", "near_step", "r_sigma", "near_min",
                 "sample_spacing")


def table_options(o: GaussianConeOptions) -> tuple:
    """The values of :data:`TABLE_OPTIONS` in ``o``: the part of a table cache's key the options make."""
    return tuple(getattr(o, f) for f in TABLE_OPTIONS)


#: the sphere cones' control variate (``sphere_control``): a coarse cone of the paper's kind along each
#: cone's axis, unsplit, without a near field, r_c = 4 sigma and its Gaussians 2.5 sigma apart (5-7 lookups)
PILOT = "sphere_pilot"


def add_table(t: DeviceTables, o: GaussianConeOptions, pyr: DevicePyramid, voxel: float, name: str,
              half_angle_deg: float, split: int, length: float, r_sigma: float | None = None) -> None:
    """Add cone ``name``'s sample table to ``t`` as the options ``o`` set it (``r_sigma``: instead of
    ``o.r_sigma``); ``voxel``: the medium's voxel (world), the unit of ``o.near_step``. The
    :data:`PILOT` cone's table is its own."""
    if name == PILOT:
        t.add(name, half_angle_deg, 1, length, pyr.sigma0, pyr.n_levels, 1.5 * pyr.sigma0, 0.0, "unit", True,
              voxel, 4.0, 0.0, 2.5)
        return
    if r_sigma is None:
        r_sigma = ao_r_sigma(o, half_angle_deg, split) if name == "ao" else o.r_sigma
    t.add(name, half_angle_deg, split, length, pyr.sigma0, pyr.n_levels, o.initial_step * pyr.sigma0,
          o.near_field, o.amplitude, o.analytic_first, o.near_step * voxel, r_sigma, o.near_min,
          o.sample_spacing)


@dataclass
class GaussianConeSetup:
    lighting: Lighting
    pyr: DevicePyramid
    occ: Occupancy | None
    tables: DeviceTables
    step: float  # primary step (world)
    key: str = ""  # the content key of the medium, the options and the cones' tables
    cache: LightCache | None = None
    cached_suns: list = field(default_factory=list)  # sun indices whose shadow the cache holds, in order


def eye_of(scene):
    """(eye position or None for an orthographic camera, forward direction) of the first sensor (world)."""
    sensor = scene.sensors()[0]
    m = np.array(mi.traverse(sensor)["to_world"].matrix, dtype=float).reshape(4, 4)
    fwd = m[:3, 2] / np.linalg.norm(m[:3, 2])
    if "Orthographic" in sensor.class_name():
        return None, fwd
    return m[:3, 3], fwd


def wanted_cones(lighting: Lighting, o: GaussianConeOptions) -> list:
    """(name, half-angle deg, split, length) of every cone the scene needs a sample table for."""
    if o.emission_absorption:
        return []
    lob, out = lighting.lobes, []
    if lighting.traces_ao:
        out.append(("ao", lob.cone_half_angle_deg, ao_split(o.split, lob.cone_half_angle_deg), lighting.L_ao))
    if lighting.traces_sphere:
        out.append(("sphere", lob.sphere_half_angle_deg, 3, lighting.L_ao))
        if o.sphere_control and o.sphere_stride != 1:  # 0: the pilot's choice, 1 or more
            out.append((PILOT, lob.sphere_half_angle_deg, 1, lighting.L_ao))
    if lighting.traces_suns:
        for i, s in enumerate(lighting.suns):
            out.append((f"sun{i}", max(s.half_angle_deg, o.shadow_min_angle), o.shadow_split, lighting.L_sh))
    if lighting.traces_lights:  # a light at a point subtends nothing: as thin as a directional light's cone
        for j, _ in enumerate(lighting.lights):
            out.append((f"light{j}", o.shadow_min_angle, o.shadow_split, lighting.L_sh))
    return out


def prepare(integ, scene) -> GaussianConeSetup:
    """The set-up of ``integ`` (a GaussianConeIntegrator) for ``scene``; each part rebuilt only when its
    inputs change (``integ.cached``)."""
    o = integ.options
    lighting = integ.scene_lighting(scene, occlusion_distance=o.occlusion_distance,
                                    shadow_distance=o.shadow_distance, sphere_cones=o.sphere_cones,
                                    prefilter_env=o.env_prefilter and not o.emission_absorption,
                                    env_suns=o.env_suns,
                                    sub_cone_radiance=o.env_suns and o.sphere_radiance == "sub_cone")
    grid = lighting.grid
    medium_key = content_key(grid.key, o.pyramid_resolution, o.pyramid_mode,
                             o.opacity_length, o.pyramid_level0, o.empty_space_block)
    voxel = float(min(grid.spacing_xyz))

    def build_pyramid_and_occupancy():
        world = np.subtract(grid.box_max, grid.box_min)
        base_voxel = float(world.max()) / o.pyramid_resolution if o.pyramid_resolution else voxel
        # "unit": the opacity of one world unit (the paper's alpha is per unit length; the image then depends
        # on the scene's units); "voxel": of one base voxel (the same for unit-spacing data, unit-independent)
        box = Box(grid.box_min, grid.box_max)
        pyr = build_pyramid(grid.sigma_t, grid.spacing_xyz, base_voxel=base_voxel, mode=o.pyramid_mode,
                            opacity_length=1.0 if o.opacity_length == "unit" else base_voxel,
                            level0=o.pyramid_level0)
        occ = Occupancy(grid.sigma_t, box, o.empty_space_block) if o.empty_space_block else None
        return DevicePyramid(pyr, box), occ

    pyr, occ = integ.cached("pyramid", medium_key, build_pyramid_and_occupancy)
    wanted = wanted_cones(lighting, o)
    table_key = content_key(medium_key, wanted, *table_options(o))

    def build_tables():
        t = DeviceTables()
        for name, ha, split, length in wanted:
            add_table(t, o, pyr, voxel, name, ha, split, length)
        return t.upload()

    tables = integ.cached("tables", table_key, build_tables)
    setup = GaussianConeSetup(lighting, pyr, occ, tables, o.step_size * voxel, table_key)
    if o.light_cache and not o.emission_absorption:
        _light_caches(integ, scene, setup, table_key)
    return setup


def _occupied(occ, p):
    """Cache points whose block holds any extinction: only they get cones."""
    if occ is None:
        return mi.Bool(True)
    empty, _ = occ.empty_exit(mi.Ray3f(p, mi.Vector3f(1, 0, 0)), mi.Float(0.0), mi.Bool(True))
    return ~empty


def _light_caches(integ, scene, b: GaussianConeSetup, table_key):
    """The shadow cache (light and medium only: reused across camera moves) and the ambient cache (it
    follows the eye), at the voxel centres of a ``light_cache`` grid over the box."""
    o, lt = integ.options, b.lighting
    cache_key = content_key(table_key, o.light_cache)
    cache = integ.cached("light_cache_grid", cache_key, lambda: LightCache(lt.box, o.light_cache))
    b.cache = cache
    occupied = _occupied(b.occ, cache.points)
    b.cached_suns = [i for i in range(len(lt.suns)) if f"sun{i}" in b.tables.specs]
    if b.cached_suns:
        def build_shadow():
            def fn(p, active):
                out = []
                for i in b.cached_suns:
                    d = mi.Vector3f(*lt.suns[i].to_light)
                    out.append(integ.cone_T(b, f"sun{i}", p, d, None, opaque(lt.L_sh), active))
                return out
            tex = cache.build("shadow", fn, len(b.cached_suns), occupied)
            dr.eval(tex.tensor())
            return tex
        sun_key = [(s.to_light, s.half_angle_deg) for s in lt.suns]
        cache.textures["shadow"] = integ.cached("shadow_cache", content_key(cache_key, sun_key), build_shadow)
    if lt.env is not None and lt.lobes is not None and (lt.lobes.cone_weight > 0 or lt.lobes.sphere_weights):
        eye, fwd = eye_of(scene)

        def build_ao():
            def fn(p, active):
                wi = dr.normalize(mi.Point3f(*map(float, eye)) - p) if eye is not None else \
                    mi.Vector3f(*map(float, -fwd))
                a = lt.ambient(p, wi, active, lambda *args: integ.cone_T(b, *args))
                return [a[0], a[1], a[2]]
            tex = cache.build("ambient", fn, 3, occupied)
            dr.eval(tex.tensor())
            return tex
        key = content_key(cache_key, None if eye is None else eye.tolist(), fwd.tolist(), lt.env_key)
        cache.textures["ambient"] = integ.cached("ao_cache", key, build_ao)


__all__ = ["GaussianConeSetup", "prepare", "eye_of", "wanted_cones"]
