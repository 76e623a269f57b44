"""shimmy_jax's compiled-loop baseline for the standard sweep: a per-lane Dopri5 in numba.

The benchmark prints shimmy_jax's sweep time next to this plain compiled loop: one adaptive
Dopri5 solve per speed, written out by hand, compiled by numba and run in parallel over the
lanes (`numba.prange`). It solves the flat-runway reference model of the five-DOF gear
(the same equations as `shimmy_jax.NLG5` and `bench_sweep.numpy_rhs`) and does the very solve that
the sweep's "vmap" strategy does with `diffrax.Dopri5()` and the default
`diffrax.PIDController(rtol, atol)`, `dt0=None`:

* the Butcher tableau, the dense-output coefficients and the error order are read from diffrax
  at import time (nothing retyped);
* first step: `shimmy_jax.simulation.sweep._fused.DT0` (0.01 s), the step `diffeqsolve(..., dt0=None)` tries first;
* error norm: RMS over the 9 states of y_error / (atol + max(|y0|, |y1|) rtol); a step is accepted
  when it is below 1; the next step is (t1 - t0) * clip(0.9 err^(-1/error_order)) within
  [1, 10] after an accepted step and [0.2, 0.9] after a rejected one;
* the end of the run: a next step end past t_final - 100 ULPs becomes t_final after an accepted
  step, or tprev + (t_final - tprev) / 2 after a rejected one (diffrax's `_clip_to_end`);
* FSAL; the step limit counts accepted and rejected steps;
* psi on the final window's grid from Dopri5's dense output (diffrax's
  FourthOrderPolynomialInterpolation), sampled on each accepted step for the grid times up to its
  end, and reduced on the fly to `shimmy_jax.simulation._metrics.steady_amplitude` (no trajectory stored);
* a lane stops when it leaves its bounds (|psi| or |delta| > pi/2, or a non-finite state).

Run `python benchmarks/numba_dopri5.py` for the standard sweep (1000 speeds, all CPU cores) and its
agreement with `shimmy_jax.sweep(..., strategy="vmap")` on every 50th speed.
"""

from __future__ import annotations

import math
import os
import time

import diffrax
import numba
import numpy as np

from shimmy_jax.simulation.sweep import _fused

# ----- Dopri5 as diffrax defines it -----------------------------------------------------------------
_TABLEAU = diffrax.Dopri5.tableau
_N_STAGES = len(_TABLEAU.b_sol)  # 7
# a_lower as a square array: row i holds the weights of stage i + 1 on the stage increments 0..i.
A_LOWER = np.zeros((_N_STAGES - 1, _N_STAGES - 1))
for _i, _row in enumerate(_TABLEAU.a_lower):
    A_LOWER[_i, : len(_row)] = _row
B_ERROR = np.asarray(_TABLEAU.b_error, dtype=np.float64)
C_MID = np.asarray(diffrax.Dopri5.interpolation_cls.c_mid, dtype=np.float64)
# The order of the error estimate the PID controller uses (its exponent is 1 / ERROR_ORDER).
ERROR_ORDER = float(diffrax.Dopri5().error_order(diffrax.ODETerm(lambda t, y, args: y)))
DT0 = float(_fused.DT0)
# First same as last: the last stage is evaluated at t1 on the solution y1 (its weights are b_sol),
# so the solution needs no extra combination and its derivative starts the next step.
assert np.array_equal(_TABLEAU.b_sol[:-1], A_LOWER[-1]) and _TABLEAU.b_sol[-1] == 0 and _TABLEAU.c[-1] == 1

N_STATES = 9
PSI, DELTA = 0, 2  # state indices of the torsion angle psi and the bending angle delta
BOUND = math.pi / 2  # |psi| and |delta| limits (NLG5.bounds)

# The parameters the right-hand side reads, in the order of the tuple handed to the kernel.
PARAM_NAMES = ("I_p", "l_g", "R", "tau", "e", "K_t", "A", "sigma", "c1", "c2", "c3", "F_z", "F_z0", "C_psi",
               "K_psi", "I_z", "n", "C_delta", "K_delta", "I_x", "C_s", "C_t", "K_s", "M_u", "M_s", "a")

STATUS_OK, STATUS_MAX_STEPS, STATUS_OUT_OF_BOUNDS = 0, 1, 3

_jit = numba.njit(cache=False, error_model="numpy")  # IEEE division: 1 / 0 = inf, as in diffrax


