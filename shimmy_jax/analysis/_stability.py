"""Linear stability of straight running: eigenvalues, modes, critical (Hopf) speeds, maps.

Everything here uses only the `GearModel` interface (`rhs`, `equilibrium`,
`state_names`, `mode_names`, `Params`), so it works for any registered model.

Method:

1. **Equilibrium.** The model's straight-running equilibrium on a flat runway,
   `model.equilibrium(params, V)`, refined by an optimistix Newton solve of
   `rhs(y) = 0`, so parameter sets whose equilibrium is not the model's guess
   (e.g. a non-zero straight-running state) are handled.
2. **Linearisation.** `J = d rhs / d y` at the equilibrium by `jax.jacfwd`;
   eigenvalues and right eigenvectors by `jnp.linalg.eig`, left eigenvectors
   as the rows of the inverse of the right-eigenvector matrix (so `L R = I`).
3. **Mode names.** A mode is named by the coordinate with the largest
   *participation factor* `|R[k, i] L[i, k]|` (summed over a coordinate's
   position and rate states `X`, `dX`). Participation factors are
   dimensionless and do not change when a state is rescaled (m vs rad), and
   they need no position/velocity structure: a first-order state such as the
   tire lag `lam` is a coordinate of its own.
4. **Critical speeds.** The spectral abscissa `a(V) = max Re(lambda)` is
   evaluated on a speed grid; every sign change brackets a crossing, refined by
   `optimistix.Bisection` to `xtol` (default 1e-8 m/s). A crossing between two
   grid points that cancels within one grid cell (an unstable band narrower
   than the grid spacing) is not seen; refine the grid to find it.
5. **Sensitivities.** At a crossing `Re(lambda_c(V_c, p)) = 0`, so by the
   implicit function theorem `dV_c/dp = -(dRe lambda_c/dp) / (dRe lambda_c/dV)`
   with `dlambda = L[c] (dJ) R[:, c]` (first-order eigenvalue perturbation) and
   `dJ` the total derivative of the Jacobian (through the equilibrium solve).
"""

from __future__ import annotations

import dataclasses
import json
import math
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jaxtyping import Array, Bool, Complex, Float, Int

from .. import _interrupts
from .._errors import ArgumentError
from .._jit import compiled_for
from ..models import GearModel
from ..models._params import G_STANDARD, Parameters, check_arg
from ..models._runway import FlatRunway

__all__ = [
    "Modes",
    "CriticalSpeeds",
    "StabilityReport",
    "StabilityMap",
    "coordinates",
    "straight_running",
    "linearise",
    "modes",
    "spectral_abscissa",
    "critical_speeds",
    "critical_speed_sensitivities",
    "stability_map",
    "hopf_curve",
    "check_speed_range",
    "mode_labels",
    "root_locus",
    "freeplay_linearisations",
    "FREEPLAY_NOTE",
    "SPEED",
]

SPEED = "speed"
"""Name of the forward-speed axis of a stability map (V, m/s)."""

_FLAT = FlatRunway()


# ----- coordinates and mode names --------------------------------------------------------------
def coordinates(model: GearModel) -> tuple[tuple[str, ...], np.ndarray]:
    """The model's coordinates and which states belong to each.

    A state `dX` whose name is `d` + the name of another state `X` is the rate of
    `X` and belongs to the coordinate `X`; every other state is a coordinate.

    Returns:
        (names, membership): coordinate names (the position-like state of each)
        and a 0/1 matrix of shape (n_coordinates, n_states).
    """
    names = model.state_names
    owner = []
    for s in names:
        owner.append(s[1:] if s.startswith("d") and s[1:] in names else s)
    coords = tuple(dict.fromkeys(owner))
    member = np.array([[1.0 if o == c else 0.0 for o in owner] for c in coords])
    return coords, member


def mode_labels(model: GearModel) -> tuple[str, ...]:
    """The mode name of each coordinate (`model.mode_names`, else the state name)."""
    coords, _ = coordinates(model)
    return tuple(model.mode_names.get(c, c) for c in coords)


# ----- equilibrium and linearisation -----------------------------------------------------------
def straight_running(model: GearModel, params: Parameters, V, *, max_steps: int = 32):
    """The straight-running equilibrium on a flat runway, refined by Newton. Jittable.

    Args:
        model: the gear model.
        params: one parameter set (scalar fields; vmap for batches).
        V: forward speed, m/s (> 0: at V = 0 the tire-lag equation degenerates).
        max_steps: Newton iteration limit.

    Returns:
        (y_eq, ok): the equilibrium state, shape (n_states,), and whether Newton
        converged (where it did not, `y_eq` is the model's own guess).
    """
    guess = jnp.asarray(model.equilibrium(params, V), jnp.float64)

    def fn(y, args):
        p, v = args
        return model.rhs(0.0, y, p, v, _FLAT)

    # Newton converges quadratically, so stopping at a step of 1e-10 (relative) leaves an
    # error near 1e-20; much tighter tolerances stall on the round-off of rhs itself.
    sol = optx.root_find(fn, optx.Newton(rtol=1e-10, atol=1e-12), guess, args=(params, V),
                         max_steps=max_steps, throw=False)
    ok = sol.result == optx.RESULTS.successful
    ok = ok & jnp.all(jnp.isfinite(sol.value))
    return jnp.where(ok, sol.value, guess), ok


