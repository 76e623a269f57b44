"""`shimmy-jax identify`: fit free parameters to measured records (CSV), with uncertainties."""

from __future__ import annotations

import argparse
import sys

import numpy as np

from .._errors import ArgumentError
from ._common import (
    Output,
    add_model_options,
    load_model_and_params,
    translate_errors,
)

_FLAGS = {"records": "--record", "free": "--free", "initial": "--initial", "noise": "--noise",
          "window": "--window", "max_iterations": "--max-iterations", "rtol": "--rtol", "atol": "--atol"}


def _noise(items) -> dict:
    out = {}
    for item in items or []:
        key, sep, text = item.partition("=")
        if not sep:
            raise ArgumentError("--noise", item, "CHANNEL=STD, e.g. psi=2e-4")
        try:
            out[key.strip()] = float(text)
        except ValueError:
            raise ArgumentError("--noise", item, "CHANNEL=STD with STD a number") from None
    return out


def _json(result) -> dict:
    out = {"estimates": result.estimates, "std_errors": result.std_errors, "ci95_low": result.ci95_low,
            "ci95_high": result.ci95_high, "correlation": np.asarray(result.correlation).tolist(),
            "free": list(result.free), "residual_rms": result.residual_rms, "iterations": result.iterations,
            "converged": result.converged, "warnings": list(result.warnings)}
    if result.profile_low is not None:
        out.update(profile_low=result.profile_low, profile_high=result.profile_high)
    return out


def _residual_rows(rec, fitted):
    """channel, t, measured (interpolated onto the model's times), model, residual: one row per sample."""
    for c, (t, model) in fitted.items():
        tc, zc = rec.channel(c)
        z = np.interp(t, tc, zc)
        for row in zip(t, z, model, model - z):
            yield [c] + [repr(float(v)) for v in row]


def _write_out(out, records, result, names) -> None:
    from ..plot._identification import plot_record_fit

    out.params(result.params)
    out.data("identification.json", result.to_json_dict())
    for rec, stem in zip(records, names):
        out.figure(f"{stem}_fit.png", plot_record_fit(rec, result.fitted[rec.name],
                                                      title=f"{stem}: data and fitted model"))
        out.csv(f"{stem}_residuals.csv", ["channel", "t", "measured", "model", "residual"],
                _residual_rows(rec, result.fitted[rec.name]))


def _cmd_identify(args) -> int:
    from ..design.identification._identify import _check_args, identify
    from ..design.identification._records import read_record

    model, params = load_model_and_params(args)
    if not args.record:
        raise ArgumentError("--record", None, "one or more record files (--record FILE, repeatable)")
    with translate_errors(_FLAGS):
        records = [read_record(path) for path in args.record]
        noise = _noise(args.noise)
        stems = [str(p).rsplit("/", 1)[-1].rsplit(".", 1)[0] for p in args.record]
        if len(set(stems)) != len(stems):
            raise ArgumentError("records", args.record, "record files with distinct names")
        kw = dict(model=model, initial=args.initial, noise=noise, window=args.window, load_rule=args.load_rule,
                  max_iterations=args.max_iterations, rtol=args.rtol, atol=args.atol, profile=args.profile)
        if args.max_iterations < 1:
            raise ArgumentError("max_iterations", args.max_iterations, "an integer >= 1")
        _check_args(records, params, args.free, model, args.initial, "multiple", noise, args.window,
                    args.load_rule)  # every refusal before the output directory and any solve
        files = ["params.toml", "identification.json"] + [f"{s}{e}" for s in stems
                                                         for e in ("_fit.png", "_residuals.csv")]
        out = Output.open(args, files, command=args.command, optional=True)
        result = identify(records, params, args.free, **kw)
    if args.json:
        out.emit(_json(result))
    else:
        print(result.summary())
    for w in result.warnings:
        print(f"shimmy-jax identify: warning: {w}", file=sys.stderr)
    if out.dir is not None:
        _write_out(out, records, result, stems)
        if not args.json:
            print(f"wrote {out.dir}/")
    if not result.converged:
        print("shimmy-jax identify: the fit did not converge (raise --max-iterations, or start nearer)",
              file=sys.stderr)
        return 1
    return 0


def register(sub) -> None:
    p = sub.add_parser(
        "identify", help="fit free parameters to measured time histories, with standard errors",
        description="Fit the --free parameters (and each record's initial state) to measured records by "
        "multiple shooting and Levenberg-Marquardt, then give standard errors, 95 %% intervals and correlations "
        "from the Gauss-Newton Jacobian. A record is a CSV file with a header row: t (s), V (m/s) and channel "
        "columns named by the model's states (psi, delta, x_t, ...) or outputs (alpha); an empty cell is a "
        "sample not taken. The start values are the usual parameter options. With --json prints one object "
        '{"estimates", "std_errors", "ci95_low", "ci95_high": {KEY: value}, "correlation": [[...]], "free": '
        '[KEY, ...], "residual_rms": {RECORD: {CHANNEL: value}}, "iterations": n, "converged": bool, '
        '"warnings": [...]}. Exit status 1 when the fit did not converge.',
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    add_model_options(p)
    p.add_argument("--record", action="append", metavar="FILE", help="a record CSV file (repeatable)")
    p.add_argument("--free", required=True, metavar="KEY[,KEY...]", help="the parameters to fit")
    p.add_argument("--initial", choices=("estimate", "rest"), default="estimate",
                   help="estimate each record's initial state, or take the equilibrium with the measured "
                        "states at their first samples")
    p.add_argument("--noise", action="append", metavar="CHANNEL=STD",
                   help="measurement noise of a channel (repeatable; default: estimated from the residuals)")
    p.add_argument("--window", type=float, default=None, metavar="S",
                   help="shooting window, s (default: three periods of the data's dominant frequency)")
    p.add_argument("--max-iterations", type=int, default=200, help="Levenberg-Marquardt steps per stage")
    p.add_argument("--rtol", type=float, default=1e-8, help="relative tolerance of the solves")
    p.add_argument("--atol", type=float, default=1e-10, help="absolute tolerance of the solves")
    p.add_argument("--profile", action="store_true",
                   help="also 95 %% profile-likelihood intervals (JSON: profile_low, profile_high)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    p.add_argument("--out", metavar="DIR", default=None,
                   help="write params.toml, identification.json, and per record a figure and residuals CSV")
    p.add_argument("--force", action="store_true", help="overwrite files that already exist in DIR")
    p.set_defaults(func=_cmd_identify)
