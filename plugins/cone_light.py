"""``cone_light``: a distant light of finite angular radius (a sun), a soft-shadow version of ``directional``."""
from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi

#: Accepted range of ``half_angle`` in degrees: 0 included (a ``directional`` light), 90 excluded.
HALF_ANGLE_RANGE_DEG = (0.0, 90.0)

#: Radius (scene units) of the sphere, centred on the origin, assumed to hold the scene until
#: :func:`attach_scene` gives the real one. Mitsuba 3.9 does not forward ``Emitter.set_scene`` to Python
#: emitters, so this is what ``sample_direction`` uses after a plain ``mi.load_dict``. It only has to be
#: larger than the scene: shadow rays stop at 2 x this distance. At 1e5 the float32 rounding of the far
#: point costs about 1e-7 rad of direction.
DEFAULT_SCENE_RADIUS = 1.0e5


def attach_scene(scene) -> int:
    """Give every ``cone_light`` of ``scene`` the scene's bounding sphere (what ``set_scene`` does in C++).

    Mitsuba 3.9's Python trampoline does not forward ``set_scene`` to Python emitters, so call this once
    after loading a scene. ``sample_direction`` is correct without it (see
    :data:`DEFAULT_SCENE_RADIUS`); ``sample_ray`` (light tracing) needs it. Returns how many lights
    were updated.
    """
    count = 0
    for emitter in scene.emitters():
        if getattr(emitter, "is_cone_light", False):
            emitter.set_scene(scene)
            count += 1
    return count


def check_half_angle_deg(value, where: str = "cone_light") -> float:
    """Return ``value`` as a float if ``0 <= value < 90`` (degrees), else raise ValueError naming the parameter."""
    try:
        angle = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{where}: parameter 'half_angle' must be a number of degrees in [0, 90), "
                         f"got {value!r}") from None
    lo, hi = HALF_ANGLE_RANGE_DEG
    if not lo <= angle < hi:  # also rejects NaN
        raise ValueError(f"{where}: parameter 'half_angle' = {angle!r} deg is outside the accepted range "
                         f"[0, 90) deg (0 gives a directional light)")
    return angle


def cone_solid_angle_sr(half_angle_rad: float) -> float:
    """Solid angle of a cone of the given half-angle, 2 pi (1 - cos), in sr."""
    return 2.0 * math.pi * (1.0 - math.cos(half_angle_rad))


def cone_projected_solid_angle_sr(half_angle_rad: float) -> float:
    """Cosine-weighted solid angle pi sin^2 of a cone seen face-on, in sr: irradiance per unit radiance."""
    return math.pi * math.sin(half_angle_rad) ** 2


def _unit_vector(v, where: str) -> tuple[float, float, float]:
    x, y, z = (float(c) for c in v)
    n = math.sqrt(x * x + y * y + z * z)
    if not (n > 0.0 and math.isfinite(n)):
        raise ValueError(f"{where}: the light direction must be a finite nonzero 3-vector, got {(x, y, z)}")
    return (x / n, y / n, z / n)


def _coordinate_system_s(n) -> tuple[float, float, float]:
    """First tangent of Mitsuba's coordinate_system(n) (Duff et al. 2017), in Python floats."""
    x, y, z = n
    sign = math.copysign(1.0, z)
    a = -1.0 / (sign + z)
    b = x * y * a
    return (x * x * a * sign + 1.0, b * sign, -x * sign)


def _scalar_rgb(color) -> tuple[float, float, float]:
    """A Color3f (scalar, or a JIT array of width 1) as three Python floats."""
    out = []
    for i in range(3):
        c = color[i]
        out.append(float(c[0]) if dr.is_jit_v(c) else float(c))
    return tuple(out)


