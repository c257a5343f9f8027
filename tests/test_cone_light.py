"""Tests of the ``cone_light`` emitter: radiometry, sampling, equality with ``directional`` at 0 deg, scenes."""
import math
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from scipy import stats

import drjit as dr
import mitsuba as mi

E_RGB = [1.0, 2.0, 3.0]
DIRECTION = [0.3, -0.5, -0.8]  # direction of travel, not normalized on purpose


def _unit(v):
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v)


def _frame(n):
    """An orthonormal basis (s, t, n) built here, independently of the plugin."""
    n = _unit(n)
    a = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    s = _unit(np.cross(n, a))
    return s, np.cross(n, s), n


def _light(half_angle, **extra):
    d = {"type": "cone_light", "half_angle": half_angle, "direction": DIRECTION,
         "irradiance": {"type": "rgb", "value": E_RGB}}
    d.update(extra)
    return mi.load_dict(d)


def _ref_points(n, seed=3):
    rng = np.random.default_rng(seed)
    it = dr.zeros(mi.Interaction3f, n)
    p = rng.uniform(-0.5, 0.5, (3, n)).astype(np.float32)
    it.p = mi.Point3f(p[0], p[1], p[2])
    return it


def _samples(n, seed):
    rng = mi.PCG32(n, seed)
    return mi.Point2f(rng.next_float32(), rng.next_float32())


def _np(x):
    return np.array(x, dtype=np.float64)


@pytest.mark.parametrize("half_angle", [0.5, 5.0, 30.0, 60.0])
def test_irradiance_on_facing_plane(half_angle):
    """E = int_cone L cos(theta) d omega, by Monte Carlo over sample_direction and by quadrature of eval_direction."""
    light = _light(half_angle)
    axis = -_unit(DIRECTION)  # toward the light
    alpha = math.radians(half_angle)
    n = 1 << 16
    it = _ref_points(n)
    ds, weight = light.sample_direction(it, _samples(n, 1))
    w, d = _np(weight).T, _np(ds.d).T
    cos_t = d @ axis
    est = (w * cos_t[:, None]).mean(0)
    se = (w * cos_t[:, None]).std(0) / math.sqrt(n)
    assert np.all(np.abs(est - E_RGB) <= 5 * se + 1e-5 * np.array(E_RGB))

    # Gauss-Legendre over the cone (polar angle about the axis, in this test's own frame) of L(omega) cos.
    x, gw = np.polynomial.legendre.leggauss(32)
    theta = 0.5 * alpha * (x + 1)
    phi = (np.arange(16) + 0.5) * 2 * math.pi / 16
    tt, pp = np.meshgrid(theta, phi, indexing="ij")
    s, t, a = _frame(axis)
    dirs = (np.sin(tt)[..., None] * (np.cos(pp)[..., None] * s + np.sin(pp)[..., None] * t)
            + np.cos(tt)[..., None] * a).reshape(-1, 3).astype(np.float32)
    q = dr.zeros(mi.DirectionSample3f, len(dirs))
    q.d = mi.Vector3f(dirs[:, 0], dirs[:, 1], dirs[:, 2])
    radiance = _np(light.eval_direction(dr.zeros(mi.Interaction3f, len(dirs)), q)).T
    quad_w = (0.5 * alpha * gw * np.sin(theta) * np.cos(theta))[:, None] * np.full(16, 2 * math.pi / 16)
    e_quad = (radiance * quad_w.reshape(-1, 1)).sum(0)
    assert np.allclose(e_quad, E_RGB, rtol=2e-5)


