"""`shimmy-jax identify`: its refusals name the file, the column or the key, before any solve or file."""

import re

import numpy as np
import pytest
from identification_records import write_csv

from shimmy_jax.cli import main

T = np.linspace(0.0, 0.2, 101)
PSI = 0.01 * np.cos(2 * np.pi * 22 * T)


def _run(argv, capsys):
    rc = main(["identify"] + argv)
    captured = capsys.readouterr()
    _run.out = captured.out
    return rc, captured.err


@pytest.mark.parametrize("column, values, match", [
    ("psi", np.where(np.arange(T.size) == 7, np.nan, PSI), r"r\.csv.*finite values in column 'psi'"),
    ("psy", PSI, r"r\.csv.*column 'psy' is not a state or output"),
])
def test_bad_record_refused(tmp_path, capsys, column, values, match):
    write_csv(tmp_path / "r.csv", T, 20.0, {column: values})
    rc, err = _run(["--record", str(tmp_path / "r.csv"), "--free", "K_psi", "--out", str(tmp_path / "out")], capsys)
    assert rc == 2
    assert "--record" in err and re.search(match, err), err
    assert not (tmp_path / "out").exists()  # refused before the output directory was made


def test_unsorted_times_and_bad_free_refused(tmp_path, capsys):
    t = T.copy()
    t[[3, 4]] = t[[4, 3]]
    write_csv(tmp_path / "u.csv", t, 20.0, {"psi": PSI})
    rc, err = _run(["--record", str(tmp_path / "u.csv"), "--free", "K_psi"], capsys)
    assert rc == 2 and "u.csv" in err and "unsorted" in err, err
    write_csv(tmp_path / "r.csv", T, 20.0, {"psi": PSI})
    rc, err = _run(["--record", str(tmp_path / "r.csv"), "--free", "F_z", "--load-rule"], capsys)
    assert rc == 2 and "--free" in err and "load rule" in err, err
    rc, err = _run(["--record", str(tmp_path / "r.csv"), "--free", "K_psy"], capsys)
    assert rc == 2 and "K_psy" in err and "K_psi" in err, err
    rc, err = _run(["--record", str(tmp_path / "r.csv"), "--free", "K_psi", "--noise", "delta=1e-4"], capsys)
    assert rc == 2 and "--noise" in err, err
    write_csv(tmp_path / "fast.csv", T, 400.0, {"psi": PSI})
    rc, err = _run(["--record", str(tmp_path / "fast.csv"), "--free", "K_psi"], capsys)
    assert rc == 2 and "fast.csv" in err and "column 'V'" in err, err


@pytest.mark.slow
def test_identify_recovers_the_gear_from_independent_records(tmp_path, capsys):
    """Three noisy records of the standard shimmying case (scipy's DOP853 on the independent NumPy gear),
    inside and outside the unstable band (10.2-58.3 m/s); start 10 % off in K_psi, C_psi, sigma and c1."""
    import json

    from identification_records import TRUTH, synthetic_psi

    files = []
    for i, (V, psi0) in enumerate([(20.0, 0.01), (40.0, 0.01), (65.0, 0.02)]):
        t, z, _ = synthetic_psi(V, psi0, 0.3, 500.0, 2e-4, seed=i + 1)
        write_csv(tmp_path / f"run{i}.csv", t, V, {"psi": z})
        files += ["--record", str(tmp_path / f"run{i}.csv")]
    start = ["--set", "K_psi=22000", "--set", "C_psi=13.5", "--set", "M_s=750", "--set", "sigma=0.33",
             "--set", "c1=-27270", "--load-rule"]
    rc, err = _run(files + start + ["--free", "K_psi,C_psi,sigma,c1", "--rtol", "1e-7", "--atol", "1e-9",
                                    "--json", "--out", str(tmp_path / "out")], capsys)
    assert rc == 0, err
    obj = json.loads(_run.out)
    assert set(obj) == {"estimates", "std_errors", "ci95_low", "ci95_high", "correlation", "free", "residual_rms",
                        "iterations", "converged", "warnings"}
    assert obj["converged"] and obj["free"] == ["K_psi", "C_psi", "sigma", "c1"]
    for key in obj["free"]:
        truth, est = TRUTH[key], obj["estimates"][key]
        assert obj["ci95_low"][key] <= truth <= obj["ci95_high"][key], (key, est, obj["std_errors"][key])
        assert abs(est - truth) < 0.05 * abs(truth), (key, est)
        assert obj["std_errors"][key] < 0.05 * abs(truth), key
    assert set(obj["residual_rms"]) == {str(tmp_path / f"run{i}.csv") for i in range(3)}
    for rms in obj["residual_rms"].values():
        assert 1.5e-4 < rms["psi"] < 2.6e-4  # the noise level, 2e-4 rad
    corr = np.array(obj["correlation"])
    np.testing.assert_allclose(np.diag(corr), 1.0)
    names = {p.name for p in (tmp_path / "out").iterdir()}
    assert {"params.toml", "identification.json", "run0_fit.png", "run2_residuals.csv"} <= names
    assert "K_psi = " in (tmp_path / "out" / "params.toml").read_text()
