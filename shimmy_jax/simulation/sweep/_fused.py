"""The fused lane solver: Diffrax's Dopri5 for a block of lanes as one `lax.while_loop`.

The sweep's hot path. A block is the state of `lanes` independent runs stored as one
(n_states, lanes) array; one loop iteration takes one Dopri5 step in every lane, each lane
with its own time, step size and accept/reject decision, so no lane waits for another's
step size. Everything a sweep needs from a lane is accumulated inside the loop: the
amplitude measures are updated from the dense output at the sample times of the final
window that the step covers, so no trajectory is stored.

It is the same solve as `diffrax.diffeqsolve(ODETerm(field), Dopri5(), dt0=None,
stepsize_controller=PIDController(rtol, atol), saveat=SaveAt(ts=window grid))` with a
terminating event on `model.out_of_bounds`:

* the Butcher tableau, error weights and dense-output coefficients are read from
  `diffrax.Dopri5` (`tableau`, `interpolation_cls.c_mid`), never retyped;
* the step-size rule is `diffrax.PIDController`'s, with the coefficients of its defaults
  (read from an instance): scaled error norm RMS(err / (atol + rtol max(|y0|, |y1|))),
  accept below 1, factor clip(safety err^(-icoeff/order), ...), the first step `DT0` that
  `diffeqsolve(..., dt0=None)` tries, and the clipping of the last step to t1 of
  `diffrax._integrate._clip_to_end`;
* lanes that finish, reach the step limit or leave their bounds are frozen (masked) with
  the status codes of `STATUS_NAMES`.

Diffrax stays the reference: the tests solve the same lanes with `diffeqsolve` and compare
step counts and amplitudes (docs/sweeps.md). The loop runs in segments of at most
`max_iters` iterations (`segment`), so that a caller can stop, report progress or hand a
device the next block between segments; the carry is exact, so segmenting never changes a
result.
"""

from __future__ import annotations

from typing import NamedTuple

import diffrax
import jax
import jax.numpy as jnp
import numpy as np

from .._metrics import parabolic_peak
from .._solve import Status

__all__ = ["Carry", "init", "segment", "pending", "busy", "finish", "t1_floor", "TABLEAU", "STATUS_RUNNING"]

# ----- Diffrax's Dopri5 and its default controller ------------------------------------------------
TABLEAU = diffrax.Dopri5.tableau
_A = tuple(tuple(float(x) for x in row) for row in TABLEAU.a_lower)
_B_SOL = tuple(float(x) for x in TABLEAU.b_sol)
_B_ERR = tuple(float(x) for x in TABLEAU.b_error)
_C = tuple(float(x) for x in TABLEAU.c)
_C_MID = tuple(float(x) for x in diffrax.Dopri5.interpolation_cls.c_mid)
_ERROR_ORDER = diffrax.Dopri5().error_order(diffrax.ODETerm(lambda t, y, args: y))
_PID = diffrax.PIDController(rtol=1e-6, atol=1e-9)
_SAFETY, _FACTORMIN, _FACTORMAX = float(_PID.safety), float(_PID.factormin), float(_PID.factormax)
if not (_PID.pcoeff == 0 and _PID.dcoeff == 0 and _PID.dtmin is None and _PID.dtmax is None):
    raise ImportError("shimmy_jax's fused solver implements diffrax.PIDController's default integral control; "
                      "this diffrax version has other defaults")
_EXPONENT = float(_PID.icoeff) / _ERROR_ORDER
_N_STAGES = len(_B_SOL)
if not (_N_STAGES == 7 and _B_SOL[-1] == 0.0 and _A[-1] == _B_SOL[:-1] and _C[-1] == 1.0):
    raise ImportError("shimmy_jax's fused solver needs Dopri5's first-same-as-last tableau")

STATUS_RUNNING = -1
DT0 = 0.01
"""The first step `diffrax.diffeqsolve` tries with `dt0=None` and a `PIDController`, s: it hands the
controller its term wrapped (`WrapTerm`), for which `_select_initial_step` returns this fallback
instead of its ODE estimate. The tests check that fused lanes take Diffrax's steps one for one."""


