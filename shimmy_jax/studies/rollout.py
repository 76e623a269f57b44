"""Study `rollout`: landing rollouts through the unstable band of the calibrated gear.

The gear (`paper-calibrated`, as `--preset paper-calibrated` gives it) touches down at 250 km/h,
above its frozen-speed unstable band, and decelerates linearly to rest at several rates. For each
deceleration: the peak |psi|, the onset (first time |psi| > 0.01 rad, and the speed then) and the
decay. Compared with the frozen-speed band (`critical_speeds`), the limit-cycle branch (the full
study continues it with `continue_cycles`; the quick one takes constant-speed runs) and a linear
"entry-exit" estimate: psi grows like exp(integral of the spectral abscissa sigma(V(t)) dt), so the
onset speed V_on satisfies (1/a) integral_{V_on}^{V0} sigma(V) dV = ln(threshold / psi0), and shimmy
never reaches the threshold when a exceeds max_V integral_V^{V0} sigma dV / ln(threshold / psi0).
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from ..plot._base import plt, save_figure
from ..simulation._solve import STATUS_NAMES
from ._common import StudyResult, write_csv

NAME = "rollout"
TITLE = "Landing rollouts through the unstable band (changing speed)"

V0_KMH = 250.0
THRESHOLD = 0.01
PSI0 = 1e-3


def entry_exit(speeds, sigma, v0: float, decel, threshold: float = THRESHOLD, psi0: float = PSI0):
    """Linear estimate of the onset speed for each deceleration, and the critical deceleration.

    Args:
        speeds: increasing speed grid up to v0, m/s; sigma: spectral abscissa on it, 1/s.
        v0: initial speed, m/s; decel: decelerations, m/s^2.

    Returns:
        (onset speeds, m/s, NaN where never; critical deceleration, m/s^2).
    """
    V = np.asarray(speeds)
    s = np.asarray(sigma)
    # G(V) = integral from V to v0 of sigma, trapezoidal, on the grid (V[-1] = v0).
    seg = 0.5 * (s[1:] + s[:-1]) * np.diff(V)
    G = np.concatenate([np.cumsum(seg[::-1])[::-1], [0.0]])
    need = np.log(threshold / psi0)
    onset = []
    for a in np.atleast_1d(decel):
        hit = np.flatnonzero(G / a >= need)
        if hit.size == 0:
            onset.append(np.nan)
            continue
        j = hit[-1]  # the highest speed at which the growth reaches the threshold
        if j + 1 < V.size:
            g0, g1 = G[j] / a, G[j + 1] / a
            onset.append(V[j] + (g0 - need) / (g0 - g1) * (V[j + 1] - V[j]))
        else:
            onset.append(V[j])
    return np.array(onset), float(G.max() / need)


@dataclasses.dataclass
class _Rollouts:
    """What the study computes: the rollouts, the frozen-speed band and cycles, and the entry-exit estimate."""

    band: list
    decels: np.ndarray
    tol: dict
    predicted: np.ndarray
    a_crit: float
    r: object
    vc: np.ndarray
    amp_c: np.ndarray
    stable_c: np.ndarray
    branch_kind: str

    @property
    def n_d(self) -> int:
        return self.decels.size


def _profiles(v0: float, decels: np.ndarray, band: list, quick: bool):
    """The rollout profiles, plus (quick mode) the constant-speed lanes that stand in for the cycle branch."""
    from .. import LinearSpeed, linear_speed

    n_d = decels.size
    if quick:
        # The frozen-speed cycles from constant-speed lanes of the same batched solve (one compilation): they
        # run as long as the slowest rollout, which settles them on their cycles.
        vc = np.linspace(max(band[0][0] + 1.0, 10.0), band[0][1] - 1.0, 6) if band else np.array([])
        prof = LinearSpeed(jnp.asarray(np.r_[np.full(n_d, v0), vc]), jnp.asarray(np.r_[-decels, np.zeros(vc.size)]),
                           jnp.asarray(np.r_[np.zeros(n_d), vc]))
        return prof, vc
    return linear_speed(v0, decel=decels, v_end=0.0), None


def _frozen_cycles(r, model, params, n_d: int, vc, quick: bool):
    """The frozen-speed cycles (speeds, amplitudes, stability) and how they were found."""
    from .. import continue_cycles

    if quick:
        amp_c = np.array([np.max(np.abs(r.angle_history(i)[-500:])) for i in range(n_d, n_d + vc.size)])
        stable_c = np.ones(vc.size, bool)
        branch_kind = (f"constant-speed runs of {r.ts[-1]:.3g} s from psi0 = {PSI0:g} rad, peak abs psi over the "
                       "last 0.5 s (quick mode)")
        return vc, amp_c, stable_c, branch_kind
    b = continue_cycles(params, 30.0, model=model, v_min=2.0, v_max=80.0, max_points=120)
    branch_kind = "limit-cycle branch (pseudo-arclength continuation, `continue_cycles`)"
    return b.values, b.amplitude_rad, b.stable, branch_kind


def _compute(quick: bool) -> _Rollouts:
    """The rollouts of the calibrated gear at every deceleration, beside the frozen-speed band and cycles."""
    from .. import NLG5, preset, rollout
    from ..analysis._frozen_band import frozen_band
    from ..analysis._linearise import spectral_abscissa

    model = NLG5()
    params = preset("paper-calibrated")
    v0 = V0_KMH / 3.6
    band = frozen_band(params, 0.5, 90.0, model=model)
    grid = np.linspace(0.5, v0, 300 if quick else 1200)
    sigma = np.asarray(jax.jit(jax.vmap(lambda v: spectral_abscissa(params, v, model=model)))(jnp.asarray(grid)))
    decels = np.array([4.0, 16.0, 64.0]) if quick else np.array([0.5, 1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0, 128.0])
    tol = dict(rtol=1e-5, atol=1e-8) if quick else dict(rtol=1e-7, atol=1e-10)
    predicted, a_crit = entry_exit(grid, sigma, v0, decels)
    prof, vc = _profiles(v0, decels, band, quick)
    r = rollout(params, prof, psi0=PSI0, threshold=THRESHOLD, dt_save=1e-3, **tol)
    vc, amp_c, stable_c, branch_kind = _frozen_cycles(r, model, params, decels.size, vc, quick)
    return _Rollouts(band, decels, tol, predicted, a_crit, r, vc, amp_c, stable_c, branch_kind)


def _rows(c: _Rollouts) -> list[tuple]:
    """One row per deceleration: peak, onset (time, speed, estimate), decay (time, speed), at rest, status."""
    r = c.r
    return [(a, r.max_amplitude_rad[i, 0, 0], r.t_onset_s[i, 0, 0], r.v_onset_mps[i, 0, 0], c.predicted[i],
             r.t_decay_s[i, 0, 0], r.v_decay_mps[i, 0, 0], bool(r.above_at_end[i, 0, 0]),
             STATUS_NAMES[int(r.status[i, 0, 0])]) for i, a in enumerate(c.decels)]


def _write_data(out: Path, c: _Rollouts, rows: list[tuple]) -> list[str]:
    """The two CSV files: the rollouts against deceleration and the frozen-speed cycles."""
    data = [write_csv(out / "rollout_vs_decel.csv",
                      ["decel [m/s^2]", "peak |psi| [rad]", "t_onset [s]", "V_onset [m/s]",
                       "V_onset entry-exit estimate [m/s]", "t_decay [s]", "V_decay [m/s]",
                       "above threshold at rest", "status"], rows).name]
    data.append(write_csv(out / "rollout_frozen_cycles.csv", ["V [m/s]", "cycle amplitude [rad]", "stable"],
                          [(float(v), float(x), bool(s)) for v, x, s in zip(c.vc, c.amp_c, c.stable_c)]).name)
    return data


def _figure_vs_decel(out: Path, c: _Rollouts) -> str:
    """Figure 1: peak and onset speed against deceleration."""
    r, decels, n_d = c.r, c.decels, c.n_d
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(12, 4.4), constrained_layout=True)
    ax1.semilogx(decels, r.max_amplitude_rad[:n_d, 0, 0], "o-", color="C0", label="rollout peak |psi|")
    if len(c.amp_c):
        ax1.axhline(float(np.max(c.amp_c)), color="C3", ls="--", lw=1, label="largest frozen-speed cycle amplitude")
    ax1.axhline(THRESHOLD, color="k", ls=":", lw=0.8, label="threshold")
    ax1.axvline(c.a_crit, color="0.4", ls="-.", lw=1, label=f"entry-exit critical decel. {c.a_crit:.3g} m/s$^2$")
    ax1.set_xlabel("deceleration a [m/s$^2$]")
    ax1.set_ylabel("peak |psi| [rad]")
    ax1.grid(alpha=0.3, which="both")
    ax1.legend(fontsize=8)
    for lo, hi in c.band:
        ax2.axhspan(lo * 3.6, hi * 3.6, color="0.5", alpha=0.15, lw=0, label="frozen-speed unstable band")
    ax2.semilogx(decels, r.v_onset_mps[:n_d, 0, 0] * 3.6, "o-", color="C1", label="onset speed (rollout)")
    ax2.semilogx(decels, c.predicted * 3.6, "x--", color="C2", label="onset, linear entry-exit estimate")
    ax2.semilogx(decels, r.v_decay_mps[:n_d, 0, 0] * 3.6, "s-", color="C4", label="decay speed (rollout)")
    ax2.set_xlabel("deceleration a [m/s$^2$]")
    ax2.set_ylabel("speed [km/h]")
    ax2.grid(alpha=0.3, which="both")
    ax2.legend(fontsize=8)
    fig.suptitle(f"paper-calibrated gear, linear rollouts from {V0_KMH:g} km/h to rest (psi0 = {PSI0:g} rad)")
    save_figure(fig, out / "rollout_vs_decel.png")
    return "rollout_vs_decel.png"


def _figure_envelope(out: Path, c: _Rollouts) -> str:
    """Figure 2: the envelope of psi against the speed, over the frozen-speed cycles."""
    r = c.r
    fig, ax = plt.subplots(figsize=(9, 4.6), constrained_layout=True)
    for lo, hi in c.band:
        ax.axvspan(lo * 3.6, hi * 3.6, color="0.5", alpha=0.15, lw=0, label="frozen-speed unstable band")
    win = 40  # 40 ms windows: more than a period of the ~30 Hz shimmy
    for i, a in enumerate(c.decels):
        psi = np.abs(r.angle_history(i))
        n = psi.size // win
        env = psi[: n * win].reshape(n, win).max(axis=1)
        vs = r.speed_mps[i, : n * win].reshape(n, win).mean(axis=1)
        ax.plot(vs * 3.6, env, lw=1, color=f"C{i % 10}", label=f"{a:g} m/s$^2$")
    if len(c.amp_c):
        ax.plot(np.asarray(c.vc) * 3.6, c.amp_c, "k.", ms=3, label="frozen-speed cycles")
    ax.set_xlabel("speed V [km/h] (the rollout runs from left to right)")
    ax.set_ylabel("envelope of |psi| [rad]")
    ax.invert_xaxis()
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    save_figure(fig, out / "rollout_envelope.png")
    return "rollout_envelope.png"


def _findings(c: _Rollouts, rows: list[tuple]) -> dict:
    """The study's numbers: band, critical deceleration, every run, and whether the onsets behave as expected."""
    ok = np.array([row[-1] == "ok" for row in rows])
    v_on = c.r.v_onset_mps[:c.n_d, 0, 0]
    hi = c.band[0][1] if c.band else np.nan
    built = np.isfinite(v_on)
    return {
        "band_mps": c.band, "entry_exit_critical_decel_mps2": c.a_crit,
        "runs": [{"decel_mps2": float(a), "peak_rad": float(p_), "v_onset_mps": float(vo),
                  "v_onset_estimate_mps": float(pe), "v_decay_mps": float(vd), "above_at_rest": at_end, "status": st}
                 for a, p_, _, vo, pe, _, vd, at_end, st in rows],
        "max_frozen_cycle_amplitude_rad": float(np.max(c.amp_c)) if len(c.amp_c) else None,
        "onset_inside_band": bool(np.all(v_on[built] < hi)) if built.any() else None,
        "onset_speed_falls_with_decel": bool(np.all(np.diff(v_on[built]) < 0)) if built.sum() > 1 else None,
        "all_ok": bool(ok.all()),
    }


