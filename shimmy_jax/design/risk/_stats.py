"""Statistics of the risk estimate: Wilson score intervals and first-order Sobol indices from given data.

The Sobol estimator bins each input by its uniform u = F_i(x_i) in equal-probability bins, takes the
variance of the bin means of Y and subtracts its sampling bias; it works from running sums, so its memory
does not grow with the number of samples (`shimmy_jax.design.risk._risk` describes it in full).
"""

from __future__ import annotations

import numpy as np

from ..._errors import ArgumentError

__all__ = ["Z95", "wilson_interval", "SobolAccumulator", "sobol_first_order"]

Z95 = 1.959963984540054
"""The standard normal quantile of 0.975 (two-sided 95 % interval)."""


def wilson_interval(k, n, z: float = Z95) -> tuple[np.ndarray, np.ndarray]:
    """Wilson score interval of a binomial proportion k / n (two-sided, z = 1.96 for 95 %).

    Returns:
        (low, high), arrays of the shape of `k`.
    """
    k = np.asarray(k, np.float64)
    n = float(n)
    p = k / n
    z2 = z * z
    centre = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = z * np.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / (1 + z2 / n)
    # At k = 0 (k = n) the lower (upper) end is 0 (1) exactly; round-off would leave 1e-17.
    low = np.where(k == 0, 0.0, np.clip(centre - half, 0.0, 1.0))
    high = np.where(k == n, 1.0, np.clip(centre + half, 0.0, 1.0))
    return low, high


def check_bins(bins) -> int:
    """`bins` as an int; refused (named) unless it is an integer >= 2 (the bins per input of a Sobol estimate)."""
    if int(bins) != bins or bins < 2:
        raise ArgumentError("bins", bins, "an integer >= 2")
    return int(bins)


class SobolAccumulator:
    """Running sums for first-order Sobol indices from given data (inputs as uniforms u in (0, 1)).

    Args:
        k: number of inputs.
        bins: equal-probability bins per input.
    """

    def __init__(self, k: int, bins: int = 32):
        self.k, self.bins = int(k), check_bins(bins)
        self.count = np.zeros((self.k, self.bins))
        self.s1 = np.zeros((self.k, self.bins))
        self.s2 = np.zeros((self.k, self.bins))
        self.shift = None  # Y is accumulated relative to its first value (round-off of the sums)

    def add(self, u, y) -> None:
        """Adds samples: u of shape (m, k) in (0, 1), y of shape (m,); non-finite y are left out."""
        u = np.asarray(u, np.float64).reshape(-1, self.k)
        y = np.asarray(y, np.float64).reshape(-1)
        keep = np.isfinite(y)
        u, y = u[keep], y[keep]
        if y.size == 0:
            return
        if self.shift is None:
            self.shift = float(y[0])
        y = y - self.shift
        b = np.minimum((u * self.bins).astype(np.int64), self.bins - 1)
        for i in range(self.k):
            self.count[i] += np.bincount(b[:, i], minlength=self.bins)
            self.s1[i] += np.bincount(b[:, i], weights=y, minlength=self.bins)
            self.s2[i] += np.bincount(b[:, i], weights=y * y, minlength=self.bins)

    def indices(self) -> np.ndarray:
        """First-order indices, shape (k,), clipped to [0, 1]; NaN where Y has no variance or too few samples."""
        n = self.count[0].sum() if self.k else 0.0
        if n < 2 * self.bins:
            return np.full(self.k, np.nan)
        total_mean = self.s1[0].sum() / n
        total_var = self.s2[0].sum() / n - total_mean**2
        out = np.full(self.k, np.nan)
        if not total_var > 1e-300:
            return out
        for i in range(self.k):
            nb = self.count[i]
            has = nb > 0
            mean_b = np.where(has, self.s1[i] / np.where(has, nb, 1), 0.0)
            between = np.sum(nb * (mean_b - total_mean) ** 2) / n
            within = np.where(nb > 1, (self.s2[i] - nb * mean_b**2) / np.maximum(nb - 1, 1), 0.0)
            bias = np.sum(within * (1 - nb / n)) / n
            out[i] = min(1.0, max(0.0, (between - bias) / total_var))
        return out


def sobol_first_order(u, y, bins: int = 32) -> np.ndarray:
    """First-order Sobol indices of y from samples of independent inputs given as uniforms u (m, k).

    For inputs x_i = F_i^-1(u_i) with continuous F_i, the index of x_i equals that of u_i; see
    `SobolAccumulator` for the estimator.
    """
    u = np.asarray(u, np.float64)
    acc = SobolAccumulator(u.shape[1], bins)
    acc.add(u, y)
    return acc.indices()
