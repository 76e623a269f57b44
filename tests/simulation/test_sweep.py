"""Batched sweeps against single runs, an independent SciPy solve, sharding, resume and failures."""

import json
import math
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import STANDARD_SHIMMY
from reference_nlg5 import TABLE1, rhs
from scipy.integrate import solve_ivp

import shimmy_jax as sj
from shimmy_jax.cli import main

ROOT = Path(__file__).resolve().parents[2]
T_FINAL, WINDOW = 0.6, 0.3  # short runs keep the default test run fast
STRATEGIES = ["fused", "lockstep", "vmap"]


def _window_samples(run, window=WINDOW):
    """psi of a `simulate` result on its final window (the sweep's grid)."""
    mask = run.ts >= run.ts[-1] - window - 1e-12
    return run["psi"][mask]


# ----- amplitude measures -----------------------------------------------------------------------
@pytest.mark.parametrize("f", [10.0, 22.0, 50.0])
def test_steady_amplitude_of_sinusoid(f):
    t = np.arange(0.0, 1.0, 5e-4)
    worst = 0.0
    for phase in np.linspace(0.0, 2 * np.pi, 19):
        x = 0.3 + 0.07 * np.sin(2 * np.pi * f * t + phase)
        worst = max(worst, abs(float(sj.steady_amplitude(jnp.asarray(x), 0.3)) / 0.07 - 1.0))
    assert worst < (2 * np.pi * f * 5e-4) ** 4 / 50 + 1e-12  # the documented bound


def test_smooth_amplitude_of_sinusoid_and_batches():
    t = np.linspace(0.0, 1.0, 2001)  # 20 whole periods
    x = np.stack([0.05 * np.sin(2 * np.pi * 20 * t), 0.1 * np.cos(2 * np.pi * 20 * t) - 0.2])
    got = sj.smooth_amplitude(jnp.asarray(x), jnp.asarray([0.0, -0.2]))
    np.testing.assert_allclose(np.asarray(got), [0.05, 0.1], rtol=1e-12)
    assert bool(jnp.isnan(sj.steady_amplitude(jnp.asarray([0.0, jnp.nan, 1.0, 0.0]))))


def test_smooth_amplitude_gradient_matches_finite_differences(standard_params):
    """d(smooth amplitude)/dK_psi through the solver, against central differences."""
    model = sj.NLG5()
    ts = jnp.linspace(0.2, 0.4, 401)

    def amp(k_psi):
        p = sj.NLG5Params(**{**{k: getattr(standard_params, k) for k in sj.NLG5Params.keys()}, "K_psi": k_psi})
        y0 = model.initial_state(p, 30.0, 1e-3)
        out = sj.solve(
            p, 30.0, sj.FlatRunway(), y0, jnp.concatenate([jnp.zeros(1), ts]), rtol=1e-10, atol=1e-13,
            max_steps=20_000, model=model,
        )
        return sj.smooth_amplitude(out.ys[1:, 0])

    k = jnp.asarray(20000.0)
    g = float(jax.jit(jax.grad(amp))(k))
    h = 1.0
    fd = (float(jax.jit(amp)(k + h)) - float(jax.jit(amp)(k - h))) / (2 * h)
    assert g == pytest.approx(fd, rel=1e-4)
    assert abs(g) > 0


# ----- sweeps against single runs -----------------------------------------------------------------
@pytest.mark.parametrize("strategy", STRATEGIES)
def test_sweep_equals_loop_of_simulate(strategy, standard_params):
    speeds = np.array([5.0, 15.0, 30.0, 70.0])
    res = sj.sweep(standard_params, speeds, t_final=T_FINAL, window=WINDOW, strategy=strategy, progress=False)
    assert res.amplitude_rad.shape == (4, 1) and res.dims == ("speed", "realisation")
    assert np.all(res.status == 0) and np.all(res.t_end_s == pytest.approx(T_FINAL))
    for i, V in enumerate(speeds):
        run = sj.simulate(standard_params, V, t_final=T_FINAL, dt_save=5e-4, rtol=1e-6, atol=1e-9)
        ref = float(sj.steady_amplitude(jnp.asarray(_window_samples(run))))
        smooth = float(sj.smooth_amplitude(jnp.asarray(_window_samples(run))))
        if strategy == "vmap":  # the same adaptive solve, lane by lane
            assert res.amplitude_rad[i, 0] == pytest.approx(ref, rel=1e-9)
            assert res.smooth_amplitude_rad[i, 0] == pytest.approx(smooth, rel=1e-9)
            assert res.num_steps[i, 0] == run.num_steps
        elif strategy == "fused":  # the same Dopri5 and controller, other rounding
            assert res.amplitude_rad[i, 0] == pytest.approx(ref, rel=1e-7)
            assert res.smooth_amplitude_rad[i, 0] == pytest.approx(smooth, rel=1e-7)
            assert abs(res.num_steps[i, 0] - run.num_steps) <= 0.01 * run.num_steps
        else:  # shared steps: equal to the solver's tolerance
            assert res.amplitude_rad[i, 0] == pytest.approx(ref, rel=1e-5, abs=1e-9)
            assert res.num_steps[i, 0] >= run.num_accepted
    assert res.amplitude_rad[2, 0] > 10 * res.amplitude_rad[0, 0]  # 30 m/s is inside the shimmy band


