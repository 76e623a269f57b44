"""Benchmark of `shimmy-jax risk`'s stability measure: 10^5 samples x 100 speeds, time and memory.

The case: the calibrated gear (preset paper-calibrated, F_z = M_s g) with tolerances on C_psi
(uniform 8-25 N m s/rad), K_psi (lognormal, median 32597 N m/rad, sigma 0.1), K_t (normal
260 kN/m +- 20 kN/m) and M_s (uniform 600-1100 kg), speeds 1-90 m/s (100), chunks of 8192.

Each size runs in a fresh process (compilation included in its first call; the persistent
compilation cache is not used) and calls `risk` REPEATS times: the first call's wall time holds the
compilation, the best of the others is the run time. Peak resident memory from `getrusage`, for
10^4 and 10^5 samples, shows that memory does not grow with N. The eigenvalue route is timed on
1024 samples x 100 speeds (batched `jnp.linalg.eigvals`) for comparison. Every size runs on one CPU
device and then shared among one CPU device per core (`jax_num_cpu_devices`; one call per device
on its share of each chunk), side by side.

Run: python benchmarks/bench_risk.py [N ...]   (default: 10000 100000)
"""

import os
import subprocess
import sys
import time

CHILD = """
import resource, sys, time
import numpy as np, jax, jax.numpy as jnp
jax.config.update("jax_num_cpu_devices", int(sys.argv[4]))
import shimmy_jax as sj
from shimmy_jax.design.risk._risk import risk
from shimmy_jax.design.risk._samples import draw_params
from shimmy_jax.design._uncertain import parse_uncertain, draw_uniforms
n, repeats = int(sys.argv[1]), int(sys.argv[2])
model = sj.NLG5()
base = sj.preset("paper-calibrated").with_load_rule()
unc = parse_uncertain(["C_psi=uniform:8:25", "K_psi=lognormal:32597:0.1", "K_t=normal:260000:20000",
                       "M_s=uniform:600:1100"], sj.NLG5Params)
speeds = np.linspace(1.0, 90.0, 100)
walls = []
for _ in range(repeats):
    t0 = time.perf_counter()
    r = risk(base, unc, speeds, model=model, samples=n, load_rule=True, progress=False, devices=jax.devices())
    walls.append(time.perf_counter() - t0)
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
eig = float("nan")
if sys.argv[3] == "1":
    b = draw_params(base, unc, draw_uniforms(0, 0, 1024, 4), load_rule=True)
    f = jax.jit(jax.vmap(lambda p: jax.vmap(lambda v: sj.spectral_abscissa(p, v, model=model))(jnp.asarray(speeds))))
    m = f(b).block_until_ready()
    t0 = time.perf_counter(); m = f(b).block_until_ready(); eig = time.perf_counter() - t0
print(" ".join(f"{w:.3f}" for w in walls), peak, f"{eig:.3f}", f"{r.p_unstable.max():.4f}", r.failed)
"""

REPEATS = 4


def main():
    sizes = [int(a) for a in sys.argv[1:]] or [10_000, 100_000]
    print(f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, {os.cpu_count()} cores, "
          f"load {os.getloadavg()[0]:.2f}")
    env = dict(os.environ, SHIMMY_JAX_CACHE_DIR="")
    cores = os.cpu_count() or 1
    for i, (n, n_dev) in enumerate((n, d) for n in sizes for d in sorted({1, cores})):
        out = subprocess.run([sys.executable, "-c", CHILD, str(n), str(REPEATS), "1" if i == 0 else "0", str(n_dev)],
                             capture_output=True, text=True, check=True, env=env).stdout.split()
        walls = [float(x) for x in out[:REPEATS]]
        peak_mib = int(out[REPEATS]) / 1024
        eig, pmax, failed = float(out[REPEATS + 1]), out[REPEATS + 2], out[REPEATS + 3]
        print(f"N = {n:>7} x 100 speeds, {n_dev} device(s): first call {walls[0]:.2f} s (with compilation), "
              f"best of {REPEATS - 1} "
              f"{min(walls[1:]):.2f} s (runs {', '.join(f'{w:.2f}' for w in walls[1:])}); peak RSS {peak_mib:.0f} MiB; "
              f"max p_unstable {pmax}; failed samples {failed}")
        if eig == eig:
            print(f"  eigenvalue route for comparison: 1024 samples x 100 speeds in {eig:.2f} s "
                  f"({eig / 1024 * 1e5:.0f} s per 10^5 samples at this rate)")
    print(f"load after: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
