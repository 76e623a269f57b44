"""The fused rollout loop against Diffrax: steps, histories, measures and failures, lane for lane.

`rollout` solves its chunks with the fused loop (`simulation/rollout/_fused.py`), which writes out
Diffrax's Dopri5 and PIDController step rule for many runs at once. Diffrax stays the judge: the
reference is the same `rollout` call with the chunk solve replaced by `_core._lanes_solve`, the
vmap of `diffrax.diffeqsolve` of each run (`rollout_core`). On smooth runways the lanes take
Diffrax's steps one for one, so step counts, end times and statuses are equal and the histories
agree to rounding. Where the field is not smooth (a measured runway's spline knots), or on long
runs through shimmy, a rounding difference can flip one accept/reject decision and the step
sequences part, as Diffrax's own do between chunk widths: the fused run is then checked to be as
accurate as Diffrax's against a tight solve.
"""

import jax.numpy as jnp
import numpy as np
import pytest
from reference_nlg5 import TABLE1

import shimmy_jax as sj
from shimmy_jax.simulation.rollout import _chunks, _core

STANDARD = dict(TABLE1, K_psi=20000.0, C_psi=15.0, M_s=750.0, F_z=750.0 * 9.81)
HIST_RTOL = 1e-9  # histories, of each run's largest |state| (measured: 3e-11 at worst)


def _both(monkeypatch, *args, **kwargs):
    """The same `rollout` call with the fused loop and with the Diffrax reference."""
    fused = sj.rollout(*args, **kwargs)
    with monkeypatch.context() as m:
        m.setattr(_chunks, "fused_lanes_solve", _core._lanes_solve)
        ref = sj.rollout(*args, **kwargs)
    return fused, ref


def _assert_same_runs(fused, ref, hist_rtol=HIST_RTOL, steps_rtol=0.0):
    """Same statuses and end times, steps equal (or within `steps_rtol`), histories within `hist_rtol`
    of each run's largest |state|, NaN (not reached) at the same saves."""
    np.testing.assert_allclose(fused.num_steps, ref.num_steps, rtol=steps_rtol, atol=0)
    np.testing.assert_array_equal(fused.status, ref.status)
    np.testing.assert_allclose(fused.t_end_s, ref.t_end_s, rtol=1e-9)
    assert np.array_equal(np.isnan(fused.ys), np.isnan(ref.ys))
    dev = np.nanmax(np.abs(fused.ys - ref.ys) / np.nanmax(np.abs(ref.ys), axis=1, keepdims=True), axis=(1, 2))
    np.testing.assert_array_less(dev, hist_rtol)


def test_fused_rollout_takes_diffrax_steps_on_rough_runways_and_parameter_batches(monkeypatch):
    """2 decelerations x 2 rough realisations x 2 dampers through the band: every run as Diffrax's."""
    params = sj.NLG5Params.from_dict(STANDARD).replace(C_psi=np.array([15.0, 60.0]))
    prof = sj.linear_speed(40.0, decel=[8.0, 30.0], v_end=25.0)
    fused, ref = _both(monkeypatch, params, prof, runway=sj.RoughRunway(n_harmonics=16), realisations=2, seed=3,
                       t_final=0.6, psi0=0.01)
    assert fused.status.shape == (2, 2, 2) and fused.ok
    _assert_same_runs(fused, ref)
    for f in ("max_amplitude_rad", "t_onset_s", "v_onset_mps", "t_decay_s", "v_decay_mps"):
        np.testing.assert_allclose(getattr(fused, f), getattr(ref, f), rtol=1e-8, equal_nan=True, err_msg=f)
    np.testing.assert_array_equal(fused.above_at_end, ref.above_at_end)


def test_fused_rollout_tabulated_profile_on_a_shared_runway(monkeypatch):
    """A take-off run read from a table, on one harmonic runway that every lane shares."""
    prof = sj.TabulatedSpeed.from_arrays([0.0, 0.2, 0.5, 0.8], [20.0, 26.0, 35.0, 36.0])
    runway = sj.HarmonicRunway(jnp.array([2 * np.pi / 3.0, 2 * np.pi / 1.3]), jnp.array([0.004, 0.001]),
                               jnp.array([0.0, 1.0]))
    params = sj.NLG5Params.from_dict(STANDARD).replace(C_psi=np.array([15.0, 30.0]))
    fused, ref = _both(monkeypatch, params, prof, runway=runway)
    assert fused.ok
    _assert_same_runs(fused, ref)


