"""A sweep's arguments checked before any work, and the layout of its lanes in blocks and chunks.

Every bad argument of `sweep` is refused here, named, with its accepted range, before a chunk store
is touched or a chunk is solved. The checked arguments (`SweepArgs`) then fix the lanes, their blocks
and their chunks (`LaneLayout`), which depend on the strategy, the backend and the devices.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import numpy as np

from ..._checks import check_arg, check_int, check_psi0, check_tolerances
from ..._errors import ArgumentError
from ...models import GearModel
from ...models._convention import model_and_params
from ...models._params import Parameters
from ...models._runway import FlatRunway, MeasuredRunway, RoughRunway, Runway
from .._memory import memory_limit_bytes
from .._metrics import window_grid

__all__ = ["STRATEGIES", "DEFAULT_STRATEGY", "DEFAULT_CHUNK"]

STRATEGIES = ("fused", "lockstep", "vmap")
DEFAULT_STRATEGY = "fused"
"""The fastest strategy on the benchmark's standard sweep (see docs/performance.md)."""

DEFAULT_CHUNK = {"cpu": 256}
"""Largest default block and chunk (lanes) per backend; 8192 elsewhere. On this project's 2-core CPU
the lock-step standard sweep ran in 9.1 s in blocks of 250 lanes against 10.6 s in one block of 1000
(docs/performance.md): lanes of nearby speeds share a block, and a lock-step block then takes fewer
steps; a fused block runs until its slowest lane; on a GPU wide blocks fill the device."""
FUSED_BLOCK = {"cpu": 128}
"""Default fused block (lanes) per backend; the largest default chunk elsewhere. On this project's 2-core
CPU blocks of 128 and 250 lanes ran the standard sweep in the same time and 512 or more in twice it
(docs/performance.md, the ablation of the fused loop); a small sweep's padded lanes cost less than
a compilation per size."""
_MAX_STEPS = 2**31 - 1  # steps are counted in int32


class SweepArgs(NamedTuple):
    """A sweep's arguments, checked and normalised (see `sweep` for their meaning)."""

    model: GearModel  # specialised to `params`
    params: Parameters
    speeds: np.ndarray  # m/s, float64, (n_speeds,)
    runway: Runway | RoughRunway
    realisations: int
    seed: int
    ts: np.ndarray  # the window's sample times, s
    t_final: float  # the last sample time, s
    window: float
    psi0_lanes: np.ndarray  # the disturbances, rad, (n_disturbances,)
    several: bool  # psi0 was given as a 1-D array (a disturbance axis)
    psi0: float  # the first disturbance, rad
    runway_dx: float | None
    rtol: float
    atol: float
    max_steps: int
    strategy: str

    @property
    def random_runway(self) -> bool:
        return isinstance(self.runway, RoughRunway)


class LaneLayout(NamedTuple):
    """How a sweep's lanes are cut into blocks and chunks, and the devices they run on."""

    devices: list
    batch_shape: tuple
    n_p: int  # parameter sets
    shape: tuple  # (n_speeds, realisations, n_disturbances, n_p)
    n_lanes: int
    block: int  # lanes of one lock-step or fused block (1 for vmap)
    chunk_size: int
    n_chunks: int



def check_sweep_args(params, speeds, runway, realisations, model, seed, t_final, window, dt_sample, psi0, rtol, atol,
                     max_steps, strategy, keep, runway_dx) -> SweepArgs:
    """Checks `sweep`'s arguments in order, each refused with its name and accepted range."""
    model, params = _checked_model(model, params)
    speeds_arr = np.atleast_1d(model.check_speed(speeds, "speeds")).astype(np.float64)
    if speeds_arr.ndim != 1:
        raise ArgumentError("speeds", f"shape {speeds_arr.shape}", "a 1-D array of speeds (m/s)")
    runway, realisations, seed = _checked_runway(runway, realisations, seed)
    ts = window_grid(t_final, window, dt_sample)
    t_final = float(ts[-1])
    _check_coverage(runway, speeds_arr, t_final)
    psi0_lanes, several = _checked_psi0(psi0, strategy, keep)
    if runway_dx is not None:
        runway_dx = float(check_arg("runway_dx", runway_dx, "positive", "m"))
    check_tolerances(rtol, atol)
    if strategy not in STRATEGIES:
        raise ArgumentError("strategy", strategy, " or ".join(f"'{s}'" for s in STRATEGIES))
    max_steps = _checked_max_steps(max_steps, t_final, rtol)
    return SweepArgs(model, params, speeds_arr, runway, realisations, seed, ts, t_final, window, psi0_lanes, several,
                     float(psi0_lanes[0]), runway_dx, rtol, atol, max_steps, strategy)


