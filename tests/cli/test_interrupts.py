"""Long simulations run in segments: same result as one solve, and SIGINT / SIGTERM stop them at once."""

import contextlib
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import jax
import numpy as np
import pytest

import shimmy_jax as sj
from shimmy_jax.simulation import _simulate, _solve

ROOT = Path(__file__).resolve().parents[2]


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
    ref = _solve.solve(
        standard_params, 30.0, sj.FlatRunway(), model.initial_state(standard_params, 30.0), many.ts,
        max_steps=50_000, model=model,
    )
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


def _long_xla_loop():
    """A jitted loop of a few seconds that returns nothing to Python until it ends."""
    import jax
    import jax.numpy as jnp

    f = jax.jit(lambda x, n: jax.lax.fori_loop(0, n, lambda i, c: c * (1.0 + 1e-12) + 1e-15, x))
    x = jnp.ones(8)
    t0 = time.perf_counter()
    jax.block_until_ready(f(x, 10**7))
    per_iter = (time.perf_counter() - t0) / 10**7
    return f, x, int(min(3.0 / max(per_iter, 1e-10), 2**31 - 1))  # about 3 s


@contextlib.contextmanager
def _sigint_after(delay_s: float):
    """The command line's handlers installed, and SIGINT sent to this process `delay_s` from now."""
    from shimmy_jax import _interrupts

    restore = _interrupts.install()
    timer = threading.Timer(delay_s, os.kill, (os.getpid(), signal.SIGINT))
    try:
        timer.start()
        yield
    finally:
        timer.cancel()
        restore()


def test_call_honours_sigint_while_xla_computes():
    """A signal raises in the waiting thread within a fraction of a second, not when XLA returns."""
    from shimmy_jax import _interrupts

    f, x, n = _long_xla_loop()
    t0 = time.monotonic()
    with _sigint_after(0.3), pytest.raises(KeyboardInterrupt):
        _interrupts.call(f, x, n)
    waited = time.monotonic() - t0
    assert waited < 1.5
    assert _interrupts.pending() == signal.SIGINT


def test_run_command_honours_sigint_outside_call_and_keeps_the_commands_own_message():
    """A command computing on its own thread (not through `call`: a compilation, say) is left at once;
    one that stops at its next check raises its own interrupt, whose message says what it saved."""
    from shimmy_jax import SweepInterrupted, _interrupts

    f, x, n = _long_xla_loop()
    t0 = time.monotonic()
    with _sigint_after(0.3), pytest.raises(KeyboardInterrupt) as err:
        _interrupts.run_command(lambda: jax.block_until_ready(f(x, n)))
    waited = time.monotonic() - t0
    assert waited < 0.3 + _interrupts.GRACE_S + 0.5 and not isinstance(err.value, SweepInterrupted)

    def polite():
        while True:
            try:
                _interrupts.check()
            except KeyboardInterrupt:
                raise SweepInterrupted("3 chunks saved", finished=3, total=9) from None
            time.sleep(0.01)

    with _sigint_after(0.3), pytest.raises(SweepInterrupted, match="3 chunks saved"):
        _interrupts.run_command(polite)
    assert _interrupts.run_command(lambda a, b: a + b, 2, 3) == 5
    with pytest.raises(ZeroDivisionError):
        _interrupts.run_command(lambda: 1 / 0)


def test_swallowed_interrupt_raised_again():
    """An interrupt caught on the way (by code that catches BaseException) is raised at the next check."""
    from shimmy_jax import _interrupts
    from shimmy_jax._errors import Terminated

    restore = _interrupts.install()
    try:
        try:
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(1.0)
        except BaseException:  # noqa: BLE001 - what a careless library does
            pass
        with pytest.raises(Terminated):
            _interrupts.check()
        with pytest.raises(Terminated):  # and before any further computation
            _interrupts.call(lambda: 1)
    finally:
        restore()
    assert _interrupts.install()() is None and _interrupts.pending() is None  # a new command starts clean


_IN_A_FINALISER = """
import os, signal, sys, time
from shimmy_jax import _interrupts

restore = _interrupts.install()

class Finalised:
    def __del__(self):  # where Python cannot propagate an exception (as in JAX's gc callback)
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(0.5)

Finalised()
try:
    _interrupts.check()
except KeyboardInterrupt:
    print("raised again")
restore()

class Failing:
    def __del__(self):
        raise RuntimeError("a finaliser's own error")

Failing()
"""


