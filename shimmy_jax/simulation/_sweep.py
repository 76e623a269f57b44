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
  (`shimmy_jax.simulation._fused`), with the amplitude measures accumulated inside the loop; blocks are
  handed to the devices independently (`shimmy_jax.simulation._lanes`). It is Diffrax's Dopri5 and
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
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import tempfile
import time
import warnings
from pathlib import Path

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec
from tqdm.auto import tqdm

from .. import _interrupts
from .._errors import ArgumentError, SweepInterrupted, Terminated
from .._version import __version__
from ..models import NLG5, GearModel
from ..models._params import Parameters, check_arg
from ..models._runway import FlatRunway, MeasuredRunway, RoughRunway, Runway
from . import _fused, _lanes
from ._lanes import fetch as _fetch
from ._lanes import put as _put
from ._metrics import smooth_amplitude, steady_amplitude, window_grid
from ._simulate import STATUS_NAMES, _status_code, check_tolerances

__all__ = ["SweepResult", "sweep", "STRATEGIES", "DEFAULT_STRATEGY"]

STRATEGIES = ("fused", "lockstep", "vmap")
DEFAULT_STRATEGY = "fused"
"""The fastest strategy on the benchmark's standard sweep (see docs/performance.md)."""

DEFAULT_CHUNK = {"cpu": 256}
"""Largest default block and chunk (lanes) per backend; 8192 elsewhere. On this project's 2-core CPU
the lock-step standard sweep ran in 9.1 s in blocks of 250 lanes against 10.6 s in one block of 1000
(docs/performance.md): lanes of nearby speeds share a block, and a lock-step block then takes fewer
steps; a fused block runs until its slowest lane; on a GPU wide blocks fill the device."""
FORMAT_VERSION = 3
_MAX_STEPS = 2**31 - 1  # steps are counted in int32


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
    R = diffrax.RESULTS
    code = jnp.where(sol.result == R.successful, 0, 5)
    code = jnp.where(sol.result == R.max_steps_reached, 1, code)
    code = jnp.where(sol.result == R.dt_min_reached, 2, code)
    finite = jnp.all(jnp.isfinite(y_end), axis=-1)
    stopped = jax.vmap(model.out_of_bounds)(y_end)
    status = jnp.where(stopped, 3, code)
    status = jnp.where(~finite, 4, status)
    # A frozen lane's samples after it stopped are not a trajectory: mark them missing.
    x = jnp.where(ts[None, :] <= clock[:, None], x, jnp.nan)
    status = jnp.where((status == 0) & ~jnp.all(jnp.isfinite(x), axis=-1), 4, status).astype(jnp.int32)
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
_COMPILED: dict = {}


