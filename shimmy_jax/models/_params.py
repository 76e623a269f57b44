"""Parameter sets: defaults, units, validation, TOML files, overrides.

A parameter set is an `equinox.Module` whose fields are float64 arrays, one per
model symbol. It is a pytree, so any field can be differentiated (`jax.grad`
with respect to the whole set) or carry a batch axis (`jax.vmap`). Each concrete
set declares, per key, its default value, unit, accepted range and meaning in
`INFO`; everything else here (validation, files, overrides) is generic.

Validation is eager and happens where user values enter (`from_dict`,
`replace`, `from_toml`, `--set`); it never runs on traced values, so the same
classes work inside `jit`, `vmap` and `grad`.
"""

from __future__ import annotations

import difflib
import os
import tempfile
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any, ClassVar, NamedTuple

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from .._checks import check_value, parse_number
from .._errors import ParameterError

__all__ = ["ParamInfo", "Parameters", "G_STANDARD"]

G_STANDARD = 9.81
"""Gravitational acceleration used by the paper's load rule F_z = M_s g, m/s^2."""


class ParamInfo(NamedTuple):
    """Metadata of one parameter.

    Attributes:
        default: built-in default value (SI).
        unit: SI unit, as text.
        kind: accepted sign or interval: "positive" (> 0), "nonnegative" (>= 0), "real"
            (any finite value), or "open:LO:HI" (LO < value < HI).
        description: what the symbol means.
        low, high: the physically meaningful range, low <= value <= high (None: no bound
            beyond `kind`). Chosen to hold every real nose gear, light aircraft to airliner,
            with orders of magnitude of margin; a value outside is a unit slip or a typo.
    """

    default: float
    unit: str
    kind: str
    description: str
    low: float | None = None
    high: float | None = None



