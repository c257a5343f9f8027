"""``volpath_grid``: what ``volpath`` (``max_depth = 2``) computes, with a majorant grid instead of one majorant."""
from __future__ import annotations

from dataclasses import dataclass

import drjit as dr
import mitsuba as mi
import numpy as np

from .lighting import env_radiance
from .march import starts_in_medium
from .medium import extinction
from .scene_lighting import UnsupportedSceneError, find_medium, grid_token, medium_grid

_PLUGIN = "volpath_grid"
#: Emitters of the project's scenes: Mitsuba class name -> plugin name (``cone_light`` is recognized by its flag).
_EMITTERS = {"ConstantBackgroundEmitter": "constant", "EnvironmentMapEmitter": "envmap",
             "DirectionalEmitter": "directional", "PointLight": "point", "SpotLight": "spot"}
#: Ratio tracking plays Russian roulette below this transmittance (survival 1/4, as pbrt-v4).
_RR_BELOW, _RR_SURVIVE = 0.05, 0.25
#: Slack on the block bounds against float32 rounding of the trilinear lookups.
_SLACK = 1e-5


@dataclass
class GridSetup:
    """A scene's medium as the kernel sees it: its box, the block bounds and the medium itself."""

    medium: object          # the mi.Medium: sigma_t, albedo and phase come from its own lookups
    box_min: tuple          # world units
    box_max: tuple
    block_world: tuple      # block edge per axis, world units
    n_blocks: tuple         # blocks per axis (x, y, z)
    majorant: object        # mi.Float, per block: max of sigma_t (per world unit) over the block
    minorant: object        # mi.Float, per block: min of sigma_t over the block
    env: object             # the environment emitter or None
    max_optical_depth: float  # largest majorant x box extent along the longest axis (for reports)


