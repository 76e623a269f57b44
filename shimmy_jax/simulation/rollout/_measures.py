"""What `rollout` measures on each solved run: the peak |psi - psi_eq| and the onset and decay of shimmy.

Measured in NumPy on a finished chunk's saved histories, so that only these numbers (and the kept
histories) outlive the chunk: the peak is the largest sample refined by a parabolic vertex (as
`peak_amplitude`), onset and decay are the first and last crossings of the threshold (linear
interpolation between samples), and the speeds at those times are read from the profiles.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from ._core import _lane_speeds


def _crossings(ts, d, thr):
    """First and last crossing times of |d| > thr along the last axis (linear interpolation), NaN if never."""
    a = np.abs(d)
    above = a > thr
    first = np.full(a.shape[:-1], np.nan)
    last = np.full(a.shape[:-1], np.nan)
    end = np.zeros(a.shape[:-1], bool)
    for idx in np.ndindex(a.shape[:-1]):
        row, ab = a[idx], above[idx]
        hits = np.flatnonzero(ab)
        if hits.size == 0:
            continue
        i, j = hits[0], hits[-1]
        if i == 0:
            first[idx] = ts[0]
        else:
            first[idx] = ts[i - 1] + (thr - row[i - 1]) / (row[i] - row[i - 1]) * (ts[i] - ts[i - 1])
        finite = np.flatnonzero(np.isfinite(row))
        if j >= finite[-1]:
            last[idx], end[idx] = ts[j], True
        else:
            last[idx] = ts[j] + (row[j] - thr) / (row[j] - row[j + 1]) * (ts[j + 1] - ts[j])
    return first, last, end


def _np_peak(d: np.ndarray) -> np.ndarray:
    """`peak_amplitude` in NumPy (the same parabolic-vertex refinement as `_metrics.parabolic_peak`)."""
    n = d.shape[-1]
    k = np.argmax(np.abs(d), axis=-1)
    kc = np.clip(k, 1, n - 2)
    a, b, c = (np.take_along_axis(d, (kc + s)[..., None], axis=-1)[..., 0] for s in (-1, 0, 1))
    peak = np.max(np.abs(d), axis=-1)
    curv = a - 2.0 * b + c
    interior = (k >= 1) & (k <= n - 2) & (b * curv < 0)
    safe = np.where(interior, curv, -1.0)
    offset = np.clip(0.5 * (a - c) / safe, -1.0, 1.0)
    vertex = b - 0.25 * (a - c) * offset
    return np.where(interior, np.maximum(np.abs(vertex), peak), peak)


def _shimmy_measures(d: np.ndarray, ts: np.ndarray, threshold: float, profile, profile_index: np.ndarray) -> dict:
    """Peak, onset and decay (times and speeds) of each run of a chunk from d = psi - psi_eq, shape (m, n_save).

    `profile` has the leading profile axis of the lanes; `profile_index` is each run's profile, shape (m,).
    """
    amp = _np_peak(np.where(np.isfinite(d), d, 0.0))
    amp = np.where(np.any(np.isfinite(d), axis=-1), amp, np.nan)
    t_on, t_off, at_end = _crossings(ts, d, threshold)
    tq = np.stack([t_on, t_off], axis=1)
    vq = np.asarray(_lane_speeds(profile, jnp.asarray(profile_index),
                                 jnp.asarray(np.where(np.isfinite(tq), tq, 0.0))))
    vq = np.where(np.isfinite(tq), vq, np.nan)
    return {"max_amplitude_rad": amp, "t_onset_s": t_on, "t_decay_s": t_off, "v_onset_mps": vq[:, 0],
            "v_decay_mps": vq[:, 1], "above_at_end": at_end}
