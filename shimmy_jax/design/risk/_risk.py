"""Shimmy risk under parameter uncertainty: the probability of shimmy against speed, and what drives it.

`risk` draws N parameter sets from independent distributions of some keys (`shimmy_jax.design._uncertain`),
and estimates at every speed of a grid

    p_unstable(V) = (number of sets that shimmy at V) / N,

with its 95 % Wilson score interval. "Shimmy" is one of two measures:

* ``"stability"`` (default): the straight run is unstable at V (max Re lambda of the linearised
  equations > 0), decided for every set and speed from the characteristic polynomial by the
  Routh-Hurwitz criterion (`shimmy_jax.analysis._hurwitz`): no eigenvalues, 10^5 sets x 100 speeds in
  seconds.
* ``"amplitude"``: the steady amplitude of a run from the sweep engine (`shimmy_jax.sweep`, any
  runway) exceeds `limit` (rad). A run that leaves the model's bounds (diverged) exceeds it; a
  run that fails otherwise (step limit) is counted as exceeding it too (conservative) and reported.

**Drivers.** The uncertain keys are ranked by first-order Sobol indices
S_i = Var(E[Y | X_i]) / Var(Y), estimated from the same samples (no extra design), of a
continuous margin Y:

* stability: Y = max Re lambda at the *worst nominal speed* V*: the grid speed where the nominal
  set (every uncertain key at its median) has its largest max Re lambda (one eigen-decomposition
  per sample at V*);
* amplitude: Y = the largest steady amplitude over the speed grid.

The estimator bins each key by its uniform u = F_i(x_i) in `bins` equal bins (equal probability),
takes the variance of the bin means of Y, and subtracts its sampling bias
sum_b s_b^2 (1 - n_b / N) / N (s_b^2: the variance of Y in bin b); it is computed from running sums,
so its memory does not grow with N. Indices are clipped to [0, 1]; they are null (NaN) when Y does not
vary.

**Chunks.** Samples are drawn in chunks of `chunk_size` (chunk k from the PRNG seeded by
(seed, k)); each chunk's per-sample results are kept in `out_dir` (the sweep's chunk store, with
its lock and digests), so an interrupted run resumes, a run with more samples reuses the chunks
of a smaller one, and memory stays flat in N (one chunk at a time, plus running sums).
"""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import jax
import numpy as np

from ..._checks import check_int
from ..._errors import ArgumentError
from ...models import GearModel
from ...models._convention import default_model, model_keyword
from ...models._params import Parameters
from ...simulation._memory import memory_limit_bytes
from ...simulation._settings import resolve_settings
from ...simulation.sweep._sweep import SWEEP_DEFAULTS
from .._uncertain import Uncertain
from ._chunks import _ChunkSource, _open_store, _run_chunks, _settings, _Tally
from ._measures import _worst_nominal_speed
from ._result import RiskResult
from ._samples import nominal
from ._stats import check_bins, wilson_interval

__all__ = ["risk", "check_risk_args", "MEASURES"]

MEASURES = ("stability", "amplitude")
DEFAULT_CHUNK = {"stability": 8192, "amplitude": 64}
"""Samples per chunk: the stability measure is vectorised (8192 x 100 speeds is about 1 s and 0.3 GB
here); each amplitude sample costs one solve per speed."""
MAX_SAMPLES = 10**9
"""The most samples one call draws: 10^9 samples x 100 speeds of the stability measure take about two days on
this project's 2-core machine (10^5 in 16 s, docs/performance.md); more is a mistake, not a study."""


