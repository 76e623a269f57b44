"""Calibration targets: the cases of a target file (TOML or JSON) and the fitted parameters' bounds.

`load_targets` reads a file into `CalibrationCase`s (base parameter set with overrides,
optionally the load rule F_z = M_s g, target critical speeds in km/h or m/s and optionally
a target limit-cycle amplitude at a given speed) and the `[free]` table of bounds, refusing
an unknown key or a bad value with the file and the case named.
"""

from __future__ import annotations

import dataclasses
import json
import tomllib
import warnings
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from .._checks import check_arg, check_value
from .._errors import ParameterError
from ..models import GearModel
from ..models._convention import default_model

__all__ = ["CalibrationCase", "load_targets", "parse_free"]


@dataclasses.dataclass(frozen=True)
class CalibrationCase:
    """One target case.

    Attributes:
        name: label.
        overrides: parameter values of this case (SI), applied to the calibrated set, as
            (key, value) pairs (a tuple, so that a case is hashable: it is static under jit).
        load_rule: apply F_z = M_s g after the overrides.
        critical_speeds_mps: target critical speeds, m/s, increasing.
        amplitude_rad: target limit-cycle amplitude, rad (None: no amplitude target).
        amplitude_speed_mps: speed of the amplitude target, m/s.
        weight: multiplies this case's residuals.
    """

    name: str
    overrides: tuple
    load_rule: bool
    critical_speeds_mps: tuple
    amplitude_rad: float | None = None
    amplitude_speed_mps: float | None = None
    weight: float = 1.0


def _case_from(obj: Mapping, i: int, model: GearModel, source: str) -> CalibrationCase:
    where = f"{source}: case {i + 1}"
    known = {"name", "set", "load_rule", "critical_speeds_kmh", "critical_speeds_mps", "amplitude_rad",
             "amplitude_speed_kmh", "amplitude_speed_mps", "weight"}
    for k in obj:
        if k not in known:
            raise ParameterError(k, obj[k], f"one of: {', '.join(sorted(known))}", f"unknown key in {where}")
    overrides = dict(obj.get("set", {}))
    for k, v in overrides.items():  # a case is one gear: one number per key
        if isinstance(v, (list, tuple, dict)):
            raise ParameterError(k, v, "a single number (SI): a calibration case is one parameter set", where)
    try:
        model.Params.validate_mapping(overrides)
    except ParameterError as exc:
        raise ParameterError(exc.key, exc.value, exc.accepted, exc.reason, message=f"{where}: {exc}") from None
    if "critical_speeds_kmh" in obj and "critical_speeds_mps" in obj:
        raise ParameterError("critical_speeds_kmh", obj["critical_speeds_kmh"], "either km/h or m/s, not both",
                             where)
    if "critical_speeds_kmh" in obj:
        speeds = np.asarray(check_arg("critical_speeds_kmh", obj["critical_speeds_kmh"], "positive", "km/h")) / 3.6
    else:
        speeds = np.asarray(check_arg("critical_speeds_mps", obj.get("critical_speeds_mps", []) or [1.0],
                                      "positive", "m/s")) if obj.get("critical_speeds_mps") else np.zeros(0)
    speeds = np.atleast_1d(speeds)
    if np.any(np.diff(speeds) <= 0):
        raise ParameterError("critical_speeds", speeds.tolist(), "increasing speeds", where)
    amp = obj.get("amplitude_rad")
    amp_v = None
    if amp is not None:
        amp = float(check_arg("amplitude_rad", amp, "positive", "rad"))
        if "amplitude_speed_kmh" in obj:
            amp_v = float(check_arg("amplitude_speed_kmh", obj["amplitude_speed_kmh"], "positive", "km/h")) / 3.6
        elif "amplitude_speed_mps" in obj:
            amp_v = float(check_arg("amplitude_speed_mps", obj["amplitude_speed_mps"], "positive", "m/s"))
        else:
            raise ParameterError("amplitude_speed_kmh", None, "the speed of the amplitude target (km/h or m/s)",
                                 where)
    if speeds.size == 0 and amp is None:
        raise ParameterError("critical_speeds_kmh", None, "at least one target (critical speeds or amplitude)",
                             where)
    weight = float(check_arg("weight", obj.get("weight", 1.0), "positive"))
    return CalibrationCase(name=str(obj.get("name", f"case {i + 1}")),
                           overrides=tuple((k, float(v)) for k, v in overrides.items()),
                           load_rule=bool(obj.get("load_rule", False)),
                           critical_speeds_mps=tuple(float(v) for v in speeds), amplitude_rad=amp,
                           amplitude_speed_mps=amp_v, weight=weight)