def _f(x, scale=1.0):
    """A number for the report, scaled, or "never" where it is not finite."""
    return "never" if not np.isfinite(x) else f"{x * scale:.4g}"


def _observations(c: _Rollouts, findings: dict) -> list[str]:
    """The report's sentences on what the rollouts show (onset inside the band, trend, estimate, cycles)."""
    r, decels, n_d = c.r, c.decels, c.n_d
    v_on = r.v_onset_mps[:n_d, 0, 0]
    hi = c.band[0][1] if c.band else np.nan
    built = np.isfinite(v_on)
    gap = (c.predicted - v_on)[built & np.isfinite(c.predicted)] * 3.6
    cyc = float(np.max(c.amp_c)) if len(c.amp_c) else float("nan")
    peaks = r.max_amplitude_rad[:n_d, 0, 0]
    near = decels[np.isfinite(peaks) & (np.abs(peaks - cyc) <= 0.05 * cyc)]
    lines = []
    if findings["onset_inside_band"]:
        lines.append(f"Every onset speed lies inside the band, {_f(np.min(hi - v_on[built]), 3.6)} to "
                     f"{_f(np.max(hi - v_on[built]), 3.6)} km/h below its upper edge: the perturbation decays above "
                     "the band and must grow back (a delayed passage through the Hopf point).")
    if findings["onset_speed_falls_with_decel"]:
        lines.append("The faster the deceleration, the lower the onset speed: the delay shrinks as the deceleration "
                     "does, towards the limit the entry-exit relation sets for this start speed.")
    if gap.size:
        lines.append(f"The linear entry-exit estimate lies {gap.min():.3g} to {gap.max():.3g} km/h above the measured "
                     "onset speeds (it takes psi0 as the unstable mode's amplitude; psi0 excites every mode).")
    if np.any(np.isfinite(r.v_decay_mps[:n_d, 0, 0]) & (r.v_decay_mps[:n_d, 0, 0] == 0.0)):
        lines.append("A decay speed of 0 means |psi| fell below the threshold only after the gear had stopped: every "
                     "run lasts as long as the slowest rollout and stands at rest once it reaches V = 0.")
    lines.append(f"Entry-exit critical deceleration: {c.a_crit:.4g} m/s^2 (above it |psi| would not reach the "
                 "threshold).")
    if near.size:
        lines.append(f"At decelerations {', '.join(f'{a:g}' for a in near)} m/s^2 the peak is within 5 % of the "
                     f"largest frozen-speed cycle amplitude ({cyc:.4g} rad): the cycle has time to build up.")
    return lines


