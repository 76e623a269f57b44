"""Gradients of a rollout's peak amplitude, and the damper tuned against rollouts (`tune_damper_rollout`).

`peak_gradient` differentiates the peak |psi - psi_eq| of each (profile, realisation) lane of a
rollout with respect to any parameters by forward-mode sensitivities of the solve (one vmap of
`rollout_core`, every lane in one chunk). `tune_damper_rollout` uses it for a safeguarded Newton
search of the smallest C_psi that keeps every lane's peak at or below a bound.
"""

from __future__ import annotations

import dataclasses
import math

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .. import _interrupts
from .._checks import check_arg
from .._errors import ArgumentError
from .._jit import compiled_for
from .._json import JsonResult
from ..models import GearModel
from ..models._convention import default_model
from ..models._params import Parameters
from ..simulation._settings import RunSettings
from ..simulation._simulate import DEFAULT_PSI0
from ..simulation._solve import STATUS_NAMES
from ..simulation._speed import SpeedProfile
from ..simulation.rollout._checks import ONE_CHUNK, check_rollout_args
from ..simulation.rollout._core import _batched_profile, _lane_runways, peak_amplitude, rollout_core

__all__ = ["PeakGradient", "peak_gradient", "RolloutTuneResult", "tune_damper_rollout"]


@eqx.filter_jit
def _peak_and_jacobian(model, params, keys, theta, profile, runways, y0s, ts, rtol, atol, max_steps):
    """Peak |psi - psi_eq| of every (profile, realisation) lane and its derivatives w.r.t. `theta` (forward mode).

    `profile` and `runways` have leading axes P and R as in `_lanes_solve`; `y0s` has shape (P, n_states).
    """
    P = y0s.shape[0]
    rw_leaves = jax.tree_util.tree_leaves(runways)
    R = rw_leaves[0].shape[0] if rw_leaves else 1
    ip, ir = (a.ravel() for a in jnp.meshgrid(jnp.arange(P), jnp.arange(R), indexing="ij"))
    k = model.index(model.angle)

    def lane(i, r):
        pr = jax.tree_util.tree_map(lambda a: a[i], profile)
        rw = jax.tree_util.tree_map(lambda a: a[r], runways)

        def f(th):
            p = eqx.tree_at(lambda q: [getattr(q, key) for key in keys], params, [th[j] for j in range(len(keys))])
            ys, _, status, _ = rollout_core(model, p, pr, rw, y0s[i], ts, rtol=rtol, atol=atol, max_steps=max_steps,
                                            adjoint=diffrax.ForwardMode())
            eq = model.equilibrium(p, pr.speed(0.0))[k]
            amp = peak_amplitude(ys[:, k], eq)
            return jnp.where(status == 0, amp, jnp.nan), status

        def g(th):
            a, s = f(th)
            return a, (a, s)

        da, (a, s) = jax.jacfwd(g, has_aux=True)(theta)
        return a, da, s

    a, da, s = jax.vmap(lane)(ip, ir)
    return a.reshape(P, R), da.reshape(P, R, -1), s.reshape(P, R)


@dataclasses.dataclass(frozen=True)
class PeakGradient(JsonResult):
    """The peak rollout amplitude of each (profile, realisation) lane and its gradient.

    Attributes:
        peak_rad: peak |psi - psi_eq| (`peak_amplitude`: the largest saved sample refined by a parabolic
            vertex), rad, shape (P, R); NaN for a failed lane.
        gradient: d peak / d parameter, rad per SI unit of the parameter, shape (P, R, n_wrt).
        wrt: the parameter keys, in the order of the last axis of `gradient`.
        status: status code per lane (`STATUS_NAMES`).
    """

    peak_rad: np.ndarray
    gradient: np.ndarray
    wrt: tuple
    status: np.ndarray

    def as_dict(self, i: int = 0, r: int = 0) -> dict[str, float]:
        return {k: float(self.gradient[i, r, j]) for j, k in enumerate(self.wrt)}


