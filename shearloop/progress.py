"""Progress bars over strain: one format for every command that shears (``simulate``, the benches)."""
from __future__ import annotations

import sys

from tqdm import tqdm

#: strain to three decimals (tqdm's default prints float sums such as 2.0999999999999996)
_FORMAT = "{l_bar}{bar}| {n:.3f}/{total:.3f} strain [{elapsed}<{remaining}%s{postfix}]"


def strain_bar(total: float, desc: str, rate: bool = True) -> tqdm:
    """A tqdm bar over ``total`` units of strain on stderr, with tqdm's rate unless ``rate`` is
    False (a caller that writes its own in the postfix); off where tqdm's ``disable=None`` says so
    (stderr not a terminal)."""
    return tqdm(total=round(total, 9), desc=desc, unit="strain", file=sys.stderr, disable=None,
                dynamic_ncols=True, bar_format=_FORMAT % (", {rate_fmt}" if rate else ""))


def advance(bar: tqdm, d: float) -> None:
    """Add ``d`` strain to ``bar``, never past its total (float steps may overshoot it)."""
    bar.update(min(d, max(bar.total - bar.n, 0.0)))
