"""Runway profiles: the height q(x) under the tire and its slope, x in metres.

A runway is an `equinox.Module` with a method `profile(x) -> (q, dq_dx)`, both
in SI (m and m/m). The models evaluate it at x = V t and use dq/dt = V dq/dx,
so every runway is smooth in time whenever it is smooth in distance.

Three kinds:

* `FlatRunway`: q = 0.
* `RoughRunway`: the statistics of a random runway (the spec's two-sided PSD
  S(Omega) = sigma_r^2 alpha_r / (pi (alpha_r^2 + Omega^2)), Omega in rad/m).
  `RoughRunway.realise(key)` draws one profile, a `HarmonicRunway`: a sum of
  cosines with random wavenumbers and phases, so q and dq/dx are analytic and
  smooth. Many realisations batch with `jax.vmap(rough.realise)(keys)`.
* `MeasuredRunway`: a measured profile (distance, height) interpolated by a C1
  cubic Hermite spline (`diffrax.CubicInterpolation`); `MeasuredRunway.from_csv`.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, PRNGKeyArray

from .._checks import check_arg
from .._errors import ArgumentError
from ._runway_window import CellWindow, cell_window, quintic

__all__ = [
    "Runway",
    "FlatRunway",
    "RoughRunway",
    "HarmonicRunway",
    "MeasuredRunway",
    "TabulatedRunway",
    "roughness_psd",
    "roughness_variance_share",
]

SIGMA_R_VERY_POOR = 0.032
"""RMS height of the paper's "very poor" runway, m."""
ALPHA_R_VERY_POOR = 0.127
"""Roughness index of the paper's "very poor" runway, rad/m."""


class Runway(eqx.Module):
    """Base class of runway profiles."""

    def profile(self, x: Float[Array, ""]) -> tuple[Float[Array, ""], Float[Array, ""]]:
        """Height q (m) and slope dq/dx (-) at distance x (m)."""
        raise NotImplementedError

    def __call__(self, x):
        return self.profile(x)


class FlatRunway(Runway):
    """The flat runway: q = 0 everywhere."""

    def profile(self, x):
        zero = jnp.zeros_like(jnp.asarray(x, jnp.float64))
        return zero, zero


# ----- random roughness -------------------------------------------------------------------------
def roughness_psd(omega, sigma_r: float = SIGMA_R_VERY_POOR, alpha_r: float = ALPHA_R_VERY_POOR):
    """The spec's two-sided spatial PSD S(Omega) = sigma_r^2 alpha_r / (pi (alpha_r^2 + Omega^2)).

    Args:
        omega: wavenumber Omega, rad/m (any shape).
        sigma_r: RMS height, m.
        alpha_r: roughness index, rad/m.

    Returns:
        S in m^2 / (rad/m); its integral over all Omega is sigma_r^2.
    """
    omega = np.asarray(omega, dtype=np.float64)
    return sigma_r**2 * alpha_r / (np.pi * (alpha_r**2 + omega**2))


def roughness_variance_share(omega_min: float, omega_max: float, alpha_r: float = ALPHA_R_VERY_POOR) -> float:
    """Share of sigma_r^2 that the band omega_min <= |Omega| <= omega_max holds (exact).

    (2 / pi) (atan(omega_max / alpha_r) - atan(omega_min / alpha_r)).
    """
    return float(2.0 / np.pi * (np.arctan(omega_max / alpha_r) - np.arctan(omega_min / alpha_r)))


class HarmonicRunway(Runway):
    """One realisation of a random runway: q(x) = sum_k A_k cos(Omega_k x + phi_k).

    Built by `RoughRunway.realise`; fields may carry a leading batch axis (one
    realisation per lane) under `vmap`. The wavenumbers, like the phases, belong to the
    realisation.

    Attributes:
        omegas: wavenumbers Omega_k, rad/m, shape (n_harmonics,) (the same as the phases).
        amplitudes: amplitudes A_k, m, shape (n_harmonics,).
        phases: phases phi_k, rad, shape (n_harmonics,).
    """

    omegas: Float[Array, " n"]
    amplitudes: Float[Array, " n"]
    phases: Float[Array, " n"]

    def profile(self, x):
        theta = self.omegas * jnp.asarray(x, jnp.float64)[..., None] + self.phases
        q = jnp.sum(self.amplitudes * jnp.cos(theta), axis=-1)
        dq = -jnp.sum(self.amplitudes * self.omegas * jnp.sin(theta), axis=-1)
        return q, dq

    @property
    def variance(self) -> Float[Array, ""]:
        """Ensemble variance of q, m^2: sum A_k^2 / 2."""
        return 0.5 * jnp.sum(self.amplitudes**2, axis=-1)


