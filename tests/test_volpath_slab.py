"""volpath with ``cone_phase`` / ``cone_light`` on a homogeneous slab against a quadrature of single scattering.

The slab fills |z| < H/2 (a flattened ``cube`` with a null BSDF, wide enough to count as infinite). An
orthographic camera looks at it along -W_EYE, so every pixel has the same expectation

    L = sigma_s / mu_v * int_0^H exp(-sigma_t u / mu_v) int f(w_eye, w) L_e(w) exp(-sigma_t tau(u, w)) dw du,

with u the depth below the top face, mu_v = W_EYE.z and tau(u, w) the distance from depth u to the slab
boundary along w. The depth integral is done in closed form (`depth_integral`), the direction integral
with scipy.integrate. volpath's estimate is the mean over pixels; its standard error comes from the
pixel-to-pixel spread (box filter, independent sampler: pixels are independent).
"""
import math

import numpy as np
import pytest
from scipy import integrate

import mitsuba as mi

H = 1.0                      # slab thickness
HALF_WIDTH = 100.0           # lateral half extent: horizontal leaks are exp(-100)
SIGMA_T = 1.0
ALBEDO = np.array([0.9, 0.7, 0.5])
E_SUN = np.array([1.0, 2.0, 3.0])
RES, SPP = 32, 1024
REL_TOL = 1e-3               # float32 and finite-slab allowance, on top of 4 standard errors


def _unit(theta_deg, phi_deg):
    t, p = math.radians(theta_deg), math.radians(phi_deg)
    return np.array([math.sin(t) * math.cos(p), math.sin(t) * math.sin(p), math.cos(t)])


W_EYE = _unit(20.0, 0.0)          # toward the camera
SUN_AXIS = _unit(30.0, 15.0)      # toward the sun, 11.8 deg from W_EYE


def _frame(n):
    a = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    s = np.cross(n, a)
    s /= np.linalg.norm(s)
    return s, np.cross(n, s), n


def depth_integral(mu_z):
    """(1/mu_v) int_0^H exp(-sigma_t u / mu_v) exp(-sigma_t tau(u)) du for light arriving along w, w.z = mu_z."""
    mu_v, c = W_EYE[2], SIGMA_T
    if mu_z > 0:  # light enters through the top face: tau = u / mu_z
        k = 1 / mu_v + 1 / mu_z
        return -math.expm1(-c * H * k) / (c * k) / mu_v
    # through the bottom face: tau = (H - u) / |mu_z|
    q = c * (1 / mu_v - 1 / (-mu_z))
    if abs(q * H) < 1e-9:
        return H * math.exp(-c * H / mu_v) / mu_v
    return (math.exp(-c * H / (-mu_z)) - math.exp(-c * H / mu_v)) / q / mu_v


def cone_integral(axis, half_angle_deg, weight):
    """int over the cone about ``axis`` of weight(w, theta) * depth_integral(w.z) dw."""
    s, t, n = _frame(axis)

    def integrand(phi, theta):
        w = math.sin(theta) * (math.cos(phi) * s + math.sin(phi) * t) + math.cos(theta) * n
        return weight(w, theta) * depth_integral(w[2]) * math.sin(theta)

    value, _ = integrate.dblquad(integrand, 0, math.radians(half_angle_deg), 0, 2 * math.pi,
                                 epsabs=1e-11, epsrel=1e-9)
    return value


def ref_cone_phase_constant(alpha_deg):
    """cone_phase about W_EYE, unit constant environment (per unit sigma_s)."""
    norm = 1 / (math.pi * math.sin(math.radians(alpha_deg)) ** 2)
    return cone_integral(W_EYE, alpha_deg, lambda w, theta: math.cos(theta) * norm)


def ref_cone_phase_sun(alpha_deg, beta_deg):
    """cone_phase about W_EYE, unit-irradiance sun of radius beta about SUN_AXIS."""
    cos_a, norm = math.cos(math.radians(alpha_deg)), 1 / (math.pi * math.sin(math.radians(alpha_deg)) ** 2)
    radiance = 1 / (math.pi * math.sin(math.radians(beta_deg)) ** 2)

    def weight(w, theta):
        c = float(np.dot(w, W_EYE))
        return radiance * c * norm if c > cos_a else 0.0

    return cone_integral(SUN_AXIS, beta_deg, weight)


def ref_isotropic_sun(beta_deg):
    radiance = 1 / (math.pi * math.sin(math.radians(beta_deg)) ** 2)
    return cone_integral(SUN_AXIS, beta_deg, lambda w, theta: radiance / (4 * math.pi))


def ref_isotropic_constant():
    """Azimuthally symmetric: (2 pi / 4 pi) int_{-1}^{1} depth_integral(mu) dmu, split at the horizon."""
    up = integrate.quad(depth_integral, 0, 1, epsabs=1e-12)[0]
    down = integrate.quad(depth_integral, -1, 0, epsabs=1e-12)[0]
    return 0.5 * (up + down)


def _scene(phase, emitters):
    from slab import slab_dict

    camera = {"type": "orthographic",
              "to_world": mi.ScalarTransform4f().look_at(origin=(5 * W_EYE).tolist(), target=[0, 0, 0], up=[0, 1, 0]),
              "film": {"type": "hdrfilm", "width": RES, "height": RES, "rfilter": {"type": "box"},
                       "pixel_format": "rgb"},
              "sampler": {"type": "independent"}}
    d = slab_dict(SIGMA_T, H, {"type": "rgb", "value": ALBEDO.tolist()}, phase, emitters, sensor=camera,
                  half_width=HALF_WIDTH)
    return mi.load_dict({**d, "integrator": {"type": "volpath", "max_depth": 2, "hide_emitters": True}})


