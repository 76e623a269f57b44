"""Ablation of the fused Dopri5 loop body: what each construct of the hot path costs.

Run as `python benchmarks/ablate_fused.py [--repeats 3]`. The standard sweep (1000 speeds, 1-80 m/s,
t_final 3 s, flat runway; bench_sweep's case) is solved on one CPU device in blocks of `block`
lanes, the loop called directly (`_fused.init` then one `_fused.segment` to the end, jitted),
once per variant. A variant replaces one construct of the loop (`shimmy_jax.simulation._fused`) by
patching the module-level function that holds it, so each row differs from "as on main" in that
construct alone. Every variant is compiled, then run `--repeats` times; the best run is printed
with its ratio to "as on main", whether its amplitudes are bit-identical to main's, and its total
steps. Variants that change the semantics (no guard, no sampling, no status updates) exist only to
price their construct: their results are not meant to be used.
"""

from __future__ import annotations

import argparse
import contextlib
import datetime
import os
import platform
import time

import numpy as np

N_SPEEDS, V_MIN, V_MAX, T_FINAL, WINDOW, DT_SAMPLE = 1000, 1.0, 80.0, 3.0, 1.0, 5e-4
RTOL, ATOL, PSI0 = 1e-6, 1e-9, 1e-3


def _variants(_fused):
    """name -> {attribute of _fused: replacement}, each one construct changed."""
    import jax.numpy as jnp

    def error_components(y0, y1, ks, rtol, atol):  # the guard on the (n_states, lanes) arrays (main before)
        y_err = sum(b * k for b, k in zip(_fused._B_ERR, ks) if b != 0.0)
        y_err = jnp.where(jnp.isnan(y_err), jnp.inf, y_err)
        nan1 = jnp.any(jnp.isnan(y1), axis=0)
        y1_scale = jnp.where(nan1, y0, y1)
        return _fused._rms(y_err / (atol + jnp.maximum(jnp.abs(y0), jnp.abs(y1_scale)) * rtol))

    def error_unguarded(y0, y1, ks, rtol, atol):
        y_err = sum(b * k for b, k in zip(_fused._B_ERR, ks) if b != 0.0)
        return _fused._rms(y_err / (atol + jnp.maximum(jnp.abs(y0), jnp.abs(y1)) * rtol))

    def no_sampling(c, ts, n, eq):
        return c

    def never_pending(c, ts, n):
        return jnp.zeros(c.status.shape, bool)

    def busy_no_gather(c, ts, n):  # the loop's condition without pending's gather ts[sample]
        ok = c.status == _fused.Status.OK
        return (c.status == _fused.STATUS_RUNNING) | (ok & (c.sample < n))

    def stages_no_fsal_mask(field, t0, tn, y0, f0):  # f recomputed at the start: prices the carried f
        return _ORIGINAL["_stages"](field, t0, tn, y0, field(t0, y0))

    return {
        "as on main (NaN guard on the per-lane norm)": {},
        "NaN guard on the (n_states, lanes) arrays": {"_error_norm": error_components},
        "no NaN guard": {"_error_norm": error_unguarded},
        "no out-of-bounds check": {"OOB": "none"},
        "no dense sampling (max over accepted steps: none)": {"_take_sample": no_sampling, "pending": never_pending},
        "loop condition without pending's gather": {"busy": busy_no_gather},
        "FSAL stage recomputed (no carried f)": {"_stages": stages_no_fsal_mask},
    }


_ORIGINAL: dict = {}


@contextlib.contextmanager
def _patched(module, changes):
    saved = {k: getattr(module, k) for k in changes if k != "OOB"}
    try:
        for k, v in changes.items():
            if k != "OOB":
                setattr(module, k, v)
        yield
    finally:
        for k, v in saved.items():
            setattr(module, k, v)


