"""One simulated run: Diffrax Dopri5 with a PID step-size controller.

`solve` (in `_solve`) is the jittable core (it returns arrays and a status code and is what
batched sweeps and gradients build on); `simulate` is the user entry point: it
checks its arguments eagerly, calls the compiled core, and returns a
`SimulationResult` with NumPy arrays, or raises `SolverFailure` when the solve
did not reach its final time.

`simulate` integrates in segments of at most `SEGMENT_STEPS` solver steps, each
continuing the previous one exactly (solver, controller and proposed step carried
over), so that a long run returns to Python often enough to be interrupted
(SIGINT, SIGTERM) while giving the same result as one solve (`_segmented`).
"""

from __future__ import annotations

import csv
import dataclasses
import math
import time
from pathlib import Path

import numpy as np

from .._checks import check_arg, check_psi0, check_tolerances
from .._errors import ArgumentError, SolverFailure
from .._json import JsonResult
from ..models import GearModel
from ..models._convention import model_and_params
from ..models._params import Parameters
from ..models._runway import FlatRunway, Runway
from ._segmented import _solve_segmented
from ._settings import RunSettings, resolve_settings
from ._solve import DEFAULT_ATOL, DEFAULT_RTOL, STATUS_MESSAGES, STATUS_NAMES, default_max_steps

__all__ = [
    "SimulationResult",
    "simulate",
    "check_simulate_args",
    "SEGMENT_STEPS",
    "MAX_SAVE_BYTES",
    "MAX_STEPS_ESTIMATE",
]

DEFAULT_PSI0 = 1e-3

SEGMENT_STEPS = 20_000
"""Solver steps per segment of `simulate`: on the order of 0.1 s of CPU time for the five-DOF
gear, so an interrupt is acted on within a fraction of a second even on a loaded machine."""

MAX_STEPS_ESTIMATE = 1_000_000_000
"""Largest step limit `simulate` accepts (explicit or estimated from t_final): about an hour
or more of CPU time; a longer request is refused up front instead of running for days."""

MAX_SAVE_BYTES = 4 * 2**30
"""Largest estimated memory of the saved time series of `simulate` (all copies), bytes."""


@dataclasses.dataclass(frozen=True)
class SimulationResult(JsonResult):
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


SIMULATE_DEFAULTS = {"t_final": 5.0, "dt_save": None, "psi0": DEFAULT_PSI0, "rtol": DEFAULT_RTOL,
                     "atol": DEFAULT_ATOL, "max_steps": None}
"""The defaults of `simulate`'s run settings (None: from the save grid and the step estimate)."""


def check_simulate_args(params=None, V=100 / 3.6, *, model=None, runway=None, t_final=None, dt_save=None,
                        n_save=None, ts=None, psi0=None, y0=None, rtol=None, atol=None, max_steps=None,
                        settings=None):
    """Every eager check of `simulate` (same arguments), without solving.

    Includes the up-front estimates: a save grid over `MAX_SAVE_BYTES` or a step limit over
    `MAX_STEPS_ESTIMATE` is refused here, before anything is compiled or written.

    Returns:
        (model, params, runway, V, save grid, initial state, max_steps), checked.

    Raises:
        ArgumentError, ParameterError: naming the argument, the value and the accepted range.
    """
    t_final, dt_save, psi0, rtol, atol, max_steps = resolve_settings(
        settings, SIMULATE_DEFAULTS, t_final=t_final, dt_save=dt_save, psi0=psi0, rtol=rtol, atol=atol,
        max_steps=max_steps)
    model, params = model_and_params(model, params)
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
        psi0 = float(check_psi0(psi0))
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
    t_final: float | None = None,
    dt_save: float | None = None,
    n_save: int | None = None,
    ts=None,
    psi0: float | None = None,
    y0=None,
    rtol: float | None = None,
    atol: float | None = None,
    max_steps: int | None = None,
    throw: bool = True,
    settings: RunSettings | None = None,
) -> SimulationResult:
    """Simulates one run of a gear at constant forward speed.

    Args:
        params: parameter set (default: the model's defaults, Table 1 for `nlg5`).
        V: forward speed, m/s (>= 0; > 0 for models whose `speed_kind` is "positive",
            such as `somieski` and `thota7`).
        model: the gear model (default: `NLG5()`, the reference form).
        runway: runway profile (default: flat).
        t_final: final time, s (the run starts at 0; default 5 s).
        dt_save: spacing of the save grid, s (default 0.5 ms).
        n_save: number of save points instead of `dt_save`.
        ts: explicit save times, s, instead of the two above.
        psi0: initial displacement of the shimmy angle from equilibrium, rad (default 1e-3).
        y0: full initial state instead of `psi0` (shape (n_states,)).
        rtol, atol: tolerances of the PID step-size controller (default 1e-8 and 1e-10).
        max_steps: solver step limit (default grows with t_final).
        throw: raise `SolverFailure` for a failed solve (default); if False, return
            the result with its `status` set instead.
        settings: a `RunSettings` for `t_final`, `dt_save`, `psi0`, `rtol`, `atol` and `max_steps`
            (a keyword given here wins over it; its other fields are not used).

    Returns:
        `SimulationResult`.

    Raises:
        ArgumentError: for a bad speed, time grid, tolerance or initial state.
        SolverFailure: for a failed solve when `throw` is True.

    Examples:
        >>> import shimmy_jax as sj
        >>> params = sj.NLG5Params.defaults().replace(K_psi=20000.0, C_psi=15.0).with_load_rule()
        >>> run = sj.simulate(params, 100 / 3.6, t_final=0.5)
        >>> run.status, float(run.ts[-1]), run.ys.shape == (len(run.ts), len(run.state_names))
        ('ok', 0.5, True)
        >>> same = sj.simulate(params, 100 / 3.6, settings=sj.RunSettings(t_final=0.5))
        >>> bool((same.ys == run.ys).all())
        True
    """
    t_final, dt_save, psi0, rtol, atol, max_steps = resolve_settings(
        settings, SIMULATE_DEFAULTS, t_final=t_final, dt_save=dt_save, psi0=psi0, rtol=rtol, atol=atol,
        max_steps=max_steps)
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
