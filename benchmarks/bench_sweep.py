"""Benchmark of the standard sweep: shimmy_jax's three strategies against SciPy and a numba loop.

Run as `python benchmarks/bench_sweep.py` (no arguments); it prints everything, side by side, in
one run on this machine (JAX gets one CPU device per core):

* the standard sweep: the standard shimmying case (Table 1 and the spec's defaults except
  K_psi = 20000 N m/rad, C_psi = 15 N m s/rad, M_s = 750 kg, F_z = M_s g), flat runway,
  1000 speeds evenly from 1 to 80 m/s, t_final 3 s, rtol 1e-6, atol 1e-9, psi0 = 0.001 rad:
  the fused strategy (the default) on every core and on one device, with its bits checked
  against a run in other chunks and on one device; lock-step and vmap on one device;
* the compiled baseline: the same sweep as one Dopri5 solve per speed written in numba
  (`numba_dopri5.py`, `prange` over the speeds on every core, the same tolerances, tableau,
  step-size rule and amplitude window);
* scipy.integrate.solve_ivp (RK45, the same tolerances, a plain NumPy right-hand side written
  below) on a sample of the same speeds, extrapolated per trajectory to the whole sweep;
* the agreement of the amplitude with an rtol 1e-10 reference inside the unstable band;
* a rough-runway sweep (64 speeds x 4 realisations): the fused cost per lane-step against the
  flat sweep's, and the other strategies.
"""

from __future__ import annotations

import dataclasses
import datetime
import math
import os
import platform
import time

import numpy as np
from _standard import ATOL, N_SPEEDS, PSI0, RTOL, T_FINAL, V_MAX, V_MIN, standard_params

SCIPY_SPEEDS = (1.0, 20.0, 40.0, 60.0, 80.0)

def run_sweep(strategy, speeds=None, runway=None, realisations=1, **kw):
    import shimmy_jax as sj

    speeds = np.linspace(V_MIN, V_MAX, N_SPEEDS) if speeds is None else speeds
    cpu0 = time.process_time()
    res = sj.sweep(standard_params(), speeds, runway, realisations, t_final=T_FINAL, rtol=kw.pop("rtol", RTOL),
                   atol=kw.pop("atol", ATOL), psi0=PSI0, strategy=strategy, progress=False, **kw)
    CPU_S[id(res)] = time.process_time() - cpu0 - res.compile_s  # approximate: compile is mostly one thread
    return res


CPU_S: dict = {}


def describe(label, res):
    lanes = res.amplitude_rad.size
    steps = res.num_steps.ravel()
    # Lane-steps computed: for lock-step every lane takes its block's shared steps (reported per
    # lane), for vmap the steps each lane itself needed; the padding of a last block is left out.
    computed = float(np.sum(steps))
    fails = len(res.failures())
    return (f"{label:<34} compile {res.compile_s:6.2f} s | run {res.run_s:7.3f} s | lanes {lanes} | "
            f"steps/lane mean {np.mean(steps):7.0f} max {np.max(steps):6d} | "
            f"{computed / res.run_s:11.4g} lane-steps/s | {res.run_s / computed * 1e9:7.1f} ns/lane-step | "
            f"process CPU {CPU_S.get(id(res), float('nan')):6.2f} s"
            f"{f' | {fails} FAILED' if fails else ''}")


# ----- SciPy: an independent NumPy right-hand side of the reference model --------------------------
def numpy_rhs(t, y, p, V):
    psi, w, d, dd, xt, vt, xs, vs, lam = y
    gyro = p["I_p"] / p["l_g"] * V / p["R"]
    tau = p["tau"]
    e_eff = p["e"] * math.cos(tau) + (p["R"] + p["e"] * math.sin(tau)) * math.tan(tau)
    theta = psi * math.cos(tau)
    Fv = -p["K_t"] * (xt + p["A"] * tau * psi)  # flat runway: q = 0
    alpha = lam / p["sigma"]
    FR = (p["c1"] + p["c2"] * (p["F_z"] + Fv - p["F_z0"])) * alpha + p["c3"] * alpha**3
    ddpsi = (-p["C_psi"] * w - p["K_psi"] * psi - gyro * vt + FR * (p["R"] * tau + p["n"])
             + Fv * p["A"] * tau) / p["I_z"]
    dddelta = (-p["C_delta"] * dd - p["K_delta"] * d - gyro * vt + p["F_z"] * e_eff * math.sin(theta)
               + p["l_g"] * FR * math.cos(theta) * math.cos(tau)) / p["I_x"]
    ddxt = (p["C_s"] * (vs - vt) - p["C_t"] * vt + p["K_s"] * (xs - xt) - p["K_t"] * xt + gyro * w
            - p["K_t"] * p["A"] * tau * psi) / p["M_u"]
    ddxs = (-p["C_s"] * (vs - vt) - p["K_s"] * (xs - xt)) / p["M_s"]
    dlam = -(V / p["sigma"]) * lam + V * psi - p["a"] * w
    return np.array([w, ddpsi, dd, dddelta, vt, ddxt, vs, ddxs, dlam])


