"""Calibration: target files, the least-squares fit, the shipped preset.

Ground truth for critical speeds: the independent NumPy model (`reference_nlg5.rhs`), the
eigenvalues of its central finite-difference Jacobian (step 1e-7) and a bisection on the speed
written here (to 1e-7 m/s), not the code under test.
"""

import json
from pathlib import Path

import numpy as np
import pytest
from reference_nlg5 import TABLE1, rhs

import shimmy_jax as sj
from shimmy_jax import calibrate, load_targets
from shimmy_jax.cli import main


def np_abscissa(p, V, h=1e-7):
    J = np.empty((9, 9))
    for k in range(9):
        e = np.zeros(9)
        e[k] = h
        J[:, k] = (rhs(0.0, e, p, V) - rhs(0.0, -e, p, V)) / (2 * h)
    return float(np.max(np.linalg.eigvals(J).real))


def np_critical_speeds(p, v_min=0.5, v_max=90.0, n=180):
    grid = np.linspace(v_min, v_max, n)
    a = np.array([np_abscissa(p, v) for v in grid])
    out = []
    for i in np.nonzero(np.sign(a[1:]) != np.sign(a[:-1]))[0]:
        lo, hi = grid[i], grid[i + 1]
        s = np.sign(a[i])
        while hi - lo > 1e-7:
            mid = 0.5 * (lo + hi)
            if np.sign(np_abscissa(p, mid)) == s:
                lo = mid
            else:
                hi = mid
        out.append(0.5 * (lo + hi))
    return out


BANDS = """
[free]
K_psi = [2000.0, 200000.0]
C_psi = [0.5, 200.0]
I_p = [0.05, 20.0]
n = [0.005, 0.5]

[[case]]
name = "750"
set = { M_s = 750.0 }
load_rule = true
critical_speeds_kmh = [54.0, 152.0]

[[case]]
name = "1000"
set = { M_s = 1000.0 }
load_rule = true
critical_speeds_kmh = [33.0, 210.0]
"""


@pytest.mark.slow  # kept out of the default run (under 10 minutes)
def test_band_fit_reproduces_targets_by_independent_scan(tmp_path):
    path = tmp_path / "t.toml"
    path.write_text(BANDS)
    model = sj.NLG5()
    cases, free = load_targets(path, model=model)
    start = sj.NLG5Params.defaults().replace(K_psi=20000.0, C_psi=15.0)
    r = calibrate(start, cases, free, fit_amplitudes=False, model=model)
    assert r.converged and not r.at_bound
    assert all(abs(row["residual"]) < 1e-6 for row in r.rows if row["quantity"].startswith("critical"))
    for m_s, target in ((750.0, (54.0, 152.0)), (1000.0, (33.0, 210.0))):
        p = dict(TABLE1, **r.fitted, M_s=m_s, F_z=m_s * 9.81)
        got = np.array(np_critical_speeds(p)) * 3.6
        assert got == pytest.approx(target, abs=1e-3)


def test_preset_loads_and_is_what_the_docs_say():
    p = sj.preset("paper-calibrated")
    assert isinstance(p, sj.NLG5Params)
    text = (Path(__file__).resolve().parents[2] / "docs" / "calibration.md").read_text(encoding="utf-8")
    for k in ("K_psi", "C_psi", "I_p", "n"):
        assert f"{float(getattr(p, k)):.6g}" in text
    # Everything else is Table 1 / the spec defaults.
    d = sj.NLG5Params.defaults()
    for k in d.keys():
        if k not in ("K_psi", "C_psi", "I_p", "n"):
            assert float(getattr(p, k)) == float(getattr(d, k))


def test_preset_bands_by_independent_scan():
    p = sj.preset("paper-calibrated")
    for m_s, target in ((750.0, (54.0, 152.0)), (1000.0, (33.0, 210.0))):
        q = dict(p.to_dict(), M_s=m_s, F_z=m_s * 9.81)
        got = np.array(np_critical_speeds(q)) * 3.6
        assert got == pytest.approx(target, rel=0.05)


def test_cli_preset_option(capsys):
    assert main(["params", "--preset", "paper-calibrated", "--toml"]) == 0
    out = capsys.readouterr().out
    assert f"K_psi = {float(sj.preset('paper-calibrated').K_psi)!r}" in out
    assert main(["params", "--preset", "nope"]) == 2
    assert "--preset" in capsys.readouterr().err


@pytest.mark.parametrize("text, key", [
    (BANDS.replace("load_rule = true\ncritical_speeds_kmh = [54.0, 152.0]", "load_rul = true"), "load_rul"),
    (BANDS.replace("[54.0, 152.0]", "[152.0, 54.0]"), "critical_speeds"),
    (BANDS.replace("I_p = [0.05, 20.0]", "I_p = [20.0, 0.05]"), "I_p"),
    (BANDS.replace("M_s = 750.0", "M_s = -750.0"), "M_s"),
    ("[free]\nK_psi = [1.0, 2.0]\n", "case"),
])
def test_bad_target_files(tmp_path, text, key):
    path = tmp_path / "t.toml"
    path.write_text(text)
    with pytest.raises(sj.ParameterError, match=key):
        load_targets(path, model=sj.NLG5())


def test_json_targets_and_cli(tmp_path, capsys):
    import tomllib

    path = tmp_path / "t.json"
    path.write_text(json.dumps(tomllib.loads(BANDS)))
    argv = ["calibrate", "--set", "K_psi=20000", "--set", "C_psi=15", "--targets", str(path), "--json",
            "--out", str(tmp_path / "out")]
    assert main(argv) == 0
    obj = json.loads(capsys.readouterr().out)
    assert obj["converged"] and len(obj["targets"]) == 4
    assert (tmp_path / "out" / "calibrated_params.toml").exists()
