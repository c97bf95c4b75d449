"""``shearloop bench loop``'s own code path (not its timings): the plant ticks as the server's does."""
from __future__ import annotations

import pytest

from shearloop.bench.loop import measure


def test_bench_loop_ticks_the_engine_plant():
    r = measure("extruder-live", 24, ticks=2, preshear=0.02)
    assert r["n"] == 24 and r["interval"] == pytest.approx(0.1)
    assert r["steps_per_tick"] >= 1 and r["ticks_per_s"] == pytest.approx(1.0 / r["median_s"])
    # ms per step from the same ticks: total wall over total steps
    assert r["ms_per_step"] == pytest.approx(1e3 * 2 * r["mean_s"] / (2 * r["steps_per_tick"]), rel=1e-9)
