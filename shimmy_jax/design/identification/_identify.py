"""`identify`: the gear's parameters from measured time histories, with their uncertainties.

The phases: check everything (`_records`, `_setup`), lay the records out in fixed-shape windows
(`_layout`), then fit in stages with optimistix's Levenberg-Marquardt (`_solve`) on the residuals of
`_kernel`:

1. multiple shooting, initial states only (parameters frozen at the start): every window of a few
   cycles gets the states that fit its samples best;
2. multiple shooting, parameters and states together, the windows tied by heavily weighted
   continuity defects: a start 10-20 % off in stiffness costs a fraction of a cycle of phase per
   window, not tens of cycles, so the fit does not fall into a wrong minimum;
3. single shooting from there (each record one solve from its fitted initial state), to the
   optimum of the records' likelihood (within `FINAL_DECREMENT`); the noise levels not given are
   re-estimated from its residuals and the stage repeated once with them (or, when that only
   rescales the data residuals alike, their rows of r and J rescaled);

every stage in one compiled program where the layouts allow (`SHARED_WINDOWS`), each stopped by
the Gauss-Newton decrement (`_solve`); and the statistics from the Gauss-Newton Jacobian at that
optimum (`_statistics`), the last solve's own.
`method="single"` runs stage 3 alone from the start (the naive fit, for comparison).
"""

from __future__ import annotations

import dataclasses
import math
import time

import jax.numpy as jnp
import numpy as np

from ..._errors import ArgumentError
from ..._jit import bucket, call_compiled
from ...models._convention import model_and_params
from ._kernel import Kernel
from ._layout import POW2, build_layout
from ._profile import profile_intervals
from ._records import check_records
from ._result import Identification
from ._setup import (
    check_free,
    check_noise,
    check_sample_count,
    default_window,
    noise_from_data,
    observable_states,
    rest_state,
)
from ._solve import least_squares, predict
from ._statistics import Z95, parameter_statistics

__all__ = ["identify"]

STEPS_PER_SECOND = 20_000
"""Dopri5 step budget per simulated second of a window (the default gear takes ~8000 at rtol 1e-8)."""


STATE_STEPS = 10
"""Levenberg-Marquardt step limit of the first stage (the windows' states alone: only a start for the next)."""

STATE_DECREMENT = 1.0
"""The first stage stops once a Gauss-Newton step would lower |r|^2 by less than this (one standard
deviation from its optimum, in the start's noise units): it only has to bring each window near the data."""

SHOOT_DECREMENT = 1.0
"""The same for the multiple-shooting fit of everything (one standard deviation): the single-shooting
stage moves from there to the exact optimum in a few steps."""

SHOOT_STEPS = 30
"""Step limit of the multiple-shooting fit of everything: near its optimum the heavily weighted
continuity defects make Gauss-Newton converge only linearly (tens of steps for a small fraction of a
standard deviation), which the single-shooting stage does not need."""

FINAL_DECREMENT = 1e-1
"""The same for the single-shooting stage: a full Gauss-Newton step would move the estimates by at most
0.3 standard errors (0.1 measured on the benchmark's records); nearer, the steps alternate between
rejection and acceptance for tens of steps, each moving the estimates by a few hundredths of one."""


SHOOT_RTOL = 1e-5
"""The multiple-shooting stages' solver tolerance (at least; atol 1/100 of it): they only have to find
the basin, and the single-shooting stage solves to the `rtol` asked."""

SHARED_WINDOWS = 2
"""The single-shooting stage runs on the multiple-shooting layout's shape (one compiled program for all
stages) when that has at most this many times its windows: padding windows cost a full solve each in
the vmapped lock-step, which a compilation saved (seconds) repays only for a few."""


def _max_steps(layout) -> int:
    """The step limit of a layout's window solves: the budget of its longest window, in a power of two."""
    need = max(4096, math.ceil(STEPS_PER_SECOND * float(np.max(layout["t1"] - layout["t0"]))))
    return bucket(need, POW2) if need <= POW2[-1] else need


