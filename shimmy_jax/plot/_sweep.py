"""Figure of a sweep: steady shimmy amplitude against speed (as the paper's Fig. 4)."""

from __future__ import annotations

import warnings

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ._base import KMH  # noqa: E402

__all__ = ["plot_amplitude_vs_speed"]


def plot_amplitude_vs_speed(result, title: str | None = None):
    """Steady amplitude against speed: mean over realisations and its spread.

    Args:
        result: a `SweepResult`. Parameter-batch axes, if any, are plotted one line each.
        title: figure title (default: model, runway and number of realisations).

    Returns:
        The matplotlib figure (speed in m/s below, km/h above; amplitude in rad).
    """
    amp = np.asarray(result.amplitude_rad, dtype=np.float64)
    V = np.asarray(result.speeds_mps)
    n_v, n_r = amp.shape[:2]
    sets = amp.reshape(n_v, n_r, -1)
    psi0 = getattr(result, "psi0_rad", None)
    n_sets = 1 if psi0 is None else sets.shape[2] // len(psi0)
    fig, ax = plt.subplots(figsize=(8, 4.6), constrained_layout=True)
    for j in range(sets.shape[2]):
        a = sets[:, :, j]
        color = f"C{j % 10}"
        if psi0 is None:
            suffix = f" (parameter set {j})" if sets.shape[2] > 1 else ""
        else:  # disturbance axis before the parameter sets
            suffix = f" ($\\psi_0$ = {psi0[j // n_sets]:.3g} rad" + (f", set {j % n_sets})" if n_sets > 1 else ")")
        with np.errstate(all="ignore"), warnings.catch_warnings():
            # speeds where every lane failed have no mean: NaN, not a warning
            warnings.simplefilter("ignore", RuntimeWarning)
            mean = np.nanmean(a, axis=1)
            lo, hi = np.nanmin(a, axis=1), np.nanmax(a, axis=1)
            sd = np.nanstd(a, axis=1)
        ax.plot(V, mean, color=color, lw=1.5, label=f"mean over {n_r} realisation{'s' if n_r > 1 else ''}{suffix}")
        if n_r > 1:
            ax.fill_between(V, lo, hi, color=color, alpha=0.18, lw=0, label=f"min-max spread{suffix}")
            ax.plot(V, mean + sd, color=color, lw=0.6, ls="--", label=f"mean $\\pm$ 1 std{suffix}")
            ax.plot(V, np.maximum(mean - sd, 0.0), color=color, lw=0.6, ls="--")
    failed = np.any(np.asarray(result.status).reshape(n_v, -1) != 0, axis=1)
    if failed.any():
        ax.plot(V[failed], np.zeros(failed.sum()), "x", color="red", ms=5,
                label=f"speeds with failed runs ({int(failed.sum())})")
    ax.set_xlabel("forward speed V [m/s]")
    ax.set_ylabel(r"steady shimmy amplitude max$|\psi - \psi_{eq}|$ [rad]")
    ax.set_xlim(V.min(), V.max() if V.max() > V.min() else V.min() + 1.0)
    ax.set_ylim(bottom=0.0)
    ax.grid(alpha=0.3)
    top = ax.secondary_xaxis("top", functions=KMH)
    top.set_xlabel("forward speed [km/h]")
    ax.legend(loc="upper right", fontsize=8)
    if title is None:
        s = result.settings
        rw = s["runway"]["kind"]
        if rw == "rough":
            rw = (f"rough runway (sigma_r = {s['runway']['sigma_r_m']:g} m, "
                  f"alpha_r = {s['runway']['alpha_r_rad_per_m']:g} rad/m, seed {s['seed']})")
        else:
            rw = f"{rw} runway"
        title = (f"{s['model']}{' (' + s['variant'] + ')' if s['variant'] else ''}: {rw}; "
                 f"amplitude over the last {s['window_s']:g} s of {s['t_final_s']:g} s")
    fig.suptitle(title, fontsize=9)
    return fig
