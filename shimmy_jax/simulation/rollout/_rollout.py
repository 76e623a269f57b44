"""Runs at changing speed: landing rollouts and take-off runs (`rollout`).

`rollout` checks its arguments eagerly (`_checks`), then solves the (profile, realisation,
parameter set) lanes in chunks (`_chunks`), each one fused loop of Dopri5 steps with Diffrax's tableau
and PID step-size rule (`_fused`: the lanes take the steps of `_core.rollout_core`, the Diffrax solve
of one run, which stays its reference and the solve that is differentiated; the run at changing
speed and its runway adapter `AtDistance` are in `_core`), measures per lane the peak |psi| and the
onset and decay of shimmy (`_measures`), and keeps only the histories asked for; finished chunks can be kept on
disk (the chunk store of `sweep`). The settings that name a call's chunks (`_run_settings`) are made
here too.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from ... import _interrupts
from ..._errors import ArgumentError
from ...models import GearModel
from ...models._params import Parameters
from .._settings import RunSettings
from .._speed import LinearSpeed, SpeedProfile
from ..sweep import _store
from ._checks import DEFAULT_THRESHOLD, check_rollout_args
from ._chunks import _CHUNK_FIELDS, FORMAT_VERSION, _chunk_solver, _padded, _RolloutStore, _tree_sha
from ._core import _batched_profile, _lane_params, _lane_runways, _prepare
from ._measures import _shimmy_measures
from ._result import RolloutResult

__all__ = ["RolloutResult", "rollout", "DEFAULT_THRESHOLD", "check_rollout_args"]


def rollout(params: Parameters | None = None, profile: SpeedProfile | None = None, *, model: GearModel | None = None,
            runway=None, realisations: int | None = None, seed: int = 0, t_final: float | None = None,
            dt_save: float | None = None, psi0: float | None = None, threshold: float = DEFAULT_THRESHOLD,
            rtol: float | None = None, atol: float | None = None, max_steps: int | None = None,
            settings: RunSettings | None = None, keep="all",
            chunk_size: int | None = None, out_dir: str | Path | None = None, overwrite: bool = False,
            progress: bool = False, devices=None) -> RolloutResult:
    """Runs the gear along a speed profile: a landing rollout, a take-off run or a tabulated V(t).

    Every (profile, realisation, parameter set) is one run: a Dopri5 solve with a PID step-size
    controller, the lanes of a chunk advanced together in one fused loop, each lane with its own step
    (Diffrax's tableau and step-size rule: the steps `diffrax.diffeqsolve` takes for the run, to
    rounding). The
    run starts at the straight-running equilibrium at V(0) with psi displaced by `psi0`. Shimmy is
    measured on |psi - psi_eq|, psi_eq the straight-running angle (0 for every shipped model).

    The runs are solved in chunks of `chunk_size` (profile-major order, as `RolloutResult.runs`). Of
    each chunk only the measures of every run (peak, onset, decay, status) and the histories of the
    runs named by `keep` are kept, so memory grows with the runs kept, not with the runs solved. With
    `out_dir` each finished chunk is saved (the chunk store of `sweep`, with its lock and digests):
    an interrupted call resumes from them.

    Args:
        params: one parameter set or a 1-D batch (default: the model's defaults).
        profile: a `SpeedProfile`: `linear_speed(v0, decel=[...], v_end=...)` (a batch of one profile per
            deceleration), `linear_speed(v0, accel=..., v_end=...)`, `constant_speed(V)` or
            `TabulatedSpeed.from_csv(path)`. Default: 2 m/s^2 from 200 km/h to rest.
        model: the gear model (default `NLG5()`); models whose equations divide by V (somieski,
            thota7) refuse a profile that reaches V = 0 within the run.
        runway: a `Runway` (flat, measured, harmonic) read at the distance run x(t), or a
            `RoughRunway` (realisation r uses the key `fold_in(key(seed), r)`, as `sweep`).
        realisations: random runway profiles (default 1; only with a `RoughRunway`).
        seed: PRNG seed of the random runway.
        t_final: length of the run, s (default: the latest time at which a profile reaches its end speed;
            required for a constant speed). Profiles that reach their end speed earlier keep it.
        dt_save: spacing of the saved history, s (default 1 ms).
        psi0: initial displacement of psi, rad (default 1e-3).
        threshold: shimmy threshold on |psi - psi_eq|, rad (default 0.01).
        rtol, atol: tolerances of the PID controller (default 1e-6, 1e-9).
        max_steps: step limit per run (default: about 20000 per simulated second at rtol 1e-8).
        settings: a `RunSettings` for `t_final`, `dt_save`, `psi0`, `rtol`, `atol` and `max_steps` (a
            keyword given here wins over it, a None field takes the default above).
        keep: the runs whose full histories are returned: "all" (default), "first" (run (p, 0, 0) of each
            profile), "none", or a list of (profile, realisation, parameter set) index triples.
        chunk_size: runs solved together (default: up to 256, fewer where a chunk's histories would pass
            1 GiB, evened out over the chunks). The results agree across chunk sizes to rounding (XLA's
            vectorised code differs in the last bits with the width of the batch).
        out_dir: chunk store: finished chunks are kept there and reused by a call with the same
            settings (an interrupted one resumes). None keeps nothing on disk.
        overwrite: start over in `out_dir` (its chunks are deleted once this call holds its lock).
        progress: a progress bar over chunks on stderr.
        devices: JAX devices to share each chunk's runs among, one call per device (default: the
            default device). On CPU one device already uses every core.

    Returns:
        `RolloutResult`; failed lanes carry their status (never raised).

    Raises:
        ArgumentError: for bad input, before anything is solved.
        SweepInterrupted: on SIGINT; the finished chunks are kept in `out_dir`.
    """
    a = check_rollout_args(params, profile, model=model, runway=runway, realisations=realisations, seed=seed,
                           t_final=t_final, dt_save=dt_save, psi0=psi0, threshold=threshold, rtol=rtol,
                           atol=atol, max_steps=max_steps, keep=keep, chunk_size=chunk_size, settings=settings)
    model, params, profile, runway = a["model"], a["params"], a["profile"], a["runway"]
    ts, shape, kept, chunk = a["ts"], a["shape"], a["kept"], a["chunk_size"]
    devices = None if devices is None else list(devices)
    if devices is not None and (not devices or not all(isinstance(d, jax.Device) for d in devices)):
        raise ArgumentError("devices", devices, "a non-empty list of JAX devices (jax.devices())")
    lane_params, n_sets = _lane_params(params)
    bprofile = _batched_profile(profile)
    runways = _lane_runways(runway, a["realisations"], a["seed"])
    y0s, psi_eq, speeds, dist = (np.asarray(x) for x in _prepare(model, lane_params, bprofile, jnp.asarray(ts),
                                                                     jnp.asarray(a["psi0"])))
    decel = profile.decel_mps2 if isinstance(profile, LinearSpeed) else np.full(shape[0], np.nan)
    kept_triples = tuple(tuple(int(j) for j in np.unravel_index(i, shape)) for i in kept)
    settings = _run_settings(a, keep, kept_triples, n_sets)
    meta = dict(settings, format=FORMAT_VERSION, shimmy_jax_version=_store._version(),
                params=_store._param_fingerprint(params), profile_sha256=_tree_sha(profile),
                runway_settings=_store._runway_settings(runway), kept_lanes=kept)
    lanes = np.stack(np.unravel_index(np.arange(math.prod(shape)), shape), axis=1).astype(np.int32)
    k = model.index(model.angle)
    args = (model, lane_params, bprofile, runways, jnp.asarray(y0s), jnp.asarray(ts), jnp.asarray(a["rtol"]),
            jnp.asarray(a["atol"]), a["max_steps"])
    solver = _chunk_solver(args, devices)

    def solve(c):
        """The measures of chunk c's runs, and the histories of those of them that are kept."""
        part = lanes[c * chunk:(c + 1) * chunk]
        ys, t_end, status, steps = (np.asarray(x) for x in _interrupts.call(solver, _padded(part, chunk)))
        m = len(part)
        ys, t_end, status, steps = ys[:m], t_end[:m], status[:m], steps[:m]
        d = ys[..., k] - psi_eq[part[:, 2], None]
        mine = np.isin(np.arange(c * chunk, c * chunk + m), kept)
        return {**_shimmy_measures(d, ts, a["threshold"], bprofile, part[:, 0]), "status": status.astype(np.int64),
                "t_end_s": np.asarray(t_end, np.float64), "num_steps": np.asarray(steps, np.int64),
                "kept_ys": ys[mine]}

    store = _RolloutStore(out_dir, overwrite, meta)  # holds the store's lock until `run` returns
    t1 = time.perf_counter()
    parts = store.run(solve, len(lanes), chunk, kept, (len(ts), model.n_states), progress)
    run_s = time.perf_counter() - t1 - (solver.compile_s if math.isfinite(solver.compile_s) else 0.0)
    out = {f: np.concatenate([p[f] for p in parts]) for f in _CHUNK_FIELDS}
    per_run = {f: out[f].reshape(shape) for f in _CHUNK_FIELDS if f != "kept_ys"}
    return RolloutResult(
        model=model.name, ts=ts, speed_mps=speeds, distance_m=dist,
        ys=out["kept_ys"].reshape((len(kept), len(ts), model.n_states)),
        kept=kept_triples,
        state_names=model.state_names, state_units=model.state_units, decel_mps2=np.asarray(decel, np.float64),
        threshold_rad=a["threshold"], psi_eq_rad=psi_eq, max_amplitude_rad=per_run["max_amplitude_rad"],
        t_onset_s=per_run["t_onset_s"], t_decay_s=per_run["t_decay_s"], v_onset_mps=per_run["v_onset_mps"],
        v_decay_mps=per_run["v_decay_mps"], above_at_end=per_run["above_at_end"].astype(bool),
        status=per_run["status"].astype(int), t_end_s=per_run["t_end_s"], num_steps=per_run["num_steps"],
        settings=settings, compile_s=solver.compile_s, run_s=run_s, chunks_computed=store.computed,
        chunks_reused=store.reused)


def _run_settings(a: dict, keep, kept_triples: tuple, n_sets: int) -> dict:
    """The settings a `RolloutResult` records (and its chunk store checks), from the checked arguments `a`."""
    model, profile, runway, ts, chunk = a["model"], a["profile"], a["runway"], a["ts"], a["chunk_size"]
    return {
        "model": model.name, "variant": getattr(model, "variant", ""), "angle": model.angle,
        "profile": type(profile).__name__, "t_final_s": a["t_final"], "dt_save_s": float(ts[1] - ts[0]),
        "psi0_rad": a["psi0"], "threshold_rad": a["threshold"], "rtol": a["rtol"], "atol": a["atol"],
        "max_steps": a["max_steps"], "runway": type(runway).__name__, "realisations": a["realisations"],
        "seed": a["seed"], "parameter_sets": n_sets, "chunk_size": chunk,
        "keep": keep if isinstance(keep, str) or keep is None else [list(t) for t in kept_triples],
        "measure": "|psi - psi_eq|; onset/decay: first/last time above the threshold (linear interpolation "
                   "between samples); peak: largest sample refined by a parabolic vertex",
    }
