"""The eigenvalue objective of damper tuning: largest real parts over speeds and loads.

`_real_parts` gives Re lambda of every mode on a (speed, load) grid; `_objective_and_grad`
is the smooth phase's penalised objective J(u) = C_psi / C_ref + rho * max(0, softmax + margin)^2
with its gradient, the soft maximum s * logsumexp(Re lambda / s) never below the grid's true
maximum; `max_real_part_check` is the fine-grid check (zoomed twice on the worst cell) that the
bisection relies on. `_with` sets design variables in a parameter set (robust design uses it too).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._jit import call_compiled, compiled_lightly, in_buckets
from ..analysis._linearise import linearise
from ..models import GearModel
from ..models._params import Parameters

__all__ = ["max_real_part_check"]


def _real_parts(model, params, speeds, loads):
    """Re lambda of every mode at every (speed, load), shape (n_speeds, n_loads, n_states)."""

    def one(v, fz):
        p = eqx.tree_at(lambda q: q.F_z, params, fz)
        return jnp.linalg.eigvals(linearise(p, v, model=model)).real

    return jax.vmap(lambda v: jax.vmap(lambda fz: one(v, fz))(loads))(speeds)


@compiled_lightly
@eqx.filter_jit
def _abscissa_grid(model, params, speeds, loads):
    """Largest real part at every (speed, load), 1/s, shape (n_speeds, n_loads)."""
    return jnp.max(_real_parts(model, params, speeds, loads), axis=-1)


SPEED_BUCKETS = (128,)
"""Speeds per call of `_abscissa_grid`: the check's grid and its zooms share one compilation."""


def abscissa_grid(model, params, speeds, loads) -> np.ndarray:
    """`_abscissa_grid` in pieces of `SPEED_BUCKETS` speeds (`_jit.in_buckets`), on the host."""
    loads = jnp.asarray(loads)
    return in_buckets(lambda v: call_compiled(_abscissa_grid, model, params, jnp.asarray(v), loads),
                      np.asarray(speeds, np.float64), SPEED_BUCKETS)


def _with(params, keys, values):
    """`params` with the parameters `keys` set to `values` (traceable: the design variables)."""
    return eqx.tree_at(lambda p: [getattr(p, k) for k in keys], params, list(values))


def _soft_max(x, scale):
    """scale * logsumexp(x / scale): a smooth upper bound of max(x), within scale * log(size)."""
    return scale * jax.scipy.special.logsumexp(x.ravel() / scale)


@compiled_lightly
@eqx.filter_jit
def _objective_and_grad(model, params, keys, u, speeds, loads, c_ref, rho, margin, scale):
    def J(u):
        p = _with(params, keys, jnp.exp(u))
        smax = _soft_max(_real_parts(model, p, speeds, loads), scale)
        viol = jnp.maximum(0.0, smax + margin)
        return jnp.exp(u[0]) / c_ref + rho * viol**2, smax

    (val, smax), g = jax.value_and_grad(J, has_aux=True)(u)
    return val, smax, g


def max_real_part_check(model: GearModel, params: Parameters, v_min: float, v_max: float, loads=None, *,
                        n_check: int = 401, zoom: int = 2) -> tuple[float, float, float]:
    """The largest real part over a speed range and a set of loads, by a fine grid plus zooms.

    The grid of `n_check` speeds is evaluated at every load; then, `zoom` times, the
    two cells either side of the worst speed are re-gridded with 41 points.

    Args:
        model: gear model.
        params: one parameter set.
        v_min, v_max: speed range, m/s.
        loads: static vertical loads F_z, N (default: the value in `params`).
        n_check: speeds in the first grid.
        zoom: number of zoom passes.

    Returns:
        (largest real part in 1/s, speed where it occurs in m/s, load there in N).
    """
    loads = np.atleast_1d(np.asarray(params.F_z if loads is None else loads, np.float64))
    speeds = np.linspace(v_min, v_max, int(n_check))
    a = abscissa_grid(model, params, speeds, loads)
    i, j = np.unravel_index(np.argmax(a), a.shape)
    best = (float(a[i, j]), float(speeds[i]), float(loads[j]))
    h = speeds[1] - speeds[0]
    for _ in range(int(zoom)):
        lo, hi = max(v_min, best[1] - h), min(v_max, best[1] + h)
        fine = np.linspace(lo, hi, 41)
        a = abscissa_grid(model, params, fine, loads)
        i, j = np.unravel_index(np.argmax(a), a.shape)
        if a[i, j] > best[0]:
            best = (float(a[i, j]), float(fine[i]), float(loads[j]))
        h = fine[1] - fine[0]
    return best
