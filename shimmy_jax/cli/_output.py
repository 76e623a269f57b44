"""The one writer of command output: the out directory's files, written atomically, and the JSON printed.

Every command writes through here. `Output.open` readies the out directory (`_outdir.prepare_out`:
checked before any work, owned by one command, `--force` to overwrite); its methods write each file
atomically (a reader never sees half a file, an interruption leaves the old one), every JSON file and
the `--json` object as strict JSON (NaN and infinities as null).
"""

from __future__ import annotations

import contextlib
import csv
import json
import os
import sys
import tempfile
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from .._json import plain
from ._outdir import prepare_out

__all__ = ["Output", "atomic_path", "write_text", "dumps_json", "write_json", "print_json"]


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def atomic_path(path):
    """Yields a temporary path next to `path` (same suffix); renames it onto `path` on success.

    A reader never sees a half-written file, and an interruption leaves the old file (or
    none) in place: the temporary is removed.
    """
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=f".part{path.suffix}")
    os.close(fd)
    tmp = Path(tmp)
    try:
        yield tmp
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def write_text(path, text: str) -> Path:
    """Writes `text` (UTF-8) to `path` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return Path(path)


def dumps_json(obj, **kw) -> str:
    """Strict JSON (RFC 8259): NaN and infinities become null, never `NaN` or `Infinity`.

    Every JSON the command line prints or writes goes through here; where a value is null
    the object's status or message says why (a failed solve, no crossing, ...).
    """
    return json.dumps(plain(obj), allow_nan=False, **kw)


def write_json(path, obj) -> Path:
    """Writes `obj` as indented strict JSON to `path`, atomically."""
    return write_text(path, dumps_json(obj, indent=1) + "\n")


def print_json(obj) -> None:
    """The `--json` object: one line of strict JSON on stdout, and nothing else."""
    sys.stdout.write(dumps_json(obj) + "\n")


@dataclass(frozen=True)
class Output:
    """One command's results: `dir` (None without --out, for the commands where it is optional) and `json`
    (--json: the one object printed, and nothing else on stdout).

    Each method writes one file into `dir` atomically; `emit` prints the --json object.
    """

    dir: Path | None
    json: bool = False

    @classmethod
    def open(cls, args, files: list[str], *, command: str | None = None, resumable: bool = False,
             optional: bool = False) -> Output:
        """Readies `args.out` for `files` (see `_outdir.prepare_out`); with `optional`, no --out means no files."""
        out = getattr(args, "out", None)
        directory = None
        if out is not None or not optional:
            directory = prepare_out(out, files, getattr(args, "force", False), command=command,
                                    resumable=resumable)
        return cls(directory, bool(getattr(args, "json", False)))

    def path(self, name: str) -> Path:
        return self.dir / name

    @contextlib.contextmanager
    def file(self, name: str):
        """A temporary path for a writer of its own (`result.to_csv(tmp)`), renamed onto `dir/name` at the end."""
        with atomic_path(self.path(name)) as tmp:
            yield tmp

    def figure(self, name: str, fig) -> None:
        from ..plot._base import save_figure  # matplotlib only for the commands that draw

        with self.file(name) as tmp:
            save_figure(fig, tmp)

    def csv(self, name: str, header: list[str], rows: Iterable[Iterable]) -> None:
        with self.file(name) as tmp, tmp.open("w", newline="", encoding="utf-8") as fh:
            w = csv.writer(fh)
            w.writerow(header)
            w.writerows(rows)

    def text(self, name: str, text: str) -> None:
        write_text(self.path(name), text)

    def data(self, name: str, obj) -> None:
        """`obj` as indented strict JSON in `dir/name` (`summary.json`, `sweep.json`, ...)."""
        write_json(self.path(name), obj)

    def params(self, params, name: str = "params.toml") -> None:
        self.text(name, params.to_toml())

    def emit(self, obj) -> None:
        """Prints `obj` as the command's --json object."""
        print_json(obj)

    def wrote(self) -> str:
        """'; wrote DIR/' for the summary line, or '' without files."""
        return f"; wrote {self.dir}/" if self.dir is not None else ""
