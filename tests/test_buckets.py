"""Fixed batch sizes: `_jit.in_buckets`, and each batched kernel compiled once whatever the batches.

Compile time is user time: a command must compile each kernel once per model and bucket. The
compilations are counted with `shimmy_jax._compile_log` (jax.monitoring's compile events), and the
padded results are checked against the same sets solved one by one.
"""

import jax
import numpy as np
import pytest

import shimmy_jax as sj
from shimmy_jax import _compile_log
from shimmy_jax._jit import bucket, in_buckets


def test_bucket_is_the_smallest_size_that_holds_n_else_the_largest():
    assert [bucket(n, (1, 64)) for n in (1, 2, 64, 65, 1000)] == [1, 64, 64, 64, 64]
    assert [bucket(n, (16,)) for n in (1, 16, 17)] == [16, 16, 16]


@pytest.mark.parametrize("n", [1, 3, 64, 65, 130])
def test_in_buckets_pads_and_cuts(n):
    """Pieces have bucket sizes only; each entry's output is the call's on that entry; padding is cut."""
    seen = []

    def call(piece):
        seen.append(piece["x"].shape[0])
        return {"y": piece["x"] * 2.0, "z": np.stack([piece["x"], -piece["x"]], axis=1)}

    x = np.arange(n, dtype=np.float64)
    out = in_buckets(call, {"x": x}, (4, 64))
    np.testing.assert_array_equal(out["y"], 2.0 * x)
    np.testing.assert_array_equal(out["z"], np.stack([x, -x], axis=1))
    assert set(seen) <= {4, 64} and sum(seen) >= n


def _compilations(log, kernel):
    return sum(n for name, n, _ in log.by_kernel() if name == f"jit({kernel})")


def test_critical_speeds_compile_once_for_every_batch_size():
    """Batches of 2, 5 and 40 sets share one compilation (an unusual grid, so nothing is cached yet),
    and every set's crossings are those of the set alone (padding changes no result)."""
    base = sj.NLG5Params.defaults().replace(K_psi=20000.0, C_psi=15.0).with_load_rule()
    c_psi = np.linspace(10.0, 60.0, 40)
    with _compile_log.record() as log:
        results = [sj.critical_speeds(base.replace(C_psi=c_psi[:n]), 0.5, 90.0, n_grid=301) for n in (2, 5, 40)]
    assert _compilations(log, "_critical_batch") == 1, log.by_kernel()
    alone = sj.critical_speeds(base.replace(C_psi=float(c_psi[4])), 0.5, 90.0, n_grid=301)
    for res in results[1:]:
        np.testing.assert_allclose(res.speeds[4], alone.speeds, rtol=1e-12)
        np.testing.assert_array_equal(res.direction[4], alone.direction)
    assert results[2].grid_abscissa.shape == (40, 301) and alone.report().critical_speeds_mps


def test_maps_and_loci_compile_once_for_every_size():
    """Root loci of 10, 90 and 300 speeds and maps of 4 x 3 and 30 x 20 points: one compilation each."""
    p = sj.NLG5Params.defaults().replace(K_psi=21000.0, C_psi=15.0).with_load_rule()
    with _compile_log.record() as log:
        loci = [sj.root_locus(p, np.linspace(1.0, 80.0, n)) for n in (10, 90, 300)]
        for nx, ny in ((4, 3), (30, 20)):
            sj.stability_map(p, "speed", np.linspace(1.0, 80.0, nx), "C_psi", np.linspace(5.0, 50.0, ny))
    assert _compilations(log, "_locus_core") <= 1 and _compilations(log, "_map_core") <= 1, log.by_kernel()
    assert loci[2].eigenvalues.shape == (300, 9)
    np.testing.assert_allclose(loci[0].eigenvalues[-1], loci[2].eigenvalues[-1], rtol=1e-12)


def test_simulate_grids_up_to_the_save_bucket_share_one_program():
    """Save grids of 7, 256 and 1001 points (an unusual step limit, which is static in the segment program, so
    nothing is cached yet): one compilation of
    the segment program, and the padding changes no saved state (against the same 256 points unpadded)."""
    from shimmy_jax.simulation import _segmented

    p = sj.NLG5Params.defaults().replace(K_psi=20000.0, C_psi=15.0).with_load_rule()
    kw = dict(max_steps=12_345)
    with _compile_log.record() as log:
        runs = [sj.simulate(p, 30.0, t_final=0.15, n_save=n, **kw) for n in (7, 256, 1001)]
    assert _compilations(log, "_segment") == 1, log.by_kernel()
    assert [r.ys.shape[0] for r in runs] == [7, 256, 1001]
    old = _segmented.SAVE_BUCKET
    try:
        _segmented.SAVE_BUCKET = 1
        exact = sj.simulate(p, 30.0, t_final=0.15, n_save=256, **kw)  # no padding at all
    finally:
        _segmented.SAVE_BUCKET = old
    np.testing.assert_array_equal(exact.ys, runs[1].ys)
    assert exact.num_steps == runs[1].num_steps


def test_fused_sweeps_of_any_size_share_one_program():
    """Sweeps of 3 and 20 speeds on one device run in blocks of the backend's width: one compilation."""
    p = sj.NLG5Params.defaults().replace(K_psi=20000.0, C_psi=15.0, M_s=700.0).with_load_rule()
    kw = dict(t_final=0.2, window=0.1, progress=False, devices=jax.devices()[:1])
    with _compile_log.record() as log:
        small = sj.sweep(p, [10.0, 30.0, 50.0], **kw)
        large = sj.sweep(p, np.linspace(10.0, 50.0, 20), **kw)
    assert _compilations(log, "_device_fn") <= 1, log.by_kernel()
    assert small.settings["block"] == large.settings["block"]
    np.testing.assert_array_equal(small.amplitude_rad[0], large.amplitude_rad[0])


def test_compile_logs_nest():
    """A log opened inside another sees the same compilations; each closes on its own."""
    with _compile_log.record() as outer:
        with _compile_log.record() as inner:
            jax.jit(lambda x: x * 3.0 + 1.0)(np.arange(7.0))
        jax.jit(lambda x: x * 5.0 - 1.0)(np.arange(7.0))
    assert inner.count() >= 1 and outer.count() >= inner.count() + 1
    assert outer.seconds() >= inner.seconds() > 0.0


def test_eager_thota7_equilibrium_traces_its_newton_solve_once():
    """The continuation asks for the straight-running equilibrium at every point, eagerly: the strut's
    bending angle is one traced program for every load (it was traced anew on each call), and it is
    the root of k_beta beta = F_z L sin(r + beta) found independently by SciPy."""
    from scipy.optimize import brentq

    model = sj.Thota7()
    p0 = model.Params.defaults()
    loads = [0.6 * float(p0.F_z), 0.8 * float(p0.F_z), float(p0.F_z)]
    with _compile_log.record() as log:
        betas = [float(model.equilibrium(p0.replace(F_z=fz), 30.0)[model.index("beta")]) for fz in loads]
    traces = {name: n for name, n, _ in log.by_kernel("trace")}
    # At most once: an earlier test in this process may have traced it already.
    assert traces.get("_beta0", 0) <= 1 and "root_find" not in traces, traces
    k, L, r = float(p0.k_beta), float(p0.L), float(p0.r)
    for fz, beta in zip(loads, betas):
        ref = brentq(lambda b, fz=fz: k * b - fz * L * np.sin(r + b), -1.0, 1.0, xtol=1e-15)
        assert beta == pytest.approx(ref, rel=1e-12, abs=1e-15)
