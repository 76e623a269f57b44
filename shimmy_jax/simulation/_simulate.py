"""One simulated run: Diffrax Dopri5 with a PID step-size controller.

`solve` is the jittable core (it returns arrays and a status code and is what
batched sweeps and gradients build on); `simulate` is the user entry point: it
checks its arguments eagerly, calls the compiled core, and returns a
`SimulationResult` with NumPy arrays, or raises `SolverFailure` when the solve
did not reach its final time.

`simulate` integrates in segments of at most `SEGMENT_STEPS` solver steps, each
continuing the previous one exactly (solver, controller and proposed step carried
over), so that a long run returns to Python often enough to be interrupted
(SIGINT, SIGTERM) while giving the same result as one solve.
"""

from __future__ import annotations

import csv
import dataclasses
import math
import time
from pathlib import Path
from typing import NamedTuple

import diffrax
import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from .. import _interrupts
from .._errors import ArgumentError, SolverFailure
from .._jit import compiled_for
from ..models import NLG5, GearModel
from ..models._params import Parameters, check_arg
from ..models._runway import FlatRunway, Runway

__all__ = [
    "SimulationResult",
    "SolveOutput",
    "STATUS_NAMES",
    "STATUS_MESSAGES",
    "simulate",
    "solve",
    "check_speed",
    "check_tolerances",
    "default_max_steps",
    "check_simulate_args",
    "SEGMENT_STEPS",
    "MAX_SAVE_BYTES",
    "MAX_STEPS_ESTIMATE",
]

DEFAULT_RTOL = 1e-8
DEFAULT_ATOL = 1e-10
DEFAULT_PSI0 = 1e-3

SEGMENT_STEPS = 20_000
"""Solver steps per segment of `simulate`: on the order of 0.1 s of CPU time for the five-DOF
gear, so an interrupt is acted on within a fraction of a second even on a loaded machine."""

MAX_STEPS_ESTIMATE = 1_000_000_000
"""Largest step limit `simulate` accepts (explicit or estimated from t_final): about an hour
or more of CPU time; a longer request is refused up front instead of running for days."""

MAX_SAVE_BYTES = 4 * 2**30
"""Largest estimated memory of the saved time series of `simulate` (all copies), bytes."""

STATUS_NAMES = ("ok", "max_steps", "dt_min", "diverged", "nonfinite", "solver_error")
"""Status codes of a solve, by index: 0 = ok, 1 = step limit reached, 2 = step size
fell below its minimum, 3 = the state left its physical bounds (stopped there),
4 = a saved state is not finite, 5 = any other solver failure."""

STATUS_MESSAGES = (
    "the solve reached its final time",
    "the maximum number of solver steps was reached (raise max_steps, or shorten t_final)",
    "the step size fell below its minimum (the problem is too stiff for Dopri5 here)",
    "the state left its physical bounds (|angle| > pi/2 or a non-finite value): the motion diverged",
    "the solution contains non-finite values",
    "the solver failed for another reason",
)


def default_max_steps(t_final: float, rtol: float = DEFAULT_RTOL) -> int:
    """A step limit with a safety factor of about 2.5 over the steps the default gear needs.

    The Table 1 gear takes about 8000 Dopri5 steps per simulated second at rtol 1e-8
    (its 286 Hz bending mode sets the step); the count grows like rtol^(-1/5).
    """
    per_second = 20_000 * max(1.0, (DEFAULT_RTOL / float(rtol)) ** 0.2)
    return int(max(20_000, math.ceil(per_second * t_final)))


class SolveOutput(NamedTuple):
    """Arrays returned by `solve` (all JAX arrays; leading batch axes under vmap).

    Attributes:
        ys: states on the save grid, shape (n_save, n_states); after a failure the
            rows past the failure time are NaN.
        t_end: time at which the solve stopped, s.
        status: index into `STATUS_NAMES`.
        num_steps: steps taken (accepted and rejected).
        num_accepted: accepted steps.
        num_rejected: rejected steps.
    """

    ys: Float[Array, "n_save state"]
    t_end: Float[Array, ""]
    status: Int[Array, ""]
    num_steps: Int[Array, ""]
    num_accepted: Int[Array, ""]
    num_rejected: Int[Array, ""]


