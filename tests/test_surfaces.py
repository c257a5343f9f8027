"""gaussian_cone with opaque surfaces beside the medium: refusals, closed forms, volpath (max_depth 2)."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import integrate

from helpers import VOLPATH, error_chain, render_with
from slab import centre_value, slab_dict


def _T():
    import mitsuba as mi

    return mi.ScalarTransform4f


def floor_scene(lights=("sky", "sun"), sigma=4.0, res=16, bsdf=None, extra=None, sun_half_angle=5.0, floor=True):
    """A unit cube of medium (its core [-0.25, 0.25]^3 of extinction ``sigma``, an empty margin around it)
    above a diffuse floor of albedo 0.5 at z = -0.7, seen obliquely; a sky of radiance 1 and/or a sun."""
    import mitsuba as mi

    T = _T()
    g = np.zeros((16, 16, 16, 1), np.float32)
    g[4:12, 4:12, 4:12] = sigma
    d = {"type": "scene",
         "sensor": {"type": "perspective", "fov": 45,
                    "to_world": T().look_at(origin=[0, -3, 2.2], target=[0, 0, -0.4], up=[0, 0, 1]),
                    "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}},
                    "sampler": {"type": "independent", "sample_count": 4}},
         "vol": {"type": "cube", "bsdf": {"type": "null"}, "to_world": T().scale(0.5),
                 "interior": {"type": "heterogeneous", "albedo": 0.8, "phase": {"type": "isotropic"},
                              "sigma_t": {"type": "gridvolume", "grid": mi.VolumeGrid(g),
                                          "to_world": T().translate([-0.5, -0.5, -0.5])}}},
         "floor": {"type": "rectangle", "bsdf": bsdf or {"type": "diffuse", "reflectance": 0.5},
                   "to_world": T().translate([0, 0, -0.7]).scale(3)}}
    if not floor:
        del d["floor"]
    if "sky" in lights:
        d["sky"] = {"type": "constant", "radiance": 1.0}
    if "sun" in lights:
        d["sun"] = {"type": "cone_light", "direction": [0.5, -0.5, -0.7], "half_angle": sun_half_angle,
                    "irradiance": 3.0}
    d.update(extra or {})
    return mi.load_dict(d)


def box_pixels(scene, half=0.25):
    """Pixels whose central ray meets the box [-half, half]^3 (0.25: the medium's core; the rest see the
    floor only, or through the empty margin)."""
    import mitsuba as mi

    s = scene.sensors()[0]
    w, h = s.film().size()
    y, x = np.mgrid[0:h, 0:w]
    ray, _ = s.sample_ray(0, 0, mi.Point2f(((x + 0.5) / w).ravel(), ((y + 0.5) / h).ravel()), mi.Point2f(0.5, 0.5))
    hit, _, _ = mi.BoundingBox3f([-half] * 3, [half] * 3).ray_intersect(ray)
    return np.array(hit).reshape(h, w)


# ---------------------------------------------------------------- refusals


@pytest.mark.parametrize("bsdf,word", [({"type": "conductor"}, "DeltaReflection"),
                                       ({"type": "plastic"}, "DeltaReflection"),
                                       ({"type": "dielectric"}, "DeltaTransmission"),
                                       ({"type": "roughdielectric"}, "GlossyTransmission"),
                                       ({"type": "null"}, "Null")])
def test_a_bsdf_it_cannot_shade_is_refused_by_name(bsdf, word):
    with pytest.raises(Exception) as e:
        render_with("gaussian_cone", floor_scene(bsdf=bsdf), spp=1)
    msg = error_chain(e.value)
    assert "gaussian_cone: shape 'floor' (Rectangle) has BSDF" in msg and word in msg
    assert "supported: any shape with a BSDF of diffuse or glossy reflection" in msg


def test_light_cache_with_surfaces_is_refused():
    with pytest.raises(Exception) as e:
        render_with("gaussian_cone", floor_scene(), spp=1, light_cache=16)
    assert "gaussian_cone: light_cache=16 with surfaces in the scene ('floor' (Rectangle))" in error_chain(e.value)


def test_an_area_light_is_refused_by_name():
    import mitsuba as mi

    lamp = {"lamp": {"type": "rectangle", "emitter": {"type": "area"},
                     "to_world": mi.ScalarTransform4f().translate([0, 0, 3])}}
    with pytest.raises(Exception) as e:
        render_with("gaussian_cone", floor_scene(extra=lamp), spp=1)
    assert "gaussian_cone:" in error_chain(e.value) and "not supported" in error_chain(e.value)


# ---------------------------------------------------------------- closed forms


def test_unoccluded_diffuse_floor_under_a_constant_sky_is_albedo_times_radiance():
    """An empty medium: the cosine-weighted cells' pi / n sum exactly to the hemisphere (diffuse is exact)."""
    img = render_with("gaussian_cone", floor_scene(lights=("sky",), sigma=0.0), spp=4, hide_emitters=True)
    np.testing.assert_allclose(img[4:], 0.5, rtol=2e-5)  # the lower 3/4 of the image: all floor


