"""`shimmy-jax rollout`: a landing rollout or take-off run at changing speed."""

from __future__ import annotations

import sys

from .._checks import check_psi0, parse_number
from .._errors import ArgumentError
from ._common import (
    Output,
    add_devices_option,
    add_model_options,
    add_out_options,
    finish_tuning,
    load_model_and_params,
    one_cpu_device,
    store_refusal,
)

__all__ = ["register", "add_profile_options", "profile_from_args", "FLAGS"]

FILES = ["rollout.csv", "rollout.png", "rollout.json", "params.toml"]
CHUNK_DIR = "chunks"
KEEP_ALL_UP_TO = 64
"""The command line keeps every run's history up to this many runs, and one per deceleration above it."""

FLAGS = {"v0": "--v0-kmh", "v_end": "--v-end-kmh", "decel": "--decel", "accel": "--accel",
         "t_final": "--t-final", "dt_save": "--dt-save", "psi0": "--psi0", "threshold": "--threshold",
         "rtol": "--rtol", "atol": "--atol", "max_steps": "--max-steps", "realisations": "--realisations",
         "seed": "--seed", "speed profile": "--speed-profile", "profile": "--speed-profile",
         "times": "--speed-profile", "speeds": "--speed-profile", "runway": "--profile", "keep": "--keep",
         "chunk_size": "--chunk-size", "devices": "--devices"}
KMH = {"v0", "v_end"}


def add_profile_options(p, t_final_default=None, seed_help="PRNG seed of the random runway (default: 0)") -> None:
    """The speed-profile, runway and solver options of a rollout (shared with `tune-damper --objective rollout`)."""
    g = p.add_argument_group("speed profile")
    g.add_argument("--v0-kmh", default=None, help="initial speed in km/h (default: 200 with --decel, 0 with --accel)")
    g.add_argument("--decel", default=None, metavar="A[,A2,...]",
                   help="deceleration(s) in m/s^2 (> 0 slows down, 0 keeps the speed); one run per value "
                        "(default: 2 when neither --accel nor --speed-profile is given)")
    g.add_argument("--accel", default=None, metavar="A[,A2,...]",
                   help="acceleration(s) of a take-off run in m/s^2 (> 0)")
    g.add_argument("--v-end-kmh", default=None,
                   help="end speed in km/h (default: 0 for a rollout; required for a take-off run)")
    g.add_argument("--speed-profile", metavar="CSV", default=None,
                   help="tabulated V(t): CSV of t (s, from 0, increasing), V (m/s, >= 0); C1 cubic Hermite in t")
    g.add_argument("--t-final", default=t_final_default,
                   help="length of the run in s (default: until the end speed is reached; the table's last time)")
    g.add_argument("--threshold", default="0.01", help="shimmy threshold on |psi| in rad (default: 0.01)")
    r = p.add_argument_group("runway")
    r.add_argument("--runway", default="flat", choices=("flat", "rough", "measured"),
                   help="flat; rough (random, the paper's PSD); measured (--profile CSV). Default: flat")
    r.add_argument("--profile", metavar="CSV", help="measured runway: CSV of distance (m), height (m)")
    r.add_argument("--realisations", type=int, default=None,
                   help="random runway profiles per deceleration (default: 4 for rough, 1 otherwise)")
    r.add_argument("--seed", type=int, default=0, help=seed_help)
    r.add_argument("--sigma-r", default="0.032", help="RMS roughness height in m (default: 0.032, 'very poor')")
    r.add_argument("--alpha-r", default="0.127", help="roughness index in rad/m (default: 0.127)")
    r.add_argument("--n-harmonics", type=int, default=128, help="harmonics of the random profile (default: 128)")
    s = p.add_argument_group("solver")
    s.add_argument("--dt-save", default="0.001", help="spacing of the saved history in s (default: 0.001)")
    s.add_argument("--psi0", default="0.001", help="initial torsion angle offset in rad (default: 0.001)")
    s.add_argument("--rtol", default="1e-6", help="relative tolerance (default: 1e-6)")
    s.add_argument("--atol", default="1e-9", help="absolute tolerance (default: 1e-9)")
    s.add_argument("--max-steps", type=int, default=None, help="solver step limit per run (default: 20000 per second)")


