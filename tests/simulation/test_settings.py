"""One `RunSettings` for the entry points: the same numbers as the keyword arguments, keywords winning,
None fields taking each entry point's own defaults."""

import numpy as np
import pytest

import shimmy_jax as sj

SETTINGS = sj.RunSettings(t_final=0.3, window=0.1, psi0=0.02, rtol=1e-7, atol=1e-9)


def test_simulate_takes_settings_as_its_keywords(standard_params):
    by_keywords = sj.simulate(standard_params, 30.0, t_final=0.3, psi0=0.02, rtol=1e-7, atol=1e-9)
    by_settings = sj.simulate(standard_params, 30.0, settings=SETTINGS)
    np.testing.assert_array_equal(by_settings.ys, by_keywords.ys)
    overridden = sj.simulate(standard_params, 30.0, settings=SETTINGS.replace(t_final=2.0), t_final=0.3)
    np.testing.assert_array_equal(overridden.ys, by_keywords.ys)


def test_none_fields_take_the_entry_points_defaults(standard_params):
    plain = sj.simulate(standard_params, 30.0, t_final=0.2)
    empty = sj.simulate(standard_params, 30.0, t_final=0.2, settings=sj.RunSettings())
    np.testing.assert_array_equal(empty.ys, plain.ys)
    assert sj.AmplitudeSettings.of(sj.RunSettings(rtol=1e-9)) == sj.AmplitudeSettings(rtol=1e-9)
    assert sj.AmplitudeSettings.of(None) == sj.AmplitudeSettings()


def test_amplitude_takes_any_run_settings(standard_params):
    a = sj.amplitude(standard_params, 30.0, settings=sj.AmplitudeSettings(t_final=0.3, window=0.1, psi0=0.02,
                                                                           rtol=1e-7, atol=1e-9))
    b = sj.amplitude(standard_params, 30.0, settings=SETTINGS)
    assert float(a) == float(b)


def test_settings_are_checked_like_keywords(standard_params):
    with pytest.raises(sj.ArgumentError, match="settings"):
        sj.simulate(standard_params, 30.0, settings={"t_final": 0.3})
    with pytest.raises(sj.ArgumentError, match="rtol"):
        sj.simulate(standard_params, 30.0, settings=sj.RunSettings(t_final=0.3, rtol=-1.0))
    with pytest.raises(sj.ArgumentError, match="window"):
        sj.amplitude(standard_params, 30.0, settings=sj.RunSettings(t_final=0.3, window=0.5))


def test_sweep_takes_settings_as_its_keywords(standard_params):
    speeds = [20.0, 40.0]
    by_keywords = sj.sweep(standard_params, speeds, t_final=0.3, window=0.1, psi0=0.02, rtol=1e-7, atol=1e-9,
                           progress=False)
    by_settings = sj.sweep(standard_params, speeds, settings=SETTINGS, progress=False)
    np.testing.assert_array_equal(by_settings.amplitude_rad, by_keywords.amplitude_rad)
    assert by_settings.settings == by_keywords.settings
    overridden = sj.sweep(standard_params, speeds, settings=SETTINGS.replace(rtol=1e-5), rtol=1e-7, progress=False)
    np.testing.assert_array_equal(overridden.amplitude_rad, by_keywords.amplitude_rad)


def test_rollout_takes_settings_as_its_keywords(standard_params):
    profile = sj.linear_speed(40.0, decel=40.0, v_end=30.0)
    by_keywords = sj.rollout(standard_params, profile, t_final=0.3, psi0=0.02, rtol=1e-7, atol=1e-9)
    by_settings = sj.rollout(standard_params, profile, settings=SETTINGS)
    np.testing.assert_array_equal(by_settings.max_amplitude_rad, by_keywords.max_amplitude_rad)
    np.testing.assert_array_equal(by_settings.ys, by_keywords.ys)


def test_amplitude_settings_keep_their_fields_and_fill_run_settings():
    assert sj.AmplitudeSettings(3.0, 1.0, 5e-4, "steady").measure == "steady"  # the positional order of before
    robust = sj.AmplitudeSettings(t_final=2.0, window=0.5, measure="steady", psi0=0.05)
    filled = sj.AmplitudeSettings.of(sj.RunSettings(t_final=1.0, dt_save=0.1), base=robust)
    assert filled == robust.__class__(t_final=1.0, window=0.5, measure="steady", psi0=0.05)
    with pytest.raises(sj.ArgumentError, match="psi0"):
        sj.AmplitudeSettings.of(sj.RunSettings(psi0=np.array([0.01, 0.02])))


def test_risk_takes_run_settings_in_its_sweep_options(standard_params):
    from shimmy_jax.design.risk._risk import _check_measure

    options = _check_measure("amplitude", 0.01, {"settings": sj.RunSettings(t_final=0.6, window=0.2), "rtol": 1e-7})
    assert options == {"t_final": 0.6, "window": 0.2, "rtol": 1e-7}
