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

import dataclasses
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


@dataclasses.dataclass
class _GapMap:
    """Questions 1-2: Table 1's gear with freeplay, the steady amplitude over speed and gap."""

    speeds: np.ndarray
    gaps: np.ndarray
    amp_map: np.ndarray
    ratio: np.ndarray
    cycles: np.ndarray
    inside: object
    result: object


@dataclasses.dataclass
class _Friction:
    """Question 3: the standard shimmying case with Coulomb friction, threshold disturbance against speed."""

    speeds: np.ndarray
    psi0s: np.ndarray
    level: float
    threshold: np.ndarray
    report: object
    branch: object
    folds: list
    result: object


@dataclasses.dataclass
class _Damper:
    """Question 4: the smallest C_psi, linear and with a quadratic term, that keeps the freeplay cycle small."""

    c_values: np.ndarray
    n_dv: int
    both: np.ndarray
    quad: np.ndarray
    worst: np.ndarray
    worst_lin: np.ndarray
    worst_quad: np.ndarray
    c_lin: float | None
    c_quad: float | None
    c_linearised: float | None
    result: object


def _gap_map(model, kw: dict, quick: bool) -> _GapMap:
    """Table 1 with freeplay: amplitude over speed and gap, and the linear band inside the largest gap."""
    from .. import NLG5Params, critical_speeds, sweep

    n_v, n_b = (8, 3) if quick else (40, 9)
    speeds = np.linspace(1.0, 80.0, n_v)
    gaps = np.linspace(1.0 / n_b, 1.0, n_b) * DEG
    table1 = NLG5Params.defaults()
    gmap = sweep(table1.replace(psi_freeplay=gaps), speeds, psi0=1e-3, **kw)
    amp_map = gmap.amplitude_rad[:, 0, :]  # (speed, gap)
    ratio = amp_map / gaps[None, :]
    cycles = amp_map > 0.5 * gaps[None, :]
    inside = critical_speeds(table1.replace(psi_freeplay=float(gaps[-1])), 0.5, 80.0, model=model).report()
    return _GapMap(speeds, gaps, amp_map, ratio, cycles, inside, gmap)


def _friction(model, t_final: float, window: float, quick: bool) -> _Friction:
    """Friction in the standard shimmying case: threshold disturbance against speed, and the cycle branch's folds."""
    from .. import NLG5Params, critical_speeds, sweep
    from ..analysis._continuation import continue_cycles

    std = NLG5Params.defaults().replace(K_psi=20000.0, C_psi=15.0).with_load_rule()
    fric = std.replace(M_friction=FRICTION)
    n_f = 8 if quick else 30
    f_speeds = np.linspace(2.0, 70.0, n_f)
    psi0s = np.array([1e-3, 0.01, 0.03, 0.1]) if quick else np.geomspace(1e-3, 0.2, 10)
    fr = sweep(fric, f_speeds, psi0=psi0s, t_final=max(t_final, 3.0), window=window, progress=False, block=BLOCK)
    level = 0.01
    threshold = fr.threshold_disturbance(level)[:, 0]
    fric_report = critical_speeds(fric, 0.5, 90.0, model=model).report()
    branch = None
    if not quick:
        branch = continue_cycles(fric, 30.0, v_min=0.5, v_max=90.0, psi0=0.05, max_points=80)
    folds = branch.fold_points() if branch is not None else []
    return _Friction(f_speeds, psi0s, level, threshold, fric_report, branch, folds, fr)


