"""The controller's one-line regulation status: format and rate limit."""
from __future__ import annotations

import math

import pytest

from controller.status_log import StatusLog, format_status


def test_format_names_every_quantity_and_the_relative_error():
    line = format_status(120, 412.3, 400.0, 3.214)
    assert line == "tick 120  eta_r 412.3  set point 400  omega 3.21  error +3.1%"
    assert format_status(3, math.nan, 400.0, 1.0).endswith("error n/a")
    assert "eta_r n/a" in format_status(3, None, None, 0.0)


def test_rate_limited_by_wall_time_but_set_point_changes_show_at_once():
    now = [0.0]
    lines: list[str] = []
    log = StatusLog(lines.append, period_s=5.0, clock=lambda: now[0])
    for tick in range(100):  # 10 ticks per second for 10 s at one set point
        now[0] = tick * 0.1
        log.report(tick, 500.0, 400.0, 2.0)
    assert [ln.split()[1] for ln in lines] == ["0", "50"]
    now[0] = 10.05
    assert log.report(100, 500.0, 250.0, 2.0)  # new set point: reported although not due
    assert not log.report(101, 500.0, 250.0, 2.0)
    assert log.lines == 3


def test_bad_period_is_refused():
    with pytest.raises(ValueError, match="status period"):
        StatusLog(print, period_s=-1.0)