# ----- argument checks ----------------------------------------------------------------------------
def _check_sets(model, params, uncertain, load_rule):
    """(params, uncertain): the single nominal set and the distributions, checked together and with the load rule."""
    from ...analysis._arguments import _check_params

    params = _check_params(model, params)
    if params.batch_shape != ():
        raise ArgumentError("params", f"batch shape {params.batch_shape}", "a single nominal parameter set")
    uncertain = list(uncertain or [])
    if not uncertain or not all(isinstance(d, Uncertain) for d in uncertain):
        raise ArgumentError("uncertain", uncertain, "a non-empty list of Uncertain distributions (parse_uncertain)")
    keys = [d.key for d in uncertain]
    if len(set(keys)) != len(keys):
        raise ArgumentError("uncertain", keys, "distributions of distinct keys")
    for d in uncertain:
        d.check_against(type(params))
    if load_rule:
        if not ("M_s" in params.INFO and "F_z" in params.INFO):
            raise ArgumentError("load_rule", load_rule, f"models with M_s and F_z (not '{model.name}')")
        if "F_z" in keys:
            raise ArgumentError("load_rule", load_rule, "False when F_z is uncertain (the rule sets F_z = M_s g)")
    return params, uncertain


def _check_speeds(model, speeds) -> np.ndarray:
    """The speed grid as a float64 array, m/s: 1-D, increasing, every speed > 0."""
    v = np.atleast_1d(model.check_speed(speeds, "speeds")).astype(np.float64)
    if v.ndim != 1 or v.size < 1 or np.any(v <= 0) or np.any(np.diff(v) <= 0):
        raise ArgumentError("speeds", speeds, "a 1-D increasing array of speeds > 0 (m/s)")
    return v


def _check_measure(measure, limit, sweep_options):
    """The sweep options of the measure (a copy for amplitude), with `limit` checked against the measure."""
    if measure not in MEASURES:
        raise ArgumentError("measure", measure, " or ".join(f"'{m}'" for m in MEASURES))
    if measure == "amplitude":
        if limit is None or not (isinstance(limit, (int, float)) and math.isfinite(limit) and limit > 0):
            raise ArgumentError("limit", limit, "an amplitude limit > 0 (rad) with measure 'amplitude'")
        sweep_options = dict(sweep_options or {})
        if sweep_options.get("realisations", 1) != 1:
            raise ArgumentError("sweep_options", sweep_options, "realisations = 1 (one runway per sample)")
        for bad in ("out_dir", "progress", "model", "keep", "overwrite"):
            if bad in sweep_options:
                raise ArgumentError("sweep_options", bad, "sweep arguments other than out_dir, progress, model, "
                                    "keep and overwrite (risk sets those)")
        settings = sweep_options.pop("settings", None)
        if settings is not None:  # its fields as the sweep's keywords (a keyword given beside it wins)
            values = resolve_settings(settings, {k: None for k in SWEEP_DEFAULTS})
            given = {k: v for k, v in zip(SWEEP_DEFAULTS, values) if v is not None}
            sweep_options = {**given, **sweep_options}
    else:
        if limit is not None:
            raise ArgumentError("limit", limit, "None with measure 'stability' (a limit is for 'amplitude')")
        if sweep_options:
            raise ArgumentError("sweep_options", sweep_options, "None with measure 'stability'")
    return sweep_options


def _check_target(target_ci, max_samples, samples):
    """`max_samples` checked (>= samples) when `target_ci` asks for more draws; as given without it."""
    if target_ci is not None and not (isinstance(target_ci, (int, float)) and 0 < target_ci < 1):
        raise ArgumentError("target_ci", target_ci, "a width 0 < target_ci < 1 of the 95 % interval")
    if target_ci is not None:  # the cap of the draws that --target-ci adds (none without it)
        max_samples = check_int("max_samples", max_samples, samples)
    return max_samples


def _check_devices(devices, measure, sweep_options) -> list:
    """The JAX devices to share each chunk among (default: all of `jax.devices()`)."""
    devices = list(jax.devices() if devices is None else devices)
    if not devices or not all(isinstance(d, jax.Device) for d in devices):
        raise ArgumentError("devices", devices, "a non-empty list of JAX devices (jax.devices())")
    if measure == "amplitude" and "devices" in sweep_options:
        raise ArgumentError("sweep_options", "devices", "no devices entry (pass risk's own devices argument)")
    return devices


