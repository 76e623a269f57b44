"""`shimmy-jax sensitivity`, `tune-damper` and `calibrate`: gradients and optimisation."""

from __future__ import annotations

import sys

import numpy as np

from .. import _interrupts
from .._errors import ArgumentError
from ._common import (
    Output,
    add_model_options,
    add_out_options,
    finish_tuning,
    load_model_and_params,
    refuse_given,
    translate_errors,
)

__all__ = ["register"]


# ----- sensitivity ----------------------------------------------------------------------------------
def _cmd_sensitivity(args) -> int:
    from .._checks import parse_number
    from ..analysis._arguments import check_speed_range
    from ..analysis._critical import critical_speeds
    from ..analysis._sensitivity import critical_speed_sensitivities
    from ..simulation._gradients import amplitude_gradients
    from ..simulation._settings import AmplitudeSettings

    model, params = load_model_and_params(args)
    speed = parse_number("--speed-kmh", str(args.speed_kmh), "positive", "km/h") / 3.6
    v_min, v_max = check_speed_range(args.v_min, args.v_max, names=("--v-min", "--v-max"))
    settings = AmplitudeSettings(t_final=args.t_final, window=args.window,
                                 measure="smooth" if args.measure == "cycle" else args.measure)
    files = ["sensitivity.png", "sensitivity.json"]
    out = Output.open(args, files, command=args.command, optional=True)
    if args.measure == "cycle":
        amp, d_amp, run_s, compile_s = _cycle_sensitivity(model, params, speed)
        what = "limit-cycle amplitude (largest |psi| on the periodic orbit)"
        mode = "implicit differentiation of the shooting equations"
    else:
        g = amplitude_gradients(params, (speed,), model=model, settings=settings, mode=args.mode)
        if not g.ok:
            from ..simulation._solve import STATUS_MESSAGES

            raise ArgumentError("--speed-kmh", args.speed_kmh, "a speed whose run completes",
                                f"the solve failed: {STATUS_MESSAGES[int(g.status[0, 0])]}")
        amp = float(g.amplitude_rad[0, 0])
        d_amp = g.as_dict()
        run_s, compile_s = g.run_s, g.compile_s
        what = (f"{settings.measure} amplitude of psi over the last {settings.window:g} s of a "
                f"{settings.t_final:g} s run")
        mode = f"{args.mode} mode"
    report = critical_speeds(params, v_min, v_max, model=model).report()
    crit = report.critical_speeds_mps
    d_crit = critical_speed_sensitivities(params, crit, model=model) if crit else []
    keys = list(d_amp)
    values = {k: float(getattr(params, k)) for k in keys}
    amp_norm = np.array([d_amp[k] * values[k] / amp for k in keys])
    crit_norm = [np.array([d[k] * values[k] / v for k in keys]) for d, v in zip(d_crit, crit)]
    result = {"amplitude_rad": amp, "d_amplitude": d_amp, "critical_speeds_mps": crit, "d_critical_speeds": d_crit}
    if out.dir is not None:
        from ..plot._optimise import plot_sensitivity

        out.figure("sensitivity.png", plot_sensitivity(keys, amp_norm, crit_norm, crit, speed, amp))
        out.data("sensitivity.json", dict(result, speed_mps=speed, measure=args.measure, t_final_s=settings.t_final,
                                          window_s=settings.window, mode=mode))
    if args.json:
        out.emit(result)
        return 0
    inside = report.unstable_intervals_mps and any(lo <= speed <= hi for lo, hi in report.unstable_intervals_mps)
    where = ("inside an unstable band: a growing or saturated shimmy" if inside
             else "straight running is stable here: A is the decaying response to psi0")
    print(f"{what} at {speed:.6g} m/s ({speed * 3.6:.6g} km/h): A = {amp:.6g} rad ({where}); "
          f"gradient by {mode} in {run_s:.3g} s (compile {compile_s:.3g} s)")
    print(f"{'parameter':>10} {'value':>12} {'dlnA/dlnp':>11} " + " ".join(
        f"{'dlnVc/dlnp@' + format(v, '.4g'):>17}" for v in crit))
    for i in np.argsort(-np.abs(amp_norm)):
        k = keys[i]
        print(f"{k:>10} {values[k]:12.5g} {amp_norm[i]:11.4g} " + " ".join(f"{c[i]:17.4g}" for c in crit_norm))
    print(f"critical speeds in {v_min:g}-{v_max:g} m/s: " +
          (", ".join(f"{v:.6g} m/s ({v * 3.6:.5g} km/h)" for v in crit) or "none"))
    if out.dir is not None:
        print(f"wrote {out.dir}/")
    return 0


