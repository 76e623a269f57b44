"""The `shimmy-jax` command line.

Units: speeds in km/h where the option says so (`--speed-kmh`) and m/s
otherwise (`--v-min`, `--v-max`), times in s, angles in rad, every parameter
in SI as listed by `shimmy-jax params`.
"""

from __future__ import annotations

import argparse
import os
import sys
import warnings

from .. import _interrupts
from .._errors import ShimmyError, Terminated
from . import _bifurcation as _cli_bifurcation
from . import _cycles as _cli_cycles
from . import _identify as _cli_identify
from . import _optimise as _cli_optimise
from . import _reproduce as _cli_reproduce
from . import _risk as _cli_risk
from . import _rollout as _cli_rollout
from . import _stability as _cli_stability
from . import _sweep as _cli_sweep
from ._common import (
    Output,
    add_model_options,
    add_out_options,
    configure_jax,
    load_model_and_params,
    translate_errors,
)
from ._outdir import _PREPARED, discard_prepared

__all__ = ["main", "run", "build_parser", "study_script"]


# ----- simulate ---------------------------------------------------------------------------
_SIMULATE_FLAGS = {"t_final": "--t-final", "dt_save": "--dt-save", "psi0": "--psi0", "rtol": "--rtol",
                   "atol": "--atol", "max_steps": "--max-steps"}


def _cmd_simulate(args) -> int:
    from .._checks import parse_number
    from ..plot._base import plot_time_response
    from ..simulation._simulate import check_simulate_args, simulate

    model, params = load_model_and_params(args)
    speed_kmh = parse_number("--speed-kmh", str(args.speed_kmh), "nonnegative", "km/h")
    kw = dict(model=model, t_final=args.t_final, dt_save=args.dt_save, psi0=args.psi0, rtol=args.rtol,
              atol=args.atol, max_steps=args.max_steps)
    with translate_errors(_SIMULATE_FLAGS, speed_flag="--speed-kmh"):
        check_simulate_args(params, speed_kmh / 3.6, **kw)  # every option, before any file or solve
    files = ["timeseries.csv", "time_response.png", "params.toml", "summary.json"]
    out = Output.open(args, files, command=args.command)
    with translate_errors(_SIMULATE_FLAGS, speed_flag="--speed-kmh"):
        result = simulate(params, speed_kmh / 3.6, throw=False, **kw)
    with out.file("timeseries.csv") as tmp:
        result.to_csv(tmp)
    out.figure("time_response.png", plot_time_response(result))
    out.params(params)
    summary = {
        "model": result.model, "variant": result.variant, "speed_mps": result.speed_mps,
        "t_final_s": float(result.ts[-1]), "status": result.status, "message": result.message,
        "t_end_s": result.t_end, "steps": result.num_steps, "accepted_steps": result.num_accepted,
        "rejected_steps": result.num_rejected, "max_abs_psi_rad": result.peak("psi"),
        "final_second_max_abs_psi_rad": result.peak("psi", 1.0),
        "timing": {"compile_s": result.compile_s, "run_s": result.run_s},
    }
    if not result.ok:
        summary["note"] = (f"the solve stopped at t = {result.t_end:.6g} s (status {result.status}); "
                           "samples after it are empty (NaN in timeseries.csv, null here)")
    out.data("summary.json", summary)
    print(result.summary() + out.wrote())
    if not result.ok:
        print(f"shimmy-jax simulate: the solve failed (status {result.status}) at t = {result.t_end:.6g} s: "
              f"{result.message}", file=sys.stderr)
        return 1
    return 0


def _cmd_params(args) -> int:
    model, params = load_model_and_params(args)
    if args.toml:
        sys.stdout.write(params.to_toml())
    else:
        print(f"parameters of model '{model.name}' (SI units; key = value, unit, accepted range, meaning):")
        print(params.table())
    return 0


