"""Calibration: fit chosen parameters to target critical speeds and amplitudes by least squares.

Targets come in cases (a TOML or JSON file, see `load_targets` in `_targets`): each case is the
base parameter set with some overrides (e.g. M_s = 1000 kg), optionally the load
rule F_z = M_s g, target critical speeds (km/h or m/s) and optionally a target
limit-cycle amplitude at a given speed.

Residuals are relative: (V_c - V_target) / V_target for each critical speed and
(A - A_target) / A_target for each amplitude, each times the case's weight.

* A critical speed is a root of the spectral abscissa a(V) = max Re lambda(V),
  found by Newton (optimistix) from the speed the full scan (`critical_speeds`)
  found at the start; optimistix differentiates the root implicitly.
* An amplitude is the limit-cycle amplitude (`cycle_amplitude`, largest |psi| on
  the converged periodic orbit, differentiated by the implicit function theorem),
  not the peak of a time simulation, whose value depends on the run length while
  the cycle is still growing. The cycle is started from `find_cycle` at the start.

The free parameters are mapped to unbounded variables z by
log p = log lo + (log hi - log lo) sigmoid(z), so every iterate is positive and
inside its bounds. `optimistix.LevenbergMarquardt` minimises the sum of squared
residuals, with the Jacobian by reverse mode (the cycle amplitude's implicit
derivative is a custom VJP). The result is checked afterwards by the full
critical-speed scan and a fresh cycle search, and those checked values, not the
solver's internal ones, are reported.
"""

from __future__ import annotations

import dataclasses
import json
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from .._errors import ArgumentError, ShimmyError
from .._json import plain
from ..analysis._critical import critical_speeds
from ..analysis._linearise import straight_running
from ..models import GearModel
from ..models._convention import default_model, model_keyword
from ..models._params import G_STANDARD, Parameters
from ..models._runway import FlatRunway
from ._targets import CalibrationCase

__all__ = ["CalibrationResult", "calibrate", "evaluate_case"]

_FLAT = FlatRunway()


# ----- the residuals -----------------------------------------------------------------------------------
def _case_params(base: Parameters, case: CalibrationCase) -> Parameters:
    p = base.replace(**dict(case.overrides)) if case.overrides else base
    return p.with_load_rule() if case.load_rule else p


def _apply_case(p: Parameters, case: CalibrationCase, keys) -> Parameters:
    """Traced version of `_case_params`: overrides (constants) and the load rule."""
    vals = {k: jnp.asarray(v, jnp.float64) for k, v in case.overrides if k not in keys}
    if vals:
        p = eqx.tree_at(lambda q: [getattr(q, k) for k in vals], p, list(vals.values()))
    if case.load_rule:
        p = eqx.tree_at(lambda q: q.F_z, p, p.M_s * G_STANDARD)
    return p


def _to_params(z, keys, bounds, base):
    lo = jnp.log(jnp.asarray([bounds[k][0] for k in keys]))
    hi = jnp.log(jnp.asarray([bounds[k][1] for k in keys]))
    vals = jnp.exp(lo + (hi - lo) * jax.nn.sigmoid(z))
    return eqx.tree_at(lambda q: [getattr(q, k) for k in keys], base, list(vals)), vals


def _from_values(values, keys, bounds):
    lo = np.log([bounds[k][0] for k in keys])
    hi = np.log([bounds[k][1] for k in keys])
    s = np.clip((np.log(values) - lo) / (hi - lo), 1e-9, 1 - 1e-9)
    return np.log(s / (1 - s))


def _abscissa(model, p, V):
    """Largest real part of the eigenvalues at the model's own equilibrium guess, 1/s.

    Unlike `spectral_abscissa` there is no Newton refinement of the equilibrium: nesting that
    root solve inside the Hopf-speed root solve and a least-squares Jacobian breaks the
    implicit derivatives. The registered models' `equilibrium` is exact on a flat runway
    (straight running is y = 0), which `calibrate` checks at the start.
    """
    y = model.equilibrium(p, V)
    J = jax.jacfwd(lambda yy: model.rhs(0.0, yy, p, V, _FLAT))(y)
    return jnp.max(jnp.linalg.eigvals(J).real)


