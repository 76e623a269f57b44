"""Sensitivities of critical speeds to every parameter, by the implicit function theorem.

At a crossing `Re(lambda_c(V_c, p)) = 0`, so by the implicit function theorem
`dV_c/dp = -(dRe lambda_c/dp) / (dRe lambda_c/dV)` with `dlambda = L[c] (dJ) R[:, c]`
(first-order eigenvalue perturbation) and `dJ` the total derivative of the Jacobian
(through the equilibrium solve).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._checks import check_arg
from .._errors import ArgumentError
from ..models import GearModel
from ..models._convention import default_model, model_keyword
from ..models._params import Parameters
from ._arguments import _check_params
from ._linearise import linearise, modes

__all__ = ["critical_speed_sensitivities"]


def _eigen_derivatives(model, params, V):
    """dRe(lambda_c)/dp per field, dRe(lambda_c)/dV and lambda_c, the least damped eigenvalue."""
    m = modes(params, V, model=model)
    r, l_ = m.right[:, 0], m.left[0, :]
    dJ_dp, dJ_dV = jax.jacfwd(lambda p, v: linearise(p, v, model=model), argnums=(0, 1))(params, V)
    # First-order perturbation of a simple eigenvalue: dlambda = l (dJ) r with l r = 1.
    dre = jax.tree_util.tree_map(lambda dJ: jnp.real(l_ @ dJ @ r), dJ_dp)
    return dre, jnp.real(l_ @ dJ_dV @ r), m.eigenvalues[0]


def _sensitivity_core(model, params, v):
    dre_dp, dre_dv, lam = _eigen_derivatives(model, params, v)
    return jax.tree_util.tree_map(lambda d: -d / dre_dv, dre_dp), lam


@eqx.filter_jit
def _sensitivity_batch(model, params, speeds):
    """Sensitivities at each speed (shape (k,)) of one set."""
    return jax.vmap(lambda v: _sensitivity_core(model, params, v))(speeds)


@eqx.filter_jit
def _sensitivity_sets(model, params, speeds):
    """Sensitivities of a flat batch of sets (n,) at their crossing slots (n, k)."""
    return jax.vmap(lambda p, vs: jax.vmap(lambda v: _sensitivity_core(model, p, v))(vs))(params, speeds)


def _check_on_axis(speeds, lam, name="speeds") -> None:
    """Refuses speeds where the least damped eigenvalue is not on the imaginary axis."""
    lam = np.asarray(lam)
    off = np.abs(lam.real) > 1e-6 * np.maximum(1.0, np.abs(lam))
    if np.any(off):
        i = int(np.argmax(off.ravel()))
        raise ArgumentError(name, float(np.asarray(speeds).ravel()[i]),
                            "critical speeds of this parameter set (where max Re lambda = 0, e.g. from "
                            f"critical_speeds); here max Re lambda = {float(lam.real.ravel()[i]):.6g} 1/s")


@model_keyword
def critical_speed_sensitivities(
    params: Parameters,
    speeds,
    *,
    model: GearModel | None = None,
) -> list[dict[str, float]]:
    """The derivative of each critical speed with respect to every parameter.

    Implicit function theorem on the crossing condition Re(lambda_c(V, p)) = 0:
    dV_c/dp = -(dRe lambda_c/dp) / (dRe lambda_c/dV), with the eigenvalue derivatives
    from the left and right eigenvectors of the crossing eigenvalue.

    Args:
        model: the gear model.
        params: one parameter set (no batch axes).
        speeds: critical speeds of this set, m/s (e.g. `report.critical_speeds_mps`).

    Returns:
        One dict per speed: {parameter key: dV_c/dp in (m/s) per unit of the parameter}.
    """
    model = default_model(model)
    params = _check_params(model, params)
    if params.batch_shape != ():
        raise ArgumentError("params", f"batch shape {params.batch_shape}", "a single parameter set")
    v = np.atleast_1d(check_arg("speeds", speeds, "positive", "m/s")).astype(np.float64)
    if v.ndim != 1:
        raise ArgumentError("speeds", speeds, "a 1-D list of speeds (m/s)")
    if v.size == 0:
        return []
    out, lam = _sensitivity_batch(model, params, jnp.asarray(v))
    _check_on_axis(v, lam)
    return [{k: float(np.asarray(getattr(out, k))[i]) for k in params.keys()} for i in range(v.size)]

