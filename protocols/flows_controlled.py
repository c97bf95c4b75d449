"""The controlled protocol: simple oscillatory cross shear whose frequency and amplitude a
controller commands while the simulation runs (conventions and units: :mod:`protocols.flows`)."""

from __future__ import annotations

import bisect
import math
from typing import Any, ClassVar

from .actuator import omega_in_domain
from .checks import finite
from .flows_params import PARAM_RULES, angular, check_param

__all__ = ["ControlledOscillatory"]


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

    def __init__(self, rate: float = PARAM_RULES["rate"].default, gamma0: float = PARAM_RULES["gamma0"].default,
                 omega: float = PARAM_RULES["omega"].default) -> None:
        o = "ControlledOscillatory"
        self.rate = check_param(o, "rate", rate)
        g = check_param(o, "gamma0", gamma0)
        om = check_param(o, "omega", omega)
        self._initial = {"rate": self.rate, "gamma0": g, "omega": om}
        # segment: (t_start, omega_red, gamma0, w, theta_start, offset)
        self._starts: list[float] = [0.0]
        self._segs: list[tuple[float, float, float, float, float, float]] = [
            (0.0, om, g, angular(om, self.rate, g), 0.0, 0.0)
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

    @classmethod
    def param_names(cls) -> tuple[str, ...]:
        """The parameters :func:`~protocols.flows.make_flow` accepts: ``("rate", "gamma0", "omega")``."""
        return ("rate", "gamma0", "omega")

    def peak_rate(self) -> float:
        """Largest |rate| at the current command, in ``rate_ref``: ``max(rate, gamma0 w)``."""
        return max(self.gamma0 * self.angular_frequency, self.rate)

    def oscillation_amplitude(self) -> float:
        """The current ``gamma0``, or 0 at a zero current frequency."""
        return self.gamma0 if self.angular_frequency != 0.0 else 0.0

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
        tc = finite(f"{o}: parameter 't'", t)
        if tc < self._t_last:
            raise ValueError(
                f"{o}: commands must be applied in non-decreasing time; got t={t!r} "
                f"< last command time {self._t_last!r}"
            )
        cur = self._segs[-1]
        if omega is not None and not omega_in_domain(omega):  # the actuator's one domain rule
            raise ValueError(f"{o}: parameter 'omega' must be a finite number >= 0, got {omega!r}")
        om = cur[1] if omega is None else float(omega)
        g = cur[2] if gamma0 is None else check_param(o, "gamma0", gamma0)
        self._t_last = tc
        if om == cur[1] and g == cur[2]:
            return  # nothing changes: no rate jump
        t0, _, g_old, w_old, th0, off0 = cur
        theta = th0 + w_old * (tc - t0)
        s_zy = off0 + g_old * math.sin(theta)
        seg = (tc, om, g, angular(om, self.rate, g), theta, s_zy - g * math.sin(theta))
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
