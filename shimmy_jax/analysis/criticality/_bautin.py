"""The second Lyapunov coefficient l2 at a Bautin (generalised Hopf) point.

At a Bautin point the first Lyapunov coefficient vanishes and the onset's character is decided one
order higher: l2 < 0 and a fold-of-cycles curve leaves the point on the subcritical side (a stable
large cycle and an unstable small one meet there: the bistable band); l2 > 0, the fold curve leaves
on the supercritical side. The normal form on the centre manifold is

    z' = (mu + i omega) z + c1 z |z|^2 + c2 z |z|^4 + ...,    l1 = Re c1 / omega,  l2 = Re c2 / omega,

so the radius obeys r' = r (mu + omega l1 r^2 + omega l2 r^4): near the Bautin point the fold of
cycles lies at |z|^2 = -l1 / (2 l2), speed offset mu = omega l1^2 / (4 l2).

Kuznetsov's n-dimensional formula (Elements of Applied Bifurcation Theory, 3rd ed., section 8.7),
with A q = i omega q, A^T p = -i omega p, <q, q> = 1, <p, q> = 1 (`_hopf`), B, C, D, E the
second to fifth derivatives of the vector field at the equilibrium and h_jk the coefficients of the
centre manifold x = y_eq + z q + conj(z q) + sum h_jk z^j conj(z)^k / (j! k!):

    h20 = (2 i omega - A)^-1 B(q, q)                h11 = -A^-1 B(q, conj q)
    h30 = (3 i omega - A)^-1 [C(q, q, q) + 3 B(q, h20)]
    G21 = <p, F21>,  F21 = C(q, q, conj q) + B(conj q, h20) + 2 B(q, h11)
    (i omega - A) h21 = F21 - G21 q,  <p, h21> = 0  (a bordered solve)
    h31 = (2 i omega - A)^-1 [D(q,q,q,conj q) + 3 C(q,q,h11) + 3 C(q,conj q,h20) + 3 B(h20,h11)
                              + B(conj q,h30) + 3 B(q,h21) - 3 G21 h20]
    h22 = -A^-1 [D(q,q,conj q,conj q) + 4 C(q,conj q,h11) + C(conj q,conj q,h20) + C(q,q,conj h20)
                 + 2 B(h11,h11) + 2 B(q,conj h21) + 2 B(conj q,h21) + B(conj h20,h20) - 2 (G21 + conj G21) h11]
    G32 = <p, E(q,q,q,conj q,conj q) + D(q,q,q,conj h20) + 3 D(q,conj q,conj q,h20) + 6 D(q,q,conj q,h11)
              + C(conj q,conj q,h30) + 3 C(q,q,conj h21) + 6 C(q,conj q,h21) + 3 C(q,conj h20,h20)
              + 6 C(q,h11,h11) + 6 C(conj q,h20,h11) + 2 B(conj q,h31) + 3 B(q,h22) + B(conj h20,h30)
              + 3 B(conj h21,h20) + 6 B(h11,h21)>
    l1 = Re G21 / (2 omega),    l2 = Re G32 / (12 omega).

l2 is a coordinate invariant where l1 = 0 (at a Bautin point); elsewhere the same formula depends on
the normalisation and is not a property of the gear. Units as l1 (`_lyapunov`): the model's state
units, 1 / (s unit^4).

The derivatives, exact to round-off, are taken once at the equilibrium and only on real vectors (the
vector field may compare and branch): the full second- and third-derivative tensors by `jax.jacfwd`
(n^3 and n^4 entries), the fourth derivatives as the two n x n matrices u -> D(q, q, q, u) and
u -> D(q, q, conj q, u), and E(q, q, q, conj q, conj q), both by nested `jax.jvp` along the real
vectors v_j = Re(exp(i theta_j) q) (five angles) and polarisation (the comment in the code).
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp

from ..._jit import call_compiled, compiled_lightly
from ...models import GearModel
from ...models._convention import default_model, model_keyword
from ...models._params import Parameters
from ...models._runway import FlatRunway
from ._hopf import adjoint_vector, refine_hopf, refine_hopf_jit
from ._multilinear import nested_jvp

__all__ = ["BautinTerms", "bautin_core", "bautin_terms", "second_lyapunov", "second_lyapunov_terms"]

_FLAT = FlatRunway()
_ANGLES = 5


class BautinTerms(NamedTuple):
    lyapunov_1: jax.Array
    lyapunov_2: jax.Array
    g21: jax.Array
    g32: jax.Array


def second_lyapunov_terms(f, y, A, omega, q, p) -> BautinTerms:
    """(l1, l2, G21, G32) of the vector field `f` at `y` for the Hopf pair (omega, q, p). Jittable.

    Args:
        f: the vector field of the state alone, y -> dy/dt.
        y: the equilibrium, shape (n,).
        A: the Jacobian there; omega > 0 (rad/s); q, p as in the module docstring.
    """
    n = y.shape[0]
    eye = jnp.eye(n)
    qb = jnp.conj(q)
    T2 = jax.jacfwd(jax.jacfwd(f))(y)  # T2[i, j, k] = B(e_j, e_k)_i
    T3 = jax.jacfwd(jax.jacfwd(jax.jacfwd(f)))(y)

    def B(u, v):
        return jnp.einsum("ijk,j,k->i", T2, u, v)

    def C(u, v, w):
        return jnp.einsum("ijkl,j,k,l->i", T3, u, v, w)

    # Fourth and fifth orders by polarisation over v_j = Re(exp(i theta_j) q), theta_j = 2 pi j / 5: with
    # D_k = D(q^k, conj q^(3-k), u), D(v^3, u) = 2^-3 sum_k C(3, k) exp(i (2 k - 3) theta) D_k, and the
    # mean over five angles of exp(-i m theta) D(v^3, u) keeps one k alone for m = 3 and m = 1 (the same
    # for E with k = 3 of five). Repeating one direction lets XLA merge the equal tangent streams of the
    # nested JVPs: for thota7, E compiled in 3.7 s this way against 13.5 s as the six distinct forms
    # E(a^(5-m), b^m), and the D matrices in 1.8 s against 3.4 s (one loaded machine, one run).
    theta = 2 * jnp.pi * jnp.arange(_ANGLES) / _ANGLES
    v = (jnp.exp(1j * theta)[:, None] * q[None, :]).real
    d4 = jax.vmap(lambda vj: jax.vmap(lambda u: nested_jvp(f, y, (vj, vj, vj, u)), out_axes=1)(eye))(v)
    D_qqq = 8.0 * jnp.mean(jnp.exp(-3j * theta)[:, None, None] * d4, axis=0)  # u -> D(q, q, q, u)
    D_qqqb = 8.0 / 3.0 * jnp.mean(jnp.exp(-1j * theta)[:, None, None] * d4, axis=0)  # u -> D(q, q, conj q, u)
    e5 = jax.vmap(lambda vj: nested_jvp(f, y, (vj,) * 5))(v)
    E = 3.2 * jnp.mean(jnp.exp(-1j * theta)[:, None] * e5, axis=0)  # E(q, q, q, conj q, conj q)

    def solve(M, r):
        return jnp.linalg.solve(M.astype(jnp.complex128), r)

    h20 = solve(2j * omega * eye - A, B(q, q))
    h11 = -jnp.linalg.solve(A, B(q, qb).real)
    h30 = solve(3j * omega * eye - A, C(q, q, q) + 3 * B(q, h20))
    f21 = C(q, q, qb) + B(qb, h20) + 2 * B(q, h11)
    g21 = jnp.vdot(p, f21)
    bordered = jnp.block([[1j * omega * eye - A, q[:, None]], [jnp.conj(p)[None, :], jnp.zeros((1, 1))]])
    h21 = jnp.linalg.solve(bordered, jnp.concatenate([f21 - g21 * q, jnp.zeros(1)]))[:n]
    h20b, h21b = jnp.conj(h20), jnp.conj(h21)
    f31 = (D_qqq @ qb + 3 * C(q, q, h11) + 3 * C(q, qb, h20) + 3 * B(h20, h11) + B(qb, h30) + 3 * B(q, h21)
           - 3 * g21 * h20)
    h31 = solve(2j * omega * eye - A, f31)
    f22 = (D_qqqb @ qb + 4 * C(q, qb, h11) + C(qb, qb, h20) + C(q, q, h20b) + 2 * B(h11, h11) + 2 * B(q, h21b)
           + 2 * B(qb, h21) + B(h20b, h20) - 2 * (g21 + jnp.conj(g21)) * h11)
    h22 = -solve(A, f22)
    f32 = (E + D_qqq @ h20b + 3 * jnp.conj(D_qqqb @ h20b) + 6 * D_qqqb @ h11
           + C(qb, qb, h30) + 3 * C(q, q, h21b) + 6 * C(q, qb, h21) + 3 * C(q, h20b, h20) + 6 * C(q, h11, h11)
           + 6 * C(qb, h20, h11) + 2 * B(qb, h31) + 3 * B(q, h22) + B(h20b, h30) + 3 * B(h21b, h20)
           + 6 * B(h11, h21))
    g32 = jnp.vdot(p, f32)
    return BautinTerms(g21.real / (2 * omega), g32.real / (12 * omega), g21, g32)


def _terms_at(model, params, V, y_eq, A, omega, q) -> BautinTerms:
    p = adjoint_vector(A, omega, q)
    return second_lyapunov_terms(lambda y: model.rhs(0.0, y, params, V, _FLAT), y_eq, A, omega, q, p)


_terms_jit = compiled_lightly(eqx.filter_jit(_terms_at))


def bautin_core(model: GearModel, params: Parameters, V0, refine: bool = True) -> BautinTerms:
    """`second_lyapunov_terms` at the Hopf point nearest V0 (m/s) of straight running. Jittable."""
    h = refine_hopf(model, params, V0, refine=refine)
    return _terms_at(model, params, h.speed, h.y_eq, h.A, h.omega, h.q)


def bautin_terms(model: GearModel, params: Parameters, V) -> BautinTerms:
    """`bautin_core` on the host, in two programs: the Hopf point (`refine_hopf_jit`, which the diagram
    has compiled already) and the terms, so that only the derivatives compile anew."""
    h = call_compiled(refine_hopf_jit, model, params, jnp.asarray(V, jnp.float64))
    return call_compiled(_terms_jit, model, params, h.speed, h.y_eq, h.A, h.omega, h.q)


@model_keyword
def second_lyapunov(params: Parameters, V, *, model: GearModel | None = None, refine: bool = True):
    """The second Lyapunov coefficient at the Hopf point nearest the speed V (m/s). Jittable.

    A property of the gear where the first Lyapunov coefficient vanishes, at a Bautin point (as
    `bifurcation_diagram` reports it, `lyapunov_2` of its "bautin" points); see the module docstring.
    The Hopf point is refined by Newton from V (`refine=False`: taken at V as it is). In the model's
    state units; no checks.
    """
    return bautin_core(default_model(model), params, V, refine).lyapunov_2
