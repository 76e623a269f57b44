"""The segmented solve behind `simulate`: a long run in resumable pieces.

`simulate` integrates in segments of at most `SEGMENT_STEPS` solver steps, each
continuing the previous one exactly (solver, controller and proposed step carried
over), so that a long run returns to Python often enough to be interrupted
(SIGINT, SIGTERM) while giving the same result as one solve.
"""

from __future__ import annotations

import diffrax
import equinox as eqx
import jax.numpy as jnp
import numpy as np

from .. import _interrupts
from .._jit import checks_without_callbacks, compiled_for
from ._solve import SolveOutput, _status_code

SAVE_BUCKET = 1024
"""The segment program's save times are padded to a power of two of at least this many, so that runs
with save grids of similar size share one compiled program (padding times equal the final time).
Above 2^16 points the padding is to a multiple of 2^12 (at most 6 % more memory than the grid)."""


def _save_width(n: int) -> int:
    if n > 1 << 16:
        return -(-n // 4096) * 4096
    return max(SAVE_BUCKET, 1 << (n - 1).bit_length())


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
    with checks_without_callbacks():  # `ts` is the padded grid of `_solve_segmented`: valid by construction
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
    width = _save_width(n)
    t1 = float(grid[-1])
    ys = np.full((n, model.n_states), np.nan)
    y = jnp.asarray(y_init, jnp.float64)
    carry, done_saves, t_end = None, 0, float(grid[0])
    steps = accepted = rejected = 0
    status, compile_s = 0, 0.0
    kw = dict(rtol=jnp.asarray(rtol), atol=jnp.asarray(atol))
    while True:
        seg = int(min(segment_steps, max_steps - steps))
        # The grid points not yet saved, padded with t1 to `width` so the shape (and the executable) is the
        # same for every segment and for every grid of up to `width` points.
        ts = np.concatenate([grid[done_saves:], np.full(width - n + done_saves, t1)])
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