def _checked_model(model, params) -> tuple[GearModel, Parameters]:
    """The model (default NLG5) specialised to its validated parameter set (default: its defaults)."""
    model, params = model_and_params(model, params)
    params.validate()
    model = model.specialise(params)  # terms that vanish for these parameters are not traced
    return model, params


def _checked_runway(runway, realisations, seed) -> tuple[Runway | RoughRunway, int, int]:
    """The runway (default flat), its number of realisations and the seed of a random one."""
    runway = FlatRunway() if runway is None else runway
    if not isinstance(runway, (Runway, RoughRunway)):
        raise ArgumentError("runway", type(runway).__name__, "a Runway (FlatRunway, MeasuredRunway) or a RoughRunway")
    realisations = check_int("realisations", realisations, 1)
    if not isinstance(runway, RoughRunway) and realisations != 1:
        raise ArgumentError("realisations", realisations,
                            "1 for a deterministic runway (flat or measured); several need a RoughRunway")
    seed = check_int("seed", seed, 0, 2**32 - 1, "an integer with 0 <= seed < 2**32")
    return runway, realisations, seed


def _check_coverage(runway, speeds: np.ndarray, t_final: float) -> None:
    """A measured profile must cover the longest run (max speed x t_final)."""
    if isinstance(runway, MeasuredRunway):
        travel = float(speeds.max()) * t_final
        if runway.start > 0.0 or travel > runway.length:
            raise ArgumentError("runway", f"a profile over {runway.start:g}..{runway.length:g} m",
                                f"a profile covering 0..{travel:g} m (max speed x t_final)")


def _checked_psi0(psi0, strategy: str, keep) -> tuple[np.ndarray, bool]:
    """The disturbances as a 1-D float64 array, and whether several were given (a disturbance axis)."""
    psi0_values = check_psi0(psi0)
    if psi0_values.ndim > 1:
        raise ArgumentError("psi0", f"shape {psi0_values.shape}", "one value or a 1-D array of values (rad)")
    several = psi0_values.ndim == 1
    if several and strategy != "fused":
        raise ArgumentError("psi0", psi0_values.tolist(), f"a single value with strategy '{strategy}' "
                            "(several disturbances need the fused strategy)")
    if several and keep:
        raise ArgumentError("keep", keep, "None with several psi0 (trajectories are kept for a single psi0)")
    return np.atleast_1d(psi0_values).astype(np.float64), several


def _checked_max_steps(max_steps, t_final: float, rtol) -> int:
    """The solver step limit per lane, by default estimated from t_final and rtol; at most int32."""
    if max_steps is None:
        # A lane of the standard case needs about 5000 steps per simulated second at rtol 1e-6; a
        # lock-step chunk of fast lanes on the rough runway about 10000. The limit costs no memory.
        max_steps = int(max(4096, math.ceil(25_000 * t_final * max(1.0, (1e-6 / float(rtol)) ** 0.2))))
        if max_steps > _MAX_STEPS:
            raise ArgumentError("t_final", t_final, f"a run of at most {_MAX_STEPS / 25_000:.4g} s at rtol {rtol:g}",
                                f"estimated up to {max_steps:.3g} solver steps per run (25000 per simulated "
                                f"second), more than one run can count ({_MAX_STEPS})")
    max_steps = check_int("max_steps", max_steps, 1, _MAX_STEPS, f"an integer 1 <= max_steps <= {_MAX_STEPS}")
    return max_steps