class Carry(NamedTuple):
    """The loop state of one block of lanes (every array has `lanes` as its last axis)."""

    tprev: jax.Array  # start of the next step, s
    tnext: jax.Array  # its end, s
    y: jax.Array  # (n_states, lanes)
    f: jax.Array  # the vector field at (tprev, y): first same as last
    seg_t0: jax.Array  # the last accepted step's interval, s (seg_t1 = -inf before the first one)
    seg_t1: jax.Array
    coeffs: jax.Array  # (5, lanes): the angle's quartic dense output over that step, highest power first
    sample: jax.Array  # index of the next window sample to take (int32)
    prev: jax.Array  # the last sample taken (angle - equilibrium)
    best_a: jax.Array  # the samples before, at and after the largest |sample| so far
    best_b: jax.Array
    best_c: jax.Array
    best_k: jax.Array  # its index (int32)
    need_c: jax.Array  # the sample after the largest one is still to come (bool)
    sum_sq: jax.Array  # trapezoidal sum of squared samples
    steps: jax.Array  # steps taken, accepted and rejected (int32)
    rejected: jax.Array  # rejected steps (int32)
    status: jax.Array  # STATUS_RUNNING, or the final status code (int32)


def _rms(x):
    return jnp.sqrt(jnp.mean(x * x, axis=0))


def init(field, out_of_bounds, y0, t1) -> Carry:
    """The carry before the first step: Diffrax's first step `DT0` and the first-same-as-last stage.

    Args:
        field: (t (lanes,), y (n, lanes)) -> dy/dt (n, lanes), the lanes' vector field.
        out_of_bounds: y (n, lanes) -> bool (lanes,).
        y0: initial states, (n_states, lanes).
        t1: final time, s (scalar).
    """
    lanes = y0.shape[1]
    t0 = jnp.zeros(lanes, y0.dtype)
    f0 = field(t0, y0)
    zeros, izeros = jnp.zeros(lanes, y0.dtype), jnp.zeros(lanes, jnp.int32)
    status = jnp.where(out_of_bounds(y0), Status.DIVERGED, STATUS_RUNNING).astype(jnp.int32)
    return Carry(tprev=t0, tnext=jnp.minimum(t0 + DT0, t1), y=y0, f=f0, seg_t0=zeros,
                 seg_t1=jnp.full(lanes, -jnp.inf, y0.dtype), coeffs=jnp.zeros((5, lanes), y0.dtype), sample=izeros,
                 prev=zeros,
                 best_a=zeros, best_b=zeros, best_c=zeros, best_k=izeros, need_c=jnp.zeros(lanes, bool),
                 sum_sq=zeros, steps=izeros, rejected=izeros, status=status)


def pending(c: Carry, ts, n):
    """Lanes whose last accepted step covers their next window sample (lanes still of use).

    `ts` holds the `n` sample times, padded at its end with anything (`n` may be traced).
    """
    useful = (c.status == STATUS_RUNNING) | (c.status == Status.OK)
    return useful & (c.sample < n) & (ts[jnp.minimum(c.sample, n - 1)] <= c.seg_t1)


def busy(c: Carry, ts, n):
    """Lanes that still step or still have window samples to take: the loop runs while any is."""
    return (c.status == STATUS_RUNNING) | pending(c, ts, n)


def _take_sample(c: Carry, ts, n, eq) -> Carry:
    """Takes the next window sample from the last accepted step's dense output, where it covers it.

    One sample per lane and loop iteration: a lane whose step covers several samples takes the
    others in the next iterations before it steps on, so the loop body has no inner loop.
    """
    take = pending(c, ts, n)
    k = jnp.minimum(c.sample, n - 1)
    width = c.seg_t1 - c.seg_t0
    u = jnp.where(width > 0, (ts[k] - c.seg_t0) / jnp.where(width > 0, width, 1.0), 0.0)
    x = c.coeffs[0]
    for i in range(1, 5):  # Horner, as `jnp.polyval` in diffrax's interpolation
        x = x * u + c.coeffs[i]
    d = x - eq
    fill_c = take & c.need_c
    better = take & ((k == 0) | (jnp.abs(d) > jnp.abs(c.best_b)))
    weight = jnp.where((k == 0) | (k == n - 1), 0.5, 1.0)
    return c._replace(
        sample=c.sample + take.astype(jnp.int32),
        prev=jnp.where(take, d, c.prev),
        best_a=jnp.where(better, c.prev, c.best_a),
        best_b=jnp.where(better, d, c.best_b),
        best_c=jnp.where(fill_c, d, c.best_c),
        best_k=jnp.where(better, k, c.best_k),
        need_c=jnp.where(better, True, c.need_c & ~fill_c),
        sum_sq=c.sum_sq + jnp.where(take, weight * d * d, 0.0),
    )


