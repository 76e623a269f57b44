"""`shimmy-jax sweep`: steady shimmy amplitude over a range of speeds and runway realisations."""

from __future__ import annotations

import sys

from .._checks import check_psi0, parse_number
from .._errors import ArgumentError
from ._common import (
    Output,
    add_devices_option,
    add_model_options,
    add_out_options,
    load_model_and_params,
    refuse_given,
    store_refusal,
    sweep_devices,
)

__all__ = ["register"]

FILES = ["amplitudes.csv", "sweep.json", "amplitude_vs_speed.png", "params.toml"]
CHUNK_DIR = "chunks"


def register(sub) -> None:
    p = sub.add_parser(
        "sweep", help="steady shimmy amplitude against speed (batched, resumable)",
        description="Run the gear at n-v speeds from v-min to v-max (m/s) on a flat, rough (random, "
        "--realisations profiles from --seed) or measured runway, and write amplitudes.csv (one row per "
        "speed and realisation), sweep.json (amplitudes [speed][realisation], status, timing, settings), "
        "amplitude_vs_speed.png (mean and spread over realisations) and params.toml to DIR. Finished "
        "chunks are kept in DIR/chunks: rerunning the same command after an interruption resumes there.")
    add_model_options(p)
    g = p.add_argument_group("speeds and runway")
    g.add_argument("--v-min", default="0.5", help="lowest speed in m/s (default: 0.5)")
    g.add_argument("--v-max", default="80", help="highest speed in m/s (default: 80)")
    g.add_argument("--n-v", type=int, default=1000, help="number of speeds, evenly spaced (default: 1000)")
    g.add_argument("--runway", default="flat", choices=("flat", "rough", "measured"),
                   help="flat; rough (random, the paper's PSD); measured (--profile CSV). Default: flat")
    g.add_argument("--profile", metavar="CSV", help="measured runway: CSV of distance (m), height (m)")
    g.add_argument("--realisations", type=int, default=None,
                   help="random runway profiles per speed (default: 16 for rough, 1 otherwise)")
    g.add_argument("--seed", type=int, default=0, help="PRNG seed of the random runway (default: 0)")
    g.add_argument("--sigma-r", default="0.032", help="RMS roughness height in m (default: 0.032, 'very poor')")
    g.add_argument("--alpha-r", default="0.127", help="roughness index in rad/m (default: 0.127)")
    g.add_argument("--n-harmonics", type=int, default=128, help="harmonics of the random profile (default: 128)")
    s = p.add_argument_group("solver")
    s.add_argument("--t-final", default="3", help="length of each run in s (default: 3)")
    s.add_argument("--window", default="1", help="final window for the amplitude in s (default: 1)")
    s.add_argument("--psi0", default="0.001",
                   help="initial torsion angle offset in rad (default: 0.001); a comma list (e.g. 0.001,0.005,0.02) "
                        "runs every speed from each in one batched call (a disturbance axis: amplitudes.csv gains "
                        "a psi0 column, sweep.json psi0_rad, dims and threshold_psi0_rad)")
    s.add_argument("--threshold-amplitude", default=None, metavar="RAD",
                   help="with several --psi0: the steady amplitude in rad above which a run counts as shimmying, "
                        "for threshold_psi0_rad (the smallest |psi0| that shimmies; default: 10 %% of the largest "
                        "|psi0|)")
    s.add_argument("--rtol", default="1e-6", help="relative tolerance (default: 1e-6)")
    s.add_argument("--atol", default="1e-9", help="absolute tolerance (default: 1e-9)")
    s.add_argument("--strategy", default=None, choices=("fused", "lockstep", "vmap"),
                   help="batching: every run its own Dopri5 steps, blocks of runs in one fused loop (fused, default); "
                        "a shared step per block of runs (lockstep); diffrax solves under jax.vmap (vmap)")
    add_devices_option(s)
    s.add_argument("--chunk-size", type=int, default=None,
                   help="lanes per chunk, the unit written to disk and resumed (default: one lock-step block of "
                        "at most 256 lanes on CPU); it never changes the results")
    add_out_options(p, "results/sweep")
    p.add_argument("--json", action="store_true", help="print the result as one JSON object (nothing else on stdout)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    p.set_defaults(func=_cmd_sweep)


ROUGH_ONLY = ("sigma_r", "alpha_r", "n_harmonics")
"""The options of the random runway: refused on a flat or measured one (with the seed of its profiles)."""


def _runway(args, seed: str | None = "seed"):
    """The runway of the options; the options of the random runway (and `seed`, its PRNG seed) only with rough."""
    from .._checks import check_csv_columns
    from ..models._runway import FlatRunway, MeasuredRunway, RoughRunway

    if args.profile and args.runway != "measured":
        raise ArgumentError("--profile", args.profile, "only with --runway measured")
    if args.runway != "rough":
        refuse_given(args, ROUGH_ONLY + ((seed,) if seed else ()),
                     f"only with --runway rough (the random runway; this run is on a {args.runway} one)")
    if args.runway == "flat":
        return FlatRunway()
    if args.runway == "measured":
        if not args.profile:
            raise ArgumentError("--profile", None, "a CSV file of distance,height with --runway measured")
        try:
            check_csv_columns(args.profile, "runway profile", "distance,height")
            return MeasuredRunway.from_csv(args.profile)
        except ArgumentError as exc:  # the file and the row, as --profile
            value = exc.value if str(args.profile) in str(exc.value) else f"{args.profile}: {exc.key} {exc.value!r}"
            raise ArgumentError("--profile", value, exc.accepted, exc.reason) from None
    return RoughRunway(sigma_r=parse_number("--sigma-r", args.sigma_r, "positive", "m"),
                       alpha_r=parse_number("--alpha-r", args.alpha_r, "positive", "rad/m"),
                       n_harmonics=args.n_harmonics)


DT_SAMPLE = 5e-4
"""The sweep's sample spacing in the amplitude window, s (the library default of `dt_sample`)."""


def _check_window(t_final: float, window: float) -> None:
    """--window against --t-final and the sample spacing, named as options (before any solve)."""
    from ..simulation._metrics import window_grid

    try:
        window_grid(t_final, window, DT_SAMPLE)
    except ArgumentError as exc:
        if exc.key == "dt_sample":
            raise ArgumentError("--window", window, f"a window >= {2 * DT_SAMPLE:g} s (two samples of "
                                f"{DT_SAMPLE:g} s) and <= --t-final = {t_final:g} s") from None
        raise ArgumentError({"t_final": "--t-final", "window": "--window"}.get(exc.key, exc.key), exc.value,
                            exc.accepted.replace("t_final", "--t-final"), exc.reason) from None


def _psi0_list(text: str):
    """--psi0: one value (a float) or a comma list of several (a NumPy array), rad."""
    import numpy as np

    parts = [t.strip() for t in str(text).split(",")]
    if len(parts) > 1 and any(not t for t in parts):
        raise ArgumentError("--psi0", text, "a number or a comma list of numbers in rad, e.g. 0.001,0.01")
    values = [float(check_psi0(parse_number("--psi0", t, "real", "rad"), "--psi0")) for t in parts]
    return values[0] if len(values) == 1 else np.asarray(values)


def _check_sizes(args, realisations: int, n_psi0: int = 1) -> None:
    """Up-front memory estimates of the speeds x realisations results and of a rough runway."""
    from ._common import check_memory

    lanes = float(args.n_v) * realisations * n_psi0
    # Per run: amplitudes, status, times, steps in memory and in the chunk files, and a CSV row (~200 B).
    check_memory("--n-v" if args.n_v >= realisations else "--realisations",
                 args.n_v if args.n_v >= realisations else realisations, lanes * 400.0,
                 f"{lanes:.4g} runs ({args.n_v} speeds x {realisations} realisations)")
    if args.runway == "rough":
        chunk = args.chunk_size or 256
        # Every realisation's harmonics (3 arrays), and per lane of a chunk the terms of one evaluation (x4).
        need = 8.0 * args.n_harmonics * (3 * realisations + 4 * min(chunk, lanes))
        big = "--n-harmonics" if args.n_harmonics >= realisations else "--realisations"
        check_memory(big, args.n_harmonics if big == "--n-harmonics" else realisations, need,
                     f"a rough runway of {args.n_harmonics} harmonics x {realisations} realisations "
                     f"(chunks of {min(chunk, int(lanes))} runs)")


def _cmd_sweep(args) -> int:
    import numpy as np

    # Imported before any work (not where the figure is drawn): a plotting install that fails to import
    # fails at once, not after a long sweep.
    from ..plot._sweep import plot_amplitude_vs_speed

    model, params = load_model_and_params(args)
    v_min, v_max = _speed_range(args, model)
    if args.realisations is not None and args.realisations < 1:
        raise ArgumentError("--realisations", args.realisations, "an integer >= 1")
    if args.n_harmonics < 1:
        raise ArgumentError("--n-harmonics", args.n_harmonics, "an integer >= 1")
    realisations = args.realisations if args.realisations is not None else (16 if args.runway == "rough" else 1)
    psi0 = _psi0_list(args.psi0)
    several = not isinstance(psi0, float)
    if several and args.strategy not in (None, "fused"):
        raise ArgumentError("--psi0", args.psi0, f"a single value with --strategy {args.strategy} (several "
                            "disturbances need the fused strategy)")
    _check_sizes(args, realisations, len(psi0) if several else 1)
    level = _threshold_level(args, psi0, several)
    runway = _runway(args)
    t_final = parse_number("--t-final", args.t_final, "positive", "s")
    window = parse_number("--window", args.window, "positive", "s")
    _check_window(t_final, window)
    rtol = parse_number("--rtol", args.rtol, "positive")
    atol = parse_number("--atol", args.atol, "positive")
    devices = sweep_devices(args)
    out = Output.open(args, FILES, command="sweep")
    chunks = out.path(CHUNK_DIR)  # --force starts over there, once the sweep holds the directory's lock

    speeds = np.linspace(v_min, v_max, args.n_v)
    result = _run_sweep(args, model, params, speeds, runway, realisations, t_final, window, psi0, rtol, atol, chunks,
                        devices)
    data = _write_results(out, result, params, several, level, plot_amplitude_vs_speed=plot_amplitude_vs_speed)
    if args.json:
        out.emit(data)
    else:
        print(result.summary() + out.wrote())
    return _report_failures(result, out)


def _speed_range(args, model) -> tuple[float, float]:
    """--v-min and --v-max, m/s, checked against each other, the model's speed range and --n-v."""
    v_min = parse_number("--v-min", args.v_min, "nonnegative", "m/s")
    v_max = parse_number("--v-max", args.v_max, "nonnegative", "m/s")
    if v_max < v_min:
        raise ArgumentError("--v-max", v_max, f"a speed >= --v-min = {v_min} m/s")
    model.check_speed(v_min, "--v-min")  # the model's own speed range (somieski, thota7: V > 0)
    model.check_speed(v_max, "--v-max")
    if args.n_v < 1 or (args.n_v > 1 and v_max == v_min) or (args.n_v == 1 and v_max != v_min):
        raise ArgumentError("--n-v", args.n_v, "an integer >= 2 (1 when --v-min equals --v-max)")
    return v_min, v_max


def _threshold_level(args, psi0, several: bool) -> float | None:
    """With several --psi0: the amplitude (rad) above which a run shimmies (--threshold-amplitude); else None."""
    import numpy as np

    if args.threshold_amplitude is not None and not several:
        raise ArgumentError("--threshold-amplitude", args.threshold_amplitude, "only with several --psi0 values")
    level = None
    if several:
        level = (0.1 * float(np.max(np.abs(psi0))) if args.threshold_amplitude is None else
                 parse_number("--threshold-amplitude", args.threshold_amplitude, "positive", "rad"))
        if level <= 0:
            raise ArgumentError("--psi0", args.psi0, "values not all 0 (or give --threshold-amplitude)")
    return level


def _run_sweep(args, model, params, speeds, runway, realisations, t_final, window, psi0, rtol, atol, chunks,
               devices):
    """The library sweep, its argument errors renamed to the command-line options."""
    from ..simulation.sweep._sweep import DEFAULT_STRATEGY, sweep

    try:
        return sweep(params, speeds, runway, realisations, model=model, seed=args.seed, t_final=t_final,
                     window=window, psi0=psi0, rtol=rtol, atol=atol,
                     strategy=args.strategy or DEFAULT_STRATEGY, chunk_size=args.chunk_size,
                     out_dir=chunks, overwrite=args.force, progress=not args.no_progress,
                     devices=devices)
    except ArgumentError as exc:
        # Name the command-line options rather than the Python arguments.
        if exc.key == "out_dir":  # --force never takes over a running sweep
            raise store_refusal(exc, args) from None
        flags = {"t_final": "--t-final", "window": "--window", "psi0": "--psi0", "rtol": "--rtol", "atol": "--atol",
                 "chunk_size": "--chunk-size", "seed": "--seed", "realisations": "--realisations",
                 "speeds": "--v-min/--v-max"}
        if exc.key in flags:
            raise ArgumentError(flags[exc.key], exc.value, exc.accepted, exc.reason) from None
        raise


def _write_results(out, result, params, several: bool, level, *, plot_amplitude_vs_speed) -> dict:
    """Writes amplitudes.csv, sweep.json, amplitude_vs_speed.png and params.toml; returns the --json object.

    `plot_amplitude_vs_speed` is the plot function `_cmd_sweep` imported before the sweep.
    """
    _write_amplitudes(out, result, several)
    data = result.to_json_dict()
    if several:  # the smallest disturbance that ends above `level` (per speed and realisation)
        data["threshold_psi0_rad"] = _none_nan(result.threshold_disturbance(level).tolist())
        data["threshold_amplitude_rad"] = level
    full = dict(data, smooth_amplitude_rad=_none_nan(result.smooth_amplitude_rad.tolist()),
                settings=result.settings,
                failures=[{"index": list(i), "status": s, "t_end_s": t} for i, s, t in result.failures()])
    out.data("sweep.json", full)
    out.figure("amplitude_vs_speed.png", plot_amplitude_vs_speed(result))
    out.params(params)
    return data


def _write_amplitudes(out, result, several: bool) -> None:
    """amplitudes.csv: one row per speed, realisation (and disturbance, with several --psi0)."""
    from ..simulation._solve import STATUS_NAMES

    def rows():
        for i, V in enumerate(result.speeds_mps):
            for r in range(result.amplitude_rad.shape[1]):
                for d in range(len(result.psi0_rad) if several else 1):
                    j = (i, r, d) if several else (i, r)
                    yield ([repr(float(V)), repr(float(V) * 3.6), r]
                           + ([repr(float(result.psi0_rad[d]))] if several else [])
                           + [repr(float(result.amplitude_rad[j])), repr(float(result.smooth_amplitude_rad[j])),
                              STATUS_NAMES[result.status[j]], repr(float(result.t_end_s[j])),
                              int(result.num_steps[j])])

    out.csv("amplitudes.csv", ["speed [m/s]", "speed [km/h]", "realisation"] + (["psi0 [rad]"] if several else [])
            + ["amplitude [rad]", "smooth amplitude [rad]", "status", "t_end [s]", "steps"], rows())


def _report_failures(result, out) -> int:
    """Counts the failed runs on stderr by status; the exit status: 1 when every run failed, else 0."""
    failures = result.failures()
    if failures:
        counts = {}
        for _, status, _ in failures:
            counts[status] = counts.get(status, 0) + 1
        by_status = ", ".join(f"{n} {s}" for s, n in sorted(counts.items()))
        every = len(failures) == result.status.size
        print(f"shimmy-jax sweep: {'error: every run failed' if every else 'warning: some runs failed'}: "
              f"{len(failures)} of {result.status.size} ({by_status}; status per run in "
              f"{out.path('amplitudes.csv')})", file=sys.stderr)
        if every:
            return 1
    return 0


def _none_nan(obj):
    import math

    if isinstance(obj, list):
        return [_none_nan(o) for o in obj]
    return None if isinstance(obj, float) and not math.isfinite(obj) else obj
