"""``shearloop bench fuzz``: hostile messages on every key against a real server and controller.

::

    shearloop bench fuzz [--quick] [--messages N] [--seconds S] [--keys K,K] [--seed N] [--out DIR]

A sim server (scene ``extruder-surrogate``, realtime, 20 ticks per second) and a PID controller host
run as subprocesses on loopback; this process floods one key at a time with the hostile payloads of
:mod:`shearloop.bench.fuzzer` (default 10,000 per key, ``--quick`` 1,000; ``--seconds S`` repeats a key's
flood until it has lasted S seconds) and then watches the loop for 1.5 s. The table has, per key:
messages sent and their rate, crashes (a process died), hijacks (samples whose omega no command of
the real controller asked for, fail-safe entries, the controller answering under half the ticks
after the flood), the share of the ticks after the flood the controller answered, and the resident
memory of both processes before, half-way through (by messages, or by time with ``--seconds``) and
after the flood: growth between the last two shows whether memory stays flat. Exit status 1 if there was a crash or a hijack.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from . import fuzzer as fuzz

__all__ = ["register", "cmd_fuzz"]


def register(subparsers: Any) -> argparse.ArgumentParser:
    """Add ``fuzz`` to the subparsers of ``shearloop bench``."""
    p = subparsers.add_parser("fuzz", help="hostile messages on every key: crashes, hijacks, memory",
                              description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="1,000 messages per key instead of 10,000")
    p.add_argument("--messages", type=int, metavar="N", help="messages per key (overrides --quick)")
    p.add_argument("--seconds", type=float, default=0.0, metavar="S", help="flood each key at least S seconds")
    p.add_argument("--keys", default=",".join(fuzz.KEYS), metavar="K,K", help="keys to fuzz (default: all)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", metavar="DIR", help="folder for the processes' logs (default: a temporary one)")
    p.set_defaults(func=cmd_fuzz)
    return p


def cmd_fuzz(args: argparse.Namespace) -> int:
    n = args.messages if args.messages is not None else (1000 if args.quick else 10_000)
    keys = [k.strip() for k in args.keys.split(",") if k.strip()]
    bad = [k for k in keys if k not in fuzz.KEYS]
    if bad or not keys:
        print(f"shearloop: error: bench fuzz: unknown key {bad[0] if bad else '(none)'!r} "
              f"(one of {', '.join(fuzz.KEYS)})", file=sys.stderr)
        return 2
    if n < 1 or not args.seconds >= 0:
        print("shearloop: error: bench fuzz: --messages must be >= 1 and --seconds >= 0", file=sys.stderr)
        return 2
    if args.out and not Path(args.out).is_dir():
        print(f"shearloop: error: bench fuzz: --out folder {args.out!r} does not exist", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory(prefix="shearloop-fuzz-") as tmp:
        work = Path(args.out or tmp)
        t0 = time.monotonic()
        try:
            results = fuzz.run(n, keys=keys, seed=args.seed, workdir=work, min_s=args.seconds,
                               log=lambda s: print(s, file=sys.stderr, flush=True))
        except RuntimeError as e:
            print(f"shearloop: error: bench fuzz: {e}", file=sys.stderr)
            return 1
        print(fuzz.table(results))
        total = sum(r.sent for r in results)
        crashes = sum(len(r.crashes) for r in results)
        hijacks = sum(r.hijacks for r in results)
        print(f"\n{total} messages on {len(results)} keys in {time.monotonic() - t0:.0f} s: "
              f"{crashes} crashes, {hijacks} hijacks")
        for r in results:
            for c in r.crashes:
                print(f"crash on {r.key}: {c} (logs in {work})")
    return 1 if crashes or hijacks else 0