def _solver(model, params, block, oob_none):
    import jax
    import jax.numpy as jnp

    import shimmy_jax as sj
    from shimmy_jax.simulation import _fused
    from shimmy_jax.simulation._metrics import window_grid

    ts = jnp.asarray(window_grid(T_FINAL, WINDOW, DT_SAMPLE))
    n = ts.shape[0]
    i = model.index(model.angle)
    rw = sj.FlatRunway()
    vf = jax.vmap(lambda t, y, v: model.vector_field(t, y, (params, v, rw)), in_axes=(0, 1, 0), out_axes=1)
    oob = (lambda y: jnp.zeros(y.shape[1], bool)) if oob_none else jax.vmap(model.out_of_bounds, in_axes=1)
    t1f = _fused.t1_floor(T_FINAL)

    @jax.jit
    def solve(V):
        y0 = jax.vmap(lambda v: model.initial_state(params, v, PSI0))(V)
        eq = jax.vmap(lambda v: model.equilibrium(params, v)[i])(V)
        field = lambda t, y: vf(t, y, V)  # noqa: E731
        c = _fused.init(field, oob, y0.T, T_FINAL)
        c = _fused.segment(field, oob, c, T_FINAL, t1f, ts, n, eq, i, RTOL, ATOL, 10**6, 2**30)
        out = _fused.finish(c, n)
        return out["amplitude"], out["num_steps"]

    return solve


def _run_variant(changes, block, repeats):
    import jax

    import shimmy_jax as sj
    from shimmy_jax.simulation import _fused

    model = sj.NLG5()
    params = sj.NLG5Params.defaults().replace(K_psi=20000.0, C_psi=15.0, M_s=750.0).with_load_rule()
    speeds = np.linspace(V_MIN, V_MAX, N_SPEEDS)
    n_blocks = -(-N_SPEEDS // block)
    padded = np.concatenate([speeds, np.full(n_blocks * block - N_SPEEDS, speeds[-1])]).reshape(n_blocks, block)
    with _patched(_fused, changes):
        solve = _solver(model, params, block, "OOB" in changes)
        t0 = time.perf_counter()
        compiled = solve.lower(jax.ShapeDtypeStruct((block,), np.float64)).compile()
        compile_s = time.perf_counter() - t0
    runs, out = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        res = [compiled(v) for v in padded]
        res = [(np.asarray(a), np.asarray(s)) for a, s in res]
        runs.append(time.perf_counter() - t0)
        out = res
    amp = np.concatenate([a for a, _ in out])[:N_SPEEDS]
    steps = int(np.concatenate([s for _, s in out])[:N_SPEEDS].sum())
    return compile_s, min(runs), runs, amp, steps


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--block", type=int, default=250, help="lanes per block for the construct ablation")
    ap.add_argument("--widths", default="64,128,250,512,1000", help="block widths for the width rows")
    args = ap.parse_args()
    import jax

    jax.config.update("jax_num_cpu_devices", 1)
    from shimmy_jax.simulation import _fused

    _ORIGINAL.update(_stages=_fused._stages)
    print(f"shimmy_jax fused-loop ablation, {datetime.datetime.now(datetime.UTC):%Y-%m-%d %H:%M} UTC")
    print(f"machine: {platform.machine()}, {os.cpu_count()} CPU cores, jax {jax.__version__}, one CPU device; "
          f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    print(f"standard sweep: {N_SPEEDS} speeds {V_MIN:g}..{V_MAX:g} m/s, t_final {T_FINAL:g} s, flat runway, "
          f"best of {args.repeats}\n")
    rows = [(name, changes, args.block) for name, changes in _variants(_fused).items()]
    rows += [(f"as on main, blocks of {w} lanes", {}, int(w)) for w in args.widths.split(",")]
    base_run, base_amp = None, None
    print(f"{'variant':<52} {'block':>5} {'compile':>8} {'best run':>9} {'ratio':>6}  {'bits':<9} steps  runs")
    for name, changes, block in rows:
        compile_s, best, runs, amp, steps = _run_variant(changes, block, args.repeats)
        if base_run is None:
            base_run, base_amp = best, amp
        same = "identical" if np.array_equal(amp, base_amp, equal_nan=True) else \
            f"{np.nanmax(np.abs(amp / base_amp - 1)):.1e}"
        print(f"{name:<52} {block:>5} {compile_s:7.2f}s {best:8.3f}s {best / base_run:6.3f}  {same:<9} {steps} "
              f"{' '.join(f'{r:.3f}' for r in runs)}", flush=True)
    print(f"\nload average at end {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
