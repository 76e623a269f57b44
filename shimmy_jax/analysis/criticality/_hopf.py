"""A Hopf point of straight running, refined by Newton on its defining system and differentiable.

At a Hopf point the Jacobian A(V) of the vector field at the straight-running equilibrium has a pair
of eigenvalues +-i omega on the imaginary axis. With q the eigenvector, the defining system in the
2 n + 2 real unknowns (V, omega, Re q, Im q) is

    (A(V) - i omega I) q = 0,       c^H q = 1,

with c a fixed vector (the starting eigenvector): 2 n + 2 real equations. Newton converges
quadratically from a speed a bisection found (`critical_speeds`) or a grid point near the crossing.

Derivatives: the Newton iterations run on values with their gradients stopped, then one more Newton
step is taken from that converged point with the gradients flowing. At a root x* of G(x, p) the step
N(x, p) = x - G_x^-1 G(x, p) has dN/dp = -G_x^-1 G_p, the implicit-function derivative, so the Hopf
speed, frequency and eigenvector carry exact first derivatives in every parameter (the Hopf speed
moves when a parameter does) at the cost of one step.

The adjoint eigenvector p (A^T p = -i omega p, <p, q> = 1 with <a, b> = conj(a) . b) solves the
bordered system [[A^T + i omega I, b], [d^T, 0]] [p; s] = [0; 1] with fixed b, d, nonsingular at a
simple Hopf pair and differentiable.
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp

from ..._jit import compiled_lightly
from ...models._runway import FlatRunway
from .._linearise import straight_running

__all__ = ["HopfState", "adjoint_vector", "jacobian_at", "refine_hopf", "refine_hopf_jit", "pick_pair"]

_FLAT = FlatRunway()
NEWTON_ITERATIONS = 8
"""Newton iterations on the defining system (quadratic convergence: from a bracket of 1e-3 m/s, or a
grid cell of a map, four reach round-off; the others cost a few microseconds)."""


class HopfState(NamedTuple):
    speed: jax.Array
    omega: jax.Array
    q: jax.Array
    y_eq: jax.Array
    A: jax.Array
    equilibrium_ok: jax.Array
    residual: jax.Array


def jacobian_at(model, params, V):
    """(A, y_eq, ok): the Jacobian at the straight-running equilibrium, the equilibrium, its status."""
    y, ok = straight_running(params, V, model=model)
    A = jax.jacfwd(lambda yy: model.rhs(0.0, yy, params, V, _FLAT))(y)
    return A, y, ok


def pick_pair(A):
    """The eigenvalue with positive imaginary part nearest the imaginary axis, and its eigenvector.

    No derivatives (the eigenvector only starts Newton). Where no eigenvalue is complex the
    returned frequency is 0 (a divergence, not a Hopf point).
    """
    w, R = jnp.linalg.eig(jax.lax.stop_gradient(A))
    complex_ = w.imag > 1e-9 * (1.0 + jnp.abs(w))
    k = jnp.argmin(jnp.where(complex_, jnp.abs(w.real), jnp.inf))
    return jnp.where(jnp.any(complex_), w[k], 0.0 + 0.0j), R[:, k]


def _newton_step(model, params, x, c):
    """One Newton step on the defining system, its Jacobian written out from A and dA/dV q."""
    n = model.n_states
    V, omega, qr, qi = x[0], x[1], x[2:2 + n], x[2 + n:]
    A = jacobian_at(model, params, V)[0]

    def a_q(v):
        y = straight_running(params, v, model=model)[0]
        f = lambda yy: model.rhs(0.0, yy, params, v, _FLAT)  # noqa: E731
        return jax.jvp(f, (y,), (qr,))[1], jax.jvp(f, (y,), (qi,))[1]

    (ar, ai), (dar, dai) = jax.jvp(a_q, (V,), (jnp.ones_like(V),))
    cr, ci = c.real, c.imag
    G = jnp.concatenate([ar + omega * qi, ai - omega * qr,
                         jnp.stack([cr @ qr + ci @ qi - 1.0, cr @ qi - ci @ qr])])
    eye = jnp.eye(n)
    J = jnp.block([
        [dar[:, None], qi[:, None], A, omega * eye],
        [dai[:, None], -qr[:, None], -omega * eye, A],
        [jnp.zeros((2, 2)), jnp.stack([cr, -ci]), jnp.stack([ci, cr])],
    ])
    return x - jnp.linalg.solve(J, G)


def refine_hopf(model, params, V0, iterations: int = NEWTON_ITERATIONS, refine: bool = True) -> HopfState:
    """The Hopf point nearest V0 (m/s): Newton on the defining system, exact first derivatives.

    With `refine=False` the speed stays V0 (a speed already on the boundary to the caller's
    tolerance) and only the eigenvector is made differentiable in the parameters at that speed.
    """
    n = model.n_states
    V0 = jnp.asarray(V0, jnp.float64)
    A0 = jax.lax.stop_gradient(jacobian_at(model, params, V0)[0])
    lam, q0 = pick_pair(A0)
    q0 = q0 / jnp.linalg.norm(q0)
    c = jax.lax.stop_gradient(q0)
    x0 = jnp.concatenate([jnp.stack([V0, lam.imag]), q0.real, q0.imag])
    if refine:
        frozen = jax.lax.stop_gradient(params)
        x = jax.lax.fori_loop(0, iterations, lambda i, z: _newton_step(model, frozen, z, c), x0)
        x = _newton_step(model, params, jax.lax.stop_gradient(x), c)
        V = x[0]
    else:
        V = V0
        A = jacobian_at(model, params, V)[0]
        # Eigenvalue and eigenvector at fixed V: the same one-step trick on (A - lam I) q = 0, c^H q = 1.
        M = jnp.block([[A - lam * jnp.eye(n), -q0[:, None]], [jnp.conj(c)[None, :], jnp.zeros((1, 1))]])
        step = jnp.linalg.solve(M, jnp.concatenate([A @ q0 - lam * q0, jnp.zeros(1)]))
        x = jnp.concatenate([jnp.stack([V, (lam - step[n]).imag]),
                             (q0 - step[:n]).real, (q0 - step[:n]).imag])
    A, y, ok = jacobian_at(model, params, V)
    q = x[2:2 + n] + 1j * x[2 + n:]
    res = jnp.max(jnp.abs(A @ q - 1j * x[1] * q)) / (jnp.abs(x[1]) * jnp.max(jnp.abs(q)) + 1e-300)
    return HopfState(V, x[1], q / jnp.linalg.norm(q), y, A, ok, res)


def adjoint_vector(A, omega, q):
    """p with A^T p = -i omega p and <p, q> = conj(p) . q = 1 (bordered solve, differentiable)."""
    n = A.shape[0]
    M = A.T + 1j * omega * jnp.eye(n)
    w, L = jnp.linalg.eig(jax.lax.stop_gradient(M))
    p0 = L[:, jnp.argmin(jnp.abs(w))]
    b = jax.lax.stop_gradient(q)  # not in the range of M: its left null vector conj(q) has conj(q)^T q = |q|^2
    d = jax.lax.stop_gradient(jnp.conj(p0))
    bordered = jnp.block([[M, b[:, None]], [d[None, :], jnp.zeros((1, 1))]])
    p = jnp.linalg.solve(bordered, jnp.zeros(n + 1, jnp.complex128).at[n].set(1.0))[:n]
    return p / jnp.conj(jnp.vdot(p, q))


refine_hopf_jit = compiled_lightly(eqx.filter_jit(refine_hopf))
"""`refine_hopf` jitted once for every caller (the diagram's starts, the Bautin points' l2)."""
