"""A Hopf curve in (speed, a second parameter) by pseudo-arclength continuation of its defining system.

The unknowns u = (V, y, omega, Re q, Im q), 2 n + 3 reals, satisfy the Hopf defining system of
`_hopf` with the parameter key set to y (2 n + 2 equations). Pseudo-arclength: the tangent t spans
the null space of the Jacobian (in scaled unknowns: V and y by their ranges, omega by its start
value), the predictor steps ds along it, and Newton corrects on the system plus t . (u - u_pred) = 0,
so the curve is followed through its turning points in either parameter. The normalisation vector
c is the previous point's eigenvector, so q changes continuously along the curve.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from ..._jit import compiled_lightly
from ._hopf import jacobian_at

__all__ = ["with_value", "curve_residual", "curve_tangent", "curve_correct", "unpack"]

CORRECTOR_ITERATIONS = 8


def with_value(params, key: str, y):
    """`params` with the parameter `key` set to y (traced)."""
    return eqx.tree_at(lambda p: getattr(p, key), params, jnp.asarray(y, jnp.float64))


def unpack(u, n: int):
    """(V, y, omega, q) of the unknowns u."""
    return u[0], u[1], u[2], u[3:3 + n] + 1j * u[3 + n:]


def curve_residual(model, params, key, u, c):
    """The Hopf defining system at u = (V, y, omega, Re q, Im q): 2 n + 2 reals."""
    n = model.n_states
    V, y, omega, q = unpack(u, n)
    A = jacobian_at(model, with_value(params, key, y), V)[0]
    r = A @ q - 1j * omega * q
    norm = jnp.vdot(c, q) - 1.0
    return jnp.concatenate([r.real, r.imag, jnp.stack([norm.real, norm.imag])])


@compiled_lightly
@eqx.filter_jit
def curve_tangent(model, params, key, u, c, scale, t_prev):
    """The unit tangent (scaled unknowns) oriented along t_prev."""
    J = jax.jacfwd(lambda x: curve_residual(model, params, key, x, c))(u) * scale[None, :]
    t = jnp.linalg.svd(J)[2][-1]
    return jnp.where(jnp.dot(t, t_prev) < 0, -t, t)


@compiled_lightly
@eqx.filter_jit
def curve_correct(model, params, key, u_pred, direction, c, scale):
    """Newton on the defining system plus direction . (u - u_pred) / scale = 0.

    Returns:
        (u, relative residual): the corrected point and max |F| / (|omega| max |q|).
    """
    n = model.n_states

    def fn(x):
        return jnp.concatenate([curve_residual(model, params, key, x, c),
                                jnp.dot(direction, (x - u_pred) / scale)[None]])

    def step(_, x):
        return x - jnp.linalg.solve(jax.jacfwd(fn)(x), fn(x))

    u = jax.lax.fori_loop(0, CORRECTOR_ITERATIONS, step, u_pred)
    _, _, omega, q = unpack(u, n)
    res = jnp.max(jnp.abs(fn(u))) / (jnp.abs(omega) * jnp.max(jnp.abs(q)) + 1e-300)
    return u, res