def _hopf_speed(model, p, bracket):
    """The crossing of the spectral abscissa inside `bracket` = (lower, upper, direction), m/s.

    direction +1: stable at `lower`, unstable at `upper` (a lower band edge); -1 the reverse.
    Bisection (optimistix) keeps the root inside its bracket whatever the parameters do
    (Newton from a stale guess can jump to V -> 0 or to another branch); optimistix
    differentiates the root implicitly, dV/dp = -(da/dp) / (da/dV). NaN without a crossing.
    """
    lo, hi, s = bracket[0], bracket[1], bracket[2]

    def fn(v, pp):
        return s * _abscissa(model, pp, v)

    sol = optx.root_find(fn, optx.Bisection(rtol=0.0, atol=1e-9, flip=False), 0.5 * (lo + hi), args=p,
                         options=dict(lower=lo, upper=hi), max_steps=80, throw=False)
    sign_change = (fn(lo, p) <= 0) & (fn(hi, p) > 0)
    return jnp.where((sol.result == optx.RESULTS.successful) & sign_change, sol.value, jnp.nan)


def _residuals(z, args):
    model, base, keys, bounds, cases, guesses = args
    p_free, _ = _to_params(z, keys, bounds, base)
    out = []
    for case, g in zip(cases, guesses):
        p = _apply_case(p_free, case, keys)
        for j, v_t in enumerate(case.critical_speeds_mps):
            out.append(case.weight * (_hopf_speed(model, p, g["speeds"][j]) - v_t) / v_t)
        if case.amplitude_rad is not None and g["cycle"] is not None:
            from ..analysis._cycle_gradients import cycle_amplitude

            a = cycle_amplitude(p, case.amplitude_speed_mps, g["cycle"], model=model)
            out.append(case.weight * (a - case.amplitude_rad) / case.amplitude_rad)
    return jnp.stack(out)


# ----- evaluation and the fit --------------------------------------------------------------------------
def evaluate_case(model: GearModel, params: Parameters, case: CalibrationCase, v_min: float = 0.5,
                  v_max: float = 90.0, with_amplitude: bool = True) -> dict:
    """The model's critical speeds (full scan) and limit-cycle amplitude for one case.

    Returns:
        {"critical_speeds_mps": [...], "amplitude_rad": float or None, "cycle": Cycle or None,
         "note": text}.
    """
    from ..analysis._shooting import find_cycle

    p = _case_params(params, case)
    rep = critical_speeds(p, v_min, v_max, model=model).report()
    out = {"critical_speeds_mps": rep.critical_speeds_mps, "amplitude_rad": None, "cycle": None, "note": "",
           "directions": [1 if c["direction"] == "unstable" else -1 for c in rep.crossings]}
    if with_amplitude and case.amplitude_rad is not None:
        try:
            c = find_cycle(p, case.amplitude_speed_mps, model=model)
        except ShimmyError as exc:
            out["note"] = f"no limit cycle at {case.amplitude_speed_mps:.4g} m/s: {exc}"
        else:
            if c.converged:
                out["amplitude_rad"], out["cycle"] = float(c.amplitude_rad), c
            else:
                out["note"] = f"the cycle search at {case.amplitude_speed_mps:.4g} m/s did not converge"
    return out


@dataclasses.dataclass(frozen=True)
class CalibrationResult:
    """The outcome of `calibrate`.

    Attributes:
        params: the calibrated parameter set (the base with the fitted values).
        fitted: {key: value} of the fitted parameters, SI.
        start: {key: value} at the start.
        bounds: {key: (lower, upper)}.
        at_bound: keys whose fitted value lies within 0.1 % (in log) of a bound.
        rows: one dict per target: case, quantity, target, model, residual (relative).
        cost: half the sum of squared weighted residuals of the checked values.
        converged: whether the least-squares solver met its tolerance.
        steps: solver steps.
        message: what happened.
    """

    params: Parameters
    fitted: dict
    start: dict
    bounds: dict
    at_bound: list
    rows: list
    cost: float
    converged: bool
    steps: int
    message: str

    def table(self) -> str:
        lines = [f"{'case':>16} {'quantity':>22} {'target':>10} {'model':>10} {'residual':>9}"]
        for r in self.rows:
            m = "none" if r["model"] is None else f"{r['model']:10.4g}"
            res = "n/a" if r["residual"] is None else f"{100 * r['residual']:+8.2f}%"
            lines.append(f"{r['case']:>16} {r['quantity']:>22} {r['target']:10.4g} {m:>10} {res:>9}")
        lines.append("fitted: " + ", ".join(f"{k} = {v:.6g} (start {self.start[k]:.6g}, bounds "
                                              f"{self.bounds[k][0]:g}-{self.bounds[k][1]:g})"
                                              for k, v in self.fitted.items()))
        if self.at_bound:
            lines.append("at a bound: " + ", ".join(self.at_bound))
        lines.append(self.message)
        return "\n".join(lines)

    def to_json_dict(self) -> dict:
        """The command line's JSON object (`calibration.json`)."""
        return plain({"fitted": self.fitted, "start": self.start, "bounds": self.bounds, "at_bound": self.at_bound,
                "targets": self.rows, "cost": self.cost, "converged": self.converged, "steps": self.steps,
                "message": self.message})

    def to_json(self) -> str:
        """`to_json_dict()` as one line of JSON."""
        return json.dumps(self.to_json_dict())


