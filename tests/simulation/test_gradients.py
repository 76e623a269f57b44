"""Gradients of the shimmy amplitude through the Diffrax solve, against finite differences.

Ground truth: central finite differences of the same amplitude with a relative step
h = 1e-4 |p| (solver tolerances rtol 1e-10, atol 1e-12, so the solver's own noise, about
rtol / h ~ 1e-6 of the amplitude, stays below the tolerance). Accepted:
|AD - FD| <= 2e-4 |FD| + 1e-7 A / |p| (the second term is a floor of 1e-7 on the
normalised sensitivity d ln A / d ln p).

One parameter per class: stiffness K_psi, K_t; damping C_psi, C_t; mass M_u; tire
coefficient c1, c3; geometry n, sigma. Speeds: 5 m/s (stable: the response decays) and
30 m/s (inside the standard case's unstable band 10.25-58.3 m/s: it grows).
"""

import json

import jax
import numpy as np
import pytest

import shimmy_jax as sj
from shimmy_jax import AmplitudeSettings, amplitude, amplitude_gradients
from shimmy_jax.cli import main

KEYS = ("K_psi", "K_t", "C_psi", "C_t", "M_u", "c1", "c3", "n", "sigma")
SPEEDS = (5.0, 30.0)
SETTINGS = AmplitudeSettings(t_final=0.6, window=0.2, rtol=1e-10, atol=1e-12)
REL_STEP = 1e-4


@pytest.fixture(scope="module")
def standard():
    return sj.NLG5Params.defaults().replace(K_psi=20000.0, C_psi=15.0, M_s=750.0).with_load_rule()


def fd_gradient(params, V, key, settings=SETTINGS, runway=None):
    x = float(getattr(params, key))
    h = REL_STEP * abs(x)
    up = float(amplitude(params.replace(**{key: x + h}), V, runway=runway, settings=settings))
    dn = float(amplitude(params.replace(**{key: x - h}), V, runway=runway, settings=settings))
    return (up - dn) / (2 * h)


@pytest.fixture(scope="module")
def fd(standard):
    return np.array([[fd_gradient(standard, v, k) for k in KEYS] for v in SPEEDS])


def check(grad, fd, amp, values):
    tol = 2e-4 * np.abs(fd) + 1e-7 * amp[:, None] / np.abs(values)[None, :]
    assert np.all(np.abs(grad - fd) <= tol), np.abs(grad - fd) / tol


@pytest.mark.parametrize("mode", ["forward", pytest.param("reverse", marks=pytest.mark.slow)])
def test_gradients_match_finite_differences(standard, fd, mode):
    r = amplitude_gradients(standard, SPEEDS, wrt=KEYS, settings=SETTINGS, mode=mode)
    assert r.ok and r.mode == mode
    amp = r.amplitude_rad[:, 0]
    assert amp[0] < SETTINGS.psi0 < amp[1]  # decays at the stable speed, grows at the unstable one
    check(r.gradient[:, 0, :], fd, amp, r.values)
    # the normalised sensitivity is the raw one times p / A
    assert np.allclose(r.normalised()[:, 0, :], r.gradient[:, 0, :] * r.values / amp[:, None])


def test_amplitude_matches_simulate(standard):
    """The differentiable amplitude is the smooth amplitude of `simulate`'s run."""
    a = float(amplitude(standard, 30.0, settings=SETTINGS))
    run = sj.simulate(standard, 30.0, ts=SETTINGS.save_times, rtol=1e-10, atol=1e-12)
    assert a == pytest.approx(float(sj.smooth_amplitude(run["psi"][1:])), rel=1e-9)


def test_bending_parameters_do_not_move_the_torsion(standard):
    """delta never feeds back into psi in eqs. (5)-(9): d A / d K_delta and d A / d e are exactly 0."""
    r = amplitude_gradients(standard, (30.0,), wrt=("K_delta", "e"), settings=SETTINGS, mode="forward")
    assert np.all(r.gradient == 0.0)


@pytest.mark.slow
def test_steady_amplitude_gradient(standard):
    s = AmplitudeSettings(t_final=0.6, window=0.2, rtol=1e-10, atol=1e-12, measure="steady")
    r = amplitude_gradients(standard, (30.0,), wrt=("K_psi", "C_psi", "c1"), settings=s, mode="reverse")
    fd = np.array([[fd_gradient(standard, 30.0, k, settings=s) for k in ("K_psi", "C_psi", "c1")]])
    check(r.gradient[:, 0, :], fd, r.amplitude_rad[:, 0], r.values)


@pytest.mark.slow
def test_batched_over_rough_runways(standard):
    rough = sj.RoughRunway(n_harmonics=16)
    runways = [rough.realise(k) for k in jax.random.split(jax.random.PRNGKey(3), 2)]
    keys = ("K_psi", "C_psi")
    r = amplitude_gradients(standard, SPEEDS, runways=runways, wrt=keys, settings=SETTINGS, mode="forward")
    assert r.amplitude_rad.shape == (2, 2) and r.gradient.shape == (2, 2, 2)
    for i, v in enumerate(SPEEDS):
        for j, rw in enumerate(runways):
            fd = np.array([[fd_gradient(standard, v, k, runway=rw) for k in keys]])
            check(r.gradient[i, j][None], fd, r.amplitude_rad[i, j][None], r.values)
    assert r.amplitude_rad[0, 0] != r.amplitude_rad[0, 1]  # two different realisations


