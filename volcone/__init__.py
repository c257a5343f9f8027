"""volcone: Gaussian cone tracing of directional ambient occlusion and soft shadows for Mitsuba 3.

``import volcone`` never sets a Mitsuba variant. After ``mi.set_variant(...)``, call
:func:`volcone.register` to make the plugins (``cone_phase``, ``cone_light``, ``gaussian_cone``, ...)
available to ``mi.load_file`` / ``mi.load_dict`` for that variant; calling it twice is harmless.
"""
from __future__ import annotations

__version__ = "0.1.0"

_registered: set[str] = set()


def register() -> None:
    """Register every volcone plugin for the current Mitsuba variant (idempotent)."""
    import mitsuba as mi

    variant = mi.variant()
    if variant is None:
        raise RuntimeError("volcone.register(): no Mitsuba variant is set; call mi.set_variant('llvm_ad_rgb') "
                           "(or volcone.backend.set_variant()) first")
    if variant in _registered:
        return
    from .plugins import register_plugins
    from .integrators import register_integrators

    register_plugins()
    register_integrators()
    _registered.add(variant)


def set_variant(variant: str | None = None) -> str:
    """Shortcut for :func:`volcone.backend.set_variant`: set the variant (LLVM checked) and register."""
    from .backend import set_variant as _sv

    return _sv(variant)