def test_a_surface_that_occludes_nothing_changes_no_pixel():
    """A small sphere behind the camera, outside every camera ray and every cone: the volume's image, to the
    last bits (the volume-only kernel is unchanged; the surface's own samples are drawn after the march)."""
    ball = {"floor": {"type": "sphere", "radius": 0.1, "center": [0, -40, 30], "bsdf": {"type": "diffuse"}}}
    alone = render_with("gaussian_cone", floor_scene(floor=False), spp=4, seed=2)
    beside = render_with("gaussian_cone", floor_scene(extra=ball), spp=4, seed=2)
    assert alone.max() > 0
    np.testing.assert_allclose(beside, alone, rtol=1e-6, atol=1e-7)


def test_visibility_is_false_on_inactive_lanes():
    """``visible`` masks the cones traced behind it: a lane that needs no cone (no surface hit, a surface
    facing away from the sun) must not be marked visible, or its cones are traced for nothing (Mitsuba's
    ray_test is False there, so its negation was True)."""
    import drjit as dr
    import mitsuba as mi

    from volcone.integrators.gaussian_setup import prepare
    from volcone.integrators.surfaces import surface_setup

    scene = floor_scene()
    integ = mi.load_dict({"type": "gaussian_cone"})
    surf = surface_setup(integ, scene, prepare(integ, scene))
    n = 64
    rays = mi.Ray3f(mi.Point3f(0, 0, 5), mi.Vector3f(0, 0, 1))  # upward, above everything: hits nothing
    rays = dr.gather(mi.Ray3f, rays, dr.zeros(mi.UInt32, n))
    active = dr.arange(mi.UInt32, n) % 2 == 0
    seen = np.array(surf.visible(rays, active))
    assert seen[::2].all() and not seen[1::2].any()
    down = mi.Ray3f(mi.Point3f(0, 0, 0), mi.Vector3f(0, 0, -1))  # toward the floor: hidden where active
    assert not np.array(surf.visible(dr.gather(mi.Ray3f, down, dr.zeros(mi.UInt32, n)), active)).any()


def test_a_surface_cone_runs_across_the_box_bounding_sphere_and_stops_at_the_box_from_inside():
    """reach: to the far side of the box's bounding sphere, or 0 where the cone misses it; from inside the box
    the cone itself ends each direction at the box's face (as the medium's own cones), which the cone's
    transmittance through a box filled to its faces shows: the same with a reach of 5 and one of 50."""
    import mitsuba as mi

    from volcone.integrators.gaussian_setup import prepare
    from volcone.integrators.surfaces import surface_setup

    scene = floor_scene()
    integ = mi.load_dict({"type": "gaussian_cone"})
    surf = surface_setup(integ, scene, prepare(integ, scene))
    R = math.sqrt(3) / 2  # the bounding sphere of the box [-0.5, 0.5]^3
    p = mi.Point3f([0.1, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, -0.2, -3.0])
    d = mi.Vector3f([1.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 1.0, 1.0])
    got = np.array(surf.reach(p, d, 5.0, mi.Bool(True)))
    np.testing.assert_allclose(got[:2], [0.1 + R, 0.2 + R], rtol=1e-6)  # inside: the sphere's far side
    assert got[2] == pytest.approx(3.0 + R, rel=1e-6)  # from below, toward the box
    miss = np.array(surf.reach(mi.Point3f(0, 0, -3), mi.Vector3f(1, 0, 0), 5.0, mi.Bool(True)))
    assert miss[0] == 0.0
    q, x = mi.Point3f(-0.2, 0.0, 0.0), mi.Vector3f(1.0, 0.0, 0.0)  # inside the dense core, toward +x
    T = [float(surf.cone_T("surface_sun0", q, x, mi.Float(r), mi.Bool(True), None)[0]) for r in (5.0, 50.0, 0.05)]
    assert T[0] == T[1] and T[2] > T[0] + 0.1, T  # the box's face ends the cone, not the reach


