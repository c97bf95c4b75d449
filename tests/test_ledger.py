"""The energy ledger's warnings (a pure function of the ledger's terms)."""
from __future__ import annotations

import pytest

from sim_server.ledger import NUMERICAL_LIMIT, REMAINDER_LIMIT, ledger_warning


def _ledger(**shares: float) -> dict[str, float]:
    """A ledger with P = 1 whose terms are the given shares of P; the rest goes to lubrication."""
    terms = {"diss_drag": 0.05, "diss_sliding": 0.1, "diss_numerical": 0.01, "diss_dashpot": 0.0,
             "elastic_rate": 0.0, "remainder": 0.0, **shares}
    lub = 1.0 - sum(terms[k] for k in ("diss_drag", "diss_sliding", "diss_numerical", "diss_dashpot",
                                       "elastic_rate", "remainder"))
    contact = 1.0 - lub - terms["diss_drag"] - terms["elastic_rate"]
    return {"power": 1.0, "diss_lub": lub, "contact_dissipation": contact, **terms}


def test_a_closed_passive_ledger_gives_no_warning():
    assert ledger_warning(_ledger()) is None
    assert ledger_warning(_ledger(diss_numerical=NUMERICAL_LIMIT * 0.99)) is None
    assert ledger_warning(None) is None and ledger_warning({**_ledger(), "power": 0.0}) is None
    # springs that store energy are not a source
    assert ledger_warning(_ledger(diss_sliding=0.0, diss_numerical=0.0, elastic_rate=0.03)) is None


@pytest.mark.parametrize("shares,words", [
    ({"remainder": 1.5 * REMAINDER_LIMIT}, "does not close: +3.0%"),
    ({"diss_numerical": 0.085}, "integrator damping: 8.5% of the power"),
])
def test_each_problem_is_named(shares, words):
    got = ledger_warning(_ledger(**shares))
    assert got is not None and words in got, got


def test_contacts_that_deliver_energy_are_named_first():
    bad = _ledger()
    bad["contact_dissipation"] = -3 * REMAINDER_LIMIT
    bad["diss_numerical"] = 0.2
    assert ledger_warning(bad).startswith("friction not resolved: the contacts delivered 6.0%")
