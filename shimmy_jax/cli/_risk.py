"""`shimmy-jax risk`: the probability of shimmy against speed under parameter uncertainty."""

from __future__ import annotations

import sys

import numpy as np

from .._checks import parse_number
from .._errors import ArgumentError
from ._common import (
    Output,
    add_devices_option,
    add_model_options,
    add_out_options,
    load_model_and_params,
    one_cpu_device,
    refuse_given,
    store_refusal,
)

__all__ = ["register", "load_uncertain", "add_uncertain_option"]

FILES = ["risk.csv", "risk.json", "risk.png", "params.toml"]
CHUNK_DIR = "chunks"


def add_uncertain_option(p) -> None:
    p.add_argument("--uncertain", metavar="KEY=DIST", action="append", default=[],
                   help="an uncertain parameter, repeatable, independent: KEY=uniform:LO:HI, KEY=normal:MEAN:STD, "
                        "KEY=lognormal:MEDIAN:SIGMA (SIGMA of ln KEY) or KEY=truncnormal:MEAN:STD:LO:HI (SI units); "
                        "also a TOML table [uncertain] of KEY = \"DIST\" in the --params file")


def load_uncertain(args, params_cls):
    """The distributions of --uncertain and of the --params file's [uncertain] table (a key at most once)."""
    from ..design._uncertain import parse_uncertain, uncertain_from_toml

    dists = uncertain_from_toml(args.params, params_cls, option="--params") if args.params else []
    extra = parse_uncertain(args.uncertain, params_cls, option="--uncertain")
    in_file = {d.key for d in dists}
    for d in extra:
        if d.key in in_file:
            raise ArgumentError("--uncertain", d.spec(), "a key not already in the [uncertain] table of --params",
                                f"{d.key} is in {args.params}")
    out = dists + extra
    overridden = [item.partition("=")[0].strip() for item in args.set] if args.command == "risk" else []
    for d in out:
        if d.key in overridden:  # the draws replace it: a --set of an uncertain key would be ignored
            raise ArgumentError("--set", f"{d.key}=...", "keys that are not uncertain (the samples draw "
                                f"{d.key} from {d.spec()}; its nominal value is the median)")
    if not out:
        raise ArgumentError("--uncertain", None, "at least one KEY=DIST (or an [uncertain] table in --params)")
    return out


