"""Controller design and analysis with python-control, in strain-time.

Pipeline (what ``shearloop tune`` runs):

1. :func:`surrogate_step_test` (or an engine step test) gives samples ``y_k`` (eta_r, window
   averages ending at strain ``s_k``) for a step in omega.
2. :func:`fit_fopdt` fits a first-order-plus-dead-time model in strain,
   ``y = y0 + K du (1 - exp(-(s - theta) / tau))`` for ``s > theta`` (``theta`` absorbs the
   half-window lag of averaged samples), with ``scipy.optimize.curve_fit``.
3. :func:`simc_pid` designs the PI(D) with the SIMC rules (Skogestad 2003) for an *effective*
   dead strain that adds what the loop puts on top of the plant: half an interval for the
   zero-order hold, ``(k-1)/2`` intervals for the running median and the EMA constant; it
   detunes ``tau_c`` until the gain and phase margins meet the targets.
4. :func:`loop_transfer` builds the discrete open loop exactly as ``controller/pid.py`` computes
   it (``control.sample_system`` of the plant with a Pade delay at the control interval, the
   integrator updated after the output, the filtered derivative, the EMA and the median as a
   delay), :func:`margins` evaluates ``control.margin`` and the closed-loop poles, and
   :func:`closed_loop_step_linear` / :func:`closed_loop_surrogate` simulate the set-point step
   on the linear model and on the nonlinear surrogate with the real plugin.

The plant gain is negative (raising omega lowers eta_r); the loop is analysed with ``|K|`` and
the plugin's ``direction = "reverse"``.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from protocols import surrogate as sg

__all__ = [
    "StepData",
    "FOPDT",
    "PIDDesign",
    "Margins",
    "ClosedLoop",
    "surrogate_step_test",
    "fit_fopdt",
    "identification_warnings",
    "effective_dead_strain",
    "simc_pid",
    "plant_tf",
    "controller_tf",
    "filter_tf",
    "loop_transfer",
    "margins",
    "closed_loop_step_linear",
    "closed_loop_surrogate",
    "design_pid",
]


@dataclass(frozen=True)
class StepData:
    """Samples of a step test: ``strain`` (end of each window, step at 0), ``u`` (omega held), ``y`` (eta_r)."""

    strain: np.ndarray
    u: np.ndarray
    y: np.ndarray
    dt: float
    u0: float
    u1: float


@dataclass(frozen=True)
class FOPDT:
    """``K exp(-theta s) / (tau s + 1)`` in strain; ``K`` in eta_r per unit omega (negative here)."""

    gain: float
    tau: float
    theta: float
    y0: float
    u0: float
    rms: float = math.nan

    def to_dict(self) -> dict[str, float]:
        return asdict(self)


@dataclass(frozen=True)
class PIDDesign:
    """Gains for ``controller/pid.py`` (same names and units) plus the design choices."""

    kp: float
    ki: float
    kd: float
    b: float
    filter_strain: float
    median_k: int
    d_filter: float
    tau_c: float
    theta_eff: float
    dt: float
    omega_min: float = 0.0
    omega_max: float = 20.0
    rate_limit: float = math.inf
    rule: str = "SIMC"

    def plugin_params(self) -> dict[str, Any]:
        """The parameters to pass to ``--plugin pid`` (``--param key=value``)."""
        out: dict[str, Any] = {"kp": self.kp, "ki": self.ki, "kd": self.kd, "b": self.b,
                               "filter_strain": self.filter_strain, "median_k": self.median_k,
                               "omega_min": self.omega_min, "omega_max": self.omega_max}
        if self.kd > 0:
            out["d_filter"] = self.d_filter
        if math.isfinite(self.rate_limit):
            out["rate_limit"] = self.rate_limit
        return out


@dataclass(frozen=True)
class Margins:
    gm: float           # gain margin (factor; inf if the phase never crosses -180)
    pm: float           # phase margin, degrees
    w_gm: float         # phase-crossover frequency, rad per unit strain
    w_pm: float         # gain-crossover frequency, rad per unit strain
    max_pole: float     # largest |closed-loop pole| (discrete; < 1 is stable)

    @property
    def gm_db(self) -> float:
        return 20.0 * math.log10(self.gm) if self.gm > 0 and math.isfinite(self.gm) else math.inf

    @property
    def stable(self) -> bool:
        return self.max_pole < 1.0


@dataclass
class ClosedLoop:
    """A set-point step response: strain, set point r, measurement y (raw), filtered, output u."""

    strain: np.ndarray
    r: np.ndarray
    y: np.ndarray
    u: np.ndarray
    y_true: np.ndarray | None = None
    filtered: np.ndarray | None = None

    def metrics(self, band: float = 0.05, start: float = 0.0) -> dict[str, float]:
        """Step metrics on the noise-free eta_r when known.

        ``reach_strain``: first entry into ``band`` (fraction of the set point); ``settling_strain``:
        after the last exit from it (``inf`` if outside at the end: with plant noise fed back through
        the loop this is noise-limited); overshoot in % of the step; IAE; final error and rms over
        the last quarter, in % of the set point.
        """
        y = self.y_true if self.y_true is not None else self.y
        s, r = self.strain, self.r
        sel = s > start
        r1 = float(r[-1])
        y_start = float(y[~sel][-1]) if np.any(~sel) else float(y[0])
        step = r1 - y_start
        ys = y[sel]
        if step != 0:
            over = float(np.max((ys - r1) / step)) * 100.0 if ys.size else math.nan
        else:
            over = 0.0
        err = np.abs(ys - r1) / abs(r1)
        inside = np.nonzero(err <= band)[0]
        reach = float(s[sel][inside[0]] - start) if inside.size else math.inf
        outside = np.nonzero(err > band)[0]
        if outside.size == 0:
            settle = float(s[sel][0] - start) if ys.size else math.nan
        elif outside[-1] == ys.size - 1:
            settle = math.inf
        else:
            settle = float(s[sel][outside[-1] + 1] - start)
        dt = float(np.median(np.diff(s))) if s.size > 1 else 1.0
        tail = ys[int(0.75 * ys.size):]
        return {"overshoot_pct": max(over, 0.0), "reach_strain": reach, "settling_strain": settle,
                "iae": float(np.sum(np.abs(ys - r1)) * dt),
                "final_error_pct": float(100.0 * (np.mean(tail) - r1) / r1) if tail.size else math.nan,
                "tail_rms_pct": float(100.0 * np.sqrt(np.mean((tail - r1) ** 2)) / abs(r1)) if tail.size else math.nan,
                "u_max": float(np.max(self.u)), "u_final": float(np.mean(self.u[int(0.75 * self.u.size):]))}


# --------------------------------------------------------------------------------------------
# identification
# --------------------------------------------------------------------------------------------
def identification_warnings(model: FOPDT, data: StepData) -> list[str]:
    """Reasons not to trust a FOPDT fit (empty when it looks fine)."""
    out = []
    span = float(np.nanmax(data.strain))
    if model.tau >= 0.99 * span:
        out.append(f"tau ran into its bound ({model.tau:.3g} = the step's length): the response did not settle")
    if model.theta >= 0.99 * span / 2:
        out.append(f"theta ran into its bound ({model.theta:.3g})")
    change = abs(model.gain * (data.u1 - data.u0))
    if not change > 3.0 * model.rms:
        out.append(f"the step's change ({change:.3g} eta_r) is not well above the noise (fit rms {model.rms:.3g}): "
                   "use a larger step, a longer test or more particles")
    return out


def surrogate_step_test(params: sg.SurrogateParams, omega0: float, omega1: float, dt: float,
                        strain_before: float = 0.5, strain_after: float = 3.0, phi: float | None = None,
                        rng: np.random.Generator | None = None) -> StepData:
    """Open-loop step on the surrogate from the steady state at ``omega0`` to ``omega1`` (step at strain 0)."""
    nb = max(1, int(round(strain_before / dt)))
    na = max(2, int(round(strain_after / dt)))
    u = np.r_[np.full(nb, omega0), np.full(na, omega1)]
    st = sg.initial_state(omega0, phi, params)
    s, y = sg.simulate_open_loop(u, dt, params, state=st, rng=rng, phi=phi)
    return StepData(strain=s - nb * dt, u=u, y=y, dt=dt, u0=omega0, u1=omega1)


def _fopdt_response(s: np.ndarray, y0: float, dy: float, tau: float, theta: float) -> np.ndarray:
    x = np.maximum(s - theta, 0.0)
    return y0 + dy * (1.0 - np.exp(-x / tau))


def fit_fopdt(data: StepData) -> FOPDT:
    """Least-squares FOPDT fit of a step test (``curve_fit``; dead strain bounded to [0, 3 tau])."""
    from scipy.optimize import curve_fit

    s, y = np.asarray(data.strain), np.asarray(data.y)
    ok = np.isfinite(y)
    s, y = s[ok], y[ok]
    pre = y[s <= 0]
    post = y[s > 0]
    if post.size < 4:
        raise ValueError("fit_fopdt: need at least 4 samples after the step")
    y0g = float(np.mean(pre)) if pre.size else float(post[0])
    yinf = float(np.mean(post[int(0.7 * post.size):]))
    dy = yinf - y0g
    # initial tau: strain to 63 % of the change
    frac = (post - y0g) / dy if dy != 0 else np.zeros_like(post)
    idx = np.nonzero(frac >= 0.632)[0]
    tau0 = float(s[s > 0][idx[0]]) if idx.size else float(s[-1] / 3)
    tau0 = max(tau0, data.dt)
    span = float(s[-1])
    popt, _ = curve_fit(_fopdt_response, s, y, p0=[y0g, dy, tau0, 0.5 * data.dt],
                        bounds=([-np.inf, -np.inf, 0.2 * data.dt, 0.0], [np.inf, np.inf, span, span / 2]),
                        maxfev=20000)
    y0, dyf, tau, theta = (float(v) for v in popt)
    du = data.u1 - data.u0
    if du == 0:
        raise ValueError("fit_fopdt: the step test has no change in omega")
    rms = float(np.sqrt(np.mean((y - _fopdt_response(s, *popt)) ** 2)))
    return FOPDT(gain=dyf / du, tau=tau, theta=theta, y0=y0, u0=data.u0, rms=rms)


# --------------------------------------------------------------------------------------------
# transfer functions (python-control)
# --------------------------------------------------------------------------------------------
def plant_tf(model: FOPDT, dt: float, pade_order: int = 3):
    """Discrete plant ``|K| e^{-theta s}/(tau s + 1)`` (ZOH at ``dt``; delay: whole samples + Pade rest)."""
    import control

    g = control.tf([abs(model.gain)], [model.tau, 1.0])
    whole = int(math.floor(model.theta / dt))
    rest = model.theta - whole * dt
    if rest > 1e-9:
        num, den = control.pade(rest, pade_order)
        g = g * control.tf(num, den)
    gd = control.sample_system(g, dt, method="zoh")
    if whole:
        gd = gd * control.tf([1.0], [1.0] + [0.0] * whole, dt)
    return gd


def controller_tf(design: PIDDesign):
    """Feedback part of ``controller/pid.py`` (acting on ``-s * y``): P + I/(z-1) + filtered D."""
    import control

    dt = design.dt
    c = control.tf([design.kp], [1.0], dt)
    if design.ki > 0:
        c = c + control.tf([design.ki * dt], [1.0, -1.0], dt)  # integrator updated after the output
    if design.kd > 0:
        tf_ = design.d_filter if design.d_filter > 0 else (design.kd / design.kp / 10 if design.kp > 0 else 0.0)
        c = c + control.tf([design.kd, -design.kd], [tf_ + dt, -tf_], dt)
    return c


def filter_tf(design: PIDDesign):
    """EMA (strain constant ``filter_strain``) times the running median as a delay of (k-1)/2 samples."""
    import control

    dt = design.dt
    f = control.tf([1.0], [1.0], dt)
    if design.filter_strain > 0:
        a = -math.expm1(-dt / design.filter_strain)
        f = control.tf([a, 0.0], [1.0, -(1.0 - a)], dt)
    m = (design.median_k - 1) // 2
    if m > 0:
        f = f * control.tf([1.0], [1.0] + [0.0] * m, dt)
    return f


def loop_transfer(model: FOPDT, design: PIDDesign):
    """Open loop ``L(z) = C(z) F(z) P(z)`` (positive-gain convention; negative feedback)."""
    return controller_tf(design) * filter_tf(design) * plant_tf(model, design.dt)


def margins(model: FOPDT, design: PIDDesign) -> Margins:
    """Gain/phase margins (``control.margin``) and the largest closed-loop pole magnitude."""
    import control

    import warnings

    lo = loop_transfer(model, design)
    with warnings.catch_warnings():  # python-control notes when it falls back to its 'frd' method
        warnings.simplefilter("ignore", UserWarning)
        gm, pm, wcg, wcp = control.margin(lo)
    cl = control.feedback(lo, 1)
    poles = control.poles(cl)
    return Margins(gm=float(gm) if gm is not None else math.inf, pm=float(pm), w_gm=float(wcg),
                   w_pm=float(wcp), max_pole=float(np.max(np.abs(poles))) if len(poles) else 0.0)


# --------------------------------------------------------------------------------------------
# design
# --------------------------------------------------------------------------------------------
def effective_dead_strain(model: FOPDT, dt: float, median_k: int, filter_strain: float) -> float:
    """Plant dead strain plus what the loop adds: dt/2 (hold), (k-1)/2 * dt (median), the EMA constant."""
    return model.theta + 0.5 * dt + 0.5 * (median_k - 1) * dt + filter_strain


def simc_pid(model: FOPDT, dt: float, tau_c: float | None = None, *, median_k: int = 3,
             filter_strain: float | None = None, b: float = 0.0, derivative: bool = False,
             omega_min: float = 0.0, omega_max: float = 20.0) -> PIDDesign:
    """SIMC PI (or series PID when ``derivative`` and ``tau > 8 theta`` does not hold) for ``model``.

    ``Kc = tau / (|K| (tau_c + theta_e))``, ``Ti = min(tau, 4 (tau_c + theta_e))``; with
    ``derivative``, ``Td = theta_e / 3`` (the SIMC choice for a lag-dominated FOPDT+PD approximation
    is ``Td = tau2``; here the dead strain is the only second "lag"), converted to parallel gains.
    Default ``filter_strain = tau / 5`` (noise attenuation with little lag) and
    ``tau_c = max(theta_e, tau / 2)`` (robust, "smooth" SIMC setting).
    """
    if filter_strain is None:
        filter_strain = round(max(model.tau / 5.0, 0.0), 4)
    theta_e = effective_dead_strain(model, dt, median_k, filter_strain)
    if tau_c is None:
        tau_c = max(theta_e, model.tau / 2.0)
    k = abs(model.gain)
    if k <= 0 or not math.isfinite(k):
        raise ValueError(f"simc_pid: plant gain must be non-zero and finite, got {model.gain}")
    kc = model.tau / (k * (tau_c + theta_e))
    ti = min(model.tau, 4.0 * (tau_c + theta_e))
    kp, ki, kd, tf_ = kc, kc / ti, 0.0, 0.0
    if derivative:
        td = theta_e / 3.0
        # series (ti, td) -> parallel
        f = 1.0 + td / ti
        kp, ki, kd = kc * f, kc / ti, kc * td
        tf_ = td / 10.0
    return PIDDesign(kp=kp, ki=ki, kd=kd, b=b, filter_strain=filter_strain, median_k=median_k, d_filter=tf_,
                     tau_c=tau_c, theta_eff=theta_e, dt=dt, omega_min=omega_min, omega_max=omega_max)


def design_pid(model: FOPDT, dt: float, *, tau_c: float | None = None, gm_min: float = 2.0, pm_min: float = 45.0,
               max_detune: int = 12, **kw: Any) -> tuple[PIDDesign, Margins]:
    """:func:`simc_pid`, then multiply ``tau_c`` by 1.4 until ``gm >= gm_min`` and ``pm >= pm_min``."""
    d = simc_pid(model, dt, tau_c, **kw)
    m = margins(model, d)
    for _ in range(max_detune):
        if m.stable and m.gm >= gm_min and m.pm >= pm_min:
            break
        d = simc_pid(model, dt, d.tau_c * 1.4, **kw)
        m = margins(model, d)
    return d, m


# --------------------------------------------------------------------------------------------
# closed-loop simulation
# --------------------------------------------------------------------------------------------
def closed_loop_step_linear(model: FOPDT, design: PIDDesign, step: float, strain: float) -> ClosedLoop:
    """Linear closed-loop response (deviation variables) to a set-point step of ``step`` in eta_r.

    Reference path as in the plugin: ``u = C_r r - C_y F y`` with ``C_r = b kp + ki dt/(z-1)``.
    """
    import control

    dt = design.dt
    p = plant_tf(model, dt)
    cy = controller_tf(design) * filter_tf(design)
    cr = control.tf([design.b * design.kp], [1.0], dt)
    if design.ki > 0:
        cr = cr + control.tf([design.ki * dt], [1.0, -1.0], dt)
    t_ry = control.feedback(p, cy) * cr
    n = max(2, int(round(strain / dt)))
    t = np.arange(n + 1) * dt
    resp = control.step_response(t_ry, t)
    y = np.asarray(resp.outputs).ravel() * step
    t_ru = control.feedback(control.tf([1.0], [1.0], dt), cy * p) * cr
    ru = control.step_response(t_ru, t)
    # positive-gain convention -> physical: the plugin is reverse acting, omega moves against r
    u = -np.asarray(ru.outputs).ravel() * step
    return ClosedLoop(strain=t, r=np.full_like(t, step), y=y, u=u)


def closed_loop_surrogate(plugin_factory: Callable[[], Any], params: Mapping[str, Any], surrogate: sg.SurrogateParams,
                          setpoints: Sequence[tuple[float, float]], omega0: float, dt: float, strain: float,
                          phi: float | None = None, rng: np.random.Generator | None = None) -> ClosedLoop:
    """Run a plugin against the nonlinear surrogate (pure Python loop, no Zenoh).

    ``setpoints``: ``[(from_strain, value), ...]`` piecewise-constant set point; the plant starts in
    the steady state at ``omega0`` and the plugin takes over from ``omega0`` (``load_state``).
    """
    from .plugin import Measurement

    plugin = plugin_factory()
    plugin.configure(dict(params))
    plugin.load_state({"omega": omega0})
    st = sg.initial_state(omega0, phi, surrogate)
    n = max(1, int(round(strain / dt)))
    sched = sorted(setpoints)
    u = omega0
    out_s, out_r, out_y, out_u, out_true, out_f = [], [], [], [], [], []
    for k in range(n):
        st, y = sg.surrogate_step(st, u, dt, surrogate, rng, phi)
        s = st.strain
        r = [v for (s0, v) in sched if s0 <= s + 1e-12][-1] if sched and sched[0][0] <= s + 1e-12 else math.nan
        m = Measurement(tick=k, time=s, strain_xy=s, eta_r=y, sigma_xy=y, sigma_zy=0.0,
                        dissipation_per_strain=sg.dissipation_per_strain(y, u, phi, surrogate),
                        omega_applied=u, gamma0=surrogate.gamma0_ref, setpoint=r, dt_strain=dt)
        act = plugin.step(m)
        u = float(act.omega)
        out_s.append(s)
        out_r.append(r)
        out_y.append(y)
        out_true.append(st.eta)
        out_u.append(u)
        out_f.append(plugin.telemetry().get("filtered", math.nan))
    return ClosedLoop(strain=np.array(out_s), r=np.array(out_r), y=np.array(out_y), u=np.array(out_u),
                      y_true=np.array(out_true), filtered=np.array(out_f, dtype=float))
