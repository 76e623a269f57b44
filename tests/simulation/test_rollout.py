"""Runs at changing speed (`rollout`, speed profiles), checked from outside the code.

Ground truths: closed forms of the linear profile, SciPy's PCHIP and its antiderivative for the
tabulated one, the independent NumPy gear (`reference_nlg5.rhs_speed`) integrated by
`scipy.integrate.solve_ivp`, the constant-speed `simulate`, and the frozen-speed analysis.
"""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from reference_nlg5 import TABLE1, rhs_speed
from scipy.integrate import solve_ivp
from scipy.interpolate import PchipInterpolator

import shimmy_jax as sj
from shimmy_jax.cli import main

STANDARD = dict(TABLE1, K_psi=20000.0, C_psi=15.0, M_s=750.0, F_z=750.0 * 9.81)


def _ref_linear(v0, a, v_end):
    """V(t) = max(v0 - a t, v_end) and its integral, written down independently."""
    t_s = (v0 - v_end) / a

    def V(t):
        return max(v0 - a * t, v_end)

    def x(t):
        if t < t_s:
            return v0 * t - 0.5 * a * t * t
        return v0 * t_s - 0.5 * a * t_s**2 + v_end * (t - t_s)

    return V, x


# ----- profiles ---------------------------------------------------------------------------------
def test_linear_profiles_closed_form():
    prof = sj.linear_speed(50.0, decel=[0.0, 2.0, 5.0], v_end=10.0)
    ts = np.linspace(0.0, 12.0, 97)
    for i, a in enumerate([0.0, 2.0, 5.0]):
        one = jax_select(prof, i)
        V = np.asarray(jax.vmap(one.speed)(ts))
        x = np.asarray(jax.vmap(one.distance)(ts))
        if a == 0:
            np.testing.assert_allclose(V, 50.0, rtol=0, atol=0)
            np.testing.assert_allclose(x, 50.0 * ts, rtol=1e-15)
        else:
            Vr, xr = _ref_linear(50.0, a, 10.0)
            np.testing.assert_allclose(V, [Vr(t) for t in ts], rtol=1e-14)
            np.testing.assert_allclose(x, [xr(t) for t in ts], rtol=1e-14)
    up = sj.linear_speed(0.0, accel=3.0, v_end=60.0)
    assert float(up.speed(30.0)) == 60.0 and float(up.speed(10.0)) == pytest.approx(30.0)
    assert float(up.distance(30.0)) == pytest.approx(0.5 * 3 * 20**2 + 60.0 * 10.0)


def jax_select(prof, i):
    from shimmy_jax.simulation._speed import select_profile

    return select_profile(prof, i)


