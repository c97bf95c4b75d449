"""Flow protocols: the deformation history applied to the simulation box.

Every protocol is a small object whose rates and strains are *pure functions
of time* (closed form, no integration), following Ness, Mari & Cates (2018),
"Shaken and stirred", and ``docs/physics.md#flow-protocols``.

Conventions and units
---------------------
* Background flow ``u(x) = (rate_xy * y, 0, rate_zy * y)``: x is the flow
  (primary) direction, y the gradient direction, z the cross / vorticity
  direction.
* Time is measured in ``1 / rate_ref`` (the reference primary shear rate,
  ``rate_ref = 1`` in the simulation units), so one time unit of steady shear
  at ``rate = 1`` is one strain unit.
* Rates (``rate``, ``rate_xy``, ``rate_zy``) are in units of ``rate_ref``.
* Strains (``gamma0``, ``Gamma``, ``strain_xy``, ``strain_zy``) are
  dimensionless.
* Angular frequencies (``angular_frequency`` properties) are in
  ``rate_ref`` (radians per unit time).  The *parameters* ``omega`` and
  ``omega_pri`` are **reduced** frequencies ``omega * gamma0 / rate``
  (dimensionless), as in the paper; they are converted internally.
* All strains are zero at ``t = 0``: ``strains(t)`` is the exact time
  integral of ``rates`` from 0 to ``t``.
* ``rates`` is right-continuous at phase boundaries: at a boundary time the
  rates of the phase that *starts* there are returned.

Amplitude convention for ``gamma0 == 0``: the cross shear is switched off
(zero strain and rate) and the angular frequency is reported as 0, since the
physical frequency ``omega * rate / gamma0`` is undefined.

This module depends on the standard library only (``math``, ``bisect``,
``dataclasses``, ``typing``); all returned numbers are Python floats.
"""

from __future__ import annotations

import bisect
import math
import numbers
from dataclasses import dataclass, fields
from typing import Any, ClassVar, Protocol, runtime_checkable

__all__ = [
    "Flow",
    "SteadyShear",
    "Biaxial",
    "SimpleOscillatory",
    "AlternatingOscillatory",
    "PureOscillation",
    "ControlledOscillatory",
    "FLOW_NAMES",
    "make_flow",
    "strain_increment",
]

TWO_PI = 2.0 * math.pi


# --------------------------------------------------------------------------
# Interface
# --------------------------------------------------------------------------
@runtime_checkable
class Flow(Protocol):
    """Interface shared by all flow protocols.

    Attributes
    ----------
    name : str
        Short protocol name as accepted by :func:`make_flow`.
    """

    name: str

    def rates(self, t: float) -> tuple[float, float]:
        """Return ``(rate_xy, rate_zy)`` at time ``t``.

        Parameters
        ----------
        t : float
            Time, in ``1 / rate_ref``.

        Returns
        -------
        tuple of float
            ``(rate_xy, rate_zy)`` in ``rate_ref``; right-continuous at phase
            boundaries.
        """
        ...

    def strains(self, t: float) -> tuple[float, float]:
        """Return ``(strain_xy, strain_zy)`` at time ``t``.

        Parameters
        ----------
        t : float
            Time, in ``1 / rate_ref``.

        Returns
        -------
        tuple of float
            Dimensionless strains, the exact integrals of :meth:`rates` from
            ``t = 0``.
        """
        ...

    def next_boundary(self, t: float) -> float:
        """Return the smallest time ``> t`` at which the rates jump.

        Parameters
        ----------
        t : float
            Time, in ``1 / rate_ref``.

        Returns
        -------
        float
            Time of the next discontinuity of :meth:`rates`, in
            ``1 / rate_ref``; ``math.inf`` if there is none.
        """
        ...

    def params(self) -> dict[str, Any]:
        """Return the protocol parameters as a ``dict`` (keyword -> value)."""
        ...


