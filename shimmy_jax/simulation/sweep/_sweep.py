"""Batched sweeps: speeds x runway realisations x parameter sets in one jitted solve.

`sweep` flattens the product of speeds, runway realisations and parameter sets
into *lanes*, cuts the lanes into chunks of one fixed size (the last one padded),
compiles the solve once and runs every chunk through the same executable.
Each lane saves only its shimmy angle on a fixed grid inside the final window,
so memory is (lanes x window samples) and never grows with the number of solver
steps. The amplitude is taken relative to `model.equilibrium(params, V)` on
`model.angle`.

Three batching strategies:

* ``"fused"`` (the default): every lane its own Dopri5 solve with its own step size, the
  lanes of a fixed block advanced together by one fused `lax.while_loop`
  (`shimmy_jax.simulation.sweep._fused`), with the amplitude measures accumulated inside the loop; blocks are
  handed to the devices independently (`shimmy_jax.simulation.sweep._lanes`). It is Diffrax's Dopri5 and
  PID controller step for step, without Diffrax's generic loop, and much faster on CPU.
* ``"lockstep"``: lanes are grouped in fixed blocks of consecutive lanes; a block is
  one ODE state of shape (n_states, lanes), with one shared step size controlled by
  its worst lane (error norm: the maximum over lanes of each lane's RMS error). Lanes
  that leave their bounds are frozen (their vector field is set to zero) and reported
  as diverged; a clock state per lane records where they stopped. The blocks do not
  depend on the chunk size or the devices, and neither do the results.
* ``"vmap"``: `jax.vmap` of independent adaptive solves; each lane has its own
  step size and stops on its own divergence event.

Lanes are spread over all JAX devices with `jax.sharding` (the chunk axis is
sharded over a one-dimensional mesh). Each finished chunk can be written to an
output directory, so an interrupted sweep resumes where it stopped.

`sweep` runs in phases, each in its own module: the arguments are checked and the lanes laid out in
blocks and chunks (`_args`), the chunk store is opened and resumed (`_store`), the chunks still
to do are solved (`_run`, with the lock-step and vmap solves in `_chunks`), and the
finished chunks are joined into a `SweepResult` (`_result`, here; the class is in `sweep/_result`).
"""

from __future__ import annotations

import hashlib
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from ..._errors import Terminated
from ...models import GearModel
from ...models._params import Parameters
from ...models._runway import RoughRunway, Runway
from .._settings import RunSettings, resolve_settings
from .._solve import STATUS_NAMES
from . import _args, _run, _store
from ._args import DEFAULT_STRATEGY, STRATEGIES, LaneLayout, SweepArgs
from ._lanes import FIELDS as _FIELDS
from ._result import SweepResult

__all__ = ["SweepResult", "sweep", "STRATEGIES", "DEFAULT_STRATEGY"]

FORMAT_VERSION = 3


SWEEP_DEFAULTS = {"t_final": 3.0, "window": 1.0, "dt_sample": 5e-4, "psi0": 1e-3, "rtol": 1e-6, "atol": 1e-9,
                  "max_steps": None}
"""The defaults of `sweep`'s run settings (max_steps None: from t_final and rtol)."""