def _numbers(flag: str, text: str, kind: str) -> list[float]:
    parts = [t.strip() for t in str(text).split(",")]
    if not parts or any(not t for t in parts):
        raise ArgumentError(flag, text, "comma-separated numbers (m/s^2), e.g. 1,2,4")
    return [parse_number(flag, t, kind, "m/s^2") for t in parts]


def profile_from_args(args):
    """The `SpeedProfile` named by the options (checked; errors name the options)."""
    from ..simulation._speed import TabulatedSpeed, linear_speed

    if args.speed_profile is not None:
        for flag, value in (("--decel", args.decel), ("--accel", args.accel), ("--v0-kmh", args.v0_kmh),
                            ("--v-end-kmh", args.v_end_kmh)):
            if value is not None:
                raise ArgumentError(flag, value, "not with --speed-profile (the table gives the whole V(t))")
        with translate():
            return TabulatedSpeed.from_csv(args.speed_profile)
    if args.decel is not None and args.accel is not None:
        raise ArgumentError("--accel", args.accel, "not with --decel (a run either slows down or speeds up)")
    take_off = args.accel is not None
    v0 = parse_number("--v0-kmh", args.v0_kmh if args.v0_kmh is not None else ("0" if take_off else "200"),
                      "nonnegative", "km/h")
    v_end = None if args.v_end_kmh is None else parse_number("--v-end-kmh", args.v_end_kmh, "nonnegative", "km/h")
    with translate():
        if take_off:
            if v_end is None:
                raise ArgumentError("--v-end-kmh", None, f"an end speed above --v0-kmh = {v0:g} km/h for a take-off "
                                    "run (--accel)")
            return linear_speed(v0 / 3.6, accel=_numbers("--accel", args.accel, "positive"), v_end=v_end / 3.6)
        decel = _numbers("--decel", args.decel if args.decel is not None else "2", "nonnegative")
        return linear_speed(v0 / 3.6, decel=decel, v_end=0.0 if v_end is None else v_end / 3.6)


class translate:
    """Re-raises library errors naming rollout arguments with the command-line options (speeds in km/h)."""

    def __enter__(self):
        return self

    def __exit__(self, kind, exc, tb):
        if not isinstance(exc, ArgumentError) or exc.key not in FLAGS:
            return False
        value, accepted = exc.value, exc.accepted
        if exc.key in KMH:
            if isinstance(value, (int, float)):
                value = value * 3.6
            accepted = accepted.replace("m/s", "m/s; the option is in km/h = 3.6 x m/s")
        reason = exc.reason.replace("histories: keep)", "histories: --keep)") if exc.reason else exc.reason
        raise ArgumentError(FLAGS[exc.key], value, accepted, reason) from None


def rollout_kwargs(args, model):
    """The runway and solver arguments of `rollout` from the options (checked)."""
    from ._sweep import _runway

    if args.realisations is not None and args.realisations < 1:
        raise ArgumentError("--realisations", args.realisations, "an integer >= 1")
    if args.n_harmonics < 1:
        raise ArgumentError("--n-harmonics", args.n_harmonics, "an integer >= 1")
    runway = _runway(args)
    realisations = args.realisations if args.realisations is not None else (4 if args.runway == "rough" else 1)
    t_final = None if args.t_final is None else parse_number("--t-final", args.t_final, "positive", "s")
    return dict(model=model, runway=runway, realisations=realisations, seed=args.seed, t_final=t_final,
                dt_save=parse_number("--dt-save", args.dt_save, "positive", "s"),
                psi0=float(check_psi0(parse_number("--psi0", args.psi0, "real", "rad"), "--psi0")),
                threshold=parse_number("--threshold", args.threshold, "positive", "rad"),
                rtol=parse_number("--rtol", args.rtol, "positive"), atol=parse_number("--atol", args.atol, "positive"),
                max_steps=args.max_steps)


