"""The fused rollout solver: a chunk of runs at changing speed as one `lax.while_loop`.

`rollout`'s hot path. The chunk's runs (lanes) are stored as one (n_states, lanes) array; one
loop iteration takes one Dopri5 step in every lane, each lane with its own time, step size and
accept/reject decision, and writes the saved history from each accepted step's dense output. It
is the solve of `_core.rollout_core` (`diffrax.diffeqsolve` of the same `_Field`, Dopri5,
`PIDController(rtol, atol)`, `dt0=None`, `SaveAt(ts=ts)`, the terminating event on
`model.out_of_bounds`) written with the step of the sweep's fused loop
(`shimmy_jax.simulation.sweep._fused`: Diffrax's tableau, error norm, step-size rule, first step
and landing on t1), so the lanes take Diffrax's steps one for one; the tests compare step counts,
histories and statuses with `_lanes_solve`, the vmap of `rollout_core`, which stays the reference
(and the solve that is differentiated).

Why a kernel of its own: under `jax.vmap` Diffrax's loop advances the runs in lock-step and its
save of the history is a nested loop per step; a rollout's every run lasts the whole profile, so
the cost is the loop's own, per iteration (docs/performance.md, "The fused rollout").

The history: each lane takes at most one save time per iteration (the next one its last accepted
step covers), interpolated with Diffrax's `FourthOrderPolynomialInterpolation` of that step, and
steps on once none is left; a lane that finished (at t1, at its step limit or out of its bounds)
still takes the save times its last accepted step covers, as Diffrax saves them, and the rest stay
NaN (as `rollout_core` marks them).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from .._solve import Status
from ..sweep import _fused as F
from ._core import _Field

__all__ = ["fused_lanes_solve"]


def _t1_floor(t1):
    """t1 less 100 ULPs (`sweep._fused.t1_floor`, traced)."""
    return jax.lax.fori_loop(0, 100, lambda i, x: jnp.nextafter(x, jnp.asarray(-jnp.inf, x.dtype)), t1)


def _lane_field(model, params, profile, runway, rw_axis):
    """The lanes' vector field (t (lanes,), y (n, lanes)) -> (n, lanes): `_Field` vmapped over the lanes."""
    vf = jax.vmap(lambda t, y, p, pr, rw: _Field(model)(t, y, (p, pr, rw)), in_axes=(0, 1, 0, 0, rw_axis),
                  out_axes=1)
    return lambda t, y: vf(t, y, params, profile, runway)