def _stages(field, t0, tn, y0, f0):
    """One Dopri5 step of every lane from (t0, y0) to tn: the stages h k_i, the solution y1 and f(tn, y1)."""
    h = tn - t0
    ks = [h * f0]
    for i in range(1, _N_STAGES):
        yi = y0
        for a, kj in zip(_A[i - 1], ks):
            if a != 0.0:
                yi = yi + a * kj
        last = i == _N_STAGES - 1  # first same as last: the last stage sits at the new solution
        fi = field(tn if last else t0 + _C[i - 1] * h, yi)
        ks.append(h * fi)
    return ks, yi, fi


def _error_norm(y0, y1, ks, rtol, atol):
    """Each lane's scaled error RMS(err / (atol + rtol max(|y0|, |y1|))); +inf where it is NaN.

    Diffrax replaces a NaN error component by +inf and scales a NaN candidate by y0, so a trial
    step with a NaN anywhere is rejected and shrunk by `factormin`. A NaN in any stage reaches
    this lane's norm, so testing the norm (one value per lane) rejects the same steps as testing
    every component of the (n_states, lanes) arrays, at a fraction of the cost
    (docs/performance.md, the ablation of the loop body).
    """
    y_err = sum(b * k for b, k in zip(_B_ERR, ks) if b != 0.0)
    err = _rms(y_err / (atol + jnp.maximum(jnp.abs(y0), jnp.abs(y1)) * rtol))
    return jnp.where(jnp.isnan(err), jnp.inf, err)


def _next_step(err, t0, tn, t1, t1_floor):
    """PIDController's decision: keep the step or not, and the next step's interval (tprev, tnext)."""
    keep = err < 1
    inv = 1 / err
    factor = jnp.clip(_SAFETY * inv**_EXPONENT, jnp.where(keep, 1.0, _FACTORMIN),
                      jnp.where(keep, _FACTORMAX, _SAFETY))
    dt = (tn - t0) * factor
    next_t0 = jnp.where(keep, tn, t0)
    tprev = jnp.minimum(next_t0, t1)
    next_t1 = next_t0 + dt
    tnext = jnp.where(next_t1 > t1_floor, jnp.where(keep, t1, tprev + 0.5 * (t1 - tprev)), next_t1)
    return keep, tprev, tnext


def _dense_coeffs(ks, y0, y1, angle: int):
    """The angle's quartic dense output over the step (diffrax's FourthOrderPolynomialInterpolation)."""
    ka = [k[angle] for k in ks]
    ya0, ya1 = y0[angle], y1[angle]
    ymid = ya0 + sum(cm * k for cm, k in zip(_C_MID, ka) if cm != 0.0)
    fa0, fa1 = ka[0], ka[-1]
    return jnp.stack([2 * (fa1 - fa0) - 8 * (ya1 + ya0) + 16 * ymid,
                      5 * fa0 - 3 * fa1 + 18 * ya0 + 14 * ya1 - 32 * ymid,
                      fa1 - 4 * fa0 - 11 * ya0 - 5 * ya1 + 16 * ymid, fa0, ya0])


def _status(status, running, accepted, oob1, tprev, steps, t1, max_steps):
    """Each lane's status after the step: diverged, ok at t1, out of steps, or still running."""
    steps = steps + running.astype(jnp.int32)
    new = jnp.where(accepted & oob1, Status.DIVERGED, status)
    new = jnp.where((new == STATUS_RUNNING) & (tprev >= t1), Status.OK, new)
    new = jnp.where(running & (new == STATUS_RUNNING) & (steps >= max_steps), Status.MAX_STEPS, new)
    return jnp.where(running, new, status)


def _advance(c: Carry, running, keep, accepted, status, t0, tn, tprev, tnext, y1, f1, coeffs) -> Carry:
    """The carry after the step: lanes that stepped move on (accepted steps also move their state)."""
    return c._replace(
        tprev=jnp.where(running, tprev, c.tprev),
        tnext=jnp.where(running, tnext, c.tnext),
        y=jnp.where(accepted, y1, c.y),
        f=jnp.where(accepted, f1, c.f),
        seg_t0=jnp.where(accepted, t0, c.seg_t0),
        seg_t1=jnp.where(accepted, tn, c.seg_t1),
        coeffs=jnp.where(accepted, coeffs, c.coeffs),
        steps=c.steps + running.astype(jnp.int32),
        rejected=c.rejected + (running & ~keep).astype(jnp.int32),
        status=status,
    )


