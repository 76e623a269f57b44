"""Robust design: the expected peak amplitude over a speed band and rough runways, minimised with optax.

`robust_minimise` runs Adam on u = log(p) with the gradient through the Diffrax solves
(`amplitude_gradients`' batched core), clipping u to the log bounds and rejecting a step
whose design has a failed solve; see its docstring and docs/optimisation.md.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np
import optax

from .._checks import check_arg
from .._errors import ArgumentError
from .._json import JsonResult
from ..models import GearModel
from ..models._convention import default_model, model_keyword
from ..models._params import Parameters
from ..simulation._settings import AmplitudeSettings
from ._objective import _with

__all__ = ["RobustResult", "robust_minimise"]


@dataclasses.dataclass(frozen=True)
class RobustResult(JsonResult):
    """The outcome of `robust_minimise`.

    Attributes:
        keys: parameters varied.
        start, final: their values before and after, SI.
        bounds: {key: (lower, upper)}.
        speeds_mps: speeds of the band, m/s.
        amplitude_before, amplitude_after: amplitude per (speed, runway), rad.
        objective_before, objective_after: mean amplitude over the band and the runways, rad.
        log: one dict per iteration (objective, values, step scale, skipped, note).
        params: the final parameter set.
        settings: the `AmplitudeSettings` used.
    """

    keys: tuple
    start: dict
    final: dict
    bounds: dict
    speeds_mps: np.ndarray
    amplitude_before: np.ndarray
    amplitude_after: np.ndarray
    objective_before: float
    objective_after: float
    log: list
    params: Parameters
    settings: object

    def summary(self) -> str:
        skipped = sum(e["skipped"] for e in self.log)
        return (f"expected amplitude {self.objective_before:.4g} -> {self.objective_after:.4g} rad over "
                f"{self.speeds_mps[0]:.4g}-{self.speeds_mps[-1]:.4g} m/s and {self.amplitude_before.shape[1]} "
                f"runway(s); " + ", ".join(f"{k}: {self.start[k]:.5g} -> {self.final[k]:.5g}" for k in self.keys)
                + f"; {len(self.log)} iterations, {skipped} skipped after a failed solve")


ROBUST_DEFAULTS = AmplitudeSettings(t_final=2.0, window=0.5, psi0=0.05, rtol=1e-7, atol=1e-9, measure="steady")
"""The settings of `robust_minimise` where none are given (the None fields of a `RunSettings` take these)."""


@model_keyword
def robust_minimise(
    params: Parameters,
    speeds,
    runways,
    bounds: dict,
    *,
    model: GearModel | None = None,
    settings=None,
    iterations: int = 20,
    learning_rate: float = 0.1,
    mode: str = "forward",
    figure=None,
) -> RobustResult:
    """Minimises the expected peak amplitude over a speed band and runway realisations with optax.

    The objective is the mean of the amplitude (default: the steady peak |psi| over the
    final window, `AmplitudeSettings(measure="steady")`) over every speed and runway; its
    gradient comes through the Diffrax solves (`amplitude_gradients`' batched core). The
    variables are u = log(p), clipped to the log bounds after each Adam step. A step whose
    new design has a failed solve in any lane is rejected: the previous design and optimiser
    state are kept, the step scale is halved, and the log says so.

    Args:
        model: gear model.
        params: starting parameter set.
        speeds: speeds of the band, m/s.
        runways: runway realisations (one type, e.g. `RoughRunway().realise(key)` for several keys).
        bounds: {key: (lower, upper)} of the varied (positive) parameters, SI.
        settings: `AmplitudeSettings` (default: 2 s runs from psi0 = 0.05 rad, steady amplitude of
            the last 0.5 s, rtol 1e-7).
        iterations: Adam iterations.
        learning_rate: Adam step on log(p).
        mode: "forward" or "reverse" differentiation (see `amplitude_gradients`).
        figure: path of a PNG to write: amplitude versus speed before and after, and the convergence.

    Returns:
        `RobustResult`.
    """
    model = default_model(model)
    from ..simulation._gradients import _batch_values_and_grads, _stack_runways, amplitude_gradients
    from ..simulation._settings import AmplitudeSettings

    settings = AmplitudeSettings.of(settings, base=ROBUST_DEFAULTS)
    keys = tuple(bounds)
    for k in keys:
        params.check_key(k)
        lo, hi = bounds[k]
        check_arg(f"{k} lower bound", lo, "positive", params.INFO[k].unit)
        check_arg(f"{k} upper bound", hi, "positive", params.INFO[k].unit)
        if not lo < hi:
            raise ArgumentError(f"{k} bounds", (lo, hi), "lower < upper")
    first = amplitude_gradients(params, speeds, model=model, runways=runways, wrt=keys, settings=settings, mode=mode)
    if not first.ok:
        raise ArgumentError("params", "start", "a start whose every run completes",
                            f"{int(np.sum(first.status != 0))} lane(s) failed at the start")
    v = first.speeds_mps
    stacked = _stack_runways(list(runways))
    u_lo = np.log([bounds[k][0] for k in keys])
    u_hi = np.log([bounds[k][1] for k in keys])
    u = jnp.clip(jnp.log(jnp.asarray(first.values)), u_lo, u_hi)

    def evaluate(u):
        p = _with(params, keys, jnp.exp(u))
        theta = jnp.exp(u)
        a, da, s = _batch_values_and_grads(model, p, keys, theta, jnp.asarray(v), stacked, settings, mode)
        a, da, s = np.asarray(a), np.asarray(da), np.asarray(s)
        ok = bool(np.all(s == 0) and np.all(np.isfinite(a)) and np.all(np.isfinite(da)))
        # d mean(A) / d u = mean(dA/dp) * p
        return float(np.mean(a)), np.mean(da, axis=(0, 1)) * np.asarray(theta), ok, a

    opt = optax.adam(learning_rate)
    state = opt.init(u)
    f, g, ok, a0 = evaluate(u)
    log = [{"iteration": 0, "objective": f, **{k: float(x) for k, x in zip(keys, np.exp(np.asarray(u)))},
            "step_scale": 1.0, "skipped": False, "note": "start"}]
    scale = 1.0
    for it in range(1, int(iterations) + 1):
        updates, new_state = opt.update(jnp.asarray(g), state, u)
        u_new = jnp.clip(optax.apply_updates(u, scale * updates), u_lo, u_hi)
        f_new, g_new, ok_new, _ = evaluate(u_new)
        entry = {"iteration": it, "objective": f_new if ok_new else float("nan"),
                 **{k: float(x) for k, x in zip(keys, np.exp(np.asarray(u_new)))}, "step_scale": scale,
                 "skipped": not ok_new, "note": ""}
        if ok_new:
            u, state, f, g = u_new, new_state, f_new, g_new
        else:
            scale *= 0.5
            entry["note"] = "a solve failed at this design: step rejected, design kept, step scale halved"
        log.append(entry)
    values = np.clip(np.exp(np.asarray(u)), [bounds[k][0] for k in keys], [bounds[k][1] for k in keys])
    final = params.replace(**{k: float(x) for k, x in zip(keys, values)})
    _, _, _, a1 = evaluate(u)
    result = RobustResult(keys=keys, start={k: float(getattr(params, k)) for k in keys},
                        final={k: float(getattr(final, k)) for k in keys}, bounds=dict(bounds), speeds_mps=v,
                        amplitude_before=a0, amplitude_after=a1, objective_before=float(np.mean(a0)),
                        objective_after=float(np.mean(a1)), log=log, params=final, settings=settings)
    if figure is not None:
        from ..plot._base import save_figure
        from ..plot._optimise import plot_robust

        save_figure(plot_robust(result), figure)
    return result
