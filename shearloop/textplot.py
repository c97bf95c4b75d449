"""Scatter plots drawn in characters, for terminals and Markdown (``bench accuracy``'s Pareto plot).

A plot is a grid of ``width x height`` cells; each series is drawn with its own marker character
(a later series overwrites an earlier one in a shared cell, and a cell hit by two series shows
``#``). Axes may be logarithmic (base 10); points outside a log axis' domain (<= 0) or non-finite
are left out and counted in the legend.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

__all__ = ["Series", "scatter"]


@dataclass(frozen=True)
class Series:
    """One set of points, drawn with ``marker``; ``label`` names it in the legend."""

    label: str
    marker: str
    points: Sequence[tuple[float, float]]


def _transform(v: float, log: bool) -> float:
    if not math.isfinite(v) or (log and v <= 0):
        return math.nan
    return math.log10(v) if log else v


def _range(vals: list[float]) -> tuple[float, float]:
    lo, hi = min(vals), max(vals)
    if hi - lo < 1e-12:
        lo, hi = lo - 0.5, hi + 0.5
    return lo, hi


def _tick(v: float, log: bool) -> str:
    val = 10 ** v if log else v
    return f"{val:.3g}" if val == 0 or 1e-3 <= abs(val) < 1e5 else f"{val:.1e}"


def scatter(series: Sequence[Series], width: int = 60, height: int = 16, logx: bool = False,
            logy: bool = False, xlabel: str = "x", ylabel: str = "y", title: str = "") -> list[str]:
    """The plot as lines of text: title, y range, grid with a left axis, x range, legend."""
    if width < 8 or height < 4:
        raise ValueError(f"text plot of {width}x{height} cells is too small (at least 8x4)")
    kept: list[tuple[int, float, float]] = []
    dropped = [0] * len(series)
    for i, s in enumerate(series):
        if len(s.marker) != 1:
            raise ValueError(f"series '{s.label}': marker must be one character, got {s.marker!r}")
        for x, y in s.points:
            tx, ty = _transform(float(x), logx), _transform(float(y), logy)
            if math.isnan(tx) or math.isnan(ty):
                dropped[i] += 1
            else:
                kept.append((i, tx, ty))
    lines = [title] if title else []
    if not kept:
        return lines + ["(no points to plot)"]
    x0, x1 = _range([p[1] for p in kept])
    y0, y1 = _range([p[2] for p in kept])
    grid = [[" "] * width for _ in range(height)]
    owner: dict[tuple[int, int], int] = {}
    for i, tx, ty in kept:
        c = min(width - 1, int(round((tx - x0) / (x1 - x0) * (width - 1))))
        r = height - 1 - min(height - 1, int(round((ty - y0) / (y1 - y0) * (height - 1))))
        prev = owner.get((r, c))
        grid[r][c] = "#" if prev is not None and prev != i else series[i].marker
        owner[(r, c)] = i
    top, bottom = _tick(y1, logy), _tick(y0, logy)
    pad = max(len(top), len(bottom))
    lines.append(f"{ylabel}{' (log)' if logy else ''}")
    for r, row in enumerate(grid):
        label = top if r == 0 else bottom if r == height - 1 else ""
        lines.append(f"{label:>{pad}} |{''.join(row)}")
    lines.append(" " * pad + " +" + "-" * width)
    left, right = _tick(x0, logx), _tick(x1, logx)
    lines.append(" " * (pad + 2) + left + " " * max(1, width - len(left) - len(right)) + right)
    lines.append(" " * (pad + 2) + f"{xlabel}{' (log)' if logx else ''}")
    for i, s in enumerate(series):
        note = f" ({dropped[i]} not drawn)" if dropped[i] else ""
        lines.append(f"  {s.marker} {s.label}{note}")
    if len(series) > 1:
        lines.append("  # two series in one cell")
    return lines