def _rows(model, params, cases, v_min, v_max, with_amplitude, fitted_amplitudes=None):
    """The residual rows of every target; an amplitude row is marked fitted when the fit used it
    (`fitted_amplitudes`, default `with_amplitude`), not merely because it was evaluated."""
    fitted_amplitudes = with_amplitude if fitted_amplitudes is None else fitted_amplitudes
    rows, evals = [], []
    for case in cases:
        ev = evaluate_case(model, params, case, v_min, v_max, with_amplitude)
        evals.append(ev)
        got = ev["critical_speeds_mps"]
        for j, v_t in enumerate(case.critical_speeds_mps):
            v = got[j] if j < len(got) else None
            rows.append({"case": case.name, "quantity": f"critical speed {j + 1} [km/h]", "target": v_t * 3.6,
                         "model": None if v is None else v * 3.6,
                         "residual": None if v is None else (v - v_t) / v_t, "weight": case.weight})
        if len(got) != len(case.critical_speeds_mps):
            rows[-1]["note"] = f"the model has {len(got)} critical speeds, the target {len(case.critical_speeds_mps)}"
        if case.amplitude_rad is not None:
            a = ev["amplitude_rad"]
            rows.append({"case": case.name, "quantity": f"amplitude @{case.amplitude_speed_mps * 3.6:.4g} km/h [rad]",
                         "target": case.amplitude_rad, "model": a, "fitted": bool(fitted_amplitudes),
                         "residual": None if a is None else (a - case.amplitude_rad) / case.amplitude_rad,
                         "weight": case.weight, "note": ev["note"]})
    return rows, evals


def _check_reachable(model, cases, free, v_min, v_max) -> None:
    """Refuses targets no fit can reach, before any scan: a critical or amplitude speed outside the scan
    (v_min, v_max) or the model's speeds, and a bound of a free key outside the key's accepted range."""
    from .._checks import check_value

    top = min(v_max, model.max_speed)
    for case in cases:
        amp = () if case.amplitude_speed_mps is None else (case.amplitude_speed_mps,)
        for v in (*case.critical_speeds_mps, *amp):
            if not v_min < v < top:
                raise ArgumentError("targets", f"case {case.name}: {v * 3.6:.6g} km/h ({v:.6g} m/s)",
                                    f"target speeds inside the scan, v_min = {v_min:g} < V < {top:g} m/s "
                                    f"({top * 3.6:.6g} km/h; v_max, or the top speed of model '{model.name}')",
                                    "a critical speed there can never be found")
    for k, bounds in free.items():
        info = model.Params.INFO[k]
        for b in bounds:
            check_value(k, b, info.kind, info.unit, info.low, info.high)


