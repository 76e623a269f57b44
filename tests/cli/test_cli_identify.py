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
    return rc, capsys.readouterr().err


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