# ----- result -----------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class SweepResult:
    """Amplitudes and solver status of a sweep, as labelled NumPy arrays.

    Every per-case array has shape ``(n_speeds, n_realisations, *param_batch_shape)``,
    its axes named by `dims`.

    Attributes:
        speeds_mps: the speeds, m/s, shape (n_speeds,).
        amplitude_rad: steady amplitude max |angle - equilibrium| over the final window
            (unit of the model's angle, rad); NaN where the lane failed.
        smooth_amplitude_rad: sqrt(2) RMS of angle - equilibrium over the window; NaN where failed.
        status: status codes, indices into `STATUS_NAMES` (0 = ok).
        t_end_s: time each lane reached, s (earlier than t_final where it failed).
        num_steps: solver steps per lane (accepted and rejected; shared by all lanes of a
            block for the lock-step strategy).
        num_rejected: rejected steps per lane.
        dims: axis names, ("speed", "realisation", "param0", ...).
        settings: the sweep's settings (model, runway, seed, tolerances, window, ...).
        compile_s: compilation time, s (0 when a compiled chunk solve was reused).
        run_s: wall time of the sweep excluding compilation, s.
        trajectories: full trajectories of the lanes asked for with `keep`, or None.
        psi0_rad: the initial disturbances, rad, shape (n_disturbances,), where `sweep` was given
            several (`psi0` as a 1-D array): the per-case arrays then have a "disturbance" axis
            after "realisation", shape (n_speeds, n_realisations, n_disturbances, *param_batch_shape).
            None for a single psi0 (no such axis).
    """

    speeds_mps: np.ndarray
    amplitude_rad: np.ndarray
    smooth_amplitude_rad: np.ndarray
    status: np.ndarray
    t_end_s: np.ndarray
    num_steps: np.ndarray
    num_rejected: np.ndarray
    dims: tuple[str, ...]
    settings: dict
    compile_s: float
    run_s: float
    trajectories: dict | None = None
    psi0_rad: np.ndarray | None = None

    @property
    def status_names(self) -> np.ndarray:
        """Status of each case in words (`STATUS_NAMES`)."""
        return np.asarray(STATUS_NAMES, dtype=object)[self.status]

    @property
    def ok(self) -> np.ndarray:
        return self.status == 0

    def failures(self) -> list[tuple[tuple[int, ...], str, float]]:
        """(index, status name, t_end in s) for every failed case."""
        idx = np.argwhere(self.status != 0)
        return [(tuple(int(j) for j in i), STATUS_NAMES[self.status[tuple(i)]], float(self.t_end_s[tuple(i)]))
                for i in idx]

    def to_json_dict(self) -> dict:
        """The machine-readable result: amplitude and status indexed `[speed][realisation]`."""
        amp = np.where(np.isfinite(self.amplitude_rad), self.amplitude_rad, np.nan)
        return {
            "speeds_mps": self.speeds_mps.tolist(),
            "amplitude_rad": _nan_to_none(amp.tolist()),
            "status": self.status_names.tolist(),
            "timing": {"compile_s": self.compile_s, "run_s": self.run_s},
            "steps": {"mean": float(np.mean(self.num_steps)), "max": int(np.max(self.num_steps))},
            **({} if self.psi0_rad is None else {"psi0_rad": self.psi0_rad.tolist(), "dims": list(self.dims)}),
        }

    def threshold_disturbance(self, amplitude: float) -> np.ndarray:
        """The smallest initial disturbance psi0 (rad) whose steady amplitude exceeds `amplitude` (rad).

        Needs the disturbance axis (`psi0` given as an array). Disturbances are taken in increasing
        |psi0|; NaN where no disturbance of the sweep exceeds `amplitude` (or its lanes failed).

        Returns:
            Shape (n_speeds, n_realisations, *param_batch_shape).
        """
        if self.psi0_rad is None:
            raise ArgumentError("psi0", "a single value", "a sweep with several psi0 (a disturbance axis)")
        amplitude = float(check_arg("amplitude", amplitude, "positive", "rad"))
        order = np.argsort(np.abs(self.psi0_rad), kind="stable")
        amp = np.take(self.amplitude_rad, order, axis=2)
        above = np.nan_to_num(amp, nan=-np.inf) > amplitude
        first = np.argmax(above, axis=2)
        values = np.abs(self.psi0_rad[order])[first]
        return np.where(np.any(above, axis=2), values, np.nan)

    def summary(self) -> str:
        """One line: cases, failures, the speed band where the amplitude exceeds 1e-3 rad, timing."""
        amp = self.amplitude_rad
        n_fail = int(np.sum(self.status != 0))
        with warnings.catch_warnings():  # speeds where every lane failed have no mean
            warnings.simplefilter("ignore", RuntimeWarning)
            mean_amp = np.nanmean(amp.reshape(amp.shape[0], -1), axis=1)
        band = self.speeds_mps[np.nan_to_num(mean_amp, nan=0.0) > 1e-3]
        band_txt = (f"mean amplitude > 1e-3 rad from {band.min():.4g} to {band.max():.4g} m/s, "
                    f"peak {np.nanmax(amp):.4g} rad" if band.size else "no speed with mean amplitude > 1e-3 rad")
        sets = amp.shape[2:] if self.psi0_rad is None else amp.shape[3:]
        dist = "" if self.psi0_rad is None else f" x {amp.shape[2]} disturbances"
        return (f"sweep: {amp.size} cases ({amp.shape[0]} speeds x {amp.shape[1]} realisations{dist}"
                f"{' x ' + 'x'.join(map(str, sets)) + ' parameter sets' if sets else ''}), "
                f"{n_fail} failed; {band_txt}; steps mean {np.mean(self.num_steps):.0f} max "
                f"{np.max(self.num_steps)}; compile {self.compile_s:.3g} s, run {self.run_s:.3g} s")


