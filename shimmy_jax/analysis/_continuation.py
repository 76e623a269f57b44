"""Continuation of limit cycles: a branch followed in speed or a parameter by pseudo-arclength.

Continuation follows a branch of cycles in speed (or any scalar parameter) by
pseudo-arclength: the unknowns (y0, T, V) satisfy F = 0 and the arclength
condition t . (z - z_prev) = ds, so folds of cycles are passed. Folds are marked
where dV/ds changes sign, period doublings where a multiplier crosses -1.
"""

from __future__ import annotations

import dataclasses
import warnings

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from .. import _interrupts
from .._checks import check_arg
from .._errors import ArgumentError
from .._json import plain
from ..models import GearModel
from ..models._convention import default_model
from ..models._params import Parameters
from ..models._runway import FlatRunway
from ._shooting import CYCLE_ATOL, CYCLE_RTOL, _make_cycle, _residual, cycle_guess_from_simulation, find_cycle

__all__ = ["CycleBranch", "continue_cycles"]


@dataclasses.dataclass(frozen=True)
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

    def to_json_dict(self) -> dict:
        """The branch as plain JSON values (the `cycles` command's `branches` entries)."""
        return plain({
            "speed_mps": [float(v) for v in self.values],
            "amplitude_rad": [float(a) for a in self.amplitude_rad],
            "period_s": [float(t) for t in self.period_s],
            "stable": [bool(s) for s in self.stable],
            "parameter": self.parameter,
            "folds": self.fold_points(),
            "segments": self.segments(),
            "period_doublings": [int(i) for i in self.period_doublings],
            "end_reasons": list(self.end_reasons),
        })

    def to_json(self) -> dict:
        """Deprecated: `to_json_dict()` (the other results' `to_json` returns a string)."""
        warnings.warn("CycleBranch.to_json() is deprecated and will be removed in the next release; "
                      "call to_json_dict()", DeprecationWarning, stacklevel=2)
        return self.to_json_dict()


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
    model = default_model(model)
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
    return CycleBranch(parameter=parameter, values=values, cycles=cycles, folds=_folds(values),
                       period_doublings=_period_doublings(cycles), end_reasons=[end_reasons[1], end_reasons[0]])


def _folds(values) -> list[int]:
    """Indices where the branch turns back in the parameter (dV/ds changes sign)."""
    dv = np.diff(values)
    return [i for i in range(1, len(dv)) if np.sign(dv[i]) != np.sign(dv[i - 1]) and dv[i] != 0]


def _period_doublings(cycles) -> list[int]:
    """Indices where the smallest real Floquet multiplier crosses -1 between neighbouring cycles."""
    pd = []
    for i in range(1, len(cycles)):
        a = np.min(cycles[i - 1].multipliers.real[np.abs(cycles[i - 1].multipliers.imag) < 1e-9], initial=0.0)
        b = np.min(cycles[i].multipliers.real[np.abs(cycles[i].multipliers.imag) < 1e-9], initial=0.0)
        if (a + 1.0) * (b + 1.0) < 0:
            pd.append(i)
    return pd