def _args(layout, base, p0, log_mask, guess, scale, u_mask, observable, winv, wc, tol=None):
    a = {k: jnp.asarray(layout[k]) for k in ("t0", "t1", "ts", "z", "mask", "tv", "vv", "nxt")}
    if tol is not None:
        a["ode_tol"] = (jnp.asarray(float(tol[0])), jnp.asarray(float(tol[1])))
    defect = (layout["nxt"] >= 0)[:, None] & layout["valid"][:, None] & observable[None, :]
    a.update(base=base, p0=jnp.asarray(p0), log_mask=jnp.asarray(log_mask), theta_mask=jnp.ones(p0.size),
             y_guess=jnp.asarray(guess), scale=jnp.asarray(scale), u_mask=jnp.asarray(u_mask, jnp.float64),
             defect_mask=jnp.asarray(defect, jnp.float64), winv=jnp.asarray(winv), wc=jnp.asarray(wc))
    return a


def _window_guess(model, params, records, layout, observable, initial):
    """(state guesses (W, n), fitted-component masks (W, n)) of the windows of `layout`."""
    W = layout["t0"].size
    guess = np.stack([rest_state(model, params, records[layout["rec"][i]], layout["t0"][i]) for i in range(W)])
    mask = np.where(layout["valid"][:, None], observable[None, :], False)
    if initial == "rest":
        mask = mask & ~layout["first"][:, None]
    return guess, mask


def _noise_weights(layout, channels, noise, records):
    sigma = {c: noise.get(c, noise_from_data(records, c)) for c in channels}
    W = layout["t0"].size
    return sigma, np.tile(np.array([1.0 / sigma[c] for c in channels]), (W, 1))


def _residual_noise(kernel, x, a, channels, n_unknowns):
    """{channel: RMS of the unweighted residuals, with the degrees of freedom taken out}."""
    obs = np.asarray(call_compiled(predict, kernel, x, a)[0])
    z, m = np.asarray(a["z"]), np.asarray(a["mask"])
    n_total = m.sum()
    out = {}
    for ci, c in enumerate(channels):
        n = m[..., ci].sum()
        ss = np.sum(((obs - z)[..., ci] * m[..., ci]) ** 2)
        dof = max(n - n_unknowns * n / n_total, 1.0)
        out[c] = float(np.sqrt(ss / dof))
    return out


def _check_args(records, params, free, model, initial, method, noise, window, load_rule):
    model, params = model_and_params(model, params)
    if initial not in ("estimate", "rest"):
        raise ArgumentError("initial", initial, "'estimate' or 'rest'")
    if method not in ("multiple", "single"):
        raise ArgumentError("method", method, "'multiple' or 'single'")
    records = check_records(records, model, params)
    free = check_free(free, params, load_rule)
    channels = tuple(dict.fromkeys(c for r in records for c in r.channels))
    noise = check_noise(noise, channels)
    if window is not None and not (np.isfinite(window) and window > 0):
        raise ArgumentError("window", window, "a positive window length, s")
    observable = observable_states(model, params, channels, float(np.mean(records[0].speed_table()[1])))
    n_states = int(observable.sum()) if initial == "estimate" else 0
    check_sample_count(records, len(free), n_states)
    return model, params, records, free, channels, noise, observable


