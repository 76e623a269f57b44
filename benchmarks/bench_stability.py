"""Benchmark of the stability analysis: critical speeds, batched, and a 200 x 200 map.

Run as `python benchmarks/bench_stability.py`; it prints everything in one table:
the machine, the load, compile and run times of

- the critical-speed search (200-point grid, bisection to 1e-8 m/s) for one parameter set;
- the same for 1000 parameter sets in one batched call (K_psi, C_psi, M_s random around the
  standard shimmying case, F_z = M_s g);
- dV_c/dp of every crossing of those 1000 sets for every parameter (implicit differentiation);
- a 200 x 200 stability map, speed x M_s (F_z = M_s g), as one batched call.

Targets (docs/performance.md): one set's search under 50 ms after compilation; the map under 5 s.
Each timing after compilation is the best of `REPEATS` calls.
"""

from __future__ import annotations

import os
import platform
import time

import jax
import numpy as np

import shimmy_jax as sj

REPEATS = 3


def _load() -> str:
    try:
        with open("/proc/loadavg") as fh:
            return " ".join(fh.read().split()[:3])
    except OSError:
        return "n/a"


def _best(fn, repeats=REPEATS):
    best = float("inf")
    out = None
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def main() -> None:
    model = sj.NLG5()
    base = sj.NLG5Params.defaults().replace(K_psi=20000.0, C_psi=15.0).with_load_rule()
    rows = []
    print(f"shimmy_jax {sj.__version__}, jax {jax.__version__}, backend {jax.default_backend()}, "
          f"{os.cpu_count()} CPUs, Python {platform.python_version()}")
    print(f"load average before: {_load()}")

    # One parameter set.
    t = time.perf_counter()
    first = sj.critical_speeds(base, model=model)
    wall_first = time.perf_counter() - t
    run1, res1 = _best(lambda: sj.critical_speeds(base, model=model))
    rep = res1.report()
    rows.append(("critical speeds, 1 set", first.compile_s, wall_first, run1, "target < 0.05 s"))
    print("standard case: " + ", ".join(f"{c['speed_mps']:.8f} m/s ({c['mode']}, becomes {c['direction']})"
                                         for c in rep.crossings))

    # 1000 parameter sets.
    rng = np.random.default_rng(0)
    n = 1000
    batch = base.replace(K_psi=rng.uniform(1.5e4, 3e4, n), C_psi=rng.uniform(5.0, 25.0, n),
                         M_s=rng.uniform(600.0, 1200.0, n)).with_load_rule()
    t = time.perf_counter()
    first = sj.critical_speeds(batch, model=model)
    wall_first = time.perf_counter() - t
    run_b, res_b = _best(lambda: sj.critical_speeds(batch, model=model), repeats=2)
    n_cross = int(res_b.valid.sum())
    rows.append((f"critical speeds, {n} sets", first.compile_s, wall_first, run_b,
                 f"{run_b / n * 1e3:.3g} ms per set; {n_cross} crossings"))

    # dV_c/dp of every crossing of the 1000 sets, for all 27 parameters, in one call.
    t = time.perf_counter()
    res_b.sensitivities()
    wall_first = time.perf_counter() - t
    run_s, _ = _best(res_b.sensitivities, repeats=2)
    rows.append((f"sensitivities, {n} sets", float("nan"), wall_first, run_s,
                 f"all {len(base.keys())} parameters, every crossing"))

    # 200 x 200 map.
    xs = np.linspace(0.5, 90.0, 200)
    ys = np.linspace(400.0, 1500.0, 200)
    t = time.perf_counter()
    first = sj.stability_map(base, "speed", xs, "M_s", ys, model=model)
    wall_first = time.perf_counter() - t
    run_m, smap = _best(lambda: sj.stability_map(base, "speed", xs, "M_s", ys, model=model), repeats=2)
    rows.append(("map 200 x 200, speed x M_s", first.compile_s, wall_first, run_m,
                 f"target < 5 s; unstable {np.mean(smap.max_real_part > 0):.1%}"))

    print(f"load average after:  {_load()}")
    print()
    print(f"{'case':<30} {'compile [s]':>12} {'first call [s]':>15} {'run [s]':>10}  note")
    for name, comp, wall, run, note in rows:
        comp_text = "in first" if comp != comp else f"{comp:.3f}"  # NaN: not measured apart
        print(f"{name:<30} {comp_text:>12} {wall:15.3f} {run:10.4f}  {note}")


if __name__ == "__main__":
    main()