# ----- the model: bench_sweep.numpy_rhs, with the lane's constant subexpressions hoisted ------------------
@_jit
def _lane_constants(p, V):
    """The subexpressions of the right-hand side that are constant along a lane, evaluated as it does."""
    (I_p, l_g, R, tau, e, K_t, A, sigma, c1, c2, c3, F_z, F_z0, C_psi,
     K_psi, I_z, n, C_delta, K_delta, I_x, C_s, C_t, K_s, M_u, M_s, a) = p
    gyro = I_p / l_g * V / R
    e_eff = e * math.cos(tau) + (R + e * math.sin(tau)) * math.tan(tau)
    return gyro, e_eff, math.cos(tau), A * tau, K_t * A * tau, R * tau + n, V / sigma


@_jit
def _rhs(y, p, V, k, out):
    """dy/dt of the flat-runway reference model into `out` (k: the lane's `_lane_constants`)."""
    (I_p, l_g, R, tau, e, K_t, A, sigma, c1, c2, c3, F_z, F_z0, C_psi,
     K_psi, I_z, n, C_delta, K_delta, I_x, C_s, C_t, K_s, M_u, M_s, a) = p
    gyro, e_eff, cos_tau, A_tau, KtA_tau, R_tau_n, V_sigma = k
    psi, w, d, dd, xt, vt, xs, vs, lam = y[0], y[1], y[2], y[3], y[4], y[5], y[6], y[7], y[8]
    theta = psi * cos_tau
    Fv = -K_t * (xt + A_tau * psi)  # flat runway: q = 0
    alpha = lam / sigma
    FR = (c1 + c2 * (F_z + Fv - F_z0)) * alpha + c3 * alpha**3
    out[0] = w
    out[1] = (-C_psi * w - K_psi * psi - gyro * vt + FR * R_tau_n + Fv * A * tau) / I_z
    out[2] = dd
    out[3] = (-C_delta * dd - K_delta * d - gyro * vt + F_z * e_eff * math.sin(theta)
              + l_g * FR * math.cos(theta) * cos_tau) / I_x
    out[4] = vt
    out[5] = (C_s * (vs - vt) - C_t * vt + K_s * (xs - xt) - K_t * xt + gyro * w - KtA_tau * psi) / M_u
    out[6] = vs
    out[7] = (-C_s * (vs - vt) - K_s * (xs - xt)) / M_s
    out[8] = -V_sigma * lam + V * psi - a * w


# ----- one lane ---------------------------------------------------------------------------------------------
@_jit
def _rms(x):
    s = 0.0
    for v in x:
        s += v * v
    return math.sqrt(s) / math.sqrt(x.size)


@_jit
def _out_of_bounds(y):
    for v in y:
        if not math.isfinite(v):
            return True
    return abs(y[PSI]) > BOUND or abs(y[DELTA]) > BOUND