def _damper(model, kw: dict, quick: bool) -> _Damper:
    """The damper: smallest C_psi with every amplitude over 1-80 m/s below LIMIT, and its linear necessary condition."""
    from .. import NLG5Params, critical_speeds, sweep

    n_c, n_dv = (6, 8) if quick else (12, 30)
    c_values = np.geomspace(15.0, 2000.0, n_c)
    d_speeds = np.linspace(1.0, 80.0, n_dv)
    gear = NLG5Params.defaults().replace(psi_freeplay=GAP_FOR_DAMPER)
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
    lin = critical_speeds(gear.replace(C_psi=c_fine), 1.0, 80.0, n_grid=80, model=model)
    stable_inside = np.all(lin.grid_abscissa < 0, axis=-1)
    good = [i for i in range(c_fine.size) if np.all(stable_inside[i:])]
    c_linearised = float(c_fine[good[0]]) if good else None
    return _Damper(c_values, n_dv, both, quad, worst, worst_lin, worst_quad, c_lin, c_quad, c_linearised, damp)


def _panel_map(fig, ax, g: _GapMap) -> None:
    """(a) The amplitude over speed and gap."""
    mesh = ax.pcolormesh(g.speeds, g.gaps / DEG, (g.amp_map / DEG).T, shading="nearest", cmap="magma")
    fig.colorbar(mesh, ax=ax, label="steady amplitude of psi [deg]")
    ax.set_xlabel("forward speed V [m/s]")
    ax.set_ylabel("half gap b [deg]")
    ax.set_title("(a) Table 1 with freeplay: amplitude over speed and gap")


def _panel_ratio(ax, g: _GapMap) -> None:
    """(b) The amplitude divided by the gap, one line per gap."""
    n_b = g.gaps.size
    for j, b in enumerate(g.gaps):
        ax.plot(g.speeds, g.ratio[:, j], lw=1.2, color=plt.cm.viridis(j / max(n_b - 1, 1)),
                label=f"b = {b / DEG:.2f} deg")
    ax.set_xlabel("forward speed V [m/s]")
    ax.set_ylabel("amplitude / half gap b [-]")
    ax.set_title("(b) cycle amplitude scales with the gap")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2)


def _panel_friction(ax, f: _Friction) -> None:
    """(c) The threshold disturbance against speed, over the cycle branch and its folds."""
    ok = np.isfinite(f.threshold)
    ax.semilogy(f.speeds[ok], f.threshold[ok], "o", color="C3",
                label=f"smallest psi0 that shimmies (steady amplitude > {f.level:g} rad)")
    none = ~ok
    if none.any():
        ax.semilogy(f.speeds[none], np.full(none.sum(), f.psi0s.max()), "x", color="0.4",
                    label=f"no psi0 up to {f.psi0s.max():.2g} rad shimmies")
    if f.branch is not None:
        v = np.asarray(f.branch.values)
        for seg in f.branch.segments():
            i, j = seg["from_index"], seg["to_index"] + 1
            ax.semilogy(v[i:j], f.branch.amplitude_rad[i:j], color="k", lw=1.5, ls="-" if seg["stable"] else "--")
        ax.plot([], [], color="k", label="cycle amplitude, stable (continuation)")
        ax.plot([], [], color="k", ls="--", label="cycle amplitude, unstable")
        for fold in f.folds:
            ax.plot(fold["value"], fold["amplitude_rad"], "s", color="C2", ms=8)
        ax.plot([], [], "s", color="C2", label="fold (edge of the bistable band)")
    ax.set_xlabel("forward speed V [m/s]")
    ax.set_ylabel("initial disturbance psi0 / cycle amplitude [rad]")
    ax.set_title(f"(c) standard case + {FRICTION:g} N m friction: linearly stable, bistable band")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)


def _panel_damper(ax, d: _Damper) -> None:
    """(d) The largest amplitude against C_psi, linear damper and with the quadratic term."""
    ax.loglog(d.c_values, np.maximum(d.worst_lin, 1e-7) / DEG, "o-", label="linear damper C_psi")
    ax.loglog(d.c_values, np.maximum(d.worst_quad, 1e-7) / DEG, "s-",
              label=f"C_psi + C_psi2 = {C_PSI2:g} N m s^2/rad^2")
    ax.axhline(LIMIT / DEG, color="C3", ls=":", label=f"limit {LIMIT / DEG:.3g} deg")
    if d.c_linearised is not None:
        ax.axvline(d.c_linearised, color="0.3", ls="--", lw=1,
                   label=f"inside-gap linearisation stable from {d.c_linearised:.4g} N m s/rad")
    ax.set_xlabel("C_psi [N m s/rad]")
    ax.set_ylabel("largest steady amplitude over 1-80 m/s [deg]")
    ax.set_title(f"(d) damper for b = {GAP_FOR_DAMPER / DEG:g} deg: amplitude against C_psi")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)


