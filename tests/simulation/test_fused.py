"""The fused sweep strategy against Diffrax: step counts, amplitudes, failures, devices, CLI, interrupts.

`strategy="fused"` (shimmy_jax.simulation.sweep._fused and ._lanes) re-implements Diffrax's Dopri5 and
PIDController step rule for many lanes in one `lax.while_loop`. Diffrax stays the judge: the
contract is that every fused lane agrees with `diffrax.diffeqsolve` of the same lane, step counts
within 1 % and amplitudes within 1e-7 relative, for every registered model, on flat and rough
runways. The reference is the "vmap" strategy (diffeqsolve under jax.vmap), and for one lane a
direct `diffeqsolve` written out here. Runs are short (t_final 0.4-1.2 s) so that the default
test run stays fast; each model's speeds put one lane inside its shimmy band and one outside.
"""

import functools
import json
import os
import re
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import diffrax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import STANDARD_SHIMMY

import shimmy_jax as sj
from shimmy_jax.cli import main
from shimmy_jax.simulation._metrics import window_grid
from shimmy_jax.simulation.sweep._store import _acquire_lock

ROOT = Path(__file__).resolve().parents[2]
PSI0 = 1e-3  # the sweep's default initial displacement, rad
STEP_RTOL, AMP_RTOL = 0.01, 1e-7  # the contract: steps within 1 %, amplitudes within 1e-7 relative
SEED = 5


def _nlg5_params():
    return sj.NLG5Params.defaults().replace(**STANDARD_SHIMMY).with_load_rule()


# name: (model, params, speeds m/s, t_final s, index of a lane in the shimmy band, index of a stable lane,
#        amplitude above which the band lane counts as growing, below which the stable one decays; x PSI0)
CASES = {
    # The standard shimmying case: unstable around 30 m/s (tests/simulation/test_sweep.py), stable at 70 m/s.
    "nlg5": (sj.NLG5, _nlg5_params, [10.0, 30.0, 70.0], 0.5, 1, 2, 5.0, 1.0),
    # Model S: shimmy between 49.8 and 217 m/s (docs/models.md); V > 0 only.
    "somieski": (sj.Somieski, sj.SomieskiParams.defaults, [30.0, 100.0, 250.0], 0.4, 1, 0, 5.0, 0.5),
    # Model T7: shimmy between 9.8 and 55.8 m/s; its torsion mode grows slowly (about x1.3 per
    # second at 20 m/s), hence the longer run (about 300 steps per lane: cheap).
    "thota7": (sj.Thota7, sj.Thota7Params.defaults, [5.0, 20.0, 70.0], 1.2, 1, 0, 1.2, 0.8),
}
RUNWAYS = {"flat": (sj.FlatRunway, 1), "rough": (sj.RoughRunway, 2)}


@functools.cache
def _pair(name: str, runway: str):
    """The same sweep with the fused strategy and with the vmap reference (cached: later tests reuse it)."""
    model_cls, params, speeds, t_final, *_ = CASES[name]
    rw_cls, realisations = RUNWAYS[runway]
    kw = dict(model=model_cls(), seed=SEED, t_final=t_final, window=t_final / 2, progress=False)
    return tuple(sj.sweep(params(), speeds, rw_cls(), realisations, strategy=s, **kw) for s in ("fused", "vmap"))


def _worst(fused, ref) -> dict:
    """The largest relative differences of step counts and amplitudes over all lanes."""
    def rel(a, b):
        return float(np.max(np.abs(a / b - 1.0)))

    return dict(steps=rel(fused.num_steps, ref.num_steps), amplitude=rel(fused.amplitude_rad, ref.amplitude_rad),
                smooth=rel(fused.smooth_amplitude_rad, ref.smooth_amplitude_rad))