# ----- lanes, blocks and chunks -----------------------------------------------------------------------
def lane_layout(args: SweepArgs, devices, chunk_size, lockstep_block, block) -> LaneLayout:
    """The lanes (speed x realisation x disturbance x parameter set), their blocks and chunks on `devices`."""
    strategy = args.strategy
    devices = list(jax.devices() if devices is None else devices)
    n_dev = len(devices)
    batch_shape = args.params.batch_shape
    n_p = int(np.prod(batch_shape)) if batch_shape else 1
    shape = (args.speeds.size, args.realisations, args.psi0_lanes.size, n_p)
    n_lanes = int(np.prod(shape))
    most = DEFAULT_CHUNK.get(jax.default_backend(), 8192)
    equal = -(-n_lanes // -(-n_lanes // most))  # at most `most` lanes in equal parts: little padding
    block = _block_size(strategy, lockstep_block, block, n_lanes, most, equal)
    if chunk_size is None:
        chunk_size = block * n_dev if strategy != "vmap" else equal
    chunk_size = check_int("chunk_size", chunk_size, 1)
    # Lock-step: every device holds whole blocks; vmap: every device as many lanes (a sharded axis divides evenly).
    unit = block * n_dev if strategy in ("lockstep", "vmap") else block
    chunk_size = -(-min(chunk_size, -(-n_lanes // block) * block) // unit) * unit
    n_chunks = -(-n_lanes // chunk_size)
    return LaneLayout(devices, batch_shape, n_p, shape, n_lanes, block, chunk_size, n_chunks)


def _block_size(strategy: str, lockstep_block, block, n_lanes: int, most: int, equal: int) -> int:
    """Lanes per block: a lock-step block (one shared step), a fused block (one loop), or 1 for vmap."""
    # Lock-step lanes share a step within fixed blocks that do not depend on the chunking or the
    # devices; a chunk is a whole number of blocks per device, solved one block per device at a time.
    if lockstep_block is not None and strategy != "lockstep":
        raise ArgumentError("lockstep_block", lockstep_block,
                            f"None with strategy '{strategy}' (its lanes share no step)")
    if block is not None and strategy != "fused":
        raise ArgumentError("block", block, f"None with strategy '{strategy}' (the fused strategy's block)")
    if strategy == "lockstep":
        block = equal if lockstep_block is None else check_int("lockstep_block", lockstep_block, 1)
        block = min(block, n_lanes)
    elif strategy == "fused":
        # Default: one width per backend, whatever the sweep's size, so that every sweep of a model and
        # runway shares one compiled program (in a process, and in the persistent cache across runs).
        block = FUSED_BLOCK.get(jax.default_backend(), most) if block is None else check_int("block", block, 1)
    else:
        block = 1
    return block


# ----- kept trajectories ------------------------------------------------------------------------------
def check_keep(keep, args: SweepArgs, batch_shape: tuple) -> list[tuple[int, ...]]:
    """The `keep` index tuples, refused before any work if malformed, out of range or too large to hold."""
    _check_keep_size(keep, args.t_final, args.model)
    return _keep_indices(keep, args.speeds.size, args.realisations, batch_shape)


def _check_keep_size(keep, t_final: float, model) -> None:
    """Refuses, before any work, full trajectories that would not fit in half the machine's memory."""
    try:
        n_keep = len(keep)
    except TypeError:
        raise ArgumentError("keep", keep, "a list of (speed index, realisation index) pairs") from None
    n_grid = int(round(t_final / 1e-3)) + 1
    need = n_keep * n_grid * model.n_states * 8
    limit = memory_limit_bytes()
    if need > limit:
        raise ArgumentError("keep", f"{n_keep} trajectories", f"at most {limit / 2**30:.1f} GiB of trajectories "
                            "(half this machine's memory)",
                            f"estimated {need / 2**30:.1f} GiB ({n_keep} x {n_grid} samples x {model.n_states} states)")


def _keep_indices(keep, n_speeds: int, realisations: int, batch_shape: tuple) -> list[tuple[int, ...]]:
    """The `keep` index tuples, checked before any work: (speed, realisation[, param0, ...])."""
    accepted = ("(speed index, realisation index) pairs"
                + (f", or (speed, realisation, {', '.join(f'param{j}' for j in range(len(batch_shape)))}) index "
                   f"tuples for the parameter batch of shape {batch_shape}" if batch_shape else ""))
    out = []
    for item in keep:
        try:
            index = tuple(item)
        except TypeError:
            raise ArgumentError("keep", item, accepted) from None
        if len(index) not in (2, 2 + len(batch_shape)) or not all(
                isinstance(j, (int, np.integer)) and not isinstance(j, bool) for j in index):
            raise ArgumentError("keep", item, accepted)
        index = tuple(int(j) for j in index)
        bounds = (n_speeds, realisations, *batch_shape)
        if not all(0 <= i < n for i, n in zip(index, bounds)):
            raise ArgumentError("keep", item, f"indices 0 <= speed < {n_speeds}, 0 <= realisation < {realisations}"
                                + "".join(f", 0 <= param{j} < {n}" for j, n in enumerate(batch_shape)))
        out.append(index)
    return out
