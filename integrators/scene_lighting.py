"""What a scene asks of a cone integrator: its medium grid and box, its ambient lobes and its suns.

Read once per scene on the host (numpy), so that the integrator's kernel only sees plain arrays and
Python floats. Everything that cannot be represented is refused with an error that names the plugin.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import numpy as np


class UnsupportedSceneError(ValueError):
    """The scene holds something a cone integrator cannot approximate faithfully."""


@dataclass
class MediumGrid:
    """Extinction of the scene's one medium on a voxel grid covering ``box`` (world units)."""

    sigma_t: np.ndarray  # (z, y, x) float32, per world unit, the medium's `scale` applied
    box_min: tuple
    box_max: tuple
    medium: object  # the mi.Medium, for its own lookups in the kernel
    shape_id: str = ""

    @property
    def dims_xyz(self):
        z, y, x = self.sigma_t.shape
        return (x, y, z)

    @property
    def spacing_xyz(self):
        return tuple((b - a) / n for a, b, n in zip(self.box_min, self.box_max, self.dims_xyz))

    @property
    def diagonal(self) -> float:
        return float(np.linalg.norm(np.subtract(self.box_max, self.box_min)))

    @functools.cached_property
    def key(self) -> str:
        """Content key of the extinction and its box, hashed once per reading of the scene (a 256^3 grid
        takes 0.1 s): every precomputation on the grid derives its key from this one."""
        from .keys import content_key

        return content_key(self.sigma_t, self.box_min, self.box_max)


@dataclass
class PointLight:
    """A light at a point (Mitsuba's ``point`` or ``spot``): its own ``sample_direction`` gives, at a shading
    point, the direction toward it, its distance and the radiance arriving unoccluded (intensity x a spot's
    falloff / r^2); its shadow cone is as thin as a directional light's and ends at the light."""

    emitter: object
    name: str = ""


@dataclass
class Sun:
    """A distant light: direction *toward* the light, half-angle (deg), and radiance x solid angle (RGB)."""

    to_light: tuple
    half_angle_deg: float
    power: tuple  # integral of radiance over the light's solid angle (= irradiance for a delta light)
    name: str = ""


@dataclass
class EnvSky:
    """An environment map with its suns taken out (:func:`.env_suns.split_suns`): the rest of its radiance on
    the prefilter's source grid (h, w, 3), which the ambient cones see, and the suns, lit by shadow cones."""

    residual: np.ndarray
    suns: list


@dataclass
class AmbientLobes:
    """The phase function's response to an environment emitter, split into cones about ``wi``.

    ``cone_weight``: the mass of the ``cone_phase`` lobe (half-angle ``cone_half_angle_deg``), traced as the
    paper's directional-occlusion cone. ``sphere_dirs`` / ``sphere_weights``: the rest of the phase
    function's mass (isotropic, hg, ...) in a set of cones covering the sphere, in the local frame of wi
    (z = toward the eye), each with the lobe's integral over its cell.
    """

    cone_weight: float = 0.0
    cone_half_angle_deg: float = 0.0
    sphere_dirs: list = field(default_factory=list)
    sphere_weights: list = field(default_factory=list)
    sphere_half_angle_deg: float = 0.0
    #: whether the sphere cones' part of the phase function is the same in every direction (isotropic)
    sphere_uniform: bool = False


#: lights at a point: their emitter's ``sample_direction`` gives the direction, the distance and the unoccluded
#: radiance (intensity, a spot's falloff, 1 / r^2) at a shading point
POSITIONAL_EMITTERS = ("point", "spot")
SUPPORTED_EMITTERS = ("constant", "envmap", "directional", "cone_light") + POSITIONAL_EMITTERS
#: the plugins that render opaque surfaces beside the medium (every other one refuses them by name)
RENDERS_SURFACES = ("gaussian_cone",)
#: the plugins that trace cones toward lights at a point (the others refuse them by name)
LIGHTS_AT_POINTS = ("gaussian_cone",)


