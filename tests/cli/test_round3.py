"""Reliability round 3: the defects of a hostile pass over the newer commands (issue 26), one test each.

Each refusal is checked to be one line naming the option, before any work and with no file written;
each result against ground truth from outside the code under test (the independent NumPy model of
tests/reference_nlg5.py, the issue's own numbers, or the files on disk).
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from reference_nlg5 import rhs as ref_rhs

import shimmy_jax as sj
from shimmy_jax.cli import main

GOOD_TOML = ('model = "nlg5"\nK_psi = 32597.05\n\n[uncertain]\nC_psi = "uniform:13.8:16.8"\n'
             'M_s = "truncnormal:750:40:650:850"\n')
"""The parameter file of docs/risk.md: the nominal gear is C_psi = 15.3 (the median), M_s = 750 kg."""
ROOT = Path(__file__).resolve().parents[2]


def _one_line_error(rc, err, *needles):
    assert rc == 2, err
    assert "Traceback" not in err and err.strip().count("\n") == 0 and "error:" in err, err
    for n in needles:
        assert n in err, (n, err)


def _ref_abscissa(p: dict, V: float) -> float:
    """max Re lambda of the independent NumPy model's central-difference Jacobian at the zero state."""
    J = np.empty((9, 9))
    for j in range(9):
        e = np.zeros(9)
        e[j] = 1e-7
        J[:, j] = (ref_rhs(0.0, e, p, V) - ref_rhs(0.0, -e, p, V)) / 2e-7
    return float(np.max(np.linalg.eigvals(J).real))