def _nan_to_none(obj):
    if isinstance(obj, list):
        return [_nan_to_none(o) for o in obj]
    return None if isinstance(obj, float) and not math.isfinite(obj) else obj


# ----- argument checks --------------------------------------------------------------------------------
def _check_int(name, value, lo, text=None):
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < lo:
        raise ArgumentError(name, value, text or f"an integer >= {lo}")
    return int(value)


def _runway_settings(runway) -> dict:
    if isinstance(runway, RoughRunway):
        return runway.describe()
    if isinstance(runway, FlatRunway):
        return {"kind": "flat"}
    leaves = [np.asarray(x) for x in jax.tree_util.tree_leaves(runway)]
    digest = hashlib.sha256(b"".join(x.tobytes() for x in leaves)).hexdigest()
    return {"kind": type(runway).__name__, "sha256": digest}


def _param_fingerprint(params: Parameters) -> dict:
    out = {}
    for k in params.keys():
        v = np.asarray(getattr(params, k))
        out[k] = float(v) if v.ndim == 0 else {"shape": list(v.shape),
                                               "sha256": hashlib.sha256(v.tobytes()).hexdigest()}
    return out


# ----- chunk files ------------------------------------------------------------------------------------
_FIELDS = _lanes.FIELDS


def _write_atomic(path: Path, write) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _open_out_dir(out_dir: Path, meta: dict, meta_name: str = "sweep_meta.json") -> None:
    """Creates a chunk store (or reopens one with the same settings `meta`, kept in `meta_name`).

    The chunk store is shared by `sweep` and `shimmy_jax.risk`; each names its own metadata file.
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    meta_path = out_dir / meta_name
    if meta_path.exists():
        try:
            old = json.loads(meta_path.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as exc:
            raise ArgumentError("out_dir", str(out_dir), "a directory whose sweep_meta.json is readable",
                                str(exc)) from None
        if old != meta:
            diff = sorted(k for k in set(old) | set(meta) if old.get(k) != meta.get(k))
            raise ArgumentError(
                "out_dir", str(out_dir),
                "an empty directory or one holding chunks of a run with the same settings "
                "(use another directory, or delete this one to start over)",
                f"it holds a run with different settings: {', '.join(diff)}")
    else:
        stray = sorted(p.name for p in out_dir.glob("chunk_*.npz"))
        if stray:
            raise ArgumentError("out_dir", str(out_dir), "a directory without chunk files of unknown origin",
                                f"it holds {stray[0]} but no {meta_name}")
        text = json.dumps(meta, indent=1, sort_keys=True).encode()
        _write_atomic(meta_path, lambda fh: fh.write(text))


def _clear_out_dir(out_dir: Path, meta_name: str = "sweep_meta.json") -> None:
    """Deletes a store's chunks, metadata and temporaries (the caller holds the lock, which stays)."""
    for path in [*out_dir.glob("chunk_*.npz"), *out_dir.glob(".*.tmp"), out_dir / meta_name]:
        if path.exists():
            path.unlink()


def _acquire_lock(out_dir: Path):
    """An exclusive lock on `out_dir/.sweep.lock`, held while the returned file stays open.

    A second sweep pointed at the same directory is refused instead of interleaving its chunks.
    """
    import fcntl

    fh = open(out_dir / ".sweep.lock", "a+")  # noqa: SIM115 (kept open: it holds the lock)
    try:
        fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        fh.close()
        raise ArgumentError("out_dir", str(out_dir), "a directory no other running sweep is writing to",
                            "another sweep holds its lock (.sweep.lock): wait for it or use another"
                            " directory") from None
    return fh


def _digest(data: dict, fields: tuple[str, ...] = _FIELDS) -> np.ndarray:
    """SHA-256 of a chunk's `fields`, stored beside them and checked on reading."""
    h = hashlib.sha256()
    for f in fields:
        a = np.ascontiguousarray(data[f])
        h.update(f.encode())
        h.update(str(a.dtype).encode())
        h.update(a.tobytes())
    return np.frombuffer(h.digest(), dtype=np.uint8)


