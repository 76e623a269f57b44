"""Stability over a grid: maps of the largest real part, Hopf curves and root loci."""

from __future__ import annotations

import dataclasses
import warnings

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .. import _interrupts
from .._checks import check_arg
from .._errors import ArgumentError
from .._jit import call_compiled, compiled_for, compiled_lightly, in_buckets
from .._json import JsonResult
from ..models import GearModel
from ..models._convention import default_model, model_keyword
from ..models._params import G_STANDARD, Parameters
from ._arguments import _check_params, _flatten_batch
from ._critical import CriticalSpeeds, critical_speeds
from ._linearise import mode_labels, modes

__all__ = ["SPEED", "StabilityMap", "hopf_curve", "stability_map", "root_locus"]

SPEED = "speed"
"""Name of the forward-speed axis of a stability map (V, m/s)."""


# ----- stability maps -------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class StabilityMap(JsonResult):
    """The largest real part of the eigenvalues over a grid of two quantities.

    Attributes:
        x, y: the axis names ("speed" or a parameter key).
        x_values, y_values: the axis values, shapes (nx,), (ny,) (SI units).
        max_real_part: largest real part, 1/s, shape (ny, nx); > 0 is unstable.
        least_damped_mode: index of the least damped mode's dominant coordinate, (ny, nx).
        mode_names: mode name per coordinate index.
        load_rule: whether F_z = M_s g was applied (an M_s axis).
        speed: the fixed speed, m/s, when neither axis is speed (else None).
        units: unit of each axis.
        run_s, compile_s: wall times, s.
    """

    x: str
    y: str
    x_values: np.ndarray
    y_values: np.ndarray
    max_real_part: np.ndarray
    least_damped_mode: np.ndarray
    mode_names: tuple[str, ...]
    load_rule: bool
    speed: float | None
    units: tuple[str, str]
    run_s: float = float("nan")
    compile_s: float = float("nan")


def _batch_with(params: Parameters, values: dict, load_rule: bool, g: float) -> Parameters:
    """`params` with some keys replaced by 1-D arrays (validated), optionally F_z = M_s g."""
    batch = params.replace(**values)
    if load_rule:
        n = max([np.size(v) for v in values.values()] + [1])
        M_s = jnp.broadcast_to(batch.M_s, (n,))
        batch = type(batch)(**{**{k: getattr(batch, k) for k in batch.keys()}, "F_z": M_s * g})
    return batch


@model_keyword
def hopf_curve(
    params: Parameters | None,
    y: str,
    y_values,
    v_min: float = 0.5,
    v_max: float = 90.0,
    *,
    model: GearModel | None = None,
    load_rule: bool | None = None,
    g: float = G_STANDARD,
    **kwargs,
) -> CriticalSpeeds:
    """Critical speeds as a function of one parameter (the Hopf curve), batched over `y_values`.

    Args:
        model: the gear model.
        params: the base parameter set (single).
        y: the parameter key varied.
        y_values: its values (SI units), 1-D.
        v_min, v_max: the speed range, m/s.
        load_rule: F_z = M_s g at every point; default on when `y` is M_s.
        g: gravitational acceleration of the load rule, m/s^2.
        **kwargs: passed to `critical_speeds` (n_grid, max_crossings, xtol).

    Returns:
        `CriticalSpeeds` with batch shape (len(y_values),).
    """
    model = default_model(model)
    params = _check_params(model, params)
    if y == SPEED:
        raise ArgumentError("y", y, "a parameter key (the Hopf curve gives the speed)")
    yv = _axis_values(model, params, y, y_values, "y_values")
    if load_rule is None:
        load_rule = y == "M_s"
    if load_rule and not ("M_s" in params.INFO and "F_z" in params.INFO):
        raise ArgumentError("load_rule", load_rule, f"models with M_s and F_z (not '{model.name}')")
    return critical_speeds(_batch_with(params, {y: yv}, load_rule, g), v_min, v_max, **kwargs, model=model)


_MAP_CHUNK = 256
"""Grid points (map) or speeds (root locus) per call: every map and locus compiles its kernel once."""


@compiled_lightly
@eqx.filter_jit
def _map_core(model, params, V):
    def one(p, v):
        m = modes(p, v, model=model)
        return m.eigenvalues[0].real, m.dominant[0]

    return jax.vmap(one)(params, V)


def _axis_values(model, params, name, values, axis_arg):
    if name == SPEED:
        arr = np.asarray(check_arg(axis_arg, values, "positive", "m/s"), np.float64)
    else:
        params.check_key(name)
        info = params.INFO[name]
        from .._checks import check_value

        arr = np.asarray(check_value(name, values, info.kind, info.unit, info.low, info.high), np.float64)
    if arr.ndim != 1 or arr.size < 2:
        raise ArgumentError(axis_arg, values, f"a 1-D array of at least 2 values of {name}")
    return arr


