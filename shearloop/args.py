"""What the commands' parsers share: the parser class, the usage error, and checked number types.

A usage problem raises :class:`UsageError`, which :func:`shearloop.cli.main` reports in one line
``shearloop: error: ...`` with exit status 2. The number types raise
:class:`argparse.ArgumentTypeError`, which the parser turns into a :class:`UsageError` naming the
argument (``argument --x: <message>``).
"""
from __future__ import annotations

import argparse
import math

__all__ = ["UsageError", "Parser", "int_list", "float_list", "positive_int", "nonneg_int", "finite_float", "nonneg_float",
           "positive_float"]


class UsageError(Exception):
    """A problem with the command line or its inputs: reported in one line, exit status 2."""


class Parser(argparse.ArgumentParser):
    """An argparse parser whose errors raise :class:`UsageError` instead of exiting."""

    def error(self, message: str) -> None:  # type: ignore[override]
        raise UsageError(f"{message} (see '{self.prog} --help')")


def nonneg_int_list(text: str) -> list[int]:
    """``"1,2"`` -> ``[1, 2]``: thread counts, each >= 0 (0: all cores), at least one."""
    try:
        values = [int(p) for p in text.replace(" ", "").split(",") if p]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers such as 1,2, got {text!r}")
    if not values:
        raise argparse.ArgumentTypeError("expected at least one thread count")
    bad = [v for v in values if v < 0]
    if bad:
        raise argparse.ArgumentTypeError(f"thread counts must be >= 0 (0: all cores), got {bad[0]}")
    return values


def int_list(text: str) -> list[int]:
    """``"250,500"`` -> ``[250, 500]``: particle numbers, each >= 2, at least one."""
    try:
        values = [int(p) for p in text.replace(" ", "").split(",") if p]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers such as 250,500, got {text!r}")
    if not values:
        raise argparse.ArgumentTypeError("expected at least one particle number")
    bad = [v for v in values if v < 2]
    if bad:
        raise argparse.ArgumentTypeError(f"particle numbers must be >= 2, got {bad[0]}")
    return values


def float_list(text: str) -> list[float]:
    """``"0,0.5,1"`` -> ``[0.0, 0.5, 1.0]`` (finite numbers, at least one)."""
    try:
        vals = [float(p) for p in text.replace(" ", "").split(",") if p]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers such as 0,0.5,1, got {text!r}")
    if not vals or not all(math.isfinite(v) for v in vals):
        raise argparse.ArgumentTypeError(f"expected finite comma-separated numbers, got {text!r}")
    return vals


def _int(text: str, expected: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {expected}, got {text!r}") from None


def positive_int(text: str) -> int:
    """An integer >= 1."""
    v = _int(text, "a positive integer")
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {v}")
    return v


def nonneg_int(text: str) -> int:
    """An integer >= 0."""
    v = _int(text, "an integer >= 0")
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {v}")
    return v


def finite_float(text: str) -> float:
    """A finite number."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return v


def nonneg_float(text: str) -> float:
    """A finite number >= 0."""
    v = finite_float(text)
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text}")
    return v


def positive_float(text: str) -> float:
    """A finite number > 0."""
    v = finite_float(text)
    if v <= 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
    return v
