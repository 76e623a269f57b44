"""Results as JSON: one conversion of arrays, scalars, parameter sets and nested results to plain values.

Every result type has `to_json_dict()`, a dict of plain Python values that `json.dumps` writes as
strict JSON: arrays become (nested) lists, NaN and infinities become None, complex numbers become
`[re, im]`, parameter sets their `{key: value}` dict and nested results their own `to_json_dict()`.
`JsonResult` gives a frozen dataclass that form from its fields; results whose JSON is a documented
contract of the command line (`SweepResult`, `RiskResult`, `RolloutResult`, ...) write theirs by hand.
"""

from __future__ import annotations

import dataclasses
import enum
from typing import Any

import numpy as np

__all__ = ["JsonResult", "plain"]


def plain(value: Any) -> Any:
    """`value` as plain JSON values (see the module docstring)."""
    if hasattr(value, "to_json_dict"):
        return value.to_json_dict()
    if hasattr(value, "to_dict") and callable(value.to_dict):
        return plain(value.to_dict())
    if isinstance(value, enum.Enum):
        return value.name.lower()
    if isinstance(value, (str, bool)) or value is None:
        return value
    if isinstance(value, dict):
        return {str(k): plain(v) for k, v in value.items()}
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, tuple) and hasattr(value, "_fields"):  # a NamedTuple
        return {k: plain(v) for k, v in zip(value._fields, value)}
    if isinstance(value, (list, tuple)):
        return [plain(v) for v in value]
    array = np.asarray(value)
    if array.dtype == object:
        return value if array.ndim == 0 else [plain(v) for v in array.tolist()]
    if array.dtype.kind == "c":  # [re, im] as a last axis
        array = np.stack([array.real, array.imag], axis=-1)
    if array.dtype.kind == "f" and not np.isfinite(array).all():
        return np.where(np.isfinite(array), array, None).tolist()  # object array: None where not finite
    return array.tolist()


class JsonResult:
    """Mixin of the frozen result dataclasses: `to_json_dict()` from the fields.

    A subclass may name fields to leave out in `_JSON_SKIP` (large arrays that are not results, say).
    """

    _JSON_SKIP: tuple[str, ...] = ()

    def to_json_dict(self) -> dict:
        """The result as plain JSON values: arrays as lists, NaN as None, parameter sets as dicts."""
        return {f.name: plain(getattr(self, f.name)) for f in dataclasses.fields(self)
                if f.name not in self._JSON_SKIP}
