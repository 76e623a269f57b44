"""Runs at changing speed: landing rollouts and take-off runs (`rollout`).

The models take a constant speed V in their arguments and read the runway at V t. A run at
speed V(t) passes them, at each time t, the speed V(t) and a runway adapter (`AtDistance`)
that returns the wrapped runway's profile at the distance run x(t) whatever position the model
asks for. So the model sees q = q(x(t)) and, since it forms dq/dt = V dq/dx with V = V(t),
dq/dt = V(t) q'(x(t)), as the spec's "Changing speed" section requires; every other V in the
equations (gyroscopic coefficient, tire lag) is V(t) too. With a constant profile the adapter
returns exactly the value the model would have read (x = V0 t), so the vector field is unchanged.

`rollout` checks its arguments eagerly, then solves the (profile, realisation, parameter set)
lanes in chunks, each one `jax.vmap` of a Diffrax Dopri5 solve with a PID step-size controller (the
solver of `simulate`), measures per lane the peak |psi| and the onset and decay of shimmy, and keeps
only the histories asked for; finished chunks can be kept on disk (the chunk store of `sweep`).
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import math
import time
import warnings
from pathlib import Path

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from .. import _interrupts
from .._errors import ArgumentError, Terminated
from .._jit import compiled_for
from ..analysis._hurwitz import map_devices
from ..models import NLG5, GearModel
from ..models._params import Parameters, check_arg
from ..models._runway import FlatRunway, MeasuredRunway, RoughRunway, Runway
from . import _sweep as _store
from ._metrics import steady_amplitude
from ._simulate import (
    DEFAULT_PSI0,
    MAX_STEPS_ESTIMATE,
    STATUS_MESSAGES,
    STATUS_NAMES,
    _status_code,
    check_tolerances,
    default_max_steps,
)
from ._speed import LinearSpeed, SpeedProfile, TabulatedSpeed, linear_speed

__all__ = ["RolloutResult", "rollout", "rollout_core", "AtDistance", "peak_amplitude", "DEFAULT_THRESHOLD",
           "check_rollout_args"]

DEFAULT_THRESHOLD = 0.01
"""Shimmy threshold on |psi - psi_eq|, rad."""

DEFAULT_DT_SAVE = 1e-3
"""Default spacing of the saved time history, s (about 30 samples per period at the 30 Hz shimmy of the
calibrated gear; the peak is refined by a parabolic vertex, see `steady_amplitude`)."""

DEFAULT_CHUNK = 256
"""Runs solved together (one chunk) at most, unless memory asks for fewer (`CHUNK_BYTES`). Wider chunks
are faster on CPU (512 runs: 34.8 s in one chunk, 44.6 s in chunks of 64; docs/performance.md)."""

CHUNK_BYTES = 2**30
"""Working memory of one chunk's solves, bytes, that sets the default chunk size of long runs."""

ONE_CHUNK = 2**62
"""`chunk_size` for every run in one chunk (the gradients' single vmap): the memory check counts them all."""

DEFAULT_RTOL = 1e-6
DEFAULT_ATOL = 1e-9


class AtDistance(Runway):
    """A runway read at a fixed distance `x` whatever position it is asked for.

    Built inside the vector field at each time t with x = x(t), the distance run: a model that
    evaluates `runway.profile(V t)` then gets the wrapped runway at x(t). Exact for every profile
    (no approximation of x(t) by V(t) t).
    """

    runway: Runway
    x: jax.Array

    def profile(self, x):
        del x
        return self.runway.profile(self.x)


class _Field(eqx.Module):
    model: GearModel

    def __call__(self, t, y, args):
        params, profile, runway = args
        V = profile.speed(t)
        return self.model.vector_field(t, y, (params, V, AtDistance(runway, profile.distance(t))))


def rollout_core(model: GearModel, params: Parameters, profile: SpeedProfile, runway: Runway, y0, ts, *,
                 rtol, atol, max_steps: int, adjoint=None):
    """One run along `profile` from `ts[0]` to `ts[-1]`, saving on `ts`. Jittable and differentiable.

    Returns:
        (ys (n_save, n_states), NaN past a failure; t_end, s; status code (`STATUS_NAMES`); steps).
    """
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(_Field(model)), diffrax.Dopri5(), t0=ts[0], t1=ts[-1], dt0=None,
        y0=jnp.asarray(y0, jnp.float64), args=(params, profile, runway),
        saveat=diffrax.SaveAt(subs=[diffrax.SubSaveAt(ts=ts), diffrax.SubSaveAt(t1=True)]),
        stepsize_controller=diffrax.PIDController(rtol=rtol, atol=atol), max_steps=max_steps,
        adjoint=diffrax.RecursiveCheckpointAdjoint() if adjoint is None else adjoint,
        event=diffrax.Event(lambda t, y, args, **kw: model.out_of_bounds(y)), throw=False)
    ys = sol.ys[0]
    t_end = sol.ts[1][-1]
    status = _status_code(sol.result, jnp.where((ts <= t_end)[:, None], ys, 0.0))
    ys = jnp.where((ts <= t_end)[:, None] & ~jnp.all(jnp.isinf(ys), axis=-1, keepdims=True), ys, jnp.nan)
    return ys, t_end, status, sol.stats["num_steps"]


def peak_amplitude(samples, equilibrium=0.0):
    """The peak |psi - psi_eq| of a run: the largest sample refined by the vertex of the parabola
    through it and its two neighbours (`steady_amplitude` over the whole run).

    Differentiable wherever the largest sample does not change; where it changes the refined value
    is continuous (both neighbouring vertices give the same peak to O((2 pi f dt)^4)), which is what
    makes its gradient agree with finite differences.
    """
    return steady_amplitude(samples, equilibrium)