def test_interrupt_inside_a_finaliser_prints_no_traceback():
    """SIGINT inside a finaliser: no "Exception ignored" traceback for it, and the next check raises it;
    other unraisable exceptions are still reported."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    done = subprocess.run([sys.executable, "-c", _IN_A_FINALISER], env=env, capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.strip() == "raised again"
    assert "KeyboardInterrupt" not in done.stderr
    assert "a finaliser's own error" in done.stderr  # the previous hook reports everything else


_LONG_COMMANDS = {
    "sweep-lockstep": ["sweep", "--v-min", "1", "--v-max", "80", "--n-v", "400", "--t-final", "40",
                       "--strategy", "lockstep", "--no-progress", "--out", "{out}"],
    "sweep-vmap": ["sweep", "--v-min", "1", "--v-max", "80", "--n-v", "400", "--t-final", "40",
                   "--strategy", "vmap", "--no-progress", "--out", "{out}"],
    # Sized to outlast the 10 s before the signal with room to spare (2026-12-18: --map-n 400 and tune-damper's
    # 200 iterations had become fast enough to finish first).
    "stability-map": ["stability", "--preset", "paper-calibrated", "--map-n", "1000", "--out", "{out}"],
    "cycles": ["cycles", "--preset", "paper-calibrated", "--out", "{out}"],
    "calibrate": ["calibrate", "--set", "K_psi=20000", "--set", "C_psi=15", "--no-amplitudes", "--out", "{out}"],
    "tune-damper": ["tune-damper", "--fz-min", "5000", "--fz-max", "9000", "--iterations", "3000", "--out", "{out}"],
    "rollout": ["rollout", "--preset", "paper-calibrated", "--decel", "0.5,1,2", "--no-progress", "--out", "{out}"],
}


@pytest.mark.slow
@pytest.mark.parametrize("name,sig,rc,word", [(n, signal.SIGINT, 130, "interrupted") for n in _LONG_COMMANDS]
                         + [("sweep-vmap", signal.SIGTERM, 143, "terminated")])
def test_long_commands_stop_within_seconds(tmp_path, name, sig, rc, word):
    """Every long command (and the Diffrax strategies of sweep, whose chunks are single XLA calls) stops
    within 2.5 s of SIGINT or SIGTERM, with its one-line message and no crash."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    argv = [a.format(out=tmp_path / "o") for a in _LONG_COMMANDS[name]]
    proc = subprocess.Popen([sys.executable, "-c", WITH_SIGINT, *argv], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        time.sleep(10)  # import, compile, and into the work
        assert proc.poll() is None, "finished before the signal: make the case longer"
        t0 = time.monotonic()
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=60)
        waited = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.communicate()  # reaps it and closes its pipes, however the test ended (no ResourceWarning later)
    assert proc.returncode == rc, err[-2000:]
    assert word in err and "Traceback" not in err
    assert waited < 2.5


_TWO_THREADS = """
import os, sys, threading
import jax
jax.config.update("jax_num_cpu_devices", 1)
import numpy as np
import shimmy_jax as sj
p = sj.NLG5Params.defaults()
def work(k):
    for i in range(3):
        sj.critical_speeds(p.replace(K_psi=np.linspace(1e4, 5e4, 7 + k + 3 * i)), 0.5, 90.0)
threads = [threading.Thread(target=work, args=(k,), daemon=True) for k in range(2)]
for t in threads:
    t.start()
for t in threads:
    t.join(60)
print("alive", sum(t.is_alive() for t in threads), flush=True)
os._exit(0)
"""


def test_two_threads_computing_at_once_finish():
    """Two threads of critical speeds at once: computations through `call` are taken in turn (without the turns,
    XLA:CPU hung with every thread idle in 3 of 3 processes)."""
    env = dict(os.environ, PYTHONPATH=str(ROOT), SHIMMY_JAX_CACHE_DIR="")
    r = subprocess.run([sys.executable, "-c", _TWO_THREADS], env=env, capture_output=True, text=True, timeout=300)
    assert r.stdout.split() == ["alive", "0"], r.stderr[-2000:]
