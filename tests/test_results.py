"""Every result is immutable and has `to_json_dict()`: plain values that `json.dumps` writes as strict JSON.

Inputs (parameter sets, models, runways, speed profiles, settings, distributions, target cases) are
not results; everything else the package exports as a class is.
"""

import dataclasses
import inspect
import json

import numpy as np
import pytest

import shimmy_jax as sj

INPUTS = {"Parameters", "ParamInfo", "NLG5Params", "SomieskiParams", "Thota7Params", "GearModel", "NLG5", "Somieski",
          "Thota7", "Runway", "FlatRunway", "HarmonicRunway", "MeasuredRunway", "RoughRunway", "SpeedProfile",
          "LinearSpeed", "TabulatedSpeed", "AmplitudeSettings", "Uncertain", "CalibrationCase", "Status"}


def _result_classes():
    return {name: cls for name, cls in vars(sj).items() if inspect.isclass(cls) and name not in INPUTS
            and not issubclass(cls, BaseException)}


def test_every_result_class_is_immutable_and_has_to_json_dict():
    found = _result_classes()
    assert {"SweepResult", "SimulationResult", "CriticalSpeeds", "CycleBranch", "RootLocus", "RiskResult"} <= set(found)
    for name, cls in found.items():
        assert callable(getattr(cls, "to_json_dict", None)), name
        if dataclasses.is_dataclass(cls):
            assert cls.__dataclass_params__.frozen, name
        else:
            assert issubclass(cls, tuple), name  # a NamedTuple: a pytree jitted code returns


def _strict(obj):
    return json.loads(json.dumps(obj, allow_nan=False))


def test_results_serialise_to_strict_json(standard_params):
    run = sj.simulate(standard_params, 30.0, t_final=0.05)
    obj = _strict(run.to_json_dict())
    assert obj["status"] == "ok" and obj["params"]["K_psi"] == standard_params.K_psi
    assert len(obj["ts"]) == len(run.ts) and len(obj["ys"][0]) == len(run.state_names)

    crit = sj.critical_speeds(standard_params, 0.5, 90.0, n_grid=40)
    obj = _strict(crit.to_json_dict())
    assert obj["model"] == "nlg5"
    np.testing.assert_allclose([v for v in obj["speeds"] if v is not None], np.asarray(crit.speeds)[crit.valid])
    assert _strict(crit.report().to_json_dict()) == json.loads(crit.report().to_json())

    locus = sj.root_locus(standard_params, [10.0, 20.0])
    obj = _strict(locus.to_json_dict())
    w = np.asarray(obj["eigenvalues"])  # [re, im] pairs
    np.testing.assert_allclose(w[..., 0] + 1j * w[..., 1], locus.eigenvalues)

    modes = sj.modes(standard_params, 20.0)
    assert len(_strict(modes.to_json_dict())["eigenvalues"]) == len(modes.eigenvalues)
    smap = sj.stability_map(standard_params, "speed", [10.0, 30.0], "C_psi", [5.0, 50.0])
    assert np.shape(_strict(smap.to_json_dict())["max_real_part"]) == np.shape(smap.max_real_part)


def test_dict_access_of_a_root_locus_is_deprecated(standard_params):
    locus = sj.root_locus(standard_params, [10.0])
    with pytest.warns(DeprecationWarning, match=r"root_locus\(\.\.\.\)\.speeds"):
        np.testing.assert_array_equal(locus["speeds"], locus.speeds)
    with pytest.raises(KeyError):
        locus["nope"]
    assert "speeds" in locus and "nope" not in locus
    with pytest.warns(DeprecationWarning):
        as_dict = dict(locus)
    assert set(as_dict) == {"speeds", "eigenvalues", "dominant", "mode_names"}


def test_cycle_branch_to_json_is_deprecated():
    branch = sj.CycleBranch(parameter="speed", values=np.array([]), cycles=[], folds=[], period_doublings=[],
                            end_reasons=["no cycle"])
    assert _strict(branch.to_json_dict())["parameter"] == "speed"
    with pytest.warns(DeprecationWarning, match="to_json_dict"):
        assert branch.to_json() == branch.to_json_dict()
    with pytest.raises(dataclasses.FrozenInstanceError):
        branch.parameter = "C_psi"


def test_status_codes_names_and_messages():
    assert [s.label for s in sj.Status] == list(sj.STATUS_NAMES)
    assert sj.Status(1) is sj.Status.MAX_STEPS and "max_steps" in sj.Status.MAX_STEPS.message
    run = sj.simulate(sj.NLG5Params.defaults(), 30.0, t_final=0.5, max_steps=5, throw=False)
    assert run.status == sj.Status.MAX_STEPS.label and run.message == sj.Status.MAX_STEPS.message
