"""Long simulations run in segments: same result as one solve, and SIGINT / SIGTERM stop them at once."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import shimmy_jax as sj
from shimmy_jax import _simulate

ROOT = Path(__file__).resolve().parent.parent


def test_segmented_solve_equals_one_solve(standard_params, monkeypatch):
    """Segments of 997 steps continue exactly: same steps, same states, as one segment and as `solve`."""
    kw = dict(t_final=0.6, dt_save=1e-3)
    monkeypatch.setattr(_simulate, "SEGMENT_STEPS", 10**6)
    one = sj.simulate(standard_params, 30.0, **kw)
    monkeypatch.setattr(_simulate, "SEGMENT_STEPS", 997)
    many = sj.simulate(standard_params, 30.0, **kw)
    assert many.num_steps > 3 * 997  # several segments really ran
    assert (many.num_steps, many.num_accepted) == (one.num_steps, one.num_accepted)
    np.testing.assert_allclose(many.ys, one.ys, rtol=1e-12, atol=1e-15)
    # And the unsegmented core `solve` (the sweep's) agrees within rounding.
    model = sj.NLG5()
    ref = _simulate.solve(model, standard_params, 30.0, sj.FlatRunway(), model.initial_state(standard_params, 30.0),
                          many.ts, max_steps=50_000)
    assert int(ref.num_steps) == many.num_steps
    np.testing.assert_allclose(many.ys, np.asarray(ref.ys), rtol=1e-9, atol=1e-13)


def test_step_limit_exact_across_segments(standard_params, monkeypatch):
    monkeypatch.setattr(_simulate, "SEGMENT_STEPS", 400)
    run = sj.simulate(standard_params, 30.0, t_final=0.5, max_steps=1000, throw=False)
    assert run.status == "max_steps" and run.num_steps == 1000


# `python -m shimmy_jax ...` with SIGINT raising KeyboardInterrupt even where this test runs with it
# ignored (a background job without job control hands its children SIGINT ignored).
WITH_SIGINT = ("import runpy, signal; signal.signal(signal.SIGINT, signal.default_int_handler); "
               "runpy.run_module('shimmy_jax', run_name='__main__', alter_sys=True)")


@pytest.mark.slow
@pytest.mark.parametrize("sig,rc,word", [(signal.SIGINT, 130, "interrupted"), (signal.SIGTERM, 143, "terminated")])
def test_long_simulate_stops_within_seconds(tmp_path, sig, rc, word):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen([sys.executable, "-c", WITH_SIGINT, "simulate", "--t-final", "1e4", "--dt-save", "10",
                             "--out", str(tmp_path / "o")], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        time.sleep(25)  # import, compile, and well into the solve
        assert proc.poll() is None
        t0 = time.monotonic()
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=30)
        assert time.monotonic() - t0 < 2.5
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == rc and word in err and "Traceback" not in err
    assert not (tmp_path / "o" / "summary.json").exists()
