"""Measured time histories for identification: one `Record` per test run, read from CSV and checked.

A record holds sample times, the forward speed (one value, or one per sample time: V(t), linear
between samples) and one or more measured channels, each named by a state of the model (`psi`,
`delta`, ...) or a model output (`alpha`). A channel is given on the record's times or on a grid of
its own (`(times, values)`); in a CSV file an empty cell means "not sampled at this time", so the
channels of one file may be sampled on different grids. Every check here runs before any solve and
names the record, the column and the row.
"""

from __future__ import annotations

import csv
import dataclasses
import re
from pathlib import Path

import numpy as np

from ..._errors import ArgumentError
from ..._json import JsonResult

__all__ = ["Record", "read_record", "check_records", "channel_names"]


@dataclasses.dataclass(frozen=True)
class Record(JsonResult):
    """One measured time history.

    Attributes:
        t: sample times, s, strictly increasing, shape (n,).
        speed: forward speed, m/s: one value, or an array on `t` (V(t), linear between samples).
        channels: {name: values on `t`} or {name: (times, values)} for a channel on its own grid.
        name: the record's name in results and errors (the file name for a CSV record).
    """

    t: np.ndarray
    speed: float | np.ndarray
    channels: dict
    name: str = "record"

    def channel(self, key: str) -> tuple[np.ndarray, np.ndarray]:
        """(times, values) of one channel."""
        value = self.channels[key]
        if isinstance(value, tuple):
            return np.asarray(value[0], np.float64), np.asarray(value[1], np.float64)
        return np.asarray(self.t, np.float64), np.asarray(value, np.float64)

    def speed_table(self) -> tuple[np.ndarray, np.ndarray]:
        """(times, speeds) of V(t): two points for a constant speed."""
        t = np.asarray(self.t, np.float64)
        v = np.asarray(self.speed, np.float64)
        if v.ndim == 0:
            return np.array([t[0], t[-1]]), np.array([float(v), float(v)])
        return t, v


def _header_name(text: str) -> str:
    """A header cell without its unit: "psi [rad]" -> "psi"."""
    return re.sub(r"\s*\[.*\]\s*$", "", text.strip())


def read_record(path: str | Path) -> Record:
    """Reads a record from CSV: a header row with `t` (s), `V` (m/s) and channel columns.

    Header cells may carry a unit in brackets (`psi [rad]`). An empty cell is a sample not taken;
    `t` and `V` must be given on every row. The values are checked by `check_records` (with the model).

    Raises:
        ArgumentError: naming the file (`records`), the column and the row.
    """
    path = Path(path)
    try:
        with path.open(newline="", encoding="utf-8") as fh:
            rows = list(csv.reader(fh))
    except (OSError, UnicodeDecodeError) as exc:
        raise ArgumentError("records", str(path), "a readable UTF-8 CSV file", str(exc)) from None
    rows = [r for r in rows if any(c.strip() for c in r)]
    if not rows:
        raise ArgumentError("records", str(path), "a CSV file with a header row t,V,CHANNEL...", "the file is empty")
    header = [_header_name(c) for c in rows[0]]
    for need in ("t", "V"):
        if need not in header:
            raise ArgumentError("records", str(path), "a header row with columns t (s), V (m/s) and channels",
                                f"no column {need!r} in the header {rows[0]}")
    dup = sorted({h for h in header if header.count(h) > 1})
    if dup:
        raise ArgumentError("records", str(path), "one column per name", f"column {dup[0]!r} appears twice")
    if len(header) < 3:
        raise ArgumentError("records", str(path), "at least one channel column beside t and V",
                            f"header {rows[0]}")
    table = {h: [] for h in header}
    for i, row in enumerate(rows[1:], start=2):
        if len(row) != len(header):
            raise ArgumentError("records", str(path), f"{len(header)} cells per row",
                                f"row {i} has {len(row)} cells")
        for h, cell in zip(header, row):
            cell = cell.strip()
            if cell == "":
                if h in ("t", "V"):
                    raise ArgumentError("records", str(path), f"a value of column {h!r} on every row",
                                        f"row {i} is empty in column {h!r}")
                table[h].append(None)
                continue
            try:
                table[h].append(float(cell))
            except ValueError:
                raise ArgumentError("records", str(path), f"numbers in column {h!r}",
                                    f"row {i} holds {cell!r}") from None
    t = np.asarray(table.pop("t"), np.float64)
    v = np.asarray(table.pop("V"), np.float64)
    channels = {}
    for h, values in table.items():
        taken = np.array([x is not None for x in values], bool)
        channels[h] = (t[taken], np.asarray([x for x in values if x is not None], np.float64))
    speed = float(v[0]) if v.size and np.all(v == v[0]) else v
    return Record(t=t, speed=speed, channels=channels, name=str(path))


