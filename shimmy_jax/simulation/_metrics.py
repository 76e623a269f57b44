"""Shimmy amplitude measures over the final window of a run.

Both measures take samples of one state (the model's `angle`, or any other) on
a uniform grid covering the final window [t_final - window, t_final], and its
equilibrium value, and work along the last axis, so they apply to batches as
they are and inside `jit`, `vmap` and `grad`.

* `steady_amplitude`: the largest |x - x_eq| over the window (the paper's Fig. 4
  quantity). The sampled maximum is refined by the vertex of the parabola through
  the largest sample and its two neighbours. For a sinusoid of frequency f sampled
  every dt, the plain sampled maximum is low by up to 1 - cos(pi f dt) (3.1e-3 for
  f = 50 Hz, dt = 0.5 ms); the parabolic vertex is within (2 pi f dt)^4 / 50 of the
  true peak, relative (measured over all phases: 1.2e-5 for the same case, 5e-9 at
  22 Hz). It is not differentiable where the largest sample changes, and it is not
  smooth in the parameters.
* `smooth_amplitude`: sqrt(2) times the RMS of x - x_eq over the window. It equals
  the amplitude of a sinusoid exactly when the window holds a whole number of
  periods, with a relative error below 1 / (4 pi f W) otherwise (window W); it is
  differentiable everywhere, which makes it the measure for gradients. For a
  non-sinusoidal limit cycle it is biased low relative to the peak (for a response
  still growing or decaying in the window it averages over the window), so it is a
  design objective, not a replacement for the steady amplitude.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._checks import check_arg
from .._errors import ArgumentError

__all__ = ["steady_amplitude", "smooth_amplitude", "parabolic_peak", "window_grid"]


def window_grid(t_final: float, window: float, dt_sample: float) -> np.ndarray:
    """The uniform sample grid of the final window, s: from t_final - window to t_final.

    The spacing is at most `dt_sample`; the grid has at least 3 points.

    Raises:
        ArgumentError: unless 0 < window <= t_final and 0 < dt_sample <= window / 2.
    """
    t_final = float(check_arg("t_final", t_final, "positive", "s"))
    window = float(check_arg("window", window, "positive", "s"))
    if window > t_final:
        raise ArgumentError("window", window, f"a window length 0 < window <= t_final = {t_final} s")
    dt_sample = float(check_arg("dt_sample", dt_sample, "positive", "s"))
    if dt_sample > window / 2:
        raise ArgumentError("dt_sample", dt_sample, f"a spacing <= window / 2 = {window / 2} s")
    n = int(np.ceil(window / dt_sample - 1e-9)) + 1
    return np.linspace(t_final - window, t_final, n)


def steady_amplitude(samples: Float[Array, "... n"], equilibrium=0.0) -> Float[Array, ...]:
    """Largest |samples - equilibrium| over the last axis, refined by a parabolic vertex.

    Args:
        samples: values of one state on a uniform grid over the final window
            (e.g. rad for psi), shape (..., n) with n >= 3.
        equilibrium: the state's equilibrium value, broadcastable to shape (...).

    Returns:
        The steady amplitude, in the unit of `samples`, shape (...). NaN where any
        sample is NaN (a failed run).
    """
    d = jnp.asarray(samples) - jnp.asarray(equilibrium)[..., None]
    n = d.shape[-1]
    k = jnp.argmax(jnp.abs(d), axis=-1)
    kc = jnp.clip(k, 1, n - 2)
    a, b, c = (jnp.take_along_axis(d, (kc + s)[..., None], axis=-1)[..., 0] for s in (-1, 0, 1))
    refined = parabolic_peak(a, b, c, k, n, peak=jnp.max(jnp.abs(d), axis=-1))
    return jnp.where(jnp.any(jnp.isnan(d), axis=-1), jnp.nan, refined)


def parabolic_peak(a, b, c, k, n: int, peak=None):
    """The largest |sample| refined by the vertex of the parabola through the samples a, b, c (b the largest |sample|).

    Args:
        a, b, c: the samples before, at and after the largest |sample|, shape (...).
        k: the index of b among the n samples; at either end (k = 0 or n - 1) the peak is |b|.
        n: number of samples.
        peak: the largest |sample| (default |b|; differs from |b| only where k is at an end and
            a, b, c are the first or last three samples).

    Returns:
        The refined peak, shape (...): the vertex where b is a genuine interior peak of |samples|
        (the parabola opens away from zero), else |b|.
    """
    curv = a - 2.0 * b + c
    interior = (k >= 1) & (k <= n - 2) & (b * curv < 0)
    safe = jnp.where(interior, curv, -1.0)
    offset = jnp.clip(0.5 * (a - c) / safe, -1.0, 1.0)
    vertex = b - 0.25 * (a - c) * offset
    peak = jnp.abs(b) if peak is None else peak
    return jnp.where(interior, jnp.maximum(jnp.abs(vertex), peak), peak)


def smooth_amplitude(samples: Float[Array, "... n"], equilibrium=0.0) -> Float[Array, ...]:
    """sqrt(2) times the RMS of samples - equilibrium over the last axis (trapezoidal rule).

    Args:
        samples: values of one state on a uniform grid over the final window, shape (..., n).
        equilibrium: the state's equilibrium value, broadcastable to shape (...).

    Returns:
        The smooth amplitude, in the unit of `samples`, shape (...).
    """
    d = jnp.asarray(samples) - jnp.asarray(equilibrium)[..., None]
    sq = d**2
    n = d.shape[-1]
    mean_sq = (jnp.sum(sq, axis=-1) - 0.5 * (sq[..., 0] + sq[..., -1])) / (n - 1)
    return jnp.sqrt(2.0 * mean_sq)
