"""The chunk store: finished chunks of a long batched run kept on disk, so that a rerun resumes.

A store is a directory holding one metadata file (the run's settings), one ``chunk_*.npz`` per
finished chunk and a lock file. Every file is written atomically (a temporary file renamed into
place); every chunk carries the SHA-256 of its arrays and of the settings of the run that wrote it,
so a damaged chunk, or one of a run with other settings, is recomputed instead of read. A store
holding a run with other settings, or one another running process holds, is refused.

`sweep` keeps its chunks here; `shimmy_jax.risk` and `shimmy_jax.rollout` use the same store under
their own metadata file names, all three opening it through `_open_store`. The fingerprints of
parameters and runways that go into the settings are made here too.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
import warnings
from pathlib import Path

import jax
import numpy as np

from ..._errors import ArgumentError, SweepInterrupted, Terminated
from ..._version import __version__
from ...models._params import Parameters
from ...models._runway import FlatRunway, RoughRunway
from . import _lanes

_FIELDS = _lanes.FIELDS


def _version() -> str:
    return __version__


# ----- settings fingerprints --------------------------------------------------------------------------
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


def _settings_digest(settings: dict) -> np.ndarray:
    """SHA-256 of a sweep's settings, stored in each of its chunks: a chunk names the sweep it belongs to."""
    text = json.dumps(settings, sort_keys=True).encode()
    return np.frombuffer(hashlib.sha256(text).digest(), dtype=np.uint8)


# ----- the directory ----------------------------------------------------------------------------------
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


META_NAMES = {"sweep": "sweep_meta.json", "risk": "risk_meta.json", "rollout": "rollout_meta.json"}
"""The metadata file of each command's chunk store: the file names the run, and so the owner, of a store."""


def _owner(meta_name: str) -> str:
    """The entry point whose store keeps its metadata in `meta_name` ("sweep", "risk", "rollout")."""
    return meta_name.removesuffix("_meta.json")


def _refuse_foreign(out_dir: Path, meta_name: str) -> None:
    """Refuses a store that holds another entry point's chunks (its metadata file), with or without overwrite:
    a store belongs to one entry point, and `overwrite` never deletes another one's chunks."""
    for other in META_NAMES.values():
        if other != meta_name and (out_dir / other).exists():
            raise ArgumentError("out_dir", str(out_dir), f"a chunk store of {_owner(meta_name)} (another directory)",
                                f"it holds the chunks of {_owner(other)} ({other}); overwrite never replaces "
                                "another entry point's store")