def _cycle_sensitivity(model, params, speed):
    """Limit-cycle amplitude at `speed` and its gradient w.r.t. every parameter (implicit)."""
    import time

    import jax

    from .._errors import ShimmyError
    from ..analysis._cycle_gradients import cycle_amplitude
    from ..analysis._shooting import find_cycle

    try:
        cyc = find_cycle(params, speed, model=model)
    except ShimmyError as exc:
        raise ArgumentError("--speed-kmh", speed * 3.6, "a speed with a shimmy limit cycle (--measure cycle)",
                            str(exc)) from None
    if not cyc.converged:
        raise ArgumentError("--speed-kmh", speed * 3.6, "a speed with a shimmy limit cycle (--measure cycle)",
                            "the cycle search did not converge")
    f = jax.jit(jax.value_and_grad(lambda p: cycle_amplitude(p, speed, (cyc.y0, cyc.period_s), model=model)))
    t0 = time.perf_counter()
    f.lower(params).compile()
    t1 = time.perf_counter()
    a, g = _interrupts.call(f, params)
    t2 = time.perf_counter()
    if not np.isfinite(float(a)):
        raise ArgumentError("--speed-kmh", speed * 3.6, "a speed with a shimmy limit cycle (--measure cycle)",
                            "Newton did not reconverge the cycle")
    return float(a), {k: float(getattr(g, k)) for k in params.keys()}, t2 - t1, t1 - t0


# ----- tune-damper ------------------------------------------------------------------------------------
def _parse_free(text: str) -> tuple[str, ...]:
    return tuple(s.strip() for s in text.split(",") if s.strip())


_TUNE_FLAGS = {"C_psi bounds": "--c-min/--c-max", "C_psi lower bound": "--c-min", "C_psi upper bound": "--c-max",
               "K_psi bounds": "--k-min/--k-max", "K_psi lower bound": "--k-min", "K_psi upper bound": "--k-max",
               "v_min": "--v-min", "v_max": "--v-max", "fz_range": "--fz-min/--fz-max", "fz_min": "--fz-min",
               "fz_max": "--fz-max", "margin": "--margin", "free": "--free", "iterations": "--iterations",
               "k_bounds": "--k-min/--k-max"}


def _cmd_tune_risk(args, model, params) -> int:
    from ..design.risk._tune import tune_damper_risk
    from ._risk import load_uncertain

    refuse_given(args, ("fz_min", "fz_max"), "not with --max-risk (make F_z uncertain instead of a load range)")
    refuse_given(args, ("free", "k_min", "k_max"), "not with --max-risk (only C_psi is tuned)")
    refuse_given(args, ("margin", "iterations"), "not with --max-risk (the design bounds the probability of "
                 "shimmy, --max-risk, by a Monte Carlo bisection)")
    from .._checks import parse_number

    max_risk = parse_number("--max-risk", args.max_risk, "open:0:1")
    dists = load_uncertain(args, model.Params)
    if args.samples < 1:
        raise ArgumentError("--samples", args.samples, "an integer >= 1")
    flags = {"v_min": "--v-min", "v_max": "--v-max", "c_bounds": "--c-min/--c-max", "samples": "--samples",
             "seed": "--seed", "max_risk": "--max-risk", "uncertain": "--uncertain", "load_rule": "--load-rule"}
    with translate_errors(flags):
        from ..analysis._arguments import check_speed_range

        check_speed_range(args.v_min, args.v_max)
        if not 0 < args.c_min < args.c_max:
            raise ArgumentError("c_bounds", (args.c_min, args.c_max), "0 < lower < upper (N m s/rad)")
    out = Output.open(args, ["tuning_risk.json", "tuned_params.toml"], command=args.command, optional=True)
    with translate_errors(flags):
        r = tune_damper_risk(
            params, dists, args.v_min, args.v_max, max_risk=max_risk, samples=args.samples, seed=args.seed,
            load_rule=args.load_rule, c_bounds=(args.c_min, args.c_max), criterion=args.risk_criterion, model=model,
        )
    data = r.to_json_dict()
    if out.dir is not None:
        out.data("tuning_risk.json", dict(data, message=r.message, criterion=args.risk_criterion,
                                          uncertain=[d.spec() for d in dists], surrogate_log=r.surrogate_log,
                                          evaluations=[list(e) for e in r.evaluations]))
        out.params(r.params, "tuned_params.toml")
    return finish_tuning(args, r, out, data, wrote_inline=True)