class RoughRunway(eqx.Module):
    """A random runway with the spec's PSD, by harmonic superposition with random wavenumbers and phases.

    The band omega_min..omega_max (rad/m) is split into `n_harmonics` bins of equal
    width in log(Omega) (`bin_edges`). Harmonic k carries exactly the variance the PSD
    puts into bin k, lo_k <= |Omega| < hi_k (both signs of Omega):

        A_k^2 / 2 = V_k = (2 sigma_r^2 / pi) (atan(hi_k / alpha_r) - atan(lo_k / alpha_r)),

    so the ensemble variance of q is sigma_r^2 times `variance_share`. Each realisation
    draws, from its JAX PRNG key, the phases phi_k independent and uniform on [0, 2 pi)
    and, independently of them, the wavenumbers Omega_k inside their bins with density
    proportional to the PSD there, p_k(Omega) = 2 S(Omega) / V_k on [lo_k, hi_k). Its CDF is
    (atan(Omega / alpha_r) - atan(lo_k / alpha_r)) / (atan(hi_k / alpha_r) - atan(lo_k / alpha_r)),
    inverted in closed form: with u uniform on [0, 1),

        Omega_k = (lo_k + alpha_r t) / (1 - lo_k t / alpha_r),   t = tan(u D_k),
        D_k = atan(hi_k / alpha_r) - atan(lo_k / alpha_r)

    (the tangent's addition formula, accurate at both ends of the band; the denominator stays
    above (alpha_r^2 + lo_k^2) / (alpha_r^2 + lo_k hi_k)).

    Why the ensemble then has exactly the spec's PSD in the band: the phases are uniform, so
    the profile is stationary with autocovariance

        E[q(x) q(x + xi)] = sum_k (A_k^2 / 2) E[cos(Omega_k xi)]
                          = sum_k V_k int_bin_k p_k(Omega) cos(Omega xi) dOmega
                          = sum_k int_bin_k 2 S(Omega) cos(Omega xi) dOmega
                          = int_{omega_min <= |Omega| < omega_max} S(Omega) exp(i Omega xi) dOmega,

    the Fourier pair of S restricted to the band (S is even). Harmonics at fixed wavenumbers
    would give a line spectrum instead, with no power between the lines. One realisation still
    has a single line per bin; its spectrum is continuous only over the ensemble.

    A profile is smooth (analytic) in x and in time, with q and dq/dx evaluated exactly.

    Defaults: the paper's "very poor" runway (sigma_r = 0.032 m, alpha_r = 0.127 rad/m),
    band 2 pi / 500 m .. 2 pi / 0.25 m = 0.01257..25.13 rad/m (wavelengths from 500 m, longer
    than a 3 s run at 80 m/s travels and only a slow heave for the gear, down to 0.25 m, about
    the tire's contact length 2a = 0.2 m, which filters out shorter ones), 128 harmonics
    (about 11 per octave). That band holds 93.4 % of sigma_r^2; the rest lies at wavelengths
    longer than 500 m (6.3 %) and shorter than 0.25 m (0.3 %).

    Attributes:
        sigma_r: RMS height, m (> 0).
        alpha_r: roughness index, rad/m (> 0).
        omega_min, omega_max: wavenumber band, rad/m (0 < omega_min < omega_max).
        n_harmonics: number of harmonics (static).
    """

    sigma_r: float = eqx.field(static=True, default=SIGMA_R_VERY_POOR)
    alpha_r: float = eqx.field(static=True, default=ALPHA_R_VERY_POOR)
    omega_min: float = eqx.field(static=True, default=2 * math.pi / 500.0)
    omega_max: float = eqx.field(static=True, default=2 * math.pi / 0.25)
    n_harmonics: int = eqx.field(static=True, default=128)

    def __check_init__(self):
        check_arg("sigma_r", self.sigma_r, "positive", "m")
        check_arg("alpha_r", self.alpha_r, "positive", "rad/m")
        check_arg("omega_min", self.omega_min, "positive", "rad/m")
        check_arg("omega_max", self.omega_max, "positive", "rad/m")
        if not self.omega_max > self.omega_min:
            raise ArgumentError("omega_max", self.omega_max, f"a wavenumber > omega_min = {self.omega_min} rad/m")
        if isinstance(self.n_harmonics, bool) or int(self.n_harmonics) != self.n_harmonics or self.n_harmonics < 1:
            raise ArgumentError("n_harmonics", self.n_harmonics, "an integer >= 1")

    @property
    def variance_share(self) -> float:
        """Share of sigma_r^2 held by the band (exact, from the PSD's integral)."""
        return roughness_variance_share(self.omega_min, self.omega_max, self.alpha_r)

    def bin_edges(self) -> np.ndarray:
        """Edges of the harmonics' bins, rad/m, shape (n_harmonics + 1,): bin k is edges[k] <= Omega < edges[k + 1]."""
        return np.geomspace(self.omega_min, self.omega_max, self.n_harmonics + 1)

    def harmonics(self) -> tuple[np.ndarray, np.ndarray]:
        """Geometric centres of the bins (rad/m) and amplitudes of the harmonics (m), shape (n_harmonics,) each.

        The amplitudes are those of every realisation; a realisation's wavenumbers are drawn
        inside the bins (`bin_edges`, `wavenumbers`), so the centres only label the bins.
        """
        edges = self.bin_edges()
        centres = np.sqrt(edges[:-1] * edges[1:])
        # Variance of each bin for both signs of Omega: exact integral of the two-sided PSD.
        var = 2.0 * self.sigma_r**2 / np.pi * np.diff(np.arctan(edges / self.alpha_r))
        return centres, np.sqrt(2.0 * var)

    def _keys(self, key: PRNGKeyArray) -> tuple[PRNGKeyArray, PRNGKeyArray]:
        """The phases' key and the wavenumbers' key of a realisation (independent streams)."""
        k_phase, k_omega = jax.random.split(key)
        return k_phase, k_omega

    def wavenumbers(self, key: PRNGKeyArray) -> Float[Array, " n"]:
        """A realisation's wavenumbers Omega_k, rad/m, shape (n_harmonics,): one in each bin, density ~ PSD.

        Inverse-CDF draw (see the class docstring); the same as `realise(key).omegas`.
        """
        edges = self.bin_edges()
        lo, hi = edges[:-1], edges[1:]
        a = self.alpha_r
        # atan(hi/a) - atan(lo/a) without cancellation (lo, hi > 0).
        width = np.arctan((hi - lo) * a / (a * a + lo * hi))
        u = jax.random.uniform(self._keys(key)[1], (self.n_harmonics,), jnp.float64)
        t = jnp.tan(u * width)
        omegas = (lo + a * t) / (1.0 - (lo / a) * t)
        return jnp.clip(omegas, lo, hi)

    def realise(self, key: PRNGKeyArray) -> HarmonicRunway:
        """Draws one profile, its wavenumbers and phases, from a JAX PRNG key (jittable, vmappable over keys)."""
        _, amps = self.harmonics()
        phases = jax.random.uniform(self._keys(key)[0], (self.n_harmonics,), jnp.float64, 0.0, 2.0 * math.pi)
        return HarmonicRunway(self.wavenumbers(key), jnp.asarray(amps), phases)

    def tabulate(self, keys: PRNGKeyArray, length: float, dx: float = 0.02) -> TabulatedRunway:
        """Tabulates the realisations of `keys` on 0 <= x <= length (m) with spacing `dx` (m).

        Node values are exact (the same sum as `realise(key).profile`, with that
        realisation's wavenumbers and phases), computed per realisation as a complex matrix
        product: with x = x_J + s_j (block starts x_J, offsets s_j),
        sum_k c_k exp(i Omega_k x) = sum_k [c_k exp(i Omega_k x_J)] exp(i Omega_k s_j), so
        only (blocks + block length) x n_harmonics sines and cosines are evaluated per
        realisation.

        The quintic Hermite interpolant between nodes is within about
        (Omega_max dx)^6 / 46080 of q and (Omega_max dx)^5 / 2000 of dq/dx for the shortest
        harmonic, relative to its amplitude (2.6e-7 and 3e-5 at the defaults, 25 rad/m and
        0.02 m); the longer harmonics, which carry almost all of the variance, far less.

        Args:
            keys: PRNG keys, shape (n_realisations,).
            length: distance to cover, m (> 0).
            dx: node spacing, m (> 0).

        Returns:
            A `TabulatedRunway` holding all realisations (row r is realisation r).
        """
        length = float(check_arg("length", length, "positive", "m"))
        dx = float(check_arg("dx", dx, "positive", "m"))
        n = int(math.ceil(length / dx)) + 2
        lanes = _realise_many(self, keys)
        q, dq, d2q = _tabulate_harmonics(lanes.omegas, lanes.amplitudes[0], lanes.phases, dx, n)
        dx = jnp.asarray(dx, jnp.float64)
        return TabulatedRunway(q, dq, d2q, dx, jnp.zeros((), jnp.int32), _quintic_cells(q, dq, d2q, dx))

    def describe(self) -> dict:
        """The settings as plain numbers (for metadata files)."""
        return {
            "kind": "rough", "sigma_r_m": self.sigma_r, "alpha_r_rad_per_m": self.alpha_r,
            "omega_min_rad_per_m": self.omega_min, "omega_max_rad_per_m": self.omega_max,
            "n_harmonics": int(self.n_harmonics), "variance_share": self.variance_share,
            "wavenumbers": "random in bin, density ~ PSD",
        }


