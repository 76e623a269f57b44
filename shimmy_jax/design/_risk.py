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

import dataclasses
import hashlib
import math
import time
import warnings
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from .. import _interrupts
from .._errors import ArgumentError, Terminated
from ..models import GearModel
from ..models._params import G_STANDARD, Parameters
from ..simulation import _sweep as _store
from ._uncertain import Uncertain, draw_uniforms

__all__ = ["RiskResult", "risk", "wilson_interval", "SobolAccumulator", "sobol_first_order", "MEASURES",
           "draw_params"]

MEASURES = ("stability", "amplitude")
FORMAT_VERSION = 1
Z95 = 1.959963984540054
"""The standard normal quantile of 0.975 (two-sided 95 % interval)."""
DEFAULT_CHUNK = {"stability": 8192, "amplitude": 64}
"""Samples per chunk: the stability measure is vectorised (8192 x 100 speeds is about 1 s and 0.3 GB
here); each amplitude sample costs one solve per speed."""
_FIELDS = ("unstable", "margin", "u", "failed")
_META = "risk_meta.json"


# ----- statistics ---------------------------------------------------------------------------------
def wilson_interval(k, n, z: float = Z95) -> tuple[np.ndarray, np.ndarray]:
    """Wilson score interval of a binomial proportion k / n (two-sided, z = 1.96 for 95 %).

    Returns:
        (low, high), arrays of the shape of `k`.
    """
    k = np.asarray(k, np.float64)
    n = float(n)
    p = k / n
    z2 = z * z
    centre = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = z * np.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / (1 + z2 / n)
    # At k = 0 (k = n) the lower (upper) end is 0 (1) exactly; round-off would leave 1e-17.
    low = np.where(k == 0, 0.0, np.clip(centre - half, 0.0, 1.0))
    high = np.where(k == n, 1.0, np.clip(centre + half, 0.0, 1.0))
    return low, high


class SobolAccumulator:
    """Running sums for first-order Sobol indices from given data (inputs as uniforms u in (0, 1)).

    Args:
        k: number of inputs.
        bins: equal-probability bins per input.
    """

    def __init__(self, k: int, bins: int = 32):
        if int(bins) != bins or bins < 2:
            raise ArgumentError("bins", bins, "an integer >= 2")
        self.k, self.bins = int(k), int(bins)
        self.count = np.zeros((self.k, self.bins))
        self.s1 = np.zeros((self.k, self.bins))
        self.s2 = np.zeros((self.k, self.bins))
        self.shift = None  # Y is accumulated relative to its first value (round-off of the sums)

    def add(self, u, y) -> None:
        """Adds samples: u of shape (m, k) in (0, 1), y of shape (m,); non-finite y are left out."""
        u = np.asarray(u, np.float64).reshape(-1, self.k)
        y = np.asarray(y, np.float64).reshape(-1)
        keep = np.isfinite(y)
        u, y = u[keep], y[keep]
        if y.size == 0:
            return
        if self.shift is None:
            self.shift = float(y[0])
        y = y - self.shift
        b = np.minimum((u * self.bins).astype(np.int64), self.bins - 1)
        for i in range(self.k):
            self.count[i] += np.bincount(b[:, i], minlength=self.bins)
            self.s1[i] += np.bincount(b[:, i], weights=y, minlength=self.bins)
            self.s2[i] += np.bincount(b[:, i], weights=y * y, minlength=self.bins)

    def indices(self) -> np.ndarray:
        """First-order indices, shape (k,), clipped to [0, 1]; NaN where Y has no variance or too few samples."""
        n = self.count[0].sum() if self.k else 0.0
        if n < 2 * self.bins:
            return np.full(self.k, np.nan)
        total_mean = self.s1[0].sum() / n
        total_var = self.s2[0].sum() / n - total_mean**2
        out = np.full(self.k, np.nan)
        if not total_var > 1e-300:
            return out
        for i in range(self.k):
            nb = self.count[i]
            has = nb > 0
            mean_b = np.where(has, self.s1[i] / np.where(has, nb, 1), 0.0)
            between = np.sum(nb * (mean_b - total_mean) ** 2) / n
            within = np.where(nb > 1, (self.s2[i] - nb * mean_b**2) / np.maximum(nb - 1, 1), 0.0)
            bias = np.sum(within * (1 - nb / n)) / n
            out[i] = min(1.0, max(0.0, (between - bias) / total_var))
        return out