def sweep(
    params: Parameters | None,
    speeds,
    runway: Runway | RoughRunway | None = None,
    realisations: int = 1,
    *,
    model: GearModel | None = None,
    seed: int = 0,
    t_final: float | None = None,
    window: float | None = None,
    dt_sample: float | None = None,
    psi0: float | None = None,
    rtol: float | None = None,
    atol: float | None = None,
    max_steps: int | None = None,
    settings: RunSettings | None = None,
    strategy: str = DEFAULT_STRATEGY,
    chunk_size: int | None = None,
    lockstep_block: int | None = None,
    block: int | None = None,
    out_dir: str | Path | None = None,
    overwrite: bool = False,
    progress: bool = True,
    keep=None,
    devices=None,
    runway_dx: float | None = 0.02,
) -> SweepResult:
    """Runs the product of speeds x runway realisations x parameter sets.

    Args:
        params: parameter set of `model` (default: its defaults); any field may carry a
            batch (all fields broadcast to one `batch_shape`, the trailing result axes).
        speeds: forward speeds, m/s, 1-D (>= 0).
        runway: a `Runway` (flat, measured: the same profile for every lane) or a
            `RoughRunway` (a random runway: realisation r uses the PRNG key
            `fold_in(key(seed), r)`, so a realisation does not depend on chunking).
            Default: flat.
        realisations: number of runway realisations (1 for a deterministic runway).
        model: the gear model (default: `NLG5()`).
        seed: PRNG seed of the random runway (integer >= 0).
        t_final: length of each run, s (default 3 s).
        window: final window over which amplitudes are taken, s (0 < window <= t_final; default 1 s).
        dt_sample: spacing of the angle samples inside the window, s (memory per lane is
            window / dt_sample numbers; default 0.5 ms).
        psi0: initial displacement of the model's angle from equilibrium, rad: one value, or a 1-D
            array of several (the disturbance axis, fused strategy only): every speed, realisation and
            parameter set is then run from each, in one batched call, and the results gain a
            "disturbance" axis after "realisation" (`SweepResult.psi0_rad`,
            `SweepResult.threshold_disturbance`).
        rtol, atol: tolerances of the PID step-size controller (default 1e-6 and 1e-9).
        max_steps: solver step limit per lane (lock-step: per block); default 25000 per
            simulated second at rtol 1e-6, growing like rtol^(-1/5).
        settings: a `RunSettings` for the seven arguments above (a keyword given here wins over
            it, a None field takes the default above; `dt_save` is not used).
        strategy: "fused" (default: each lane its own Dopri5 solve, blocks of lanes in one fused
            loop; the fastest), "lockstep" (lanes share a step in blocks) or "vmap" (independent
            `diffrax.diffeqsolve` solves under `jax.vmap`).
        chunk_size: lanes per compiled chunk (default: one lock-step block, or for "vmap" equal
            chunks of at most `DEFAULT_CHUNK` for the backend, per device). Rounded up to a whole
            number of lock-step blocks per device; the last chunk is padded. The chunking never
            changes a result: the same sweep gives the same bits in any chunk size.
        lockstep_block: lanes that share one step with the lock-step strategy: consecutive lanes
            (row-major over speed, realisation, parameter set) in fixed blocks of this many, the
            last one padded with copies of its own first lane. Default: equal blocks of at most
            `DEFAULT_CHUNK` for the backend (256 on CPU, 8192 elsewhere). It changes results within
            the tolerance, so it is part of the sweep's settings.
        block: lanes solved together in one fused loop with the fused strategy: consecutive lanes
            in fixed blocks of this many (the last one padded), one block per device at a time.
            Default: `DEFAULT_CHUNK` lanes for the backend, or the power of two at or above the
            lane count for smaller sweeps (so that similar sweeps share one compiled program). Lanes never share a
            step, but the block is part of the settings (results are bit-identical for a block in
            any chunk size and on any number of devices).
        out_dir: directory for finished chunks; a sweep with the same settings resumes from
            the chunks already there. None: keep everything in memory.
        overwrite: start over in `out_dir`: its chunks and metadata are deleted (once this sweep
            holds the directory's lock, so never under a sweep still running there) instead of
            resumed.
        progress: show a progress bar over chunks on stderr.
        keep: (speed index, realisation index) pairs, or with a parameter batch (speed,
            realisation, param0, ...) index tuples (a pair means the first parameter set), whose
            full trajectories (1 ms grid) are returned in `SweepResult.trajectories`, keyed by
            the tuple as given; a few only.
        devices: JAX devices to shard lanes over (default: all of `jax.devices()`). On CPU, JAX
            has one device unless `jax.config.update("jax_num_cpu_devices", N)` is set before JAX
            starts its backend (the command line sets it to the number of cores); the fused
            strategy then runs one block per core.
        runway_dx: for a `RoughRunway`, the node spacing (m) of the tabulated realisations the
            solver reads (`RoughRunway.tabulate`: exact at the nodes, quintic Hermite between,
            1e-8 relative in q); None evaluates the harmonic sum itself in the vector field
            (exact, but about 100 times slower on CPU).

    Returns:
        `SweepResult`.

    Raises:
        ArgumentError: for a bad argument (named, with its accepted range), or an
            `out_dir` holding a sweep with other settings.
        SweepInterrupted: (a `KeyboardInterrupt`) when SIGINT arrives while the fused strategy
            runs: it stops within about a segment (0.2 s), keeps every finished chunk in
            `out_dir` and says how many.
    """
    t_final, window, dt_sample, psi0, rtol, atol, max_steps = resolve_settings(
        settings, SWEEP_DEFAULTS, t_final=t_final, window=window, dt_sample=dt_sample, psi0=psi0, rtol=rtol,
        atol=atol, max_steps=max_steps)
    args = _args.check_sweep_args(params, speeds, runway, realisations, model, seed, t_final, window,
                                        dt_sample, psi0, rtol, atol, max_steps, strategy, keep, runway_dx)
    layout = _args.lane_layout(args, devices, chunk_size, lockstep_block, block)
    store_settings = _settings(args, layout)
    if keep:
        keep = _args.check_keep(keep, args, layout.batch_shape)
    out_path = None if out_dir is None else Path(out_dir)
    lock = None if out_path is None else _store._open_sweep_store(out_path, store_settings, overwrite)

    lanes = _run.lane_tables(layout, args.params)
    placement = _run.shardings(layout.devices)
    mode, rw = _run.place_runway(args, placement[1])
    owner = _store._settings_digest(store_settings)
    done: dict[int, dict] = {}
    if out_path is not None:
        done = _store._resume_sweep(out_path, layout.n_chunks, layout.chunk_size, layout.n_lanes, owner)
    todo = [k for k in range(layout.n_chunks) if k not in done]
    bar = tqdm(total=layout.n_chunks, initial=len(done), desc="sweep chunks", unit="chunk", disable=not progress,
               leave=False)

    def finish_chunk(k, data):
        _store._save_sweep_chunk(out_path, k, data, owner)
        done[k] = data
        bar.update(1)

    t_run0 = time.perf_counter()
    try:
        compile_s = _run.solve_chunks(args, layout, lanes, mode, rw, placement, todo, finish_chunk)
    except (KeyboardInterrupt, Terminated) as exc:
        raise _store._stopped(exc, "sweep", len(done), layout.n_chunks, out_path, rerun="sweep") from None
    finally:
        bar.close()
        if lock is not None:
            lock.close()
    run_s = time.perf_counter() - t_run0 - compile_s
    trajectories = _keep_trajectories(args, keep) if keep else None
    return _result(args, layout, done, store_settings, compile_s, run_s, trajectories)