@pytest.mark.parametrize("half_angle", [2.0, 30.0])
def test_sample_direction_record(half_angle):
    """Uniform in solid angle inside the cone; weight L * Omega, pdf 1/Omega, delta; eval_direction / pdf = weight."""
    light = _light(half_angle)
    axis = -_unit(DIRECTION)
    alpha = math.radians(half_angle)
    omega = 2 * math.pi * (1 - math.cos(alpha))
    radiance = np.array(E_RGB) / (math.pi * math.sin(alpha) ** 2)
    assert np.allclose(light.radiance, radiance, rtol=1e-12)
    assert light.solid_angle_sr == pytest.approx(omega, rel=1e-12)

    n = 1 << 15
    it = _ref_points(n)
    ds, weight = light.sample_direction(it, _samples(n, 2))
    d = _np(ds.d).T
    cos_t = d @ axis
    assert cos_t.min() >= math.cos(alpha) - 1e-6
    assert np.allclose(_np(weight).T, radiance * omega, rtol=1e-5)
    assert np.allclose(_np(ds.pdf), 1 / omega, rtol=1e-5)
    assert np.all(np.array(ds.delta))
    assert np.allclose(_np(ds.n).T, -d)
    # The light is placed beyond the reference point along ds.d, at distance ds.dist.
    assert np.allclose(_np(ds.p).T, _np(it.p).T + d * _np(ds.dist)[:, None], atol=1e-5)
    ratio = _np(light.eval_direction(it, ds)).T / _np(ds.pdf)[:, None]
    assert np.allclose(ratio, _np(weight).T, rtol=1e-5)
    assert np.all(_np(light.pdf_direction(it, ds)) == 0.0)

    # Uniform in solid angle: cos(theta) ~ U[cos alpha, 1] and the azimuth ~ U[0, 2 pi) (Kolmogorov-Smirnov).
    u = (1 - cos_t) / (1 - math.cos(alpha))
    s, t, _ = _frame(axis)
    az = np.mod(np.arctan2(d @ t, d @ s), 2 * math.pi) / (2 * math.pi)
    assert stats.kstest(u, "uniform").pvalue > 1e-3
    assert stats.kstest(az, "uniform").pvalue > 1e-3


def _directional(**extra):
    d = {"type": "directional", "direction": DIRECTION, "irradiance": {"type": "rgb", "value": E_RGB}}
    d.update(extra)
    return d


def test_half_angle_zero_equals_directional():
    """Same records as directional for sample_direction / eval_direction / pdf_direction / sample_ray."""
    from volcone.plugins.cone_light import attach_scene

    shape = {"type": "sphere", "center": [1.0, 2.0, -0.5], "radius": 3.0}
    scene = mi.load_dict({"type": "scene", "s": shape, "l": {"type": "cone_light", "half_angle": 0.0,
                          "direction": DIRECTION, "irradiance": {"type": "rgb", "value": E_RGB}}})
    assert attach_scene(scene) == 1
    ours = scene.emitters()[0]
    ref = mi.load_dict({"type": "scene", "s": shape, "l": _directional()}).emitters()[0]
    n = 4096
    it = _ref_points(n)
    it.p *= 20.0  # some points outside the bounding sphere, as for a sensor
    sample = _samples(n, 4)
    ds_a, w_a = ours.sample_direction(it, sample)
    ds_b, w_b = ref.sample_direction(it, sample)
    for field in ("p", "n", "d", "dist", "pdf", "delta", "time"):
        assert np.allclose(_np(getattr(ds_a, field)), _np(getattr(ds_b, field)), rtol=1e-6, atol=1e-6), field
    assert np.allclose(_np(w_a), _np(w_b), rtol=1e-7)
    assert np.allclose(_np(ours.eval_direction(it, ds_a)), _np(ref.eval_direction(it, ds_b)), rtol=1e-7)
    assert np.all(_np(ours.pdf_direction(it, ds_a)) == _np(ref.pdf_direction(it, ds_b)))

    rng = mi.PCG32(n, 9)
    args = (mi.Float(0.0), rng.next_float32(), mi.Point2f(rng.next_float32(), rng.next_float32()),
            mi.Point2f(rng.next_float32(), rng.next_float32()))
    (ray_a, w_a), (ray_b, w_b) = ours.sample_ray(*args), ref.sample_ray(*args)
    assert np.allclose(_np(ray_a.o), _np(ray_b.o), rtol=1e-5, atol=1e-5)
    assert np.allclose(_np(ray_a.d), _np(ray_b.d), rtol=1e-6, atol=1e-6)
    assert np.allclose(_np(w_a), _np(w_b), rtol=1e-5)
    assert ours.m_needs_sample_3 == ref.needs_sample_3()