def sobol_first_order(u, y, bins: int = 32) -> np.ndarray:
    """First-order Sobol indices of y from samples of independent inputs given as uniforms u (m, k).

    For inputs x_i = F_i^-1(u_i) with continuous F_i, the index of x_i equals that of u_i; see
    `SobolAccumulator` for the estimator.
    """
    u = np.asarray(u, np.float64)
    acc = SobolAccumulator(u.shape[1], bins)
    acc.add(u, y)
    return acc.indices()


# ----- samples ------------------------------------------------------------------------------------
def draw_params(params: Parameters, uncertain: list[Uncertain], u, *, load_rule: bool = False,
                g: float = G_STANDARD, first_sample: int = 0) -> Parameters:
    """The parameter sets of uniforms u (m, k): `params` with each uncertain key drawn; fields of shape (m,)."""
    cls = type(params)
    values = {d.key: d.values(u[:, i], cls, first_sample) for i, d in enumerate(uncertain)}
    m = u.shape[0]
    fields = {k: np.broadcast_to(np.asarray(getattr(params, k), np.float64), (m,)) for k in params.keys()}
    fields.update(values)
    if load_rule:
        fields["F_z"] = fields["M_s"] * g
    return cls(**{k: jnp.asarray(v) for k, v in fields.items()})


def nominal(params: Parameters, uncertain: list[Uncertain], *, load_rule: bool = False,
            g: float = G_STANDARD) -> Parameters:
    """`params` with every uncertain key at its distribution's median (and F_z = M_s g with `load_rule`)."""
    p = params.replace(**{d.key: d.median for d in uncertain})
    return p.with_load_rule(g) if load_rule else p


# ----- result -------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class RiskResult:
    """The probability of shimmy against speed under parameter uncertainty.

    Attributes:
        speeds_mps: the speeds, m/s, shape (n_v,).
        p_unstable: the fraction of samples that shimmy at each speed.
        ci95_low, ci95_high: its 95 % Wilson score interval.
        unstable_counts: samples that shimmy at each speed.
        samples: samples used (N).
        p_any: the fraction of samples that shimmy somewhere on the speed grid, with `p_any_ci95`.
        drivers: {key: first-order Sobol index of the margin} (NaN where undefined).
        drivers_measure: what the indices are of, in words.
        drivers_speed_mps: V* for the stability measure (None for amplitude).
        failed: samples whose equilibrium solve (stability) or some run (amplitude) failed; they are
            counted as shimmying.
        stopped_by: "samples" (N reached), "target_ci" (the widest interval fell below the target) or
            "max_samples" (the target was not reached within `max_samples`).
        settings: the run's settings (those of its chunk store).
        run_s, compile_s: wall times, s (compile: the first chunk's extra time, an estimate).
    """

    speeds_mps: np.ndarray
    p_unstable: np.ndarray
    ci95_low: np.ndarray
    ci95_high: np.ndarray
    unstable_counts: np.ndarray
    samples: int
    p_any: float
    p_any_ci95: tuple[float, float]
    drivers: dict
    drivers_measure: str
    drivers_speed_mps: float | None
    failed: int
    stopped_by: str
    settings: dict
    run_s: float
    chunks_computed: int
    chunks_reused: int

    @property
    def widest_ci(self) -> float:
        return float(np.max(self.ci95_high - self.ci95_low))

    def to_json_dict(self) -> dict:
        """The command line's `--json` object."""
        return {"speeds_mps": self.speeds_mps.tolist(), "p_unstable": self.p_unstable.tolist(),
                "ci95_low": self.ci95_low.tolist(), "ci95_high": self.ci95_high.tolist(),
                "samples": int(self.samples), "drivers": {k: float(v) for k, v in self.drivers.items()}}

    def summary(self) -> str:
        i = int(np.argmax(self.p_unstable))
        ranked = sorted(self.drivers.items(), key=lambda kv: -np.nan_to_num(kv[1], nan=-1.0))
        drv = ", ".join(f"{k} {v:.3g}" for k, v in ranked) or "none"
        return (f"risk: {self.samples} samples x {self.speeds_mps.size} speeds; p_unstable peaks at "
                f"{self.p_unstable[i]:.4g} [{self.ci95_low[i]:.4g}, {self.ci95_high[i]:.4g}] at "
                f"{self.speeds_mps[i]:.4g} m/s; shimmy somewhere in the range {self.p_any:.4g}; drivers (first-order "
                f"Sobol of {self.drivers_measure}): {drv}; {self.failed} failed samples; run {self.run_s:.3g} s "
                f"({self.chunks_computed} chunks computed, {self.chunks_reused} reused)")