def identify(records, params, free, *, model=None, initial: str = "estimate", noise=None,
             window: float | None = None, method: str = "multiple", load_rule: bool = False,
             rtol: float = 1e-8, atol: float = 1e-10, max_iterations: int = 200,
             defect_weight: float = 1e3, profile: bool = False) -> Identification:
    """Fits the `free` parameters (and by default each record's initial state) to measured records.

    Args:
        records: `Record`s (or one), e.g. from `read_record`; a flat runway is assumed.
        params: the start values (and the values of every key not free).
        free: parameter keys to fit (a list, or "K_psi,C_psi").
        model: the gear model (default NLG5()).
        initial: "estimate" (each record's initial state is fitted) or "rest" (the equilibrium with
            the measured states set to their first samples).
        noise: {channel: std} of the measurement noise; a channel not given gets the residuals' level.
        window: shooting window, s (default three periods of the dominant frequency of the data).
        method: "multiple" (the staged multiple-shooting fit) or "single" (single shooting only).
        load_rule: keep F_z = M_s g (F_z cannot then be free).
        rtol, atol: the solves' tolerances.
        max_iterations: Levenberg-Marquardt step limit per stage (the two shooting stages stop at
            `STATE_STEPS` and `SHOOT_STEPS` steps if sooner).
        defect_weight: weight of the continuity defects (in state scales) in multiple shooting.
        profile: also the 95 % profile-likelihood interval of every free key (`_profile`): a few
            more solves of the last stage per key and end.

    Returns:
        `Identification`.

    Raises:
        ArgumentError, ParameterError: before any solve, naming the record, column or key.
    """
    start = time.perf_counter()
    model, params, records, free, channels, noise, observable = _check_args(
        records, params, free, model, initial, method, noise, window, load_rule)
    model = model.specialise(params)
    p0 = np.array([float(getattr(params, k)) for k in free])
    log_mask = np.array([params.INFO[k].kind == "positive" for k in free])
    single = build_layout(records, channels, None)
    tol = (float(rtol), float(atol))
    if method == "multiple":
        window = default_window(records) if window is None else float(window)
        ms = build_layout(records, channels, window)
        if ms["shape"][0] <= SHARED_WINDOWS * single["shape"][0]:
            # Both layouts padded to one shape, so that every stage runs the same two compiled programs
            # (the Levenberg-Marquardt solve and the prediction; the tolerances are arguments).
            shape = tuple(max(i, j) for i, j in zip(single["shape"], ms["shape"]))
            single, ms = (build_layout(records, channels, w, shape) for w in (None, window))
        ms_tol = (max(tol[0], SHOOT_RTOL), max(tol[1], 1e-2 * SHOOT_RTOL))
    else:
        window = None
    kernel = Kernel(model, free, channels, load_rule, tol[0], tol[1],
                    max(_max_steps(single), _max_steps(ms)) if method == "multiple" else _max_steps(single))
    sigma, winv = _noise_weights(single, channels, noise, records)
    guess, u_mask = _window_guess(model, params, records, single, observable, initial)
    n = model.n_states
    # State scales: the RMS of each state over a solve at the start values, per record.
    a = _args(single, params, p0, log_mask, guess, np.ones_like(guess), u_mask, observable, winv, 0.0, tol)
    x = {"theta": jnp.zeros(len(free)), "u": jnp.zeros((single["t0"].size, n))}
    ys = np.asarray(call_compiled(predict, kernel, x, a)[1])
    rms = np.sqrt(np.mean(ys**2, axis=1))
    scale_rec = np.maximum(rms, 1e-6 * rms.max(axis=1, keepdims=True) + 1e-300)[: len(records)]
    iterations = 0
    if method == "multiple":
        g, m = _window_guess(model, params, records, ms, observable, initial)
        scale = scale_rec[ms["rec"]]
        a = _args(ms, params, p0, log_mask, g, scale, m, observable,
                  np.tile(winv[:1], (ms["t0"].size, 1)), defect_weight, ms_tol)
        xm = {"theta": jnp.zeros(len(free)), "u": jnp.zeros((ms["t0"].size, n))}
        # Both stages and the single-shooting one run one compiled program: the frozen parameters, the
        # step limit, the stopping decrement and the solver's tolerances are arguments.
        xm, _, k1, _, _ = least_squares(kernel, xm, {**a, "theta_mask": jnp.zeros(len(free))},
                                        steps=min(max_iterations, STATE_STEPS), decrement_tol=STATE_DECREMENT,
                                        max_steps=max_iterations)
        xm, _, k2, _, _ = least_squares(kernel, xm, a, steps=min(max_iterations, SHOOT_STEPS),
                                        decrement_tol=SHOOT_DECREMENT, max_steps=max_iterations)
        iterations += k1 + k2
        y0 = g + scale * np.asarray(xm["u"]) * m
        firsts = np.flatnonzero(ms["first"])
        guess[: len(records)] = y0[firsts]
        guess[len(records):] = guess[len(records) - 1]
        theta = xm["theta"]
    else:
        theta = jnp.zeros(len(free))
    x = {"theta": theta, "u": jnp.zeros((single["t0"].size, n))}
    scale = np.vstack([scale_rec, np.repeat(scale_rec[-1:], single["t0"].size - len(records), 0)])
    n_unknowns = len(free) + int(u_mask.sum())
    a = _args(single, params, p0, log_mask, guess, scale, u_mask, observable, winv, 0.0, tol)
    x, converged, k, r, J = least_squares(kernel, x, a, steps=max_iterations, decrement_tol=FINAL_DECREMENT,
                                          max_steps=max_iterations)
    iterations += k
    estimated = [c for c in channels if c not in noise]
    if estimated:
        # The noise levels not given, from the residuals; then the stage again with them, unless they only
        # rescale every data residual alike (one channel), which moves the optimum by the weak prior's
        # change of weight alone: then the data rows of r and J are rescaled instead.
        level = _residual_noise(kernel, x, a, channels, n_unknowns)
        ratio = np.array([sigma[c] / level[c] if c in estimated else 1.0 for c in channels])
        sigma.update({c: level[c] for c in estimated})
        winv = np.tile(np.array([1.0 / sigma[c] for c in channels]), (single["t0"].size, 1))
        a = _args(single, params, p0, log_mask, guess, scale, u_mask, observable, winv, 0.0, tol)
        if np.allclose(ratio, ratio[0], rtol=1e-12, atol=0.0):
            n_data = int(np.asarray(a["z"]).size)
            r, J = np.array(r), np.array(J)
            r[:n_data] *= ratio[0]
            J[:n_data] *= ratio[0]
        else:
            x, converged, k, r, J = least_squares(kernel, x, a, steps=max_iterations,
                                                  decrement_tol=FINAL_DECREMENT, max_steps=max_iterations)
            iterations += k
    result = _result(model, params, records, free, channels, noise, sigma, kernel, x, a, p0, log_mask,
                     u_mask, observable, iterations, converged, method, window, start, r, J)
    if profile and result.converged:
        values = [result.estimates[k] for k in free]
        se = [result.std_errors[k] for k in free]
        low, high, extra = profile_intervals(kernel, x, a, free, values, se, max_iterations)
        result = dataclasses.replace(result, profile_low=low, profile_high=high,
                                     warnings=result.warnings + tuple(extra), run_s=time.perf_counter() - start)
    return result