def _floor_under_slab(sigma, light, half_angle=5.0, thickness=10.0):
    """A purely absorbing slab |z| < thickness / 2 above a diffuse floor (albedo 0.5) 0.5 below it; the camera
    sits between them, looking down: the floor's radiance is its direct lighting through the slab alone."""
    import mitsuba as mi

    T = _T()
    lights = {"sky": {"type": "constant", "radiance": 1.0}} if light == "sky" else \
        {"sun": {"type": "cone_light", "direction": [0, 0, -1], "half_angle": half_angle, "irradiance": 1.0}}
    z = -thickness / 2
    cam = {"type": "perspective", "fov": 2.0, "to_world": T().look_at(origin=[0, 0, z - 0.2], target=[0, 0, z - 5],
                                                                       up=[0, 1, 0]),
           "film": {"type": "hdrfilm", "width": 8, "height": 8, "rfilter": {"type": "box"}}}
    d = slab_dict(sigma, thickness, 0.0, {"type": "isotropic"}, lights, sensor=cam)
    d["floor"] = {"type": "rectangle", "bsdf": {"type": "diffuse", "reflectance": 0.5},
                  "to_world": T().translate([0, 0, z - 0.5]).scale(300)}
    return mi.load_dict(d)


def _cos_weighted_T(tau, half_angle_rad):
    """<e^{-tau / cos}> over the cosine-weighted cone of the given half-angle about the slab's normal."""
    f = lambda t: math.cos(t) * math.sin(t) * math.exp(-tau / math.cos(t))  # noqa: E731
    return integrate.quad(f, 0, half_angle_rad)[0] / (0.5 * math.sin(half_angle_rad) ** 2)


@pytest.mark.parametrize("tau", [0.5, 2.0])
@pytest.mark.parametrize("half_angle", [0.5, 5.0, 20.0])
def test_floor_under_a_slab_toward_a_sun_against_closed_form(tau, half_angle):
    """albedo / pi x E x <T> over the sun's disk (measured within 0.3 %: the near field runs inside the box)."""
    got = centre_value(render_with("gaussian_cone", _floor_under_slab(tau / 10, "sun", half_angle), spp=64,
                                   hide_emitters=True))
    cf = 0.5 / math.pi * _cos_weighted_T(tau, math.radians(half_angle))
    assert abs(got / cf - 1) < 0.01, (got, cf)


@pytest.mark.parametrize("tau,sub_cones,tol", [(0.5, 1, 0.003), (2.0, 1, 0.003), (0.5, 3, 0.01), (2.0, 3, 0.025)])
def test_floor_under_a_slab_under_a_constant_sky_against_closed_form(tau, sub_cones, tol):
    """albedo x L x 2 E_3(tau), the slab's AO on the floor. Each sky cone one sub-cone along its axis (the
    default, ``sky_sub_cones`` 1): the directions keep the cells' cosine-weighted measure, measured +0.00 %
    at both depths (4 x 256 spp). Three sub-cones about the axis: -0.2 % at tau 0.5, +0.8 % at 2 (they reach
    beyond the horizon; sub-cones turned at random about it, which spread further, +2.5 %)."""
    got = centre_value(render_with("gaussian_cone", _floor_under_slab(tau / 10, "sky"), spp=64, hide_emitters=True,
                                   sky_sub_cones=sub_cones))
    cf = 0.5 * _cos_weighted_T(tau, math.pi / 2)
    assert abs(got / cf - 1) < tol, (got, cf)


