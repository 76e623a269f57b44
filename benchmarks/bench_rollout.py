"""Benchmark of `rollout` on many runs: time and peak memory, chunked against one batch of every history.

The case: the standard shimmying gear (Table 1 with K_psi = 20000 N m/rad, C_psi = 15 N m s/rad,
M_s = 750 kg, F_z = M_s g) on linear rollouts from 150 to 100 km/h, N decelerations spread over
2-8 m/s^2 (so the run lasts 6.9 s, the slowest rollout), history saved every 0.2 ms (34723 samples of
9 states, 2.5 MB a run). Each configuration runs in a fresh process (compilation included; the
persistent compilation cache is not used):

- "one batch": every run in one chunk, every history kept (`chunk_size=N, keep="all"`), the memory
  of a single vmap over all runs;
- "chunked": the default chunks (at most 117 runs of 9.2 MB of working memory each: 1 GiB), the
  history of the first run only
  (`keep=[(0, 0, 0)]`): memory set by the chunk, not by N;
- "diffrax": "one batch" with each chunk solved by the Diffrax reference (`_core._lanes_solve`, the
  vmap of `diffrax.diffeqsolve` that `rollout` used before its fused loop, `_fused`) instead of the
  fused loop: the ratio of their solve times is the fused loop's gain (its design allows it only
  where Diffrax's loop costs more than twice as much).

Peak resident memory from `getrusage`; the measures of every run are checked equal between the two.

Run: python benchmarks/bench_rollout.py [N ...]   (default: 32 128)
"""

import json
import os
import subprocess
import sys

import numpy as np

CHILD = """
import json, resource, sys, time
import numpy as np
import shimmy_jax as sj
sys.path.insert(0, "tests")
from reference_nlg5 import TABLE1

n, mode = int(sys.argv[1]), sys.argv[2]
p = sj.NLG5Params.from_dict(dict(TABLE1, K_psi=20000.0, C_psi=15.0, M_s=750.0, F_z=750.0 * 9.81))
prof = sj.linear_speed(150 / 3.6, decel=np.linspace(2.0, 8.0, n), v_end=100 / 3.6)
if mode == "diffrax":
    from shimmy_jax.simulation.rollout import _chunks, _core
    _chunks.fused_lanes_solve = _core._lanes_solve
kw = dict(keep=[(0, 0, 0)]) if mode == "chunked" else dict(chunk_size=n, keep="all")
t0 = time.perf_counter()
r = sj.rollout(p, prof, dt_save=2e-4, **kw)
wall = time.perf_counter() - t0
print(json.dumps({"wall_s": wall, "compile_s": r.compile_s, "run_s": r.run_s, "ok": bool(r.ok),
                  "rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                  "kept": len(r.kept), "peak": r.max_amplitude_rad.ravel().tolist(),
                  "steps": r.num_steps.ravel().tolist()}))
"""


def run(n: int, mode: str) -> dict:
    done = subprocess.run([sys.executable, "-c", CHILD, str(n), mode], capture_output=True, text=True,
                          cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    if done.returncode != 0:
        raise SystemExit(done.stderr[-3000:])
    return json.loads(done.stdout.strip().splitlines()[-1])


def main():
    sizes = [int(a) for a in sys.argv[1:]] or [32, 128]
    print(f"{'runs':>6} {'mode':>10} {'wall s':>8} {'compile s':>10} {'run s':>7} {'peak RSS MB':>12} {'kept':>5}")
    for n in sizes:
        res = {}
        for mode in ("one batch", "chunked", "diffrax"):
            r = res[mode] = run(n, mode)
            print(f"{n:>6} {mode:>10} {r['wall_s']:>8.2f} {r['compile_s']:>10.2f} {r['run_s']:>7.2f} "
                  f"{r['rss_mb']:>12.0f} {r['kept']:>5}", flush=True)
        one, chunked = res["one batch"], res["chunked"]
        a, b = np.array(one["peak"]), np.array(chunked["peak"])
        rel = float(np.max(np.abs(a - b) / np.abs(a)))
        steps = int(np.sum(np.array(one["steps"]) != np.array(chunked["steps"])))
        print(f"{n:>6} peaks: {int(np.sum(a != b))} of {n} differ, by {rel:.2g} relative at most; step counts: "
              f"{steps} differ; memory one batch / chunked = {one['rss_mb'] / chunked['rss_mb']:.2f}x", flush=True)
        ref = res["diffrax"]
        c = np.array(ref["peak"])
        same = int(np.sum(np.array(one["steps"]) == np.array(ref["steps"])))
        dev = float(np.max(np.abs(a - c) / np.abs(c)))
        print(f"{n:>6} fused against Diffrax: run {ref['run_s'] / one['run_s']:.2f}x faster, compile "
              f"{ref['compile_s'] / one['compile_s']:.2f}x faster; peaks within {dev:.2g} relative; {same} of {n} "
              "step counts equal", flush=True)


if __name__ == "__main__":
    main()
