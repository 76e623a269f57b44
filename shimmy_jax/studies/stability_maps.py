"""Study `stability_maps`: where the gear shimmies, over speed and sprung mass or damping.

Maps of the largest real part of the eigenvalues of straight running over speed x M_s
(with F_z = M_s g) and speed x C_psi, each with its Hopf curve, and the root locus
(real part and frequency of every mode against speed) of the shimmying gear.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from ._common import StudyResult, describe, paper_params, write_csv

NAME = "stability_maps"
TITLE = "Stability maps and root locus"


def run(out: Path, quick: bool = False) -> StudyResult:
    from .. import NLG5, critical_speeds, hopf_curve, root_locus, stability_map
    from ..plot._base import save_figure
    from ..plot._stability import plot_root_locus, plot_stability_map

    t0 = time.perf_counter()
    out = Path(out)
    model = NLG5()
    params = paper_params(750.0)
    n = 40 if quick else 160
    speeds = np.linspace(0.5, 90.0, n)
    figures, data, findings, lines = [], [], {}, []
    for y, values in (("M_s", np.linspace(500.0, 1300.0, n)), ("C_psi", np.linspace(0.0, 120.0, n))):
        smap = stability_map(params, "speed", speeds, y, values, model=model)
        hopf = hopf_curve(params, y, values, 0.5, 90.0, model=model)
        fig = plot_stability_map(smap, hopf=hopf, title=f"speed x {y}" + (" (F_z = M_s g)" if y == "M_s" else ""))
        fname = f"stability_map_speed_{y}.png"
        save_figure(fig, out / fname)
        figures.append(fname)
        rows = [(yy, v, smap.max_real_part[i, j]) for i, yy in enumerate(values) for j, v in enumerate(speeds)]
        data.append(write_csv(out / f"stability_map_speed_{y}.csv", [f"{y} [{smap.units[1]}]", "speed [m/s]",
                                                                       "max real part [1/s]"], rows).name)
        unstable = smap.max_real_part > 0
        share = float(np.mean(unstable))
        findings[f"unstable_share_{y}"] = share
        if y == "C_psi":
            # Smallest damping on the grid that is stable at every speed of the map.
            ok = ~unstable.any(axis=1)
            findings["min_stable_C_psi_grid"] = float(values[np.argmax(ok)]) if ok.any() else None
        lines.append(f"- speed x {y}: {n} x {n} grid in {smap.run_s:.2f} s (compile {smap.compile_s:.1f} s); "
                     f"unstable on {share * 100:.1f} % of the map.")
    locus_speeds = np.linspace(0.5, 90.0, 60 if quick else 240)
    locus = root_locus(params, locus_speeds, model=model)
    report = critical_speeds(params, 0.5, 90.0, model=model).report()
    save_figure(plot_root_locus(locus, report, title="root locus, M_s = 750 kg, F_z = M_s g"), out / "root_locus.png")
    figures.append("root_locus.png")
    findings["critical_speeds_750"] = report.critical_speeds_mps
    c_min = findings.get("min_stable_C_psi_grid")
    md = (
        f"Gear: M_s = 750 kg, {describe(params)}, unless an axis varies it (on the M_s axis F_z = M_s g follows "
        "the mass).\n\n" + "\n".join(lines) + "\n"
        + "- Critical speeds at 750 kg: "
        + ", ".join(f"{v:.4f} m/s ({v * 3.6:.1f} km/h)" for v in report.critical_speeds_mps) + ".\n"
        + (f"- On the C_psi map the smallest grid damping stable at every speed in 0.5-90 m/s is {c_min:.3g} N m s/rad "
           "(the tuned value is in the damper-tuning section).\n" if c_min is not None else "")
        + "\n" + "\n".join(f"![{f}]({f})" for f in figures)
    )
    return StudyResult(NAME, TITLE, md, figures, data, findings, time.perf_counter() - t0)
