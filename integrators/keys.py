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


def plugin_key(obj) -> str:
    """Content key of a Mitsuba object (a phase function, an emitter): its description and the values of
    every traversable parameter (never its id, which Python may reuse)."""
    params = mi.traverse(obj)
    values = [np.asarray(params[k]) for k in sorted(params.keys())]
    return content_key(str(obj), sorted(params.keys()), *[np.ascontiguousarray(v) for v in values])


__all__ = ["content_key", "plugin_key"]