def _check_chunk_memory(model, chunk_size, measure, v, uncertain, params) -> None:
    """Refuses a chunk whose working memory would exceed `memory_limit_bytes()` (before any file or draw)."""
    n = model.n_states
    k = len(params.keys())
    # stability: the linearised matrices (n_states^2) at the Chebyshev nodes of the Hessenberg reduction and
    # their copies, taken as 64 n^2 floats, and the speed grid's verdicts; amplitude: the sweep's lanes
    # (one run per speed: state, results, chunk rows, ~400 B) and the batch of sets.
    per_sample = 8.0 * (64 * n * n + 4 * v.size + 2 * k) if measure == "stability" else \
        400.0 * v.size + 8.0 * (2 * k + len(uncertain))
    need, limit = chunk_size * per_sample, memory_limit_bytes()
    if need > limit:
        raise ArgumentError("chunk_size", chunk_size, f"a chunk needing at most {limit / 2**30:.3g} GiB (half of "
                            f"this machine's memory): at most {int(limit // per_sample)} samples here",
                            f"estimated {need / 2**30:.3g} GiB for {chunk_size} samples x {v.size} speeds")


def check_risk_args(params, uncertain, speeds, *, model=None, samples=10_000, seed=0, measure="stability", limit=None,
                    load_rule=False, sweep_options=None, chunk_size=None, target_ci=None, max_samples=10_000_000,
                    bins=32, devices=None) -> tuple:
    """Every argument of `risk` checked (the same refusals, before any file is touched or sample drawn).

    Returns:
        (params, uncertain, speeds, samples, seed, sweep_options, chunk_size, max_samples, bins, devices),
        checked and filled in.
    """
    model = default_model(model)
    params, uncertain = _check_sets(model, params, uncertain, load_rule)
    v = _check_speeds(model, speeds)
    samples = check_int("samples", samples, 1, MAX_SAMPLES)
    seed = check_int("seed", seed, 0, 2**32 - 1)
    sweep_options = _check_measure(measure, limit, sweep_options)
    chunk_size = check_int("chunk_size", DEFAULT_CHUNK[measure] if chunk_size is None else chunk_size, 1)
    _check_chunk_memory(model, chunk_size, measure, v, uncertain, params)
    max_samples = _check_target(target_ci, max_samples, samples)
    bins = check_bins(bins)  # here, not first in `_Tally`: a bad value must touch no file of `out_dir`
    devices = _check_devices(devices, measure, sweep_options)
    return params, uncertain, v, samples, seed, sweep_options, chunk_size, max_samples, bins, devices