# ----- measured profile -------------------------------------------------------------------------
class MeasuredRunway(Runway):
    """A measured profile, interpolated by a C1 cubic Hermite spline in distance.

    The spline (diffrax's backward Hermite coefficients) passes through every
    measured point; q and dq/dx are continuous. Outside the measured range the
    profile is undefined: `sweep` refuses runs that would travel past `length`.

    Attributes:
        interpolation: the `diffrax.CubicInterpolation` of height (m) over distance (m).
    """

    interpolation: diffrax.CubicInterpolation

    @classmethod
    def from_arrays(cls, distance, height) -> MeasuredRunway:
        """Builds the profile from distances (m, strictly increasing, >= 2 points) and heights (m)."""
        x = np.asarray(distance, dtype=np.float64)
        h = np.asarray(height, dtype=np.float64)
        if x.ndim != 1 or x.size < 2 or h.shape != x.shape:
            raise ArgumentError("distance, height", f"shapes {x.shape}, {h.shape}",
                                "two 1-D arrays of the same length >= 2")
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(h))):
            raise ArgumentError("height" if np.all(np.isfinite(x)) else "distance", "non-finite values",
                                "finite numbers (m)")
        if np.any(np.diff(x) <= 0):
            i = int(np.argmax(np.diff(x) <= 0))
            raise ArgumentError("distance", float(x[i + 1]), f"strictly increasing distances (after {x[i]} m)")
        xs, hs = jnp.asarray(x), jnp.asarray(h)
        coeffs = diffrax.backward_hermite_coefficients(xs, hs)
        return cls(diffrax.CubicInterpolation(xs, coeffs))

    @classmethod
    def from_csv(cls, path: str | Path) -> MeasuredRunway:
        """Reads a CSV of `distance,height` rows (m); one optional header row is skipped."""
        arr = read_pairs(path, "runway profile", "distance,height", "distance (m), height (m)")
        return cls.from_arrays(arr[:, 0], arr[:, 1])

    @property
    def start(self) -> float:
        return float(self.interpolation.t0)

    @property
    def length(self) -> float:
        """Last measured distance, m."""
        return float(self.interpolation.t1)

    def profile(self, x):
        x = jnp.asarray(x, jnp.float64)
        return self.interpolation.evaluate(x), self.interpolation.derivative(x)


