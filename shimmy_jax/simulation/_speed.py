"""Speed profiles V(t): constant, linear (landing rollout or take-off run) and tabulated.

The spec's "Changing speed" section (`nonlinear-spec.md`) fixes the profiles:

    constant:   V(t) = V0
    linear:     V(t) = max(V0 - a t, V_end)     (a > 0: a landing rollout)
                V(t) = min(V0 + a' t, V_end)    (a' > 0: a take-off run)
    tabulated:  V(t) from a table of (t [s], V [m/s]), C1 cubic Hermite in t

Every profile also gives the distance run x(t) = integral of V from 0 to t, in closed form
(exact for the linear profile and for the piecewise-cubic tabulated one), so that a model reads
its runway at x(t) and the runway rate is dq/dt = V(t) q'(x(t)).

A profile is an `equinox.Module`: its array fields are traced, so a batch of linear profiles
(one per deceleration) is one module with arrays of shape (n,) that `jax.vmap` maps over.
Checks happen in the eager constructors (`constant_speed`, `linear_speed`,
`TabulatedSpeed.from_arrays`, `TabulatedSpeed.from_csv`), never inside `jit`.
"""

from __future__ import annotations

import math
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._checks import check_arg, check_csv_columns
from .._errors import ArgumentError
from ..models._runway import read_pairs

__all__ = ["SpeedProfile", "LinearSpeed", "TabulatedSpeed", "constant_speed", "linear_speed"]


