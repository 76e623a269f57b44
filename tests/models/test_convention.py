"""One calling convention: every entry point takes the parameter set first and the model as `model=`.

The model-first order of the analysis and design functions still works for one release, with a
DeprecationWarning, and gives the same numbers.
"""

import inspect

import numpy as np
import pytest

import shimmy_jax as sj


def _entry_points():
    return {name: fn for name, fn in vars(sj).items() if inspect.isfunction(fn)
            and "model" in inspect.signature(fn).parameters}


def test_every_entry_point_takes_model_as_a_keyword():
    found = _entry_points()
    assert {"simulate", "sweep", "critical_speeds", "tune_damper", "risk", "calibrate", "solve"} <= set(found)
    for name, fn in found.items():
        params = inspect.signature(fn).parameters
        assert params["model"].kind is inspect.Parameter.KEYWORD_ONLY, name
        assert next(iter(params)) != "model", name


def test_the_model_first_order_warns_and_gives_the_same_result(standard_params):
    model = sj.NLG5()
    new = sj.critical_speeds(standard_params, 0.5, 90.0, model=model, n_grid=60)
    with pytest.warns(DeprecationWarning, match=r"call critical_speeds\(params, \.\.\., model=model\)"):
        old = sj.critical_speeds(model, standard_params, 0.5, 90.0, n_grid=60)
    np.testing.assert_array_equal(np.asarray(old.speeds), np.asarray(new.speeds))
    default = sj.spectral_abscissa(standard_params, 30.0)  # model=None: the paper's NLG5
    with pytest.warns(DeprecationWarning, match="spectral_abscissa"):
        assert float(sj.spectral_abscissa(model, standard_params, 30.0)) == float(default)


def test_load_targets_takes_the_model_as_a_keyword(tmp_path):
    path = tmp_path / "t.toml"
    path.write_text('[free]\nC_psi = [1.0, 100.0]\n\n[[case]]\nname = "a"\ncritical_speeds_kmh = [54.0]\n')
    cases, free = sj.load_targets(path, model=sj.NLG5())
    with pytest.warns(DeprecationWarning, match=r"load_targets\(path, model=model\)"):
        assert sj.load_targets(path, sj.NLG5()) == (cases, free)


def test_a_model_given_twice_is_refused(standard_params):
    with pytest.raises(TypeError, match="model both as its first argument and as model="):
        sj.linearise(sj.NLG5(), standard_params, 30.0, model=sj.NLG5())


def test_another_model_by_keyword():
    model = sj.Somieski()
    J = sj.linearise(model.Params.defaults(), 10.0, model=model)
    assert np.shape(J) == (len(model.state_names),) * 2
