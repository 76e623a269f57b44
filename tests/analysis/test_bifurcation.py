"""Hopf curves in two parameters and their codimension-two points, against independent computations.

References: critical speeds by bisection on the spectral abscissa (`critical_speeds`, a different
algorithm from the Newton-continued defining system), `numpy.linalg.eigvals` of the Jacobian at the
refined points, SciPy's `brentq` and `minimize_scalar` for the fold of a Hopf curve, and the first
Lyapunov coefficient re-evaluated at the refined Bautin point (`hopf_point`, tested on its own in
test_criticality.py).
"""

import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import brentq, minimize_scalar

import shimmy_jax as sj
from shimmy_jax import bifurcation_diagram
from shimmy_jax.cli import main

SOMIESKI_BOX = dict(key="F_z", y_min=2000.0, y_max=40000.0, v_min=1.0, v_max=150.0)


@pytest.fixture(scope="module")
def somieski_diagram():
    return bifurcation_diagram(None, **SOMIESKI_BOX, model=sj.Somieski(), ds=0.05, n_lines=2)


_abscissa_jit = jax.jit(lambda p, v: sj.spectral_abscissa(p, v, model=sj.Somieski()))


def _abscissa(fz, v):
    return _abscissa_jit(sj.SomieskiParams.defaults().replace(F_z=fz), jnp.asarray(v))