def block_bounds(sigma_t: np.ndarray, block: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-block (max, min) of a trilinearly interpolated (z, y, x) grid, each (bz, by, bx) float32.

    A point of voxel cell i is interpolated from voxels i-1..i+1 (cell-centred samples, clamped at the
    edges), so each bound is taken over the block's voxels dilated by one voxel.
    """
    from .occupancy import block_max, block_min

    hi = block_max(sigma_t, block).astype(np.float64) * (1 + _SLACK)
    lo = block_min(sigma_t, block).astype(np.float64) * (1 - _SLACK)
    return hi.astype(np.float32), np.minimum(lo, hi).astype(np.float32)


def _mis(pdf_a, pdf_b):
    """Power heuristic, as volpath's ``mis_weight`` (0 where undefined)."""
    a, b = pdf_a * pdf_a, pdf_b * pdf_b
    w = a / (a + b)
    return dr.select(dr.isfinite(w), w, 0.0)


class VolpathGridIntegrator(mi.SamplingIntegrator):
    r"""
    .. _integrator-volpath_grid:

    Single scattering with a majorant grid (:monosp:`volpath_grid`)
    ----------------------------------------------------------------

    .. pluginparameters::

     * - max_depth
       - |int|
       - Longest path, as ``volpath``'s: only 2 (single scattering) is implemented. (Default: 2)
     * - hide_emitters
       - |bool|
       - Hide the environment seen directly (through the medium or past it), as ``volpath``'s. (Default: false)
     * - block_size
       - |int|
       - Edge of a majorant block, in voxels of the medium's grid, 1-256. (Default: 8)

    Computes the expectation of ``volpath`` with ``max_depth = 2`` for a scene of one ``heterogeneous`` or
    ``homogeneous`` medium inside a ``cube`` with a ``null`` BSDF (nothing else in the scene), any phase
    function and the emitters ``constant``, ``envmap``, ``directional``, ``cone_light``, ``point`` and ``spot``:

    .. math::

        L = T(0, D) L_e + \int_0^D T(0, s)\, \sigma_s(s) \int p(\omega_i, \omega) T(s, \omega) L_e(\omega)
        \,d\omega\, ds,

    where the first term counts only when ``hide_emitters`` is false. Mitsuba 3.9's ``heterogeneous``
    medium has one majorant, the largest extinction anywhere, so ``volpath`` makes a null collision every
    1 / majorant of path length even in empty space. Here the medium's box is split into blocks of
    ``block_size``\ :sup:`3` voxels, each with the maximum and minimum extinction that trilinear
    interpolation can produce inside it, and rays walk the blocks in order (a 3D DDA), as pbrt-v4 does:

    - the scattering point of the camera ray: delta tracking against each block's majorant (a tentative
      collision is real with probability sigma_t / majorant; below the block's minimum no lookup is needed);
    - at the scattering point, weight sigma_s / sigma_t (the albedo), then as ``volpath``: one emitter
      sampled by ``Scene.sample_emitter_direction`` (next-event estimation) and one direction drawn from the
      phase function toward the environment emitter, combined with the power heuristic (weight 1 for
      delta emitters, which phase sampling never reaches);
    - the transmittance of both to the box edge (or the emitter): residual ratio tracking (Novak et al.
      2014) with the block's minimum as control extinction, ``exp(-min x length)`` times a ratio-tracking
      estimate of the rest, with Russian roulette below a transmittance of 0.05. Unbiased, and exact in a
      homogeneous block.

    Every choice changes the variance only, not the expectation, which is ``volpath``'s for the same
    scene. As ``volpath``, a camera ray that starts inside the box does not see the medium (its first
    surface crossing leaves the cube). Other scenes (surfaces, several media, other emitters) are refused
    with an error naming the plugin. The grid must map onto the cube (checked with random probes: a
    sigma_t above the block's majorant would bias the estimate).
    """

    def __init__(self, props: mi.Properties):
        super().__init__(props)
        self.max_depth = self._int(props, "max_depth", 2, 2, 2)
        self.hide_emitters = bool(props.get("hide_emitters", False))
        self.block_size = self._int(props, "block_size", 8, 1, 256)
        for name in props.keys():
            if name not in ("max_depth", "hide_emitters", "block_size", "rr_depth"):
                raise ValueError(f"{_PLUGIN}: unknown parameter {name!r}; accepted: max_depth (2), hide_emitters, "
                                 "block_size (voxels)")
        self._key, self._setup, self._pins = None, None, None

    @staticmethod
    def _int(props, name, default, lo, hi) -> int:
        v = props.get(name, default)
        if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
            what = "2 (single scattering, what the project's references use)" if name == "max_depth" else \
                f"an integer in [{lo}, {hi}]"
            raise ValueError(f"{_PLUGIN}: parameter {name!r} = {v!r}; accepted: {what}")
        return int(v)

    def to_string(self):
        return (f"VolpathGridIntegrator[max_depth={self.max_depth}, hide_emitters={self.hide_emitters}, "
                f"block_size={self.block_size}]")

    def aov_names(self):
        return []

    def traverse(self, callback):
        pass

    # ------------------------------------------------------------ set-up (host, once per scene)

    def _prepare(self, scene) -> GridSetup:
        shape, medium = find_medium(scene, _PLUGIN)
        # rebuilt when the grid changes (grid_token: also after an update through mi.traverse) or the scene's
        # emitters do; the pinned objects keep their ids and variable indices from being reused
        token = grid_token(scene, _PLUGIN)
        emitters = tuple(scene.emitters())
        key = None if token is None else (token[0], tuple(id(e) for e in emitters), self.block_size)
        if key is None or key != self._key:
            self._setup, self._key = self._build(scene, shape, medium), key
            self._pins = (token, emitters)
        return self._setup

    def _build(self, scene, shape, medium) -> GridSetup:
        # find_medium (in _prepare) has refused any other shape, naming it
        env = None
        for e in scene.emitters():
            name = "cone_light" if getattr(e, "is_cone_light", False) else _EMITTERS.get(e.class_name())
            if name is None:
                raise UnsupportedSceneError(f"{_PLUGIN}: emitter {e.class_name()} ({e.id()}) is not supported; "
                                            "supported: constant, envmap, directional, cone_light, point, spot")
            if name in ("constant", "envmap"):
                env = e
        grid = medium_grid(scene, _PLUGIN)
        hi, lo = block_bounds(grid.sigma_t, self.block_size)
        nz, ny, nx = hi.shape
        ext = np.subtract(grid.box_max, grid.box_min)
        block_world = tuple(float(e / n * self.block_size) for e, n in zip(ext, grid.dims_xyz))
        g = GridSetup(medium=medium, box_min=grid.box_min, box_max=grid.box_max, block_world=block_world,
                      n_blocks=(nx, ny, nz), majorant=mi.Float(hi.ravel()), minorant=mi.Float(lo.ravel()),
                      env=env, max_optical_depth=float(grid.sigma_t.max() * ext.max()))
        _check_bounds(g)
        return g

    # ------------------------------------------------------------ render

    def sample(self, scene, sampler, ray, medium=None, active=True):
        g = self._prepare(scene)
        active = mi.Bool(active)
        o, d = mi.Point3f(ray.o), mi.Vector3f(ray.d)
        box = mi.BoundingBox3f(g.box_min, g.box_max)
        hit, t0, t1 = box.ray_intersect(mi.Ray3f(o, d))
        # volpath meets the medium by entering the cube from outside, or from its start where the sensor
        # names the medium it is in (Mitsuba's convention; ``medium`` is the sensor's, None or null for none)
        enters = active & hit & ((t0 > 0) | starts_in_medium(medium)) & (t1 > dr.maximum(t0, 0.0))
        t0 = dr.maximum(t0, 0.0)
        scattered, t = _delta_track(g, sampler, o, d, t0, t1, enters)

        L = mi.Color3f(0.0)
        if g.env is not None and not self.hide_emitters:
            L += _escaped(g.env, d, active & ~scattered)

        mei = dr.zeros(mi.MediumInteraction3f)
        mei.p = o + t * d
        mei.t = t
        mei.time = ray.time
        mei.wavelengths = ray.wavelengths
        mei.wi = -d
        mei.sh_frame = mi.Frame3f(mei.wi)
        sigma_s, _, sigma_t = g.medium.get_scattering_coefficients(mei, scattered)
        albedo = dr.select(scattered & (sigma_t > 0), sigma_s / sigma_t, 0.0)
        phase = g.medium.phase_function()
        ctx = mi.PhaseFunctionContext(sampler)

        # next-event estimation: one emitter, as Scene.sample_emitter_direction draws it
        ds, em_weight = scene.sample_emitter_direction(mei, sampler.next_2d(scattered), False, scattered)
        p_val, p_pdf = phase.eval_pdf(ctx, mei, ds.d, scattered)
        lit = scattered & (ds.pdf > 0) & dr.any(p_val * em_weight > 0)
        T = _ratio_track(g, sampler, mei.p, ds.d, dr.minimum(_exit(box, mei.p, ds.d), ds.dist), lit)
        w = dr.select(ds.delta, 1.0, _mis(ds.pdf, p_pdf))
        L += dr.select(lit, albedo * p_val * em_weight * (w * T), 0.0)

        # phase sampling toward the environment (delta emitters are never hit)
        if g.env is not None:
            wo, p_weight, p_pdf2 = phase.sample(ctx, mei, sampler.next_1d(scattered), sampler.next_2d(scattered),
                                                scattered)
            ok = scattered & (p_pdf2 > 0)
            ds2 = dr.zeros(mi.DirectionSample3f)
            ds2.d = wo
            ds2.emitter = mi.EmitterPtr(g.env)
            e_pdf = scene.pdf_emitter_direction(mei, ds2, ok)
            Le = _escaped(g.env, wo, ok)
            ok &= dr.any(p_weight * Le > 0)
            T2 = _ratio_track(g, sampler, mei.p, wo, _exit(box, mei.p, wo), ok)
            L += dr.select(ok, albedo * p_weight * Le * (_mis(p_pdf2, e_pdf) * T2), 0.0)

        valid = scattered | mi.Bool((g.env is not None) and not self.hide_emitters)
        return mi.Spectrum(L), valid, []


def _check_bounds(g: GridSetup, n: int = 1 << 14, seed: int = 3) -> None:
    """The medium's own sigma_t must lie within its block's bounds (else the grid does not map onto the box)."""
    rng = np.random.default_rng(seed)
    u = rng.random((n, 3))
    pts = np.array(g.box_min) + u * np.subtract(g.box_max, g.box_min)
    mei = dr.zeros(mi.MediumInteraction3f, n)
    mei.p = mi.Point3f(pts[:, 0], pts[:, 1], pts[:, 2])
    _, _, sig = g.medium.get_scattering_coefficients(mei)
    sig = np.array(sig)
    sig = np.broadcast_to(sig[0] if sig.ndim == 2 else sig, (n,))  # a homogeneous medium: one value
    hi, lo = (np.broadcast_to(np.array(x), (n,)) for x in _bounds_at(g, mei.p))
    tol = 1e-4 * max(1e-30, float(np.max(hi)))
    bad = (sig > hi + tol) | (sig < lo - tol)
    if np.any(bad):
        i = int(np.argmax(bad))
        raise UnsupportedSceneError(f"{_PLUGIN}: the medium's sigma_t {sig[i]:.6g} at {tuple(pts[i])} lies outside "
                                    f"its majorant block's bounds [{lo[i]:.6g}, {hi[i]:.6g}]: the sigma_t grid does "
                                    "not map onto its cube's box; give the gridvolume a `to_world` that maps the "
                                    "unit cube onto the cube's box")


# ---------------------------------------------------------------------- kernel pieces


def _block_index(g: GridSetup, idx):
    nx, ny, _ = g.n_blocks
    return mi.UInt32((idx.z * ny + idx.y) * nx + idx.x)


def _bounds_at(g: GridSetup, p):
    """(majorant, minorant) of the block holding world point ``p``."""
    u = (p - mi.Point3f(g.box_min)) / mi.Vector3f(g.block_world)
    idx = dr.clip(mi.Vector3i(dr.floor(u)), mi.Vector3i(0), mi.Vector3i(g.n_blocks) - 1)
    i = _block_index(g, idx)
    return dr.gather(mi.Float, g.majorant, i), dr.gather(mi.Float, g.minorant, i)


def _exit(box, p, d):
    """Distance from ``p`` (inside the box) along ``d`` to the box's edge."""
    hit, _, t1 = box.ray_intersect(mi.Ray3f(p, d))
    return dr.select(hit & (t1 > 0), t1, 0.0)  # a point on the box's face, leaving: no medium ahead


def _dda_start(g: GridSetup, o, d, t0):
    """(block index, t of the next block boundary per axis, t per block per axis, step per axis) of the
    ray ``o + t d`` from ``t = t0``."""
    h = mi.Vector3f(g.block_world)
    lo = mi.Point3f(g.box_min)
    u = (o + t0 * d - lo) / h
    idx = dr.clip(mi.Vector3i(dr.floor(u)), mi.Vector3i(0), mi.Vector3i(g.n_blocks) - 1)
    pos = d > 0
    step = dr.select(pos, mi.Vector3i(1), mi.Vector3i(-1))
    plane = lo + mi.Vector3f(idx + dr.select(pos, mi.Vector3i(1), mi.Vector3i(0))) * h
    moving = d != 0
    t_next = dr.select(moving, (plane - o) / dr.select(moving, d, 1.0), dr.inf)
    t_step = dr.select(moving, h / dr.abs(dr.select(moving, d, 1.0)), dr.inf)
    return idx, t_next, t_step, step


def _segment(g: GridSetup, idx, t_next, t1, run):
    """(majorant, minorant, t where the ray leaves the block or reaches t1) of the current block."""
    i = _block_index(g, idx)
    t_end = dr.minimum(dr.minimum(dr.minimum(t_next.x, t_next.y), t_next.z), t1)
    return dr.gather(mi.Float, g.majorant, i, run), dr.gather(mi.Float, g.minorant, i, run), t_end


def _dda_cross(g: GridSetup, cross, idx, t_next, t_step, step, t_end, t1):
    """Where ``cross``: step into the neighbouring block across the nearest boundary. Returns (idx, t_next,
    done), done where a crossing reached ``t1`` or left the grid."""
    ax = (t_next.x <= t_next.y) & (t_next.x <= t_next.z)
    ay = ~ax & (t_next.y <= t_next.z)
    az = ~ax & ~ay
    move = mi.Vector3i(dr.select(ax, step.x, 0), dr.select(ay, step.y, 0), dr.select(az, step.z, 0))
    idx2 = idx + move
    t_next2 = t_next + mi.Vector3f(dr.select(ax, t_step.x, 0.0), dr.select(ay, t_step.y, 0.0),
                                   dr.select(az, t_step.z, 0.0))
    inside = dr.all((idx2 >= 0) & (idx2 < mi.Vector3i(g.n_blocks)))
    return (dr.select(cross, idx2, idx), dr.select(cross, t_next2, t_next),
            cross & ((t_end >= t1) | ~inside))


def _collision_t(t, tau, rate):
    """Where the optical depth ``tau`` left is spent at ``rate`` (per world unit) from ``t``; inf where the
    rate is 0 (an empty block: no collision, whatever ``tau``; a division would give -inf or NaN there)."""
    return dr.select(rate > 0, t + tau / dr.select(rate > 0, rate, 1.0), dr.inf)


def _spend(tau, rate, length):
    """The optical depth left after ``length`` at ``rate`` without a collision; never negative (a rounding
    below 0 made the next empty block's ``tau / 0`` a collision at -inf and the sample NaN)."""
    return dr.maximum(tau - rate * length, 0.0)


def _delta_track(g: GridSetup, sampler, o, d, t0, t1, active):
    """Free-flight sampling from ``t0`` to ``t1``: (real collision found, its t). Delta tracking per block."""
    idx, t_next, t_step, step = _dda_start(g, o, d, t0)
    tau = -dr.log(1.0 - sampler.next_1d(active))

    def cond(run, hit, t, tau, idx, t_next, sampler):
        return run

    def body(run, hit, t, tau, idx, t_next, sampler):
        maj, mnr, t_end = _segment(g, idx, t_next, t1, run)
        t_c = _collision_t(t, tau, maj)
        collide = run & (t_c < t_end)
        # tentative collision: real with probability sigma_t / majorant (always below the block's minimum)
        u = sampler.next_1d(collide) * maj
        sure = u < mnr
        real = collide & (sure | (u < extinction(g.medium, o + t_c * d, collide & ~sure)))
        hit |= real
        t = dr.select(collide, t_c, t)
        tau = dr.select(collide, -dr.log(1.0 - sampler.next_1d(collide & ~real)), tau)
        # no collision in this block: move on, spending the block's optical depth
        cross = run & ~collide
        tau = dr.select(cross, _spend(tau, maj, t_end - t), tau)
        t = dr.select(cross, t_end, t)
        idx, t_next, done = _dda_cross(g, cross, idx, t_next, t_step, step, t_end, t1)
        run &= ~real & ~done
        return run, hit, t, tau, idx, t_next, sampler

    _, hit, t, _, _, _, _ = dr.while_loop(
        (mi.Bool(active), mi.Bool(False), mi.Float(t0), tau, idx, t_next, sampler), cond, body,
        labels=("run", "hit", "t", "tau", "idx", "t_next", "sampler"), label="volpath_grid_delta")
    return hit, t


def _ratio_track(g: GridSetup, sampler, o, d, t1, active):
    """Transmittance estimate along ``o + t d``, ``0 <= t <= t1``: residual ratio tracking per block.

    In a block of bounds [mnr, maj]: exp(-mnr x length) (the control) times (1 - (sigma_t - mnr) /
    (maj - mnr)) at each tentative collision of rate maj - mnr. Russian roulette below _RR_BELOW.
    """
    idx, t_next, t_step, step = _dda_start(g, o, d, mi.Float(0.0))
    tau = -dr.log(1.0 - sampler.next_1d(active))

    def cond(run, T, t, tau, idx, t_next, sampler):
        return run

    def body(run, T, t, tau, idx, t_next, sampler):
        maj, mnr, t_end = _segment(g, idx, t_next, t1, run)
        res = maj - mnr
        t_c = _collision_t(t, tau, res)
        collide = run & (t_c < t_end)
        t_new = dr.select(collide, t_c, t_end)
        T *= dr.exp(-mnr * (t_new - t))
        sig = extinction(g.medium, o + t_c * d, collide)
        T = dr.select(collide, T * dr.clip(1.0 - (sig - mnr) / res, 0.0, 1.0), T)
        # Russian roulette on a small transmittance
        roulette = run & (T < _RR_BELOW)
        survive = sampler.next_1d(roulette) < _RR_SURVIVE
        T = dr.select(roulette, dr.select(survive, T / _RR_SURVIVE, 0.0), T)
        tau = dr.select(collide, -dr.log(1.0 - sampler.next_1d(collide)), _spend(tau, res, t_new - t))
        idx, t_next, done = _dda_cross(g, run & ~collide, idx, t_next, t_step, step, t_end, t1)
        run &= (T > 0) & ~done
        return run, T, t_new, tau, idx, t_next, sampler

    _, T, _, _, _, _, _ = dr.while_loop(
        (mi.Bool(active), mi.Float(1.0), mi.Float(0.0), tau, idx, t_next, sampler), cond, body,
        labels=("run", "T", "t", "tau", "idx", "t_next", "sampler"), label="volpath_grid_ratio")
    return dr.select(active, T, 0.0)


def _escaped(env, d, active):
    """Radiance of the environment seen along ``d``, zero on inactive lanes (eval need not zero them)."""
    return dr.select(active, env_radiance(env, d, active), 0.0)


__all__ = ["VolpathGridIntegrator", "block_bounds"]
