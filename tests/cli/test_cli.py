"""The command line, run in-process through `main`."""

import json

import pytest

from shimmy_jax.cli import main


def test_simulate_writes_files(tmp_path, capsys):
    out = tmp_path / "run"
    rc = main(["simulate", "--speed-kmh", "100", "--t-final", "0.5", "--set", "K_psi=20000",
               "--set", "C_psi=15", "--load-rule", "--out", str(out)])
    assert rc == 0
    line = capsys.readouterr().out.strip()
    assert "100 km/h" in line and "status ok" in line
    for name in ("timeseries.csv", "time_response.png", "params.toml", "summary.json"):
        assert (out / name).stat().st_size > 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "ok" and summary["steps"] > 0
    assert "K_psi = 20000.0" in (out / "params.toml").read_text()
    # Refuses to overwrite, then overwrites with --force.
    assert main(["simulate", "--t-final", "0.1", "--out", str(out)]) == 2
    assert "--force" in capsys.readouterr().err
    assert main(["simulate", "--t-final", "0.1", "--out", str(out), "--force"]) == 0


@pytest.mark.parametrize("argv,match", [
    (["--set", "K_psy=1"], "did you mean 'K_psi'"),
    (["--set", "M_s=-1"], "M_s = -1.0"),
    (["--speed-kmh", "-5"], "--speed-kmh"),
    (["--t-final", "0"], "--t-final"),
    (["--params", "/nonexistent.toml"], "readable"),
])
def test_simulate_errors_are_one_line(tmp_path, capsys, argv, match):
    rc = main(["simulate", "--out", str(tmp_path / "x")] + argv)
    err = capsys.readouterr().err
    assert rc == 2 and match in err and "Traceback" not in err


def test_params_listing(capsys):
    assert main(["params", "--toml", "--set", "K_psi=5"]) == 0
    text = capsys.readouterr().out
    assert "K_psi = 5.0" in text and 'model = "nlg5"' in text