# ----- 1. fused against diffeqsolve under vmap, every model and runway --------------------------------
@pytest.mark.parametrize("runway", list(RUNWAYS))
@pytest.mark.parametrize("name", list(CASES))
def test_fused_agrees_with_diffrax_vmap(name, runway):
    """Every lane: same status, step count within 1 %, both amplitude measures within 1e-7.

    The contract of the fused strategy (it is Diffrax's Dopri5 and PID controller step for step, so
    only rounding may differ). On the flat runway the speeds are checked to cover a growing lane
    (inside the shimmy band) and a decaying one, so that both regimes are compared."""
    fused, ref = _pair(name, runway)
    *_, band, stable, grows, decays = CASES[name]
    assert fused.settings["strategy"] == "fused" and ref.settings["strategy"] == "vmap"
    np.testing.assert_array_equal(fused.status, ref.status)
    assert np.all(fused.status == 0), fused.failures()
    worst = _worst(fused, ref)
    assert worst["steps"] <= STEP_RTOL, (worst, fused.num_steps.ravel(), ref.num_steps.ravel())
    assert worst["amplitude"] <= AMP_RTOL, (worst, fused.amplitude_rad.ravel(), ref.amplitude_rad.ravel())
    assert worst["smooth"] <= AMP_RTOL, worst
    if runway == "flat":
        assert ref.amplitude_rad[band, 0] > grows * PSI0  # inside the band: grown from psi0
        assert ref.amplitude_rad[stable, 0] < decays * PSI0  # outside: decayed
    elif name == "nlg5":  # the only model with vertical dynamics: the realisations really differ
        assert np.all(ref.amplitude_rad[:, 0] != ref.amplitude_rad[:, 1])


# ----- 2. one lane against a direct diffeqsolve ------------------------------------------------------
def test_fused_lane_matches_direct_diffeqsolve():
    """An nlg5 lane in the shimmy band against `diffeqsolve` written out here (Dopri5, dt0=None,
    PIDController(rtol, atol), SaveAt on the window grid) and the package's amplitude measures on
    its psi samples; independent of the sweep's code paths, so it also checks the vmap reference."""
    model_cls, params, speeds, t_final, band, *_ = CASES["nlg5"]
    model, p, V = model_cls(), params(), speeds[band]
    ts = window_grid(t_final, t_final / 2, 5e-4)
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(model.vector_field), diffrax.Dopri5(), t0=0.0, t1=t_final, dt0=None,
        y0=model.initial_state(p, V, PSI0), args=(p, V, sj.FlatRunway()), saveat=diffrax.SaveAt(ts=jnp.asarray(ts)),
        stepsize_controller=diffrax.PIDController(rtol=1e-6, atol=1e-9), max_steps=100_000)
    i = model.index(model.angle)
    eq = model.equilibrium(p, V)[i]
    amp = float(sj.steady_amplitude(sol.ys[:, i], eq))
    smooth = float(sj.smooth_amplitude(sol.ys[:, i], eq))
    steps = int(sol.stats["num_steps"])
    fused, ref = _pair("nlg5", "flat")
    assert abs(int(fused.num_steps[band, 0]) - steps) <= STEP_RTOL * steps
    assert fused.amplitude_rad[band, 0] == pytest.approx(amp, rel=AMP_RTOL)
    assert fused.smooth_amplitude_rad[band, 0] == pytest.approx(smooth, rel=AMP_RTOL)
    # The reference strategy is this very solve (other compiled code, the same steps).
    assert int(ref.num_steps[band, 0]) == steps
    assert ref.amplitude_rad[band, 0] == pytest.approx(amp, rel=1e-12)
    assert amp > 5 * PSI0


# ----- 3. failures -----------------------------------------------------------------------------------
def test_fused_diverging_lane_reported_like_vmap():
    """A softening tire (c3 < 0) leaves the bounds; the fused lane says "diverged" and stops where
    the diffeqsolve lane's event stops it, while the normal tire in the same batch runs on."""
    params = _nlg5_params().replace(c3=np.array([3.25e6, -3.25e6]))
    kw = dict(psi0=0.05, t_final=0.5, window=0.25, progress=False)
    fused = sj.sweep(params, [30.0], strategy="fused", **kw)
    ref = sj.sweep(params, [30.0], strategy="vmap", **kw)
    for res in (fused, ref):
        assert list(res.status_names[0, 0]) == ["ok", "diverged"]
        assert np.isnan(res.amplitude_rad[0, 0, 1]) and np.isnan(res.smooth_amplitude_rad[0, 0, 1])
    t_fused, t_ref = fused.t_end_s[0, 0, 1], ref.t_end_s[0, 0, 1]
    assert 0.1 < t_ref < 0.45
    assert t_fused == pytest.approx(t_ref, rel=1e-3)  # within about one step (measured: 6e-10 apart)
    assert fused.failures() == [((0, 0, 1), "diverged", pytest.approx(t_fused))]
    assert np.all(np.abs(fused.num_steps / ref.num_steps - 1) <= STEP_RTOL)
    assert fused.amplitude_rad[0, 0, 0] == pytest.approx(ref.amplitude_rad[0, 0, 0], rel=AMP_RTOL)


_NAN_LIMIT = 3e-3  # rad: 3 psi0