def peak_gradient(params: Parameters | None = None, profile: SpeedProfile | None = None, *, wrt=("C_psi",),
                  model: GearModel | None = None, runway=None, realisations: int | None = None, seed: int = 0,
                  t_final: float | None = None, dt_save: float | None = None, psi0: float | None = None,
                  rtol: float | None = None, atol: float | None = None, max_steps: int | None = None,
                  settings: RunSettings | None = None) -> PeakGradient:
    """The peak |psi| of a rollout and its gradient with respect to any parameters (forward-mode sensitivities).

    The peak is `peak_amplitude` of the saved history: the largest sample refined by the vertex of the parabola
    through it and its neighbours. It is differentiable wherever the largest sample stays the same and
    continuous where it changes; the tests check it against central finite differences. Same arguments as
    `rollout` (one parameter set), plus `wrt`, the parameter keys.

    Raises:
        ArgumentError: for bad input (as `rollout`), a batch of parameter sets or an unknown key.
    """
    a = check_rollout_args(params, profile, model=model, runway=runway, realisations=realisations, seed=seed,
                           t_final=t_final, dt_save=dt_save, psi0=psi0, rtol=rtol, atol=atol, max_steps=max_steps,
                           keep="none", chunk_size=ONE_CHUNK, settings=settings)
    model, params, profile, runway = a["model"], a["params"], a["profile"], a["runway"]
    if params.batch_shape != ():
        raise ArgumentError("params", f"batch shape {params.batch_shape}", "a single parameter set")
    wrt = tuple(wrt)
    unknown = [k for k in wrt if k not in params.keys()]
    if not wrt or unknown:
        raise ArgumentError("wrt", unknown or wrt, f"one or more parameter keys of model '{model.name}'")
    bprofile = _batched_profile(profile)
    runways = _lane_runways(runway, a["realisations"], a["seed"])
    v_start = jax.vmap(lambda pr: pr.speed(0.0))(bprofile)
    y0s = jax.vmap(lambda v: model.initial_state(params, v, a["psi0"]))(v_start)
    theta = jnp.asarray([float(getattr(params, k)) for k in wrt])
    args = (model, params, wrt, theta, bprofile, runways, y0s, jnp.asarray(a["ts"]), jnp.asarray(a["rtol"]),
            jnp.asarray(a["atol"]), a["max_steps"])
    compiled, _ = compiled_for(_peak_and_jacobian, *args)
    amp, da, status = (np.asarray(x) for x in _interrupts.call(compiled, *args))
    return PeakGradient(peak_rad=amp, gradient=da, wrt=wrt, status=status.astype(int))


@dataclasses.dataclass(frozen=True)
class RolloutTuneResult:
    """The outcome of `tune_damper_rollout`.

    Attributes:
        C_psi: the smallest C_psi found that keeps every lane's peak <= `amplitude_rad` (the feasible end of
            the final bracket), N m s/rad.
        peak_rad: the largest peak over the lanes at `C_psi`, rad.
        amplitude_rad: the required bound on the peak, rad.
        bracket: (infeasible, feasible) C_psi at the end, N m s/rad (the lower end is the lower bound when
            that is already feasible).
        converged: True when a feasible C_psi inside the bounds was found.
        message: what happened, in words.
        log: one dict per evaluation (C_psi, largest peak, its derivative, step kind).
        params: the tuned parameter set.
    """

    C_psi: float
    peak_rad: float
    amplitude_rad: float
    bracket: tuple
    converged: bool
    message: str
    log: list
    params: Parameters

    @property
    def feasible(self) -> bool:
        """Whether `C_psi` keeps the peak within the bound: a design, even where the bracket is not narrow."""
        return bool(self.peak_rad <= self.amplitude_rad)

    def to_json_dict(self) -> dict:
        return {"C_psi": self.C_psi, "peak_rad": self.peak_rad, "amplitude_rad": self.amplitude_rad,
                "evaluations": len(self.log), "converged": self.converged}

    def summary(self) -> str:
        state = "converged" if self.converged else "NOT converged"
        return (f"tune-damper (rollout) {state}: C_psi = {self.C_psi:.6g} N m s/rad, largest rollout peak "
                f"{self.peak_rad:.4g} rad (required <= {self.amplitude_rad:.4g} rad); {len(self.log)} rollout "
                f"evaluations with gradients. {self.message}")