def _figure(out: Path, g: _GapMap, f: _Friction, d: _Damper, quick: bool) -> str:
    """The four panels (a)-(d) in one figure."""
    fig, axes = plt.subplots(2, 2, figsize=(14, 10), constrained_layout=True)
    _panel_map(fig, axes[0, 0], g)
    _panel_ratio(axes[0, 1], g)
    _panel_friction(axes[1, 0], f)
    _panel_damper(axes[1, 1], d)
    fig.suptitle("Nose gear with torsional freeplay and friction" + (" (quick sizes)" if quick else ""))
    save_figure(fig, out / "freeplay.png")
    return "freeplay.png"


def _write_data(out: Path, g: _GapMap, f: _Friction, d: _Damper) -> str:
    """One CSV with the three tables: the map, the friction thresholds and the damper's amplitudes."""
    rows = [("map", float(v), float(b), float(a), "", "") for j, b in enumerate(g.gaps)
            for v, a in zip(g.speeds, g.amp_map[:, j])]
    rows += [("friction_threshold", float(v), "", "", float(t), "") for v, t in zip(f.speeds, f.threshold)]
    rows += [("damper", "", "", float(w), float(c), float(q)) for c, q, w in zip(d.both, d.quad, d.worst)]
    return write_csv(out / "freeplay.csv", ["table", "speed [m/s]", "half gap [rad]", "amplitude [rad]",
                                            "psi0 threshold or C_psi [rad or N m s/rad]", "C_psi2 [N m s^2/rad^2]"],
                     rows).name


def _findings(g: _GapMap, f: _Friction, d: _Damper) -> dict:
    """The study's numbers for the summary and the tests."""
    cycles, ratio = g.cycles, g.ratio
    band = [float(g.speeds[cycles[:, -1]].min()), float(g.speeds[cycles[:, -1]].max())] if cycles[:, -1].any() else None
    return {
        "gaps_rad": g.gaps.tolist(),
        "ratio_range": [float(np.nanmin(ratio[cycles])), float(np.nanmax(ratio[cycles]))] if cycles.any() else None,
        "cycle_speeds_largest_gap_mps": band,
        "inside_gap_unstable_mps": g.inside.unstable_intervals_mps,
        "friction_linear_unstable_mps": f.report.unstable_intervals_mps,
        "friction_threshold_rad": [None if not np.isfinite(t) else float(t) for t in f.threshold],
        "friction_folds_mps": [fold["value"] for fold in f.folds],
        "damper_limit_rad": LIMIT,
        "smallest_C_psi_linear": d.c_lin,
        "smallest_C_psi_with_quadratic": d.c_quad,
        "smallest_C_psi_inside_gap_linearisation": d.c_linearised,
        "failed_lanes": int(np.sum(g.result.status != 0) + np.sum(f.result.status != 0)
                            + np.sum(d.result.status != 0)),
    }


def _fmt_band(b):
    """A speed band [lo, hi] in m/s, or "none"."""
    return f"{b[0]:.3g}-{b[1]:.3g} m/s" if b else "none"


