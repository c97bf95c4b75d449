"""``shearloop bench cost``: settings timed in turn from one state.

Run on scene ``lfdem-reference`` (its shipped contacts, lubrication and step) at N = 60 instead of
500 and over a few hundredths of strain, so that the test takes seconds; what is checked (each case
steps from the same state with its own settings; counts are deterministic) does not depend on N.
"""
from __future__ import annotations

from sim_server.scene import load_scene

from shearloop import cli
from shearloop.bench.cost import CaseCost, measure, shear_to, table
from shearloop.bench.step_error import Case
from shearloop.configs import engine_for

SMALL = ["system.n=60"]


def test_cases_start_from_one_state_and_step_with_their_own_settings():
    """Two copies of one case take the same steps and iterations (deterministic, same start); a
    looser solver tolerance takes fewer CG iterations on the same steps' worth of strain; the
    state the cases copy is left where it was."""
    scene = load_scene("lfdem-reference", SMALL)
    engine = engine_for(scene)
    shear_to(engine, 1.0, 0.02)
    t_start, steps_start = engine.time, engine.steps
    cases = [Case("midpoint", 1e-3), Case("midpoint", 1e-3), Case("midpoint", 1e-3, 1e-3), Case("euler", 2e-3)]
    costs = measure(engine, 1.0, cases, 0.02, 0.04, 0.01)
    assert (engine.time, engine.steps) == (t_start, steps_start)
    same, again, loose, euler = costs
    assert all(abs(c.strain - 0.02) < 1e-9 and c.cpu_s > 0 and c.wall_s >= 0.5 * c.cpu_s for c in costs)
    assert (same.steps, same.iterations) == (again.steps, again.iterations) and same.steps > 0
    assert loose.iterations < same.iterations
    assert euler.steps < same.steps  # twice the step
    text = table(costs, against=300.0)
    assert "midpoint 0.001 tol 0.001" in text and "euler 0.002" in text and "fewer than 300" in text
    assert "wall s/strain" in text.splitlines()[0]
    # a case that an interrupt stopped before its first slice prints nan, not a ZeroDivisionError
    assert "nan" in table([costs[0], CaseCost(Case("euler", 1e-3))]).splitlines()[-1]


def test_the_command_prints_the_table_and_writes_the_plot(tmp_path, capsys):
    png = tmp_path / "cost.png"
    rc = cli.main(["bench", "cost", "--set", "system.n=30", "--from", "0.01", "--to", "0.02", "--slice", "0.005",
                   "--case", "euler:2e-3", "--case", "midpoint:2e-3:1e-4", "--against", "100", "--plot", str(png)])
    out = capsys.readouterr().out
    assert rc == 0
    assert "euler 0.002" in out and "midpoint 0.002 tol 0.0001" in out and "fewer than 100" in out
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_bad_arguments_are_named(capsys):
    for argv, word in ((["--from", "2", "--to", "1"], "--from < --to"), (["--case", "rk4:1e-3"], "euler or midpoint"),
                       (["--against", "-1"], "--against"), (["--init", "/nonexistent.dat"], "not found"),
                       (["--set", "run.tol=fast"], "run.tol")):
        assert cli.main(["bench", "cost", *argv]) == 2
        assert word in capsys.readouterr().err
