"""`shimmy-jax cycles`: limit cycles, their continuation in speed, the bifurcation diagram."""

from __future__ import annotations

import sys

import numpy as np

from .._errors import ArgumentError, ShimmyError
from ._common import (
    Output,
    add_model_options,
    add_out_options,
    load_model_and_params,
)

__all__ = ["register"]


def _cmd_cycles(args) -> int:
    from ..analysis._arguments import check_speed_range
    from ..analysis._continuation import continue_cycles
    from ..analysis._critical import critical_speeds
    from ..plot._cycles import plot_bifurcation

    model, params = load_model_and_params(args)
    v_min, v_max = check_speed_range(args.v_min, args.v_max, names=("--v-min", "--v-max"))
    if args.max_points < 3:  # continue_cycles' own limit, checked before the Hopf search
        raise ArgumentError("--max-points", args.max_points, "an integer >= 3")
    from .._checks import check_psi0, parse_number

    psi0 = float(check_psi0(parse_number("--psi0", args.psi0, "real", "rad"), "--psi0"))
    starts = None
    if args.start is not None:
        starts = [parse_number("--start", t.strip(), "positive", "m/s") for t in str(args.start).split(",")]
        for v in starts:
            if not v_min < v < v_max:
                raise ArgumentError("--start", v, f"speeds with --v-min = {v_min:g} < speed < --v-max = {v_max:g}")
    files = ["bifurcation.png", "cycles.csv", "cycles.json"]
    out = Output.open(args, files, command=args.command, optional=True)
    report = critical_speeds(params, v_min, v_max, model=model).report()
    hopf = [(c["speed_mps"], 1.0 / c["frequency_hz"]) for c in report.crossings if c["frequency_hz"] > 0]
    branches, notes = [], []
    if starts is None:
        starts = [0.5 * (lo + hi) for lo, hi in report.unstable_intervals_mps]
    for start in starts:
        try:
            br = continue_cycles(params, start, model=model, v_min=v_min, v_max=v_max, max_points=args.max_points,
                                 psi0=psi0)
        except ShimmyError as exc:
            notes.append(f"no cycle branch found from {start:.4g} m/s: {exc}")
            continue
        branches.append(br)
        notes.append(f"branch from {br.values[0]:.6g} to {br.values[-1]:.6g} m/s, {len(br.cycles)} cycles, "
                     f"peak amplitude {np.max(br.amplitude_rad):.5g} rad, "
                     f"{'all stable' if br.stable.all() else 'with unstable parts'}; ends: {'; '.join(br.end_reasons)}")
        for seg in br.segments():
            notes.append(f"  {'stable' if seg['stable'] else 'unstable'} cycles from {seg['from_value']:.6g} to "
                         f"{seg['to_value']:.6g} m/s, amplitude {seg['amplitude_rad'][0]:.4g}-"
                         f"{seg['amplitude_rad'][1]:.4g} rad")
        for fold in br.fold_points():
            side = (f"; the {fold['stable_side']}-amplitude cycles are the stable ones"
                    if fold["stable_side"] else "")
            notes.append(f"  fold at {fold['value']:.6g} m/s, amplitude {fold['amplitude_rad']:.4g} rad: the branch "
                         f"turns back (edge of a bistable band: a large enough disturbance shimmies, a small one "
                         f"dies){side}")
    result = {"hopf_speeds_mps": [h[0] for h in hopf], "branches": [b.to_json_dict() for b in branches]}
    if out.dir is not None:
        out.figure("bifurcation.png", plot_bifurcation(branches, hopf, v_min, v_max, report.unstable_intervals_mps,
                                                       title=f"{model.name}: limit cycles and straight running"))
        out.csv("cycles.csv", ["branch", "speed [m/s]", "amplitude [rad]", "period [s]", "stable"],
                ([i, repr(float(v)), repr(float(a)), repr(float(t)), int(s)] for i, b in enumerate(branches)
                 for v, a, t, s in zip(b.values, b.amplitude_rad, b.period_s, b.stable)))
        out.data("cycles.json", result)
    if args.json:
        out.emit(result)
    else:
        print(f"Hopf speeds: {', '.join(f'{h[0]:.6g} m/s' for h in hopf) or 'none in range'}")
        for line in notes:
            print(line)
        if not report.unstable_intervals_mps and args.start is None:
            print(f"straight running is stable over {v_min:g}-{v_max:g} m/s: no Hopf point, no shimmy cycle "
                  "branch to follow (with friction or freeplay a cycle may still exist: give --start and --psi0)")
        if out.dir is not None:
            print(f"wrote {out.dir}/")
    n_failed = sum(n.startswith("no cycle branch") for n in notes)
    if n_failed:
        reasons = "; ".join(n.removeprefix("no cycle branch found ") for n in notes if n.startswith("no cycle branch"))
        print(f"shimmy-jax cycles: {n_failed} of {len(starts)} branches could not be started: {reasons}",
              file=sys.stderr)
        return 1
    return 0


def register(sub) -> None:
    p = sub.add_parser(
        "cycles", help="shimmy limit cycles by shooting, continued in speed (bifurcation diagram)",
        description="Find the Hopf points of straight running in [--v-min, --v-max] (m/s), start a shimmy "
        "limit cycle inside each unstable band from a time simulation, converge it by shooting (Newton on the "
        "return map) and follow its branch in speed by pseudo-arclength continuation to the Hopf points. "
        "Amplitudes are the largest |psi - psi_eq| on the cycle, rad; periods in s. Folds (the branch "
        "turning back in speed: the edges of bistable bands that friction and freeplay create) and the stable "
        "and unstable stretches are reported (cycles.json: folds, segments). With --start the branches start "
        "at the given speeds from a simulation from --psi0, also where straight running is linearly stable.",
    )
    add_model_options(p)
    p.add_argument("--v-min", type=float, default=0.5, help="lowest speed, m/s (default: 0.5)")
    p.add_argument("--v-max", type=float, default=90.0, help="highest speed, m/s (default: 90)")
    p.add_argument("--max-points", type=int, default=200, help="cycles per branch at most (default: 200)")
    p.add_argument("--start", default=None, metavar="M_PER_S[,M_PER_S...]",
                   help="start a branch at each of these speeds (default: the middle of every linearly unstable "
                        "band)")
    p.add_argument("--psi0", default="0.01",
                   help="initial torsion angle in rad of the simulation that gives each branch's first cycle "
                        "(default: 0.01; a bistable band needs one above its unstable cycle)")
    p.add_argument("--json", action="store_true", help="print one JSON object and nothing else")
    add_out_options(p, None)
    p.set_defaults(func=_cmd_cycles)
