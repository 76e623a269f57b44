"""Running the fused lane solver over blocks of lanes on every device.

A sweep's lanes are cut into fixed blocks of `block` consecutive lanes. One compiled
program (`jax.shard_map` over a one-dimensional mesh of the devices) holds one block per
device and advances every device's block by one *segment*: at most `max_iters` iterations
of the fused Dopri5 loop (`shimmy_jax.simulation.sweep._fused`), each device in its own `lax.while_loop`
with no collective and no shared step. Between segments the host hands a device whose
block has finished the next block (the program resets that device's loop state from the
new lanes), so devices never wait for each other for longer than one segment, and a caller
can stop between segments. Segments are sized to about `SEGMENT_S` of wall time.

The result of a lane depends only on its block (its lanes and the block width), never on
the segments, the device that ran it or the number of devices: the same sweep gives the
same bits on one device or many, in any chunk size.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from ... import _interrupts
from .._solve import Status
from . import _fused

__all__ = ["FusedPlan", "run_fused", "put", "fetch"]

SEGMENT_S = 0.2
"""Target wall time of one segment, s: an interrupt is handled within about this long."""
FIELDS = ("amplitude", "smooth_amplitude", "status", "t_end", "num_steps", "num_rejected")
_IDLE = Status.SOLVER_ERROR  # status given to the lanes of a device without a block: done at once, never sampled


def put(x, sharding) -> jax.Array:
    """A global array with `sharding`, built from the full host array every process holds.

    (`make_array_from_callback` places each device's shard; unlike `device_put` it also works
    when the devices belong to several processes under `jax.distributed`.)
    """
    x = np.asarray(x)
    return jax.make_array_from_callback(x.shape, sharding, lambda index: x[index])


def fetch(tree):
    """The full outputs on the host: gathered from every process when there are several."""
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        return multihost_utils.process_allgather(tree, tiled=True)
    return jax.device_get(tree)


def _identity(x):
    return x


def lane_runway(mode, runway, r_index, seed):
    """Each lane's runway: (per-lane data, its vmap axis, a function building the runway from it)."""
    if mode == "random":  # the harmonic sum itself, realised per lane from its key
        keys = jax.vmap(lambda r: jax.random.fold_in(jax.random.key(seed), r))(r_index)
        return jax.vmap(runway.realise)(keys), 0, _identity
    if mode == "tabulated":  # all realisations' tables, shared; each lane reads its row
        return (runway, r_index), (None, 0), lambda data: data[0].select(data[1])
    return runway, None, _identity


WINDOW_CELLS = 2
"""Cells of a tabulated runway a fused block reads per step (`lane_window`): a lane's step is far
shorter than a cell, so most steps reach one cell or two (docs/performance.md)."""


def lane_window(model, mode, runway, r_index, params, params_axis, V, size: int | None = None):
    """The fused loop's `window` for lanes that read a tabulated runway (None for the other modes).

    For the step t0..tn of each lane: the `size` cells (default `WINDOW_CELLS`; 0: no window, every
    stage reads the table) of its realisation that the step reaches (the models read the runway at
    x = V t, `models._runway`) and the lanes' field on those cells.
    """
    size = WINDOW_CELLS if size is None else size
    if mode != "tabulated" or size < 1:
        return None
    cells = jax.vmap(lambda r, x0, x1: runway.select(r).window(x0, x1, size))

    def window(t0, tn):
        win, fits = cells(r_index, V * t0, V * tn)
        # The spacing shared, as the table's is (each coefficient of the cells is one row of lanes).
        win = eqx.tree_at(lambda w: w.dx, win, runway.dx)
        axes = eqx.tree_at(lambda w: w.dx, jax.tree_util.tree_map(lambda _: 0, win), None,
                           is_leaf=lambda x: x is None)
        near_vf = jax.vmap(lambda t, y, p, v, w: model.vector_field(t, y, (p, v, w)),
                           in_axes=(0, 1, params_axis, 0, axes), out_axes=1)
        return (lambda t, y: near_vf(t, y, params, V, win)), fits

    return window