def test_tabulated_profile_is_pchip_and_its_integral():
    t = np.array([0.0, 1.0, 2.5, 4.0, 6.0, 7.0])
    v = np.array([60.0, 58.0, 40.0, 40.0, 5.0, 0.0])
    prof = sj.TabulatedSpeed.from_arrays(t, v)
    ref = PchipInterpolator(t, v)
    anti = ref.antiderivative()
    tq = np.linspace(0.0, 7.0, 301)
    V = np.asarray(jax.vmap(prof.speed)(tq))
    X = np.asarray(jax.vmap(prof.distance)(tq))
    np.testing.assert_allclose(V, ref(tq), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(X, anti(tq) - anti(0.0), rtol=1e-12, atol=1e-10)
    assert V.min() >= 0.0  # shape-preserving: never below the table


def test_bad_profiles_name_argument_and_value():
    with pytest.raises(sj.ArgumentError, match="v_end"):
        sj.linear_speed(50.0, decel=2.0, v_end=-1.0)
    with pytest.raises(sj.ArgumentError, match="decel"):
        sj.linear_speed(50.0, decel=[1.0, -2.0])
    with pytest.raises(sj.ArgumentError, match="times"):
        sj.TabulatedSpeed.from_arrays([0.0, 2.0, 1.0], [1.0, 2.0, 3.0])
    with pytest.raises(sj.ArgumentError, match="speeds"):
        sj.TabulatedSpeed.from_arrays([0.0, 1.0, 2.0], [1.0, -2.0, 3.0])
    with pytest.raises(sj.ArgumentError, match="t_final"):  # never reaches 60 m/s within 5 s
        sj.rollout(None, sj.linear_speed(0.0, accel=3.0, v_end=60.0), t_final=5.0)
    # somieski divides by V: a rollout to rest is refused before any solve, naming v_end and the time.
    with pytest.raises(sj.ArgumentError, match=r"v_end.*t = 10 s"):
        sj.rollout(None, sj.linear_speed(20.0, decel=2.0, v_end=0.0), model=sj.Somieski())


# ----- against the independent reference ------------------------------------------------------
def test_rollout_matches_solve_ivp_of_the_reference():
    """A decelerating run on a harmonic runway: psi and x_t agree with DOP853 on the NumPy gear."""
    p = STANDARD
    omegas = np.array([0.7, 2.3, 5.1])
    amps = np.array([4e-3, 1.5e-3, 5e-4])
    phases = np.array([0.3, 1.9, 4.0])
    runway = sj.HarmonicRunway(jnp.asarray(omegas), jnp.asarray(amps), jnp.asarray(phases))

    def q_fn(x):
        th = omegas * x + phases
        return float(np.sum(amps * np.cos(th))), float(-np.sum(amps * omegas * np.sin(th)))

    v0, a, v_end, t_final = 40.0, 15.0, 31.0, 0.7  # reaches 31 m/s at 0.6 s, then keeps it
    V, x = _ref_linear(v0, a, v_end)
    ts = np.linspace(0.0, t_final, 701)
    y0 = np.zeros(9)
    y0[0] = 1e-3
    ref = solve_ivp(rhs_speed, (0.0, t_final), y0, method="DOP853", t_eval=ts, rtol=1e-13, atol=1e-16,
                    args=(p, V, x, "reference", q_fn))
    assert ref.success
    run = sj.rollout(sj.NLG5Params.from_dict(p), sj.linear_speed(v0, decel=a, v_end=v_end), runway=runway,
                     t_final=t_final, dt_save=1e-3, rtol=1e-12, atol=1e-15)
    assert run.ok
    for k, name in ((0, "psi"), (4, "x_t")):
        ours = run.history(0)[:, run.state_names.index(name)]
        err = np.max(np.abs(ours - ref.y[k])) / np.max(np.abs(ref.y[k]))
        assert err < 1e-7, (name, err)


@pytest.mark.parametrize("model", [sj.NLG5(), pytest.param(sj.Somieski(), marks=pytest.mark.slow),
                                   pytest.param(sj.Thota7(), marks=pytest.mark.slow)], ids=lambda m: m.name)
def test_zero_deceleration_equals_constant_speed_simulate(model):
    V = 30.0
    t_final = 0.6
    ts = np.linspace(0.0, t_final, 601)
    ref = sj.simulate(None, V, model=model, ts=ts, rtol=1e-9, atol=1e-12)
    run = sj.rollout(None, sj.linear_speed(V, decel=0.0), model=model, t_final=t_final, dt_save=1e-3,
                     rtol=1e-9, atol=1e-12)
    assert run.ok
    np.testing.assert_allclose(run.history(0), ref.ys, rtol=1e-10, atol=1e-12 * np.abs(ref.ys).max())


@pytest.mark.parametrize("model,kind", [(sj.Somieski(), "tabulated"),
                                        pytest.param(sj.Thota7(), "linear", marks=pytest.mark.slow),
                                        pytest.param(sj.Thota7(), "tabulated", marks=pytest.mark.slow)],
                         ids=lambda x: getattr(x, "name", x))
def test_models_dividing_by_v_run_any_profile_above_zero(model, kind):
    if kind == "tabulated":
        prof = sj.TabulatedSpeed.from_arrays([0.0, 0.3, 0.6], [30.0, 20.0, 12.0])
    else:
        prof = sj.linear_speed(30.0, decel=[30.0, 60.0], v_end=12.0)  # 12 m/s at 0.6 s and at 0.3 s
    run = sj.rollout(None, prof, model=model, t_final=0.6, rtol=1e-8, atol=1e-11)
    assert run.ok and np.all(np.isfinite(run.ys))
    np.testing.assert_allclose(run.speed_mps[:, -1], 12.0, rtol=1e-12)
    assert np.all(np.diff(run.speed_mps, axis=-1) <= 0)


@pytest.mark.slow  # about 15 s (two compilations); the CLI test runs a two-lane batch in the default set
def test_batched_lanes_equal_single_runs():
    """profiles x realisations x parameter sets in one call equal one call per lane."""
    base = sj.NLG5Params.from_dict(STANDARD)
    params = base.replace(C_psi=np.array([15.0, 40.0]))
    rough = sj.RoughRunway(n_harmonics=16)
    prof = sj.linear_speed(40.0, decel=[4.0, 30.0], v_end=30.0)
    kw = dict(runway=rough, realisations=2, seed=3, t_final=0.3, rtol=1e-7, atol=1e-10)
    batch = sj.rollout(params, prof, **kw)
    assert batch.status.shape == (2, 2, 2) and batch.ok
    one = sj.rollout(base.replace(C_psi=40.0), sj.linear_speed(40.0, decel=30.0, v_end=30.0), **kw)
    for r in range(2):
        np.testing.assert_allclose(batch.history(1, r, 1), one.history(0, r, 0), rtol=1e-9, atol=1e-13)


# ----- physics of a passage through the band -----------------------------------------------------
@pytest.fixture(scope="module")
def calibrated():
    return sj.preset("paper-calibrated")


def test_onset_is_delayed_into_the_band_and_the_delay_shrinks_with_deceleration(calibrated):
    band = sj.critical_speeds(calibrated, 0.5, 90.0, model=sj.NLG5()).report().unstable_intervals_mps
    assert len(band) == 1
    hi = band[0][1]
    r = sj.rollout(calibrated, sj.linear_speed(70.0, decel=[4.0, 8.0, 16.0], v_end=30.0), dt_save=2e-3,
                   rtol=1e-5, atol=1e-8)
    assert r.ok
    v_on = r.v_onset_mps[:, 0, 0]
    assert np.all(np.isfinite(v_on)) and np.all(v_on < hi - 1.0), (v_on, hi)  # inside the band, not at its edge
    assert v_on[0] > v_on[1] > v_on[2], v_on  # the slower the rollout, the smaller the delay
    # psi first exceeds the threshold at the onset speed: V(t_onset) = v0 - a t_onset.
    np.testing.assert_allclose(v_on, 70.0 - np.array([4.0, 8.0, 16.0]) * r.t_onset_s[:, 0, 0], rtol=1e-12)


@pytest.mark.slow
def test_slow_rollout_follows_the_frozen_speed_limit_cycle(calibrated):
    """At 0.25 m/s^2 the envelope of psi stays within 1 % of the constant-speed cycle amplitude (measured: 0.12 %)."""
    speeds = np.array([40.0, 35.0, 30.0])
    frozen = []
    for V in speeds:
        run = sj.simulate(calibrated, V, t_final=4.0, psi0=0.2, rtol=1e-7, atol=1e-10)
        frozen.append(run.peak("psi", 0.5))
    r = sj.rollout(calibrated, sj.linear_speed(42.0, decel=0.25, v_end=30.0), psi0=0.2, rtol=1e-7, atol=1e-10)
    assert r.ok
    psi = np.abs(r.angle_history(0))
    for V, amp in zip(speeds, frozen):
        t_at = (42.0 - V) / 0.25
        win = (r.ts > t_at - 0.25) & (r.ts <= t_at + 0.25) if V > 30.0 else r.ts > r.ts[-1] - 0.5
        assert psi[win].max() == pytest.approx(amp, rel=0.01), (V, psi[win].max(), amp)


# ----- the command line ------------------------------------------------------------------------
def test_cli_json_contract(tmp_path, capsys):
    out = tmp_path / "ro"
    argv = ["rollout", "--set", "K_psi=20000", "--set", "C_psi=15", "--load-rule", "--v0-kmh", "144",
            "--decel", "0,10", "--v-end-kmh", "108", "--t-final", "0.6", "--out", str(out), "--json"]
    assert main(argv) == 0
    data = json.loads(capsys.readouterr().out)
    assert set(data) == {"runs", "band_mps"}
    assert len(data["runs"]) == 2
    keys = {"decel_mps2", "max_amplitude_rad", "t_onset_s", "t_decay_s", "v_onset_mps", "v_decay_mps", "status"}
    for run in data["runs"]:
        assert set(run) == keys and run["status"] == "ok"
        assert run["t_onset_s"] is None or isinstance(run["t_onset_s"], float)
    assert [r["decel_mps2"] for r in data["runs"]] == [0.0, 10.0]
    # The whole frozen-speed band (its Hopf edges), not only the 30-40 m/s the run passes through.
    assert len(data["band_mps"]) == 1 and data["band_mps"][0] == pytest.approx([10.25, 58.30], abs=0.01)
    for name in ("rollout.csv", "rollout.png", "rollout.json", "params.toml"):
        assert (out / name).stat().st_size > 0
    full = json.loads((out / "rollout.json").read_text())
    assert len(full["runs"]) == 2 and full["settings"]["t_final_s"] == 0.6
    # A run that never reaches the threshold gives null onset and decay (strict JSON).
    assert main(argv[:-1] + ["--threshold", "1.0", "--force", "--json"]) == 0
    runs = json.loads(capsys.readouterr().out)["runs"]
    assert all(r["t_onset_s"] is None and r["v_decay_mps"] is None for r in runs)


def _csv(tmp_path, text):
    f = tmp_path / "v.csv"
    f.write_text(text)
    return str(f)


@pytest.mark.parametrize("extra,match", [
    (["--v-end-kmh", "-5"], "--v-end-kmh"),
    (["--decel", "-1"], "--decel"),
    (["--decel", "1,x"], "--decel"),
    (["--decel", "1", "--v-end-kmh", "300"], "--v-end-kmh"),
    (["--accel", "2", "--v-end-kmh", "200", "--t-final", "5"], "--t-final"),
    (["--accel", "2"], "--v-end-kmh"),
    (["--accel", "2", "--decel", "1"], "--accel"),
    (["--threshold", "0"], "--threshold"),
    (["--decel", "0"], "--t-final"),
    (["--model", "somieski", "--decel", "2"], "--v-end-kmh"),
    (["--speed-profile", "CSV:t,V\n0,10\n2,20\n1,5\n"], "--speed-profile"),
    (["--speed-profile", "CSV:0,10\n1,-3\n"], "--speed-profile"),
    (["--speed-profile", "CSV:0,10\n1,5\n", "--t-final", "3"], "--t-final"),
    (["--speed-profile", "CSV:0,10\n1,5\n", "--decel", "1"], "--decel"),
    (["--chunk-size", "0"], "--chunk-size"),
    (["--devices", "0"], "--devices"),
    (["--devices", "99"], "--devices"),
])
def test_cli_bad_input_refused_before_any_solve(tmp_path, capsys, extra, match):
    extra = [(_csv(tmp_path, e[4:]) if e.startswith("CSV:") else e) for e in extra]
    out = tmp_path / "out"
    rc = main(["rollout", "--out", str(out)] + extra)
    err = capsys.readouterr().err
    assert rc == 2 and match in err and "Traceback" not in err, err
    assert not out.exists()  # refused before the output directory was made


# ----- gradients and damper tuning ---------------------------------------------------------------
SHORT = dict(t_final=0.8, psi0=0.02, rtol=1e-10, atol=1e-13)
"""A short decelerating run (40 -> 31 m/s at 15 m/s^2) of the standard shimmying gear, still growing."""


@pytest.mark.slow  # kept out of the default run (under 10 minutes)
def test_peak_gradient_matches_central_differences():
    p = sj.NLG5Params.from_dict(STANDARD)
    prof = sj.linear_speed(40.0, decel=15.0, v_end=31.0)
    g = sj.peak_gradient(p, prof, wrt=("C_psi", "K_psi", "sigma"), **SHORT)
    assert g.status.tolist() == [[0]]
    for j, key in enumerate(g.wrt):
        x = float(getattr(p, key))
        h = 1e-4 * x
        up = sj.rollout(p.replace(**{key: x + h}), prof, **SHORT).max_amplitude_rad[0, 0, 0]
        dn = sj.rollout(p.replace(**{key: x - h}), prof, **SHORT).max_amplitude_rad[0, 0, 0]
        fd = (up - dn) / (2 * h)
        assert g.gradient[0, 0, j] == pytest.approx(fd, rel=1e-4), (key, g.gradient[0, 0, j], fd)
    assert g.peak_rad[0, 0] == pytest.approx(sj.rollout(p, prof, **SHORT).max_amplitude_rad[0, 0, 0], rel=1e-12)


@pytest.mark.slow
def test_tune_damper_rollout_finds_the_smallest_c_psi(capsys):
    p = sj.NLG5Params.from_dict(STANDARD)
    prof = sj.linear_speed(40.0, decel=15.0, v_end=31.0)
    kw = dict(SHORT, rtol=1e-8, atol=1e-11)
    r = sj.tune_damper_rollout(p, prof, 0.05, **kw)
    assert r.converged
    at = sj.rollout(r.params, prof, **kw).max_amplitude_rad[0, 0, 0]
    below = sj.rollout(p.replace(C_psi=r.C_psi * 0.995), prof, **kw).max_amplitude_rad[0, 0, 0]
    assert at <= 0.05 < below  # the bound holds at the answer and fails 0.5 % below it
    argv = ["tune-damper", "--objective", "rollout", "--amplitude", "0.05", "--set", "K_psi=20000", "--set",
            "C_psi=15", "--set", "M_s=750", "--set", f"F_z={750 * 9.81}", "--v0-kmh", "144", "--decel", "15",
            "--v-end-kmh", str(31 * 3.6), "--t-final", "0.8", "--psi0", "0.02", "--rtol", "1e-8", "--atol", "1e-11",
            "--json"]
    assert main(argv) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["converged"] and data["C_psi"] == pytest.approx(r.C_psi, rel=1e-6)
    assert main(argv[:4] + ["0.01"] + argv[5:]) == 2  # below |psi0| = 0.02: refused, naming --amplitude
    assert "--amplitude" in capsys.readouterr().err


@pytest.mark.slow
def test_rollout_study_quick(tmp_path):
    from shimmy_jax.studies import rollout as study

    res = study.run(tmp_path, quick=True)
    f = res.findings
    assert f["all_ok"] and f["onset_inside_band"] and f["onset_speed_falls_with_decel"]
    for name in res.figures:
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # The slowest quick rollout (4 m/s^2) reaches the largest frozen-speed cycle amplitude.
    assert f["runs"][0]["peak_rad"] == pytest.approx(f["max_frozen_cycle_amplitude_rad"], rel=0.02)


# ----- chunks, kept histories, resume and devices -----------------------------------------------
CHUNKED = dict(t_final=0.4, dt_save=2e-3, psi0=0.009, rtol=1e-6, atol=1e-9)
MEASURES = ("max_amplitude_rad", "t_onset_s", "t_decay_s", "v_onset_mps", "v_decay_mps", "above_at_end", "status",
            "num_steps", "t_end_s")


def _six_runs():
    """3 decelerations x 2 dampers of the standard gear: 6 runs, some shimmying, some not."""
    p = sj.NLG5Params.from_dict(STANDARD)
    return p.replace(C_psi=np.array([15.0, 60.0])), sj.linear_speed(40.0, decel=[4.0, 30.0, 60.0], v_end=30.0)


def _assert_same_runs(a, b):
    for f in MEASURES:
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)


