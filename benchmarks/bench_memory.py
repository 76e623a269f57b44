"""Benchmark: peak resident memory of a chunked sweep does not grow with the number of cases.

Runs the same sweep (standard shimmying case, flat runway, 0.3 s runs, chunks of 2000 lanes, the
default fused strategy on one CPU device per core) of 10 000 and of 100 000 cases, each in a fresh
process (twice per size, to show the run-to-run spread of the baseline: JAX, XLA and the compiled
solve), and prints the peak RSS of each side by side. Run: python benchmarks/bench_memory.py [N ...]
"""

import os
import subprocess
import sys
import time

CHILD = """
import os, resource, sys, time, jax
jax.config.update("jax_num_cpu_devices", os.cpu_count() or 1)  # the fused blocks on every core, as the CLI does
import numpy as np, shimmy_jax as sj
n = int(sys.argv[1])
p = standard_params()
t0 = time.perf_counter()
res = sj.sweep(p, np.linspace(1.0, 80.0, n), None, 1, t_final=0.3, window=0.1, chunk_size=2000, progress=False)
peak_kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print(f"{time.perf_counter() - t0:.1f} {int(np.sum(res.status != 0))} {peak_kib}")
"""


def run(n: int):
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, "-c", CHILD, str(n)], capture_output=True, text=True, check=True)
    wall = time.perf_counter() - t0
    sweep_s, failed, peak_kib = out.stdout.split()
    return wall, float(sweep_s), int(failed), int(peak_kib)


def main():
    sizes = [int(a) for a in sys.argv[1:]] or [10_000, 100_000]
    print(f"{time.strftime('%Y-%m-%d %H:%M')}, {os.cpu_count()} cores, load {os.getloadavg()[0]:.2f}")
    peaks = {}
    for n in sizes:
        for attempt in (1, 2):
            wall, sweep_s, failed, peak_kib = run(n)  # the child's own peak RSS (getrusage RUSAGE_SELF)
            peaks.setdefault(n, []).append(peak_kib)
            print(f"{n:>7} cases, run {attempt}: peak RSS {peak_kib / 1024:.0f} MiB; sweep {sweep_s:.1f} s, "
                  f"process {wall:.1f} s, failed lanes {failed}", flush=True)
    if len(sizes) > 1:
        lo, hi = sizes[0], sizes[-1]
        print(f"peak RSS {hi} / {lo} cases: x{max(peaks[hi]) / max(peaks[lo]):.3f} (largest of each), "
              f"x{min(peaks[hi]) / min(peaks[lo]):.3f} (smallest of each)")


if __name__ == "__main__":
    main()