def test_sweep_matches_independent_scipy_solve(standard_params):
    """Ground truth from outside the package: the NumPy right-hand side of reference_nlg5 with
    scipy's DOP853 at rtol 1e-11; its peak |psi| over the window from a 10 us dense grid."""
    V, t_final, window = 30.0, 0.6, 0.3
    p = dict(TABLE1, **STANDARD_SHIMMY, F_z=STANDARD_SHIMMY["M_s"] * 9.81)
    y0 = np.zeros(9)
    y0[0] = 1e-3
    ref = solve_ivp(rhs, (0.0, t_final), y0, method="DOP853", rtol=1e-11, atol=1e-14, args=(p, V),
                    dense_output=True)
    assert ref.success
    dense = ref.sol(np.linspace(t_final - window, t_final, 30001))[0]
    truth = np.max(np.abs(dense))
    res = sj.sweep(standard_params, [V], t_final=t_final, window=window, rtol=1e-10, atol=1e-13, progress=False,
                   strategy="vmap")
    assert res.amplitude_rad[0, 0] == pytest.approx(truth, rel=2e-6)
    assert truth > 3e-3  # growing shimmy, not the decaying initial offset


def test_rough_sweep_equals_simulate_with_same_realisation(standard_params):
    rough = sj.RoughRunway()
    speeds = np.array([20.0, 45.0])
    res = sj.sweep(standard_params, speeds, rough, 2, seed=4, t_final=T_FINAL, window=WINDOW, strategy="vmap",
                   progress=False)
    assert res.amplitude_rad.shape == (2, 2)
    for i, V in enumerate(speeds):
        for r in range(2):
            rw = rough.realise(jax.random.fold_in(jax.random.key(4), r))  # the documented key rule
            run = sj.simulate(standard_params, V, runway=rw, t_final=T_FINAL, dt_save=5e-4, rtol=1e-6, atol=1e-9)
            ref = float(sj.steady_amplitude(jnp.asarray(_window_samples(run))))
            # The sweep reads tabulated realisations (1e-8 in q): equal to the solver's tolerance.
            assert res.amplitude_rad[i, r] == pytest.approx(ref, rel=1e-4)
    assert res.amplitude_rad[0, 0] != res.amplitude_rad[0, 1]


@pytest.mark.slow
def test_same_seed_same_amplitudes_for_any_chunk_size(standard_params):
    """Realisation r's key comes from (seed, r), not from its chunk: the runway is bit-identical
    (tests/simulation/test_runway.py) and independent lanes agree to round-off. (XLA's CPU code for a batch
    of 9 and of 2 lanes differs in vectorisation, which moves the last bit; the same chunk size
    gives bit-identical results, see the resume test.)"""
    kw = dict(seed=3, t_final=T_FINAL, window=WINDOW, progress=False, strategy="vmap")
    a = sj.sweep(standard_params, [20.0, 40.0, 60.0], sj.RoughRunway(), 3, chunk_size=9, **kw)
    b = sj.sweep(standard_params, [20.0, 40.0, 60.0], sj.RoughRunway(), 3, chunk_size=2, **kw)
    np.testing.assert_allclose(a.amplitude_rad, b.amplitude_rad, rtol=1e-12)
    assert len(np.unique(a.amplitude_rad)) == 9


