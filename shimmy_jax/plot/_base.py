"""Figures. Matplotlib with the non-interactive Agg backend; every axis labelled with units."""

from __future__ import annotations

import concurrent.futures
import contextlib
import functools
import operator
import os
import pickle
import subprocess
import sys
import warnings
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

__all__ = ["background_saving", "plot_time_response", "save_figure"]

_WORKER: list = []  # the open `background_saving` blocks' (_Saver), innermost last

_LABELS = {
    "psi": r"torsion $\psi$",
    "delta": r"bending $\delta$",
    "x_t": r"tire axial $x_t$",
    "x_s": r"strut axial $x_s$",
    "alpha": r"slip angle $\alpha$",
    "lam": r"tire deflection $\lambda$",
}

KMH = (functools.partial(operator.mul, 3.6), functools.partial(operator.mul, 1.0 / 3.6))
"""m/s to km/h and back, for `secondary_xaxis(functions=KMH)`: plain functions of the standard library,
so that a figure with a km/h axis can be drawn in the figure process (a lambda cannot be pickled)."""


def save_figure(fig, path: str | Path) -> Path:
    """Writes `fig` as a PNG (130 dpi) and closes it.

    A figure with a layout engine (every figure of the package: constrained or tight layout, applied
    when it is drawn) already fits its labels inside the canvas, so it is saved as laid out;
    `bbox_inches="tight"`, which draws the whole figure a second time to measure it (a sixth of the
    saving time), is kept for a figure without one. Inside `background_saving` the figure is written
    by its worker and the file exists once the block has ended.
    """
    path = Path(path)
    kwargs = dict(dpi=130, bbox_inches=None if fig.get_layout_engine() is not None else "tight")
    plt.close(fig)  # out of pyplot's registry now, in this thread: the figure itself stays drawable
    if _WORKER:
        _WORKER[-1].submit(fig, path, kwargs)
    else:
        fig.savefig(path, **kwargs)
    return path


_PROCESS_CODE = """
import os, pickle, signal, sys, traceback, warnings
signal.signal(signal.SIGINT, signal.SIG_IGN)  # an interrupt is the parent's to handle: it closes stdin
out = os.fdopen(os.dup(1), "wb")
os.dup2(2, 1)  # anything printed here goes to stderr, not into the replies
import matplotlib
matplotlib.use("Agg")
import matplotlib.figure
while True:
    try:
        blob, path, kwargs = pickle.load(sys.stdin.buffer)
    except EOFError:
        break
    error = None
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            fig, rc = pickle.loads(blob)
            with matplotlib.rc_context(rc):
                fig.savefig(path, **kwargs)
            del fig
        except BaseException as exc:
            try:
                error = pickle.dumps(exc)
                pickle.loads(error)
            except BaseException:
                error = pickle.dumps(RuntimeError(traceback.format_exc()))
    raised = []
    for w in caught:
        try:
            category = pickle.dumps(w.category)
        except BaseException:
            category = pickle.dumps(UserWarning)
        raised.append((str(w.message), category, w.filename, w.lineno))
    pickle.dump((error, raised), out)
    out.flush()
"""
"""The figure process: reads (pickled (figure, rcParams), path, savefig arguments) from stdin, draws and
writes each, and replies with the pickled exception or None and the warnings drawing raised. It imports
matplotlib and not this package."""

_RC_SKIPPED = ("backend", "backend_fallback", "interactive")


class _ProcessGone(Exception):
    """The figure process exited or its pipes broke."""


