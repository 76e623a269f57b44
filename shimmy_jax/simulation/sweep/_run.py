"""Running a sweep's chunks on the devices: lane tables, the runway they read, and the solves.

A sweep's lanes (`_args.LaneLayout`) are laid out row-major over speed, realisation,
disturbance and parameter set. A random runway is tabulated once for every realisation and
replicated to the devices. The chunks still to do are then solved by the fused strategy
(`shimmy_jax.simulation.sweep._lanes.run_fused`) or by one compiled lock-step or vmap chunk solve
(`_chunks`) reused for every chunk; each finished chunk is handed to a callback.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from ... import _interrupts
from ..._jit import cached, structure
from . import _fused, _lanes
from ._args import LaneLayout, SweepArgs
from ._chunks import _bucket, _cache_key, _chunk_jit
from ._lanes import fetch as _fetch
from ._lanes import put as _put

_FIELDS = _lanes.FIELDS


class LaneTables(NamedTuple):
    """Lane l is (speed i_v, realisation i_r, disturbance i_d, parameter set i_p); `flat_params` per set."""

    i_v: np.ndarray
    i_r: np.ndarray
    i_d: np.ndarray
    i_p: np.ndarray
    flat_params: object  # the parameter sets, every field flat of shape (n_p,)


def lane_tables(layout: LaneLayout, params) -> LaneTables:
    """The lane tables, row-major (with one psi0, i_d = 0: the same lanes in the same order as a sweep
    without the axis)."""
    i_v, i_r, i_d, i_p = (a.ravel() for a in np.unravel_index(np.arange(layout.n_lanes), layout.shape))
    flat_params = jax.tree_util.tree_map(
        lambda a: np.broadcast_to(np.asarray(a, np.float64), layout.batch_shape).reshape(-1), params)
    return LaneTables(i_v, i_r, i_d, i_p, flat_params)


def shardings(devices) -> tuple[NamedSharding, NamedSharding]:
    """The lane axis sharded over a one-dimensional mesh of `devices`, and the replicated placement."""
    mesh = Mesh(np.asarray(devices), ("lanes",))
    return NamedSharding(mesh, PartitionSpec("lanes")), NamedSharding(mesh, PartitionSpec())


def place_runway(args: SweepArgs, replicated) -> tuple[str, object]:
    """The runway mode the lanes read ("tabulated", "random" or "fixed") and the runway on the devices."""
    runway = args.runway
    if args.random_runway and args.runway_dx is not None:
        keys = jax.vmap(lambda r: jax.random.fold_in(jax.random.key(args.seed), r))(
            jnp.arange(args.realisations, dtype=jnp.uint32))
        # Nodes to cover the longest run, rounded up to a power of two: sweeps of similar lengths share
        # one compiled program (the extra nodes are exact values of the same profile, never read).
        dx = args.runway_dx
        nodes = _bucket(math.ceil((float(args.speeds.max()) * args.t_final + 2 * dx) / dx) + 2, 1024)
        table = runway.tabulate(keys, (nodes - 2.5) * dx, dx)
        return "tabulated", jax.tree_util.tree_map(lambda a: _put(np.asarray(a), replicated), table)
    if args.random_runway:
        return "random", runway
    return "fixed", jax.tree_util.tree_map(lambda a: _put(np.asarray(a), replicated), runway)


def solve_chunks(args: SweepArgs, layout: LaneLayout, lanes: LaneTables, mode: str, rw, placement: tuple,
                 todo: list[int], finish_chunk: Callable) -> float:
    """Solves the chunks `todo` with the sweep's strategy; `finish_chunk(k, data)` gets each. Returns compile s."""
    if args.strategy == "fused":
        return _sweep_fused(args.model, mode, rw, layout.n_p, lanes.flat_params, layout.block, layout.devices,
                            args.speeds, lanes.i_v, lanes.i_r, lanes.i_p, layout.n_lanes, layout.chunk_size, todo,
                            (args.seed, args.ts, args.psi0_lanes[lanes.i_d], args.rtol, args.atol, args.max_steps),
                            finish_chunk)
    return _solve_compiled(args, layout, lanes, mode, rw, placement, todo, finish_chunk)


# ----- lock-step and vmap -----------------------------------------------------------------------------
def _solve_compiled(args: SweepArgs, layout: LaneLayout, lanes: LaneTables, mode: str, rw, placement: tuple,
                    todo: list[int], finish_chunk: Callable) -> float:
    """Solves the chunks `todo` with one compiled lock-step or vmap chunk solve. Returns compile s."""
    chunk_size, n_lanes, max_steps = layout.chunk_size, layout.n_lanes, args.max_steps
    width, lane_inputs = _lane_inputs(args, layout, lanes, placement)
    replicated = placement[1]
    statics = (args.model, args.strategy, mode, rw, None if layout.n_p == 1 else 0, layout.block)
    scalars = tuple(_put(np.asarray(x, dt), replicated) for x, dt in
                    ((args.seed, jnp.uint32), (args.ts, jnp.float64), (args.psi0, jnp.float64),
                     (args.rtol, jnp.float64), (args.atol, jnp.float64)))
    compile_s = 0.0
    if todo:
        args0 = (*statics, *lane_inputs(todo[0] * chunk_size), *scalars)
        key = _cache_key(statics, args0, max_steps, layout.devices)
        compiled, compile_s = cached(key, lambda: _chunk_jit.lower(*args0, max_steps).compile())
    for k in todo:
        n_real = min(chunk_size, n_lanes - k * chunk_size)
        parts = []
        for start in range(k * chunk_size, k * chunk_size + n_real, width):
            out = _fetch(_interrupts.call(compiled, *statics, *lane_inputs(start), *scalars, max_steps))
            parts.append({f: np.asarray(out[f]) for f in _FIELDS})
        finish_chunk(k, {f: np.concatenate([q[f] for q in parts])[:n_real] for f in _FIELDS})
    return compile_s


