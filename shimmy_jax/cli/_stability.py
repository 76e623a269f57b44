"""The `stability` and `stability-map` subcommands (linear stability of straight running)."""

from __future__ import annotations

import argparse
import sys

import numpy as np

from .._checks import parse_number
from .._errors import ArgumentError
from ._common import (
    Output,
    add_model_options,
    load_model_and_params,
)

__all__ = ["register"]

_RULE_HELP = ("When an axis is M_s the load follows it, F_z = M_s g (g = 9.81 m/s^2), as in the paper's "
              "Fig. 4, unless the other axis is F_z")
_RULE_HELP_MAP = _RULE_HELP + " or --fixed-load is given."
_RULE_HELP += "."


def _speed_range(args) -> tuple[float, float]:
    from ..analysis._arguments import check_speed_range

    lo = parse_number("--v-min", args.v_min, "real", "m/s")
    hi = parse_number("--v-max", args.v_max, "real", "m/s")
    return check_speed_range(lo, hi, names=("--v-min", "--v-max"))


def _int_arg(name: str, value: int, low: int, high: int) -> int:
    if not low <= value <= high:
        raise ArgumentError(name, value, f"an integer from {low} to {high}")
    return value


def _axis_range(params, name: str, lo: str | None, hi: str | None, v_range, opt: str) -> tuple[float, float]:
    """An axis range from the options; defaults: the speed range, or 0.5x..2x the parameter's value."""
    if name == "speed":
        lo_v = v_range[0] if lo is None else parse_number(f"--{opt}-min", lo, "positive", "m/s")
        hi_v = v_range[1] if hi is None else parse_number(f"--{opt}-max", hi, "positive", "m/s")
    else:
        params.check_key(name)
        base = float(np.asarray(getattr(params, name)))
        unit = params.INFO[name].unit
        if (lo is None or hi is None) and base == 0.0:
            raise ArgumentError(f"--{opt}-min", lo, f"explicit --{opt}-min and --{opt}-max ({name} is 0)")
        a, b = sorted((0.5 * base, 2.0 * base))
        lo_v = a if lo is None else parse_number(f"--{opt}-min", lo, "real", unit)
        hi_v = b if hi is None else parse_number(f"--{opt}-max", hi, "real", unit)
    if not lo_v < hi_v:
        raise ArgumentError(f"--{opt}-max", hi_v, f"a value > --{opt}-min = {lo_v:.6g}")
    return lo_v, hi_v


def _default_map_axis(params) -> str:
    return "M_s" if "M_s" in params.INFO else params.keys()[0]