def register(sub) -> None:
    p = sub.add_parser(
        "rollout", help="a landing rollout or take-off run at changing speed",
        description="Run the gear along a speed profile: a landing rollout (--decel, from --v0-kmh down to "
        "--v-end-kmh), a take-off run (--accel) or a tabulated V(t) (--speed-profile), on a flat, rough or measured "
        "runway read at the distance run. Writes rollout.csv (t, V, x and psi of every kept run: --keep), rollout.png "
        "(psi against "
        "time, the speed on a second axis, the frozen-speed unstable band shaded), rollout.json and params.toml to "
        "DIR. Onset and decay are the first and last time |psi - psi_eq| exceeds --threshold (psi_eq = 0 for the "
        "shipped models).")
    add_model_options(p)
    add_profile_options(p)
    add_out_options(p, "results/rollout")
    p.add_argument("--json", action="store_true",
                   help="print {runs, band_mps} as one JSON object (nothing else on stdout)")
    b = p.add_argument_group("batch")
    b.add_argument("--keep", default=None, choices=("all", "first", "none"),
                   help="the runs whose time histories go to rollout.csv and the figure: all, first (the first "
                        f"realisation of each deceleration) or none (default: all up to {KEEP_ALL_UP_TO} runs, else "
                        "first); the measures of every run are always kept")
    b.add_argument("--chunk-size", type=int, default=None,
                   help="runs solved together (default: up to 256, fewer for long histories); finished chunks are "
                        f"kept in DIR/{CHUNK_DIR}, so an interrupted run resumes when run again")
    add_devices_option(b, "devices to share each chunk's runs among: on CPU, N CPU devices (default: 1, since one "
                          "device already uses every core); on a GPU machine, the first N GPUs (default: all)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    p.set_defaults(func=_cmd_rollout)


def _cmd_rollout(args) -> int:
    import numpy as np

    from ..analysis._frozen_band import frozen_band
    from ..plot._rollout import plot_rollout
    from ..simulation.rollout._rollout import check_rollout_args, rollout

    model, params = load_model_and_params(args)
    profile = profile_from_args(args)
    kw = rollout_kwargs(args, model)
    n_runs = profile.n_profiles * kw["realisations"]
    keep = args.keep or ("all" if n_runs <= KEEP_ALL_UP_TO else "first")
    if args.chunk_size is not None and args.chunk_size < 1:
        raise ArgumentError("--chunk-size", args.chunk_size, "an integer >= 1 (runs solved together)")
    devices = one_cpu_device(args)
    with translate():
        checked = check_rollout_args(params, profile, keep=keep, chunk_size=args.chunk_size, **kw)  # before any file
    out = Output.open(args, FILES, command="rollout")
    if not args.no_progress:
        print(f"shimmy-jax rollout: {n_runs} run(s) of {checked['t_final']:.4g} s in chunks of "
              f"{min(checked['chunk_size'], n_runs)} ...", file=sys.stderr, flush=True)
    try:
        with translate():
            result = rollout(params, profile, keep=keep, chunk_size=args.chunk_size, out_dir=out.path(CHUNK_DIR),
                             overwrite=args.force, progress=not args.no_progress, devices=devices, **kw)
    except ArgumentError as exc:
        if exc.key == "out_dir":
            raise store_refusal(exc, args) from None
        raise
    # The whole band (its Hopf edges), not only the part the run passes through.
    band = frozen_band(
        params, 0.5, min(model.max_speed, max(90.0, 1.2 * float(np.nanmax(result.speed_mps)))), model=model,
    )
    with out.file("rollout.csv") as tmp:
        result.to_csv(tmp)
    out.figure("rollout.png", plot_rollout(result, band))
    out.params(params)
    data = {"runs": result.runs(), "band_mps": band}
    runs_full = []
    for run, idx in zip(result.runs(), np.ndindex(result.status.shape)):
        runs_full.append(dict(run, realisation=idx[1], above_threshold_at_end=bool(result.above_at_end[idx]),
                              t_end_s=float(result.t_end_s[idx]), steps=int(result.num_steps[idx])))
    out.data("rollout.json", {"runs": runs_full, "band_mps": band, "settings": result.settings,
                              "kept_histories": [list(k) for k in result.kept],
                              "timing": {"compile_s": result.compile_s, "run_s": result.run_s,
                                         "chunks_computed": result.chunks_computed,
                                         "chunks_reused": result.chunks_reused}})
    if args.json:
        out.emit(data)
    else:
        print(result.summary())
        print("frozen-speed unstable band: " + (", ".join(f"{lo:.4g}-{hi:.4g} m/s ({lo * 3.6:.4g}-{hi * 3.6:.4g} km/h)"
                                                          for lo, hi in band) or "none") + out.wrote())
    if not result.ok:
        bad = int(np.sum(result.status != 0))
        print(f"shimmy-jax rollout: {'error' if bad == result.status.size else 'warning'}: {bad} of "
              f"{result.status.size} runs failed (status per run in {out / 'rollout.json'})", file=sys.stderr)
        if bad == result.status.size:
            return 1
    return 0


def cmd_tune_rollout(args) -> int:
    """`tune-damper --objective rollout`: the smallest C_psi keeping the rollout's peak |psi| <= --amplitude."""
    from ..design._rollout_tuning import tune_damper_rollout

    if args.free.strip() != "C_psi":
        raise ArgumentError("--free", args.free, "C_psi with --objective rollout")
    for flag, value in (("--fz-min", args.fz_min), ("--fz-max", args.fz_max), ("--k-min", args.k_min),
                        ("--k-max", args.k_max)):
        if value is not None:
            raise ArgumentError(flag, value, "not with --objective rollout (only C_psi varies)")
    if args.amplitude is None:
        raise ArgumentError("--amplitude", None, "a bound on the peak |psi| in rad with --objective rollout")
    amplitude = parse_number("--amplitude", args.amplitude, "positive", "rad")
    model, params = load_model_and_params(args)
    profile = profile_from_args(args)
    kw = rollout_kwargs(args, model)
    kw.pop("threshold")
    kw.pop("model")
    flags = dict(FLAGS, amplitude="--amplitude", c_bounds="--c-min/--c-max")
    try:
        files = ["tuning_rollout.json", "tuned_params.toml"]
        with translate():
            from ..simulation.rollout._rollout import check_rollout_args

            check_rollout_args(params, profile, model=model, **kw)
        if not (0 < args.c_min < args.c_max):
            raise ArgumentError("--c-min/--c-max", (args.c_min, args.c_max), "0 < --c-min < --c-max (N m s/rad)")
        psi0 = abs(kw["psi0"])
        if amplitude <= psi0:
            raise ArgumentError("--amplitude", amplitude, f"an amplitude > |--psi0| = {psi0:g} rad")
        out = Output.open(args, files, command=args.command, optional=True)
        with translate():
            r = tune_damper_rollout(params, profile, amplitude, model=model, c_bounds=(args.c_min, args.c_max), **kw)
    except ArgumentError as exc:
        if exc.key in flags and exc.key not in FLAGS:
            raise ArgumentError(flags[exc.key], exc.value, exc.accepted, exc.reason) from None
        raise
    data = r.to_json_dict()
    if out.dir is not None:
        out.data("tuning_rollout.json", dict(data, message=r.message, bracket=list(r.bracket), log=r.log))
        out.params(r.params, "tuned_params.toml")
    return finish_tuning(args, r, out, data)
