"""The medium as the kernels see it: its box, its coefficients at a point, and opaque device scalars.

Everything here is traced into the caller's kernel. Values that change with the scene or a float parameter
are opaque scalars, so that changing them does not recompile (``dr.opaque``).
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi

#: optical depth past which a march or a cone stops: nothing measurable gets through (T < 1e-5)
TAU_OPAQUE = 12.0
#: step of the R2 low-discrepancy sequence (the plastic number), for strata over one pixel sample
R2 = (0.7548776662466927, 0.5698402909980532)


def opaque(v: float) -> mi.Float:
    """A Python float as an opaque device scalar: a new value does not recompile the kernel."""
    return dr.opaque(mi.Float, float(v))


class Box:
    """The medium's axis-aligned box (world units), as opaque device scalars."""

    def __init__(self, box_min, box_max):
        self.min_xyz, self.max_xyz = tuple(map(float, box_min)), tuple(map(float, box_max))
        self.lo = mi.Point3f(*(opaque(v) for v in self.min_xyz))
        self.hi = mi.Point3f(*(opaque(v) for v in self.max_xyz))

    def bbox(self) -> mi.BoundingBox3f:
        return mi.BoundingBox3f(self.lo, self.hi)

    def exit_distance(self, p, d):
        """Distance (world) from p along d to the edge of the box (0 if outside)."""
        _, _, t1 = self.bbox().ray_intersect(mi.Ray3f(p, d))
        return dr.maximum(t1, 0.0)

    def ray_length(self, p, d, length):
        """``length`` (world) along d from p, or less where d leaves the box first."""
        return dr.minimum(length, self.exit_distance(p, d))


def coefficients(medium, p, active):
    """(sigma_s (Spectrum), sigma_t (Float, first channel)) of the medium at world points p, per world unit.

    volcone's media are grey in extinction (scene_lighting refuses spectral extinction grids)."""
    mei = dr.zeros(mi.MediumInteraction3f)
    mei.p = p
    sigma_s, _, sigma_t = medium.get_scattering_coefficients(mei, active)
    return sigma_s, sigma_t[0]


def extinction(medium, p, active):
    """sigma_t of the medium at world points p (Float, per world unit).

    Dr.Jit drops the unused albedo lookup of ``get_scattering_coefficients`` from the kernel: this costs
    what a lookup of the extinction grid alone costs (measured)."""
    return coefficients(medium, p, active)[1]


def one_minus_exp(x):
    """1 - e^{-x} for x >= 0 without cancellation."""
    return dr.select(x > 1e-4, 1 - dr.exp(-x), x * (1 - 0.5 * x))


__all__ = ["TAU_OPAQUE", "R2", "opaque", "Box", "coefficients", "extinction", "one_minus_exp"]