class FusedPlan:
    """The compiled segment program for one sweep shape, and how to call it.

    Args:
        model: the gear model.
        mode: "random", "tabulated" or "fixed" (how lanes read the runway).
        runway: the runway data (replicated on every device).
        params_axis: None for one parameter set shared by all lanes, 0 for one per lane.
        block: lanes per block (per device and segment).
        devices: the devices, one block each.
    """

    def __init__(self, model, mode, runway, params_axis, block, devices):
        self.model, self.mode, self.runway, self.params_axis = model, mode, runway, params_axis
        self.block, self.devices, self.n_dev = block, list(devices), len(devices)
        self._starts = None
        self.mesh = Mesh(np.asarray(self.devices), ("lanes",))
        self.lanes = NamedSharding(self.mesh, PartitionSpec("lanes"))
        self.rows = NamedSharding(self.mesh, PartitionSpec(None, "lanes"))
        self.replicated = NamedSharding(self.mesh, PartitionSpec())

    # ----- the per-device program -----------------------------------------------------------------
    def _device_fn(self, carry, runway, params, V, r_index, y0, eq, active, reset, seed, ts, n_samples, t1, t1f,
                   rtol, atol, max_steps, max_iters):
        model, i = self.model, self.model.index(self.model.angle)
        lane_rw, rw_axis, build = lane_runway(self.mode, runway, r_index, seed)
        vf = jax.vmap(lambda t, y, p, v, w: model.vector_field(t, y, (p, v, build(w))),
                      in_axes=(0, 1, self.params_axis, 0, rw_axis), out_axes=1)

        def field(t, y):
            return vf(t, y, params, V, lane_rw)

        oob = jax.vmap(model.out_of_bounds, in_axes=1)
        fresh = _fused.init(field, oob, y0.T, t1)
        fresh = fresh._replace(status=jnp.where(active, fresh.status, _IDLE))
        carry = jax.tree_util.tree_map(lambda old, new: jnp.where(reset[0], new, old), carry, fresh)
        window = lane_window(model, self.mode, runway, r_index, params, self.params_axis, V)
        carry = _fused.segment(field, oob, carry, t1, t1f, ts, n_samples, eq, i, rtol, atol, max_steps, max_iters,
                               window)
        return carry, _fused.finish(carry, n_samples), (~jnp.any(_fused.busy(carry, ts, n_samples)))[None]

    def _specs(self, carry_shapes, runway, params):
        lane = PartitionSpec("lanes")
        rep = PartitionSpec()
        carry_spec = jax.tree_util.tree_map(lambda s: PartitionSpec(*([None] * (len(s.shape) - 1)), "lanes"),
                                            carry_shapes)
        p_spec = jax.tree_util.tree_map(lambda _: rep if self.params_axis is None else lane, params)
        rw_spec = jax.tree_util.tree_map(lambda _: rep, runway)
        ins = (carry_spec, rw_spec, p_spec, lane, lane, lane, lane, lane, lane) + (rep,) * 9
        outs = (carry_spec, {f: lane for f in FIELDS}, lane)
        return ins, outs

    def starts(self, params, V, psi0):
        """Each lane's initial state (lanes, n_states) and the angle's equilibrium (lanes,), on the host.

        `psi0` holds each lane's initial displacement of the angle, rad, shape (lanes,).

        Solved outside the segment program (equilibria may need a nonlinear solve, e.g. `thota7`'s
        strut bending), once per block.
        """
        if self._starts is None:
            model, i = self.model, self.model.index(self.model.angle)
            self._starts = jax.jit(jax.vmap(
                lambda p, v, psi0: (model.initial_state(p, v, psi0), model.equilibrium(p, v)[i]),
                in_axes=(self.params_axis, 0, 0)))
        y0, eq = self._starts(params, V, psi0)
        return np.asarray(y0), np.asarray(eq)

    def carry_shapes(self, params_block, V_block, y0_block, scalars):
        """Shapes of one device's loop state (for a block), from tracing `_fused.init`."""
        def one(params, V, r_index, y0, seed, t1):
            model = self.model
            lane_rw, rw_axis, build = lane_runway(self.mode, self.runway, r_index, seed)
            vf = jax.vmap(lambda t, y, p, v, w: model.vector_field(t, y, (p, v, build(w))),
                          in_axes=(0, 1, self.params_axis, 0, rw_axis), out_axes=1)
            return _fused.init(lambda t, y: vf(t, y, params, V, lane_rw), jax.vmap(model.out_of_bounds, in_axes=1),
                               y0.T, t1)

        r = jnp.zeros(V_block.shape, jnp.uint32)
        return jax.eval_shape(one, params_block, V_block, r, y0_block, scalars[0], scalars[3])

    def compile(self, carry, params, inputs, scalars):
        """AOT-compiles the segment program for these global arguments; returns (executable, seconds)."""
        ins, outs = self._specs(carry, self.runway, params)
        fn = jax.jit(jax.shard_map(self._device_fn, mesh=self.mesh, in_specs=ins, out_specs=outs, check_vma=False),
                     donate_argnums=(0,))
        t0 = time.perf_counter()
        compiled = fn.lower(carry, self.runway, params, *inputs, *scalars).compile()
        return compiled, time.perf_counter() - t0