def test_chunks_and_kept_histories_leave_every_run_unchanged():
    params, prof = _six_runs()
    whole = sj.rollout(params, prof, chunk_size=6, **CHUNKED)
    assert whole.status.shape == (3, 1, 2) and whole.ok and whole.chunks_computed == 1
    assert whole.kept == tuple((p, 0, s) for p in range(3) for s in range(2))
    assert 0 < np.sum(whole.t_onset_s > 0) < 6  # some runs pass the threshold, some do not
    parts = sj.rollout(params, prof, chunk_size=4, keep=[(2, 0, 1), (0, 0, 0)], **CHUNKED)  # chunks of 4 and 2
    assert parts.chunks_computed == 2
    _assert_same_runs(parts, whole)
    assert parts.kept == ((0, 0, 0), (2, 0, 1)) and parts.ys.shape == (2, whole.ts.size, 9)
    np.testing.assert_array_equal(parts.history(2, 0, 1), whole.history(2, 0, 1))
    np.testing.assert_array_equal(parts.angle[1], whole.angle_history(2, 0, 1))
    with pytest.raises(sj.ArgumentError, match="keep"):
        parts.history(1, 0, 0)
    first = sj.rollout(params, prof, chunk_size=4, keep="first", **CHUNKED)
    assert first.kept == ((0, 0, 0), (1, 0, 0), (2, 0, 0))
    for bad in ("some", [(3, 0, 0)], [(0, 0)], [(0, 0, True)]):
        with pytest.raises(sj.ArgumentError, match="keep"):
            sj.rollout(params, prof, keep=bad, **CHUNKED)
    for bad in (0, 2.5, True):
        with pytest.raises(sj.ArgumentError, match="chunk_size"):
            sj.rollout(params, prof, chunk_size=bad, **CHUNKED)