@model_keyword
def calibrate(
    base: Parameters,
    cases: list[CalibrationCase],
    free: dict,
    *,
    model: GearModel | None = None,
    fit_amplitudes: bool = True,
    v_min: float = 0.5,
    v_max: float = 90.0,
    max_steps: int = 60,
    rtol: float = 1e-8,
    atol: float = 1e-8,
    restarts: int = 3,
) -> CalibrationResult:
    """Fits the `free` parameters to the cases' targets by Levenberg-Marquardt (optimistix).

    Args:
        model: gear model.
        base: the parameter set to start from (the free parameters' start values too).
        cases: target cases (`load_targets`).
        free: {key: (lower, upper)} bounds of the fitted parameters, SI.
        fit_amplitudes: include the amplitude targets in the fit (else they are only reported).
        v_min, v_max: speed range of the critical-speed scans, m/s.
        max_steps: least-squares iterations per restart.
        rtol, atol: least-squares tolerances.
        restarts: the fit is restarted from its result, with the critical speeds re-scanned, until
            the scan finds as many critical speeds as targeted and the fit no longer moves (at most
            this many times).

    Returns:
        `CalibrationResult`, with every residual from the full scan at the fitted values.

    Raises:
        ArgumentError: when the start has fewer critical speeds than a case targets (nothing to track).
    """
    model = default_model(model)
    keys = tuple(free)
    for k in keys:
        lo, hi = free[k]
        v = float(getattr(base, k))
        if not lo <= v <= hi:
            raise ArgumentError(k, v, f"a start value inside its bounds [{lo:g}, {hi:g}]")
    _check_reachable(model, cases, free, v_min, v_max)
    start = {k: float(getattr(base, k)) for k in keys}
    for case in cases:
        # The Hopf-speed residuals linearise at model.equilibrium(); check that it is exact here.
        p = _case_params(base, case)
        for v in (v_min, 0.5 * (v_min + v_max), v_max):
            y_eq, ok = straight_running(p, v, model=model)
            guess = np.asarray(model.equilibrium(p, v))
            if not bool(ok) or np.max(np.abs(np.asarray(y_eq) - guess)) > 1e-9:
                raise ArgumentError("model", model.name, "a model whose equilibrium() is its exact straight-running "
                                    f"state (case {case.name}, {v:.4g} m/s)")
    params = base
    steps = 0
    converged = False
    message = ""
    for attempt in range(max(1, int(restarts))):
        guesses = []
        for case in cases:
            ev = evaluate_case(model, params, case, v_min, v_max, with_amplitude=fit_amplitudes)
            got = ev["critical_speeds_mps"]
            if len(got) < len(case.critical_speeds_mps):
                raise ArgumentError("targets", case.name, "cases whose start has at least as many critical speeds "
                                    "as targeted", f"the start has {len(got)} in {v_min:g}-{v_max:g} m/s "
                                    f"({', '.join(f'{v:.4g}' for v in got) or 'none'}); change the start values")
            # Track the crossings that are nearest the targets, each in a bracket between its
            # neighbouring crossings' midpoints (or the scan's ends, widened).
            picked = []
            for t in case.critical_speeds_mps:
                j = int(np.argmin([abs(v - t) for v in got]))
                lo = 0.5 * (got[j - 1] + got[j]) if j > 0 else 0.25 * got[j]
                hi = 0.5 * (got[j] + got[j + 1]) if j + 1 < len(got) else 3.0 * got[j]
                picked.append((lo, hi, 1.0 if ev["directions"][j] > 0 else -1.0))
            cyc = None
            if fit_amplitudes and ev["cycle"] is not None:
                cyc = (jnp.asarray(ev["cycle"].y0), jnp.asarray(ev["cycle"].period_s, jnp.float64))
            guesses.append({"speeds": jnp.asarray(picked, jnp.float64), "cycle": cyc})
        z0 = jnp.asarray(_from_values(np.array([float(getattr(params, k)) for k in keys]), keys, free))
        args = (model, params, keys, free, tuple(cases), guesses)
        fn = eqx.Partial(_residuals)
        sol = optx.least_squares(fn, optx.LevenbergMarquardt(rtol=rtol, atol=atol), z0, args=args,
                                 max_steps=int(max_steps), throw=False, options=dict(jac="bwd"))
        steps += int(sol.stats["num_steps"])
        ok = sol.result == optx.RESULTS.successful
        z = np.asarray(sol.value)
        if not np.all(np.isfinite(z)):
            message = "the least-squares solver produced non-finite values; the last finite start is kept"
            break
        new, vals = _to_params(jnp.asarray(z), keys, free, params)
        new = params.replace(**{k: float(v) for k, v in zip(keys, np.asarray(vals))})
        moved = max(abs(math.log(float(getattr(new, k)) / float(getattr(params, k)))) for k in keys)
        params = new
        converged = bool(ok)
        message = (f"Levenberg-Marquardt {'converged' if ok else 'stopped: ' + str(sol.result)} after "
                   f"{steps} steps in {attempt + 1} run(s)")
        if moved < 1e-6:
            break
    rows, _ = _rows(model, params, cases, v_min, v_max, with_amplitude=True, fitted_amplitudes=fit_amplitudes)
    res = [r["residual"] * r["weight"] for r in rows if r["residual"] is not None
           and (fit_amplitudes or not r["quantity"].startswith("amplitude"))]
    fitted = {k: float(getattr(params, k)) for k in keys}
    at_bound = [k for k in keys if min(abs(math.log(fitted[k] / free[k][0])), abs(math.log(fitted[k] / free[k][1])))
                < 1e-3 * math.log(free[k][1] / free[k][0])]
    return CalibrationResult(params=params, fitted=fitted, start=start, bounds=dict(free), at_bound=at_bound,
                             rows=rows, cost=0.5 * float(np.sum(np.square(res))), converged=converged, steps=steps,
                             message=message)
