"""The "extinction coefficient volume": a Gaussian-filtered mip pyramid of tau_s (METHOD.md 1.4), in numpy.

Geometry. The input ``sigma_t`` has numpy shape (z, y, x) and voxel spacing ``spacing_xyz``. Its box is
[0, W] with W = dims_xyz * spacing_xyz (world units). Input voxel i has its centre at (i + 0.5) * spacing.
Every pyramid level covers exactly the same box: level l has ``dims_l`` voxels per axis, of size
``W / dims_l`` (so nearly, not exactly, cubic), with centres at (i + 0.5) * W / dims_l.

* dims_0 = ceil(W / base_voxel) per axis, and dims_{l+1} = ceil(dims_l / 2).
* By default levels are added until the coarsest has max dim <= 2, with at most 12 levels.
* Nominal widths: sigma_l = 2^l sigma0 (world units). By default sigma0 = base_voxel, which itself
  defaults to min(spacing_xyz). For the paper's setup (sigma0 = 1 world unit on a 128^3 grid), pass
  ``base_voxel = max(W)/128`` and ``sigma0=1``.

Filtering (the authors' ``gen_extcoefvol_*.comp``). Level 0 at the voxel centre c is

    v_0(c) = sum_{k in {-3..3}^3} w(k) f_in(c + sigma0 k),   w(k) = exp(-|k|^2/2) / (sum_k exp(-|k|^2/2)).

``f_in`` is the input field, fetched trilinearly (clamp-to-edge inside the box, 0 outside it). Level l
>= 1 uses the same 7^3 normalized kernel with sigma_l, applied to the trilinear fetch of level l-1 at
the centres of level l. The tap weights are normalized over all 343 taps, including those that fall
outside the box, so values near the border drop toward 0.

* mode "opacity" (the paper): f_in = alpha = 1 - exp(-sigma_t). This is the opacity of one world unit:
  the TF alpha read as opacity per unit length, with tau = -ln(1 - alpha). Every level is filtered in
  opacity and then converted with tau_s = -ln(1 - min(v, 1 - 1e-7)).
* mode "extinction": f_in = sigma_t, with no conversion (better for presets: linear, mass-preserving).
* mode "geometric": per level the geometric mean of the two modes' tau_s, which lies between them: a thin
  dense sheet, whose opacity averaged over a Gaussian wider than it is that of a sparse cloud (a cone that
  crosses it sees through at e^-1 per voxel of its thickness, however dense), keeps more of its depth; a
  surface the Gaussian only partly covers is over-counted less than by extinction filtering (Jensen).

Level 0 as the data (``level0="data"``). Level 0 may instead hold the extinction itself, resampled
trilinearly to the level-0 grid (the identity where the grids coincide), unfiltered and unconverted; the
levels above are still filtered from the filtered level 0, so their widths (``effective_sigma``) do not
change. A cone whose first Gaussians are much narrower than its cross-section (``r_sigma`` 16, each sample
along a sampled direction of the cone) then reads the medium as its unfiltered near field does; filtered,
the one-voxel blur of a dense region spreads onto the clear lines beside it, and an eye inside a dense
medium, which looks out through such gaps, saw the far field too dark.

Separable implementation. Trilinear interpolation is a tensor product of 1D hat functions, the
inside-box test is a product of per-axis tests, and w(k) = w1(kx) w1(ky) w1(kz). So the 343-tap
operator factors exactly into M_z (x) M_y (x) M_x. Here M_a[o, i] = sum_k w1(k) [0 <= t <= W_a]
hat_i(t), with t = c_o + k sigma, is a 1D linear-interpolated 7-tap filter and resampler
(n_out x n_in) with a narrow band. Each level is then three matrix products along the axes (BLAS on
blocks of 64 output rows and their band of input columns). A 256^3 volume to a 256^3 base builds all
8 levels in about 1-2 s on 2 cores. The tests compare it with a direct 343-tap evaluation.

Lookup (what the integrator ports to Dr.Jit; :func:`lookup_trilinear`). For a world point p and a
level l (voxel size v, dims n, box [0, W]):

    q = clamp(p, 0, W);  d2 = |q - p|^2
    u = q / v - 0.5                      (per axis, continuous texel coordinate)
    i0 = floor(u);  f = u - i0;  i1 = i0 + 1;  i0, i1 clamped to [0, n-1]   (clamp-to-edge)
    value = trilinear(grid_l, i0, i1, f) * exp(-d2 / (2 sigma_l^2))

Outside the box this is the clamped value times the Gaussian falloff of the ``CONSIDER_BORDERS``
branch (METHOD 1.4), with sigma_l = 2^l sigma0 in world units.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["Pyramid", "build_pyramid", "lookup_trilinear", "measure_effective_sigma", "MAX_LEVELS",
           "OPACITY_CLIP"]

MAX_LEVELS = 12
#: opacity values are clipped to this before -ln(1 - v), so fully opaque regions give finite tau_s
OPACITY_CLIP = 1.0 - 1e-7
_TAPS = np.arange(-3, 4, dtype=np.float64)
_W1 = np.exp(-0.5 * _TAPS ** 2) / np.exp(-0.5 * _TAPS ** 2).sum()


@dataclass
class Pyramid:
    """Mip pyramid of tau_s (extinction per world unit) with nominal Gaussian widths sigma_l = 2^l sigma0.

    - ``levels``: list of float32 arrays (z, y, x). Level l is tau_s at the voxel centres of level l.
    - ``voxel_size_xyz``: voxel size per axis of each level (world units) = world size / dims.
    - ``sigma``: nominal sigma_l = 2^l sigma0 (world units), the width the cone table assumes.
    - ``sigma0``, ``box_min_xyz`` = (0, 0, 0), ``box_max_xyz`` = the world size, ``mode``.
    - ``level0``: "filtered", or "data" where level 0 is the extinction itself (its width 0, not sigma0).
    """

    levels: list[np.ndarray]
    voxel_size_xyz: list[tuple[float, float, float]]
    sigma: list[float]
    sigma0: float
    box_min_xyz: tuple[float, float, float]
    box_max_xyz: tuple[float, float, float]
    mode: str
    level0: str = "filtered"

    @property
    def n_levels(self) -> int:
        return len(self.levels)

    def dims_xyz(self, level: int) -> tuple[int, int, int]:
        z, y, x = self.levels[level].shape
        return (x, y, z)

    def flat(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """All levels in one float32 1D array for Dr.Jit gathers.

        Returns (data, offsets, dims). ``offsets[l]`` (int64) is the index of level l's first voxel.
        ``dims[l]`` (int64, shape (n_levels, 3)) is (nx, ny, nz). Voxel (ix, iy, iz) of level l is
        ``data[offsets[l] + (iz * ny + iy) * nx + ix]``, with x fastest.
        """
        sizes = np.array([lv.size for lv in self.levels], dtype=np.int64)
        offsets = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)
        dims = np.array([self.dims_xyz(l) for l in range(self.n_levels)], dtype=np.int64)
        data = np.concatenate([np.ascontiguousarray(lv, dtype=np.float32).ravel() for lv in self.levels])
        return data, offsets, dims

    def effective_sigma(self, level: int) -> float:
        """Cumulative Gaussian width of level ``level`` (world units): sigma0 sqrt(sum_{j<=l} 4^j).

        Each level filters the previous one again, so the widths add in quadrature: 1, 2.24, 4.58, 9.22
        sigma0 for l = 0..3, not 2^l (METHOD 1.4 caveat). The trilinear fetches and the discrete 7-tap
        kernel widen it a little more; :func:`measure_effective_sigma` measures it. With ``level0="data"``
        level 0 is unfiltered (0) and the levels above keep these widths.
        """
        if not 0 <= level < self.n_levels:
            raise ValueError(f"pyramid.effective_sigma: level must be in [0, {self.n_levels - 1}], got {level}")
        if level == 0 and self.level0 == "data":
            return 0.0  # the data itself (its trilinear reconstruction aside)
        return float(self.sigma0 * math.sqrt(sum(4.0 ** j for j in range(level + 1))))


def _axis_operator(n_in: int, extent: float, n_out: int, sigma: float) -> np.ndarray:
    """1D operator M (n_out, n_in): 7 taps at c_o + k sigma, trilinear (hat) fetch, 0 outside [0, extent]."""
    h_in = extent / n_in
    centres = (np.arange(n_out) + 0.5) * (extent / n_out)
    t = centres[:, None] + sigma * _TAPS[None, :]                      # (n_out, 7) tap positions
    w = np.where((t >= 0.0) & (t <= extent), _W1[None, :], 0.0)
    u = t / h_in - 0.5
    i0 = np.floor(u)
    f = u - i0
    i0 = i0.astype(np.int64)
    j0, j1 = np.clip(i0, 0, n_in - 1), np.clip(i0 + 1, 0, n_in - 1)
    m = np.zeros((n_out, n_in))
    rows = np.repeat(np.arange(n_out)[:, None], 7, axis=1)
    np.add.at(m, (rows, j0), w * (1.0 - f))
    np.add.at(m, (rows, j1), w * f)
    return m


def _band_blocks(m: np.ndarray, block: int = 64) -> list[tuple[slice, slice, np.ndarray]]:
    """Split a banded (n_out, n_in) operator into row blocks with their non-zero column range."""
    out = []
    for r0 in range(0, m.shape[0], block):
        sub = m[r0:r0 + block]
        cols = np.flatnonzero(np.any(sub != 0.0, axis=0))
        if cols.size == 0:
            continue  # all taps outside the box: rows stay 0
        c0, c1 = int(cols[0]), int(cols[-1]) + 1
        out.append((slice(r0, r0 + sub.shape[0]), slice(c0, c1),
                    np.ascontiguousarray(sub[:, c0:c1], dtype=np.float32)))
    return out


def _apply_separable(a: np.ndarray, mz: np.ndarray, my: np.ndarray, mx: np.ndarray) -> np.ndarray:
    """(M_z (x) M_y (x) M_x) a for a (z, y, x) float32 array: per-axis BLAS products on the band blocks."""
    nz, ny, nx = a.shape
    t = np.zeros((mz.shape[0], ny * nx), dtype=np.float32)
    a2 = a.reshape(nz, ny * nx)
    for rows, cols, sub in _band_blocks(mz):
        t[rows] = sub @ a2[cols]
    a = t.reshape(mz.shape[0], ny, nx)
    t = np.zeros((a.shape[0], my.shape[0], nx), dtype=np.float32)
    blocks = _band_blocks(my)
    for z in range(a.shape[0]):  # per slab: faster than a broadcast matmul
        for rows, cols, sub in blocks:
            t[z, rows] = sub @ a[z, cols]
    a2 = t.reshape(-1, nx)
    t = np.zeros((a2.shape[0], mx.shape[0]), dtype=np.float32)
    for rows, cols, sub in _band_blocks(mx):
        t[:, rows] = a2[:, cols] @ sub.T
    return t.reshape(a.shape[0], my.shape[0], mx.shape[0])


def _filter(a: np.ndarray, world_xyz, dims_out_xyz, sigma: float) -> np.ndarray:
    nz, ny, nx = a.shape
    mx = _axis_operator(nx, world_xyz[0], dims_out_xyz[0], sigma)
    my = _axis_operator(ny, world_xyz[1], dims_out_xyz[1], sigma)
    mz = _axis_operator(nz, world_xyz[2], dims_out_xyz[2], sigma)
    return _apply_separable(a, mz, my, mx)


def _positive(name: str, v) -> float:
    try:
        f = float(v)
    except (TypeError, ValueError):
        raise ValueError(f"pyramid.build_pyramid: {name} must be a number > 0, got {v!r}") from None
    if not (math.isfinite(f) and f > 0):
        raise ValueError(f"pyramid.build_pyramid: {name} must be a finite number > 0, got {v!r}")
    return f


def _level_dims(dims0_xyz: np.ndarray, n_levels: int | None) -> list[np.ndarray]:
    dims = [dims0_xyz]
    while len(dims) < (MAX_LEVELS if n_levels is None else n_levels):
        if n_levels is None and dims[-1].max() <= 2:
            break
        dims.append(np.maximum(1, -(-dims[-1] // 2)))
    return dims


def build_pyramid(sigma_t: np.ndarray, spacing_xyz, base_voxel: float | None = None, mode: str = "opacity",
                  n_levels: int | None = None, sigma0: float | None = None, opacity_length: float | None = None,
                  level0: str = "filtered") -> Pyramid:
    """Build the Gaussian tau_s pyramid of ``sigma_t`` (METHOD 1.4; definitions in the module docstring).

    Parameters
    ----------
    sigma_t: (z, y, x) array of extinction per world unit (>= 0, finite).
    spacing_xyz: input voxel size (x, y, z) in world units.
    base_voxel: target level-0 voxel size (world units). The default is min(spacing_xyz). The actual
        size per axis is world_size / ceil(world_size / base_voxel), to fit the box exactly.
    mode: "opacity" (paper: filter 1 - exp(-sigma_t), then -ln(1 - .)), "extinction" (filter sigma_t) or
        "geometric" (their geometric mean per level).
    n_levels: number of levels. The default adds levels until the max dim is <= 2, at most 12.
    sigma0: level-0 Gaussian width in world units (default: base_voxel). The cone table must use the
        same sigma0.
    opacity_length: the length (world units) whose opacity modes "opacity" and "geometric" filter
        (default 1: one world unit, the paper's).
    level0: "filtered" (the paper: level 0 filtered like every level) or "data" (the extinction itself,
        resampled to the level-0 grid; the levels above unchanged). See the module docstring.

    Raises ValueError naming the parameter on bad input.
    """
    where = "pyramid.build_pyramid"
    if not isinstance(sigma_t, np.ndarray) or sigma_t.ndim != 3 or sigma_t.size == 0:
        raise ValueError(f"{where}: sigma_t must be a non-empty 3D numpy array (z, y, x), got "
                         f"{getattr(sigma_t, 'shape', type(sigma_t))}")
    if not np.issubdtype(sigma_t.dtype, np.number) or np.issubdtype(sigma_t.dtype, np.complexfloating):
        raise ValueError(f"{where}: sigma_t must be a real numeric array, got dtype {sigma_t.dtype}")
    tau = np.asarray(sigma_t, dtype=np.float32)
    if not np.all(np.isfinite(tau)) or tau.min() < 0:
        raise ValueError(f"{where}: sigma_t must be finite and >= 0 (extinction per world unit)")
    try:
        spacing = np.array([float(s) for s in spacing_xyz])
    except (TypeError, ValueError):
        raise ValueError(f"{where}: spacing_xyz must be 3 numbers > 0, got {spacing_xyz!r}") from None
    if spacing.shape != (3,) or not np.all(np.isfinite(spacing) & (spacing > 0)):
        raise ValueError(f"{where}: spacing_xyz must be 3 finite numbers > 0, got {spacing_xyz!r}")
    if mode not in ("opacity", "extinction", "geometric"):
        raise ValueError(f"{where}: mode must be 'opacity', 'extinction' or 'geometric', got {mode!r}")
    if level0 not in ("filtered", "data"):
        raise ValueError(f"{where}: level0 must be 'filtered' or 'data', got {level0!r}")
    if n_levels is not None and (isinstance(n_levels, bool) or not isinstance(n_levels, (int, np.integer))
                                 or not 1 <= n_levels <= MAX_LEVELS):
        raise ValueError(f"{where}: n_levels must be None or an int in [1, {MAX_LEVELS}], got {n_levels!r}")
    base = float(spacing.min()) if base_voxel is None else _positive("base_voxel", base_voxel)
    s0 = base if sigma0 is None else _positive("sigma0", sigma0)

    world = np.array(tau.shape[::-1], dtype=np.float64) * spacing          # (x, y, z)
    dims0 = np.maximum(1, np.ceil(np.round(world / base, 9))).astype(np.int64)
    if np.prod(dims0) > 2 ** 31:
        raise ValueError(f"{where}: base_voxel {base} gives a level-0 grid {tuple(dims0)} over 2^31 voxels; "
                         "use a larger base_voxel")
    all_dims = _level_dims(dims0, n_levels)

    # opacity of a segment of `opacity_length` (the paper: one world unit, which is one voxel for its data)
    ol = 1.0 if opacity_length is None else float(opacity_length)

    def filtered(field):
        out = []
        for l, dims in enumerate(all_dims):
            field = _filter(field, world, dims, s0 * 2.0 ** l)
            out.append(field)
        return out

    if mode == "extinction":
        values = filtered(tau)
    else:
        values = [(-np.log1p(-np.clip(v, 0.0, OPACITY_CLIP)) / ol).astype(np.float32)
                  for v in filtered(-np.expm1(-tau * ol))]
        if mode == "geometric":
            values = [np.sqrt(v * e).astype(np.float32) for v, e in zip(values, filtered(tau))]
    if level0 == "data":  # sigma 0: the 7 taps coincide, a trilinear resample (exact on the same grid)
        values[0] = _filter(tau, world, all_dims[0], 0.0)
    return Pyramid(
        levels=values,
        voxel_size_xyz=[tuple(float(w / d) for w, d in zip(world, dims)) for dims in all_dims],
        sigma=[s0 * 2.0 ** l for l in range(len(all_dims))],
        sigma0=s0, box_min_xyz=(0.0, 0.0, 0.0), box_max_xyz=tuple(float(w) for w in world), mode=mode,
        level0=level0,
    )


def lookup_trilinear(pyr: Pyramid, level: int, points_xyz) -> np.ndarray:
    """tau_s of ``level`` at world points (..., 3) (x, y, z): the reference for the Dr.Jit port.

    Trilinear interpolation with voxel-centred texels and clamp-to-edge. Outside the box the value at
    the clamped point is multiplied by exp(-d^2 / (2 sigma_l^2)), with d the distance to the box
    (the exact steps are in the module docstring). Returns float64 values of shape points.shape[:-1].
    """
    if not 0 <= level < pyr.n_levels:
        raise ValueError(f"pyramid.lookup_trilinear: level must be in [0, {pyr.n_levels - 1}], got {level}")
    p = np.asarray(points_xyz, dtype=np.float64)
    if p.shape[-1:] != (3,):
        raise ValueError(f"pyramid.lookup_trilinear: points_xyz must have shape (..., 3), got {p.shape}")
    grid = pyr.levels[level]
    n = np.array(pyr.dims_xyz(level))
    v = np.array(pyr.voxel_size_xyz[level])
    lo, hi = np.array(pyr.box_min_xyz), np.array(pyr.box_max_xyz)
    q = np.clip(p, lo, hi)
    d2 = np.sum((q - p) ** 2, axis=-1)
    u = (q - lo) / v - 0.5
    i0 = np.floor(u)
    f = u - i0
    i0 = i0.astype(np.int64)
    j0, j1 = np.clip(i0, 0, n - 1), np.clip(i0 + 1, 0, n - 1)
    out = np.zeros(p.shape[:-1])
    for cz in (0, 1):
        iz, wz = (j1[..., 2], f[..., 2]) if cz else (j0[..., 2], 1 - f[..., 2])
        for cy in (0, 1):
            iy, wy = (j1[..., 1], f[..., 1]) if cy else (j0[..., 1], 1 - f[..., 1])
            for cx in (0, 1):
                ix, wx = (j1[..., 0], f[..., 0]) if cx else (j0[..., 0], 1 - f[..., 0])
                out += wz * wy * wx * grid[iz, iy, ix]
    return out * np.exp(-d2 / (2.0 * pyr.sigma[level] ** 2))


def measure_effective_sigma(n_levels: int = 4, sigma0: float = 1.0) -> np.ndarray:
    """Measured width (world units) of each level's response to one input voxel, extinction mode.

    Setup: a cube of unit input voxels, base_voxel = 1, the given sigma0, and one voxel of value 1 at
    the centre. The result is the standard deviation of the response's x marginal on each level,
    taken over the level's voxel centres. With sigma0 = 1 it gives 1.00, 2.27, 4.70, 9.48 for
    l = 0..3. Compare with Pyramid.effective_sigma (1, 2.24, 4.58, 9.22) and with the nominal 2^l.
    """
    width = sigma0 * math.sqrt(sum(4.0 ** j for j in range(n_levels)))
    n = int(2 * math.ceil(5 * width + 2 ** n_levels) + 1)
    vol = np.zeros((n, n, n), dtype=np.float32)
    vol[n // 2, n // 2, n // 2] = 1.0
    pyr = build_pyramid(vol, (1.0, 1.0, 1.0), base_voxel=1.0, mode="extinction", n_levels=n_levels, sigma0=sigma0)
    out = []
    for l, lv in enumerate(pyr.levels):
        marg = lv.astype(np.float64).sum(axis=(0, 1))
        x = (np.arange(marg.size) + 0.5) * pyr.voxel_size_xyz[l][0]
        mean = np.sum(marg * x) / marg.sum()
        out.append(math.sqrt(np.sum(marg * (x - mean) ** 2) / marg.sum()))
    return np.array(out)