@eqx.filter_jit
def _lanes_solve(lanes, model, params, profile, runways, y0s, ts, rtol, atol, max_steps):
    """The runs of `lanes` (shape (m, 3): profile, realisation, parameter-set index) in one vmap of `rollout_core`.

    `profile`, `runways` and `params` carry leading axes P, R and S (a runway without arrays, such as
    the flat one, has no axis); `y0s` has shape (P, S, n_states). Returns arrays with leading axis m.
    """

    def lane(idx):
        i, r, k = idx[0], idx[1], idx[2]
        pr = jax.tree_util.tree_map(lambda a: a[i], profile)
        rw = jax.tree_util.tree_map(lambda a: a[r], runways)
        p = jax.tree_util.tree_map(lambda a: a[k], params)
        return rollout_core(model, p, pr, rw, y0s[i, k], ts, rtol=rtol, atol=atol, max_steps=max_steps)

    return jax.vmap(lane)(lanes)


@dataclasses.dataclass(frozen=True)
class RolloutResult:
    """The outcome of `rollout`: one run per (profile, realisation, parameter set), as NumPy arrays.

    Axes: P profiles (decelerations), R runway realisations, S parameter sets.

    Attributes:
        model: model name.
        ts: save times, s, shape (n_save,).
        speed_mps: V(t) of each profile on `ts`, m/s, shape (P, n_save).
        distance_m: x(t) of each profile on `ts`, m, shape (P, n_save).
        ys: states of the kept runs (`kept`), shape (K, n_save, n_states); NaN past a failure.
        kept: the (profile, realisation, parameter set) index of each kept run, in the order of `ys`
            (profile-major, as `runs`).
        state_names, state_units: names and units of the states.
        decel_mps2: deceleration of each profile, m/s^2 (> 0 slows down, < 0 accelerates; NaN for a
            tabulated profile), shape (P,).
        threshold_rad: the shimmy threshold on |psi - psi_eq|, rad.
        psi_eq_rad: the straight-running angle psi_eq the threshold is measured from, shape (S,).
        max_amplitude_rad: peak |psi - psi_eq| (`peak_amplitude`), shape (P, R, S); NaN for a run
            without a finite sample.
        t_onset_s, t_decay_s: the first and the last time at which |psi - psi_eq| exceeds the
            threshold (linear interpolation between samples), s; NaN where it never does.
        v_onset_mps, v_decay_mps: the speeds V at those times, m/s (NaN where never).
        above_at_end: True where |psi - psi_eq| still exceeds the threshold at the last sample (the
            shimmy had not decayed: `t_decay_s` is then the end of the run).
        status: status code per run (index into `STATUS_NAMES`), shape (P, R, S).
        t_end_s: time at which each solve stopped, s.
        num_steps: solver steps per run.
        settings: the run's settings (tolerances, grid, runway, seed, ...).
        compile_s, run_s: wall times of compilation (0 when reused; NaN on several devices, where each
            device compiles on its first chunk) and of the solves, s.
        chunks_computed, chunks_reused: chunks solved by this call and read back from `out_dir`.
    """

    model: str
    ts: np.ndarray
    speed_mps: np.ndarray
    distance_m: np.ndarray
    ys: np.ndarray
    kept: tuple
    state_names: tuple
    state_units: tuple
    decel_mps2: np.ndarray
    threshold_rad: float
    psi_eq_rad: np.ndarray
    max_amplitude_rad: np.ndarray
    t_onset_s: np.ndarray
    t_decay_s: np.ndarray
    v_onset_mps: np.ndarray
    v_decay_mps: np.ndarray
    above_at_end: np.ndarray
    status: np.ndarray
    t_end_s: np.ndarray
    num_steps: np.ndarray
    settings: dict
    compile_s: float = float("nan")
    run_s: float = float("nan")
    chunks_computed: int = 0
    chunks_reused: int = 0

    @property
    def angle(self) -> np.ndarray:
        """psi (the model's shimmy angle) of every kept run, rad, shape (K, n_save), in the order of `kept`."""
        return self.ys[..., self.state_names.index(self.settings["angle"])]

    def history(self, p: int = 0, r: int = 0, s: int = 0) -> np.ndarray:
        """The states of run (profile p, realisation r, parameter set s), shape (n_save, n_states).

        Raises:
            ArgumentError: when that run's history was not kept (`rollout(keep=...)`).
        """
        index = (int(p), int(r), int(s))
        if index not in self.kept:
            raise ArgumentError("keep", self.settings.get("keep"), f"a keep that includes the run {index}",
                                f"the histories kept are those of {list(self.kept)[:8]}"
                                f"{' ...' if len(self.kept) > 8 else ''}")
        return self.ys[self.kept.index(index)]

    def angle_history(self, p: int = 0, r: int = 0, s: int = 0) -> np.ndarray:
        """psi of run (p, r, s), rad, shape (n_save,) (`history`)."""
        return self.history(p, r, s)[:, self.state_names.index(self.settings["angle"])]

    @property
    def ok(self) -> bool:
        return bool(np.all(self.status == 0))

    def runs(self) -> list[dict]:
        """One dict per run (profile-major, then realisation, then parameter set), NaN for missing values."""
        out = []
        P, R, S = self.status.shape
        for i in range(P):
            for r in range(R):
                for s in range(S):
                    out.append({
                        "decel_mps2": float(self.decel_mps2[i]),
                        "max_amplitude_rad": float(self.max_amplitude_rad[i, r, s]),
                        "t_onset_s": float(self.t_onset_s[i, r, s]),
                        "t_decay_s": float(self.t_decay_s[i, r, s]),
                        "v_onset_mps": float(self.v_onset_mps[i, r, s]),
                        "v_decay_mps": float(self.v_decay_mps[i, r, s]),
                        "status": STATUS_NAMES[int(self.status[i, r, s])],
                    })
        return out

    def to_csv(self, path: str | Path) -> Path:
        """The time history: t, then V and x of each profile, then psi of each kept run (p, r, s) as columns."""
        path = Path(path)
        P = self.status.shape[0]
        psi = self.angle
        with path.open("w", newline="", encoding="utf-8") as fh:
            w = csv.writer(fh)
            head = ["t [s]"] + [f"V[{i}] [m/s]" for i in range(P)] + [f"x[{i}] [m]" for i in range(P)]
            head += [f"psi[{i},{r},{s}] [rad]" for i, r, s in self.kept]
            w.writerow(head)
            cols = [self.ts] + list(self.speed_mps) + list(self.distance_m) + list(psi)
            for row in np.column_stack(cols):
                w.writerow([repr(float(v)) for v in row])
        return path

    def summary(self) -> str:
        lines = []
        for run in self.runs():
            def f(v, unit, scale=1.0):
                return "never" if not math.isfinite(v) else f"{v * scale:.4g} {unit}"
            lines.append(f"decel {run['decel_mps2']:.4g} m/s^2: max|psi| {f(run['max_amplitude_rad'], 'rad')}, "
                         f"onset {f(run['t_onset_s'], 's')} at {f(run['v_onset_mps'], 'km/h', 3.6)}, "
                         f"decay {f(run['t_decay_s'], 's')} at {f(run['v_decay_mps'], 'km/h', 3.6)}, "
                         f"status {run['status']}")
        lines.append(f"compile {self.compile_s:.3g} s, run {self.run_s:.3g} s")
        return "\n".join(lines)