def _shell(*argv, timeout=120):
    """`python -m shimmy_jax ARGV` in a fresh process (JAX not started), the worktree's package first."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run([sys.executable, "-m", "shimmy_jax", *argv], env=env, capture_output=True, text=True,
                          timeout=timeout)


# ----- 1. the [uncertain] table's nominal values ---------------------------------------------------------------
def test_uncertain_table_nominal_is_the_median(tmp_path, capsys):
    """`stability --params good.toml --load-rule` runs C_psi = 15.3 (the median), not the default 45: the nominal
    gear is unstable inside 20.6-52.2 m/s (the issue's numbers; the NumPy model agrees at 35 and outside)."""
    f = tmp_path / "good.toml"
    f.write_text(GOOD_TOML)
    assert main(["stability", "--params", str(f), "--load-rule", "--json"]) == 0
    out, err = capsys.readouterr()
    intervals = json.loads(out)["unstable_intervals_mps"]
    assert len(intervals) == 1 and abs(intervals[0][0] - 20.6) < 0.1 and abs(intervals[0][1] - 52.2) < 0.1
    assert "C_psi = 15.3" in err and "M_s = 750" in err
    ref = dict(sj.NLG5Params.defaults().to_dict(), K_psi=32597.05, C_psi=15.3, M_s=750.0, F_z=750.0 * 9.81)
    assert _ref_abscissa(ref, 35.0) > 0 > _ref_abscissa(ref, 15.0) and _ref_abscissa(ref, 60.0) < 0


def test_uncertain_value_and_distribution_of_one_key_must_agree(tmp_path, capsys):
    f = tmp_path / "both.toml"
    f.write_text('C_psi = 20.0\n[uncertain]\nC_psi = "uniform:13.8:16.8"\n')
    _one_line_error(main(["stability", "--params", str(f), "--json"]), capsys.readouterr().err, "C_psi", "median")


def test_risk_params_toml_is_the_nominal_set(tmp_path, capsys):
    """risk's params.toml holds every uncertain key at its median (C_psi = 15.3, M_s = 750, F_z = M_s g)."""
    f = tmp_path / "good.toml"
    f.write_text(GOOD_TOML)
    out = tmp_path / "r"
    assert main(["risk", "--params", str(f), "--load-rule", "--samples", "8", "--chunk-size", "8", "--n-v", "3",
                 "--out", str(out), "--no-progress", "--json"]) == 0
    capsys.readouterr()
    nominal = sj.NLG5Params.from_toml(out / "params.toml")
    assert float(nominal.C_psi) == pytest.approx(15.3) and float(nominal.M_s) == pytest.approx(750.0)
    assert float(nominal.F_z) == pytest.approx(750.0 * 9.81) and float(nominal.K_psi) == 32597.05


def test_risk_refuses_set_of_an_uncertain_key(tmp_path, capsys):
    rc = main(["risk", "--uncertain", "C_psi=uniform:10:20", "--set", "C_psi=30", "--out", str(tmp_path / "r")])
    _one_line_error(rc, capsys.readouterr().err, "--set", "C_psi")
    assert not (tmp_path / "r").exists()


# ----- 2. risk where every sample fails ------------------------------------------------------------------------
def test_risk_every_sample_failed_exits_1(tmp_path, capsys):
    """The issue's command: every run hits the step limit (a stiff strut and no roll inertia): exit 1, one
    error line, no NumPy warning; the files say what happened."""
    out = tmp_path / "r"
    rc = main(["risk", "--preset", "paper-calibrated", "--load-rule", "--uncertain", "C_psi=uniform:13.8:16.8",
               "--samples", "4", "--n-v", "2", "--measure", "amplitude", "--limit", "0.01", "--t-final", "0.3",
               "--window", "0.1", "--set", "K_delta=1e12", "--set", "I_x=1e-4", "--json", "--out", str(out),
               "--no-progress"])
    captured = capsys.readouterr()
    assert rc == 1, captured.err
    assert "every sample failed" in captured.err and "All-NaN" not in captured.err
    data = json.loads((out / "risk.json").read_text())
    assert data["failed_samples"] == data["samples"] == 4


# ----- 3. --devices beyond the cores ---------------------------------------------------------------------------
@pytest.mark.parametrize("command", ["rollout", "risk", "sweep"])
def test_devices_beyond_cores_refused_in_a_fresh_process(tmp_path, command):
    """`--devices N` for more devices than cores is refused before any work (exit 2, one line, no directory),
    on every batched command; 999 once took over 120 s and 8 on 2 cores made 0.27 s 23.6 s."""
    n = (os.cpu_count() or 1) + 1
    out = tmp_path / "o"
    extra = {"risk": ["--uncertain", "C_psi=uniform:10:20"], "rollout": [], "sweep": ["--n-v", "2"]}[command]
    done = _shell(command, *extra, "--devices", str(max(n, 8)), "--out", str(out), "--no-cache")
    _one_line_error(done.returncode, done.stderr, "--devices", "at most")
    assert not out.exists()


# ----- 4. a risk chunk too large for memory -------------------------------------------------------------------
def test_risk_huge_chunk_refused_with_estimate(tmp_path, capsys):
    out = tmp_path / "r"
    rc = main(["risk", "--uncertain", "C_psi=uniform:10:20", "--samples", "10", "--chunk-size", "5000000",
               "--out", str(out)])
    _one_line_error(rc, capsys.readouterr().err, "--chunk-size", "GiB")
    assert not out.exists()


def test_risk_chunk_memory_estimate_near_measured(monkeypatch):
    """The estimate per stability sample against the measured growth of the peak RSS (41.7 KB per sample,
    2048 to 16384 samples x 10 speeds, NLG5, 2026-12-18): within a factor of 2 either way."""
    from shimmy_jax.design.risk import _risk

    monkeypatch.setattr(_risk, "memory_limit_bytes", lambda: 1)
    with pytest.raises(sj.ArgumentError) as exc:
        _risk._check_chunk_memory(sj.NLG5(), 1000, "stability", np.linspace(1, 90, 10), [], sj.NLG5Params.defaults())
    per_sample = float(str(exc.value).split("estimated ")[1].split(" GiB")[0]) * 2**30 / 1000
    assert 41.7e3 / 2 < per_sample < 41.7e3 * 2


# ----- 5. an unwritable DIR/chunks ----------------------------------------------------------------------------
@pytest.mark.parametrize("command", ["rollout", "risk", "sweep"])
def test_unwritable_chunks_refused(tmp_path, capsys, command):
    out = tmp_path / "o"
    chunks = out / "chunks"
    chunks.mkdir(parents=True)
    if subprocess.run(["chattr", "+i", str(chunks)], capture_output=True).returncode != 0:
        if os.geteuid() == 0:
            pytest.skip("neither chattr +i nor a read-only mode keeps root out")
        chunks.chmod(0o555)
    try:
        extra = {"risk": ["--uncertain", "C_psi=uniform:10:20"], "rollout": [], "sweep": ["--n-v", "2"]}[command]
        rc = main([command, *extra, "--out", str(out), "--no-progress"])
        _one_line_error(rc, capsys.readouterr().err, "--out", "writable")
    finally:
        subprocess.run(["chattr", "-i", str(chunks)], capture_output=True)
        chunks.chmod(0o755)
    assert sorted(p.name for p in out.iterdir()) == ["chunks"] and not list(chunks.iterdir())


def test_store_lock_in_unwritable_directory_refused_by_the_library(tmp_path):
    from shimmy_jax.simulation.sweep._store import _open_store

    d = tmp_path / "s"
    d.mkdir()
    if subprocess.run(["chattr", "+i", str(d)], capture_output=True).returncode != 0:
        pytest.skip("chattr +i not available")
    try:
        with pytest.raises(sj.ArgumentError, match="out_dir .*writable"):
            _open_store(d, {"a": 1}, False, "risk_meta.json")
    finally:
        subprocess.run(["chattr", "-i", str(d)], capture_output=True)


# ----- 13. a directory belongs to one command -----------------------------------------------------------------
def _rollout_dir(tmp_path, capsys):
    out = tmp_path / "d"
    assert main(["rollout", "--v0-kmh", "40", "--decel", "20", "--rtol", "1e-4", "--atol", "1e-7", "--dt-save",
                 "0.01", "--out", str(out), "--no-progress", "--json"]) == 0
    capsys.readouterr()
    return out


def test_force_never_takes_another_commands_directory(tmp_path, capsys):
    """`risk --force --out <a rollout directory>` is refused: rollout's params.toml, outputs and chunks stay."""
    out = _rollout_dir(tmp_path, capsys)
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    assert json.loads((out / ".shimmy-jax-command").read_text()) == {"command": "rollout"}
    for argv in (["risk", "--uncertain", "C_psi=uniform:10:20"], ["sweep", "--n-v", "2"]):
        rc = main([*argv, "--force", "--out", str(out)])
        err = capsys.readouterr().err
        _one_line_error(rc, err, "--out", "shimmy-jax rollout")
        assert "add --force" not in err
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before


def test_library_store_refuses_another_entry_points_chunks(tmp_path):
    """The chunk store itself: `overwrite` never deletes the chunks of another entry point's store."""
    from shimmy_jax.simulation.sweep._store import _open_store

    d = tmp_path / "s"
    _open_store(d, {"a": 1}, False, "rollout_meta.json").close()
    (d / "chunk_000000.npz").write_bytes(b"x")
    with pytest.raises(sj.ArgumentError, match="chunks of rollout"):
        _open_store(d, {"b": 2}, True, "risk_meta.json")
    assert (d / "chunk_000000.npz").exists() and (d / "rollout_meta.json").exists()


def test_directory_without_owner_record_owned_by_its_store(tmp_path, capsys):
    """A directory written before owner records: its chunk store names the owner."""
    out = _rollout_dir(tmp_path, capsys)
    (out / ".shimmy-jax-command").unlink()
    rc = main(["risk", "--uncertain", "C_psi=uniform:10:20", "--force", "--out", str(out)])
    _one_line_error(rc, capsys.readouterr().err, "--out", "rollout")
    assert (out / "chunks" / "rollout_meta.json").exists()


# ----- 6. a run with more samples reuses a finished smaller one ----------------------------------------------
def test_risk_more_samples_reuses_a_finished_run(tmp_path, capsys):
    """After a finished `risk --samples 16 --out D`, `--samples 32` is accepted without --force and computes
    only the new chunk; its counts equal those of a fresh 32-sample run (the files on disk say so)."""
    out, fresh = tmp_path / "d", tmp_path / "fresh"
    base = ["risk", "--preset", "paper-calibrated", "--load-rule", "--uncertain", "C_psi=uniform:5:40",
            "--chunk-size", "16", "--n-v", "5", "--no-progress", "--json"]
    assert main([*base, "--samples", "16", "--out", str(out)]) == 0
    first = sorted((out / "chunks").glob("chunk_*.npz"))
    stamp = first[0].stat().st_mtime_ns
    assert main([*base, "--samples", "32", "--out", str(out)]) == 0
    assert main([*base, "--samples", "32", "--out", str(fresh)]) == 0
    capsys.readouterr()
    data = json.loads((out / "risk.json").read_text())
    assert data["samples"] == 32 and data["timing"] == dict(data["timing"], chunks_computed=1, chunks_reused=1)
    assert first[0].stat().st_mtime_ns == stamp
    assert data["unstable_counts"] == json.loads((fresh / "risk.json").read_text())["unstable_counts"]
    # other settings in the same directory: refused, and --force is what starts over
    rc = main([*base, "--samples", "16", "--seed", "3", "--out", str(out)])
    _one_line_error(rc, capsys.readouterr().err, "--out", "different settings", "--force")


# ----- 7. options that do not apply ----------------------------------------------------------------------------
@pytest.mark.parametrize("argv,flag", [
    (["tune-damper", "--runway", "rough"], "--runway"),
    (["tune-damper", "--realisations", "7"], "--realisations"),
    (["tune-damper", "--psi0", "0.3"], "--psi0"),
    (["tune-damper", "--dt-save", "0.5"], "--dt-save"),
    (["tune-damper", "--max-steps", "3"], "--max-steps"),
    (["tune-damper", "--threshold", "0.02"], "--threshold"),
    (["tune-damper", "--seed", "4"], "--seed"),
    (["tune-damper", "--samples", "50"], "--samples"),
    (["tune-damper", "--objective", "rollout", "--amplitude", "0.05", "--threshold", "0.02"], "--threshold"),
    (["tune-damper", "--objective", "rollout", "--amplitude", "0.05", "--v-max", "60"], "--v-max"),
    (["tune-damper", "--objective", "rollout", "--amplitude", "0.05", "--sigma-r", "0.01"], "--sigma-r"),
    (["rollout", "--sigma-r", "0.01"], "--sigma-r"),
    (["rollout", "--alpha-r", "0.2"], "--alpha-r"),
    (["rollout", "--seed", "3"], "--seed"),
    (["sweep", "--sigma-r", "0.01"], "--sigma-r"),
    (["sweep", "--alpha-r", "0.2"], "--alpha-r"),
    (["sweep", "--seed", "3"], "--seed"),
    (["sweep", "--n-harmonics", "64"], "--n-harmonics"),
    (["risk", "--uncertain", "C_psi=uniform:10:20", "--rtol", "1e-8"], "--rtol"),
    (["risk", "--uncertain", "C_psi=uniform:10:20", "--sigma-r", "0.01"], "--sigma-r"),
    (["risk", "--uncertain", "C_psi=uniform:10:20", "--runway-seed", "2"], "--runway-seed"),
    (["risk", "--uncertain", "C_psi=uniform:10:20", "--measure", "amplitude", "--limit", "0.01", "--runway-seed",
      "2"], "--runway-seed"),
])
def test_options_that_do_not_apply_are_refused(tmp_path, capsys, argv, flag):
    out = tmp_path / "o"
    rc = main([*argv, "--out", str(out)])
    _one_line_error(rc, capsys.readouterr().err, flag, "only with" if "--threshold" not in argv or
                    "rollout" not in argv else "not with")
    assert not out.exists()


def test_speed_profile_with_a_third_column_refused(tmp_path, capsys):
    f = tmp_path / "v.csv"
    f.write_text("t,V,x\n0,50,0\n2,40,90\n")
    out = tmp_path / "o"
    rc = main(["rollout", "--speed-profile", str(f), "--out", str(out)])
    _one_line_error(rc, capsys.readouterr().err, "--speed-profile", "v.csv", "row 1")
    assert not out.exists()


def test_measured_runway_errors_name_profile_and_file(tmp_path, capsys):
    f = tmp_path / "rw.csv"
    f.write_text("x,h\n0,0\n5,0.01\n3,0\n")  # distances not increasing
    for argv in (["sweep", "--n-v", "2"], ["rollout"]):
        out = tmp_path / "o"
        rc = main([*argv, "--runway", "measured", "--profile", str(f), "--out", str(out)])
        _one_line_error(rc, capsys.readouterr().err, "--profile", "rw.csv")
        assert not out.exists()
    f.write_text("0,0,1\n5,0.01,1\n")
    _one_line_error(main(["sweep", "--runway", "measured", "--profile", str(f), "--out", str(tmp_path / "o")]),
                    capsys.readouterr().err, "--profile", "rw.csv", "further column")


# ----- 8. calibrate marks only fitted targets as fitted -----------------------------------------------------
@pytest.mark.slow
def test_calibrate_no_amplitudes_marks_amplitudes_unfitted(capsys):
    assert main(["calibrate", "--set", "K_psi=20000", "--set", "C_psi=15", "--no-amplitudes", "--json"]) in (0, 1)
    rows = json.loads(capsys.readouterr().out)["targets"]
    amps = [r for r in rows if r["quantity"].startswith("amplitude")]
    assert amps and all(r["fitted"] is False for r in amps)


def test_calibrate_rows_fitted_flag_follows_the_fit(monkeypatch):
    """`_rows` marks an amplitude row fitted only when the fit used amplitudes (the evaluation is faked: no scan)."""
    from shimmy_jax.design import _calibrate

    case = _calibrate.CalibrationCase(name="c", overrides=(), load_rule=False, critical_speeds_mps=(),
                                      amplitude_rad=0.1, amplitude_speed_mps=30.0, weight=1.0)
    monkeypatch.setattr(_calibrate, "evaluate_case", lambda *a, **k: {"critical_speeds_mps": [],
                                                                      "amplitude_rad": 0.09, "note": ""})
    for fit in (True, False):
        rows, _ = _calibrate._rows(sj.NLG5(), None, [case], 0.5, 90.0, with_amplitude=True, fitted_amplitudes=fit)
        assert rows[0]["fitted"] is fit


# ----- 9. calibrate refuses unreachable targets first ----------------------------------------------------------
@pytest.mark.parametrize("body,needle", [
    ('[free]\nC_psi = [1, 100]\n[[case]]\ncritical_speeds_kmh = [5000]\n', "5000 km/h"),
    ('[free]\nC_psi = [1, 100]\n[[case]]\namplitude_rad = 0.05\namplitude_speed_kmh = 4000\n', "4000 km/h"),
    ('[free]\nM_s = [1e-6, 1000]\n[[case]]\ncritical_speeds_kmh = [80]\n', "M_s"),
])
def test_calibrate_unreachable_targets_refused_first(tmp_path, capsys, monkeypatch, body, needle):
    from shimmy_jax.design import _calibrate

    def scanned(*a, **k):
        raise AssertionError("a scan started before the targets were checked")

    monkeypatch.setattr(_calibrate, "evaluate_case", scanned)
    f = tmp_path / "t.toml"
    f.write_text(body)
    out = tmp_path / "o"
    rc = main(["calibrate", "--targets", str(f), "--out", str(out)])
    _one_line_error(rc, capsys.readouterr().err, needle)
    assert not out.exists()


# ----- 10. a take-off's end speed named as such ------------------------------------------------------------------
def test_take_off_end_speed_beyond_model_named(tmp_path, capsys):
    rc = main(["rollout", "--accel", "2", "--v-end-kmh", "1090", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    _one_line_error(rc, err, "--v-end-kmh = 1090")
    assert "--v0-kmh" not in err.split("accepted")[0]


# ----- 11. psi0 outside +-pi/2 -----------------------------------------------------------------------------------
@pytest.mark.parametrize("argv", [
    ["sweep", "--psi0", "2,0.01", "--n-v", "2"], ["sweep", "--psi0", "-1.6", "--n-v", "2"], ["rollout", "--psi0", "2"],
    ["cycles", "--start", "30", "--psi0", "2"], ["simulate", "--psi0", "2"],
    ["tune-damper", "--objective", "rollout", "--amplitude", "3", "--psi0", "2"],
])
def test_psi0_outside_half_pi_refused(tmp_path, capsys, argv):
    out = tmp_path / "o"
    _one_line_error(main([*argv, "--out", str(out)]), capsys.readouterr().err, "--psi0", "pi/2")
    assert not out.exists()


def test_psi0_library_refusal():
    with pytest.raises(sj.ArgumentError, match="psi0 = 2.0 .*pi/2"):
        sj.sweep(sj.NLG5Params.defaults(), [10.0], psi0=2.0, progress=False)
    with pytest.raises(sj.ArgumentError, match="psi0"):
        sj.simulate(sj.NLG5Params.defaults(), 10.0, psi0=-1.58)


# ----- 12. a feasible rollout design that hit its evaluation cap exits 0 -----------------------------------------
def test_tune_rollout_feasible_at_the_cap_exits_0(capsys):
    from types import SimpleNamespace

    from shimmy_jax.cli._common import finish_tuning
    from shimmy_jax.cli._output import Output
    from shimmy_jax.design._rollout_tuning import RolloutTuneResult

    p = sj.NLG5Params.defaults()
    args = SimpleNamespace(json=True)
    capped = RolloutTuneResult(40.0, 0.04, 0.05, (30.0, 40.0), False, "stopped after 12 evaluations", [], p)
    assert finish_tuning(args, capped, Output(None, json=True), capped.to_json_dict()) == 0
    assert "warning" in capsys.readouterr().err
    none = RolloutTuneResult(2000.0, 0.3, 0.05, (2000.0, 2000.0), False, "no design inside the bounds", [], p)
    assert finish_tuning(args, none, Output(None, json=True), none.to_json_dict()) == 1


# ----- 14. messages -----------------------------------------------------------------------------------------
def test_file_named_chunks_refused_without_suggesting_force(tmp_path, capsys):
    out = tmp_path / "o"
    out.mkdir()
    (out / "chunks").write_text("x")
    for argv in (["rollout"], ["rollout", "--force"], ["risk", "--uncertain", "C_psi=uniform:10:20", "--force"]):
        err = (main([*argv, "--out", str(out)]), capsys.readouterr().err)
        _one_line_error(*err, "--out", "chunks", "is a file")
        assert "--force" not in err[1].split("error:")[1].replace("--force never", "")
    assert sorted(p.name for p in out.iterdir()) == ["chunks"]


def test_corrupt_meta_and_lock_messages_name_the_command(tmp_path):
    from shimmy_jax.simulation.sweep._store import _acquire_lock, _open_store

    d = tmp_path / "s"
    d.mkdir()
    (d / "risk_meta.json").write_text("{not json")
    with pytest.raises(sj.ArgumentError) as exc:
        _open_store(d, {"a": 1}, False, "risk_meta.json")
    assert "risk_meta.json" in str(exc.value) and "sweep_meta" not in str(exc.value)
    held = _acquire_lock(d, "rollout")
    try:
        with pytest.raises(sj.ArgumentError, match="another rollout holds its lock"):
            _open_store(d, {"a": 1}, True, "rollout_meta.json")
    finally:
        held.close()


def test_keep_refusal_names_the_flag(tmp_path, capsys):
    rc = main(["rollout", "--decel", "0.001", "--t-final", "3000", "--dt-save", "1e-5", "--keep", "all",
               "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    _one_line_error(rc, err, "--dt-save", "--keep")
    assert "histories: keep)" not in err


def test_max_risk_free_refusal_does_not_speak_of_loads(capsys):
    rc = main(["tune-damper", "--free", "C_psi,K_psi", "--max-risk", "1e-3", "--uncertain", "C_psi=uniform:10:20"])
    err = capsys.readouterr().err
    _one_line_error(rc, err, "--free", "only C_psi")
    assert "F_z" not in err


def test_unknown_key_suggested_case_insensitively(capsys):
    _one_line_error(main(["params", "--set", "C_PSI=20"]), capsys.readouterr().err, "did you mean 'C_psi'")
    _one_line_error(main(["params", "--set", "c_ps=20"]), capsys.readouterr().err, "did you mean 'C_psi'")


def test_cycles_json_failure_gives_its_reason(capsys, monkeypatch):
    from shimmy_jax.analysis import _continuation

    def fails(*a, **k):
        raise sj.ShimmyError("the shooting did not converge (made up for the test)")

    monkeypatch.setattr(_continuation, "continue_cycles", fails)
    rc = main(["cycles", "--start", "30", "--json"])
    err = capsys.readouterr().err
    assert rc == 1 and "made up for the test" in err and "see above" not in err


def test_chunk_warning_is_one_line(tmp_path, capsys):
    """A damaged chunk is recomputed with a warning of one line `shimmy-jax rollout: warning: ...`."""
    import warnings

    out = _rollout_dir(tmp_path, capsys)
    chunk = next((out / "chunks").glob("chunk_*.npz"))
    chunk.write_bytes(b"damaged")
    for name in ("rollout.csv", "rollout.json", "rollout.png", "params.toml"):
        (out / name).unlink()
    with warnings.catch_warnings():
        warnings.simplefilter("default")
        assert main(["rollout", "--v0-kmh", "40", "--decel", "20", "--rtol", "1e-4", "--atol", "1e-7", "--dt-save",
                     "0.01", "--out", str(out), "--no-progress", "--json"]) == 0
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if "warning" in ln]
    assert len(lines) == 1 and lines[0].startswith("shimmy-jax rollout: warning: rollout: 1 chunk file"), err
    assert "RuntimeWarning" not in err and "warnings.warn" not in err


def test_refusal_after_the_directory_is_prepared_leaves_nothing(tmp_path, capsys):
    """A refusal after --out was made (by the library's own checks) removes the directory this command made;
    a directory that existed is kept."""
    out = tmp_path / "new"
    rc = main(["risk", "--uncertain", "C_psi=uniform:10:20", "--target-ci", "0.5", "--max-samples", "1",
               "--out", str(out)])
    _one_line_error(rc, capsys.readouterr().err, "--max-samples")
    assert not out.exists()
    rc = main(["sweep", "--n-v", "2", "--chunk-size", "0", "--out", str(out)])  # refused by `sweep` itself
    _one_line_error(rc, capsys.readouterr().err, "--chunk-size")
    assert not out.exists()
    kept = tmp_path / "kept"
    kept.mkdir()
    _one_line_error(main(["sweep", "--n-v", "2", "--chunk-size", "0", "--out", str(kept)]), capsys.readouterr().err)
    assert kept.is_dir()


def test_rollout_summary_labels(capsys, tmp_path):
    f = tmp_path / "v.csv"
    f.write_text("0,10\n0.2,12\n")
    assert main(["rollout", "--speed-profile", str(f), "--dt-save", "0.01", "--out", str(tmp_path / "a"),
                 "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert "speed profile: max|psi|" in text and "nan" not in text
    assert main(["rollout", "--accel", "3", "--v-end-kmh", "40", "--dt-save", "0.01", "--out", str(tmp_path / "b"),
                 "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert "accel 3 m/s^2" in text and "decel -3" not in text


def test_take_off_still_shimmying_reports_no_decay(capsys, tmp_path):
    """A take-off into the unstable band of the standard shimmying gear, ending inside it: |psi| is above the
    threshold at the end, and the summary says so instead of giving a decay."""
    rc = main(["rollout", "--set", "K_psi=20000", "--set", "C_psi=15", "--set", "M_s=750", "--load-rule",
               "--accel", "10", "--v0-kmh", "100", "--v-end-kmh", "130", "--t-final", "3", "--psi0", "0.02",
               "--threshold", "0.01", "--dt-save", "0.01", "--out", str(tmp_path / "o"), "--no-progress"])
    text = capsys.readouterr().out
    assert rc == 0
    data = json.loads((tmp_path / "o" / "rollout.json").read_text())
    assert data["runs"][0]["above_threshold_at_end"]
    assert "decay none: still above the threshold at the end" in text


def test_normal_on_a_positive_key_refused_with_its_probability(capsys):
    """C_psi=normal:15:4 draws C_psi < 0 with probability Phi(-3.75) = 8.84e-5 (one in 11 300: the issue's
    abort at sample 11897): refused up front, naming it and suggesting the truncated normal."""
    rc = main(["risk", "--uncertain", "C_psi=normal:15:4", "--samples", "20000"])
    _one_line_error(rc, capsys.readouterr().err, "C_psi=normal", "8.84e-05", "truncnormal")


def test_every_command_records_and_checks_its_directory(tmp_path, capsys):
    """Not only the chunked commands: `simulate` records its directory, and `stability --force` there is refused
    with simulate's files untouched; `simulate` itself may replace its own results with --force."""
    out = tmp_path / "s"
    argv = ["simulate", "--t-final", "0.05", "--out", str(out)]
    assert main(argv) == 0
    capsys.readouterr()
    assert json.loads((out / ".shimmy-jax-command").read_text()) == {"command": "simulate"}
    before = (out / "params.toml").read_bytes()
    _one_line_error(main(["stability", "--set", "C_psi=1", "--force", "--out", str(out)]), capsys.readouterr().err,
                    "--out", "shimmy-jax simulate")
    assert (out / "params.toml").read_bytes() == before
    assert main([*argv, "--force"]) == 0


@pytest.mark.slow
def test_tune_rollout_stopped_by_its_cap_is_a_design(capsys):
    """The library's own result at an evaluation cap (3: both bounds and one step): not converged, feasible,
    and the command's exit status 0; the bound holds at the answer by an independent rollout."""
    from types import SimpleNamespace

    from shimmy_jax.cli._common import finish_tuning
    from shimmy_jax.cli._output import Output

    p = sj.NLG5Params.defaults().replace(K_psi=20000.0, C_psi=15.0, M_s=750.0).with_load_rule()
    prof = sj.linear_speed(40.0, decel=15.0, v_end=31.0)
    kw = dict(t_final=0.8, psi0=0.02, rtol=1e-8, atol=1e-11)
    r = sj.tune_damper_rollout(p, prof, 0.05, max_evaluations=3, **kw)
    assert not r.converged and r.feasible and "max_evaluations" in r.message
    assert sj.rollout(r.params, prof, **kw).max_amplitude_rad[0, 0, 0] <= 0.05
    assert finish_tuning(SimpleNamespace(json=True), r, Output(None, json=True), r.to_json_dict()) == 0
