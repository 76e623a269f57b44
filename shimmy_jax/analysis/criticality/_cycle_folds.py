"""Fold-of-cycles curves in (speed, a second parameter): the edge of the bistable region.

A fold of cycles is where a branch of cycles continued in speed turns back: a stable and an unstable
cycle meet and vanish. In (V, y) these points form a curve; between it and the subcritical part of a
Hopf curve a stable straight run and a shimmy cycle coexist. The curve is born at a Bautin point
(l1 = 0), where the fold has zero amplitude.

Defining system, in the unknowns u = (x0, T, V, y, w), 2 n + 4 reals (n states):

    G(x0, T, V, y) = 0                   the shooting map of `_shooting` (n + 1 rows: x(T) - x0, phase)
    D(x0, T, V, y) w = 0                 D = dG/d(x0, T) = [M - I, f(x(T)); phase row, 0]
    c . w - 1 = 0                        c the previous null vector

2 n + 3 equations: at a fold in V the square matrix D is singular (the branch's tangent has no V
component) and w spans its null space. D w is a forward-mode JVP of the flow; Newton's Jacobian of
the system is `jax.jacfwd` of that (second derivatives of the Diffrax flow, `ForwardMode`), solved
with `jnp.linalg.solve`. Unknowns are scaled (states by the cycle's amplitudes, T by the period, V and
y by their ranges; w is the null vector in those scaled coordinates). The curve is followed by
pseudo-arclength: predictor along the null vector of the system's Jacobian, corrector with
t . (u - u_pred) = 0, so it passes turning points in V or y. A curve ends where it leaves the box,
where the cycle's amplitude falls below `amp_stop` (it has reached a Bautin point), where the
corrector fails at the smallest step, or at the point limit.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..._errors import ArgumentError
from ...models._runway import FlatRunway
from .._continuation import continue_cycles
from .._critical import critical_speeds
from .._shooting import CYCLE_ATOL, CYCLE_RTOL, _amplitudes, _residual
from ._curve import with_value

__all__ = ["fold_residual", "fold_correct", "fold_tangent", "fold_start", "trace_fold_curve", "fold_cycle_curves"]

CORRECTOR_ITERATIONS = 8
STEP_TOL = 1e-7
"""A corrected point is accepted when the last Newton step is below this (scaled unknowns)."""


def _shoot(model, params, key, z, y_ref, f_ref, tols):
    """The shooting residual at z = (x0, T, V, y): n + 1 rows."""
    n = model.n_states
    return _residual(model, with_value(params, key, z[n + 2]), z[n + 1], z[:n], z[n], y_ref, f_ref, *tols)


def fold_residual(model, params, key, us, scale, y_ref, f_ref, tols):
    """G and D w at the scaled unknowns us = (x0, T, V, y, w) / scale: 2 n + 2 rows.

    The last n + 1 entries of us are the null vector w in scaled (x0, T) coordinates.
    """
    n = model.n_states
    z = us[:n + 3] * scale[:n + 3]
    w = us[n + 3:] * scale[:n + 1]

    def g(xt):
        return _shoot(model, params, key, jnp.concatenate([xt, z[n + 1:]]), y_ref, f_ref, tols)

    G, Dw = jax.jvp(g, (z[:n + 1],), (w,))
    return jnp.concatenate([G, Dw])


def _system(model, params, key, us, scale, c, y_ref, f_ref, tols):
    n = model.n_states
    return jnp.concatenate([fold_residual(model, params, key, us, scale, y_ref, f_ref, tols),
                            (jnp.dot(c, us[n + 3:]) - 1.0)[None]])


@eqx.filter_jit
def fold_correct(model, params, key, us_pred, direction, scale, c, y_ref, f_ref, tols):
    """Newton on the fold system plus direction . (us - us_pred) = 0 (scaled unknowns).

    Returns:
        (us, last step's max-norm, residual's max-norm relative to the states' scale).
    """
    def fn(x):
        return jnp.concatenate([_system(model, params, key, x, scale, c, y_ref, f_ref, tols),
                                jnp.dot(direction, x - us_pred)[None]])

    def step(_, carry):
        x, _ = carry
        dx = jnp.linalg.solve(jax.jacfwd(fn)(x), fn(x))
        return x - dx, jnp.max(jnp.abs(dx))

    us, last = jax.lax.fori_loop(0, CORRECTOR_ITERATIONS, step, (us_pred, jnp.asarray(jnp.inf)))
    n = model.n_states
    r = fn(us)
    res = jnp.max(jnp.abs(r[:2 * n + 2]) / jnp.concatenate([scale[:n + 1], scale[:n + 1]]))
    return us, last, res


@eqx.filter_jit
def fold_tangent(model, params, key, us, scale, c, y_ref, f_ref, tols, t_prev):
    """The unit tangent of the fold curve (scaled unknowns), oriented along t_prev."""
    J = jax.jacfwd(lambda x: _system(model, params, key, x, scale, c, y_ref, f_ref, tols))(us)
    t = jnp.linalg.svd(J)[2][-1]
    return jnp.where(jnp.dot(t, t_prev) < 0, -t, t)


@eqx.filter_jit
def _null_vector(model, params, key, zs, scale, y_ref, f_ref, tols):
    """The unit null vector (scaled x0, T) of D at zs, its smallest singular value's right vector."""
    n = model.n_states
    z = zs * scale[:n + 3]

    def g(xt):
        return _shoot(model, params, key, jnp.concatenate([xt, z[n + 1:]]), y_ref, f_ref, tols)

    D = jax.jacfwd(g)(z[:n + 1]) * scale[None, :n + 1]
    return jnp.linalg.svd(D)[2][-1]


@eqx.filter_jit
def _amplitude(model, params, key, z, tols):
    n = model.n_states
    p = with_value(params, key, z[n + 2])
    return _amplitudes(model, p, z[n + 1], z[:n], z[n], *tols)[model.index(model.angle)]


def _refs(model, params, key, z):
    """The phase condition's reference point and vector field there (used by models without a rate)."""
    n = model.n_states
    p = with_value(params, key, z[n + 2])
    y_ref = z[:n]
    return y_ref, model.rhs(0.0, y_ref, p, z[n + 1], FlatRunway())


def _tols(rtol, atol, max_steps):
    return (jnp.asarray(rtol), jnp.asarray(atol), max_steps)


def fold_start(model, params, key, cycle, y, box, *, rtol=CYCLE_RTOL, atol=CYCLE_ATOL, max_steps=20_000):
    """A fold of cycles at y = const refined by Newton from a cycle near it (a branch's fold index).

    Args:
        cycle: the `Cycle` at a branch's fold index (`CycleBranch.fold_points()`), at parameter value y.
        box: (v_min, v_max, y_min, y_max), for the scales of V and y.

    Returns:
        (us, scale, converged): the scaled unknowns, the scale vector and whether Newton converged.
    """
    n = model.n_states
    tols = _tols(rtol, atol, max_steps)
    amps = np.maximum(np.asarray(cycle.amplitudes), 1e-9)
    scale = jnp.asarray(np.concatenate([amps, [cycle.period_s, box[1] - box[0], box[3] - box[2]],
                                        np.ones(n + 1)]))
    z = jnp.asarray(np.concatenate([cycle.y0, [cycle.period_s, cycle.speed_mps, y]]))
    zs = z / scale[:n + 3]
    y_ref, f_ref = _refs(model, params, key, z)
    w = _null_vector(model, params, key, zs, scale, y_ref, f_ref, tols)
    us0 = jnp.concatenate([zs, w])
    e_y = jnp.zeros(2 * n + 4).at[n + 2].set(1.0)
    us, last, res = fold_correct(model, params, key, us0, e_y, scale, w, y_ref, f_ref, tols)
    return us, scale, bool(float(last) < STEP_TOL and float(res) < 1e-7)


def _point(model, params, key, us, scale, tols):
    n = model.n_states
    z = us[:n + 3] * scale[:n + 3]
    return (float(z[n + 1]), float(z[n + 2]), float(_amplitude(model, params, key, z, tols)))


def trace_fold_curve(model, params, key, us0, scale, box, *, ds=0.02, max_points=60, amp_stop=1e-3,
                     rtol=CYCLE_RTOL, atol=CYCLE_ATOL, max_steps=20_000):
    """Both halves of the fold-of-cycles curve through the refined fold us0 (from `fold_start`).

    Returns:
        dict with `speed_mps`, `y`, `amplitude_rad` (lists in order along the curve) and `end_reasons`.
    """
    n = model.n_states
    tols = _tols(rtol, atol, max_steps)
    halves, reasons = [], []
    for sign in (1.0, -1.0):
        us = us0
        c = us0[n + 3:] / jnp.dot(us0[n + 3:], us0[n + 3:])
        y_ref, f_ref = _refs(model, params, key, us0[:n + 3] * scale[:n + 3])
        t = fold_tangent(model, params, key, us, scale, c, y_ref, f_ref, tols,
                         jnp.zeros(2 * n + 4).at[n + 2].set(sign))
        pts, step, reason = [], ds, "reached the point limit"
        while len(pts) < max_points // 2:
            u_new, last, res = fold_correct(model, params, key, us + step * t, t, scale, c, y_ref, f_ref, tols)
            if not (float(last) < STEP_TOL and float(res) < 1e-7):
                step /= 2
                if step < ds * 1e-2:
                    reason = "the corrector failed at the smallest step"
                    break
                continue
            V, y, amp = _point(model, params, key, u_new, scale, tols)
            if not (box[0] <= V <= box[1] and box[2] <= y <= box[3]):
                reason = "left the parameter box"
                break
            pts.append((V, y, amp))
            if amp < amp_stop:
                reason = "amplitude fell below amp_stop (a Bautin point)"
                break
            us = u_new
            c = us[n + 3:] / jnp.dot(us[n + 3:], us[n + 3:])
            y_ref, f_ref = _refs(model, params, key, us[:n + 3] * scale[:n + 3])
            t = fold_tangent(model, params, key, us, scale, c, y_ref, f_ref, tols, t)
            step = min(step * 1.3, 4 * ds)
        halves.append(pts)
        reasons.append(reason)
    ordered = list(reversed(halves[1])) + [_point(model, params, key, us0, scale, tols)] + halves[0]
    return {"speed_mps": [p[0] for p in ordered], "y": [p[1] for p in ordered],
            "amplitude_rad": [p[2] for p in ordered], "end_reasons": [reasons[1], reasons[0]]}


def _near(V, y, curves, box, tol) -> bool:
    """Whether (V, y) lies within tol (in units of the box) of a curve already traced."""
    for cur in curves:
        dv = (np.asarray(cur["speed_mps"]) - V) / (box[1] - box[0])
        dy = (np.asarray(cur["y"]) - y) / (box[3] - box[2])
        if np.min(np.hypot(dv, dy)) < tol:
            return True
    return False


def fold_cycle_curves(model, params, key, ys, box, *, ds=0.02, max_points=60, amp_stop=1e-3, offset=0.03,
                      branch_points=24) -> list:
    """The fold-of-cycles curves met on the lines y = const in `ys`.

    On each line, from every subcritical Hopf point (`critical_speeds`), the branch of cycles is continued
    in speed (`continue_cycles`, started `offset` of the Hopf speed into its unstable side, ds = 0.2, so
    it reaches the fold near the Hopf point in a few steps); each fold of that branch is refined at the
    line's y (`fold_start`) and its curve followed in (V, y) (`trace_fold_curve`). A fold within 2 ds
    (box units) of a curve already followed is skipped.

    Returns:
        one dict per curve: `speed_mps`, `y`, `amplitude_rad`, `end_reasons`.
    """
    curves = []
    for y in ys:
        p = params.replace(**{key: float(y)})
        for cr in critical_speeds(p, box[0], box[1], model=model).report().crossings:
            if cr["frequency_hz"] <= 0 or cr["criticality"] != "subcritical":
                continue
            V = cr["speed_mps"] * (1 + offset if cr["direction"] == "unstable" else 1 - offset)
            if not box[0] < V < box[1]:
                continue
            try:
                branch = continue_cycles(p, V, model=model, v_min=box[0], v_max=box[1], ds=0.2, ds_max=0.2,
                                         max_points=branch_points)
            except ArgumentError:
                continue
            for fp in branch.fold_points():
                cycle = branch.cycles[fp["index"]]
                if _near(cycle.speed_mps, float(y), curves, box, 2 * ds):
                    continue
                us, scale, ok = fold_start(model, params, key, cycle, float(y), box)
                if ok:
                    curves.append(trace_fold_curve(model, params, key, us, scale, box, ds=ds, max_points=max_points,
                                                   amp_stop=amp_stop))
    return curves