@pytest.mark.slow
def test_lockstep_block_changes_results_only_within_tolerance(standard_params):
    """Lock-step lanes share their steps with the rest of their block: equal to the tolerance."""
    kw = dict(seed=3, t_final=T_FINAL, window=WINDOW, progress=False)
    ref = sj.sweep(standard_params, [20.0, 40.0, 60.0], sj.RoughRunway(), 3, strategy="vmap", **kw)
    for block in (9, 2):  # one block of all 9 lanes; five blocks of 2, the last padded
        c = sj.sweep(standard_params, [20.0, 40.0, 60.0], sj.RoughRunway(), 3, strategy="lockstep",
                     lockstep_block=block, **kw)
        assert c.settings["lockstep_block"] == block
        np.testing.assert_allclose(c.amplitude_rad, ref.amplitude_rad, rtol=1e-5)


@pytest.mark.parametrize("strategy", STRATEGIES)
def test_failed_lanes_are_reported_and_the_rest_kept(strategy, standard_params):
    """A softening tire (c3 < 0) diverges; in the same batch the normal tire runs on."""
    params = standard_params.replace(c3=np.array([3.25e6, -3.25e6]))
    res = sj.sweep(params, [30.0], psi0=0.05, t_final=T_FINAL, window=WINDOW, strategy=strategy, progress=False)
    assert res.amplitude_rad.shape == (1, 1, 2) and res.dims == ("speed", "realisation", "param0")
    assert list(res.status_names[0, 0]) == ["ok", "diverged"]
    assert np.isnan(res.amplitude_rad[0, 0, 1]) and np.isnan(res.smooth_amplitude_rad[0, 0, 1])
    assert 0.1 < res.t_end_s[0, 0, 1] < 0.5  # simulate stops at 0.274 s
    assert res.failures() == [((0, 0, 1), "diverged", pytest.approx(res.t_end_s[0, 0, 1]))]
    alone = sj.sweep(standard_params, [30.0], psi0=0.05, t_final=T_FINAL, window=WINDOW, strategy="vmap",
                     progress=False)
    assert res.amplitude_rad[0, 0, 0] == pytest.approx(alone.amplitude_rad[0, 0], rel=1e-5)
    json_obj = res.to_json_dict()
    assert json_obj["status"] == [[["ok", "diverged"]]] and json_obj["amplitude_rad"][0][0][1] is None


def test_step_limit_is_reported(standard_params):
    res = sj.sweep(standard_params, [10.0, 30.0], t_final=T_FINAL, window=WINDOW, max_steps=50, progress=False)
    assert list(res.status_names[:, 0]) == ["max_steps", "max_steps"]
    assert np.all(np.isnan(res.amplitude_rad)) and np.all(res.t_end_s < T_FINAL)


@pytest.mark.slow
def test_keep_returns_full_trajectories(standard_params):
    res = sj.sweep(standard_params, [15.0, 30.0], t_final=T_FINAL, window=WINDOW, keep=[(1, 0)], progress=False)
    traj = res.trajectories[(1, 0)]
    assert traj["status"] == "ok" and traj["ys"].shape == (traj["ts"].size, 9)
    psi = traj["ys"][traj["ts"] >= T_FINAL - WINDOW, 0]
    # The kept trajectory is saved every 1 ms, the window samples every 0.5 ms: both refined.
    assert float(sj.steady_amplitude(jnp.asarray(psi))) == pytest.approx(res.amplitude_rad[1, 0], rel=1e-4)


@pytest.mark.slow
def test_keep_picks_the_parameter_set_asked_for(standard_params):
    params = standard_params.replace(C_psi=np.array([15.0, 60.0]))  # shimmies; well damped
    res = sj.sweep(params, [30.0], t_final=T_FINAL, window=WINDOW, keep=[(0, 0, 0), (0, 0, 1)], progress=False)
    for j in (0, 1):
        traj = res.trajectories[(0, 0, j)]
        psi = traj["ys"][traj["ts"] >= T_FINAL - WINDOW, 0]
        assert float(sj.steady_amplitude(jnp.asarray(psi))) == pytest.approx(res.amplitude_rad[0, 0, j], rel=1e-4)
    assert res.amplitude_rad[0, 0, 0] > 10 * res.amplitude_rad[0, 0, 1]


