"""``shearloop fit-surrogate``: fit the surrogate plant (``protocols/surrogate.py``) to the engine.

::

    shearloop fit-surrogate [--quick] [--n N] [--phi 0.55[,0.56...]] [--omega 0,0.5,1,...]
                            [--strain S] [--preshear S] [--seed K] [--set KEY=VALUE ...]
                            [--out params.json]

What it runs (all on the real particle engine, scene ``so``, seeded, so two runs with the same
arguments give the same numbers on the same machine):

1. A steady grid: for every (phi, omega) one ``simulate(load_scene("so", overrides))`` at tiny N
   (preshear in steady shear, then SO at ``omega``); the steady eta_r is the mean of the second
   half of the samples (with its 5-block SEM), W the mean of ``power / rate_xy`` over the same
   samples.
2. A step in omega at the first phi (scene ``so`` with ``protocol.name=controlled``): after the
   preshear, ``step_strain`` of SO at ``omega_from``, then the command ``omega_to`` and
   ``2 * step_strain`` more; the samples after the step identify the relaxation strain.

Fit (``scipy.optimize.curve_fit``): ``eta_ss(omega, phi)`` to the grid, weighted by the SEMs
(``a_lo, a_hi, omega_c, p``; ``phi_lo, phi_hi`` too when the grid has >= 3 phi values, else the
paper's 0.58 / 0.60 are kept); the first-order window-averaged step response to the step samples
(``strain_scale``); the relative sample noise and its lag-1 correlation from the steady samples;
``k_zy`` by linear least squares of ``W - eta`` on ``eta_hi omega^2 / 2``.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence, TextIO

import numpy as np

from protocols import surrogate as sg
from protocols.peer_cli import CommandError, run_command

from .args import float_list

__all__ = ["FitSettings", "QUICK", "FULL", "GridPoint", "FitResult", "run_fit", "fit_params", "register", "main"]


@dataclass(frozen=True)
class FitSettings:
    """Grid and run lengths of a fit (strains are primary strain units)."""

    n: int = 48
    phis: tuple[float, ...] = (0.54, 0.55, 0.56)
    omegas: tuple[float, ...] = (0.0, 0.3, 1.0, 2.0, 4.0, 8.0, 12.0)
    preshear: float = 1.5
    strain: float = 3.0
    sample_every: float = 0.05
    disp_max: float = 2e-3
    step_from: float = 0.0
    step_to: float = 3.0
    step_strain: float = 1.5
    seed: int = 1
    fit_shape: str = "all"      # which shape parameters are fitted: "all" (omega_c, p), "omega_c", "none"
    overrides: tuple[str, ...] = ()

    def to_dict(self) -> dict[str, Any]:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in self.__dict__.items()}


#: ``--quick``: about 4 minutes on one core of the project's machines (N = 48, one phi; omega_c and p held).
QUICK = FitSettings(n=48, phis=(0.55,), omegas=(0.0, 1.0, 3.0, 10.0), preshear=2.0, strain=2.0,
                    step_from=0.0, step_to=10.0, step_strain=1.5, fit_shape="none")
#: default: a larger grid (three phi, so the jamming fractions are fitted too); tens of minutes.
FULL = FitSettings()


@dataclass
class GridPoint:
    phi: float
    omega: float
    eta: float
    sem: float
    w: float
    w_power: float = math.nan
    samples: list[float] = field(default_factory=list)
    source: str = "run"        # "run": its own simulate(); "step": a plateau of the step test
    wall_s: float = 0.0


@dataclass
class FitResult:
    params: sg.SurrogateParams
    grid: list[GridPoint]
    step_strain: np.ndarray
    step_eta: np.ndarray
    step_info: dict[str, float]
    fixed: list[str]
    rms_rel: float
    step_omega: float = math.nan


def _scene_overrides(s: FitSettings, phi: float, omega: float, strain: float, extra: Sequence[str] = ()) -> list[str]:
    return [f"system.n={s.n}", f"system.phi={phi!r}", f"system.seed={s.seed}",
            f"protocol.omega={omega!r}", f"run.strain={strain!r}", f"run.preshear={s.preshear!r}",
            f"run.sample_every={s.sample_every!r}", f"run.disp_max={s.disp_max!r}", *s.overrides, *extra]


def _steady_point(s: FitSettings, phi: float, omega: float) -> GridPoint:
    from sim_server.scene import load_scene
    from sim_server.simulation import simulate

    t0 = time.perf_counter()
    res = simulate(load_scene("so", _scene_overrides(s, phi, omega, s.strain)))
    rows = res.rows[len(res.rows) // 2:]
    eta = np.array([r["eta_r"] for r in rows], dtype=float)
    # W per unit primary strain from the window means of the instantaneous power (power_xy +
    # power_zy) when the engine reports them, else from the time-averaged dissipation (particles)
    # plus the solvent's rate_xy^2 + <rate_zy^2> (= rate^2 (1 + omega^2 / 2) under SO). The plain
    # 'power' column is sigma . (window-mean rate), which misses the oscillating part when the
    # window holds a non-integer number of cycles; it is kept for comparison (w_power).
    rate = float(rows[0]["rate_xy"]) if rows else 1.0
    if rows and "power_xy" in rows[0]:  # window means of the instantaneous sigma : rate (newer engines)
        w = np.array([(r["power_xy"] + r["power_zy"]) / rate for r in rows], dtype=float)
    else:
        solvent = rate * rate * (1.0 + 0.5 * omega * omega)
        w = np.array([(r["diss_lub"] + r["diss_drag"] + r["diss_sliding"] + r["diss_contact"] + solvent) / rate
                      for r in rows], dtype=float)
    w_pow = np.array([r["power"] / r["rate_xy"] for r in rows if abs(r["rate_xy"]) > 1e-12], dtype=float)
    eta = eta[np.isfinite(eta)]
    sem = res.summary.get("eta_r_sem", math.nan)
    if not (sem is not None and math.isfinite(sem) and sem > 0):
        sem = float(eta.std(ddof=1) / math.sqrt(max(eta.size, 1))) if eta.size > 1 else math.nan
    return GridPoint(phi=phi, omega=omega, eta=float(eta.mean()) if eta.size else math.nan, sem=float(sem),
                     w=float(w.mean()) if w.size else math.nan,
                     w_power=float(w_pow.mean()) if w_pow.size else math.nan, samples=[float(x) for x in eta],
                     wall_s=time.perf_counter() - t0)


def _step_run(s: FitSettings, phi: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Engine step test; returns (strain, eta, omega, step strain) with strain from the step's start."""
    from sim_server.scene import load_scene
    from sim_server.simulation import build_engine, run_windows, simulate

    scene = load_scene("so", _scene_overrides(s, phi, s.step_from, s.step_strain, ["protocol.name=controlled"]))
    engine = build_engine(scene)
    rate = float(scene.protocol.params["rate"])
    before = simulate(scene, engine=engine).rows
    t_step = engine.time
    strain_at_step = engine.strain_xy  # includes the preshear (the engine's own strain)
    engine.flow.set_command(t_step, omega=s.step_to)
    after = run_windows(engine, 2.0 * s.step_strain / rate, s.sample_every / rate)
    rows = before + after
    strain = np.array([r["strain_xy"] for r in rows]) - strain_at_step
    eta = np.array([r["eta_r"] for r in rows], dtype=float)
    omega = np.where(strain > 1e-12, s.step_to, s.step_from)
    return strain, eta, omega, 0.0