class _FigureProcess:
    """One Python process that draws and writes pickled figures, one at a time, for one worker thread."""

    def __init__(self):
        self.proc = subprocess.Popen([sys.executable, "-c", _PROCESS_CODE], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE)

    def save(self, blob: bytes, path: Path, kwargs: dict) -> None:
        """Draws and writes one figure there; raises what drawing it raised, or `_ProcessGone`. Called by
        the worker thread only."""
        try:
            pickle.dump((blob, str(path), kwargs), self.proc.stdin)
            self.proc.stdin.flush()
            error, raised = pickle.load(self.proc.stdout)
        except Exception as exc:  # a broken pipe, an end of file, a reply out of step: it is gone
            raise _ProcessGone from exc
        for message, category, filename, lineno in raised:  # here, under this process's filters
            warnings.warn_explicit(message, pickle.loads(category), filename, lineno)
        if error is not None:
            raise pickle.loads(error)

    def close(self) -> None:
        with contextlib.suppress(OSError):
            self.proc.stdin.close()
        try:
            self.proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self.proc.stdout.close()


class _Saver:
    """A `background_saving` block: one worker thread, and the figure process it hands figures to."""

    def __init__(self):
        self.pool = concurrent.futures.ThreadPoolExecutor(max_workers=1, thread_name_prefix="shimmy-jax-figures")
        self.futures: list = []
        # Started now, so that its imports (about a second) overlap the caller's first piece of work.
        self.process = self.pool.submit(self._start)

    @staticmethod
    def _start():
        try:
            return _FigureProcess()
        except Exception:  # no interpreter to start (an embedded Python): figures are drawn in the thread
            return None

    def submit(self, fig, path: Path, kwargs: dict) -> None:
        path = Path(os.path.abspath(path))  # the process's working directory is the one of the block's start
        rc = {k: v for k, v in matplotlib.rcParams.items() if k not in _RC_SKIPPED}
        try:
            blob = pickle.dumps((fig, rc))
        except Exception:  # e.g. a lambda in a formatter: drawn by the worker thread itself
            self.futures.append(self.pool.submit(fig.savefig, path, **kwargs))
            return
        self.futures.append(self.pool.submit(self._save, blob, path, kwargs))

    def _save(self, blob: bytes, path: Path, kwargs: dict) -> Path:
        process = self.process.result()
        if process is not None:
            try:
                process.save(blob, path, kwargs)
                return path
            except _ProcessGone:  # draw this one and the rest in the thread
                process.close()
                self.process = concurrent.futures.Future()
                self.process.set_result(None)
        # With the settings of now, as for a figure that could not be pickled: setting them here would
        # change them for the caller's thread too.
        fig, _ = pickle.loads(blob)
        fig.savefig(path, **kwargs)
        return path

    def check(self) -> None:
        for f in self.futures:
            if f.done() and f.exception() is not None:
                raise f.exception()

    def close(self) -> None:
        try:
            self.pool.shutdown(wait=True)
        finally:
            # At once if the process has started; if the wait was interrupted before it had, as soon as it has.
            self.process.add_done_callback(_close_started)


def _close_started(started: concurrent.futures.Future) -> None:
    process = None if started.exception() is not None else started.result()
    if process is not None:
        process.close()


@contextlib.contextmanager
def background_saving():
    """Within this block `save_figure` hands each figure to a worker while the caller goes on; the block
    ends once every figure is written, raising the first failure. It yields a function that raises the
    first failure among the figures written so far (for a caller that checks between pieces of work
    rather than at the end).

    The worker is a second Python process, started when the block opens: `save_figure` pickles the figure
    (with matplotlib's settings of the moment) and the process draws and writes it, one figure at a time,
    in order; the warnings drawing raises are raised again here. Drawing a figure is Python work (text
    layout above all) that would hold this process's interpreter lock while the caller traces and
    dispatches its programs; in a process of its own it only shares the cores. A figure that cannot be
    pickled (a lambda in a formatter, say) is drawn by a worker thread of this process instead, with the
    settings of the moment it is drawn, as is every figure where no process can be started or after it
    is gone. The caller only creates figures, which draws nothing.
    """
    saver = _Saver()
    _WORKER.append(saver)
    try:
        yield saver.check
    finally:
        _WORKER.remove(saver)
        saver.close()
    for f in saver.futures:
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