def linearise(model: GearModel, params: Parameters, V) -> Float[Array, "state state"]:
    """The Jacobian d(rhs)/dy at the straight-running equilibrium, 1/s units per state. Jittable.

    Differentiable in `params` and `V` (through the equilibrium solve).
    """
    y_eq, _ = straight_running(model, params, V)
    return jax.jacfwd(lambda y: model.rhs(0.0, y, params, V, _FLAT))(y_eq)


def spectral_abscissa(model: GearModel, params: Parameters, V) -> Float[Array, ""]:
    """The largest real part of the eigenvalues at speed V, 1/s. Jittable and differentiable."""
    return jnp.max(jnp.linalg.eigvals(linearise(model, params, V)).real)


class Modes(NamedTuple):
    """Eigen-analysis at one speed, sorted by decreasing real part (least damped first).

    For a complex pair the member with positive imaginary part comes first.

    Attributes:
        eigenvalues: complex eigenvalues, 1/s, shape (n,).
        right: right eigenvectors as columns, shape (n_states, n).
        left: left eigenvectors as rows, normalised so that `left @ right = I`.
        participation: participation of each coordinate in each mode, shape
            (n_coordinates, n), each column summing to 1.
        dominant: index of the dominant coordinate of each mode (into
            `coordinates(model)[0]`), shape (n,).
        frequency_hz: damped frequency |Im lambda| / (2 pi), Hz.
        damping_ratio: -Re lambda / |lambda| (1 for a decaying real mode, < 0 if unstable).
        equilibrium_ok: whether the equilibrium solve converged.
    """

    eigenvalues: Complex[Array, " n"]
    right: Complex[Array, "state n"]
    left: Complex[Array, "n state"]
    participation: Float[Array, "coord n"]
    dominant: Int[Array, " n"]
    frequency_hz: Float[Array, " n"]
    damping_ratio: Float[Array, " n"]
    equilibrium_ok: Bool[Array, ""]


def modes(model: GearModel, params: Parameters, V) -> Modes:
    """Eigenvalues, eigenvectors and named modes at speed V (m/s). Jittable.

    Not differentiable (JAX differentiates eigenvalues, not eigenvectors); use
    `spectral_abscissa` or `critical_speed_sensitivities` for derivatives.
    """
    y_eq, ok = straight_running(model, params, V)
    J = jax.jacfwd(lambda y: model.rhs(0.0, y, params, V, _FLAT))(y_eq)
    w, R = jnp.linalg.eig(J)
    # Least damped first; within a conjugate pair the positive frequency first.
    order = jnp.lexsort((-w.imag, -w.real))
    w, R = w[order], R[:, order]
    L = jnp.linalg.inv(R)
    _, member = coordinates(model)
    p_state = jnp.abs(R * L.T)  # |R[k, i] L[i, k]|, shape (n_states, n)
    p_coord = jnp.asarray(member) @ p_state
    p_coord = p_coord / jnp.sum(p_coord, axis=0, keepdims=True)
    mag = jnp.abs(w)
    zeta = jnp.where(mag > 0, -w.real / jnp.where(mag > 0, mag, 1.0), 0.0)
    return Modes(
        eigenvalues=w,
        right=R,
        left=L,
        participation=p_coord,
        dominant=jnp.argmax(p_coord, axis=0).astype(jnp.int32),
        frequency_hz=jnp.abs(w.imag) / (2 * math.pi),
        damping_ratio=zeta,
        equilibrium_ok=ok,
    )


# ----- argument checks ---------------------------------------------------------------------
def check_speed_range(v_min, v_max, names=("v_min", "v_max")) -> tuple[float, float]:
    """Checks a speed range: finite, 0 < v_min < v_max <= 300 m/s (`models.MAX_SPEED`), in m/s.

    V = 0 is excluded: the tire-lag equation lam' = -(V/sigma) lam + ... loses its
    decay there, so the linearisation has a zero eigenvalue at rest.
    """
    from ..models._base import MAX_SPEED

    lo = float(check_arg(names[0], v_min, "positive", "m/s", None, MAX_SPEED))
    hi = float(check_arg(names[1], v_max, "positive", "m/s", None, MAX_SPEED))
    if not lo < hi:
        raise ArgumentError(names[1], hi, f"a speed > {names[0]} = {lo:.6g} m/s")
    return lo, hi