def _report(g: _GapMap, f: _Friction, d: _Damper, findings: dict, t_final: float, window: float) -> str:
    """The report section: one paragraph per question, then the figure."""
    def fmt_c(c):
        return f"{c:.4g} N m s/rad" if c is not None else f"none up to {d.c_values[-1]:.4g} N m s/rad"

    gaps, n_c = g.gaps, d.c_values.size
    inside_band = _fmt_band(g.inside.unstable_intervals_mps[0]) if g.inside.unstable_intervals_mps else "no band"
    fric_band = _fmt_band(f.report.unstable_intervals_mps[0]) if f.report.unstable_intervals_mps else "none"
    fold_txt = (", ".join(f"{v:.4g} m/s" for v in findings["friction_folds_mps"]) if f.branch is not None
                else "not computed in the quick run")
    band = findings["cycle_speeds_largest_gap_mps"]
    return (
        f"Runs of {t_final:g} s, amplitude = max |psi| over the final {window:g} s; fused sweeps, "
        f"failed lanes: {findings['failed_lanes']}.\n\n"
        f"**(a, b) Table 1 with freeplay.** Table 1's gear is stable at every speed without freeplay. With a half "
        f"gap b the linearisation at straight running keeps 0.125 % of K_psi (dead-zone slope "
        f"1 - 1/sqrt(1 + 1/400)) and is unstable over {inside_band} "
        f"(b = {gaps[-1] / DEG:.2g} deg). The runs from psi0 = 0.001 rad settle on a cycle (amplitude > b/2) "
        f"over {_fmt_band(band)} for the largest gap; there the amplitude divided by b lies in "
        f"{findings['ratio_range'][0]:.4g}-{findings['ratio_range'][1]:.4g} over all gaps and speeds with a cycle "
        "(exactly proportional to b with c2 = c3 = 0; the tire's cubic term and load dependence bend it "
        "slightly).\n\n" if findings["ratio_range"] else "no cycle found.\n\n"
    ) + (
        f"**(c) Friction: a bistable band.** The standard shimmying case (K_psi = 20000 N m/rad, C_psi = 15 "
        f"N m s/rad, F_z = M_s g) with {FRICTION:g} N m of Coulomb friction (w_f = 0.01 rad/s) is linearly "
        f"stable at every speed (unstable band: {fric_band}): "
        f"friction's linearisation is a damping of M_f / w_f = {FRICTION / 0.01:g} N m s/rad. Large disturbances "
        f"still shimmy: the smallest of {len(f.psi0s)} disturbances from {f.psi0s[0]:g} to {f.psi0s[-1]:g} rad that "
        f"ends above {f.level:g} rad is plotted against speed. Folds of the cycle branch: {fold_txt}.\n\n"
        f"**(d) The damper.** Table 1 with a half gap of {GAP_FOR_DAMPER / DEG:g} deg, runs from psi0 = 2b at "
        f"{d.n_dv} speeds over 1-80 m/s. Smallest C_psi on a grid of {n_c} values from {d.c_values[0]:g} to "
        f"{d.c_values[-1]:g} N m s/rad that keeps every amplitude below {LIMIT / DEG:.3g} deg: linear damper "
        f"{fmt_c(d.c_lin)}; with C_psi2 = {C_PSI2:g} N m s^2/rad^2 {fmt_c(d.c_quad)}. The linearisation inside the "
        f"gap (120 values of C_psi, 80 speeds) is stable at every speed from {fmt_c(d.c_linearised)}: a damper "
        "below that lets small disturbances grow to the freeplay cycle. The quadratic term has no "
        "linearisation at straight running, so it cannot stop the growth inside the gap; it only lowers the "
        "cycle's amplitude.\n\n![freeplay](freeplay.png)"
    )


def run(out: Path, quick: bool = False) -> StudyResult:
    from .. import NLG5 as Model

    t0 = time.perf_counter()
    out = Path(out)
    model = Model()
    t_final, window = (1.5, 0.5) if quick else (3.0, 1.0)
    kw = dict(t_final=t_final, window=window, progress=False, block=BLOCK)
    g = _gap_map(model, kw, quick)
    f = _friction(model, t_final, window, quick)
    d = _damper(model, kw, quick)
    _figure(out, g, f, d, quick)
    data = _write_data(out, g, f, d)
    findings = _findings(g, f, d)
    md = _report(g, f, d, findings, t_final, window)
    return StudyResult(NAME, TITLE, md, ["freeplay.png"], [data], findings, time.perf_counter() - t0)
