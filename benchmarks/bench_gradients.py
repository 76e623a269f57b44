"""Benchmark of amplitude gradients through the Diffrax solve: forward against reverse mode.

Run as `python benchmarks/bench_gradients.py [--t-final 3] [--speeds 4]`; it prints one table:
the machine, the load, and for a batch of speeds (standard shimmying case, flat runway,
smooth amplitude over the last third of the run, rtol 1e-8) the run time after compilation of

- a plain batched solve (the amplitude only);
- the amplitude and its gradient by forward mode (`jax.jacfwd` + `diffrax.ForwardMode`) and by
  reverse mode (`jax.grad` + `diffrax.RecursiveCheckpointAdjoint`), each with respect to
  3 parameters (K_psi, C_psi, c1), the 8 stiffness and damping parameters and all 27;

and each gradient's cost in plain solves (its run time over the plain solve's). Target
(docs/performance.md): the full gradient w.r.t. every stiffness and damping parameter for a
batch of speeds costs at most 5 plain solves. Each timing is the best of `REPEATS` calls.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from _standard import standard_params

import shimmy_jax as sj
from shimmy_jax.simulation._gradients import STIFFNESS_DAMPING, _amplitude_core, _batch_values_and_grads, _stack_runways
from shimmy_jax.simulation._settings import AmplitudeSettings

REPEATS = 3


def _load() -> str:
    with open("/proc/loadavg") as fh:
        return " ".join(fh.read().split()[:3])


def _best(fn, repeats=REPEATS):
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        best = min(best, time.perf_counter() - t0)
    return best


@eqx.filter_jit
def _plain(model, params, speeds, runway, settings):
    return jax.vmap(lambda v: _amplitude_core(model, params, v, runway, settings, None))(speeds)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--t-final", type=float, default=3.0, help="run length, s (default 3)")
    ap.add_argument("--speeds", type=int, default=4, help="speeds in the batch (default 4, 15-50 m/s)")
    args = ap.parse_args()
    model = sj.NLG5()
    params = standard_params()
    settings = AmplitudeSettings(t_final=args.t_final, window=args.t_final / 3)
    speeds = jnp.linspace(15.0, 50.0, args.speeds)
    flat = sj.FlatRunway()
    runways = _stack_runways([flat])
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"jax {jax.__version__} on {jax.default_backend()}; load before: {_load()}")
    print(f"batch: {args.speeds} speeds 15-50 m/s, t_final {args.t_final:g} s, rtol {settings.rtol:g}; "
          f"times are the best of {REPEATS} after compilation")
    t0 = time.perf_counter()
    amp, status = jax.block_until_ready(_plain(model, params, speeds, flat, settings))
    compile_plain = time.perf_counter() - t0
    assert np.all(np.asarray(status) == 0)
    plain = _best(lambda: _plain(model, params, speeds, flat, settings))
    print(f"{'what':<34} {'compile [s]':>11} {'run [s]':>9} {'plain solves':>13}")
    print(f"{'plain solve (amplitude only)':<34} {compile_plain:11.3g} {plain:9.3g} {1.0:13.3g}")
    sets = {"3 (K_psi, C_psi, c1)": ("K_psi", "C_psi", "c1"), "8 stiffness + damping": STIFFNESS_DAMPING,
            f"all {len(params.keys())}": params.keys()}
    for label, keys in sets.items():
        theta = jnp.asarray([getattr(params, k) for k in keys])
        for mode in ("forward", "reverse"):
            def call(keys=keys, theta=theta, mode=mode):
                return _batch_values_and_grads(model, params, keys, theta, speeds, runways, settings, mode)

            t0 = time.perf_counter()
            a, da, s = jax.block_until_ready(call())
            comp = time.perf_counter() - t0
            assert np.all(np.asarray(s) == 0)
            assert np.allclose(np.asarray(a)[:, 0], np.asarray(amp), rtol=1e-12, atol=0)
            run = _best(call)
            print(f"{mode + ', ' + label:<34} {comp - run:11.3g} {run:9.3g} {run / plain:13.3g}")
    print(f"load after: {_load()}")


if __name__ == "__main__":
    main()