# ----- measures -----------------------------------------------------------------------------------
@eqx.filter_jit
def _abscissa_speeds(model, params, speeds):
    from ..analysis._stability import spectral_abscissa

    return jax.vmap(lambda v: spectral_abscissa(model, params, v))(speeds)


def _worst_nominal_speed(model, nom, speeds) -> float:
    """The grid speed where the nominal set has its largest max Re lambda, m/s."""
    absc = np.asarray(_abscissa_speeds(model, nom, jnp.asarray(speeds)))
    return float(speeds[int(np.nanargmax(absc))])


@eqx.filter_jit
def _abscissa_batch(model, params, v):
    from ..analysis._stability import spectral_abscissa

    return jax.vmap(lambda p: spectral_abscissa(model, p, v))(params)


def _abscissa_at(model, params, v, devices=None):
    """max Re lambda of every set of a flat batch at one speed v (m/s), 1/s; shared among `devices`."""
    from ..analysis._hurwitz import map_devices

    return map_devices(lambda p, vv: _abscissa_batch(model, p, vv), params, np.float64(v), devices=devices)


def _chunk_stability(model, params, speeds, v_star, devices=None):
    from ..analysis._hurwitz import unstable_grid

    # On a helper thread, waited on in slices (`_interrupts.call`): an interrupt stops the chunk at once.
    unstable, ok = _interrupts.call(unstable_grid, model, params, speeds, devices)
    margin = _interrupts.call(_abscissa_at, model, params, v_star, devices)
    return unstable, margin, ~ok


def _chunk_amplitude(model, params, speeds, limit, sweep_options, devices=None):
    from ..simulation._sweep import sweep

    if devices is not None:
        sweep_options = dict(sweep_options, devices=devices)
    res = sweep(params, speeds, model=model, progress=False, **sweep_options)
    amp = res.amplitude_rad[:, 0, :].T  # (m, n_v)
    status = res.status[:, 0, :].T
    diverged = status == 3
    failed_other = (status != 0) & ~diverged
    unstable = (np.nan_to_num(amp, nan=0.0) > limit) | diverged | failed_other
    cap = float(model.bounds.get(model.angle, np.pi / 2))
    margin = np.nanmax(np.where(diverged, cap, np.where(np.isfinite(amp), amp, np.nan)), axis=1) \
        if amp.size else np.zeros(0)
    return unstable, margin, np.any(failed_other, axis=1)


# ----- the run ------------------------------------------------------------------------------------
MAX_SAMPLES = 10**9
"""The most samples one call draws: 10^9 samples x 100 speeds of the stability measure take about two days on
this project's 2-core machine (10^5 in 16 s, docs/performance.md); more is a mistake, not a study."""


def _check_int(name, value, lo, hi=None):
    bad = isinstance(value, bool) or not isinstance(value, (int, np.integer))
    if bad or value < lo or (hi is not None and value > hi):
        raise ArgumentError(name, value, f"an integer >= {lo}" + ("" if hi is None else f" and <= {hi}"))
    return int(value)


