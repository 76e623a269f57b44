"""Limit cycles by shooting: the flow over one period, the shooting map, and `find_cycle`.

A periodic orbit of period T through the point y0 is a zero of the shooting map

    F(y0, T) = [ phi_T(y0) - y0 ,  y0[rate] - y_eq[rate] ]

where phi_T is the Diffrax flow over one period and the second row is the phase
condition: the orbit starts where the shimmy angle's rate vanishes (a Poincare
section through the extreme of psi). Models without a rate state use the
orthogonality condition f(y_ref) . (y0 - y_ref) = 0 instead. Newton's method
(optimistix) solves F = 0 with the Jacobian from forward-mode derivatives of the
flow (`diffrax.ForwardMode`); the monodromy matrix d phi_T / d y0 gives the
Floquet multipliers.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from .. import _interrupts
from .._checks import check_arg, check_speed, check_tolerances
from .._errors import ArgumentError
from .._json import plain
from ..models import GearModel
from ..models._convention import default_model
from ..models._params import Parameters
from ..models._runway import FlatRunway
from ..simulation._simulate import simulate

__all__ = ["Cycle", "find_cycle", "cycle_guess_from_simulation"]

CYCLE_RTOL = 1e-10
CYCLE_ATOL = 1e-12
N_SAMPLES = 512
"""Samples per period used for the amplitude (refined by parabolic interpolation)."""


class Cycle(NamedTuple):
    """A periodic orbit (NumPy values).

    Attributes:
        speed_mps: speed V, m/s (or the value of the continuation parameter).
        y0: state on the orbit where the phase condition holds, shape (n_states,).
        period_s: period T, s.
        frequency_hz: 1 / T, Hz.
        amplitude_rad: largest |angle - equilibrium| on the orbit, rad.
        amplitudes: largest |y_i - y_eq,i| of every state on the orbit, shape (n_states,).
        multipliers: Floquet multipliers (eigenvalues of the monodromy matrix), complex,
            sorted by decreasing modulus; one of them is 1 up to the solver tolerance.
        stable: all non-trivial multipliers inside the unit circle.
        converged: Newton's method met its tolerance.
        iterations: Newton iterations used.
        residual: max-norm of the shooting residual at the answer.
    """

    speed_mps: float
    y0: np.ndarray
    period_s: float
    frequency_hz: float
    amplitude_rad: float
    amplitudes: np.ndarray
    multipliers: np.ndarray
    stable: bool
    converged: bool
    iterations: int
    residual: float

    def to_json_dict(self) -> dict:
        """Every field as plain JSON values: arrays as lists, NaN as None, complex as [re, im]."""
        return plain(self._asdict())


# ----- the flow and the shooting map -------------------------------------------------------------
def _flow(model, params, V, y0, T, rtol, atol, max_steps, n_samples=0):
    """State after time T from y0 (and, if n_samples, the states at T * k / n_samples)."""
    frac = jnp.linspace(0.0, 1.0, max(n_samples, 2))
    saveat = diffrax.SaveAt(t1=True) if n_samples == 0 else diffrax.SaveAt(ts=T * frac)
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(model.vector_field),
        diffrax.Dopri5(),
        t0=0.0,
        t1=T,
        dt0=None,
        y0=y0,
        args=(params, V, FlatRunway()),
        saveat=saveat,
        stepsize_controller=diffrax.PIDController(rtol=rtol, atol=atol),
        adjoint=diffrax.ForwardMode(),
        max_steps=max_steps,
        throw=False,
    )
    return sol.ys[-1] if n_samples == 0 else sol.ys, sol.result


def _phase_index(model: GearModel) -> int | None:
    rate = "d" + model.angle
    return model.state_names.index(rate) if rate in model.state_names else None


def _residual(model, params, V, y0, T, y_ref, f_ref, rtol, atol, max_steps):
    yT, _ = _flow(model, params, V, y0, T, rtol, atol, max_steps)
    idx = _phase_index(model)
    if idx is not None:
        y_eq = model.equilibrium(params, V)
        phase = y0[idx] - y_eq[idx]
    else:
        phase = jnp.dot(f_ref, y0 - y_ref)
    return jnp.concatenate([yT - y0, phase[None]])


@eqx.filter_jit
def _newton(model, params, V, z0, y_ref, f_ref, rtol, atol, max_steps, newton_tol, max_iter):
    n = model.n_states

    def fn(z, _):
        return _residual(model, params, V, z[:n], z[n], y_ref, f_ref, rtol, atol, max_steps)

    sol = optx.root_find(
        fn, optx.Newton(rtol=newton_tol, atol=newton_tol * 1e-3), z0, max_steps=max_iter, throw=False,
        adjoint=optx.ImplicitAdjoint(),
    )
    z = sol.value
    res = fn(z, None)
    return z, sol.result == optx.RESULTS.successful, sol.stats["num_steps"], jnp.max(jnp.abs(res))


@eqx.filter_jit
def _cycle_info(model, params, V, y0, T, rtol, atol, max_steps):
    """Monodromy multipliers and per-state amplitudes of the orbit through y0."""
    M = jax.jacfwd(lambda y: _flow(model, params, V, y, T, rtol, atol, max_steps)[0])(y0)
    return jnp.linalg.eigvals(M), _amplitudes(model, params, V, y0, T, rtol, atol, max_steps)



def _amplitudes(model, params, V, y0, T, rtol, atol, max_steps, n_samples=N_SAMPLES):
    """Largest |y_i - y_eq,i| over the orbit, with parabolic refinement of the sampled peak."""
    ys, _ = _flow(model, params, V, y0, T, rtol, atol, max_steps, n_samples=n_samples + 1)
    dev = jnp.abs(ys[:-1] - model.equilibrium(params, V))  # one period, periodic samples
    k = jnp.argmax(dev, axis=0)
    m = dev.shape[0]
    idx = jnp.arange(dev.shape[1])
    a = dev[(k - 1) % m, idx]
    b = dev[k, idx]
    c = dev[(k + 1) % m, idx]
    denom = a - 2 * b + c
    # Vertex of the parabola through the three samples around the sampled peak.
    peak = jnp.where(denom < 0, b - 0.125 * (a - c) ** 2 / jnp.where(denom < 0, denom, -1.0), b)
    return peak


_amplitudes_jit = eqx.filter_jit(_amplitudes)


# ----- user entry points ---------------------------------------------------------------------------
def cycle_guess_from_simulation(params, V, *, model=None, t_settle=3.0, psi0=0.01, max_restarts=6):
    """A starting guess (y0, T) from a time simulation that has settled on the cycle.

    Runs `t_settle` seconds; while the oscillation is still growing (its peak over the last
    quarter exceeds that of the third quarter by more than 2 %) it runs on from where it
    stopped, up to `max_restarts` more times. Returns the state at the last maximum of the
    shimmy angle and the time between its last two maxima.

    Raises:
        ArgumentError: when the run shows no sustained oscillation (it decays, fails, or
            never oscillates).
    """
    model = default_model(model)
    y_start = None
    for _ in range(max_restarts + 1):
        run = simulate(params, V, model=model, t_final=t_settle, dt_save=2e-4, psi0=psi0, y0=y_start,
                       rtol=1e-9, atol=1e-12, throw=False)
        a = run[model.angle] - np.asarray(model.equilibrium(params, V))[model.index(model.angle)]
        tail = run.ts >= 0.5 * t_settle
        third = tail & (run.ts < 0.75 * t_settle)
        fourth = run.ts >= 0.75 * t_settle
        peaks = np.where(tail[1:-1] & (a[1:-1] > a[:-2]) & (a[1:-1] >= a[2:]) & (a[1:-1] > 0))[0] + 1
        size = np.max(np.abs(a[tail])) if run.ok else 0.0
        late = np.max(np.abs(a[fourth])) if run.ok else 0.0
        early = np.max(np.abs(a[third])) if run.ok else 0.0
        decaying = run.ok and late < 0.98 * early
        if not run.ok or len(peaks) < 2 or size < 1e-6 or decaying:
            raise ArgumentError(
                "speed", V, "a speed at which the gear settles on a shimmy cycle",
                f"the time simulation shows no sustained oscillation (status {run.status}, "
                f"max|{model.angle}| in the second half = {size:.3g}{', decaying' if decaying else ''})",
            )
        if late <= 1.02 * early:
            break
        y_start = run.ys[-1]
    k = peaks[-1]
    return run.ys[k].copy(), float(run.ts[peaks[-1]] - run.ts[peaks[-2]])


def _checked(model, params, V, rtol, atol):
    model = default_model(model)
    params = model.Params.defaults() if params is None else params
    if not isinstance(params, Parameters) or params.batch_shape != ():
        raise ArgumentError("params", params, "a single parameter set")
    V = float(check_speed(V))
    check_tolerances(rtol, atol)
    return model, params, V


def find_cycle(
    params: Parameters | None = None,
    V: float = 30.0,
    *,
    model: GearModel | None = None,
    guess: tuple | None = None,
    rtol: float = CYCLE_RTOL,
    atol: float = CYCLE_ATOL,
    tol: float = 1e-9,
    max_iter: int = 30,
    max_steps: int = 20_000,
) -> Cycle:
    """Finds the periodic orbit (shimmy limit cycle) at speed V by shooting.

    Args:
        params: parameter set (default: the model's defaults).
        V: speed, m/s.
        model: gear model (default `NLG5()`).
        guess: starting (y0, T); default from a time simulation (`cycle_guess_from_simulation`).
        rtol, atol: tolerances of the flow's Dopri5 solve.
        tol: Newton tolerance on the shooting unknowns (relative).
        max_iter: Newton iteration limit.
        max_steps: step limit of one period's solve.

    Returns:
        `Cycle`; `converged` is False (never silently True) when Newton did not converge
        or converged onto the equilibrium instead of a cycle.
    """
    model, params, V = _checked(model, params, V, rtol, atol)
    if guess is None:
        guess = cycle_guess_from_simulation(params, V, model=model)
    y_g, T_g = guess
    T_g = float(check_arg("period", T_g, "positive", "s"))
    y_g = jnp.asarray(y_g, jnp.float64)
    return _solve_cycle(model, params, V, y_g, T_g, rtol, atol, tol, max_iter, max_steps)


def _solve_cycle(model, params, V, y_g, T_g, rtol, atol, tol, max_iter, max_steps, y_ref=None):
    y_ref = y_g if y_ref is None else y_ref
    f_ref = model.rhs(0.0, y_ref, params, V, FlatRunway())
    z0 = jnp.concatenate([y_g, jnp.asarray([T_g])])
    z, ok, iters, res = _interrupts.call(_newton, model, params, jnp.asarray(V), z0, y_ref, f_ref,
                                         jnp.asarray(rtol), jnp.asarray(atol), max_steps, tol, max_iter)
    return _make_cycle(model, params, V, z, bool(ok), int(iters), float(res), rtol, atol, max_steps)


def _make_cycle(model, params, V, z, ok, iters, res, rtol, atol, max_steps, monodromy=None):
    n = model.n_states
    y0, T = z[:n], z[n]
    tol_args = (jnp.asarray(rtol), jnp.asarray(atol), max_steps)
    if monodromy is None:
        mult, amps = _interrupts.call(_cycle_info, model, params, jnp.asarray(V), y0, T, *tol_args)
    else:
        mult = np.linalg.eigvals(np.asarray(monodromy))
        amps = _interrupts.call(_amplitudes_jit, model, params, jnp.asarray(V), y0, T, *tol_args)
    mult = np.asarray(mult)
    mult = mult[np.argsort(-np.abs(mult))]
    amps = np.asarray(amps)
    amp = float(amps[model.index(model.angle)])
    T = float(T)
    trivial = int(np.argmin(np.abs(mult - 1.0)))
    others = np.delete(mult, trivial)
    stable = bool(np.all(np.abs(others) < 1.0))
    # A "cycle" of vanishing size is the equilibrium, not an orbit.
    converged = ok and np.isfinite(res) and T > 0 and amp > 1e-9 and np.all(np.isfinite(amps))
    return Cycle(
        speed_mps=float(V), y0=np.asarray(y0), period_s=T, frequency_hz=1.0 / T if T > 0 else math.nan,
        amplitude_rad=amp, amplitudes=amps, multipliers=mult, stable=stable, converged=bool(converged),
        iterations=iters, residual=res,
    )