def test_somieski_curve_points_are_critical_speeds(somieski_diagram):
    (curve,) = somieski_diagram.hopf_curves
    assert len(curve["speed_mps"]) >= 5
    model = sj.Somieski()
    for i in (0, len(curve["y"]) // 2, -1):
        y, V = curve["y"][i], curve["speed_mps"][i]
        report = sj.critical_speeds(sj.SomieskiParams.defaults().replace(F_z=y), 1.0, 150.0, model=model).report()
        assert min(abs(v - V) for v in report.critical_speeds_mps) < 1e-6 * V
        assert curve["lyapunov_1"][i] == pytest.approx(sj.hopf_point(sj.SomieskiParams.defaults().replace(F_z=y), V,
                                                                     model=model).lyapunov_1, rel=1e-6)


def test_somieski_fold_is_the_lowest_load_of_the_curve(somieski_diagram):
    folds = [p for p in somieski_diagram.points if p["type"] == "fold"]
    assert len(folds) == 1
    fold = folds[0]
    assert fold["lyapunov_2"] is None and len(fold["frequency_hz"]) == 1

    # Independent: the Hopf load at each speed by brentq on the spectral abscissa, minimised over speed.
    def hopf_load(v):
        return brentq(lambda fz: float(_abscissa(fz, v)), 3000.0, 40000.0, xtol=1e-9, rtol=1e-14)

    best = minimize_scalar(hopf_load, bracket=(80.0, 100.0, 130.0), tol=1e-10)
    assert fold["y"] == pytest.approx(best.fun, rel=1e-8)
    assert fold["speed_mps"] == pytest.approx(best.x, rel=1e-4)  # a flat minimum: V to the root of y's tolerance
    assert abs(float(_abscissa(fold["y"], fold["speed_mps"]))) < 1e-8


def test_bifurcation_refuses_bad_input():
    with pytest.raises(sj.ParameterError, match="Fz"):
        bifurcation_diagram(None, "Fz", 1.0, 2.0, model=sj.Somieski())
    with pytest.raises(sj.ArgumentError, match="y_max"):
        bifurcation_diagram(None, "F_z", 3000.0, 2000.0, model=sj.Somieski())
    with pytest.raises(sj.ArgumentError, match=r"y_min = -5.0 .*the range of F_z"):
        bifurcation_diagram(None, "F_z", -5.0, 2000.0, model=sj.Somieski())


def test_cli_bifurcation_json_out_and_refusals(tmp_path, capsys):
    argv = ["bifurcation", "--model", "somieski", "--y", "F_z", "--y-min", "2000", "--y-max", "40000",
            "--v-min", "1", "--v-max", "150"]
    assert main(argv + ["--json", "--out", str(tmp_path / "b")]) == 0
    obj = json.loads(capsys.readouterr().out)
    assert set(obj) == {"parameter", "hopf_curves", "points", "fold_cycle_curves"} and obj["parameter"] == "F_z"
    assert set(obj["hopf_curves"][0]) == {"speed_mps", "y", "frequency_hz", "lyapunov_1"}
    assert [p["type"] for p in obj["points"]] == ["fold"]
    assert set(obj["points"][0]) == {"type", "speed_mps", "y", "frequency_hz", "lyapunov_2"}
    assert json.loads((tmp_path / "b" / "bifurcation.json").read_text()) == obj
    assert (tmp_path / "b" / "bifurcation_plane.png").stat().st_size > 1000
    # A box with no Hopf point: said so, exit 0.
    assert main(argv[:7] + ["--y-max", "5000", "--v-min", "1", "--v-max", "150"]) == 0
    assert "no Hopf point" in capsys.readouterr().out
    # --folds: computed (Somieski's onset is supercritical on the lines searched: no fold of cycles).
    assert main(argv + ["--folds", "--json"]) == 0
    folded = json.loads(capsys.readouterr().out)
    assert set(folded) == set(obj) and folded["hopf_curves"] == obj["hopf_curves"]
    assert all(set(c) == {"speed_mps", "y", "amplitude_rad"} for c in folded["fold_cycle_curves"])
    assert main(argv[:4] + ["Fz"] + argv[5:]) != 0
    assert "Fz" in capsys.readouterr().err
    assert main(argv[:6] + ["-5"] + argv[7:]) != 0
    assert "--y-min = -5.0" in capsys.readouterr().err


@pytest.mark.slow
def test_nlg5_friction_bautin_point(standard_params):
    params = standard_params.replace(friction_smoothing=1.0)
    d = bifurcation_diagram(params, "M_friction", 0.0, 0.5, 0.5, 90.0, ds=0.03, n_lines=1)
    bautins = sorted((p for p in d.points if p["type"] == "bautin"), key=lambda p: p["speed_mps"])
    assert len(bautins) == 2
    for b in bautins:
        point = sj.hopf_point(params.replace(M_friction=b["y"]), b["speed_mps"])
        assert point.speed_mps == pytest.approx(b["speed_mps"], rel=1e-9)
        assert abs(point.lyapunov_1) < 1e-8 * point.scale and point.criticality == "degenerate"
        below = sj.hopf_point(params.replace(M_friction=b["y"] * 0.9), b["speed_mps"])
        above = sj.hopf_point(params.replace(M_friction=b["y"] * 1.1), b["speed_mps"])
        assert below.criticality == "supercritical" and above.criticality == "subcritical"
        # l2 < 0: the fold-of-cycles curve leaves on the subcritical side (checked against the fold
        # curve's amplitudes in test_cycle_folds.py).
        assert b["lyapunov_2"] < 0
    assert [b["lyapunov_2"] for b in bautins] == pytest.approx([-1.3517e-4, -5.6181e-4], rel=1e-3)


@pytest.mark.slow
def test_thota7_double_hopf_points_have_two_pairs_on_the_axis():
    model = sj.Thota7()
    d = bifurcation_diagram(None, "F_z", 20e3, 200e3, 0.5, 90.0, model=model, ds=0.03)
    doubles = [p for p in d.points if p["type"] == "double_hopf"]
    assert len(doubles) >= 2
    for p in doubles:
        A = sj.linearise(sj.Thota7Params.defaults().replace(F_z=p["y"]), jnp.asarray(p["speed_mps"]), model=model)
        w = np.linalg.eigvals(np.asarray(A))
        on_axis = w[(w.imag > 1e-6) & (np.abs(w.real) < 1e-8 * np.abs(w))]
        assert len(on_axis) == 2
        assert sorted(np.abs(on_axis.imag) / (2 * math.pi)) == pytest.approx(sorted(p["frequency_hz"]), rel=1e-8)
