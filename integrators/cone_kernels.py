"""Dr.Jit pieces of Gaussian cone tracing: the pyramid and the sample tables on the device, and the cone.

Everything here is traced into the caller's kernel. Values that change with the scene or a float parameter
live in arrays or opaque scalars, so changing them does not recompile (``dr.opaque``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import drjit as dr
import mitsuba as mi
import numpy as np

from .cone_table import SPLIT_DIVISOR, build_cone_table
from .march import optical_depth
from .medium import R2, TAU_OPAQUE, Box, opaque

SPLIT_TILT = {3: 1.0 - 1.0 / 2.1547, 7: 1.0 - 1.0 / 3.01}  # sub-cone tilt / theta (METHOD 1.7)
AZIMUTHS_DEG = {3: (30.0, 150.0, 270.0), 7: (0.0, 60.0, 120.0, 180.0, 240.0, 300.0)}
#: the near field's length relative to near_field / tan(theta), by split: a split-7 cone's sub-cones are a
#: third of its width, a split-3 cone's about a half, so at the same end the first Gaussians (sigma_0 wide)
#: would fill more of a split-7 sub-cone and blur the dense surfaces it passes by into it. Backpack's floor
#: at 256 spp 0.0302 -> 0.0275, vis_male_moderate's 0.0089 -> 0.0072 (README, table of ideas)
NEAR_GROWTH = {7: SPLIT_DIVISOR[7] / SPLIT_DIVISOR[3]}


class DevicePyramid:
    """All levels of a :class:`~.pyramid.Pyramid` in one flat array, with per-level metadata for gathers."""

    def __init__(self, pyr, box: Box):
        flat, offsets, dims = pyr.flat()
        dims = np.asarray(dims, np.int64).reshape(-1, 3)
        vox = np.asarray(pyr.voxel_size_xyz, np.float64).reshape(-1, 3)
        sig = np.asarray(pyr.sigma, np.float64)
        self.box = box
        self.sigma0 = float(pyr.sigma0)
        self.n_levels = len(sig)
        self.data = mi.Float(np.asarray(flat, np.float32))
        self.off = mi.UInt32(np.asarray(offsets, np.uint32))
        self.n = [mi.UInt32(dims[:, k].astype(np.uint32)) for k in range(3)]
        self.inv_vox = [mi.Float((1.0 / vox[:, k]).astype(np.float32)) for k in range(3)]
        self.inv2sig2 = mi.Float((0.5 / sig ** 2).astype(np.float32))
        self.nbytes = int(flat.nbytes)

    def lookup(self, level, p):
        """tau_s of `level` (UInt32) at world points p: trilinear, clamp-to-edge, Gaussian decay outside."""
        q = dr.clip(p, self.box.lo, self.box.hi)
        fall = dr.exp(-dr.squared_norm(p - q) * dr.gather(mi.Float, self.inv2sig2, level))
        off = dr.gather(mi.UInt32, self.off, level)
        n = [dr.gather(mi.UInt32, self.n[k], level) for k in range(3)]
        i0, i1, f = [], [], []
        for k in range(3):
            u = (q[k] - self.box.lo[k]) * dr.gather(mi.Float, self.inv_vox[k], level) - 0.5
            u = dr.clip(u, 0.0, mi.Float(n[k] - 1))
            fl = dr.floor(u)
            a = mi.UInt32(fl)
            i0.append(a)
            i1.append(dr.minimum(a + 1, n[k] - 1))
            f.append(u - fl)
        nx, nxy = n[0], n[0] * n[1]
        acc = mi.Float(0.0)
        for cz, wz in ((i0[2], 1 - f[2]), (i1[2], f[2])):
            for cy, wy in ((i0[1], 1 - f[1]), (i1[1], f[1])):
                base = off + cy * nx + cz * nxy
                v0 = dr.gather(mi.Float, self.data, base + i0[0])
                v1 = dr.gather(mi.Float, self.data, base + i1[0])
                acc += wz * wy * dr.lerp(v0, v1, f[0])
        return acc * fall


@dataclass
class TableSpec:
    """One cone's sample table inside the concatenated device table."""

    half_angle_deg: float
    split: int
    length: float
    start: int
    s3: int  # first row with 3 sub-cones
    s7: int  # first row with 7 sub-cones
    end: int
    near: float = 0.0  # unfiltered near field [0, near] (world units)
    n_near: int = 0
    n_samples: int = 0


