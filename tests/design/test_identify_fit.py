"""identify on a record of the independent NumPy gear: initial="rest", single shooting, the result's JSON."""

import json

import numpy as np
import pytest
from identification_records import TRUTH, synthetic_psi

import shimmy_jax as sj


def test_rest_start_single_shooting_recovers_k_psi(standard_params):
    t, z, _ = synthetic_psi(30.0, 0.01, 0.15, 1000.0, 1e-4, seed=7)
    rec = sj.Record(t=t, speed=30.0, channels={"psi": z}, name="V30")
    start = standard_params.replace(K_psi=21500.0).with_load_rule()
    fit = sj.identify(rec, start, "K_psi", initial="rest", method="single", noise={"psi": 1e-4}, load_rule=True,
                      rtol=1e-8, atol=1e-10)
    assert fit.converged and fit.estimated_states == () and fit.free == ("K_psi",)
    assert fit.covers(TRUTH) == {"K_psi": True}, fit.summary()
    assert abs(fit.estimates["K_psi"] - TRUTH["K_psi"]) < 0.01 * TRUTH["K_psi"]
    assert fit.noise == {"psi": 1e-4} and fit.noise_estimated == {"psi": False}
    assert 0.7e-4 < fit.residual_rms["V30"]["psi"] < 1.3e-4
    obj = json.loads(json.dumps(fit.to_json_dict(), allow_nan=False))
    assert obj["params"]["K_psi"] == pytest.approx(fit.estimates["K_psi"]) and "fitted" not in obj
    np.testing.assert_allclose(obj["correlation"], [[1.0]])


@pytest.mark.slow  # 20 s: a two-key fit and its profiles
def test_profile_likelihood_intervals_match_gauss_newton_on_a_near_linear_fit(standard_params):
    # 0.15 s of record at 30 m/s with 1e-4 rad of noise pins K_psi and C_psi to a few standard errors of
    # 1e-4 relative, where the model is linear in them: the profile interval must then be the
    # Gauss-Newton one, estimate +- 1.96 se, to a small fraction of se (measured: within 0.1 se).
    from shimmy_jax.cli._identify import _json

    t, z, _ = synthetic_psi(30.0, 0.01, 0.15, 1000.0, 1e-4, seed=7)
    rec = sj.Record(t=t, speed=30.0, channels={"psi": z}, name="V30")
    start = standard_params.replace(K_psi=21500.0, C_psi=14.0).with_load_rule()
    fit = sj.identify(rec, start, "K_psi,C_psi", initial="rest", method="single", noise={"psi": 1e-4},
                      load_rule=True, profile=True)
    assert fit.converged and not fit.warnings, fit.warnings
    for key in fit.free:
        se = fit.std_errors[key]
        assert abs(fit.profile_low[key] - fit.ci95_low[key]) < 0.15 * se, key
        assert abs(fit.profile_high[key] - fit.ci95_high[key]) < 0.15 * se, key
        assert fit.profile_low[key] < fit.estimates[key] < fit.profile_high[key]
    obj = _json(fit)
    assert obj["profile_low"] == fit.profile_low and obj["profile_high"] == fit.profile_high
    plain = sj.identify(rec, start, "K_psi", initial="rest", method="single", noise={"psi": 1e-4}, load_rule=True)
    assert plain.profile_low is None and "profile_low" not in _json(plain)


@pytest.mark.slow  # about a minute: 24 fits
def test_intervals_cover_the_truth_over_repeated_noise_draws(standard_params):
    # 24 noise draws on one exact record of the independent gear; K_psi and C_psi fitted with every
    # observable initial state. For exact 95 % intervals the count of draws whose interval of one key
    # holds the truth is binomial (24, 0.95): 18 or fewer has probability 0.1 %; and that key's
    # standardised errors (estimate - truth) / se have an RMS whose 95 % range over 24 draws is
    # 0.72-1.28 (chi-square, 24 degrees of freedom). Both catch intervals too narrow or too wide by
    # a third. The seeds are fixed: the outcome is the same on every run.
    t, _, exact = synthetic_psi(30.0, 0.01, 0.15, 1000.0, 1e-4, seed=0)
    start = standard_params.replace(K_psi=21000.0, C_psi=14.0).with_load_rule()
    held, z_scores = {"K_psi": 0, "C_psi": 0}, {"K_psi": [], "C_psi": []}
    for seed in range(100, 124):
        z = exact + np.random.default_rng(seed).normal(0.0, 1e-4, t.size)
        rec = sj.Record(t=t, speed=30.0, channels={"psi": z}, name="V30")
        fit = sj.identify(rec, start, "K_psi,C_psi", method="single", noise={"psi": 1e-4}, load_rule=True)
        assert fit.converged, fit.summary()
        for k, ok in fit.covers(TRUTH).items():
            held[k] += ok
            z_scores[k].append((fit.estimates[k] - TRUTH[k]) / fit.std_errors[k])
    rms = {k: float(np.sqrt(np.mean(np.square(v)))) for k, v in z_scores.items()}
    print(f"intervals holding the truth in 24 draws: {held}; RMS standardised errors {rms}")
    for k in held:
        assert held[k] >= 19, (k, held[k])
        assert 0.72 <= rms[k] <= 1.28, (k, rms[k])
