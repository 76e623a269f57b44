"""The jitted chunk solves of the lock-step and vmap strategies, and the cache of compiled sweep programs.

A chunk solve takes a batch of lanes (speed, runway realisation, parameter set) and returns, per
lane, the steady and smooth amplitudes over the window, the solver status, the time reached and the
step counts (`shimmy_jax.simulation.sweep._lanes.FIELDS`). The fused strategy's loop is
`shimmy_jax.simulation.sweep._fused`; its compiled programs share the cache kept here.
"""

from __future__ import annotations

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp

from ..._jit import structure
from ...models import GearModel
from .._metrics import smooth_amplitude, steady_amplitude
from .._solve import Status, _status_code, diffrax_status
from . import _lanes

# ----- the jitted chunk solves ----------------------------------------------------------------------
# Dopri5's stages run in an inner loop; scan_kind="lax" (a plain lax.scan instead of the default
# checkpointed loop) cut the lock-step cost per lane-step by about 20 % on this project's CPU
# (XLA CPU runs every kernel inside a loop with a fixed overhead; fewer, simpler kernels win).
_SOLVER = diffrax.Dopri5(scan_kind="lax")
# Lock-step sees the largest error over all lanes, which jumps from step to step; a PI
# controller (instead of diffrax's default integral-only one) follows it with far fewer
# rejected steps: on the standard sweep (256 lanes) 18310 steps with 30 rejected instead of
# 20077 with 2444. The vmap strategy keeps the default, so each lane is exactly `simulate`.
_LOCKSTEP_PID = dict(pcoeff=0.3, icoeff=0.3)


def _ode_parts(model: GearModel, params, V, psi0):
    i = model.index(model.angle)
    y0 = model.initial_state(params, V, psi0)
    eq = model.equilibrium(params, V)[i]
    return i, y0, eq


def _lane_vmap(model, params, V, runway, build, ts, psi0, rtol, atol, max_steps):
    """One lane, its own adaptive step; stops at its own divergence event."""
    i, y0, eq = _ode_parts(model, params, V, psi0)
    runway = build(runway)
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(model.vector_field),
        _SOLVER,
        t0=jnp.zeros((), jnp.float64),
        t1=ts[-1],
        dt0=None,
        y0=y0,
        args=(params, V, runway),
        saveat=diffrax.SaveAt(subs=[diffrax.SubSaveAt(ts=ts, fn=lambda t, y, a: y[i]),
                                    diffrax.SubSaveAt(t1=True, fn=lambda t, y, a: t)]),
        stepsize_controller=diffrax.PIDController(rtol=rtol, atol=atol),
        max_steps=max_steps,
        event=diffrax.Event(lambda t, y, args, **kw: model.out_of_bounds(y)),
        throw=False,
    )
    t_end = sol.ts[1][-1]
    x = jnp.where(ts <= t_end, sol.ys[0], jnp.nan)
    status = _status_code(sol.result, x)
    return x, eq, t_end, status, sol.stats["num_steps"], sol.stats["num_rejected_steps"]


def _chunk_vmap(model, params, params_axis, V, runway, runway_axis, build, ts, psi0, rtol, atol, max_steps):
    fn = jax.vmap(lambda p, v, rw: _lane_vmap(model, p, v, rw, build, ts, psi0, rtol, atol, max_steps),
                  in_axes=(params_axis, 0, runway_axis))
    return fn(params, V, runway)


def _lane_max_norm(err):
    """Error norm of the stacked system: the largest of the lanes' RMS norms.

    Each lane then meets its own tolerance exactly as in an independent solve. A
    lane whose error is not finite (it blew up within the step) is left out, so it
    cannot stall the batch; it is frozen and reported afterwards.
    """
    e = err[0]  # (n_states, lanes)
    lane = jnp.sqrt(jnp.mean(e**2, axis=0))
    return jnp.max(jnp.where(jnp.isfinite(lane), lane, 0.0))