def _check_params(model: GearModel, params) -> Parameters:
    params = model.Params.defaults() if params is None else params
    if not isinstance(params, model.Params):
        raise ArgumentError("params", type(params).__name__, f"a {model.Params.__name__} for model '{model.name}'")
    model.check_params(params)  # conditions between values (e.g. T7's strut buckling load)
    return params


def _flatten_batch(params: Parameters) -> tuple[Parameters, tuple[int, ...]]:
    """Broadcasts every field to the batch shape and flattens it to one axis."""
    shape = params.batch_shape
    n = int(np.prod(shape)) if shape else 1
    fields = {k: jnp.broadcast_to(jnp.asarray(getattr(params, k), jnp.float64), shape).reshape(n)
              for k in params.keys()}
    return type(params)(**fields), shape


# ----- critical speeds: the jittable core -------------------------------------------------------
class _Crossings(NamedTuple):
    speeds: Float[Array, " k"]
    valid: Bool[Array, " k"]
    direction: Int[Array, " k"]
    converged: Bool[Array, " k"]
    n_found: Int[Array, ""]
    grid_abscissa: Float[Array, " g"]
    equilibrium_ok: Bool[Array, ""]


def _crossings_core(model, params, grid, max_crossings: int, xtol: float, max_steps: int) -> _Crossings:
    """Brackets sign changes of the spectral abscissa on `grid` and bisects each. One parameter set."""
    def grid_point(v):
        y_eq, ok = straight_running(model, params, v)
        J = jax.jacfwd(lambda y: model.rhs(0.0, y, params, v, _FLAT))(y_eq)
        return jnp.max(jnp.linalg.eigvals(J).real), ok

    absc, oks = jax.vmap(grid_point)(grid)
    # A non-finite abscissa would count as stable below; flag it instead.
    eq_ok = jnp.all(oks) & jnp.all(jnp.isfinite(absc))
    unstable = absc > 0
    change = unstable[1:] != unstable[:-1]
    n_found = jnp.sum(change)
    (idx,) = jnp.nonzero(change, size=max_crossings, fill_value=0)
    valid = jnp.arange(max_crossings) < n_found
    lo, hi = grid[idx], grid[idx + 1]
    # +1: stable below, unstable above ("becomes unstable"); -1 the reverse.
    direction = jnp.where(unstable[idx + 1], 1, -1).astype(jnp.int32)

    def refine(lo, hi, s, ok):
        # Bisection on s * a(V), which is <= 0 at lo and > 0 at hi; unused slots solve V - mid = 0.
        mid = 0.5 * (lo + hi)

        def fn(v, _):
            return jnp.where(ok, s * spectral_abscissa(model, params, v), v - mid)

        solver = optx.Bisection(rtol=0.0, atol=xtol, flip=False)
        sol = optx.root_find(fn, solver, mid, options=dict(lower=lo, upper=hi), max_steps=max_steps,
                             throw=False)
        return sol.value, sol.result == optx.RESULTS.successful

    v_c, conv = jax.vmap(refine)(lo, hi, direction.astype(jnp.float64), valid)
    return _Crossings(
        speeds=jnp.where(valid, v_c, jnp.nan),
        valid=valid,
        direction=jnp.where(valid, direction, 0),
        converged=conv | ~valid,
        n_found=n_found.astype(jnp.int32),
        grid_abscissa=absc,
        equilibrium_ok=eq_ok,
    )


def _describe_core(model, params, v):
    """Frequency and dominant coordinate of the least damped mode at speed v."""
    m = modes(model, params, v)
    return m.frequency_hz[0], m.dominant[0], m.eigenvalues[0].real


@eqx.filter_jit
def _critical_batch(model, params, grid, max_crossings, xtol, max_steps):
    def one(p):
        c = _crossings_core(model, p, grid, max_crossings, xtol, max_steps)
        v = jnp.where(c.valid, c.speeds, grid[0])
        f, d, _ = jax.vmap(lambda vv: _describe_core(model, p, vv))(v)
        return c, f, d

    return jax.vmap(one)(params)


