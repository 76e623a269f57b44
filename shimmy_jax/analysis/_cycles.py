"""Limit cycles: periodic orbits by shooting, continuation in a parameter, gradients.

A periodic orbit of period T through the point y0 is a zero of the shooting map

    F(y0, T) = [ phi_T(y0) - y0 ,  y0[rate] - y_eq[rate] ]

where phi_T is the Diffrax flow over one period and the second row is the phase
condition: the orbit starts where the shimmy angle's rate vanishes (a Poincare
section through the extreme of psi). Models without a rate state use the
orthogonality condition f(y_ref) . (y0 - y_ref) = 0 instead. Newton's method
(optimistix) solves F = 0 with the Jacobian from forward-mode derivatives of the
flow (`diffrax.ForwardMode`); the monodromy matrix d phi_T / d y0 gives the
Floquet multipliers.

Continuation follows a branch of cycles in speed (or any scalar parameter) by
pseudo-arclength: the unknowns (y0, T, V) satisfy F = 0 and the arclength
condition t . (z - z_prev) = ds, so folds of cycles are passed. Folds are marked
where dV/ds changes sign, period doublings where a multiplier crosses -1.

The amplitude of a converged cycle is differentiable by the implicit function
theorem (`cycle_amplitude`): dA/dp = dA/dp|_z - lambda^T dF/dp with
(dF/dz)^T lambda = dA/dz, all Jacobians taken in forward mode.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from .. import _interrupts
from .._errors import ArgumentError
from ..models import NLG5, GearModel
from ..models._params import Parameters, check_arg
from ..models._runway import FlatRunway
from ..simulation._simulate import check_speed, check_tolerances, simulate

__all__ = [
    "Cycle",
    "CycleBranch",
    "find_cycle",
    "continue_cycles",
    "cycle_amplitude",
    "cycle_guess_from_simulation",
]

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


@dataclasses.dataclass
class CycleBranch:
    """A branch of cycles from continuation, in order along the branch.

    Attributes:
        parameter: name of the continuation parameter ("speed" for V in m/s).
        values: parameter values along the branch.
        cycles: the cycles.
        folds: indices where the branch turns (dV/ds changes sign).
        period_doublings: indices where a Floquet multiplier crosses -1.
        end_reasons: why each end of the branch stopped.
    """

    parameter: str
    values: np.ndarray
    cycles: list
    folds: list
    period_doublings: list
    end_reasons: list

    @property
    def amplitude_rad(self) -> np.ndarray:
        return np.array([c.amplitude_rad for c in self.cycles])

    @property
    def period_s(self) -> np.ndarray:
        return np.array([c.period_s for c in self.cycles])

    @property
    def stable(self) -> np.ndarray:
        return np.array([c.stable for c in self.cycles])

    def fold_points(self) -> list[dict]:
        """The folds: where the branch turns back in the parameter (the edge of a bistable band).

        Each: `index` (into `cycles`), `value` (the parameter at the turning point, m/s for speed),
        `amplitude_rad`, `stable` (of the cycle at the index) and `stable_side` ("larger" or
        "smaller" amplitude, or None where both sides have the same stability).
        """
        out = []
        for i in self.folds:
            amp, st = self.amplitude_rad, self.stable
            stable_side = None
            if st[i - 1] != st[i + 1]:
                stable_side = "larger" if (amp[i + 1] > amp[i - 1]) == bool(st[i + 1]) else "smaller"
            out.append({"index": int(i), "value": float(self.values[i]), "amplitude_rad": float(amp[i]),
                        "stable": bool(st[i]), "stable_side": stable_side})
        return out

    def segments(self) -> list[dict]:
        """Stretches of the branch with one stability: `stable`, `from_index`, `to_index`, `from_value`,
        `to_value`, and the amplitude range `amplitude_rad` [min, max]."""
        out = []
        st = self.stable
        start = 0
        for i in range(1, len(st) + 1):
            if i == len(st) or st[i] != st[start]:
                amp = self.amplitude_rad[start:i]
                out.append({"stable": bool(st[start]), "from_index": start, "to_index": i - 1,
                            "from_value": float(self.values[start]), "to_value": float(self.values[i - 1]),
                            "amplitude_rad": [float(np.min(amp)), float(np.max(amp))]})
                start = i
        return out

    def to_json(self) -> dict:
        return {
            "speed_mps": [float(v) for v in self.values],
            "amplitude_rad": [float(a) for a in self.amplitude_rad],
            "period_s": [float(t) for t in self.period_s],
            "stable": [bool(s) for s in self.stable],
            "parameter": self.parameter,
            "folds": self.fold_points(),
            "segments": self.segments(),
            "period_doublings": [int(i) for i in self.period_doublings],
            "end_reasons": list(self.end_reasons),
        }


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
    model = NLG5() if model is None else model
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
    model = NLG5() if model is None else model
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


# ----- continuation ---------------------------------------------------------------------------------
def _with_value(params, V, parameter, value):
    if parameter == "speed":
        return params, value
    return eqx.tree_at(lambda p: getattr(p, parameter), params, jnp.asarray(value, jnp.float64)), V


def _augmented(model, params, V, parameter, w, y_ref, f_ref, rtol, atol, max_steps):
    """The shooting residual as a function of w = (y0, T, value): n + 1 rows."""
    n = model.n_states
    p, v = _with_value(params, V, parameter, w[n + 1])
    return _residual(model, p, v, w[:n], w[n], y_ref, f_ref, rtol, atol, max_steps)


@eqx.filter_jit
def _tangent(model, params, V, parameter, w, scale, t_prev, y_ref, f_ref, rtol, atol, max_steps):
    n = model.n_states
    J = jax.jacfwd(lambda x: _augmented(model, params, V, parameter, x, y_ref, f_ref, rtol, atol, max_steps))(w)
    Js = J * scale[None, :]
    _, _, vh = jnp.linalg.svd(Js)
    t = vh[-1]
    # The first n columns of J are M - I, with M the monodromy matrix.
    monodromy = J[:n, :n] + jnp.eye(n)
    return jnp.where(jnp.dot(t, t_prev) < 0, -t, t), monodromy


@eqx.filter_jit
def _correct(model, params, V, parameter, w_pred, t, scale, y_ref, f_ref, rtol, atol, max_steps, tol, max_iter):
    def fn(ws, _):
        w = ws * scale
        r = _augmented(model, params, V, parameter, w, y_ref, f_ref, rtol, atol, max_steps)
        return jnp.concatenate([r, jnp.dot(t, ws - w_pred / scale)[None]])

    sol = optx.root_find(fn, optx.Newton(rtol=tol, atol=tol * 1e-3), w_pred / scale, max_steps=max_iter,
                         throw=False)
    res = jnp.max(jnp.abs(fn(sol.value, None)))
    return sol.value * scale, sol.result == optx.RESULTS.successful, sol.stats["num_steps"], res


def continue_cycles(
    params: Parameters | None = None,
    start: float = 30.0,
    *,
    model: GearModel | None = None,
    parameter: str = "speed",
    v_min: float = 0.5,
    v_max: float = 90.0,
    V: float | None = None,
    ds: float = 0.02,
    ds_max: float = 0.08,
    ds_min: float = 1e-4,
    max_points: int = 200,
    amp_stop: float = 1e-4,
    rtol: float = CYCLE_RTOL,
    atol: float = CYCLE_ATOL,
    tol: float = 1e-9,
    max_steps: int = 20_000,
    progress=None,
    psi0: float = 0.01,
) -> CycleBranch:
    """Follows the branch of cycles through `start` in both directions by pseudo-arclength.

    Args:
        params: parameter set.
        start: value of the continuation parameter at which a cycle is first found from a
            time simulation (m/s for speed).
        model: gear model.
        parameter: "speed" or a parameter key (then `V` gives the fixed speed).
        v_min, v_max: range of the continuation parameter; the branch stops at its ends.
        ds, ds_max, ds_min: initial, largest and smallest arclength step in scaled unknowns
            (each state scaled by its amplitude at the start, T by the start period, the
            parameter by the range).
        max_points: points on the whole branch at most (half of them for each direction).
        amp_stop: the branch ends where the angle's amplitude falls below this (rad), or where
            the orbit passes through the equilibrium: it has reached a Hopf point.
        rtol, atol, tol, max_steps: flow tolerances, Newton tolerance, per-period step limit.
        progress: optional callable(points_done) for progress reporting.
        psi0: initial displacement of the angle (rad) of the time simulation that gives the first
            cycle's guess. Outside a linearly unstable band (a bistable band: friction, freeplay) only
            a large enough disturbance reaches the stable cycle.

    Returns:
        `CycleBranch`, ordered from one end of the branch to the other. Folds (the branch turning
        back in the parameter: the edges of bistable bands, where a stable and an unstable cycle
        meet) are in `folds`; `segments()` gives the stable and unstable stretches.
    """
    model = NLG5() if model is None else model
    params = model.Params.defaults() if params is None else params
    if parameter != "speed":
        model.Params.check_key(parameter)
        if V is None:
            raise ArgumentError("V", V, "a speed in m/s when continuing in a parameter other than speed")
    for name, val in (("v_min", v_min), ("v_max", v_max)):
        check_arg(name, val, "nonnegative" if parameter == "speed" else "real")
    if not v_min < start < v_max:
        raise ArgumentError("start", start, f"a value with v_min = {v_min} < start < v_max = {v_max}")
    if int(max_points) != max_points or max_points < 3:
        raise ArgumentError("max_points", max_points, "an integer >= 3")
    V0 = float(start) if parameter == "speed" else float(V)
    p0 = params if parameter == "speed" else params.replace(**{parameter: start})
    psi0 = float(check_arg("psi0", psi0, "real", "rad"))
    guess = cycle_guess_from_simulation(p0, V0, model=model, psi0=psi0)
    first = find_cycle(p0, V0, model=model, guess=guess, rtol=rtol, atol=atol, tol=tol, max_steps=max_steps)
    if not first.converged:
        raise ArgumentError("start", start, "a value at which a shimmy cycle exists",
                            "the shooting method did not converge there")
    n = model.n_states
    scale = jnp.asarray(np.concatenate([np.maximum(first.amplitudes, 1e-9), [first.period_s],
                                        [float(v_max - v_min)]]))
    w0 = jnp.asarray(np.concatenate([first.y0, [first.period_s], [float(start)]]))
    eq_angle = model.index(model.angle)
    args_t = (jnp.asarray(rtol), jnp.asarray(atol), max_steps)
    Vj = jnp.asarray(V0)

    halves = []
    end_reasons = []
    budget = max_points - 1
    for direction in (+1.0, -1.0):
        points = []
        w = w0
        y_ref = w0[:n]
        f_ref = model.rhs(0.0, y_ref, params, V0, FlatRunway())
        t_prev = jnp.zeros(n + 2).at[n + 1].set(direction)
        t, _ = _interrupts.call(_tangent, model, params, Vj, parameter, w, scale, t_prev, y_ref, f_ref, *args_t)
        step = ds
        sign0 = np.sign(float(w0[eq_angle] - model.equilibrium(p0, V0)[eq_angle]))
        reason = "reached the point limit"
        half_budget = budget // 2
        while len(points) < half_budget:
            w_pred = w + step * t * scale
            w_new, ok, iters, res = _interrupts.call(_correct, model, params, Vj, parameter, w_pred, t, scale,
                                                     y_ref, f_ref, *args_t, tol, 12)
            ok = bool(ok) and bool(np.isfinite(float(res)))
            if not ok:
                step /= 2
                if step < ds_min:
                    reason = "the corrector failed at the smallest step"
                    break
                continue
            value = float(w_new[n + 1])
            if not v_min <= value <= v_max:
                reason = "left the parameter range"
                break
            pv, vv = (params, value) if parameter == "speed" else (params.replace(**{parameter: value}), V0)
            eq = np.asarray(model.equilibrium(pv, vv))
            if np.sign(float(w_new[eq_angle]) - eq[eq_angle]) != sign0:
                reason = "passed through the equilibrium (Hopf point)"
                break
            t_new, monodromy = _interrupts.call(_tangent, model, params, Vj, parameter, w_new, scale, t, w_new[:n],
                                                model.rhs(0.0, w_new[:n], pv, vv, FlatRunway()), *args_t)
            cyc = _make_cycle(model, pv, vv, w_new[: n + 1], True, int(iters), float(res), rtol, atol, max_steps,
                              monodromy=monodromy)
            cyc = cyc._replace(speed_mps=float(vv))
            if cyc.amplitude_rad < amp_stop:
                reason = "amplitude fell below amp_stop (Hopf point)"
                break
            points.append((value, cyc))
            if progress is not None:
                progress(1)
            t = t_new
            y_ref = w_new[:n]
            f_ref = model.rhs(0.0, y_ref, pv, vv, FlatRunway())
            w = w_new
            step = min(step * (1.3 if int(iters) <= 4 else 1.0), ds_max)
        halves.append(points)
        end_reasons.append(reason)

    ordered = list(reversed(halves[1])) + [(float(start), first)] + halves[0]
    values = np.array([v for v, _ in ordered])
    cycles = [c for _, c in ordered]
    dv = np.diff(values)
    folds = [i for i in range(1, len(dv)) if np.sign(dv[i]) != np.sign(dv[i - 1]) and dv[i] != 0]
    pd = []
    for i in range(1, len(cycles)):
        a = np.min(cycles[i - 1].multipliers.real[np.abs(cycles[i - 1].multipliers.imag) < 1e-9], initial=0.0)
        b = np.min(cycles[i].multipliers.real[np.abs(cycles[i].multipliers.imag) < 1e-9], initial=0.0)
        if (a + 1.0) * (b + 1.0) < 0:
            pd.append(i)
    return CycleBranch(parameter=parameter, values=values, cycles=cycles, folds=folds, period_doublings=pd,
                       end_reasons=[end_reasons[1], end_reasons[0]])


# ----- gradients of the cycle amplitude -------------------------------------------------------------
_GRAD_TOL = dict(rtol=CYCLE_RTOL, atol=CYCLE_ATOL, max_steps=20_000)


def _amp_of(model, params, V, z):
    n = model.n_states
    amps = _amplitudes(model, params, V, z[:n], z[n], _GRAD_TOL["rtol"], _GRAD_TOL["atol"], _GRAD_TOL["max_steps"])
    return amps[model.index(model.angle)]


def _res_of(model, params, V, z, y_ref):
    n = model.n_states
    f_ref = model.rhs(0.0, y_ref, params, V, FlatRunway())
    return _residual(model, params, V, z[:n], z[n], y_ref, f_ref, _GRAD_TOL["rtol"], _GRAD_TOL["atol"],
                     _GRAD_TOL["max_steps"])


def _converge(model, params, V, z0):
    n = model.n_states
    y_ref = z0[:n]
    f_ref = model.rhs(0.0, y_ref, params, V, FlatRunway())
    z, ok, _, _ = _newton(model, params, V, z0, y_ref, f_ref, jnp.asarray(_GRAD_TOL["rtol"]),
                          jnp.asarray(_GRAD_TOL["atol"]), _GRAD_TOL["max_steps"], 1e-10, 30)
    # A failed Newton solve must not pass for a cycle: poison the answer.
    return jnp.where(ok, z, jnp.nan)


@eqx.filter_custom_vjp
def _cycle_amp(diff, model, z0):
    params, V = diff
    z = _converge(model, params, V, z0)
    return _amp_of(model, params, V, z)


@_cycle_amp.def_fwd
def _cycle_amp_fwd(perturbed, diff, model, z0):
    del perturbed
    params, V = diff
    z = _converge(model, params, V, z0)
    return _amp_of(model, params, V, z), z


@_cycle_amp.def_bwd
def _cycle_amp_bwd(z, g, perturbed, diff, model, z0):
    """Implicit function theorem: dA/dp = A_p - lambda^T F_p with F_z^T lambda = A_z."""
    del perturbed
    params, V = diff
    n = model.n_states
    y_ref = z0[:n]
    F_z = jax.jacfwd(lambda zz: _res_of(model, params, V, zz, y_ref))(z)
    A_z = jax.jacfwd(lambda zz: _amp_of(model, params, V, zz))(z)
    lam = jnp.linalg.solve(F_z.T, A_z)

    def total(d):
        p, v = d
        return _amp_of(model, p, v, z) - jnp.dot(lam, _res_of(model, p, v, z, y_ref))

    # Forward mode over the (few) parameters: the flow only supports forward derivatives here.
    leaves, treedef = jax.tree_util.tree_flatten(diff)
    flat_grad = jax.jacfwd(lambda ls: total(jax.tree_util.tree_unflatten(treedef, ls)))(leaves)
    return jax.tree_util.tree_map(lambda x: g * x, jax.tree_util.tree_unflatten(treedef, flat_grad))


def cycle_amplitude(params: Parameters, V, guess, *, model: GearModel | None = None):
    """The limit-cycle amplitude (largest |angle - equilibrium|, rad) as a differentiable function.

    Newton's method converges the cycle from `guess` (a `Cycle`, or a pair (y0, T)) at the
    given parameters; `jax.grad` with respect to `params` (and `V`) goes through the
    converged cycle by implicit differentiation of the shooting equations, so its cost
    does not depend on the Newton iterations. The result is NaN where Newton fails.

    Args:
        params: parameter set (a pytree; differentiate with respect to it).
        V: speed, m/s.
        guess: a nearby cycle.
        model: gear model (default `NLG5()`).

    Returns:
        Scalar JAX array.
    """
    model = NLG5() if model is None else model
    if isinstance(guess, Cycle):
        y0, T = guess.y0, guess.period_s
    else:
        y0, T = guess
    z0 = jnp.concatenate([jnp.asarray(y0, jnp.float64), jnp.asarray([T], jnp.float64)])
    return _cycle_amp((params, jnp.asarray(V, jnp.float64)), model, z0)
