"""Sample table of the Gaussian cone (Campagnolo & Celes 2019, METHOD.md 1.2-1.7), in numpy.

The table is built once per (half angle, split, length, sigma0) on the CPU and consumed by the
Dr.Jit integrator: one row per axis sample ``j`` of the cone. The optical depth of one (sub-)cone is

    tau_cone = sum_j (tau'_{j-1} + tau'_j) * weight_j,   tau'_j = amplitude_j * tau_s(x_j, level_j),
    tau'_{-1} = 0,

so the first term is the analytic half Gaussian tau'_0 * 0.5 sigma sqrt(2 pi) and every later term
is the trapezoid (tau'_{j-1} + tau'_j) * Delta_{j-1} / 2 (METHOD 1.5). ``x_j`` lies on the sub-cone
axis at distance ``position_j`` from the apex. The shader multiplies tau_cone by a user weight
(0.35 for AO, 1 for shadows) before ``exp(-.)``.

Sample placement (the authors' ``ConeGaussianSampler::ComputeConeIntegrationSteps``; it
reproduces all four rows of METHOD 1.6):

* The first candidate is at ``initial_step`` with sigma = sigma0.
* A candidate at position p with width sigma is *accepted* if ``r = p tan(theta_eff) <= r_sigma
  sigma``. theta_eff = theta, theta/(1 + 2/sqrt 3) or theta/3.01 for the current split state 1, 3
  or 7. Otherwise, while ``split`` allows, the state goes 1 -> 3 -> 7 (permanently, at the same
  candidate, even when the candidate is then rejected) and the test is repeated. When no split is
  left, the candidate is *rejected* and sigma doubles.
* After a sample at p_a with width sigma_a, the next candidate is ``p_a + d sigma_a + d sigma_b``,
  with sigma_b the width being tested. On each rejection sigma_b doubles and the candidate moves out
  ("sigma can double in the middle of an interval"). So the interval is 2.5 sigma within a level and
  1.25 sigma_a + 2.5 sigma_a = 3.75 sigma_a across one doubling.
* Samples are generated while the last accepted position is ``< length`` (strict). The last
  sample is the first one at or beyond ``length``.

All lengths (position, radius, sigma, weight, length, initial_step) are in the unit of ``sigma0``
(world units in volcone, the same unit as the pyramid's ``sigma0``; see ``pyramid.py``).

Sub-cone geometry (METHOD 1.7, ``conegaussiansampler.cpp``). The local frame has its z axis on the
parent cone axis ``k``, its y axis on "up" ``u`` and its x axis on "right" ``v``. The world direction
of a local unit vector (x, y, z) is ``z k + y u + x v``. A sub-cone with tilt alpha and azimuth phi
has the local direction ``(sin a cos phi, sin a sin phi, cos a)``. phi is measured from x toward y.

====== ========================= ============================= ===============================
state  half angle                tilt                          azimuths (deg), in table order
====== ========================= ============================= ===============================
1      theta                     0                             0
3      theta / (1 + 2/sqrt 3)    alpha3 = theta - theta/2.1547 30, 150, 270
7      theta / 3.01              0 (index 0), alpha7 (1..6)    central, then 0, 60, ..., 300
====== ========================= ============================= ===============================

Final transmittance: state 1: ``exp(-tau)``. State 3: the plain mean of the three (equal cosine
weights). State 7: ``(T_0 + cos(alpha7) sum_k T_k) / (1 + 6 cos alpha7)``. ``subcone_weights``
holds these weights; they sum to 1.

Inheritance when the state changes between consecutive samples (shader ``Cone3/7RayOcclusion``).
The accumulated optical depth *and* the last tau' of each new sub-cone come from the old sub-cones
given by ``PARENT_INDEX[(n_from, n_to)]``. An index of -1 means the mean over all old sub-cones:

* 1 -> 3: ``(0, 0, 0)``: all three copy the single cone.
* 3 -> 7: ``(-1, 0, 0, 1, 1, 2, 2)``: the centre takes the mean. Outer sub-cones at 0 and 60 deg
  copy sub-cone 0 (30 deg), those at 120 and 180 deg copy sub-cone 1 (150 deg), and those at 240
  and 300 deg copy sub-cone 2 (270 deg).
* 1 -> 7 (both splits at one sample): ``(0,) * 7``.

The inheritance happens *before* the row of the first sample in the new state is accumulated.
:func:`inherit` applies it to numpy arrays.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.special import erf

__all__ = [
    "ConeTable",
    "build_cone_table",
    "optical_depth_uniform",
    "inherit",
    "amplitude_factor",
    "SPLIT_DIVISOR",
    "PARENT_INDEX",
    "ROW_FIELDS",
]

#: theta_eff = theta / SPLIT_DIVISOR[state]. 3: circle-packing ratio 1 + 2/sqrt(3) = 2.1547.
#: 7: the exact ratio is 3; the authors use 3.01.
SPLIT_DIVISOR: dict[int, float] = {1: 1.0, 3: 1.0 + 2.0 / math.sqrt(3.0), 7: 3.01}

#: Parent sub-cone of each new sub-cone at a split; -1 = mean over all old sub-cones.
PARENT_INDEX: dict[tuple[int, int], tuple[int, ...]] = {
    (1, 3): (0, 0, 0),
    (3, 7): (-1, 0, 0, 1, 1, 2, 2),
    (1, 7): (0, 0, 0, 0, 0, 0, 0),
}

#: Columns of :meth:`ConeTable.as_rows`, in order.
ROW_FIELDS: tuple[str, ...] = ("position", "step", "level", "weight", "amplitude", "n_cones")

_MAX_SAMPLES = 100_000
_SQRT_2PI = math.sqrt(2.0 * math.pi)


@dataclass
class ConeTable:
    """The axis samples of one cone (one row per sample) and its sub-cone geometry.

    Arrays (length n, one entry per sample, ordered by position):

    - ``position``: distance from the apex along the (sub-)cone axis [unit of sigma0].
    - ``step``: distance to the next sample, Delta_j = position_{j+1} - position_j (0 for the last).
    - ``level``: int, mip level log2(sigma/sigma0). It is clamped to ``n_levels_max - 1`` when that
      was given; see ``level_clamped``.
    - ``sigma``: Gaussian width chosen by the rule (not clamped).
    - ``radius``: radius of the (sub-)cone at the sample, position * tan(theta_eff).
    - ``p_r``: erf(radius / (sigma sqrt 2)), the 1D mass of the Gaussian inside +-radius.
    - ``amplitude``: 2 (p_r sigma / radius)^2, the 1D reduction of METHOD 1.3 (4/pi at radius 0).
    - ``weight``: h_j. h_0 = 0.5 sigma_0 sqrt(2 pi), where sigma_0 is the sigma of the first sample
      (= sigma0 unless the first sample already needed a coarser level). h_j = step_{j-1}/2 for j >= 1.
    - ``n_cones``: 1, 3 or 7, the split state. It is non-decreasing.
    - ``level_clamped``: bool, True where ``level`` was clamped by ``n_levels_max``.

    Geometry, keyed by state 1/3/7: ``subcone_half_angle_deg``, ``subcone_tilt_deg`` (a scalar per
    state; for 7 it is the tilt of the six outer cones), ``subcone_tilts_deg`` and
    ``subcone_azimuths_deg`` (per sub-cone, table order), ``subcone_directions_local`` ((n, 3)
    local unit vectors (x=right, y=up, z=axis)) and ``subcone_weights`` (they sum to 1).
    """

    position: np.ndarray
    step: np.ndarray
    level: np.ndarray
    sigma: np.ndarray
    radius: np.ndarray
    p_r: np.ndarray
    amplitude: np.ndarray
    weight: np.ndarray
    n_cones: np.ndarray
    level_clamped: np.ndarray
    half_angle_deg: float
    split: int
    length: float
    sigma0: float
    initial_step: float
    d_sigma: float
    r_sigma: float
    subcone_half_angle_deg: dict[int, float] = field(default_factory=dict)
    subcone_tilt_deg: dict[int, float] = field(default_factory=dict)
    subcone_tilts_deg: dict[int, np.ndarray] = field(default_factory=dict)
    subcone_azimuths_deg: dict[int, np.ndarray] = field(default_factory=dict)
    subcone_directions_local: dict[int, np.ndarray] = field(default_factory=dict)
    subcone_weights: dict[int, np.ndarray] = field(default_factory=dict)

    @property
    def n_samples(self) -> int:
        return int(self.position.shape[0])

    @property
    def n_levels(self) -> int:
        """Number of pyramid levels the table reads (max level + 1)."""
        return int(self.level.max()) + 1

    @property
    def counts(self) -> dict[int, int]:
        """Number of samples in each split state, e.g. {1: 1, 3: 14, 7: 0}."""
        return {n: int(np.count_nonzero(self.n_cones == n)) for n in (1, 3, 7)}

    @property
    def segments(self) -> dict[int, tuple[int, int]]:
        """(first row, number of rows) of each split state; the states are contiguous and in order."""
        c = self.counts
        return {1: (0, c[1]), 3: (c[1], c[3]), 7: (c[1] + c[3], c[7])}

    def as_rows(self) -> np.ndarray:
        """float32 array (n, 6) with the columns :data:`ROW_FIELDS`, ready to upload."""
        cols = [np.asarray(getattr(self, name), dtype=np.float64) for name in ROW_FIELDS]
        return np.stack(cols, axis=1).astype(np.float32)


def amplitude_factor(radius, sigma) -> np.ndarray:
    """2 (p_r sigma / r)^2 with p_r = erf(r / (sigma sqrt 2)) (METHOD 1.3); 4/pi at r = 0.

    With x = r / (sigma sqrt 2) it is (erf(x)/x)^2. This form has no 0/0 at r = 0.
    """
    x = np.asarray(radius, dtype=np.float64) / (np.asarray(sigma, dtype=np.float64) * math.sqrt(2.0))
    small = x < 1e-6
    xs = np.where(small, 1.0, x)
    # erf(x)/x = 2/sqrt(pi) (1 - x^2/3 + ...) for small x
    ratio = np.where(small, 2.0 / math.sqrt(math.pi) * (1.0 - x * x / 3.0), erf(xs) / xs)
    return ratio * ratio


def _check(half_angle_deg, split, length, sigma0, initial_step, d_sigma, r_sigma, n_levels_max):
    where = "cone_table.build_cone_table"

    def positive(name, v):
        if not (isinstance(v, (int, float, np.floating, np.integer)) and math.isfinite(v) and v > 0):
            raise ValueError(f"{where}: {name} must be a finite number > 0, got {v!r}")

    if not (isinstance(half_angle_deg, (int, float, np.floating, np.integer))
            and math.isfinite(half_angle_deg) and 0.0 < half_angle_deg < 90.0):
        raise ValueError(f"{where}: half_angle_deg must be in (0, 90) degrees, got {half_angle_deg!r}")
    if split not in (1, 3, 7) or isinstance(split, bool):
        raise ValueError(f"{where}: split must be 1, 3 or 7 (maximum number of sub-cones), got {split!r}")
    positive("length", length)
    positive("sigma0", sigma0)
    positive("d_sigma", d_sigma)
    positive("r_sigma", r_sigma)
    if not (isinstance(initial_step, (int, float, np.floating, np.integer))
            and math.isfinite(initial_step) and initial_step >= 0):
        raise ValueError(f"{where}: initial_step must be a finite number >= 0, got {initial_step!r}")
    if n_levels_max is not None and (isinstance(n_levels_max, bool)
                                     or not isinstance(n_levels_max, (int, np.integer)) or n_levels_max < 1):
        raise ValueError(f"{where}: n_levels_max must be None or an int >= 1, got {n_levels_max!r}")
    if length / (2.0 * d_sigma * sigma0) > _MAX_SAMPLES:
        raise ValueError(f"{where}: length/(2 d_sigma sigma0) = {length / (2 * d_sigma * sigma0):.3g} "
                         f"would give more than {_MAX_SAMPLES} samples; use a larger sigma0 or a shorter length")


def _place_samples(theta_rad, split, length, sigma0, initial_step, d_sigma, r_sigma):
    """The placement rule (module docstring). Returns a list of (position, sigma, n_cones, radius)."""
    tans = {n: math.tan(theta_rad / SPLIT_DIVISOR[n]) for n in (1, 3, 7)}
    state = 1
    samples: list[tuple[float, float, int, float]] = []

    # a wide unsplit cone (tan theta > 1.6) never satisfies r <= 2 sigma as sigma doubles; once a Gaussian
    # is wider than the whole cone length it is accepted as it is
    sigma_cap = 2.0 * max(length, sigma0)

    def try_add(p: float, s: float) -> bool:
        nonlocal state
        while True:
            r = p * tans[state]
            if r <= r_sigma * s or s >= sigma_cap:
                samples.append((p, s, state, r))
                return True
            nxt = {1: 3, 3: 7}.get(state)
            if nxt is None or nxt > split:
                return False
            state = nxt  # permanent, even if this candidate is then rejected

    pos, sigma = float(initial_step), float(sigma0)
    while not try_add(pos, sigma):
        sigma *= 2.0
    while pos < length:
        first_half = d_sigma * sigma
        while not try_add(pos + first_half + d_sigma * sigma, sigma):
            sigma *= 2.0
        pos += first_half + d_sigma * sigma
    return samples


def _subcone_geometry(theta_deg: float):
    half = {n: theta_deg / SPLIT_DIVISOR[n] for n in (1, 3, 7)}
    tilt = {1: 0.0, 3: theta_deg - half[3], 7: theta_deg - half[7]}
    tilts = {1: np.array([0.0]), 3: np.full(3, tilt[3]), 7: np.array([0.0] + [tilt[7]] * 6)}
    azim = {1: np.array([0.0]), 3: np.array([30.0, 150.0, 270.0]),
            7: np.array([0.0, 0.0, 60.0, 120.0, 180.0, 240.0, 300.0])}
    dirs = {}
    for n in (1, 3, 7):
        a, ph = np.radians(tilts[n]), np.radians(azim[n])
        dirs[n] = np.stack([np.sin(a) * np.cos(ph), np.sin(a) * np.sin(ph), np.cos(a)], axis=1)
    c7 = math.cos(math.radians(tilt[7]))
    weights = {1: np.array([1.0]), 3: np.full(3, 1.0 / 3.0),
               7: np.array([1.0] + [c7] * 6) / (1.0 + 6.0 * c7)}
    return half, tilt, tilts, azim, dirs, weights


def build_cone_table(half_angle_deg: float, split: int, length: float, sigma0: float = 1.0,
                     initial_step: float = 3.0, d_sigma: float = 1.25, r_sigma: float = 2.0,
                     n_levels_max: int | None = None) -> ConeTable:
    """Build the axis-sample table of a cone (METHOD 1.5-1.7; rule in the module docstring).

    Parameters
    ----------
    half_angle_deg: cone half angle theta in degrees, in (0, 90).
    split: maximum number of sub-cones, 1, 3 or 7 (C_split).
    length: cone length L (> 0). Sampling stops at the first sample at or beyond L.
    sigma0: Gaussian width of mip level 0 (> 0). It is the unit of every other length.
    initial_step: distance of the first sample from the apex (>= 0). Paper: 3.
    d_sigma: half-interval multiplier d (> 0). The spacing is d sigma_a + d sigma_b. Paper: 1.25.
    r_sigma: level threshold r_c = r_sigma * sigma (> 0). Paper: 2.
    n_levels_max: number of pyramid levels, if limited. ``level`` is clamped to n_levels_max - 1.
        The rule itself (sigma, spacing, amplitude) is not changed, so a clamped row reads the
        coarsest level. That is what GL ``textureLod`` does beyond the last mip.

    Raises ValueError naming the parameter on bad input.
    """
    _check(half_angle_deg, split, length, sigma0, initial_step, d_sigma, r_sigma, n_levels_max)
    theta_deg, split = float(half_angle_deg), int(split)
    length, sigma0 = float(length), float(sigma0)
    initial_step, d_sigma, r_sigma = float(initial_step), float(d_sigma), float(r_sigma)

    samples = _place_samples(math.radians(theta_deg), split, length, sigma0, initial_step, d_sigma, r_sigma)
    position = np.array([s[0] for s in samples])
    sigma = np.array([s[1] for s in samples])
    n_cones = np.array([s[2] for s in samples], dtype=np.int32)
    radius = np.array([s[3] for s in samples])

    level_full = np.rint(np.log2(sigma / sigma0)).astype(np.int32)
    top = level_full.max() if n_levels_max is None else int(n_levels_max) - 1
    level = np.minimum(level_full, top).astype(np.int32)
    step = np.append(np.diff(position), 0.0)
    weight = np.empty_like(position)
    weight[0] = 0.5 * sigma[0] * _SQRT_2PI
    weight[1:] = 0.5 * step[:-1]

    half, tilt, tilts, azim, dirs, weights = _subcone_geometry(theta_deg)
    return ConeTable(
        position=position, step=step, level=level, sigma=sigma, radius=radius,
        p_r=erf(radius / (sigma * math.sqrt(2.0))), amplitude=amplitude_factor(radius, sigma),
        weight=weight, n_cones=n_cones, level_clamped=level_full > level,
        half_angle_deg=theta_deg, split=split, length=length, sigma0=sigma0,
        initial_step=initial_step, d_sigma=d_sigma, r_sigma=r_sigma,
        subcone_half_angle_deg=half, subcone_tilt_deg=tilt, subcone_tilts_deg=tilts,
        subcone_azimuths_deg=azim, subcone_directions_local=dirs, subcone_weights=weights,
    )


def optical_depth_uniform(table: ConeTable, tau: float = 1.0) -> float:
    """Optical depth the table gives a homogeneous medium with extinction ``tau`` (tau_s = tau everywhere).

    It is tau * sum_j (A_{j-1} + A_j) h_j with A_{-1} = 0, the same for every sub-cone, and without
    the user weight. Compare it with the exact tau * length to get the bias of a preset (METHOD 3.2).
    """
    a = np.asarray(table.amplitude, dtype=np.float64)
    prev = np.concatenate([[0.0], a[:-1]])
    return float(tau) * float(np.sum((prev + a) * table.weight))


def inherit(values: np.ndarray, n_from: int, n_to: int) -> np.ndarray:
    """Map per-sub-cone values (..., n_from) to (..., n_to) at a split (PARENT_INDEX; -1 = mean).

    It applies to the accumulated optical depth and to the last tau'. n_from == n_to is the identity.
    """
    values = np.asarray(values)
    if n_from == n_to:
        return values.copy()
    key = (int(n_from), int(n_to))
    if key not in PARENT_INDEX:
        raise ValueError(f"cone_table.inherit: no split from {n_from} to {n_to} sub-cones; "
                         f"accepted: {sorted(PARENT_INDEX)} or equal counts")
    if values.shape[-1] != n_from:
        raise ValueError(f"cone_table.inherit: last axis of values has {values.shape[-1]} entries, "
                         f"expected n_from = {n_from}")
    mean = values.mean(axis=-1, keepdims=True)
    cols = [mean[..., 0] if i < 0 else values[..., i] for i in PARENT_INDEX[key]]
    return np.stack(cols, axis=-1)
