"""1D transfer functions: scalar value (raw units) -> extinction per world unit and RGB albedo.

A transfer function is a list of control points ``values[i]`` (strictly increasing, in the volume's raw
units: 0..255 for uint8), each with an RGB albedo ``colors[i]`` in [0, 1] and an ``amounts[i]`` that is

- ``kind="extinction"``: the extinction coefficient sigma_t, per world unit (>= 0), or
- ``kind="opacity"``: the opacity alpha in [0, 1] of a slab one world unit thick. It is interpolated as
  alpha and then converted to extinction with ``sigma_t = -ln(1 - alpha)``, so that a one-unit slab of
  constant value transmits exactly ``1 - alpha``. ``alpha = 1`` would be an infinite extinction; it is
  capped at :data:`ALPHA_MAX` = 1 - 1e-6, i.e. sigma_t <= :data:`SIGMA_T_MAX_OPACITY` ~ 13.8 per unit.

Between control points albedo and amount are linear in the value; outside the first/last point they are
clamped to the end values. ``density_scale`` (>= 0) multiplies the resulting extinction.

Config tables (see :meth:`TransferFunction.from_dict`)::

    {kind = "opacity", values = [0, 40, 60, 255], alpha = [0, 0, 0.1, 0.8],
     color = [[1, 1, 1], [1, 0.8, 0.6], [1, 0.8, 0.6], [1, 1, 1]], density_scale = 1.0, name = "bone"}
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

KINDS = ("opacity", "extinction")
#: opacities at or above this are clamped to it (alpha = 1 has no finite extinction).
ALPHA_MAX = 1.0 - 1e-6
#: the extinction per world unit of ``ALPHA_MAX``: -ln(1e-6) ~ 13.8155.
SIGMA_T_MAX_OPACITY = -math.log1p(-ALPHA_MAX)

_FLOAT32_MAX = float(np.finfo(np.float32).max)
_AMOUNT_FIELD = {"opacity": "alpha", "extinction": "extinction"}
_DICT_KEYS = {"kind", "values", "alpha", "extinction", "color", "density_scale", "name"}


def opacity_to_extinction(alpha) -> np.ndarray:
    """``-ln(1 - alpha)`` per world unit, with alpha clamped to [0, :data:`ALPHA_MAX`] (float64 array)."""
    a = np.clip(np.asarray(alpha, dtype=np.float64), 0.0, ALPHA_MAX)
    return -np.log1p(-a)


def _prefix(where: str) -> str:
    return f"{where}: transfer function" if where else "transfer function"


def _as_1d(x, field: str, where: str) -> np.ndarray:
    try:
        a = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{_prefix(where)} field {field!r}: expected a list of numbers, got {x!r}") from None
    if a.ndim != 1 or a.size < 1:
        raise ValueError(f"{_prefix(where)} field {field!r}: expected a non-empty 1D list of numbers, got "
                         f"shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{_prefix(where)} field {field!r}: values must be finite, got {a.tolist()}")
    return a


@dataclass
class TransferFunction:
    """Piecewise-linear 1D transfer function (see the module docstring for the meaning of each field).

    ``values`` (n,) strictly increasing raw scalar values; ``colors`` (n, 3) RGB albedo in [0, 1];
    ``kind`` ``"opacity"`` or ``"extinction"``; ``amounts`` (n,) alpha in [0, 1] or extinction >= 0 per
    world unit; ``density_scale`` >= 0 multiplies the extinction; ``name`` for messages and configs.
    """

    values: np.ndarray
    colors: np.ndarray
    kind: str
    amounts: np.ndarray
    density_scale: float = 1.0
    name: str = ""

    def __post_init__(self):
        self._validate(where="")

    def _validate(self, where: str) -> None:
        p = _prefix(where) + (f" {self.name!r}" if self.name else "")
        if self.kind not in KINDS:
            raise ValueError(f"{p} field 'kind': {self.kind!r} is not accepted; accepted: {', '.join(KINDS)}")
        self.values = _as_1d(self.values, "values", where)
        n = self.values.size
        if n > 1 and not np.all(np.diff(self.values) > 0):
            raise ValueError(f"{p} field 'values': control point values must be strictly increasing, got "
                             f"{self.values.tolist()}")
        field = _AMOUNT_FIELD[self.kind]
        self.amounts = _as_1d(self.amounts, field, where)
        if self.amounts.size != n:
            raise ValueError(f"{p} field {field!r}: has {self.amounts.size} entries, 'values' has {n}; "
                             "they must match")
        if self.kind == "opacity" and (self.amounts.min() < 0 or self.amounts.max() > 1):
            raise ValueError(f"{p} field 'alpha': opacities must lie in [0, 1], got {self.amounts.tolist()}")
        if self.kind == "extinction" and self.amounts.min() < 0:
            raise ValueError(f"{p} field 'extinction': extinction per world unit must be >= 0, got "
                             f"{self.amounts.tolist()}")
        try:
            c = np.asarray(self.colors, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"{p} field 'color': expected RGB triples, got {self.colors!r}") from None
        if c.shape == (3,):
            c = np.tile(c, (n, 1))
        if c.shape != (n, 3):
            raise ValueError(f"{p} field 'color': expected one RGB triple or {n} of them (one per value), "
                             f"got shape {c.shape}")
        if not np.all(np.isfinite(c)) or c.min() < 0 or c.max() > 1:
            raise ValueError(f"{p} field 'color': albedo components must lie in [0, 1], got {c.tolist()}")
        self.colors = c
        try:
            ds = float(self.density_scale)
        except (TypeError, ValueError):
            ds = float("nan")
        if not (math.isfinite(ds) and ds >= 0):
            raise ValueError(f"{p} field 'density_scale': must be a finite number >= 0, got "
                             f"{self.density_scale!r}")
        self.density_scale = ds
        top = (SIGMA_T_MAX_OPACITY if self.kind == "opacity" else float(self.amounts.max())) * ds
        if top > _FLOAT32_MAX:  # the float32 grids Mitsuba reads would hold inf
            raise ValueError(f"{p} field 'density_scale': the largest extinction, {top:.4g} per world unit, "
                             f"overflows float32; accepted: extinction x density_scale <= {_FLOAT32_MAX:.4g}")
        self.name = str(self.name)

    # ----------------------------------------------------------------------------------------------
    @classmethod
    def from_dict(cls, d: dict, where: str = "") -> "TransferFunction":
        """Build from a config table: ``kind`` (optional when exactly one of ``alpha``/``extinction`` is
        given), ``values``, ``alpha`` or ``extinction``, ``color`` (one RGB or one per value),
        ``density_scale`` (default 1), ``name``. ``where`` (e.g. the config path) prefixes error messages."""
        if not isinstance(d, dict):
            raise ValueError(f"{_prefix(where)}: expected a table, got {type(d).__name__}")
        unknown = sorted(set(d) - _DICT_KEYS)
        if unknown:
            raise ValueError(f"{_prefix(where)}: unknown field(s) {', '.join(map(repr, unknown))}; accepted: "
                             f"{', '.join(sorted(_DICT_KEYS))}")
        given = [f for f in ("alpha", "extinction") if f in d]
        kind = d.get("kind")
        if kind is None:
            if len(given) != 1:
                raise ValueError(f"{_prefix(where)} field 'kind': missing; set kind = 'opacity' (with 'alpha') "
                                 "or 'extinction' (with 'extinction')")
            kind = "opacity" if given[0] == "alpha" else "extinction"
        if kind not in KINDS:
            raise ValueError(f"{_prefix(where)} field 'kind': {kind!r} is not accepted; accepted: "
                             f"{', '.join(KINDS)}")
        field = _AMOUNT_FIELD[kind]
        if given != [field]:
            raise ValueError(f"{_prefix(where)} field {field!r}: kind={kind!r} needs {field!r} (and not "
                             f"{'/'.join(repr(g) for g in given if g != field) or 'other amounts'})")
        for req in ("values", "color"):
            if req not in d:
                raise ValueError(f"{_prefix(where)} field {req!r}: missing")
        tf = cls.__new__(cls)
        tf.values, tf.colors, tf.kind, tf.amounts = d["values"], d["color"], kind, d[field]
        tf.density_scale, tf.name = d.get("density_scale", 1.0), d.get("name", "")
        tf._validate(where)
        return tf

    def to_dict(self) -> dict:
        """The config table that :meth:`from_dict` reads back to an equal transfer function."""
        return {"kind": self.kind, "values": self.values.tolist(), _AMOUNT_FIELD[self.kind]: self.amounts.tolist(),
                "color": self.colors.tolist(), "density_scale": self.density_scale, "name": self.name}

    # ----------------------------------------------------------------------------------------------
    def sigma_t(self, x) -> np.ndarray:
        """Extinction per world unit at raw scalar values ``x`` (any shape), float32, density_scale applied."""
        x = np.asarray(x, dtype=np.float64)
        a = np.interp(x, self.values, self.amounts)
        if self.kind == "opacity":
            a = opacity_to_extinction(a)
        return (a * self.density_scale).astype(np.float32)

    def albedo(self, x) -> np.ndarray:
        """RGB albedo at raw scalar values ``x``: float32 of shape ``x.shape + (3,)``."""
        x = np.asarray(x, dtype=np.float64)
        out = np.empty(x.shape + (3,), dtype=np.float32)
        for c in range(3):
            out[..., c] = np.interp(x, self.values, self.colors[:, c])
        return out

    def max_sigma_t(self) -> float:
        """Largest extinction over all values (a majorant): attained at a control point, since extinction
        is piecewise linear (or a monotone function of a piecewise linear alpha)."""
        return float(self.sigma_t(self.values).max())

    def apply(self, volume_or_array) -> tuple[np.ndarray, np.ndarray]:
        """Map a :class:`~volcone.volumes.Volume` or an array of raw values of shape (z, y, x).

        Returns ``(sigma_t, albedo)``: float32 (z, y, x) extinction per world unit and float32 (z, y, x, 3).
        """
        data = getattr(volume_or_array, "data", volume_or_array)
        x = np.asarray(data)
        if x.ndim != 3:
            raise ValueError(f"TransferFunction.apply: expected a volume of shape (z, y, x), got {x.shape}")
        if not (np.issubdtype(x.dtype, np.integer) or np.issubdtype(x.dtype, np.floating) or x.dtype == np.bool_):
            raise ValueError(f"TransferFunction.apply: volume values of dtype {x.dtype} are not accepted; "
                             "accepted: real scalars (integers, floats, bool)")
        from .volumes import check_finite

        # NaN would interpolate to NaN extinction and Inf silently to the last control point: refuse both
        source = getattr(volume_or_array, "source", "") or getattr(volume_or_array, "name", "")
        check_finite(x, f"TransferFunction.apply({source})" if source else "TransferFunction.apply",
                     allow_negative=True)
        x = x.astype(np.float64, copy=False)  # converted once, shared by the four interpolations
        return self.sigma_t(x), self.albedo(x)


# --------------------------------------------------------------------------------------------------
# ParaView presets and a default from the histogram
# --------------------------------------------------------------------------------------------------

def from_paraview(path, name: str | None = None, unit_distance: float = 1.0, density_scale: float = 1.0,
                  where: str = "") -> TransferFunction:
    """A transfer function from a ParaView colour-map / opacity JSON file (``Save`` in ParaView's colour-map
    editor, or its presets file): a list of presets (or one preset object) with

    - ``RGBPoints`` ``[x0, r0, g0, b0, x1, ...]``: the colour map (taken as the albedo; values in [0, 1]);
    - ``Points`` ``[x0, a0, mid0, sharp0, ...]`` (optional): the opacity map; the midpoint / sharpness
      shaping is not reproduced (linear between points). Without it the opacity ramps linearly from 0 to
      1 over the colour map's range, ParaView's default for volumes.

    ``name`` picks a preset by its ``Name`` (default: the first). ParaView's opacity is that of a slab of
    its *Scalar Opacity Unit Distance*; ``unit_distance`` (world units, default 1) converts it to the
    opacity of one world unit, ``1 - (1 - a)^(1 / unit_distance)``. The control points are the union of
    both maps' points (each map interpolated at the other's).
    """
    import json
    from pathlib import Path

    p = Path(path)
    w = f"{where}: paraview file {str(p)!r}" if where else f"paraview file {str(p)!r}"
    if not p.is_file():
        raise FileNotFoundError(f"{w} does not exist")
    try:
        doc = json.loads(p.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ValueError(f"{w}: not valid JSON ({e})") from None
    presets = doc if isinstance(doc, list) else [doc]
    presets = [d for d in presets if isinstance(d, dict) and "RGBPoints" in d]
    if not presets:
        raise ValueError(f"{w}: no preset with 'RGBPoints' (a ParaView colour map); accepted: ParaView's "
                         "colour-map JSON, a list of objects with 'RGBPoints' and optionally 'Points'")
    if name is not None:
        chosen = [d for d in presets if d.get("Name") == name]
        if not chosen:
            raise ValueError(f"{w}: no preset named {name!r}; presets: {[d.get('Name') for d in presets]}")
        preset = chosen[0]
    else:
        preset = presets[0]
    if not (math.isfinite(float(unit_distance)) and unit_distance > 0):
        raise ValueError(f"{w}: unit_distance must be a finite number > 0, got {unit_distance!r}")
    rgb = np.asarray(preset["RGBPoints"], dtype=np.float64)
    if rgb.ndim != 1 or rgb.size < 4 or rgb.size % 4:
        raise ValueError(f"{w}: 'RGBPoints' must hold groups of 4 numbers (x, r, g, b), got {rgb.size} numbers")
    rgb = rgb.reshape(-1, 4)
    if "Points" in preset:
        op = np.asarray(preset["Points"], dtype=np.float64)
        if op.ndim != 1 or op.size < 4 or op.size % 4:
            raise ValueError(f"{w}: 'Points' must hold groups of 4 numbers (x, opacity, midpoint, sharpness), "
                             f"got {op.size} numbers")
        op = op.reshape(-1, 4)[:, :2]
    else:
        op = np.array([[rgb[0, 0], 0.0], [rgb[-1, 0], 1.0]])
    for label, pts in (("RGBPoints", rgb), ("Points", op)):
        if np.any(np.diff(pts[:, 0]) < 0):
            raise ValueError(f"{w}: the x values of {label!r} must be increasing, got {pts[:, 0].tolist()}")
    xs = np.unique(np.concatenate([rgb[:, 0], op[:, 0]]))
    colors = np.stack([np.interp(xs, rgb[:, 0], rgb[:, c]) for c in (1, 2, 3)], axis=1)
    alpha = np.clip(np.interp(xs, op[:, 0], op[:, 1]), 0.0, 1.0)
    alpha = 1.0 - np.power(1.0 - alpha, 1.0 / float(unit_distance))
    return TransferFunction(values=xs, colors=np.clip(colors, 0, 1), kind="opacity", amounts=alpha,
                            density_scale=density_scale, name=str(preset.get("Name", p.stem)))


#: The default transfer function's opacity per *voxel* at its control points (see :func:`default_for`).
DEFAULT_VOXEL_ALPHA = (0.0, 0.0, 0.04, 0.5)
DEFAULT_COLORS = ((0.9, 0.75, 0.65), (0.9, 0.75, 0.65), (0.92, 0.8, 0.7), (0.96, 0.95, 0.9))


def otsu_threshold(x: np.ndarray, bins: int = 256) -> float:
    """Otsu's threshold of the values ``x``: the split of their histogram with the largest between-class variance."""
    hist, edges = np.histogram(x, bins=bins)
    centres = 0.5 * (edges[:-1] + edges[1:])
    w0 = np.cumsum(hist).astype(np.float64)
    w1 = w0[-1] - w0
    m0 = np.cumsum(hist * centres)
    mu0 = m0 / np.maximum(w0, 1)
    mu1 = (m0[-1] - m0) / np.maximum(w1, 1)
    between = w0 * w1 * (mu0 - mu1) ** 2
    return float(edges[int(np.argmax(between[:-1])) + 1])


