"""Study `damper_tuning`: the smallest shimmy damper over the paper's speed and load range.

Tunes C_psi with optax (eigenvalue objective, feasibility restored by bisection) so that
straight running is stable from 1 to 80 m/s for every load from 7.36 kN to 9.81 kN (the
paper's two sprung masses with F_z = M_s g), then shows the largest real part and the
steady shimmy amplitude against speed before and after.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from ..plot._base import plt, save_figure
from ._common import StudyResult, describe, paper_params, write_csv

NAME = "damper_tuning"
TITLE = "Damper tuning: the smallest shimmy damper"

G = 9.81


def run(out: Path, quick: bool = False) -> StudyResult:
    from .. import NLG5, critical_speeds, sweep, tune_damper

    t0 = time.perf_counter()
    out = Path(out)
    model = NLG5()
    before = paper_params(750.0)
    loads = (750.0 * G, 1000.0 * G)
    res = tune_damper(
        before, 1.0, 80.0, fz_range=loads, margin=0.0, n_speeds=20 if quick else 60, n_check=101 if quick else 401,
        iterations=30 if quick else 200, model=model,
    )
    after = res.params
    fz = np.linspace(*loads, 3)
    curves = {}
    for label, p in (("before", before), ("after", after)):
        batch = p.replace(F_z=fz)
        curves[label] = critical_speeds(batch, 1.0, 80.0, n_grid=120 if quick else 400, model=model)
    speeds = np.linspace(1.0, 80.0, 16 if quick else 120)
    # Both amplitude sweeps in one batched call: the parameter sets before and after as a batch axis.
    both = before.replace(F_z=loads[1], C_psi=np.array([float(before.C_psi), float(after.C_psi)]),
                          K_psi=np.array([float(before.K_psi), float(after.K_psi)]))
    swept = sweep(both, speeds, None, 1, t_final=1.5 if quick else 3.0, progress=False)
    amps = {label: swept.amplitude_rad[:, :, i] for i, label in enumerate(("before", "after"))}

    fig, axes = plt.subplots(1, 2, figsize=(14, 5), constrained_layout=True)
    ax = axes[0]
    for label, ls in (("before", "--"), ("after", "-")):
        cs = curves[label]
        for i, f in enumerate(fz):
            ax.plot(cs.grid, cs.grid_abscissa[i], ls=ls, color=f"C{i}",
                    label=f"{label}: C_psi = {float((before if label == 'before' else after).C_psi):.3g}, "
                          f"F_z = {f / 1e3:.2f} kN")
    ax.axhline(0, color="k", lw=0.8)
    ax.set_xlabel("forward speed V [m/s]")
    ax.set_ylabel("largest real part of the eigenvalues [1/s]")
    ax.set_title("stability margin before and after tuning")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    ax = axes[1]
    for label, ls in (("before", "--"), ("after", "-")):
        ax.plot(speeds * 3.6, amps[label][:, 0], ls=ls, lw=1.8, label=f"{label} (F_z = 9.81 kN)")
    ax.set_xlabel("forward speed [km/h]")
    ax.set_ylabel(r"steady amplitude of $\psi$, final 1 s [rad]")
    ax.set_title("shimmy amplitude before and after tuning")
    ax.grid(alpha=0.3)
    ax.legend()
    save_figure(fig, out / "damper_tuning.png")
    rows = [(e["iteration"], e["objective"], e["C_psi"]) for e in res.log]
    data = write_csv(out / "damper_tuning_log.csv", ["iteration", "objective", "C_psi [N m s/rad]"], rows).name
    findings = {"C_psi": res.C_psi, "K_psi": res.K_psi, "max_real_part": res.max_real_part, "converged": res.converged,
                "iterations": res.iterations}
    md = (
        f"Start: {describe(before)}, which shimmies in the paper's bands. Requirement: largest real part <= 0 "
        "for 1-80 m/s and F_z from "
        f"{loads[0] / 1e3:.2f} to {loads[1] / 1e3:.2f} kN.\n\n"
        f"- Result: **C_psi = {res.C_psi:.5g} N m s/rad** ({'converged' if res.converged else 'NOT converged'}: "
        f"{res.message}); largest real part on the fine check {res.max_real_part:.3g} 1/s at "
        f"{res.worst_speed_mps:.3g} m/s, {res.worst_load_n / 1e3:.3g} kN; {res.iterations} optax iterations.\n"
        "- After tuning the largest steady amplitude over 1-80 m/s is "
        f"{np.nanmax(amps['after']):.2g} rad: "
        "the initial 0.001 rad disturbance, decaying slowly where the margin is near zero "
        f"(before: up to {np.nanmax(amps['before']):.3f} rad of shimmy).\n\n"
        "![damper tuning](damper_tuning.png)"
    )
    return StudyResult(NAME, TITLE, md, ["damper_tuning.png"], [data], findings, time.perf_counter() - t0)