@pytest.mark.parametrize("keep", [[(0, 0, 2)], [(0, 0, 0, 0)], [(0, 1.0)], [(0, True)], [(0,)], [5]])
def test_bad_keep_is_refused_before_any_work(keep, standard_params, monkeypatch):
    params = standard_params.replace(C_psi=np.array([15.0, 60.0]))

    def solved(*args):
        raise AssertionError("a chunk was solved before keep was checked")

    monkeypatch.setattr(sj.simulation.sweep._run, "_fetch", solved)
    with pytest.raises(sj.ArgumentError, match="keep"):
        sj.sweep(params, [30.0], t_final=T_FINAL, window=WINDOW, keep=keep, progress=False)


@pytest.mark.parametrize("kw,match", [
    (dict(speeds=[-1.0]), "speeds"), (dict(realisations=2), "realisations"), (dict(window=1.0), "window"),
    (dict(strategy="fast"), "strategy"), (dict(seed=-1), "seed"), (dict(chunk_size=0), "chunk_size"),
    (dict(rtol=0.0), "rtol"), (dict(runway_dx=0.0, runway=sj.RoughRunway()), "runway_dx"),
    (dict(keep=[(5, 0)]), "keep"), (dict(params=sj.NLG5Params.defaults(), model="nlg5"), "model"),
])
def test_bad_arguments_name_the_argument(kw, match, standard_params):
    args = dict(params=standard_params, speeds=[10.0], t_final=T_FINAL, window=WINDOW, progress=False)
    args.update(kw)
    with pytest.raises(sj.ArgumentError, match=match):
        sj.sweep(**args)


def test_measured_runway_must_cover_the_run(standard_params):
    rw = sj.MeasuredRunway.from_arrays([0.0, 5.0, 10.0], [0.0, 0.01, 0.0])
    with pytest.raises(sj.ArgumentError, match=r"covering 0..18 m"):
        sj.sweep(standard_params, [30.0], rw, t_final=T_FINAL, window=WINDOW, progress=False)


# ----- chunks on disk: resume -------------------------------------------------------------------
_RESUME_SCRIPT = textwrap.dedent("""
    import sys, numpy as np, shimmy_jax as sj
    p = sj.NLG5Params.defaults().replace(K_psi=20000.0, C_psi=15.0, M_s=750.0).with_load_rule()
    sj.sweep(p, np.linspace(5.0, 60.0, 16), sj.RoughRunway(), 2, seed=1, t_final=0.6, window=0.3,
             chunk_size=2, block=2, out_dir=sys.argv[1], progress=False)
""")


def _resume_args(out_dir=None):
    return dict(params=sj.NLG5Params.defaults().replace(**STANDARD_SHIMMY).with_load_rule(),
                speeds=np.linspace(5.0, 60.0, 16), runway=sj.RoughRunway(), realisations=2, seed=1,
                t_final=0.6, window=0.3, chunk_size=2, block=2, out_dir=out_dir, progress=False)


@pytest.mark.slow  # kept out of the default run (under 10 minutes)
def test_resume_after_kill_equals_uninterrupted_run(tmp_path):
    out = tmp_path / "chunks"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    log = tmp_path / "stderr.txt"
    with log.open("wb") as err:
        proc = subprocess.Popen([sys.executable, "-c", _RESUME_SCRIPT, str(out)], env=env,
                                stdout=subprocess.DEVNULL, stderr=err)
    try:
        deadline = time.monotonic() + 240
        while len(list(out.glob("chunk_*.npz"))) < 3:
            assert proc.poll() is None, log.read_text()
            assert time.monotonic() < deadline, "the sweep wrote no chunks"
            time.sleep(0.01)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    before = {p.name: p.stat().st_mtime_ns for p in out.glob("chunk_*.npz")}
    assert 3 <= len(before) < 16, f"killed too late to test resuming ({len(before)} of 16 chunks)"
    resumed = sj.sweep(**_resume_args(out))
    assert len(list(out.glob("chunk_*.npz"))) == 16
    assert not list(out.glob(".*.tmp"))
    for name, mtime in before.items():  # finished chunks were read back, not recomputed
        assert (out / name).stat().st_mtime_ns == mtime
    fresh = sj.sweep(**_resume_args(None))
    np.testing.assert_array_equal(resumed.amplitude_rad, fresh.amplitude_rad)
    np.testing.assert_array_equal(resumed.status, fresh.status)
    np.testing.assert_array_equal(resumed.num_steps, fresh.num_steps)
    # A finished sweep read back from disk: nothing left to run.
    again = sj.sweep(**_resume_args(out))
    np.testing.assert_array_equal(again.amplitude_rad, fresh.amplitude_rad)