def histogram_points(volume, sample: int = 1 << 20) -> tuple[float, float, float]:
    """(lo, t, hi) of a scan's values: its robust range, the 0.5th and 99.5th percentiles, and Otsu's split
    of the values in it (air / background against tissue), kept below 90 % of the range. Up to ``sample``
    voxels (a regular subsample) are used."""
    data = np.asarray(getattr(volume, "data", volume))
    flat = data.reshape(-1)
    step = max(1, flat.size // sample)
    x = flat[::step].astype(np.float64)
    lo, hi = (float(v) for v in np.percentile(x, [0.5, 99.5]))
    if not hi > lo:  # (nearly) constant: one step from the minimum to the maximum
        lo, hi = float(x.min()), float(x.max())
        if not hi > lo:
            hi = lo + 1.0
    t = otsu_threshold(np.clip(x, lo, hi))
    return lo, min(max(t, lo), lo + 0.9 * (hi - lo)), hi


def default_for(volume, sample: int = 1 << 20) -> TransferFunction:
    """A transfer function for a scan without one, from its histogram (the heuristic of ``volcone render
    scan.nii.gz``):

    1. the robust range [lo, hi] and the threshold t of :func:`histogram_points`;
    2. control points lo, t, t + (hi - t) / 4, hi with opacity per voxel 0, 0, 0.04, 0.5 (the background
       clear, the first quarter above t thin tissue, the top dense material such as bone near opaque) and
       albedo from a warm tissue colour to an off-white, converted to opacity per world unit with the mean
       voxel spacing, ``1 - (1 - a)^(1 / spacing)``.
    """
    spacing = float(np.mean(getattr(volume, "spacing_xyz", (1.0, 1.0, 1.0))))
    lo, t, hi = histogram_points(volume, sample)
    values = np.array([lo, t, t + 0.25 * (hi - t), hi])
    if np.any(np.diff(values) <= 0):
        values = np.linspace(lo, hi, 4)
    voxel_alpha = np.array(DEFAULT_VOXEL_ALPHA)
    alpha = 1.0 - np.power(1.0 - voxel_alpha, 1.0 / spacing)
    return TransferFunction(values=values, colors=np.array(DEFAULT_COLORS), kind="opacity", amounts=alpha,
                            name="default (histogram)")


def banded_for(volume, bands, n_points: int = 129, sample: int = 1 << 20) -> TransferFunction:
    """A transfer function of narrow bands of values, as a user isolates a material's boundary (an
    iso-surface-like shell a voxel or two thick) or a tissue: each band ``(centre, half_width, voxel_alpha,
    rgb)`` a tent of opacity per voxel ``voxel_alpha`` at ``centre``, falling to 0 at ``centre +- half_width``,
    both fractions of the tissue range [t, hi] of :func:`histogram_points`; below t (the background) it
    is clear. Where bands overlap the more opaque one holds, with its colour. Control points at
    ``n_points`` values over [lo, hi] and at each band's centre and ends; opacity per world unit by the mean
    voxel spacing, as :func:`default_for`."""
    spacing = float(np.mean(getattr(volume, "spacing_xyz", (1.0, 1.0, 1.0))))
    lo, t, hi = histogram_points(volume, sample)
    corners = [t] + [t + (c + k * w) * (hi - t) for c, w, _, _ in bands for k in (-1.0, 0.0, 1.0)]
    values = np.unique(np.clip(np.concatenate([np.linspace(lo, hi, n_points), corners]), lo, hi))
    frac = (values - t) / (hi - t)
    tents = np.array([a * np.clip(1.0 - np.abs(frac - c) / w, 0.0, None) for c, w, a, _ in bands]) * (frac >= 0)
    top = np.argmax(tents, axis=0)
    voxel_alpha = tents.max(axis=0)
    colors = np.asarray([b[3] for b in bands], np.float64)[top]
    alpha = 1.0 - np.power(1.0 - voxel_alpha, 1.0 / spacing)
    return TransferFunction(values=values, colors=colors, kind="opacity", amounts=alpha, name="bands")