@dataclass
class DeviceTables:
    """Sample tables of several cones, concatenated (METHOD 1.6), uploaded once per set of parameters."""

    specs: dict = field(default_factory=dict)
    rows: dict = field(default_factory=lambda: {k: [] for k in ("pos", "level", "amp", "weight")})

    def add(self, name, half_angle, split, length, sigma0, n_levels, initial_step, near_field, amplitude,
            analytic_first, near_step, r_sigma=2.0, near_min=3.0, spacing=2.5):
        near = 0.0
        if near_field > 0:
            # until the radius reaches near_field sigma_0, and at least near_min sigma_0 out (3: the first
            # Gaussian sample does not reach back over the apex); a split-7 cone until its sub-cones are as
            # wide as a split-3 cone's are there (NEAR_GROWTH)
            grow = NEAR_GROWTH.get(split, 1.0)
            near = min(max(near_field * grow / math.tan(math.radians(half_angle)), near_min) * sigma0, length)
        t = build_cone_table(half_angle, split, length, sigma0=sigma0, initial_step=max(initial_step, near),
                             r_sigma=r_sigma, d_sigma=spacing / 2)
        level = np.minimum(np.asarray(t.level, np.int64), n_levels - 1)
        amp = np.asarray(t.amplitude, float) if amplitude == "paper" else np.ones(len(level))
        weight = np.asarray(t.weight, float).copy()
        if not analytic_first:
            weight[0] = 0.0  # the near field (or nothing) covers [0, first sample]
        start = len(self.rows["pos"])
        for k, v in (("pos", t.position), ("level", level), ("amp", amp), ("weight", weight)):
            self.rows[k].extend(np.asarray(v).tolist())
        n_cones = np.asarray(t.n_cones)
        s3 = start + int(np.sum(n_cones == 1))
        s7 = s3 + int(np.sum(n_cones == 3))
        n_near = int(math.ceil(near / near_step)) if near > 0 else 0
        self.specs[name] = TableSpec(half_angle, split, length, start, s3, s7, start + len(n_cones), near, n_near,
                                     len(n_cones))

    def upload(self):
        r = self.rows
        self.pos = mi.Float(np.asarray(r["pos"] or [0.0], np.float32))
        self.level = mi.UInt32(np.asarray(r["level"] or [0], np.uint32))
        self.amp = mi.Float(np.asarray(r["amp"] or [0.0], np.float32))
        self.weight = mi.Float(np.asarray(r["weight"] or [0.0], np.float32))
        return self


def near_field_depth(medium, p, axis, spec: TableSpec, max_dist, active, kappa=None, occ=None, box=None):
    """Optical depth of the medium's own (unfiltered) extinction on [0, min(near, max_dist)] of the axis.

    Simpson steps of at most spec.near / spec.n_near (:func:`.march.optical_depth`); with `kappa`, also of
    at most kappa / sigma_t, so that the thin dense layer around the apex (where the light scattered) is
    resolved; with an occupancy grid `occ`, empty blocks are leapt over (a thin shadow cone's near field is
    most of its length). The march stops once the depth reaches TAU_OPAQUE, as the Gaussian samples do.
    With ``box`` (a cone from outside the medium's box, e.g. from a floor) it runs only where the axis is
    inside the box: a step across the box's face would miss part of a medium that is not zero there."""
    end = dr.minimum(max_dist, opaque(spec.near))
    start = mi.Float(0.0)
    if box is not None:
        hit, t_in, t_out = box.bbox().ray_intersect(mi.Ray3f(p, axis))
        start = dr.select(hit, dr.maximum(t_in, 0.0), end)
        end = dr.select(hit, dr.minimum(end, t_out), end)
    _, tau, _, _ = optical_depth(medium, mi.Ray3f(p, axis), start, end, active,
                                 step=opaque(spec.near / spec.n_near), tau_max=TAU_OPAQUE, kappa=kappa,
                                 probe_mid=False, occ=occ)
    return tau


def _frac(x):
    return x - dr.floor(x)