class _NaNBeyond(sj.NLG5):
    """The standard gear with a vector field that is NaN wherever |psi| > _NAN_LIMIT (not defined there)."""

    def vector_field(self, t, y, args):
        return jnp.where(jnp.abs(y[0]) > _NAN_LIMIT, jnp.nan, super().vector_field(t, y, args))


def test_fused_rejects_and_shrinks_steps_into_nan_like_diffrax():
    """A trial step whose stages meet NaN is rejected and shrunk (Diffrax: NaN error -> inf), per lane.

    The lane in the shimmy band grows towards |psi| = 3 psi0, where the field is NaN: from then on
    every step that reaches past it is rejected and shrunk, so the lane creeps up to the edge until
    the step limit, as the Diffrax lane does (the same steps, time reached and status). The decaying
    lane of the same block never meets the NaN region and finishes with Diffrax's amplitude."""
    kw = dict(model=_NaNBeyond(), t_final=0.5, window=0.25, max_steps=6000, progress=False)
    fused = sj.sweep(_nlg5_params(), [30.0, 70.0], strategy="fused", **kw)
    ref = sj.sweep(_nlg5_params(), [30.0, 70.0], strategy="vmap", **kw)
    for res in (fused, ref):
        assert list(res.status_names[:, 0]) == ["max_steps", "ok"]
    np.testing.assert_array_equal(fused.num_steps, ref.num_steps)
    stuck = fused.t_end_s[0, 0]
    assert 0.1 < stuck < 0.45 and stuck == pytest.approx(ref.t_end_s[0, 0], rel=1e-9)
    assert fused.num_rejected[0, 0] > 100  # the edge was met: many rejected steps
    assert abs(int(fused.num_rejected[0, 0]) - int(ref.num_rejected[0, 0])) <= STEP_RTOL * fused.num_steps[0, 0]
    assert fused.amplitude_rad[1, 0] == pytest.approx(ref.amplitude_rad[1, 0], rel=AMP_RTOL)


def test_fused_step_limit_reported_for_every_lane():
    """max_steps=50 stops every lane after exactly 50 steps, as "max_steps", with NaN amplitudes."""
    _, params, speeds, t_final, *_ = CASES["nlg5"]
    res = sj.sweep(params(), speeds, t_final=t_final, window=t_final / 2, max_steps=50, strategy="fused",
                   progress=False)
    assert list(res.status_names[:, 0]) == ["max_steps"] * len(speeds)
    assert np.all(np.isnan(res.amplitude_rad)) and np.all(np.isnan(res.smooth_amplitude_rad))
    assert np.all(res.num_steps == 50) and np.all(res.t_end_s < t_final)


def test_fused_parameter_batch_equals_separate_sweeps():
    """A batch of 3 K_psi values: each set's lanes take the steps of a sweep of that set alone.

    Lanes never share a step, so a lane does not depend on the other lanes of its block. The
    compiled programs differ, though (in the batch every lane carries its own parameters, alone the
    lanes share one set, whose derived constants are computed once), so XLA may round differently:
    equal steps and statuses, amplitudes to 1e-12 (measured: 1e-14)."""
    _, params, speeds, t_final, *_ = CASES["nlg5"]
    k_psi = np.array([15000.0, 20000.0, 60000.0])
    kw = dict(t_final=t_final, window=t_final / 2, strategy="fused", progress=False)
    batch = sj.sweep(params().replace(K_psi=k_psi), speeds, **kw)
    assert batch.amplitude_rad.shape == (len(speeds), 1, 3)
    for j, k in enumerate(k_psi):
        alone = sj.sweep(params().replace(K_psi=float(k)), speeds, **kw)
        for field in ("status", "num_steps", "num_rejected"):
            np.testing.assert_array_equal(getattr(batch, field)[..., j], getattr(alone, field),
                                          err_msg=f"K_psi = {k}: {field}")
        for field in ("amplitude_rad", "smooth_amplitude_rad", "t_end_s"):
            np.testing.assert_allclose(getattr(batch, field)[..., j], getattr(alone, field), rtol=1e-12,
                                       err_msg=f"K_psi = {k}: {field}")