def scipy_per_trajectory():
    from scipy.integrate import solve_ivp

    p = standard_params().to_dict()
    y0 = np.zeros(9)
    y0[0] = PSI0
    times, steps = [], []
    for V in SCIPY_SPEEDS:
        t0 = time.perf_counter()
        sol = solve_ivp(numpy_rhs, (0.0, T_FINAL), y0, method="RK45", rtol=RTOL, atol=ATOL, args=(p, V))
        times.append(time.perf_counter() - t0)
        assert sol.success, sol.message
        steps.append(sol.t.size - 1)
    return float(np.mean(times)), times, steps


def lane_step_ns(res):
    """Wall time per lane-step computed, ns (every lane's own steps)."""
    return res.run_s / float(np.sum(res.num_steps)) * 1e9


def main():
    import jax

    jax.config.update("jax_num_cpu_devices", os.cpu_count() or 1)
    import shimmy_jax as sj

    print(f"shimmy_jax {sj.__version__} sweep benchmark, {datetime.datetime.now(datetime.UTC):%Y-%m-%d %H:%M} UTC")
    print(f"machine: {platform.machine()}, {os.cpu_count()} CPU cores, Python {platform.python_version()}, "
          f"jax {jax.__version__}, devices {jax.devices()}")
    print(f"load average at start: {open('/proc/loadavg').read().split()[:3]}")
    print(f"standard sweep: {N_SPEEDS} speeds {V_MIN:g}..{V_MAX:g} m/s, t_final {T_FINAL:g} s, rtol {RTOL:g}, "
          f"atol {ATOL:g}, psi0 {PSI0:g} rad, flat runway, K_psi 20000, C_psi 15, M_s 750, F_z = M_s g\n")
    one = jax.devices()[:1]
    n_dev = len(jax.devices())

    results = {}
    results["fused"] = run_sweep("fused")
    print(describe(f"shimmy_jax fused, {n_dev} devices", results["fused"]), flush=True)
    again = run_sweep("fused")  # warm: the compiled program is reused
    print(describe(f"shimmy_jax fused, {n_dev} devices, again", again), flush=True)
    if again.run_s < results["fused"].run_s:
        results["fused"] = dataclasses.replace(again, compile_s=results["fused"].compile_s)
    fused_one = run_sweep("fused", devices=one)
    chunked = run_sweep("fused", devices=one, chunk_size=1000)
    fields = ("amplitude_rad", "smooth_amplitude_rad", "status", "num_steps", "num_rejected", "t_end_s")
    same_dev = all(np.array_equal(getattr(fused_one, f), getattr(results["fused"], f), equal_nan=True) for f in fields)
    same_chunk = all(np.array_equal(getattr(chunked, f), getattr(fused_one, f), equal_nan=True) for f in fields)
    print(describe("shimmy_jax fused, 1 device", fused_one)
          + f" | bit-identical to {n_dev} devices: {same_dev}", flush=True)
    print(describe(f"shimmy_jax fused, 1 device, chunks of {chunked.settings['chunk_size']}", chunked)
          + f" | bit-identical to chunks of {fused_one.settings['chunk_size']}: {same_chunk}", flush=True)
    for strategy in ("lockstep", "vmap"):
        results[strategy] = run_sweep(strategy, devices=one)
        print(describe(f"shimmy_jax {strategy}, 1 device", results[strategy]), flush=True)

    numba_res = None
    try:
        import numba
        import numba_dopri5

        numba.set_num_threads(os.cpu_count() or 1)
        numba_res = numba_dopri5.numba_sweep(standard_params().to_dict(), np.linspace(V_MIN, V_MAX, N_SPEEDS),
                                             t_final=T_FINAL, psi0=PSI0, rtol=RTOL, atol=ATOL)
        amp = numba_res["amplitude"]
        ref = results["fused"].amplitude_rad[:, 0]
        band = ref > 1e-2
        label = f"numba Dopri5, {numba.get_num_threads()} threads"
        print(f"{label:<34} compile {numba_res['compile_s']:6.2f} s | run {numba_res['run_s']:7.3f} s | "
              f"steps/lane mean {np.mean(numba_res['num_steps']):7.0f} max {np.max(numba_res['num_steps']):6d} | "
              f"amplitude vs fused, max relative in the band "
              f"{np.max(np.abs(amp[band] - ref[band]) / ref[band]):.1e}", flush=True)
    except ImportError as exc:
        print(f"numba baseline skipped: {exc} (pip install numba)")

    per_traj, times, steps = scipy_per_trajectory()
    scipy_total = per_traj * N_SPEEDS
    print(f"{'scipy solve_ivp RK45 (NumPy rhs)':<34} {per_traj:.3f} s per trajectory (speeds {SCIPY_SPEEDS} m/s: "
          f"{', '.join(f'{t:.2f}' for t in times)} s; {int(np.mean(steps))} steps mean) -> "
          f"{scipy_total:.1f} s for {N_SPEEDS} trajectories\n")

    fused = results["fused"]
    print(f"target fused standard sweep <= 1.5 s: run {fused.run_s:.3f} s on {n_dev} devices")
    if numba_res is not None:
        print(f"target fused <= 0.35 x numba: {fused.run_s / numba_res['run_s']:.3f} x "
              f"({fused.run_s:.3f} s against {numba_res['run_s']:.3f} s)")
    for name, res in results.items():
        print(f"speed-up {name:<9} {scipy_total / res.run_s:8.1f} x SciPy per trajectory (target >= 600 for fused), "
              f"run {res.run_s:.3f} s, compile {res.compile_s:.2f} s (target < 5 s)")

    # Accuracy inside the unstable band, against an rtol 1e-10 reference on every 20th speed.
    speeds = np.linspace(V_MIN, V_MAX, N_SPEEDS)
    sample = np.arange(0, N_SPEEDS, 20)
    ref = run_sweep("vmap", speeds=speeds[sample], rtol=1e-10, atol=1e-13, devices=one)
    ref_amp = ref.amplitude_rad[:, 0]
    band = ref_amp > 1e-2  # inside the shimmy band: a limit cycle of at least 0.01 rad
    lo, hi = speeds[sample][band].min(), speeds[sample][band].max()
    print(f"\nreference rtol 1e-10 on {sample.size} speeds: compile {ref.compile_s:.2f} s, run {ref.run_s:.2f} s; "
          f"unstable band (amplitude > 0.01 rad) {lo:.2f}..{hi:.2f} m/s")
    for name, res in results.items():
        amp = res.amplitude_rad[sample, 0]
        rel = np.abs(amp[band] - ref_amp[band]) / ref_amp[band]
        print(f"agreement {name:<9} max relative amplitude error in the band {rel.max():.2e} (target 1e-4), "
              f"median {np.median(rel):.2e}")

    # Rough runway: the fused lane-step against the flat one, and the other strategies.
    print()
    rough = sj.RoughRunway()
    rough_speeds = np.linspace(V_MIN, V_MAX, 64)
    from shimmy_jax.simulation.sweep import _lanes

    # The fused rough lanes (windows of cells per step, the default), the same lanes reading the table at
    # every stage (as before the windows) and the same lanes on a flat runway: compiled, then 3 runs each
    # in turns, best of 3 (this machine's drift spreads over all three).
    windows = _lanes.WINDOW_CELLS
    cases = {"rough 64 x 4, fused, 1 device": windows, "rough, the table at every stage": 0, "flat": None}
    best = {}
    for turn in range(4):
        for label, cells in cases.items():
            _lanes.WINDOW_CELLS = windows if cells is None else cells
            res = run_sweep("fused", speeds=np.repeat(rough_speeds, 4), devices=one) if cells is None else \
                run_sweep("fused", speeds=rough_speeds, runway=rough, realisations=4, devices=one)
            if turn == 0 and label.startswith("rough 64"):
                print(describe(label, res), flush=True)  # with its compilation
            elif turn > 0 and (label not in best or res.run_s < best[label].run_s):
                best[label] = res
    _lanes.WINDOW_CELLS = windows
    same = all(np.array_equal(getattr(best["rough 64 x 4, fused, 1 device"], f),
                              getattr(best["rough, the table at every stage"], f), equal_nan=True)
               for f in ("amplitude_rad", "smooth_amplitude_rad", "num_steps", "status"))
    print(describe("rough 64 x 4, fused, 1 device, best of 3", best["rough 64 x 4, fused, 1 device"]))
    print(describe("rough, the table at every stage, best of 3", best["rough, the table at every stage"])
          + f" | bit-identical to the windows: {same}")
    print(describe("flat, the same 256 lanes, fused, best of 3", best["flat"]), flush=True)
    flat_ns = lane_step_ns(best["flat"])
    for label in ("rough 64 x 4, fused, 1 device", "rough, the table at every stage"):
        ns = lane_step_ns(best[label])
        print(f"target rough lane-step <= 1.5 x flat: {label}: {ns / flat_ns:.2f} x ({ns:.1f} against "
              f"{flat_ns:.1f} ns per lane-step)", flush=True)
    for strategy in ("lockstep", "vmap"):
        res = run_sweep(strategy, speeds=rough_speeds, runway=rough, realisations=4, devices=one)
        print(describe(f"rough 64 x 4, {strategy}, 1 device", res), flush=True)
    print(f"\nload average at end: {open('/proc/loadavg').read().split()[:3]}")


if __name__ == "__main__":
    main()
