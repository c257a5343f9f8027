"""A homogeneous slab seen head-on, and the closed form of its single scattering (shared by tests)."""
from __future__ import annotations

import math

import numpy as np
from scipy import integrate

HALF_WIDTH = 200.0  # lateral half-size: cones never leave through the sides


def slab_scene(sigma_t=0.2, thickness=10.0, albedo=0.8, model="ao", half_angle=20.0, sun_half_angle=2.0,
               sun_zenith_deg=0.0, res=8, integrator=None):
    import mitsuba as mi

    T = mi.ScalarTransform4f
    phase = {"ao": {"type": "cone_phase", "half_angle": half_angle}, "shadow": {"type": "isotropic"}}[model]
    d = {
        "type": "scene",
        "sensor": {"type": "perspective", "fov": 2.0,
                   "to_world": T().look_at(origin=[0, 0, 400], target=[0, 0, 0], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent", "sample_count": 1}},
        "slab": {"type": "cube", "to_world": T().scale([HALF_WIDTH, HALF_WIDTH, thickness / 2]),
                 "bsdf": {"type": "null"},
                 "interior": {"type": "homogeneous", "sigma_t": sigma_t, "albedo": albedo, "phase": phase}},
    }
    if model == "ao":
        d["sky"] = {"type": "constant", "radiance": 1.0}
    else:
        z = math.radians(sun_zenith_deg)
        d["sun"] = {"type": "cone_light", "direction": [math.sin(z), 0.0, -math.cos(z)],
                    "half_angle": sun_half_angle, "irradiance": 4 * math.pi}
    if integrator is not None:
        d["integrator"] = integrator
    return mi.load_dict(d)


def slab_ao_closed_form(sigma_t, thickness, albedo, half_angle_deg):
    """albedo * int_0^d sigma e^{-sigma s} <e^{-sigma s / cos th}>_cos ds, the cone_phase lobe toward the eye."""
    th = math.radians(half_angle_deg)
    norm = math.sin(th) ** 2 / 2  # int_0^th cos sin

    def ao(s):
        return integrate.quad(lambda t: math.exp(-sigma_t * s / math.cos(t)) * math.cos(t) * math.sin(t),
                              0, th)[0] / norm

    return albedo * integrate.quad(lambda s: sigma_t * math.exp(-sigma_t * s) * ao(s), 0, thickness)[0]


def slab_shadow_closed_form(sigma_t, thickness, albedo):
    """Sun overhead (small cone, irradiance 4 pi), isotropic phase: albedo * int sigma e^{-2 sigma s} ds."""
    return albedo * (1 - math.exp(-2 * sigma_t * thickness)) / 2


def centre_value(img) -> float:
    a = np.asarray(img, np.float64)[..., :3]
    return float(a.mean())
