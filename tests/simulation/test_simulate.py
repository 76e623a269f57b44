"""One run: result object, save grids, failure reporting, argument checks."""

import numpy as np
import pytest

import shimmy_jax as sj


def test_result_fields(standard_params):
    run = sj.simulate(standard_params, 30.0, t_final=0.5, dt_save=1e-3)
    assert run.ok and run.status == "ok" and run.t_end == pytest.approx(0.5)
    assert run.ts.shape == (501,) and run.ys.shape == (501, 9)
    assert run["psi"][0] == pytest.approx(1e-3)
    np.testing.assert_allclose(run.alpha, run["lam"] / 0.3)
    assert run.num_steps >= run.num_accepted > 0 and run.num_rejected >= 0
    assert run.num_steps == run.num_accepted + run.num_rejected
    assert run.compile_s >= 0 and run.run_s > 0


def test_psi0_configurable():
    run = sj.simulate(V=10.0, t_final=0.1, psi0=0.02)
    assert run["psi"][0] == 0.02


def test_max_steps_reported_not_returned():
    with pytest.raises(sj.SolverFailure) as info:
        sj.simulate(V=20.0, t_final=1.0, max_steps=50)
    res = info.value.result
    assert res.status == "max_steps" and not res.ok and res.t_end < 1.0
    assert np.isnan(res["psi"][-1]) and np.isfinite(res["psi"][0])
    res2 = sj.simulate(V=20.0, t_final=1.0, max_steps=50, throw=False)
    assert res2.status == "max_steps"


def test_divergence_stops_and_is_reported(standard_params):
    # A softening tire (c3 < 0) inside the shimmy band has no limit cycle: the motion grows
    # without bound, and the run stops where |psi| passes pi/2.
    res = sj.simulate(standard_params.replace(c3=-3.25e6), 30.0, t_final=5.0, throw=False, psi0=0.01)
    assert res.status == "diverged", res.summary()
    assert res.t_end < 5.0
    finite = np.isfinite(res["psi"])
    assert np.max(np.abs(res["psi"][finite])) <= np.pi / 2 + 0.1


@pytest.mark.parametrize("kw,match", [
    (dict(t_final=0.0), "t_final"), (dict(t_final=-1.0), "t_final"), (dict(rtol=0.0), "rtol"),
    (dict(atol=-1.0), "atol"), (dict(ts=[0.0, 0.0]), "ts"), (dict(n_save=1), "n_save"),
    (dict(y0=[0.0] * 3), "y0"), (dict(psi0=float("nan")), "psi0"), (dict(max_steps=0), "max_steps"),
])
def test_bad_arguments(kw, match):
    with pytest.raises(sj.ArgumentError, match=match):
        sj.simulate(V=10.0, **kw)


def test_csv_header_names_units(tmp_path, standard_params):
    run = sj.simulate(standard_params, 30.0, t_final=0.05)
    path = run.to_csv(tmp_path / "ts.csv")
    header = path.read_text().splitlines()[0]
    assert header.startswith("t [s],psi [rad],dpsi [rad/s],delta [rad]")
    assert header.endswith("lam [m],alpha [rad]")
    data = np.loadtxt(path, delimiter=",", skiprows=1)
    np.testing.assert_array_equal(data[:, 1], run["psi"])