# --------------------------------------------------------------------------------------------
# fitting
# --------------------------------------------------------------------------------------------
def _fit_steady(grid: list[GridPoint], base: sg.SurrogateParams,
                fit_shape: str | bool = "all") -> tuple[sg.SurrogateParams, list[str], float]:
    from scipy.optimize import curve_fit

    pts = [g for g in grid if math.isfinite(g.eta)]
    if len(pts) < 4:
        raise CommandError(f"fit-surrogate: only {len(pts)} usable grid points; need >= 4")
    phi = np.array([g.phi for g in pts])
    om = np.array([g.omega for g in pts])
    y = np.array([g.eta for g in pts])
    sem = np.array([g.sem for g in pts])
    sem = np.where(np.isfinite(sem) & (sem > 0), sem, np.nanmax(np.where(np.isfinite(sem), sem, 0)) or 1.0)
    sem = np.maximum(sem, 0.02 * y)  # no point is trusted better than 2 %
    fit_phis = len(np.unique(phi)) >= 3
    phi_ref = float(np.median(np.unique(phi)))
    shape = {True: "all", False: "none"}.get(fit_shape, fit_shape)  # type: ignore[arg-type]
    if shape not in ("all", "omega_c", "none"):
        raise CommandError(f"fit_shape must be all, omega_c or none, got {fit_shape!r}")
    fit_wc, fit_p = shape in ("all", "omega_c"), shape == "all"
    fixed = ([] if fit_phis else ["phi_lo", "phi_hi"]) + ([] if fit_wc else ["omega_c"]) + ([] if fit_p else ["p"])

    def model(X: np.ndarray, log_a_lo: float, log_a_hi: float, *rest: float) -> np.ndarray:
        ph, w = X
        rest = list(rest)
        log_wc = rest.pop(0) if fit_wc else math.log(base.omega_c)
        p = rest.pop(0) if fit_p else base.p
        phi_lo, phi_hi = (rest[0], rest[1]) if fit_phis else (base.phi_lo, base.phi_hi)
        lo = math.exp(log_a_lo) * (1.0 - ph / phi_lo) ** -2
        hi = math.exp(log_a_hi) * (1.0 - ph / max(phi_hi, phi_lo)) ** -2
        return hi + np.maximum(lo - hi, 0.0) / (1.0 + (w / math.exp(log_wc)) ** p)

    lo0 = float(y[om == om.min()].mean())
    hi0 = float(y[om == om.max()].mean())
    c_lo = (1.0 - phi_ref / base.phi_lo) ** 2
    c_hi = (1.0 - phi_ref / base.phi_hi) ** 2
    p0 = [math.log(max(lo0, 1.0) * c_lo), math.log(max(min(hi0, 0.9 * lo0), 1.0) * c_hi)]
    lb = [-10.0, -10.0]
    ub = [10.0, 10.0]
    if fit_wc:  # kept within the range the paper's drop is seen in (steepest near omega ~ 1)
        p0.append(0.0)
        lb.append(math.log(0.2))
        ub.append(math.log(5.0))
    if fit_p:
        p0.append(2.0)
        lb.append(0.5)
        ub.append(6.0)
    if fit_phis:
        p0 += [base.phi_lo, base.phi_hi]
        lb += [max(phi.max() + 1e-3, 0.5), max(phi.max() + 1e-3, 0.5)]
        ub += [0.66, 0.66]
    popt, _ = curve_fit(model, np.vstack([phi, om]), y, p0=p0, sigma=sem, absolute_sigma=False,
                        bounds=(lb, ub), maxfev=20000)
    kw: dict[str, float] = dict(a_lo=math.exp(popt[0]), a_hi=math.exp(popt[1]), phi_ref=phi_ref)
    rest = list(popt[2:])
    if fit_wc:
        kw["omega_c"] = math.exp(rest.pop(0))
    if fit_p:
        kw["p"] = float(rest.pop(0))
    if fit_phis:
        kw.update(phi_lo=float(rest[0]), phi_hi=float(max(rest[1], rest[0])))
    params = base.replace(**kw)
    pred = np.array([sg.eta_ss(g.omega, g.phi, params) for g in pts])
    rms_rel = float(np.sqrt(np.mean(((y - pred) / y) ** 2)))
    return params, fixed, rms_rel