def segment(field, out_of_bounds, carry: Carry, t1, t1_floor, ts, n_samples, eq, angle: int, rtol, atol, max_steps,
            max_iters, window=None) -> Carry:
    """Runs at most `max_iters` loop iterations (one Dopri5 step in every running lane each).

    Args:
        field, out_of_bounds: as for `init`.
        carry: from `init` or a previous `segment`.
        t1: final time, s; t1_floor: t1 less 100 ULPs (diffrax's threshold for landing on t1).
        ts: the window's sample times, s, increasing, padded at the end to any length;
            n_samples: how many there are (traced: one compiled program serves every window).
        eq: the angle's equilibrium per lane.
        angle: row of the angle in the state.
        rtol, atol: tolerances; max_steps: step limit per lane (accepted and rejected).
        max_iters: iterations in this segment (a traced integer: changing it compiles nothing).
        window: None, or (t0, t1) -> (near, fits): for each lane's next step t0..t1, a cheaper field
            `near` that equals `field` for the lanes where `fits` (e.g. a rough runway's few cells that
            the step reaches, read once per step: `TabulatedRunway.window`, `_lanes.lane_window`).
            An iteration steps with `near` when every running lane fits, else with `field` for the
            whole block, so that each lane's results are the same either way.
    """

    def cond(state):
        c, it = state
        return (it < max_iters) & jnp.any(busy(c, ts, n_samples))

    def body_on(field_of):
        def body(state):
            c, it = state
            c = _take_sample(c, ts, n_samples, eq)
            # A lane steps on once its last step's samples are all taken.
            running = (c.status == STATUS_RUNNING) & ~pending(c, ts, n_samples)
            t0, tn, y0 = c.tprev, c.tnext, c.y
            ks, y1, f1 = _stages(field_of(c), t0, tn, y0, c.f)
            err = _error_norm(y0, y1, ks, rtol, atol)
            keep, tprev, tnext = _next_step(err, t0, tn, t1, t1_floor)
            accepted = running & keep
            coeffs = _dense_coeffs(ks, y0, y1, angle)

            status = _status(c.status, running, accepted, out_of_bounds(y1), tprev, c.steps, t1, max_steps)
            c = _advance(c, running, keep, accepted, status, t0, tn, tprev, tnext, y1, f1, coeffs)
            return c, it + 1

        return body

    state = (carry, jnp.zeros((), jnp.int32))
    if window is None:
        return jax.lax.while_loop(cond, body_on(lambda c: field), state)[0]

    def near_ok(state):  # every lane that may step this iteration stays in its window
        c = state[0]
        return jnp.all(window(c.tprev, c.tnext)[1] | (c.status != STATUS_RUNNING))

    # Runs of iterations on the windows' field while every lane fits, and on `field` while one does not:
    # two loops, each body the same program but for its field, so that each lane's bits are the same
    # as with `field` alone (a branch inside one body changes how XLA:CPU fuses, and contracts to fused
    # multiply-adds, the stages' arithmetic).
    near = body_on(lambda c: window(c.tprev, c.tnext)[0])
    far = body_on(lambda c: field)

    def phases(state):
        state = jax.lax.while_loop(lambda s: cond(s) & near_ok(s), near, state)
        return jax.lax.while_loop(lambda s: cond(s) & ~near_ok(s), far, state)

    return jax.lax.while_loop(cond, phases, state)[0]


def finish(c: Carry, n_samples) -> dict:
    """Per-lane results of a finished block: amplitudes (NaN where failed), status, t_end, step counts."""
    steady = parabolic_peak(c.best_a, c.best_b, c.best_c, c.best_k, n_samples)
    smooth = jnp.sqrt(2.0 * c.sum_sq / (n_samples - 1))
    status = c.status
    complete = c.sample >= n_samples
    ok = complete & jnp.isfinite(steady) & jnp.isfinite(smooth)
    status = jnp.where((status == Status.OK) & ~ok, Status.NONFINITE, status)
    failed = status != Status.OK
    return dict(amplitude=jnp.where(failed, jnp.nan, steady), smooth_amplitude=jnp.where(failed, jnp.nan, smooth),
                status=status.astype(jnp.int32), t_end=c.tprev, num_steps=c.steps, num_rejected=c.rejected)


def t1_floor(t1: float) -> float:
    """t1 less 100 ULPs: where diffrax lands a step on t1 instead of just short of it."""
    x = np.float64(t1)
    for _ in range(100):
        x = np.nextafter(x, -np.inf)
    return float(x)
