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
