"""Benchmark of `identify`: three noisy records of the standard shimmying case, start 10 % off.

Run as `python benchmarks/bench_identify.py [--single] [--duration S] [--speeds 20,40,65]`. The records
are made outside the code under test (scipy's DOP853 on tests/reference_nlg5.py, the independent NumPy
gear) at 20, 40 (inside the unstable band, 10.2-58.3 m/s) and 65 m/s (outside), 500 samples/s, psi
only, noise 2e-4 rad; the start is 10 % off (`--offset`) in K_psi, C_psi, sigma and c1. Prints the wall and CPU
time (compilation included: a fresh process; JAX's persistent compilation cache is not switched on
by the library), the estimates against the truth with their intervals, and the same fit by single
shooting alone with --single (what the multiple-shooting stages buy). Target: under 60 s.
`--tune NAME=VALUE` overrides a constant of shimmy_jax.design.identification (STATE_STEPS,
SHOOT_STEPS, FINAL_DECREMENT, ...) for an ablation.
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--single", action="store_true", help="also fit by single shooting from the same start")
    ap.add_argument("--duration", type=float, default=0.3, help="record length, s")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--offset", type=float, default=0.1, help="start off the truth by this fraction in every key")
    ap.add_argument("--speeds", default="20,40,65", help="record speeds, m/s (psi0 0.02 rad above 58.3 m/s)")
    ap.add_argument("--tune", action="append", default=[], metavar="NAME=VALUE",
                    help="override a module constant of the identification package (ablations)")
    ap.add_argument("--coverage", type=int, default=0, metavar="N",
                    help="then N more noise draws (seeds seed+1...): how often each 95 %% interval holds the truth")
    args = ap.parse_args()
    from identification_records import TRUTH, synthetic_psi

    import shimmy_jax as sj
    from shimmy_jax.design.identification import _identify, _solve

    for item in args.tune:
        name, value = item.split("=")
        module = _solve if hasattr(_solve, name) else _identify
        setattr(module, name, type(getattr(module, name))(float(value)))
    speeds = [float(v) for v in args.speeds.split(",")]

    def make(seed):
        records = []
        for i, (V, psi0) in enumerate((V, 0.02 if V > 58.3 else 0.01) for V in speeds):
            t, z, _ = synthetic_psi(V, psi0, args.duration, 500.0, 2e-4, seed=seed * 10 + i)
            records.append(sj.Record(t=t, speed=V, channels={"psi": z}, name=f"V{V:g}"))
        return records

    records = make(args.seed)
    free = ("K_psi", "C_psi", "sigma", "c1")
    up, down = 1.0 + args.offset, 1.0 - args.offset  # 10 %: K_psi 22000, C_psi 13.5, sigma 0.33, c1 -27270
    start = sj.NLG5Params.defaults().replace(K_psi=20000.0 * up, C_psi=15.0 * down, M_s=750.0, sigma=0.3 * up,
                                             c1=-30300.0 * down)
    start = start.with_load_rule()
    print(f"# bench_identify {datetime.datetime.now(datetime.UTC):%Y-%m-%d %H:%M} UTC, "
          f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, load {os.getloadavg()[0]:.1f}; "
          f"{len(records)} records of {args.duration:g} s at {args.speeds} m/s, start {args.offset:.0%} off"
          + (f"; {args.tune}" if args.tune else ""))
    for method in ("multiple", "single") if args.single else ("multiple",):
        t0, c0 = time.perf_counter(), os.times()
        res = sj.identify(records, start, free, load_rule=True, method=method, rtol=1e-7, atol=1e-9)
        wall, c1 = time.perf_counter() - t0, os.times()
        cpu = c1.user + c1.system - c0.user - c0.system
        print(f"{method} shooting: {wall:.1f} s wall, {cpu:.1f} s CPU, load {os.getloadavg()[0]:.1f}, converged "
              f"{res.converged}, {res.iterations} LM steps", flush=True)
        for k in free:
            inside = res.ci95_low[k] <= TRUTH[k] <= res.ci95_high[k]
            print(f"  {k:>6}: truth {TRUTH[k]:.6g}, estimate {res.estimates[k]:.6g} +- {res.std_errors[k]:.3g} "
                  f"[{res.ci95_low[k]:.6g}, {res.ci95_high[k]:.6g}] {'holds' if inside else 'MISSES'} the truth")
        print(f"  residual RMS {res.residual_rms}, noise {res.noise}")
        for w in res.warnings:
            print(f"  warning: {w}")
    held = {k: 0 for k in free}
    for n in range(args.coverage):
        t0 = time.perf_counter()
        res = sj.identify(make(args.seed + 1 + n), start, free, load_rule=True, rtol=1e-7, atol=1e-9)
        for k, ok in res.covers(TRUTH).items():
            held[k] += ok
        print(f"draw {n + 1}: {time.perf_counter() - t0:.1f} s, converged {res.converged}, "
              + ", ".join(f"{k} {res.estimates[k]:.6g} +- {res.std_errors[k]:.3g}" for k in free)
              + f"; held so far {held}", flush=True)


if __name__ == "__main__":
    main()
