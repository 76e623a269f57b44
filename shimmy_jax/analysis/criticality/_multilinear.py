"""The second and third derivatives of a vector field as multilinear forms, from nested `jax.jvp`.

For a real vector field f at a point x,

    B(u, v)    = d^2/ds dt f(x + s u + t v)             at s = t = 0,
    C(u, v, w) = d^3/dr ds dt f(x + r u + s v + t w)    at r = s = t = 0,

are symmetric and multilinear. Each is a `jax.jvp` of a `jax.jvp` (of a `jax.jvp`): exact to round-off,
no hand-written derivatives. Complex arguments (eigenvectors) are expanded by multilinearity into
real and imaginary parts, `B(a + i b, c + i d) = B(a, c) - B(b, d) + i (B(a, d) + B(b, c))`, so the
model's vector field is only ever evaluated on real states (it may compare and branch on them); the
real forms a kernel needs are taken in one vmapped call (`second_derivatives`, `hopf_forms`).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

__all__ = ["hopf_forms", "nested_jvp", "second_derivatives"]


def nested_jvp(f, x, directions):
    """The len(directions)-th derivative of f at x along the real directions, by nested `jax.jvp`."""
    if not directions:
        return f(x)
    return jax.jvp(lambda y: nested_jvp(f, y, directions[1:]), (x,), (directions[0],))[1]


def second_derivatives(f, x, us, vs):
    """B(us[i], vs[i]) for rows of real directions, shape (m, n) each: one nested `jax.jvp` under `jax.vmap`.

    One traced copy of f serves every pair, so a kernel that needs many forms compiles the field's
    second derivative once, not once per pair.
    """
    return jax.vmap(lambda u, v: nested_jvp(f, x, (u, v)))(us, vs)


def _third_and_second(f, x, us, vs, ws):
    """(C(us[i], vs[i], ws[i]), B(vs[i], ws[i])) in one vmapped nested jvp: B is the outer jvp's primal."""
    return jax.vmap(lambda u, v, w: jax.jvp(lambda y: nested_jvp(f, y, (v, w)), (x,), (u,))[::-1])(us, vs, ws)


def hopf_forms(f, x, q):
    """(B(q, conj q), B(q, q), C(q, q, conj q)) with q = a + i b, by symmetry in 7 real forms, not 16:

    B(q, conj q) = B(a, a) + B(b, b) (real), B(q, q) = B(a, a) - B(b, b) + 2 i B(a, b),
    C(q, q, conj q) = C(a, a, a) + C(a, b, b) + i (C(a, a, b) + C(b, b, b)).

    All seven come from one vmapped nested jvp: the four C, whose primals are B(a, a), B(b, b),
    B(a, b) and B(b, b) again.
    """
    a, b = q.real, q.imag
    c, bs = _third_and_second(f, x, jnp.stack([a, a, a, b]), jnp.stack([a, b, a, b]), jnp.stack([a, b, b, b]))
    baa, bbb, bab = bs[0], bs[1], bs[2]
    return baa + bbb, baa - bbb + 2j * bab, c[0] + c[1] + 1j * (c[2] + c[3])
