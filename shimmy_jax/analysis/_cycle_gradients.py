"""Gradients of the limit-cycle amplitude, by implicit differentiation of the shooting equations.

The amplitude of a converged cycle is differentiable by the implicit function
theorem (`cycle_amplitude`): dA/dp = dA/dp|_z - lambda^T dF/dp with
(dF/dz)^T lambda = dA/dz, all Jacobians taken in forward mode.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from ..models import GearModel
from ..models._convention import default_model
from ..models._params import Parameters
from ..models._runway import FlatRunway
from ._shooting import CYCLE_ATOL, CYCLE_RTOL, Cycle, _amplitudes, _newton, _residual

__all__ = ["cycle_amplitude"]


# ----- gradients of the cycle amplitude -------------------------------------------------------------
_GRAD_TOL = dict(rtol=CYCLE_RTOL, atol=CYCLE_ATOL, max_steps=20_000)


def _amp_of(model, params, V, z):
    n = model.n_states
    amps = _amplitudes(model, params, V, z[:n], z[n], _GRAD_TOL["rtol"], _GRAD_TOL["atol"], _GRAD_TOL["max_steps"])
    return amps[model.index(model.angle)]


def _res_of(model, params, V, z, y_ref):
    n = model.n_states
    f_ref = model.rhs(0.0, y_ref, params, V, FlatRunway())
    return _residual(model, params, V, z[:n], z[n], y_ref, f_ref, _GRAD_TOL["rtol"], _GRAD_TOL["atol"],
                     _GRAD_TOL["max_steps"])


def _converge(model, params, V, z0):
    n = model.n_states
    y_ref = z0[:n]
    f_ref = model.rhs(0.0, y_ref, params, V, FlatRunway())
    z, ok, _, _ = _newton(model, params, V, z0, y_ref, f_ref, jnp.asarray(_GRAD_TOL["rtol"]),
                          jnp.asarray(_GRAD_TOL["atol"]), _GRAD_TOL["max_steps"], 1e-10, 30)
    # A failed Newton solve must not pass for a cycle: poison the answer.
    return jnp.where(ok, z, jnp.nan)


@eqx.filter_custom_vjp
def _cycle_amp(diff, model, z0):
    params, V = diff
    z = _converge(model, params, V, z0)
    return _amp_of(model, params, V, z)


@_cycle_amp.def_fwd
def _cycle_amp_fwd(perturbed, diff, model, z0):
    del perturbed
    params, V = diff
    z = _converge(model, params, V, z0)
    return _amp_of(model, params, V, z), z


@_cycle_amp.def_bwd
def _cycle_amp_bwd(z, g, perturbed, diff, model, z0):
    """Implicit function theorem: dA/dp = A_p - lambda^T F_p with F_z^T lambda = A_z."""
    del perturbed
    params, V = diff
    n = model.n_states
    y_ref = z0[:n]
    F_z = jax.jacfwd(lambda zz: _res_of(model, params, V, zz, y_ref))(z)
    A_z = jax.jacfwd(lambda zz: _amp_of(model, params, V, zz))(z)
    lam = jnp.linalg.solve(F_z.T, A_z)

    def total(d):
        p, v = d
        return _amp_of(model, p, v, z) - jnp.dot(lam, _res_of(model, p, v, z, y_ref))

    # Forward mode over the (few) parameters: the flow only supports forward derivatives here.
    leaves, treedef = jax.tree_util.tree_flatten(diff)
    flat_grad = jax.jacfwd(lambda ls: total(jax.tree_util.tree_unflatten(treedef, ls)))(leaves)
    return jax.tree_util.tree_map(lambda x: g * x, jax.tree_util.tree_unflatten(treedef, flat_grad))


def cycle_amplitude(params: Parameters, V, guess, *, model: GearModel | None = None):
    """The limit-cycle amplitude (largest |angle - equilibrium|, rad) as a differentiable function.

    Newton's method converges the cycle from `guess` (a `Cycle`, or a pair (y0, T)) at the
    given parameters; `jax.grad` with respect to `params` (and `V`) goes through the
    converged cycle by implicit differentiation of the shooting equations, so its cost
    does not depend on the Newton iterations. The result is NaN where Newton fails.

    Args:
        params: parameter set (a pytree; differentiate with respect to it).
        V: speed, m/s.
        guess: a nearby cycle.
        model: gear model (default `NLG5()`).

    Returns:
        Scalar JAX array.
    """
    model = default_model(model)
    if isinstance(guess, Cycle):
        y0, T = guess.y0, guess.period_s
    else:
        y0, T = guess
    z0 = jnp.concatenate([jnp.asarray(y0, jnp.float64), jnp.asarray([T], jnp.float64)])
    return _cycle_amp((params, jnp.asarray(V, jnp.float64)), model, z0)
