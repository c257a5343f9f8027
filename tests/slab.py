"""A homogeneous slab seen head-on and a dense half-space seen obliquely, with the closed forms of their
single scattering under the AO model (shared by tests)."""
from __future__ import annotations

import math

import numpy as np
from scipy import integrate

HALF_WIDTH = 200.0  # lateral half-size: cones never leave through the sides


def head_on_camera(res=8):
    """A 2-degree perspective camera 400 units above the slab looking down -z, res x res box-filtered pixels."""
    import mitsuba as mi

    return {"type": "perspective", "fov": 2.0,
            "to_world": mi.ScalarTransform4f().look_at(origin=[0, 0, 400], target=[0, 0, 0], up=[0, 1, 0]),
            "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}},
            "sampler": {"type": "independent", "sample_count": 1}}


def slab_dict(sigma_t, thickness, albedo, phase, emitters, sensor=None, half_width=HALF_WIDTH):
    """Scene dict of a homogeneous slab |z| < thickness / 2 (a flattened cube, null BSDF, 2 half_width wide) with
    the given phase dict and emitter dicts ({name: dict}), seen by `sensor` (default: head_on_camera())."""
    import mitsuba as mi

    return {"type": "scene", "sensor": head_on_camera() if sensor is None else sensor,
            "slab": {"type": "cube", "to_world": mi.ScalarTransform4f().scale([half_width, half_width, thickness / 2]),
                     "bsdf": {"type": "null"},
                     "interior": {"type": "homogeneous", "sigma_t": sigma_t, "albedo": albedo, "phase": phase}},
            **emitters}


def load_slab(sigma_t, thickness, albedo, phase, emitters, sensor=None, half_width=HALF_WIDTH):
    """The loaded scene of slab_dict(...)."""
    import mitsuba as mi

    return mi.load_dict(slab_dict(sigma_t, thickness, albedo, phase, emitters, sensor, half_width))


def slab_scene(sigma_t=0.2, thickness=10.0, albedo=0.8, model="ao", half_angle=20.0, sun_half_angle=2.0,
               sun_zenith_deg=0.0, res=8):
    """The slab under the AO model (cone_phase of `half_angle` under a sky of radiance 1) or the shadow model
    (isotropic phase, a cone_light of irradiance 4 pi `sun_zenith_deg` from overhead), seen head-on."""
    if model == "ao":
        phase = {"type": "cone_phase", "half_angle": half_angle}
        emitters = {"sky": {"type": "constant", "radiance": 1.0}}
    elif model == "shadow":
        z = math.radians(sun_zenith_deg)
        phase = {"type": "isotropic"}
        emitters = {"sun": {"type": "cone_light", "direction": [math.sin(z), 0.0, -math.cos(z)],
                            "half_angle": sun_half_angle, "irradiance": 4 * math.pi}}
    else:
        raise ValueError(f"slab_scene: model={model!r}; accepted: 'ao', 'shadow'")
    return load_slab(sigma_t, thickness, albedo, phase, emitters, sensor=head_on_camera(res))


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


def half_space_scene(alpha_deg, half_angle=20.0, sigma_voxel=2.3, n=64, res=8):
    """The lower half of a [-1, 1]^3 grid of n^3 voxels filled with extinction sigma_voxel per voxel, seen at
    alpha_deg from its top face's normal by a narrow camera, under the AO model (cone_phase + sky)."""
    import mitsuba as mi

    T = mi.ScalarTransform4f
    g = np.zeros((n, n, n), np.float32)
    g[: n // 2] = sigma_voxel * n / 2  # per world unit (a voxel is 2 / n)
    a = math.radians(alpha_deg)
    return mi.load_dict({
        "type": "scene",
        "sensor": {"type": "perspective", "fov": 0.05,
                   "to_world": T().look_at(origin=[400 * math.sin(a), 0, 400 * math.cos(a)], target=[0, 0, 0],
                                           up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}},
                   "sampler": {"type": "multijitter", "sample_count": 16}},
        "box": {"type": "cube", "bsdf": {"type": "null"},
                "interior": {"type": "heterogeneous", "albedo": 1.0,
                             "sigma_t": {"type": "gridvolume", "grid": mi.VolumeGrid(g[..., None]),
                                         "to_world": T().translate([-1, -1, -1]) @ T().scale(2)},
                             "phase": {"type": "cone_phase", "half_angle": half_angle}}},
        "sky": {"type": "constant", "radiance": 1.0}})


def box_face_scene(alpha_deg, sigma=2.0, half_angle=20.0, res=8):
    """A grid that fills its whole box [-4, 4]^2 x [-1, 1] with extinction sigma (per world unit; 32 voxels per
    unit), seen at alpha_deg from the normal of its top face, which is the box's own (a CT scan cut by its
    box), by a narrow camera under the AO model (cone_phase + sky). With sigma 2 the box is 16 optical depths
    wide and 4 deep: the half-space of :func:`half_space_ao_closed_form` within 2 %."""
    import mitsuba as mi

    T = mi.ScalarTransform4f
    g = np.full((64, 256, 256), sigma, np.float32)
    a = math.radians(alpha_deg)
    return mi.load_dict({
        "type": "scene",
        "sensor": {"type": "perspective", "fov": 0.02,
                   "to_world": T().look_at(origin=[400 * math.sin(a), 0, 1 + 400 * math.cos(a)],
                                           target=[0, 0, 1], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}},
                   "sampler": {"type": "multijitter", "sample_count": 16}},
        "box": {"type": "cube", "bsdf": {"type": "null"},
                "interior": {"type": "heterogeneous", "albedo": 1.0,
                             "sigma_t": {"type": "gridvolume", "grid": mi.VolumeGrid(g[..., None]),
                                         "to_world": T().translate([-4, -4, -1]) @ T().scale([8, 8, 2])},
                             "phase": {"type": "cone_phase", "half_angle": half_angle}}},
        "sky": {"type": "constant", "radiance": 1.0}})


def half_space_ao_closed_form(alpha_deg, half_angle_deg, n=400):
    """A homogeneous half-space seen at alpha from its normal: <cos a' / (cos a' + cos alpha)> over the
    cosine-weighted cone about the view direction (a' the angle of a cone direction to the normal; 0 below
    the surface), which is albedo int sigma e^{-sigma s} T_cone(s) ds for any sigma (the half-space has no
    length scale)."""
    a, th = math.radians(alpha_deg), math.radians(half_angle_deg)
    t = (np.arange(n) + 0.5) / n * th
    p = (np.arange(2 * n) + 0.5) / (2 * n) * 2 * math.pi
    T, P = np.meshgrid(t, p, indexing="ij")
    w = np.cos(T) * np.sin(T)
    # z (the normal) of the direction at (T, P) about the view direction (sin a, 0, cos a)
    cz = np.cos(T) * math.cos(a) - np.sin(T) * np.cos(P) * math.sin(a)
    f = np.where(cz > 0, cz / np.maximum(cz + math.cos(a), 1e-12), 0.0)
    return float((f * w).sum() / w.sum())