def test_a_subset_of_sky_cones_per_sample_is_unbiased():
    """sky_stride 12 (one of the 12 sky cones per surface point, drawn per pixel sample) and 6 (two: the
    default) give the floor under a slab of all 12 (stride 1), within 1 % over 4 seeds (measured +0.2 % +-
    0.16 % over 8 with stride 12; one render of 256 spp has 0.5 % noise), with three sub-cones per cone and
    with one."""
    scene = _floor_under_slab(0.2, "sky")
    for m in (3, 1):
        mean = lambda q: np.mean([centre_value(render_with("gaussian_cone", scene, spp=256, seed=s,  # noqa: E731
                                                           hide_emitters=True, sky_stride=q, sky_sub_cones=m))
                                  for s in range(4)])
        every = mean(1)
        for stride in (12, 6):
            some = mean(stride)
            assert abs(some / every - 1) < 0.01, (m, stride, some, every)


def _lobed_sky(W=128, H=64):
    """A lat-long sky (Mitsuba's envmap frame, turned z-up) with a broad bright lobe about 35 degrees wide,
    80x its dim rest: no compact sun (env_suns leaves it in the sky)."""
    import mitsuba as mi

    theta = (np.arange(H) + 0.5) / H * math.pi
    phi = (np.arange(W) + 0.5) / W * 2 * math.pi - math.pi
    th, ph = np.meshgrid(theta, phi, indexing="ij")
    d = np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], -1)
    c = np.clip(d @ np.array([0.6, 0.0, 0.8]), 0.0, 1.0) ** 4
    img = (0.05 + 4.0 * c)[..., None] * np.array([0.9, 0.95, 1.0])
    return {"type": "envmap", "bitmap": mi.Bitmap(img.astype(np.float32)),
            "to_world": _T()().rotate([1, 0, 0], -90)}


@pytest.mark.slow
def test_sky_cones_chosen_by_the_sky_are_unbiased_and_less_noisy():
    """Under a sky image with a broad bright lobe, two of the 12 sky cones per surface point chosen by the
    sky's radiance (the default) gives the floor of all 12 (within 1 % over 4 seeds) with less pixel noise
    than one chosen uniformly (measured 0.12x the variance)."""
    scene = floor_scene(lights=(), res=16, extra={"sky": _lobed_sky()})
    floor = ~box_pixels(scene, 0.3)

    def runs(**kw):
        return np.stack([render_with("gaussian_cone", scene, spp=16, seed=s, hide_emitters=True, **kw)[..., 0]
                         for s in range(4)])

    kw = {"sphere_cones": 8, "sphere_stride": 1, "shading_points": 2}  # the medium's cones fixed: the sky's are tested
    every, sky, uniform = runs(sky_stride=1, **kw), runs(**kw), runs(**kw, ambient_selection="weight")
    assert abs(sky[:, floor].mean() / every[:, floor].mean() - 1) < 0.01
    ratio = sky.var(0, ddof=1)[floor].mean() / uniform.var(0, ddof=1)[floor].mean()
    print(f"floor's pixel variance, sky cones chosen by the sky / uniformly: {ratio:.3f}")
    assert ratio < 0.4


def test_two_sun_directions_per_surface_point_are_unbiased_and_less_noisy():
    """sun_samples 2 (the default: two directions in the sun's disk per surface point, a lattice shift of
    one sample) and 1 give the same floor in the core's soft shadow, within 1 % over 4 seeds, and 2 has
    less pixel noise there."""
    import mitsuba as mi

    scene = floor_scene(lights=("sun",), sigma=40.0, res=24, sun_half_angle=8.0)
    floor = ~box_pixels(scene, 0.5)

    def renders(n):
        return np.stack([np.array(mi.render(scene, integrator=mi.load_dict(
            {"type": "gaussian_cone", "hide_emitters": True, "sun_samples": n}), spp=16, seed=s))[..., 0]
            for s in range(4)])

    one, two = renders(1), renders(2)
    penumbra = floor & (one.mean(0) > 0.05 * one.mean(0).max()) & (one.std(0) > 0)
    assert penumbra.sum() > 20
    assert abs(two.mean(0)[penumbra].mean() / one.mean(0)[penumbra].mean() - 1) < 0.01
    assert two.var(0)[penumbra].mean() < 0.8 * one.var(0)[penumbra].mean()


# ---------------------------------------------------------------- volpath (max_depth 2)


