"""Mitsuba plugins that are not integrators: the lighting model of the paper as phase functions and emitters."""
from __future__ import annotations


def register_plugins() -> None:
    """Register ``cone_phase`` and ``cone_light`` for the current variant."""
    import importlib

    import mitsuba as mi

    from . import cone_light, cone_phase

    # The plugin classes derive from the *current* variant's mi.PhaseFunction / mi.Emitter, bound when
    # their module runs: re-run the modules so a second variant gets its own classes (as Mitsuba's own
    # Python integrators do).
    for module in (cone_phase, cone_light):
        importlib.reload(module)

    # Bind this variant's classes now: a later reload must not change what this variant instantiates.
    phase_cls, light_cls = cone_phase.ConePhaseFunction, cone_light.ConeLight
    mi.register_phase("cone_phase", lambda props: phase_cls(props))
    mi.register_emitter("cone_light", lambda props: light_cls(props))
