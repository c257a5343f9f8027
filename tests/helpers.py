"""Small helpers shared by the integrator tests."""
from __future__ import annotations

import numpy as np


def error_chain(exc) -> str:
    """All messages of an exception and its causes (mi.render wraps a plugin's own error)."""
    out = []
    while exc is not None:
        out.append(str(exc))
        exc = exc.__cause__ or exc.__context__
    return " | ".join(out)


def render_with(plugin: str, scene, spp=4, seed=0, **params) -> np.ndarray:
    """Render `scene` with integrator `plugin` and its parameters: (h, w, 3) float64."""
    import mitsuba as mi

    integ = mi.load_dict({"type": plugin, **params})
    return np.array(mi.render(scene, integrator=integ, spp=spp, seed=seed), np.float64)[..., :3]