# ----- stability ------------------------------------------------------------------------------
def _cmd_stability(args) -> int:
    import shimmy_jax as st

    model, params = load_model_and_params(args)
    v_min, v_max = _speed_range(args)
    n_grid = _int_arg("--n-grid", args.n_grid, 3, 100_000)
    # Every option first: nothing is computed or written before all of them pass.
    if args.out is None:
        for opt, value, default in (("--map-y", args.map_y, None), ("--map-n", args.map_n, 80)):
            if value != default:
                raise ArgumentError(opt, value, f"only with --out DIR ({opt} sets the stability map written there)")
    n_map = _int_arg("--map-n", args.map_n, 2, 1000)
    y = args.map_y or _default_map_axis(params)
    if y != "speed":
        params.check_key(y)
    y_lo, y_hi = _axis_range(params, y, None, None, (v_min, v_max), "map-y") if args.out is not None else (0, 0)
    files = ["stability.json", "root_locus.png", "stability_map.png", "params.toml"]
    out = Output.open(args, files, command=args.command, optional=True)
    result = st.critical_speeds(params, v_min, v_max, n_grid=n_grid, model=model)
    report = result.report()
    sens = []
    if args.sensitivities and report.critical_speeds_mps:
        sens = st.critical_speed_sensitivities(params, report.critical_speeds_mps, model=model)
    elif args.sensitivities:
        print(f"shimmy-jax stability: no critical speed in {v_min:g}-{v_max:g} m/s, so no sensitivities "
              "(the list is empty)", file=sys.stderr)
    if not report.converged:
        print("shimmy-jax stability: warning: a bisection or an equilibrium solve did not meet its tolerance",
              file=sys.stderr)
    if report.truncated:
        print("shimmy-jax stability: warning: more crossings than could be kept; the list is incomplete",
              file=sys.stderr)
    sens_json = [{"speed_mps": c["speed_mps"], "dV_dp": d} for c, d in zip(report.crossings, sens)]
    freeplay = st.freeplay_linearisations(params, v_min, v_max, n_grid=n_grid, model=model)
    if args.json:
        obj = report.to_json_dict()
        if args.sensitivities:
            obj["sensitivities"] = sens_json
        if freeplay is not None:
            obj["freeplay"] = freeplay
        out.emit(obj)
    else:
        print(report.table())
        if freeplay is not None:
            print(_freeplay_text(freeplay))
        for c, s in zip(report.crossings, sens):
            top = sorted(s.items(), key=lambda kv: -abs(kv[1] * float(np.asarray(getattr(params, kv[0])))))
            print(f"sensitivities of V_c = {c['speed_mps']:.8g} m/s, dV_c/dp [(m/s) per unit of p], "
                  f"largest relative effect first:")
            for k, d in top:
                print(f"  {k:>8}: {d:+.6e} (m/s)/({params.INFO[k].unit})")
        print(f"search: {n_grid}-point grid, compile {result.compile_s:.3g} s, run {result.run_s * 1e3:.3g} ms")
    if out.dir is not None:
        from ..plot._stability import plot_root_locus, plot_stability_map

        obj = report.to_json_dict()
        obj.update({"model": model.name, "variant": getattr(model, "variant", ""), "v_min_mps": v_min,
                    "v_max_mps": v_max, "n_grid": n_grid, "verdict": report.verdict()})
        if args.sensitivities:
            obj["sensitivities"] = sens_json
        if freeplay is not None:
            obj["freeplay"] = freeplay
        out.data("stability.json", obj)
        locus = st.root_locus(params, np.linspace(v_min, v_max, 300), model=model)
        title = f"{model.name}: {report.verdict()}"
        out.figure("root_locus.png", plot_root_locus(locus, report, title=title))
        xs, ys = np.linspace(v_min, v_max, n_map), np.linspace(y_lo, y_hi, n_map)
        smap = st.stability_map(params, "speed", xs, y, ys, model=model)
        hopf = st.hopf_curve(params, y, ys, v_min, v_max, load_rule=smap.load_rule, n_grid=n_grid, model=model)
        out.figure("stability_map.png", plot_stability_map(smap, hopf, title=f"{model.name}: speed x {y}"))
        out.params(params)
        if not args.json:
            print(f"wrote {out.dir}/")
    return 0


def _freeplay_text(fp: dict) -> str:
    """The inside- and outside-the-gap linearisations, in words."""
    lines = [f"torsional freeplay: half gap b = {fp['half_gap_rad']:.6g} rad "
             f"({fp['half_gap_rad'] * 180 / np.pi:.4g} deg), edge width {fp['smoothing_rad']:.3g} rad"]
    lines.append(f"  inside the gap (straight running): K_psi x {fp['stiffness_slope_inside']:.4g} = "
                 f"{fp['K_psi_inside']:.6g} N m/rad; {fp['inside_gap']['verdict']}")
    lines.append(f"  outside the gap (full K_psi): {fp['outside_gap']['verdict']}")
    lines.append("  " + fp["note"])
    return "\n".join(lines)