def _result(model, params, records, free, channels, noise, sigma, kernel, x, a, p0, log_mask, u_mask,
            observable, iterations, converged, method, window, start, r, J) -> Identification:
    r, J = np.asarray(r), np.asarray(J)
    P = len(free)
    keep = np.concatenate([np.ones(P, bool), np.asarray(u_mask, bool).ravel()])
    theta = np.asarray(x["theta"])
    values = p0 * np.where(log_mask, np.exp(theta), 1.0 + theta)
    dv = np.where(log_mask, values, p0)
    se, corr, warnings, cond = parameter_statistics(J[:, keep], P, dv, free)
    obs, _, _, y0 = (np.asarray(v) for v in call_compiled(predict, kernel, x, a))
    z, m, ts = np.asarray(a["z"]), np.asarray(a["mask"]), np.asarray(a["ts"])
    rms, fitted, init = {}, {}, {}
    for ri, rec in enumerate(records):
        rms[rec.name], fitted[rec.name] = {}, {}
        for ci, c in enumerate(channels):
            sel = m[ri, :, ci] > 0
            if sel.any():
                rms[rec.name][c] = float(np.sqrt(np.mean((obs[ri, sel, ci] - z[ri, sel, ci]) ** 2)))
                fitted[rec.name][c] = (ts[ri, sel], obs[ri, sel, ci])
        init[rec.name] = {s: float(y0[ri, i]) for i, s in enumerate(model.state_names)}
    ok = converged and bool(np.all(np.isfinite(values)) and np.all(np.isfinite(r)))
    if not converged:
        warnings.append("the Levenberg-Marquardt fit did not converge within max_iterations")
    est = dict(zip(free, values.tolist()))
    try:
        fitted_params = params.replace(**est)
    except ArgumentError as exc:
        fitted_params = params
        warnings.append(f"the fitted {exc.key} lies outside its accepted range: {exc}")
    if kernel.load_rule:
        fitted_params = fitted_params.with_load_rule()
    states = tuple(s for s, o in zip(model.state_names, observable) if o and np.asarray(u_mask)[0, model.index(s)])
    return Identification(
        free=free, estimates=est, std_errors=dict(zip(free, se.tolist())),
        ci95_low=dict(zip(free, (values - Z95 * se).tolist())), ci95_high=dict(zip(free, (values + Z95 * se).tolist())),
        correlation=corr, residual_rms=rms, noise=dict(sigma), noise_estimated={c: c not in noise for c in channels},
        initial_states=init, estimated_states=states, iterations=int(iterations), converged=ok,
        warnings=tuple(warnings), condition_number=cond, method=method, window_s=window, params=fitted_params,
        fitted=fitted, run_s=time.perf_counter() - start)
