"""The arguments of the stability analyses: speed ranges and parameter sets, checked and flattened."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from .._checks import check_arg
from .._errors import ArgumentError
from ..models import GearModel
from ..models._convention import model_and_params
from ..models._params import Parameters

__all__ = ["check_speed_range"]


def check_speed_range(v_min, v_max, names=("v_min", "v_max")) -> tuple[float, float]:
    """Checks a speed range: finite, 0 < v_min < v_max <= 300 m/s (`models.MAX_SPEED`), in m/s.

    V = 0 is excluded: the tire-lag equation lam' = -(V/sigma) lam + ... loses its
    decay there, so the linearisation has a zero eigenvalue at rest.
    """
    from ..models._base import MAX_SPEED

    lo = float(check_arg(names[0], v_min, "positive", "m/s", None, MAX_SPEED))
    hi = float(check_arg(names[1], v_max, "positive", "m/s", None, MAX_SPEED))
    if not lo < hi:
        raise ArgumentError(names[1], hi, f"a speed > {names[0]} = {lo:.6g} m/s")
    return lo, hi


def _check_params(model: GearModel, params) -> Parameters:
    model, params = model_and_params(model, params)
    model.check_params(params)  # conditions between values (e.g. T7's strut buckling load)
    return params


def _flatten_batch(params: Parameters) -> tuple[Parameters, tuple[int, ...]]:
    """Broadcasts every field to the batch shape and flattens it to one axis."""
    shape = params.batch_shape
    n = int(np.prod(shape)) if shape else 1
    fields = {k: jnp.broadcast_to(jnp.asarray(getattr(params, k), jnp.float64), shape).reshape(n)
              for k in params.keys()}
    return type(params)(**fields), shape