def test_half_angle_zero_renders_as_directional():
    """A small volpath render: identical images (same seed, same sample consumption)."""
    images = []
    for light in [_directional(), {"type": "cone_light", "half_angle": 0.0, "direction": DIRECTION,
                                   "irradiance": {"type": "rgb", "value": E_RGB}}]:
        scene = mi.load_dict({
            "type": "scene",
            "integrator": {"type": "volpath", "max_depth": 3},
            "sensor": {"type": "perspective", "fov": 40,
                       "to_world": mi.ScalarTransform4f().look_at(origin=[0, -4, 3], target=[0, 0, 0],
                                                                 up=[0, 0, 1]),
                       "film": {"type": "hdrfilm", "width": 16, "height": 16}},
            "ball": {"type": "sphere", "bsdf": {"type": "null"},
                     "interior": {"type": "homogeneous", "sigma_t": 2.0, "albedo": 0.8}},
            "floor": {"type": "rectangle", "to_world": mi.ScalarTransform4f().translate([0, 0, -1]).scale(3)},
            "light": light,
        })
        images.append(np.array(mi.render(scene, spp=16, seed=5)))
    assert images[0].max() > 0
    assert np.allclose(images[0], images[1], rtol=1e-5, atol=1e-6)


def test_to_world_like_directional():
    trafo = mi.ScalarTransform4f().rotate([math.sqrt(0.5), math.sqrt(0.5), 0], 70.0)
    light = mi.load_dict({"type": "cone_light", "half_angle": 0.0, "to_world": trafo})
    ref = mi.load_dict({"type": "directional", "to_world": trafo})
    it = _ref_points(4)
    ds_a, _ = light.sample_direction(it, _samples(4, 0))
    ds_b, _ = ref.sample_direction(it, _samples(4, 0))
    assert np.allclose(_np(ds_a.d), _np(ds_b.d), atol=1e-6)
    expected = np.array(trafo.matrix)[:3, 2]
    assert np.allclose(np.array(light.direction), expected / np.linalg.norm(expected), atol=1e-6)


def test_float_irradiance_and_defaults():
    light = mi.load_dict({"type": "cone_light", "half_angle": 3.0, "irradiance": 2.5})
    assert light.irradiance == (2.5, 2.5, 2.5)
    assert np.allclose(np.array(light.direction), [0, 0, 1])


def test_scene_with_constant_and_cone_light():
    scene = mi.load_dict({"type": "scene", "env": {"type": "constant"}, "sun": _light(5.0),
                          "ball": {"type": "sphere"}})
    emitters = scene.emitters()
    assert len(emitters) == 2
    env = scene.environment()
    assert env is not None and "Constant" in str(env)
    sun = [e for e in emitters if not e.is_environment()]
    assert len(sun) == 1 and sun[0].half_angle_deg == 5.0
    flags = sun[0].flags()
    assert mi.has_flag(flags, mi.EmitterFlags.DeltaDirection) and mi.has_flag(flags, mi.EmitterFlags.Infinite)
    assert mi.has_flag(dr.slice(mi.EmitterPtr(sun[0]).flags(), 0), mi.EmitterFlags.DeltaDirection)

def test_scene_bounds_default_and_attach_scene():
    """Mitsuba does not call set_scene on Python emitters: a large default sphere, then attach_scene."""
    from volcone.plugins.cone_light import DEFAULT_SCENE_RADIUS, attach_scene

    scene = mi.load_dict({"type": "scene", "env": {"type": "constant"}, "sun": _light(5.0),
                          "ball": {"type": "sphere"}})
    sun = [e for e in scene.emitters() if not e.is_environment()][0]
    it = dr.zeros(mi.Interaction3f, 1)
    ds, _ = sun.sample_direction(it, _samples(1, 0))
    assert float(dr.slice(ds.dist)) == pytest.approx(2 * DEFAULT_SCENE_RADIUS, rel=1e-6)
    ray_args = (mi.Float(0.0), mi.Float(0.5), mi.Point2f(0.5, 0.5), mi.Point2f(0.5, 0.5))
    with pytest.raises(RuntimeError, match="attach_scene"):
        sun.sample_ray(*ray_args)
    assert attach_scene(scene) == 1
    # The bounding sphere of the unit sphere's bbox has radius sqrt(3).
    ds, _ = sun.sample_direction(it, _samples(1, 0))
    assert float(dr.slice(ds.dist)) == pytest.approx(2 * math.sqrt(3), rel=1e-3)
    ray, weight = sun.sample_ray(*ray_args)
    assert np.allclose(_np(weight).ravel(), np.array(E_RGB) * math.pi * 3, rtol=1e-3)


