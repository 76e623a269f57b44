"""Benchmark of the main job's compilations: `shimmy-jax reproduce --quick`, cold and then warm.

Run as `python benchmarks/bench_compile.py [--full]`. Each run is a fresh process (`python -m
shimmy_jax reproduce --quick --out TMP`) with an empty persistent compilation cache of its own
(SHIMMY_JAX_CACHE_DIR in a temporary folder): the first run starts cold, the second reuses what the
first wrote (a user's second run). Inside each process `shimmy_jax._compile_log.record()` counts
every XLA compilation per kernel (jax.monitoring's compile events), with its seconds, and the time
spent tracing and lowering; this script prints, side by side with each run's wall time, the table
per kernel (count and seconds, most expensive first) and the report's per-study compile and run
columns, then the targets of the main job.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

_CHILD = textwrap.dedent("""
    import json, sys
    from shimmy_jax import _compile_log
    from shimmy_jax.cli import main
    with _compile_log.record() as log:
        rc = main(sys.argv[2:])
    json.dump({"rc": rc, "events": log.events}, open(sys.argv[1], "w"))
""")

TARGETS = {True: ("reproduce --quick", 30.0, 15.0, 2, 15.0), False: ("reproduce", 90.0, None, None, None)}


def _run(cache: Path, out: Path, quick: bool) -> tuple[float, dict]:
    env = dict(os.environ, SHIMMY_JAX_CACHE_DIR=str(cache))
    log_path = out.parent / f"{out.name}.json"
    cmd = [sys.executable, "-c", _CHILD, str(log_path), "reproduce", "--out", str(out), "--no-progress"]
    if quick:
        cmd.append("--quick")
    t0 = time.perf_counter()
    done = subprocess.run(cmd, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if done.returncode != 0:
        sys.exit(f"reproduce failed (rc {done.returncode}):\n{done.stderr[-3000:]}")
    data = json.loads(log_path.read_text())
    data["report"] = (out / "report.md").read_text(encoding="utf-8")
    return wall, data


def _by_kernel(events) -> list[tuple[str, int, float]]:
    from shimmy_jax._compile_log import CompileLog

    return CompileLog(events={k: [tuple(e) for e in v] for k, v in events.items()}).by_kernel("compile")


def _timing_table(report: str) -> str:
    lines = report.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("| study |"))
    end = next(i for i in range(start, len(lines)) if not lines[i].startswith("|"))
    return "\n".join(lines[start:end])


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--full", action="store_true", help="the full reproduce instead of --quick")
    args = ap.parse_args()
    quick = not args.full
    label, wall_target, compile_target, most_target, warm_target = TARGETS[quick]
    import jax

    print(f"shimmy_jax main-job compile benchmark, {datetime.datetime.now(datetime.UTC):%Y-%m-%d %H:%M} UTC")
    print(f"machine: {platform.machine()}, {os.cpu_count()} CPU cores, Python {platform.python_version()}, "
          f"jax {jax.__version__}; load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        rows = []
        for name in ("cold", "warm"):
            wall, data = _run(tmp / "cache", tmp / name, quick)
            ev = data["events"]
            kernels = _by_kernel(ev)
            compile_s = sum(s for _, s in ev["compile"])
            trace_s = sum(s for _, s in ev["trace"])
            lower_s = sum(s for _, s in ev["lower"])
            # The program kernels (a compilation of 0.1 s or more on average), not JAX's one-op programs
            # (jit(multiply) and the like, compiled for each new shape in a few milliseconds).
            most = max((n for _, n, s in kernels if s / n >= 0.1), default=0)
            rows.append((name, wall, compile_s, trace_s, lower_s, len(ev["compile"]), most))
            print(f"\n{label}, {name} cache: wall {wall:.1f} s | XLA compile {compile_s:.1f} s in "
                  f"{len(ev['compile'])} compilations | tracing {trace_s:.1f} s | lowering {lower_s:.1f} s | "
                  f"most compilations of one kernel (>= 0.1 s each): {most}")
            print(f"{'kernel':<44} {'count':>5} {'seconds':>8}")
            for k, n, s in kernels:
                if s >= 0.2 or n > 2:
                    print(f"{k:<44} {n:>5} {s:8.2f}")
            small = [(n, s) for _, n, s in kernels if not (s >= 0.2 or n > 2)]
            print(f"{'(the rest: ' + str(len(small)) + ' kernels)':<44} {sum(n for n, _ in small):>5} "
                  f"{sum(s for _, s in small):8.2f}")
            print("\nthe report's timing table:\n" + _timing_table(data["report"]))
    cold, warm = rows
    print(f"\nload average at end {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    print(f"target {label} wall <= {wall_target:g} s (fresh caches): {cold[1]:.1f} s")
    if compile_target is not None:
        print(f"target XLA compile in it <= {compile_target:g} s: {cold[2]:.1f} s")
        print(f"target no kernel compiled more than {most_target} times: most {cold[6]}")
        print(f"target second (warm) run <= {warm_target:g} s: {warm[1]:.1f} s")


if __name__ == "__main__":
    main()
