"""The two-parameter bifurcation plane: Hopf curves by criticality and their codimension-two points."""

from __future__ import annotations

import numpy as np

from ._base import plt

__all__ = ["plot_bifurcation_plane"]

_MARKERS = {"bautin": ("o", "Bautin (l1 = 0)"), "double_hopf": ("s", "double Hopf"), "fold": ("^", "fold of the curve")}


def plot_bifurcation_plane(diagram, *, title="Hopf curves", y_label=None):
    """Hopf curves in (speed, y): solid where supercritical (l1 < 0), dashed where subcritical.

    Args:
        diagram: a `BifurcationDiagram` (its `hopf_curves`, `points`, `parameter`).
        title: figure title.
        y_label: the second axis' label (default: the parameter key).

    Returns:
        The matplotlib figure.
    """
    fig, ax = plt.subplots(figsize=(8.5, 5.2), constrained_layout=True)
    for i, c in enumerate(diagram.hopf_curves):
        v, y = np.asarray(c["speed_mps"]), np.asarray(c["y"])
        l1 = np.array([np.nan if x is None else x for x in c["lyapunov_1"]], float)
        color = f"C{i % 10}"
        for j in range(len(v) - 1):
            sub = l1[j] > 0 or l1[j + 1] > 0
            ax.plot(v[j:j + 2], y[j:j + 2], color=color, lw=1.8, ls="--" if sub else "-")
        ax.plot([], [], color=color, lw=1.8, label=f"Hopf curve {i + 1} (solid: supercritical, dashed: subcritical)")
    for kind, (marker, label) in _MARKERS.items():
        pts = [p for p in diagram.points if p["type"] == kind]
        if pts:
            ax.plot([p["speed_mps"] for p in pts], [p["y"] for p in pts], marker, color="k", ms=7, ls="none",
                    label=label)
    for k, cc in enumerate(getattr(diagram, "fold_cycle_curves", [])):
        ax.plot(cc["speed_mps"], cc["y"], color="0.4", lw=1.2, ls=":", label="fold of cycles" if k == 0 else None)
        band = _bistable_polygon(cc, diagram.hopf_curves)
        if band is not None:
            ax.fill(band[:, 0], band[:, 1], color="C3", alpha=0.18, lw=0,
                    label="bistable (straight run and shimmy)" if k == 0 else None)
    ax.set_xlabel("speed V [m/s]")
    ax.set_ylabel(y_label or diagram.parameter)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8, loc="best")
    return fig


def _bistable_polygon(fold_curve, hopf_curves):
    """The region between a fold-of-cycles curve and the Hopf curve nearest its ends: the fold curve,
    then the Hopf curve's stretch between the points nearest the fold curve's two ends, nearest in y first
    (a fold curve runs close beside its Hopf curve in speed) and in V among those (None if no Hopf curve or
    a stretch of under two points)."""
    fv, fy = np.asarray(fold_curve["speed_mps"], float), np.asarray(fold_curve["y"], float)
    if len(fv) < 2 or not hopf_curves:
        return None
    best = None
    for c in hopf_curves:
        hv, hy = np.asarray(c["speed_mps"], float), np.asarray(c["y"], float)
        sv = max(float(np.ptp(np.concatenate([hv, fv]))), 1e-12)  # the plane's scales
        sy = max(float(np.ptp(np.concatenate([hy, fy]))), 1e-12)
        d = [np.abs(hy - fy[e]) / sy + 1e-3 * np.abs(hv - fv[e]) / sv for e in (0, -1)]
        ends = [int(np.argmin(x)) for x in d]
        gap = float(d[0][ends[0]] + d[1][ends[1]])
        if best is None or gap < best[0]:
            best = (gap, hv, hy, ends)
    _, hv, hy, (i0, i1) = best
    stretch = np.arange(i0, i1 - 1, -1) if i1 < i0 else np.arange(i0, i1 + 1)
    if len(stretch) < 2:
        return None
    hopf = np.column_stack([hv[stretch], hy[stretch]])[::-1]  # from the fold curve's last end back to its first
    return np.vstack([np.column_stack([fv, fy]), hopf])


def plot_lyapunov_scan(values, speeds, l1, *, x_label, title="First Lyapunov coefficient"):
    """l1 at the Hopf point against a parameter, the sign change (Bautin) marked by the zero line.

    Args:
        values: the parameter values (x axis).
        speeds: the Hopf speed at each value, m/s (right axis).
        l1: the first Lyapunov coefficient at each value.
        x_label: the x axis' label; title: the figure title.

    Returns:
        The matplotlib figure.
    """
    fig, ax = plt.subplots(figsize=(8, 4.6), constrained_layout=True)
    ax.plot(values, l1, "o-", color="C0", label="l1 (< 0 supercritical, > 0 subcritical)")
    ax.axhline(0.0, color="k", lw=0.8)
    ax.set_xlabel(x_label)
    ax.set_ylabel("l1 [state units]")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    right = ax.twinx()
    right.plot(values, speeds, "s--", color="C1", ms=4, label="Hopf speed")
    right.set_ylabel("Hopf speed [m/s]")
    lines = ax.get_legend_handles_labels()[0] + right.get_legend_handles_labels()[0]
    ax.legend(lines, [h.get_label() for h in lines], fontsize=8, loc="best")
    return fig
