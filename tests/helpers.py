"""Small helpers shared by the integrator tests."""
from __future__ import annotations

import numpy as np


def exception_chain(exc) -> list[BaseException]:
    """An exception and its causes, outermost first (mi.render wraps a plugin's own error)."""
    out = []
    while exc is not None and exc not in out:
        out.append(exc)
        exc = exc.__cause__ or exc.__context__
    return out


def error_chain(exc) -> str:
    """All messages of an exception and its causes, joined."""
    return " | ".join(str(e) for e in exception_chain(exc))


def render_with(plugin: str, scene, spp=4, seed=0, **params) -> np.ndarray:
    """Render `scene` with integrator `plugin` and its parameters: (h, w, 3) float64."""
    import mitsuba as mi

    integ = mi.load_dict({"type": plugin, **params})
    return np.array(mi.render(scene, integrator=integ, spp=spp, seed=seed), np.float64)[..., :3]