@_jit
def _solve_lane(p, V, a_lower, b_error, c_mid, error_order, grid, t_final, t_clip_floor, psi0, rtol, atol,
                max_steps):
    """One adaptive Dopri5 solve from 0 to t_final; returns (amplitude, steps, rejected, status)."""
    k_lane = _lane_constants(p, V)
    n_stages = b_error.size
    y = np.zeros(N_STATES)
    y[PSI] = psi0
    f = np.empty(N_STATES)  # dy/dt at (tprev, y): the FSAL derivative
    _rhs(y, p, V, k_lane, f)
    ks = np.empty((n_stages, N_STATES))  # stage increments dt * f_i
    yi = np.empty(N_STATES)
    fi = np.empty(N_STATES)
    tprev = 0.0
    tnext = min(tprev + DT0, t_final)
    steps = rejected = 0
    status = STATUS_OK
    # The steady amplitude, accumulated over the grid samples as they come: the first largest |psi|
    # sample (index i_peak, value peak), its neighbours before and after, and the previous sample.
    n_grid = grid.size
    i_grid = 0
    i_peak = -1
    peak = before = after = previous = 0.0
    any_nan = False

    while tprev < t_final and steps < max_steps:
        dt = tnext - tprev
        for j in range(N_STATES):
            ks[0, j] = f[j] * dt
        for s in range(1, n_stages):  # stage s at y + sum_{r < s} a_{s r} k_r; the last one is y1
            for j in range(N_STATES):
                inc = 0.0
                for r in range(s):
                    inc += a_lower[s - 1, r] * ks[r, j]
                yi[j] = y[j] + inc
            _rhs(yi, p, V, k_lane, fi)
            for j in range(N_STATES):
                ks[s, j] = fi[j] * dt
        # yi is y1 and fi its derivative. Scaled error: y1 replaced by y where it is NaN, a NaN
        # error counted as infinite (a rejected step, shrunk by the smallest factor).
        y1_nan = False
        for j in range(N_STATES):
            y1_nan = y1_nan or math.isnan(yi[j])
        sq = 0.0
        for j in range(N_STATES):
            e = 0.0
            for r in range(n_stages):
                e += b_error[r] * ks[r, j]
            if math.isnan(e):
                e = math.inf
            y1j = y[j] if y1_nan else yi[j]
            e = e / (atol + max(abs(y[j]), abs(y1j)) * rtol)
            sq += e * e
        err = math.sqrt(sq) / math.sqrt(N_STATES)
        keep = err < 1
        factor = 0.9 * (1 / err) ** (1 / error_order)
        factor = min(max(factor, 1.0 if keep else 0.2), 10.0 if keep else 0.9)
        steps += 1
        if keep:
            # Dense output of psi over [tprev, tnext] at the grid times up to the step's end.
            y0p, y1p, f0p, f1p = y[PSI], yi[PSI], ks[0, PSI], ks[n_stages - 1, PSI]
            ymid = 0.0
            for r in range(n_stages):
                ymid += c_mid[r] * ks[r, PSI]
            ymid = y0p + ymid
            ca = 2 * (f1p - f0p) - 8 * (y1p + y0p) + 16 * ymid
            cb = 5 * f0p - 3 * f1p + 18 * y0p + 14 * y1p - 32 * ymid
            cc = f1p - 4 * f0p - 11 * y0p - 5 * y1p + 16 * ymid
            while i_grid < n_grid and grid[i_grid] <= tnext:
                x = (grid[i_grid] - tprev) / dt if dt != 0 else 0.0
                v = (((ca * x + cb) * x + cc) * x + f0p) * x + y0p  # minus the equilibrium, 0
                any_nan = any_nan or math.isnan(v)
                if i_peak < 0 or abs(v) > abs(peak):
                    i_peak, peak, before = i_grid, v, previous
                elif i_grid == i_peak + 1:
                    after = v
                previous = v
                i_grid += 1
            y[:] = yi
            f[:] = fi
            next_t0 = tnext
        else:
            rejected += 1
            next_t0 = tprev
        next_t1 = next_t0 + dt * factor
        tprev = min(next_t0, t_final)
        if next_t1 > t_clip_floor:
            next_t1 = t_final if keep else tprev + 0.5 * (t_final - tprev)
        tnext = next_t1
        if keep and _out_of_bounds(y):
            status = STATUS_OUT_OF_BOUNDS
            break
    if status == STATUS_OK and tprev < t_final:
        status = STATUS_MAX_STEPS

    # steady_amplitude: the largest |psi| refined by the parabola's vertex through the largest sample
    # and its neighbours, where it is an interior peak (the parabola opening away from zero).
    if i_grid < n_grid or any_nan:
        amplitude = math.nan  # a sample missing (the lane stopped early) or not finite
    else:
        amplitude = abs(peak)
        if 0 < i_peak < n_grid - 1:
            curv = before - 2.0 * peak + after
            if peak * curv < 0:
                offset = min(max(0.5 * (before - after) / curv, -1.0), 1.0)
                amplitude = max(abs(peak - 0.25 * (before - after) * offset), amplitude)
    return amplitude, steps, rejected, status


@numba.njit(parallel=True, cache=False, error_model="numpy")
def _sweep_kernel(p, speeds, a_lower, b_error, c_mid, error_order, grid, t_final, t_clip_floor, psi0, rtol,
                  atol, max_steps, amplitude, num_steps, num_rejected, status):
    for lane in numba.prange(speeds.size):
        amplitude[lane], num_steps[lane], num_rejected[lane], status[lane] = _solve_lane(
            p, speeds[lane], a_lower, b_error, c_mid, error_order, grid, t_final, t_clip_floor, psi0, rtol,
            atol, max_steps)


# ----- public entry point -------------------------------------------------------------------------------------
def _run(p, speeds, grid, t_final, t_clip_floor, psi0, rtol, atol, max_steps):
    n = speeds.size
    out = dict(amplitude=np.empty(n), num_steps=np.empty(n, np.int64), num_rejected=np.empty(n, np.int64),
               status=np.empty(n, np.int64))
    # Lanes take different numbers of steps (the shimmy band's the most): hand them out one at a
    # time instead of in one static block per thread.
    with numba.parallel_chunksize(1):
        _sweep_kernel(p, speeds, A_LOWER, B_ERROR, C_MID, ERROR_ORDER, grid, t_final, t_clip_floor, psi0, rtol,
                      atol, max_steps, out["amplitude"], out["num_steps"], out["num_rejected"], out["status"])
    return out


