"""Least-squares solves of a fit's residuals (optimistix Levenberg-Marquardt, with their Jacobian), predictions.

One program per kernel and shape (`eqx.filter_jit`) serves every stage of `identify` on that shape:
what differs between stages (the parameters frozen by a mask, the step limit, the stopping
tolerance, the solver's tolerances) are arguments, not constants. The Levenberg-Marquardt solver is
optimistix's (its damped Newton descent and trust region, `AbstractGaussNewton`), in unknowns scaled
to unit Jacobian columns at the start; only its stopping rule is added to:

- the Gauss-Newton decrement, r^T J (J^T J)^+ J^T r (the decrease of |r|^2 a full Gauss-Newton step
  predicts), below `decrement_tol`: with residuals in noise units this is the squared distance to the
  optimum in standard errors, so 0.01 stops within 0.1 standard error in every direction
  (optimistix's own Cauchy test, every residual component steady to rtol, atol, also stops it);
- a step limit `steps` (at most the static `max_steps`).

The solve returns the residuals and the Jacobian of the last accepted point (what the statistics
need) from the linearisation the last step made, so no separate Jacobian program is compiled.
"""

from __future__ import annotations

from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import optimistix as optx
from jax.flatten_util import ravel_pytree

from ..._jit import call_compiled

__all__ = ["least_squares", "predict", "decrement", "INITIAL_DAMPING", "SCALE_COLUMNS", "TRUST_GROW"]

INITIAL_DAMPING = 1e-2
"""Levenberg-Marquardt's first damping relative to the Jacobian's column norms at the start (optimistix
starts at a damping of 1 on the unknowns it is given; the unknowns are scaled to make that this)."""

SCALE_COLUMNS = True
"""Whether the unknowns are scaled to unit Jacobian columns (False: as given, for an ablation)."""

TRUST_GROW = 0.5
"""The trust region grows after a step that achieved this fraction of its predicted decrease
(optimistix's default is 0.99, which keeps a fit's damping, once it has grown, for tens of steps
that each shrink the cost a little)."""


def decrement(J, r):
    """The Gauss-Newton decrement r^T J (J^T J)^+ J^T r (zero columns and null directions left out)."""
    g = J.T @ r
    lam, V = jnp.linalg.eigh(J.T @ J)
    keep = lam > 1e-13 * jnp.max(lam)
    return jnp.sum(jnp.where(keep, (V.T @ g) ** 2 / jnp.where(keep, lam, 1.0), 0.0))


class _FitLM(optx.AbstractGaussNewton):
    """optimistix's Levenberg-Marquardt with the fit's stopping rule (the decrement and a step limit in
    the arguments' "lm_decrement" and "lm_steps")."""

    rtol: float
    atol: float
    norm: Callable
    descent: optx.DampedNewtonDescent
    search: optx.ClassicalTrustRegion
    verbose: Callable

    def __init__(self, rtol, atol):
        self.rtol, self.atol, self.norm = rtol, atol, optx.max_norm
        self.descent = optx.DampedNewtonDescent()
        self.search = optx.ClassicalTrustRegion(high_cutoff=TRUST_GROW)
        self.verbose = lambda **kw: None

    def terminate(self, fn, y, args, options, state, tags):
        done, result = super().terminate(fn, y, args, options, state, tags)
        info = state.f_info
        small = jnp.logical_not(state.first_step) & (
            decrement(info.jac.as_matrix(), info.residual) < args["lm_decrement"])
        return done | small | (state.num_steps >= args["lm_steps"]), result


@eqx.filter_jit
def _lm(kernel, x0, args, unit, rtol, atol, max_steps):
    # Solved for z = x / unit: the damping of Levenberg-Marquardt (a multiple of the identity) then acts
    # alike on every unknown whatever its sensitivity.
    def fn(z, a):
        return kernel.residuals(jax.tree.map(jnp.multiply, z, unit), a)

    z0 = jax.tree.map(jnp.divide, x0, unit)
    sol = optx.least_squares(fn, _FitLM(rtol, atol), z0, args, options={"jac": "fwd"},
                             max_steps=max_steps, throw=False)
    info = sol.state.f_info
    J, r = info.jac.as_matrix(), info.residual
    dec = decrement(J, r)
    ok = (sol.result == optx.RESULTS.successful) & ((dec < args["lm_decrement"]) | sol.state.terminate)
    x = jax.tree.map(jnp.multiply, sol.value, unit)
    return x, ok, sol.stats["num_steps"], r, J / ravel_pytree(unit)[0][None, :]


def least_squares(kernel, x0, args, steps: int, decrement_tol: float, rtol: float = 1e-7, atol: float = 1e-9,
                  max_steps: int = 200):
    """Minimises |kernel.residuals(x, args)|^2 from x0 by Levenberg-Marquardt, in unknowns scaled to unit
    Jacobian columns at x0.

    The first step of the same compiled program gives the Jacobian at x0 (a one-step solve returns x0
    and the linearisation there); its column norms scale the unknowns of the solve proper.

    Args:
        steps: this solve's step limit (traced: stages with different limits share a program).
        decrement_tol: stop once the Gauss-Newton decrement (in the residuals' units squared) is below it.
        rtol, atol: optimistix's Cauchy test (every residual and unknown steady to these).
        max_steps: the static step limit of the compiled loop (at least `steps`).

    Returns:
        (x, converged, steps taken, residuals, Jacobian): the solution pytree; whether the decrement (or
        the Cauchy test) was met; the residuals and their Jacobian with respect to the flattened x
        (theta first, then u row by row) at the solution.
    """
    flat, unravel = ravel_pytree(x0)
    ones = unravel(jnp.ones_like(flat))
    a = {**args, "lm_steps": jnp.asarray(min(steps, max_steps)), "lm_decrement": jnp.asarray(float(decrement_tol))}
    if not SCALE_COLUMNS:
        x, ok, k, r, J = call_compiled(_lm, kernel, x0, a, ones, rtol, atol, max_steps)
        return x, bool(ok), int(k), r, J
    a["lm_steps"] = jnp.asarray(1)
    _, _, _, _, J0 = call_compiled(_lm, kernel, x0, a, ones, rtol, atol, max_steps)
    norms = jnp.linalg.norm(J0, axis=0)
    unit = unravel(jnp.where(norms > 0, 1.0 / (jnp.sqrt(INITIAL_DAMPING) * jnp.where(norms > 0, norms, 1.0)), 1.0))
    a["lm_steps"] = jnp.asarray(max(min(steps, max_steps) - 1, 1))
    x, ok, k, r, J = call_compiled(_lm, kernel, x0, a, unit, rtol, atol, max_steps)
    return x, bool(ok), int(k) + 1, r, J


@eqx.filter_jit
def predict(kernel, x, args):
    """`kernel.predict` compiled."""
    return kernel.predict(x, args)
