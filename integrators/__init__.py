"""Mitsuba integrators of volcone."""
from __future__ import annotations


def register_integrators() -> None:
    """Register ``gaussian_cone`` (and the peer methods, where present) for the current variant."""
    import importlib

    import mitsuba as mi

    from . import base

    # the classes derive from the *current* variant's mi.SamplingIntegrator (through base.VolconeIntegrator):
    # re-run base first, then each plugin module, so that a second variant gets its own classes
    importlib.reload(base)
    for module, name, cls in (("gaussian_cone", "gaussian_cone", "GaussianConeIntegrator"),
                              ("cone_mc", "cone_mc", "ConeMCIntegrator"),
                              ("voxel_cone", "voxel_cone", "VoxelConeIntegrator"),
                              ("sat", "sat", "SATIntegrator"),
                              ("slice_dos", "slice_dos", "SliceDOSIntegrator"),
                              ("volpath_grid", "volpath_grid", "VolpathGridIntegrator")):
        full = f"{__name__}.{module}"
        try:
            mod = importlib.import_module(full)
        except ModuleNotFoundError as e:  # plugin not written yet
            if e.name == full:
                continue
            raise
        mod = importlib.reload(mod)
        klass = getattr(mod, cls)
        mi.register_integrator(name, lambda props, k=klass: k(props))