def load_targets(path: str | Path, *args, model: GearModel | None = None) -> tuple[list[CalibrationCase], dict]:
    """Reads a target file (TOML or JSON by extension) for `model` (default: the paper's `NLG5()`).

    The older call `load_targets(path, model)` still works for one release, with a `DeprecationWarning`.

    Layout (TOML shown; JSON has the same keys)::

        [free]                      # parameters to fit and their bounds (SI)
        I_p = [0.1, 10.0]
        n = [0.01, 0.5]

        [[case]]
        name = "M_s = 750 kg"
        set = { M_s = 750.0 }       # overrides of this case (SI)
        load_rule = true            # F_z = M_s g
        critical_speeds_kmh = [54.0, 152.0]
        amplitude_rad = 0.045       # optional: limit-cycle amplitude
        amplitude_speed_kmh = 100.0
        weight = 1.0                # optional

    Returns:
        (cases, free) with free = {key: (lower, upper)}.

    Raises:
        ParameterError: for an unreadable file, an unknown key or a bad value (naming the file and case).
    """
    if args:
        if len(args) > 1 or model is not None:
            raise TypeError("load_targets() takes the path and model= (one model)")
        warnings.warn("load_targets(path, model) is deprecated and will be removed in the next release; "
                      "call load_targets(path, model=model)", DeprecationWarning, stacklevel=2)
        model = args[0]
    model = default_model(model)
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ParameterError("targets_file", str(path), "a readable UTF-8 TOML or JSON file", str(exc)) from None
    try:
        data = json.loads(text) if path.suffix.lower() == ".json" else tomllib.loads(text)
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ParameterError("targets_file", str(path), "a valid TOML (.toml) or JSON (.json) file", str(exc)) from None
    cases = data.get("case")
    if not isinstance(cases, list) or not cases:
        raise ParameterError("case", cases, "one or more [[case]] tables", f"in {path}")
    free = parse_free(data.get("free", {}), model, str(path))
    return [_case_from(c, i, model, str(path)) for i, c in enumerate(cases)], free


def parse_free(obj: Mapping, model: GearModel, source: str = "free") -> dict:
    """{key: (lower, upper)} of the parameters to fit, each checked (0 < lower < upper)."""
    if not isinstance(obj, Mapping) or not obj:
        raise ParameterError("free", obj, "a table of key = [lower, upper] (SI)", f"in {source}")
    out = {}
    for key, b in obj.items():
        model.Params.check_key(key)
        if not (isinstance(b, (list, tuple)) and len(b) == 2):
            raise ParameterError(key, b, "[lower, upper] with 0 < lower < upper (SI)", f"in {source}")
        info = model.Params.INFO[key]  # each bound inside the key's accepted range (a fit cannot leave it)
        try:
            lo, hi = (float(check_arg(key, x, "positive", info.unit)) for x in b)
            check_value(key, [lo, hi], info.kind, info.unit, info.low, info.high)
        except ParameterError as exc:
            raise ParameterError(key, b, exc.accepted, exc.reason, message=f"{source}: [free] {key} = {b!r}: a "
                                 f"bound is not accepted ({exc.reason}); accepted: {exc.accepted}") from None
        if not lo < hi:
            raise ParameterError(key, b, "[lower, upper] with 0 < lower < upper (SI)", f"in {source}")
        out[key] = (lo, hi)
    return out
