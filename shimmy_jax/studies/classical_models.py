"""Study `classical_models`: the continuation literature's models on the same engine.

The Hopf curve of model T7 in the (speed, F_z) plane from 30 kN to 120 kN by the batched
critical-speed search, with its branch of limit cycles at 50 kN; and model S's critical
speeds against F_z from 8 kN to 20 kN.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from ..plot._base import plt, save_figure
from ._common import StudyResult, write_csv

NAME = "classical_models"
TITLE = "Classical shimmy models (T7 and S) on the same engine"


def _curve_points(crit, loads):
    pts = []
    for i, fz in enumerate(loads):
        for j in np.flatnonzero(crit.valid[i]):
            pts.append((fz, float(crit.speeds[i, j]), crit.mode_names[int(crit.mode[i, j])],
                        "unstable" if crit.direction[i, j] > 0 else "stable"))
    return pts


def run(out: Path, quick: bool = False) -> StudyResult:
    from .. import Somieski, SomieskiParams, Thota7, Thota7Params, hopf_curve
    from ..analysis._continuation import continue_cycles

    t0 = time.perf_counter()
    out = Path(out)
    t7, s = Thota7(), Somieski()
    loads7 = np.linspace(30e3, 120e3, 19 if quick else 91)
    crit7 = hopf_curve(Thota7Params.defaults(), "F_z", loads7, 0.5, 90.0, model=t7)
    loads_s = np.linspace(8e3, 20e3, 13 if quick else 61)
    crit_s = hopf_curve(SomieskiParams.defaults(), "F_z", loads_s, 1.0, 300.0, model=s)
    branch = None
    if not quick:
        branch = continue_cycles(Thota7Params.defaults().replace(F_z=50e3), 30.0, model=t7, v_min=0.5, v_max=90.0,
                                 ds=0.04, ds_max=0.12)

    fig, axes = plt.subplots(1, 3 if branch is not None else 2, figsize=(17 if branch is not None else 12, 5),
                             constrained_layout=True)
    styles = {"torsion": ("C3", "torsion"), "lateral bending": ("C0", "lateral bending"),
              "fore-aft bending": ("C2", "fore-aft bending")}
    for ax, crit, loads, label in ((axes[0], crit7, loads7, "T7"), (axes[1], crit_s, loads_s, "S")):
        pts = _curve_points(crit, loads)
        for mode in sorted({p[2] for p in pts}):
            color, name = styles.get(mode, ("C7", mode))
            for direction, marker in (("unstable", "o"), ("stable", "s")):
                sel = [(v, fz) for fz, v, m, d in pts if m == mode and d == direction]
                if sel:
                    v, fz = np.array(sel).T
                    ax.plot(v, fz / 1e3, marker, color=color, ms=3.5, mfc="none" if direction == "stable" else color,
                            label=f"{name}: becomes {direction}")
        ax.set_xlabel("forward speed V [m/s]")
        ax.set_ylabel("vertical load F_z [kN]")
        ax.set_title(f"model {label}: Hopf curve (critical speeds against load)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="best")
    if branch is not None:
        ax = axes[2]
        st = branch.stable
        ax.plot(branch.values[st], branch.amplitude_rad[st], ".", color="C3", ms=4, label="stable cycle")
        if (~st).any():
            ax.plot(branch.values[~st], branch.amplitude_rad[~st], ".", color="C0", ms=4, label="unstable cycle")
        ax.axhline(0, color="k", lw=1)
        ax.set_xlabel("forward speed V [m/s]")
        ax.set_ylabel(r"amplitude of $\psi$ about the equilibrium [rad]")
        ax.set_title("model T7 at F_z = 50 kN: branch of shimmy cycles")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    save_figure(fig, out / "classical_models.png")
    rows = [("T7", fz, v, m, d) for fz, v, m, d in _curve_points(crit7, loads7)]
    rows += [("S", fz, v, m, d) for fz, v, m, d in _curve_points(crit_s, loads_s)]
    data = write_csv(out / "classical_models_hopf.csv", ["model", "F_z [N]", "critical speed [m/s]", "mode",
                                                         "becomes"], rows).name
    i60 = int(np.argmin(np.abs(loads7 - 60e3)))
    i10 = int(np.argmin(np.abs(loads_s - 10e3)))
    f = {"T7_60kN": [float(v) for v in crit7.speeds[i60][crit7.valid[i60]]],
         "S_10kN": [float(v) for v in crit_s.speeds[i10][crit_s.valid[i10]]]}
    if branch is not None:
        f["T7_50kN_branch"] = [float(branch.values[0]), float(branch.values[-1]), float(np.max(branch.amplitude_rad))]
    md = (
        f"T7: {len(loads7)} loads from 30 to 120 kN, speeds 0.5-90 m/s, in {crit7.run_s:.2f} s (one batched call, "
        f"compile {crit7.compile_s:.1f} s). S: {len(loads_s)} loads from 8 to 20 kN, speeds 1-300 m/s.\n\n"
        f"- T7 at {loads7[i60] / 1e3:.0f} kN: critical speeds {', '.join(f'{v:.6g}' for v in f['T7_60kN'])} m/s "
        "(the reference toolbox: about 1.4, 9.8 and 56 m/s).\n"
        f"- S at {loads_s[i10] / 1e3:.0f} kN: critical speeds {', '.join(f'{v:.6g}' for v in f['S_10kN'])} m/s.\n"
        + (f"- T7 at 50 kN: the cycle branch runs from {f['T7_50kN_branch'][0]:.4f} to {f['T7_50kN_branch'][1]:.4f} "
           f"m/s, peak amplitude {f['T7_50kN_branch'][2]:.4f} rad, "
           f"{'all stable (supercritical Hopf points)' if branch.stable.all() else 'with unstable parts'}.\n"
           if branch is not None else "")
        + "\n![classical models](classical_models.png)"
    )
    return StudyResult(NAME, TITLE, md, ["classical_models.png"], [data], f, time.perf_counter() - t0)
