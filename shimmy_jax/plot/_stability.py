"""Figures of the stability analysis: root locus, stability maps, Hopf curves.

Matplotlib with the Agg backend (set by `_plotting`); every axis is labelled with its unit.
"""

from __future__ import annotations

import numpy as np

from ._base import plt, save_figure

__all__ = ["plot_root_locus", "plot_stability_map", "save_figure"]

_AXIS_LABELS = {
    "speed": "forward speed V",
    "M_s": "sprung mass M_s",
    "F_z": "vertical load F_z",
    "K_psi": r"torsional stiffness $K_\psi$",
    "C_psi": r"torsional damping $C_\psi$",
    "I_p": "wheel polar inertia I_p",
    "n": "lever arm n",
}


def _axis_label(name: str, unit: str) -> str:
    return f"{_AXIS_LABELS.get(name, name)} [{unit}]"


def _mode_colors(names):
    return {n: f"C{i % 10}" for i, n in enumerate(dict.fromkeys(names))}


def plot_root_locus(locus, report=None, title: str | None = None):
    """Real part and frequency of every mode against speed.

    Args:
        locus: the output of `root_locus` (speeds, eigenvalues, dominant, mode_names).
        report: optional `StabilityReport`; its critical speeds are marked.
        title: figure title.

    Returns:
        The matplotlib figure (two panels sharing the speed axis).
    """
    v = locus.speeds
    w = locus.eigenvalues
    dom = locus.dominant
    names = locus.mode_names
    colors = _mode_colors(names)
    fig, (ax_re, ax_f) = plt.subplots(2, 1, figsize=(9, 7.5), sharex=True, constrained_layout=True)
    # One member per conjugate pair (Im >= 0) so every mode appears once.
    keep = w.imag >= 0
    for k, name in enumerate(names):
        sel = keep & (dom == k)
        if not sel.any():
            continue
        vv = np.broadcast_to(v[:, None], w.shape)[sel]
        ax_re.plot(vv, w.real[sel], ".", ms=2.5, color=colors[name], label=name)
        ax_f.plot(vv, w.imag[sel] / (2 * np.pi), ".", ms=2.5, color=colors[name], label=name)
    ax_re.axhline(0.0, color="k", lw=0.8)
    # symlog: linear within +-1 1/s, so the modes near the stability boundary are not squashed.
    ax_re.set_yscale("symlog", linthresh=1.0)
    ax_re.set_ylabel(r"real part Re $\lambda$ [1/s] (symlog)")
    ax_re.set_title("eigenvalues of the linearisation about straight running, coloured by dominant coordinate",
                    fontsize=10)
    ax_f.set_yscale("symlog", linthresh=1.0)
    ax_f.set_ylim(0.0, 2.0 * max(1.0, float(np.max(w.imag)) / (2 * np.pi)))
    ax_f.set_ylabel(r"frequency Im $\lambda$ / 2$\pi$ [Hz] (symlog)")
    ax_f.set_xlabel("forward speed V [m/s]")
    if report is not None:
        for j, c in enumerate(report.crossings):
            for ax in (ax_re, ax_f):
                ax.axvline(c["speed_mps"], color="k", ls="--", lw=0.8)
            ax_re.annotate(f"V = {c['speed_mps']:.4f} m/s\n{c['mode']} becomes {c['direction']}",
                           (c["speed_mps"], 0.0), textcoords="offset points", xytext=(4, -28 - 26 * (j % 2)),
                           fontsize=8,
                           bbox=dict(boxstyle="round", fc="white", ec="0.7", alpha=0.9))
    for ax in (ax_re, ax_f):
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize=8, markerscale=4)
    if title:
        fig.suptitle(title)
    return fig


def plot_stability_map(smap, hopf=None, title: str | None = None):
    """Filled contour of the largest real part with its zero line, and the Hopf curve.

    Args:
        smap: a `StabilityMap`.
        hopf: optional `CriticalSpeeds` computed for each `smap.y_values` (batched
            over the y axis) when `smap.x` is "speed": drawn on the map and, on its own,
            as the critical speed against y in a second panel.
        title: figure title.

    Returns:
        The matplotlib figure.
    """
    from matplotlib.colors import TwoSlopeNorm

    z = smap.max_real_part
    panels = 2 if hopf is not None else 1
    fig, axes = plt.subplots(1, panels, figsize=(6.8 * panels, 5.2), constrained_layout=True, squeeze=False)
    ax = axes[0, 0]
    lo, hi = float(np.min(z)), float(np.max(z))
    lo, hi = min(lo, -1e-9), max(hi, 1e-9)
    # Equal numbers of levels on each side of zero, so a small unstable region stays visible.
    levels = np.concatenate([np.linspace(lo, 0.0, 21), np.linspace(0.0, hi, 21)[1:]])
    norm = TwoSlopeNorm(vcenter=0.0, vmin=lo, vmax=hi)
    cs = ax.contourf(smap.x_values, smap.y_values, z, levels=levels, cmap="RdBu_r", norm=norm)
    cb = fig.colorbar(cs, ax=ax)
    cb.set_label(r"largest real part max Re $\lambda$ [1/s]")
    if lo < 0 < hi:
        ax.contour(smap.x_values, smap.y_values, z, levels=[0.0], colors="k", linewidths=1.5)
        ax.plot([], [], "k-", lw=1.5, label="max Re $\\lambda$ = 0")
    ax.set_xlabel(_axis_label(smap.x, smap.units[0]))
    ylabel = _axis_label(smap.y, smap.units[1])
    if smap.load_rule:
        ylabel += "  (F_z = M_s g)"
    ax.set_ylabel(ylabel)
    sub = "" if smap.speed is None else f" at V = {smap.speed:.4g} m/s"
    ax.set_title(f"stability map{sub}: red unstable, blue stable", fontsize=10)
    if hopf is not None:
        yy = np.broadcast_to(np.asarray(smap.y_values)[:, None], hopf.speeds.shape)
        sel = hopf.valid
        up = sel & (hopf.direction > 0)
        down = sel & (hopf.direction < 0)
        ax.plot(hopf.speeds[up], yy[up], "o", ms=2.5, color="gold", label="Hopf: becomes unstable")
        ax.plot(hopf.speeds[down], yy[down], "s", ms=2.5, color="lime", label="Hopf: becomes stable")
        ax2 = axes[0, 1]
        # Markers only: a crossing's slot index changes where crossings appear or vanish, so
        # joining slots with lines would connect different branches.
        ax2.plot(yy[up], hopf.speeds[up], "o", ms=3, color="C3", label="becomes unstable with speed")
        ax2.plot(yy[down], hopf.speeds[down], "s", ms=3, color="C0", label="becomes stable with speed")
        ax2.set_xlabel(ylabel)
        ax2.set_ylabel("critical speed V_c [m/s]")
        ax2.set_title("Hopf curve: critical speeds found by root finding", fontsize=10)
        ax2.grid(alpha=0.3)
        ax2.legend(loc="best", fontsize=8)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="upper right", fontsize=8)
    if title:
        fig.suptitle(title)
    return fig