def _chunk_lockstep(model, params, params_axis, V, runway, runway_axis, build, ts, psi0, rtol, atol, max_steps):
    parts = jax.vmap(lambda p, v: _ode_parts(model, p, v, psi0)[1:], in_axes=(params_axis, 0))
    y0, eq = parts(params, V)
    i = model.index(model.angle)

    def lane_field(t, y, p, v, rw):
        f = model.vector_field(t, y, (p, v, build(rw)))
        stop = model.out_of_bounds(y)
        return jnp.where(stop, 0.0, f), jnp.where(stop, 0.0, 1.0)

    # The stacked state is (n_states, lanes): each state component is one contiguous row
    # of lanes, so the vector field runs as a few wide elementwise kernels per stage.
    lanes_field = jax.vmap(lane_field, in_axes=(None, 1, params_axis, 0, runway_axis), out_axes=(1, 0))

    def field(t, state, args):
        p, v, rw = args
        return lanes_field(t, state[0], p, v, rw)

    clock0 = jnp.zeros(V.shape, jnp.float64)
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(field),
        _SOLVER,
        t0=jnp.zeros((), jnp.float64),
        t1=ts[-1],
        dt0=None,
        y0=(y0.T, clock0),
        args=(params, V, runway),
        saveat=diffrax.SaveAt(subs=[diffrax.SubSaveAt(ts=ts, fn=lambda t, s, a: s[0][i]),
                                    diffrax.SubSaveAt(t1=True)]),
        stepsize_controller=diffrax.PIDController(rtol=rtol, atol=atol, norm=_lane_max_norm, **_LOCKSTEP_PID),
        max_steps=max_steps,
        throw=False,
    )
    x = sol.ys[0].T  # (lanes, n_save)
    y_end, clock = (leaf[-1] for leaf in sol.ys[1])
    y_end = y_end.T
    code = diffrax_status(sol.result)
    finite = jnp.all(jnp.isfinite(y_end), axis=-1)
    stopped = jax.vmap(model.out_of_bounds)(y_end)
    status = jnp.where(stopped, Status.DIVERGED, code)
    status = jnp.where(~finite, Status.NONFINITE, status)
    # A frozen lane's samples after it stopped are not a trajectory: mark them missing.
    x = jnp.where(ts[None, :] <= clock[:, None], x, jnp.nan)
    status = jnp.where((status == Status.OK) & ~jnp.all(jnp.isfinite(x), axis=-1), Status.NONFINITE, status)
    status = status.astype(jnp.int32)
    n = V.shape[0]
    steps = jnp.broadcast_to(sol.stats["num_steps"], (n,))
    rejected = jnp.broadcast_to(sol.stats["num_rejected_steps"], (n,))
    return x, eq, clock, status, steps, rejected


def _block_solve(model, strategy, runway_mode, runway, params_axis, params, V, r_index, seed, ts, psi0, rtol, atol,
                 max_steps):
    """The solve of one block of lanes (lock-step: one shared step; vmap: independent lanes)."""
    lane_runway, axis, build = _lanes.lane_runway(runway_mode, runway, r_index, seed)
    fn = _chunk_lockstep if strategy == "lockstep" else _chunk_vmap
    return fn(model, params, params_axis, V, lane_runway, axis, build, ts, psi0, rtol, atol, max_steps)


def _chunk_solve(model, strategy, runway_mode, runway, params_axis, block, params, V, r_index, seed, ts, psi0, rtol,
                 atol, max_steps):
    """One compiled solve of lanes; returns per-lane amplitudes, status and step counts.

    For "vmap" the lanes are a chunk. For "lockstep" they are one block of `block` consecutive lanes
    per device, a batch (`jax.vmap`, sharded over the devices) of independent blocks, each with its
    own shared step: which lanes share a step depends on the lanes' global indices only, never on
    the chunk size or the number of devices.
    """
    if strategy == "lockstep":
        n = V.shape[0]

        def blocks(a):
            return a.reshape(n // block, block, *a.shape[1:])

        p_blocks = params if params_axis is None else jax.tree_util.tree_map(blocks, params)
        solve = jax.vmap(
            lambda p, v, r: _block_solve(model, strategy, runway_mode, runway, params_axis, p, v, r, seed, ts,
                                         psi0, rtol, atol, max_steps),
            in_axes=(params_axis, 0, 0))
        out = solve(p_blocks, blocks(V), blocks(r_index))
        x, eq, t_end, status, steps, rejected = (a.reshape(n, *a.shape[2:]) for a in out)
    else:
        x, eq, t_end, status, steps, rejected = _block_solve(model, strategy, runway_mode, runway, params_axis,
                                                             params, V, r_index, seed, ts, psi0, rtol, atol,
                                                             max_steps)
    amp = steady_amplitude(x, eq)
    smooth = smooth_amplitude(x, eq)
    failed = status != 0
    return dict(
        amplitude=jnp.where(failed, jnp.nan, amp),
        smooth_amplitude=jnp.where(failed, jnp.nan, smooth),
        status=status,
        t_end=t_end,
        num_steps=steps,
        num_rejected=rejected,
    )


_chunk_jit = eqx.filter_jit(_chunk_solve)


# ----- compiled programs ----------------------------------------------------------------------------
def _bucket(n: int, smallest: int) -> int:
    """The smallest power of two >= n and >= smallest."""
    return max(smallest, 1 << max(0, int(n) - 1).bit_length())


def _cache_key(statics, args, max_steps, devices):
    """Chunks of one shape and structure reuse one compiled executable (values are its inputs)."""
    model, strategy, mode, rw, p_axis, block = statics
    return ("chunk", type(model), structure(model), strategy, mode, type(rw), structure(rw), p_axis, block,
            structure(args[6:]), max_steps, tuple(d.id for d in devices))

