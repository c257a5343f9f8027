"""Command-line option types shared by every ``volcone`` subcommand (and by the ``reference`` layer's ones).

Each type checks its value when the command line is parsed, so a bad value is refused with one line
naming the option, what was wrong and what is accepted, before anything is loaded or rendered.
"""
from __future__ import annotations

import argparse

#: Largest image side accepted (Mitsuba's films accept more; this catches typos such as 51200).
MAX_RESOLUTION = 16384


class DefineError(ValueError):
    """A ``-D NAME=VALUE`` item is malformed."""


def parse_value(s: str):
    """A ``-D`` value as Mitsuba's XML would read it: ``true``/``false``, an int, a float, else the string."""
    low = s.lower()
    if low in ("true", "false"):
        return low == "true"
    for conv in (int, float):
        try:
            return conv(s)
        except ValueError:
            pass
    return s


def parse_defines(items) -> dict:
    """``["split=7", "preset=paper"]`` -> ``{"split": 7, "preset": "paper"}`` (values by :func:`parse_value`)."""
    out = {}
    for it in items or []:
        if "=" not in it or not it.split("=", 1)[0].strip():
            raise DefineError(f"-D {it!r}: expected NAME=VALUE (e.g. -D split=7)")
        k, v = it.split("=", 1)
        out[k.strip()] = parse_value(v.strip())
    return out


def int_at_least(lo: int, hi: int | None = None):
    """An argparse type: an integer in [lo, hi]."""
    def parse(s: str) -> int:
        try:
            v = int(s)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{s!r} is not an integer") from None
        if v < lo:
            raise argparse.ArgumentTypeError(f"{v} must be >= {lo}")
        if hi is not None and v > hi:
            raise argparse.ArgumentTypeError(f"{v} must be <= {hi}")
        return v
    return parse


positive_int = int_at_least(1)
nonnegative_int = int_at_least(0)


def positive_float(s: str) -> float:
    """An argparse type: a finite number > 0."""
    try:
        v = float(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{s!r} is not a number") from None
    if not (v > 0 and v != float("inf")):
        raise argparse.ArgumentTypeError(f"{v} must be a finite number > 0")
    return v


class _Resolution(argparse.Action):
    """``--res W [H]``: one value is a square; stored as (W, H), or as the int W where ``square``."""

    def __init__(self, option_strings, dest, square=False, **kw):
        self.square = square
        super().__init__(option_strings, dest, nargs="+", **kw)

    def __call__(self, parser, namespace, values, option_string=None):
        side = int_at_least(1, MAX_RESOLUTION)
        if len(values) > 2:
            parser.error(f"argument {option_string}: expected W [H] (one or two integers), got {' '.join(values)}")
        try:
            wh = [side(v) for v in values]
        except argparse.ArgumentTypeError as e:
            parser.error(f"argument {option_string}: {e} (image sides are integers in 1..{MAX_RESOLUTION})")
        if len(wh) == 1:
            wh.append(wh[0])
        if self.square:
            if wh[0] != wh[1]:
                parser.error(f"argument {option_string}: this command renders square images; give one value "
                             f"(got {wh[0]} x {wh[1]})")
            setattr(namespace, self.dest, wh[0])
        else:
            setattr(namespace, self.dest, tuple(wh))


def add_resolution(parser, default=None, square=False, help=None) -> None:
    """Add ``--res W [H]`` to ``parser`` (checked: integers in 1..MAX_RESOLUTION; one value = square)."""
    what = "image side in pixels (square)" if square else "image width and height in pixels (one value: square)"
    parser.add_argument("--res", action=_Resolution, square=square, default=default,
                        metavar=("W", "H") if not square else "N", help=help or what)


def add_defines(parser, help="gaussian_cone parameter") -> None:
    """Add ``-D NAME=VALUE`` (repeatable; read by :func:`parse_defines`) to ``parser``."""
    parser.add_argument("-D", "--define", action="append", metavar="NAME=VALUE", help=help)


def add_results_options(parser, out, ref_noise: float, ref_help: str, what: str = "configs") -> None:
    """Add the options of a command that writes a resumable results file: ``--ref-noise`` (the references'
    relative noise on the object, checked by :func:`check_ref_noise`), ``--out`` and ``--fresh``."""
    parser.add_argument("--ref-noise", type=float, default=ref_noise,
                        help=f"the references' relative noise on the object (default {ref_noise}{ref_help})")
    parser.add_argument("--out", default=None if out is None else str(out))
    parser.add_argument("--fresh", action="store_true", help=f"ignore finished {what} of an earlier run")


def check_ref_noise(value: float) -> float:
    """``--ref-noise`` as given, if it is a relative noise in (0, 1)."""
    if not 0 < value < 1:
        raise ValueError(f"--ref-noise={value}; accepted: a relative noise in (0, 1), e.g. 0.02")
    return value
