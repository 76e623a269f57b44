"""Figure of a risk analysis: probability of shimmy against speed with its 95 % interval, and the drivers."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ._base import KMH  # noqa: E402

__all__ = ["plot_risk"]


def plot_risk(result, title: str | None = None):
    """Two panels: p_unstable(V) with its Wilson 95 % band, and a bar chart of the first-order Sobol indices.

    Args:
        result: a `RiskResult`.
        title: figure title (default: samples and measure).

    Returns:
        The matplotlib figure.
    """
    V = np.asarray(result.speeds_mps)
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4.4), constrained_layout=True,
                                 gridspec_kw={"width_ratios": [2.2, 1]})
    ax.fill_between(V, result.ci95_low, result.ci95_high, color="C0", alpha=0.25, label="95 % Wilson interval")
    ax.plot(V, result.p_unstable, color="C0", lw=1.6, label="estimate")
    ax.set_xlabel("speed V [m/s]")
    ax.set_ylabel("probability of shimmy [-]")
    ax.set_ylim(-0.02, 1.02)
    ax.set_xlim(V[0], V[-1])
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    top = ax.secondary_xaxis("top", functions=KMH)
    top.set_xlabel("speed [km/h]")
    keys = list(result.drivers)
    vals = np.array([result.drivers[k] for k in keys], dtype=np.float64)
    order = np.argsort(-np.nan_to_num(vals, nan=-1.0))
    bx.barh([keys[i] for i in order][::-1], np.nan_to_num(vals[order][::-1], nan=0.0), color="C1")
    bx.set_xlim(0, 1)
    bx.set_xlabel("first-order Sobol index [-]")
    bx.set_title("drivers: " + result.drivers_measure, fontsize=8, wrap=True)
    bx.grid(alpha=0.3, axis="x")
    measure = result.settings.get("measure", "stability")
    fig.suptitle(title or f"risk of shimmy ({measure}): {result.samples} samples, "
                 f"{', '.join(result.settings.get('uncertain', []))}", fontsize=9)
    return fig
