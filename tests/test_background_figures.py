"""`plot._base.background_saving`: `reproduce` draws each study's figures in a worker thread."""

import hashlib
import threading
import time

import numpy as np
import pytest

from shimmy_jax.plot._base import background_saving, plt, save_figure


def _figure():
    fig, ax = plt.subplots(constrained_layout=True)
    ax.plot(np.sin(np.linspace(0.0, 6.0, 200)))
    ax.set_xlabel(r"torsion $\psi$ [rad]")
    return fig


def _digest(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_figures_saved_in_the_background_are_the_same_files_and_all_written_at_the_end(tmp_path):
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