@dataclasses.dataclass(frozen=True)
class StabilityReport:
    """The stability of one parameter set over a speed range (plain Python values).

    Attributes:
        model: model name.
        v_min, v_max: the speed range searched, m/s.
        critical_speeds_mps: every crossing speed, increasing, m/s.
        crossings: one dict per crossing: `speed_mps`, `mode` (name of the crossing
            mode's dominant coordinate), `direction` ("unstable": stable below and
            unstable above; "stable": the reverse), `frequency_hz` (0 for a real
            eigenvalue, a divergence rather than a Hopf crossing).
        unstable_intervals_mps: [lo, hi] pairs where some eigenvalue has a positive
            real part; an interval still unstable at v_max ends at v_max.
        max_real_part: the largest real part of any eigenvalue on the search grid, 1/s.
        truncated: True if more crossings were bracketed than `max_crossings` kept.
        converged: False if a bisection or an equilibrium solve missed its tolerance.
    """

    model: str
    v_min: float
    v_max: float
    critical_speeds_mps: list
    crossings: list
    unstable_intervals_mps: list
    max_real_part: float
    truncated: bool = False
    converged: bool = True

    @property
    def never_crosses(self) -> bool:
        return not self.critical_speeds_mps

    def verdict(self) -> str:
        """One sentence on the stability over the range."""
        rng = f"{self.v_min:.6g}-{self.v_max:.6g} m/s"
        if self.never_crosses:
            state = "unstable" if self.unstable_intervals_mps else "stable"
            return (f"never crosses: {state} at every speed in {rng} "
                    f"(largest real part {self.max_real_part:.6g} 1/s)")
        bands = ", ".join(f"{lo:.6g}-{hi:.6g} m/s" for lo, hi in self.unstable_intervals_mps)
        return f"{len(self.critical_speeds_mps)} critical speed(s) in {rng}; unstable in {bands or 'no band'}"

    def to_json(self) -> str:
        """The command line's JSON object (one line)."""
        obj = {
            "critical_speeds_mps": self.critical_speeds_mps,
            "unstable_intervals_mps": self.unstable_intervals_mps,
            "crossings": self.crossings,
            "max_real_part": self.max_real_part,
        }
        return json.dumps(obj)

    def table(self) -> str:
        """A readable table of the crossings and the unstable bands."""
        lines = [f"stability of '{self.model}' over {self.v_min:.6g}-{self.v_max:.6g} m/s: {self.verdict()}"]
        if self.crossings:
            lines.append(f"{'speed [m/s]':>14} {'speed [km/h]':>13} {'mode':>12} {'becomes':>9} {'freq [Hz]':>10}")
            for c in self.crossings:
                lines.append(f"{c['speed_mps']:14.8f} {c['speed_mps'] * 3.6:13.6f} {c['mode']:>12} "
                             f"{c['direction']:>9} {c['frequency_hz']:10.4f}")
        for lo, hi in self.unstable_intervals_mps:
            lines.append(f"unstable band: {lo:.8g} to {hi:.8g} m/s ({lo * 3.6:.6g} to {hi * 3.6:.6g} km/h)")
        if self.truncated:
            lines.append("warning: more crossings than max_crossings; raise it to see all")
        if not self.converged:
            lines.append("warning: a bisection or an equilibrium solve did not meet its tolerance")
        return "\n".join(lines)


@dataclasses.dataclass(frozen=True)
class CriticalSpeeds:
    """Critical speeds of a batch of parameter sets (NumPy arrays, leading axes = batch shape).

    Attributes:
        model: the gear model.
        params: the parameter set(s) analysed.
        grid: the search grid, m/s, shape (n_grid,).
        speeds: crossing speeds, m/s, shape batch + (max_crossings,), NaN in unused slots.
        valid: which slots hold a crossing.
        direction: +1 becomes unstable with increasing speed, -1 becomes stable, 0 unused.
        frequency_hz: frequency of the crossing mode, Hz.
        mode: index of the crossing mode's dominant coordinate (see `mode_names`).
        mode_names: mode name per coordinate index.
        grid_abscissa: the largest real part on the grid, 1/s, shape batch + (n_grid,).
        n_found: number of brackets found (may exceed max_crossings).
        converged: whether each refinement met its tolerance.
        equilibrium_ok: whether every equilibrium solve on the grid converged and every
            eigenvalue was finite.
        run_s, compile_s: wall times of the batched call and of its compilation, s.
    """

    model: GearModel
    params: Parameters
    grid: np.ndarray
    speeds: np.ndarray
    valid: np.ndarray
    direction: np.ndarray
    frequency_hz: np.ndarray
    mode: np.ndarray
    mode_names: tuple[str, ...]
    grid_abscissa: np.ndarray
    n_found: np.ndarray
    converged: np.ndarray
    equilibrium_ok: np.ndarray
    run_s: float = float("nan")
    compile_s: float = float("nan")

    @property
    def batch_shape(self) -> tuple[int, ...]:
        return self.n_found.shape

    def sensitivities(self) -> dict[str, np.ndarray]:
        """dV_c/dp of every crossing of every set, for every parameter key, in one batched call.

        Returns:
            {key: array of shape batch + (max_crossings,)}, in (m/s) per unit of the
            parameter, NaN in unused slots (see `critical_speed_sensitivities`).
        """
        flat, shape = _flatten_batch(self.params)
        k = self.speeds.shape[-1]
        v = self.speeds.reshape(-1, k)
        valid = self.valid.reshape(-1, k)
        v_safe = np.where(valid, v, self.grid[0])
        out, lam = _sensitivity_sets(self.model, flat, jnp.asarray(v_safe))
        _check_on_axis(v_safe[valid], np.asarray(lam)[valid])
        return {key: np.where(valid, np.asarray(getattr(out, key)), np.nan).reshape(shape + (k,))
                for key in self.params.keys()}

    def report(self, index=()) -> StabilityReport:
        """The `StabilityReport` of one parameter set (`index` into the batch shape)."""
        index = tuple(np.atleast_1d(index)) if index != () else ()
        valid = self.valid[index]
        speeds = [float(v) for v in self.speeds[index][valid]]
        dirs = self.direction[index][valid]
        freqs = self.frequency_hz[index][valid]
        mode = self.mode[index][valid]
        crossings = [
            {"speed_mps": v, "mode": self.mode_names[int(m)],
             "direction": "unstable" if d > 0 else "stable", "frequency_hz": float(f)}
            for v, d, f, m in zip(speeds, dirs, freqs, mode)
        ]
        absc = self.grid_abscissa[index]
        v_min, v_max = float(self.grid[0]), float(self.grid[-1])
        intervals = []
        start = v_min if absc[0] > 0 else None
        for v, d in zip(speeds, dirs):
            if d > 0:
                start = v
            elif start is not None:
                intervals.append([start, v])
                start = None
        if start is not None:
            intervals.append([start, v_max])
        return StabilityReport(
            model=self.model.name, v_min=v_min, v_max=v_max, critical_speeds_mps=speeds,
            crossings=crossings, unstable_intervals_mps=intervals, max_real_part=float(np.max(absc)),
            truncated=bool(self.n_found[index] > self.valid.shape[-1]),
            converged=bool(np.all(self.converged[index]) and self.equilibrium_ok[index]),
        )


