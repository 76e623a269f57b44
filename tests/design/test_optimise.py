"""Damper tuning, checked against an independent NumPy eigenvalue scan and bisection on C_psi.

The reference truth: the eigenvalues of a central finite-difference Jacobian (step 1e-7 per
state) of `reference_nlg5.rhs` (an independent NumPy implementation of the model) at the
straight-running state y = 0, scanned on a speed grid with the worst grid cell refined by a
bounded scalar maximisation (scipy), and a bisection on C_psi written in this file.
"""


import json

import numpy as np
import pytest
from reference_nlg5 import TABLE1, rhs
from scipy.optimize import minimize_scalar

import shimmy_jax as sj
from shimmy_jax import tune_damper
from shimmy_jax.cli import main
from shimmy_jax.design._objective import max_real_part_check

STANDARD = dict(TABLE1, K_psi=20000.0, C_psi=15.0, M_s=750.0, F_z=750.0 * 9.81)


def np_abscissa(p, V, h=1e-7):
    """Largest real part of the eigenvalues of the FD Jacobian of the NumPy model at y = 0, 1/s."""
    n = 9
    J = np.empty((n, n))
    for k in range(n):
        e = np.zeros(n)
        e[k] = h
        J[:, k] = (rhs(0.0, e, p, V) - rhs(0.0, -e, p, V)) / (2 * h)
    return float(np.max(np.linalg.eigvals(J).real))


def np_worst(p, v_min, v_max, n=160):
    """max over [v_min, v_max] of the abscissa: grid scan, then the worst cell refined."""
    grid = np.linspace(v_min, v_max, n)
    a = np.array([np_abscissa(p, v) for v in grid])
    i = int(np.argmax(a))
    lo, hi = grid[max(i - 1, 0)], grid[min(i + 1, n - 1)]
    res = minimize_scalar(lambda v: -np_abscissa(p, v), bounds=(lo, hi), method="bounded",
                          options=dict(xatol=1e-6))
    return max(float(a[i]), -float(res.fun))


def np_min_damping(p, v_min, v_max, lo, hi, rtol=2e-5):
    """Independent bisection on C_psi: the smallest C_psi with max real part <= 0."""
    assert np_worst(dict(p, C_psi=lo), v_min, v_max) > 0 and np_worst(dict(p, C_psi=hi), v_min, v_max) <= 0
    while hi - lo > rtol * hi:
        mid = 0.5 * (lo + hi)
        if np_worst(dict(p, C_psi=mid), v_min, v_max) <= 0:
            hi = mid
        else:
            lo = mid
    return 0.5 * (lo + hi)


@pytest.fixture(scope="module")
def standard():
    return sj.NLG5Params.defaults().replace(K_psi=20000.0, C_psi=15.0, M_s=750.0).with_load_rule()


@pytest.fixture(scope="module")
def tuned(standard):
    return tune_damper(standard, 1.0, 80.0, model=sj.NLG5())


@pytest.fixture(scope="module")
def true_minimum():
    return np_min_damping(STANDARD, 1.0, 80.0, 15.0, 45.0)


def test_tuned_damping_matches_independent_bisection(tuned, true_minimum):
    assert tuned.converged
    assert abs(tuned.C_psi - true_minimum) <= 0.01 * true_minimum
    assert tuned.K_psi == 20000.0
    assert tuned.iterations > 0 and len(tuned.log) == tuned.iterations


def test_tuned_design_is_stable_on_a_fine_grid(tuned):
    p = dict(STANDARD, C_psi=tuned.C_psi)
    grid = np.linspace(1.0, 80.0, 800)
    worst = max(np_abscissa(p, v) for v in grid)
    assert worst <= 0.0
    assert tuned.max_real_part <= 0.0
    # and it is the smallest: 1 % less damping shimmies (the NumPy model agrees)
    assert np_worst(dict(STANDARD, C_psi=0.99 * tuned.C_psi), 1.0, 80.0) > 0


@pytest.mark.slow
def test_margin_is_met_and_costs_damping(standard, tuned):
    r = tune_damper(standard, 1.0, 80.0, margin=0.2, iterations=60, model=sj.NLG5())
    assert r.converged and r.C_psi > tuned.C_psi
    assert np_worst(dict(STANDARD, C_psi=r.C_psi), 1.0, 80.0) <= -0.2 + 1e-6


def test_impossible_margin_is_reported_not_converged(standard):
    # The bending mode's real part is -C_delta / (2 I_x) = -0.5 1/s whatever C_psi is.
    r = tune_damper(standard, 1.0, 80.0, margin=0.6, iterations=20, model=sj.NLG5())
    assert not r.converged
    assert "no stable design inside the bounds" in r.message
    assert r.max_real_part > -0.6


def test_upper_bound_too_low_is_reported_not_converged(standard):
    """The smooth phase ends at the upper bound of C_psi, unstable there: a result, not an exception."""
    r = tune_damper(standard, 1.0, 80.0, c_bounds=(1.0, 2.0), n_speeds=20, iterations=20, model=sj.NLG5())
    assert not r.converged and r.C_psi == 2.0
    assert "no stable design inside the bounds" in r.message and "upper bound" in r.message
    assert np_worst(dict(STANDARD, C_psi=2.0), 1.0, 80.0) > 0  # the independent model: unstable at C_psi = 2


