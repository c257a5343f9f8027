"""A reference-free pilot that tunes ``gaussian_cone``'s sampling of its lighting to the scene.

How many of the sphere of cones a shading point traces (``sphere_stride``), how many of each cone's 3 sub-cones
(``sphere_sub_cones``) and how many shading points a pixel sample takes (``shading_points``) change only the
noise of the estimate, never its mean: every setting is
unbiased against all cones at every scattering depth, so all have the same bias and the one of lowest
variance x time per sample reaches a given error first. Which one that is depends on the scene: in a
semi-transparent volume the sphere cones' directions carry most of the noise (every cone per point pays), in
a dense one where along the ray the light scatters does (more points, fewer cones each, pay). So the pilot
measures the variance: for each candidate it renders a grid of at most ``pixels`` pixels spread over the
sensor's film twice, 8 samples each, with two fixed seeds, and takes the variance of a pixel's mean from the
two passes' difference, E[(I1 - I2)^2] / 2. The time per sample comes from a cost model
(:func:`relative_cost`), not from a clock: the choice is then a function of the scene alone, the same in
every run and on every machine (a timed choice flips between runs near a tie, and with it the image). The
candidate of lowest variance x cost is kept if below :data:`MARGIN` x the default's (the first candidate).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import drjit as dr
import mitsuba as mi
import numpy as np

from .render_loop import PixelStrata, jittered_offsets, sensor_ray, wavefront_sampler

#: pixels of the pilot's grid (at most; every k-th pixel of the film in x and y)
PILOT_PIXELS = 4096
#: samples per pixel of each of the two measuring passes
PILOT_SPP = 8
#: a candidate replaces the default only if its variance x cost is below this fraction of the default's: the
#: cost model is good to 10-25 % per scene (:func:`relative_cost`), and near a tie the choice hardly matters
MARGIN = 0.9
#: the cost model's time per pixel sample in units of one sphere cone's: a fixed part (the primary march,
#: the ray, the film) and a part per shading point (its other cones, the phase function, its step), fitted to
#: the medians of the CPU time per sample measured here (LLVM, 2 cores) on five scenes with a sphere of cones
#: and 7 settings each (README, table of ideas, session 18): the ratios to the default's 1.36 (stride 2),
#: 2.07 (1), 1.24 (4 points, stride 8), 1.64 (4 points, stride 4), which the model gives within 3 %
COST_FIXED, COST_PER_POINT = 4.4, 1.35
#: a sphere cone that traces m of its 3 sub-cones costs COST_PER_CONE + COST_PER_SUB_CONE x m sphere cones (1
#: for all three): fitted to the CPU time per sample of m = 1 against 3 at 2 and 4 points on six configs
#: (README, table of ideas, session 20: 0.22-0.5 of a cone for one sub-cone, 0.38 the median)
COST_PER_CONE, COST_PER_SUB_CONE = 0.1, 0.3
#: the pilot's seeds (fixed: the same scene gets the same variance estimates on every run)
SEEDS = (0x5EED1, 0x5EED2)


@dataclass(frozen=True)
class Tuning:
    """What the pilot chooses: the stride of the sphere of cones, the shading points per pixel sample and the
    sub-cones each sphere cone traces (of its 3)."""

    sphere_stride: int
    shading_points: int
    sphere_sub_cones: int = 3

    def label(self) -> str:
        return (f"sphere_stride={self.sphere_stride}, shading_points={self.shading_points}, "
                f"sphere_sub_cones={self.sphere_sub_cones}")


def relative_cost(t: Tuning, sphere_cones: int) -> float:
    """The time per pixel sample of ``t`` in units of one sphere cone: ``COST_FIXED + shading_points x
    (COST_PER_POINT + sphere_cones / sphere_stride x c_m)`` (a point traces its share of the sphere's cones;
    the stride rounds up, as the subsets do), c_m = COST_PER_CONE + COST_PER_SUB_CONE x sphere_sub_cones."""
    c_m = COST_PER_CONE + COST_PER_SUB_CONE * t.sphere_sub_cones
    return COST_FIXED + t.shading_points * (COST_PER_POINT + math.ceil(sphere_cones / t.sphere_stride) * c_m)


def sphere_candidates(default: Tuning, stride_free: bool, points_free: bool,
                      sub_cones_free: bool = False, scale: int = 1) -> list[Tuning]:
    """The settings the pilot compares for a scene that traces the sphere of cones, ``default`` first.

    With the sub-cones free: one sub-cone per cone, strides 2 and 1 at the default's points (more of the
    sphere's directions per point where they are the noise) and strides 4 and 2 at twice its points (more
    points, where the scattering depth is): a sub-cone alone costs about 0.4 of a cone and its direction
    is spread over the whole cone, so that more cones of one sub-cone each beat fewer of three (on five
    configs and a sky scene, the better of 4 points with stride 4 or 2 and one sub-cone took 0.75-0.90x the
    error^2 x time of the fixed setting, 4 points with stride 4 and three 0.77-0.98x; engine_cut, at its
    floor, 1.05-1.20x for all; README, table of ideas, session 20), and stride 8 at the default's points,
    one cone per point, where the sphere's noise is a small part of the pixel's (engine_cut and
    engine_floor: 0.78x, session 28). Without: strides 8, 2 and 1 at the default's points and 8 and 4 at
    twice them, at its sub-cones. Only the settings the scene leaves free (``stride_free``, ``points_free``,
    ``sub_cones_free``) vary. The free strides are those of a sphere of 8 cones times ``scale`` (sphere_cones
    / 8): the same cones per point for a finer sphere."""
    m = 1 if sub_cones_free else default.sphere_sub_cones
    strides = (8, 4, 2, 1) if stride_free else (default.sphere_stride,)
    if sub_cones_free and stride_free:
        strides = (8, 2, 1)  # not 4 with one sub-cone: between 8 and 2 in cost and noise
    k = scale if stride_free else 1
    out = [Tuning(q * k, default.shading_points, m) for q in strides]
    if points_free:
        more = 2 * default.shading_points
        wider = ((4, 2) if sub_cones_free else (8, 4)) if stride_free else (default.sphere_stride,)
        out += [Tuning(q * k, more, m) for q in wider]
    unique = [default]
    for c in out:
        if c not in unique:
            unique.append(c)
    return unique


def choose(measured: list[dict]) -> int:
    """Index of the candidate to keep among ``measured`` ({"variance", "cost"}, the default first): the
    lowest variance x cost if below :data:`MARGIN` x the default's, else 0."""
    cost = [m["variance"] * m["cost"] for m in measured]
    best = int(np.argmin(cost))
    return best if cost[best] < MARGIN * cost[0] else 0


