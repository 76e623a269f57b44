"""Critical speeds: every speed where the largest real part of the eigenvalues crosses zero.

The spectral abscissa `a(V) = max Re(lambda)` is evaluated on a speed grid; every
sign change brackets a crossing, refined by `optimistix.Bisection` to `xtol`
(default 1e-8 m/s). A crossing between two grid points that cancels within one
grid cell (an unstable band narrower than the grid spacing) is not seen; refine
the grid to find it.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jaxtyping import Array, Bool, Float, Int

from .. import _interrupts
from .._checks import check_arg
from .._errors import ArgumentError
from .._jit import compiled_for, compiled_lightly, in_buckets
from .._json import JsonResult
from ..models import GearModel
from ..models._convention import default_model, model_keyword
from ..models._params import Parameters
from ._arguments import _check_params, _flatten_batch, check_speed_range
from ._linearise import _linearise_checked, mode_labels, modes, spectral_abscissa
from ._sensitivity import _check_on_axis, _sensitivity_sets
from ._stability_report import StabilityReport, _unstable_intervals
from .criticality._lyapunov import lyapunov_at_crossings

__all__ = ["CriticalSpeeds", "critical_speeds"]


SET_BUCKETS = (4,)
"""Parameter sets per call of the critical-speed kernel (`_jit.in_buckets`): one size for every batch, so
a model's kernel compiles once (about 2 s). One set pays for three padded ones: 19.6 ms (16 sets per
call: 68 ms, against the 50 ms target of bench_stability); 1000 sets take 4.3 ms per set (3.9 ms in
pieces of 16)."""
GRID_BUCKET = 256
"""The search grid is padded (repeating its last speed) to a multiple of this many speeds."""


def _padded_grid(grid: np.ndarray) -> np.ndarray:
    """The grid with its last speed repeated up to a multiple of `GRID_BUCKET` (adds no sign change)."""
    n = -(-grid.size // GRID_BUCKET) * GRID_BUCKET
    return np.concatenate([grid, np.full(n - grid.size, grid[-1])])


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
        J, ok = _linearise_checked(model, params, v)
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
            return jnp.where(ok, s * spectral_abscissa(params, v, model=model), v - mid)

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
    m = modes(params, v, model=model)
    return m.frequency_hz[0], m.dominant[0], m.eigenvalues[0].real


@compiled_lightly
@eqx.filter_jit
def _critical_batch(model, params, grid, max_crossings, xtol, max_steps):
    def one(p):
        c = _crossings_core(model, p, grid, max_crossings, xtol, max_steps)
        v = jnp.where(c.valid, c.speeds, grid[0])
        f, d, _ = jax.vmap(lambda vv: _describe_core(model, p, vv))(v)
        return c, f, d

    return jax.vmap(one)(params)

@dataclasses.dataclass(frozen=True)
class CriticalSpeeds(JsonResult):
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

    _JSON_SKIP = ("model",)

    def to_json_dict(self) -> dict:
        """Every field as plain JSON values (see `JsonResult`), the model by its name."""
        return {"model": self.model.name, **super().to_json_dict()}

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

    def _lyapunov(self, index) -> list[tuple]:
        """(lyapunov_1, criticality) of each valid crossing of one set, from one batched call for all sets
        (`criticality._lyapunov`), made on the first report and kept."""
        cache = self.__dict__.get("_lyapunov_cache")
        if cache is None:
            flat, _ = _flatten_batch(self.params)
            k = self.valid.shape[-1]
            valid = self.valid.reshape(-1, k)
            speeds = np.where(valid, self.speeds.reshape(-1, k), self.grid[0])
            l1, kinds = lyapunov_at_crossings(self.model, flat, speeds, valid & (self.frequency_hz.reshape(-1, k) > 0))
            cache = (l1.reshape(self.valid.shape), kinds)
            object.__setattr__(self, "_lyapunov_cache", cache)  # a cache, not a field: frozen all the same
        row = int(np.ravel_multi_index(index, self.batch_shape)) if index != () else 0
        l1, kinds = cache[0][index], cache[1][row]
        return [(None if np.isnan(l1[i]) else float(l1[i]), kinds[i]) for i in range(l1.size) if self.valid[index][i]]

    def report(self, index=(), *, lyapunov: bool = True) -> StabilityReport:
        """The `StabilityReport` of one parameter set (`index` into the batch shape).

        `lyapunov=False` leaves every crossing's `lyapunov_1` and `criticality` None: where only the
        speeds, modes and bands are read, the first Lyapunov coefficients (one batched kernel per model,
        compiled on first use) are not computed.
        """
        index = tuple(np.atleast_1d(index)) if index != () else ()
        valid = self.valid[index]
        speeds = [float(v) for v in self.speeds[index][valid]]
        dirs = self.direction[index][valid]
        freqs = self.frequency_hz[index][valid]
        mode = self.mode[index][valid]
        crossings = [
            {"speed_mps": v, "mode": self.mode_names[int(m)],
             "direction": "unstable" if d > 0 else "stable", "frequency_hz": float(f),
             "lyapunov_1": l1, "criticality": kind}
            for v, d, f, m, (l1, kind) in zip(speeds, dirs, freqs, mode,
                                              self._lyapunov(index) if lyapunov else [(None, None)] * len(speeds))
        ]
        absc = self.grid_abscissa[index]
        v_min, v_max = float(self.grid[0]), float(self.grid[-1])
        intervals = _unstable_intervals(speeds, dirs, absc[0] > 0, v_min, v_max)
        return StabilityReport(
            model=self.model.name, v_min=v_min, v_max=v_max, critical_speeds_mps=speeds,
            crossings=crossings, unstable_intervals_mps=intervals, max_real_part=float(np.max(absc)),
            truncated=bool(self.n_found[index] > self.valid.shape[-1]),
            converged=bool(np.all(self.converged[index]) and self.equilibrium_ok[index]),
        )


@model_keyword
def critical_speeds(
    params: Parameters | None = None,
    v_min: float = 0.5,
    v_max: float = 90.0,
    *,
    model: GearModel | None = None,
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

    Examples:
        >>> import numpy as np
        >>> import shimmy_jax as sj
        >>> params = sj.NLG5Params.defaults().replace(K_psi=20000.0, C_psi=15.0).with_load_rule()
        >>> report = sj.critical_speeds(params, 0.5, 90.0).report()
        >>> [round(v, 3) for v in report.critical_speeds_mps]  # onset and end of the shimmy band, m/s
        [10.25, 58.301]
        >>> batch = sj.critical_speeds(params.replace(C_psi=np.array([15.0, 60.0])), 0.5, 90.0)
        >>> batch.batch_shape, [len(batch.report(i).critical_speeds_mps) for i in range(2)]
        ((2,), [2, 0])
    """
    model = default_model(model)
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
    grid = np.linspace(lo, hi, int(n_grid))
    # Bisection halves the bracket each step: 100 steps take any bracket below 1e5 m/s to
    # under 1e-25 m/s, so the limit is never what stops it (and one compilation serves every range).
    max_steps = 100
    compile_s = 0.0
    t0 = time.perf_counter()

    def solve(piece):
        nonlocal compile_s
        args = (model, piece, jnp.asarray(_padded_grid(grid)), int(max_crossings), xtol, max_steps)
        compiled, seconds = compiled_for(_critical_batch, *args)
        compile_s += seconds
        return _interrupts.call(compiled, *args)

    c, f, d = in_buckets(solve, flat, SET_BUCKETS)
    c = c._replace(grid_abscissa=c.grid_abscissa[:, :grid.size])
    t2 = time.perf_counter()
    t1 = t0 + compile_s

    def shaped(x):
        x = np.asarray(x)
        return x.reshape(shape + x.shape[1:])

    return CriticalSpeeds(
        model=model, params=params, grid=np.asarray(grid), speeds=shaped(c.speeds), valid=shaped(c.valid),
        direction=shaped(c.direction), frequency_hz=shaped(f), mode=shaped(d), mode_names=mode_labels(model),
        grid_abscissa=shaped(c.grid_abscissa), n_found=shaped(c.n_found), converged=shaped(c.converged),
        equilibrium_ok=shaped(c.equilibrium_ok), run_s=t2 - t1, compile_s=t1 - t0,
    )

