"""`shimmy-jax bifurcation`: Hopf curves in (speed, a parameter) with their criticality and codim-2 points."""

from __future__ import annotations

from ._common import (
    Output,
    add_model_options,
    add_out_options,
    load_model_and_params,
    translate_errors,
)

__all__ = ["register"]

_FLAGS = {"key": "--y", "y_min": "--y-min", "y_max": "--y-max", "v_min": "--v-min", "v_max": "--v-max",
          "max_points": "--max-points"}


def _cmd_bifurcation(args) -> int:
    from ..analysis.criticality._diagram import bifurcation_diagram
    from ..plot._criticality import plot_bifurcation_plane

    model, params = load_model_and_params(args)
    files = ["bifurcation_plane.png", "bifurcation.json"]
    out = Output.open(args, files, command=args.command, optional=True)
    with translate_errors(_FLAGS):
        diagram = bifurcation_diagram(params, args.y, args.y_min, args.y_max, args.v_min, args.v_max, model=model,
                                      max_points=args.max_points, folds=args.folds)
    result = diagram.to_json_dict()
    if out.dir is not None:
        out.figure("bifurcation_plane.png",
                   plot_bifurcation_plane(diagram, title=f"{model.name}: Hopf curves in (speed, {args.y})"))
        out.data("bifurcation.json", result)
    if args.json:
        out.emit(result)
        return 0
    if not diagram.hopf_curves:
        print(f"no Hopf point of straight running in {args.v_min:g}-{args.v_max:g} m/s x "
              f"{args.y} = {args.y_min:g}-{args.y_max:g}: no Hopf curve to follow")
    for i, c in enumerate(diagram.hopf_curves):
        l1 = [x for x in c["lyapunov_1"] if x is not None]
        kinds = sorted({"supercritical" if x < 0 else "subcritical" for x in l1})
        print(f"Hopf curve {i + 1}: {len(c['speed_mps'])} points, speed {min(c['speed_mps']):.6g}-"
              f"{max(c['speed_mps']):.6g} m/s, {args.y} {min(c['y']):.6g}-{max(c['y']):.6g}; "
              f"{' and '.join(kinds) or 'no criticality'}; ends: {'; '.join(c['end_reasons'])}")
    for p in diagram.points:
        freq = ", ".join(f"{f:.6g}" for f in p["frequency_hz"])
        print(f"{p['type']}: {p['speed_mps']:.10g} m/s, {args.y} = {p['y']:.10g}, {freq} Hz"
              + ("" if p["converged"] else " (refinement did not converge)"))
    for i, c in enumerate(diagram.fold_cycle_curves):
        print(f"fold-of-cycles curve {i + 1}: {len(c['speed_mps'])} points, speed {min(c['speed_mps']):.6g}-"
              f"{max(c['speed_mps']):.6g} m/s, {args.y} {min(c['y']):.6g}-{max(c['y']):.6g}, amplitude "
              f"{min(c['amplitude_rad']):.3g}-{max(c['amplitude_rad']):.3g} rad; ends: {'; '.join(c['end_reasons'])}")
    if args.folds and not diagram.fold_cycle_curves:
        print("no fold of cycles found (no subcritical Hopf point on the lines searched)")
    if out.dir is not None:
        print(f"wrote {out.dir}/")
    return 0


def register(sub) -> None:
    p = sub.add_parser(
        "bifurcation", help="Hopf curves in (speed, a parameter): safe or explosive onset, Bautin and double Hopf",
        description="Follow every Hopf curve of straight running in the plane (speed, --y) by pseudo-arclength "
        "continuation of its defining system, with the frequency and the first Lyapunov coefficient l1 along it "
        "(l1 < 0: supercritical, a gentle onset; l1 > 0: subcritical, a finite shimmy below the critical speed), "
        "and refine its Bautin points (l1 = 0), double-Hopf points (a second pair on the imaginary axis) and folds "
        "(the curve's extreme --y) by Newton. With --json prints {\"parameter\": KEY, \"hopf_curves\": "
        "[{\"speed_mps\", \"y\", \"frequency_hz\", \"lyapunov_1\"}], \"points\": [{\"type\", \"speed_mps\", \"y\", "
        "\"frequency_hz\", \"lyapunov_2\"}], \"fold_cycle_curves\": [{\"speed_mps\", \"y\", "
        "\"amplitude_rad\"}]}; lyapunov_2 is the second Lyapunov coefficient at a Bautin point (null at the "
        "others); fold_cycle_curves is empty without --folds "
        "(the fold-of-cycles curves: where a stable straight run and a shimmy cycle stop coexisting). With "
        "--out DIR writes bifurcation_plane.png and bifurcation.json.",
    )
    add_model_options(p)
    p.add_argument("--y", required=True, metavar="KEY", help="the second parameter (a parameter key)")
    p.add_argument("--y-min", type=float, required=True, help="lowest value of --y, SI units")
    p.add_argument("--y-max", type=float, required=True, help="highest value of --y, SI units")
    p.add_argument("--v-min", type=float, default=0.5, help="lowest speed, m/s (default: 0.5)")
    p.add_argument("--v-max", type=float, default=90.0, help="highest speed, m/s (default: 90)")
    p.add_argument("--max-points", type=int, default=200, help="points per Hopf curve at most (default: 200)")
    p.add_argument("--folds", action="store_true",
                   help="also continue the fold-of-cycles curves (the edge of the bistable region) from the folds of "
                   "cycle branches at subcritical Hopf points; slow (limit cycles by shooting)")
    p.add_argument("--json", action="store_true", help="print one JSON object and nothing else")
    add_out_options(p, None)
    p.set_defaults(func=_cmd_bifurcation)