def test_attributes_and_traverse():
    light = _light(5.0)
    assert light.half_angle_deg == 5.0
    assert light.irradiance == tuple(E_RGB)
    assert np.allclose(np.array(light.direction), _unit(DIRECTION), atol=1e-7)
    params = mi.traverse(light)
    assert params["half_angle"] == 5.0
    assert np.allclose(np.array(params["direction"]), _unit(DIRECTION), atol=1e-7)
    assert np.allclose(np.array(params["irradiance"]), E_RGB)
    assert "ConeLight" in str(light)
    assert _light(0.0).radiance is None
    si = dr.zeros(mi.SurfaceInteraction3f, 3)
    assert np.all(_np(light.eval(si)) == 0.0)


@pytest.mark.parametrize("bad", [-1.0, 90.0, 95.0, float("nan"), "x"])
def test_invalid_half_angle(bad):
    from volcone.plugins.cone_light import ConeLight

    props = mi.Properties("cone_light")
    props["half_angle"] = bad
    with pytest.raises(ValueError, match=r"half_angle.*\[0, 90\)"):
        ConeLight(props)
    with pytest.raises(RuntimeError, match="half_angle"):
        mi.load_dict({"type": "cone_light", "half_angle": bad})


def test_invalid_direction_and_exclusive_parameters():
    with pytest.raises(RuntimeError, match="direction"):
        mi.load_dict({"type": "cone_light", "half_angle": 1.0, "direction": [0, 0, 0]})
    with pytest.raises(RuntimeError, match="only one of 'direction' and 'to_world'"):
        mi.load_dict({"type": "cone_light", "half_angle": 1.0, "direction": [0, 0, 1],
                      "to_world": mi.ScalarTransform4f()})
    with pytest.raises(RuntimeError, match="'half_angle'.*required"):
        mi.load_dict({"type": "cone_light"})


def test_scalar_variant():
    """sample_direction in scalar_rgb (run apart: one variant per process)."""
    code = textwrap.dedent("""
        import math, drjit as dr, mitsuba as mi, volcone
        mi.set_variant('scalar_rgb'); volcone.register()  # the plugins run in scalar; the CLI asks for JIT
        from volcone.plugins.cone_light import attach_scene
        scene = mi.load_dict({'type': 'scene', 'b': {'type': 'sphere'}, 'l': {'type': 'cone_light',
                              'half_angle': 10.0, 'direction': [0, 0, -1], 'irradiance': 2.0}})
        assert attach_scene(scene) == 1
        l = scene.emitters()[0]
        a = math.radians(10.0)
        it = dr.zeros(mi.Interaction3f)
        ds, w = l.sample_direction(it, mi.Point2f(0.3, 0.8))
        assert ds.d.z >= math.cos(a) - 1e-6 and ds.delta
        assert abs(w[0] - 2.0 * 2 * math.pi * (1 - math.cos(a)) / (math.pi * math.sin(a) ** 2)) < 1e-5
        ray, rw = l.sample_ray(0.0, 0.5, mi.Point2f(0.2, 0.4), mi.Point2f(0.6, 0.1))
        assert ray.d.z <= -math.cos(a) + 1e-6 and abs(rw[0] / (2.0 * math.pi * 3) - 1) < 1e-3
        print('ok')
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and out.stdout.strip().endswith("ok"), out.stderr[-2000:]
