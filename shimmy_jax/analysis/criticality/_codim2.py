"""Codimension-two points on a Hopf curve: Bautin, double Hopf and folds, each refined by Newton.

Along a Hopf curve (`_curve`) three test functions are watched between consecutive points:

- **Bautin** (generalised Hopf): the first Lyapunov coefficient l1 (`_lyapunov`) changes sign; the
  onset turns from supercritical to subcritical.
- **double Hopf**: the real part of a second complex pair (the rightmost pair other than the one
  continued) changes sign; two modes (torsion and lateral bending, say) lose stability together.
- **fold** of the curve in the second parameter: the y-component of the tangent changes sign, the
  extreme value of y at which this Hopf curve exists.

Each sign change is refined on the curve itself: the point u(theta) is the Newton-corrected point of
the curve on the hyperplane through a + theta (b - a) normal to the chord b - a, and the test
function g(u(theta)) is driven to zero by the Illinois variant of regula falsi in theta. Every
evaluation is a Newton solve of the augmented defining system, so each point satisfies the Hopf
defining system to round-off and its test function to the last iterate's bracket: the iteration stops
when the bracket in theta is below 1e-12 (about 1e-12 of the step in V and y; 1e-8 relative is the
documented promise). The second Lyapunov coefficient l2 at a Bautin point is `_bautin`'s.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from ..._jit import call_compiled, compiled_lightly
from ._curve import curve_correct, curve_tangent, unpack, with_value
from ._hopf import jacobian_at
from ._lyapunov import hopf_core

__all__ = ["point_info", "refine_event", "TESTS"]

TESTS = ("bautin", "double_hopf", "fold")
THETA_TOL = 1e-12


@compiled_lightly
@eqx.filter_jit
def point_info(model, params, key, u):
    """(l1, scale, Re and Im of the second pair) at a point u of the curve."""
    n = model.n_states
    V, y, omega, _ = unpack(u, n)
    p = with_value(params, key, y)
    h = hopf_core(model, p, V, refine=False, transversality=False)
    w = jnp.linalg.eigvals(jacobian_at(model, p, V)[0])
    drop = jnp.zeros(w.shape, bool).at[jnp.argmin(jnp.abs(w - 1j * omega))].set(True)
    drop = drop.at[jnp.argmin(jnp.abs(w + 1j * omega))].set(True)
    pair = (~drop) & (w.imag > 1e-9 * (1.0 + jnp.abs(w)))
    k = jnp.argmax(jnp.where(pair, w.real, -jnp.inf))
    has = jnp.any(pair)
    return h.lyapunov_1, h.scale, jnp.where(has, w[k].real, -jnp.inf), jnp.where(has, w[k].imag, 0.0)


def test_values(model, params, key, u, t) -> dict:
    """The three test functions at a curve point with tangent t (scaled unknowns)."""
    l1, _, re2, _ = (float(x) for x in call_compiled(point_info, model, params, key, u))
    return {"bautin": l1, "double_hopf": re2, "fold": float(t[1])}


def _g(model, params, key, test, u, c, scale, t_ref):
    if test == "fold":
        return float(call_compiled(curve_tangent, model, params, key, u, c, scale, t_ref)[1])
    return test_values(model, params, key, u, t_ref)[test]


def refine_event(model, params, key, test, a, b, ga, gb, c, scale, t_ref):
    """The point between curve points a and b where the test function vanishes (Illinois in theta).

    Returns:
        (u, converged): the refined point and whether the bracket closed below `THETA_TOL`.
    """
    d = jnp.asarray((np.asarray(b) - np.asarray(a)) / np.asarray(scale))
    d = d / jnp.linalg.norm(d)
    lo, hi, glo, ghi = 0.0, 1.0, ga, gb
    u = a
    side = 0
    for _ in range(80):
        theta = hi - ghi * (hi - lo) / (ghi - glo) if ghi != glo else 0.5 * (lo + hi)
        if not lo < theta < hi:
            theta = 0.5 * (lo + hi)
        u, res = call_compiled(curve_correct, model, params, key, a + theta * (b - a), d, c, scale)
        if not float(res) < 1e-8:
            return u, False
        g = _g(model, params, key, test, u, c, scale, t_ref)
        if g == 0.0 or hi - lo < THETA_TOL:
            return u, True
        if math.copysign(1.0, g) == math.copysign(1.0, glo):
            lo, glo = theta, g
            if side == -1:
                ghi *= 0.5
            side = -1
        else:
            hi, ghi = theta, g
            if side == 1:
                glo *= 0.5
            side = 1
        if hi - lo < THETA_TOL:
            return u, True
    return u, False


def event_frequencies(model, params, key, test, u) -> list[float]:
    """[f] of the continued pair, or [f1, f2] at a double Hopf point, Hz."""
    n = model.n_states
    f1 = float(unpack(u, n)[2]) / (2 * math.pi)
    if test != "double_hopf":
        return [f1]
    return [f1, float(call_compiled(point_info, model, params, key, u)[3]) / (2 * math.pi)]
