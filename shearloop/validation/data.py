"""Validation table access and the statistics behind the verdicts (no figures, no report text).

:class:`Data` indexes the rows of ``runs.csv`` by tag and parameters. Verdicts: every statement is a
predicate on measured quantities; the quantities are drawn :data:`DRAWS` times from their error
distributions (log-normal for viscosities and dissipations, :func:`pos_draws`; normal for fractions,
:func:`lin_draws`; widths from the block standard errors of :mod:`protocols.measurements`) and the
predicate's probability P over the draws gives the :func:`verdict`. :func:`ao_drop_series` is the
Fig 3B table (eta_SS and eta_AO against phi), shared by the figure and the report.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import NamedTuple, Sequence

import numpy as np

__all__ = ["DRAWS", "AGREE", "DISAGREE", "OPEN", "MISSING", "cell", "json_list", "Data", "pos_draws", "lin_draws",
           "Verdict", "verdict", "interval_text", "pm_text", "fit_phi_m", "AODropPoint", "ao_drop_series",
           "ratio_with_sem"]

DRAWS = 4000
AGREE, DISAGREE, OPEN, MISSING = ("agree", "disagree", "not resolved at this scale", "not measured at this scale")


# ---------------------------------------------------------------------------------------------
# table access
# ---------------------------------------------------------------------------------------------

def cell(row: dict, key: str) -> float:
    """``row[key]`` as a float; NaN when absent, empty or not a number."""
    try:
        v = float(row.get(key, "nan") or "nan")
    except ValueError:
        return math.nan
    return v


def json_list(text: str) -> list[float]:
    """A JSON list cell (per-cycle series) as floats; empty when absent or malformed."""
    try:
        return [float(v) for v in json.loads(text)] if text else []
    except (ValueError, TypeError):
        return []


class Data:
    """The validation table indexed by tag and parameters."""

    def __init__(self, rows: Sequence[dict]):
        self.rows = list(rows)

    def find(self, tag: str, **params: float) -> dict | None:
        keymap = {"phi": "system.phi", "mu": "physics.contacts.mu", "omega": "protocol.omega",
                  "omega_pri": "protocol.omega_pri", "n": "protocol.n", "alpha": "protocol.alpha"}
        for r in self.rows:
            if r.get("tag") != tag:
                continue
            if all(math.isclose(cell(r, keymap[k]), float(v), rel_tol=1e-9, abs_tol=1e-12) for k, v in params.items()):
                return r
        return None

    def value(self, tag: str, key: str, **params: float) -> tuple[float, float]:
        """(value, sem) of measurement ``key`` (sem from ``key_sem`` when the table has it)."""
        r = self.find(tag, **params)
        if r is None:
            return math.nan, math.nan
        return cell(r, key), cell(r, key + "_sem")

    def eta(self, phi: float, omega: float, mu: float = 1.0) -> tuple[float, float]:
        if omega == 0:
            return self.value("SS", "eta_r", phi=phi, mu=mu)
        return self.value("SO", "eta_r", phi=phi, mu=mu, omega=omega)

    def so_row(self, phi: float, omega: float, mu: float = 1.0) -> dict | None:
        return self.find("SS", phi=phi, mu=mu) if omega == 0 else self.find("SO", phi=phi, mu=mu, omega=omega)


# ---------------------------------------------------------------------------------------------
# uncertainty propagation by sampling
# ---------------------------------------------------------------------------------------------

_rng = np.random.default_rng(20180706)


def pos_draws(x: float, s: float) -> np.ndarray | None:
    """Samples of a positive quantity x +/- s (log-normal); None without a usable error bar."""
    if not (math.isfinite(x) and math.isfinite(s)) or x <= 0:
        return None
    return x * np.exp(_rng.normal(0.0, s / x, DRAWS) - 0.5 * (s / x) ** 2)


def lin_draws(x: float, s: float, lo: float = -math.inf, hi: float = math.inf) -> np.ndarray | None:
    if not (math.isfinite(x) and math.isfinite(s)):
        return None
    return np.clip(_rng.normal(x, s, DRAWS), lo, hi)


@dataclass
class Verdict:
    statement: str
    measured: str
    verdict: str
    criterion: str
    figure: str = ""
    probability: float = math.nan


def verdict(p: float | None) -> str:
    if p is None or not math.isfinite(p):
        return OPEN
    if p >= 0.95:
        return AGREE
    if p <= 0.05:
        return DISAGREE
    return OPEN


def interval_text(samples: np.ndarray) -> str:
    lo, mid, hi = np.percentile(samples, [16, 50, 84])
    return f"{mid:.3g} (68 %: {lo:.3g} to {hi:.3g})"


def pm_text(x: float, s: float, fmt: str = ".3g") -> str:
    if not math.isfinite(x):
        return "n/a"
    return f"{x:{fmt}} ± {s:{fmt}}" if math.isfinite(s) else f"{x:{fmt}} (no error bar)"


def fit_phi_m(phis: Sequence[float], eta_draws: np.ndarray) -> np.ndarray:
    """phi_m per draw from ``ln eta = c - 2 ln(1 - phi / phi_m)`` (least squares; draws x points)."""
    phis = np.asarray(phis, float)
    grid = np.linspace(phis.max() + 1e-3, 0.80, 800)
    le = np.log(eta_draws)  # (k, m)
    g = -2.0 * np.log(1.0 - phis[None, :] / grid[:, None])  # (G, m)
    resid = le[:, None, :] - g[None, :, :]  # (k, G, m)
    resid -= resid.mean(axis=2, keepdims=True)  # best c per (draw, grid)
    sse = np.einsum("kgm,kgm->kg", resid, resid)
    return grid[np.argmin(sse, axis=1)]


# ---------------------------------------------------------------------------------------------
# Fig 3B: viscosity drop of AO against steady shear as a function of phi
# ---------------------------------------------------------------------------------------------

class AODropPoint(NamedTuple):
    """One volume fraction of Fig 3B: eta_SS, eta_AO,primary (n = 1, alpha_ref) and their ratio, each +/- sem."""

    phi: float
    eta_ss: float
    eta_ss_sem: float
    eta_ao: float
    eta_ao_sem: float
    ratio: float
    ratio_sem: float

    @property
    def drop(self) -> float:
        """Relative viscosity drop 1 - eta_AO / eta_SS (its sem is ``ratio_sem``)."""
        return 1.0 - self.ratio


def ao_drop_series(data: Data, plan) -> list[AODropPoint]:
    """Fig 3B points at ``plan.ao_drop_phis``: SS (mu_s = 1) against AO n = 1, alpha = ``plan.ao_alpha_ref``.

    The ratio's error is the first-order propagation of the two block errors (NaN when either is
    missing); missing runs give NaN entries, never a dropped point.
    """
    out = []
    for phi in plan.ao_drop_phis:
        ss = data.eta(phi, 0.0)
        ao = data.value("AO", "eta_r_primary", phi=phi, n=1, alpha=plan.ao_alpha_ref)
        out.append(AODropPoint(phi, *ss, *ao, *ratio_with_sem(ao, ss)))
    return out


def ratio_with_sem(num: tuple[float, float], den: tuple[float, float]) -> tuple[float, float]:
    """(a / b, its first-order standard error) from (a, sem_a) and (b, sem_b); NaN where undefined."""
    (a, sa), (b, sb) = num, den
    if not (math.isfinite(a) and math.isfinite(b)) or b <= 0 or a == 0:
        return (a / b if math.isfinite(a) and math.isfinite(b) and b > 0 else math.nan), math.nan
    r = a / b
    return r, abs(r) * math.hypot(sa / a, sb / b)
