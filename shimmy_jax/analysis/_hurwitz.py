"""Stability of many parameter sets on a speed grid without eigenvalues: characteristic polynomials and Routh.

The straight run of a parameter set at speed V is stable when every eigenvalue of the linearised
matrix J(V) has a negative real part. Deciding that for 10^5 sets at 100 speeds by eigenvalues
(10^7 decompositions) takes minutes; deciding it from the characteristic polynomial takes seconds:

1. **J is affine in V for these models.** In `nlg5` the speed enters only the gyroscopic
   coefficient (I_p / l_g)(V / R) and the tire-lag row (V / sigma, V psi), so J(V) = A + V B. Then
   every coefficient of det(s I - J(V)) is a polynomial in V of degree <= n (n states; <= rank B,
   3 for nlg5), so it is known everywhere from its values at n + 1 Chebyshev nodes in
   [v_min, v_max] (barycentric interpolation, Lebesgue constant about 2.5: no loss of accuracy).
   Whether J is affine is checked for every set (J at the nodes against the line through the
   end nodes, to 1e-9 of max |J|); a chunk holding a set that is not is decided directly at every
   grid speed instead (same method, one polynomial per speed), so any model gives the right answer.
2. **Characteristic polynomial without eigenvalues.** Householder reduction to upper Hessenberg
   form H (orthogonal, backward stable), then La Budde's recurrence on the leading principal
   submatrices of H, p_k(s) = (s - h_kk) p_{k-1}(s) - sum_i h_ik (prod_{j=i+1..k} h_j,j-1) p_{i-1}(s),
   O(n^3) per matrix, written as fixed-shape array code that XLA vectorises over the batch.
3. **Routh-Hurwitz.** With s scaled by |p(0)|^(1/n) (so that the coefficients are balanced), the
   polynomial is Hurwitz iff every element of the first column of its Routh array is > 0. A set is
   counted unstable at a speed where any is <= 0 (a marginal set, measure zero, counts as unstable),
   and where the polynomial is not finite or the equilibrium solve failed (reported beside it).

Agreement with the eigenvalue route is tested on every (set, speed) away from the margin
(tests/design/test_risk.py); cost and memory in docs/performance.md ("Risk under uncertainty").
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._jit import call_compiled, in_buckets
from ..simulation._devices import map_devices
from ._linearise import _FLAT, straight_running

__all__ = ["chebyshev_nodes", "barycentric_matrix", "hessenberg", "charpoly_hessenberg", "charpoly",
           "routh_hurwitz_stable", "unstable_grid"]

SET_BUCKET = 1024
"""Parameter sets per device and call of the Routh kernels: one compilation serves every batch size."""


def set_buckets(devices) -> tuple[int]:
    """Sets per `map_devices` call: `SET_BUCKET` for each device, so every device's share has one shape."""
    return (SET_BUCKET * max(1, len(devices or ())),)


AFFINE_RTOL = 1e-9
"""Relative tolerance (of max |J|) of the check that J(V) is affine in V."""


def chebyshev_nodes(lo: float, hi: float, m: int) -> np.ndarray:
    """The m Chebyshev points of the first kind in [lo, hi], decreasing."""
    j = np.arange(m)
    return 0.5 * (lo + hi) + 0.5 * (hi - lo) * np.cos(np.pi * (j + 0.5) / m)


def barycentric_matrix(nodes: np.ndarray, x: np.ndarray) -> np.ndarray:
    """The (len(x), len(nodes)) matrix taking values at Chebyshev nodes (first kind) to the interpolant at x."""
    m = nodes.size
    j = np.arange(m)
    w = (-1.0) ** j * np.sin(np.pi * (j + 0.5) / m)
    d = x[:, None] - nodes[None, :]
    exact = d == 0.0
    L = w / np.where(exact, 1.0, d)
    L = L / np.sum(L, axis=1, keepdims=True)
    rows = np.any(exact, axis=1)
    L[rows] = exact[rows].astype(np.float64)
    return L


def hessenberg(A: jnp.ndarray) -> jnp.ndarray:
    """Upper Hessenberg form of a batch of square matrices (..., n, n) by Householder reflections.

    On CPU, LAPACK's reduction (`jax.scipy.linalg.hessenberg`: 0.15 s to compile for a batch of
    9 x 9 matrices, where the reflections written out below take 2.2 s); elsewhere, where JAX has
    no Hessenberg reduction, the reflections below. Both are orthogonal similarity transforms, so
    the characteristic polynomial is the same to rounding.
    """
    A = jnp.asarray(A)
    return jax.lax.platform_dependent(A, cpu=_lapack_hessenberg, default=_householder_hessenberg)