# --------------------------------------------------------------------------
# Validation helpers
# --------------------------------------------------------------------------
def _real(owner: str, pname: str, value: Any) -> float:
    """Convert ``value`` to a finite float or raise ``ValueError``."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(
            f"{owner}: parameter {pname!r} must be a real number, got {value!r}"
        )
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"{owner}: parameter {pname!r} must be finite, got {value!r}")
    return v


def _positive(owner: str, pname: str, value: Any) -> float:
    v = _real(owner, pname, value)
    if v <= 0.0:
        raise ValueError(f"{owner}: parameter {pname!r} must be > 0, got {value!r}")
    return v


def _non_negative(owner: str, pname: str, value: Any) -> float:
    v = _real(owner, pname, value)
    if v < 0.0:
        raise ValueError(f"{owner}: parameter {pname!r} must be >= 0, got {value!r}")
    return v


def _open_unit(owner: str, pname: str, value: Any) -> float:
    v = _real(owner, pname, value)
    if not 0.0 < v < 1.0:
        raise ValueError(
            f"{owner}: parameter {pname!r} must lie in the open interval (0, 1), "
            f"got {value!r}"
        )
    return v


def _positive_int(owner: str, pname: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(
            f"{owner}: parameter {pname!r} must be an integer >= 1, got {value!r}"
        )
    if isinstance(value, numbers.Integral):
        v = int(value)
    else:
        f = float(value)
        if not (math.isfinite(f) and f.is_integer()):
            raise ValueError(
                f"{owner}: parameter {pname!r} must be an integer >= 1, got {value!r}"
            )
        v = int(f)
    if v < 1:
        raise ValueError(
            f"{owner}: parameter {pname!r} must be an integer >= 1, got {value!r}"
        )
    return v


def _angular(omega_red: float, rate: float, gamma0: float) -> float:
    """Physical angular frequency ``omega_red * rate / gamma0`` (0 if gamma0 == 0)."""
    return omega_red * rate / gamma0 if gamma0 > 0.0 else 0.0


class _ParamsMixin:
    """``params()`` for dataclass protocols."""

    def params(self) -> dict[str, Any]:
        """Return the constructor parameters as a ``dict``.

        Returns
        -------
        dict
            Keyword -> value; ``make_flow(self.name, **self.params())``
            rebuilds an equal object.
        """
        return {f.name: getattr(self, f.name) for f in fields(self)}  # type: ignore[arg-type]


# --------------------------------------------------------------------------
# Protocols
# --------------------------------------------------------------------------
@dataclass(frozen=True)
class SteadyShear(_ParamsMixin):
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
    rate: float = 1.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "rate", _positive("SteadyShear", "rate", self.rate))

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
class Biaxial(_ParamsMixin):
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
    rate: float = 1.0
    gamma0: float = 0.01
    omega: float = 1.0
    omega_pri: float = 0.0
    delta: float = 0.0

    def __post_init__(self) -> None:
        o = "Biaxial"
        object.__setattr__(self, "rate", _positive(o, "rate", self.rate))
        object.__setattr__(self, "gamma0", _non_negative(o, "gamma0", self.gamma0))
        object.__setattr__(self, "omega", _non_negative(o, "omega", self.omega))
        object.__setattr__(self, "omega_pri", _non_negative(o, "omega_pri", self.omega_pri))
        object.__setattr__(self, "delta", _real(o, "delta", self.delta))

    @property
    def angular_frequency(self) -> float:
        """Cross-oscillation angular frequency ``w = omega rate / gamma0``, in ``rate_ref``."""
        return _angular(self.omega, self.rate, self.gamma0)

    @property
    def angular_frequency_pri(self) -> float:
        """Primary-oscillation angular frequency ``w_pri = omega_pri rate / gamma0``, in ``rate_ref``."""
        return _angular(self.omega_pri, self.rate, self.gamma0)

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
class _CrossOscillation(_ParamsMixin):
    """Shared part of SO and pure oscillation: ``strain_zy = gamma0 sin(w t)``, ``w = omega rate / gamma0``,
    with steady primary shear at ``rate`` when ``_primary`` is true and none otherwise."""

    _primary: ClassVar[bool] = True
    rate: float = 1.0
    gamma0: float = 0.01
    omega: float = 1.0

    def __post_init__(self) -> None:
        o = type(self).__name__
        object.__setattr__(self, "rate", _positive(o, "rate", self.rate))
        object.__setattr__(self, "gamma0", _non_negative(o, "gamma0", self.gamma0))
        object.__setattr__(self, "omega", _non_negative(o, "omega", self.omega))

    @property
    def angular_frequency(self) -> float:
        """Cross angular frequency ``w = omega rate / gamma0``, in ``rate_ref``."""
        return _angular(self.omega, self.rate, self.gamma0)

    @property
    def period(self) -> float:
        """Cross-oscillation period ``2 pi / w``, in ``1/rate_ref`` (``inf`` if ``w = 0``)."""
        w = self.angular_frequency
        return TWO_PI / w if w > 0.0 else math.inf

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
class AlternatingOscillatory(_ParamsMixin):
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
    rate: float = 1.0
    gamma0: float = 0.01
    Gamma: float = 0.01
    n: int = 1
    alpha: float = 0.5

    def __post_init__(self) -> None:
        o = "AlternatingOscillatory"
        object.__setattr__(self, "rate", _positive(o, "rate", self.rate))
        object.__setattr__(self, "gamma0", _non_negative(o, "gamma0", self.gamma0))
        object.__setattr__(self, "Gamma", _positive(o, "Gamma", self.Gamma))
        object.__setattr__(self, "n", _positive_int(o, "n", self.n))
        object.__setattr__(self, "alpha", _open_unit(o, "alpha", self.alpha))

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


class ControlledOscillatory:
    """SO whose reduced frequency and amplitude are commanded at run time.

    ``strain_xy = rate t`` and ``strain_zy = offset + gamma0 sin(theta(t))``
    with ``theta' = w = omega rate / gamma0``. Starting state:
    ``theta(0) = 0``, ``offset = 0``, i.e. plain SO until the first command.
    At a command time ``t_c``:

    * ``theta`` is continuous (a change of ``w`` keeps the phase);
    * ``offset`` is re-chosen so that ``strain_zy`` is continuous at ``t_c``
      (relevant when ``gamma0`` changes);
    * ``rate_zy = gamma0 w cos(theta)`` generally jumps; ``rate_xy = rate``
      never changes.

    Why mutable: the commands come from a controller while the simulation
    runs, so the deformation history is not known when the object is built.
    A frozen object would have to be replaced at every command while still
    carrying over the phase ``theta`` and ``offset``; keeping that state here,
    in one thin object shared by the simulation and the controller, is simpler
    and keeps the strain continuity in one place. Every command is recorded
    (piecewise segments), so :meth:`rates` / :meth:`strains` are exact for all
    ``t >= 0`` (in particular for ``t >=`` the last command time) and
    :meth:`next_boundary` reports past command times. Future commands are
    unknown, so after the last command ``next_boundary`` is ``math.inf``.

    Parameters
    ----------
    rate : float, default 1.0
        Primary shear rate, in ``rate_ref``; > 0; fixed.
    gamma0 : float, default 0.01
        Initial cross strain amplitude, dimensionless; >= 0.
    omega : float, default 1.0
        Initial reduced frequency ``w gamma0 / rate``, dimensionless; >= 0.
    """

    name: ClassVar[str] = "controlled"
    __slots__ = ("rate", "_starts", "_segs", "_t_last", "_initial")

    def __init__(self, rate: float = 1.0, gamma0: float = 0.01, omega: float = 1.0) -> None:
        o = "ControlledOscillatory"
        self.rate = _positive(o, "rate", rate)
        g = _non_negative(o, "gamma0", gamma0)
        om = _non_negative(o, "omega", omega)
        self._initial = {"rate": self.rate, "gamma0": g, "omega": om}
        # segment: (t_start, omega_red, gamma0, w, theta_start, offset)
        self._starts: list[float] = [0.0]
        self._segs: list[tuple[float, float, float, float, float, float]] = [
            (0.0, om, g, _angular(om, self.rate, g), 0.0, 0.0)
        ]
        self._t_last = 0.0

    # -- state ---------------------------------------------------------------
    @property
    def omega(self) -> float:
        """Current reduced frequency (dimensionless)."""
        return self._segs[-1][1]

    @property
    def gamma0(self) -> float:
        """Current cross strain amplitude (dimensionless)."""
        return self._segs[-1][2]

    @property
    def angular_frequency(self) -> float:
        """Current angular frequency ``w = omega rate / gamma0``, in ``rate_ref``."""
        return self._segs[-1][3]

    @property
    def last_command_time(self) -> float:
        """Time of the last accepted command (0 initially), in ``1/rate_ref``."""
        return self._t_last

    @property
    def command_times(self) -> tuple[float, ...]:
        """Times (1/rate_ref) at which the rates changed, excluding the start at 0."""
        return tuple(self._starts[1:])

    def params(self) -> dict[str, Any]:
        """Current ``{"rate", "gamma0", "omega"}`` (the latest commanded values)."""
        return {"rate": self.rate, "gamma0": self.gamma0, "omega": self.omega}

    def initial_params(self) -> dict[str, Any]:
        """Constructor values ``{"rate", "gamma0", "omega"}``."""
        return dict(self._initial)

    def __repr__(self) -> str:
        return (
            f"ControlledOscillatory(rate={self.rate!r}, gamma0={self.gamma0!r}, "
            f"omega={self.omega!r}, last_command_time={self._t_last!r})"
        )

    # -- commands ------------------------------------------------------------
    def _segment(self, t: float) -> tuple[float, float, float, float, float, float]:
        i = bisect.bisect_right(self._starts, t) - 1
        return self._segs[max(i, 0)]

    def set_command(
        self, t: float, omega: float | None = None, gamma0: float | None = None
    ) -> None:
        """Change the reduced frequency and/or amplitude from time ``t`` on.

        Parameters
        ----------
        t : float
            Command time, in ``1/rate_ref``; must be >= the previous command
            time (0 initially).
        omega : float, optional
            New reduced frequency ``w gamma0 / rate`` (dimensionless, >= 0);
            unchanged if None.
        gamma0 : float, optional
            New cross strain amplitude (dimensionless, >= 0); unchanged if
            None.

        Raises
        ------
        ValueError
            If ``t`` is non-finite or earlier than the last command, or a
            value is invalid.

        Notes
        -----
        ``theta`` and ``strain_zy`` are continuous at ``t``; ``w`` is
        recomputed from the new ``omega`` and ``gamma0``.
        """
        o = "ControlledOscillatory.set_command"
        tc = _real(o, "t", t)
        if tc < self._t_last:
            raise ValueError(
                f"{o}: commands must be applied in non-decreasing time; got t={t!r} "
                f"< last command time {self._t_last!r}"
            )
        cur = self._segs[-1]
        om = cur[1] if omega is None else _non_negative(o, "omega", omega)
        g = cur[2] if gamma0 is None else _non_negative(o, "gamma0", gamma0)
        self._t_last = tc
        if om == cur[1] and g == cur[2]:
            return  # nothing changes: no rate jump
        t0, _, g_old, w_old, th0, off0 = cur
        theta = th0 + w_old * (tc - t0)
        s_zy = off0 + g_old * math.sin(theta)
        seg = (tc, om, g, _angular(om, self.rate, g), theta, s_zy - g * math.sin(theta))
        if tc == t0:  # zero-length previous segment: replace it
            self._segs[-1] = seg
        else:
            self._starts.append(tc)
            self._segs.append(seg)

    # -- Flow interface --------------------------------------------------------
    def rates(self, t: float) -> tuple[float, float]:
        """``(rate, gamma0 w cos(theta(t)))`` in ``rate_ref``; right-continuous at commands."""
        t0, _, g, w, th0, _ = self._segment(t)
        return (self.rate, g * w * math.cos(th0 + w * (t - t0)))

    def strains(self, t: float) -> tuple[float, float]:
        """``(rate t, offset + gamma0 sin(theta(t)))``, dimensionless; continuous."""
        t0, _, g, w, th0, off = self._segment(t)
        return (self.rate * t, off + g * math.sin(th0 + w * (t - t0)))

    def next_boundary(self, t: float) -> float:
        """Smallest recorded command time ``> t`` (1/rate_ref); ``math.inf`` if none (future unknown)."""
        i = bisect.bisect_right(self._starts, t)
        return self._starts[i] if i < len(self._starts) else math.inf


# --------------------------------------------------------------------------
# Factory and helpers
# --------------------------------------------------------------------------
_REGISTRY: dict[str, type] = {
    "SS": SteadyShear,
    "SO": SimpleOscillatory,
    "biaxial": Biaxial,
    "AO": AlternatingOscillatory,
    "oscillation": PureOscillation,
    "controlled": ControlledOscillatory,
}
_PARAMS: dict[str, tuple[str, ...]] = {
    "SS": ("rate",),
    "SO": ("rate", "gamma0", "omega"),
    "biaxial": ("rate", "gamma0", "omega", "omega_pri", "delta"),
    "AO": ("rate", "gamma0", "Gamma", "n", "alpha"),
    "oscillation": ("rate", "gamma0", "omega"),
    "controlled": ("rate", "gamma0", "omega"),
}

#: Names accepted by :func:`make_flow`.
FLOW_NAMES: tuple[str, ...] = tuple(_REGISTRY)


def make_flow(name: str, **params: Any) -> Flow:
    """Build a flow protocol by name.

    Parameters
    ----------
    name : str
        One of ``"SS"``, ``"SO"``, ``"biaxial"``, ``"AO"``,
        ``"oscillation"``, ``"controlled"`` (matched case-insensitively).
    **params
        Protocol parameters (see each class); omitted ones take defaults.
        ``omega`` / ``omega_pri`` are reduced frequencies
        ``omega gamma0 / rate``.

    Returns
    -------
    Flow
        The protocol object.

    Raises
    ------
    ValueError
        Unknown ``name`` or parameter (the message lists the valid ones), or a
        non-finite / out-of-range value (the message names the parameter and
        the value).
    """
    key = None
    if isinstance(name, str):
        key = next((k for k in _REGISTRY if k.lower() == name.lower()), None)
    if key is None:
        raise ValueError(
            f"unknown flow protocol {name!r}; valid names: {', '.join(FLOW_NAMES)}"
        )
    allowed = _PARAMS[key]
    unknown = sorted(set(params) - set(allowed))
    if unknown:
        raise ValueError(
            f"unknown parameter(s) {', '.join(map(repr, unknown))} for flow {key!r}; "
            f"valid parameters: {', '.join(allowed)}"
        )
    return _REGISTRY[key](**params)


def strain_increment(flow: Flow, t0: float, t1: float) -> tuple[float, float]:
    """Strain accumulated between two times.

    Parameters
    ----------
    flow : Flow
        Any flow protocol.
    t0, t1 : float
        Start and end times, in ``1/rate_ref``.

    Returns
    -------
    tuple of float
        ``(dxy, dzy) = strains(t1) - strains(t0)``, dimensionless.
    """
    a = flow.strains(t0)
    b = flow.strains(t1)
    return (b[0] - a[0], b[1] - a[1])