def _status_code(result, ys) -> Int[Array, ""]:
    R = diffrax.RESULTS
    code = jnp.where(result == R.successful, 0, 5)
    code = jnp.where(result == R.max_steps_reached, 1, code)
    code = jnp.where(result == R.dt_min_reached, 2, code)
    code = jnp.where(result == R.event_occurred, 3, code)
    code = jnp.where((code == 0) & ~jnp.all(jnp.isfinite(ys)), 4, code)
    return code.astype(jnp.int32)


def solve(
    model: GearModel,
    params: Parameters,
    V,
    runway: Runway,
    y0: Float[Array, " state"],
    ts: Float[Array, " n_save"],
    *,
    rtol=DEFAULT_RTOL,
    atol=DEFAULT_ATOL,
    max_steps: int = 100_000,
    adjoint: diffrax.AbstractAdjoint | None = None,
    stop_on_divergence: bool = True,
) -> SolveOutput:
    """Integrates the model from `ts[0]` to `ts[-1]`, saving on `ts`. Jittable.

    No argument checks happen here (they would not see traced values): use
    `simulate` for user input.

    Args:
        model: the gear model (its vector field and bounds).
        params: parameter set (scalars; vmap over it for batches).
        V: forward speed, m/s.
        runway: runway profile.
        y0: initial state, shape (n_states,).
        ts: increasing save times, s, shape (n_save,).
        rtol, atol: relative and absolute tolerances of the PID controller.
        max_steps: step limit (static).
        adjoint: a diffrax adjoint for differentiation (default: recursive checkpointing).
        stop_on_divergence: stop the solve when the state leaves the model's bounds.

    Returns:
        `SolveOutput`; never raises on a failed solve (see its `status`).
    """
    V = jnp.asarray(V, jnp.float64)
    ts = jnp.asarray(ts, jnp.float64)
    event = None
    if stop_on_divergence:
        event = diffrax.Event(lambda t, y, args, **kw: model.out_of_bounds(y))
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(model.vector_field),
        diffrax.Dopri5(),
        t0=ts[0],
        t1=ts[-1],
        dt0=None,
        y0=jnp.asarray(y0, jnp.float64),
        args=(params, V, runway),
        saveat=diffrax.SaveAt(subs=[diffrax.SubSaveAt(ts=ts), diffrax.SubSaveAt(t1=True)]),
        stepsize_controller=diffrax.PIDController(rtol=rtol, atol=atol),
        max_steps=max_steps,
        adjoint=diffrax.RecursiveCheckpointAdjoint() if adjoint is None else adjoint,
        event=event,
        throw=False,
    )
    ys = sol.ys[0]
    t_end = sol.ts[1][-1]
    # Diffrax fills saves past an early stop with inf; mark them as missing (a save at
    # t_end itself is a fill too when not a single step was accepted).
    status = _status_code(sol.result, jnp.where((ts <= t_end)[:, None], ys, 0.0))
    ys = jnp.where((ts <= t_end)[:, None] & ~jnp.all(jnp.isinf(ys), axis=-1, keepdims=True), ys, jnp.nan)
    stats = sol.stats
    return SolveOutput(
        ys=ys,
        t_end=t_end,
        status=status,
        num_steps=stats["num_steps"],
        num_accepted=stats["num_accepted_steps"],
        num_rejected=stats["num_rejected_steps"],
    )


_solve_jit = eqx.filter_jit(solve)


class _ResumablePID(diffrax.AbstractAdaptiveStepSizeController):
    """A PID controller whose state also carries the proposed next step end.

    Diffrax's own state does not hold the next step, so a solve continued from a saved
    controller state would restart its step size; with the proposal carried (and passed
    back as `dt0`) a continued solve takes exactly the steps one long solve takes.
    """

    inner: diffrax.PIDController
    rtol: float
    atol: float
    norm: object

    def wrap(self, direction):
        return type(self)(self.inner.wrap(direction), self.rtol, self.atol, self.norm)

    def init(self, terms, t0, t1, y0, dt0, args, func, error_order):
        tnext, state = self.inner.init(terms, t0, t1, y0, dt0, args, func, error_order)
        return tnext, (state, jnp.asarray(tnext, jnp.float64))

    def adapt_step_size(self, t0, t1, y0, y1_candidate, args, y_error, error_order, controller_state):
        keep, next_t0, next_t1, jump, state, result = self.inner.adapt_step_size(
            t0, t1, y0, y1_candidate, args, y_error, error_order, controller_state[0])
        return keep, next_t0, next_t1, jump, (state, jnp.asarray(next_t1, jnp.float64)), result