@model_keyword
def stability_map(
    params: Parameters | None,
    x: str,
    x_values,
    y: str,
    y_values,
    *,
    model: GearModel | None = None,
    speed: float | None = None,
    load_rule: bool | None = None,
    g: float = G_STANDARD,
) -> StabilityMap:
    """The largest real part over an (x, y) grid, as one batched call.

    Args:
        model: the gear model.
        params: the base parameter set (single); the model's defaults if None.
        x, y: axis names: "speed" (V, m/s) or any parameter key (e.g. "M_s", "F_z", "C_psi").
        x_values, y_values: the axis values (SI units), 1-D, at least 2 each.
        speed: the speed, m/s, when neither axis is "speed".
        load_rule: apply F_z = M_s g at every grid point. Default (None): on when one
            axis is M_s and the other is not F_z, as in the paper's Fig. 4.
        g: gravitational acceleration of the load rule, m/s^2.

    Returns:
        `StabilityMap` with `max_real_part` of shape (len(y_values), len(x_values)).
    """
    model = default_model(model)
    import time

    params = _check_params(model, params)
    if params.batch_shape != ():
        raise ArgumentError("params", f"batch shape {params.batch_shape}", "a single base parameter set")
    if x == y:
        raise ArgumentError("y", y, f"an axis other than x = {x!r}")
    xv = _axis_values(model, params, x, x_values, "x_values")
    yv = _axis_values(model, params, y, y_values, "y_values")
    if SPEED not in (x, y):
        if speed is None:
            raise ArgumentError("speed", speed, "a speed > 0 m/s when neither axis is 'speed'")
        speed = float(check_arg("speed", speed, "positive", "m/s"))
    else:
        speed = None
    if load_rule is None:
        load_rule = "M_s" in (x, y) and "F_z" not in (x, y)
    if load_rule and not ("M_s" in params.INFO and "F_z" in params.INFO):
        raise ArgumentError("load_rule", load_rule, f"models with M_s and F_z (not '{model.name}')")
    X, Y = np.meshgrid(xv, yv)  # shape (ny, nx)
    values = {}
    V = np.full(X.size, np.nan if speed is None else speed)
    for name, grid in ((x, X), (y, Y)):
        if name == SPEED:
            V = grid.ravel()
        else:
            values[name] = grid.ravel()
    flat, _ = _flatten_batch(_batch_with(params, values, load_rule, g))
    n = X.size
    flat = type(flat)(**{k: np.broadcast_to(np.asarray(getattr(flat, k)), (n,)) for k in flat.keys()})
    compile_s = 0.0
    t0 = time.perf_counter()

    def solve(piece):  # pieces of _MAP_CHUNK points: one compilation serves every map
        nonlocal compile_s
        p, v = piece
        compiled, seconds = compiled_for(_map_core, model, p, v)
        compile_s += seconds
        return _interrupts.call(compiled, model, p, v)

    re, dom = in_buckets(solve, (flat, V), (_MAP_CHUNK,))
    t2 = time.perf_counter()
    t1 = t0 + compile_s
    unit = lambda n: "m/s" if n == SPEED else params.INFO[n].unit  # noqa: E731
    return StabilityMap(
        x=x, y=y, x_values=xv, y_values=yv, max_real_part=np.asarray(re).reshape(X.shape),
        least_damped_mode=np.asarray(dom).reshape(X.shape), mode_names=mode_labels(model),
        load_rule=bool(load_rule), speed=speed, units=(unit(x), unit(y)), run_s=t2 - t1, compile_s=t1 - t0,
    )


# ----- root locus -------------------------------------------------------------------------------
@compiled_lightly
@eqx.filter_jit
def _locus_core(model, params, speeds):
    m = jax.vmap(lambda v: modes(params, v, model=model))(speeds)
    return m.eigenvalues, m.dominant


@dataclasses.dataclass(frozen=True)
class RootLocus(JsonResult):
    """Every eigenvalue and its mode along a list of speeds (`root_locus`).

    Attributes:
        speeds: the speeds, m/s, shape (nV,).
        eigenvalues: complex, 1/s, shape (nV, n), sorted least damped first at each speed.
        dominant: index of each eigenvector's dominant coordinate, shape (nV, n).
        mode_names: the name of each coordinate (`dominant` indexes it).
    """

    speeds: np.ndarray
    eigenvalues: np.ndarray
    dominant: np.ndarray
    mode_names: tuple[str, ...]

    def __getitem__(self, key: str):
        """Deprecated: the dict access of earlier releases (`locus["speeds"]`); use the attributes."""
        if key not in {f.name for f in dataclasses.fields(self)}:
            raise KeyError(key)
        warnings.warn(f'root_locus(...)["{key}"] is deprecated and will be removed in the next release; '
                      f"use root_locus(...).{key}", DeprecationWarning, stacklevel=2)
        return getattr(self, key)

    def keys(self):
        """Deprecated with the dict access: the field names (so `dict(locus)` still works)."""
        warnings.warn("root_locus(...).keys() is deprecated and will be removed in the next release; use the "
                      "attributes speeds, eigenvalues, dominant, mode_names", DeprecationWarning, stacklevel=2)
        return [f.name for f in dataclasses.fields(self)]

    def __contains__(self, key) -> bool:
        return key in {f.name for f in dataclasses.fields(self)}


@model_keyword
def root_locus(params: Parameters | None, speeds, *, model: GearModel | None = None) -> RootLocus:
    """Every eigenvalue and its mode along a list of speeds (one batched call).

    Args:
        model: the gear model.
        params: one parameter set (the model's defaults if None).
        speeds: speeds, m/s, 1-D, each > 0.

    Returns:
        a `RootLocus` (speeds, eigenvalues least damped first, dominant coordinates, mode names).
    """
    model = default_model(model)
    params = _check_params(model, params)
    if params.batch_shape != ():
        raise ArgumentError("params", f"batch shape {params.batch_shape}", "a single parameter set")
    v = np.asarray(check_arg("speeds", speeds, "positive", "m/s"), np.float64)
    if v.ndim != 1 or v.size < 1:
        raise ArgumentError("speeds", speeds, "a 1-D array of speeds > 0 (m/s)")
    w, dom = in_buckets(lambda piece: call_compiled(_locus_core, model, params, jnp.asarray(piece)), v, (_MAP_CHUNK,))
    return RootLocus(speeds=v, eigenvalues=np.asarray(w), dominant=np.asarray(dom), mode_names=mode_labels(model))