def test_resume_refuses_other_settings(tmp_path, standard_params):
    kw = dict(t_final=T_FINAL, window=WINDOW, progress=False, out_dir=tmp_path / "c")
    sj.sweep(standard_params, [10.0, 20.0], **kw)
    with pytest.raises(sj.ArgumentError, match="different settings:.*rtol"):
        sj.sweep(standard_params, [10.0, 20.0], rtol=1e-7, **kw)
    with pytest.raises(sj.ArgumentError, match="params"):
        sj.sweep(standard_params.replace(K_psi=21000.0), [10.0, 20.0], **kw)
    with pytest.raises(sj.ArgumentError, match="speed"):
        sj.sweep(standard_params, [10.0, 25.0], **kw)


# ----- several devices ----------------------------------------------------------------------------
_SHARD_SCRIPT = textwrap.dedent("""
    import json, sys, jax, numpy as np, shimmy_jax as sj
    assert len(jax.devices()) == 4, jax.devices()
    p = sj.NLG5Params.defaults().replace(K_psi=20000.0, C_psi=15.0, M_s=750.0).with_load_rule()
    out = {}
    for strategy in sys.argv[1:]:
        block = {"lockstep": dict(lockstep_block=2), "fused": dict(block=2)}.get(strategy, {})  # four blocks
        for devices in (jax.devices(), jax.devices()[:1]):
            r = sj.sweep(p, [10.0, 25.0, 40.0, 55.0], sj.RoughRunway(), 2, seed=2, t_final=0.6, window=0.3,
                         strategy=strategy, devices=devices, progress=False, **block)
            out[f"{strategy}-{len(devices)}"] = r.amplitude_rad.tolist()
    print(json.dumps(out))
""")


@pytest.mark.parametrize("strategy", ["fused", pytest.param("lockstep", marks=pytest.mark.slow),
                                      pytest.param("vmap", marks=pytest.mark.slow)])
