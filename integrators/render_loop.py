"""Mitsuba's render loop, in Python, with the pixel positions stratified over each pixel's samples.

Mitsuba's ``SamplingIntegrator.render`` draws each sample's position in its pixel from the scene's sampler:
under ``independent`` the positions of one pixel's samples are independent, and on the edges of a volume
(where a pixel's value changes fastest) that noise is most of the image's error. :func:`render_stratified`
is that loop with jittered positions: the pixel is cut into an m x n grid of M >= spp cells, sample s of a
pixel sits in cell (a s + b) mod M, with a (a unit mod M) and b (uniform) hashed from the pixel and the
seed, at a uniform point of the sub-cell that correlated multi-jitter gives it (:func:`jittered_offsets`:
the positions' projections on x and on y stratified too, as Mitsuba's ``multijitter`` does). Every position
is uniform in its pixel, so the estimate is unbiased; a pixel's samples fall into distinct cells; and the
per-pixel permutation keeps the cells independent of the sample index s, by which the integrator
stratifies its quantile offset (:meth:`PixelStrata.by_index`): without it the two would pair the same
strata in every pixel (measured: 2x the error at 64 spp). Everything else follows
Mitsuba's loop (film preparation, sensor rays, alpha, the film's filter). The integrator's ``sample`` gets
the lanes' :class:`PixelStrata` (``strata=``) to stratify its own dimensions over a pixel's samples the same
way, each with a permutation of its own.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import drjit as dr
import mitsuba as mi

#: at most this many samples in one wavefront (Mitsuba's own limit for one pass)
MAX_WAVEFRONT = 2 ** 32
#: the permutations of a 2D dimension d's sub-cells are dimensions SUB_CELL_DIMS + 2 d and + 2 d + 1 (the
#: integrator's own dimensions lie below it)
SUB_CELL_DIMS = 64


def strata_grid(spp: int) -> tuple[int, int]:
    """(m, n): the cells of a pixel, m across and n down, m n >= spp, as square as possible."""
    m = max(1, math.ceil(math.sqrt(spp)))
    return m, max(1, math.ceil(spp / m))


@functools.lru_cache(maxsize=16)  # one spp per render, a permutation per dimension
def units_mod(M: int) -> tuple[int, ...]:
    """The multipliers a of the cell permutation (a s + b) mod M: the units mod M other than +-1 (a plain
    rotation, which keeps the cells in the order of s), all of them where there are no others."""
    units = [a for a in range(1, M) if math.gcd(a, M) == 1] or [0]
    return tuple([a for a in units if a not in (1, M - 1)] or units)


def permuted(pixel: mi.UInt32, s: mi.UInt32, n: int, seed: int, dim: int) -> mi.UInt32:
    """(a s + b) mod n: a permutation of [0, n) per pixel, a a unit mod n (:func:`units_mod`) and b uniform
    in [0, n), both hashed from the pixel, the seed and ``dim`` (one independent permutation per dimension)."""
    units = units_mod(n)
    key = (2654435761 * int(seed) + 40503 * int(dim) + 1) & 0xFFFFFFFF
    h = mi.sample_tea_32(pixel, dr.opaque(mi.UInt32, key))
    n_u = dr.opaque(mi.UInt32, n)
    a = dr.gather(mi.UInt32, mi.UInt32(list(units)), h[0] % dr.opaque(mi.UInt32, len(units)))
    return (a * s + h[1] % n_u) % n_u


@dataclass
class PixelStrata:
    """Each lane's pixel and sample index ``s`` (of ``spp``) in :func:`render_stratified`'s wavefront."""

    pixel: mi.UInt32
    s: mi.UInt32
    spp: int
    seed: int

    def by_index(self, u: mi.Float) -> mi.Float:
        """(s + u) / spp: uniform for ``u`` uniform, stratified over the pixel's samples by their index."""
        return (mi.Float(self.s) + u) * dr.opaque(mi.Float, 1.0 / self.spp)

    def uniform_1d(self, u: mi.Float, dim: int) -> mi.Float:
        """(pi(s) + u) / spp, pi the pixel's permutation of dimension ``dim`` (>= 1; 0 is the positions'):
        uniform for ``u`` uniform, stratified over the pixel's samples, independent of the other dimensions'
        strata."""
        k = permuted(self.pixel, self.s, self.spp, self.seed, dim)
        return dr.minimum((mi.Float(k) + u) * dr.opaque(mi.Float, 1.0 / self.spp), 0.99999994)

    def uniform_2d(self, u: mi.Point2f, dim: int) -> mi.Point2f:
        """``u`` moved into cell pi(s) of the pixel's grid of cells (:func:`jittered_offsets`, with the
        permutation of dimension ``dim``, in its multi-jittered sub-cell): uniform in [0, 1)^2, a pixel's
        samples in distinct cells of the square and in distinct strata along each axis. Stratified in 2D,
        which the disk of a sun's cone needs (mapped concentrically, a Latin hypercube's two 1D strata leave
        it clumped: engine_cut's floor, scratch)."""
        p = jittered_offsets(self.pixel, self.s, self.spp, self.seed, u, dim)
        return mi.Point2f(dr.minimum(p.x, 0.99999994), dr.minimum(p.y, 0.99999994))


