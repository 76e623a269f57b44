"""The output directory of a command: made and checked before any work, owned by one command, and removed
again when the command is refused before it wrote anything."""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

from .._errors import ArgumentError

__all__ = ["prepare_out", "discard_prepared", "store_refusal", "OWNER_FILE", "CHUNK_STORES"]


OWNER_FILE = ".shimmy-jax-command"
"""The record, in an output directory, of the command whose results it holds (JSON: {"command": NAME})."""
CHUNK_STORES = {"sweep": "sweep_meta.json", "rollout": "rollout_meta.json", "risk": "risk_meta.json"}
"""The commands that keep a chunk store in DIR/chunks, and its metadata file (which also names the owner of
a directory written before owner records)."""
_PREPARED: list[tuple[Path, bool]] = []
"""The directories `prepare_out` readied in this process, and whether it created them (`discard_prepared`)."""


def _owner_of(path: Path) -> str | None:
    """The command recorded as the owner of `path` (its OWNER_FILE, or the chunk store it holds), or None."""
    record = path / OWNER_FILE
    if record.is_file():
        try:
            return str(json.loads(record.read_text(encoding="utf-8"))["command"])
        except (OSError, ValueError, KeyError, TypeError):
            return "an unknown command (unreadable owner record)"
    for command, meta in CHUNK_STORES.items():
        if (path / "chunks" / meta).exists():
            return command
    return None


def _probe(path: Path, option: str, out, what: str) -> None:
    try:
        fd, probe = tempfile.mkstemp(dir=path, prefix=".shimmy-jax-probe-")
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise ArgumentError(option, out, what, f"{type(exc).__name__}: {exc.strerror or exc}") from None


def prepare_out(out: str | None, names: list[str], force: bool, option: str = "--out", *,
                command: str | None = None, resumable: bool = False) -> Path:
    """Creates DIR, checks that it is writable, and refuses to overwrite `names` in it unless `force`.

    Called after every other option has been checked and before anything is computed, so that a
    bad output directory fails at once instead of after a solve. With `command` the directory belongs to
    that command: one that holds another command's results is refused (even with --force), and the owner is
    recorded in DIR/.shimmy-jax-command. A command with a chunk store (`CHUNK_STORES`) also needs DIR/chunks
    to be a writable directory (or absent); with `resumable`, earlier results of the same command are no
    conflict while DIR/chunks holds its store: the store's settings check decides (a run with more samples
    reuses the chunks of a smaller one).
    """
    if out is None or not str(out).strip():
        raise ArgumentError(option, out, "a directory path (not empty; use '.' for the current directory)")
    path = Path(out)
    if path.exists() and not path.is_dir():
        raise ArgumentError(option, out, "a directory (this path is a file)")
    owner = _owner_of(path) if command and path.is_dir() else None
    if owner is not None and owner != command:
        raise ArgumentError(option, out, f"a directory of `shimmy-jax {command}` results, or a new one",
                            f"it holds the results of {owner if ' ' in owner else f'`shimmy-jax {owner}`'}: "
                            "a directory belongs to one command, and --force never replaces another command's results")
    store = CHUNK_STORES.get(command or "")
    chunks = path / "chunks"
    if store is not None and chunks.exists() and not chunks.is_dir():
        raise ArgumentError(option, out, "a directory whose chunks/ (the chunk store) is a directory or absent",
                            f"{chunks} is a file: move or delete it")
    existing = [n for n in names if (path / n).exists()]
    if resumable and store is not None and (chunks / store).exists():
        existing = []  # the same command's earlier run: its store decides (same settings: reused)
    if existing and not force:
        raise ArgumentError(option, out, "a directory without earlier results, or add --force",
                            f"would overwrite {', '.join(existing)}")
    created = not path.exists()
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ArgumentError(option, out, "a directory that can be created",
                            f"{type(exc).__name__}: {exc.strerror or exc}") from None
    _probe(path, option, out, "a writable directory")
    if store is not None and chunks.is_dir():
        _probe(chunks, option, out, "a directory whose chunks/ (the chunk store) is writable")
    _PREPARED.append((path, created))
    if command:
        tmp = path / f".{OWNER_FILE}.part"
        tmp.write_text(json.dumps({"command": command}) + "\n", encoding="utf-8")
        os.replace(tmp, path / OWNER_FILE)
    return path


def discard_prepared() -> None:
    """Removes what `prepare_out` created for a command that was then refused, where nothing else was written:
    a refusal leaves no empty or metadata-only directory behind (a directory that existed before is kept)."""
    quiet = {OWNER_FILE, ".sweep.lock", *CHUNK_STORES.values()}
    while _PREPARED:
        path, created = _PREPARED.pop()
        if not created or not path.is_dir():
            continue
        chunks = path / "chunks"
        try:
            if chunks.is_dir() and all(p.name in quiet for p in chunks.iterdir()):
                for p in chunks.iterdir():
                    p.unlink()
                chunks.rmdir()
            if all(p.name == OWNER_FILE for p in path.iterdir()):
                (path / OWNER_FILE).unlink(missing_ok=True)
                path.rmdir()
        except OSError:
            pass  # best effort: what cannot be removed stays


def store_refusal(exc: ArgumentError, args) -> ArgumentError:
    """A library refusal of the chunk store (`out_dir`) as one of --out; it suggests --force only where --force
    helps (a store of other settings or of unknown chunks, not a lock, another command's store or a
    directory that cannot be written)."""
    helps = "same settings" in exc.accepted or "unknown origin" in exc.accepted
    reason = (exc.reason or "").replace("overwrite never", "--force never")
    return ArgumentError("--out", args.out, exc.accepted.replace("overwrite", "--force")
                         + ("; or add --force to start over" if helps else ""), reason or None)
