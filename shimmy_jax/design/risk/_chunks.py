"""The chunks of a risk run: its chunk store (settings, lock, digests), each chunk computed or reused, and the tally.

Chunk k holds the per-sample results of the samples drawn from the PRNG seeded by (seed, k); they are
kept in `out_dir` (the sweep's chunk store), so an interrupted run resumes and a run with more samples
reuses the chunks of a smaller one. The samples are taken in order, chunk by chunk, into running sums
(`_Tally`), so memory stays flat in N.
"""

from __future__ import annotations

import hashlib
import time
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from ..._errors import Terminated
from ...simulation.sweep import _store
from .._uncertain import draw_uniforms
from ._measures import _chunk_amplitude, _chunk_stability
from ._samples import draw_params
from ._stats import SobolAccumulator, wilson_interval

FORMAT_VERSION = 1
_FIELDS = ("unstable", "margin", "u", "failed")
_META = "risk_meta.json"


def _settings(model, params, uncertain, v, *, load_rule, seed, measure, limit, sweep_options, chunk_size,
              v_star) -> dict:
    """The run's settings: what its chunks depend on (the chunk store's identity)."""
    return {
        "format": FORMAT_VERSION, "shimmy_jax_version": _store._version(), "model": model.name,
        "variant": getattr(model, "variant", ""), "params": _store._param_fingerprint(params),
        "uncertain": [d.spec() for d in uncertain], "load_rule": bool(load_rule), "seed": seed,
        "speeds_sha256": hashlib.sha256(v.tobytes()).hexdigest(), "n_speeds": int(v.size),
        "speed_range_mps": [float(v[0]), float(v[-1])], "measure": measure, "limit_rad": limit,
        "sweep": {kk: _store._runway_settings(vv) if kk == "runway" else vv
                  for kk, vv in sorted((sweep_options or {}).items())} or None,
        "chunk_size": chunk_size, "drivers_speed_mps": v_star,
    }


def _open_store(out_dir, settings, overwrite):
    """(out_path, lock): the chunk store opened for `settings` and locked; (None, None) without `out_dir`."""
    if out_dir is None:
        return None, None
    out_path = Path(out_dir)
    return out_path, _store._open_store(out_path, settings, overwrite, _META)