def _segment(model, params, V, runway, y0, ts, t1, carry, *, rtol, atol, max_steps: int):
    """One segment of `simulate`: from `ts[0]`-or-later state `y0` towards `t1`, at most `max_steps` steps.

    `carry` is None for the first segment, else (t0, solver_state, controller_state, made_jump)
    of the previous one. Saves on `ts` (those past the stop are inf) and returns the new carry.
    """
    pid = diffrax.PIDController(rtol=rtol, atol=atol)
    controller = _ResumablePID(pid, pid.rtol, pid.atol, pid.norm)
    if carry is None:
        t0, extra = ts[0], dict(dt0=None)
    else:
        t0, solver_state, controller_state, made_jump = carry
        extra = dict(dt0=controller_state[1] - t0, solver_state=solver_state,
                     controller_state=controller_state, made_jump=made_jump)
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(model.vector_field), diffrax.Dopri5(), t0=t0, t1=t1, y0=y0,
        args=(params, V, runway),
        saveat=diffrax.SaveAt(subs=[diffrax.SubSaveAt(ts=ts), diffrax.SubSaveAt(t1=True)],
                              solver_state=True, controller_state=True, made_jump=True),
        stepsize_controller=controller, max_steps=max_steps,
        event=diffrax.Event(lambda t, y, args, **kw: model.out_of_bounds(y)), throw=False, **extra,
    )
    t_end = sol.ts[1][-1]
    new_carry = (t_end, sol.solver_state, sol.controller_state, sol.made_jump)
    stats = sol.stats
    return (sol.ys[0], sol.ys[1][-1], t_end, _status_code(sol.result, jnp.zeros(1)), new_carry,
            stats["num_steps"], stats["num_accepted_steps"], stats["num_rejected_steps"])


_segment_jit = eqx.filter_jit(_segment)


def _solve_segmented(model, params, V, runway, y_init, grid, rtol, atol, max_steps, segment_steps):
    """Runs `_segment` until the final time, a failure or `max_steps`; returns a `SolveOutput` (NumPy)
    and the compile time. Python regains control after every segment (interrupts are honoured)."""
    n = grid.size
    t1 = float(grid[-1])
    ys = np.full((n, model.n_states), np.nan)
    y = jnp.asarray(y_init, jnp.float64)
    carry, done_saves, t_end = None, 0, float(grid[0])
    steps = accepted = rejected = 0
    status, compile_s = 0, 0.0
    kw = dict(rtol=jnp.asarray(rtol), atol=jnp.asarray(atol))
    while True:
        seg = int(min(segment_steps, max_steps - steps))
        # The grid points not yet saved, padded with t1 so the shape (and the executable) never changes.
        ts = np.concatenate([grid[done_saves:], np.full(done_saves, t1)])
        args = (model, params, jnp.asarray(V), runway, y, jnp.asarray(ts), jnp.asarray(t1), carry)
        compiled, c = compiled_for(_segment_jit, *args, **kw, max_steps=seg)
        compile_s += c
        out = _interrupts.call(compiled, *args, **kw, max_steps=seg)
        saved, y, t_end_j, code, carry, n_s, n_a, n_r = out
        t_end = float(t_end_j)
        steps, accepted, rejected = steps + int(n_s), accepted + int(n_a), rejected + int(n_r)
        saved = np.asarray(saved)
        k = int(np.searchsorted(grid, t_end, side="right"))  # grid points reached so far
        ys[done_saves:k] = saved[: k - done_saves]
        done_saves = k
        status = int(code)
        if status == 1 and steps < max_steps and t_end < t1:
            continue  # the segment's step budget, not the run's: go on
        break
    ys[np.all(np.isinf(ys), axis=1)] = np.nan  # a save diffrax never reached (no step was accepted)
    if status == 0 and not np.all(np.isfinite(ys)):
        status = 4
    return SolveOutput(ys=ys, t_end=t_end, status=status, num_steps=steps, num_accepted=accepted,
                       num_rejected=rejected), compile_s