class ConeLight(mi.Emitter):
    r"""
    .. _emitter-cone_light:

    Distant cone light (:monosp:`cone_light`)
    -----------------------------------------

    .. pluginparameters::

     * - direction
       - |vector|
       - Direction in which the light travels, in world coordinates (as for :ref:`directional
         <emitter-directional>`). Exclusive with ``to_world``. (Default: (0, 0, 1))
       - |exposed| (read-only, world space)

     * - to_world
       - |transform|
       - Alternative to ``direction``: the light travels along the transformed +Z axis.

     * - half_angle
       - |float|
       - Angular radius of the light in degrees, in [0, 90). 0 gives exactly ``directional``.
         Required.
       - |exposed| (read-only)

     * - irradiance
       - |spectrum| or |float|
       - Irradiance :math:`E` received by a plane that faces the light, in W/m^2 (RGB in RGB variants).
         (Default: 1)
       - |exposed| (read-only)

    A distant source (a sun) of angular radius :math:`\alpha` = ``half_angle``: light arrives from every
    direction of the cone of half-angle :math:`\alpha` around :math:`-`\ ``direction``, with the uniform
    radiance

    .. math::

        L = \frac{E}{\pi \sin^2\alpha},

    so that a plane facing the light receives :math:`\int_\text{cone} L \cos\theta\, d\omega = E`.
    The total solid angle of the cone is :math:`\Omega = 2\pi(1 - \cos\alpha)`, slightly more than
    :math:`\pi\sin^2\alpha`: a point that weighs all directions equally (an isotropic phase function)
    receives :math:`L\,\Omega = 2E / (1 + \cos\alpha)`.

    ``sample_direction`` draws a direction uniformly in solid angle inside the cone and returns the
    weight :math:`L\,\Omega` (the scene multiplies it by its own emitter-selection factor); the returned
    ``ds.pdf`` is :math:`1/\Omega` (1 when :math:`\alpha = 0`, like ``directional``).

    **Delta caveat.** The emitter is flagged ``DeltaDirection | Infinite`` like ``directional`` and
    ``sample_direction`` sets ``ds.delta = True``. This is what lets it share a scene with an
    environment emitter (e.g. ``constant``: Mitsuba allows only one emitter that is ``Infinite`` and not
    ``Delta``). The consequence is the same as for ``directional``: camera rays and BSDF/phase-sampled
    rays never hit it (``eval`` returns 0, ``pdf_direction`` returns 0), it is reached only by emitter
    sampling (next-event estimation), and integrators such as ``volpath`` give that estimate the MIS
    weight 1. The estimate stays unbiased because every cone direction is reachable by emitter sampling;
    it is invisible to ``hide_emitters = false`` camera rays and is not seen in specular reflections.
    ``eval_direction`` returns :math:`L` inside the cone (:math:`E` when :math:`\alpha = 0`), so that
    ``eval_direction / ds.pdf`` equals the sampling weight.

    **Scene bounds.** Like ``directional``, the light places its sample points beyond the scene's
    bounding sphere. Mitsuba 3.9 does not forward ``set_scene`` to emitters written in Python, so until
    :func:`attach_scene` (``volcone.plugins.cone_light.attach_scene(scene)``) is called the light
    assumes a sphere of radius :data:`DEFAULT_SCENE_RADIUS` = 1e5 around the origin: emitter sampling
    is then still correct for any smaller scene, while ``sample_ray`` (light tracing) refuses to run.

    For integrators, the parameters are also Python attributes: ``half_angle_deg`` (float, degrees),
    ``direction`` (``mi.ScalarVector3f``, unit, world space, direction of travel), ``irradiance`` and
    ``radiance`` (tuples of 3 floats; ``radiance`` is None when :math:`\alpha = 0`), ``solid_angle_sr``.

    .. code-block:: python

        'type': 'cone_light',
        'direction': [0, -1, -1],
        'half_angle': 5.0,
        'irradiance': {'type': 'rgb', 'value': [1.0, 0.9, 0.8]}
    """

    def __init__(self, props: mi.Properties):
        mi.Emitter.__init__(self, props)
        if "half_angle" not in props:
            raise ValueError("cone_light: parameter 'half_angle' (degrees, range [0, 90)) is required")
        self.half_angle_deg = check_half_angle_deg(props.get("half_angle"), "cone_light")

        if "direction" in props and "to_world" in props:
            raise ValueError("cone_light: give only one of 'direction' and 'to_world'")
        if "to_world" in props:
            d = props.get("to_world") @ mi.ScalarVector3d(0.0, 0.0, 1.0)
            travel = _unit_vector(d, "cone_light: 'to_world'")
        elif "direction" in props:
            travel = _unit_vector(props.get("direction"), "cone_light: 'direction'")
        else:
            travel = (0.0, 0.0, 1.0)
        self.direction = mi.ScalarVector3f(travel)

        texture = props.get_emissive_texture("irradiance", 1.0)
        if texture.is_spatially_varying():
            raise ValueError("cone_light: parameter 'irradiance' must be a constant spectrum, RGB or float, "
                             "not a spatially varying texture")
        self.irradiance = _scalar_rgb(texture.eval(dr.zeros(mi.SurfaceInteraction3f)))
        if not all(math.isfinite(e) and e >= 0 for e in self.irradiance):
            raise ValueError(f"cone_light: parameter 'irradiance' = {self.irradiance} must be finite and >= 0 "
                             "(W/m^2 on a plane facing the light)")

        alpha = math.radians(self.half_angle_deg)
        self._delta = self.half_angle_deg == 0.0
        self._cos_alpha = math.cos(alpha)
        self.solid_angle_sr = cone_solid_angle_sr(alpha)
        if self._delta:
            self.radiance = None
            weight_scale, self._pdf = 1.0, 1.0
        else:
            scale = 1.0 / cone_projected_solid_angle_sr(alpha)
            self.radiance = tuple(e * scale for e in self.irradiance)
            weight_scale, self._pdf = self.solid_angle_sr * scale, 1.0 / self.solid_angle_sr
        # Sampling weight L * Omega per channel (E itself when delta).
        self._weight = tuple(e * weight_scale for e in self.irradiance)

        # Basis of directional's look_at frame: columns (x, y, travel). Using it makes half_angle = 0
        # reproduce directional's sample_ray exactly.
        m = mi.ScalarTransform4f().look_at(origin=mi.ScalarPoint3f(0.0), target=mi.ScalarPoint3f(travel),
                                           up=mi.ScalarVector3f(_coordinate_system_s(travel))).matrix
        self._ex = tuple(float(m[r][0]) for r in range(3))
        self._ey = tuple(float(m[r][1]) for r in range(3))
        self._ez = tuple(float(m[r][2]) for r in range(3))

        # Until set_scene / attach_scene: a sphere much larger than any scene of this project.
        self._center = (0.0, 0.0, 0.0)
        self._radius = DEFAULT_SCENE_RADIUS
        self._scene_known = False

        self.m_needs_sample_3 = not self._delta
        self.m_flags = mi.EmitterFlags.DeltaDirection | mi.EmitterFlags.Infinite

    # ------------------------------------------------------------------ helpers

    def _to_light(self, sample):
        """Unit direction toward the light for a 2D sample: uniform in solid angle inside the cone."""
        ez = mi.Vector3f(self._ez)
        if self._delta:
            return -ez
        local = mi.warp.square_to_uniform_cone(mi.Point2f(sample.x, sample.y), self._cos_alpha)
        # Frame (ex, ey, -ez) around the axis toward the light; its handedness is irrelevant here.
        return mi.Vector3f(self._ex) * local.x + mi.Vector3f(self._ey) * local.y - ez * local.z

    def _spectrum(self, rgb, active):
        return dr.select(active, mi.Spectrum(*rgb), mi.Spectrum(0.0))

    # ------------------------------------------------------------------ Emitter interface

    #: Marks instances for :func:`attach_scene` (isinstance fails across module reloads).
    is_cone_light = True

    def set_scene(self, scene):
        """Bounding sphere of ``scene`` (not called by Mitsuba for Python emitters: see attach_scene)."""
        self._scene_known = True
        bbox = scene.bbox()
        eps = float(mi.math.RayEpsilon)
        if bbox.valid():
            sphere = bbox.bounding_sphere()
            self._center = tuple(float(c) for c in sphere.center)
            self._radius = max(eps, float(sphere.radius) * (1.0 + eps))
        else:
            self._center = (0.0, 0.0, 0.0)
            self._radius = eps

    def sample_direction(self, it, sample, active=True):
        """Direction toward the light (uniform in the cone); weight L * Omega (E when half_angle = 0)."""
        d = self._to_light(sample)
        # Beyond the scene's bounding sphere, also when the reference point lies outside it (sensors).
        radius = dr.maximum(self._radius, dr.norm(it.p - mi.Point3f(self._center)))
        dist = 2.0 * radius
        ds = mi.DirectionSample3f()
        ds.p = it.p + d * dist
        ds.n = -d
        ds.uv = mi.Point2f(0.0)
        ds.time = it.time
        ds.pdf = dr.select(active, self._pdf, 0.0)
        ds.delta = mi.Bool(True)
        ds.emitter = mi.EmitterPtr(self) if dr.is_jit_v(mi.Float) else self
        ds.d = d
        ds.dist = dist
        return ds, self._spectrum(self._weight, active)

    def pdf_direction(self, it, ds, active=True):
        # A delta emitter: no other strategy can produce these directions (directional does the same).
        return mi.Float(0.0)

    def eval_direction(self, it, ds, active=True):
        """Radiance L toward ``ds.d`` inside the cone (E when delta), so that eval / ds.pdf = weight."""
        if self._delta:
            return self._spectrum(self.irradiance, active)
        # Tolerance: rounding of rotated cone samples may put them a few ulp outside.
        inside = dr.dot(ds.d, -mi.Vector3f(self._ez)) >= self._cos_alpha - 1e-6
        return self._spectrum(self.radiance, active & inside)

    def eval(self, si, active=True):
        # Never hit by rays (delta emitter), like directional.
        return mi.Spectrum(0.0)

    def sample_ray(self, time, wavelength_sample, spatial_sample, direction_sample, active=True):
        """A ray entering the scene's bounding sphere from the light; weight E * pi R^2 (the flux)."""
        if not self._scene_known:
            raise RuntimeError("cone_light.sample_ray: the scene's bounding sphere is unknown (Mitsuba does "
                               "not call set_scene on Python emitters); call "
                               "volcone.plugins.cone_light.attach_scene(scene) after loading the scene")
        offset = mi.warp.square_to_uniform_disk_concentric(spatial_sample)
        d = -self._to_light(direction_sample)
        if self._delta:
            ex, ey = mi.Vector3f(self._ex), mi.Vector3f(self._ey)
        else:
            frame = mi.Frame3f(d)
            ex, ey = frame.s, frame.t
        perp = ex * offset.x + ey * offset.y
        origin = mi.Point3f(self._center) + (perp - d) * self._radius

        si = dr.zeros(mi.SurfaceInteraction3f)
        si.time = time
        si.p = origin
        si.uv = spatial_sample
        wavelengths, wav_weight = self.sample_wavelengths(si, wavelength_sample, active)
        weight = wav_weight * (math.pi * self._radius ** 2)
        return mi.Ray3f(origin, d, time, wavelengths), weight

    def sample_position(self, time, sample, active=True):
        # No position to sample at infinity; like directional in JIT modes, a NaN density.
        return mi.PositionSample3f(), mi.Float(math.nan)

    def pdf_position(self, ps, active=True):
        return mi.Float(0.0)

    def sample_wavelengths(self, si, sample, active=True):
        # RGB variants: no wavelengths; the weight is the irradiance.
        return si.wavelengths, self._spectrum(self.irradiance, active)

    def bbox(self):
        # At infinity: an invalid bounding box, like directional.
        return getattr(mi, "ScalarBoundingBox3f", mi.BoundingBox3f)()

    def traverse(self, callback):
        mi.Emitter.traverse(self, callback)
        ro = mi.ParamFlags.NonDifferentiable | mi.ParamFlags.ReadOnly
        callback.put("half_angle", self.half_angle_deg, ro)
        callback.put("direction", self.direction, ro)
        callback.put("irradiance", mi.ScalarColor3f(self.irradiance), ro)

    def to_string(self):
        d = tuple(float(c) for c in self.direction)
        return (f"ConeLight[\n  direction = {d},\n  half_angle = {self.half_angle_deg} deg,\n"
                f"  irradiance = {self.irradiance},\n  radiance = {self.radiance},\n"
                f"  bsphere = (center {self._center}, radius {self._radius})\n]")