def test_rollout_resumes_from_its_chunk_store(tmp_path):
    params, prof = _six_runs()
    store = tmp_path / "chunks"
    first = sj.rollout(params, prof, chunk_size=4, out_dir=store, **CHUNKED)
    assert (first.chunks_computed, first.chunks_reused) == (2, 0)
    again = sj.rollout(params, prof, chunk_size=4, out_dir=store, **CHUNKED)
    assert (again.chunks_computed, again.chunks_reused) == (0, 2) and again.compile_s == 0.0
    _assert_same_runs(again, first)
    np.testing.assert_array_equal(again.ys, first.ys)
    (store / "chunk_000001.npz").unlink()  # as an interrupted call leaves it
    (store / "chunk_000000.npz").write_bytes(b"damaged")
    with pytest.warns(RuntimeWarning, match="damaged"):
        third = sj.rollout(params, prof, chunk_size=4, out_dir=store, **CHUNKED)
    assert (third.chunks_computed, third.chunks_reused) == (2, 0)
    _assert_same_runs(third, first)
    with pytest.raises(sj.ArgumentError, match="out_dir") as err:  # another run's store is not mixed in
        sj.rollout(params, prof, chunk_size=4, out_dir=store, **dict(CHUNKED, psi0=0.02))
    assert "psi0_rad" in str(err.value)
    other = sj.rollout(params, prof, chunk_size=4, out_dir=store, overwrite=True, **dict(CHUNKED, psi0=0.02))
    assert other.chunks_computed == 2 and not np.array_equal(other.max_amplitude_rad, first.max_amplitude_rad)
    # The same kept runs, listed in another order or twice, are the same settings (a generator too).
    listed = sj.rollout(params, prof, chunk_size=4, keep=[(1, 0, 0), (0, 0, 1), (1, 0, 0)], out_dir=tmp_path / "k",
                        **CHUNKED)
    again = sj.rollout(params, prof, chunk_size=4, keep=(t for t in [(0, 0, 1), (1, 0, 0)]), out_dir=tmp_path / "k",
                       **CHUNKED)
    assert again.chunks_reused == 2 and again.kept == listed.kept == ((0, 0, 1), (1, 0, 0))
    assert again.settings["keep"] == [[0, 0, 1], [1, 0, 0]]