def jittered_offsets(pixel: mi.UInt32, s: mi.UInt32, spp: int, seed: int, u: mi.Point2f,
                     dim: int = 0) -> mi.Vector2f:
    """Position in its pixel, in [0, 1)^2, of sample ``s`` of ``spp`` (``u`` uniform in [0, 1)^2): in cell
    (a s + b) mod M of the :func:`strata_grid` (:func:`permuted`, dimension ``dim``: 0 for the positions),
    at the point ``u`` of one sub-cell, chosen as Kensler's correlated multi-jitter chooses it: x in the
    cell's sub-column pi_x(row) of n, y in its sub-row pi_y(col) of m, pi_x and pi_y permutations of the
    pixel's own. Then a pixel's samples also fall into distinct strata of width 1 / M along x and along y
    (a full grid's 1D projections stratified), which a uniform point of each cell leaves to chance: the
    default under ``independent`` (128x128, scratch) at 16 spp engine_moderate 0.0184 -> 0.0122 (Mitsuba's
    ``multijitter``: 0.0113), engine_cut 0.0228 -> 0.0199, aneurism_sk2 0.0843 -> 0.0707; at 64 spp foot
    0.0125 -> 0.0122. The cells keep their linear permutation, which pairs them with the index strata of
    the quantile offset as a lattice (Kensler's random one for the cells: foot at 64 spp 0.0143 against
    0.0133, the fixed setting)."""
    m, n = strata_grid(spp)
    cell = permuted(pixel, s, m * n, seed, dim)
    m_u = dr.opaque(mi.UInt32, m)
    row = cell // m_u
    col = cell - row * m_u
    sub_x = permuted(pixel, row, n, seed, SUB_CELL_DIMS + 2 * dim)
    sub_y = permuted(pixel, col, m, seed, SUB_CELL_DIMS + 2 * dim + 1)
    # opaque: a new spp does not recompile the kernel
    return mi.Vector2f((mi.Float(col) + (mi.Float(sub_x) + u.x) * dr.opaque(mi.Float, 1.0 / n))
                       * dr.opaque(mi.Float, 1.0 / m),
                       (mi.Float(row) + (mi.Float(sub_y) + u.y) * dr.opaque(mi.Float, 1.0 / m))
                       * dr.opaque(mi.Float, 1.0 / n))


def sensor_ray(sensor, sampler, uv: mi.Point2f):
    """(ray, weight): ``sensor``'s ray differential through film position ``uv`` (in [0, 1]^2 over the crop
    window), its aperture, time and wavelength drawn from ``sampler`` as Mitsuba's render loop draws them."""
    aperture = sampler.next_2d() if sensor.needs_aperture_sample() else mi.Point2f(0.5)
    time = mi.Float(sensor.shutter_open())
    if sensor.shutter_open_time() > 0:
        time += sampler.next_1d() * sensor.shutter_open_time()
    wavelength = sampler.next_1d() if mi.is_spectral else mi.Float(0)
    return sensor.sample_ray_differential(time, wavelength, uv, aperture)