def critical_speeds(
    model: GearModel,
    params: Parameters | None = None,
    v_min: float = 0.5,
    v_max: float = 90.0,
    *,
    n_grid: int = 200,
    max_crossings: int = 4,
    xtol: float = 1e-8,
) -> CriticalSpeeds:
    """Every speed in [v_min, v_max] where the largest real part of the eigenvalues crosses zero.

    Args:
        model: the gear model.
        params: one parameter set or a batch (fields with batch axes broadcast
            together); the model's defaults if omitted.
        v_min, v_max: the speed range, m/s, 0 < v_min < v_max.
        n_grid: number of grid speeds used to bracket crossings (>= 3).
        max_crossings: slots for crossings per parameter set (static).
        xtol: bisection tolerance on the speed, m/s (1e-14 < xtol <= 1e-3).

    Returns:
        `CriticalSpeeds`; `.report()` gives the crossings, modes and unstable bands of one set.

    Raises:
        ArgumentError: for a bad range, grid size or tolerance.
    """
    import time

    params = _check_params(model, params)
    lo, hi = check_speed_range(v_min, v_max)
    if int(n_grid) != n_grid or n_grid < 3:
        raise ArgumentError("n_grid", n_grid, "an integer >= 3")
    if int(max_crossings) != max_crossings or max_crossings < 1:
        raise ArgumentError("max_crossings", max_crossings, "an integer >= 1")
    xtol = float(check_arg("xtol", xtol, "positive", "m/s"))
    if not 1e-14 < xtol <= 1e-3:
        raise ArgumentError("xtol", xtol, "1e-14 < xtol <= 1e-3 (m/s)")
    flat, shape = _flatten_batch(params)
    grid = jnp.linspace(lo, hi, int(n_grid))
    # Bisection halves the bracket each step: 100 steps take any bracket below 1e5 m/s to
    # under 1e-25 m/s, so the limit is never what stops it (and one compilation serves every range).
    max_steps = 100
    args = (model, flat, grid, int(max_crossings), xtol, max_steps)
    compiled, compile_s = compiled_for(_critical_batch, *args)
    t1 = time.perf_counter()
    t0 = t1 - compile_s
    c, f, d = _interrupts.call(compiled, *args)
    t2 = time.perf_counter()

    def shaped(x):
        x = np.asarray(x)
        return x.reshape(shape + x.shape[1:])

    return CriticalSpeeds(
        model=model, params=params, grid=np.asarray(grid), speeds=shaped(c.speeds), valid=shaped(c.valid),
        direction=shaped(c.direction), frequency_hz=shaped(f), mode=shaped(d), mode_names=mode_labels(model),
        grid_abscissa=shaped(c.grid_abscissa), n_found=shaped(c.n_found), converged=shaped(c.converged),
        equilibrium_ok=shaped(c.equilibrium_ok), run_s=t2 - t1, compile_s=t1 - t0,
    )


# ----- sensitivities ------------------------------------------------------------------------
def _eigen_derivatives(model, params, V):
    """dRe(lambda_c)/dp per field, dRe(lambda_c)/dV and lambda_c, the least damped eigenvalue."""
    m = modes(model, params, V)
    r, l_ = m.right[:, 0], m.left[0, :]
    dJ_dp, dJ_dV = jax.jacfwd(lambda p, v: linearise(model, p, v), argnums=(0, 1))(params, V)
    # First-order perturbation of a simple eigenvalue: dlambda = l (dJ) r with l r = 1.
    dre = jax.tree_util.tree_map(lambda dJ: jnp.real(l_ @ dJ @ r), dJ_dp)
    return dre, jnp.real(l_ @ dJ_dV @ r), m.eigenvalues[0]


