"""Argument checks shared by every entry point: one refusal per bad value, naming it, the value and the range.

`check_value` and `check_arg` check numbers (scalars or batches) against a sign or interval and a
physically meaningful range, raising `ParameterError` (parameters) or `ArgumentError` (run
arguments); `parse_number` does the same for text; `check_int`, `check_speed` and
`check_tolerances` cover counts, speeds and solver tolerances. Checks of one analysis's own
arguments (speed ranges, parameter batches) live beside it and are built from these.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ._errors import ArgumentError, ParameterError

__all__ = ["check_arg", "check_csv_columns", "check_psi0", "check_int",
           "check_speed", "check_tolerances", "check_value", "parse_number", "MAX_MAGNITUDE"]


MAX_MAGNITUDE = 1e15
"""Largest accepted |value| of any parameter in SI units: no physical gear quantity comes near it,
and larger values overflow float64 arithmetic in the equations (products of a few such terms)."""


def _range_text(kind: str, low: float | None = None, high: float | None = None) -> str:
    if low is not None or high is not None:
        if low is not None:
            lower = f"{low:.6g} <= "
        else:
            lower = {"positive": "0 < ", "nonnegative": "0 <= "}.get(kind, "")
        upper = "" if high is None else f" <= {high:.6g}"
        extra = ""
        if kind.startswith("open:"):
            extra = " and " + _range_text(kind)[len("a finite number with "):]
        elif low is None and high is not None and kind == "real":
            lower = ""
        base = {"positive": "a finite number > 0", "nonnegative": "a finite number >= 0"}.get(kind, "a finite number")
        return f"{base} with {lower}value{upper}{extra}"
    cap = f"|value| <= {MAX_MAGNITUDE:.0e}"
    if kind == "positive":
        return f"a finite number > 0 with {cap}"
    if kind == "nonnegative":
        return f"a finite number >= 0 with {cap}"
    if kind == "real":
        return f"a finite number with {cap}"
    if kind.startswith("open:"):
        _, lo, hi = kind.split(":")
        return f"a finite number with {float(lo):.6g} < value < {float(hi):.6g}"
    raise AssertionError(kind)


def _in_range(x: np.ndarray, kind: str) -> np.ndarray:
    if kind == "positive":
        return x > 0
    if kind == "nonnegative":
        return x >= 0
    if kind == "real":
        return np.ones_like(x, dtype=bool)
    _, lo, hi = kind.split(":")
    return (x > float(lo)) & (x < float(hi))


def check_arg(key: str, value: Any, kind: str, unit: str = "", low: float | None = None,
              high: float | None = None) -> np.ndarray:
    """`check_value` for run arguments (speeds, times): raises `ArgumentError`."""
    try:
        return check_value(key, value, kind, unit, low, high)
    except ParameterError as exc:
        raise ArgumentError(exc.key, exc.value, exc.accepted, exc.reason) from None


def check_value(key: str, value: Any, kind: str, unit: str = "", low: float | None = None,
                high: float | None = None) -> np.ndarray:
    """Converts `value` to a float64 array and checks it against `kind` and `low <= value <= high`.

    Scalars and arrays (a batch of values) are accepted; every element must pass.

    Raises:
        ParameterError: naming the key, the offending value and the accepted range.
    """
    accepted = _range_text(kind, low, high) + (f" (unit {unit})" if unit else "")
    if isinstance(value, (bool, np.bool_)) or isinstance(value, (str, bytes)):
        raise ParameterError(key, value, accepted, "not a number")
    try:
        raw = np.asarray(value)
    except (TypeError, ValueError):
        raise ParameterError(key, value, accepted, "not a number") from None
    # Only real numbers: no strings (even numeric ones), booleans, objects or empty arrays.
    if raw.dtype.kind not in "iuf" or raw.size == 0:
        raise ParameterError(key, value, accepted, "not a number")
    arr = raw.astype(np.float64)
    bad_finite = ~np.isfinite(arr)
    if bad_finite.any():
        bad = arr[bad_finite].flat[0] if arr.ndim else float(arr)
        raise ParameterError(key, float(bad), accepted, "not finite")
    huge = np.abs(arr) > MAX_MAGNITUDE
    if huge.any():
        bad = arr[huge].flat[0] if arr.ndim else float(arr)
        raise ParameterError(key, float(bad), accepted, "implausibly large")
    ok = _in_range(arr, kind)
    if not ok.all():
        bad = arr[~ok].flat[0] if arr.ndim else float(arr)
        raise ParameterError(key, float(bad), accepted, "out of range")
    ok = np.ones_like(arr, dtype=bool)
    if low is not None:
        ok &= arr >= low
    if high is not None:
        ok &= arr <= high
    if not ok.all():
        bad = arr[~ok].flat[0] if arr.ndim else float(arr)
        raise ParameterError(key, float(bad), accepted, "outside the physically meaningful range")
    return arr


def parse_number(key: str, text: str, kind: str = "real", unit: str = "", low: float | None = None,
                 high: float | None = None) -> float:
    """Parses the text of a command-line value as a float and checks it."""
    try:
        value = float(text)
    except ValueError:
        raise ParameterError(key, text, _range_text(kind, low, high), "not a number") from None
    return float(check_value(key, value, kind, unit, low, high))


def check_speed(V, name: str = "V") -> np.ndarray:
    """Checks a speed (m/s, scalar or array): finite and >= 0."""
    return check_arg(name, V, "nonnegative", "m/s")


def check_tolerances(rtol, atol) -> None:
    """Checks solver tolerances: 1e-14 <= rtol < 1 and atol > 0, both finite."""
    try:
        r = float(rtol)
    except (TypeError, ValueError):
        r = float("nan")
    if not (1e-14 <= r < 1.0):
        raise ArgumentError("rtol", rtol, "a number with 1e-14 <= rtol < 1")
    try:
        a = float(atol)
    except (TypeError, ValueError):
        a = float("nan")
    if not (math.isfinite(a) and a > 0):
        raise ArgumentError("atol", atol, "a finite number > 0")


def check_int(name, value, lo, hi=None, text=None):
    """`value` as an int; refused (named) unless it is an integer in [lo, hi] (no upper end when hi is None).

    The refusal accepts `text`, or by default "an integer >= lo [and <= hi]". Shared by `sweep` and
    `shimmy_jax.risk`.
    """
    bad = isinstance(value, bool) or not isinstance(value, (int, np.integer))
    if bad or value < lo or (hi is not None and value > hi):
        raise ArgumentError(name, value, text or f"an integer >= {lo}" + ("" if hi is None else f" and <= {hi}"))
    return int(value)


def check_csv_columns(path, name: str, columns: str, n: int = 2) -> None:
    """Refuses a CSV file with a row of more than `n` values (`columns`): a column beyond them would be dropped.

    Rows that cannot be read are left to the reader of the file, which names them.
    """
    import csv

    try:
        with open(path, newline="", encoding="utf-8") as fh:
            for i, row in enumerate(csv.reader(fh)):
                cells = [c for c in row if c.strip()]
                if len(cells) > n:
                    raise ArgumentError(name, f"{path}, row {i + 1}: {row!r}",
                                        f"rows of {n} values ({columns}); a further column is not read")
    except (OSError, UnicodeDecodeError):
        return


PSI0_MAX = math.pi / 2
"""|psi0| below this: the torsion angle of every model stays within +-pi/2 (the models' bounds)."""


def check_psi0(psi0, name: str = "psi0") -> np.ndarray:
    """An initial torsion angle (rad, scalar or array): finite with |psi0| < pi/2, the models' range of psi."""
    arr = check_arg(name, psi0, "real", "rad")
    bad = np.abs(arr) >= PSI0_MAX
    if bad.any():
        value = float(arr[bad].flat[0]) if arr.ndim else float(arr)
        raise ArgumentError(name, value, f"a finite angle with |value| < pi/2 = {PSI0_MAX:.6g} (unit rad): the "
                            "models leave their bounds at |psi| = pi/2, so a run from there diverges at once",
                            "outside the models' range of psi")
    return arr