ROLLOUT_ONLY = ("amplitude", "decel", "accel", "v0_kmh", "v_end_kmh", "speed_profile", "t_final", "threshold",
                "runway", "profile", "realisations", "sigma_r", "alpha_r", "n_harmonics", "dt_save", "psi0", "rtol",
                "atol", "max_steps")
"""The options of `tune-damper --objective rollout` (the speed profile, runway and solver of its runs)."""
EIGEN_ONLY = ("v_min", "v_max", "margin", "iterations", "samples", "risk_criterion")
"""The options of the eigenvalue objective (and of --max-risk) that the rollout objective does not read."""


def _cmd_tune(args) -> int:
    from ..design._objective import abscissa_grid
    from ..design._optimise import check_tune_args, tune_damper

    if args.objective == "rollout":
        from ._rollout import cmd_tune_rollout

        if args.max_risk is not None or args.uncertain:
            flag, value = ("--max-risk", args.max_risk) if args.max_risk is not None else ("--uncertain",
                                                                                            args.uncertain[0])
            raise ArgumentError(flag, value, "only with --objective eigen (the risk design is on stability)")

        refuse_given(args, ("threshold",), "not with --objective rollout (the design bounds the peak |psi| by "
                     "--amplitude)")
        refuse_given(args, EIGEN_ONLY, "only with --objective eigen (the rollout design has no speed range, "
                     "margin, iterations or samples)")
        return cmd_tune_rollout(args)
    refuse_given(args, ROLLOUT_ONLY, "only with --objective rollout")
    if args.max_risk is None:
        refuse_given(args, ("seed",), "only with --objective rollout (the random runway's seed) or --max-risk "
                     "(the samples' seed)")
    if args.max_risk is None:
        refuse_given(args, ("samples", "risk_criterion"), "only with --max-risk P (design under uncertainty)")
    model, params = load_model_and_params(args)
    if args.max_risk is not None:
        return _cmd_tune_risk(args, model, params)
    if args.uncertain:
        raise ArgumentError("--uncertain", args.uncertain[0], "only with --max-risk P (design under uncertainty)")
    if (args.fz_min is None) != (args.fz_max is None):
        raise ArgumentError("--fz-min/--fz-max", (args.fz_min, args.fz_max), "both or neither (N)")
    fz = None if args.fz_min is None else (args.fz_min, args.fz_max)
    free = _parse_free(args.free)
    k_bounds = None if args.k_min is None and args.k_max is None else (args.k_min, args.k_max)
    if k_bounds is not None and "K_psi" not in free:
        raise ArgumentError("--k-min/--k-max", k_bounds, "only with --free C_psi,K_psi (K_psi is fixed otherwise)")
    with translate_errors(_TUNE_FLAGS):
        check_tune_args(model, params, args.v_min, args.v_max, fz_range=fz, margin=args.margin, free=free,
                        c_bounds=(args.c_min, args.c_max), k_bounds=k_bounds, iterations=args.iterations)
    files = ["tuning.png", "tuning_log.csv", "tuning.json", "tuned_params.toml"]
    out = Output.open(args, files, command=args.command, optional=True)
    with translate_errors(_TUNE_FLAGS):
        r = tune_damper(
            params, args.v_min, args.v_max, fz_range=fz, margin=args.margin, free=free,
            c_bounds=(args.c_min, args.c_max), k_bounds=k_bounds, iterations=args.iterations, model=model,
        )
    if out.dir is not None:
        from ..plot._optimise import plot_tuning

        loads = np.array([float(params.F_z)]) if fz is None else np.linspace(fz[0], fz[1], 5 if fz[1] > fz[0] else 1)
        speeds = np.linspace(args.v_min, args.v_max, 300)
        before = abscissa_grid(model, params, speeds, loads)
        after = abscissa_grid(model, r.params, speeds, loads)
        out.figure("tuning.png", plot_tuning(r, speeds, before, after, loads))
        out.csv("tuning_log.csv", ["iteration", "objective [-]", "soft max real part [1/s]", "C_psi [N m s/rad]",
                                   "K_psi [N m/rad]", "skipped"],
                ([e["iteration"], repr(float(e["objective"])), repr(float(e["soft_max_real_part"])),
                  repr(float(e["C_psi"])), repr(float(e["K_psi"])), int(e["skipped"])] for e in r.log))
        meta = r.to_json_dict()
        meta.update(message=r.message, worst_speed_mps=r.worst_speed_mps, worst_load_n=r.worst_load_n,
                    margin=r.margin, bisection=[list(b) for b in r.bisection])
        out.data("tuning.json", meta)
        out.params(r.params, "tuned_params.toml")
    return finish_tuning(args, r, out, r.to_json_dict())