def wavefront_sampler(sensor, spp: int = 0):
    """(sampler, spp): a clone of ``sensor``'s sampler set to ``spp`` samples per pixel (0: its own count),
    all of a pixel's samples in one wavefront, and the count it keeps (``orthogonal`` and ``stratified``
    round to a (prime) square, 8 -> 9: the wavefront must be that count). Seed it for the pass's width."""
    sampler = sensor.sampler().clone()
    if spp:
        sampler.set_sample_count(int(spp))
    spp = int(sampler.sample_count())
    sampler.set_samples_per_wavefront(spp)
    return sampler, spp


def render_stratified(integrator, scene: mi.Scene, sensor, seed: int = 0, spp: int = 0,
                      develop: bool = True, evaluate: bool = True, jitter: bool = True):
    """Render ``scene`` with ``integrator.sample`` as Mitsuba's ``render`` does in one pass, the positions
    of each pixel's samples jittered over its cells (:func:`jittered_offsets`; ``jitter=False``: drawn from
    the sampler, as Mitsuba does). Returns the developed image (``develop``), or an empty tensor with the
    film holding the result."""
    if isinstance(sensor, int):
        sensor = scene.sensors()[sensor]
    film = sensor.film()
    sampler, spp = wavefront_sampler(sensor, spp)
    size = film.crop_size()
    border = film.rfilter().border_size() if film.sample_border() else 0
    size = size + 2 * border
    n_pixels = int(size[0]) * int(size[1])
    width = n_pixels * spp
    if width > MAX_WAVEFRONT:
        raise ValueError(f"{integrator.plugin}: {n_pixels} pixels x {spp} spp = {width} samples in one pass; "
                         f"accepted: at most {MAX_WAVEFRONT} (lower the resolution or the spp)")
    sampler.seed(seed, width)
    film.prepare(integrator.aov_names())

    idx = dr.arange(mi.UInt32, width)
    spp_u = dr.opaque(mi.UInt32, spp)
    pixel = idx // spp_u
    s = idx - pixel * spp_u
    pos = mi.Vector2i()
    pos.y = mi.Int32(pixel // dr.opaque(mi.UInt32, int(size[0])))
    pos.x = mi.Int32(pixel) - pos.y * int(size[0])
    pos += mi.Vector2i(film.crop_offset()) - border
    u = sampler.next_2d()
    pos_f = mi.Vector2f(pos) + (jittered_offsets(pixel, s, spp, seed, u) if jitter else u)
    scale = dr.rcp(mi.ScalarVector2f(film.crop_size()))
    offset = -mi.ScalarVector2f(film.crop_offset()) * scale
    ray, weight = sensor_ray(sensor, sampler, dr.fma(pos_f, scale, offset))
    ray.scale_differential(dr.rsqrt(mi.Float(spp)))

    L, valid, aovs = integrator.sample(scene, sampler, ray, sensor.get_medium(), mi.Bool(True),
                                       strata=PixelStrata(pixel, s, spp, int(seed)))
    block = film.create_block()
    block.set_coalesce(block.coalesce() and spp >= 4)
    value = L * weight
    if mi.is_spectral:
        rgb = mi.spectrum_to_srgb(value, ray.wavelengths)
    elif mi.is_monochromatic:
        rgb = mi.Color3f(value.x)
    else:
        rgb = value
    alpha = dr.select(valid, mi.Float(1), mi.Float(0))
    channels = [rgb.x, rgb.y, rgb.z] + ([alpha] if mi.has_flag(film.flags(), mi.FilmFlags.Alpha) else [])
    block.put(pos_f, channels + [mi.Float(1)] + list(aovs))
    film.put_block(block)
    if not develop:
        return mi.TensorXf([])
    image = film.develop()
    if evaluate:
        dr.eval(image)
    return image


__all__ = ["MAX_WAVEFRONT", "PixelStrata", "SUB_CELL_DIMS", "jittered_offsets", "permuted", "render_stratified",
           "sensor_ray", "strata_grid", "units_mod", "wavefront_sampler"]
