"""Gradients of the shimmy amplitude with respect to any parameter, through the Diffrax solve.

The amplitude of one run is a function of the parameter set: the model is
integrated from its equilibrium with the shimmy angle displaced by `psi0` to
`t_final`, the angle is sampled on the final window [t_final - window, t_final],
and the samples are reduced by `smooth_amplitude` (sqrt(2) RMS, differentiable
everywhere) or `steady_amplitude` (peak |psi|, differentiable almost everywhere:
its derivative is that of the largest sample's parabolic vertex).

Two ways to differentiate, chosen by `mode`:

* ``"forward"``: `jax.jacfwd` with `diffrax.ForwardMode()`; one tangent per
  parameter carried through the solve. Cost grows with the number of parameters.
* ``"reverse"``: `jax.grad` with `diffrax.RecursiveCheckpointAdjoint()` (binomial
  checkpointing of the solver steps); cost independent of the number of
  parameters, one backward pass per output (vmapped over a batch).

`benchmarks/bench_gradients.py` measures both against a plain solve;
docs/performance.md ("Gradients") records the numbers.

Batches: `amplitude_gradients` evaluates a grid of speeds times runway
realisations (vmapped), returning every amplitude and its gradient per lane.
A lane whose solve failed (diverged, step limit) has status != 0 and NaN
amplitude and gradient; it is reported, never silently averaged.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Sequence

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .. import _interrupts
from .._errors import ArgumentError
from .._jit import compiled_for
from .._json import JsonResult
from ..models import GearModel
from ..models._convention import default_model, model_and_params
from ..models._params import Parameters
from ..models._runway import FlatRunway, Runway
from ._metrics import smooth_amplitude, steady_amplitude
from ._settings import AmplitudeSettings, RunSettings
from ._solve import solve

__all__ = [
    "AmplitudeSettings",
    "AmplitudeGradients",
    "amplitude",
    "amplitude_gradients",
    "check_keys",
    "STIFFNESS_DAMPING",
]

MODES = ("forward", "reverse")

STIFFNESS_DAMPING = ("K_psi", "C_psi", "K_s", "C_s", "K_delta", "C_delta", "K_t", "C_t")
"""The stiffness and damping parameters of the `nlg5` gear."""


def _amplitude_core(model, params, V, runway, settings: AmplitudeSettings, adjoint):
    """(amplitude in rad, status code) of one run. Jittable and differentiable."""
    ts = jnp.asarray(settings.save_times)
    y0 = model.initial_state(params, V, settings.psi0)
    out = solve(
        params, V, runway, y0, ts, rtol=settings.rtol, atol=settings.atol, max_steps=settings.steps, adjoint=adjoint,
        model=model,
    )
    k = model.index(model.angle)
    eq = model.equilibrium(params, V)[k]
    x = out.ys[1:, k]
    amp = smooth_amplitude(x, eq) if settings.measure == "smooth" else steady_amplitude(x, eq)
    # A failed lane (diverged, step limit) must not pass for an amplitude.
    return jnp.where(out.status == 0, amp, jnp.nan), out.status


_amplitude_jit = eqx.filter_jit(_amplitude_core)


def check_keys(model: GearModel, keys: Sequence[str] | None) -> tuple[str, ...]:
    """The parameter keys to differentiate with respect to (all of the model's if None).

    Raises:
        ParameterError: for an unknown key (naming it and the accepted keys).
    """
    if keys is None:
        return model.Params.keys()
    keys = tuple(keys)
    if not keys:
        raise ArgumentError("wrt", keys, f"one or more of: {', '.join(model.Params.keys())}")
    for k in keys:
        model.Params.check_key(k)
    return keys


def _set(params: Parameters, values: dict) -> Parameters:
    """`params` with some fields replaced by (possibly traced) values; no validation."""
    return eqx.tree_at(lambda p: [getattr(p, k) for k in values], params, list(values.values()))


def _check_single(model, params):
    model, params = model_and_params(model, params)
    if params.batch_shape != ():
        raise ArgumentError("params", f"batch shape {params.batch_shape}", "a single parameter set")
    model.check_params(params)
    return params


def amplitude(params: Parameters | None = None, V: float = 30.0, *, model: GearModel | None = None,
              runway: Runway | None = None, settings: RunSettings | None = None,
              adjoint: diffrax.AbstractAdjoint | None = None):
    """The shimmy amplitude of one run as a differentiable JAX function of `params` and `V`.

    Differentiate it with `jax.grad` (reverse mode; `adjoint` default
    `RecursiveCheckpointAdjoint`) or `jax.jacfwd` (pass `adjoint=diffrax.ForwardMode()`).
    No argument checks on traced values; NaN where the solve failed.

    Args:
        params: parameter set (default: the model's defaults).
        V: forward speed, m/s.
        model: gear model (default `NLG5()`).
        runway: runway profile (default flat).
        settings: run length, window, measure and tolerances: `AmplitudeSettings`, or any `RunSettings`
            (its None fields take `AmplitudeSettings`' defaults; default `AmplitudeSettings()`).
        adjoint: diffrax adjoint.

    Returns:
        Scalar JAX array: the amplitude of the model's angle, rad.
    """
    model = default_model(model)
    params = model.Params.defaults() if params is None else params
    runway = FlatRunway() if runway is None else runway
    settings = AmplitudeSettings.of(settings)
    return _amplitude_jit(model, params, jnp.asarray(V, jnp.float64), runway, settings, adjoint)[0]


@dataclasses.dataclass(frozen=True)
class AmplitudeGradients(JsonResult):
    """Amplitudes and their gradients over a batch of speeds and runway realisations.

    Attributes:
        keys: the parameters differentiated, in order.
        speeds_mps: speeds, m/s, shape (n_speeds,).
        amplitude_rad: amplitudes, rad, shape (n_speeds, n_runways).
        gradient: d amplitude / d parameter in rad per SI unit of the parameter,
            shape (n_speeds, n_runways, n_keys).
        status: solve status per lane (0 = ok; see `STATUS_NAMES`), shape (n_speeds, n_runways).
        values: the parameter values, SI, shape (n_keys,).
        mode: "forward" or "reverse".
        run_s, compile_s: wall times, s.
    """

    keys: tuple[str, ...]
    speeds_mps: np.ndarray
    amplitude_rad: np.ndarray
    gradient: np.ndarray
    status: np.ndarray
    values: np.ndarray
    mode: str
    run_s: float
    compile_s: float

    @property
    def ok(self) -> bool:
        return bool(np.all(self.status == 0))

    def normalised(self) -> np.ndarray:
        """d ln A / d ln p, shape (n_speeds, n_runways, n_keys) (dimensionless)."""
        return self.gradient * self.values / self.amplitude_rad[..., None]

    def as_dict(self, i: int = 0, r: int = 0) -> dict[str, float]:
        """{key: dA/dp} of lane (speed i, runway r), SI."""
        return {k: float(g) for k, g in zip(self.keys, self.gradient[i, r])}


def _stack_runways(runways):
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *runways)


def _n_lanes(runways) -> int:
    leaves = jax.tree_util.tree_leaves(runways)
    return int(leaves[0].shape[0]) if leaves else 1


@eqx.filter_jit
def _batch_values_and_grads(model, params, keys, theta, speeds, runways, settings, mode):
    """Amplitude and gradient of every (speed, runway) lane; vmapped."""

    def lane(th, v, rw):
        adj = diffrax.ForwardMode() if mode == "forward" else diffrax.RecursiveCheckpointAdjoint()

        def f(t):
            p = _set(params, dict(zip(keys, t)))
            return _amplitude_core(model, p, v, rw, settings, adj)

        if mode == "forward":
            def g(t):
                a, s = f(t)
                return a, (a, s)

            da, (a, s) = jax.jacfwd(g, has_aux=True)(th)
        else:
            (a, s), da = jax.value_and_grad(f, has_aux=True)(th)
        return a, da, s

    # The lane index rides along so that runways without arrays (flat) still vmap.
    n_rw = _n_lanes(runways)

    def over_runways(v):
        return jax.vmap(lambda _, rw: lane(theta, v, rw))(jnp.arange(n_rw), runways)

    return jax.vmap(over_runways)(speeds)


def amplitude_gradients(params: Parameters | None = None, speeds=(30.0,), *, model: GearModel | None = None,
                        runways: Sequence[Runway] | None = None, wrt: Sequence[str] | None = None,
                        settings: RunSettings | None = None, mode: str = "forward") -> AmplitudeGradients:
    """Amplitudes and their gradients for every speed and runway realisation (one batched call).

    Args:
        params: one parameter set (default: the model's defaults).
        speeds: forward speeds, m/s (1-D).
        model: gear model (default `NLG5()`).
        runways: runway profiles of one type (e.g. `RoughRunway().realise(key)` for several
            keys, or `TabulatedRunway` rows); default one flat runway.
        wrt: parameter keys to differentiate with respect to (default: all).
        settings: `AmplitudeSettings` or any `RunSettings` (default: 3 s runs, smooth amplitude over the
            last 1 s; None fields take `AmplitudeSettings`' defaults).
        mode: "forward" (`jax.jacfwd` + `diffrax.ForwardMode`) or "reverse"
            (`jax.grad` + `diffrax.RecursiveCheckpointAdjoint`).

    Returns:
        `AmplitudeGradients`.

    Raises:
        ArgumentError, ParameterError: for bad speeds, keys, mode or settings.
    """
    model = default_model(model)
    params = _check_single(model, params)
    if mode not in MODES:
        raise ArgumentError("mode", mode, " or ".join(MODES))
    keys = check_keys(model, wrt)
    v = np.atleast_1d(model.check_speed(speeds, "speeds")).astype(np.float64)
    if v.ndim != 1:
        raise ArgumentError("speeds", speeds, "a 1-D list of speeds (m/s)")
    runways = [FlatRunway()] if runways is None else list(runways)
    if not runways:
        raise ArgumentError("runways", runways, "one or more runway profiles")
    settings = AmplitudeSettings.of(settings)
    theta = jnp.asarray([getattr(params, k) for k in keys], jnp.float64)
    args = (model, params, keys, theta, jnp.asarray(v), _stack_runways(runways), settings, mode)
    compiled, compile_s = compiled_for(_batch_values_and_grads, *args)
    t1 = time.perf_counter()
    t0 = t1 - compile_s
    a, da, s = _interrupts.call(compiled, *args)
    t2 = time.perf_counter()
    a, da, s = np.asarray(a), np.asarray(da), np.asarray(s)
    da = np.where(np.isfinite(a)[..., None], da, np.nan)
    return AmplitudeGradients(keys=keys, speeds_mps=v, amplitude_rad=a, gradient=da, status=s,
                              values=np.asarray(theta), mode=mode, run_s=t2 - t1, compile_s=t1 - t0)