# ----- 4. several devices ----------------------------------------------------------------------------
_DEVICES_SCRIPT = textwrap.dedent("""
    import sys
    import jax
    jax.config.update("jax_num_cpu_devices", 4)
    import numpy as np
    import shimmy_jax as sj
    assert len(jax.devices()) == 4, jax.devices()
    p = sj.NLG5Params.defaults().replace(K_psi=20000.0, C_psi=15.0, M_s=750.0).with_load_rule()
    out = {}
    for devices in (jax.devices(), jax.devices()[:1]):
        r = sj.sweep(p, [10.0, 25.0, 40.0, 55.0], sj.RoughRunway(), 2, seed=2, t_final=0.4, window=0.2,
                     strategy="fused", block=2, devices=devices, progress=False)
        for f in ("amplitude_rad", "smooth_amplitude_rad", "status", "t_end_s", "num_steps", "num_rejected"):
            out[f"{f}-{len(devices)}"] = getattr(r, f)
        for strategy in ("vmap", "lockstep"):  # 3 lanes on 4 devices: padded to a whole number per device
            r = sj.sweep(p, [10.0, 25.0, 40.0], t_final=0.3, window=0.15, strategy=strategy, devices=devices,
                         progress=False)
            out[f"{strategy}-{len(devices)}"] = r.amplitude_rad
    np.savez(sys.argv[1], **out)
""")


@pytest.mark.slow  # kept out of the default run (under 10 minutes)
def test_fused_bit_identical_on_four_devices_and_one(tmp_path):
    """Four CPU devices (jax_num_cpu_devices, set before JAX starts: a subprocess), four blocks of
    2 lanes on a rough runway: every field has the same bits as on one device. The Diffrax strategies
    run, with 3 lanes on 4 devices (a lane count the devices do not divide), and agree to rounding."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    env.pop("XLA_FLAGS", None)
    path = tmp_path / "out.npz"
    done = subprocess.run([sys.executable, "-c", _DEVICES_SCRIPT, str(path)], env=env, capture_output=True,
                          text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    with np.load(path) as z:
        for f in ("amplitude_rad", "smooth_amplitude_rad", "status", "t_end_s", "num_steps", "num_rejected"):
            np.testing.assert_array_equal(z[f"{f}-4"], z[f"{f}-1"], err_msg=f)
        assert z["amplitude_rad-4"].shape == (4, 2) and np.all(np.isfinite(z["amplitude_rad-4"]))
        assert np.all(z["status-4"] == 0)
        for strategy in ("vmap", "lockstep"):  # one solve per chunk: its width sets XLA's code, hence the last bits
            np.testing.assert_allclose(z[f"{strategy}-4"], z[f"{strategy}-1"], rtol=1e-12, err_msg=strategy)
            assert z[f"{strategy}-4"].shape == (3, 1) and np.all(np.isfinite(z[f"{strategy}-4"]))


# ----- 5. command line -------------------------------------------------------------------------------
def _cli_args(out, *extra):
    return ["sweep", "--n-v", "3", "--t-final", "0.3", "--window", "0.15", "--out", str(out), "--no-cache",
            "--no-progress", *extra]


def test_cli_fused_strategy(tmp_path, capsys):
    """`--strategy fused` runs, and sweep.json's settings record the strategy and its block."""
    out = tmp_path / "s"
    assert main(_cli_args(out, "--strategy", "fused")) == 0
    capsys.readouterr()
    data = json.loads((out / "sweep.json").read_text())
    assert data["settings"]["strategy"] == "fused" and data["settings"]["block"] >= 3  # one block holds all
    assert data["status"] == [["ok"]] * 3 and all(a[0] > 0 for a in data["amplitude_rad"])
    assert sorted(p.name for p in (out / "chunks").glob("chunk_*.npz")) == ["chunk_000000.npz"]


@pytest.mark.parametrize("value", ["0", "-1", "1.5", "abc"])
def test_cli_bad_devices_refused_before_solving(tmp_path, capsys, monkeypatch, value):
    """A --devices that is not an integer >= 1 exits 2 with one line naming --devices; no sweep starts."""
    def solved(*args, **kwargs):
        raise AssertionError("a sweep started before --devices was checked")

    monkeypatch.setattr(sj.simulation.sweep._sweep, "sweep", solved)
    out = tmp_path / "s"
    assert main(_cli_args(out, "--devices", value)) == 2
    err = capsys.readouterr().err.strip()
    assert "--devices" in err and len(err.splitlines()) == 1 and "Traceback" not in err
    assert not (out / "chunks").exists()


def test_cli_unknown_strategy_refused_by_argparse(tmp_path, capsys):
    """--strategy takes only the three strategies: argparse refuses "fast" (exit 2) before any work."""
    with pytest.raises(SystemExit) as exc:
        main(_cli_args(tmp_path / "s", "--strategy", "fast"))
    assert exc.value.code == 2
    assert "--strategy" in capsys.readouterr().err
    assert not (tmp_path / "s").exists()