_DEVICES_SCRIPT = """
import sys
import jax
jax.config.update("jax_num_cpu_devices", 4)
import numpy as np
import shimmy_jax as sj
from reference_nlg5 import TABLE1

p = sj.NLG5Params.from_dict(dict(TABLE1, K_psi=20000.0, C_psi=15.0, M_s=750.0, F_z=750.0 * 9.81))
params = p.replace(C_psi=np.array([15.0, 60.0]))
prof = sj.linear_speed(40.0, decel=[4.0, 30.0, 60.0], v_end=30.0)
kw = dict(t_final=0.4, dt_save=2e-3, psi0=0.009, rtol=1e-6, atol=1e-9, chunk_size=4)
out = {}
for n in (3, 1):  # 3 devices: chunks of 4 runs padded to 6
    r = sj.rollout(params, prof, devices=jax.devices()[:n], out_dir=sys.argv[2] if n == 3 else None, **kw)
    out[f"amp-{n}"], out[f"steps-{n}"], out[f"ys-{n}"] = r.max_amplitude_rad, r.num_steps, r.ys
again = sj.rollout(params, prof, devices=jax.devices()[:2], out_dir=sys.argv[2], **kw)
out["reused"] = np.array([again.chunks_computed, again.chunks_reused])
np.savez(sys.argv[1], **out)
"""