def risk(
    model: GearModel,
    params: Parameters | None,
    uncertain: list[Uncertain],
    speeds,
    *,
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
    from ..analysis._stability import _check_params

    if not isinstance(model, GearModel):
        raise ArgumentError("model", type(model).__name__, "a GearModel instance (e.g. shimmy_jax.NLG5())")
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
    v = np.atleast_1d(model.check_speed(speeds, "speeds")).astype(np.float64)
    if v.ndim != 1 or v.size < 1 or np.any(v <= 0) or np.any(np.diff(v) <= 0):
        raise ArgumentError("speeds", speeds, "a 1-D increasing array of speeds > 0 (m/s)")
    samples = _check_int("samples", samples, 1, MAX_SAMPLES)
    seed = _check_int("seed", seed, 0, 2**32 - 1)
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
    else:
        if limit is not None:
            raise ArgumentError("limit", limit, "None with measure 'stability' (a limit is for 'amplitude')")
        if sweep_options:
            raise ArgumentError("sweep_options", sweep_options, "None with measure 'stability'")
    chunk_size = _check_int("chunk_size", DEFAULT_CHUNK[measure] if chunk_size is None else chunk_size, 1)
    if target_ci is not None and not (isinstance(target_ci, (int, float)) and 0 < target_ci < 1):
        raise ArgumentError("target_ci", target_ci, "a width 0 < target_ci < 1 of the 95 % interval")
    if target_ci is not None:  # the cap of the draws that --target-ci adds (none without it)
        max_samples = _check_int("max_samples", max_samples, samples)

    devices = list(jax.devices() if devices is None else devices)
    if not devices or not all(isinstance(d, jax.Device) for d in devices):
        raise ArgumentError("devices", devices, "a non-empty list of JAX devices (jax.devices())")
    if measure == "amplitude" and "devices" in sweep_options:
        raise ArgumentError("sweep_options", "devices", "no devices entry (pass risk's own devices argument)")

    nom = nominal(params, uncertain, load_rule=load_rule)
    v_star = _worst_nominal_speed(model, nom, v) if measure == "stability" else None
    n_v, k = v.size, len(uncertain)
    width = -(-n_v // 8)
    settings = {
        "format": FORMAT_VERSION, "shimmy_jax_version": _store._version(), "model": model.name,
        "variant": getattr(model, "variant", ""), "params": _store._param_fingerprint(params),
        "uncertain": [d.spec() for d in uncertain], "load_rule": bool(load_rule), "seed": seed,
        "speeds_sha256": hashlib.sha256(v.tobytes()).hexdigest(), "n_speeds": int(n_v),
        "speed_range_mps": [float(v[0]), float(v[-1])], "measure": measure, "limit_rad": limit,
        "sweep": {kk: _store._runway_settings(vv) if kk == "runway" else vv
                  for kk, vv in sorted((sweep_options or {}).items())} or None,
        "chunk_size": chunk_size, "drivers_speed_mps": v_star,
    }

    out_path = None if out_dir is None else Path(out_dir)
    lock = None
    if out_path is not None:
        if out_path.exists() and not out_path.is_dir():
            raise ArgumentError("out_dir", str(out_path), "a directory (this path is a file)")
        out_path.mkdir(parents=True, exist_ok=True)
        lock = _store._acquire_lock(out_path)
        try:
            if overwrite:
                _store._clear_out_dir(out_path, _META)
            _store._open_out_dir(out_path, settings, _META)
        except BaseException:
            lock.close()
            raise
    owner = _store._settings_digest(settings)
    shapes = {"unstable": (chunk_size, width), "margin": (chunk_size,), "u": (chunk_size, k), "failed": (chunk_size,)}

    counts = np.zeros(n_v, np.int64)
    any_count = 0
    failed = 0
    acc = SobolAccumulator(k, bins)
    used = 0
    computed = reused = 0
    rejected = []
    total = -(-samples // chunk_size)
    bar = tqdm(total=None if target_ci is not None else total, desc="risk chunks", unit="chunk",
               disable=not progress, leave=False)

    def chunk(c):
        nonlocal computed, reused
        path = None if out_path is None else _store._chunk_path(out_path, c)
        if path is not None and path.exists():
            data = _store._load_chunk(path, chunk_size, owner, _FIELDS, shapes)
            if data is not None:
                reused += 1
                return data
            rejected.append(path.name)
        u = draw_uniforms(seed, c, chunk_size, k)
        batch = draw_params(params, uncertain, u, load_rule=load_rule, first_sample=c * chunk_size)
        if measure == "stability":
            unstable, margin, bad = _chunk_stability(model, batch, v, v_star, devices)
        else:
            unstable, margin, bad = _chunk_amplitude(model, batch, v, float(limit), sweep_options, devices)
        data = {"unstable": np.packbits(unstable.astype(bool), axis=1), "margin": np.asarray(margin, np.float64),
                "u": u, "failed": np.asarray(bad, bool)}
        if path is not None:
            _store._write_atomic(path, lambda fh, d=data: np.savez(fh, sha256=_store._digest(d, _FIELDS),
                                                                   settings_sha256=owner, **d))
        computed += 1
        return data

    def take(data, lo, hi):
        nonlocal any_count, failed
        un = np.unpackbits(data["unstable"][lo:hi], axis=1, count=n_v).astype(bool)
        counts[:] += un.sum(axis=0)
        any_count += int(np.any(un, axis=1).sum())
        failed += int(data["failed"][lo:hi].sum())
        acc.add(data["u"][lo:hi], data["margin"][lo:hi])

    t0 = time.perf_counter()
    stopped_by = "samples"
    partial = None  # (chunk index, data, rows taken) of a chunk used only in part
    try:
        c = 0
        while used < samples:
            data = chunk(c)
            rows = min(chunk_size, samples - used)
            take(data, 0, rows)
            used += rows
            if rows < chunk_size:
                partial = (c, data, rows)
            c += 1
            bar.update(1)
        if target_ci is not None:
            while True:
                lo, hi = wilson_interval(counts, used)
                if float(np.max(hi - lo)) <= target_ci:
                    stopped_by = "target_ci"
                    break
                if used >= max_samples:
                    stopped_by = "max_samples"
                    break
                if partial is not None:  # finish the chunk used in part first
                    pc, data, rows = partial
                    extra = min(chunk_size - rows, max_samples - used)
                    take(data, rows, rows + extra)
                    used += extra
                    partial = (pc, data, rows + extra) if rows + extra < chunk_size else None
                    continue
                data = chunk(c)
                rows = min(chunk_size, max_samples - used)
                take(data, 0, rows)
                used += rows
                if rows < chunk_size:
                    partial = (c, data, rows)
                c += 1
                bar.update(1)
    except (KeyboardInterrupt, Terminated) as exc:  # (with target_ci the number of chunks is open)
        raise _store._stopped(exc, "risk", computed + reused, total, out_path, show_total=False) from None
    finally:
        bar.close()
        if lock is not None:
            lock.close()
    run_s = time.perf_counter() - t0
    if rejected:
        warnings.warn(f"risk: {len(rejected)} chunk file(s) in {out_path} were damaged or belonged to a run with "
                      f"other settings ({rejected[0]}): they were recomputed", RuntimeWarning, stacklevel=2)

    p = counts / used
    lo, hi = wilson_interval(counts, used)
    a_lo, a_hi = wilson_interval(np.array([any_count]), used)
    idx = acc.indices()
    if measure == "stability":
        what = f"max Re lambda (1/s) at the worst nominal speed V* = {v_star:.6g} m/s"
    else:
        what = "the largest steady amplitude over the speed grid (rad)"
    return RiskResult(
        speeds_mps=v, p_unstable=p, ci95_low=lo, ci95_high=hi, unstable_counts=counts, samples=int(used),
        p_any=any_count / used, p_any_ci95=(float(a_lo[0]), float(a_hi[0])),
        drivers={d.key: float(x) for d, x in zip(uncertain, idx)}, drivers_measure=what, drivers_speed_mps=v_star,
        failed=failed, stopped_by=stopped_by, settings=settings, run_s=run_s, chunks_computed=computed,
        chunks_reused=reused,
    )


# ----- design under uncertainty -------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class RiskTuneResult:
    """The smallest nominal C_psi whose probability of shimmy over the speed range stays below `max_risk`.

    Attributes:
        C_psi: the nominal torsional damping found, N m s/rad.
        p_shimmy: the exact Monte Carlo estimate at C_psi: the fraction of `samples` sets that shimmy
            (unstable straight run) at some grid speed, with its 95 % Wilson interval `ci95`.
        samples: sets of the Monte Carlo check.
        max_risk: the level asked for.
        verified: True when the Wilson interval's upper end is <= max_risk (the answer is below the
            level at 95 % confidence); False when only the estimate is (more samples would decide).
        surrogate_C_psi: where the smooth surrogate reached the level (the start of the exact search).
        surrogate_log: one dict per surrogate iteration (C_psi, log p_smooth, its derivative).
        evaluations: (C_psi, p_shimmy) of every exact Monte Carlo evaluation.
        converged: False when even the upper bound of C_psi is above the level.
        message: what happened, in words.
        params: the nominal set with the C_psi found.
    """

    C_psi: float
    p_shimmy: float
    ci95: tuple[float, float]
    samples: int
    max_risk: float
    verified: bool
    surrogate_C_psi: float
    surrogate_log: list
    evaluations: list
    converged: bool
    message: str
    params: Parameters

    def to_json_dict(self) -> dict:
        return {"C_psi": self.C_psi, "p_shimmy": self.p_shimmy, "ci95_low": self.ci95[0], "ci95_high": self.ci95[1],
                "samples": self.samples, "max_risk": self.max_risk, "verified": self.verified,
                "surrogate_C_psi": self.surrogate_C_psi, "converged": self.converged}

    def summary(self) -> str:
        return (f"tune-damper (risk): C_psi = {self.C_psi:.6g} N m s/rad; probability of shimmy {self.p_shimmy:.4g} "
                f"(95 % interval {self.ci95[0]:.3g}-{self.ci95[1]:.3g}, {self.samples} samples) against the level "
                f"{self.max_risk:g}: {'verified' if self.verified else 'NOT verified at 95 %'}; surrogate start "
                f"{self.surrogate_C_psi:.6g}; {self.message}")


@eqx.filter_jit
def _surrogate(model, batch, c_scale, u, speeds, soft_v, soft_p):
    """log of the smooth probability mean_i sigmoid(softmax_V max Re lambda_i / soft_p), and its u-derivative."""
    from ..analysis._stability import spectral_abscissa

    def f(u):
        p = eqx.tree_at(lambda q: q.C_psi, batch, c_scale * jnp.exp(u))
        a = jax.vmap(lambda q: jax.vmap(lambda v: spectral_abscissa(model, q, v))(speeds))(p)  # (M, S)
        # A soft maximum over speed, between max - soft_v log S and max: never above the true maximum.
        m = soft_v * (jax.scipy.special.logsumexp(a / soft_v, axis=1) - jnp.log(a.shape[1]))
        return jnp.log(jnp.mean(jax.nn.sigmoid(m / soft_p)))

    return jax.value_and_grad(f)(u)


def tune_damper_risk(
    model: GearModel,
    params: Parameters,
    uncertain: list[Uncertain],
    v_min: float = 1.0,
    v_max: float = 80.0,
    *,
    max_risk: float = 1e-3,
    samples: int = 10_000,
    seed: int = 0,
    load_rule: bool = False,
    c_bounds: tuple[float, float] = (0.1, 2000.0),
    n_speeds: int = 100,
    surrogate_samples: int = 256,
    surrogate_speeds: int = 40,
    soft_v: float = 0.05,
    soft_p: float = 0.02,
    rtol_c: float = 1e-3,
    criterion: str = "upper",
) -> RiskTuneResult:
    """The smallest nominal C_psi whose probability of shimmy anywhere in [v_min, v_max] is at most `max_risk`.

    "Shimmy" is an unstable straight run at some speed of an `n_speeds` grid. An uncertain C_psi is a
    tolerance around the nominal: its draws are scaled by C_psi / median. Two phases:

    1. **Smooth surrogate** on `surrogate_samples` fixed sets and a `surrogate_speeds` grid:
       p_smooth(C) = mean_i sigmoid(m_i / soft_p), m_i a soft maximum over speed (scale `soft_v`) of
       max Re lambda; safeguarded Newton steps on log p_smooth(C) = log max_risk in log C, the
       derivative by `jax.grad` through the eigenvalues.
    2. **Exact Monte Carlo**: from the surrogate's answer, bracket and bisect C (to `rtol_c`) on the
       number of `samples` sets (seed `seed`, the Routh-Hurwitz grid) that shimmy: the smallest C whose
       95 % Wilson interval lies below max_risk (`criterion="upper"`, the default: the level holds at 95 %
       confidence; it needs samples >= 3.84 / max_risk) or whose estimate is at most max_risk
       (`criterion="estimate"`).

    `soft_p` (1/s) must be well below the least damping of the modes that never go unstable (the
    lateral bending mode of nlg5 sits near -0.5 1/s): sigmoid(-0.5 / 0.02) = 1.4e-11 is the surrogate's floor.

    Raises:
        ArgumentError: for bad arguments (named); ParameterError when a draw leaves a key's range.
    """
    from ..analysis._hurwitz import unstable_grid
    from ..analysis._stability import _check_params, check_speed_range

    params = _check_params(model, params)
    if "C_psi" not in params.INFO:
        raise ArgumentError("model", model.name, "a model with a torsional damping C_psi")
    v_min, v_max = check_speed_range(v_min, v_max)
    if not (isinstance(max_risk, (int, float)) and 0 < max_risk < 1):
        raise ArgumentError("max_risk", max_risk, "a probability 0 < max_risk < 1")
    if criterion not in ("upper", "estimate"):
        raise ArgumentError("criterion", criterion, "'upper' (Wilson 95 % upper end <= max_risk) or 'estimate'")
    c_lo, c_hi = (float(x) for x in c_bounds)
    if not 0 < c_lo < c_hi:
        raise ArgumentError("c_bounds", c_bounds, "0 < lower < upper (N m s/rad)")
    samples = _check_int("samples", samples, 1, MAX_SAMPLES)
    seed = _check_int("seed", seed, 0, 2**32 - 1)
    uncertain = list(uncertain or [])
    if not uncertain:
        raise ArgumentError("uncertain", uncertain, "a non-empty list of Uncertain distributions")
    for d in uncertain:
        d.check_against(type(params))
    if load_rule and any(d.key == "F_z" for d in uncertain):
        raise ArgumentError("load_rule", load_rule, "False when F_z is uncertain (the rule sets F_z = M_s g)")
    c_dist = next((d for d in uncertain if d.key == "C_psi"), None)
    c_median = c_dist.median if c_dist is not None else None
    others = [d for d in uncertain if d.key != "C_psi"]
    k = len(uncertain)

    def batch_for(u, m):
        """Sets for uniforms u with C_psi at 1 (a tolerance factor or 1) times the design value later."""
        b = draw_params(params, others, u[:, [i for i, d in enumerate(uncertain) if d.key != "C_psi"]],
                        load_rule=load_rule) if others else draw_params(params, [], u[:, :0], load_rule=load_rule)
        if c_dist is not None:
            factor = c_dist.ppf(u[:, [d.key for d in uncertain].index("C_psi")]) / c_median
        else:
            factor = np.ones(m)
        return b, factor

    # Shimmying samples allowed at the answer (checked before any solve).
    if criterion == "estimate":
        allowed = math.floor(max_risk * samples + 1e-9)
    else:  # the largest count whose Wilson upper end is <= max_risk (-1: none, more samples needed)
        counts = np.arange(0, int(max_risk * samples) + 2)
        fine = wilson_interval(counts, samples)[1] <= max_risk
        allowed = int(counts[fine].max()) if fine.any() else -1
    if allowed < 0:
        raise ArgumentError("samples", samples, f"at least {math.ceil(Z95**2 * (1 - max_risk) / max_risk)} samples "
                            f"for criterion 'upper' at max_risk = {max_risk:g} (the 95 % interval of zero shimmying "
                            "samples must lie below it)")
    # ----- 1. smooth surrogate ---------------------------------------------------------------------
    u_s = draw_uniforms(seed, 2**31, int(surrogate_samples), k)  # a stream apart from the exact check's chunks
    b_s, f_s = batch_for(u_s, int(surrogate_samples))
    sp = jnp.linspace(v_min, v_max, int(surrogate_speeds))
    c0 = float(np.clip(float(params.C_psi), c_lo, c_hi)) if float(params.C_psi) > 0 else c_lo
    u, lo_u, hi_u = math.log(c0), math.log(c_lo), math.log(c_hi)
    known_lo = known_hi = None  # log C with p above / below the level
    target = math.log(max_risk)
    log = []
    for _ in range(30):
        g, dg = _surrogate(model, b_s, jnp.asarray(f_s), jnp.asarray(u), sp, soft_v, soft_p)
        g, dg = float(g) - target, float(dg)
        log.append({"C_psi": math.exp(u), "log_p_smooth": g + target, "dlogp_dlogC": dg})
        if not math.isfinite(g):
            break
        if g > 0:
            known_lo = u
        else:
            known_hi = u
        if abs(g) < 0.05 or (known_lo is not None and known_hi is not None and known_hi - known_lo < 1e-3):
            break
        step = u - g / dg if (math.isfinite(dg) and dg < 0) else None
        a = known_lo if known_lo is not None else lo_u
        b = known_hi if known_hi is not None else hi_u
        if step is None or not a < step < b:
            if known_lo is not None and known_hi is not None:
                step = 0.5 * (known_lo + known_hi)
            else:
                step = u + (math.log(2.0) if g > 0 else -math.log(2.0))
        u = min(hi_u, max(lo_u, u + max(-math.log(4.0), min(math.log(4.0), step - u))))  # at most x4 per step
        if (u == hi_u and known_lo == hi_u) or (u == lo_u and known_hi == lo_u):
            break
    c_s = math.exp(u)

    # ----- 2. exact Monte Carlo ------------------------------------------------------------------
    chunk = DEFAULT_CHUNK["stability"]
    speeds = np.linspace(v_min, v_max, int(n_speeds))
    parts = []
    for c in range(-(-samples // chunk)):
        m = min(chunk, samples - c * chunk)
        uu = draw_uniforms(seed, c, chunk, k)[:m]
        parts.append(batch_for(uu, m))
    evaluations = []
    cache = {}

    def p_exact(cval):
        if cval in cache:
            return cache[cval]
        info = params.INFO["C_psi"]
        from ..models._params import check_value

        n_any = 0
        for b, factor in parts:
            cv = cval * factor
            try:
                check_value("C_psi", cv, info.kind, info.unit, info.low, info.high)
            except Exception as exc:
                raise ArgumentError("c_bounds", c_bounds, "bounds whose scaled C_psi draws stay in C_psi's range",
                                    f"C_psi = {cval:.6g} makes a draw {exc}") from None
            un, ok = unstable_grid(model, eqx.tree_at(lambda q: q.C_psi, b, jnp.asarray(cv)), speeds)
            n_any += int(np.any(un, axis=1).sum())
        cache[cval] = n_any
        evaluations.append((cval, n_any / samples))
        return n_any

    ok = lambda cval: p_exact(cval) <= allowed  # noqa: E731
    lo = hi = float(np.clip(c_s, c_lo, c_hi))
    converged = True
    if ok(hi):
        while lo > c_lo:
            lo = max(c_lo, lo / 1.25)
            if not ok(lo):
                break
            hi = lo
        else:
            lo = None
    else:
        while not ok(hi):
            if hi >= c_hi:
                converged = False
                break
            lo, hi = hi, min(c_hi, hi * 1.25)
    if converged and lo is not None and ok(lo):
        lo = None  # the lower bound is below the level already
    if converged and lo is not None:
        while hi - lo > rtol_c * hi:
            mid = 0.5 * (lo + hi)
            if ok(mid):
                hi = mid
            else:
                lo = mid
    n_any = p_exact(hi)
    low, high = wilson_interval(np.array([n_any]), samples)
    if not converged:
        msg = f"even C_psi = {c_hi:.6g} N m s/rad (the upper bound) shimmies in {n_any} of {samples} samples"
    elif lo is None:
        msg = f"the lower bound C_psi = {c_lo:.6g} N m s/rad is already below the level: the bound is active"
    else:
        msg = f"smallest C_psi bracketed in [{lo:.6g}, {hi:.6g}] N m s/rad; the end below the level is returned"
    return RiskTuneResult(
        C_psi=hi, p_shimmy=n_any / samples, ci95=(float(low[0]), float(high[0])), samples=samples,
        max_risk=float(max_risk), verified=bool(converged and high[0] <= max_risk), surrogate_C_psi=c_s,
        surrogate_log=log, evaluations=evaluations, converged=converged, message=msg,
        params=params.replace(C_psi=hi))