class _ChunkSource:
    """Chunk c's per-sample results: loaded from the store when it holds them intact, else computed (and stored).

    Counts the chunks computed and reused, and names the chunk files rejected (damaged or of other settings).
    """

    def __init__(self, model, params, uncertain, v, v_star, *, measure, limit, sweep_options, load_rule, seed,
                 chunk_size, devices, out_path, settings):
        self.model, self.params, self.uncertain, self.v, self.v_star = model, params, uncertain, v, v_star
        self.measure, self.limit, self.sweep_options, self.load_rule = measure, limit, sweep_options, load_rule
        self.seed, self.chunk_size, self.devices, self.out_path = seed, chunk_size, devices, out_path
        self.owner = _store._settings_digest(settings)
        k = len(uncertain)
        self.shapes = {"unstable": (chunk_size, -(-v.size // 8)), "margin": (chunk_size,), "u": (chunk_size, k),
                       "failed": (chunk_size,)}
        self.computed = self.reused = 0
        self.rejected = []

    def get(self, c) -> dict:
        """Chunk c's data: unstable (bits packed along speed), margin, u and failed, one row per sample."""
        path = None if self.out_path is None else _store._chunk_path(self.out_path, c)
        if path is not None and path.exists():
            data = _store._load_chunk(path, self.chunk_size, self.owner, _FIELDS, self.shapes)
            if data is not None:
                self.reused += 1
                return data
            self.rejected.append(path.name)
        data = self._compute(c)
        if path is not None:
            _store._write_atomic(path, lambda fh, d=data: np.savez(fh, sha256=_store._digest(d, _FIELDS),
                                                                   settings_sha256=self.owner, **d))
        self.computed += 1
        return data

    def _compute(self, c) -> dict:
        """Draws chunk c's samples and evaluates the measure on them."""
        u = draw_uniforms(self.seed, c, self.chunk_size, len(self.uncertain))
        batch = draw_params(self.params, self.uncertain, u, load_rule=self.load_rule,
                            first_sample=c * self.chunk_size)
        if self.measure == "stability":
            unstable, margin, bad = _chunk_stability(self.model, batch, self.v, self.v_star, self.devices)
        else:
            unstable, margin, bad = _chunk_amplitude(self.model, batch, self.v, float(self.limit),
                                                     self.sweep_options, self.devices)
        return {"unstable": np.packbits(unstable.astype(bool), axis=1), "margin": np.asarray(margin, np.float64),
                "u": u, "failed": np.asarray(bad, bool)}


class _Tally:
    """Running totals of the samples taken: shimmying counts per speed, shimmy anywhere, failures, Sobol sums."""

    def __init__(self, n_v, k, bins):
        self.n_v = n_v
        self.counts = np.zeros(n_v, np.int64)
        self.any_count = 0
        self.failed = 0
        self.acc = SobolAccumulator(k, bins)
        self.used = 0

    def take(self, data, lo, hi) -> None:
        """Adds the samples of rows lo:hi of a chunk's data."""
        un = np.unpackbits(data["unstable"][lo:hi], axis=1, count=self.n_v).astype(bool)
        self.counts[:] += un.sum(axis=0)
        self.any_count += int(np.any(un, axis=1).sum())
        self.failed += int(data["failed"][lo:hi].sum())
        self.acc.add(data["u"][lo:hi], data["margin"][lo:hi])
        self.used += hi - lo


def _take_samples(source, tally, samples, bar):
    """Takes the first `samples` samples, chunk by chunk; returns (next chunk, the last chunk if used in part)."""
    chunk_size = source.chunk_size
    c = 0
    partial = None  # (chunk index, data, rows taken) of a chunk used only in part
    while tally.used < samples:
        data = source.get(c)
        rows = min(chunk_size, samples - tally.used)
        tally.take(data, 0, rows)
        if rows < chunk_size:
            partial = (c, data, rows)
        c += 1
        bar.update(1)
    return c, partial


def _take_until_narrow(source, tally, target_ci, max_samples, c, partial, bar) -> str:
    """Takes more samples until the widest 95 % interval is at most `target_ci` or `max_samples` are used.

    Returns:
        "target_ci" or "max_samples", whichever stopped it.
    """
    chunk_size = source.chunk_size
    while True:
        lo, hi = wilson_interval(tally.counts, tally.used)
        if float(np.max(hi - lo)) <= target_ci:
            return "target_ci"
        if tally.used >= max_samples:
            return "max_samples"
        if partial is not None:  # finish the chunk used in part first
            pc, data, rows = partial
            extra = min(chunk_size - rows, max_samples - tally.used)
            tally.take(data, rows, rows + extra)
            partial = (pc, data, rows + extra) if rows + extra < chunk_size else None
            continue
        data = source.get(c)
        rows = min(chunk_size, max_samples - tally.used)
        tally.take(data, 0, rows)
        if rows < chunk_size:
            partial = (c, data, rows)
        c += 1
        bar.update(1)


def _run_chunks(source, tally, *, samples, target_ci, max_samples, progress, lock) -> tuple[str, float]:
    """Takes the samples chunk by chunk (with a progress bar), then releases the store's lock.

    Returns:
        (stopped_by, run_s): "samples", "target_ci" or "max_samples", and the wall time, s.

    Raises:
        SweepInterrupted: on SIGINT (or termination); the finished chunks are kept in the store.
    """
    total = -(-samples // source.chunk_size)
    bar = tqdm(total=None if target_ci is not None else total, desc="risk chunks", unit="chunk",
               disable=not progress, leave=False)
    t0 = time.perf_counter()
    stopped_by = "samples"
    try:
        c, partial = _take_samples(source, tally, samples, bar)
        if target_ci is not None:
            stopped_by = _take_until_narrow(source, tally, target_ci, max_samples, c, partial, bar)
    except (KeyboardInterrupt, Terminated) as exc:  # (with target_ci the number of chunks is open)
        raise _store._stopped(exc, "risk", source.computed + source.reused, total, source.out_path,
                              show_total=False) from None
    finally:
        bar.close()
        if lock is not None:
            lock.close()
    return stopped_by, time.perf_counter() - t0