def tune_damper_rollout(params: Parameters | None = None, profile: SpeedProfile | None = None, amplitude: float = 0.05,
                        *, model: GearModel | None = None, c_bounds: tuple[float, float] = (0.1, 2000.0),
                        rtol_c: float = 1e-3, max_evaluations: int = 40, **rollout_kw) -> RolloutTuneResult:
    """The smallest C_psi that keeps the peak |psi| of every rollout lane at or below `amplitude`.

    The largest peak over the lanes (profiles x realisations), a(C), falls as C_psi grows. A safeguarded
    Newton iteration on log a(log C) = log amplitude uses the exact derivative (`peak_gradient`, forward
    sensitivities); a step that leaves the current bracket is replaced by bisection (in log C), and the
    search stops when the bracket is narrower than `rtol_c` relative. The feasible end is returned.

    Args:
        params: the starting parameter set (one set).
        profile: the speed profile(s) (as `rollout`).
        amplitude: the required bound on the peak |psi - psi_eq|, rad (> |psi0|).
        model: the gear model; it must have a parameter C_psi.
        c_bounds: (lower, upper) bounds of C_psi, N m s/rad.
        rtol_c: relative width of the final bracket.
        max_evaluations: rollout evaluations at most.
        **rollout_kw: runway, realisations, seed, t_final, dt_save, psi0, rtol, atol, max_steps, settings
            (as `rollout`).

    Returns:
        `RolloutTuneResult`; `converged` is False when even the upper bound exceeds `amplitude`.

    Raises:
        ArgumentError: naming the argument, the value and the accepted range.
    """
    model = default_model(model)
    params = model.Params.defaults() if params is None else params
    if "C_psi" not in params.keys():
        raise ArgumentError("model", model.name, "a model with a parameter C_psi")
    amplitude = float(check_arg("amplitude", amplitude, "positive", "rad"))
    psi0 = rollout_kw.get("psi0")
    if psi0 is None:  # from the settings, else the rollout's default
        psi0 = getattr(rollout_kw.get("settings"), "psi0", None)
    psi0 = abs(float(DEFAULT_PSI0 if psi0 is None else psi0))
    if amplitude <= psi0:
        raise ArgumentError("amplitude", amplitude, f"an amplitude > |psi0| = {psi0:g} rad (the run starts there)")
    c_lo, c_hi = (float(check_arg("c_bounds", c, "positive", "N m s/rad")) for c in c_bounds)
    if not c_lo < c_hi:
        raise ArgumentError("c_bounds", c_bounds, "lower < upper (N m s/rad)")
    rtol_c = float(check_arg("rtol_c", rtol_c, "positive"))
    # Every check of the rollout itself, before the first solve.
    check_rollout_args(params, profile, model=model, keep="none", chunk_size=ONE_CHUNK, **rollout_kw)
    log = []

    def evaluate(c, kind):
        g = peak_gradient(params.replace(C_psi=c), profile, wrt=("C_psi",), model=model, **rollout_kw)
        if np.any(g.status != 0):
            raise ArgumentError("C_psi", c, "a design whose rollouts all complete",
                                f"status {sorted({STATUS_NAMES[int(s)] for s in g.status.ravel() if s})}")
        j = int(np.argmax(g.peak_rad.ravel()))
        peak, dpeak = float(g.peak_rad.ravel()[j]), float(g.gradient.reshape(-1)[j])
        log.append({"C_psi": c, "peak_rad": peak, "dpeak_dC_psi": dpeak, "step": kind})
        return peak, dpeak

    a_hi, _ = evaluate(c_hi, "upper bound")
    if a_hi > amplitude:
        return RolloutTuneResult(c_hi, a_hi, amplitude, (c_hi, c_hi), False,
                                 f"no design inside the bounds: at the upper bound C_psi = {c_hi:.6g} N m s/rad the "
                                 f"peak is {a_hi:.4g} rad > {amplitude:.4g} rad", log, params.replace(C_psi=c_hi))
    a_lo, d_lo = evaluate(c_lo, "lower bound")
    if a_lo <= amplitude:
        return RolloutTuneResult(c_lo, a_lo, amplitude, (c_lo, c_lo), True,
                                 f"the lower bound C_psi = {c_lo:.6g} N m s/rad already keeps the peak below "
                                 f"{amplitude:.4g} rad: the bound is active", log, params.replace(C_psi=c_lo))
    lo, hi, a_feas = c_lo, c_hi, a_hi
    c, a_c, d_c = c_lo, a_lo, d_lo
    target = math.log(amplitude)
    while hi - lo > rtol_c * hi and len(log) < max_evaluations:
        # Newton on f(u) = log a - log amplitude with u = log C: f'(u) = C a'(C) / a.
        slope = c * d_c / a_c if a_c > 0 else 0.0
        u_new = math.log(c) - (math.log(a_c) - target) / slope if slope < 0 else float("nan")
        kind = "newton"
        if not (math.isfinite(u_new) and math.log(lo) < u_new < math.log(hi)):
            u_new, kind = 0.5 * (math.log(lo) + math.log(hi)), "bisection"
        c = math.exp(u_new)
        a_c, d_c = evaluate(c, kind)
        if a_c <= amplitude:
            hi, a_feas = c, a_c
        else:
            lo = c
        if kind == "newton" and abs(a_c - amplitude) <= 1e-9 * amplitude:
            break
    narrow = hi - lo <= rtol_c * hi
    on_bound = abs(a_feas - amplitude) <= 1e-9 * amplitude
    if on_bound and not narrow:
        msg = (f"the peak equals the bound to {abs(a_feas - amplitude) / amplitude:.1e} relative at C_psi = "
               f"{hi:.8g} N m s/rad (Newton with the exact derivative); the largest C_psi evaluated above the bound "
               f"is {lo:.6g} N m s/rad")
    elif narrow:
        msg = (f"smallest C_psi bracketed in [{lo:.6g}, {hi:.6g}] N m s/rad (relative width {(hi - lo) / hi:.1e}); "
               "the feasible end is returned")
    else:
        msg = (f"stopped after {len(log)} evaluations (max_evaluations) with the bracket [{lo:.6g}, {hi:.6g}] "
               "N m s/rad; the feasible end is returned")
    return RolloutTuneResult(hi, a_feas, amplitude, (lo, hi), narrow or on_bound, msg, log, params.replace(C_psi=hi))