def _plugin_name(obj) -> str:
    n = type(obj).__name__
    if n in ("Emitter", "PhaseFunction") and hasattr(obj, "class_name"):
        n = obj.class_name()
    return {"ConstantBackgroundEmitter": "constant", "EnvironmentMapEmitter": "envmap", "PointLight": "point",
            "SpotLight": "spot", "AreaLight": "area",
            "DirectionalEmitter": "directional", "ConeLight": "cone_light"}.get(n, n)


def find_medium(scene, plugin: str = "volcone"):
    """The one shape with an interior medium: (shape, medium). Refuses zero or several."""
    found = [(s, s.interior_medium()) for s in scene.shapes() if s.interior_medium() is not None]
    if not found:
        raise UnsupportedSceneError(f"{plugin}: the scene has no shape with an interior medium; "
                                    "put the volume as the `interior` medium of a `cube` with a `null` BSDF")
    if len(found) > 1:
        ids = ", ".join(s.id() or s.class_name() for s, _ in found)
        raise UnsupportedSceneError(f"{plugin}: the scene has {len(found)} shapes with media ({ids}); "
                                    "exactly one is supported")
    shape, medium = found[0]
    if shape.class_name() not in ("Cube",):
        raise UnsupportedSceneError(f"{plugin}: the medium's shape {shape.id()!r} is a {shape.class_name()}; "
                                    "only a `cube` (the medium's box) is supported")
    if shape.bsdf() is not None and shape.bsdf().class_name() not in ("NullBSDF", "Null"):
        raise UnsupportedSceneError(f"{plugin}: the medium's shape {shape.id()!r} has BSDF "
                                    f"{shape.bsdf().class_name()}; only `null` is supported")
    # nothing is dropped silently: a floor or any other surface would be missing from the image; the plugins
    # of RENDERS_SURFACES check the surfaces themselves (integrators/surfaces.py)
    others = [s for s in scene.shapes() if s.interior_medium() is None]
    if others and plugin not in RENDERS_SURFACES:
        names = ", ".join(f"{s.id() or '(unnamed)'!r} ({s.class_name()})" for s in others[:4])
        raise UnsupportedSceneError(f"{plugin}: the scene has {len(others)} shape(s) besides the medium's box: "
                                    f"{names}; {plugin} does not render surfaces: the scene may hold only "
                                    "the medium's `cube` (null BSDF, interior medium); render surfaces with "
                                    f"{' or '.join(RENDERS_SURFACES)} or `volpath`")
    return shape, medium


def medium_grid(scene, plugin: str = "volcone") -> MediumGrid:
    """Extract the extinction grid (times `scale`) and the box of the scene's medium."""
    import mitsuba as mi

    shape, medium = find_medium(scene, plugin)
    if medium.has_spectral_extinction():
        params = mi.traverse(medium)
        if "sigma_t.data" in params and params["sigma_t.data"].shape[-1] != 1:
            raise UnsupportedSceneError(f"{plugin}: the medium's sigma_t has several channels "
                                        "(spectral extinction); only a 1-channel extinction grid is supported")
    params = mi.traverse(medium)
    scale = float(params["scale"]) if "scale" in params else 1.0
    bbox = shape.bbox()
    bmin, bmax = tuple(float(x) for x in bbox.min), tuple(float(x) for x in bbox.max)
    if "sigma_t.data" in params:
        data = np.array(params["sigma_t.data"], dtype=np.float32)
        data = data.reshape(data.shape[:3]) * np.float32(scale)
    elif "sigma_t.value.value" in params:
        v = float(np.array(params["sigma_t.value.value"]).ravel()[0]) * scale
        ext = np.subtract(bmax, bmin)
        n = np.clip(np.round(ext / ext.max() * 16), 2, 16).astype(int)
        data = np.full((n[2], n[1], n[0]), v, np.float32)
    else:
        raise UnsupportedSceneError(f"{plugin}: medium {medium.class_name()} has no `sigma_t` grid or "
                                    "constant; supported media: heterogeneous (gridvolume), homogeneous")
    if data.size and float(data.max()) > 1e35:
        bad = np.unravel_index(int(np.argmax(data)), data.shape)
        raise UnsupportedSceneError(f"{plugin}: the medium's sigma_t reaches {float(data.max()):.3g} at voxel "
                                    f"(x, y, z) = {tuple(int(i) for i in bad[::-1])}; accepted: up to 1e35 per "
                                    "world unit (float32 cannot divide such values)")
    if not np.all(np.isfinite(data)) or data.min() < 0:
        bad = np.argwhere(~np.isfinite(data) | (data < 0))[0]
        raise UnsupportedSceneError(f"{plugin}: the medium's sigma_t has a non-finite or negative value "
                                    f"{data[tuple(bad)]} at voxel (x, y, z) = {tuple(int(i) for i in bad[::-1])}")
    return MediumGrid(sigma_t=data, box_min=bmin, box_max=bmax, medium=medium, shape_id=shape.id())