def _sensitivity_core(model, params, v):
    dre_dp, dre_dv, lam = _eigen_derivatives(model, params, v)
    return jax.tree_util.tree_map(lambda d: -d / dre_dv, dre_dp), lam


@eqx.filter_jit
def _sensitivity_batch(model, params, speeds):
    """Sensitivities at each speed (shape (k,)) of one set."""
    return jax.vmap(lambda v: _sensitivity_core(model, params, v))(speeds)


@eqx.filter_jit
def _sensitivity_sets(model, params, speeds):
    """Sensitivities of a flat batch of sets (n,) at their crossing slots (n, k)."""
    return jax.vmap(lambda p, vs: jax.vmap(lambda v: _sensitivity_core(model, p, v))(vs))(params, speeds)


def _check_on_axis(speeds, lam, name="speeds") -> None:
    """Refuses speeds where the least damped eigenvalue is not on the imaginary axis."""
    lam = np.asarray(lam)
    off = np.abs(lam.real) > 1e-6 * np.maximum(1.0, np.abs(lam))
    if np.any(off):
        i = int(np.argmax(off.ravel()))
        raise ArgumentError(name, float(np.asarray(speeds).ravel()[i]),
                            "critical speeds of this parameter set (where max Re lambda = 0, e.g. from "
                            f"critical_speeds); here max Re lambda = {float(lam.real.ravel()[i]):.6g} 1/s")


def critical_speed_sensitivities(model: GearModel, params: Parameters, speeds) -> list[dict[str, float]]:
    """The derivative of each critical speed with respect to every parameter.

    Implicit function theorem on the crossing condition Re(lambda_c(V, p)) = 0:
    dV_c/dp = -(dRe lambda_c/dp) / (dRe lambda_c/dV), with the eigenvalue derivatives
    from the left and right eigenvectors of the crossing eigenvalue.

    Args:
        model: the gear model.
        params: one parameter set (no batch axes).
        speeds: critical speeds of this set, m/s (e.g. `report.critical_speeds_mps`).

    Returns:
        One dict per speed: {parameter key: dV_c/dp in (m/s) per unit of the parameter}.
    """
    params = _check_params(model, params)
    if params.batch_shape != ():
        raise ArgumentError("params", f"batch shape {params.batch_shape}", "a single parameter set")
    v = np.atleast_1d(check_arg("speeds", speeds, "positive", "m/s")).astype(np.float64)
    if v.ndim != 1:
        raise ArgumentError("speeds", speeds, "a 1-D list of speeds (m/s)")
    if v.size == 0:
        return []
    out, lam = _sensitivity_batch(model, params, jnp.asarray(v))
    _check_on_axis(v, lam)
    return [{k: float(np.asarray(getattr(out, k))[i]) for k in params.keys()} for i in range(v.size)]


# ----- stability maps -------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class StabilityMap:
    """The largest real part of the eigenvalues over a grid of two quantities.

    Attributes:
        x, y: the axis names ("speed" or a parameter key).
        x_values, y_values: the axis values, shapes (nx,), (ny,) (SI units).
        max_real_part: largest real part, 1/s, shape (ny, nx); > 0 is unstable.
        least_damped_mode: index of the least damped mode's dominant coordinate, (ny, nx).
        mode_names: mode name per coordinate index.
        load_rule: whether F_z = M_s g was applied (an M_s axis).
        speed: the fixed speed, m/s, when neither axis is speed (else None).
        units: unit of each axis.
        run_s, compile_s: wall times, s.
    """

    x: str
    y: str
    x_values: np.ndarray
    y_values: np.ndarray
    max_real_part: np.ndarray
    least_damped_mode: np.ndarray
    mode_names: tuple[str, ...]
    load_rule: bool
    speed: float | None
    units: tuple[str, str]
    run_s: float = float("nan")
    compile_s: float = float("nan")


def _batch_with(params: Parameters, values: dict, load_rule: bool, g: float) -> Parameters:
    """`params` with some keys replaced by 1-D arrays (validated), optionally F_z = M_s g."""
    batch = params.replace(**values)
    if load_rule:
        n = max([np.size(v) for v in values.values()] + [1])
        M_s = jnp.broadcast_to(batch.M_s, (n,))
        batch = type(batch)(**{**{k: getattr(batch, k) for k in batch.keys()}, "F_z": M_s * g})
    return batch