def _crossings(ts, d, thr):
    """First and last crossing times of |d| > thr along the last axis (linear interpolation), NaN if never."""
    a = np.abs(d)
    above = a > thr
    first = np.full(a.shape[:-1], np.nan)
    last = np.full(a.shape[:-1], np.nan)
    end = np.zeros(a.shape[:-1], bool)
    for idx in np.ndindex(a.shape[:-1]):
        row, ab = a[idx], above[idx]
        hits = np.flatnonzero(ab)
        if hits.size == 0:
            continue
        i, j = hits[0], hits[-1]
        if i == 0:
            first[idx] = ts[0]
        else:
            first[idx] = ts[i - 1] + (thr - row[i - 1]) / (row[i] - row[i - 1]) * (ts[i] - ts[i - 1])
        finite = np.flatnonzero(np.isfinite(row))
        if j >= finite[-1]:
            last[idx], end[idx] = ts[j], True
        else:
            last[idx] = ts[j] + (row[j] - thr) / (row[j] - row[j + 1]) * (ts[j + 1] - ts[j])
    return first, last, end


def _check_profile_speeds(model: GearModel, profile: SpeedProfile, t_final: float) -> None:
    lo, t_lo, hi = profile.speed_range(t_final)
    positive = model.speed_kind == "positive"
    for i in range(lo.size):
        if (positive and lo[i] <= 0) or lo[i] < 0:
            name = "v_end" if isinstance(profile, LinearSpeed) else "profile"
            bound = "> 0" if positive else ">= 0"
            raise ArgumentError(name, float(lo[i]), f"speeds {bound} m/s over the run for model '{model.name}'",
                                f"the profile reaches {lo[i]:g} m/s at t = {t_lo[i]:.6g} s; the model's "
                                f"equations divide by V: end the profile at a speed {bound}, or shorten t_final "
                                f"below {t_lo[i]:.6g} s" if positive else None)
        if hi[i] > model.max_speed:
            raise ArgumentError("v0" if isinstance(profile, LinearSpeed) else "profile", float(hi[i]),
                                f"speeds <= {model.max_speed:g} m/s for model '{model.name}'")


