"""``shearloop bench viewer``: a short real run prints the RSS table; bad input is refused."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _bench(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "shearloop.cli", "bench", "viewer", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=timeout)


def test_short_run_prints_rss_rows_of_a_live_viewer():
    r = _bench("--minutes", "0.1", "--every", "2")
    assert r.returncode == 0, r.stderr
    rows = [ln.split() for ln in r.stdout.splitlines() if ln.strip() and ln.split()[0].replace(".", "").isdigit()]
    assert len(rows) >= 3
    rss = [float(x[1]) for x in rows]
    samples = [int(x[3]) for x in rows]
    assert all(50 < m < 4000 for m in rss)  # a live Python + Rerun process, MiB
    assert samples[-1] > samples[0]  # the loop ran while it was measured
    assert "RSS growth over the second half" in r.stdout


def test_bad_input_is_one_line_and_exit_2():
    r = _bench("--minutes", "-1")
    assert r.returncode == 2 and "--minutes" in r.stderr
    r = _bench("--memory-limit", "much")
    assert r.returncode == 2 and "memory limit" in r.stderr
