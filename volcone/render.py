"""Rendering with honest timings: one timed render (:func:`render_timed`), and a config's first and warm renders;
and the Python errors a plugin raised, out of Mitsuba's wrapping of them (:func:`plugin_errors`).

The volpath ground truth of a config lives one layer up, in :mod:`volcone.reference.harness`.
"""
from __future__ import annotations

import re
import time
from dataclasses import dataclass

import numpy as np

from .config import Config

__all__ = ["Timed", "render_timed", "render_for_time", "render_config", "error_lines", "plugin_errors"]


@dataclass
class Timed:
    """One render: ``image`` (h, w, 3) float32 linear RGB, wall ``seconds`` (evaluation and sync included),
    ``compile_seconds``: Dr.Jit's code generation and LLVM/PTX compilation of kernels not found in its
    cache (None unless asked for), and ``cpu_seconds``: the process's CPU time over the same span, all
    threads (on a machine shared with other work, a steadier measure of cost than the wall clock)."""

    image: np.ndarray
    seconds: float
    compile_seconds: float | None = None
    cpu_seconds: float | None = None


def render_timed(scene, integrator=None, spp: int = 0, seed: int = 0, sensor: int = 0,
                 compile_time: bool = False) -> Timed:
    """``mi.render`` timed from the call until the image is evaluated (``dr.eval`` + ``dr.sync_thread``: LLVM
    kernels run asynchronously, so a timer read earlier would stop before the work).

    ``spp`` 0 keeps the scene's sampler count; ``integrator`` None the scene's own. With ``compile_time``
    the kernel history is recorded to report the compilation part of ``seconds``.
    """
    import drjit as dr
    import mitsuba as mi

    if compile_time:
        dr.set_flag(dr.JitFlag.KernelHistory, True)
        dr.kernel_history()  # clears it
    try:
        t0, c0 = time.perf_counter(), time.process_time()
        img = mi.render(scene, integrator=integrator, spp=spp, seed=seed, sensor=sensor)
        dr.eval(img)
        dr.sync_thread()
        seconds, cpu = time.perf_counter() - t0, time.process_time() - c0
    finally:
        hist = dr.kernel_history() if compile_time else []
        if compile_time:
            dr.set_flag(dr.JitFlag.KernelHistory, False)
    compile_s = None
    if compile_time:
        compile_s = sum(k.get("codegen_time", 0.0) + k.get("backend_time", 0.0) for k in hist
                        if k.get("type") == dr.KernelType.JIT and not k.get("cache_hit", True)) / 1000.0
    return Timed(np.array(img, dtype=np.float32)[..., :3], seconds, compile_s, cpu)


def render_for_time(scene, integrator, budget_s: float, seed: int = 0) -> tuple[Timed, int]:
    """(Timed, spp): ``integrator`` with as many spp as fit in ``budget_s``, its time per spp from a 1-spp
    render less that render's compilation; that render is the result when even 1 spp exceeds the budget
    (the caller compares ``seconds`` with the budget)."""
    one = render_timed(scene, integrator, 1, seed=seed, compile_time=True)
    per_spp = one.seconds - (one.compile_seconds or 0.0)
    spp = int(budget_s // per_spp) if per_spp > 0 else 1
    if spp < 1:
        return Timed(one.image, per_spp, None, one.cpu_seconds), 1
    return render_timed(scene, integrator, spp, seed=seed), spp


def cause_chain(exc: BaseException | None):
    """``exc`` and its causes (``__cause__``, else ``__context__``), outermost first, each once."""
    seen = []
    while exc is not None and exc not in seen:
        seen.append(exc)
        yield exc
        exc = exc.__cause__ or exc.__context__


def error_lines(exc: BaseException) -> list[str]:
    """The stripped lines of the messages of ``exc`` and of its causes, outermost first."""
    return [t.strip() for e in cause_chain(exc) for t in str(e).strip().splitlines()]


def plugin_errors(exc: BaseException) -> list[tuple[str, str]]:
    """(type name, message) of every ``SomeError: message`` line of :func:`error_lines`, outermost first: the
    Python errors a plugin raised, which ``mi.load_dict`` quotes in its own message (its traceback as text)."""
    found = (re.match(r"^(\w+(?:Error|Exception)): (.+)$", t) for t in error_lines(exc))
    return [(m.group(1), m.group(2)) for m in found if m]


def render_config(cfg: Config, integrator: str = "gaussian_cone", spp: int = 4, resolution=None,
                  params: dict | None = None, seed: int = 0, warm_runs: int = 1):
    """Render ``cfg``; return (image, first_seconds, warm_seconds or None).

    The first render includes scene set-up, the integrator's precomputation and kernel compilation; the
    warm render repeats it with the same inputs (Dr.Jit's kernel cache and the integrator's caches hot).
    """
    import mitsuba as mi

    from .scene import integrator_dict, load_scene

    scene = load_scene(cfg, spp=spp, resolution=resolution, integrator=None)
    integ = mi.load_dict(integrator_dict(cfg, integrator, **(params or {})))
    first = render_timed(scene, integ, spp, seed)
    warm = None
    for _ in range(warm_runs):
        warm = render_timed(scene, integ, spp, seed)
    return first.image, first.seconds, (warm.seconds if warm else None)