def hopf_curve(
    model: GearModel,
    params: Parameters | None,
    y: str,
    y_values,
    v_min: float = 0.5,
    v_max: float = 90.0,
    *,
    load_rule: bool | None = None,
    g: float = G_STANDARD,
    **kwargs,
) -> CriticalSpeeds:
    """Critical speeds as a function of one parameter (the Hopf curve), batched over `y_values`.

    Args:
        model: the gear model.
        params: the base parameter set (single).
        y: the parameter key varied.
        y_values: its values (SI units), 1-D.
        v_min, v_max: the speed range, m/s.
        load_rule: F_z = M_s g at every point; default on when `y` is M_s.
        g: gravitational acceleration of the load rule, m/s^2.
        **kwargs: passed to `critical_speeds` (n_grid, max_crossings, xtol).

    Returns:
        `CriticalSpeeds` with batch shape (len(y_values),).
    """
    params = _check_params(model, params)
    if y == SPEED:
        raise ArgumentError("y", y, "a parameter key (the Hopf curve gives the speed)")
    yv = _axis_values(model, params, y, y_values, "y_values")
    if load_rule is None:
        load_rule = y == "M_s"
    if load_rule and not ("M_s" in params.INFO and "F_z" in params.INFO):
        raise ArgumentError("load_rule", load_rule, f"models with M_s and F_z (not '{model.name}')")
    return critical_speeds(model, _batch_with(params, {y: yv}, load_rule, g), v_min, v_max, **kwargs)


_MAP_CHUNK = 256


@eqx.filter_jit
def _map_core(model, params, V):
    def one(p, v):
        m = modes(model, p, v)
        return m.eigenvalues[0].real, m.dominant[0]

    return jax.vmap(one)(params, V)


def _axis_values(model, params, name, values, axis_arg):
    if name == SPEED:
        arr = np.asarray(check_arg(axis_arg, values, "positive", "m/s"), np.float64)
    else:
        params.check_key(name)
        info = params.INFO[name]
        from ..models._params import check_value

        arr = np.asarray(check_value(name, values, info.kind, info.unit, info.low, info.high), np.float64)
    if arr.ndim != 1 or arr.size < 2:
        raise ArgumentError(axis_arg, values, f"a 1-D array of at least 2 values of {name}")
    return arr