@eqx.filter_jit
def fused_lanes_solve(lanes, model, params, profile, runways, y0s, ts, rtol, atol, max_steps):
    """The runs of `lanes` (shape (m, 3): profile, realisation, parameter-set index) in one fused loop.

    Arguments and returns as `_core._lanes_solve`: `profile`, `runways` and `params` carry leading
    axes P, R and S; `y0s` has shape (P, S, n_states). Returns (ys (m, n_save, n_states), NaN
    where not reached; t_end (m,); status (m,) (`STATUS_NAMES`); steps (m,), accepted and rejected).
    """
    i_p, i_r, i_s = lanes[:, 0], lanes[:, 1], lanes[:, 2]
    m = lanes.shape[0]
    take = lambda tree, idx: jax.tree_util.tree_map(lambda a: a[idx], tree)  # noqa: E731
    prof, par = take(profile, i_p), take(params, i_s)
    leaves = jax.tree_util.tree_leaves(runways)
    if leaves and leaves[0].shape[0] > 1:  # realisations of a rough runway: each lane its own
        rw, rw_axis = take(runways, i_r), 0
    else:  # one runway shared by every lane
        rw, rw_axis = jax.tree_util.tree_map(lambda a: a[0], runways), None
    field = _lane_field(model, par, prof, rw, rw_axis)
    oob = jax.vmap(model.out_of_bounds, in_axes=1)
    y0 = y0s[i_p, i_s].T  # (n, m)
    n_save, n = ts.shape[0], y0.shape[0]
    dtype = y0.dtype
    t0, t1 = ts[0], ts[-1]
    t1f = _t1_floor(t1)
    rtol, atol = jnp.asarray(rtol, dtype), jnp.asarray(atol, dtype)
    lane_ids = jnp.arange(m)

    tprev = jnp.full(m, t0, dtype)
    carry = dict(
        tprev=tprev, tnext=jnp.minimum(tprev + F.DT0, t1), y=y0, f=field(tprev, y0),
        seg_t0=tprev, seg_t1=jnp.full(m, -jnp.inf, dtype), coeffs=jnp.zeros((5, n, m), dtype),
        sample=jnp.zeros(m, jnp.int32), steps=jnp.zeros(m, jnp.int32),
        status=jnp.where(oob(y0), Status.DIVERGED, F.STATUS_RUNNING).astype(jnp.int32),
        ys=jnp.full((m, n_save, n), jnp.nan, dtype))

    def pending(c):  # the last accepted step covers the lane's next save time
        return (c["sample"] < n_save) & (ts[jnp.minimum(c["sample"], n_save - 1)] <= c["seg_t1"])

    def cond(c):
        return jnp.any((c["status"] == F.STATUS_RUNNING) | pending(c))

    def body(c):
        # One save per lane: its next save time, from the last accepted step's dense output.
        take_now = pending(c)
        k = jnp.minimum(c["sample"], n_save - 1)
        width = c["seg_t1"] - c["seg_t0"]
        u = jnp.where(width > 0, (ts[k] - c["seg_t0"]) / jnp.where(width > 0, width, 1.0), 0.0)
        x = c["coeffs"][0]
        for j in range(1, 5):  # Horner, as `jnp.polyval` in diffrax's interpolation
            x = x * u + c["coeffs"][j]
        ys = c["ys"].at[lane_ids, jnp.where(take_now, k, n_save)].set(x.T, mode="drop")
        sample = c["sample"] + take_now.astype(jnp.int32)
        c = dict(c, ys=ys, sample=sample)
        # A lane steps on once its last step's save times are all taken.
        running = (c["status"] == F.STATUS_RUNNING) & ~pending(c)
        ta, tn, ya = c["tprev"], c["tnext"], c["y"]
        ks, y1, f1 = F._stages(field, ta, tn, ya, c["f"])
        err = F._error_norm(ya, y1, ks, rtol, atol)
        keep, tp, tx = F._next_step(err, ta, tn, t1, t1f)
        accepted = running & keep
        status = F._status(c["status"], running, accepted, oob(y1), tp, c["steps"], t1, max_steps)
        coeffs = F._dense_coeffs(ks, ya, y1, slice(None))
        return dict(
            c, tprev=jnp.where(running, tp, ta), tnext=jnp.where(running, tx, tn),
            y=jnp.where(accepted, y1, ya), f=jnp.where(accepted, f1, c["f"]),
            seg_t0=jnp.where(accepted, ta, c["seg_t0"]), seg_t1=jnp.where(accepted, tn, c["seg_t1"]),
            coeffs=jnp.where(accepted, coeffs, c["coeffs"]), steps=c["steps"] + running.astype(jnp.int32),
            status=status)

    c = jax.lax.while_loop(cond, body, carry)
    ys, t_end, status = c["ys"], c["tprev"], c["status"]
    reached = (ts[None, :] <= t_end[:, None])[..., None]
    # As `rollout_core` (`_solve._status_code`): a run that ends at t1 with a non-finite save is not ok.
    finite = jnp.all(jnp.isfinite(jnp.where(reached, ys, 0.0)), axis=(1, 2))
    status = jnp.where((status == Status.OK) & ~finite, Status.NONFINITE, status)
    kept = reached & ~jnp.all(jnp.isinf(ys), axis=-1, keepdims=True)  # as `rollout_core`, for any inf row
    return jnp.where(kept, ys, jnp.nan), t_end, status.astype(jnp.int32), c["steps"]
