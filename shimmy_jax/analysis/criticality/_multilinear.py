"""The second and third derivatives of a vector field as multilinear forms, from nested `jax.jvp`.

For a real vector field f at a point x,

    B(u, v)    = d^2/ds dt f(x + s u + t v)             at s = t = 0,
    C(u, v, w) = d^3/dr ds dt f(x + r u + s v + t w)    at r = s = t = 0,

are symmetric and multilinear. Each is a `jax.jvp` of a `jax.jvp` (of a `jax.jvp`): exact to round-off,
no hand-written derivatives. Complex arguments (eigenvectors) are expanded by multilinearity into
real and imaginary parts, `B(a + i b, c + i d) = B(a, c) - B(b, d) + i (B(a, d) + B(b, c))`, so the
model's vector field is only ever evaluated on real states (it may compare and branch on them).
"""

from __future__ import annotations

import itertools

import jax
import jax.numpy as jnp

__all__ = ["hopf_forms", "nested_jvp", "second_derivative", "third_derivative"]


def nested_jvp(f, x, directions):
    """The len(directions)-th derivative of f at x along the real directions, by nested `jax.jvp`."""
    if not directions:
        return f(x)
    return jax.jvp(lambda y: nested_jvp(f, y, directions[1:]), (x,), (directions[0],))[1]


def _b_real(f, x, u, v):
    return jax.jvp(lambda y: jax.jvp(f, (y,), (v,))[1], (x,), (u,))[1]


def _c_real(f, x, u, v, w):
    return jax.jvp(lambda y: _b_real(f, y, v, w), (x,), (u,))[1]


def _complex_form(form, f, x, vectors):
    """The multilinear `form` at complex `vectors`, summed over their real and imaginary parts (a real
    argument contributes its real part only)."""
    total = jnp.zeros(x.shape, jnp.complex128)
    choices = [(0, 1) if jnp.iscomplexobj(v) else (0,) for v in vectors]
    for parts in itertools.product(*choices):
        args = [v.imag if k else v.real for v, k in zip(vectors, parts)]
        total = total + (1j ** sum(parts)) * form(f, x, *args)
    return total


def second_derivative(f, x, u, v):
    """B(u, v) of f at x (complex u, v allowed; the result is complex)."""
    return _complex_form(_b_real, f, x, (u, v))


def third_derivative(f, x, u, v, w):
    """C(u, v, w) of f at x (complex arguments allowed; the result is complex)."""
    return _complex_form(_c_real, f, x, (u, v, w))


def hopf_forms(f, x, q):
    """(B(q, conj q), B(q, q), C(q, q, conj q)) with q = a + i b, by symmetry in 9 real forms, not 16:

    B(q, conj q) = B(a, a) + B(b, b) (real), B(q, q) = B(a, a) - B(b, b) + 2 i B(a, b),
    C(q, q, conj q) = C(a, a, a) + C(a, b, b) + i (C(a, a, b) + C(b, b, b)).
    """
    a, b = q.real, q.imag
    baa, bbb, bab = _b_real(f, x, a, a), _b_real(f, x, b, b), _b_real(f, x, a, b)
    c = (_c_real(f, x, a, a, a) + _c_real(f, x, a, b, b)
         + 1j * (_c_real(f, x, a, a, b) + _c_real(f, x, b, b, b)))
    return baa + bbb, baa - bbb + 2j * bab, c