def cell_directions(frame, theta, n, u, rotation):
    """One direction in each of the n cells of the cosine-weighted cone of half-angle theta about frame.n.

    The cells carry the split's weights (METHOD 1.7): for 3, three 120 degree sectors (1/3 each); for 7, a
    central disk of weight 1 / (1 + 6 cos a7) and six 60 degree sectors of the ring (cos a7 / (1 + 6 cos
    a7) each), each centred on its sub-cone's azimuth (+ rotation); for 1, the whole cone. Inside a cell
    the direction is uniform in (azimuth, sin^2 of the polar angle), i.e. cosine-weighted; `u` is a 2D
    uniform sample, shifted for each cell by the R2 sequence. The whole cone (n = 1) maps u to the disk of
    directions by the concentric map, without ``rotation``: turning a full circle by u[0] as well would
    fold the sample's strata in two (the penumbra noise of a sun's cone: 0.0216 -> 0.0203 relative on
    engine_cut's floor at 16 spp, scratch)."""
    if n == 1:
        d = mi.warp.square_to_uniform_disk_concentric(mi.Point2f(_frac(u[0]), _frac(u[1])))
        d *= opaque(math.sin(theta))
        return [frame.to_world(mi.Vector3f(d.x, d.y, dr.safe_sqrt(1 - dr.squared_norm(d))))]
    s2 = math.sin(theta) ** 2
    w0 = 1.0 / (1.0 + 6.0 * math.cos(SPLIT_TILT[7] * theta)) if n == 7 else 0.0
    cells = {3: [(a, 120.0, 0.0, 1.0) for a in AZIMUTHS_DEG[3]],
             7: [(0.0, 360.0, 0.0, w0)] + [(a, 60.0, w0, 1.0) for a in AZIMUTHS_DEG[7]]}[n]
    out = []
    for c, (az, width, r0, r1) in enumerate(cells):
        u1, u2 = _frac(u[0] + c * R2[0]), _frac(u[1] + c * R2[1])
        turn = rotation if width < 360.0 else 0.0  # the centre of 7 is a whole circle too
        phi = turn + math.radians(az) + (u1 - 0.5) * math.radians(width)
        sin_t = dr.sqrt(opaque(s2) * (r0 + (r1 - r0) * u2))
        sp, cp = dr.sincos(phi)
        out.append(frame.to_world(mi.Vector3f(sin_t * cp, sin_t * sp, dr.safe_sqrt(1 - sin_t * sin_t))))
    return out


def split_turn(sample):
    """The angle (radians) by which a split cone's pattern turns about its axis: 2 pi x the third value of the
    cone's ``sample`` (x, y, turn, ...), which must be independent of x. Turned by x itself, as x also places
    each direction within its cell, the sub-cones' azimuths about the axis were not uniform (0.75-1.26x
    their mean density for split 3, fixed in the axis' frame: a bias where the occlusion differs across the
    cone, which more samples do not remove)."""
    if len(sample) < 3:
        raise ValueError("cone_transmittance: a split cone's sample needs a third value, the pattern's turn "
                         f"(independent of the first); got {len(sample)} values")
    return sample[2] * (2 * math.pi)


def sampled_sub_directions(frame, theta, n, sample):
    """The directions along which a split cone's n sub-cones run with a cone ``sample`` (x, y, turn): one in
    each cell (:func:`cell_directions`), the pattern turned by :func:`split_turn`. Weighted by their cells'
    weights they are distributed over the cone as its cosine-weighted lobe is."""
    return cell_directions(frame, theta, n, sample, split_turn(sample))


