"""Study `freeplay`: torsional freeplay, Coulomb friction and the shimmy damper that cures them.

Four questions about real gears (docs/freeplay.md), each answered by batched nonlinear runs:

1. Table 1's gear, which is linearly stable at every speed, with 0 to 1 degree of half gap:
   the steady amplitude over speed and gap (a map).
2. The cycle amplitude divided by the gap: with the only strong nonlinearity the gap, the
   amplitudes scale with it (exactly so with c2 = c3 = 0, nonlinear-spec.md).
3. The standard shimmying case with Coulomb friction: linearly stable at every speed, yet a
   large disturbance shimmies inside a band (bistable), whose edges are folds of the cycle
   branch; the threshold disturbance against speed.
4. The smallest linear C_psi, alone and with a quadratic (orifice) term, that keeps the
   freeplay cycle below a stated amplitude at every speed from 1 to 80 m/s.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from ..plot._base import plt, save_figure
from ._common import StudyResult, write_csv

NAME = "freeplay"
TITLE = "Freeplay, friction and the damper that keeps them quiet"

DEG = math.pi / 180.0
GAP_FOR_DAMPER = 0.5 * DEG
"""Half gap (rad) of the damper question (a worn torque link: 1 degree of total play)."""
LIMIT = 0.5 * GAP_FOR_DAMPER
"""Amplitude limit of the damper question, rad: half the half gap. A freeplay cycle, where it exists,
sits just outside the gap (amplitude above b), so this asks for no freeplay cycle at all."""
C_PSI2 = 50.0
"""Quadratic damping coefficient of the linear + quadratic damper, N m s^2/rad^2."""
FRICTION = 3.0
"""Coulomb friction torque of the bistability question, N m."""
BLOCK = 64
"""Fused block of every sweep here: one compiled program serves them all."""


def _max_over_speed(amp):
    with np.errstate(all="ignore"):
        return np.nanmax(amp, axis=0)


def run(out: Path, quick: bool = False) -> StudyResult:
    from .. import NLG5 as Model
    from .. import NLG5Params, critical_speeds, sweep
    from ..analysis._cycles import continue_cycles

    t0 = time.perf_counter()
    out = Path(out)
    model = Model()
    t_final, window = (1.5, 0.5) if quick else (3.0, 1.0)
    kw = dict(t_final=t_final, window=window, progress=False, block=BLOCK)

    # 1-2: Table 1 with freeplay, amplitude over speed and gap
    n_v, n_b = (8, 3) if quick else (40, 9)
    speeds = np.linspace(1.0, 80.0, n_v)
    gaps = np.linspace(1.0 / n_b, 1.0, n_b) * DEG
    table1 = NLG5Params.defaults()
    gmap = sweep(table1.replace(psi_freeplay=gaps), speeds, psi0=1e-3, **kw)
    amp_map = gmap.amplitude_rad[:, 0, :]  # (speed, gap)
    ratio = amp_map / gaps[None, :]
    cycles = amp_map > 0.5 * gaps[None, :]
    inside = critical_speeds(model, table1.replace(psi_freeplay=float(gaps[-1])), 0.5, 80.0).report()

    # 3: friction in the standard shimmying case: threshold disturbance against speed
    std = NLG5Params.defaults().replace(K_psi=20000.0, C_psi=15.0).with_load_rule()
    fric = std.replace(M_friction=FRICTION)
    n_f = 8 if quick else 30
    f_speeds = np.linspace(2.0, 70.0, n_f)
    psi0s = np.array([1e-3, 0.01, 0.03, 0.1]) if quick else np.geomspace(1e-3, 0.2, 10)
    fr = sweep(fric, f_speeds, psi0=psi0s, t_final=max(t_final, 3.0), window=window, progress=False, block=BLOCK)
    level = 0.01
    threshold = fr.threshold_disturbance(level)[:, 0]
    fric_report = critical_speeds(model, fric, 0.5, 90.0).report()
    branch = None
    if not quick:
        branch = continue_cycles(fric, 30.0, v_min=0.5, v_max=90.0, psi0=0.05, max_points=80)
    folds = branch.fold_points() if branch is not None else []

    # 4: the damper: smallest C_psi with every amplitude over 1-80 m/s below LIMIT
    n_c, n_dv = (6, 8) if quick else (12, 30)
    c_values = np.geomspace(15.0, 2000.0, n_c)
    d_speeds = np.linspace(1.0, 80.0, n_dv)
    gear = table1.replace(psi_freeplay=GAP_FOR_DAMPER)
    both = np.concatenate([c_values, c_values])
    quad = np.concatenate([np.zeros(n_c), np.full(n_c, C_PSI2)])
    damp = sweep(gear.replace(C_psi=both, C_psi2=quad), d_speeds, psi0=2 * GAP_FOR_DAMPER, **kw)
    worst = _max_over_speed(damp.amplitude_rad[:, 0, :])  # (2 n_c,)
    worst_lin, worst_quad = worst[:n_c], worst[n_c:]

    def smallest(w):
        ok = np.flatnonzero(w < LIMIT)
        # the smallest C_psi of the grid from which every larger one passes too
        good = [i for i in ok if np.all(w[i:] < LIMIT)]
        return float(c_values[good[0]]) if good else None

    c_lin, c_quad = smallest(worst_lin), smallest(worst_quad)
    # The linear necessary condition: the linearisation inside the gap stable over 1-80 m/s (no growth
    # from small disturbances), on a fine C_psi grid in one batched eigenvalue call.
    c_fine = np.geomspace(15.0, 2000.0, 120)
    lin = critical_speeds(model, gear.replace(C_psi=c_fine), 1.0, 80.0, n_grid=80)
    stable_inside = np.all(lin.grid_abscissa < 0, axis=-1)
    good = [i for i in range(c_fine.size) if np.all(stable_inside[i:])]
    c_linearised = float(c_fine[good[0]]) if good else None

    # ----- figure ------------------------------------------------------------------------------------
    fig, axes = plt.subplots(2, 2, figsize=(14, 10), constrained_layout=True)
    ax = axes[0, 0]
    mesh = ax.pcolormesh(speeds, gaps / DEG, (amp_map / DEG).T, shading="nearest", cmap="magma")
    fig.colorbar(mesh, ax=ax, label="steady amplitude of psi [deg]")
    ax.set_xlabel("forward speed V [m/s]")
    ax.set_ylabel("half gap b [deg]")
    ax.set_title("(a) Table 1 with freeplay: amplitude over speed and gap")
    ax = axes[0, 1]
    for j, b in enumerate(gaps):
        ax.plot(speeds, ratio[:, j], lw=1.2, color=plt.cm.viridis(j / max(n_b - 1, 1)), label=f"b = {b / DEG:.2f} deg")
    ax.set_xlabel("forward speed V [m/s]")
    ax.set_ylabel("amplitude / half gap b [-]")
    ax.set_title("(b) cycle amplitude scales with the gap")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    ax = axes[1, 0]
    ok = np.isfinite(threshold)
    ax.semilogy(f_speeds[ok], threshold[ok], "o", color="C3",
                label=f"smallest psi0 that shimmies (steady amplitude > {level:g} rad)")
    none = ~ok
    if none.any():
        ax.semilogy(f_speeds[none], np.full(none.sum(), psi0s.max()), "x", color="0.4",
                    label=f"no psi0 up to {psi0s.max():.2g} rad shimmies")
    if branch is not None:
        v = np.asarray(branch.values)
        for seg in branch.segments():
            i, j = seg["from_index"], seg["to_index"] + 1
            ax.semilogy(v[i:j], branch.amplitude_rad[i:j], color="k", lw=1.5, ls="-" if seg["stable"] else "--")
        ax.plot([], [], color="k", label="cycle amplitude, stable (continuation)")
        ax.plot([], [], color="k", ls="--", label="cycle amplitude, unstable")
        for f in folds:
            ax.plot(f["value"], f["amplitude_rad"], "s", color="C2", ms=8)
        ax.plot([], [], "s", color="C2", label="fold (edge of the bistable band)")
    ax.set_xlabel("forward speed V [m/s]")
    ax.set_ylabel("initial disturbance psi0 / cycle amplitude [rad]")
    ax.set_title(f"(c) standard case + {FRICTION:g} N m friction: linearly stable, bistable band")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    ax = axes[1, 1]
    ax.loglog(c_values, np.maximum(worst_lin, 1e-7) / DEG, "o-", label="linear damper C_psi")
    ax.loglog(c_values, np.maximum(worst_quad, 1e-7) / DEG, "s-", label=f"C_psi + C_psi2 = {C_PSI2:g} N m s^2/rad^2")
    ax.axhline(LIMIT / DEG, color="C3", ls=":", label=f"limit {LIMIT / DEG:.3g} deg")
    if c_linearised is not None:
        ax.axvline(c_linearised, color="0.3", ls="--", lw=1,
                   label=f"inside-gap linearisation stable from {c_linearised:.4g} N m s/rad")
    ax.set_xlabel("C_psi [N m s/rad]")
    ax.set_ylabel("largest steady amplitude over 1-80 m/s [deg]")
    ax.set_title(f"(d) damper for b = {GAP_FOR_DAMPER / DEG:g} deg: amplitude against C_psi")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    fig.suptitle("Nose gear with torsional freeplay and friction" + (" (quick sizes)" if quick else ""))
    save_figure(fig, out / "freeplay.png")

    rows = [("map", float(v), float(b), float(a), "", "") for j, b in enumerate(gaps)
            for v, a in zip(speeds, amp_map[:, j])]
    rows += [("friction_threshold", float(v), "", "", float(t), "") for v, t in zip(f_speeds, threshold)]
    rows += [("damper", "", "", float(w), float(c), float(q)) for c, q, w in zip(both, quad, worst)]
    data = write_csv(out / "freeplay.csv", ["table", "speed [m/s]", "half gap [rad]", "amplitude [rad]",
                                            "psi0 threshold or C_psi [rad or N m s/rad]", "C_psi2 [N m s^2/rad^2]"],
                     rows).name

    band = [float(speeds[cycles[:, -1]].min()), float(speeds[cycles[:, -1]].max())] if cycles[:, -1].any() else None
    findings = {
        "gaps_rad": gaps.tolist(),
        "ratio_range": [float(np.nanmin(ratio[cycles])), float(np.nanmax(ratio[cycles]))] if cycles.any() else None,
        "cycle_speeds_largest_gap_mps": band,
        "inside_gap_unstable_mps": inside.unstable_intervals_mps,
        "friction_linear_unstable_mps": fric_report.unstable_intervals_mps,
        "friction_threshold_rad": [None if not np.isfinite(t) else float(t) for t in threshold],
        "friction_folds_mps": [f["value"] for f in folds],
        "damper_limit_rad": LIMIT,
        "smallest_C_psi_linear": c_lin,
        "smallest_C_psi_with_quadratic": c_quad,
        "smallest_C_psi_inside_gap_linearisation": c_linearised,
        "failed_lanes": int(np.sum(gmap.status != 0) + np.sum(fr.status != 0) + np.sum(damp.status != 0)),
    }

    def fmt_c(c):
        return f"{c:.4g} N m s/rad" if c is not None else f"none up to {c_values[-1]:.4g} N m s/rad"

    def fmt_band(b):
        return f"{b[0]:.3g}-{b[1]:.3g} m/s" if b else "none"

    inside_band = fmt_band(inside.unstable_intervals_mps[0]) if inside.unstable_intervals_mps else "no band"
    fric_band = fmt_band(fric_report.unstable_intervals_mps[0]) if fric_report.unstable_intervals_mps else "none"
    fold_txt = (", ".join(f"{v:.4g} m/s" for v in findings["friction_folds_mps"]) if branch is not None
                else "not computed in the quick run")
    md = (
        f"Runs of {t_final:g} s, amplitude = max |psi| over the final {window:g} s; fused sweeps, "
        f"failed lanes: {findings['failed_lanes']}.\n\n"
        f"**(a, b) Table 1 with freeplay.** Table 1's gear is stable at every speed without freeplay. With a half "
        f"gap b the linearisation at straight running keeps 0.125 % of K_psi (dead-zone slope "
        f"1 - 1/sqrt(1 + 1/400)) and is unstable over {inside_band} "
        f"(b = {gaps[-1] / DEG:.2g} deg). The runs from psi0 = 0.001 rad settle on a cycle (amplitude > b/2) "
        f"over {fmt_band(band)} for the largest gap; there the amplitude divided by b lies in "
        f"{findings['ratio_range'][0]:.4g}-{findings['ratio_range'][1]:.4g} over all gaps and speeds with a cycle "
        "(exactly proportional to b with c2 = c3 = 0; the tire's cubic term and load dependence bend it "
        "slightly).\n\n" if findings["ratio_range"] else "no cycle found.\n\n"
    ) + (
        f"**(c) Friction: a bistable band.** The standard shimmying case (K_psi = 20000 N m/rad, C_psi = 15 "
        f"N m s/rad, F_z = M_s g) with {FRICTION:g} N m of Coulomb friction (w_f = 0.01 rad/s) is linearly "
        f"stable at every speed (unstable band: {fric_band}): "
        f"friction's linearisation is a damping of M_f / w_f = {FRICTION / 0.01:g} N m s/rad. Large disturbances "
        f"still shimmy: the smallest of {len(psi0s)} disturbances from {psi0s[0]:g} to {psi0s[-1]:g} rad that ends "
        f"above {level:g} rad is plotted against speed. Folds of the cycle branch: {fold_txt}.\n\n"
        f"**(d) The damper.** Table 1 with a half gap of {GAP_FOR_DAMPER / DEG:g} deg, runs from psi0 = 2b at "
        f"{n_dv} speeds over 1-80 m/s. Smallest C_psi on a grid of {n_c} values from {c_values[0]:g} to "
        f"{c_values[-1]:g} N m s/rad that keeps every amplitude below {LIMIT / DEG:.3g} deg: linear damper "
        f"{fmt_c(c_lin)}; with C_psi2 = {C_PSI2:g} N m s^2/rad^2 {fmt_c(c_quad)}. The linearisation inside the "
        f"gap (120 values of C_psi, 80 speeds) is stable at every speed from {fmt_c(c_linearised)}: a damper "
        "below that lets small disturbances grow to the freeplay cycle. The quadratic term has no "
        "linearisation at straight running, so it cannot stop the growth inside the gap; it only lowers the "
        "cycle's amplitude.\n\n![freeplay](freeplay.png)"
    )
    return StudyResult(NAME, TITLE, md, ["freeplay.png"], [data], findings, time.perf_counter() - t0)