def _sun(beta_deg):
    return {"type": "cone_light", "half_angle": beta_deg, "direction": (-SUN_AXIS).tolist(),
            "irradiance": {"type": "rgb", "value": E_SUN.tolist()}}


def _check(scene, expected, seed):
    img = np.array(mi.render(scene, spp=SPP, seed=seed), dtype=np.float64).reshape(-1, 3)
    mean = img.mean(0)
    se = img.std(0, ddof=1) / math.sqrt(img.shape[0])
    assert np.all(se < 0.01 * expected), "Monte Carlo error too large for a meaningful test"
    err = np.abs(mean - expected)
    assert np.all(err <= 4 * se + REL_TOL * expected), (
        f"volpath {mean} vs quadrature {expected}: |diff| {err} > 4 se {4 * se} + tol")


def test_reference_sanity():
    """The quadrature on known limits: thin-slab single scattering and a 2-pi check of the isotropic case."""
    # Isotropic phase, unit sky: (1/2) int_{-1}^{1} depth_integral d mu, against a midpoint rule in mu.
    n = 4000
    mu = -1 + (np.arange(n) + 0.5) * 2 / n
    brute = 0.5 * sum(depth_integral(m) for m in mu) * 2 / n
    assert ref_isotropic_constant() == pytest.approx(brute, rel=1e-4)
    # A cone of 0.01 deg about W_EYE: light from one direction, L = int exp(-2 sigma_t u / mu_v) du / mu_v.
    mu_v = W_EYE[2]
    point = -math.expm1(-2 * SIGMA_T * H / mu_v) / (2 * SIGMA_T)
    assert ref_cone_phase_constant(0.01) == pytest.approx(point, rel=1e-5)


@pytest.mark.slow
def test_constant_env_with_cone_phase():
    """(a) constant sky, cone_phase: light only from the 30 deg cone about the direction to the eye."""
    alpha = 30.0
    scene = _scene({"type": "cone_phase", "half_angle": alpha}, {"sky": {"type": "constant"}})
    _check(scene, ALBEDO * SIGMA_T * ref_cone_phase_constant(alpha), seed=1)


@pytest.mark.slow
@pytest.mark.parametrize("beta", [5.0, 40.0])
def test_cone_light_with_isotropic_phase(beta):
    """(b) a sun alone, isotropic phase: emitter sampling only, with MIS weight 1 thanks to ds.delta.

    The 40 deg sun makes the delta handling visible: without ds.delta, volpath would weigh these samples
    by pdf_sun^2 / (pdf_sun^2 + pdf_phase^2) = 0.986 while phase-sampled rays never hit the sun.
    """
    scene = _scene({"type": "isotropic"}, {"sun": _sun(beta)})
    _check(scene, ALBEDO * SIGMA_T * E_SUN * ref_isotropic_sun(beta), seed=2)


@pytest.mark.slow
def test_both_emitters_with_blendphase():
    """(c) constant sky + 5 deg sun (inside the phase cone), blend of cone_phase (0.6) and isotropic (0.4).

    Exercises emitter selection (two emitters, pmf 1/2), MIS between phase and environment sampling, and
    the delta handling of the sun, all at once. The scene bounds are given with attach_scene here.
    """
    from volcone.plugins.cone_light import attach_scene

    alpha, beta, w = 30.0, 5.0, 0.4
    phase = {"type": "blendphase", "weight": w,
             "phase_0": {"type": "cone_phase", "half_angle": alpha}, "phase_1": {"type": "isotropic"}}
    scene = _scene(phase, {"sky": {"type": "constant"}, "sun": _sun(beta)})
    assert scene.environment() is not None and len(scene.emitters()) == 2
    assert attach_scene(scene) == 1
    expected = ALBEDO * SIGMA_T * (
        (1 - w) * (ref_cone_phase_constant(alpha) + E_SUN * ref_cone_phase_sun(alpha, beta))
        + w * (ref_isotropic_constant() + E_SUN * ref_isotropic_sun(beta)))
    _check(scene, expected, seed=3)


@pytest.mark.slow
def test_scalar_variant_blendphase():
    """Case (c) in scalar_rgb at a small size (run apart: one variant per process)."""
    import os
    import subprocess
    import sys
    import textwrap

    code = textwrap.dedent("""
        import mitsuba as mi, volcone; mi.set_variant('scalar_rgb'); volcone.register()
        import test_volpath_slab as T
        T.RES, T.SPP = 16, 256
        alpha, beta, w = 30.0, 5.0, 0.4
        phase = {'type': 'blendphase', 'weight': w, 'phase_0': {'type': 'cone_phase', 'half_angle': alpha},
                 'phase_1': {'type': 'isotropic'}}
        scene = T._scene(phase, {'sky': {'type': 'constant'}, 'sun': T._sun(beta)})
        expected = T.ALBEDO * T.SIGMA_T * (
            (1 - w) * (T.ref_cone_phase_constant(alpha) + T.E_SUN * T.ref_cone_phase_sun(alpha, beta))
            + w * (T.ref_isotropic_constant() + T.E_SUN * T.ref_isotropic_sun(beta)))
        T._check(scene, expected, seed=4)
        print('ok')
    """)
    # `python -c` imports from its working directory: this module, as `test_volpath_slab`
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                         cwd=os.path.dirname(os.path.abspath(__file__)))
    assert out.returncode == 0 and out.stdout.strip().endswith("ok"), out.stderr[-3000:]
