"""``shearloop tune``: identify the plant from a step test, design a PID, check it, print the params.

::

    shearloop tune [--scene extruder-surrogate] [--setpoint X] [--plant surrogate|engine]
                   [--surrogate-params FILE] [--n N] [--tau-c S] [--derivative] [--seed K]
                   [--plot FILE.png] [--out FILE.json]

Steps (design math in ``controller/design.py``):

1. operating point: ``omega* = omega_for_eta(setpoint)`` of the surrogate;
2. step test on the plant, omega ``0.7 omega* -> 1.3 omega*`` (the surrogate by default, seeded
   noise; the real engine at tiny N with ``--plant engine``);
3. FOPDT fit in strain; SIMC PI(D) for the effective dead strain of the loop, detuned until
   GM >= 2 and PM >= 45 deg (``control.margin`` on the discretised loop);
4. closed-loop set-point step, linear (python-control) and on the nonlinear, noisy surrogate
   with the actual ``pid`` plugin, from steady shear (omega = 0) to the set point;
5. a table, the parameters as ``--param key=value`` for ``shearloop controller --plugin pid``,
   optionally a plot and a JSON file (``--out``; ``shearloop controller --params-json`` reads it).
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import dataclass, replace
from typing import Any, Sequence, TextIO

import numpy as np

from protocols import surrogate as sg
from protocols.peer_cli import CommandError, run_command

__all__ = ["TuneScene", "load_tune_scene", "TuneResult", "run_tune", "format_report", "register", "main"]


@dataclass(frozen=True)
class TuneScene:
    """What the controller is tuned for (strains in primary strain units), from a sim scene."""

    name: str
    description: str
    phi: float
    interval: float                              # control interval (strain per tick)
    schedule: tuple[tuple[float, float], ...]     # set points [(from strain, eta_r), ...]
    n: int | None = None                          # surrogate noise rescaled to N particles
    omega_min: float = 0.0
    omega_max: float = 20.0
    max_step: float = math.inf                    # the server's largest omega change per tick
    omega_start: float = 0.0                      # closed-loop check starts in this steady state
    strain: float = 20.0                          # closed-loop check length
    step_after: float = 3.0                       # step-test strain after the step
    seed: int = 1
    plant: Any = None                             # SurrogateParams of the scene (None: defaults)


def load_tune_scene(name: str) -> TuneScene:
    """A :class:`TuneScene` from the simulation scene ``name`` (it needs a ``[control]`` table).

    The surrogate parameters are the scene's (``[plant]``: defaults, file, inline params, as the
    sim server builds them); N, phi, interval, set points, limits and the start come from the scene.
    """
    from sim_server.plant import controlled_flow, surrogate_params
    from sim_server.scene import load_scene

    sc = load_scene(name)
    c = sc.control
    if c is None:
        raise CommandError(f"scene {sc.name!r} has no [control] table: nothing to tune for")
    if c.setpoint_schedule:
        sched = tuple((float(a), float(b)) for a, b in c.setpoint_schedule)
    elif c.setpoint is not None:
        sched = ((0.0, float(c.setpoint)),)
    else:
        sched = ()
    start = controlled_flow(sc).omega  # the plant's initial-omega rule, asked, not repeated
    plant = surrogate_params(sc) if sc.plant.model == "surrogate" else None
    return TuneScene(name=sc.name, description=sc.description, phi=float(sc.system.phi), interval=float(c.interval),
                     schedule=sched, n=int(sc.system.n), omega_min=float(c.omega_min), omega_max=float(c.omega_max),
                     max_step=float(c.max_step), omega_start=float(start), strain=float(sc.run.strain),
                     seed=int(sc.system.seed), plant=plant)


@dataclass
class TuneResult:
    scene: TuneScene
    surrogate: sg.SurrogateParams
    setpoint: float
    omega_op: float
    plant: str
    step: Any
    model: Any
    design: Any
    margins: Any
    linear: Any
    nonlinear: Any
    metrics_linear: dict
    metrics_nonlinear: dict
    segments: list
    warnings: list


def engine_step_test(omega0: float, omega1: float, dt: float, strain_before: float, strain_after: float,
                     n: int, phi: float, seed: int = 1, preshear: float = 1.0):
    """Step test on the particle engine (scene ``so``, controlled protocol, tiny N)."""
    from controller.design import StepData
    from sim_server.scene import load_scene
    from sim_server.simulation import build_engine, run_windows, simulate

    ov = [f"system.n={n}", f"system.phi={phi!r}", f"system.seed={seed}", "protocol.name=controlled",
          f"protocol.omega={omega0!r}", f"run.strain={strain_before!r}", f"run.preshear={preshear!r}",
          f"run.sample_every={dt!r}", "run.disp_max=2e-3"]
    scene = load_scene("so", ov)
    engine = build_engine(scene)
    rate = float(scene.protocol.params["rate"])
    before = simulate(scene, engine=engine).rows
    t0 = engine.time
    s0 = engine.strain_xy  # the engine's strain includes the preshear
    engine.flow.set_command(t0, omega=omega1)
    after = run_windows(engine, strain_after / rate, dt / rate)
    rows = before + after
    s = np.array([r["strain_xy"] for r in rows]) - s0
    y = np.array([r["eta_r"] for r in rows], dtype=float)
    u = np.where(s > 1e-12, omega1, omega0)
    return StepData(strain=s, u=u, y=y, dt=dt, u0=omega0, u1=omega1)


def run_tune(scene: TuneScene, *, setpoint: float | None = None, plant: str = "surrogate",
             surrogate: sg.SurrogateParams | None = None, tau_c: float | None = None, derivative: bool = False,
             seed: int | None = None, engine_n: int = 32) -> TuneResult:
    """Step test, FOPDT fit, SIMC design, margins and closed-loop checks (see the module docstring)."""
    from controller import design as dz
    from controller.pid import PIDController

    base = surrogate or scene.plant or sg.DEFAULT_PARAMS
    sp = base.for_n(scene.n) if scene.n else base
    phi = scene.phi
    seed = scene.seed if seed is None else seed
    lo, hi = sg.eta_hi(phi, sp), sg.eta_lo(phi, sp)
    if setpoint is not None:
        r = float(setpoint)
    elif scene.schedule:
        r = float(np.median([v for _, v in scene.schedule]))
    else:
        r = float(math.sqrt(lo * hi))
    if not lo < r < hi:
        raise CommandError(f"set point {r:g} is not reachable at phi {phi}: the surrogate's eta_r spans "
                           f"({lo:.4g}, {hi:.4g}) between high-frequency OCS and steady shear")
    w_op = sg.omega_for_eta(r, phi, sp, omega_max=scene.omega_max)
    if not scene.omega_min < w_op < scene.omega_max:
        raise CommandError(f"set point {r:g} needs omega {w_op:g}, outside ({scene.omega_min:g}, {scene.omega_max:g})")
    # +-30 % around omega* on the surrogate; the tiny-N engine's noise needs a larger step (x0.5 -> x2)
    lo_f, hi_f = (0.7, 1.3) if plant == "surrogate" else (0.5, 2.0)
    w0, w1 = max(lo_f * w_op, scene.omega_min), min(hi_f * w_op, scene.omega_max)
    rng = np.random.default_rng(seed)
    dt = scene.interval
    if plant == "surrogate":
        step = dz.surrogate_step_test(sp, w0, w1, dt, strain_before=0.5, strain_after=scene.step_after, phi=phi,
                                      rng=rng)
    elif plant == "engine":
        step = engine_step_test(w0, w1, dt, 0.5, scene.step_after, engine_n, phi, seed)
    else:
        raise CommandError(f"--plant must be 'surrogate' or 'engine', got {plant!r}")
    model = dz.fit_fopdt(step)
    notes = dz.identification_warnings(model, step)
    if not model.gain < 0:
        raise CommandError(f"the step test gave a non-negative plant gain ({model.gain:.4g}); raising omega should "
                           "lower eta_r (too much noise for this step? try --n with more particles)")
    design, marg = dz.design_pid(model, dt, tau_c=tau_c, derivative=derivative,
                                 omega_min=scene.omega_min, omega_max=scene.omega_max)
    if math.isfinite(scene.max_step):
        design = replace(design, rate_limit=0.99 * scene.max_step / dt)  # just inside the server's step check
    params = design.plugin_params()
    lin = dz.closed_loop_step_linear(model, design, step=1.0, strain=min(scene.strain, 10.0))
    sched = list(scene.schedule) or [(0.0, r)]
    nl = dz.closed_loop_surrogate(PIDController, params, sp, sched, scene.omega_start, dt, scene.strain, phi=phi,
                                  rng=np.random.default_rng(seed + 1))
    segments = []
    ends = [a for a, _ in sched[1:]] + [scene.strain]
    for (s0, val), s1 in zip(sched, ends):
        win = (nl.strain > s0 + 1e-9) & (nl.strain < s1 - 1e-9)  # the sample at s1 already sees the next r
        if not np.any(win):
            continue
        part = dz.ClosedLoop(strain=nl.strain[win], r=nl.r[win], y=nl.y[win], u=nl.u[win],
                             y_true=nl.y_true[win])
        prev = nl.y_true[nl.strain <= s0]
        m = part.metrics(band=0.05, start=s0)
        # overshoot relative to the segment's own step (from where it started)
        y_start = float(prev[-1]) if prev.size else float(sg.eta_ss(scene.omega_start, phi, sp))
        stepv = val - y_start
        m["overshoot_pct"] = max(0.0, float(np.max((part.y_true - val) / stepv)) * 100.0) if stepv else 0.0
        segments.append({"from": s0, "to": s1, "setpoint": val, **m})
    return TuneResult(scene=scene, surrogate=sp, setpoint=r, omega_op=w_op, plant=plant, step=step, model=model,
                      design=design, margins=marg, linear=lin, nonlinear=nl,
                      metrics_linear=lin.metrics(band=0.05), metrics_nonlinear=segments[0] if segments else {},
                      segments=segments, warnings=notes)


def plugin_params(res: TuneResult) -> dict[str, Any]:
    return res.design.plugin_params()


def _f(x: float, spec: str = ".4g") -> str:
    return format(x, spec) if isinstance(x, (int, float)) and math.isfinite(x) else ("inf" if x == math.inf else "n/a")


def param_args(res: TuneResult) -> str:
    return " ".join(f"--param {k}={_f(v, '.6g') if isinstance(v, float) else v}"
                    for k, v in plugin_params(res).items())


def format_report(res: TuneResult) -> str:
    m, d, g = res.model, res.design, res.margins
    ml = res.metrics_linear
    sp = res.surrogate
    rows = [
        ("scene", f"{res.scene.name} (phi {res.scene.phi}, interval {d.dt} strain, "
                  f"noise {100 * sp.noise_rel:.1f} %/sample at N = {sp.noise_n})"),
        ("set point eta_r", f"{_f(res.setpoint)} (operating omega* {_f(res.omega_op, '.3f')})"),
        ("step test", f"{res.plant}: omega {res.step.u0:.3f} -> {res.step.u1:.3f}, {res.step.y.size} samples"),
        ("FOPDT gain K", f"{_f(m.gain)} eta_r per unit omega (surrogate local slope "
                         f"{_f(sg.d_eta_ss_d_omega(res.omega_op, res.scene.phi, sp))})"),
        ("FOPDT tau", f"{_f(m.tau)} strain (surrogate relaxation strain at omega* "
                      f"{_f(sg.relaxation_strain(res.omega_op, sp))})"),
        ("FOPDT theta", f"{_f(m.theta)} strain; fit rms {_f(m.rms)} eta_r"),
        ("effective dead strain", f"{_f(d.theta_eff)} (theta + dt/2 hold + median + EMA)"),
        ("design", f"{d.rule}, tau_c {_f(d.tau_c)} strain, median_k {d.median_k}, filter_strain {_f(d.filter_strain)}"),
        ("kp / ki / kd", f"{_f(d.kp)} / {_f(d.ki)} / {_f(d.kd)}  (Ti = {_f(d.kp / d.ki if d.ki else math.inf)} strain)"),
        ("gain margin", f"{_f(g.gm, '.3g')} ({_f(g.gm_db, '.1f')} dB) at {_f(g.w_gm, '.3g')} rad/strain"),
        ("phase margin", f"{_f(g.pm, '.1f')} deg at {_f(g.w_pm, '.3g')} rad/strain"),
        ("closed loop", f"{'stable' if g.stable else 'UNSTABLE'}, max |pole| {_f(g.max_pole, '.4f')}"),
        ("linear step", f"overshoot {_f(ml['overshoot_pct'], '.1f')} %, settles (5 %) in "
                        f"{_f(ml['settling_strain'], '.3g')} strain"),
    ]
    for seg in res.segments:
        rows.append((f"surrogate r={seg['setpoint']:g}",
                     f"strain {seg['from']:g}-{seg['to']:g}: reaches 5 % in {_f(seg['reach_strain'], '.3g')} strain, "
                     f"overshoot {_f(seg['overshoot_pct'], '.1f')} %, error over last quarter "
                     f"{_f(seg['final_error_pct'], '+.2f')} % (rms {_f(seg['tail_rms_pct'], '.2f')} %), "
                     f"omega {_f(seg['u_final'], '.3f')}"))
    w = max(len(k) for k, _ in rows)
    lines = [f"{k.ljust(w)}  {v}" for k, v in rows]
    for note in res.warnings:
        lines.append(f"WARNING: identification unreliable: {note}")
    lines.append("")
    lines.append("controller parameters (shearloop controller --plugin pid ...):")
    lines.append("  " + param_args(res))
    return "\n".join(lines)


def plot(res: TuneResult, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import control
    import matplotlib.pyplot as plt

    from controller import design as dz

    fig, ax = plt.subplots(2, 2, figsize=(11, 7.5))
    st = res.step
    a = ax[0, 0]
    a.plot(st.strain, st.y, ".", ms=3, label="step test samples")
    s = np.linspace(st.strain[0], st.strain[-1], 400)
    m = res.model
    a.plot(s, dz._fopdt_response(s, m.y0, m.gain * (st.u1 - st.u0), m.tau, m.theta), "r-", label="FOPDT fit")
    a.set(xlabel="strain from the step", ylabel="eta_r", title=f"step omega {st.u0:.2f} -> {st.u1:.2f}")
    a.legend()
    a = ax[0, 1]
    lo = dz.loop_transfer(m, res.design)
    w = np.logspace(-2, math.log10(math.pi / res.design.dt), 300)
    resp = control.frequency_response(lo, w)
    mag = np.abs(np.asarray(resp.complex).ravel())
    ph = np.unwrap(np.angle(np.asarray(resp.complex).ravel())) * 180 / math.pi
    a.semilogx(w, 20 * np.log10(mag), label="|L| dB")
    a2 = a.twinx()
    a2.semilogx(w, ph, "g", label="phase")
    a2.axhline(-180, color="g", ls=":")
    a.axhline(0, color="k", ls=":")
    a.set(xlabel="rad per unit strain", ylabel="|L| (dB)",
          title=f"open loop: GM {_f(res.margins.gm_db, '.1f')} dB, PM {_f(res.margins.pm, '.0f')} deg")
    a2.set_ylabel("phase (deg)")
    a = ax[1, 0]
    nl = res.nonlinear
    a.plot(nl.strain, nl.y, ".", ms=2, color="0.6", label="measured (noisy)")
    a.plot(nl.strain, nl.y_true, "b-", label="eta_r (noise-free)")
    if nl.filtered is not None:
        a.plot(nl.strain, nl.filtered, "c-", lw=0.8, label="filtered")
    a.plot(nl.strain, nl.r, "k--", label="set point")
    a.set(xlabel="strain", ylabel="eta_r", title="closed loop on the surrogate")
    a.legend(fontsize=8)
    a = ax[1, 1]
    a.plot(nl.strain, nl.u, "m-", label="omega (surrogate loop)")
    a.plot(res.linear.strain, res.linear.y, "b--", label="linear y per unit set-point step")
    a.set(xlabel="strain", ylabel="omega / normalised y", title="actuator and linear step")
    a.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def result_dict(res: TuneResult) -> dict[str, Any]:
    g = res.margins
    return {"plugin": "pid", "params": plugin_params(res), "segments": res.segments, "scene": res.scene.name, "setpoint": res.setpoint,
            "omega_operating": res.omega_op, "plant": res.plant, "model": res.model.to_dict(),
            "design": {"tau_c": res.design.tau_c, "theta_eff": res.design.theta_eff, "dt": res.design.dt,
                       "rule": res.design.rule},
            "margins": {"gm": g.gm, "gm_db": g.gm_db, "pm_deg": g.pm, "w_gm": g.w_gm, "w_pm": g.w_pm,
                        "max_pole": g.max_pole, "stable": g.stable},
            "linear_step": res.metrics_linear, "surrogate_step": res.metrics_nonlinear, "warnings": res.warnings,
            "surrogate": res.surrogate.to_dict()}


# --------------------------------------------------------------------------------------------
# command
# --------------------------------------------------------------------------------------------
def register(subparsers: Any) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "tune", help="identify the plant, design and check a PID for it",
        description="Step test on the plant, FOPDT fit, SIMC PID design with python-control, margins, closed-loop "
                    "check on the surrogate; prints the parameters for 'shearloop controller --plugin pid'.")
    p.add_argument("--scene", default="extruder-surrogate", metavar="SCENE",
                   help="simulation scene with a [control] table to tune for (default extruder-surrogate)")
    p.add_argument("--setpoint", type=float, help="eta_r set point (default: log-mean of the reachable range)")
    p.add_argument("--plant", default="surrogate", choices=("surrogate", "engine"),
                   help="plant of the step test (engine: the particle engine at tiny N, minutes)")
    p.add_argument("--surrogate-params", metavar="FILE.json", help="surrogate parameters (fit-surrogate --out)")
    p.add_argument("--n", type=int, help="rescale the surrogate noise to N particles (default: the scene's)")
    p.add_argument("--engine-n", type=int, default=32, help="particle number with --plant engine (default 32)")
    p.add_argument("--tau-c", type=float, help="desired closed-loop strain constant (default max(theta_e, tau/2))")
    p.add_argument("--derivative", action="store_true", help="design a PID instead of a PI")
    p.add_argument("--seed", type=int, default=1, help="seed of the surrogate noise (default 1)")
    p.add_argument("--plot", metavar="FILE.png", help="write step test, Bode plot and closed-loop responses")
    p.add_argument("--out", metavar="FILE.json", help="write the parameters, model and margins as JSON")
    p.set_defaults(func=cmd)
    return p


def cmd(args: argparse.Namespace, out: TextIO | None = None) -> int:
    def body() -> int:
        o = out or sys.stdout
        from .output import check_writable, json_safe

        for opt in ("plot", "out"):
            if getattr(args, opt, None):
                check_writable(getattr(args, opt), f"--{opt}")
        sp = None
        if args.surrogate_params:
            from controller.gain_scheduled import load_plant

            sp = load_plant(args.surrogate_params)
        scene = load_tune_scene(args.scene)
        if args.n is not None:
            if args.n < 1:
                raise CommandError("--n must be >= 1")
            scene = replace(scene, n=args.n)
        if args.tau_c is not None and not args.tau_c > 0:
            raise CommandError("--tau-c must be > 0")
        res = run_tune(scene, setpoint=args.setpoint, plant=args.plant, surrogate=sp, tau_c=args.tau_c,
                       derivative=args.derivative, seed=args.seed, engine_n=args.engine_n)
        print(format_report(res), file=o)
        if args.plot:
            plot(res, args.plot)
            print(f"plot written: {args.plot}", file=o)
        if args.out:
            with open(args.out, "w", encoding="utf-8") as fh:
                json.dump(json_safe(result_dict(res)), fh, indent=2, allow_nan=False)
            print(f"parameters written: {args.out}", file=o)
        return 0 if res.margins.stable else 1

    return run_command("tune", body)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="shearloop")
    register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["tune", *(argv if argv is not None else sys.argv[1:])])
    return args.func(args)


if __name__ == "__main__":
    raise SystemExit(main())