# ----- calibrate ------------------------------------------------------------------------------------
def _cmd_calibrate(args) -> int:
    from importlib import resources

    from ..analysis._arguments import check_speed_range
    from ..design._calibrate import _check_reachable, calibrate
    from ..design._targets import load_targets

    model, params = load_model_and_params(args)
    targets = args.targets or str(resources.files("shimmy_jax").joinpath("presets", "paper_targets.toml"))
    with translate_errors({"targets_file": "--targets"}):
        cases, free = load_targets(targets, model=model)
    if args.max_steps < 1:
        raise ArgumentError("--max-steps", args.max_steps, "an integer >= 1 (least-squares steps per restart)")
    check_speed_range(args.v_min, args.v_max, names=("--v-min", "--v-max"))
    with translate_errors({"targets": "--targets"}):
        _check_reachable(model, cases, free, args.v_min, args.v_max)  # before any file or scan
    files = ["calibration.json", "calibrated_params.toml"]
    out = Output.open(args, files, command=args.command, optional=True)
    r = calibrate(
        params, cases, free, fit_amplitudes=not args.no_amplitudes, v_min=args.v_min, v_max=args.v_max,
        max_steps=args.max_steps, model=model,
    )
    if out.dir is not None:
        out.data("calibration.json", r.to_json_dict())
        out.params(r.params, "calibrated_params.toml")
    if args.json:
        out.emit(r.to_json_dict())
    else:
        print(f"calibration of {', '.join(free)} against {targets}:")
        print(r.table())
        if out.dir is not None:
            print(f"wrote {out.dir}/")
    if not r.converged:
        print("shimmy-jax calibrate: the least-squares solver did not converge (see the message)", file=sys.stderr)
        return 1
    return 0


