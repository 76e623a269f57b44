"""A rough lane's per-step cell window (`TabulatedRunway.window`) against the table it is cut from.

The fused loop steps a block of rough lanes on the few cells each lane's step can reach, read once
per step, while every lane's step fits in its window, and on the table (one gather per stage) while
one does not (`shimmy_jax.simulation.sweep._fused.segment`, `_lanes.lane_window`). The contract: the same
bits as the table alone, lane for lane, fallback included.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import STANDARD_SHIMMY

import shimmy_jax as sj
from shimmy_jax import _jit
from shimmy_jax.simulation.sweep import _lanes


def _table(length=60.0, realisations=3):
    return sj.RoughRunway().tabulate(jax.random.split(jax.random.key(3), realisations), length)


def test_window_evaluates_the_table_inside_and_nan_outside():
    """Within its cells a window gives the table's profile (to rounding: XLA:CPU may contract the
    Horner steps to fused multiply-adds differently in the two programs); beyond them NaN; `fits`
    says whether every position between the two ends lies in the window."""
    table = _table()
    dx = float(table.dx)
    rng = np.random.default_rng(1)
    rows = jnp.asarray(rng.integers(0, 3, 400), jnp.int32)
    x0 = jnp.asarray(rng.uniform(0.0, 55.0, 400))
    span = jnp.asarray(rng.uniform(0.0, 3.0 * dx, 400))  # from inside one cell to over three
    xs = x0[:, None] + span[:, None] * jnp.linspace(0.0, 1.0, 7)
    for size in (1, 2, 3):
        def one(r, a, b, x, size=size):
            win, fits = table.select(r).window(a, b, size)
            return win.profile(x), table.select(r).profile(x), fits, win.first

        (q_w, dq_w), (q_t, dq_t), fits, first = jax.jit(jax.vmap(one))(rows, x0, x0 + span, xs)
        cell = np.floor(np.asarray(xs) / dx)
        inside = (cell >= np.asarray(first)[:, None]) & (cell < np.asarray(first)[:, None] + size)
        np.testing.assert_array_equal(np.asarray(fits), inside.all(axis=1))
        np.testing.assert_allclose(np.asarray(q_w)[inside], np.asarray(q_t)[inside], rtol=0, atol=1e-15)
        np.testing.assert_allclose(np.asarray(dq_w)[inside], np.asarray(dq_t)[inside], rtol=1e-12, atol=1e-15)
        assert np.all(np.isnan(np.asarray(q_w)[~inside])) and np.all(np.isnan(np.asarray(dq_w)[~inside]))
        assert np.asarray(fits).any() and not np.asarray(fits).all()


def test_window_at_the_table_ends():
    """Before the first node and past the last cell the table clips to its end cells; the window too."""
    table = _table(length=2.0, realisations=1)
    n_cells = table.cells.shape[-2]
    end = float(table.dx) * (n_cells + 5)
    for a, b in ((-0.5, 0.001), (end - 0.01, end)):
        win, fits = table.window(a, b, 2)
        assert bool(fits)
        x = jnp.linspace(a, b, 5)
        np.testing.assert_allclose(np.asarray(win.profile(x)), np.asarray(table.profile(x)), rtol=1e-12, atol=1e-15)


@pytest.fixture
def counted_windows(monkeypatch):
    """Records, for every evaluation of a block's window test, whether every lane's step fitted."""
    seen = []
    original = _lanes.lane_window

    def lane_window(*args, **kw):
        window = original(*args, **kw)
        if window is None:
            return None

        def counted(t0, tn):
            near, fits = window(t0, tn)
            jax.debug.callback(lambda f: seen.append(bool(np.all(f))), fits)
            return near, fits

        return counted

    monkeypatch.setattr(_lanes, "lane_window", lane_window)
    # A fresh compile cache: a program that an earlier test of this process compiled for the same layout
    # holds the unpatched window (the cache keys on the layout, not on `lane_window`).
    monkeypatch.setattr(_jit, "_CACHE", {})
    return seen


@pytest.mark.parametrize("cells", [pytest.param(1, marks=pytest.mark.slow), 2, pytest.param(3, marks=pytest.mark.slow)])
def test_fused_rough_lanes_same_bits_with_windows_as_with_the_table(monkeypatch, counted_windows, cells):
    """Rough lanes at 10-75 m/s (two realisations), stepped on windows of 1-3 cells, against the table
    read at every stage (window size 0): the same amplitudes, step counts and statuses, bit for bit.
    The first step (diffrax's 0.01 s) travels up to 0.75 m, 37 cells: it outruns every window, so the
    block falls back to the table at least there, and steps on the windows later."""
    params = sj.NLG5Params.defaults().replace(**STANDARD_SHIMMY).with_load_rule()
    kw = dict(t_final=0.4, window=0.2, seed=7, strategy="fused", progress=False)
    speeds = [10.0, 30.0, 55.0, 75.0]
    monkeypatch.setattr(_lanes, "WINDOW_CELLS", 0)
    table = sj.sweep(params, speeds, sj.RoughRunway(), 2, **kw)
    assert not counted_windows  # size 0: no window, every stage reads the table
    monkeypatch.setattr(_lanes, "WINDOW_CELLS", cells)
    windowed = sj.sweep(params, speeds, sj.RoughRunway(), 2, **kw)
    assert not counted_windows[0]  # the first step outruns the windows: the fallback is taken
    assert any(counted_windows)  # and later steps on the windows
    assert np.all(table.status == 0)
    for field in ("amplitude_rad", "smooth_amplitude_rad", "num_steps", "status"):
        np.testing.assert_array_equal(getattr(windowed, field), getattr(table, field), err_msg=field)