@dataclasses.dataclass(frozen=True)
class SimulationResult:
    """The outcome of one run, as NumPy arrays.

    Attributes:
        model: model name.
        variant: model variant (or "" where the model has none).
        speed_mps: forward speed V, m/s.
        ts: save times, s, shape (n_save,).
        ys: states, shape (n_save, n_states); NaN past a failure.
        state_names, state_units: names and units of the states.
        outputs: derived outputs {name: (values, unit)}, e.g. the slip angle "alpha".
        status: one of `STATUS_NAMES`; "ok" for a completed run.
        message: the status in words.
        t_end: time at which the solve stopped, s.
        num_steps, num_accepted, num_rejected: solver step counts.
        params: the parameter set used.
        compile_s, run_s: wall times of compilation (0 when the compiled solver was reused from
            an earlier call with the same shapes) and of the run alone, s.
    """

    model: str
    variant: str
    speed_mps: float
    ts: np.ndarray
    ys: np.ndarray
    state_names: tuple[str, ...]
    state_units: tuple[str, ...]
    outputs: dict
    status: str
    message: str
    t_end: float
    num_steps: int
    num_accepted: int
    num_rejected: int
    params: Parameters
    compile_s: float = float("nan")
    run_s: float = float("nan")

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    @property
    def t_failed(self) -> float:
        return self.t_end

    @property
    def alpha(self) -> np.ndarray:
        """Slip angle, rad (models with a tire state)."""
        return self["alpha"]

    def names(self) -> tuple[str, ...]:
        return self.state_names + tuple(self.outputs)

    def unit(self, name: str) -> str:
        if name in self.state_names:
            return self.state_units[self.state_names.index(name)]
        return self.outputs[name][1]

    def __getitem__(self, name: str) -> np.ndarray:
        if name in self.state_names:
            return self.ys[:, self.state_names.index(name)]
        if name in self.outputs:
            return self.outputs[name][0]
        raise KeyError(f"no state or output {name!r}; available: {self.names()}")

    def peak(self, name: str = "psi", window: float | None = None) -> float:
        """Largest |value| of `name` over the last `window` seconds (all of the run if None)."""
        x = self[name]
        mask = np.ones_like(self.ts, dtype=bool) if window is None else self.ts >= self.ts[-1] - window
        x = np.abs(x[mask])
        x = x[np.isfinite(x)]
        return float(np.max(x)) if x.size else float("nan")  # NaN: no finite sample (a failed solve)

    def to_csv(self, path: str | Path) -> Path:
        """Writes the time series: a header row `name [unit]`, then one row per save time."""
        path = Path(path)
        names = self.names()
        with path.open("w", newline="", encoding="utf-8") as fh:
            w = csv.writer(fh)
            w.writerow(["t [s]"] + [f"{n} [{self.unit(n)}]" for n in names])
            cols = np.column_stack([self.ts] + [self[n] for n in names])
            for row in cols:
                w.writerow([repr(float(v)) for v in row])
        return path

    def summary(self) -> str:
        """One line: speed, status, steps, peak |psi| and timings."""
        return (
            f"{self.model}{'/' + self.variant if self.variant else ''}: V = {self.speed_mps:.4g} m/s "
            f"({self.speed_mps * 3.6:.4g} km/h), t = {self.ts[0]:.4g}..{self.ts[-1]:.4g} s, "
            f"status {self.status}, {self.num_steps} steps ({self.num_rejected} rejected), "
            f"max|psi| = {_fmt_peak(self.peak('psi'))}, final-second max|psi| = {_fmt_peak(self.peak('psi', 1.0))}, "
            f"compile {self.compile_s:.3g} s, run {self.run_s:.3g} s"
        )


def _fmt_peak(x: float) -> str:
    return f"{x:.4g} rad" if math.isfinite(x) else "n/a (no finite sample)"


def check_speed(V, name: str = "V") -> np.ndarray:
    """Checks a speed (m/s, scalar or array): finite and >= 0."""
    return check_arg(name, V, "nonnegative", "m/s")


def check_tolerances(rtol, atol) -> None:
    """Checks solver tolerances: 1e-14 <= rtol < 1 and atol > 0, both finite."""
    try:
        r = float(rtol)
    except (TypeError, ValueError):
        r = float("nan")
    if not (1e-14 <= r < 1.0):
        raise ArgumentError("rtol", rtol, "a number with 1e-14 <= rtol < 1")
    try:
        a = float(atol)
    except (TypeError, ValueError):
        a = float("nan")
    if not (math.isfinite(a) and a > 0):
        raise ArgumentError("atol", atol, "a finite number > 0")