@pytest.mark.slow
@pytest.mark.parametrize("lights", [("sky",), ("sun",), ("sky", "sun")])
def test_floor_and_volume_against_volpath(lights):
    """The cube's soft shadow and AO on the floor, and the volume above it, against volpath (max_depth 2,
    two renders of 1024 spp: their difference gives the reference's noise). Measured at 16x16 (session 26):
    the floor's mean within 0.05 %; its shadowed part's +0.1 % under the sky, -0.0 % under sky and sun,
    +0.3 % under the sun alone (-2 to -3 % with the sun cone's Gaussians along the fixed axis instead of
    the sampled direction); the volume's within 1.2 %."""
    scene = floor_scene(lights, res=16)
    core = box_pixels(scene)
    r1, r2 = (render_with(VOLPATH, scene, spp=1024, seed=s) for s in (1, 2))
    ref = 0.5 * (r1 + r2)
    ours = render_with("gaussian_cone", scene, spp=256, hide_emitters=True)
    floor = ~box_pixels(scene, 0.3)  # a margin around the core: its pixels' footprints hold both
    floor[:4] = False  # the floor's far edge: partly covered pixels
    lit = np.percentile(ref[floor].mean(-1), 90)
    shadow = floor & (ref.mean(-1) < 0.95 * lit)  # the cube's shadow and AO on the floor (umbra and penumbra)
    assert shadow.sum() >= 8
    for name, m in (("floor", floor), ("shadow", shadow), ("volume", core)):
        R, O = ref[m], ours[m]
        noise = np.abs(r1[m] - r2[m]).mean() / 2  # about the mean absolute error of the averaged reference
        bias, mae = O.mean() / R.mean() - 1, np.abs(O - R).mean()
        print(f"{lights} {name}: mean {bias:+.4f}, MAE {mae / R.mean():.4f} (reference noise {noise / R.mean():.4f})")
        tol = {"floor": 0.01, "shadow": 0.04, "volume": 0.03}[name]
        assert abs(bias) < tol and mae < 1.5 * noise + tol * R.mean()


@pytest.mark.slow
def test_a_body_resting_on_a_floor_is_not_darkened_by_it():
    """The cube's core lying on the floor (the floor at its bottom face, inside the medium's box) under the
    sky, against volpath (max_depth 2): a sphere cone's sub-cones toward the floor are hidden and those
    along it see the dense core beside them; tested per sub-cone (``sphere_visibility`` sub_cone) the core's
    mean is within the reference's noise, tested once per cone (``cone``, the visibility and the
    transmittance averaged apart) it is darker, by more than the renders' own noise (the two share the
    reference). Measured at 48x48: +0.2 % against -0.4 % (session 20, the split pattern's turn drawn apart
    from the sub-cones' positions; before, +0.4 % against -1.3 %). With 8 sphere cones (41 degrees): the
    default's 16 (29 degrees) straddle the floor less and the two tests differ by less than the margin."""
    extra = {"floor": {"type": "rectangle", "bsdf": {"type": "diffuse", "reflectance": 0.5},
                       "to_world": _T()().translate([0, 0, -0.26]).scale(3)}}
    scene = floor_scene(("sky",), res=48, extra=extra)
    core = box_pixels(scene)
    r1, r2 = (render_with(VOLPATH, scene, spp=2048, seed=s) for s in (1, 2))
    ref = 0.5 * (r1 + r2)[core].mean()
    noise = np.abs(r1[core] - r2[core]).mean() / 2 / ref / np.sqrt(core.sum())  # of the core's mean, about
    bias = {v: render_with("gaussian_cone", scene, spp=512, hide_emitters=True, sphere_visibility=v,
                           sphere_cones=8)[core].mean()
            / ref - 1 for v in ("sub_cone", "cone")}
    print(f"core ({core.sum()} px): per sub-cone {bias['sub_cone']:+.4f}, per cone {bias['cone']:+.4f} "
          f"(reference noise of the mean {noise:.4f})")
    assert noise < 0.003 and abs(bias["sub_cone"]) < 0.008 and bias["cone"] < bias["sub_cone"] - 0.003


LAMPS = {"point": {"type": "point", "position": [0.6, -0.6, 1.2], "intensity": 3.0},
         "spot": {"type": "spot", "cutoff_angle": 20.0, "beam_width": 15.0, "intensity": 6.0, "to_world": None}}