def _lane_inputs(args: SweepArgs, layout: LaneLayout, lanes: LaneTables, placement: tuple):
    """The lanes one compiled solve takes (`width`), and `lane_inputs(start)`: their inputs on the devices."""
    lane_sharding, replicated = placement
    n_lanes, block, n_p = layout.n_lanes, layout.block, layout.n_p
    # One compiled solve takes `width` lanes: a whole chunk for "vmap"; for "lockstep" one block per
    # device, so that a chunk of several blocks runs the very same executable on the very same
    # inputs once per block (a batch of blocks in one solve compiles to different code, whose last
    # bits and speed depend on the batch). Padding: a last, partial block is filled with copies of
    # its own first lane, and lanes past the last block with the solve's first lane, so that no
    # block's lanes depend on the chunk size.
    width = block * len(layout.devices) if args.strategy == "lockstep" else layout.chunk_size
    last_block, n_blocked = (n_lanes // block) * block, -(-n_lanes // block) * block

    def lane_inputs(start):
        sel = np.arange(start, start + width)
        sel = np.where(sel < n_lanes, sel, np.where(sel < n_blocked, last_block, sel[0]))
        if n_p == 1:  # one parameter set: pass it once, not per lane (its trigonometry is then shared)
            p = jax.tree_util.tree_map(lambda a: _put(a[0], replicated), lanes.flat_params)
        else:
            p = jax.tree_util.tree_map(lambda a: _put(a[lanes.i_p[sel]], lane_sharding), lanes.flat_params)
        V = _put(args.speeds[lanes.i_v[sel]], lane_sharding)
        r = _put(lanes.i_r[sel].astype(np.uint32), lane_sharding)
        return p, V, r

    return width, lane_inputs


# ----- fused ------------------------------------------------------------------------------------------
def _sweep_fused(model, mode, rw, n_p, flat_params, block, devices, speeds, i_v, i_r, i_p, n_lanes, chunk_size,
                 todo, scalars, finish_chunk) -> float:
    """Solves the chunks `todo` with the fused strategy; `finish_chunk(k, data)` gets each chunk. Returns compile s."""
    seed, ts, psi0_of_lane, rtol, atol, max_steps = scalars
    plan = _lanes.FusedPlan(model, mode, rw, None if n_p == 1 else 0, block, devices)
    per_chunk = chunk_size // block
    n_blocks = -(-n_lanes // block)
    blocks = [b for k in todo for b in range(k * per_chunk, min((k + 1) * per_chunk, n_blocks))]
    pending: dict[int, dict] = {}

    def lane_inputs(b):
        sel = np.arange(b * block, (b + 1) * block)
        sel = np.where(sel < n_lanes, sel, b * block)  # a last, partial block: copies of its own first lane
        p = jax.tree_util.tree_map(lambda a: a[i_p[sel]], flat_params)
        return p, speeds[i_v[sel]], i_r[sel].astype(np.uint32), psi0_of_lane[sel]

    def on_block(b, data):
        pending[b] = data
        k = b // per_chunk
        members = range(k * per_chunk, min((k + 1) * per_chunk, n_blocks))
        if all(m in pending for m in members):
            n_real = min(chunk_size, n_lanes - k * chunk_size)
            parts = [pending.pop(m) for m in members]
            finish_chunk(k, {f: np.concatenate([q[f] for q in parts])[:n_real] for f in _FIELDS})

    def compiled_for(carry, params, inputs, extra):
        key = ("fused", type(model), structure(model), mode, type(rw), structure(rw), plan.params_axis, block,
               structure((carry, params, inputs, extra)), tuple(d.id for d in devices), _lanes.WINDOW_CELLS)
        return cached(key, lambda: plan.compile(carry, params, inputs, extra)[0])

    # The window's samples padded to a power of two: one compiled program serves windows of similar length.
    padded = np.full(_bucket(ts.size, 16), np.inf)
    padded[:ts.size] = ts
    host_scalars = (np.uint32(seed), padded, np.int32(ts.size), np.float64(ts[-1]),
                    np.float64(_fused.t1_floor(ts[-1])), np.float64(rtol), np.float64(atol), np.int32(max_steps))
    return _lanes.run_fused(plan, compiled_for, lane_inputs, blocks, host_scalars, on_block)