def _check_save_size(name: str, value, n: float, bytes_per_sample: int | None) -> None:
    if bytes_per_sample is not None and n * bytes_per_sample > MAX_SAVE_BYTES:
        raise ArgumentError(name, value, f"a save grid needing at most {MAX_SAVE_BYTES / 2**30:.3g} GiB",
                            f"estimated {n * bytes_per_sample / 2**30:.3g} GiB for {n:.4g} saved samples")


def save_grid(t_final: float, dt_save: float | None = None, n_save: int | None = None,
              ts=None, bytes_per_sample: int | None = None) -> np.ndarray:
    """The save times: `ts` itself, or 0..t_final with step `dt_save` or `n_save` points.

    With `bytes_per_sample`, a grid whose estimated memory exceeds `MAX_SAVE_BYTES` is refused
    before it is built (naming `dt_save`, `n_save` or `ts`).
    """
    if ts is not None:
        arr = np.asarray(ts, dtype=np.float64)
        if arr.ndim != 1 or arr.size < 2 or not np.all(np.isfinite(arr)) or np.any(np.diff(arr) <= 0):
            raise ArgumentError("ts", ts, "a 1-D array of at least 2 finite, strictly increasing times (s)")
        if arr[0] < 0:
            raise ArgumentError("ts", float(arr[0]), "times >= 0 s")
        _check_save_size("ts", f"{arr.size} times", arr.size, bytes_per_sample)
        return arr
    t_final = float(check_arg("t_final", t_final, "positive", "s"))
    if n_save is not None:
        if int(n_save) != n_save or n_save < 2:
            raise ArgumentError("n_save", n_save, "an integer >= 2")
        _check_save_size("n_save", n_save, n_save, bytes_per_sample)
        return np.linspace(0.0, t_final, int(n_save))
    dt = 5e-4 if dt_save is None else float(check_arg("dt_save", dt_save, "positive", "s"))
    if dt > t_final:
        raise ArgumentError("dt_save", dt, f"a step <= t_final = {t_final} s")
    _check_save_size("dt_save", dt, t_final / dt + 1, bytes_per_sample)
    n = int(round(t_final / dt)) + 1
    return np.linspace(0.0, t_final, n)


def _check_step_estimate(max_steps: int, t_final: float) -> None:
    if max_steps > MAX_STEPS_ESTIMATE:
        raise ArgumentError("t_final", t_final, f"a run whose step limit is at most {MAX_STEPS_ESTIMATE:.0e} "
                            "solver steps (hours of CPU time)", f"estimated step limit {max_steps:.3g} "
                            "(about 20000 steps per simulated second)")


def check_simulate_args(params=None, V=100 / 3.6, *, model=None, runway=None, t_final=5.0, dt_save=None,
                        n_save=None, ts=None, psi0=DEFAULT_PSI0, y0=None, rtol=DEFAULT_RTOL, atol=DEFAULT_ATOL,
                        max_steps=None):
    """Every eager check of `simulate` (same arguments), without solving.

    Includes the up-front estimates: a save grid over `MAX_SAVE_BYTES` or a step limit over
    `MAX_STEPS_ESTIMATE` is refused here, before anything is compiled or written.

    Returns:
        (model, params, runway, V, save grid, initial state, max_steps), checked.

    Raises:
        ArgumentError, ParameterError: naming the argument, the value and the accepted range.
    """
    model = NLG5() if model is None else model
    params = model.Params.defaults() if params is None else params
    if not isinstance(params, model.Params):
        raise ArgumentError("params", type(params).__name__, f"a {model.Params.__name__} for model '{model.name}'")
    if params.batch_shape != ():
        raise ArgumentError("params", f"batch shape {params.batch_shape}",
                            "a single parameter set (use sweep() for batches)")
    model.check_params(params)
    runway = FlatRunway() if runway is None else runway
    V = float(model.check_speed(V))  # V >= 0, or V > 0 for models that divide by V
    check_tolerances(rtol, atol)
    if ts is None and max_steps is None:  # the step estimate first: it is what a huge t_final hits
        duration = float(check_arg("t_final", t_final, "positive", "s"))
        _check_step_estimate(default_max_steps(duration, rtol), duration)
    # Saved states, derived outputs and times, each held about three times (device, host, file rows).
    grid = save_grid(t_final, dt_save, n_save, ts, bytes_per_sample=3 * 8 * (model.n_states + 2))
    if y0 is None:
        psi0 = float(check_arg("psi0", psi0, "real", "rad"))
        y_init = model.initial_state(params, V, psi0)
    else:
        y_init = np.asarray(y0, dtype=np.float64)
        if y_init.shape != (model.n_states,) or not np.all(np.isfinite(y_init)):
            raise ArgumentError("y0", y0, f"{model.n_states} finite numbers ({', '.join(model.state_names)})")
    if max_steps is None:
        max_steps = default_max_steps(grid[-1] - grid[0], rtol)
        _check_step_estimate(max_steps, float(grid[-1]))
    elif isinstance(max_steps, bool) or int(max_steps) != max_steps or max_steps < 1:
        raise ArgumentError("max_steps", max_steps, "an integer >= 1")
    elif max_steps > MAX_STEPS_ESTIMATE:
        raise ArgumentError("max_steps", max_steps, f"an integer from 1 to {MAX_STEPS_ESTIMATE:.0e}")

    return model, params, runway, V, grid, y_init, int(max_steps)


