"""Least-squares solves of a fit's residuals: optimistix Levenberg-Marquardt, and the Jacobian.

Both are compiled once per kernel and shape (`eqx.filter_jit`); the stages of `identify` that share
shapes (the state-only and the full multiple-shooting fit) share one program, the parameters being
frozen by a mask that is an argument, not a constant.
"""

from __future__ import annotations

import equinox as eqx
import jax
import optimistix as optx
from jax.flatten_util import ravel_pytree

__all__ = ["least_squares", "jacobian"]


@eqx.filter_jit
def _lm(kernel, x0, args, rtol, atol, max_steps):
    solver = optx.LevenbergMarquardt(rtol=rtol, atol=atol)
    sol = optx.least_squares(kernel.residuals, solver, x0, args, options={"jac": "fwd"},
                             max_steps=max_steps, throw=False)
    return sol.value, sol.result == optx.RESULTS.successful, sol.stats["num_steps"]


def least_squares(kernel, x0, args, rtol: float = 1e-7, atol: float = 1e-9, max_steps: int = 100):
    """Minimises |kernel.residuals(x, args)|^2 from x0 by Levenberg-Marquardt.

    Returns:
        (x, converged, steps): the solution pytree, whether optimistix reports success, the steps.
    """
    x, ok, steps = _lm(kernel, x0, args, rtol, atol, max_steps)
    return x, bool(ok), int(steps)


@eqx.filter_jit
def _jac(kernel, x, args):
    flat, unravel = ravel_pytree(x)
    J = jax.jacfwd(lambda f: kernel.residuals(unravel(f), args))(flat)
    return kernel.residuals(x, args), J


def jacobian(kernel, x, args):
    """(residuals, Jacobian with respect to the flattened x: theta first, then u row by row)."""
    return _jac(kernel, x, args)


@eqx.filter_jit
def predict(kernel, x, args):
    """`kernel.predict` compiled."""
    return kernel.predict(x, args)