def grid_token(scene, plugin: str = "volcone"):
    """(token, pins): a string that changes whenever :func:`medium_grid` would read another grid (the
    medium, the Dr.Jit variable holding its extinction, its scale, its box), and the objects it names, to
    be held alive with it so that their ids and variable indices cannot be reused; None for a medium
    without an extinction grid (nothing costly to read). Dr.Jit variables are immutable: an update of the
    grid through ``mi.traverse`` makes a new variable, and so a new token."""
    import mitsuba as mi

    shape, medium = find_medium(scene, plugin)
    params = mi.traverse(medium)
    if "sigma_t.data" not in params:
        return None
    data = params["sigma_t.data"]
    scale = float(params["scale"]) if "scale" in params else 1.0
    bbox = shape.bbox()
    token = f"{id(medium)}/{data.array.index}/{scale!r}/{list(bbox.min)!r}/{list(bbox.max)!r}"
    return token, (medium, data)


def check_grid_alignment(grid: MediumGrid, n_probe: int = 64, seed: int = 1, plugin: str = "volcone") -> None:
    """The grid must map onto the shape's box; probe the medium's own lookups at voxel centres."""
    import drjit as dr
    import mitsuba as mi

    data = grid.sigma_t
    if data.size < 8 or grid.medium.is_homogeneous():
        return
    rng = np.random.default_rng(seed)
    z, y, x = data.shape
    idx = np.stack([rng.integers(0, n, n_probe) for n in (x, y, z)], 1)
    sp = np.array(grid.spacing_xyz)
    pts = np.array(grid.box_min) + (idx + 0.5) * sp
    mei = dr.zeros(mi.MediumInteraction3f, n_probe)
    mei.p = mi.Point3f(pts[:, 0], pts[:, 1], pts[:, 2])
    mei.t = mi.Float(0.0)
    _, _, sig = grid.medium.get_scattering_coefficients(mei)
    got = np.array(sig)[0] if np.array(sig).ndim == 2 else np.array(sig)
    want = data[idx[:, 2], idx[:, 1], idx[:, 0]]
    # float32 probe positions far from the origin land a little off the voxel centres: allow for that
    tol = 0.05 * max(1e-6, float(data.max()))
    if np.max(np.abs(got - want)) > tol:
        raise UnsupportedSceneError(
            f"{plugin}: the medium's sigma_t grid does not map onto its shape's bounding box "
            f"{grid.box_min}..{grid.box_max} (probe mismatch {np.max(np.abs(got - want)):.3g}); give the "
            "gridvolume a `to_world` that maps the unit cube onto the shape's box, axis-aligned (the Gaussian "
            "pyramid is built along the world axes: a rotated or sheared grid is not supported; resample it "
            "onto an axis-aligned one, or rotate the camera and lights instead)")


# ---------------------------------------------------------------- phase functions


