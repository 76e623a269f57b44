"""The jittable solve core: Diffrax Dopri5 with a PID step-size controller.

`solve` is the jittable core (it returns arrays and a status code and is what
batched sweeps and gradients build on); it never raises on a failed solve, it reports
one of the `STATUS_NAMES`. The checks of the solver settings every entry point shares
(`check_tolerances`, `check_speed`) and the default step limit live here too.
"""

from __future__ import annotations

import enum
import math
from typing import NamedTuple

import diffrax
import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float, Int

from .._json import plain
from ..models import GearModel
from ..models._convention import default_model, model_keyword
from ..models._params import Parameters
from ..models._runway import Runway

__all__ = [
    "SolveOutput",
    "Status",
    "STATUS_NAMES",
    "STATUS_MESSAGES",
    "solve",
    "default_max_steps",
]

DEFAULT_RTOL = 1e-8
DEFAULT_ATOL = 1e-10

class Status(enum.IntEnum):
    """How a solve ended: the status code of every run, lane and chunk (an int32 array in results).

    The codes are plain integers inside jitted code and in the arrays of every result; `Status(code)`
    gives the member, `.label` the name results and JSON use ("ok", "max_steps", ...) and `.message`
    a sentence for the user.

    Examples:
        >>> import shimmy_jax as sj
        >>> sj.Status(1).label, sj.STATUS_NAMES[sj.Status.DIVERGED]
        ('max_steps', 'diverged')
        >>> sj.Status.MAX_STEPS.message
        'the maximum number of solver steps was reached (raise max_steps, or shorten t_final)'
    """

    OK = 0
    """The solve reached its final time."""
    MAX_STEPS = 1
    """The step limit was reached."""
    DT_MIN = 2
    """The step size fell below its minimum."""
    DIVERGED = 3
    """The state left its physical bounds (the run stopped there)."""
    NONFINITE = 4
    """A saved state is not finite."""
    SOLVER_ERROR = 5
    """Any other solver failure."""

    @property
    def label(self) -> str:
        """The name of the status in results, CSV and JSON ("ok", "max_steps", ...)."""
        return self.name.lower()

    @property
    def message(self) -> str:
        """What the status means, and what to change."""
        return _MESSAGES[self]


_MESSAGES = {
    Status.OK: "the solve reached its final time",
    Status.MAX_STEPS: "the maximum number of solver steps was reached (raise max_steps, or shorten t_final)",
    Status.DT_MIN: "the step size fell below its minimum (the problem is too stiff for Dopri5 here)",
    Status.DIVERGED: "the state left its physical bounds (|angle| > pi/2 or a non-finite value): the motion diverged",
    Status.NONFINITE: "the solution contains non-finite values",
    Status.SOLVER_ERROR: "the solver failed for another reason",
}

STATUS_NAMES = tuple(s.label for s in Status)
"""The labels of the status codes, by code: `STATUS_NAMES[code] == Status(code).label`."""

STATUS_MESSAGES = tuple(s.message for s in Status)
"""The messages of the status codes, by code (`Status(code).message`)."""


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

    def to_json_dict(self) -> dict:
        """Every field as plain JSON values: arrays as lists, NaN as None, complex as [re, im]."""
        return plain(self._asdict())


def _status_code(result, ys) -> Int[Array, ""]:
    code = diffrax_status(result)
    code = jnp.where(result == diffrax.RESULTS.event_occurred, Status.DIVERGED, code)
    code = jnp.where((code == Status.OK) & ~jnp.all(jnp.isfinite(ys)), Status.NONFINITE, code)
    return code.astype(jnp.int32)


def diffrax_status(result) -> Int[Array, ...]:
    """The `Status` code of a Diffrax result: ok, step limit, minimum step, or another failure."""
    R = diffrax.RESULTS
    code = jnp.where(result == R.successful, Status.OK, Status.SOLVER_ERROR)
    code = jnp.where(result == R.max_steps_reached, Status.MAX_STEPS, code)
    return jnp.where(result == R.dt_min_reached, Status.DT_MIN, code)


@model_keyword
def solve(
    params: Parameters,
    V,
    runway: Runway,
    y0: Float[Array, " state"],
    ts: Float[Array, " n_save"],
    *,
    model: GearModel | None = None,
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
    model = default_model(model)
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



