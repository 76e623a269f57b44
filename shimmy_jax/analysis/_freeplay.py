"""Linear stability of a gear with torsional freeplay: the linearisations inside and outside the gap."""

from __future__ import annotations

import numpy as np

from ..models import GearModel
from ..models._convention import default_model, model_keyword
from ..models._params import Parameters
from ._arguments import _check_params
from ._critical import critical_speeds

__all__ = ["FREEPLAY_NOTE", "freeplay_linearisations"]


FREEPLAY_NOTE = (
    "torsional freeplay: the linearisation at straight running sees the inside of the gap, where the "
    "strut keeps only the share 'stiffness_slope_inside' of K_psi, and is exact only for motions smaller "
    "than the gap; the one outside it (full K_psi) holds for motions much larger than the gap. Whether "
    "and how much a gear with freeplay shimmies (a cycle of amplitude of the order of the gap, bistable "
    "bands) is decided by the nonlinear analyses: sweep (with several psi0), cycles and simulate."
)


@model_keyword
def freeplay_linearisations(
    params: Parameters | None,
    v_min: float = 0.5,
    v_max: float = 90.0,
    *,
    model: GearModel | None = None,
    n_grid: int = 200,
) -> dict | None:
    """Linear stability inside and outside a torsional freeplay gap, for a model with `psi_freeplay`.

    Inside the gap (straight running, |psi| << b) the spring sees the dead zone's slope
    d'(0) = 1 - b / sqrt(b^2 + eps^2) (0.00125 with eps = b/20): the strut has almost no torsional
    stiffness. Outside it (|psi| >> b) the slope tends to 1: the full K_psi, which is the same
    linearisation as without freeplay (`psi_freeplay` = 0). Neither decides whether the gear
    shimmies: that is a question for the nonlinear analyses (`FREEPLAY_NOTE`).

    Args:
        model: the gear model.
        params: one parameter set (the model's defaults if None).
        v_min, v_max, n_grid: the speed range (m/s) and search grid, as in `critical_speeds`.

    Returns:
        None where the model has no `psi_freeplay` key or it is 0; otherwise a dict (plain Python
        values) with `half_gap_rad`, `smoothing_rad` (the edge width used), `stiffness_slope_inside`,
        `K_psi_inside` (N m/rad), `inside_gap` and `outside_gap` (each with `critical_speeds_mps`,
        `unstable_intervals_mps`, `crossings`, `max_real_part` and `verdict`) and `note`.
    """
    model = default_model(model)
    params = _check_params(model, params)
    if "psi_freeplay" not in params.INFO or params.batch_shape != ():
        return None
    b = float(np.asarray(params.psi_freeplay))
    if b == 0.0:
        return None
    from ..models._nlg5 import freeplay_slope

    smoothing = float(np.asarray(params.freeplay_smoothing)) or b / 20.0
    slope = float(freeplay_slope(params))

    def part(p):
        rep = critical_speeds(p, v_min, v_max, n_grid=n_grid, model=model).report()
        return {**rep.to_json_dict(), "verdict": rep.verdict()}

    return {
        "half_gap_rad": b,
        "smoothing_rad": smoothing,
        "stiffness_slope_inside": slope,
        "K_psi_inside": slope * float(np.asarray(params.K_psi)),
        "inside_gap": part(params),
        "outside_gap": part(params.replace(psi_freeplay=0.0)),
        "note": FREEPLAY_NOTE,
    }