# ----- the run ------------------------------------------------------------------------------------
@model_keyword
def risk(
    params: Parameters | None,
    uncertain: list[Uncertain],
    speeds,
    *,
    model: GearModel | None = None,
    samples: int = 10_000,
    seed: int = 0,
    measure: str = "stability",
    limit: float | None = None,
    load_rule: bool = False,
    sweep_options: dict | None = None,
    chunk_size: int | None = None,
    target_ci: float | None = None,
    max_samples: int = 10_000_000,
    bins: int = 32,
    out_dir: str | Path | None = None,
    overwrite: bool = False,
    progress: bool = True,
    devices=None,
) -> RiskResult:
    """The probability of shimmy against speed when some parameters follow distributions.

    Args:
        model: the gear model.
        params: the nominal parameter set (single); keys not in `uncertain` keep its values.
        uncertain: the distributions (`parse_uncertain`), at least one, keys distinct.
        speeds: the speed grid, m/s, 1-D, increasing, every speed > 0.
        samples: N, the number of parameter sets drawn (the first N of the seed's stream).
        seed: PRNG seed, 0 <= seed < 2**32.
        measure: "stability" (the straight run is unstable) or "amplitude" (a run's steady amplitude
            exceeds `limit`).
        limit: amplitude limit, rad (> 0; the amplitude measure only).
        load_rule: F_z = M_s g for every sample (the paper's load rule; M_s may be uncertain, F_z not).
        sweep_options: keyword arguments of `sweep` for the amplitude measure (runway, realisations=1,
            t_final, window, rtol, atol, psi0, strategy, ...).
        chunk_size: samples per chunk (default: 8192 for stability, 64 for amplitude). Part of the
            settings: the draws of a chunk depend on it.
        target_ci: keep drawing whole chunks after N until the widest 95 % interval is at most this
            (0 < target_ci < 1), or `max_samples` is reached.
        max_samples: the most samples `target_ci` may draw.
        bins: bins per key of the Sobol estimate.
        out_dir: chunk store: finished chunks are kept there and reused by a run with the same
            settings (any N); None keeps nothing.
        overwrite: start over in `out_dir` (its chunks are deleted once this run holds its lock).
        progress: a progress bar over chunks on stderr.
        devices: JAX devices to share each chunk's samples among, one call per device (default:
            all of `jax.devices()`; on CPU, JAX has one device unless `jax_num_cpu_devices` is set
            before it starts). Every sample is computed on its own: the counts do not depend on
            the devices, and chunks stored on one number of devices are reused on another.

    Returns:
        `RiskResult`.

    Raises:
        ArgumentError: for a bad argument (named, with its accepted range).
        ParameterError: when a draw leaves a key's valid range (key, value and sample named).
        SweepInterrupted: on SIGINT; the finished chunks are kept in `out_dir`.
    """
    model = default_model(model)
    params, uncertain, v, samples, seed, sweep_options, chunk_size, max_samples, bins, devices = check_risk_args(
        params, uncertain, speeds, model=model, samples=samples, seed=seed, measure=measure, limit=limit,
        load_rule=load_rule, sweep_options=sweep_options, chunk_size=chunk_size, target_ci=target_ci,
        max_samples=max_samples, bins=bins, devices=devices)
    nom = nominal(params, uncertain, load_rule=load_rule)
    v_star = _worst_nominal_speed(model, nom, v) if measure == "stability" else None
    settings = _settings(model, params, uncertain, v, load_rule=load_rule, seed=seed, measure=measure, limit=limit,
                         sweep_options=sweep_options, chunk_size=chunk_size, v_star=v_star)
    out_path, lock = _open_store(out_dir, settings, overwrite)
    source = _ChunkSource(model, params, uncertain, v, v_star, measure=measure, limit=limit,
                          sweep_options=sweep_options, load_rule=load_rule, seed=seed, chunk_size=chunk_size,
                          devices=devices, out_path=out_path, settings=settings)
    tally = _Tally(v.size, len(uncertain), bins)
    stopped_by, run_s = _run_chunks(source, tally, samples=samples, target_ci=target_ci, max_samples=max_samples,
                                    progress=progress, lock=lock)
    if source.rejected:
        warnings.warn(f"risk: {len(source.rejected)} chunk file(s) in {out_path} were damaged or belonged to a run "
                      f"with other settings ({source.rejected[0]}): they were recomputed", RuntimeWarning,
                      stacklevel=2)
    return _result(tally, source, uncertain, v, v_star, measure=measure, stopped_by=stopped_by, settings=settings,
                   run_s=run_s)


def _result(tally, source, uncertain, v, v_star, *, measure, stopped_by, settings, run_s) -> RiskResult:
    """The `RiskResult` of the samples tallied: proportions, Wilson intervals and driver indices."""
    used = tally.used
    p = tally.counts / used
    lo, hi = wilson_interval(tally.counts, used)
    a_lo, a_hi = wilson_interval(np.array([tally.any_count]), used)
    idx = tally.acc.indices()
    if measure == "stability":
        what = f"max Re lambda (1/s) at the worst nominal speed V* = {v_star:.6g} m/s"
    else:
        what = "the largest steady amplitude over the speed grid (rad)"
    return RiskResult(
        speeds_mps=v, p_unstable=p, ci95_low=lo, ci95_high=hi, unstable_counts=tally.counts, samples=int(used),
        p_any=tally.any_count / used, p_any_ci95=(float(a_lo[0]), float(a_hi[0])),
        drivers={d.key: float(x) for d, x in zip(uncertain, idx)}, drivers_measure=what, drivers_speed_mps=v_star,
        failed=tally.failed, stopped_by=stopped_by, settings=settings, run_s=run_s, chunks_computed=source.computed,
        chunks_reused=source.reused,
    )