def pilot_grid(crop_size, pixels: int) -> tuple[int, int, int]:
    """(k, nx, ny): every k-th pixel of a film of ``crop_size`` (x, y) in each direction, nx x ny of them,
    k the least with nx ny <= ``pixels`` (1 when the film has fewer pixels)."""
    w, h = int(crop_size[0]), int(crop_size[1])
    k = max(1, math.ceil(math.sqrt(w * h / max(pixels, 1))))
    while math.ceil(w / k) * math.ceil(h / k) > pixels and k < max(w, h):
        k += 1
    return k, math.ceil(w / k), math.ceil(h / k)


def pilot_pass(integ, scene, sensor, grid: tuple[int, int, int], spp: int, seed: int, tuning: Tuning,
               stratified: bool) -> np.ndarray:
    """The mean of ``spp`` samples at each pixel of ``grid`` (:func:`pilot_grid`), shape (ny, nx, channels):
    ``integ.sample`` with ``tuning``, the sample positions drawn as
    its render draws them (``stratified``: jittered over the pixel's cells with :class:`PixelStrata`, as
    :func:`~.render_loop.render_stratified` does; else from the sampler, as Mitsuba does), each sample its
    ray's weight times its radiance, averaged with a box filter."""
    k, nx, ny = grid
    film = sensor.film()
    sampler, spp = wavefront_sampler(sensor, spp)  # the count the sampler keeps: orthogonal's 9 for 8
    width = nx * ny * spp
    sampler.seed(seed, width)
    idx = dr.arange(mi.UInt32, width)
    spp_u = dr.opaque(mi.UInt32, spp)
    pixel = idx // spp_u
    s = idx - pixel * spp_u
    row = pixel // dr.opaque(mi.UInt32, nx)
    col = pixel - row * dr.opaque(mi.UInt32, nx)
    w, h = (int(v) for v in film.crop_size())
    k_u, half = dr.opaque(mi.UInt32, k), dr.opaque(mi.UInt32, k // 2)  # opaque: one kernel for every film size
    pos = mi.Vector2i(dr.minimum(mi.Int32(col * k_u + half), dr.opaque(mi.Int32, w - 1)),
                      dr.minimum(mi.Int32(row * k_u + half), dr.opaque(mi.Int32, h - 1)))
    u = sampler.next_2d()
    pos_f = mi.Vector2f(pos) + (jittered_offsets(pixel, s, spp, seed, u) if stratified else u)
    uv = mi.Point2f(pos_f.x * dr.opaque(mi.Float, 1.0 / w), pos_f.y * dr.opaque(mi.Float, 1.0 / h))
    ray, weight = sensor_ray(sensor, sampler, uv)
    strata = PixelStrata(pixel, s, spp, int(seed)) if stratified else None
    L, _, _ = integ.sample(scene, sampler, ray, sensor.get_medium(), mi.Bool(True), strata=strata,
                           tuning=tuning)
    a = np.array(L * weight, dtype=np.float64).reshape(-1, ny, nx, spp)
    return np.moveaxis(a.mean(axis=3), 0, -1)


def measure(integ, scene, sensor, tuning: Tuning, grid, stratified: bool, sphere_cones: int,
            spp: int = PILOT_SPP, seeds: tuple[int, int] = SEEDS) -> dict:
    """The pilot's numbers for ``tuning``: the variance of a pixel's ``spp``-sample mean (the count the scene's
    sampler keeps for ``spp``; over the grid's pixels and the channels, from two passes with ``seeds``) and
    the cost model's time per sample."""
    a = pilot_pass(integ, scene, sensor, grid, spp, seeds[0], tuning, stratified)
    b = pilot_pass(integ, scene, sensor, grid, spp, seeds[1], tuning, stratified)
    d = (a - b)[np.isfinite(a - b)]
    variance = float(np.mean(d ** 2) / 2) if d.size else math.inf
    return {"tuning": tuning.label(), "variance": variance, "cost": relative_cost(tuning, sphere_cones)}


def tune(integ, scene, sensor, candidates: list[Tuning], sphere_cones: int, pixels: int = PILOT_PIXELS) -> dict:
    """Measure every candidate (the default first) and choose one (:func:`choose`); returns
    {"chosen": Tuning, "measured": [...], "grid": (k, nx, ny), "seconds": the pilot's own (wall)}."""
    stratified = integ.stratified_positions(sensor)
    grid = pilot_grid(sensor.film().crop_size(), pixels)
    t0 = time.perf_counter()
    measured = [measure(integ, scene, sensor, c, grid, stratified, sphere_cones) for c in candidates]
    chosen = candidates[choose(measured)]
    seconds = time.perf_counter() - t0
    mi.Log(mi.LogLevel.Info, f"{integ.plugin}: the pilot chose {chosen.label()} ("
           + ", ".join(f"{m['tuning']}: {m['variance'] * m['cost']:.3g}" for m in measured)
           + f" variance x cost; {seconds:.2f} s)")
    return {"chosen": chosen, "measured": measured, "grid": grid, "seconds": seconds}


__all__ = ["COST_FIXED", "COST_PER_CONE", "COST_PER_POINT", "COST_PER_SUB_CONE", "MARGIN", "PILOT_PIXELS",
           "PILOT_SPP", "Tuning", "choose", "measure",
           "pilot_grid", "pilot_pass", "relative_cost", "sphere_candidates", "tune"]
