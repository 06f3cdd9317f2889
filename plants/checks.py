"""Checks of the numbers every layer takes (seeds, counts, durations), with the one message shape.

Each raises ValueError ``<name>: expected ..., got ...``. ``tdcr.experiments.arguments`` turns them into
argparse types for the command line.
"""

from __future__ import annotations

import math
from numbers import Integral, Real

#: seeds are unsigned 32-bit integers (what numpy and Gymnasium accept alike)
SEED_MAX = 2**32 - 1
#: no experiment simulates more than a week
MAX_SECONDS = 7 * 86400.0


def check_seed(value, name: str = "seed") -> int:
    """A seed: an integer in [0, 2**32 - 1]."""
    if isinstance(value, bool) or not isinstance(value, Integral) or not 0 <= value <= SEED_MAX:
        raise ValueError(f"{name}: expected an integer seed in [0, {SEED_MAX}], got {value!r}")
    return int(value)


def check_int(value, name: str, lo: int, hi: int) -> int:
    """An integer in [lo, hi]."""
    if isinstance(value, bool) or not isinstance(value, Integral) or not lo <= value <= hi:
        raise ValueError(f"{name}: expected an integer in [{lo}, {hi}], got {value!r}")
    return int(value)


def check_real(value, name: str, lo: float, hi: float, *, lo_open: bool = False, unit: str = "") -> float:
    """A finite number in [lo, hi] (or (lo, hi] with ``lo_open``); NaN and inf are refused."""
    ok = isinstance(value, Real) and not isinstance(value, bool) and math.isfinite(value)
    if ok:
        ok = (value > lo if lo_open else value >= lo) and value <= hi
    if not ok:
        rng = f"{'(' if lo_open else '['}{lo:g}, {hi:g}]"
        raise ValueError(f"{name}: expected a finite number in {rng}{' ' + unit if unit else ''}, got {value!r}")
    return float(value)


def check_seconds(value, name: str = "seconds", *, allow_zero: bool = False, lo: float = 0.0) -> float:
    """A duration in s: positive (or >= 0 with ``allow_zero``; at least ``lo``), at most a week."""
    if lo > 0:
        return check_real(value, name, lo, MAX_SECONDS, unit="s")
    return check_real(value, name, 0.0, MAX_SECONDS, lo_open=not allow_zero, unit="s")
