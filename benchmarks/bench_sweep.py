"""Benchmark of the standard sweep: shimmy_jax (both batching strategies) against SciPy.

Run as `python benchmarks/bench_sweep.py` (no arguments); it prints everything, side by side:

* the standard sweep: the standard shimmying case (Table 1 and the spec's defaults except
  K_psi = 20000 N m/rad, C_psi = 15 N m s/rad, M_s = 750 kg, F_z = M_s g), flat runway,
  1000 speeds evenly from 1 to 80 m/s, t_final 3 s, rtol 1e-6, atol 1e-9, psi0 = 0.001 rad,
  with the lock-step and the vmap strategy on one device, lock-step in one block of all 1000
  lanes, lock-step in chunks of four blocks (checked bit for bit against the default chunks),
  and lock-step on one host device per CPU core (a subprocess with
  XLA_FLAGS=--xla_force_host_platform_device_count);
* scipy.integrate.solve_ivp (RK45, the same tolerances, a plain NumPy right-hand side written
  below) on a sample of the same speeds, extrapolated per trajectory to the whole sweep;
* the agreement of the amplitude with an rtol 1e-10 reference inside the unstable band;
* a rough-runway sweep (64 speeds x 4 realisations) with both strategies.
"""

from __future__ import annotations

import datetime
import json
import math
import os
import platform
import subprocess
import sys
import time

import numpy as np

N_SPEEDS, V_MIN, V_MAX = 1000, 1.0, 80.0
T_FINAL, RTOL, ATOL, PSI0 = 3.0, 1e-6, 1e-9, 1e-3
SCIPY_SPEEDS = (1.0, 20.0, 40.0, 60.0, 80.0)


def standard_params():
    import shimmy_jax as sj

    return sj.NLG5Params.defaults().replace(K_psi=20000.0, C_psi=15.0, M_s=750.0).with_load_rule()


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


# ----- multi-device child ------------------------------------------------------------------------------
def child_multi_device():
    import jax

    res = run_sweep("lockstep")
    print(json.dumps({"devices": len(jax.devices()), "line": describe(
        f"lockstep, {len(jax.devices())} host devices", res), "run_s": res.run_s}))


def main():
    import jax

    import shimmy_jax as sj

    print(f"shimmy_jax {sj.__version__} sweep benchmark, {datetime.datetime.now(datetime.UTC):%Y-%m-%d %H:%M} UTC")
    print(f"machine: {platform.machine()}, {os.cpu_count()} CPU cores, Python {platform.python_version()}, "
          f"jax {jax.__version__}, devices {jax.devices()}")
    print(f"load average at start: {open('/proc/loadavg').read().split()[:3]}")
    print(f"standard sweep: {N_SPEEDS} speeds {V_MIN:g}..{V_MAX:g} m/s, t_final {T_FINAL:g} s, rtol {RTOL:g}, "
          f"atol {ATOL:g}, psi0 {PSI0:g} rad, flat runway, K_psi 20000, C_psi 15, M_s 750, F_z = M_s g\n")

    results = {}
    for strategy in ("lockstep", "vmap"):
        results[strategy] = run_sweep(strategy)
        print(describe(f"shimmy_jax {strategy}, 1 device", results[strategy]), flush=True)
    wide = run_sweep("lockstep", lockstep_block=1000)
    print(describe("shimmy_jax lockstep, 1 block of 1000", wide), flush=True)
    chunked = run_sweep("lockstep", chunk_size=1000)
    same = all(np.array_equal(getattr(chunked, f), getattr(results["lockstep"], f), equal_nan=True)
               for f in ("amplitude_rad", "status", "num_steps"))
    print(describe(f"shimmy_jax lockstep, chunks of {chunked.settings['chunk_size']}", chunked)
          + f" | bit-identical to the default chunks of {results['lockstep'].settings['chunk_size']}: {same}",
          flush=True)

    n_dev = os.cpu_count() or 1
    multi = None
    if n_dev > 1:
        env = dict(os.environ, XLA_FLAGS=f"--xla_force_host_platform_device_count={n_dev}")
        done = subprocess.run([sys.executable, __file__, "--child"], env=env, capture_output=True, text=True)
        if done.returncode == 0:
            multi = json.loads(done.stdout.strip().splitlines()[-1])
            print(multi["line"].replace("lockstep,", "shimmy_jax lockstep,", 1), flush=True)
        else:
            print(f"multi-device run failed: {done.stderr.strip().splitlines()[-1:]}")

    per_traj, times, steps = scipy_per_trajectory()
    scipy_total = per_traj * N_SPEEDS
    print(f"{'scipy solve_ivp RK45 (NumPy rhs)':<34} {per_traj:.3f} s per trajectory (speeds {SCIPY_SPEEDS} m/s: "
          f"{', '.join(f'{t:.2f}' for t in times)} s; {int(np.mean(steps))} steps mean) -> "
          f"{scipy_total:.1f} s for {N_SPEEDS} trajectories\n")

    for name, res in results.items():
        ratio = scipy_total / res.run_s
        print(f"speed-up {name:<9} {ratio:8.1f} x SciPy per trajectory (target >= 300), run {res.run_s:.3f} s "
              f"(target < 3 s), compile {res.compile_s:.2f} s (target < 10 s)")
    if multi:
        print(f"speed-up lockstep on {multi['devices']} devices {scipy_total / multi['run_s']:.1f} x, "
              f"run {multi['run_s']:.3f} s")

    # Accuracy inside the unstable band, against an rtol 1e-10 reference on every 20th speed.
    speeds = np.linspace(V_MIN, V_MAX, N_SPEEDS)
    sample = np.arange(0, N_SPEEDS, 20)
    ref = run_sweep("vmap", speeds=speeds[sample], rtol=1e-10, atol=1e-13)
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

    # Rough runway: lanes whose step sizes vary at different times.
    print()
    rough = sj.RoughRunway()
    rough_speeds = np.linspace(V_MIN, V_MAX, 64)
    for strategy in ("lockstep", "vmap"):
        res = run_sweep(strategy, speeds=rough_speeds, runway=rough, realisations=4)
        print(describe(f"rough 64 x 4, {strategy}", res), flush=True)
    print(f"\nload average at end: {open('/proc/loadavg').read().split()[:3]}")


if __name__ == "__main__":
    if "--child" in sys.argv:
        child_multi_device()
    else:
        main()
