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
