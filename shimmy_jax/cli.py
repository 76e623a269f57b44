"""The `shimmy-jax` command line.

Units: speeds in km/h where the option says so (`--speed-kmh`) and m/s
otherwise (`--v-min`, `--v-max`), times in s, angles in rad, every parameter
in SI as listed by `shimmy-jax params`.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from ._errors import ArgumentError, ShimmyError

__all__ = ["main", "build_parser"]


# ----- shared options ----------------------------------------------------------------------
def _add_model_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("model and parameters")
    g.add_argument("--model", default="nlg5", help="gear model (default: nlg5, the paper's five-DOF gear)")
    g.add_argument("--variant", default="reference", choices=("reference", "printed"),
                   help="nlg5 equations: the spec's reference form (default) or the paper's print")
    g.add_argument("--params", metavar="FILE", help="TOML parameter file (SI units); unset keys keep their defaults")
    g.add_argument("--set", metavar="KEY=VALUE", action="append", default=[],
                   help="override one parameter (SI units), repeatable, e.g. --set K_psi=20000")
    g.add_argument("--load-rule", action="store_true",
                   help="apply the paper's load rule F_z = M_s g (g = 9.81 m/s^2) after --params and --set")


def _add_out_options(p: argparse.ArgumentParser, default: str) -> None:
    p.add_argument("--out", metavar="DIR", default=default, help=f"output directory (default: {default})")
    p.add_argument("--force", action="store_true", help="overwrite files that already exist in DIR")


def load_model_and_params(args):
    """The model and parameter set named by the shared options."""
    from .models import get_model

    options = {"variant": args.variant} if args.model == "nlg5" else {}
    model = get_model(args.model, **options)
    params = model.Params.defaults()
    if args.params:
        params = model.Params.from_toml(args.params, base=params)
    params = params.replace(**model.Params.parse_overrides(args.set))
    if args.load_rule:
        if not hasattr(params, "with_load_rule"):
            raise ArgumentError("--load-rule", True, f"models with M_s and F_z (not '{model.name}')")
        params = params.with_load_rule()
    return model, params


def prepare_out(out: str, names: list[str], force: bool) -> Path:
    """Creates DIR and refuses to overwrite any of `names` in it unless `force`."""
    path = Path(out)
    if path.exists() and not path.is_dir():
        raise ArgumentError("--out", out, "a directory (this path is a file)")
    path.mkdir(parents=True, exist_ok=True)
    existing = [n for n in names if (path / n).exists()]
    if existing and not force:
        raise ArgumentError("--out", out, "a directory without earlier results, or add --force",
                            f"would overwrite {', '.join(existing)}")
    return path


# ----- simulate ---------------------------------------------------------------------------
def _cmd_simulate(args) -> int:
    from ._params import parse_number
    from ._plotting import plot_time_response, save_figure
    from ._simulate import simulate

    model, params = load_model_and_params(args)
    speed_kmh = parse_number("--speed-kmh", str(args.speed_kmh), "nonnegative", "km/h")
    files = ["timeseries.csv", "time_response.png", "params.toml", "summary.json"]
    out = prepare_out(args.out, files, args.force)
    result = simulate(
        params, speed_kmh / 3.6, model=model, t_final=args.t_final, dt_save=args.dt_save,
        psi0=args.psi0, rtol=args.rtol, atol=args.atol, max_steps=args.max_steps, throw=False,
    )
    result.to_csv(out / "timeseries.csv")
    save_figure(plot_time_response(result), out / "time_response.png")
    params.write_toml(out / "params.toml")
    summary = {
        "model": result.model, "variant": result.variant, "speed_mps": result.speed_mps,
        "t_final_s": float(result.ts[-1]), "status": result.status, "message": result.message,
        "t_end_s": result.t_end, "steps": result.num_steps, "accepted_steps": result.num_accepted,
        "rejected_steps": result.num_rejected, "max_abs_psi_rad": result.peak("psi"),
        "final_second_max_abs_psi_rad": result.peak("psi", 1.0),
        "timing": {"compile_s": result.compile_s, "run_s": result.run_s},
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    print(result.summary() + f"; wrote {out}/")
    if not result.ok:
        print(f"shimmy-jax: the solve failed at t = {result.t_end:.6g} s: {result.message}", file=sys.stderr)
        return 1
    return 0


def _cmd_params(args) -> int:
    model, params = load_model_and_params(args)
    if args.toml:
        sys.stdout.write(params.to_toml())
    else:
        print(f"parameters of model '{model.name}' (SI units):")
        print(params.table())
    return 0


# ----- parser -----------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="shimmy-jax",
        description="Differentiable simulation and analysis of nose landing gear shimmy. "
        "All quantities are SI (m, kg, s, N, rad) unless an option says otherwise (km/h).",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("simulate", help="one time simulation at constant speed",
                       description="Simulate one run at constant forward speed on a flat runway and write "
                       "timeseries.csv (states with units), time_response.png (time responses and the "
                       "phase portrait of psi), params.toml and summary.json to DIR.")
    _add_model_options(p)
    p.add_argument("--speed-kmh", type=float, default=30.0, help="forward speed V in km/h (default: 30)")
    p.add_argument("--t-final", type=float, default=5.0, help="final time in s (default: 5)")
    p.add_argument("--dt-save", type=float, default=5e-4, help="spacing of saved samples in s (default: 5e-4)")
    p.add_argument("--psi0", type=float, default=1e-3, help="initial torsion angle in rad (default: 0.001)")
    p.add_argument("--rtol", type=float, default=1e-8, help="relative tolerance (default: 1e-8)")
    p.add_argument("--atol", type=float, default=1e-10, help="absolute tolerance (default: 1e-10)")
    p.add_argument("--max-steps", type=int, default=None, help="solver step limit (default: 20000 per second)")
    _add_out_options(p, "results/simulate")
    p.set_defaults(func=_cmd_simulate)

    p = sub.add_parser("params", help="list a model's parameters, defaults and units")
    _add_model_options(p)
    p.add_argument("--toml", action="store_true", help="print as a TOML parameter file")
    p.set_defaults(func=_cmd_params)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except ShimmyError as exc:
        print(f"shimmy-jax {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"shimmy-jax {args.command}: interrupted", file=sys.stderr)
        return 130