def _settings(args: SweepArgs, layout: LaneLayout) -> dict:
    """The settings that make a sweep's results: kept in its store and its result, and checked on resuming."""
    a, speeds, strategy, block = args, args.speeds, args.strategy, layout.block
    return {
        "format": FORMAT_VERSION,
        "shimmy_jax_version": _store._version(),
        "model": a.model.name,
        "variant": getattr(a.model, "variant", ""),
        "angle": a.model.angle,
        "params": _store._param_fingerprint(a.params),
        "param_batch_shape": list(layout.batch_shape),
        "speeds_sha256": hashlib.sha256(speeds.tobytes()).hexdigest(),
        "n_speeds": int(speeds.size),
        "speed_range_mps": [float(speeds.min()), float(speeds.max())],
        "runway": _store._runway_settings(a.runway),
        "runway_dx_m": a.runway_dx if a.random_runway else None,
        "realisations": a.realisations,
        "seed": a.seed,
        "t_final_s": a.t_final,
        "window_s": float(a.window),
        "n_window_samples": int(a.ts.size),
        "psi0_rad": a.psi0_lanes.tolist() if a.several else a.psi0,
        "rtol": float(a.rtol),
        "atol": float(a.atol),
        "max_steps": a.max_steps,
        "strategy": strategy,
        "chunk_size": layout.chunk_size,
        "lockstep_block": block if strategy == "lockstep" else None,
        "block": block if strategy == "fused" else None,
    }


def _result(args: SweepArgs, layout: LaneLayout, done: dict[int, dict], settings: dict, compile_s: float,
            run_s: float, trajectories) -> SweepResult:
    """The finished chunks joined and shaped into a `SweepResult` (speed, realisation[, disturbance], params)."""
    full = {f: np.concatenate([done[k][f] for k in range(layout.n_chunks)]) for f in _FIELDS}
    several, batch_shape = args.several, layout.batch_shape
    res_shape = (args.speeds.size, args.realisations, *((args.psi0_lanes.size,) if several else ()), *batch_shape)
    arrays = {f: full[f].reshape(res_shape) for f in _FIELDS}
    return SweepResult(
        speeds_mps=args.speeds,
        amplitude_rad=arrays["amplitude"],
        smooth_amplitude_rad=arrays["smooth_amplitude"],
        status=arrays["status"].astype(np.int64),
        t_end_s=arrays["t_end"],
        num_steps=arrays["num_steps"].astype(np.int64),
        num_rejected=arrays["num_rejected"].astype(np.int64),
        dims=("speed", "realisation") + (("disturbance",) if several else ())
        + tuple(f"param{j}" for j in range(len(batch_shape))),
        settings=settings,
        compile_s=compile_s,
        run_s=run_s,
        trajectories=trajectories,
        psi0_rad=args.psi0_lanes if several else None,
    )


def _keep_trajectories(args: SweepArgs, keep) -> dict:
    """Full trajectories of a few lanes, solved one by one with `solve` on a 1 ms grid."""
    from .._solve import _solve_jit

    model, params, speeds, runway, t_final = args.model, args.params, args.speeds, args.runway, args.t_final
    batch_shape = params.batch_shape
    grid = jnp.linspace(0.0, t_final, int(round(t_final / 1e-3)) + 1)
    out = {}
    for index in keep:
        iv, ir, ip = index[0], index[1], index[2:] or (0,) * len(batch_shape)
        p0 = jax.tree_util.tree_map(
            lambda a, ip=ip: jnp.asarray(np.broadcast_to(np.asarray(a, np.float64), batch_shape)[ip]), params)
        V = jnp.asarray(speeds[iv])
        rw = runway.realise(jax.random.fold_in(jax.random.key(args.seed), ir)) if isinstance(runway, RoughRunway) \
            else runway
        y0 = model.initial_state(p0, V, args.psi0)
        sol = _solve_jit(p0, V, rw, y0, grid, model=model, rtol=jnp.asarray(args.rtol),
                         atol=jnp.asarray(args.atol), max_steps=args.max_steps)
        out[index] = {"ts": np.asarray(grid), "ys": np.asarray(sol.ys), "status": STATUS_NAMES[int(sol.status)],
                      "state_names": model.state_names}
    return out