def _report(c: _Rollouts, rows: list[tuple], findings: dict, figures: list[str]) -> str:
    """The report section: the setting, the table of runs, the observations and the figures."""
    table = "\n".join(f"| {a:g} | {_f(p_)} | {_f(to)} | {_f(vo, 3.6)} | {_f(pe, 3.6)} | "
                      f"{'above at rest' if at_end else _f(vd, 3.6)} | {st} |"
                      for a, p_, to, vo, pe, _, vd, at_end, st in rows)
    band_txt = ", ".join(f"{lo * 3.6:.4g}-{hi_ * 3.6:.4g} km/h" for lo, hi_ in c.band) or "none"
    return (
        f"The calibrated gear (`--preset paper-calibrated`, F_z as in the preset) decelerates linearly from "
        f"{V0_KMH:g} km/h to rest on a flat runway, psi(0) = {PSI0:g} rad, threshold {THRESHOLD:g} rad, tolerances "
        f"rtol {c.tol['rtol']:g}. Frozen-speed unstable band: {band_txt}. Limit cycles: {c.branch_kind}.\n\n"
        "| decel [m/s^2] | peak abs psi [rad] | onset [s] | onset speed [km/h] | entry-exit estimate [km/h] | "
        "decay speed [km/h] | status |\n|---|---|---|---|---|---|---|\n" + table + "\n\n"
        + " ".join(_observations(c, findings)) + "\n\n"
        + "\n".join(f"![{n}]({n})" for n in figures)
    )


def run(out: Path, quick: bool = False) -> StudyResult:
    t0 = time.perf_counter()
    out = Path(out)
    c = _compute(quick)
    rows = _rows(c)
    data = _write_data(out, c, rows)
    figures = [_figure_vs_decel(out, c), _figure_envelope(out, c)]
    findings = _findings(c, rows)
    md = _report(c, rows, findings, figures)
    return StudyResult(NAME, TITLE, md, figures, data, findings, time.perf_counter() - t0)
