"""argparse types for every number and path the command line takes.

They wrap the checks the Python API uses (``tdcr.plants.checks``, ``tdcr.plants.files``), so that
``tdcr <verb>`` refuses bad input before any work with ``tdcr <verb>: error: argument --x: expected ...,
got ...`` and exit status 2.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Callable

from tdcr.plants.checks import check_int, check_real, check_seconds, check_seed
from tdcr.plants.files import output_dir, output_file, require_file

# --- argparse adapters ------------------------------------------------------------------------------
def _argtype(check: Callable, parse: Callable, label: str) -> Callable[[str], object]:
    def convert(text: str):
        try:
            value = parse(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {label}, got {text!r}") from None
        try:
            return check(value)
        except ValueError as err:
            raise argparse.ArgumentTypeError(str(err).split(": ", 1)[1]) from None
    convert.__name__ = label  # argparse names the type in its own messages
    return convert


def arg_seed() -> Callable[[str], int]:
    return _argtype(check_seed, int, "an integer seed")


def arg_int(lo: int, hi: int) -> Callable[[str], int]:
    return _argtype(lambda v: check_int(v, "value", lo, hi), int, "an integer")


def arg_real(lo: float, hi: float, *, lo_open: bool = False, unit: str = "") -> Callable[[str], float]:
    return _argtype(lambda v: check_real(v, "value", lo, hi, lo_open=lo_open, unit=unit), float, "a number")


def arg_seconds(*, allow_zero: bool = False, lo: float = 0.0) -> Callable[[str], float]:
    return _argtype(lambda v: check_seconds(v, "value", allow_zero=allow_zero, lo=lo), float, "a duration in s")


def _path_type(check: Callable[[str], Path]) -> Callable[[str], Path]:
    def convert(text: str) -> Path:
        try:
            return check(text)
        except (ValueError, FileNotFoundError) as err:
            raise argparse.ArgumentTypeError(str(err).split(": ", 1)[1]) from None
    return convert


def arg_output_file(suffix: str | None = None) -> Callable[[str], Path]:
    """An output file (checked, parents created); ``suffix`` required when given."""
    return _path_type(lambda text: output_file(text, "out", suffix=suffix))


def arg_output_dir() -> Callable[[str], Path]:
    return _path_type(lambda text: output_dir(text, "out"))


def arg_input_file(kind: str) -> Callable[[str], Path]:
    return _path_type(lambda text: require_file(text, "input", kind))
