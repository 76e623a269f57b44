"""Profile-likelihood intervals of the estimates (`identify(..., profile=True)`).

With the residuals r in noise units, |r|^2 is -2 log-likelihood up to a constant. The profile of a
parameter k is c_k(v) = min |r|^2 over every other unknown with k held at v; its 95 % interval is
{v : c_k(v) - c_min <= chi2_1(0.95) = 1.96^2}. Unlike estimate +- 1.96 standard errors (the
Gauss-Newton interval) it follows the curvature of the model: on a nonlinear fit it is asymmetric,
and where the records hardly see a parameter it is wide or open.

Each end is found on the signed root s(v) = sqrt(c_k(v) - c_min), linear in v where the model is,
by secant steps from the Gauss-Newton end (v_hat +- 1.96 se, where s = 1.96 exactly for a linear
model) until |s - 1.96| < 1e-3 * 1.96 or `PROFILE_STEPS` evaluations. Every c_k(v) is the fit's last
stage (the same compiled Levenberg-Marquardt program: the frozen parameter is a mask and its value an
argument) started from the optimum with k moved to v.
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np

from ._solve import least_squares
from ._statistics import Z95

__all__ = ["profile_intervals", "PROFILE_DECREMENT", "PROFILE_STEPS"]

PROFILE_DECREMENT = 1e-2
"""Each profile point's solve stops once a Gauss-Newton step would lower |r|^2 by less than this (the
threshold of the interval is 1.96^2 = 3.84 in the same units)."""
PROFILE_STEPS = 6
"""Secant evaluations per end at most."""


def _cost(kernel, x, a, max_iterations, i=None, value=None):
    """min |r|^2 from x, with parameter i held at `value` (SI; none held when i is None), and whether the
    solve converged."""
    if i is not None:
        p0, mask = np.array(a["p0"], float), np.array(a["theta_mask"], float)
        p0[i], mask[i] = value, 0.0
        a = {**a, "p0": jnp.asarray(p0), "theta_mask": jnp.asarray(mask)}
    _, ok, _, r, _ = least_squares(kernel, x, a, steps=max_iterations, decrement_tol=PROFILE_DECREMENT,
                                   max_steps=max_iterations)
    return float(np.sum(np.asarray(r) ** 2)), ok


def profile_intervals(kernel, x, a, free, values, se, max_iterations) -> tuple[dict, dict, list]:
    """The 95 % profile-likelihood interval of every free key.

    Args:
        kernel, x, a: the fit's last stage (its kernel, optimum and arguments, residuals in noise units).
        free: the free keys; values, se: their estimates and standard errors (SI).
        max_iterations: each solve's step limit.

    Returns:
        (low, high, warnings): {key: bound} (None where the end was not found: the profile did not reach
        the threshold, a solve failed or the value left the parameter's range) and what went wrong.
    """
    c_min, _ = _cost(kernel, x, a, max_iterations)
    low, high, warnings = {}, {}, []
    for i, key in enumerate(free):
        log = bool(np.asarray(a["log_mask"])[i])
        for side, out in ((-1.0, low), (1.0, high)):
            v_prev, s_prev = values[i], 0.0
            v = values[i] + side * Z95 * se[i]
            bound, why = None, "the profile did not reach the threshold"
            for _ in range(PROFILE_STEPS):
                if not math.isfinite(v) or (log and v <= 0):
                    why = f"the bound left the range of {key}"
                    break
                c, ok = _cost(kernel, x, a, max_iterations, i, v)
                if not (ok and math.isfinite(c)):
                    why = f"a profile solve of {key} did not converge"
                    break
                s = math.sqrt(max(c - c_min, 0.0))
                if abs(s - Z95) < 1e-3 * Z95:
                    bound = v
                    break
                if s == s_prev:
                    break
                v_prev, s_prev, v = v, s, v + (Z95 - s) * (v - v_prev) / (s - s_prev)
            out[key] = bound
            if bound is None:
                warnings.append(f"no profile-likelihood {'lower' if side < 0 else 'upper'} bound for {key}: {why}")
    return low, high, warnings
