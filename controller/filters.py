"""Measurement conditioning and output limiting shared by the built-in plugins.

Why median-of-k then EMA for the stress
---------------------------------------
At the tiny N the co-simulation runs at (tens to hundreds of particles) the interval-averaged
eta_r is dominated by contact-network noise: relative scatter of tens of percent per sample, with
intermittent bursts when a force chain forms or fails (heavy tails: single samples two or three
times the running level). A linear low-pass strong enough to tame those bursts would add a lag
comparable to the plant's own relaxation strain and cost phase margin. A running median of k
samples removes isolated bursts (any excursion shorter than k/2 samples) at the price of about
(k-1)/2 samples of delay for genuine steps; the EMA after it (first order, strain constant
``filter_strain``, exact in strain for any sample spacing: ``alpha = 1 - exp(-dt / filter_strain)``)
then attenuates the remaining, roughly Gaussian scatter. k = 3 is the smallest useful median
(one sample of delay); ``tune`` includes the EMA in the loop it analyses.
"""
from __future__ import annotations

import math
from collections import deque
from typing import Any, Mapping

import numpy as np

__all__ = ["MedianEma", "clamp", "limit_output"]


def clamp(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


def limit_output(v: float, u_prev: float, dt: float, lo: float, hi: float, rate: float) -> tuple[float, bool, bool]:
    """Apply output limits then a rate limit (per unit strain); returns ``(u, saturated, rate_limited)``."""
    u = clamp(v, lo, hi)
    saturated = u != v
    rate_limited = False
    if math.isfinite(rate):
        step = rate * dt
        u2 = clamp(u, u_prev - step, u_prev + step)
        rate_limited = u2 != u
        u = clamp(u2, lo, hi)
    return u, saturated, rate_limited


class MedianEma:
    """Running median of the last ``k`` samples followed by an EMA with strain constant ``tau``.

    NaN samples are skipped (the filter holds). ``tau = 0`` disables the EMA, ``k = 1`` the median.
    """

    def __init__(self, k: int = 3, tau: float = 0.1) -> None:
        self.k = int(k)
        self.tau = float(tau)
        self.buf: deque[float] = deque(maxlen=self.k)
        self.value: float = math.nan

    def reconfigure(self, k: int, tau: float) -> None:
        self.k, self.tau = int(k), float(tau)
        self.buf = deque(list(self.buf)[-self.k:], maxlen=self.k)

    def reset(self, value: float | None = None) -> None:
        """Forget the history; seed with ``value`` (the median buffer filled with it) when given."""
        self.buf.clear()
        self.value = math.nan
        if value is not None and math.isfinite(value):
            self.buf.extend([float(value)] * self.k)
            self.value = float(value)

    def update(self, x: float, dt: float) -> float:
        if not math.isfinite(x):
            return self.value
        self.buf.append(float(x))
        med = float(np.median(self.buf)) if len(self.buf) > 1 else float(x)
        if not math.isfinite(self.value) or self.tau <= 0.0:
            self.value = med
        else:
            alpha = -math.expm1(-max(dt, 0.0) / self.tau)
            self.value += alpha * (med - self.value)
        return self.value

    def state(self) -> dict[str, Any]:
        return {"filtered": self.value if math.isfinite(self.value) else None, "median_buffer": list(self.buf)}

    def load(self, state: Mapping[str, Any]) -> None:
        buf = state.get("median_buffer")
        filt = state.get("filtered")
        filt = float(filt) if isinstance(filt, (int, float)) and math.isfinite(filt) else None
        if isinstance(buf, (list, tuple)) and buf and all(isinstance(b, (int, float)) for b in buf):
            self.buf = deque([float(b) for b in buf][-self.k:], maxlen=self.k)
            self.value = filt if filt is not None else float(np.median(self.buf))
        else:
            self.reset(filt)