# ----- stability-map --------------------------------------------------------------------------
def _cmd_stability_map(args) -> int:
    from ..analysis import _maps as st
    from ..plot._stability import plot_stability_map

    model, params = load_model_and_params(args)
    if args.x == args.y:
        raise ArgumentError("--y", args.y, f"an axis other than --x {args.x}")
    for opt, name in (("--x", args.x), ("--y", args.y)):
        if name != "speed" and name not in params.INFO:
            raise ArgumentError(opt, name, f"'speed' or a parameter key: {', '.join(params.keys())}")
    v_range = _speed_range(args)
    nx = _int_arg("--nx", args.nx, 2, 2000)
    ny = _int_arg("--ny", args.ny, 2, 2000)
    x_lo, x_hi = _axis_range(params, args.x, args.x_min, args.x_max, v_range, "x")
    y_lo, y_hi = _axis_range(params, args.y, args.y_min, args.y_max, v_range, "y")
    speed = None
    if "speed" not in (args.x, args.y):
        if args.speed is None:
            raise ArgumentError("--speed", None, "a speed > 0 m/s when neither --x nor --y is speed")
        speed = parse_number("--speed", args.speed, "positive", "m/s")
    out = Output.open(args, ["stability_map.csv", "stability_map.png", "summary.json", "params.toml"],
                      command=args.command)
    xs, ys = np.linspace(x_lo, x_hi, nx), np.linspace(y_lo, y_hi, ny)
    load_rule = False if args.fixed_load else None
    smap = st.stability_map(params, args.x, xs, args.y, ys, speed=speed, load_rule=load_rule, model=model)
    hopf = None
    if args.x == "speed":
        hopf = st.hopf_curve(params, args.y, ys, x_lo, x_hi, load_rule=smap.load_rule, model=model)
    out.csv("stability_map.csv", [f"{args.x} [{smap.units[0]}]", f"{args.y} [{smap.units[1]}]", "max_real_part [1/s]",
                                  "least_damped_mode"],
            ([repr(float(xv)), repr(float(yv)), repr(float(smap.max_real_part[j, i])),
              smap.mode_names[int(smap.least_damped_mode[j, i])]]
             for j, yv in enumerate(ys) for i, xv in enumerate(xs)))
    title = f"{model.name}: {args.x} x {args.y}" + (" (F_z = M_s g)" if smap.load_rule else "")
    out.figure("stability_map.png", plot_stability_map(smap, hopf, title=title))
    out.params(params)
    unstable = float(np.mean(smap.max_real_part > 0))
    summary = {
        "model": model.name, "variant": getattr(model, "variant", ""), "x": args.x, "y": args.y,
        "x_range": [x_lo, x_hi], "y_range": [y_lo, y_hi], "nx": nx, "ny": ny, "speed_mps": speed,
        "load_rule_F_z_equals_M_s_g": smap.load_rule, "unstable_fraction": unstable,
        "max_real_part": float(np.max(smap.max_real_part)),
        "timing": {"compile_s": smap.compile_s, "run_s": smap.run_s},
    }
    if hopf is not None:
        summary["hopf_curve"] = [
            {args.y: float(yv), "critical_speeds_mps": hopf.report(j).critical_speeds_mps} for j, yv in enumerate(ys)
        ]
    out.data("summary.json", summary)
    print(f"stability map {args.x} x {args.y} ({nx} x {ny}): unstable on {unstable:.1%} of the grid, "
          f"largest real part {summary['max_real_part']:.6g} 1/s, run {smap.run_s:.3g} s "
          f"(compile {smap.compile_s:.3g} s)" + out.wrote())
    bad = int(np.sum(~np.isfinite(smap.max_real_part)))
    if bad:
        every = bad == smap.max_real_part.size
        print(f"shimmy-jax stability-map: {'error: every grid point' if every else 'warning: some grid points'} "
              f"gave non-finite eigenvalues: {bad} of {smap.max_real_part.size} (their rows in "
              f"{out.path('stability_map.csv')})", file=sys.stderr)
        if every:
            return 1
    return 0


