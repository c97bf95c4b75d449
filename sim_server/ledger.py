"""The energy ledger of a run: where the power put into the particles goes.

Over the sampled windows after the first (so that the spring-energy change is measured between two
window ends), per unit volume and time (eta rate_ref^2):

``P = power - diss_solvent`` (the power put into the particles) ``= diss_lub + diss_drag +
diss_sliding + diss_numerical + diss_dashpot + dE/dt + remainder``.

``diss_dashpot`` is LF_DEM's contact dashpot (``physics.contacts.damping = "dashpot"``), a
dissipative contact force; rows without the column count it as 0.

``diss_numerical`` is the backward-Euler damping of the implicit springs, ``k (v dt)^2 / 2`` per
step: the dissipation of contact relaxation faster than a step, which vanishes as dt -> 0.
``remainder`` is what no term explains (solver tolerance, the geometry's curvature over a step, a
stick/slip active set stopped before it settled); it must stay small. Contacts are a net source of
energy when ``P - diss_lub - diss_drag - dE/dt`` (their dissipation) is negative: a passive
Cundall-Strack contact can only store or dissipate.
"""
from __future__ import annotations

import math

__all__ = ["NUMERICAL_LIMIT", "REMAINDER_LIMIT", "energy_ledger", "ledger_warning"]

#: largest acceptable |remainder| and contact source, as fractions of P
REMAINDER_LIMIT = 0.02
#: largest acceptable share of P taken by the springs' backward-Euler damping (diss_numerical)
NUMERICAL_LIMIT = 0.05

_TERMS = ("diss_lub", "diss_drag", "diss_sliding", "diss_numerical", "diss_dashpot")
_COLUMNS = {"diss_lub": "diss_lub", "diss_drag": "diss_drag", "diss_sliding": "diss_sliding",
            "diss_numerical": "diss_contact", "diss_dashpot": "diss_dashpot"}


def energy_ledger(rows: list[dict]) -> dict[str, float] | None:
    """Time-mean ledger terms over ``rows[1:]`` (None with fewer than two rows)."""
    if len(rows) < 2:
        return None
    used = rows[1:]
    t = sum(r["duration"] for r in used)
    if not t > 0:
        return None

    def mean(key: str) -> float:
        return sum(r.get(key, 0.0) * r["duration"] for r in used) / t

    out = {"power": mean("power") - mean("diss_solvent")}
    for term, column in _COLUMNS.items():
        out[term] = mean(column)
    out["elastic_rate"] = (rows[-1]["elastic_energy"] - rows[0]["elastic_energy"]) / t
    out["remainder"] = out["power"] - sum(out[k] for k in _TERMS) - out["elastic_rate"]
    out["contact_dissipation"] = out["power"] - out["diss_lub"] - out["diss_drag"] - out["elastic_rate"]
    return out


def ledger_warning(ledger: dict[str, float] | None, springs: str = "implicit") -> str | None:
    """A one-line warning when the contacts create energy, the ledger does not close, or the
    integrator's damping of the springs takes more than ``NUMERICAL_LIMIT`` of the power; else None.
    With ``springs = "explicit"`` the first two name the likely cause: springs too stiff for an
    explicit step."""
    if not ledger or not math.isfinite(ledger["power"]) or ledger["power"] <= 0:
        return None
    p = ledger["power"]
    if springs == "explicit":
        friction_fix = ledger_fix = ("explicit springs are unstable where k dt exceeds the pairs' resistance: "
                                     "set run.springs = 'implicit' or lower run.disp_max")
    else:
        friction_fix = "lower run.disp_max or raise run.friction_passes"
        ledger_fix = "lower run.disp_max or run.tol, or raise run.friction_passes"
    if ledger["contact_dissipation"] < -REMAINDER_LIMIT * p:
        return (f"friction not resolved: the contacts delivered {-ledger['contact_dissipation'] / p:.1%} of the "
                f"power put in (a passive contact cannot); {friction_fix}")
    if abs(ledger["remainder"]) > REMAINDER_LIMIT * p:
        return (f"energy ledger does not close: {ledger['remainder'] / p:+.1%} of the power put in is unexplained; "
                f"{ledger_fix}")
    if ledger["diss_numerical"] > NUMERICAL_LIMIT * p:
        return (f"integrator damping: {ledger['diss_numerical'] / p:.1%} of the power put in is backward Euler's "
                f"damping of the stiff contact springs, not physics (it shrinks with the step); lower run.disp_max")
    return None