def run_fused(plan: FusedPlan, compiled_for: Callable, lane_inputs: Callable, todo_blocks: list[int], scalars: tuple,
              on_block: Callable) -> float:
    """Solves `todo_blocks` (block indices, in order) on the plan's devices, one block per device at a time.

    Args:
        plan: the `FusedPlan`.
        compiled_for: (carry, params, inputs, scalars) -> (executable, compile seconds), cached by the caller.
        lane_inputs: block index -> host arrays (params, V, r_index, psi0) of its `block` lanes (a last,
            partial block padded by the caller); psi0 is each lane's initial displacement of the angle, rad.
        todo_blocks: the blocks to solve.
        scalars: host scalars (seed, padded ts, number of samples, t1, t1 floor, rtol, atol, max_steps).
        on_block: called as on_block(block index, {field: host array of `block` lanes}) as each finishes.
        An interrupt (KeyboardInterrupt) arrives between segments: blocks reported so far stay reported.

    Returns:
        The compile time, s (0 when the executable came from the cache).
    """
    B, n_dev = plan.block, plan.n_dev
    queue = list(todo_blocks)
    if not queue:
        return 0.0
    slot: list[int | None] = [None] * n_dev
    host = None  # per-device host inputs, concatenated over devices
    reset = np.ones(n_dev, bool)

    def load(d: int, b: int | None):
        nonlocal host
        slot[d] = b
        reset[d] = True
        params, V, r, psi0 = lane_inputs(queue_first if b is None else b)
        y0, eq = plan.starts(params if plan.params_axis == 0 else jax.tree_util.tree_map(lambda a: a[0], params),
                             V, psi0)
        active = np.full(B, b is not None)
        parts = (params, V, r, y0, eq, active)
        if host is None:
            host = [jax.tree_util.tree_map(lambda a: np.concatenate([a] * n_dev), x) for x in parts]
        for j, x in enumerate(parts):
            if j == 0 and plan.params_axis is None:
                continue  # one shared parameter set

            def place(whole, piece):
                whole[d * B:(d + 1) * B] = piece
                return whole

            host[j] = jax.tree_util.tree_map(place, host[j], x)

    queue_first = queue[0]
    for d in range(n_dev):
        load(d, queue.pop(0) if queue else None)

    def global_inputs():
        params = host[0]
        if plan.params_axis is None:
            params = jax.tree_util.tree_map(lambda a: put(a[0], plan.replicated), params)
        else:
            params = jax.tree_util.tree_map(lambda a: put(a, plan.lanes), params)
        return params, tuple(put(x, plan.lanes) for x in host[1:])

    params_g, inputs_g = global_inputs()
    params_block = jax.tree_util.tree_map(lambda a: a[0] if plan.params_axis is None else a[:B], host[0])
    shapes = plan.carry_shapes(params_block, host[1][:B], host[3][:B], scalars)
    carry = jax.tree_util.tree_map(
        lambda s: put(np.zeros(s.shape[:-1] + (s.shape[-1] * n_dev,), s.dtype),
                      plan.rows if len(s.shape) == 2 else plan.lanes), shapes)
    rep = tuple(put(np.asarray(x), plan.replicated) for x in scalars)
    iters = 256
    compiled, compile_s = compiled_for(carry, params_g, (*inputs_g, put(reset, plan.lanes)),
                                       (*rep, np.int32(iters)))
    while any(s is not None for s in slot):
        _interrupts.check()  # between segments: a command run on a helper thread stops here (`run_command`)
        t0 = time.perf_counter()
        carry, res, done = compiled(carry, plan.runway, params_g, *inputs_g, put(reset, plan.lanes), *rep,
                                    np.int32(iters))
        done = np.asarray(fetch(done))
        elapsed = time.perf_counter() - t0
        # Size the next segment to about SEGMENT_S (a segment that ended early says nothing of the rate).
        if not done.any() or elapsed > SEGMENT_S:
            iters = int(np.clip(iters * SEGMENT_S / max(elapsed, 1e-4), 16, 1 << 22))
        reset[:] = False
        finished = [d for d in range(n_dev) if slot[d] is not None and done[d]]
        if finished:
            res = {f: np.asarray(a) for f, a in fetch(res).items()}
            for d in finished:
                on_block(slot[d], {f: res[f][d * B:(d + 1) * B] for f in FIELDS})
                load(d, queue.pop(0) if queue else None)
            params_g, inputs_g = global_inputs()
    return compile_s
