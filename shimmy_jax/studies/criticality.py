"""Study `criticality`: is the onset of shimmy safe (supercritical) or explosive (subcritical)?

The standard shimmying case (Table 1 with K_psi = 20000 N m/rad, C_psi = 15 N m s/rad, M_s = 750 kg,
F_z = M_s g): the first Lyapunov coefficient at both Hopf points, and its value against the Coulomb
friction torque M_friction (friction_smoothing 1 rad/s) at the onset, where it changes sign (a
Bautin point). Without `--quick` also the Hopf curves in (speed, M_friction) with their refined
Bautin points and their second Lyapunov coefficients, and the seven-state model in (speed, F_z) with
its Hopf loop, double-Hopf points and folds, against the AUTO loop of the peer-model notes (torsional
shimmy from about 9.8 to 56 m/s at 60 kN). Quick: a few Hopf points (one compilation of the Hopf kernel).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from ._common import StudyResult, write_csv

NAME = "criticality"
TITLE = "Criticality: safe or explosive onset"
FRICTION_SMOOTHING = 1.0
"""rad/s: friction reaches 76 % of M_friction at a torsion rate of 1 rad/s (the default 0.01 rad/s makes
the friction's cubic term, M_friction / (3 w_f^3), dominate any cycle of visible size)."""


def _standard():
    from .. import NLG5Params

    return NLG5Params.defaults().replace(K_psi=20000.0, C_psi=15.0, M_s=750.0).with_load_rule()


def _scan(params, values):
    """(Hopf speed, l1, criticality) at the onset (the first crossing) for each M_friction, in one batch."""
    from .. import critical_speeds

    batch = critical_speeds(params.replace(M_friction=np.asarray(values, float)), 0.5, 90.0)
    rows = []
    for i, m in enumerate(values):
        c = batch.report(i).crossings[0]
        rows.append((float(m), c["speed_mps"], c["lyapunov_1"], c["criticality"]))
    return rows


def _side(l2) -> str:
    if l2 is None:
        return "l2 not available"
    return ("the fold-of-cycles curve leaves on the subcritical side (a bistable band opens there)" if l2 < 0
            else "the fold-of-cycles curve leaves on the supercritical side")


def _full(out, params, figures, findings, lines):
    from .. import Thota7, bifurcation_diagram, critical_speeds
    from ..plot._base import save_figure
    from ..plot._criticality import plot_bifurcation_plane

    nlg5 = bifurcation_diagram(params, "M_friction", 0.0, 0.5, 0.5, 90.0, ds=0.03, n_lines=1)
    save_figure(plot_bifurcation_plane(nlg5, title="nlg5: Hopf curves in (speed, M_friction)",
                                       y_label="M_friction [N m]"), out / "criticality_nlg5.png")
    figures.append("criticality_nlg5.png")
    bautin = [p for p in nlg5.points if p["type"] == "bautin"]
    findings["nlg5_bautin"] = [[p["speed_mps"], p["y"]] for p in bautin]
    findings["nlg5_bautin_lyapunov_2"] = [p["lyapunov_2"] for p in bautin]
    lines += [f"- nlg5 Bautin point: {p['speed_mps']:.8g} m/s at M_friction = {p['y']:.8g} N m (refined on the "
              f"curve), l2 = {p['lyapunov_2']:.5g}: " + _side(p["lyapunov_2"]) for p in bautin]
    t7 = bifurcation_diagram(None, "F_z", 20e3, 200e3, 0.5, 90.0, model=Thota7(), ds=0.03)
    save_figure(plot_bifurcation_plane(t7, title="thota7: Hopf curves in (speed, F_z)", y_label="F_z [N]"),
                out / "criticality_thota7.png")
    figures.append("criticality_thota7.png")
    findings["thota7_points"] = [[p["type"], p["speed_mps"], p["y"], p["lyapunov_2"]] for p in t7.points]
    for p in t7.points:
        lines.append(f"- thota7 {p['type'].replace('_', ' ')}: {p['speed_mps']:.8g} m/s, F_z = {p['y']:.8g} N, "
                     + ", ".join(f"{f:.5g}" for f in p["frequency_hz"]) + " Hz"
                     + (f", l2 = {p['lyapunov_2']:.5g}" if p["lyapunov_2"] is not None else ""))
    at60 = critical_speeds(Thota7().Params.defaults().replace(F_z=60e3), 0.5, 90.0,
                           model=Thota7()).report(lyapunov=False)
    torsion = [c["speed_mps"] for c in at60.crossings if c["mode"] == "torsion"]
    findings["thota7_torsion_60kN"] = torsion
    lines.append("- thota7 at F_z = 60 kN: torsional shimmy from " + " to ".join(f"{v:.4g}" for v in torsion)
                 + " m/s (AUTO loop of the peer-model notes: about 9.8 to 56 m/s)")


def run(out: Path, quick: bool = False) -> StudyResult:
    from .. import critical_speeds
    from ..plot._base import save_figure
    from ..plot._criticality import plot_lyapunov_scan

    t0 = time.perf_counter()
    out = Path(out)
    params = _standard()
    report = critical_speeds(params, 0.5, 90.0).report()
    findings = {"standard_crossings": [[c["speed_mps"], c["lyapunov_1"], c["criticality"]] for c in report.crossings]}
    lines = [f"- standard case, Hopf point at {c['speed_mps']:.6g} m/s ({c['frequency_hz']:.4g} Hz): "
             f"l1 = {c['lyapunov_1']:.4g}, {c['criticality']}" for c in report.crossings]
    fric = params.replace(friction_smoothing=FRICTION_SMOOTHING)
    values = np.linspace(0.0, 0.08, 5 if quick else 17)
    rows = _scan(fric, values)
    data = [write_csv(out / "criticality_friction.csv", ["M_friction [N m]", "Hopf speed [m/s]", "l1", "criticality"],
                      rows).name]
    save_figure(plot_lyapunov_scan([r[0] for r in rows], [r[1] for r in rows], [r[2] for r in rows],
                                   x_label="M_friction [N m]", title="onset of the standard case with friction"),
                out / "criticality_friction.png")
    figures = ["criticality_friction.png"]
    l1 = np.array([r[2] for r in rows])
    change = np.flatnonzero(np.diff(np.sign(l1)) != 0)
    findings["friction_subcritical_from_Nm"] = float(values[change[0] + 1]) if change.size else None
    lines.append(f"- with friction (friction_smoothing {FRICTION_SMOOTHING:g} rad/s) the onset turns subcritical "
                 + (f"between M_friction = {values[change[0]]:.3g} and {values[change[0] + 1]:.3g} N m"
                    if change.size else "nowhere on the scan"))
    if not quick:
        _full(out, fric, figures, findings, lines)
    md = ("l1 < 0: a small stable cycle grows gently from the critical speed (safe); l1 > 0: a finite shimmy "
          "coexists with stable straight running below it (explosive). See docs/criticality.md.\n\n"
          + "\n".join(lines) + "\n\n" + "\n".join(f"![{f}]({f})" for f in figures))
    return StudyResult(NAME, TITLE, md, figures, data, findings, time.perf_counter() - t0)