# ----- parser -----------------------------------------------------------------------------
def _register_simulate(sub) -> None:
    p = sub.add_parser("simulate", help="one time simulation at constant speed",
                       description="Simulate one run at constant forward speed on a flat runway and write "
                       "timeseries.csv (states with units), time_response.png (time responses and the "
                       "phase portrait of psi), params.toml and summary.json to DIR.")
    add_model_options(p)
    p.add_argument("--speed-kmh", type=float, default=30.0, help="forward speed V in km/h (default: 30)")
    p.add_argument("--t-final", type=float, default=5.0, help="final time in s (default: 5)")
    p.add_argument("--dt-save", type=float, default=5e-4, help="spacing of saved samples in s (default: 5e-4)")
    p.add_argument("--psi0", type=float, default=1e-3, help="initial torsion angle in rad (default: 0.001)")
    p.add_argument("--rtol", type=float, default=1e-8, help="relative tolerance (default: 1e-8)")
    p.add_argument("--atol", type=float, default=1e-10, help="absolute tolerance (default: 1e-10)")
    p.add_argument("--max-steps", type=int, default=None, help="solver step limit (default: 20000 per second)")
    add_out_options(p, "results/simulate")
    p.set_defaults(func=_cmd_simulate)


def _register_params(sub) -> None:
    p = sub.add_parser("params", help="list a model's parameters, defaults and units")
    add_model_options(p)
    p.add_argument("--toml", action="store_true", help="print as a TOML parameter file")
    p.set_defaults(func=_cmd_params)


# Each subcommand registers itself here: one line per command module.
COMMANDS = [
    _register_simulate,
    _register_params,
    _cli_sweep.register,
    _cli_stability.register,
    _cli_cycles.register,
    _cli_bifurcation.register,
    _cli_reproduce.register,
    _cli_optimise.register,
    _cli_rollout.register,
    _cli_risk.register,
    _cli_identify.register,
]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="shimmy-jax",
        description="Differentiable simulation and analysis of nose landing gear shimmy. "
        "All quantities are SI (m, kg, s, N, rad) unless an option says otherwise (km/h).",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for register in COMMANDS:
        register(sub)
    for command in sub.choices.values():
        command.add_argument("--no-cache", action="store_true",
                             help="do not use JAX's persistent compilation cache (default: compiled code, and the "
                                  "traced programs in its folder exported/, are kept under ~/.cache/shimmy_jax/jax, "
                                  "or $SHIMMY_JAX_CACHE_DIR, so that a second run starts warm)")
        # Every option's default and flag, for `_common.refuse_given` (an option given where it does not apply).
        command.set_defaults(_options={a.dest: (a.default, a.option_strings[-1]) for a in command._actions
                                       if a.option_strings and a.dest != "help"})
    return parser


_KEPT = "files already written are complete, the one in progress was not written"


def main(argv: list[str] | None = None) -> int:
    """Runs one command. Exit status: 0 ok, 1 a computation failed, 2 a refused input,
    130 interrupted (SIGINT), 143 terminated (SIGTERM); each ends with one line on stderr."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        configure_jax(args)
    except ShimmyError as exc:
        print(f"shimmy-jax {args.command}: error: {exc}", file=sys.stderr)
        return 2
    restore = _interrupts.install()
    _PREPARED.clear()
    shown = warnings.showwarning
    warnings.showwarning = _one_line_warning(args.command)
    try:
        rc = int(_interrupts.run_command(args.func, args) or 0)
        _interrupts.check()  # an interrupt that something on the way swallowed
        return rc
    except ShimmyError as exc:
        discard_prepared()  # a refusal leaves no directory it made (nothing was written there)
        print(f"shimmy-jax {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:
        print(f"shimmy-jax {args.command}: interrupted (SIGINT); " + (str(exc) or _KEPT), file=sys.stderr)
        return 130
    except Terminated as exc:
        print(f"shimmy-jax {args.command}: terminated (SIGTERM); " + (str(exc) or _KEPT), file=sys.stderr)
        return 143
    finally:
        warnings.showwarning = shown
        _PREPARED.clear()
        restore()


def _one_line_warning(command: str):
    """A warning of the library printed as one line, `shimmy-jax COMMAND: warning: ...` (no source line)."""
    def show(message, category, filename, lineno, file=None, line=None):
        print(f"shimmy-jax {command}: warning: {message}", file=sys.stderr if file is None else file)

    return show


def run() -> None:
    """The `shimmy-jax` program: `main` on the command's arguments, then exit with its status.

    An interrupted command ends its process at once: a computation abandoned on a helper
    thread (`_interrupts.call`) is not waited for, and no interpreter teardown can crash under it.
    """
    rc = main()
    if rc in (130, 143):
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(rc)
    sys.exit(rc)


def study_script(name: str) -> int:
    """Entry point of the `studies/NAME.py` scripts: `python studies/NAME.py [--out DIR] [--quick]`."""
    return main(["reproduce", "--only", name, *sys.argv[1:]])