class SpeedProfile(eqx.Module):
    """Base class of speed profiles: V(t) in m/s and the distance run x(t) in m."""

    def speed(self, t) -> Float[Array, ""]:
        """Forward speed V(t), m/s."""
        raise NotImplementedError

    def distance(self, t) -> Float[Array, ""]:
        """Distance run x(t) = integral of V from 0 to t, m."""
        raise NotImplementedError

    # Eager (NumPy) descriptions, used for checks and defaults.
    @property
    def n_profiles(self) -> int:
        """Number of profiles in this batch (1 for an unbatched profile)."""
        return 1

    def end_times(self) -> np.ndarray:
        """Per profile: the time at which the end speed is reached, s (inf: never), shape (n_profiles,)."""
        raise NotImplementedError

    def speed_range(self, t_final: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per profile over [0, t_final]: (lowest speed, time of it, highest speed), each shape (n_profiles,)."""
        raise NotImplementedError


class LinearSpeed(SpeedProfile):
    """V(t) = V0 + rate t until V reaches V_end, then V_end (rate 0: the constant speed V0).

    Attributes:
        v0: initial speed, m/s, shape () or (n,) for a batch.
        rate: dV/dt before the end speed is reached, m/s^2 (negative: a deceleration).
        v_end: end speed, m/s (ignored where rate = 0).
    """

    v0: Float[Array, "*n"]
    rate: Float[Array, "*n"]
    v_end: Float[Array, "*n"]

    def _switch(self):
        """The time at which V reaches V_end (0 where rate = 0, a value never used)."""
        moving = self.rate != 0
        t_s = (self.v_end - self.v0) / jnp.where(moving, self.rate, 1.0)
        return moving, jnp.where(moving, t_s, 0.0)

    def speed(self, t):
        moving, t_s = self._switch()
        before = ~moving | (t < t_s)
        return jnp.where(before, self.v0 + self.rate * t, self.v_end)

    def distance(self, t):
        moving, t_s = self._switch()
        before = ~moving | (t < t_s)
        x_ramp = self.v0 * t + 0.5 * self.rate * t**2
        x_s = self.v0 * t_s + 0.5 * self.rate * t_s**2
        return jnp.where(before, x_ramp, x_s + self.v_end * (t - t_s))

    @property
    def n_profiles(self) -> int:
        return int(np.size(np.asarray(self.v0)))

    @property
    def decel_mps2(self) -> np.ndarray:
        """The deceleration of each profile, m/s^2 (> 0 slows down, < 0 is an acceleration), shape (n_profiles,)."""
        return -np.atleast_1d(np.asarray(self.rate, dtype=np.float64))

    def end_times(self):
        v0, rate, v_end = (np.atleast_1d(np.asarray(a, np.float64)) for a in (self.v0, self.rate, self.v_end))
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(rate != 0, (v_end - v0) / np.where(rate != 0, rate, 1.0), np.inf)

    def speed_range(self, t_final):
        v0, rate, v_end = (np.atleast_1d(np.asarray(a, np.float64)) for a in (self.v0, self.rate, self.v_end))
        t_s = self.end_times()
        t_stop = np.minimum(t_s, t_final)
        v_last = np.where(rate != 0, v0 + rate * t_stop, v0)
        v_last = np.where(np.isfinite(t_s) & (t_s <= t_final), v_end, v_last)
        lowest = np.minimum(v0, v_last)
        t_low = np.where(v_last < v0, t_stop, 0.0)
        return lowest, t_low, np.maximum(v0, v_last)


def _speed_arg(name: str, value, max_speed: float | None) -> np.ndarray:
    return check_arg(name, value, "nonnegative", "m/s", 0.0, max_speed)


def constant_speed(V) -> LinearSpeed:
    """The constant speed V (m/s, >= 0; an array of shape (n,) gives a batch)."""
    v = _speed_arg("V", V, None)
    if v.ndim > 1:
        raise ArgumentError("V", V, "a speed or a 1-D array of speeds (m/s)")
    z = np.zeros_like(v)
    return LinearSpeed(jnp.asarray(v), jnp.asarray(z), jnp.asarray(v))


def linear_speed(v0, *, decel=None, accel=None, v_end=None) -> LinearSpeed:
    """A landing rollout (`decel`) or a take-off run (`accel`) from `v0` to `v_end`.

    Args:
        v0: initial speed, m/s (>= 0).
        decel: deceleration(s), m/s^2 (>= 0; 0 keeps the speed v0): V = max(v0 - decel t, v_end).
            A 1-D array gives a batch of profiles, one per deceleration.
        accel: acceleration(s) of a take-off run instead, m/s^2 (> 0): V = min(v0 + accel t, v_end).
        v_end: end speed, m/s (>= 0); default 0 for a rollout. Required for a take-off run.
            Below v0 for a deceleration > 0, above v0 for an acceleration.

    Returns:
        A `LinearSpeed` with one profile per deceleration (or acceleration).

    Raises:
        ArgumentError: naming the argument, the value and the accepted range.
    """
    v0 = float(_speed_arg("v0", v0, None))
    if (decel is None) == (accel is None):
        raise ArgumentError("decel, accel", f"{decel}, {accel}", "exactly one of decel (a rollout) and accel "
                            "(a take-off run)")
    if decel is not None:
        a = check_arg("decel", decel, "nonnegative", "m/s^2")
        if a.ndim > 1:
            raise ArgumentError("decel", decel, "a deceleration or a 1-D array of decelerations (m/s^2)")
        ve = 0.0 if v_end is None else float(_speed_arg("v_end", v_end, None))
        if np.any(a > 0) and ve >= v0:
            raise ArgumentError("v_end", ve, f"an end speed below v0 = {v0:g} m/s for a deceleration > 0")
        rate = -np.atleast_1d(a) if a.ndim else -a
    else:
        a = check_arg("accel", accel, "positive", "m/s^2")
        if a.ndim > 1:
            raise ArgumentError("accel", accel, "an acceleration or a 1-D array of accelerations (m/s^2)")
        if v_end is None:
            raise ArgumentError("v_end", None, f"an end speed above v0 = {v0:g} m/s for a take-off run")
        ve = float(_speed_arg("v_end", v_end, None))
        if ve <= v0:
            raise ArgumentError("v_end", ve, f"an end speed above v0 = {v0:g} m/s for a take-off run")
        rate = a
    shape = np.shape(rate)
    return LinearSpeed(jnp.full(shape, v0), jnp.asarray(rate, jnp.float64), jnp.full(shape, ve))


def _pchip_slopes(t: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Shape-preserving slopes (Fritsch-Carlson, as in Fritsch and Butland 1984 / SciPy's PCHIP).

    With these slopes the cubic Hermite interpolant is monotone wherever the data are, so it never
    leaves the range of its two neighbouring data points: a table of speeds >= 0 gives V(t) >= 0.
    """
    h = np.diff(t)
    d = np.diff(v) / h
    n = t.size
    m = np.zeros(n)
    if n == 2:
        m[:] = d[0]
        return m
    w1 = 2 * h[1:] + h[:-1]
    w2 = h[1:] + 2 * h[:-1]
    same = (np.sign(d[1:]) * np.sign(d[:-1])) > 0
    with np.errstate(divide="ignore", invalid="ignore"):
        harm = (w1 + w2) / (w1 / d[:-1] + w2 / d[1:])
    m[1:-1] = np.where(same, harm, 0.0)

    def edge(h0, h1, d0, d1):
        s = ((2 * h0 + h1) * d0 - h0 * d1) / (h0 + h1)
        if np.sign(s) != np.sign(d0):
            return 0.0
        if np.sign(d0) != np.sign(d1) and abs(s) > abs(3 * d0):
            return 3 * d0
        return s

    m[0] = edge(h[0], h[1], d[0], d[1])
    m[-1] = edge(h[-1], h[-2], d[-1], d[-2])
    return m


class TabulatedSpeed(SpeedProfile):
    """V(t) through a table of (t, V) by a C1 cubic Hermite spline with shape-preserving slopes.

    On [t_k, t_k+1], with h = t_k+1 - t_k and s = (t - t_k) / h,

        V = V_k h00(s) + h m_k h10(s) + V_k+1 h01(s) + h m_k+1 h11(s)

    (the cubic Hermite basis), slopes m_k from `_pchip_slopes` (SciPy's `PchipInterpolator`),
    so V stays between neighbouring table values (>= 0 when the table is). The distance x(t) is the
    exact integral of this piecewise cubic. The table starts at t = 0; past its last time the
    profile is undefined and `rollout` refuses a final time beyond it.

    Attributes:
        times: table times, s, strictly increasing from 0, shape (n,).
        speeds: table speeds, m/s, shape (n,).
        slopes: dV/dt at the table times, m/s^2, shape (n,).
        knot_distance: x at the table times, m, shape (n,).
    """

    times: Float[Array, " n"]
    speeds: Float[Array, " n"]
    slopes: Float[Array, " n"]
    knot_distance: Float[Array, " n"]

    @classmethod
    def from_arrays(cls, times, speeds) -> TabulatedSpeed:
        """Builds the profile from times (s, from 0, strictly increasing, >= 2) and speeds (m/s, >= 0)."""
        t = np.asarray(times, dtype=np.float64)
        v = np.asarray(speeds, dtype=np.float64)
        if t.ndim != 1 or t.size < 2 or v.shape != t.shape:
            raise ArgumentError("times, speeds", f"shapes {t.shape}, {v.shape}",
                                "two 1-D arrays of the same length >= 2")
        if not np.all(np.isfinite(t)):
            raise ArgumentError("times", "non-finite values", "finite times (s)")
        if not np.all(np.isfinite(v)):
            raise ArgumentError("speeds", "non-finite values", "finite speeds (m/s)")
        if t[0] != 0.0:
            raise ArgumentError("times", float(t[0]), "a table starting at t = 0 s (the start of the run)")
        if np.any(np.diff(t) <= 0):
            i = int(np.argmax(np.diff(t) <= 0))
            raise ArgumentError("times", float(t[i + 1]), f"strictly increasing times (after {t[i]:g} s, row {i + 1})")
        if np.any(v < 0):
            i = int(np.argmax(v < 0))
            raise ArgumentError("speeds", float(v[i]), f"speeds >= 0 m/s (at t = {t[i]:g} s)")
        m = _pchip_slopes(t, v)
        h = np.diff(t)
        seg = h * (0.5 * (v[:-1] + v[1:]) + h * (m[:-1] - m[1:]) / 12.0)
        xs = np.concatenate([[0.0], np.cumsum(seg)])
        return cls(*(jnp.asarray(a) for a in (t, v, m, xs)))

    @classmethod
    def from_csv(cls, path: str | Path) -> TabulatedSpeed:
        """Reads a CSV of `t,V` rows (s, m/s); one optional header row is skipped; a further column is refused."""
        check_csv_columns(path, "speed profile", "t (s), V (m/s)")
        arr = read_pairs(path, "speed profile", "t,V", "t (s), V (m/s)")
        try:
            return cls.from_arrays(arr[:, 0], arr[:, 1])
        except ArgumentError as exc:
            raise ArgumentError("speed profile", f"{path}: {exc.key} {exc.value!r}", exc.accepted, exc.reason) from None

    def _locate(self, t):
        t = jnp.asarray(t, jnp.float64)
        k = jnp.clip(jnp.searchsorted(self.times, t, side="right") - 1, 0, self.times.shape[-1] - 2)
        h = self.times[k + 1] - self.times[k]
        return k, h, (t - self.times[k]) / h

    def speed(self, t):
        k, h, s = self._locate(t)
        s2, s3 = s * s, s * s * s
        return (self.speeds[k] * (2 * s3 - 3 * s2 + 1) + h * self.slopes[k] * (s3 - 2 * s2 + s)
                + self.speeds[k + 1] * (3 * s2 - 2 * s3) + h * self.slopes[k + 1] * (s3 - s2))

    def distance(self, t):
        k, h, s = self._locate(t)
        s2, s3, s4 = s * s, s * s * s, s * s * s * s
        return self.knot_distance[k] + h * (
            self.speeds[k] * (0.5 * s4 - s3 + s) + h * self.slopes[k] * (0.25 * s4 - 2 * s3 / 3 + 0.5 * s2)
            + self.speeds[k + 1] * (s3 - 0.5 * s4) + h * self.slopes[k + 1] * (0.25 * s4 - s3 / 3))

    @property
    def t_last(self) -> float:
        return float(self.times[-1])

    def end_times(self):
        return np.array([self.t_last])

    def speed_range(self, t_final):
        # The shape-preserving spline stays within the table values on each interval, so the extremes over
        # [0, t_final] are among the table values up to t_final and V(t_final).
        t = np.asarray(self.times)
        v = np.asarray(self.speeds)
        inside = t <= t_final
        vf = float(self.speed(min(t_final, self.t_last)))
        cand_v = np.concatenate([v[inside], [vf]])
        cand_t = np.concatenate([t[inside], [min(t_final, self.t_last)]])
        i = int(np.argmin(cand_v))
        return np.array([cand_v[i]]), np.array([cand_t[i]]), np.array([cand_v.max()])


def select_profile(profile: SpeedProfile, i: int) -> SpeedProfile:
    """Profile `i` of a batch (a `LinearSpeed` with arrays of shape (n,)); an unbatched profile itself."""
    if isinstance(profile, LinearSpeed) and np.ndim(np.asarray(profile.v0)) == 1:
        return jax.tree_util.tree_map(lambda a: a[i], profile)
    return profile


def fmt_time(t: float) -> str:
    return "never" if not math.isfinite(t) else f"{t:.6g} s"