def test_failed_lane_is_nan_and_reported(standard):
    # a step limit far too small: the solve fails, and neither amplitude nor gradient pretend otherwise
    s = AmplitudeSettings(t_final=0.6, window=0.2, max_steps=50)
    r = amplitude_gradients(standard, (30.0,), wrt=("K_psi",), settings=s, mode="forward")
    assert not r.ok and int(r.status[0, 0]) == 1
    assert np.isnan(r.amplitude_rad[0, 0]) and np.isnan(r.gradient[0, 0, 0])


@pytest.mark.parametrize("kw, key", [
    (dict(wrt=("K_psy",)), "K_psy"),
    (dict(mode="sideways"), "mode"),
    (dict(speeds=(-1.0,)), "speeds"),
])
def test_bad_arguments(standard, kw, key):
    args = dict(speeds=(30.0,), settings=SETTINGS)
    args.update(kw)
    with pytest.raises(sj.ParameterError, match=key):
        amplitude_gradients(standard, **args)


def test_bad_settings():
    with pytest.raises(sj.ArgumentError, match="window"):
        AmplitudeSettings(t_final=1.0, window=2.0)
    with pytest.raises(sj.ArgumentError, match="measure"):
        AmplitudeSettings(measure="rms")


@pytest.mark.slow
def test_cli_sensitivity_json(tmp_path, capsys, standard):
    argv = ["sensitivity", "--set", "K_psi=20000", "--set", "C_psi=15", "--load-rule", "--speed-kmh", "108",
            "--t-final", "0.6", "--window", "0.2", "--v-min", "1", "--v-max", "80", "--json"]
    assert main(argv) == 0
    obj = json.loads(capsys.readouterr().out)
    assert set(obj) == {"amplitude_rad", "d_amplitude", "critical_speeds_mps", "d_critical_speeds"}
    assert set(obj["d_amplitude"]) == set(sj.NLG5Params.keys())
    assert obj["critical_speeds_mps"] == pytest.approx([10.250, 58.301], abs=2e-3)
    assert len(obj["d_critical_speeds"]) == 2
    s = AmplitudeSettings(t_final=0.6, window=0.2)
    assert obj["amplitude_rad"] == pytest.approx(float(amplitude(standard, 30.0, settings=s)), rel=1e-9)
    fd = fd_gradient(standard, 30.0, "C_psi", settings=s)
    assert obj["d_amplitude"]["C_psi"] == pytest.approx(fd, rel=1e-3)
    # d V_c / d C_psi against a finite difference of the critical speeds themselves (h = 1e-3 N m s/rad)
    h = 1e-3
    up = sj.critical_speeds(standard.replace(C_psi=15 + h), 1.0, 80.0, model=sj.NLG5()).report().critical_speeds_mps
    dn = sj.critical_speeds(standard.replace(C_psi=15 - h), 1.0, 80.0, model=sj.NLG5()).report().critical_speeds_mps
    for j in range(2):
        assert obj["d_critical_speeds"][j]["C_psi"] == pytest.approx((up[j] - dn[j]) / (2 * h), rel=1e-3)


@pytest.mark.slow
def test_cli_sensitivity_cycle_measure(capsys, standard):
    """--measure cycle: the limit-cycle amplitude's gradient against a finite difference of find_cycle
    (central, h = 1e-4 * 15 N m s/rad; accepted 1e-3 relative: the cycles are converged to 1e-9)."""
    from shimmy_jax import find_cycle

    argv = ["sensitivity", "--set", "K_psi=20000", "--set", "C_psi=15", "--load-rule", "--speed-kmh", "100",
            "--measure", "cycle", "--v-min", "1", "--v-max", "80", "--json"]
    assert main(argv) == 0
    obj = json.loads(capsys.readouterr().out)
    h = 1e-4 * 15.0
    V = 100 / 3.6
    up = find_cycle(standard.replace(C_psi=15.0 + h), V).amplitude_rad
    dn = find_cycle(standard.replace(C_psi=15.0 - h), V).amplitude_rad
    assert obj["amplitude_rad"] == pytest.approx(find_cycle(standard, V).amplitude_rad, rel=1e-7)
    assert obj["d_amplitude"]["C_psi"] == pytest.approx((up - dn) / (2 * h), rel=1e-3)
    stable = ["sensitivity", "--set", "K_psi=20000", "--set", "C_psi=15", "--load-rule", "--speed-kmh", "20",
              "--measure", "cycle", "--json"]
    assert main(stable) == 2  # 5.6 m/s: straight running is stable, there is no cycle
    assert "limit cycle" in capsys.readouterr().err