@pytest.mark.slow
def test_load_range_needs_more_damping(standard, tuned):
    r = tune_damper(standard, 1.0, 80.0, fz_range=(6000.0, 12000.0), iterations=60, model=sj.NLG5())
    assert r.converged and r.C_psi >= tuned.C_psi
    worst = max(np_worst(dict(STANDARD, C_psi=r.C_psi, F_z=fz), 1.0, 80.0, n=80) for fz in (6000.0, 9000.0, 12000.0))
    assert worst <= 1e-9


def test_check_agrees_with_numpy(standard):
    a, v, _ = max_real_part_check(sj.NLG5(), standard, 1.0, 80.0)
    assert a == pytest.approx(np_worst(STANDARD, 1.0, 80.0), abs=1e-6)


@pytest.mark.parametrize("kw, key", [
    (dict(margin=-1.0), "margin"),
    (dict(free=("K_psi",)), "free"),
    (dict(free=("C_psi", "K_psi")), "k_bounds"),
    (dict(c_bounds=(10.0, 5.0)), "C_psi bounds"),
    (dict(c_bounds=(0.0, 5.0)), "C_psi lower bound"),
    (dict(fz_range=(9000.0, 8000.0)), "fz_max"),
])
def test_bad_arguments_name_the_argument(standard, kw, key):
    with pytest.raises(sj.ArgumentError, match=key) as info:
        tune_damper(standard, 1.0, 80.0, **kw, model=sj.NLG5())
    assert info.value.key == key and "--" not in info.value.key  # library errors name library arguments


def test_cli_tune_damper_json_and_files(tmp_path, capsys, tuned):
    out = tmp_path / "tune"
    argv = ["tune-damper", "--set", "K_psi=20000", "--set", "C_psi=15", "--set", "M_s=750", "--load-rule",
            "--v-min", "1", "--v-max", "80", "--iterations", "40", "--out", str(out), "--json"]
    assert main(argv) == 0
    obj = json.loads(capsys.readouterr().out)
    assert set(obj) == {"C_psi", "K_psi", "max_real_part", "iterations", "converged"}
    assert obj["converged"] is True and obj["iterations"] == 40 and obj["K_psi"] == 20000.0
    assert obj["C_psi"] == pytest.approx(tuned.C_psi, rel=2e-4) and obj["max_real_part"] <= 0
    for name in ("tuning.png", "tuning_log.csv", "tuning.json", "tuned_params.toml"):
        assert (out / name).exists()
    assert main(argv) == 2  # files exist: refused without --force
    assert "--force" in capsys.readouterr().err


def test_cli_tune_damper_failure_exit_status(capsys):
    argv = ["tune-damper", "--set", "K_psi=20000", "--set", "C_psi=15", "--load-rule", "--margin", "0.6",
            "--iterations", "5", "--json"]
    assert main(argv) == 1
    obj = json.loads(capsys.readouterr().out)
    assert obj["converged"] is False
    assert main(["tune-damper", "--fz-min", "8000"]) == 2
    assert "--fz-min/--fz-max" in capsys.readouterr().err


@pytest.mark.slow
def test_robust_minimisation_lowers_the_expected_amplitude(standard, tmp_path):
    import jax

    from shimmy_jax import AmplitudeSettings, robust_minimise

    rough = sj.RoughRunway(n_harmonics=16)
    runways = [rough.realise(jax.random.PRNGKey(1))]
    settings = AmplitudeSettings(t_final=1.0, window=0.3, psi0=0.05, rtol=1e-7, atol=1e-9, measure="steady")
    bounds = {"K_psi": (1.5e4, 3e4), "C_psi": (10.0, 20.0)}
    r = robust_minimise(
        standard, (20.0, 40.0), runways, bounds, settings=settings, iterations=4, learning_rate=0.1,
        figure=tmp_path / "robust.png", model=sj.NLG5(),
    )
    assert r.objective_after < r.objective_before
    assert all(bounds[k][0] <= r.final[k] <= bounds[k][1] for k in bounds)
    assert (tmp_path / "robust.png").exists()
    # the reported amplitudes are those of independent single runs at the final design
    run = sj.simulate(r.params, 40.0, runway=runways[0], ts=settings.save_times, psi0=0.05, rtol=1e-7, atol=1e-9)
    assert r.amplitude_after[1, 0] == pytest.approx(float(sj.steady_amplitude(run["psi"][1:])), rel=1e-9)


def test_robust_minimisation_refuses_a_failing_start(standard):
    from shimmy_jax import AmplitudeSettings, robust_minimise

    settings = AmplitudeSettings(t_final=0.5, window=0.2, max_steps=20)
    with pytest.raises(sj.ArgumentError, match="lane"):
        robust_minimise(
            standard, (30.0,), [sj.FlatRunway()], {"C_psi": (5.0, 50.0)}, settings=settings, model=sj.NLG5(),
        )


@pytest.mark.slow
def test_stiffness_free_within_bounds(standard, tuned):
    r = tune_damper(
        standard, 1.0, 80.0, free=("C_psi", "K_psi"), k_bounds=(15000.0, 30000.0), iterations=150, model=sj.NLG5(),
    )
    assert r.converged and 15000.0 <= r.K_psi <= 30000.0
    # the optimiser moves K_psi to where less damping is needed, and the damping it finds there is
    # the true minimum for that K_psi (independent NumPy bisection)
    assert r.C_psi < tuned.C_psi
    truth = np_min_damping(dict(STANDARD, K_psi=r.K_psi), 1.0, 80.0, 5.0, 45.0)
    assert abs(r.C_psi - truth) <= 0.01 * truth
