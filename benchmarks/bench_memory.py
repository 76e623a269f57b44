"""Benchmark: peak resident memory of a chunked sweep does not grow with the number of cases.

Runs the same sweep (standard shimmying case, flat runway, 0.3 s runs, chunks of 2000 lanes) of
10 000 and of 100 000 cases, each in a fresh process, and prints the peak RSS of each side by side.
Run: python benchmarks/bench_memory.py [N ...]
"""

import os
import resource
import subprocess
import sys
import time

CHILD = """
import sys, time, numpy as np, shimmy_jax as sj
n = int(sys.argv[1])
p = sj.NLG5Params.defaults().replace(K_psi=20000.0, C_psi=15.0, M_s=750.0).with_load_rule()
t0 = time.perf_counter()
res = sj.sweep(p, np.linspace(1.0, 80.0, n), None, 1, t_final=0.3, window=0.1, chunk_size=2000, progress=False)
print(f"{time.perf_counter() - t0:.1f} {int(np.sum(res.status != 0))}")
"""


def run(n: int):
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, "-c", CHILD, str(n)], capture_output=True, text=True, check=True)
    wall = time.perf_counter() - t0
    sweep_s, failed = out.stdout.split()
    return wall, float(sweep_s), int(failed)


def main():
    sizes = [int(a) for a in sys.argv[1:]] or [10_000, 100_000]
    print(f"{time.strftime('%Y-%m-%d %H:%M')}, {os.cpu_count()} cores, load {os.getloadavg()[0]:.2f}")
    prev = 0
    for n in sizes:
        wall, sweep_s, failed = run(n)
        # RUSAGE_CHILDREN reports the largest peak RSS of any child so far: run sizes in increasing order.
        peak_kib = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
        grew = "" if not prev else f" (x{peak_kib / prev:.3f} of the previous size)"
        print(f"{n:>7} cases: peak RSS {peak_kib / 1024:.0f} MiB{grew}; sweep {sweep_s:.1f} s, process {wall:.1f} s, "
              f"failed lanes {failed}")
        prev = peak_kib


if __name__ == "__main__":
    main()
