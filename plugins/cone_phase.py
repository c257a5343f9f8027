"""``cone_phase``: a phase function that only lets light in from a cone around the direction toward the eye."""
from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi

#: Accepted range of ``half_angle`` in degrees, both ends excluded.
HALF_ANGLE_RANGE_DEG = (0.0, 90.0)
#: below this, cos(half_angle) rounds to 1 in float32 and the lobe cannot be represented
MIN_HALF_ANGLE_DEG = 0.05


def check_half_angle_deg(value, where: str = "cone_phase") -> float:
    """Return ``value`` as a float if ``0 < value < 90`` (degrees), else raise ValueError naming the parameter."""
    try:
        angle = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{where}: parameter 'half_angle' must be a number of degrees in the open range "
                         f"(0, 90), got {value!r}") from None
    lo, hi = HALF_ANGLE_RANGE_DEG
    if not lo < angle < hi:  # also rejects NaN
        raise ValueError(f"{where}: parameter 'half_angle' = {angle!r} deg is outside the accepted open range "
                         f"(0, 90) deg")
    if angle < MIN_HALF_ANGLE_DEG:
        raise ValueError(f"{where}: parameter 'half_angle' = {angle!r} deg is too small for float32 directions; "
                         f"accepted: {MIN_HALF_ANGLE_DEG} <= half_angle < 90 deg")
    return angle


def cone_normalization(half_angle_rad: float) -> float:
    """1 / (pi sin^2(half_angle)): the value of the phase function per unit cos(angle to wi), in 1/sr."""
    return 1.0 / (math.pi * math.sin(half_angle_rad) ** 2)


class ConePhaseFunction(mi.PhaseFunction):
    r"""
    .. _phase-cone_phase:

    Cone phase function (:monosp:`cone_phase`)
    ------------------------------------------

    .. pluginparameters::

     * - half_angle
       - |float|
       - Half-angle of the cone in degrees, in the open range (0, 90). Required.
       - |exposed| (read-only)

    Light reaches the eye only from the cone of half-angle :math:`\alpha` around the direction toward the
    eye. In Mitsuba's convention ``mi.wi`` points back toward the previous path vertex (the eye) and
    :math:`\omega_o` toward the light, so with :math:`\cos\theta = \omega_o \cdot \omega_i`

    .. math::

        f(\omega_i, \omega_o) = \frac{\cos\theta}{\pi \sin^2\alpha} \;\text{if}\; \theta < \alpha,
        \quad 0 \;\text{otherwise},

    in 1/sr; it integrates to one over the sphere. This is the cosine-weighted cone average of incident
    radiance used by the ray-traced reference of directional ambient occlusion (Campagnolo & Celes 2019).

    ``sample`` draws exactly this density (a uniform disk of radius :math:`\sin\alpha`, lifted to the
    sphere in the frame of :math:`\omega_i`), so its weight is one; ``eval_pdf`` returns value = pdf.

    The half-angle is available to integrators as ``mi.traverse(phase)['half_angle']`` (degrees) and as
    the Python attribute ``half_angle_deg``.

    .. code-block:: python

        'type': 'cone_phase',
        'half_angle': 30.0
    """

    def __init__(self, props: mi.Properties):
        mi.PhaseFunction.__init__(self, props)
        if "half_angle" not in props:
            raise ValueError("cone_phase: parameter 'half_angle' (degrees, open range (0, 90)) is required")
        self.half_angle_deg = check_half_angle_deg(props.get("half_angle"), "cone_phase")
        half_angle_rad = math.radians(self.half_angle_deg)
        # Python floats: they become JIT literals, safe inside symbolic loops and vcalls.
        self._cos_alpha = math.cos(half_angle_rad)
        self._sin_alpha = math.sin(half_angle_rad)
        self._norm = cone_normalization(half_angle_rad)
        self.m_flags = mi.PhaseFunctionFlags.Anisotropic

    def sample(self, ctx, mei, sample1, sample2, active=True):
        """Cosine-weighted direction inside the cone around ``mei.wi``; returns (wo, weight = 1, pdf [1/sr])."""
        disk = mi.warp.square_to_uniform_disk_concentric(sample2) * self._sin_alpha
        cos_theta = dr.safe_sqrt(1.0 - dr.squared_norm(disk))
        wo = mi.Frame3f(mei.wi).to_world(mi.Vector3f(disk.x, disk.y, cos_theta))
        pdf = dr.select(active, cos_theta * self._norm, 0.0)
        weight = dr.select(active, mi.Spectrum(1.0), mi.Spectrum(0.0))
        return wo, weight, pdf

    def eval_pdf(self, ctx, mei, wo, active=True):
        """Phase function value [1/sr] and its sampling density (equal) for direction ``wo`` toward the light."""
        cos_theta = dr.dot(wo, mei.wi)
        pdf = dr.select(active & (cos_theta > self._cos_alpha), cos_theta * self._norm, 0.0)
        return mi.Spectrum(pdf), pdf

    def projected_area(self, mei, active=True):
        # Not a microflake model: Mitsuba's convention is a projected area of one.
        return mi.Float(1.0)

    def max_projected_area(self):
        return mi.Float(1.0)

    def traverse(self, callback):
        callback.put("half_angle", self.half_angle_deg, mi.ParamFlags.NonDifferentiable | mi.ParamFlags.ReadOnly)

    def to_string(self):
        return f"ConePhaseFunction[half_angle = {self.half_angle_deg} deg]"
