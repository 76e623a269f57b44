"""`plot._base.background_saving`: `reproduce` draws each study's figures in a figure process (or a worker
thread, for a figure that cannot be pickled)."""

import hashlib
import threading
import time

import matplotlib
import numpy as np
import pytest
from matplotlib.figure import Figure
from matplotlib.ticker import FuncFormatter

from shimmy_jax.plot import _base
from shimmy_jax.plot._base import KMH, background_saving, plt, save_figure


def _figure():
    fig, ax = plt.subplots(constrained_layout=True)
    ax.plot(np.sin(np.linspace(0.0, 6.0, 200)))
    ax.set_xlabel(r"torsion $\psi$ [rad]")
    return fig


def _digest(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_figures_that_cannot_be_pickled_are_drawn_by_the_worker_thread(tmp_path):
    direct = save_figure(_figure(), tmp_path / "direct.png")
    threads = []
    with background_saving():
        figures = [_figure() for _ in range(3)]
        for fig in figures:
            real = fig.savefig
            fig.savefig = lambda *a, real=real, **k: (threads.append(threading.current_thread()), real(*a, **k))
        paths = [save_figure(fig, tmp_path / f"bg{i}.png") for i, fig in enumerate(figures)]
        # out of pyplot's registry at once, drawn by the worker
        assert not {fig.number for fig in figures} & set(plt.get_fignums())
    assert len(threads) == 3 and threading.main_thread() not in threads
    assert [_digest(p) for p in paths] == [_digest(direct)] * 3


def test_a_failed_save_is_raised_by_the_check_and_when_the_block_ends(tmp_path):
    with pytest.raises(FileNotFoundError):
        with background_saving() as check:
            save_figure(_figure(), tmp_path / "missing-folder" / "a.png")
            save_figure(_figure(), tmp_path / "b.png")
            deadline = time.monotonic() + 60
            with pytest.raises(FileNotFoundError):  # between studies, as `reproduce` checks
                while time.monotonic() < deadline:
                    check()
                    time.sleep(0.05)
    assert (tmp_path / "b.png").stat().st_size > 0


def test_figures_are_drawn_by_the_figure_process_into_the_same_files(tmp_path, monkeypatch):
    def kmh_figure():
        fig = _figure()
        fig.axes[0].secondary_xaxis("top", functions=KMH).set_xlabel("speed [km/h]")
        return fig

    direct = [save_figure(_figure(), tmp_path / "direct.png"), save_figure(kmh_figure(), tmp_path / "kmh.png")]
    drawn_here = []
    real = Figure.savefig
    monkeypatch.setattr(Figure, "savefig", lambda self, *a, **k: (drawn_here.append(self), real(self, *a, **k)))
    with background_saving():
        paths = [save_figure(_figure() if i % 2 == 0 else kmh_figure(), tmp_path / f"bg{i}.png") for i in range(4)]
        process = _base._WORKER[-1].process.result()
    assert drawn_here == []  # none drawn in this process
    assert process.proc.returncode == 0  # and the figure process ended with the block
    assert [_digest(p) for p in paths] == [_digest(d) for d in direct] * 2


def test_the_figure_process_draws_with_the_settings_of_the_moment_of_saving(tmp_path, monkeypatch):
    grey_rc = {"savefig.facecolor": "0.8", "lines.linewidth": 4.0}
    with matplotlib.rc_context(grey_rc):
        direct = save_figure(_figure(), tmp_path / "direct.png")
    drawn_here = []
    real = Figure.savefig
    monkeypatch.setattr(Figure, "savefig", lambda self, *a, **k: (drawn_here.append(self), real(self, *a, **k)))
    with background_saving():
        with matplotlib.rc_context(grey_rc):
            grey = save_figure(_figure(), tmp_path / "grey.png")
        # back to the defaults before the block ends: each figure keeps the settings of its saving
        plain = save_figure(_figure(), tmp_path / "plain.png")
    assert drawn_here == []  # both drawn by the figure process
    assert _digest(grey) == _digest(direct) != _digest(plain)


def test_after_the_figure_process_is_gone_the_thread_draws_the_rest(tmp_path):
    threads = []
    with background_saving():
        first = save_figure(_figure(), tmp_path / "first.png")
        saver = _base._WORKER[-1]
        saver.futures[-1].result()
        saver.process.result().proc.kill()
        fig = _figure()
        fig.axes[0].xaxis.set_major_formatter(FuncFormatter(lambda x, _: f"{x:g} s"))  # no pickle: the thread
        real = fig.savefig
        fig.savefig = lambda *a, **k: (threads.append(threading.current_thread()), real(*a, **k))
        lam = save_figure(fig, tmp_path / "lambda.png")
        rest = [save_figure(_figure(), tmp_path / f"rest{i}.png") for i in range(2)]
    assert len(threads) == 1 and threads[0] is not threading.main_thread()
    assert lam.stat().st_size > 0
    assert [_digest(p) for p in rest] == [_digest(first)] * 2


def test_warnings_of_drawing_in_the_figure_process_are_raised_here(tmp_path):
    fig = _figure()
    fig.axes[0].set_title("\u6f22")  # a glyph the default font lacks: matplotlib warns when it draws
    with pytest.warns(UserWarning, match="missing from font"):
        with background_saving():
            path = save_figure(fig, tmp_path / "warned.png")
    assert path.stat().st_size > 0


def test_a_relative_path_is_the_callers(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with background_saving():
        (tmp_path / "later").mkdir()
        monkeypatch.chdir(tmp_path / "later")
        save_figure(_figure(), "here.png")
    assert (tmp_path / "later" / "here.png").stat().st_size > 0


def test_a_figure_process_started_after_an_interrupted_close_is_closed(monkeypatch):
    """An interrupt while the block waits for its worker, before the process has started: the process is
    closed once it has, not left running."""
    go, closed = threading.Event(), []

    class Process:
        def close(self):
            closed.append(self)

    def start():
        go.wait(10)
        return Process()

    monkeypatch.setattr(_base._Saver, "_start", staticmethod(start))
    saver = _base._Saver()
    real_shutdown = saver.pool.shutdown

    def interrupted(wait=True):
        raise KeyboardInterrupt

    monkeypatch.setattr(saver.pool, "shutdown", interrupted)
    with pytest.raises(KeyboardInterrupt):
        saver.close()
    assert closed == []  # not started yet
    go.set()
    real_shutdown(wait=True)
    assert len(closed) == 1