def _lapack_hessenberg(A):
    return jax.scipy.linalg.hessenberg(A)


def _householder_hessenberg(A):
    n = A.shape[-1]
    for k in range(n - 2):
        x = A[..., k + 1:, k]
        norm = jnp.linalg.norm(x, axis=-1)
        alpha = -jnp.where(x[..., 0] >= 0, 1.0, -1.0) * norm
        v = x.at[..., 0].add(-alpha)
        vn = jnp.sum(v * v, axis=-1, keepdims=True)
        v = jnp.where(vn > 0, v / jnp.sqrt(jnp.where(vn > 0, vn, 1.0)), 0.0)  # x = 0: nothing to reflect
        rows = A[..., k + 1:, :]
        rows = rows - 2.0 * v[..., :, None] * jnp.einsum("...i,...ij->...j", v, rows)[..., None, :]
        A = A.at[..., k + 1:, :].set(rows)
        cols = A[..., :, k + 1:]
        cols = cols - 2.0 * jnp.einsum("...ij,...j->...i", cols, v)[..., :, None] * v[..., None, :]
        A = A.at[..., :, k + 1:].set(cols)
    return A


def charpoly_hessenberg(H: jnp.ndarray) -> jnp.ndarray:
    """Coefficients of det(s I - H) for upper Hessenberg H (..., n, n), ascending powers, shape (..., n + 1).

    La Budde's recurrence; the leading coefficient is 1. One `lax.fori_loop` over k whose body
    holds every p_i with all n + 1 coefficients and takes the k-th step's sum over the earlier p_i
    as one masked contraction, so the program is one small loop body instead of O(n^2) unrolled
    terms (compiled in a fraction of the time, the same polynomial to rounding).
    """
    H = jnp.asarray(H)
    n = H.shape[-1]
    batch = H.shape[:-2]
    # sub[i] = h_{i+1,i} (0-based rows i+1, columns i) for i = 0..n-2, and 1 past the end.
    sub = jnp.concatenate([jnp.diagonal(H[..., 1:, :-1], axis1=-2, axis2=-1), jnp.ones(batch + (1,), H.dtype)], -1)
    index = jnp.arange(n)
    P0 = jnp.zeros(batch + (n + 1, n + 1), H.dtype).at[..., 0, 0].set(1.0)  # row k: p_k; p_0 = 1

    def step(k, P):  # p_k = (s - h_kk) p_{k-1} - sum_{i<k} h_{i,k} (h_{i+1,i} ... h_{k,k-1}) p_{i-1} (1-based)
        prev = jax.lax.dynamic_index_in_dim(P, k - 1, axis=-2, keepdims=False)
        col = jax.lax.dynamic_index_in_dim(H, k - 1, axis=-1, keepdims=False)  # h_{., k}, (..., n)
        shifted = jnp.concatenate([jnp.zeros(batch + (1,), H.dtype), prev[..., :-1]], -1)
        new = shifted - jax.lax.dynamic_index_in_dim(col, k - 1, axis=-1, keepdims=False)[..., None] * prev
        # tail[i] = prod_{j=i}^{k-2} sub[j] (0-based), over i < k - 1; 1 beyond.
        masked = jnp.where(index < k - 1, sub, 1.0)
        tail = jnp.flip(jnp.cumprod(jnp.flip(masked, -1), -1), -1)
        coef = jnp.where(index < k - 1, col * tail, 0.0)  # weight of p_i (0-based row i)
        new = new - jnp.einsum("...i,...ic->...c", coef, P[..., :n, :])
        return jax.lax.dynamic_update_index_in_dim(P, new, k, axis=-2)

    return jax.lax.fori_loop(1, n + 1, step, P0)[..., n, :]


def charpoly(A: jnp.ndarray) -> jnp.ndarray:
    """Coefficients of det(s I - A) for a batch (..., n, n), ascending powers, leading coefficient 1."""
    return charpoly_hessenberg(hessenberg(A))