@pytest.mark.slow
@pytest.mark.parametrize("floor", [False, True], ids=["volume", "floor"])
@pytest.mark.parametrize("lamp", list(LAMPS))
def test_lights_at_a_point_against_volpath(lamp, floor):
    """A ``point`` light above the cube and a ``spot`` (its falloff from the emitter itself), lighting the cube
    alone or the cube and its floor, against volpath (max_depth 2). Measured at 32x32: means within 0.0-0.5 %,
    the per-pixel error about the reference's noise."""
    light = dict(LAMPS[lamp])
    if lamp == "spot":
        light["to_world"] = _T()().look_at(origin=[0.8, -0.8, 1.3], target=[0, 0, 0], up=[0, 0, 1])
    scene = floor_scene((), res=32, extra={"lamp": light}, floor=floor)
    r1, r2 = (render_with(VOLPATH, scene, spp=1024, seed=s) for s in (1, 2))
    ref = 0.5 * (r1 + r2)
    ours = render_with("gaussian_cone", scene, spp=256, hide_emitters=True)
    seen = ref.mean(-1) > 0.02 * np.percentile(ref.mean(-1), 99)
    R, O = ref[seen], ours[seen]
    noise = np.abs(r1[seen] - r2[seen]).mean() / 2 / R.mean()  # a pixel's, about
    bias, mae = O.mean() / R.mean() - 1, np.abs(O - R).mean() / R.mean()
    print(f"{lamp} {'floor' if floor else 'volume'} ({seen.sum()} px): mean {bias:+.4f}, MAE {mae:.4f} "
          f"(reference noise {noise:.4f})")
    assert abs(bias) < 0.015 and mae < 1.3 * noise + 0.005


@pytest.mark.slow
def test_a_light_between_two_slabs_is_not_shadowed_by_the_far_one():
    """A point light in the gap between two dense slabs inside the box: each slab's shadow cone ends at the
    light (its near field too, which would otherwise run on through the other slab: -69 %),
    against volpath (max_depth 2). Measured at 32x32: the mean within 1 %. (A light inside dense matter is
    no test: the 1 / r^2 next to it gives both estimators a heavy tail, volpath's 2048-spp means spread 7 %.)"""
    import mitsuba as mi

    T = _T()
    g = np.zeros((16, 16, 16, 1), np.float32)
    g[3:6, 2:14, 2:14] = 6.0
    g[10:13, 2:14, 2:14] = 6.0
    scene = mi.load_dict({
        "type": "scene",
        "sensor": {"type": "perspective", "fov": 40,
                   "to_world": T().look_at(origin=[2.6, -1.5, 1.0], target=[0, 0, 0], up=[0, 0, 1]),
                   "film": {"type": "hdrfilm", "width": 32, "height": 32, "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent", "sample_count": 4}},
        "vol": {"type": "cube", "bsdf": {"type": "null"}, "to_world": T().scale(0.5),
                "interior": {"type": "heterogeneous", "albedo": 0.8, "phase": {"type": "isotropic"},
                             "sigma_t": {"type": "gridvolume", "grid": mi.VolumeGrid(g),
                                         "to_world": T().translate([-0.5, -0.5, -0.5])}}},
        "lamp": {"type": "point", "position": [0.0, 0.0, 0.0], "intensity": 0.3}})
    r1, r2 = (render_with(VOLPATH, scene, spp=1024, seed=s) for s in (1, 2))
    ref = 0.5 * (r1 + r2)
    ours = render_with("gaussian_cone", scene, spp=256, hide_emitters=True)
    seen = ref.mean(-1) > 0.02 * np.percentile(ref.mean(-1), 99)
    bias = ours[seen].mean() / ref[seen].mean() - 1
    spread = abs(r1[seen].mean() / r2[seen].mean() - 1) / 2
    print(f"two slabs ({seen.sum()} px): mean {bias:+.4f} (the references' means {spread:.4f} apart)")
    assert spread < 0.005 and abs(bias) < 0.02


INSIDE = {"cut": {"cut": {"type": "rectangle", "bsdf": {"type": "diffuse", "reflectance": 0.5},
                          "to_world": None}},  # z = 0.02 over the box's whole section: through the core
          "ball": {"ball": {"type": "sphere", "radius": 0.1, "center": [-0.12, 0.12, 0.36],
                            "bsdf": {"type": "diffuse", "reflectance": 0.5}}}}  # above the core, in the margin