@pytest.mark.slow  # about 20 s: three rollouts, one of them at rtol 1e-11
def test_fused_rollout_on_a_measured_runway_as_accurate_as_diffrax(monkeypatch):
    """A measured runway is a C1 spline with a knot every 0.1 m (about every 20 steps here): where
    the field's derivative jumps, a rounding difference can move a step across a knot, so the fused
    and Diffrax step sequences part (by one step of 4847 here; Diffrax's own differ between chunk
    widths). Both are then checked against a solve at rtol 1e-11: the fused run's error is Diffrax's."""
    prof = sj.TabulatedSpeed.from_arrays([0.0, 0.2, 0.5, 0.8], [20.0, 26.0, 35.0, 36.0])
    x = np.linspace(0.0, 60.0, 601)
    runway = sj.MeasuredRunway.from_arrays(x, 0.004 * np.sin(2 * np.pi * x / 3.0))
    params = sj.NLG5Params.from_dict(STANDARD)
    fused, ref = _both(monkeypatch, params, prof, runway=runway)
    _assert_same_runs(fused, ref, hist_rtol=1e-3, steps_rtol=0.01)  # measured: 5.8e-5
    tight = sj.rollout(params, prof, runway=runway, rtol=1e-11, atol=1e-14, max_steps=10**6)

    def error(r):
        return np.max(np.abs(r.history(0) - tight.history(0)) / np.max(np.abs(tight.history(0)), axis=0))

    assert error(fused) < 1.5 * error(ref)  # measured: 4.0e-4 against 3.5e-4


def test_fused_rollout_diverging_and_out_of_steps_like_diffrax(monkeypatch):
    """A softening tire leaves its bounds ("diverged", saves after the stop NaN) and a step limit stops
    a run ("max_steps"), in the same chunk as a normal run: where and how each stops is Diffrax's."""
    params = sj.NLG5Params.from_dict(STANDARD).replace(c3=np.array([3.25e6, -3.25e6]))
    prof = sj.constant_speed(30.0)
    fused, ref = _both(monkeypatch, params, prof, t_final=0.5, psi0=0.05)
    assert [sj.STATUS_NAMES[s] for s in fused.status[0, 0]] == ["ok", "diverged"]
    assert 0.05 < fused.t_end_s[0, 0, 1] < 0.45
    _assert_same_runs(fused, ref)
    limited, ref = _both(monkeypatch, params.replace(c3=3.25e6), prof, t_final=0.5, max_steps=50)
    assert sj.STATUS_NAMES[limited.status[0, 0, 0]] == "max_steps" and limited.num_steps[0, 0, 0] == 50
    _assert_same_runs(limited, ref)


_NAN_LIMIT = 3e-3  # rad


class _NaNBeyond(sj.NLG5):
    """The standard gear with a vector field that is NaN wherever |psi| > _NAN_LIMIT (not defined there)."""

    def vector_field(self, t, y, args):
        return jnp.where(jnp.abs(y[0]) > _NAN_LIMIT, jnp.nan, super().vector_field(t, y, args))


def test_fused_rollout_rejects_and_shrinks_steps_into_nan_like_diffrax(monkeypatch):
    """A trial step whose stages meet NaN is rejected and shrunk, per lane, as Diffrax does: the run
    that grows towards the NaN region creeps up to its edge until the step limit, the same steps."""
    prof = sj.constant_speed(np.array([30.0, 70.0]))
    fused, ref = _both(monkeypatch, sj.NLG5Params.from_dict(STANDARD), prof, model=_NaNBeyond(), t_final=0.5,
                       max_steps=6000)
    assert [sj.STATUS_NAMES[s] for s in fused.status[:, 0, 0]] == ["max_steps", "ok"]
    assert 0.05 < fused.t_end_s[0, 0, 0] < 0.45
    _assert_same_runs(fused, ref)


@pytest.mark.slow  # about 10 s each: two more models' programs, both engines
@pytest.mark.parametrize("model", [sj.Somieski(), sj.Thota7()], ids=lambda m: m.name)
def test_fused_rollout_other_models_like_diffrax(monkeypatch, model):
    """The classical models, each through its band at changing speed."""
    prof = sj.linear_speed(60.0, decel=[20.0, 60.0], v_end=20.0)
    fused, ref = _both(monkeypatch, model.Params.defaults(), prof, model=model, t_final=1.0, psi0=0.01)
    assert fused.ok
    _assert_same_runs(fused, ref)