def _stopped(exc, what: str, finished: int, total: int, out_path, rerun: str = "command", show_total: bool = True):
    """The exception that ends a chunked run stopped by `exc` (SIGINT or SIGTERM): it says how many chunks
    finished and, with a chunk store, where they are and how to resume. Shared by sweep, risk and rollout."""
    where = (f"; they are saved in {out_path}: run the same {rerun} again to resume from them"
             if out_path is not None else "")
    text = f"{what} stopped: {finished}{f' of {total}' if show_total else ''} chunks finished{where}"
    if isinstance(exc, Terminated):
        return Terminated(text)
    return SweepInterrupted(text, finished=finished, total=total)


def _chunk_path(out_dir: Path, k: int) -> Path:
    return out_dir / f"chunk_{k:06d}.npz"


def _settings_digest(settings: dict) -> np.ndarray:
    """SHA-256 of a sweep's settings, stored in each of its chunks: a chunk names the sweep it belongs to."""
    text = json.dumps(settings, sort_keys=True).encode()
    return np.frombuffer(hashlib.sha256(text).digest(), dtype=np.uint8)


def _load_chunk(path: Path, n: int, settings_sha: np.ndarray | None = None, fields: tuple[str, ...] = _FIELDS,
                shapes: dict | None = None) -> dict | None:
    """A chunk's fields, or None for a damaged chunk, one of another shape or (with `settings_sha`) one
    written by a run with other settings.

    Every field has shape (n,) unless `shapes` gives it another (a sweep's lanes; `risk` keeps per-sample
    rows of several numbers)."""
    try:
        with open(path, "rb") as fh, np.load(fh) as z:
            data = {f: z[f] for f in fields}
            digest = z["sha256"]
            owner = z["settings_sha256"] if "settings_sha256" in z.files else None
    except Exception:  # a damaged or foreign file (e.g. a disk error): recompute the chunk
        return None
    if not np.array_equal(digest, _digest(data, fields)):  # damaged contents: never read as data
        return None
    if settings_sha is not None and (owner is None or not np.array_equal(owner, settings_sha)):
        return None
    shapes = shapes or {}
    return data if all(v.shape == tuple(shapes.get(f, (n,))) for f, v in data.items()) else None


