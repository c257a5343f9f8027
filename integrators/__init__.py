"""Mitsuba integrators of volcone."""
from __future__ import annotations


def register_integrators() -> None:
    """Register ``gaussian_cone`` (and the peer methods, where present) for the current variant."""
    import importlib

    import mitsuba as mi

    for module, name, cls in (("gaussian_cone", "gaussian_cone", "GaussianConeIntegrator"),):
        try:
            mod = importlib.import_module(f"{__name__}.{module}")
        except ModuleNotFoundError as e:  # plugin not written yet
            if e.name == f"{__name__}.{module}":
                continue
            raise
        klass = getattr(mod, cls)
        mi.register_integrator(name, lambda props, k=klass: k(props))