def routh_hurwitz_stable(c: jnp.ndarray) -> jnp.ndarray:
    """True where the monic polynomial with ascending coefficients c (..., n + 1) has every root in Re s < 0.

    The variable is scaled first, s = w s' with w = |c_0|^(1/n) (a geometric mean of the root magnitudes),
    so that the Routh array holds numbers of order one.
    """
    n = c.shape[-1] - 1
    c0 = jnp.abs(c[..., 0])
    w = jnp.where(c0 > 0, c0 ** (1.0 / n), 1.0)
    c = c * w[..., None] ** (jnp.arange(n + 1) - n)
    a = c[..., ::-1]  # descending: a_0 = 1, a_1, ..., a_n
    m = (n + 2) // 2

    def row(start):
        r = a[..., start::2]
        return jnp.concatenate([r, jnp.zeros(r.shape[:-1] + (m - r.shape[-1],), r.dtype)], -1)

    def next_row(_, rows):  # one row of the Routh array from the two above it (a loop: one small body)
        r0, r1, ok = rows
        pivot = r1[..., :1]
        safe = jnp.where(pivot == 0, 1.0, pivot)  # a zero pivot has already made `ok` false
        r2 = jnp.concatenate([r0[..., 1:] - r0[..., :1] / safe * r1[..., 1:],
                              jnp.zeros(r0.shape[:-1] + (1,), r0.dtype)], -1)
        return r1, r2, ok & (r2[..., 0] > 0)

    r0, r1 = row(0), row(1)
    _, _, ok = jax.lax.fori_loop(0, n - 1, next_row, (r0, r1, (r0[..., 0] > 0) & (r1[..., 0] > 0)))
    return ok & jnp.all(jnp.isfinite(c), axis=-1)


def _jacobian(model, params, v):
    y_eq, ok = straight_running(params, v, model=model)
    J = jax.jacfwd(lambda y: model.rhs(0.0, y, params, v, _FLAT))(y_eq)
    return J, ok


@eqx.filter_jit
def _affine_core(model, params, nodes, interp):
    """Per set: unstable at each grid speed (interpolated polynomials), affine check, equilibrium ok."""
    J, ok = jax.vmap(lambda p: jax.vmap(lambda v: _jacobian(model, p, v))(nodes))(params)  # (N, m, n, n)
    t = (nodes - nodes[0]) / (nodes[-1] - nodes[0])
    line = J[:, :1] + t[None, :, None, None] * (J[:, -1:] - J[:, :1])
    scale = jnp.max(jnp.abs(J), axis=(1, 2, 3))
    affine = jnp.max(jnp.abs(J - line), axis=(1, 2, 3)) <= AFFINE_RTOL * scale
    c = charpoly(J)  # (N, m, n + 1)
    cs = jnp.einsum("vk,nkc->nvc", interp, c)  # (N, n_v, n + 1)
    stable = routh_hurwitz_stable(cs)
    ok = jnp.all(ok, axis=1)
    return ~stable | ~ok[:, None], affine, ok


@eqx.filter_jit
def _direct_core(model, params, speeds):
    J, ok = jax.vmap(lambda p: jax.vmap(lambda v: _jacobian(model, p, v))(speeds))(params)
    stable = routh_hurwitz_stable(charpoly(J))
    return ~stable | ~ok, jnp.all(ok, axis=1)


def unstable_grid(model, params, speeds, devices=None) -> tuple[np.ndarray, np.ndarray]:
    """Whether each set's straight run is unstable at each speed (max Re lambda > 0), without eigenvalues.

    The sets are solved in pieces of `SET_BUCKET` per device (`_jit.in_buckets`) and the grid is padded to a
    multiple of 16 speeds (repeating the last), so that runs of any size share one compiled program.

    Args:
        model: the gear model.
        params: a flat batch of parameter sets, every field of shape (N,).
        speeds: the speed grid, m/s, 1-D, every speed > 0.
        devices: JAX devices to share the sets among (`map_devices`: one call per device on its
            share); None or one device runs on the default device. Every set is computed on its
            own, so the answer does not depend on the devices.

    Returns:
        (unstable, ok): booleans of shape (N, n_speeds), and (N,) False where an equilibrium solve
        failed (such a set is counted unstable at every speed).
    """
    speeds = np.asarray(speeds, np.float64)
    n_v = speeds.size
    grid = np.concatenate([speeds, np.full(-(-n_v // 16) * 16 - n_v, speeds[-1])])
    n = model.n_states
    lo, hi = float(speeds.min()), float(speeds.max())
    if hi > lo:
        nodes = chebyshev_nodes(lo, hi, n + 1)
        interp = barycentric_matrix(nodes, grid)
        unstable, affine, ok = in_buckets(
            lambda piece: map_devices(lambda p, a, b: call_compiled(_affine_core, model, p, a, b), piece, nodes, interp,
                                      devices=devices), params, set_buckets(devices))
        if bool(np.all(affine)):
            return unstable[:, :n_v], ok
    unstable, ok = in_buckets(lambda piece: map_devices(lambda p, g: _direct_core(model, p, g), piece, grid,
                                                        devices=devices), params, set_buckets(devices))
    return unstable[:, :n_v], ok