def _open_out_dir(out_dir: Path, meta: dict, meta_name: str = "sweep_meta.json") -> None:
    """Creates a chunk store (or reopens one with the same settings `meta`, kept in `meta_name`).

    The chunk store is shared by `sweep` and `shimmy_jax.risk`; each names its own metadata file.
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    _refuse_foreign(out_dir, meta_name)
    meta_path = out_dir / meta_name
    if meta_path.exists():
        try:
            old = json.loads(meta_path.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as exc:
            raise ArgumentError("out_dir", str(out_dir), f"a directory whose {meta_name} is readable "
                                "(delete the directory, or overwrite, to start over)", str(exc)) from None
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


def _unwritable(out_dir: Path, exc: OSError) -> ArgumentError:
    return ArgumentError("out_dir", str(out_dir), "a writable directory",
                         f"{type(exc).__name__}: {exc.strerror or exc}")


def _acquire_lock(out_dir: Path, what: str = "sweep"):
    """An exclusive lock on `out_dir/.sweep.lock`, held while the returned file stays open.

    A second run (`what`: sweep, risk or rollout) pointed at the same directory is refused instead of
    interleaving its chunks; so is a directory where the lock cannot be written.
    """
    import fcntl

    try:
        fh = open(out_dir / ".sweep.lock", "a+")  # noqa: SIM115 (kept open: it holds the lock)
    except OSError as exc:
        raise _unwritable(out_dir, exc) from None
    try:
        fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        fh.close()
        raise ArgumentError("out_dir", str(out_dir), f"a directory no other running {what} is writing to",
                            f"another {what} holds its lock (.sweep.lock): wait for it or use another"
                            " directory") from None
    return fh


def _open_store(out_path: Path, meta: dict, overwrite: bool, meta_name: str = "sweep_meta.json", *,
                process_zero_only: bool = False):
    """Locks and opens (or, with `overwrite`, clears and reopens) a chunk store; returns the lock or None.

    The one way `sweep`, `shimmy_jax.risk` and `shimmy_jax.rollout` open their stores: a file path is
    refused, the directory made, its lock taken, and then (the lock released on any error) the store is
    cleared with `overwrite` and its metadata file `meta_name` written or checked against `meta`. With
    `process_zero_only` only process 0 writes the store, so the other processes hold no lock (None).
    """
    if out_path.exists() and not out_path.is_dir():
        raise ArgumentError("out_dir", str(out_path), "a directory (this path is a file)")
    if process_zero_only and jax.process_index() != 0:
        return None
    try:
        out_path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise _unwritable(out_path, exc) from None
    lock = _acquire_lock(out_path, _owner(meta_name))  # first: released when `lock` is closed at the end
    try:
        _refuse_foreign(out_path, meta_name)  # before `overwrite` deletes anything
        if overwrite:
            _clear_out_dir(out_path, meta_name)
        try:
            _open_out_dir(out_path, meta, meta_name)
        except OSError as exc:  # a directory where the lock exists but nothing can be written
            raise _unwritable(out_path, exc) from None
    except BaseException:
        lock.close()
        raise
    return lock


def _open_sweep_store(out_path: Path, settings: dict, overwrite: bool):
    """`_open_store` for a sweep: its metadata in sweep_meta.json, written by process 0 only."""
    return _open_store(out_path, settings, overwrite, process_zero_only=True)


# ----- chunks -----------------------------------------------------------------------------------------
def _digest(data: dict, fields: tuple[str, ...] = _FIELDS) -> np.ndarray:
    """SHA-256 of a chunk's `fields`, stored beside them and checked on reading."""
    h = hashlib.sha256()
    for f in fields:
        a = np.ascontiguousarray(data[f])
        h.update(f.encode())
        h.update(str(a.dtype).encode())
        h.update(a.tobytes())
    return np.frombuffer(h.digest(), dtype=np.uint8)


def _chunk_path(out_dir: Path, k: int) -> Path:
    return out_dir / f"chunk_{k:06d}.npz"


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


def _resume_sweep(out_path: Path, n_chunks: int, chunk_size: int, n_lanes: int, owner: np.ndarray) -> dict[int, dict]:
    """The sweep's chunks already in its store, by chunk index; warns of those that must be recomputed.

    The warning points at the caller of `sweep` (which calls this directly).
    """
    done: dict[int, dict] = {}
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
                      "recomputed", RuntimeWarning, stacklevel=3)
    return done


def _save_sweep_chunk(out_path: Path | None, k: int, data: dict, owner: np.ndarray) -> None:
    """Writes a finished sweep chunk to its store (process 0 only; nothing without a store)."""
    if out_path is not None and jax.process_index() == 0:
        _write_atomic(_chunk_path(out_path, k),
                      lambda fh, d=data: np.savez(fh, sha256=_digest(d), settings_sha256=owner, **d))


def _stopped(exc, what: str, finished: int, total: int, out_path, rerun: str = "command", show_total: bool = True):
    """The exception that ends a chunked run stopped by `exc` (SIGINT or SIGTERM): it says how many chunks
    finished and, with a chunk store, where they are and how to resume. Shared by sweep, risk and rollout."""
    where = (f"; they are saved in {out_path}: run the same {rerun} again to resume from them"
             if out_path is not None else "")
    text = f"{what} stopped: {finished}{f' of {total}' if show_total else ''} chunks finished{where}"
    if isinstance(exc, Terminated):
        return Terminated(text)
    return SweepInterrupted(text, finished=finished, total=total)