# ----- registration ---------------------------------------------------------------------------
def _add_speed_options(p) -> None:
    p.add_argument("--v-min", default="0.5", metavar="M_PER_S",
                   help="lowest speed in m/s (> 0; default 0.5; at V = 0 the tire lag has a zero eigenvalue)")
    p.add_argument("--v-max", default="90", metavar="M_PER_S", help="highest speed in m/s (default 90)")


def register(sub) -> None:
    p = sub.add_parser(
        "stability", help="critical (Hopf) speeds and unstable speed bands from the eigenvalues",
        description="Linearise the gear about straight running on a flat runway at every speed of a grid, "
        "find every speed in [--v-min, --v-max] where the largest real part of the eigenvalues crosses zero "
        "(refined to 1e-8 m/s), and name the crossing mode. Prints a table, or with --json one JSON object "
        '{"critical_speeds_mps": [...], "unstable_intervals_mps": [[lo, hi], ...], "crossings": [{"speed_mps", '
        '"mode", "direction", "frequency_hz", "lyapunov_1", "criticality"}, ...], "max_real_part": r (1/s)}; '
        'an interval still unstable at '
        "--v-max ends at --v-max. With psi_freeplay > 0 the object also holds \"freeplay\": the linearisations "
        "inside the gap (what the eigenvalues at straight running see: almost no torsional stiffness) and "
        "outside it (full K_psi), and a note that freeplay shimmy is decided by the nonlinear analyses. "
        "With --out DIR also writes root_locus.png, stability_map.png (speed x "
        "--map-y), stability.json and params.toml.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    add_model_options(p)
    _add_speed_options(p)
    p.add_argument("--n-grid", type=int, default=200, help="speeds on the bracketing grid")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    p.add_argument("--sensitivities", action="store_true",
                   help="also give dV_c/dp of every critical speed for every parameter (implicit differentiation)")
    p.add_argument("--out", metavar="DIR", default=None, help="write figures and stability.json to DIR")
    p.add_argument("--force", action="store_true", help="overwrite files that already exist in DIR")
    p.add_argument("--map-y", metavar="KEY", default=None,
                   help="parameter on the y axis of stability_map.png (default M_s, 0.5x..2x its value). " + _RULE_HELP)
    p.add_argument("--map-n", type=int, default=80, help="grid points per axis of stability_map.png")
    p.set_defaults(func=_cmd_stability)

    p = sub.add_parser(
        "stability-map", help="stability map over two axes (speed or any parameter)",
        description="The largest real part of the eigenvalues of the linearisation about straight running over "
        "an --nx x --ny grid of two quantities, computed as one batched call: speed (m/s) or any parameter key "
        "(F_z, M_s, K_psi, C_psi, I_p, n, ...; SI units). " + _RULE_HELP_MAP + " Writes stability_map.png (filled "
        "contour with the zero line; with --x speed also the Hopf curve found by root finding), "
        "stability_map.csv, summary.json and params.toml. Axis ranges default to --v-min..--v-max for speed "
        "and 0.5x..2x the parameter's value otherwise.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    add_model_options(p)
    p.add_argument("--x", default="speed", help="x axis: speed or a parameter key")
    p.add_argument("--y", default="M_s", help="y axis: speed or a parameter key")
    for ax in ("x", "y"):
        p.add_argument(f"--{ax}-min", default=None, help=f"lowest {ax} value (SI units)")
        p.add_argument(f"--{ax}-max", default=None, help=f"highest {ax} value (SI units)")
    p.add_argument("--nx", type=int, default=200, help="grid points along x")
    p.add_argument("--ny", type=int, default=200, help="grid points along y")
    _add_speed_options(p)
    p.add_argument("--speed", default=None, metavar="M_PER_S", help="speed in m/s when neither axis is speed")
    p.add_argument("--fixed-load", action="store_true", help="keep F_z fixed on an M_s axis (no F_z = M_s g)")
    p.add_argument("--out", metavar="DIR", default="results/stability_map", help="output directory")
    p.add_argument("--force", action="store_true", help="overwrite files that already exist in DIR")
    p.set_defaults(func=_cmd_stability_map)