def _fit_step(strain: np.ndarray, eta: np.ndarray, dt: float, base: sg.SurrogateParams) -> tuple[float, dict]:
    """Fit the window-averaged first-order response to the samples after the step (strain > 0)."""
    from scipy.optimize import curve_fit

    ok = np.isfinite(eta)
    pre = eta[ok & (strain <= 1e-12)]
    post_s = strain[ok & (strain > 1e-12)]
    post_y = eta[ok & (strain > 1e-12)]
    y0_guess = float(np.mean(pre[len(pre) // 2:])) if pre.size else float(post_y[0])

    def model(s_end: np.ndarray, y0: float, y_inf: float, log_tau: float) -> np.ndarray:
        tau = math.exp(log_tau)
        a = s_end - dt  # window start
        x = dt / tau
        frac = -np.expm1(-x) / x
        return y_inf + (y0 - y_inf) * np.exp(-np.maximum(a, 0.0) / tau) * frac

    yinf0 = float(np.mean(post_y[len(post_y) // 2:]))
    popt, pcov = curve_fit(model, post_s, post_y, p0=[y0_guess, yinf0, math.log(0.3)],
                           bounds=([0.0, 0.0, math.log(0.005)], [1e6, 1e6, math.log(10.0)]), maxfev=20000)
    perr = np.sqrt(np.diag(pcov)) if np.all(np.isfinite(pcov)) else np.full(3, math.nan)
    tau = math.exp(popt[2])
    info = {"y0": float(popt[0]), "y_inf": float(popt[1]), "strain_scale": tau,
            "strain_scale_rel_err": float(perr[2]), "pre_mean": y0_guess}
    return tau, info


def _fit_noise(grid: list[GridPoint], params: sg.SurrogateParams, dt: float) -> tuple[float, float]:
    rel, lag1 = [], []
    for g in grid:
        x = np.asarray(g.samples, dtype=float)
        if x.size < 4 or not math.isfinite(g.eta) or g.eta <= 0:
            continue
        r = x / x.mean() - 1.0
        rel.append(r)
        if r.std() > 0:
            lag1.append(float(np.corrcoef(r[:-1], r[1:])[0, 1]))
    if not rel:
        return 0.0, 0.0
    noise = float(np.sqrt(np.mean(np.concatenate(rel) ** 2)))
    a1 = float(np.nanmean(lag1)) if lag1 else 0.0
    corr = -dt / math.log(a1) if 0.05 < a1 < 0.999 else 0.0
    return noise, corr


def _fit_kzy(grid: list[GridPoint], params: sg.SurrogateParams) -> float:
    """Least squares of the cross cost ``W - c eta`` on ``eta_hi omega^2 / 2``.

    ``c = W / eta`` of the steady-shear point at the same phi (1 if the dissipation columns
    balance the power exactly; they need not, so the primary part is scaled by the measured ratio).
    """
    c_phi = {g.phi: g.w / g.eta for g in grid
             if g.omega == 0 and math.isfinite(g.w) and math.isfinite(g.eta) and g.eta > 0}
    num = den = 0.0
    for g in grid:
        if g.omega <= 0 or not (math.isfinite(g.w) and math.isfinite(g.eta)):
            continue
        x = sg.eta_hi(g.phi, params) * 0.5 * g.omega ** 2
        num += (g.w - c_phi.get(g.phi, 1.0) * g.eta) * x
        den += x * x
    return max(num / den, 0.0) if den > 0 else params.k_zy


def fit_params(grid: list[GridPoint], step_strain: np.ndarray, step_eta: np.ndarray,
               settings: FitSettings) -> FitResult:
    """Fit :class:`~protocols.surrogate.SurrogateParams` to engine data (see the module docstring)."""
    base = sg.SurrogateParams(noise_ref_strain=settings.sample_every, noise_n=settings.n)
    dt = settings.sample_every
    # correlated noise: a window of T strain holds only ~T / (2 corr) independent samples, so the
    # block SEM of a short run is too optimistic; recompute every SEM with the measured correlation
    _, corr0 = _fit_noise(grid, base, dt)
    inflate = max(1.0, 2.0 * corr0 / dt)

    def sem_of(xs: np.ndarray) -> float:
        return float(xs.std(ddof=1) * math.sqrt(inflate / xs.size)) if xs.size > 1 else math.nan

    grid = [GridPoint(**{**g.__dict__, "sem": sem_of(np.asarray(g.samples))}) if len(g.samples) > 1 else g
            for g in grid]
    tau, info = _fit_step(step_strain, step_eta, dt, base)
    # the step's two plateaus are steady points too (same configuration: their contrast is
    # less noisy than two independent runs); SEM from the scatter about the fitted response
    phi_step = settings.phis[len(settings.phis) // 2]
    ok = np.isfinite(step_eta)
    pre = step_eta[ok & (step_strain <= 1e-12)]
    post = step_eta[ok & (step_strain > 3 * tau)]
    extra = []
    for om, y, xs in ((settings.step_from, info["pre_mean"], pre[len(pre) // 2:]), (settings.step_to, info["y_inf"], post)):
        if xs.size >= 4:
            extra.append(GridPoint(phi=phi_step, omega=om, eta=float(y), sem=sem_of(xs),
                                   w=math.nan, samples=[float(v) for v in xs], source="step"))
    params, fixed, rms_rel = _fit_steady(grid + extra, base, settings.fit_shape)
    grid = grid + extra
    noise, corr = _fit_noise(grid, params, settings.sample_every)
    # tau is the relaxation strain at omega_to; the model's rate there is 1/strain_scale plus the
    # OCS reorganisation rate (relax_cycles held): solve for strain_scale
    rate_ocs = 1.0 / sg.relaxation_strain(settings.step_to, base.replace(strain_scale=1e12))
    rate_ocs = rate_ocs if base.relax_cycles > 0 else 0.0
    shear_rate = 1.0 / tau - rate_ocs
    info["tau_at_step_to"] = tau
    if shear_rate > 1.0 / 10.0:
        params = params.replace(strain_scale=1.0 / shear_rate)
    else:
        fixed.append("strain_scale (step faster than relax_cycles alone explains: kept)")
    params = params.replace(noise_rel=noise, noise_corr_strain=corr)
    params = params.replace(k_zy=_fit_kzy(grid, params))
    return FitResult(params=params, grid=grid, step_strain=step_strain, step_eta=step_eta, step_info=info,
                     fixed=fixed, rms_rel=rms_rel, step_omega=settings.step_to)


def run_fit(settings: FitSettings, log: Callable[[str], None] = lambda s: None) -> FitResult:
    """Run the engine grid and step test of ``settings`` and fit the surrogate."""
    grid: list[GridPoint] = []
    for phi in settings.phis:
        for om in settings.omegas:
            g = _steady_point(settings, phi, om)
            log(f"  phi {phi:.3f}  omega {om:6.2f}  eta_r {g.eta:9.2f} +/- {g.sem:7.2f}  W {g.w:9.2f}"
                f"  (power column: {g.w_power:.2f})  ({g.wall_s:.0f} s)")
            grid.append(g)
    t0 = time.perf_counter()
    strain, eta, _, _ = _step_run(settings, settings.phis[len(settings.phis) // 2])
    log(f"  step omega {settings.step_from:g} -> {settings.step_to:g} at phi "
        f"{settings.phis[len(settings.phis) // 2]:.3f}: {strain.size} samples ({time.perf_counter() - t0:.0f} s)")
    return fit_params(grid, strain, eta, settings)


def fit_table(res: FitResult) -> str:
    p = res.params
    lines = [f"{'source':>6} {'phi':>6} {'omega':>7} {'eta_r (engine)':>15} {'+/- SEM':>9} {'eta_ss (fit)':>13} "
             f"{'resid %':>8} {'W (engine)':>11} {'W (fit)':>9}"]
    for g in res.grid:
        pred = sg.eta_ss(g.omega, g.phi, p)
        wfit = sg.dissipation_per_strain(pred, g.omega, g.phi, p)
        lines.append(f"{g.source:>6} {g.phi:6.3f} {g.omega:7.2f} {g.eta:15.2f} {g.sem:9.2f} {pred:13.2f} "
                     f"{100 * (g.eta - pred) / pred:8.1f} {g.w:11.2f} {wfit:9.2f}")
    si = res.step_info
    lines.append(f"step: pre-step mean {si['pre_mean']:.2f}, fitted y0 {si['y0']:.2f} -> y_inf {si['y_inf']:.2f}, "
                 f"relaxation strain at omega {res.step_omega:g}: {si['strain_scale']:.3f} (s.e. of its log "
                 f"{si['strain_scale_rel_err']:.2f}) -> strain_scale {p.strain_scale:.3f} with relax_cycles "
                 f"{p.relax_cycles:g}")
    lines.append(f"rms relative residual of the steady fit: {100 * res.rms_rel:.1f} %"
                 + (f"; held fixed: {', '.join(res.fixed)}" if res.fixed else ""))
    lines.append("params: " + ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}"
                                        for k, v in p.to_dict().items()))
    return "\n".join(lines)


# --------------------------------------------------------------------------------------------
# command
# --------------------------------------------------------------------------------------------
def register(subparsers: Any) -> argparse.ArgumentParser:
    """Add ``fit-surrogate`` to ``subparsers`` (``set_defaults(func=cmd)``)."""
    p = subparsers.add_parser(
        "fit-surrogate", help="fit the surrogate plant to the particle engine",
        description="Run the engine (scene 'so') over a small (phi, omega) grid and an omega step at tiny N, "
                    "fit protocols/surrogate.py's parameters, print the table and write them as JSON.")
    p.add_argument("--quick", action="store_true",
                   help="tiny grid: N=48, phi 0.55, omega 0,1,3,10, omega_c and p held at the paper's 1 and 2 "
                        "(about 4 min on one core)")
    p.add_argument("--n", type=int, help="particle number (default 48)")
    p.add_argument("--phi", type=float_list, help="volume fractions, comma-separated")
    p.add_argument("--omega", type=float_list, help="reduced frequencies, comma-separated")
    p.add_argument("--strain", type=float, help="SO strain per grid point (after the preshear)")
    p.add_argument("--preshear", type=float, help="steady-shear strain before each run")
    p.add_argument("--seed", type=int, help="packing seed (default 1)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="extra scene override for every run (repeatable)")
    p.add_argument("--out", metavar="FILE.json", help="write the fitted parameters (and the grid) as JSON")
    p.add_argument("--fit-shape", choices=("all", "omega_c", "none"),
                   help="shape parameters to fit (default all; --quick: none, i.e. the paper's omega_c = 1, p = 2)")
    p.add_argument("--refit", metavar="FILE.json",
                   help="refit the data of an earlier --out file instead of running the engine")
    p.set_defaults(func=cmd)
    return p


def refit(path: str, fit_shape: str | None = None) -> tuple[FitResult, FitSettings]:
    """Fit again the engine data stored by ``--out`` (runs only: step plateaus are re-derived)."""
    try:
        with open(path, encoding="utf-8") as fh:
            doc = json.load(fh)
        st = doc["settings"]
        settings = FitSettings(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in st.items()})
        if isinstance(settings.fit_shape, bool):
            settings = FitSettings(**{**settings.__dict__, "fit_shape": "all" if settings.fit_shape else "none"})
        if fit_shape:
            settings = FitSettings(**{**settings.__dict__, "fit_shape": fit_shape})
        grid = [GridPoint(phi=g["phi"], omega=g["omega"], eta=g["eta_r"], sem=g["sem"] or math.nan,
                          w=g["W"] if g["W"] is not None else math.nan,
                          w_power=g.get("W_power_column") or math.nan, samples=list(g.get("samples") or []))
                for g in doc["grid"] if g.get("source", "run") == "run"]
        step_s = np.asarray(doc["step"]["strain"], dtype=float)
        step_y = np.asarray([math.nan if v is None else v for v in doc["step"]["eta_r"]], dtype=float)
    except (OSError, json.JSONDecodeError, KeyError, TypeError) as exc:
        raise CommandError(f"--refit {path!r}: not a fit-surrogate --out file ({type(exc).__name__}: {exc})") from None
    return fit_params(grid, step_s, step_y, settings), settings


def settings_from_args(args: argparse.Namespace) -> FitSettings:
    s = QUICK if args.quick else FULL
    ch: dict[str, Any] = {}
    for name, attr in (("n", "n"), ("strain", "strain"), ("preshear", "preshear"), ("seed", "seed")):
        v = getattr(args, name, None)
        if v is not None:
            ch[attr] = v
    if getattr(args, "phi", None):
        ch["phis"] = tuple(args.phi)
    if getattr(args, "omega", None):
        ch["omegas"] = tuple(args.omega)
    if getattr(args, "overrides", None):
        ch["overrides"] = tuple(args.overrides)
    if getattr(args, "fit_shape", None):
        ch["fit_shape"] = args.fit_shape
    s = FitSettings(**{**s.__dict__, **ch})
    if s.n < 2:
        raise CommandError("--n must be >= 2")
    if len(s.omegas) < 4:
        raise CommandError("--omega needs at least 4 values")
    if any(w < 0 for w in s.omegas):
        raise CommandError("--omega values must be >= 0")
    return s


def cmd(args: argparse.Namespace, out: TextIO | None = None) -> int:
    def body() -> int:
        o = out or sys.stdout
        if args.out:
            from .output import check_writable

            check_writable(args.out, "--out")
        if getattr(args, "refit", None):
            res, s = refit(args.refit, getattr(args, "fit_shape", None))
            print(f"fit-surrogate: refit of {args.refit} (engine data of N = {s.n}, phi {list(s.phis)}, "
                  f"omega {list(s.omegas)})", file=o)
        else:
            s = settings_from_args(args)
            res = None
        if res is None:
          print(f"fit-surrogate: scene so, N = {s.n}, phi {list(s.phis)}, omega {list(s.omegas)}, preshear "
              f"{s.preshear}, strain {s.strain}, sample_every {s.sample_every}, disp_max {s.disp_max}, seed {s.seed}",
              file=o, flush=True)
          res = run_fit(s, log=lambda line: print(line, file=o, flush=True))
        print(fit_table(res), file=o)
        if args.out:
            doc = {"params": res.params.to_dict(), "settings": s.to_dict(),
                   "grid": [{"source": g.source, "phi": g.phi, "omega": g.omega, "eta_r": g.eta, "sem": g.sem, "W": g.w,
                             "W_power_column": g.w_power, "samples": g.samples} for g in res.grid],
                   "step": {"strain": res.step_strain.tolist(), "eta_r": res.step_eta.tolist(), **res.step_info},
                   "command": "shearloop fit-surrogate" + (" --quick" if args.quick else "")}
            from .output import json_safe

            with open(args.out, "w", encoding="utf-8") as fh:
                json.dump(json_safe(doc), fh, indent=2, allow_nan=False)
            print(f"params written: {args.out}", file=o)
        return 0

    return run_command("fit-surrogate", body)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="shearloop")
    register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["fit-surrogate", *(argv if argv is not None else sys.argv[1:])])
    return args.func(args)


if __name__ == "__main__":
    raise SystemExit(main())