def register(sub) -> None:
    p = sub.add_parser(
        "sensitivity", help="normalised sensitivities of the shimmy amplitude and of the critical speeds",
        description="Differentiate the shimmy amplitude of one run (through the Diffrax solve) and every critical "
        "speed (implicit differentiation of the Hopf condition) with respect to every parameter. The table shows "
        "the normalised sensitivities d ln A / d ln p and d ln V_c / d ln p sorted by |d ln A / d ln p|; --json "
        "prints the raw derivatives in SI units; --out writes a bar chart and the JSON.",
    )
    add_model_options(p)
    p.add_argument("--speed-kmh", type=float, default=100.0, help="speed of the amplitude, km/h (default: 100)")
    p.add_argument("--t-final", type=float, default=3.0, help="run length, s (default: 3)")
    p.add_argument("--window", type=float, default=1.0, help="final window of the amplitude, s (default: 1)")
    p.add_argument("--measure", default="smooth", choices=("smooth", "steady", "cycle"),
                   help="amplitude: smooth = sqrt(2) RMS over the window (default), steady = peak |psi| over "
                   "the window, cycle = limit-cycle amplitude (run-length free; inside an unstable band only)")
    p.add_argument("--mode", default="reverse", choices=("reverse", "forward"),
                   help="reverse (checkpointed adjoint, default: cheaper for all parameters) or forward mode")
    p.add_argument("--v-min", type=float, default=0.5, help="lowest speed of the critical-speed search, m/s (0.5)")
    p.add_argument("--v-max", type=float, default=90.0, help="highest speed of the critical-speed search, m/s (90)")
    p.add_argument("--json", action="store_true", help="print one JSON object and nothing else")
    add_out_options(p, None)
    p.set_defaults(func=_cmd_sensitivity)

    p = sub.add_parser(
        "tune-damper", help="smallest torsional damping C_psi free of shimmy over a speed and load range",
        description="Find the smallest C_psi (optionally with K_psi within --k-min/--k-max) for which the largest "
        "real part of the straight-running eigenvalues is <= -margin at every speed in [--v-min, --v-max] (m/s) "
        "and every load F_z in [--fz-min, --fz-max] (N; without them F_z stays as the parameters give it). "
        "An optax (Adam) phase on a soft maximum of the eigenvalues' real parts with a penalty is followed by a "
        "bisection on C_psi checked on a fine speed grid, so the answer is verified stable. Exit status 1 when "
        "no design inside the bounds is stable.",
    )
    add_model_options(p)
    p.add_argument("--v-min", type=float, default=1.0, help="lowest speed, m/s (default: 1)")
    p.add_argument("--v-max", type=float, default=80.0, help="highest speed, m/s (default: 80)")
    p.add_argument("--fz-min", type=float, default=None, help="lowest static load F_z, N (default: as given)")
    p.add_argument("--fz-max", type=float, default=None, help="highest static load F_z, N (default: as given)")
    p.add_argument("--margin", type=float, default=0.0, help="required margin, 1/s: max Re lambda <= -margin (0)")
    p.add_argument("--free", default="C_psi", help="parameters to vary: C_psi (default) or C_psi,K_psi")
    p.add_argument("--c-min", type=float, default=0.1, help="lower bound of C_psi, N m s/rad (default: 0.1)")
    p.add_argument("--c-max", type=float, default=2000.0, help="upper bound of C_psi, N m s/rad (default: 2000)")
    p.add_argument("--k-min", type=float, default=None, help="lower bound of K_psi, N m/rad (needed with K_psi free)")
    p.add_argument("--k-max", type=float, default=None, help="upper bound of K_psi, N m/rad (needed with K_psi free)")
    p.add_argument("--iterations", type=int, default=200, help="optax iterations (default: 200)")
    p.add_argument("--objective", default="eigen", choices=("eigen", "rollout"),
                   help="eigen (default): straight-running stability over --v-min..--v-max; rollout: keep the peak "
                        "|psi| of the rollout given by the speed-profile options at or below --amplitude")
    p.add_argument("--amplitude", default=None, help="--objective rollout: the bound on the peak |psi| in rad")
    from ._rollout import add_profile_options

    add_profile_options(p, seed_help="PRNG seed of the random runway with --objective rollout, of the Monte Carlo "
                                     "samples with --max-risk (default: 0)")
    r = p.add_argument_group("design under uncertainty (with --max-risk)")
    from ._risk import add_uncertain_option

    add_uncertain_option(r)
    r.add_argument("--max-risk", default=None, metavar="P",
                   help="find the smallest nominal C_psi whose probability of shimmy (an unstable straight run at "
                        "some speed in [--v-min, --v-max]) under the --uncertain distributions is below P: a smooth "
                        "surrogate (sigmoid of a soft maximum of max Re lambda) for the gradient, then an exact "
                        "Monte Carlo bisection; an uncertain C_psi is a tolerance scaled with the nominal")
    r.add_argument("--samples", type=int, default=10000, help="samples of the exact Monte Carlo check (10000)")
    r.add_argument("--risk-criterion", default="upper", choices=("upper", "estimate"),
                   help="upper (default): the 95 %% Wilson interval lies below P; estimate: the estimate does")
    p.add_argument("--json", action="store_true", help="print one JSON object and nothing else")
    add_out_options(p, None)
    p.set_defaults(func=_cmd_tune)

    p = sub.add_parser(
        "calibrate", help="fit parameters to target critical speeds and amplitudes (least squares)",
        description="Fit the parameters listed in the targets file's [free] table (with their bounds) to its "
        "cases' target critical speeds and limit-cycle amplitudes by Levenberg-Marquardt (optimistix) with "
        "exact derivatives, starting from the parameters given by --preset/--params/--set. Prints the fitted "
        "values and the residual of every target, checked by a full critical-speed scan and a fresh limit-cycle "
        "search. Default targets: the paper's bands and amplitudes (shimmy_jax/presets/paper_targets.toml).",
    )
    add_model_options(p)
    p.add_argument("--targets", metavar="FILE", default=None,
                   help="TOML or JSON target file (default: the paper's, shipped with the package)")
    p.add_argument("--no-amplitudes", action="store_true",
                   help="fit the critical speeds only (amplitudes are still reported)")
    p.add_argument("--v-min", type=float, default=0.5, help="lowest speed of the scans, m/s (default: 0.5)")
    p.add_argument("--v-max", type=float, default=90.0, help="highest speed of the scans, m/s (default: 90)")
    p.add_argument("--max-steps", type=int, default=60, help="least-squares steps per restart (default: 60)")
    p.add_argument("--json", action="store_true", help="print one JSON object and nothing else")
    add_out_options(p, None)
    p.set_defaults(func=_cmd_calibrate)