def register(sub) -> None:
    p = sub.add_parser(
        "risk", help="probability of shimmy against speed under parameter uncertainty",
        description="Draw --samples parameter sets from independent distributions of some keys (--uncertain) and "
        "write risk.csv (per speed: samples that shimmy, probability, 95 %% Wilson interval), risk.json (the same, "
        "the drivers and the settings), risk.png (probability against speed; bar chart of the drivers) and "
        "params.toml (the nominal set) to DIR. Shimmy: the straight run is unstable (--measure stability, from "
        "the characteristic polynomial, Routh-Hurwitz) or the steady amplitude of a sweep run exceeds --limit "
        "(--measure amplitude). Drivers: first-order Sobol indices of the margin (stability: max Re lambda at the "
        "speed where the nominal set is least stable; amplitude: the largest amplitude over the speeds). Finished "
        "chunks are kept in DIR/chunks: rerunning resumes, and a run with more samples reuses them.")
    add_model_options(p)
    add_uncertain_option(p)
    g = p.add_argument_group("samples and speeds")
    g.add_argument("--samples", type=int, default=10000, help="parameter sets drawn, N (default: 10000)")
    g.add_argument("--seed", type=int, default=0, help="PRNG seed of the draws (default: 0)")
    g.add_argument("--target-ci", default=None, metavar="W",
                   help="keep drawing chunks after --samples until the widest 95 %% interval is at most W "
                        "(0 < W < 1), up to --max-samples")
    g.add_argument("--max-samples", type=int, default=10_000_000, help="most samples --target-ci draws (1e7)")
    g.add_argument("--chunk-size", type=int, default=None,
                   help="samples per chunk, the unit written to disk and resumed (default: 8192 for stability, "
                        "64 for amplitude); part of the settings (the draws depend on it)")
    g.add_argument("--v-min", default="1", help="lowest speed in m/s (default: 1)")
    g.add_argument("--v-max", default="90", help="highest speed in m/s (default: 90)")
    g.add_argument("--n-v", type=int, default=100, help="number of speeds, evenly spaced (default: 100)")
    m = p.add_argument_group("measure")
    m.add_argument("--measure", default="stability", choices=("stability", "amplitude"),
                   help="stability (default): the linearised straight run is unstable; amplitude: the steady "
                        "amplitude of a run exceeds --limit")
    m.add_argument("--limit", default=None, metavar="RAD", help="amplitude limit in rad (--measure amplitude)")
    m.add_argument("--runway", default="flat", choices=("flat", "rough", "measured"),
                   help="--measure amplitude: runway of the runs (as `sweep`; default flat)")
    m.add_argument("--profile", metavar="CSV", help="measured runway: CSV of distance (m), height (m)")
    m.add_argument("--runway-seed", type=int, default=0, help="PRNG seed of the rough runway (default: 0)")
    m.add_argument("--sigma-r", default="0.032", help="RMS roughness height in m (default: 0.032)")
    m.add_argument("--alpha-r", default="0.127", help="roughness index in rad/m (default: 0.127)")
    m.add_argument("--n-harmonics", type=int, default=128, help="harmonics of the random profile (default: 128)")
    m.add_argument("--t-final", default="3", help="length of each run in s (default: 3)")
    m.add_argument("--window", default="1", help="final window for the amplitude in s (default: 1)")
    m.add_argument("--rtol", default="1e-6", help="relative tolerance (default: 1e-6)")
    m.add_argument("--atol", default="1e-9", help="absolute tolerance (default: 1e-9)")
    add_devices_option(g, "devices to share each chunk's samples among: on CPU, N CPU devices (default: 1, "
                          "which already uses every core); on a GPU machine, the first N GPUs (default: all)")
    add_out_options(p, "results/risk")
    p.add_argument("--json", action="store_true", help="print the result as one JSON object (nothing else on stdout)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    p.set_defaults(func=_cmd_risk)


_FLAGS = {"samples": "--samples", "seed": "--seed", "chunk_size": "--chunk-size", "target_ci": "--target-ci",
          "max_samples": "--max-samples", "limit": "--limit", "speeds": "--v-min/--v-max", "uncertain": "--uncertain",
          "load_rule": "--load-rule", "t_final": "--t-final", "window": "--window", "rtol": "--rtol",
          "atol": "--atol"}


AMPLITUDE_ONLY = ("runway", "profile", "t_final", "window", "rtol", "atol", "sigma_r", "alpha_r", "n_harmonics",
                  "runway_seed")
"""The options of the amplitude measure's runs: refused with --measure stability (no run is simulated)."""


def _sweep_options(args) -> dict | None:
    from ._sweep import _check_window, _runway

    if args.measure != "amplitude":
        refuse_given(args, AMPLITUDE_ONLY, "only with --measure amplitude (--measure stability simulates no run)")
        return None
    if args.n_harmonics < 1:
        raise ArgumentError("--n-harmonics", args.n_harmonics, "an integer >= 1")
    rw = _runway(args, seed="runway_seed")
    t_final = parse_number("--t-final", args.t_final, "positive", "s")
    window = parse_number("--window", args.window, "positive", "s")
    _check_window(t_final, window)
    opts = dict(runway=rw, t_final=t_final, window=window, rtol=parse_number("--rtol", args.rtol, "positive"),
                atol=parse_number("--atol", args.atol, "positive"))
    if args.runway == "rough":
        opts["seed"] = args.runway_seed
    return opts


def _cmd_risk(args) -> int:
    from ..analysis._arguments import check_speed_range
    from ..design.risk._risk import check_risk_args, risk
    from ..design.risk._samples import nominal
    from ..plot._risk import plot_risk

    model, params = load_model_and_params(args)
    dists = load_uncertain(args, model.Params)
    lo = parse_number("--v-min", args.v_min, "real", "m/s")
    hi = parse_number("--v-max", args.v_max, "real", "m/s")
    lo, hi = check_speed_range(lo, hi, names=("--v-min", "--v-max"))
    if not 2 <= args.n_v <= 100_000:
        raise ArgumentError("--n-v", args.n_v, "an integer from 2 to 100000")
    if args.samples < 1:
        raise ArgumentError("--samples", args.samples, "an integer >= 1")
    target = None if args.target_ci is None else parse_number("--target-ci", args.target_ci, "open:0:1")
    limit = None
    if args.measure == "amplitude":
        if args.limit is None:
            raise ArgumentError("--limit", None, "an amplitude limit > 0 in rad with --measure amplitude")
        limit = parse_number("--limit", args.limit, "positive", "rad")
    elif args.limit is not None:
        raise ArgumentError("--limit", args.limit, "only with --measure amplitude")
    sweep_options = _sweep_options(args)
    devices = one_cpu_device(args)
    speeds = np.linspace(lo, hi, args.n_v)
    kw = dict(samples=args.samples, seed=args.seed, measure=args.measure, limit=limit, load_rule=args.load_rule,
              sweep_options=sweep_options, chunk_size=args.chunk_size, target_ci=target, max_samples=args.max_samples,
              devices=devices, model=model)
    try:
        check_risk_args(params, dists, speeds, **kw)  # every option, before any file
        out = Output.open(args, FILES, command="risk", resumable=True)
        result = risk(params, dists, speeds, out_dir=out.path(CHUNK_DIR), overwrite=args.force,
                      progress=not args.no_progress, **kw)
    except ArgumentError as exc:
        if exc.key == "out_dir":
            raise store_refusal(exc, args) from None
        if exc.key in _FLAGS:
            raise ArgumentError(_FLAGS[exc.key], exc.value, exc.accepted, exc.reason) from None
        raise

    out.csv("risk.csv", ["speed [m/s]", "speed [km/h]", "samples that shimmy", "samples", "p_unstable", "ci95_low",
                         "ci95_high"],
            ([repr(float(V)), repr(float(V) * 3.6), int(result.unstable_counts[i]), result.samples,
              repr(float(result.p_unstable[i])), repr(float(result.ci95_low[i])), repr(float(result.ci95_high[i]))]
             for i, V in enumerate(result.speeds_mps)))
    data = result.to_json_dict()
    out.data("risk.json", dict(
        data, p_any=result.p_any, p_any_ci95=list(result.p_any_ci95), drivers_measure=result.drivers_measure,
        drivers_speed_mps=result.drivers_speed_mps, failed_samples=result.failed, stopped_by=result.stopped_by,
        unstable_counts=result.unstable_counts.tolist(), settings=result.settings,
        timing={"run_s": result.run_s, "chunks_computed": result.chunks_computed,
                "chunks_reused": result.chunks_reused}))
    out.figure("risk.png", plot_risk(result))
    out.params(nominal(params, dists, load_rule=args.load_rule))
    if args.json:
        out.emit(data)
    else:
        print(result.summary() + out.wrote())
    if result.stopped_by == "max_samples":
        print(f"shimmy-jax risk: warning: --target-ci {target:g} not reached within --max-samples "
              f"{args.max_samples} (widest interval {result.widest_ci:.4g})", file=sys.stderr)
    if result.failed:
        every = result.failed == result.samples  # nothing was measured: no probability to report
        print(f"shimmy-jax risk: {'error: every sample failed' if every else 'warning'}: {result.failed} of "
              f"{result.samples} samples failed (counted as shimmying; see {out.path('risk.json')})", file=sys.stderr)
        if every:
            return 1
    return 0