# ----- the sweep --------------------------------------------------------------------------------------
def sweep(
    params: Parameters | None,
    speeds,
    runway: Runway | RoughRunway | None = None,
    realisations: int = 1,
    *,
    model: GearModel | None = None,
    seed: int = 0,
    t_final: float = 3.0,
    window: float = 1.0,
    dt_sample: float = 5e-4,
    psi0: float = 1e-3,
    rtol: float = 1e-6,
    atol: float = 1e-9,
    max_steps: int | None = None,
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
        t_final: length of each run, s.
        window: final window over which amplitudes are taken, s (0 < window <= t_final).
        dt_sample: spacing of the angle samples inside the window, s (memory per lane is
            window / dt_sample numbers).
        psi0: initial displacement of the model's angle from equilibrium, rad: one value, or a 1-D
            array of several (the disturbance axis, fused strategy only): every speed, realisation and
            parameter set is then run from each, in one batched call, and the results gain a
            "disturbance" axis after "realisation" (`SweepResult.psi0_rad`,
            `SweepResult.threshold_disturbance`).
        rtol, atol: tolerances of the PID step-size controller.
        max_steps: solver step limit per lane (lock-step: per block); default 25000 per
            simulated second at rtol 1e-6, growing like rtol^(-1/5).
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
    model = NLG5() if model is None else model
    if not isinstance(model, GearModel):
        raise ArgumentError("model", type(model).__name__, "a GearModel instance (e.g. shimmy_jax.NLG5())")
    params = model.Params.defaults() if params is None else params
    if not isinstance(params, model.Params):
        raise ArgumentError("params", type(params).__name__, f"a {model.Params.__name__} for model '{model.name}'")
    params.validate()
    model = model.specialise(params)  # terms that vanish for these parameters are not traced
    speeds_arr = np.atleast_1d(model.check_speed(speeds, "speeds")).astype(np.float64)
    if speeds_arr.ndim != 1:
        raise ArgumentError("speeds", f"shape {speeds_arr.shape}", "a 1-D array of speeds (m/s)")
    runway = FlatRunway() if runway is None else runway
    if not isinstance(runway, (Runway, RoughRunway)):
        raise ArgumentError("runway", type(runway).__name__, "a Runway (FlatRunway, MeasuredRunway) or a RoughRunway")
    random_runway = isinstance(runway, RoughRunway)
    realisations = _check_int("realisations", realisations, 1)
    if not random_runway and realisations != 1:
        raise ArgumentError("realisations", realisations,
                            "1 for a deterministic runway (flat or measured); several need a RoughRunway")
    seed = _check_int("seed", seed, 0, "an integer with 0 <= seed < 2**32")
    if seed >= 2**32:
        raise ArgumentError("seed", seed, "an integer with 0 <= seed < 2**32")
    ts = window_grid(t_final, window, dt_sample)
    t_final = float(ts[-1])
    if isinstance(runway, MeasuredRunway):
        travel = float(speeds_arr.max()) * t_final
        if runway.start > 0.0 or travel > runway.length:
            raise ArgumentError("runway", f"a profile over {runway.start:g}..{runway.length:g} m",
                                f"a profile covering 0..{travel:g} m (max speed x t_final)")
    psi0_values = check_arg("psi0", psi0, "real", "rad")
    if psi0_values.ndim > 1:
        raise ArgumentError("psi0", f"shape {psi0_values.shape}", "one value or a 1-D array of values (rad)")
    several = psi0_values.ndim == 1
    if several and strategy != "fused":
        raise ArgumentError("psi0", psi0_values.tolist(), f"a single value with strategy '{strategy}' "
                            "(several disturbances need the fused strategy)")
    if several and keep:
        raise ArgumentError("keep", keep, "None with several psi0 (trajectories are kept for a single psi0)")
    psi0_lanes = np.atleast_1d(psi0_values).astype(np.float64)
    n_d = psi0_lanes.size
    psi0 = float(psi0_lanes[0])
    if runway_dx is not None:
        runway_dx = float(check_arg("runway_dx", runway_dx, "positive", "m"))
    check_tolerances(rtol, atol)
    if strategy not in STRATEGIES:
        raise ArgumentError("strategy", strategy, " or ".join(f"'{s}'" for s in STRATEGIES))
    if max_steps is None:
        # A lane of the standard case needs about 5000 steps per simulated second at rtol 1e-6; a
        # lock-step chunk of fast lanes on the rough runway about 10000. The limit costs no memory.
        max_steps = int(max(4096, math.ceil(25_000 * t_final * max(1.0, (1e-6 / float(rtol)) ** 0.2))))
        if max_steps > _MAX_STEPS:
            raise ArgumentError("t_final", t_final, f"a run of at most {_MAX_STEPS / 25_000:.4g} s at rtol {rtol:g}",
                                f"estimated up to {max_steps:.3g} solver steps per run (25000 per simulated "
                                f"second), more than one run can count ({_MAX_STEPS})")
    max_steps = _check_int("max_steps", max_steps, 1, f"an integer 1 <= max_steps <= {_MAX_STEPS}")
    if max_steps > _MAX_STEPS:
        raise ArgumentError("max_steps", max_steps, f"an integer 1 <= max_steps <= {_MAX_STEPS}")

    devices = list(jax.devices() if devices is None else devices)
    n_dev = len(devices)
    batch_shape = params.batch_shape
    n_p = int(np.prod(batch_shape)) if batch_shape else 1
    shape = (speeds_arr.size, realisations, n_d, n_p)
    n_lanes = int(np.prod(shape))
    most = DEFAULT_CHUNK.get(jax.default_backend(), 8192)
    equal = -(-n_lanes // -(-n_lanes // most))  # at most `most` lanes in equal parts: little padding
    # Lock-step lanes share a step within fixed blocks that do not depend on the chunking or the
    # devices; a chunk is a whole number of blocks per device, solved one block per device at a time.
    if lockstep_block is not None and strategy != "lockstep":
        raise ArgumentError("lockstep_block", lockstep_block,
                            f"None with strategy '{strategy}' (its lanes share no step)")
    if block is not None and strategy != "fused":
        raise ArgumentError("block", block, f"None with strategy '{strategy}' (the fused strategy's block)")
    if strategy == "lockstep":
        block = equal if lockstep_block is None else _check_int("lockstep_block", lockstep_block, 1)
        block = min(block, n_lanes)
    elif strategy == "fused":
        # Default: `most` lanes, or a power of two for fewer, so that sweeps of similar size share one
        # compiled program (in a process, and in the persistent compilation cache across runs).
        block = min(most, _bucket(n_lanes, 8)) if block is None else _check_int("block", block, 1)
    else:
        block = 1
    if chunk_size is None:
        chunk_size = block * n_dev if strategy != "vmap" else equal
    chunk_size = _check_int("chunk_size", chunk_size, 1)
    # Lock-step: every device holds whole blocks; vmap: every device as many lanes (a sharded axis divides evenly).
    unit = block * n_dev if strategy in ("lockstep", "vmap") else block
    chunk_size = -(-min(chunk_size, -(-n_lanes // block) * block) // unit) * unit
    n_chunks = -(-n_lanes // chunk_size)

    settings = {
        "format": FORMAT_VERSION,
        "shimmy_jax_version": _version(),
        "model": model.name,
        "variant": getattr(model, "variant", ""),
        "angle": model.angle,
        "params": _param_fingerprint(params),
        "param_batch_shape": list(batch_shape),
        "speeds_sha256": hashlib.sha256(speeds_arr.tobytes()).hexdigest(),
        "n_speeds": int(speeds_arr.size),
        "speed_range_mps": [float(speeds_arr.min()), float(speeds_arr.max())],
        "runway": _runway_settings(runway),
        "runway_dx_m": runway_dx if random_runway else None,
        "realisations": realisations,
        "seed": seed,
        "t_final_s": t_final,
        "window_s": float(window),
        "n_window_samples": int(ts.size),
        "psi0_rad": psi0_lanes.tolist() if several else psi0,
        "rtol": float(rtol),
        "atol": float(atol),
        "max_steps": max_steps,
        "strategy": strategy,
        "chunk_size": chunk_size,
        "lockstep_block": block if strategy == "lockstep" else None,
        "block": block if strategy == "fused" else None,
    }
    if keep:
        _check_keep_size(keep, t_final, model)
        keep = _keep_indices(keep, speeds_arr.size, realisations, batch_shape)
    out_path = None if out_dir is None else Path(out_dir)
    lock = None
    if out_path is not None:
        if out_path.exists() and not out_path.is_dir():
            raise ArgumentError("out_dir", str(out_path), "a directory (this path is a file)")
        if jax.process_index() == 0:
            out_path.mkdir(parents=True, exist_ok=True)
            lock = _acquire_lock(out_path)  # first: released when `lock` is closed at the end (or collected)
            try:
                if overwrite:
                    _clear_out_dir(out_path)
                _open_out_dir(out_path, settings)
            except BaseException:
                lock.close()
                raise

    # Lane tables: lane l is (speed i_v, realisation i_r, disturbance i_d, parameter set i_p), row-major
    # (with one psi0, i_d = 0: the same lanes in the same order as a sweep without the axis).
    i_v, i_r, i_d, i_p = (a.ravel() for a in np.unravel_index(np.arange(n_lanes), shape))
    flat_params = jax.tree_util.tree_map(
        lambda a: np.broadcast_to(np.asarray(a, np.float64), batch_shape).reshape(-1), params)

    mesh = Mesh(np.asarray(devices), ("lanes",))
    lane_sharding = NamedSharding(mesh, PartitionSpec("lanes"))
    replicated = NamedSharding(mesh, PartitionSpec())

    # One compiled solve takes `width` lanes: a whole chunk for "vmap"; for "lockstep" one block per
    # device, so that a chunk of several blocks runs the very same executable on the very same
    # inputs once per block (a batch of blocks in one solve compiles to different code, whose last
    # bits and speed depend on the batch). Padding: a last, partial block is filled with copies of
    # its own first lane, and lanes past the last block with the solve's first lane, so that no
    # block's lanes depend on the chunk size.
    width = block * n_dev if strategy == "lockstep" else chunk_size
    last_block, n_blocked = (n_lanes // block) * block, -(-n_lanes // block) * block

    def lane_inputs(start):
        sel = np.arange(start, start + width)
        sel = np.where(sel < n_lanes, sel, np.where(sel < n_blocked, last_block, sel[0]))
        if n_p == 1:  # one parameter set: pass it once, not per lane (its trigonometry is then shared)
            p = jax.tree_util.tree_map(lambda a: _put(a[0], replicated), flat_params)
        else:
            p = jax.tree_util.tree_map(lambda a: _put(a[i_p[sel]], lane_sharding), flat_params)
        V = _put(speeds_arr[i_v[sel]], lane_sharding)
        r = _put(i_r[sel].astype(np.uint32), lane_sharding)
        return p, V, r

    if random_runway and runway_dx is not None:
        keys = jax.vmap(lambda r: jax.random.fold_in(jax.random.key(seed), r))(
            jnp.arange(realisations, dtype=jnp.uint32))
        # Nodes to cover the longest run, rounded up to a power of two: sweeps of similar lengths share
        # one compiled program (the extra nodes are exact values of the same profile, never read).
        nodes = _bucket(math.ceil((float(speeds_arr.max()) * t_final + 2 * runway_dx) / runway_dx) + 2, 1024)
        table = runway.tabulate(keys, (nodes - 2.5) * runway_dx, runway_dx)
        mode, rw = "tabulated", jax.tree_util.tree_map(lambda a: _put(np.asarray(a), replicated), table)
    elif random_runway:
        mode, rw = "random", runway
    else:
        mode, rw = "fixed", jax.tree_util.tree_map(lambda a: _put(np.asarray(a), replicated), runway)
    statics = (model, strategy, mode, rw, None if n_p == 1 else 0, block)
    scalars = tuple(_put(np.asarray(x, dt), replicated) for x, dt in
                    ((seed, jnp.uint32), (ts, jnp.float64), (psi0, jnp.float64),
                     (rtol, jnp.float64), (atol, jnp.float64)))

    done: dict[int, dict] = {}
    owner = _settings_digest(settings)
    if out_path is not None:
        rejected = []
        for k in range(n_chunks):
            path = _chunk_path(out_path, k)
            if path.exists():
                data = _load_chunk(path, min(chunk_size, n_lanes - k * chunk_size), owner)
                if data is not None:
                    done[k] = data
                else:
                    rejected.append(path.name)
        if rejected:
            warnings.warn(f"sweep: {len(rejected)} chunk file(s) in {out_path} are damaged or belong to a sweep "
                          f"with other settings ({rejected[0]}{', ...' if len(rejected) > 1 else ''}): they are "
                          "recomputed", RuntimeWarning, stacklevel=2)

    todo = [k for k in range(n_chunks) if k not in done]
    bar = tqdm(total=n_chunks, initial=len(done), desc="sweep chunks", unit="chunk", disable=not progress,
               leave=False)

    def finish_chunk(k, data):
        if out_path is not None and jax.process_index() == 0:
            _write_atomic(_chunk_path(out_path, k),
                          lambda fh, d=data: np.savez(fh, sha256=_digest(d), settings_sha256=owner, **d))
        done[k] = data
        bar.update(1)

    t_run0 = time.perf_counter()
    try:
        if strategy == "fused":
            compile_s = _sweep_fused(model, mode, rw, n_p, flat_params, block, devices, speeds_arr, i_v, i_r, i_p,
                                     n_lanes, chunk_size, todo, (seed, ts, psi0_lanes[i_d], rtol, atol, max_steps),
                                     finish_chunk)
        else:
            compile_s = 0.0
            if todo:
                args0 = (*statics, *lane_inputs(todo[0] * chunk_size), *scalars)
                key = _cache_key(statics, args0, max_steps, devices)
                compiled = _COMPILED.get(key)
                if compiled is None:
                    t0 = time.perf_counter()
                    compiled = _chunk_jit.lower(*args0, max_steps).compile()
                    compile_s = time.perf_counter() - t0
                    _COMPILED[key] = compiled
            for k in todo:
                n_real = min(chunk_size, n_lanes - k * chunk_size)
                parts = []
                for start in range(k * chunk_size, k * chunk_size + n_real, width):
                    out = _fetch(_interrupts.call(compiled, *statics, *lane_inputs(start), *scalars, max_steps))
                    parts.append({f: np.asarray(out[f]) for f in _FIELDS})
                finish_chunk(k, {f: np.concatenate([q[f] for q in parts])[:n_real] for f in _FIELDS})
    except (KeyboardInterrupt, Terminated) as exc:
        raise _stopped(exc, "sweep", len(done), n_chunks, out_path, rerun="sweep") from None
    finally:
        bar.close()
        if lock is not None:
            lock.close()
    run_s = time.perf_counter() - t_run0 - compile_s

    full = {f: np.concatenate([done[k][f] for k in range(n_chunks)]) for f in _FIELDS}
    res_shape = (speeds_arr.size, realisations, *((n_d,) if several else ()), *batch_shape)
    arrays = {f: full[f].reshape(res_shape) for f in _FIELDS}
    trajectories = None
    if keep:
        trajectories = _keep_trajectories(model, params, speeds_arr, runway, keep, seed, t_final,
                                          psi0, rtol, atol, max_steps)
    return SweepResult(
        speeds_mps=speeds_arr,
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
        psi0_rad=psi0_lanes if several else None,
    )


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
        key = ("fused", type(model), _structure(model), mode, type(rw), _structure(rw), plan.params_axis, block,
               _structure((carry, params, inputs, extra)), tuple(d.id for d in devices))
        hit = _COMPILED.get(key)
        if hit is None:
            hit = _COMPILED[key] = plan.compile(carry, params, inputs, extra)
            return hit
        return hit[0], 0.0

    # The window's samples padded to a power of two: one compiled program serves windows of similar length.
    padded = np.full(_bucket(ts.size, 16), np.inf)
    padded[:ts.size] = ts
    host_scalars = (np.uint32(seed), padded, np.int32(ts.size), np.float64(ts[-1]),
                    np.float64(_fused.t1_floor(ts[-1])), np.float64(rtol), np.float64(atol), np.int32(max_steps))
    return _lanes.run_fused(plan, compiled_for, lane_inputs, blocks, host_scalars, on_block)


def _bucket(n: int, smallest: int) -> int:
    """The smallest power of two >= n and >= smallest."""
    return max(smallest, 1 << max(0, int(n) - 1).bit_length())


def _structure(obj):
    """A hashable key for a pytree's structure (static fields included) and its leaves' shapes."""
    leaves, treedef = jax.tree_util.tree_flatten(obj)
    return treedef, tuple((np.shape(x), str(getattr(x, "dtype", type(x)))) for x in leaves)


def _cache_key(statics, args, max_steps, devices):
    """Chunks of one shape and structure reuse one compiled executable (values are its inputs)."""
    model, strategy, mode, rw, p_axis, block = statics
    return (type(model), _structure(model), strategy, mode, type(rw), _structure(rw), p_axis, block,
            _structure(args[6:]), max_steps, tuple(d.id for d in devices))


def _check_keep_size(keep, t_final: float, model) -> None:
    """Refuses, before any work, full trajectories that would not fit in half the machine's memory."""
    try:
        n_keep = len(keep)
    except TypeError:
        raise ArgumentError("keep", keep, "a list of (speed index, realisation index) pairs") from None
    n_grid = int(round(t_final / 1e-3)) + 1
    need = n_keep * n_grid * model.n_states * 8
    try:
        total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        total = 16 * 2**30
    if need > total / 2:
        raise ArgumentError("keep", f"{n_keep} trajectories", f"at most {total / 2 / 2**30:.1f} GiB of trajectories "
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


def _keep_trajectories(model, params, speeds, runway, keep, seed, t_final, psi0, rtol, atol, max_steps):
    """Full trajectories of a few lanes, solved one by one with `solve` on a 1 ms grid."""
    from ._simulate import _solve_jit

    batch_shape = params.batch_shape
    grid = jnp.linspace(0.0, t_final, int(round(t_final / 1e-3)) + 1)
    out = {}
    for index in keep:
        iv, ir, ip = index[0], index[1], index[2:] or (0,) * len(batch_shape)
        p0 = jax.tree_util.tree_map(
            lambda a, ip=ip: jnp.asarray(np.broadcast_to(np.asarray(a, np.float64), batch_shape)[ip]), params)
        V = jnp.asarray(speeds[iv])
        rw = runway.realise(jax.random.fold_in(jax.random.key(seed), ir)) if isinstance(runway, RoughRunway) \
            else runway
        y0 = model.initial_state(p0, V, psi0)
        sol = _solve_jit(model, p0, V, rw, y0, grid, rtol=jnp.asarray(rtol), atol=jnp.asarray(atol),
                         max_steps=max_steps)
        out[index] = {"ts": np.asarray(grid), "ys": np.asarray(sol.ys), "status": STATUS_NAMES[int(sol.status)],
                      "state_names": model.state_names}
    return out


def _version() -> str:
    return __version__