@pytest.mark.slow
def test_rollout_on_several_devices_equals_one_device(run_script):
    """On 3 of 4 CPU devices (a subprocess: the device count is set before JAX starts) every run equals
    the one-device run; chunks stored on 3 devices are reused on 2."""
    z = run_script(_DEVICES_SCRIPT)
    np.testing.assert_array_equal(z["amp-3"], z["amp-1"])
    np.testing.assert_array_equal(z["steps-3"], z["steps-1"])
    np.testing.assert_array_equal(z["ys-3"], z["ys-1"])
    np.testing.assert_array_equal(z["reused"], [0, 2])


_RESUME_ARGV = ["rollout", "--set", "K_psi=20000", "--set", "C_psi=15", "--load-rule", "--v0-kmh", "150",
                "--decel", "4,8,16,32", "--v-end-kmh", "100", "--chunk-size", "1", "--no-progress", "--json"]


@pytest.mark.slow
def test_cli_rollout_interrupted_then_resumed_equals_one_run(tmp_path):
    """SIGINT after the first chunk is saved: exit 130 with the resume hint; the same command again reuses
    the saved chunks and prints the runs of an uninterrupted run."""
    import os
    import signal
    import subprocess
    import sys
    import time
    from pathlib import Path

    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[2]))
    out = tmp_path / "o"
    cmd = [sys.executable, "-m", "shimmy_jax", *_RESUME_ARGV, "--out", str(out)]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        while not (out / "chunks" / "chunk_000000.npz").exists() and time.monotonic() < deadline:
            assert proc.poll() is None, proc.communicate()[1][-2000:]
            time.sleep(0.05)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 130, err[-2000:]
    assert "interrupted" in err and "resume" in err and "Traceback" not in err
    saved = len(list((out / "chunks").glob("chunk_*.npz")))
    assert 1 <= saved < 4
    resumed = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    timing = json.loads((out / "rollout.json").read_text())["timing"]
    assert timing["chunks_reused"] == saved and timing["chunks_computed"] == 4 - saved
    fresh = subprocess.run(cmd[:-1] + [str(tmp_path / "fresh")], env=env, capture_output=True, text=True, timeout=300)
    assert fresh.returncode == 0, fresh.stderr[-2000:]
    assert json.loads(resumed.stdout) == json.loads(fresh.stdout)