def _phase_profile(phase, n: int = 2048, plugin: str = "volcone"):
    """p(theta) of a rotationally symmetric phase function about wi, theta in [0, pi] (midpoints)."""
    import drjit as dr
    import mitsuba as mi

    theta = (np.arange(n) + 0.5) * (math.pi / n)
    ctx = mi.PhaseFunctionContext(None)
    mei = dr.zeros(mi.MediumInteraction3f, n)
    mei.wi = mi.Vector3f(0, 0, 1)
    mei.sh_frame = mi.Frame3f(mei.wi)
    vals = []
    for az in (0.0, 2.1):
        wo = mi.Vector3f(np.sin(theta) * math.cos(az), np.sin(theta) * math.sin(az), np.cos(theta))
        v = np.array(phase.eval_pdf(ctx, mei, wo)[0])
        v = v[0] if v.ndim == 2 else v
        vals.append(np.broadcast_to(v, theta.shape).astype(float))  # isotropic returns one literal value
    if np.max(np.abs(vals[0] - vals[1])) > 1e-4 * max(1e-6, np.max(vals[0])):
        raise UnsupportedSceneError(f"{plugin}: phase function {phase.class_name()} is not rotationally "
                                    "symmetric about the incident direction; supported: cone_phase, isotropic, "
                                    "hg, rayleigh and blendphase of these")
    return theta, vals[0]


def cone_lobes_in(medium) -> list[float]:
    """Half-angles (deg) of the ``cone_phase`` lobes inside the medium's phase function."""
    import mitsuba as mi

    params = mi.traverse(medium)
    return [float(params[k]) for k in params.keys() if k.split(".")[-1] == "half_angle"]


def fibonacci_directions(n: int) -> np.ndarray:
    """n nearly uniform unit vectors (z-up local frame); the first is closest to +z."""
    i = np.arange(n) + 0.5
    z = 1 - 2 * i / n
    phi = math.pi * (1 + 5 ** 0.5) * i
    r = np.sqrt(np.maximum(0, 1 - z * z))
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], 1)


def ambient_lobes(medium, sphere_cones: int = 8, n_mc: int = 1 << 18, plugin: str = "volcone") -> AmbientLobes:
    """Decompose the medium's phase function into the paper's AO cone and a sphere covering."""
    phase = medium.phase_function()
    theta, p = _phase_profile(phase, plugin=plugin)
    cones = cone_lobes_in(medium)
    if len(cones) > 1:
        raise UnsupportedSceneError(f"{plugin}: the phase function holds {len(cones)} cone_phase lobes; "
                                    "at most one is supported")
    lobes = AmbientLobes()
    resid = p.copy()
    if cones:
        th = math.radians(cones[0])
        eps = 0.02 * th  # float32 directions resolve this even for cones of a fraction of a degree
        mei_p = _phase_profile_at(phase, [th - eps, th + eps])
        jump = mei_p[0] - mei_p[1]
        w = jump * math.pi * math.sin(th) ** 2 / math.cos(th - eps)
        lobes.cone_weight = float(np.clip(w, 0.0, 1.0))
        lobes.cone_half_angle_deg = cones[0]
        lobe = np.where(theta < th, np.cos(theta) / (math.pi * math.sin(th) ** 2), 0.0)
        resid = np.maximum(p - lobes.cone_weight * lobe, 0.0)
    dtheta = math.pi / len(theta)
    mass = float(np.sum(resid * np.sin(theta)) * 2 * math.pi * dtheta)
    if mass > 1e-4:
        dirs = fibonacci_directions(sphere_cones)
        rng = np.random.default_rng(7)
        v = rng.normal(size=(n_mc, 3))
        v /= np.linalg.norm(v, axis=1, keepdims=True)
        cell = np.argmax(v @ dirs.T, axis=1)
        pv = np.interp(np.arccos(np.clip(v[:, 2], -1, 1)), theta, resid)
        w = np.bincount(cell, weights=pv, minlength=sphere_cones) * (4 * math.pi / n_mc)
        if not w.sum() > 0:  # a residue too thin for the Monte Carlo directions (a cone_phase lobe of 0.05
            return lobes     # degrees): no sphere of cones, whose weights would all be 0
        w *= mass / w.sum()
        # each cone along its cell's phase-weighted mean direction: where the cell's light comes from (for an
        # isotropic lobe the cell's centroid; for hg pulled toward the lobe's peak)
        mean = np.stack([np.bincount(cell, weights=pv * v[:, c], minlength=sphere_cones) for c in range(3)], 1)
        norm = np.linalg.norm(mean, axis=1, keepdims=True)
        dirs = np.where(norm > 1e-9, mean / np.maximum(norm, 1e-30), dirs)
        lobes.sphere_dirs = [tuple(float(c) for c in d) for d in dirs]
        lobes.sphere_weights = [float(x) for x in w]
        lobes.sphere_half_angle_deg = math.degrees(math.acos(1 - 2 / sphere_cones))
        lobes.sphere_uniform = bool(np.ptp(resid) <= 1e-3 * np.max(resid))
    return lobes