def channel_names(model, params) -> tuple[str, ...]:
    """The channels a record may hold for `model`: its states and its outputs."""
    import jax.numpy as jnp

    outputs = tuple(model.outputs(jnp.zeros((1, model.n_states)), params))
    return tuple(model.state_names) + outputs


def _check_times(where: str, column: str, t: np.ndarray) -> None:
    if t.ndim != 1 or t.size < 2:
        raise ArgumentError("records", where, f"column {column!r} with at least 2 samples", f"{t.size} samples")
    bad = np.flatnonzero(~np.isfinite(t))
    if bad.size:
        raise ArgumentError("records", where, f"finite times in column {column!r}",
                            f"sample {bad[0] + 1} is {t[bad[0]]}")
    step = np.diff(t)
    if np.any(step == 0):
        i = int(np.flatnonzero(step == 0)[0])
        raise ArgumentError("records", where, f"strictly increasing times in column {column!r}",
                            f"duplicate time {t[i]} s at samples {i + 1} and {i + 2}")
    if np.any(step < 0):
        i = int(np.flatnonzero(step < 0)[0])
        raise ArgumentError("records", where, f"strictly increasing times in column {column!r}",
                            f"unsorted: {t[i]} s then {t[i + 1]} s at samples {i + 1} and {i + 2}")


def check_records(records, model, params) -> tuple[Record, ...]:
    """Checks the records against the model: times, speeds, channel names and values.

    Raises:
        ArgumentError: naming the record, the column (or channel) and the offending sample.
    """
    if isinstance(records, Record):
        records = (records,)
    records = tuple(records)
    if not records or not all(isinstance(r, Record) for r in records):
        raise ArgumentError("records", records, "one or more Record objects (see read_record)")
    names = [r.name for r in records]
    if len(set(names)) != len(names):
        raise ArgumentError("records", names, "records with distinct names")
    allowed = channel_names(model, params)
    for r in records:
        t = np.asarray(r.t, np.float64)
        _check_times(r.name, "t", t)
        v = np.asarray(r.speed, np.float64)
        if v.ndim not in (0, 1) or (v.ndim == 1 and v.shape != t.shape):
            raise ArgumentError("records", r.name, "column 'V' with one value or one per time",
                                f"shape {v.shape} for {t.size} times")
        if not np.all(np.isfinite(v)):
            raise ArgumentError("records", r.name, "finite speeds in column 'V'", "NaN or infinite speed")
        try:
            model.check_speed(v)
        except ArgumentError as exc:
            raise ArgumentError("records", r.name, f"column 'V' with speeds {exc.accepted}", exc.reason) from None
        if not r.channels:
            raise ArgumentError("records", r.name, f"at least one channel of: {', '.join(allowed)}")
        for key in r.channels:
            if key not in allowed:
                raise ArgumentError("records", r.name, f"channel columns named by the model's states or outputs: "
                                    f"{', '.join(allowed)}", f"column {key!r} is not a state or output of "
                                    f"model '{model.name}'")
            tc, zc = r.channel(key)
            if tc.shape != zc.shape:
                raise ArgumentError("records", r.name, f"column {key!r} with one value per time",
                                    f"{zc.size} values for {tc.size} times")
            _check_times(r.name, key, tc) if tc.size >= 2 else None
            if tc.size < 1:
                raise ArgumentError("records", r.name, f"column {key!r} with samples", "no sample")
            bad = np.flatnonzero(~np.isfinite(zc))
            if bad.size:
                raise ArgumentError("records", r.name, f"finite values in column {key!r}",
                                    f"value {zc[bad[0]]} at t = {tc[bad[0]]} s")
            if tc[0] < t[0] or tc[-1] > t[-1]:
                raise ArgumentError("records", r.name, f"column {key!r} sampled within t = {t[0]}..{t[-1]} s",
                                    f"samples {tc[0]}..{tc[-1]} s")
    return records