def test_cli_force_refused_while_locked_then_recomputes(tmp_path, capsys):
    """--force never takes over a directory another sweep holds: refused (exit 2), nothing deleted, and
    the message does not suggest --force; once the lock is free, --force recomputes every chunk."""
    out = tmp_path / "s"
    assert main(_cli_args(out)) == 0
    chunks = sorted((out / "chunks").glob("chunk_*.npz"))
    assert chunks
    for path in chunks:  # an old time stamp: a rewritten chunk shows a new one
        os.utime(path, ns=(10**9, 10**9))
    capsys.readouterr()
    held = _acquire_lock(out / "chunks")
    try:
        assert main(_cli_args(out, "--force")) == 2
        err = capsys.readouterr().err
        assert "lock" in err and "--out" in err
        assert "--force" not in err.replace(str(out), "")
        assert sorted((out / "chunks").glob("chunk_*.npz")) == chunks
        assert all(p.stat().st_mtime_ns == 10**9 for p in chunks)
        assert (out / "chunks" / "sweep_meta.json").exists() and (out / "sweep.json").exists()
    finally:
        held.close()
    assert main(_cli_args(out, "--force")) == 0
    assert sorted((out / "chunks").glob("chunk_*.npz")) == chunks
    assert all(p.stat().st_mtime_ns != 10**9 for p in chunks)


# ----- 6. SIGINT ---------------------------------------------------------------------------------------
# `python -m shimmy_jax ...` with SIGINT raising KeyboardInterrupt even where this test runs with it
# ignored (a background job without job control hands its children SIGINT ignored).
WITH_SIGINT = ("import runpy, signal; signal.signal(signal.SIGINT, signal.default_int_handler); "
               "runpy.run_module('shimmy_jax', run_name='__main__', alter_sys=True)")


@pytest.mark.slow
def test_cli_fused_sweep_interrupted_then_resumed(tmp_path):
    """SIGINT once the first chunks are on disk: exit 130 within 3 s, one line saying how many chunks
    finished and how to resume, chunks kept; the same command then finishes from them, with the
    amplitudes of an uninterrupted sweep of the same lanes.

    (The CLI has no --block, and --chunk-size is rounded up to whole fused blocks, so the small
    --chunk-size does not make small chunks: 2000 lanes make 8 chunks of 256 lanes, the default
    block; two devices, one per core, finish them two at a time.)"""
    out = tmp_path / "s"
    n_v, t_final, window = 2000, 3.0, 1.0
    cmd = [sys.executable, "-c", WITH_SIGINT, "sweep", "--n-v", str(n_v), "--t-final", str(t_final), "--window",
           str(window), "--chunk-size", "16", "--out", str(out), "--no-progress", "--no-cache"]
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    env.pop("XLA_FLAGS", None)
    log = tmp_path / "stderr.txt"
    with log.open("w") as err:
        proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=err)
    try:
        deadline = time.monotonic() + 240
        while not list((out / "chunks").glob("chunk_*.npz")):
            assert proc.poll() is None, log.read_text()
            assert time.monotonic() < deadline, "the sweep wrote no chunk"
            time.sleep(0.01)
        t0 = time.monotonic()
        proc.send_signal(signal.SIGINT)
        rc = proc.wait(timeout=60)
        elapsed = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    text = log.read_text()
    assert rc == 130, text
    assert elapsed < 3.0
    assert "Traceback" not in text
    kept = {p.name: p.stat().st_mtime_ns for p in (out / "chunks").glob("chunk_*.npz")}
    found = re.search(r"(\d+) of (\d+) chunks finished", text)
    assert found and "resume" in text, text
    assert int(found.group(1)) == len(kept) and 0 < len(kept) < int(found.group(2))
    assert not (out / "sweep.json").exists()

    done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    for name, mtime in kept.items():  # read back, not recomputed
        assert (out / "chunks" / name).stat().st_mtime_ns == mtime
    resumed = json.loads((out / "sweep.json").read_text())
    fresh = sj.sweep(sj.NLG5Params.defaults(), np.linspace(0.5, 80.0, n_v), t_final=t_final, window=window,
                     strategy="fused", progress=False)
    assert resumed["settings"]["block"] == fresh.settings["block"]
    assert resumed["amplitude_rad"] == fresh.to_json_dict()["amplitude_rad"]
    assert resumed["status"] == fresh.to_json_dict()["status"]