def _phase_profile_at(phase, thetas):
    import drjit as dr
    import mitsuba as mi

    thetas = np.asarray(thetas, float)
    ctx = mi.PhaseFunctionContext(None)
    mei = dr.zeros(mi.MediumInteraction3f, len(thetas))
    mei.wi = mi.Vector3f(0, 0, 1)
    mei.sh_frame = mi.Frame3f(mei.wi)
    wo = mi.Vector3f(np.sin(thetas), 0 * thetas, np.cos(thetas))
    v = np.array(phase.eval_pdf(ctx, mei, wo)[0])
    v = v[0] if v.ndim == 2 else v
    return np.broadcast_to(v, thetas.shape).astype(float)


# ---------------------------------------------------------------- emitters


def _rgb(params, key, default=1.0):
    if key not in params:
        return (default,) * 3
    v = np.array(params[key], dtype=float).ravel()
    return tuple(float(x) for x in (v if v.size == 3 else np.repeat(v[:1], 3)))


def scene_lights(scene, plugin: str = "volcone"):
    """(environment emitter or None, [Sun, ...], [PointLight, ...]). Unsupported emitters are refused by name,
    and lights at a point by the plugins not in :data:`LIGHTS_AT_POINTS`."""
    import mitsuba as mi

    env, suns, lights = None, [], []
    for e in scene.emitters():
        kind = _plugin_name(e)
        if kind in ("constant", "envmap"):
            env = e
        elif kind == "directional":
            params = mi.traverse(e)
            m = np.array(params["to_world"].matrix, dtype=float).reshape(4, 4)
            d = m[:3, :3] @ np.array([0.0, 0.0, 1.0])
            d /= np.linalg.norm(d)
            suns.append(Sun(to_light=tuple(float(x) for x in -d), half_angle_deg=0.0, power=_rgb(params, "irradiance.value"),
                            name=e.id() or "directional"))
        elif kind == "cone_light":
            d = np.array([float(x) for x in e.direction], float)
            d /= np.linalg.norm(d)
            th = math.radians(float(e.half_angle_deg))
            irr = np.array(e.irradiance, float).ravel()
            irr = np.repeat(irr[:1], 3) if irr.size == 1 else irr
            # radiance L = E / (pi sin^2); power = L * solid angle = E * 2 (1 - cos) / sin^2
            factor = 1.0 if th == 0 else 2 * (1 - math.cos(th)) / math.sin(th) ** 2
            suns.append(Sun(to_light=tuple(float(x) for x in -d), half_angle_deg=float(e.half_angle_deg),
                            power=tuple(float(x) * factor for x in irr), name=e.id() or "cone_light"))
        elif kind in POSITIONAL_EMITTERS and plugin in LIGHTS_AT_POINTS:
            lights.append(PointLight(emitter=e, name=e.id() or kind))
        else:
            ok = [k for k in SUPPORTED_EMITTERS if plugin in LIGHTS_AT_POINTS or k not in POSITIONAL_EMITTERS]
            more = (f" (lights at a point: {' or '.join(LIGHTS_AT_POINTS)})" if kind in POSITIONAL_EMITTERS else "")
            raise UnsupportedSceneError(f"{plugin}: emitter plugin {kind!r} ({e.id()}) is not supported; "
                                        f"supported: {', '.join(ok)}{more}")
    return env, suns, lights
