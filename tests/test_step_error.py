"""``shearloop bench step-error``: the time-step error of eta_r on still-correlated trajectories.

Run on scene ``lfdem-reference`` (its shipped contacts, lubrication, dashpot and step), at N = 60
instead of its 500 and over 0.1 strain instead of 1, so that the test takes seconds: the property
checked (the error shrinks with the step, from one deterministic start) does not depend on N.
"""
from __future__ import annotations

import numpy as np
import pytest

from shearloop import cli
from shearloop.bench.step_error import Case, parse_case, relative_errors, run_case, sliding_errors

SMALL = ("system.n=60",)


def test_cases_parse_and_bad_ones_are_named():
    assert parse_case("midpoint:1e-3") == Case("midpoint", 1e-3)
    assert parse_case("euler:2e-3:1e-4") == Case("euler", 2e-3, 1e-4)
    assert "run.tol=0.0001" in Case("euler", 2e-3, 1e-4).overrides
    assert not any(o.startswith("run.tol") for o in Case("euler", 2e-3).overrides)
    for bad, word in (("rk4:1e-3", "euler or midpoint"), ("euler", "INTEGRATOR:DISP_MAX"),
                      ("euler:1e-3:1e-4:1", "INTEGRATOR:DISP_MAX"), ("euler:1e-3:0", "tol must be positive"),
                      ("euler:fast", "not a number"), ("euler:-1e-3", "positive"), ("euler:nan", "positive")):
        with pytest.raises(ValueError, match=word):
            parse_case(bad)


def test_the_step_error_shrinks_with_the_step_and_the_run_is_deterministic():
    """From the same packing, Euler's block errors against a fine midpoint reference fall as
    disp_max falls (first order: a 4x smaller step, about 4x smaller errors; 3x asked; measured 7x),
    and a case run twice gives identical blocks (the comparison rests on deterministic
    trajectories). The first block (0.02 strain) is left out of the comparison: it holds the
    relaxation of the fresh packing's overlaps, whose error falls only 2x here."""
    ref = run_case("lfdem-reference", None, Case("midpoint", 2.5e-4), 0.1, 0.02, SMALL)
    coarse = run_case("lfdem-reference", None, Case("euler", 2e-3), 0.1, 0.02, SMALL)
    fine = run_case("lfdem-reference", None, Case("euler", 5e-4), 0.1, 0.02, SMALL)
    again = run_case("lfdem-reference", None, Case("euler", 5e-4), 0.1, 0.02, SMALL)
    assert len(ref.blocks) == 5 and np.all(np.isfinite(ref.blocks)) and min(ref.blocks) > 1.0
    assert again.blocks == fine.blocks
    assert np.all(relative_errors(ref, ref) == 0.0)
    assert len(ref.sliding) == 5 and all(0.0 <= x <= 1.0 for x in ref.sliding) and max(ref.sliding) > 0.0
    assert again.sliding == fine.sliding and np.all(sliding_errors(ref, ref) == 0.0)
    e_coarse = np.abs(relative_errors(coarse, ref)[1:]).max()
    e_fine = np.abs(relative_errors(fine, ref)[1:]).max()
    assert 0.0 < e_fine < e_coarse / 3, (e_coarse, e_fine)
    assert e_coarse < 0.05  # a step of 2e-3 is still a small error here
    # the finer step costs more steps per strain
    assert fine.steps_per_strain > 3 * coarse.steps_per_strain


def test_the_command_prints_the_table_and_writes_the_plot(tmp_path, capsys):
    png = tmp_path / "step-error.png"
    rc = cli.main(["bench", "step-error", "--set", "system.n=30", "--strain", "0.04", "--block", "0.02",
                   "--case", "euler:2e-3", "--case", "midpoint:1e-3:1e-4", "--reference", "midpoint:5e-4",
                   "--plot", str(png)])
    out = capsys.readouterr().out
    assert rc == 0
    assert "euler 0.002" in out and "midpoint 0.001 tol 0.0001" in out and "midpoint 0.0005 (ref)" in out
    assert "max |d slide|" in out and "sliding fraction per block:" in out
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("args, word", [(["--case", "rk4:1e-3"], "rk4"), (["--set", "system.n=-3"], "system.n"),
                                        (["--strain", "0.01", "--block", "0.02"], "--strain"),
                                        (["--init", "no-such-file.dat", "--strain", "0.02", "--block", "0.01"],
                                         "no-such-file.dat")])
def test_bad_input_is_one_clear_error(args, word, capsys):
    assert cli.main(["bench", "step-error", *args]) == 2
    err = capsys.readouterr().err
    assert err.startswith("shearloop: error: bench step-error:") and word in err