def cone_transmittance(pyr: DevicePyramid, tables: DeviceTables, name: str, medium, p, axis, max_dist, active,
                       kappa=None, split_near=False, occ=None, sample=None, far_sampled=False, outside=False,
                       visible=None, radiance=None, sub_cones: int | None = None, axis_only=False):
    """T_Psi of METHOD 1.5-1.7: trapezoid over the sample table, split into 3 / 7 sub-cones whose
    transmittances are averaged (cosine-weighted for 7); an unfiltered near field first, if the table has one.

    With `sample` (uniform values per lane: x, y and, for a split cone, the turn: :func:`split_turn`) the
    split pattern is turned about the axis by a random angle, and each sub-cone's near field runs along a
    random direction of its cell of the cone
    (:func:`cell_directions`) instead of its axis: the near field, where the medium is marched unfiltered,
    becomes an unbiased estimate of the cone's transmittance there (a homogeneous slab is then exact at
    any half-angle), and the fixed directions of the split, a bias of every pixel, turn into noise that
    averages over the pixel's samples. ``max_dist``: the cone's length (world); from an apex inside the
    box each direction's samples end where it leaves the box (``reach``). ``outside``: the apex may lie
    outside the box (a surface point); the near field then runs only inside the box
    (:func:`near_field_depth`), and from outside the samples run the whole ``max_dist``. ``visible(d)``
    (Bool per lane): the surfaces' ray test along direction d; each sub-cone of a cone split from its apex
    counts only where the test along its own sampled direction passes (a cone that splits further on, or
    not at all, by the test along its one direction), and a cone all of whose directions are hidden is
    not traced. ``sub_cones`` m (a split-3 cone with ``sample`` and ``split_near``): trace only the first m
    of its sub-cones, their mean its transmittance: with the pattern's turn uniform, each sub-cone's direction
    alone is distributed over the whole cone as the cone's lobe is (:func:`sampled_sub_directions`), so the
    mean of any of them is an unbiased estimate of the mean of all three, at m / 3 of their lookups.
    ``axis_only`` (a cone split from its apex, ``split_near``): one sub-cone along the axis itself, with
    the table's sub-cone Gaussians: where the caller has drawn the axis from the measure it integrates over
    (a surface's sky cone, jittered over its cell of the hemisphere), one ray's near field and a sub-cone's
    far field along it; the directions then keep the caller's distribution, where sub-cones spread about
    the axis blur it (beyond a surface's horizon, too)."""
    t = tables.specs[name]
    theta = math.radians(t.half_angle_deg)
    frame = mi.Frame3f(axis)
    rotation = None if sample is None or t.split == 1 else split_turn(sample)

    def sub_dirs(n):
        tilt = SPLIT_TILT[n] * theta
        st, ct = opaque(math.sin(tilt)), opaque(math.cos(tilt))
        dirs = []
        for a in AZIMUTHS_DEG[n]:
            if rotation is None:
                c, s = math.cos(math.radians(a)), math.sin(math.radians(a))
            else:
                s, c = dr.sincos(rotation + math.radians(a))
            dirs.append(frame.to_world(mi.Vector3f(st * c, st * s, ct)))
        return dirs if n == 3 else [axis] + dirs

    def near_depth(d):
        """The near field along d, to the box edge or the cone's length (``max_dist`` where shorter than the
        table's: a cone that ends at a light inside the box)."""
        dist = pyr.box.ray_length(p, d, dr.minimum(opaque(t.length), max_dist))
        return near_field_depth(medium, p, d, t, dist, active, kappa, occ, pyr.box if outside else None)

    inside = mi.Bool(True) if not outside else pyr.box.bbox().contains(p)

    def reach(d):
        """Where the samples along d end: at max_dist, or where d leaves the box if the apex is inside it.
        Each sub-cone ends where its own direction leaves the box: ending them all where the axis does
        drops the matter that the cone still covers beyond it, at a box face that cuts through the
        volume (a CT scan; scratch, an unseen stent scene, AO: 0.040 -> 0.008 relative RMSE)."""
        return dr.select(inside, pyr.box.ray_length(p, d, max_dist), max_dist)

    def run(j0, j1, dirs, acc, last, prev):
        j_end = dr.opaque(mi.UInt32, j1)
        n = len(dirs)
        lim = [reach(d) for d in dirs]

        def cond(j, acc, last, prev):
            alive = (acc[0] < TAU_OPAQUE) & (prev < lim[0])
            for a, r in zip(acc[1:], lim[1:]):
                alive |= (a < TAU_OPAQUE) & (prev < r)
            return active & (j < j_end) & alive

        def body(j, acc, last, prev):
            pos = dr.gather(mi.Float, tables.pos, j)
            lvl = dr.gather(mi.UInt32, tables.level, j)
            amp = dr.gather(mi.Float, tables.amp, j)
            w = dr.gather(mi.Float, tables.weight, j)
            acc, last = list(acc), list(last)
            for c in range(n):
                tau = amp * pyr.lookup(lvl, p + pos * dirs[c])
                acc[c] = dr.select(prev < lim[c], acc[c] + (last[c] + tau) * w, acc[c])
                last[c] = tau
            return j + 1, tuple(acc), tuple(last), pos

        state = (mi.UInt32(dr.opaque(mi.UInt32, j0)), tuple(acc), tuple(last), prev)
        _, acc, last, prev = dr.while_loop(state, cond, body, labels=("j", "acc", "last", "prev"), label="cone")
        return list(acc), list(last), prev

    zero = mi.Float(0.0)
    if split_near and t.n_near > 0 and t.split > 1:
        # a wide cone's near field is not its axis alone: march each sub-cone's axis, and trace the whole
        # table in the final split state, each sub-cone from its own near-field depth
        if axis_only:
            near = dirs = [axis]
        else:
            dirs = sub_dirs(t.split)
            near = dirs if sample is None else sampled_sub_directions(frame, theta, t.split, sample)
            if sub_cones is not None and sample is not None and t.split == 3 and sub_cones < 3:
                near, dirs = near[:sub_cones], dirs[:sub_cones]
        vis = None
        if visible is not None:  # the ray tests first: a cone whose sub-cones the surfaces all hide is not traced
            vis = [visible(d) for d in near]
            active = _any_of(active, vis)
        acc = [near_depth(d) for d in near]
        far = near if far_sampled else dirs
        acc, last, prev = run(t.start, t.end, far, acc, [zero] * len(dirs), mi.Float(0.0))
        return _average(acc, theta, vis, None if radiance is None else [radiance(d) for d in near])
    d = axis if sample is None else cell_directions(frame, theta, 1, sample, None)[0]  # n = 1 takes no turn
    vis = None
    if visible is not None:  # sub-cones that split further on share the one direction's ray test
        vis = visible(d)
        active = mi.Bool(active) & vis
    if t.n_near == 0:
        tau0 = zero
    elif sample is None:
        tau0 = near_field_depth(medium, p, axis, t, reach(axis), active, kappa, occ, pyr.box if outside else None)
    else:
        tau0 = near_depth(d)
    # a cone that never splits runs its Gaussians along its sampled direction too (``far_sampled``): along
    # the fixed axis, the far field of a thin cone (r_sigma 16) is a ray that does not average over the
    # cone, and a sun's penumbra beyond the near field comes out too hard
    far = d if far_sampled and t.s3 == t.end else axis
    acc, last, prev = run(t.start, t.s3, [far], [tau0], [zero], mi.Float(0.0))
    if t.s7 > t.s3:  # 1 -> 3: each sub-cone inherits the single cone's state
        acc, last, prev = run(t.s3, t.s7, sub_dirs(3), acc * 3, last * 3, prev)
    if t.end > t.s7:  # -> 7: the centre takes the mean of the three, outer pairs inherit from one each
        if len(acc) == 3:
            acc = [sum(acc) / 3] + [acc[k // 2] for k in range(6)]
            last = [sum(last) / 3] + [last[k // 2] for k in range(6)]
        else:
            acc, last = acc * 7, last * 7
        acc, last, prev = run(t.s7, t.end, sub_dirs(7), acc, last, prev)
    return _average(acc, theta, None if vis is None else [vis] * len(acc),
                    None if radiance is None else [radiance(d)] * len(acc))


def _any_of(active, masks):
    out = mi.Bool(False)
    for m in masks:
        out |= m
    return mi.Bool(active) & out


def _average(acc, theta, vis=None, radiance=None):
    """Transmittance of the (split) cone from the sub-cones' optical depths (METHOD 1.7 weights); ``vis``
    (Bool per sub-cone) zeroes the sub-cones that a surface hides; ``radiance`` (Color3f per sub-cone, the
    radiance along its direction): the mean of radiance x transmittance over the sub-cones instead."""
    e = [dr.exp(-a) for a in acc]
    if vis is not None:
        e = [dr.select(v, x, 0.0) for v, x in zip(vis, e)]
    if radiance is not None:
        e = [L * x for L, x in zip(radiance, e)]
    if len(e) == 1:
        return e[0]
    if len(e) == 2:  # two of a split-3 cone's sub-cones (``sub_cones``)
        return (e[0] + e[1]) / 2
    if len(e) == 3:
        return (e[0] + e[1] + e[2]) / 3
    c7 = opaque(math.cos(SPLIT_TILT[7] * theta))
    outer = e[1]
    for x in e[2:]:
        outer += x
    return (e[0] + c7 * outer) / (1 + 6 * c7)
