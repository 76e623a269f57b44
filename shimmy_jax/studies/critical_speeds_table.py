"""Study `critical_speeds_table`: the paper's reported numbers beside ours.

Three parameter sets: Table 1 as printed (reference equations), Table 1 with the printed
variant of the equations, and the calibrated preset (when this installation ships one),
each for M_s = 750 kg and 1000 kg with F_z = M_s g. Critical speeds from the eigenvalues
(0.5-90 m/s); amplitudes from the limit cycle where the gear shimmies.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from ._common import StudyResult, write_csv

NAME = "critical_speeds_table"
TITLE = "Critical speeds: the paper against shimmy_jax"

PAPER = {750.0: ((54.0, 152.0), 0.045, 0.15), 1000.0: ((33.0, 210.0), 0.18, 0.24)}
G = 9.81
CALIBRATED = "calibrated preset"


def _sets():
    from .. import NLG5, NLG5Params

    sets = [("Table 1 as printed", NLG5(), NLG5Params.defaults(),
             "with K_psi = 1e5 N m/rad and C_psi = 45 N m s/rad the torsional mode (about 50 Hz) keeps a real part "
             "far below zero: the tire's destabilising moment never beats the strut's damping"),
            ("Table 1, printed equations", NLG5(variant="printed"), NLG5Params.defaults(),
             "the printed tire-force sign and load law change the torsional damping by a few 1/s only; still stable")]
    try:
        from .. import preset

        sets.append((CALIBRATED, NLG5(), preset("paper-calibrated"),
                     "parameters fitted to the paper's bands (docs/calibration.md)"))
    except ImportError:
        pass
    return sets


def run(out: Path, quick: bool = False) -> StudyResult:
    from .. import critical_speeds, root_locus
    from ..analysis._continuation import continue_cycles
    from ._shared import calibrated_branch, calibrated_report

    t0 = time.perf_counter()
    out = Path(out)
    rows, md_rows, findings = [], [], {}
    for label, model, base, _ in _sets():
        for m in (750.0, 1000.0):
            p = base.replace(M_s=m).with_load_rule()
            shared = label == CALIBRATED  # analysed once per reproduce run (Fig. 4 draws its branch)
            rep = calibrated_report(m) if shared else critical_speeds(p, 0.5, 90.0, model=model).report()
            loc = root_locus(p, np.linspace(0.5, 90.0, 90), model=model)
            names = loc.mode_names
            tors = np.array([names[d] == "torsion" for d in loc.dominant.ravel()]).reshape(loc.dominant.shape)
            re = np.where(tors, loc.eigenvalues.real, -np.inf)
            tors_max = float(np.max(re))
            band = rep.unstable_intervals_mps
            amp = None
            if band and not quick:
                br = calibrated_branch(m) if shared else continue_cycles(
                    p, 0.5 * (band[0][0] + band[0][1]), model=model, v_max=90.0, ds=0.05, ds_max=0.15)
                amp = float(np.max(br.amplitude_rad))
            (plo, phi), pflat, prough = PAPER[m]
            ours = ", ".join(f"{lo * 3.6:.1f}-{hi * 3.6:.1f}" for lo, hi in band) or "none (stable)"
            findings[f"{label}|{m:.0f}"] = {"critical_speeds_mps": rep.critical_speeds_mps, "band_mps": band,
                                            "max_real_part": rep.max_real_part, "torsion_max_real": tors_max,
                                            "cycle_amplitude": amp}
            rows.append((label, m, plo, phi, ours, rep.max_real_part, tors_max, "" if amp is None else amp, pflat))
            md_rows.append(f"| {label} | {m:.0f} | {plo:.0f}-{phi:.0f} | {ours} | {rep.max_real_part:.3g} | "
                           f"{tors_max:.3g} | {'-' if amp is None else f'{amp:.3f}'} | {pflat} |")
    data = write_csv(out / "critical_speeds_table.csv",
                     ["parameter set", "M_s [kg]", "paper band low [km/h]", "paper band high [km/h]",
                      "our unstable band [km/h]", "max real part [1/s]", "max torsional real part [1/s]",
                      "limit-cycle peak amplitude [rad]", "paper flat amplitude [rad]"], rows).name
    reasons = "\n".join(f"- **{label}**: {why}." for label, _, _, why in _sets())
    md = (
        "F_z = M_s g for both masses; critical speeds from the eigenvalues of straight running over 0.5-90 m/s; "
        "'max real part' is the largest over every mode and speed (the bending mode's -0.5 1/s when nothing is "
        "unstable), 'max torsional real part' the largest real part of the torsional mode over the speeds.\n\n"
        "| parameter set | M_s [kg] | paper band [km/h] | our unstable band [km/h] | max real part [1/s] | "
        "max torsional real part [1/s] | limit-cycle peak amplitude [rad] | paper flat amplitude [rad] |\n"
        "|---|---|---|---|---|---|---|---|\n" + "\n".join(md_rows) + "\n\nWhy they differ:\n\n" + reasons
    )
    return StudyResult(NAME, TITLE, md, [], [data], findings, time.perf_counter() - t0)
