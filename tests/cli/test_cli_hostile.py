"""Hostile command lines: every refusal is one line naming the option, before any work or file.

Each case here comes from a report of crashes, silent acceptances or partial output; the
property-based tests draw the command, the key and the value.
"""

import json
import math
import os
import stat

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from shimmy_jax import NLG5Params
from shimmy_jax.cli import main

SETTINGS = dict(deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
# Every command that takes the shared model options, with the option that gives it an output directory.
COMMANDS = ["simulate", "sweep", "stability", "stability-map", "cycles", "sensitivity", "tune-damper",
            "calibrate", "rollout", "params"]
WITH_OUT = [c for c in COMMANDS if c != "params"]


def _one_line_error(rc, err, *needles):
    assert rc == 2, err
    assert "Traceback" not in err and err.count("\n") == 1 and "error:" in err, err
    for n in needles:
        assert n in err, (n, err)


# ----- A: array values in a parameter file ----------------------------------------------------------
@settings(max_examples=30, **SETTINGS)
@given(command=st.sampled_from(COMMANDS), key=st.sampled_from(NLG5Params.keys()),
       values=st.lists(st.floats(0.5, 2.0), min_size=1, max_size=3))
def test_array_in_parameter_file_refused_up_front(tmp_path_factory, capsys, command, key, values):
    d = tmp_path_factory.mktemp("a")
    base = float(NLG5Params.INFO[key].default)
    f = d / "batch.toml"
    f.write_text(f"{key} = {[base * v for v in values]!r}\n")
    out = d / "out"
    argv = [command, "--params", str(f)] + (["--out", str(out)] if command in WITH_OUT else [])
    rc = main(argv)
    _one_line_error(rc, capsys.readouterr().err, key, "batch.toml", "single number")
    assert not out.exists()


def _strict_loads(text):
    def refuse(name):
        raise ValueError(f"non-standard JSON constant {name}")
    return json.loads(text, parse_constant=refuse)


# ----- B: output directories that cannot be written --------------------------------------------------
@settings(max_examples=12, **SETTINGS)
@given(command=st.sampled_from(WITH_OUT), how=st.sampled_from(["under-file", "empty", "file"]))
def test_unwritable_out_refused_before_any_work(tmp_path_factory, capsys, command, how):
    d = tmp_path_factory.mktemp("o")
    (d / "plain").write_text("x")
    out = {"under-file": str(d / "plain" / "sub"), "empty": "", "file": str(d / "plain")}[how]
    rc = main([command, "--out", out])
    _one_line_error(rc, capsys.readouterr().err, "--out")
    assert sorted(p.name for p in d.iterdir()) == ["plain"]


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only directories")
def test_read_only_out_refused(tmp_path, capsys):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(stat.S_IRUSR | stat.S_IXUSR)
    try:
        rc = main(["simulate", "--t-final", "0.01", "--out", str(ro / "x")])
        _one_line_error(rc, capsys.readouterr().err, "--out", "created")
        rc = main(["simulate", "--t-final", "0.01", "--out", str(ro)])
        _one_line_error(rc, capsys.readouterr().err, "--out", "writable")
    finally:
        ro.chmod(stat.S_IRWXU)


# ----- B: absurd sizes are refused with the estimate, before any work ----------------------------------
@settings(max_examples=20, **SETTINGS)
@given(option=st.sampled_from(["--t-final", "--dt-save"]), exponent=st.integers(8, 14))
def test_simulate_absurd_sizes_refused_with_estimate(tmp_path_factory, capsys, option, exponent):
    """t_final 1e8..1e14 s (over 1e9 steps) or dt_save 1e-8..1e-14 s (over 4 GiB of samples)."""
    out = tmp_path_factory.mktemp("s") / "out"
    value = f"1e{exponent}" if option == "--t-final" else f"1e-{exponent}"
    rc = main(["simulate", option, value, "--out", str(out)])
    _one_line_error(rc, capsys.readouterr().err, option, "estimated")
    assert not out.exists()


# ----- D: a failed solve writes strict JSON and says why ----------------------------------------------
def test_simulate_failed_solve_strict_json(tmp_path, capsys):
    out = tmp_path / "f"
    rc = main(["simulate", "--max-steps", "1", "--t-final", "0.1", "--out", str(out)])
    cap = capsys.readouterr()
    assert rc == 1 and "status max_steps" in cap.err and "inf" not in cap.out
    summary = _strict_loads((out / "summary.json").read_text())
    assert summary["status"] == "max_steps" and summary["max_abs_psi_rad"] is None and "stopped" in summary["note"]
    assert "inf" not in (out / "timeseries.csv").read_text()
    # no temporaries left (the owner record of the directory is no temporary)
    assert not [p for p in out.iterdir() if p.name.startswith(".") and p.name != ".shimmy-jax-command"]


@settings(max_examples=200, **SETTINGS)
@given(obj=st.recursive(st.one_of(st.floats(), st.integers(), st.none(), st.text(max_size=3)),
                        lambda c: st.one_of(st.lists(c, max_size=3), st.dictionaries(st.text(max_size=3), c,
                                                                                     max_size=3)), max_leaves=10))
def test_dumps_json_is_strict(obj):
    from shimmy_jax.cli._output import dumps_json

    back = _strict_loads(dumps_json(obj))
    json.dumps(back, allow_nan=False)  # nothing non-finite survived
    if isinstance(obj, float):
        assert back == (obj if math.isfinite(obj) else None)


# ----- sweep: options checked before any solve; exit status when every run failed ---------------------
@settings(max_examples=20, **SETTINGS)
@given(case=st.sampled_from([
    (["--n-v", "1"], "--n-v"),
    (["--model", "somieski", "--v-min", "0"], "--v-min"),
    (["--window", "1e-4"], "--window"),
    (["--window", "5", "--t-final", "3"], "--window"),
    (["--n-v", "100000000000"], "estimated"),
    (["--runway", "rough", "--realisations", "100000000"], "--realisations"),
    (["--runway", "rough", "--n-harmonics", "100000000"], "--n-harmonics"),
]))
def test_sweep_options_refused_before_any_solve(tmp_path_factory, capsys, case):
    argv, needle = case
    out = tmp_path_factory.mktemp("w") / "out"
    rc = main(["sweep", "--out", str(out), "--no-progress"] + argv)
    _one_line_error(rc, capsys.readouterr().err, needle)
    assert not out.exists()


def test_sweep_every_run_failed_exits_1(tmp_path, capsys):
    out = tmp_path / "dead"
    rc = main(["sweep", "--n-v", "2", "--v-min", "60", "--v-max", "80", "--t-final", "1", "--window", "0.5",
               "--set", "K_psi=1", "--set", "C_psi=0", "--set", "c1=-3e6", "--out", str(out), "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 1 and "every run failed" in err and "2 diverged" in err
    _strict_loads((out / "sweep.json").read_text())


# ----- C: stability checks every option first; sensitivities of a stable gear are an empty list --------
@settings(max_examples=6, **SETTINGS)
@given(extra=st.sampled_from([["--map-n", "0"], ["--map-n", "5000"], ["--map-y", "K_psy"]]))
def test_stability_map_options_checked_before_writing(tmp_path_factory, capsys, extra):
    out = tmp_path_factory.mktemp("m") / "out"
    rc = main(["stability", "--out", str(out)] + extra)
    _one_line_error(rc, capsys.readouterr().err, extra[0] if extra[0] != "--map-y" else "K_psy")
    assert not out.exists()


def test_stability_map_options_without_out_refused(capsys):
    for extra in (["--map-y", "K_psi"], ["--map-n", "10"]):
        _one_line_error(main(["stability"] + extra), capsys.readouterr().err, extra[0], "--out")


def test_stability_sensitivities_of_stable_gear(capsys):
    rc = main(["stability", "--sensitivities", "--json", "--v-min", "1", "--v-max", "5"])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    obj = _strict_loads(cap.out)
    assert obj["critical_speeds_mps"] == [] and obj["sensitivities"] == [] and "no critical speed" in cap.err


def test_tune_damper_bounds_name_the_flags(capsys):
    _one_line_error(main(["tune-damper", "--c-min", "0"]), capsys.readouterr().err, "--c-min")
    _one_line_error(main(["tune-damper", "--c-min", "10", "--c-max", "5"]), capsys.readouterr().err, "--c-min/--c-max")
    _one_line_error(main(["tune-damper", "--k-min", "1", "--k-max", "2"]), capsys.readouterr().err, "--free")


def test_calibrate_and_cycles_options_checked_first(capsys):
    _one_line_error(main(["calibrate", "--max-steps", "0"]), capsys.readouterr().err, "--max-steps")
    _one_line_error(main(["calibrate", "--v-min", "0"]), capsys.readouterr().err, "--v-min")
    _one_line_error(main(["cycles", "--max-points", "0"]), capsys.readouterr().err, "--max-points")


# ----- E: physically meaningful ranges of every parameter and of the speed -----------------------------
def _all_infos():
    from shimmy_jax.models import get_model

    for name in ("nlg5", "somieski", "thota7"):
        model = get_model(name)
        for key, info in model.Params.INFO.items():
            yield model, key, info


@settings(max_examples=200, **SETTINGS)
@given(case=st.sampled_from(list(_all_infos())), data=st.data())
def test_every_parameter_range_refused_outside_accepted_inside(case, data):
    model, key, info = case
    if info.kind.startswith("open:"):
        return  # an open interval: covered by test_properties
    assert info.low is not None and info.high is not None, key  # every range documented
    assert info.low <= info.default <= info.high
    assert info.low <= 0 or info.high / info.low >= 100  # orders of magnitude, not a tight band
    outside = data.draw(st.one_of(st.floats(info.high * 1.001 if info.high > 0 else info.high + 1, 1e14),
                                  st.floats(-1e14, info.low - abs(info.low) * 1e-3 - 1e-12)))
    from shimmy_jax import ParameterError

    with pytest.raises(ParameterError) as exc:
        model.Params.defaults().replace(**{key: outside})
    assert exc.value.key == key and f"{info.high:.6g}" in str(exc.value)
    inside = data.draw(st.floats(info.low, info.high))
    if info.kind == "positive" and inside <= 0:
        return
    model.Params.defaults().replace(**{key: inside})


@settings(max_examples=30, **SETTINGS)
@given(model=st.sampled_from(["nlg5", "somieski", "thota7"]), V=st.floats(300.0001, 1e14))
def test_speed_range_of_every_model(model, V):
    from shimmy_jax import ArgumentError
    from shimmy_jax.models import get_model

    with pytest.raises(ArgumentError, match="300"):
        get_model(model).check_speed(V)
    get_model(model).check_speed(299.0)


def test_presets_inside_ranges():
    import shimmy_jax as sj

    sj.preset("paper-calibrated").validate()


def test_variant_only_for_nlg5(capsys):
    _one_line_error(main(["params", "--model", "somieski", "--variant", "printed"]), capsys.readouterr().err,
                    "--variant")


def test_calibrate_targets_with_an_array_override_refused_up_front(tmp_path, capsys):
    """A calibration case is one gear: `set = { M_s = [750, 800] }` is refused naming the key and the file."""
    targets = tmp_path / "t.toml"
    targets.write_text('[[case]]\nname = "x"\nset = { M_s = [750.0, 800.0] }\ncritical_speeds_kmh = [[40.0, 200.0]]\n'
                       '[free]\nK_psi = [1e4, 1e5]\n', encoding="utf-8")
    assert main(["calibrate", "--targets", str(targets), "--out", str(tmp_path / "o"), "--no-cache"]) == 2
    err = capsys.readouterr().err
    assert "M_s = [750.0, 800.0] is not accepted" in err and str(targets) in err
    assert not (tmp_path / "o").exists()


def test_reproduce_refuses_an_output_path_under_a_file(tmp_path, capsys):
    """reproduce checks its output directory like every other command, before any study runs."""
    (tmp_path / "file").write_text("x", encoding="utf-8")
    assert main(["reproduce", "--quick", "--out", str(tmp_path / "file" / "sub"), "--no-progress", "--no-cache"]) == 2
    assert "--out" in capsys.readouterr().err