class Parameters(eqx.Module):
    """Base class of a model's parameter set.

    Subclasses declare one field per symbol (annotated as arrays) and the
    class variable `INFO` mapping each field name to its `ParamInfo`.
    """

    INFO: ClassVar[dict[str, ParamInfo]] = {}
    MODEL: ClassVar[str] = ""

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        fields = [k for k in cls.__annotations__ if k not in ("INFO", "MODEL")]
        if cls.INFO and set(fields) != set(cls.INFO):
            raise TypeError(f"{cls.__name__}: fields and INFO keys differ")

    # ----- construction -------------------------------------------------------------
    @classmethod
    def keys(cls) -> tuple[str, ...]:
        """The parameter keys, in declaration order."""
        return tuple(cls.INFO)

    @classmethod
    def defaults(cls):
        """The built-in default parameter set."""
        return cls(**{k: jnp.asarray(info.default, jnp.float64) for k, info in cls.INFO.items()})

    @classmethod
    def check_key(cls, key: str) -> None:
        """Raises `ParameterError` for an unknown key, suggesting the nearest valid one."""
        if key in cls.INFO:
            return
        # Case first (C_PSI is C_psi, not the nearer-spelled C_t), then spelling, compared in lower case.
        lowered = {k.lower(): k for k in cls.INFO}
        near = [lowered[key.lower()]] if key.lower() in lowered else []
        if not near:
            near = [lowered[m] for m in difflib.get_close_matches(key.lower(), lowered, n=1, cutoff=0.5)]
        hint = f"did you mean '{near[0]}'? " if near else ""
        accepted = f"one of: {', '.join(cls.INFO)}"
        raise ParameterError(
            key,
            key,
            accepted,
            "unknown key",
            message=f"unknown parameter {key!r} for model '{cls.MODEL}'; {hint}accepted keys: {', '.join(cls.INFO)}",
        )

    @classmethod
    def validate_mapping(cls, mapping: Mapping[str, Any]) -> dict[str, np.ndarray]:
        """Checks every key and value of `mapping`; returns them as float64 arrays."""
        out = {}
        for key, value in mapping.items():
            cls.check_key(key)
            info = cls.INFO[key]
            out[key] = check_value(key, value, info.kind, info.unit, info.low, info.high)
        return out

    @classmethod
    def from_dict(cls, mapping: Mapping[str, Any], base=None):
        """Builds a parameter set from `base` (default: the defaults) and overrides.

        Args:
            mapping: keys and values (scalars or arrays, SI units) to override.
            base: the set to start from; `defaults()` if omitted.

        Raises:
            ParameterError: for an unknown key or a value outside its range.
        """
        base = cls.defaults() if base is None else base
        return base.replace(**dict(mapping))

    def replace(self, **overrides):
        """Returns a copy with some values replaced (validated, SI units)."""
        checked = self.validate_mapping(overrides)
        values = {k: getattr(self, k) for k in self.keys()}
        values.update({k: jnp.asarray(v, jnp.float64) for k, v in checked.items()})
        return type(self)(**values)

    def validate(self):
        """Checks every value of this set (for sets built field by field). Returns self."""
        self.validate_mapping(self.to_dict())
        return self

    def to_dict(self) -> dict[str, Any]:
        """The values as Python floats (or nested lists for batched fields)."""
        out = {}
        for k in self.keys():
            v = np.asarray(getattr(self, k))
            out[k] = float(v) if v.ndim == 0 else v.tolist()
        return out

    @property
    def batch_shape(self) -> tuple[int, ...]:
        """The broadcast shape of all fields (``()`` for a single set)."""
        return np.broadcast_shapes(*(np.shape(getattr(self, k)) for k in self.keys()))

    # ----- files ---------------------------------------------------------------------
    @classmethod
    def from_toml(cls, path: str | Path, base=None):
        """Reads a TOML parameter file.

        The file holds `key = value` pairs with the keys of `INFO` (SI units),
        either at the top level or in a `[parameters]` table. An optional
        top-level `model = "..."` must name this model. An optional `[uncertain]`
        table of distributions is not part of the set (see `shimmy_jax.design._uncertain`). Keys not in the file
        keep their value from `base` (default: the defaults). The file is parsed
        as data only.

        Raises:
            ParameterError: for an unreadable or malformed file, an unknown key or a
                value outside its range (the message names the file and the key).
        """
        path = Path(path)
        try:
            text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise ParameterError("params_file", str(path), "a readable UTF-8 TOML file", str(exc)) from None
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise ParameterError("params_file", str(path), "a valid TOML file", f"TOML error: {exc}") from None
        if not data:
            raise ParameterError("params_file", str(path), "a TOML file with at least one parameter",
                                 "the file holds no parameters (empty or truncated?)")
        return cls.from_toml_data(data, base=base, source=str(path))

    @classmethod
    def from_toml_data(cls, data: Mapping[str, Any], base=None, source: str = "<toml>"):
        """Builds a set from parsed TOML data (see `from_toml`)."""
        data = dict(data)
        model = data.pop("model", None)
        # An [uncertain] table holds distributions (shimmy_jax.design._uncertain), read by the commands that draw
        # samples (risk, tune-damper --max-risk); the set itself takes the nominal values.
        uncertain = data.pop("uncertain", None)
        if uncertain is not None and not isinstance(uncertain, Mapping):
            raise ParameterError("uncertain", uncertain, 'a TOML table [uncertain] of KEY = "KIND:ARGS"',
                                 f"in {source}")
        if model is not None and model != cls.MODEL:
            raise ParameterError("model", model, f"'{cls.MODEL}' for this parameter set", f"in {source}")
        if "parameters" in data:
            table = data.pop("parameters")
            if not isinstance(table, Mapping):
                raise ParameterError("parameters", table, "a TOML table of key = value", f"in {source}")
            if data:
                raise ParameterError(next(iter(data)), data[next(iter(data))],
                                     "keys inside [parameters] only", f"in {source}")
            data = dict(table)
        for key, value in data.items():
            if isinstance(value, Mapping):
                raise ParameterError(key, "(table)", "a number", f"in {source}: nested tables are not parameters")
        try:
            return cls.from_dict(data, base=base)
        except ParameterError as exc:
            raise ParameterError(exc.key, exc.value, exc.accepted, exc.reason,
                                 message=f"{source}: {exc}") from None

    def to_toml(self) -> str:
        """The set as TOML text, one `key = value` line per parameter with its unit."""
        lines = [f'model = "{self.MODEL}"', ""]
        for k in self.keys():
            v = np.asarray(getattr(self, k))
            value = repr(float(v)) if v.ndim == 0 else repr(v.tolist())
            info = self.INFO[k]
            lines.append(f"{k} = {value}  # {info.unit}; {info.description}")
        return "\n".join(lines) + "\n"

    def write_toml(self, path: str | Path) -> None:
        """Writes `to_toml()` to `path` atomically (a temporary file next to it, then renamed)."""
        path = Path(path)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".part")
        try:
            with os.fdopen(fd, "w", encoding="utf-8") as fh:
                fh.write(self.to_toml())
            os.chmod(tmp, 0o644)
            os.replace(tmp, path)
        finally:
            if os.path.exists(tmp):
                os.unlink(tmp)

    # ----- command-line overrides -------------------------------------------------------
    @classmethod
    def parse_overrides(cls, items: list[str] | None) -> dict[str, float]:
        """Parses `KEY=VALUE` strings (the `--set` option) into checked values."""
        out: dict[str, float] = {}
        for item in items or []:
            if "=" not in item:
                raise ParameterError("overrides", item, "KEY=VALUE, e.g. K_psi=20000")
            key, _, text = item.partition("=")
            key = key.strip()
            cls.check_key(key)
            info = cls.INFO[key]
            out[key] = parse_number(key, text.strip(), info.kind, info.unit, info.low, info.high)
        return out

    def table(self) -> str:
        """A readable table of keys, values and units."""
        rows = []
        width = max(10, *(len(k) for k in self.keys()))
        units = max(12, *(len(info.unit) for info in self.INFO.values()))
        for k in self.keys():
            v = np.asarray(getattr(self, k))
            val = f"{float(v):.6g}" if v.ndim == 0 else f"batch{v.shape}"
            info = self.INFO[k]
            rng = f"[{_bound(info, 0)}, {_bound(info, 1)}]"
            rows.append(f"{k:>{width}} = {val:<14} {info.unit:<{units}} {rng:<20} {info.description}")
        return "\n".join(rows)


def _bound(info: ParamInfo, side: int) -> str:
    """The accepted lower (side 0) or upper (1) bound of a parameter, as text."""
    value = (info.low, info.high)[side]
    if value is None and info.kind.startswith("open:"):
        return f"{float(info.kind.split(':')[1 + side]):.4g} (open)"
    return "-" if value is None else f"{value:g}"
