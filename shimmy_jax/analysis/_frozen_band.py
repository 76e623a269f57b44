"""The frozen-speed unstable band a rollout passes through: the constant-speed stability along its speeds."""

from __future__ import annotations

from ..models import GearModel
from ..models._convention import default_model, model_keyword
from ..models._params import Parameters
from ._critical import critical_speeds

__all__ = ["frozen_band"]


@model_keyword
def frozen_band(params: Parameters, v_lo: float, v_hi: float, *, model: GearModel | None = None) -> list[list[float]]:
    """The frozen-speed unstable band(s) [[lo, hi], ...] (m/s) of the straight running between v_lo and v_hi.

    The linear stability of the constant-speed gear (`critical_speeds`), taken over
    [max(v_lo, 0.1), max(v_hi, v_lo + 1)] m/s: the band a rollout passes through.
    """
    model = default_model(model)
    lo = max(float(v_lo), 0.1)
    hi = max(float(v_hi), lo + 1.0)
    bands = critical_speeds(params, lo, hi, model=model).report().unstable_intervals_mps
    return [[float(a), float(b)] for a, b in bands]
