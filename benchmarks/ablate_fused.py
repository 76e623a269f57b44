"""Ablation of the fused Dopri5 loop body: what each construct of the hot path costs.

Run as `python benchmarks/ablate_fused.py [--repeats 3]`. The standard sweep (1000 speeds, 1-80 m/s,
t_final 3 s, flat runway; bench_sweep's case) is solved on one CPU device in blocks of `block`
lanes, the loop called directly (`_fused.init` then one `_fused.segment` to the end, jitted),
once per variant. A variant replaces one construct of the loop (`shimmy_jax.simulation.sweep._fused`) by
patching the module-level function that holds it, so each row differs from "as on main" in that
construct alone. Every variant is compiled, then run `--repeats` times; the best run is printed
with its ratio to "as on main", whether its amplitudes are bit-identical to main's, and its total
steps. Variants that change the semantics (no guard, no sampling, no status updates, masks left out) exist only to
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
from _standard import ATOL, DT_SAMPLE, N_SPEEDS, PSI0, RTOL, T_FINAL, V_MAX, V_MIN, WINDOW, standard_params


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

    def status_ok_only(status, running, accepted, oob1, tprev, steps, t1, max_steps):  # no diverged, no limit
        return jnp.where(running & (tprev >= t1), _fused.Status.OK, status)

    def advance_unmasked(c, running, keep, accepted, status, t0, tn, tprev, tnext, y1, f1, coeffs):
        # Only the state, its derivative and the dense output keep their masks: prices the others.
        return c._replace(tprev=tprev, tnext=tnext, y=jnp.where(accepted, y1, c.y), f=jnp.where(accepted, f1, c.f),
                          seg_t0=t0, seg_t1=tn, coeffs=jnp.where(accepted, coeffs, c.coeffs),
                          steps=c.steps + running.astype(jnp.int32), rejected=c.rejected + (~keep).astype(jnp.int32),
                          status=status)

    return {
        "as on main (NaN guard on the per-lane norm)": {},
        "NaN guard on the (n_states, lanes) arrays": {"_error_norm": error_components},
        "no NaN guard": {"_error_norm": error_unguarded},
        "no out-of-bounds check": {"OOB": "none"},
        "no dense sampling (max over accepted steps: none)": {"_take_sample": no_sampling, "pending": never_pending},
        "loop condition without pending's gather": {"busy": busy_no_gather},
        "FSAL stage recomputed (no carried f)": {"_stages": stages_no_fsal_mask},
        "status updates: only ok at t1": {"_status": status_ok_only},
        "carry masks kept on y, f and the dense output only": {"_advance": advance_unmasked},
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


def _solver(model, params, block, oob_none, runway=None, window_cells=0, wrap=None):
    """The jitted solve of one block: lanes (speed, runway row, table) -> (amplitudes, steps).

    A `TabulatedRunway` is an argument of the program (as in the sweep, not a constant); with
    `window_cells` > 0 the lanes step on their windows of that many cells (`_lanes.lane_window`),
    `wrap` (if given) replacing the window function, to price one of its constructs.
    """
    import jax
    import jax.numpy as jnp

    import shimmy_jax as sj
    from shimmy_jax.simulation._metrics import window_grid
    from shimmy_jax.simulation.sweep import _fused, _lanes

    ts = jnp.asarray(window_grid(T_FINAL, WINDOW, DT_SAMPLE))
    n = ts.shape[0]
    i = model.index(model.angle)
    # How each lane reads its runway, as the sweep's lanes do (`_lanes.lane_runway`): per-lane data, its
    # vmap axis, and the runway built from it inside the vmapped field.
    if runway is None:
        lane_runway = lambda rows, table: (sj.FlatRunway(), None, lambda w: w)  # noqa: E731
    elif isinstance(runway, sj.RoughRunway):  # the harmonic sum, realised per lane
        lane_runway = lambda rows, table: (  # noqa: E731
            jax.vmap(lambda r: runway.realise(jax.random.key(r)))(rows), 0, lambda w: w)
    else:  # one table of every realisation, shared; each lane reads its row
        lane_runway = lambda rows, table: ((table, rows), (None, 0), lambda w: w[0].select(w[1]))  # noqa: E731
    oob = (lambda y: jnp.zeros(y.shape[1], bool)) if oob_none else jax.vmap(model.out_of_bounds, in_axes=1)
    t1f = _fused.t1_floor(T_FINAL)

    @jax.jit
    def solve(V, rows, table):
        rw, rw_axis, build = lane_runway(rows, table)
        vf = jax.vmap(lambda t, y, v, w: model.vector_field(t, y, (params, v, build(w))), in_axes=(0, 1, 0, rw_axis),
                      out_axes=1)
        y0 = jax.vmap(lambda v: model.initial_state(params, v, PSI0))(V)
        eq = jax.vmap(lambda v: model.equilibrium(params, v)[i])(V)
        field = lambda t, y: vf(t, y, V, rw)  # noqa: E731
        c = _fused.init(field, oob, y0.T, T_FINAL)
        mode = "tabulated" if window_cells else "fixed"  # the sweep's window on a table (`_lanes.lane_window`)
        window = _lanes.lane_window(model, mode, table, rows, params, None, V, window_cells)
        window = window if wrap is None or window is None else wrap(window)
        c = _fused.segment(field, oob, c, T_FINAL, t1f, ts, n, eq, i, RTOL, ATOL, 10**6, 2**30, window)
        out = _fused.finish(c, n)
        return out["amplitude"], out["num_steps"]

    return solve


def _prepare(changes, block, lanes=None, runway=None, window_cells=0, wrap=None):
    """(compile s, run): `run()` solves every block of one variant over `lanes` (speeds, rows) once and
    returns (seconds, amplitudes, total steps)."""
    import jax

    import shimmy_jax as sj
    from shimmy_jax.models._runway import TabulatedRunway
    from shimmy_jax.simulation.sweep import _fused

    model = sj.NLG5()
    params = standard_params()
    speeds, rows = (np.linspace(V_MIN, V_MAX, N_SPEEDS), np.zeros(N_SPEEDS, np.int32)) if lanes is None else lanes
    n_lanes = speeds.size
    n_blocks = -(-n_lanes // block)
    sel = np.minimum(np.arange(n_blocks * block), n_lanes - 1).reshape(n_blocks, block)
    table = runway if isinstance(runway, TabulatedRunway) else None
    with _patched(_fused, changes):
        solve = _solver(model, params, block, "OOB" in changes, runway, window_cells, wrap)
        t0 = time.perf_counter()
        compiled = solve.lower(jax.ShapeDtypeStruct((block,), np.float64),
                               jax.ShapeDtypeStruct((block,), np.int32), table).compile()
        compile_s = time.perf_counter() - t0

    def run():
        t0 = time.perf_counter()
        res = [compiled(speeds[b], rows[b], table) for b in sel]
        res = [(np.asarray(a), np.asarray(s)) for a, s in res]
        seconds = time.perf_counter() - t0
        amp = np.concatenate([a for a, _ in res])[:n_lanes]
        return seconds, amp, int(np.concatenate([s for _, s in res])[:n_lanes].sum())

    return compile_s, run


def _run_variant(changes, block, repeats, lanes=None, runway=None):
    """(compile s, best run s, runs, amplitudes, total steps) of one variant over `lanes` (speeds, rows)."""
    compile_s, run = _prepare(changes, block, lanes, runway)
    runs, out = [], None
    for _ in range(repeats):
        seconds, amp, steps = run()
        runs.append(seconds)
        out = amp, steps
    return compile_s, min(runs), runs, out[0], out[1]


def _rough_variants():
    """name -> runway of the rough lanes: how a lane reads the roughness, one construct at a time."""
    import jax
    import jax.numpy as jnp

    import shimmy_jax as sj
    from shimmy_jax.models._runway import TabulatedRunway

    class HermiteNodes(TabulatedRunway):  # the quintic from six gathered node values (main before)
        def profile(self, x):
            h = self.dx
            u = jnp.asarray(x, jnp.float64) / h
            j = jnp.clip(jnp.floor(u), 0, self.q.shape[-1] - 2).astype(jnp.int32)
            u = u - j
            q0, q1 = self.q[self.row, j], self.q[self.row, j + 1]
            d0, d1 = self.dq[self.row, j] * h, self.dq[self.row, j + 1] * h
            c0, c1 = self.d2q[self.row, j] * h**2, self.d2q[self.row, j + 1] * h**2
            u2, u3 = u * u, u * u * u
            u4, u5 = u3 * u, u3 * u2
            q = ((1 - 10 * u3 + 15 * u4 - 6 * u5) * q0 + (u - 6 * u3 + 8 * u4 - 3 * u5) * d0
                 + 0.5 * (u2 - 3 * u3 + 3 * u4 - u5) * c0 + (10 * u3 - 15 * u4 + 6 * u5) * q1
                 + (-4 * u3 + 7 * u4 - 3 * u5) * d1 + 0.5 * (u3 - 2 * u4 + u5) * c1)
            dq = ((-30 * u2 + 60 * u3 - 30 * u4) * (q0 - q1) + (1 - 18 * u2 + 32 * u3 - 15 * u4) * d0
                  + 0.5 * (2 * u - 9 * u2 + 12 * u3 - 5 * u4) * c0 + (-12 * u2 + 28 * u3 - 15 * u4) * d1
                  + 0.5 * (3 * u2 - 8 * u3 + 5 * u4) * c1) / h
            return q, dq

    class FirstCell(TabulatedRunway):  # every evaluation reads cell 0: prices the gather (wrong profile)
        def profile(self, x):
            u = jnp.asarray(x, jnp.float64) / self.dx
            u = u - jnp.floor(u)
            a = self.cells[self.row, 0]
            q = a[..., 5]
            dq = 5 * a[..., 5]
            for i in (4, 3, 2, 1):
                q = q * u + a[..., i]
                dq = dq * u + i * a[..., i]
            return q * u + a[..., 0], dq / self.dx

    def fits_always(window):  # every step on the windows, no fallback: prices the two loops (wrong profile)
        return lambda t0, tn: (window(t0, tn)[0], jnp.ones(t0.shape, bool))

    rough = sj.RoughRunway()
    keys = jax.vmap(lambda r: jax.random.key(r))(jnp.arange(ROUGH_R))
    table = rough.tabulate(keys, V_MAX * T_FINAL + 1.0)
    fields = (table.q, table.dq, table.d2q, table.dx, table.row, table.cells)
    # name -> (runway, cells per window (0: none, every stage reads the table), window wrapper)
    variants = {
        "rough, the table read at every stage (one gather per stage)": (table, 0, None),
        "rough, windows of 1 cell per step": (table, 1, None),
        "rough, windows of 2 cells per step (the sweep's default)": (table, 2, None),
        "rough, windows of 3 cells per step": (table, 3, None),
        "rough, windows of 4 cells per step": (table, 4, None),
        "rough, windows of 2 cells, never the fallback (wrong profile)": (table, 2, fits_always),
    }
    if ALL_ROUGH:
        variants.update({
            "rough, six gathers of node values (Hermite basis)": (HermiteNodes(*fields), 0, None),
            "rough, every evaluation in cell 0 (no gather; wrong profile)": (FirstCell(*fields), 0, None),
            "rough, the harmonic sum (128 cosines per evaluation)": (rough, 0, None),
        })
    return variants


ROUGH_SPEEDS, ROUGH_R = 64, 4
ALL_ROUGH = False  # --all-rough: also the older table layouts and the harmonic sum (200 s a run)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--block", type=int, default=250, help="lanes per block for the construct ablation")
    ap.add_argument("--widths", default="64,128,250,512,1000", help="block widths for the width rows")
    ap.add_argument("--only-rough", action="store_true", help="only the rough-runway rows")
    ap.add_argument("--all-rough", action="store_true", help="also the older table layouts and the harmonic sum")
    args = ap.parse_args()
    import jax

    jax.config.update("jax_num_cpu_devices", 1)
    from shimmy_jax.simulation.sweep import _fused

    _ORIGINAL.update(_stages=_fused._stages)
    print(f"shimmy_jax fused-loop ablation, {datetime.datetime.now(datetime.UTC):%Y-%m-%d %H:%M} UTC")
    print(f"machine: {platform.machine()}, {os.cpu_count()} CPU cores, jax {jax.__version__}, one CPU device; "
          f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    print(f"standard sweep: {N_SPEEDS} speeds {V_MIN:g}..{V_MAX:g} m/s, t_final {T_FINAL:g} s, flat runway, "
          f"best of {args.repeats}\n")
    rows = [(name, changes, args.block) for name, changes in _variants(_fused).items()]
    rows += [(f"as on main, blocks of {w} lanes", {}, int(w)) for w in args.widths.split(",")]
    rows = [] if args.only_rough else rows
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

    # Rough lanes: 64 speeds x 4 realisations in blocks of args.block, against the same lanes on a flat runway,
    # every variant compiled first, then run in turns (the machine's drift spreads over all of them).
    speeds = np.repeat(np.linspace(V_MIN, V_MAX, ROUGH_SPEEDS), ROUGH_R)
    lanes = (speeds, np.tile(np.arange(ROUGH_R, dtype=np.int32), ROUGH_SPEEDS))
    print(f"\nrough runway: {ROUGH_SPEEDS} speeds x {ROUGH_R} realisations, blocks of {args.block}, runs in turns, "
          f"best of {args.repeats}; ns per lane-step and its ratio to the same lanes on a flat runway; bits against "
          "the table read at every stage")
    global ALL_ROUGH
    ALL_ROUGH = args.all_rough
    prepared = {"flat, the same lanes": _prepare({}, args.block, lanes)[1]}
    for name, (runway, cells, wrap) in _rough_variants().items():
        prepared[name] = _prepare({}, args.block, lanes, runway, cells, wrap)[1]
    best, out = {}, {}
    for _ in range(args.repeats):
        for name, run in prepared.items():
            seconds, amp, steps = run()
            best[name] = min(best.get(name, np.inf), seconds)
            out[name] = amp, steps
    flat_ns = best["flat, the same lanes"] / out["flat, the same lanes"][1] * 1e9
    ref = out["rough, the table read at every stage (one gather per stage)"][0]
    for name in prepared:
        (amp, steps), ns = out[name], best[name] / out[name][1] * 1e9
        same = "" if name.startswith("flat") else "identical" if np.array_equal(amp, ref, equal_nan=True) else \
            f"{np.nanmax(np.abs(amp / ref - 1)):.1e}"
        print(f"{name:<64} {best[name]:8.3f}s {ns:7.1f} ns {ns / flat_ns:6.3f}  steps {steps:>8}  {same}", flush=True)
    print(f"\nload average at end {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