def test_sharded_sweep_equals_unsharded(strategy):
    """Four CPU devices in a subprocess (XLA_FLAGS must be set before JAX starts)."""
    env = dict(os.environ, PYTHONPATH=str(ROOT), XLA_FLAGS="--xla_force_host_platform_device_count=4")
    done = subprocess.run([sys.executable, "-c", _SHARD_SCRIPT, strategy], env=env, capture_output=True,
                          text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    out = json.loads(done.stdout.strip().splitlines()[-1])
    sharded, single = np.array(out[f"{strategy}-4"]), np.array(out[f"{strategy}-1"])
    np.testing.assert_array_equal(sharded, single)
    assert np.all(np.isfinite(sharded)) and sharded.shape == (4, 2)


# ----- command line -------------------------------------------------------------------------------
def test_cli_sweep_json_and_files(tmp_path, capsys):
    out = tmp_path / "sweep"
    argv = ["sweep", "--set", "K_psi=20000", "--set", "C_psi=15", "--load-rule", "--v-min", "5", "--v-max", "40",
            "--n-v", "3", "--runway", "rough", "--realisations", "2", "--seed", "0", "--t-final", "0.6",
            "--window", "0.3", "--out", str(out), "--json", "--no-progress"]
    assert main(argv) == 0
    stdout = capsys.readouterr().out
    data = json.loads(stdout)  # one JSON object and nothing else
    assert stdout.count("\n") == 1
    assert set(data) == {"speeds_mps", "amplitude_rad", "status", "timing", "steps"}
    assert data["speeds_mps"] == [5.0, 22.5, 40.0]
    assert np.array(data["amplitude_rad"]).shape == (3, 2) and data["status"] == [["ok", "ok"]] * 3
    assert set(data["timing"]) == {"compile_s", "run_s"} and data["timing"]["run_s"] > 0
    assert data["steps"]["max"] >= data["steps"]["mean"] > 0
    for name in ("amplitudes.csv", "sweep.json", "amplitude_vs_speed.png", "params.toml"):
        assert (out / name).stat().st_size > 0
    rows = (out / "amplitudes.csv").read_text().splitlines()
    assert rows[0].startswith("speed [m/s],speed [km/h],realisation,amplitude [rad]") and len(rows) == 7
    assert float(rows[3].split(",")[3]) == pytest.approx(data["amplitude_rad"][1][0], rel=1e-15)
    full = json.loads((out / "sweep.json").read_text())
    assert full["settings"]["seed"] == 0 and full["settings"]["runway"]["kind"] == "rough"
    assert main(argv) == 2  # refuses to overwrite
    assert "--force" in capsys.readouterr().err


@pytest.mark.parametrize("extra,match", [
    (["--v-min", "50", "--v-max", "10"], "--v-max"),
    (["--runway", "flat", "--realisations", "3"], "realisations"),
    (["--runway", "measured"], "--profile"),
    (["--window", "5"], "window"),
    (["--set", "K_psy=1"], "did you mean"),
])
def test_cli_sweep_errors_are_one_line(tmp_path, capsys, extra, match):
    rc = main(["sweep", "--n-v", "2", "--t-final", "0.6", "--window", "0.3", "--out", str(tmp_path / "o")] + extra)
    err = capsys.readouterr().err.strip()
    assert rc == 2 and match in err and len(err.splitlines()) == 1 and "Traceback" not in err


@pytest.mark.slow
def test_cli_sweep_resumes_and_refuses_changed_settings(tmp_path, capsys):
    out = tmp_path / "s"
    base = ["sweep", "--n-v", "2", "--v-min", "10", "--v-max", "20", "--t-final", "0.6", "--window", "0.3",
            "--out", str(out), "--no-progress"]
    assert main(base) == 0
    for name in ("amplitudes.csv", "sweep.json", "amplitude_vs_speed.png", "params.toml"):
        (out / name).unlink()  # as if interrupted after the chunks were written
    assert main(base) == 0
    capsys.readouterr()
    for name in ("amplitudes.csv", "sweep.json", "amplitude_vs_speed.png", "params.toml"):
        (out / name).unlink()
    assert main(base[:-1] + ["--rtol", "1e-7", "--no-progress"]) == 2  # (--seed would be refused: a flat runway)
    err = capsys.readouterr().err
    assert "--out" in err and "rtol" in err and "--force" in err
    assert main(base + ["--rtol", "1e-7", "--force"]) == 0
    assert math.isfinite(json.loads((out / "sweep.json").read_text())["settings"]["rtol"])


_DISTRIBUTED_SCRIPT = textwrap.dedent("""
    import json, sys, jax
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(coordinator_address=sys.argv[1], num_processes=2, process_id=int(sys.argv[2]))
    import shimmy_jax as sj
    assert len(jax.devices()) == 2 and len(jax.local_devices()) == 1
    p = sj.NLG5Params.defaults().replace(K_psi=20000.0, C_psi=15.0, M_s=750.0).with_load_rule()
    r = sj.sweep(p, [10.0, 25.0, 40.0, 55.0], sj.RoughRunway(), 2, seed=2, t_final=0.6, window=0.3,
                 out_dir=sys.argv[3], progress=False)
    print(json.dumps(r.amplitude_rad.tolist()))
""")


@pytest.mark.slow
def test_two_processes_with_jax_distributed_equal_one(tmp_path, standard_params):
    """Two processes on this machine, one CPU device each, joined by jax.distributed (gloo)."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    env.pop("XLA_FLAGS", None)
    out = tmp_path / "chunks"
    logs = [tmp_path / f"p{i}.txt" for i in range(2)]
    procs = []
    for i in range(2):
        with logs[i].open("w") as fh:
            procs.append(subprocess.Popen([sys.executable, "-c", _DISTRIBUTED_SCRIPT, f"127.0.0.1:{port}", str(i),
                                           str(out)], env=env, stdout=fh, stderr=subprocess.STDOUT))
    try:
        codes = [p.wait(timeout=300) for p in procs]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
    assert codes == [0, 0], [log.read_text()[-2000:] for log in logs]
    single = sj.sweep(standard_params, [10.0, 25.0, 40.0, 55.0], sj.RoughRunway(), 2, seed=2, t_final=0.6,
                      window=0.3, progress=False)
    for log in logs:
        got = np.array(json.loads([ln for ln in log.read_text().splitlines() if ln.startswith("[[")][-1]))
        np.testing.assert_array_equal(got, single.amplitude_rad)
    assert sorted(p.name for p in out.iterdir() if p.name != ".sweep.lock") == ["chunk_000000.npz", "sweep_meta.json"]
