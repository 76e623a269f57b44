"""The bifurcation diagram: equilibrium branch, Hopf points and branches of limit cycles."""

from __future__ import annotations

import numpy as np

from ._base import KMH, plt

__all__ = ["plot_bifurcation"]


def _segments(mask):
    """Index ranges [i, j] of runs of equal values in a boolean array (runs share end points)."""
    edges = np.flatnonzero(np.diff(mask.astype(int))) + 1
    starts = np.concatenate([[0], edges])
    ends = np.concatenate([edges, [len(mask) - 1]])
    return [(int(a), int(min(b, len(mask) - 1)), bool(mask[a])) for a, b in zip(starts, ends)]


def plot_bifurcation(branches, hopf_points, v_min, v_max, unstable_intervals, *, simulated=None,
                     title="Bifurcation diagram", angle_label=r"$\psi$"):
    """Amplitude of the shimmy angle against speed.

    Args:
        branches: `CycleBranch` objects (speed continuation).
        hopf_points: list of (speed m/s, period s) of the Hopf points.
        v_min, v_max: speed range, m/s.
        unstable_intervals: [lo, hi] intervals (m/s) where the equilibrium is unstable.
        simulated: optional (speeds m/s, amplitudes rad) from time simulation to overlay.
        title: figure title.
        angle_label: label of the shimmy angle.

    Returns:
        The matplotlib figure (speed in m/s below, km/h on top).
    """
    fig, ax = plt.subplots(figsize=(9, 5.2), constrained_layout=True)
    # Equilibrium branch: solid where stable, dashed where unstable.
    edges = sorted({v_min, v_max, *[x for iv in unstable_intervals for x in iv]})
    for a, b in zip(edges[:-1], edges[1:]):
        mid = 0.5 * (a + b)
        unstable = any(lo <= mid <= hi for lo, hi in unstable_intervals)
        ax.plot([a, b], [0, 0], color="k", lw=2, ls="--" if unstable else "-")
    ax.plot([], [], color="k", lw=2, label="straight running, stable")
    ax.plot([], [], color="k", lw=2, ls="--", label="straight running, unstable")
    labelled = set()
    for br in branches:
        v = np.asarray(br.values)
        a = br.amplitude_rad
        st = br.stable
        for i, j, stable in _segments(st):
            lab = "limit cycle, stable" if stable else "limit cycle, unstable"
            ax.plot(v[i : j + 1], a[i : j + 1], color="C3" if stable else "C0", lw=2,
                    ls="-" if stable else "--", label=None if lab in labelled else lab)
            labelled.add(lab)
        for k in br.folds:
            ax.plot(v[k], a[k], "s", color="C2", ms=7, label=None if "fold" in labelled else "fold of cycles")
            labelled.add("fold")
        # Join each end of the branch to its Hopf point.
        for end in (0, -1):
            near = min(hopf_points, key=lambda h: abs(h[0] - v[end]), default=None)
            if near is not None and abs(near[0] - v[end]) < 0.05 * (v_max - v_min):
                ax.plot([v[end], near[0]], [a[end], 0.0], color="C3" if st[end] else "C0", lw=1.2, ls=":")
    if hopf_points:
        hv = [h[0] for h in hopf_points]
        ax.plot(hv, np.zeros(len(hv)), "o", color="C1", ms=8, mec="k", zorder=5, label="Hopf point")
        for v in hv:
            ax.annotate(f"{v:.2f} m/s\n{v * 3.6:.1f} km/h", (v, 0), textcoords="offset points", xytext=(0, 12),
                        ha="center", fontsize=8)
    if simulated is not None:
        sv, sa = simulated
        ax.plot(sv, sa, ".", color="0.4", ms=3, label="time simulation, final-window max")
    ax.set_xlim(v_min, v_max)
    ax.set_xlabel("forward speed V [m/s]")
    ax.set_ylabel(f"amplitude of {angle_label}, max over the cycle [rad]")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper right", fontsize=8)
    top = ax.secondary_xaxis("top", functions=KMH)
    top.set_xlabel("forward speed [km/h]")
    ax.set_title(title)
    return fig