def simulate(
    params: Parameters | None = None,
    V: float = 100 / 3.6,
    *,
    model: GearModel | None = None,
    runway: Runway | None = None,
    t_final: float = 5.0,
    dt_save: float | None = None,
    n_save: int | None = None,
    ts=None,
    psi0: float = DEFAULT_PSI0,
    y0=None,
    rtol: float = DEFAULT_RTOL,
    atol: float = DEFAULT_ATOL,
    max_steps: int | None = None,
    throw: bool = True,
) -> SimulationResult:
    """Simulates one run of a gear at constant forward speed.

    Args:
        params: parameter set (default: the model's defaults, Table 1 for `nlg5`).
        V: forward speed, m/s (>= 0; > 0 for models whose `speed_kind` is "positive",
            such as `somieski` and `thota7`).
        model: the gear model (default: `NLG5()`, the reference form).
        runway: runway profile (default: flat).
        t_final: final time, s (the run starts at 0).
        dt_save: spacing of the save grid, s (default 0.5 ms).
        n_save: number of save points instead of `dt_save`.
        ts: explicit save times, s, instead of the two above.
        psi0: initial displacement of the shimmy angle from equilibrium, rad.
        y0: full initial state instead of `psi0` (shape (n_states,)).
        rtol, atol: tolerances of the PID step-size controller.
        max_steps: solver step limit (default grows with t_final).
        throw: raise `SolverFailure` for a failed solve (default); if False, return
            the result with its `status` set instead.

    Returns:
        `SimulationResult`.

    Raises:
        ArgumentError: for a bad speed, time grid, tolerance or initial state.
        SolverFailure: for a failed solve when `throw` is True.
    """
    model, params, runway, V, grid, y_init, max_steps = check_simulate_args(
        params, V, model=model, runway=runway, t_final=t_final, dt_save=dt_save, n_save=n_save, ts=ts,
        psi0=psi0, y0=y0, rtol=rtol, atol=atol, max_steps=max_steps)
    t1 = time.perf_counter()
    out, compile_s = _solve_segmented(model, params, V, runway, y_init, grid, rtol, atol, int(max_steps),
                                      SEGMENT_STEPS)
    t2 = time.perf_counter() - compile_s

    status = STATUS_NAMES[int(out.status)]
    ys = np.asarray(out.ys)
    result = SimulationResult(
        model=model.name,
        variant=getattr(model, "variant", ""),
        speed_mps=V,
        ts=grid,
        ys=ys,
        state_names=model.state_names,
        state_units=model.state_units,
        outputs={k: (np.asarray(v), u) for k, (v, u) in model.outputs(ys, params).items()},
        status=status,
        message=STATUS_MESSAGES[int(out.status)],
        t_end=float(out.t_end),
        num_steps=int(out.num_steps),
        num_accepted=int(out.num_accepted),
        num_rejected=int(out.num_rejected),
        params=params,
        compile_s=compile_s,
        run_s=t2 - t1,
    )
    if throw and not result.ok:
        raise SolverFailure(result)
    return result
