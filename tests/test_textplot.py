"""Character scatter plots: points land in the right cells, log axes, bad input named."""
import pytest

from shearloop.textplot import Series, scatter


def _grid(lines: list[str]) -> list[str]:
    rows = [ln.split("|", 1)[1] for ln in lines if "|" in ln]
    return rows


def test_corners_and_middle_on_log_axes():
    lines = scatter([Series("a", "o", [(1, 1), (10, 0.1), (100, 0.01)])], width=21, height=11,
                    logx=True, logy=True)
    g = _grid(lines)
    assert len(g) == 11 and all(len(r) == 21 for r in g)
    assert g[0][0] == "o"  # (1, 1): top left
    assert g[5][10] == "o"  # (10, 0.1): centre of both log axes
    assert g[10][20] == "o"  # (100, 0.01): bottom right
    assert sum(r.count("o") for r in g) == 3
    assert any(ln.split() == ["1", "100"] for ln in lines)  # x range printed


def test_linear_axis_places_by_value_not_rank():
    g = _grid(scatter([Series("a", "x", [(0, 0), (1, 0), (10, 0)])], width=11, height=4))
    row = next(r for r in g if "x" in r)
    assert [i for i, ch in enumerate(row) if ch == "x"] == [0, 1, 10]


def test_overlap_of_two_series_and_dropped_points():
    lines = scatter([Series("a", "o", [(1, 1), (2, 2)]), Series("b", "x", [(1, 1), (-1, 3), (2, float("nan"))])],
                    width=10, height=5, logx=True)
    g = _grid(lines)
    assert g[-1][0] == "#"  # both series at (1, 1)
    assert any("b (2 not drawn)" in ln for ln in lines)


def test_bad_input_named():
    with pytest.raises(ValueError, match="marker"):
        scatter([Series("a", "oo", [(1, 1)])])
    with pytest.raises(ValueError, match="too small"):
        scatter([Series("a", "o", [(1, 1)])], width=3)
    assert scatter([Series("a", "o", [])]) == ["(no points to plot)"]