def check_rollout_args(params=None, profile=None, *, model=None, runway=None, realisations=None, seed=0,
                       t_final=None, dt_save=None, psi0=DEFAULT_PSI0, threshold=DEFAULT_THRESHOLD,
                       rtol=DEFAULT_RTOL, atol=DEFAULT_ATOL, max_steps=None, keep="all", chunk_size=None) -> dict:
    """Every eager check of `rollout` (same arguments), without solving; returns the checked values."""
    model = NLG5() if model is None else model
    params = model.Params.defaults() if params is None else params
    if not isinstance(params, model.Params):
        raise ArgumentError("params", type(params).__name__, f"a {model.Params.__name__} for model '{model.name}'")
    if len(params.batch_shape) > 1:
        raise ArgumentError("params", f"batch shape {params.batch_shape}", "a single set or a 1-D batch of sets")
    model.check_params(params)
    profile = linear_speed(200 / 3.6, decel=2.0, v_end=0.0) if profile is None else profile
    if not isinstance(profile, SpeedProfile):
        raise ArgumentError("profile", type(profile).__name__, "a SpeedProfile (linear_speed, constant_speed, "
                            "TabulatedSpeed)")
    runway = FlatRunway() if runway is None else runway
    random_runway = isinstance(runway, RoughRunway)
    if not isinstance(runway, (Runway, RoughRunway)):
        raise ArgumentError("runway", type(runway).__name__, "a Runway or a RoughRunway")
    if realisations is None:
        realisations = 1
    if isinstance(realisations, bool) or int(realisations) != realisations or realisations < 1:
        raise ArgumentError("realisations", realisations, "an integer >= 1")
    if not random_runway and realisations != 1:
        raise ArgumentError("realisations", realisations, "1 for a deterministic (flat or measured) runway")
    if isinstance(seed, bool) or int(seed) != seed or not 0 <= seed < 2**32:
        raise ArgumentError("seed", seed, "an integer with 0 <= seed < 2**32")
    ends = profile.end_times()
    if t_final is None:
        finite = ends[np.isfinite(ends)]
        if finite.size == 0:
            raise ArgumentError("t_final", None, "a final time (s): a constant speed never reaches an end speed")
        t_final = float(finite.max())
        if t_final <= 0:
            raise ArgumentError("t_final", t_final, "a final time > 0 s")
    t_final = float(check_arg("t_final", t_final, "positive", "s"))
    if isinstance(profile, LinearSpeed):
        rate = np.atleast_1d(np.asarray(profile.rate))
        short = (rate > 0) & (ends > t_final)
        if np.any(short):
            i = int(np.argmax(short))
            v_end = float(np.atleast_1d(profile.v_end)[i])
            raise ArgumentError("t_final", t_final, f"a final time >= {ends[i]:.6g} s, when the take-off run at "
                                f"{rate[i]:g} m/s^2 reaches its end speed {v_end:g} m/s")
    if isinstance(profile, TabulatedSpeed) and t_final > profile.t_last * (1 + 1e-12):
        raise ArgumentError("t_final", t_final, f"a final time <= {profile.t_last:g} s, the last time of the speed "
                            "profile table")
    _check_profile_speeds(model, profile, t_final)
    if isinstance(runway, MeasuredRunway):
        reach = float(np.max(np.asarray(jax.vmap(lambda pr: pr.distance(t_final))(_batched_profile(profile)))))
        if reach > runway.length:
            raise ArgumentError("runway", f"a measured profile of {runway.length:g} m",
                                f"a profile at least {reach:.6g} m long (the distance run by t_final)")
    check_tolerances(rtol, atol)
    dt = DEFAULT_DT_SAVE if dt_save is None else float(check_arg("dt_save", dt_save, "positive", "s"))
    if dt > t_final:
        raise ArgumentError("dt_save", dt, f"a step <= t_final = {t_final:g} s")
    n_save = int(round(t_final / dt)) + 1
    shape = (profile.n_profiles, int(realisations), int(np.prod(params.batch_shape)) if params.batch_shape else 1)
    n_lanes = math.prod(shape)
    kept = _kept_lanes(keep, shape)
    from ..cli._common import memory_limit_bytes

    per_lane = 8.0 * n_save * (model.n_states + 2) * 3  # a solving lane: its saved states and the solver's copies
    if chunk_size is None:  # the largest allowed, then evened out over the chunks needed (least padding)
        largest = int(max(1, min(DEFAULT_CHUNK, n_lanes, CHUNK_BYTES // per_lane)))
        chunk_size = -(-n_lanes // -(-n_lanes // largest))
    if isinstance(chunk_size, bool) or not isinstance(chunk_size, (int, np.integer)) or chunk_size < 1:
        raise ArgumentError("chunk_size", chunk_size, "an integer >= 1 (runs solved together)")
    chunk_size = min(int(chunk_size), n_lanes)  # a chunk never pads past the runs there are
    need = per_lane * min(chunk_size, n_lanes) + 8.0 * n_save * model.n_states * len(kept)
    if need > memory_limit_bytes():
        raise ArgumentError("dt_save", dt, f"a save grid needing at most {memory_limit_bytes() / 2**30:.3g} GiB",
                            f"estimated {need / 2**30:.3g} GiB for chunks of {min(chunk_size, n_lanes)} runs and "
                            f"{len(kept)} kept histories x {n_save} samples (keep fewer histories: keep)")
    psi0 = float(check_arg("psi0", psi0, "real", "rad"))
    threshold = float(check_arg("threshold", threshold, "positive", "rad"))
    if max_steps is None:
        max_steps = default_max_steps(t_final, rtol)
    if isinstance(max_steps, bool) or int(max_steps) != max_steps or not 1 <= max_steps <= MAX_STEPS_ESTIMATE:
        raise ArgumentError("max_steps", max_steps, f"an integer from 1 to {MAX_STEPS_ESTIMATE:.0e}")
    return dict(model=model, params=params, profile=profile, runway=runway, realisations=int(realisations),
                seed=int(seed), t_final=t_final, ts=np.linspace(0.0, t_final, n_save), psi0=psi0,
                threshold=threshold, rtol=float(rtol), atol=float(atol), max_steps=int(max_steps), shape=shape,
                kept=kept, chunk_size=chunk_size)


def _kept_lanes(keep, shape: tuple[int, int, int]) -> list[int]:
    """The flat (profile-major) indices of the runs whose histories `keep` names, sorted, checked."""
    P, R, S = shape
    if isinstance(keep, str):
        if keep == "all":
            return list(range(P * R * S))
        if keep == "first":
            return [p * R * S for p in range(P)]
        if keep == "none":
            return []
        raise ArgumentError("keep", keep, "'all', 'first' (run (p, 0, 0) of each profile), 'none', or a list of "
                            "(profile, realisation, parameter set) index triples")
    if keep is None:
        return []
    accepted = f"(p, r, s) index triples with 0 <= p < {P}, 0 <= r < {R}, 0 <= s < {S}"
    try:
        items = [tuple(item) for item in keep]
    except TypeError:
        raise ArgumentError("keep", keep, accepted) from None
    out = set()
    for index in items:
        if len(index) != 3 or not all(isinstance(j, (int, np.integer)) and not isinstance(j, bool) for j in index) \
                or not all(0 <= j < n for j, n in zip(index, shape)):
            raise ArgumentError("keep", index, accepted)
        out.add((int(index[0]) * R + int(index[1])) * S + int(index[2]))
    return sorted(out)


@eqx.filter_jit
def _prepare(model, params, profile, ts, psi0):
    """Initial states (P, S, n) (the equilibrium at V(0), psi displaced by psi0), psi_eq (S,) (the straight-running
    angle at V(0) of the first profile: independent of V for every shipped model), V and x on `ts` (P, n_save)."""
    k = model.index(model.angle)
    v_start = jax.vmap(lambda pr: pr.speed(0.0))(profile)
    y0s = jax.vmap(lambda v: jax.vmap(lambda p: model.initial_state(p, v, psi0))(params))(v_start)
    psi_eq = jax.vmap(lambda p: model.equilibrium(p, v_start[0])[k])(params)
    speeds = jax.vmap(lambda pr: jax.vmap(pr.speed)(ts))(profile)
    dist = jax.vmap(lambda pr: jax.vmap(pr.distance)(ts))(profile)
    return y0s, psi_eq, speeds, dist


def _np_peak(d: np.ndarray) -> np.ndarray:
    """`peak_amplitude` in NumPy (the same parabolic-vertex refinement as `_metrics.parabolic_peak`)."""
    n = d.shape[-1]
    k = np.argmax(np.abs(d), axis=-1)
    kc = np.clip(k, 1, n - 2)
    a, b, c = (np.take_along_axis(d, (kc + s)[..., None], axis=-1)[..., 0] for s in (-1, 0, 1))
    peak = np.max(np.abs(d), axis=-1)
    curv = a - 2.0 * b + c
    interior = (k >= 1) & (k <= n - 2) & (b * curv < 0)
    safe = np.where(interior, curv, -1.0)
    offset = np.clip(0.5 * (a - c) / safe, -1.0, 1.0)
    vertex = b - 0.25 * (a - c) * offset
    return np.where(interior, np.maximum(np.abs(vertex), peak), peak)


def _lane_params(params):
    shape = params.batch_shape
    n = int(np.prod(shape)) if shape else 1
    fields = {k: jnp.broadcast_to(jnp.asarray(getattr(params, k), jnp.float64), (n,)) for k in params.keys()}
    return type(params)(**fields), n


def _batched_profile(profile):
    if isinstance(profile, LinearSpeed):
        return jax.tree_util.tree_map(lambda a: jnp.atleast_1d(a), profile)
    return jax.tree_util.tree_map(lambda a: a[None], profile)


def rollout(params: Parameters | None = None, profile: SpeedProfile | None = None, *, model: GearModel | None = None,
            runway=None, realisations: int | None = None, seed: int = 0, t_final: float | None = None,
            dt_save: float | None = None, psi0: float = DEFAULT_PSI0, threshold: float = DEFAULT_THRESHOLD,
            rtol: float = DEFAULT_RTOL, atol: float = DEFAULT_ATOL, max_steps: int | None = None, keep="all",
            chunk_size: int | None = None, out_dir: str | Path | None = None, overwrite: bool = False,
            progress: bool = False, devices=None) -> RolloutResult:
    """Runs the gear along a speed profile: a landing rollout, a take-off run or a tabulated V(t).

    Every (profile, realisation, parameter set) is one run, a lane of a vmapped Diffrax Dopri5 solve
    with a PID step-size controller. The run starts at the straight-running equilibrium at V(0) with
    psi displaced by `psi0`. Shimmy is measured on |psi - psi_eq|, psi_eq the straight-running
    angle (0 for every shipped model).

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
        psi0: initial displacement of psi, rad.
        threshold: shimmy threshold on |psi - psi_eq|, rad (default 0.01).
        rtol, atol: tolerances of the PID controller (default 1e-6, 1e-9).
        max_steps: step limit per run (default: about 20000 per simulated second at rtol 1e-8).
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
                           atol=atol, max_steps=max_steps, keep=keep, chunk_size=chunk_size)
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
    settings = {
        "model": model.name, "variant": getattr(model, "variant", ""), "angle": model.angle,
        "profile": type(profile).__name__, "t_final_s": a["t_final"], "dt_save_s": float(ts[1] - ts[0]),
        "psi0_rad": a["psi0"], "threshold_rad": a["threshold"], "rtol": a["rtol"], "atol": a["atol"],
        "max_steps": a["max_steps"], "runway": type(runway).__name__, "realisations": a["realisations"],
        "seed": a["seed"], "parameter_sets": n_sets, "chunk_size": chunk,
        "keep": keep if isinstance(keep, str) or keep is None else [list(t) for t in kept_triples],
        "measure": "|psi - psi_eq|; onset/decay: first/last time above the threshold (linear interpolation "
                   "between samples); peak: largest sample refined by a parabolic vertex",
    }
    meta = dict(settings, format=FORMAT_VERSION, shimmy_jax_version=_store._version(),
                params=_store._param_fingerprint(params), profile_sha256=_tree_sha(profile),
                runway_settings=_store._runway_settings(runway), kept_lanes=kept)
    lanes = np.stack(np.unravel_index(np.arange(math.prod(shape)), shape), axis=1).astype(np.int32)
    k = model.index(model.angle)
    args = (model, lane_params, bprofile, runways, jnp.asarray(y0s), jnp.asarray(ts), jnp.asarray(a["rtol"]),
            jnp.asarray(a["atol"]), a["max_steps"])
    solver = _chunk_solver(args, devices)

    def solve(c):
        part = lanes[c * chunk:(c + 1) * chunk]
        ys, t_end, status, steps = (np.asarray(x) for x in _interrupts.call(solver, _padded(part, chunk)))
        m = len(part)
        ys, t_end, status, steps = ys[:m], t_end[:m], status[:m], steps[:m]
        d = ys[..., k] - psi_eq[part[:, 2], None]
        amp = _np_peak(np.where(np.isfinite(d), d, 0.0))
        amp = np.where(np.any(np.isfinite(d), axis=-1), amp, np.nan)
        t_on, t_off, at_end = _crossings(ts, d, a["threshold"])
        tq = np.stack([t_on, t_off], axis=1)
        vq = np.asarray(_lane_speeds(bprofile, jnp.asarray(part[:, 0]),
                                     jnp.asarray(np.where(np.isfinite(tq), tq, 0.0))))
        vq = np.where(np.isfinite(tq), vq, np.nan)
        mine = np.isin(np.arange(c * chunk, c * chunk + m), kept)
        return {"max_amplitude_rad": amp, "t_onset_s": t_on, "t_decay_s": t_off, "v_onset_mps": vq[:, 0],
                "v_decay_mps": vq[:, 1], "above_at_end": at_end, "status": status.astype(np.int64),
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


# ----- chunks ---------------------------------------------------------------------------------------
FORMAT_VERSION = 1
"""Version of the rollout chunk files (part of their settings)."""

_META = "rollout_meta.json"
_CHUNK_FIELDS = ("max_amplitude_rad", "t_onset_s", "t_decay_s", "v_onset_mps", "v_decay_mps", "above_at_end",
                 "status", "t_end_s", "num_steps", "kept_ys")


def _padded(lanes: np.ndarray, n: int) -> np.ndarray:
    """`lanes` with its last row repeated to n rows (a chunk's shape stays fixed: one compilation)."""
    return np.concatenate([lanes, np.repeat(lanes[-1:], n - len(lanes), axis=0)]) if len(lanes) < n else lanes


@eqx.filter_jit
def _lane_speeds(profile, ip, tq):
    """V of profile ip[j] at the times tq[j], shape (m, q)."""
    return jax.vmap(lambda i, t: jax.vmap(jax.tree_util.tree_map(lambda a: a[i], profile).speed)(t))(ip, tq)


def _tree_sha(obj) -> str:
    leaves = [np.asarray(x) for x in jax.tree_util.tree_leaves(obj)]
    h = hashlib.sha256()
    for x in leaves:
        h.update(str(x.dtype).encode() + str(x.shape).encode() + x.tobytes())
    return h.hexdigest()


class _chunk_solver:
    """Solves one chunk of lane indices: compiled ahead of time on its first call (and timed) on one
    device, or shared among several `devices` (`map_devices`, each device compiling on its first call:
    `compile_s` stays NaN). A call whose chunks are all read back from disk compiles nothing."""

    def __init__(self, args, devices):
        self.model, self.arrays, self.max_steps = args[0], args[1:-1], args[-1]
        self.devices, self.compiled = devices, None
        self.compile_s = 0.0 if devices is None or len(devices) == 1 else float("nan")

    def __call__(self, lanes):
        if self.devices is not None and len(self.devices) > 1:
            def fn(piece, *arrays):
                return _lanes_solve(piece, self.model, *arrays, self.max_steps)

            return map_devices(fn, lanes, *self.arrays, devices=self.devices)
        lanes = jnp.asarray(lanes)
        if self.compiled is None:
            if self.devices is not None:
                self.arrays = jax.device_put(self.arrays, self.devices[0])
                lanes = jax.device_put(lanes, self.devices[0])
            self.compiled, self.compile_s = compiled_for(_lanes_solve, lanes, self.model, *self.arrays,
                                                         self.max_steps)
        elif self.devices is not None:
            lanes = jax.device_put(lanes, self.devices[0])
        return self.compiled(lanes, self.model, *self.arrays, self.max_steps)


class _RolloutStore:
    """The chunks of one `rollout` call: computed, or read back from `out_dir` (the sweep's chunk store)."""

    def __init__(self, out_dir, overwrite: bool, meta: dict):
        self.path = None if out_dir is None else Path(out_dir)
        self.meta = meta
        self.computed = self.reused = 0
        self.lock = None
        if self.path is None:
            return
        if self.path.exists() and not self.path.is_dir():
            raise ArgumentError("out_dir", str(self.path), "a directory (this path is a file)")
        self.path.mkdir(parents=True, exist_ok=True)
        self.lock = _store._acquire_lock(self.path)
        try:
            if overwrite:
                _store._clear_out_dir(self.path, _META)
            _store._open_out_dir(self.path, meta, _META)
        except BaseException:
            self.lock.close()
            raise

    def run(self, solve, n_lanes: int, chunk: int, kept: list[int], history_shape: tuple, progress: bool) -> list:
        """Every chunk's fields, in order; on SIGINT or SIGTERM the finished chunks stay saved."""
        owner = _store._settings_digest(self.meta)
        total = -(-n_lanes // chunk)
        kept = np.asarray(kept, np.int64)
        rejected, parts = [], []
        bar = tqdm(total=total, desc="rollout chunks", unit="chunk", disable=not progress, leave=False)
        try:
            for c in range(total):
                _interrupts.check()
                m = min(chunk, n_lanes - c * chunk)
                n_kept = int(np.sum((kept >= c * chunk) & (kept < c * chunk + m)))
                path = None if self.path is None else _store._chunk_path(self.path, c)
                data = None
                if path is not None and path.exists():
                    data = _store._load_chunk(path, m, owner, _CHUNK_FIELDS, {"kept_ys": (n_kept, *history_shape)})
                    if data is None:
                        rejected.append(path.name)
                    else:
                        self.reused += 1
                if data is None:
                    data = solve(c)
                    if path is not None:
                        _store._write_atomic(path, lambda fh, d=data: np.savez(
                            fh, sha256=_store._digest(d, _CHUNK_FIELDS), settings_sha256=owner, **d))
                    self.computed += 1
                parts.append(data)
                bar.update(1)
        except (KeyboardInterrupt, Terminated) as exc:
            raise _store._stopped(exc, "rollout", len(parts), total, self.path) from None
        finally:
            bar.close()
            if self.lock is not None:
                self.lock.close()
        if rejected:
            warnings.warn(f"rollout: {len(rejected)} chunk file(s) in {self.path} were damaged or belonged to a run "
                          f"with other settings ({rejected[0]}): they were recomputed", RuntimeWarning, stacklevel=3)
        return parts


def status_messages(result: RolloutResult) -> list[str]:
    """The message of each failed run's status."""
    return [STATUS_MESSAGES[int(s)] for s in np.unique(result.status) if s != 0]


def frozen_band(model: GearModel, params: Parameters, v_lo: float, v_hi: float) -> list[list[float]]:
    """The frozen-speed unstable band(s) [[lo, hi], ...] (m/s) of the straight running between v_lo and v_hi.

    The linear stability of the constant-speed gear (`critical_speeds`), taken over
    [max(v_lo, 0.1), max(v_hi, v_lo + 1)] m/s: the band a rollout passes through.
    """
    from ..analysis._stability import critical_speeds

    lo = max(float(v_lo), 0.1)
    hi = max(float(v_hi), lo + 1.0)
    return [[float(a), float(b)] for a, b in critical_speeds(model, params, lo, hi).report().unstable_intervals_mps]


# ----- gradients of the peak amplitude ---------------------------------------------------------------
@eqx.filter_jit
def _peak_and_jacobian(model, params, keys, theta, profile, runways, y0s, ts, rtol, atol, max_steps):
    """Peak |psi - psi_eq| of every (profile, realisation) lane and its derivatives w.r.t. `theta` (forward mode).

    `profile` and `runways` have leading axes P and R as in `_lanes_solve`; `y0s` has shape (P, n_states).
    """
    P = y0s.shape[0]
    rw_leaves = jax.tree_util.tree_leaves(runways)
    R = rw_leaves[0].shape[0] if rw_leaves else 1
    ip, ir = (a.ravel() for a in jnp.meshgrid(jnp.arange(P), jnp.arange(R), indexing="ij"))
    k = model.index(model.angle)

    def lane(i, r):
        pr = jax.tree_util.tree_map(lambda a: a[i], profile)
        rw = jax.tree_util.tree_map(lambda a: a[r], runways)

        def f(th):
            p = eqx.tree_at(lambda q: [getattr(q, key) for key in keys], params, [th[j] for j in range(len(keys))])
            ys, _, status, _ = rollout_core(model, p, pr, rw, y0s[i], ts, rtol=rtol, atol=atol, max_steps=max_steps,
                                            adjoint=diffrax.ForwardMode())
            eq = model.equilibrium(p, pr.speed(0.0))[k]
            amp = peak_amplitude(ys[:, k], eq)
            return jnp.where(status == 0, amp, jnp.nan), status

        def g(th):
            a, s = f(th)
            return a, (a, s)

        da, (a, s) = jax.jacfwd(g, has_aux=True)(theta)
        return a, da, s

    a, da, s = jax.vmap(lane)(ip, ir)
    return a.reshape(P, R), da.reshape(P, R, -1), s.reshape(P, R)


@dataclasses.dataclass(frozen=True)
class PeakGradient:
    """The peak rollout amplitude of each (profile, realisation) lane and its gradient.

    Attributes:
        peak_rad: peak |psi - psi_eq| (`peak_amplitude`: the largest saved sample refined by a parabolic
            vertex), rad, shape (P, R); NaN for a failed lane.
        gradient: d peak / d parameter, rad per SI unit of the parameter, shape (P, R, n_wrt).
        wrt: the parameter keys, in the order of the last axis of `gradient`.
        status: status code per lane (`STATUS_NAMES`).
    """

    peak_rad: np.ndarray
    gradient: np.ndarray
    wrt: tuple
    status: np.ndarray

    def as_dict(self, i: int = 0, r: int = 0) -> dict[str, float]:
        return {k: float(self.gradient[i, r, j]) for j, k in enumerate(self.wrt)}


def peak_gradient(params: Parameters | None = None, profile: SpeedProfile | None = None, *, wrt=("C_psi",),
                  model: GearModel | None = None, runway=None, realisations: int | None = None, seed: int = 0,
                  t_final: float | None = None, dt_save: float | None = None, psi0: float = DEFAULT_PSI0,
                  rtol: float = DEFAULT_RTOL, atol: float = DEFAULT_ATOL, max_steps: int | None = None) -> PeakGradient:
    """The peak |psi| of a rollout and its gradient with respect to any parameters (forward-mode sensitivities).

    The peak is `peak_amplitude` of the saved history: the largest sample refined by the vertex of the parabola
    through it and its neighbours. It is differentiable wherever the largest sample stays the same and
    continuous where it changes; the tests check it against central finite differences. Same arguments as
    `rollout` (one parameter set), plus `wrt`, the parameter keys.

    Raises:
        ArgumentError: for bad input (as `rollout`), a batch of parameter sets or an unknown key.
    """
    a = check_rollout_args(params, profile, model=model, runway=runway, realisations=realisations, seed=seed,
                           t_final=t_final, dt_save=dt_save, psi0=psi0, rtol=rtol, atol=atol, max_steps=max_steps,
                           keep="none", chunk_size=ONE_CHUNK)
    model, params, profile, runway = a["model"], a["params"], a["profile"], a["runway"]
    if params.batch_shape != ():
        raise ArgumentError("params", f"batch shape {params.batch_shape}", "a single parameter set")
    wrt = tuple(wrt)
    unknown = [k for k in wrt if k not in params.keys()]
    if not wrt or unknown:
        raise ArgumentError("wrt", unknown or wrt, f"one or more parameter keys of model '{model.name}'")
    bprofile = _batched_profile(profile)
    runways = _lane_runways(runway, a["realisations"], a["seed"])
    v_start = jax.vmap(lambda pr: pr.speed(0.0))(bprofile)
    y0s = jax.vmap(lambda v: model.initial_state(params, v, a["psi0"]))(v_start)
    theta = jnp.asarray([float(getattr(params, k)) for k in wrt])
    args = (model, params, wrt, theta, bprofile, runways, y0s, jnp.asarray(a["ts"]), jnp.asarray(a["rtol"]),
            jnp.asarray(a["atol"]), a["max_steps"])
    compiled, _ = compiled_for(_peak_and_jacobian, *args)
    amp, da, status = (np.asarray(x) for x in _interrupts.call(compiled, *args))
    return PeakGradient(peak_rad=amp, gradient=da, wrt=wrt, status=status.astype(int))


def _lane_runways(runway, realisations: int, seed: int):
    if isinstance(runway, RoughRunway):
        keys = jax.vmap(lambda r: jax.random.fold_in(jax.random.key(seed), r))(jnp.arange(realisations))
        return jax.vmap(runway.realise)(keys)
    return jax.tree_util.tree_map(lambda x: x[None], runway)


# ----- damper tuning against a rollout ---------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class RolloutTuneResult:
    """The outcome of `tune_damper_rollout`.

    Attributes:
        C_psi: the smallest C_psi found that keeps every lane's peak <= `amplitude_rad` (the feasible end of
            the final bracket), N m s/rad.
        peak_rad: the largest peak over the lanes at `C_psi`, rad.
        amplitude_rad: the required bound on the peak, rad.
        bracket: (infeasible, feasible) C_psi at the end, N m s/rad (the lower end is the lower bound when
            that is already feasible).
        converged: True when a feasible C_psi inside the bounds was found.
        message: what happened, in words.
        log: one dict per evaluation (C_psi, largest peak, its derivative, step kind).
        params: the tuned parameter set.
    """

    C_psi: float
    peak_rad: float
    amplitude_rad: float
    bracket: tuple
    converged: bool
    message: str
    log: list
    params: Parameters

    def to_json_dict(self) -> dict:
        return {"C_psi": self.C_psi, "peak_rad": self.peak_rad, "amplitude_rad": self.amplitude_rad,
                "evaluations": len(self.log), "converged": self.converged}

    def summary(self) -> str:
        state = "converged" if self.converged else "NOT converged"
        return (f"tune-damper (rollout) {state}: C_psi = {self.C_psi:.6g} N m s/rad, largest rollout peak "
                f"{self.peak_rad:.4g} rad (required <= {self.amplitude_rad:.4g} rad); {len(self.log)} rollout "
                f"evaluations with gradients. {self.message}")


def tune_damper_rollout(params: Parameters | None = None, profile: SpeedProfile | None = None, amplitude: float = 0.05,
                        *, model: GearModel | None = None, c_bounds: tuple[float, float] = (0.1, 2000.0),
                        rtol_c: float = 1e-3, max_evaluations: int = 40, **rollout_kw) -> RolloutTuneResult:
    """The smallest C_psi that keeps the peak |psi| of every rollout lane at or below `amplitude`.

    The largest peak over the lanes (profiles x realisations), a(C), falls as C_psi grows. A safeguarded
    Newton iteration on log a(log C) = log amplitude uses the exact derivative (`peak_gradient`, forward
    sensitivities); a step that leaves the current bracket is replaced by bisection (in log C), and the
    search stops when the bracket is narrower than `rtol_c` relative. The feasible end is returned.

    Args:
        params: the starting parameter set (one set).
        profile: the speed profile(s) (as `rollout`).
        amplitude: the required bound on the peak |psi - psi_eq|, rad (> |psi0|).
        model: the gear model; it must have a parameter C_psi.
        c_bounds: (lower, upper) bounds of C_psi, N m s/rad.
        rtol_c: relative width of the final bracket.
        max_evaluations: rollout evaluations at most.
        **rollout_kw: runway, realisations, seed, t_final, dt_save, psi0, rtol, atol, max_steps (as `rollout`).

    Returns:
        `RolloutTuneResult`; `converged` is False when even the upper bound exceeds `amplitude`.

    Raises:
        ArgumentError: naming the argument, the value and the accepted range.
    """
    model = NLG5() if model is None else model
    params = model.Params.defaults() if params is None else params
    if "C_psi" not in params.keys():
        raise ArgumentError("model", model.name, "a model with a parameter C_psi")
    amplitude = float(check_arg("amplitude", amplitude, "positive", "rad"))
    psi0 = abs(float(rollout_kw.get("psi0", DEFAULT_PSI0)))
    if amplitude <= psi0:
        raise ArgumentError("amplitude", amplitude, f"an amplitude > |psi0| = {psi0:g} rad (the run starts there)")
    c_lo, c_hi = (float(check_arg("c_bounds", c, "positive", "N m s/rad")) for c in c_bounds)
    if not c_lo < c_hi:
        raise ArgumentError("c_bounds", c_bounds, "lower < upper (N m s/rad)")
    rtol_c = float(check_arg("rtol_c", rtol_c, "positive"))
    # Every check of the rollout itself, before the first solve.
    check_rollout_args(params, profile, model=model, keep="none", chunk_size=ONE_CHUNK, **rollout_kw)
    log = []

    def evaluate(c, kind):
        g = peak_gradient(params.replace(C_psi=c), profile, wrt=("C_psi",), model=model, **rollout_kw)
        if np.any(g.status != 0):
            raise ArgumentError("C_psi", c, "a design whose rollouts all complete",
                                f"status {sorted({STATUS_NAMES[int(s)] for s in g.status.ravel() if s})}")
        j = int(np.argmax(g.peak_rad.ravel()))
        peak, dpeak = float(g.peak_rad.ravel()[j]), float(g.gradient.reshape(-1)[j])
        log.append({"C_psi": c, "peak_rad": peak, "dpeak_dC_psi": dpeak, "step": kind})
        return peak, dpeak

    a_hi, _ = evaluate(c_hi, "upper bound")
    if a_hi > amplitude:
        return RolloutTuneResult(c_hi, a_hi, amplitude, (c_hi, c_hi), False,
                                 f"no design inside the bounds: at the upper bound C_psi = {c_hi:.6g} N m s/rad the "
                                 f"peak is {a_hi:.4g} rad > {amplitude:.4g} rad", log, params.replace(C_psi=c_hi))
    a_lo, d_lo = evaluate(c_lo, "lower bound")
    if a_lo <= amplitude:
        return RolloutTuneResult(c_lo, a_lo, amplitude, (c_lo, c_lo), True,
                                 f"the lower bound C_psi = {c_lo:.6g} N m s/rad already keeps the peak below "
                                 f"{amplitude:.4g} rad: the bound is active", log, params.replace(C_psi=c_lo))
    lo, hi, a_feas = c_lo, c_hi, a_hi
    c, a_c, d_c = c_lo, a_lo, d_lo
    target = math.log(amplitude)
    while hi - lo > rtol_c * hi and len(log) < max_evaluations:
        # Newton on f(u) = log a - log amplitude with u = log C: f'(u) = C a'(C) / a.
        slope = c * d_c / a_c if a_c > 0 else 0.0
        u_new = math.log(c) - (math.log(a_c) - target) / slope if slope < 0 else float("nan")
        kind = "newton"
        if not (math.isfinite(u_new) and math.log(lo) < u_new < math.log(hi)):
            u_new, kind = 0.5 * (math.log(lo) + math.log(hi)), "bisection"
        c = math.exp(u_new)
        a_c, d_c = evaluate(c, kind)
        if a_c <= amplitude:
            hi, a_feas = c, a_c
        else:
            lo = c
        if kind == "newton" and abs(a_c - amplitude) <= 1e-9 * amplitude:
            break
    narrow = hi - lo <= rtol_c * hi
    on_bound = abs(a_feas - amplitude) <= 1e-9 * amplitude
    if on_bound and not narrow:
        msg = (f"the peak equals the bound to {abs(a_feas - amplitude) / amplitude:.1e} relative at C_psi = "
               f"{hi:.8g} N m s/rad (Newton with the exact derivative); the largest C_psi evaluated above the bound "
               f"is {lo:.6g} N m s/rad")
    elif narrow:
        msg = (f"smallest C_psi bracketed in [{lo:.6g}, {hi:.6g}] N m s/rad (relative width {(hi - lo) / hi:.1e}); "
               "the feasible end is returned")
    else:
        msg = (f"stopped after {len(log)} evaluations (max_evaluations) with the bracket [{lo:.6g}, {hi:.6g}] "
               "N m s/rad; the feasible end is returned")
    return RolloutTuneResult(hi, a_feas, amplitude, (lo, hi), narrow or on_bound, msg, log, params.replace(C_psi=hi))