def numba_sweep(params: dict, speeds: np.ndarray, t_final=3.0, window=1.0, dt_sample=5e-4, psi0=1e-3, rtol=1e-6,
                atol=1e-9, max_steps=None) -> dict:
    """The flat-runway sweep of the reference model over `speeds`, one numba Dopri5 solve per speed.

    Args:
        params: NLG5 parameters by name (`NLG5Params.to_dict()`).
        speeds: forward speeds, m/s, 1-D.
        t_final, window, dt_sample, psi0, rtol, atol, max_steps: as in `shimmy_jax.sweep` (max_steps
            counts accepted and rejected steps; default that of `shimmy_jax.sweep`).

    Returns:
        dict with "amplitude" (rad, NaN where the lane failed), "num_steps", "num_rejected",
        "status" (0 ok, 1 step limit, 3 out of bounds), each of shape (n,), and "run_s" (wall time of
        the sweep) and "compile_s" (wall time of a first call on 2 speeds, which compiles the kernel).
    """
    p = tuple(float(params[name]) for name in PARAM_NAMES)
    speeds = np.ascontiguousarray(speeds, dtype=np.float64)
    t_final = float(t_final)
    if max_steps is None:
        max_steps = int(max(4096, math.ceil(25_000 * t_final * max(1.0, (1e-6 / float(rtol)) ** 0.2))))
    grid = np.linspace(t_final - window, t_final, int(np.ceil(window / dt_sample - 1e-9)) + 1)
    t_clip_floor = t_final
    for _ in range(100):  # t_final - 100 ULPs
        t_clip_floor = float(np.nextafter(t_clip_floor, -np.inf))
    args = (grid, t_final, t_clip_floor, float(psi0), float(rtol), float(atol), int(max_steps))

    t0 = time.perf_counter()
    _run(p, speeds[:2], *args)
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    out = _run(p, speeds, *args)
    out["run_s"] = time.perf_counter() - t0
    out["compile_s"] = compile_s
    return out


def main():
    import _standard as bs

    import shimmy_jax as sj

    numba.set_num_threads(os.cpu_count() or 1)
    speeds = np.linspace(bs.V_MIN, bs.V_MAX, bs.N_SPEEDS)
    params = bs.standard_params()
    res = numba_sweep(params.to_dict(), speeds, t_final=bs.T_FINAL, psi0=bs.PSI0, rtol=bs.RTOL, atol=bs.ATOL)
    steps = res["num_steps"]
    print(f"numba Dopri5, {numba.get_num_threads()} threads: compile {res['compile_s']:.2f} s | run "
          f"{res['run_s']:.3f} s | lanes {speeds.size} | steps/lane mean {steps.mean():.0f} max {steps.max()} | "
          f"{res['run_s'] / steps.sum() * 1e9:.1f} ns/lane-step | status counts {np.bincount(res['status'])}")

    sample = np.arange(0, bs.N_SPEEDS, 50)
    ref = sj.sweep(params, speeds[sample], t_final=bs.T_FINAL, rtol=bs.RTOL, atol=bs.ATOL, psi0=bs.PSI0,
                   strategy="vmap", progress=False)
    amp, ref_amp = res["amplitude"][sample], ref.amplitude_rad[:, 0]
    band = ref_amp > 1e-2
    rel = np.abs(amp - ref_amp) / ref_amp
    print(f"\nagainst shimmy_jax vmap on {sample.size} speeds (compile {ref.compile_s:.2f} s, run {ref.run_s:.2f} s): "
          f"max relative amplitude difference in the shimmy band ({band.sum()} speeds, amplitude > 0.01 rad) "
          f"{rel[band].max():.2e}, over all speeds {rel.max():.2e}")
    print(f"{'V m/s':>7} {'steps numba':>11} {'steps vmap':>10} {'rej numba':>9} {'rej vmap':>8} "
          f"{'amplitude numba':>16} {'amplitude vmap':>16} {'rel diff':>9}")
    for i, s in enumerate(sample):
        print(f"{speeds[s]:7.3f} {res['num_steps'][s]:11d} {int(ref.num_steps[i, 0]):10d} "
              f"{res['num_rejected'][s]:9d} {int(ref.num_rejected[i, 0]):8d} {amp[i]:16.10e} {ref_amp[i]:16.10e} "
              f"{rel[i]:9.2e}")


if __name__ == "__main__":
    main()
