"""Study `fig4_amplitude_vs_speed`: the paper's Fig. 4, with the limit-cycle branch beside it.

Steady shimmy amplitude (largest |psi| over the final second of a run from psi(0) =
0.001 rad) against speed for M_s = 750 kg and 1000 kg with F_z = M_s g, on the flat runway
and on the rough runway (mean and 10-90 % band over the realisations), with the critical
speeds from the eigenvalues marked and the stable limit-cycle amplitude from continuation.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from ..plot._base import plt, save_figure
from ._common import StudyResult, describe, paper_params, write_csv

NAME = "fig4_amplitude_vs_speed"
TITLE = "Shimmy amplitude against speed (paper Fig. 4)"

G = 9.81
THRESHOLD = 0.01
"""Amplitude (rad, ten times the initial disturbance) above which a run counts as shimmying."""


def _band(speeds, amp, threshold=THRESHOLD):
    idx = np.flatnonzero(amp > threshold)
    return (float(speeds[idx[0]]), float(speeds[idx[-1]])) if idx.size else None


def run(out: Path, quick: bool = False, seed: int = 0) -> StudyResult:
    from .. import NLG5, RoughRunway, critical_speeds, sweep
    from ._shared import calibrated_branch

    t0 = time.perf_counter()
    out = Path(out)
    masses = np.array([750.0, 1000.0])
    base = paper_params(1000.0)
    params = base.replace(M_s=masses, F_z=masses * G)
    n_v, n_r, t_final = (24, 4, 2.0) if quick else (100, 16, 3.0)
    speeds = np.linspace(0.5, 80.0, n_v)
    flat = sweep(params, speeds, None, 1, t_final=t_final, window=1.0, progress=False)
    rough = sweep(params, speeds, RoughRunway(), n_r, seed=seed, t_final=t_final, window=1.0, progress=False)
    crit = critical_speeds(params, 0.5, 80.0, model=NLG5())
    reports = [crit.report(i) for i in range(len(masses))]
    # The calibrated gear's branches, continued once per reproduce run (the critical-speed table reads them too).
    branches = [] if quick else [calibrated_branch(float(m)) for m in masses]

    fig, axes = plt.subplots(1, 2, figsize=(14, 5.2), constrained_layout=True, sharey=True)
    findings, rows = {}, []
    for i, (m, ax) in enumerate(zip(masses, axes)):
        a_flat = flat.amplitude_rad[:, 0, i]
        a_rough = rough.amplitude_rad[:, :, i]
        mean = np.nanmean(a_rough, axis=1)
        lo, hi = np.nanpercentile(a_rough, 10, axis=1), np.nanpercentile(a_rough, 90, axis=1)
        kmh = speeds * 3.6
        ax.fill_between(kmh, lo, hi, color="C1", alpha=0.25, label=f"rough runway, 10-90 % of {n_r} runs")
        ax.plot(kmh, mean, color="C1", lw=1.8, label="rough runway, mean")
        ax.plot(kmh, a_flat, color="C0", lw=1.8, label="flat runway")
        br = branches[i] if branches else None
        if br is not None:
            ax.plot(np.asarray(br.values) * 3.6, br.amplitude_rad, color="k", lw=1.2, ls="--",
                    label="limit cycle (continuation)")
        for c in reports[i].crossings:
            ax.axvline(c["speed_mps"] * 3.6, color="C3", lw=1, ls=":")
            ax.annotate(f"{c['speed_mps'] * 3.6:.1f} km/h", (c["speed_mps"] * 3.6, 0), rotation=90, fontsize=8,
                        xytext=(3, 5), textcoords="offset points", color="C3")
        ax.plot([], [], color="C3", ls=":", label="critical speeds (eigenvalues)")
        ax.set_title(f"M_s = {m:.0f} kg, F_z = M_s g = {m * G / 1000:.2f} kN")
        ax.set_xlabel("forward speed [km/h]")
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
        key = f"{m:.0f}"
        band_eig = reports[i].unstable_intervals_mps[0] if reports[i].unstable_intervals_mps else None
        bf, brr = _band(speeds, a_flat), _band(speeds, mean)
        findings[f"band_{key}"] = band_eig
        findings[f"peak_flat_{key}"] = float(np.nanmax(a_flat))
        findings[f"peak_rough_{key}"] = float(np.nanmax(mean))
        findings[f"band_flat_sim_{key}"] = bf
        findings[f"band_rough_sim_{key}"] = brr
        for j, v in enumerate(speeds):
            rows.append((m, v, v * 3.6, a_flat[j], mean[j], lo[j], hi[j]))
    axes[0].set_ylabel(r"steady amplitude of $\psi$ over the final 1 s [rad]")
    fig.suptitle(f"Shimmy amplitude against speed ({t_final:g} s runs from psi(0) = 0.001 rad)")
    save_figure(fig, out / "fig4_amplitude_vs_speed.png")
    data = write_csv(out / "fig4_amplitude_vs_speed.csv",
                     ["M_s [kg]", "speed [m/s]", "speed [km/h]", "flat amplitude [rad]", "rough mean amplitude [rad]",
                      "rough p10 [rad]", "rough p90 [rad]"], rows).name
    failed = int(np.sum(flat.status != 0) + np.sum(rough.status != 0))

    def fmt(b):
        return f"{b[0] * 3.6:.1f}-{b[1] * 3.6:.1f} km/h" if b else "none"

    table = "\n".join(
        f"| {m:.0f} kg | {fmt(findings[f'band_{m:.0f}'])} | {fmt(findings[f'band_flat_sim_{m:.0f}'])} | "
        f"{fmt(findings[f'band_rough_sim_{m:.0f}'])} | {findings[f'peak_flat_{m:.0f}']:.4f} | "
        f"{findings[f'peak_rough_{m:.0f}']:.4f} | {paper} |"
        for m, paper in zip(masses, ("54-152 km/h, 0.045 / 0.15 rad", "33-210 km/h, 0.18 / 0.24 rad")))
    md = (
        f"{n_v} speeds from 0.5 to 80 m/s, {t_final:g} s runs, amplitude = max |psi| over the final 1 s; rough "
        f"runway: {n_r} realisations (seed {seed}) of the very poor runway. Gear: {describe(base)}. "
        f"Sweep run time {flat.run_s + rough.run_s:.1f} s "
        f"(compile {flat.compile_s + rough.compile_s:.1f} s); failed lanes: {failed}.\n\n"
        f"| M_s | unstable band (eigenvalues) | band, flat runs (amplitude > {THRESHOLD} rad) | band, rough runs "
        "(mean > threshold) | peak amplitude flat [rad] | peak mean amplitude rough [rad] | "
        "paper (band, flat / rough) |\n"
        "|---|---|---|---|---|---|---|\n" + table + "\n\n"
        "Near the band edges the runs have not reached their limit cycle when they end, so the time-simulation "
        "amplitude falls below the limit-cycle amplitude (dashed) there: the paper's amplitudes depend on how "
        "long it ran.\n\n![fig4](fig4_amplitude_vs_speed.png)"
    )
    return StudyResult(NAME, TITLE, md, ["fig4_amplitude_vs_speed.png"], [data], findings, time.perf_counter() - t0,
                       conclusions=conclusions(findings))


def conclusions(findings: dict) -> list[tuple[str, str, str]]:
    """The paper's conclusions 1-3 (Section 5) checked on this study's findings: (conclusion, verdict, evidence)."""
    rows = []
    f4 = findings
    b750, b1000 = f4.get("band_750"), f4.get("band_1000")
    if b750 and b1000:
        w750, w1000 = b750[1] - b750[0], b1000[1] - b1000[0]
        rows.append(("1. The critical velocity region widens when M_s increases.",
                     "holds" if w1000 > w750 else "does not hold",
                     f"unstable band {b750[0] * 3.6:.1f}-{b750[1] * 3.6:.1f} km/h for 750 kg, "
                     f"{b1000[0] * 3.6:.1f}-{b1000[1] * 3.6:.1f} km/h for 1000 kg (eigenvalues, F_z = M_s g)"))
    a750, a1000 = f4.get("peak_flat_750"), f4.get("peak_flat_1000")
    if a750 is not None and a1000 is not None:
        rows.append(("2. The shimmy amplitude increases with M_s.",
                     "holds" if a1000 > a750 else "does not hold",
                     f"peak steady amplitude on the flat runway {a750:.4f} rad (750 kg), "
                     f"{a1000:.4f} rad (1000 kg)"))
    ratios = []
    for m in ("750", "1000"):
        rf, rr = f4.get(f"peak_flat_{m}"), f4.get(f"peak_rough_{m}")
        if rf and rr is not None:
            ratios.append((m, rf, rr, rr / rf))
    if ratios:
        strong = all(r > 1.5 for *_, r in ratios)
        some = all(r > 1.05 for *_, r in ratios)
        lows = [(m, f4.get(f"band_flat_sim_{m}"), f4.get(f"band_rough_sim_{m}")) for m in ("750", "1000")]
        edge = "; ".join(f"{m} kg: onset {bf[0] * 3.6:.0f} km/h flat, {br[0] * 3.6:.0f} km/h rough"
                         for m, bf, br in lows if bf and br)
        rows.append(("3. The amplitude increases dramatically on the rough runway (the band moves little).",
                     "holds" if strong else ("partly holds" if some else "does not hold"),
                     "peak mean amplitude flat -> rough: "
                     + "; ".join(f"{m} kg {rf:.3f} -> {rr:.3f} rad (x{r:.2f})" for m, rf, rr, r in ratios)
                     + f" (paper: x3.3 and x1.33). Shimmy onset in the runs: {edge}; above the upper edge the "
                     "rough runway keeps forcing psi (no upper edge is visible in the rough runs)"))
    return rows
