"""The command line of ``shearloop validate --scale paper`` (arguments in :func:`.command.register`).

Checks the arguments (bad values: one ``shearloop: error:`` line, exit 2), builds the point set,
runs the missing points (:func:`.paper.run_points`) unless ``--report-only``, then regenerates the
table and the report from the store (:func:`.paper_report.write_paper_report`). Exit status: 0,
1 when a point failed, 130 when interrupted.
"""
from __future__ import annotations

import argparse
import math
import sys
from dataclasses import replace
from pathlib import Path
from typing import TextIO

from .points import PAPER, paper_points, select_points

__all__ = ["cmd_paper", "paper_command_line"]


def paper_command_line(args: argparse.Namespace) -> str:
    """The command that regenerates the report from the same store (printed at the top of report.md)."""
    parts = ["shearloop validate --scale paper --report-only"]
    if args.results != "docs/reproduction":
        parts.append(f"--results {args.results}")
    if args.n is not None:
        parts.append(f"--n {args.n}")
    if args.strain is not None:
        parts.append(f"--strain {args.strain:g}")
    if args.seeds != "1,2":
        parts.append(f"--seeds {args.seeds}")
    return " ".join(parts)


def _seeds(text: str) -> tuple[int, ...]:
    try:
        seeds = tuple(int(s) for s in text.split(",") if s.strip())
    except ValueError:
        raise ValueError(f"--seeds {text!r}: expected comma-separated integers, e.g. 1,2") from None
    if not seeds or len(set(seeds)) != len(seeds) or min(seeds) < 0:
        raise ValueError(f"--seeds {text!r}: needs distinct non-negative seeds")
    return seeds


def cmd_paper(args: argparse.Namespace, out: TextIO | None = None, err: TextIO | None = None) -> int:
    out = out or sys.stdout
    err = err or sys.stderr
    try:
        if args.n is not None and args.n < 2:
            raise ValueError("--n must be >= 2")
        if args.strain is not None and not (math.isfinite(args.strain) and args.strain > 0):
            raise ValueError(f"--strain {args.strain}: must be a positive number")
        if args.workers < 1:
            raise ValueError("--workers must be >= 1")
        seeds = _seeds(args.seeds)
        from .paper import parse_finish_by, probe_calibration, run_points

        finish_by = parse_finish_by(args.finish_by)
        plan = PAPER if args.n is None else replace(PAPER, n=args.n)
        if args.strain is not None:
            plan = replace(plan, strain_so=args.strain, strain_ao=args.strain)
        fs_ns = None if args.n is None else (max(2, args.n // 2), args.n, 2 * args.n)
        everything = paper_points(plan, seeds, finite_size_ns=fs_ns or (250, 500, 1000))
        chosen = select_points(everything, args.points)
        results = Path(args.results)
        status = 0
        if not args.report_only:
            cal = probe_calibration(chosen[0], err=err) if (args.probe and chosen) else None
            res = run_points(chosen, results, workers=args.workers, scheduler=args.scheduler, calibration=cal,
                             finish_by=finish_by, progress=not args.quiet, err=err)
            if res.get("interrupted"):
                print("shearloop validate: interrupted; finished points are kept, rerun to continue", file=err)
                status = 130
            elif res["failed"]:
                status = 1
        from .paper_report import write_paper_report

        report = write_paper_report(results, plan, everything, command=paper_command_line(args))
    except (OSError, ValueError) as exc:
        print(f"shearloop: error: {exc}", file=err)
        return 2
    print(f"shearloop validate: report {report}", file=out)
    return status
