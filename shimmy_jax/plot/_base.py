"""Figures. Matplotlib with the non-interactive Agg backend; every axis labelled with units."""

from __future__ import annotations

import concurrent.futures
import contextlib
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

__all__ = ["background_saving", "plot_time_response", "save_figure"]

_WORKER: list = []  # the open `background_saving` blocks' (executor, futures), innermost last

_LABELS = {
    "psi": r"torsion $\psi$",
    "delta": r"bending $\delta$",
    "x_t": r"tire axial $x_t$",
    "x_s": r"strut axial $x_s$",
    "alpha": r"slip angle $\alpha$",
    "lam": r"tire deflection $\lambda$",
}


def save_figure(fig, path: str | Path) -> Path:
    """Writes `fig` as a PNG (130 dpi) and closes it.

    A figure with a layout engine (every figure of the package: constrained or tight layout, applied
    when it is drawn) already fits its labels inside the canvas, so it is saved as laid out;
    `bbox_inches="tight"`, which draws the whole figure a second time to measure it (a sixth of the
    saving time), is kept for a figure without one. Inside `background_saving` the figure is written
    by its worker thread and the file exists once the block has ended.
    """
    path = Path(path)
    bbox = None if fig.get_layout_engine() is not None else "tight"
    plt.close(fig)  # out of pyplot's registry now, in this thread: the figure itself stays drawable
    if _WORKER:
        pool, futures = _WORKER[-1]
        futures.append(pool.submit(fig.savefig, path, dpi=130, bbox_inches=bbox))
    else:
        fig.savefig(path, dpi=130, bbox_inches=bbox)
    return path


@contextlib.contextmanager
def background_saving():
    """Within this block `save_figure` draws and writes each figure in one worker thread while the caller
    goes on; the block ends once every figure is written, raising the first failure. It yields a
    function that raises the first failure among the figures written so far (for a caller that checks
    between pieces of work rather than at the end).

    Drawing a figure is Python and Agg work, and most of what a study does next (XLA compiling, programs
    running) holds no Python lock, so on two cores the figures of one study are drawn while the next one
    computes. One worker draws at a time (matplotlib's text and font caches are not shared between
    threads); the caller only creates figures, which draws nothing.
    """
    pool = concurrent.futures.ThreadPoolExecutor(max_workers=1, thread_name_prefix="shimmy-jax-figures")
    futures: list = []
    _WORKER.append((pool, futures))

    def check():
        for f in futures:
            if f.done() and f.exception() is not None:
                raise f.exception()

    try:
        yield check
    finally:
        _WORKER.remove((pool, futures))
        pool.shutdown(wait=True)
    for f in futures:
        f.result()  # the first failure, if any, once all are done


def plot_time_response(result, names=("psi", "delta", "x_t", "x_s", "alpha"), title: str | None = None):
    """Time responses of the given coordinates and the phase portrait of the shimmy angle.

    Args:
        result: a `SimulationResult`.
        names: states or outputs to plot against time (those the model lacks are skipped).
        title: figure title (default: model, speed and status).

    Returns:
        The matplotlib figure.
    """
    names = [n for n in names if n in result.names()]
    panels = len(names) + 1
    ncols = 2
    nrows = -(-panels // ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(11, 2.6 * nrows), constrained_layout=True)
    axes = np.atleast_1d(axes).ravel()
    t = result.ts
    for ax, name in zip(axes, names):
        ax.plot(t, result[name], lw=0.8, color="C0")
        ax.set_xlabel("time t [s]")
        ax.set_ylabel(f"{_LABELS.get(name, name)} [{result.unit(name)}]")
        ax.grid(alpha=0.3)
    ax = axes[len(names)]
    angle = "psi" if "psi" in result.names() else result.state_names[0]
    rate = "d" + angle
    if rate in result.names():
        ax.plot(result[angle], result[rate], lw=0.6, color="C3")
        ax.plot(result[angle][0], result[rate][0], "o", color="k", ms=4, label="start")
        ax.set_xlabel(f"{_LABELS.get(angle, angle)} [{result.unit(angle)}]")
        ax.set_ylabel(rf"$\dot\psi$ [{result.unit(rate)}]" if angle == "psi" else f"{rate} [{result.unit(rate)}]")
        ax.set_title("phase portrait", fontsize=10)
        ax.legend(loc="upper right", fontsize=8)
        ax.grid(alpha=0.3)
    for extra in axes[len(names) + 1 :]:
        extra.set_visible(False)
    if title is None:
        title = (
            f"{result.model}{' (' + result.variant + ')' if result.variant else ''}, "
            f"V = {result.speed_mps:.4g} m/s = {result.speed_mps * 3.6:.4g} km/h, status {result.status}"
        )
    fig.suptitle(title)
    return fig
