"""Content keys of the host-side inputs of a precomputation: equal content, equal key (never an id(), which
Python may reuse for a new object)."""
from __future__ import annotations

import hashlib

import mitsuba as mi
import numpy as np


def content_key(*parts) -> str:
    """A hash of numpy arrays (by their bytes) and plain values (by repr): equal inputs, equal keys."""
    h = hashlib.sha1()
    for p in parts:
        h.update(p.tobytes() if isinstance(p, np.ndarray) else repr(p).encode())
    return h.hexdigest()


def _parameter_values(v):
    """A traversed parameter as numbers: a transform by its matrix, anything else that numpy holds only as a
    Python object by its repr (as an object array its bytes are addresses: new at every traversal, so a
    key that never repeats)."""
    if hasattr(v, "matrix"):
        v = v.matrix
    a = np.ascontiguousarray(np.asarray(v))
    return repr(v) if a.dtype == object else a


def plugin_key(obj) -> str:
    """Content key of a Mitsuba object (a phase function, an emitter, a shape): its description and the
    values of every traversable parameter (never its id, which Python may reuse)."""
    params = mi.traverse(obj)
    keys = sorted(params.keys())
    return content_key(str(obj), keys, *[_parameter_values(params[k]) for k in keys])


__all__ = ["content_key", "plugin_key"]
