"""Mitsuba plugins that are not integrators: the lighting model of the paper as phase functions and emitters."""
from __future__ import annotations


def register_plugins() -> None:
    """Register ``cone_phase`` and ``cone_light`` for the current variant."""
    import mitsuba as mi

    from .cone_light import ConeLight
    from .cone_phase import ConePhaseFunction

    mi.register_phasefunction("cone_phase", lambda props: ConePhaseFunction(props))
    mi.register_emitter("cone_light", lambda props: ConeLight(props))
