"""The defaults of `rollout` and its eager checks: every bad argument is refused before anything is solved.

`check_rollout_args` fills in the defaults, checks the profile against the model's speed range and
the runway's length, builds the save grid and the list of kept histories, and sizes the chunks so
that one chunk's solves and the kept histories fit in memory (`memory_limit_bytes`).
"""

from __future__ import annotations

import math

import jax
import numpy as np

from ..._checks import check_arg, check_psi0, check_tolerances
from ..._errors import ArgumentError
from ...models import GearModel
from ...models._convention import model_and_params
from ...models._runway import FlatRunway, MeasuredRunway, RoughRunway, Runway
from .._memory import memory_limit_bytes
from .._settings import resolve_settings
from .._simulate import DEFAULT_PSI0, MAX_STEPS_ESTIMATE
from .._solve import default_max_steps
from .._speed import LinearSpeed, SpeedProfile, TabulatedSpeed, linear_speed
from ._core import _batched_profile

__all__ = ["DEFAULT_THRESHOLD", "check_rollout_args"]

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


def _check_profile_speeds(model: GearModel, profile: SpeedProfile, t_final: float) -> None:
    """Refuses a profile whose speeds leave the model's range (V <= 0 for a model that divides by V) by t_final."""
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
            name = "profile"
            if isinstance(profile, LinearSpeed):  # the top speed is v0, or v_end of a take-off run
                v0 = np.broadcast_to(np.asarray(profile.v0, np.float64), lo.shape)[i]
                name = "v_end" if hi[i] > v0 else "v0"
            raise ArgumentError(name, float(hi[i]), f"speeds <= {model.max_speed:g} m/s for model '{model.name}'")


def _checked_t_final(profile: SpeedProfile, t_final) -> float:
    """The run's length, s: by default the latest time a profile reaches its end speed; long enough for a
    take-off run and within a tabulated profile's table."""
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
    return t_final


def _checked_chunk_size(model: GearModel, chunk_size, n_lanes: int, n_save: int, n_kept: int, dt: float) -> int:
    """The runs solved together: by default as many as memory allows, evened out over the chunks; refused
    when one chunk's solves and the kept histories would not fit in `memory_limit_bytes()`."""
    per_lane = 8.0 * n_save * (model.n_states + 2) * 3  # a solving lane: its saved states and the solver's copies
    if chunk_size is None:  # the largest allowed, then evened out over the chunks needed (least padding)
        largest = int(max(1, min(DEFAULT_CHUNK, n_lanes, CHUNK_BYTES // per_lane)))
        chunk_size = -(-n_lanes // -(-n_lanes // largest))
    if isinstance(chunk_size, bool) or not isinstance(chunk_size, (int, np.integer)) or chunk_size < 1:
        raise ArgumentError("chunk_size", chunk_size, "an integer >= 1 (runs solved together)")
    chunk_size = min(int(chunk_size), n_lanes)  # a chunk never pads past the runs there are
    need = per_lane * min(chunk_size, n_lanes) + 8.0 * n_save * model.n_states * n_kept
    if need > memory_limit_bytes():
        raise ArgumentError("dt_save", dt, f"a save grid needing at most {memory_limit_bytes() / 2**30:.3g} GiB",
                            f"estimated {need / 2**30:.3g} GiB for chunks of {min(chunk_size, n_lanes)} runs and "
                            f"{n_kept} kept histories x {n_save} samples (keep fewer histories: keep)")
    return chunk_size


ROLLOUT_DEFAULTS = {"t_final": None, "dt_save": None, "psi0": DEFAULT_PSI0, "rtol": DEFAULT_RTOL,
                    "atol": DEFAULT_ATOL, "max_steps": None}
"""The defaults of a rollout's run settings (None: from the profile, 1 ms, and the step estimate)."""


def check_rollout_args(params=None, profile=None, *, model=None, runway=None, realisations=None, seed=0,
                       t_final=None, dt_save=None, psi0=None, threshold=DEFAULT_THRESHOLD, rtol=None, atol=None,
                       max_steps=None, keep="all", chunk_size=None, settings=None) -> dict:
    """Every eager check of `rollout` (same arguments), without solving; returns the checked values."""
    t_final, dt_save, psi0, rtol, atol, max_steps = resolve_settings(
        settings, ROLLOUT_DEFAULTS, t_final=t_final, dt_save=dt_save, psi0=psi0, rtol=rtol, atol=atol,
        max_steps=max_steps)
    model, params = model_and_params(model, params)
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
    t_final = _checked_t_final(profile, t_final)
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
    chunk_size = _checked_chunk_size(model, chunk_size, n_lanes, n_save, len(kept), dt)
    psi0 = float(check_psi0(psi0))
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
