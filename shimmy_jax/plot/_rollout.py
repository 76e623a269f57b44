"""Figure of a rollout: psi against time, the speed on a second axis, the frozen-speed unstable band shaded."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

__all__ = ["plot_rollout"]

MAX_LINES = 12
"""At most this many runs are drawn (the first kept ones); the CSV holds every kept run."""


def plot_rollout(result, band_mps=(), title: str | None = None):
    """psi(t) of every kept run (up to `MAX_LINES`), V(t) of every profile on the right axis, and the band.

    Args:
        result: a `RolloutResult`.
        band_mps: the frozen-speed unstable band(s) [(lo, hi), ...], m/s, shaded on the speed axis.
        title: figure title (default: model and number of runs).

    Returns:
        The matplotlib figure.
    """
    fig, ax = plt.subplots(figsize=(9, 4.8), constrained_layout=True)
    sp = ax.twinx()
    P, R, S = result.status.shape
    psi = result.angle
    n = 0
    labelled = set()
    for (i, _, _), line in zip(result.kept, psi):
        if n >= MAX_LINES:
            break
        label = "tabulated" if not np.isfinite(result.decel_mps2[i]) else f"{result.decel_mps2[i]:g} m/s$^2$"
        ax.plot(result.ts, line, lw=0.5, color=f"C{i % 10}", alpha=0.8, label=None if i in labelled else label)
        labelled.add(i)
        n += 1
    for i in range(P):
        sp.plot(result.ts, result.speed_mps[i] * 3.6, lw=1.4, ls="--", color=f"C{i % 10}")
    for k, (lo, hi) in enumerate(band_mps):
        sp.axhspan(lo * 3.6, hi * 3.6, color="0.5", alpha=0.15, lw=0,
                   label="frozen-speed unstable band" if k == 0 else None)
    ax.axhline(result.threshold_rad, color="k", lw=0.6, ls=":")
    ax.axhline(-result.threshold_rad, color="k", lw=0.6, ls=":")
    ax.set_xlabel("time t [s]")
    ax.set_ylabel(r"torsion $\psi$ [rad] (solid; threshold dotted)")
    sp.set_ylabel("speed V [km/h] (dashed)")
    vmax = float(np.nanmax(result.speed_mps)) * 3.6
    top = max([vmax] + [hi * 3.6 for _, hi in band_mps if hi * 3.6 < 2 * vmax + 1])
    sp.set_ylim(0, 1.05 * top if top > 0 else 1.0)
    ax.grid(alpha=0.3)
    h1, l1 = ax.get_legend_handles_labels()
    h2, l2 = sp.get_legend_handles_labels()
    if h1 or h2:
        ax.legend(h1 + h2, l1 + l2, loc="upper right", fontsize=8)
    if title is None:
        drawn = f" ({n} drawn)" if n < P * R * S else ""
        title = f"{result.model}: rollout, {P * R * S} run(s){drawn}"
    ax.set_title(title)
    return fig