@pytest.mark.slow
@pytest.mark.parametrize("inside,lights", [("cut", ("sky",)), ("ball", ("sky", "sun"))])
def test_surfaces_inside_the_box_occlude_the_cones(inside, lights, monkeypatch):
    """A plane cutting the medium's core (the sky below it hidden from the core's upper half) and a ball in
    the box above the core (its sun shadow and sky occlusion on the core), against volpath (max_depth 2):
    the core's pixels. Measured at 32x32: the core's mean -0.9 % (cut, sky) and +0.1 % (ball, sky and sun),
    against +12 % and +18 % with the surfaces' ray test left out of the medium's cones (the test checks
    that it would see that)."""
    import mitsuba as mi

    from volcone.integrators.surfaces import SurfaceLighting

    extra = {k: dict(v) for k, v in INSIDE[inside].items()}
    if inside == "cut":
        extra["cut"]["to_world"] = mi.ScalarTransform4f().translate([0, 0, 0.02]).scale(0.5)
    scene = floor_scene(lights, res=32, extra=extra)
    core = box_pixels(scene)
    r1, r2 = (render_with(VOLPATH, scene, spp=1024, seed=s) for s in (1, 2))
    ref, ours = 0.5 * (r1 + r2), render_with("gaussian_cone", scene, spp=128, hide_emitters=True)
    bias = ours[core].mean() / ref[core].mean() - 1
    noise = np.abs(r1[core] - r2[core]).mean() / 2 / ref[core].mean()
    monkeypatch.setattr(SurfaceLighting, "occluding", lambda self, cone_T, *a: cone_T)
    unoccluded = render_with("gaussian_cone", scene, spp=128, hide_emitters=True)[core].mean() / ref[core].mean() - 1
    print(f"{inside} {lights}: core ({core.sum()} px) mean {bias:+.4f} (reference noise {noise:.4f}), "
          f"without the cones' ray test {unoccluded:+.4f}")
    assert abs(bias) < 0.03 and unoccluded > 0.1
    assert np.abs(ours - ref).mean() < 0.02 * ref.mean()


# ---------------------------------------------------------------- configs


def test_floor_config_writes_the_floor_to_the_scene_and_its_xml(tmp_path):
    """engine_floor: a rectangle under the box (normal = camera.up), in the dict and in the exported XML."""
    from volcone.config import ConfigError, from_dict, load_config
    from volcone.scene import scene_dict, write_scene_xml

    cfg = load_config("engine_floor").replace(volume={"downsample": 8})
    floor = scene_dict(cfg, resolution=(8, 8))["floor"]
    assert floor["type"] == "rectangle" and floor["bsdf"]["reflectance"]["value"] == [0.6] * 3
    text = write_scene_xml(cfg, tmp_path, resolution=(8, 8)).read_text()
    assert '<shape type="rectangle" id="floor">' in text and '<bsdf type="diffuse" name="bsdf">' in text
    with pytest.raises(ConfigError, match=r"\[surfaces\] mesh: expected the path of an .obj or .ply"):
        from_dict({**cfg.to_dict(), "surfaces": {"mesh": "floor.stl"}}, "x.toml")
    with pytest.raises(ConfigError, match=r"unknown key\(s\) \['flor'\] in \[surfaces\]"):
        from_dict({**cfg.to_dict(), "surfaces": {"flor": True}}, "x.toml")


@pytest.mark.slow
def test_engine_floor_against_volpath():
    """The paper's engine (downsampled 4x) on its floor at 32x32: measured +0.4 % in the mean, mean absolute
    error 2.8 % against volpath at 1024 spp (mostly the reference's noise)."""
    from helpers import config_scene

    scene = config_scene("engine_floor", res=32, volume={"downsample": 4}, camera={"sampler": "independent"})
    ours = render_with("gaussian_cone", scene, spp=64, hide_emitters=True)
    ref = render_with(VOLPATH, scene, spp=1024)
    assert abs(ours.mean() / ref.mean() - 1) < 0.02
    assert np.abs(ours - ref).mean() < 0.05 * ref.mean()
