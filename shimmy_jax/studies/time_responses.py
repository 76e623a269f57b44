"""Study `time_responses`: the paper's Figs. 5-14.

Time responses and phase portraits of psi, delta, x_t, x_s and the slip angle alpha for
M_s = 1000 kg (F_z = M_s g) at 30 km/h and 100 km/h, on the flat and on the rough runway.
"""

from __future__ import annotations

import time
from pathlib import Path

import jax
import numpy as np

from ..plot._base import plt, save_figure
from ._common import StudyResult, describe, paper_params, write_csv

NAME = "time_responses"
TITLE = "Time responses and phase portraits (paper Figs. 5-14)"

_COORDS = [("psi", r"torsion $\psi$", "rad", "5-6"), ("delta", r"bending $\delta$", "rad", "7-8"),
           ("x_t", r"tire axial $x_t$", "m", "9-10"), ("x_s", r"strut axial $x_s$", "m", "11-12"),
           ("alpha", r"slip angle $\alpha$", "rad", "13-14")]


def run(out: Path, quick: bool = False, seed: int = 0) -> StudyResult:
    from .. import RoughRunway, simulate

    t0 = time.perf_counter()
    out = Path(out)
    params = paper_params(1000.0)
    t_final = 1.0 if quick else 4.0
    rough = RoughRunway().realise(jax.random.PRNGKey(seed))
    cases = []
    for kmh in (30.0, 100.0):
        for label, runway in (("flat", None), ("rough", rough)):
            run_ = simulate(params, kmh / 3.6, runway=runway, t_final=t_final, dt_save=1e-3 if quick else 2.5e-4,
                            throw=False)
            cases.append((kmh, label, run_))
    figures, data, findings = [], [], {}
    for name, label, unit, figs in _COORDS:
        fig, axes = plt.subplots(2, 4, figsize=(15, 6.4), constrained_layout=True)
        for col, (kmh, rw, r) in enumerate(cases):
            x = r[name]
            ax = axes[0, col]
            ax.plot(r.ts, x, lw=0.6, color="C0")
            ax.set_title(f"{kmh:.0f} km/h, {rw} runway ({r.status})", fontsize=10)
            ax.set_xlabel("time t [s]")
            ax.set_ylabel(f"{label} [{unit}]")
            ax.grid(alpha=0.3)
            ax = axes[1, col]
            rate = np.gradient(x, r.ts) if name == "alpha" else r["d" + name]
            ax.plot(x, rate, lw=0.5, color="C3")
            ax.plot(x[0], rate[0], "o", color="k", ms=3)
            ax.set_xlabel(f"{label} [{unit}]")
            ax.set_ylabel(f"rate [{unit}/s]")
            ax.grid(alpha=0.3)
        fig.suptitle(f"{label}: M_s = 1000 kg, F_z = M_s g (paper Figs. {figs}; top: time response, bottom: "
                     "phase portrait)")
        fname = f"time_response_{name}.png"
        save_figure(fig, out / fname)
        figures.append(fname)
    rows = []
    for kmh, rw, r in cases:
        first = r.ts <= 0.25
        last = r.ts >= r.ts[-1] - 0.5
        a0 = float(np.max(np.abs(r["psi"][first])))
        a1 = float(np.max(np.abs(r["psi"][last])))
        rows.append((kmh, rw, r.status, a0, a1))
        findings[f"{kmh:.0f}kmh_{rw}"] = {"status": r.status, "psi_first_0.25s": a0, "psi_last_0.5s": a1,
                                          "growing": a1 > a0}
    data.append(write_csv(out / "time_responses_summary.csv",
                          ["speed [km/h]", "runway", "status", "max|psi| first 0.25 s [rad]",
                           "max|psi| last 0.5 s [rad]"], rows).name)
    table = "\n".join(f"| {kmh:.0f} km/h | {rw} | {st} | {a0:.4g} | {a1:.4g} | {'grows' if a1 > a0 else 'decays'} |"
                      for kmh, rw, st, a0, a1 in rows)
    md = (
        f"M_s = 1000 kg, {describe(params)} (Table 1 as printed is stable at both speeds); psi(0) = 0.001 rad, "
        f"{t_final:g} s runs; "
        f"rough runway: one realisation (seed {seed}) of the very poor runway.\n\n"
        "| speed | runway | status | max abs psi, first 0.25 s [rad] | max abs psi, last 0.5 s [rad] | response |\n"
        "|---|---|---|---|---|---|\n" + table + "\n\n"
        + "\n".join(f"![{n}]({n})" for n in figures)
    )
    return StudyResult(NAME, TITLE, md, figures, data, findings, time.perf_counter() - t0,
                       conclusions=conclusions(findings))


def conclusions(findings: dict) -> list[tuple[str, str, str]]:
    """The paper's conclusions 4 and 5 (Section 5) checked on this study's findings: (conclusion, verdict, evidence)."""
    rows = []
    tr = findings
    flat_ok = (not tr["30kmh_flat"]["growing"]) and tr["100kmh_flat"]["growing"]
    r30, r100 = tr["30kmh_rough"]["psi_last_0.5s"], tr["100kmh_rough"]["psi_last_0.5s"]
    rough_ok = r30 < 0.25 * r100
    verdict = "holds" if flat_ok and rough_ok else ("holds on the flat runway" if flat_ok else "does not hold")
    rows.append(("4. Responses decay in the stable region and diverge in the unstable region.", verdict,
                 "M_s = 1000 kg, max|psi| over the first 0.25 s -> the last 0.5 s: "
                 + "; ".join(f"{k.replace('kmh_', ' km/h, ')}: {v['psi_first_0.25s']:.3g} -> "
                             f"{v['psi_last_0.5s']:.3g} rad" for k, v in tr.items())
                 + ". On the rough runway the stable speed shows a forced vibration that does not decay to "
                 f"zero but stays {r100 / max(r30, 1e-300):.0f}x below the shimmy at 100 km/h"))
    rows.append(("5. Phase portraits spiral inwards when stable and outwards when unstable (onto a limit cycle).",
                 "holds" if flat_ok else "does not hold",
                 "flat runway: the 30 km/h portrait spirals in to the origin, the 100 km/h one out onto the limit "
                 "cycle that the cubic tire law bounds (time-response figures; the limit-cycle branch is in "
                 "the Fig. 4 section)"))
    return rows
