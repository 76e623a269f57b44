"""The Diffrax programs of `simulate` and identification, and the rollouts' fused chunks, hold no host callback.

JAX's persistent compilation cache does not keep a program with a host callback, so a second run
of a command would compile it again. Diffrax's checks of traced save times are `eqx.error_if`
callbacks; `_jit.checks_without_callbacks` traces them as NaN substitutions where shimmy_jax builds
the save times itself. Each kernel is lowered with the arguments a public call gave it, and its
StableHLO is searched for callback custom calls; the same solve lowered without the block holds
them (the search can fail).
"""

import concurrent.futures

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import shimmy_jax as sj
from shimmy_jax._jit import checks_without_callbacks


def _callbacks(lowered) -> int:
    return lowered.as_text().count("callback")


class _Captured(Exception):
    pass


def _captured(monkeypatch, module, name):
    """Replaces module.name by a wrapper that records the arguments of its first call and stops the caller
    there (nothing is compiled or solved); returns the record."""
    real = getattr(module, name)
    seen = {"real": real}

    def wrapper(*args, **kwargs):
        seen["args"], seen["kwargs"] = args, kwargs
        raise _Captured

    monkeypatch.setattr(module, name, wrapper)
    return seen


def _solve_saving_on(ts):
    return diffrax.diffeqsolve(diffrax.ODETerm(lambda t, y, a: -y), diffrax.Dopri5(), t0=0.0, t1=1.0, dt0=None,
                               y0=jnp.ones(2), saveat=diffrax.SaveAt(ts=ts),
                               stepsize_controller=diffrax.PIDController(rtol=1e-6, atol=1e-9), throw=False).ys


def test_the_block_removes_the_checks_callbacks_for_its_own_traces_only():
    """Inside the block first, with save times of a shape no other test uses, then the same solve outside
    it: the block's NaN checks never become the trace of a check outside the block (a user's `solve`
    keeps raising), and the search does find the callbacks there."""
    ts = jnp.linspace(0.0, 1.0, 9)

    def quiet(ts):
        with checks_without_callbacks():
            return _solve_saving_on(ts)

    assert _callbacks(jax.jit(quiet).lower(ts)) == 0
    assert _callbacks(jax.jit(_solve_saving_on).lower(ts)) > 0
    np.testing.assert_array_equal(jax.jit(quiet)(ts), jax.jit(_solve_saving_on)(ts))
    with pytest.raises(Exception, match="saveat.ts must"):
        jax.block_until_ready(jax.jit(_solve_saving_on)(ts[::-1]))
    # Inside the block a failed check makes the save times NaN: nothing is saved, no error is raised.
    assert not np.any(np.isfinite(jax.jit(quiet)(ts[::-1])))


def test_other_threads_keep_their_checks_while_a_block_is_open():
    ts = jnp.linspace(0.0, 1.0, 11)
    with checks_without_callbacks(), concurrent.futures.ThreadPoolExecutor(1) as pool:
        elsewhere = pool.submit(lambda: _callbacks(jax.jit(_solve_saving_on).lower(ts))).result()
        here = _callbacks(jax.jit(_solve_saving_on).lower(ts[:10]))
    assert elsewhere > 0 and here == 0


def test_simulate_segment_has_no_callback(monkeypatch):
    from shimmy_jax.simulation import _segmented

    seen = _captured(monkeypatch, _segmented, "compiled_for")
    with pytest.raises(_Captured):
        sj.simulate(sj.NLG5Params.defaults(), 30.0, t_final=0.05, dt_save=1e-3,
                    runway=sj.RoughRunway().realise(jax.random.PRNGKey(0)))
    fn, *args = seen["args"]
    assert _callbacks(fn.lower(*args, **seen["kwargs"])) == 0


def test_rollout_lanes_have_no_callback(monkeypatch):
    from shimmy_jax.simulation.rollout import _chunks

    seen = _captured(monkeypatch, _chunks, "compiled_for")
    with pytest.raises(_Captured):
        sj.rollout(sj.NLG5Params.defaults(), sj.linear_speed(40.0, decel=200.0, v_end=20.0), dt_save=1e-3)
    fn, *args = seen["args"]
    assert fn is _chunks.fused_lanes_solve
    assert _callbacks(fn.lower(*args, **seen["kwargs"])) == 0


def test_identification_program_has_no_callback(monkeypatch):
    from shimmy_jax.design.identification import _solve

    truth = sj.NLG5Params.defaults()
    t = np.linspace(0.0, 0.03, 31)
    record = sj.Record(t=t, speed=30.0, channels={"psi": 0.01 * np.cos(60.0 * t)})  # only its layout matters
    seen = _captured(monkeypatch, _solve, "call_compiled")
    with pytest.raises(_Captured):
        sj.identify([record], truth.replace(K_psi=1.05 * truth.K_psi), ("K_psi",), initial="rest", method="single",
                    max_iterations=3)
    fn, *args = seen["args"]
    assert fn is _solve._lm
    assert _callbacks(fn.lower(*args, **seen["kwargs"])) == 0