def stability_map(
    model: GearModel,
    params: Parameters | None,
    x: str,
    x_values,
    y: str,
    y_values,
    *,
    speed: float | None = None,
    load_rule: bool | None = None,
    g: float = G_STANDARD,
) -> StabilityMap:
    """The largest real part over an (x, y) grid, as one batched call.

    Args:
        model: the gear model.
        params: the base parameter set (single); the model's defaults if None.
        x, y: axis names: "speed" (V, m/s) or any parameter key (e.g. "M_s", "F_z", "C_psi").
        x_values, y_values: the axis values (SI units), 1-D, at least 2 each.
        speed: the speed, m/s, when neither axis is "speed".
        load_rule: apply F_z = M_s g at every grid point. Default (None): on when one
            axis is M_s and the other is not F_z, as in the paper's Fig. 4.
        g: gravitational acceleration of the load rule, m/s^2.

    Returns:
        `StabilityMap` with `max_real_part` of shape (len(y_values), len(x_values)).
    """
    import time

    params = _check_params(model, params)
    if params.batch_shape != ():
        raise ArgumentError("params", f"batch shape {params.batch_shape}", "a single base parameter set")
    if x == y:
        raise ArgumentError("y", y, f"an axis other than x = {x!r}")
    xv = _axis_values(model, params, x, x_values, "x_values")
    yv = _axis_values(model, params, y, y_values, "y_values")
    if SPEED not in (x, y):
        if speed is None:
            raise ArgumentError("speed", speed, "a speed > 0 m/s when neither axis is 'speed'")
        speed = float(check_arg("speed", speed, "positive", "m/s"))
    else:
        speed = None
    if load_rule is None:
        load_rule = "M_s" in (x, y) and "F_z" not in (x, y)
    if load_rule and not ("M_s" in params.INFO and "F_z" in params.INFO):
        raise ArgumentError("load_rule", load_rule, f"models with M_s and F_z (not '{model.name}')")
    X, Y = np.meshgrid(xv, yv)  # shape (ny, nx)
    values = {}
    V = np.full(X.size, np.nan if speed is None else speed)
    for name, grid in ((x, X), (y, Y)):
        if name == SPEED:
            V = grid.ravel()
        else:
            values[name] = grid.ravel()
    flat, _ = _flatten_batch(_batch_with(params, values, load_rule, g))
    # Pad the batch to a multiple of _MAP_CHUNK lanes (repeating the last point) so that maps
    # of similar sizes share one compilation; the padding is dropped below.
    n = X.size
    n_pad = -(-n // _MAP_CHUNK) * _MAP_CHUNK
    pad = lambda a: jnp.concatenate([a, jnp.broadcast_to(a[-1:], (n_pad - n,))])  # noqa: E731
    flat = type(flat)(**{k: pad(jnp.broadcast_to(getattr(flat, k), (n,))) for k in flat.keys()})
    Vj = pad(jnp.asarray(V))
    compiled, compile_s = compiled_for(_map_core, model, flat, Vj)
    t1 = time.perf_counter()
    t0 = t1 - compile_s
    re, dom = _interrupts.call(compiled, model, flat, Vj)
    re, dom = re[:n], dom[:n]
    t2 = time.perf_counter()
    unit = lambda n: "m/s" if n == SPEED else params.INFO[n].unit  # noqa: E731
    return StabilityMap(
        x=x, y=y, x_values=xv, y_values=yv, max_real_part=np.asarray(re).reshape(X.shape),
        least_damped_mode=np.asarray(dom).reshape(X.shape), mode_names=mode_labels(model),
        load_rule=bool(load_rule), speed=speed, units=(unit(x), unit(y)), run_s=t2 - t1, compile_s=t1 - t0,
    )


# ----- root locus -------------------------------------------------------------------------------
@eqx.filter_jit
def _locus_core(model, params, speeds):
    m = jax.vmap(lambda v: modes(model, params, v))(speeds)
    return m.eigenvalues, m.dominant


def root_locus(model: GearModel, params: Parameters | None, speeds) -> dict[str, np.ndarray]:
    """Every eigenvalue and its mode along a list of speeds (one batched call).

    Args:
        model: the gear model.
        params: one parameter set (the model's defaults if None).
        speeds: speeds, m/s, 1-D, each > 0.

    Returns:
        {"speeds": (nV,) m/s, "eigenvalues": (nV, n) complex 1/s, sorted least damped
        first at each speed, "dominant": (nV, n) coordinate index, "mode_names": tuple}.
    """
    params = _check_params(model, params)
    if params.batch_shape != ():
        raise ArgumentError("params", f"batch shape {params.batch_shape}", "a single parameter set")
    v = np.asarray(check_arg("speeds", speeds, "positive", "m/s"), np.float64)
    if v.ndim != 1 or v.size < 1:
        raise ArgumentError("speeds", speeds, "a 1-D array of speeds > 0 (m/s)")
    w, dom = _locus_core(model, params, jnp.asarray(v))
    return {"speeds": v, "eigenvalues": np.asarray(w), "dominant": np.asarray(dom),
            "mode_names": mode_labels(model)}


# ----- freeplay: the linearisations inside and outside the gap ---------------------------------------
FREEPLAY_NOTE = (
    "torsional freeplay: the linearisation at straight running sees the inside of the gap, where the "
    "strut keeps only the share 'stiffness_slope_inside' of K_psi, and is exact only for motions smaller "
    "than the gap; the one outside it (full K_psi) holds for motions much larger than the gap. Whether "
    "and how much a gear with freeplay shimmies (a cycle of amplitude of the order of the gap, bistable "
    "bands) is decided by the nonlinear analyses: sweep (with several psi0), cycles and simulate."
)


def freeplay_linearisations(model: GearModel, params: Parameters | None, v_min: float = 0.5,
                            v_max: float = 90.0, *, n_grid: int = 200) -> dict | None:
    """Linear stability inside and outside a torsional freeplay gap, for a model with `psi_freeplay`.

    Inside the gap (straight running, |psi| << b) the spring sees the dead zone's slope
    d'(0) = 1 - b / sqrt(b^2 + eps^2) (0.00125 with eps = b/20): the strut has almost no torsional
    stiffness. Outside it (|psi| >> b) the slope tends to 1: the full K_psi, which is the same
    linearisation as without freeplay (`psi_freeplay` = 0). Neither decides whether the gear
    shimmies: that is a question for the nonlinear analyses (`FREEPLAY_NOTE`).

    Args:
        model: the gear model.
        params: one parameter set (the model's defaults if None).
        v_min, v_max, n_grid: the speed range (m/s) and search grid, as in `critical_speeds`.

    Returns:
        None where the model has no `psi_freeplay` key or it is 0; otherwise a dict (plain Python
        values) with `half_gap_rad`, `smoothing_rad` (the edge width used), `stiffness_slope_inside`,
        `K_psi_inside` (N m/rad), `inside_gap` and `outside_gap` (each with `critical_speeds_mps`,
        `unstable_intervals_mps`, `crossings`, `max_real_part` and `verdict`) and `note`.
    """
    params = _check_params(model, params)
    if "psi_freeplay" not in params.INFO or params.batch_shape != ():
        return None
    b = float(np.asarray(params.psi_freeplay))
    if b == 0.0:
        return None
    from ..models._nlg5 import freeplay_slope

    smoothing = float(np.asarray(params.freeplay_smoothing)) or b / 20.0
    slope = float(freeplay_slope(params))

    def part(p):
        rep = critical_speeds(model, p, v_min, v_max, n_grid=n_grid).report()
        return {**json.loads(rep.to_json()), "verdict": rep.verdict()}

    return {
        "half_gap_rad": b,
        "smoothing_rad": smoothing,
        "stiffness_slope_inside": slope,
        "K_psi_inside": slope * float(np.asarray(params.K_psi)),
        "inside_gap": part(params),
        "outside_gap": part(params.replace(psi_freeplay=0.0)),
        "note": FREEPLAY_NOTE,
    }
