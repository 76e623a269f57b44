"""Benchmark: one converged shimmy limit cycle and a whole branch of cycles.

Standard shimmying case (Table 1 and the spec's defaults except K_psi = 20000 N m/rad,
C_psi = 15 N m s/rad; M_s = 750 kg, F_z = M_s g). Prints compile-inclusive (cold) and
warm wall times side by side. Run: python benchmarks/bench_cycles.py
"""

import os
import platform
import time

import numpy as np
from _standard import standard_params

from shimmy_jax.analysis._continuation import continue_cycles
from shimmy_jax.analysis._shooting import cycle_guess_from_simulation, find_cycle


def main():
    p = standard_params()
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, load {os.getloadavg()[0]:.2f}; "
          f"date {time.strftime('%Y-%m-%d')}")
    t0 = time.perf_counter()
    guess = cycle_guess_from_simulation(p, 30.0)
    t1 = time.perf_counter()
    c = find_cycle(p, 30.0, guess=guess)
    t2 = time.perf_counter()
    c = find_cycle(p, 30.0, guess=guess)
    t3 = time.perf_counter()
    print(f"one cycle at 30 m/s: amplitude {c.amplitude_rad:.9f} rad, period {c.period_s * 1e3:.6f} ms, "
          f"{c.iterations} Newton iterations, residual {c.residual:.1e}")
    print(f"  guess from a 3 s simulation {t1 - t0:.2f} s; shooting cold {t2 - t1:.2f} s, warm {t3 - t2:.3f} s")
    for label in ("cold", "warm"):
        t0 = time.perf_counter()
        b = continue_cycles(p, 30.0, ds=0.012, ds_max=0.04)
        t1 = time.perf_counter()
        print(f"branch ({label}): {len(b.cycles)} cycles from {b.values[0]:.4f} to {b.values[-1]:.4f} m/s in "
              f"{t1 - t0:.2f} s ({(t1 - t0) / len(b.cycles) * 1e3:.0f} ms per cycle); peak amplitude "
              f"{np.max(b.amplitude_rad):.5f} rad; all stable: {bool(b.stable.all())}; ends: {b.end_reasons}")


if __name__ == "__main__":
    main()
