"""The prescribed flow protocols of Ness, Mari & Cates (2018): steady shear (SS), biaxial shear,
simple oscillatory (SO) and alternating oscillatory (AO) cross shear, and pure oscillation.

Each is a frozen dataclass whose rates and strains are closed-form functions of time; conventions
and units are those of :mod:`protocols.flows`. Parameters are checked where they come in, against
:data:`protocols.flows_params.PARAM_RULES`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

from .flows_params import PARAM_RULES, ParamsMixin, angular

__all__ = ["SteadyShear", "Biaxial", "SimpleOscillatory", "AlternatingOscillatory", "PureOscillation"]

TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class SteadyShear(ParamsMixin):
    """Steady simple shear (SS): ``rate_xy = rate``, ``rate_zy = 0``.

    Parameters
    ----------
    rate : float, default 1.0
        Primary shear rate, in ``rate_ref``; must be > 0.

    Notes
    -----
    ``strain_xy = rate * t``, ``strain_zy = 0``. No rate discontinuities.
    """

    name: ClassVar[str] = "SS"
    rate: float = PARAM_RULES["rate"].default


    def peak_rate(self) -> float:
        """Largest |rate| of the protocol, in ``rate_ref``: ``rate``."""
        return self.rate

    def oscillation_amplitude(self) -> float:
        """0: nothing oscillates."""
        return 0.0

    def rates(self, t: float) -> tuple[float, float]:
        """``(rate_xy, rate_zy) = (rate, 0)`` in ``rate_ref``."""
        return (self.rate, 0.0)

    def strains(self, t: float) -> tuple[float, float]:
        """``(strain_xy, strain_zy) = (rate * t, 0)``, dimensionless."""
        return (self.rate * t, 0.0)

    def next_boundary(self, t: float) -> float:
        """Always ``math.inf`` (the rates never jump)."""
        return math.inf


@dataclass(frozen=True)
class Biaxial(ParamsMixin):
    """Generalised biaxial shear: oscillation in x on top of steady shear, plus cross oscillation.

    ``strain_xy(t) = gamma0 sin(w_pri t + delta) + rate t - gamma0 sin(delta)``
    and ``strain_zy(t) = gamma0 sin(w t)``, with ``w = omega rate / gamma0``
    and ``w_pri = omega_pri rate / gamma0``.

    The constant ``- gamma0 sin(delta)`` (absent from the paper's formula)
    makes ``strain_xy(0) = 0``, so that strains are integrals of the rates from
    ``t = 0`` like every other protocol; it does not affect the rates.

    Parameters
    ----------
    rate : float, default 1.0
        Mean primary shear rate, in ``rate_ref``; > 0.
    gamma0 : float, default 0.01
        Oscillation strain amplitude (both directions), dimensionless; >= 0.
    omega : float, default 1.0
        Reduced cross-oscillation frequency ``w gamma0 / rate``,
        dimensionless; >= 0.
    omega_pri : float, default 0.0
        Reduced primary-oscillation frequency ``w_pri gamma0 / rate``,
        dimensionless; >= 0.
    delta : float, default 0.0
        Phase of the primary oscillation, in radians; any finite value.

    Notes
    -----
    Rates: ``rate_xy = rate + gamma0 w_pri cos(w_pri t + delta)``,
    ``rate_zy = gamma0 w cos(w t)``; smooth, so ``next_boundary`` is
    ``math.inf``. ``rate_xy`` may become negative when ``omega_pri > 1``.
    """

    name: ClassVar[str] = "biaxial"
    rate: float = PARAM_RULES["rate"].default
    gamma0: float = PARAM_RULES["gamma0"].default
    omega: float = PARAM_RULES["omega"].default
    omega_pri: float = PARAM_RULES["omega_pri"].default
    delta: float = PARAM_RULES["delta"].default


    @property
    def angular_frequency(self) -> float:
        """Cross-oscillation angular frequency ``w = omega rate / gamma0``, in ``rate_ref``."""
        return angular(self.omega, self.rate, self.gamma0)

    @property
    def angular_frequency_pri(self) -> float:
        """Primary-oscillation angular frequency ``w_pri = omega_pri rate / gamma0``, in ``rate_ref``."""
        return angular(self.omega_pri, self.rate, self.gamma0)

    def peak_rate(self) -> float:
        """Upper bound of |rate_xy| and |rate_zy|, in ``rate_ref``: ``max(gamma0 w, rate + gamma0 w_pri)``."""
        return max(self.gamma0 * self.angular_frequency, self.rate + self.gamma0 * self.angular_frequency_pri)

    def oscillation_amplitude(self) -> float:
        """``gamma0``, or 0 when both frequencies are zero."""
        return self.gamma0 if self.angular_frequency != 0.0 or self.angular_frequency_pri != 0.0 else 0.0

    def rates(self, t: float) -> tuple[float, float]:
        """``(rate_xy, rate_zy)`` at time ``t`` (1/rate_ref), in ``rate_ref``."""
        w, wp, g = self.angular_frequency, self.angular_frequency_pri, self.gamma0
        return (
            self.rate + g * wp * math.cos(wp * t + self.delta),
            g * w * math.cos(w * t),
        )

    def strains(self, t: float) -> tuple[float, float]:
        """``(strain_xy, strain_zy)`` at time ``t`` (1/rate_ref), dimensionless; zero at ``t = 0``."""
        w, wp, g = self.angular_frequency, self.angular_frequency_pri, self.gamma0
        return (
            g * (math.sin(wp * t + self.delta) - math.sin(self.delta)) + self.rate * t,
            g * math.sin(w * t),
        )

    def next_boundary(self, t: float) -> float:
        """Always ``math.inf`` (the rates are smooth)."""
        return math.inf


@dataclass(frozen=True)
class _CrossOscillation(ParamsMixin):
    """Shared part of SO and pure oscillation: ``strain_zy = gamma0 sin(w t)``, ``w = omega rate / gamma0``,
    with steady primary shear at ``rate`` when ``_primary`` is true and none otherwise."""

    _primary: ClassVar[bool] = True
    rate: float = PARAM_RULES["rate"].default
    gamma0: float = PARAM_RULES["gamma0"].default
    omega: float = PARAM_RULES["omega"].default


    @property
    def angular_frequency(self) -> float:
        """Cross angular frequency ``w = omega rate / gamma0``, in ``rate_ref``."""
        return angular(self.omega, self.rate, self.gamma0)

    @property
    def period(self) -> float:
        """Cross-oscillation period ``2 pi / w``, in ``1/rate_ref`` (``inf`` if ``w = 0``)."""
        w = self.angular_frequency
        return TWO_PI / w if w > 0.0 else math.inf

    def peak_rate(self) -> float:
        """Largest |rate|, in ``rate_ref``: ``max(rate, gamma0 w)`` (``rate`` also for pure oscillation,
        where it is the reference rate only)."""
        return max(self.gamma0 * self.angular_frequency, self.rate)

    def oscillation_amplitude(self) -> float:
        """``gamma0``, or 0 at zero frequency."""
        return self.gamma0 if self.angular_frequency != 0.0 else 0.0

    def rates(self, t: float) -> tuple[float, float]:
        """``(rate or 0, gamma0 w cos(w t))`` in ``rate_ref``."""
        w = self.angular_frequency
        return (self.rate if self._primary else 0.0, self.gamma0 * w * math.cos(w * t))

    def strains(self, t: float) -> tuple[float, float]:
        """``(rate t or 0, gamma0 sin(w t))``, dimensionless."""
        w = self.angular_frequency
        return (self.rate * t if self._primary else 0.0, self.gamma0 * math.sin(w * t))

    def next_boundary(self, t: float) -> float:
        """Always ``math.inf`` (the rates are smooth)."""
        return math.inf


@dataclass(frozen=True)
class SimpleOscillatory(_CrossOscillation):
    """Simple oscillatory cross shear (SO): steady primary shear plus cross oscillation.

    ``strain_xy = rate t``, ``strain_zy = gamma0 sin(w t)``, with
    ``w = omega rate / gamma0``. This is :class:`Biaxial` with
    ``omega_pri = 0``.

    Parameters
    ----------
    rate : float, default 1.0
        Primary shear rate, in ``rate_ref``; > 0.
    gamma0 : float, default 0.01
        Cross strain amplitude, dimensionless; >= 0.
    omega : float, default 1.0
        Reduced frequency ``w gamma0 / rate``, dimensionless; >= 0 (the paper
        scans 0 to about 20; 0 is steady shear).
    """

    name: ClassVar[str] = "SO"


@dataclass(frozen=True)
class AlternatingOscillatory(ParamsMixin):
    """Alternating oscillatory cross shear (AO).

    Cycles of length ``T = Gamma / rate``. Cycle ``k`` starts at
    ``t_k = k T``; in each cycle:

    1. oscillatory phase, ``t_k <= t < t_k + alpha T``: no primary shear and
       ``n`` full periods of ``strain_zy = gamma0 sin(w (t - t_k))`` with
       ``w = 2 pi n / (alpha T)``;
    2. primary phase, ``t_k + alpha T <= t < t_{k+1}``:
       ``rate_xy = rate / (1 - alpha)``, ``rate_zy = 0``.

    Over one cycle the primary strain is ``Gamma`` and the mean primary rate
    is ``rate``; ``strain_zy`` returns to 0 at the end of each oscillatory
    phase.

    Parameters
    ----------
    rate : float, default 1.0
        Cycle-averaged primary shear rate, in ``rate_ref``; > 0.
    gamma0 : float, default 0.01
        Cross strain amplitude, dimensionless; >= 0.
    Gamma : float, default 0.01
        Primary strain per cycle, dimensionless; > 0.
    n : int, default 1
        Number of cross-oscillation periods per oscillatory phase; integer >= 1.
    alpha : float, default 0.5
        Fraction of each cycle spent oscillating; in (0, 1).

    Notes
    -----
    Phase boundaries are the floats ``k * T`` (cycle starts) and
    ``k * T + alpha * T`` (switch to primary shear), with ``T = Gamma / rate``.
    :meth:`next_boundary` returns exactly these floats and :meth:`rates`,
    :meth:`strains` and :meth:`in_primary_phase` classify a time by comparing
    it with the same floats, so evaluating at ``next_boundary(t)`` always
    gives the new phase (right-continuity) despite rounding in ``t / T``.
    """

    name: ClassVar[str] = "AO"
    rate: float = PARAM_RULES["rate"].default
    gamma0: float = PARAM_RULES["gamma0"].default
    Gamma: float = PARAM_RULES["Gamma"].default
    n: int = PARAM_RULES["n"].default
    alpha: float = PARAM_RULES["alpha"].default


    # -- derived quantities -------------------------------------------------
    @property
    def period(self) -> float:
        """Cycle length ``T = Gamma / rate``, in ``1/rate_ref``."""
        return self.Gamma / self.rate

    @property
    def angular_frequency(self) -> float:
        """Cross angular frequency ``w = 2 pi n / (alpha T)`` in the oscillatory phase, in ``rate_ref``."""
        return TWO_PI * self.n / (self.alpha * self.period)

    @property
    def primary_rate(self) -> float:
        """Primary shear rate during the primary phase, ``rate / (1 - alpha)``, in ``rate_ref``."""
        return self.rate / (1.0 - self.alpha)

    @property
    def comparable_frequency(self) -> float:
        """Comparable reduced frequency ``2 pi n gamma0 / Gamma`` (dimensionless), for comparison with SO."""
        return TWO_PI * self.n * self.gamma0 / self.Gamma

    # -- phase bookkeeping --------------------------------------------------
    def _cycle_start(self, k: int) -> float:
        return k * self.period

    def _switch(self, k: int) -> float:
        return k * self.period + self.alpha * self.period

    def cycle_index(self, t: float) -> int:
        """Index ``k`` of the cycle containing ``t`` (``k T <= t < (k+1) T``).

        Parameters
        ----------
        t : float
            Time, in ``1/rate_ref``.

        Returns
        -------
        int
            Cycle index (0 for the first cycle).
        """
        T = self.period
        k = math.floor(t / T)
        if t < k * T:
            k -= 1
        elif t >= (k + 1) * T:
            k += 1
        return k

    def in_primary_phase(self, t: float) -> bool:
        """Whether ``t`` (1/rate_ref) lies in a primary-shear phase (right-continuous)."""
        return t >= self._switch(self.cycle_index(t))

    # -- Flow interface -----------------------------------------------------
    def peak_rate(self) -> float:
        """Largest |rate|, in ``rate_ref``: ``max(gamma0 w, rate / (1 - alpha))``."""
        return max(self.gamma0 * self.angular_frequency, self.primary_rate)

    def oscillation_amplitude(self) -> float:
        """``gamma0`` (the oscillatory phase always has a frequency, ``2 pi n / (alpha T) > 0``)."""
        return self.gamma0

    def rates(self, t: float) -> tuple[float, float]:
        """``(rate_xy, rate_zy)`` at ``t`` (1/rate_ref), in ``rate_ref``; right-continuous."""
        k = self.cycle_index(t)
        if t >= self._switch(k):
            return (self.primary_rate, 0.0)
        w = self.angular_frequency
        return (0.0, self.gamma0 * w * math.cos(w * (t - self._cycle_start(k))))

    def strains(self, t: float) -> tuple[float, float]:
        """``(strain_xy, strain_zy)`` at ``t`` (1/rate_ref), dimensionless; exact integrals from 0."""
        k = self.cycle_index(t)
        sw = self._switch(k)
        if t >= sw:
            return (k * self.Gamma + (t - sw) * self.primary_rate, 0.0)
        w = self.angular_frequency
        return (k * self.Gamma, self.gamma0 * math.sin(w * (t - self._cycle_start(k))))

    def next_boundary(self, t: float) -> float:
        """Next phase switch strictly after ``t`` (1/rate_ref): ``k T + alpha T`` or ``(k+1) T``."""
        k = self.cycle_index(t)
        for cand in (self._switch(k), self._cycle_start(k + 1), self._switch(k + 1)):
            if cand > t:
                return cand
        return self._cycle_start(k + 2)  # pragma: no cover - only for degenerate rounding


@dataclass(frozen=True)
class PureOscillation(_CrossOscillation):
    """Pure oscillatory cross shear (random organisation), no primary shear.

    ``strain_xy = 0``, ``strain_zy = gamma0 sin(w t)``, ``w = omega rate / gamma0``.

    Parameters
    ----------
    rate : float, default 1.0
        Reference rate, in ``rate_ref``, used only to convert the reduced
        frequency; > 0. No primary shear is applied.
    gamma0 : float, default 0.01
        Cross strain amplitude, dimensionless; >= 0.
    omega : float, default 1.0
        Reduced frequency ``w gamma0 / rate``, dimensionless; >= 0.
        The peak cross rate is ``gamma0 w = omega rate``.
    """

    name: ClassVar[str] = "oscillation"
    _primary: ClassVar[bool] = False

    def cycle_index(self, t: float) -> int:
        """Index of the oscillation cycle containing ``t`` (``k P <= t < (k+1) P``); 0 if ``P`` is infinite."""
        P = self.period
        if math.isinf(P):
            return 0
        k = math.floor(t / P)
        if t < k * P:
            k -= 1
        elif t >= (k + 1) * P:
            k += 1
        return k
