"""Figures of the sensitivity report, the damper tuning and the robust amplitude minimisation."""

from __future__ import annotations

import numpy as np

from ._base import plt

__all__ = ["plot_sensitivity", "plot_tuning", "plot_robust"]


def plot_sensitivity(keys, amp_norm, crit_norm, crit_speeds, speed_mps, amplitude_rad, top: int = 15):
    """Bar charts of normalised sensitivities d ln A / d ln p and d ln V_c / d ln p.

    Args:
        keys: parameter keys.
        amp_norm: d ln A / d ln p per key.
        crit_norm: list (one per critical speed) of d ln V_c / d ln p per key.
        crit_speeds: critical speeds, m/s.
        speed_mps: speed of the amplitude, m/s.
        amplitude_rad: the amplitude, rad.
        top: number of largest bars shown per panel.
    """
    n_panels = 1 + (1 if len(crit_speeds) else 0)
    fig, axes = plt.subplots(1, n_panels, figsize=(6.5 * n_panels, 5.5), squeeze=False, layout="tight")
    ax = axes[0, 0]
    order = np.argsort(-np.abs(amp_norm))[:top][::-1]
    ax.barh([keys[i] for i in order], np.asarray(amp_norm)[order], color="C0")
    ax.axvline(0, color="k", lw=0.8)
    ax.set_xlabel(r"normalised sensitivity $\partial \ln A / \partial \ln p$ [-]")
    ax.set_ylabel("parameter p")
    ax.set_title(f"amplitude A = {amplitude_rad:.3g} rad at {speed_mps:.4g} m/s ({speed_mps * 3.6:.4g} km/h)")
    ax.grid(axis="x", alpha=0.3)
    if len(crit_speeds):
        ax = axes[0, 1]
        crit = np.asarray(crit_norm)
        order = np.argsort(-np.max(np.abs(crit), axis=0))[:top][::-1]
        h = 0.8 / len(crit_speeds)
        y = np.arange(len(order))
        for j, v in enumerate(crit_speeds):
            ax.barh(y + (j - (len(crit_speeds) - 1) / 2) * h, crit[j, order], height=h,
                    label=f"V_c = {v:.4g} m/s ({v * 3.6:.4g} km/h)")
        ax.set_yticks(y, [keys[i] for i in order])
        ax.axvline(0, color="k", lw=0.8)
        ax.set_xlabel(r"normalised sensitivity $\partial \ln V_c / \partial \ln p$ [-]")
        ax.set_ylabel("parameter p")
        ax.set_title("critical (Hopf) speeds")
        ax.legend(fontsize=8)
        ax.grid(axis="x", alpha=0.3)
    return fig


def plot_tuning(result, speeds, abscissa_before, abscissa_after, loads):
    """Convergence of the smooth phase and the largest real part over speed before and after.

    Args:
        result: `TuneResult`.
        speeds: speeds of the curves, m/s, shape (n,).
        abscissa_before, abscissa_after: largest real part, 1/s, shape (n, n_loads).
        loads: loads of the columns, N.
    """
    fig, axes = plt.subplots(1, 3, figsize=(16, 4.6), layout="tight")
    it = [e["iteration"] for e in result.log]
    ax = axes[0]
    ax.plot(it, [e["C_psi"] for e in result.log], label=r"$C_\psi$ (optax)")
    ax.axhline(result.C_psi, color="k", ls="--", label=rf"after bisection: {result.C_psi:.5g}")
    ax.set_xlabel("iteration")
    ax.set_ylabel(r"$C_\psi$ [N m s/rad]")
    ax.set_title("design")
    if len(set(e["K_psi"] for e in result.log)) > 1:
        tw = ax.twinx()
        tw.plot(it, [e["K_psi"] for e in result.log], color="C1", label=r"$K_\psi$")
        tw.set_ylabel(r"$K_\psi$ [N m/rad]")
        tw.legend(loc="lower right")
    ax.legend(loc="center right")
    ax.grid(alpha=0.3)
    ax = axes[1]
    ax.plot(it, [e["soft_max_real_part"] for e in result.log], label="soft maximum of Re $\\lambda$")
    ax.axhline(-result.margin, color="r", ls=":", label=f"required: <= {0.0 - result.margin:g} 1/s")
    ax.set_xlabel("iteration")
    ax.set_ylabel(r"soft max Re $\lambda$ [1/s]")
    ax.set_title("constraint (coarse grid)")
    ax.legend()
    ax.grid(alpha=0.3)
    ax = axes[2]
    for j in range(len(loads)):
        ax.plot(speeds, abscissa_before[:, j], color="C3", alpha=0.5 + 0.5 * (j == 0),
                label="start" if j == 0 else None)
        ax.plot(speeds, abscissa_after[:, j], color="C2", alpha=0.5 + 0.5 * (j == 0),
                label="tuned" if j == 0 else None)
    ax.axhline(-result.margin, color="r", ls=":", label="margin")
    ax.set_xlabel("forward speed V [m/s]")
    ax.set_ylabel(r"largest Re $\lambda$ [1/s]")
    lo, hi = min(loads), max(loads)
    ax.set_title(f"straight running, F_z = {lo:.5g}" + (f"-{hi:.5g} N" if hi > lo else " N"))
    ax.legend()
    ax.grid(alpha=0.3)
    return fig


def plot_robust(result):
    """Amplitude versus speed before and after a robust minimisation (`RobustResult`)."""
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.6), layout="tight")
    ax = axes[0]
    v = result.speeds_mps
    for label, amp, c in (("before", result.amplitude_before, "C3"), ("after", result.amplitude_after, "C2")):
        for r in range(amp.shape[1]):
            ax.plot(v, amp[:, r], color=c, alpha=0.35, lw=0.8)
        ax.plot(v, np.nanmean(amp, axis=1), color=c, lw=2, label=f"{label}: mean over {amp.shape[1]} runways")
    ax.set_xlabel("forward speed V [m/s]")
    ax.set_ylabel(r"peak amplitude $|\psi|$ [rad]")
    ax.set_title("amplitude over the band (thin: each runway)")
    ax.legend()
    ax.grid(alpha=0.3)
    ax = axes[1]
    ax.plot([e["iteration"] for e in result.log], [e["objective"] for e in result.log], marker="o", ms=3)
    ax.set_xlabel("iteration")
    ax.set_ylabel("expected peak amplitude [rad]")
    ax.set_title("optax convergence")
    ax.grid(alpha=0.3)
    return fig
