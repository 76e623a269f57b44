"""The chunked run of `rollout`: one chunk of lanes solved (on one device or shared among several), and the
chunks kept on disk.

A chunk is a fixed number of lanes (the last one padded), so every chunk runs the same compiled
program. Finished chunks can be saved in `out_dir` through the chunk store of `sweep` (its lock,
atomic writes, digests and settings check): an interrupted call resumes from them, and a chunk
that is damaged or belongs to other settings is recomputed with a warning.
"""

from __future__ import annotations

import hashlib
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from ... import _interrupts
from ..._errors import Terminated
from ..._jit import compiled_for
from .._devices import map_devices
from ..sweep import _store
from ._fused import fused_lanes_solve

__all__ = ["FORMAT_VERSION"]

FORMAT_VERSION = 2
"""Version of the rollout chunk files (part of their settings). 2: chunks solved by the fused loop, whose
results differ from the vmapped Diffrax solve of version 1 in their last bits, so a store of version 1 is
not resumed with them (the call says so and names the setting)."""

_META = "rollout_meta.json"
_CHUNK_FIELDS = ("max_amplitude_rad", "t_onset_s", "t_decay_s", "v_onset_mps", "v_decay_mps", "above_at_end",
                 "status", "t_end_s", "num_steps", "kept_ys")


def _padded(lanes: np.ndarray, n: int) -> np.ndarray:
    """`lanes` with its last row repeated to n rows (a chunk's shape stays fixed: one compilation)."""
    return np.concatenate([lanes, np.repeat(lanes[-1:], n - len(lanes), axis=0)]) if len(lanes) < n else lanes


def _tree_sha(obj) -> str:
    """The SHA-256 of a pytree's arrays (dtype, shape and bytes of every leaf): a profile's fingerprint."""
    leaves = [np.asarray(x) for x in jax.tree_util.tree_leaves(obj)]
    h = hashlib.sha256()
    for x in leaves:
        h.update(str(x.dtype).encode() + str(x.shape).encode() + x.tobytes())
    return h.hexdigest()


class _chunk_solver:
    """Solves one chunk of lane indices with the fused loop (`_fused`): compiled ahead of time on its
    first call (and timed) on one device, or shared among several `devices` (`map_devices`, each
    device compiling on its first call: `compile_s` stays NaN). A call whose chunks are all read back
    from disk compiles nothing."""

    def __init__(self, args, devices):
        self.model, self.arrays, self.max_steps = args[0], args[1:-1], args[-1]
        self.devices, self.compiled = devices, None
        self.compile_s = 0.0 if devices is None or len(devices) == 1 else float("nan")

    def __call__(self, lanes):
        if self.devices is not None and len(self.devices) > 1:
            def fn(piece, *arrays):
                return fused_lanes_solve(piece, self.model, *arrays, self.max_steps)

            return map_devices(fn, lanes, *self.arrays, devices=self.devices)
        lanes = jnp.asarray(lanes)
        if self.compiled is None:
            if self.devices is not None:
                self.arrays = jax.device_put(self.arrays, self.devices[0])
                lanes = jax.device_put(lanes, self.devices[0])
            self.compiled, self.compile_s = compiled_for(fused_lanes_solve, lanes, self.model, *self.arrays,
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
        self.lock = None if self.path is None else _store._open_store(self.path, meta, overwrite, _META)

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