@eqx.filter_jit
def _realise_many(rough: RoughRunway, keys: PRNGKeyArray) -> HarmonicRunway:
    """`rough.realise` over a batch of keys, compiled once per runway's settings (rows = realisations)."""
    return jax.vmap(rough.realise)(keys)


@jax.jit(static_argnums=(3, 4))
def _tabulate_harmonics(omegas, amps, phases, dx: float, n: int):
    """q, dq/dx, d2q/dx2 of sum_k A_k cos(Omega_k x + phi_k) at x = j dx, j < n; rows = realisations.

    `omegas` and `phases` have shape (realisations, K), `amps` (K,).
    """
    block = int(math.ceil(math.sqrt(n)))
    n_blocks = -(-n // block)
    s = jnp.arange(block) * dx  # offsets inside a block
    x0 = jnp.arange(n_blocks) * (block * dx)  # block starts

    def one(om, phi):
        inner = jnp.exp(1j * om[:, None] * s[None, :])  # (K, block)
        outer = amps * jnp.exp(1j * (phi + om * x0[:, None]))  # (blocks, K)
        weights = jnp.stack([outer, outer * (1j * om), outer * (-(om**2))])  # q, q', q''
        vals = jnp.real(jnp.einsum("mbk,kj->mbj", weights, inner)).reshape(3, -1)[:, :n]
        return vals[0], vals[1], vals[2]

    return jax.vmap(one)(omegas, phases)


@jax.jit
def _quintic_cells(q, dq, d2q, dx):
    """Each cell's quintic Hermite interpolant in powers of u = x / dx - j, shape (rows, nodes - 1, 6).

    The quintic matching q, dq/dx and d2q/dx2 at both ends of cell j, written as
    a_0 + a_1 u + ... + a_5 u^5 (the Hermite basis expanded), so that evaluating the profile
    reads the six coefficients of one cell together.
    """
    q0, q1 = q[:, :-1], q[:, 1:]
    d0, d1 = dq[:, :-1] * dx, dq[:, 1:] * dx
    c0, c1 = d2q[:, :-1] * dx**2, d2q[:, 1:] * dx**2
    rise = q1 - q0
    return jnp.stack([q0, d0, 0.5 * c0,
                      10 * rise - 6 * d0 - 4 * d1 - 1.5 * c0 + 0.5 * c1,
                      -15 * rise + 8 * d0 + 7 * d1 + 1.5 * c0 - c1,
                      6 * rise - 3 * d0 - 3 * d1 - 0.5 * c0 + 0.5 * c1], axis=-1)


class TabulatedRunway(Runway):
    """Random-runway realisations on a uniform grid, interpolated by quintic Hermite polynomials.

    Between nodes j and j + 1 the profile is the quintic that matches q, dq/dx and d2q/dx2 at
    both nodes, so it is twice continuously differentiable. Built by `RoughRunway.tabulate`.

    Attributes:
        q, dq, d2q: node values of height (m), slope (-) and curvature (1/m),
            shape (n_realisations, n_nodes).
        dx: node spacing, m.
        row: the realisation this runway evaluates (an index into the first axis).
        cells: each cell's quintic in powers of its local coordinate, shape (n_realisations,
            n_nodes - 1, 6): what `profile` reads, one gather of six numbers per evaluation
            (a fused rough lane evaluates the profile at every stage of every step).
    """

    q: Float[Array, "r n"]
    dq: Float[Array, "r n"]
    d2q: Float[Array, "r n"]
    dx: Float[Array, ""]
    row: Array
    cells: Float[Array, "r m 6"]

    def select(self, row) -> TabulatedRunway:
        """The same tables, evaluating realisation `row`."""
        return TabulatedRunway(self.q, self.dq, self.d2q, self.dx, jnp.asarray(row, jnp.int32), self.cells)

    @property
    def length(self) -> float:
        """Last tabulated distance, m."""
        return float((self.q.shape[-1] - 1) * self.dx)

    def profile(self, x):
        u = jnp.asarray(x, jnp.float64) / self.dx
        j = jnp.clip(jnp.floor(u), 0, self.cells.shape[-2] - 1).astype(jnp.int32)
        u = u - j
        return quintic(self.cells[self.row, j], u, self.dx)

    def window(self, x0, x1, size: int = 2) -> tuple[CellWindow, Array]:
        """The `size` cells that evaluations between x0 and x1 (m) reach, and whether they all fit.

        One gather of `size` cells instead of one per evaluation (`_runway_window.cell_window`).
        """
        return cell_window(self.cells, self.dx, self.row, x0, x1, size)


def read_pairs(path, name: str, columns: str, units: str) -> np.ndarray:
    """The rows of two numbers of a CSV file (an optional header row skipped), shape (n, 2), n >= 2.

    Raises:
        ArgumentError: naming `name`, the file (and the row) and what is accepted.
    """
    path = Path(path)
    try:
        with path.open(newline="", encoding="utf-8") as fh:
            rows = [r for r in csv.reader(fh) if r and any(c.strip() for c in r)]
    except (OSError, UnicodeDecodeError) as exc:
        raise ArgumentError(name, str(path), f"a readable CSV file of {columns}", str(exc)) from None
    data = []
    for i, row in enumerate(rows):
        try:
            if len(row) < 2:
                raise ValueError
            data.append((float(row[0]), float(row[1])))
        except ValueError:
            if i == 0:
                continue  # header
            raise ArgumentError(name, f"{path}, row {i + 1}: {row!r}", f"rows of two numbers: {units}") from None
    if len(data) < 2:
        raise ArgumentError(name, str(path), f"a CSV with at least 2 rows of {columns}")
    return np.asarray(data)
