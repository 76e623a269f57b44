"""Torsional freeplay, Coulomb friction and the quadratic damper (nonlinear-spec.md), against
ground truth from outside the package: the NumPy reference model (tests/reference_nlg5.py,
extended with the same terms), scipy's DOP853, the spec's homogeneity and analytic limits.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from reference_nlg5 import TABLE1, rhs
from scipy.integrate import solve_ivp

import shimmy_jax as sj
from shimmy_jax import NLG5Params, ParameterError
from shimmy_jax.models._nlg5 import NONLINEAR_KEYS, dead_zone, freeplay_slope

STANDARD = dict(TABLE1, K_psi=20000.0, C_psi=15.0, M_s=750.0, F_z=750.0 * 9.81)
NONLINEAR = dict(psi_freeplay=0.004, freeplay_smoothing=0.0005, M_friction=30.0, friction_smoothing=0.05,
                 C_psi2=2.0)
SCALES = np.array([0.05, 1, 1e-3, 1, 1e-3, 0.1, 1e-3, 0.1, 0.01])


def _random_states(seed, n=6):
    rng = np.random.default_rng(seed)
    return [rng.normal(size=9) * SCALES for _ in range(n)]


# ----- parameters ---------------------------------------------------------------------------------
def test_keys_units_and_defaults():
    info = NLG5Params.INFO
    assert {k: info[k].unit for k in NONLINEAR_KEYS} == {
        "psi_freeplay": "rad", "freeplay_smoothing": "rad", "M_friction": "N m", "friction_smoothing": "rad/s",
        "C_psi2": "N m s^2/rad^2"}
    d = NLG5Params.defaults().to_dict()
    assert [d[k] for k in NONLINEAR_KEYS] == [0.0, 0.0, 0.0, 0.01, 0.0]


@pytest.mark.parametrize("key,value,reason", [
    ("psi_freeplay", -1e-3, "out of range"), ("freeplay_smoothing", -1e-4, "out of range"),
    ("M_friction", -5.0, "out of range"), ("friction_smoothing", 0.0, "out of range"),
    ("C_psi2", -1.0, "out of range"), ("psi_freeplay", math.nan, "not finite"),
    ("friction_smoothing", math.nan, "not finite"), ("psi_freeplay", 1.0, "outside the physically meaningful"),
])
def test_refused_with_key_value_and_range(key, value, reason):
    with pytest.raises(ParameterError) as info:
        NLG5Params.defaults().replace(**{key: value})
    text = str(info.value)
    assert info.value.key == key and key in text and reason in text and "accepted" in text
    assert NLG5Params.INFO[key].unit in text


def test_set_and_toml_accept_the_keys():
    parsed = NLG5Params.parse_overrides([f"{k}={v}" for k, v in NONLINEAR.items()])
    assert parsed == NONLINEAR
    p = NLG5Params.from_toml_data({"model": "nlg5", "parameters": NONLINEAR})
    assert {k: float(getattr(p, k)) for k in NONLINEAR} == NONLINEAR
    back = NLG5Params.from_toml_data(__import__("tomllib").loads(p.to_toml()))
    assert back.to_dict() == p.to_dict()


# ----- the vector field ------------------------------------------------------------------------------
@pytest.mark.parametrize("smoothing", [0.0, 1e-3])
def test_no_gap_is_the_identity_bit_for_bit(smoothing):
    p = NLG5Params.defaults().replace(freeplay_smoothing=smoothing)
    psi = jnp.asarray(np.random.default_rng(3).normal(size=1000) * np.logspace(-12, 0, 1000))
    assert np.array_equal(np.asarray(dead_zone(p, psi)), np.asarray(psi))
    slope = np.asarray(jax.vmap(jax.grad(lambda x: dead_zone(p, x)))(psi))
    if smoothing == 0.0:  # the default: the gap's formula is not evaluated at all
        assert np.array_equal(slope, np.ones(1000))
    else:  # the two square roots' derivatives are one number computed twice (measured: 1 ulp apart)
        np.testing.assert_allclose(slope, 1.0, rtol=0, atol=3e-16)
    assert float(freeplay_slope(p)) == 1.0


def test_default_keys_leave_the_vector_field_unchanged():
    """Defaults against the reference form written without the new terms (the dict has none of them)."""
    model = sj.NLG5()
    old = {k: v for k, v in STANDARD.items() if k not in NONLINEAR_KEYS}
    params = NLG5Params.from_dict(STANDARD)
    for y in _random_states(4):
        ours = np.asarray(model.rhs(0.1, jnp.asarray(y), params, 30.0, sj.FlatRunway()))
        np.testing.assert_allclose(ours, rhs(0.1, y, old, 30.0), rtol=1e-13, atol=1e-13)


@pytest.mark.parametrize("variant", ["reference", "printed"])
def test_specialised_model_is_the_same_equations(variant):
    """`specialise` drops the real-gear terms only where every parameter set has none, and then the
    vector field is the general one bit for bit (the sweeps solve the specialised model)."""
    model = sj.NLG5(variant=variant)
    params = NLG5Params.from_dict(STANDARD)
    lean = model.specialise(params)
    assert lean.real_gear is False and model.real_gear is True
    for y in _random_states(4):
        np.testing.assert_array_equal(np.asarray(lean.rhs(0.1, jnp.asarray(y), params, 30.0, sj.FlatRunway())),
                                      np.asarray(model.rhs(0.1, jnp.asarray(y), params, 30.0, sj.FlatRunway())))
    for key in ("psi_freeplay", "M_friction", "C_psi2"):
        batch = params.replace(**{key: jnp.asarray([0.0, 1e-3])})  # one set of the batch has the term
        assert model.specialise(batch) is model


def test_dead_zone_limits_and_slope():
    b, eps = 0.01, 1e-5
    p = NLG5Params.defaults().replace(psi_freeplay=b, freeplay_smoothing=eps)
    psi = np.array([-0.05, -0.02, -0.005, 0.0, 0.003, 0.009, 0.02, 0.05])
    exact = np.where(np.abs(psi) < b, 0.0, psi - np.sign(psi) * b)  # the exact dead zone as eps -> 0
    np.testing.assert_allclose(np.asarray(dead_zone(p, jnp.asarray(psi))), exact, atol=eps**2 / (b / 10))
    for smoothing, slope in ((eps, 1 - b / math.hypot(b, eps)), (0.0, 1 - 1 / math.sqrt(1 + 1 / 400))):
        q = p.replace(freeplay_smoothing=smoothing)
        assert float(freeplay_slope(q)) == pytest.approx(slope, rel=1e-12)
        assert float(jax.grad(lambda x, q=q: dead_zone(q, x))(0.0)) == pytest.approx(slope, rel=1e-9)


@pytest.mark.parametrize("variant", ["reference", "printed"])
@pytest.mark.parametrize("case", ["table1", "standard"])
def test_vector_field_matches_reference_with_the_new_terms(variant, case):
    p = dict(TABLE1 if case == "table1" else STANDARD, **NONLINEAR)
    model, params = sj.NLG5(variant=variant), NLG5Params.from_dict(p)
    for y in _random_states(5) + [np.r_[0.003, 0.02, np.zeros(7)], np.r_[-0.0045, -0.03, np.zeros(7)]]:
        ours = np.asarray(model.rhs(0.2, jnp.asarray(y), params, 25.0, sj.FlatRunway()))
        ref = rhs(0.2, y, p, 25.0, variant)
        np.testing.assert_allclose(ours, ref, rtol=1e-12, atol=1e-12 * np.abs(ref).max())


def test_jacobian_inside_the_gap_matches_finite_differences():
    p = dict(STANDARD, psi_freeplay=0.004, M_friction=30.0, friction_smoothing=0.05, C_psi2=2.0)
    model, params = sj.NLG5(), NLG5Params.from_dict(p)
    for y in (np.zeros(9), np.r_[0.0039, 0.01, np.zeros(7)], np.r_[0.006, -0.2, np.zeros(7)]):
        J = np.asarray(jax.jacfwd(lambda x: model.rhs(0.0, x, params, 30.0, sj.FlatRunway()))(jnp.asarray(y)))
        h = 1e-7
        col = [(rhs(0, y + h * e, p, 30.0) - rhs(0, y - h * e, p, 30.0)) / (2 * h) for e in np.eye(9)]
        np.testing.assert_allclose(J, np.array(col).T, rtol=1e-6, atol=1e-6 * np.abs(J).max())
    J0 = np.asarray(jax.jacfwd(lambda x: model.rhs(0.0, x, params, 30.0, sj.FlatRunway()))(jnp.zeros(9)))
    # at straight running the spring keeps 1 - b/sqrt(b^2 + (b/20)^2) of K_psi; friction adds M_f / w_f damping
    slope = 1 - 1 / math.sqrt(1 + 1 / 400)
    J_free = np.asarray(jax.jacfwd(lambda x: model.rhs(0.0, x, NLG5Params.from_dict(STANDARD), 30.0,
                                                       sj.FlatRunway()))(jnp.zeros(9)))
    assert J0[1, 0] == pytest.approx(J_free[1, 0] + p["K_psi"] * (1 - slope) / p["I_z"], rel=1e-12)
    assert J0[1, 1] == pytest.approx(J_free[1, 1] - p["M_friction"] / p["friction_smoothing"] / p["I_z"], rel=1e-12)


# ----- runs ----------------------------------------------------------------------------------------
def test_trajectory_with_every_term_matches_solve_ivp():
    p = dict(STANDARD, **NONLINEAR)
    ts = np.linspace(0.0, 0.3, 301)
    y0 = np.zeros(9)
    y0[0] = 0.01
    ref = solve_ivp(rhs, (0.0, 0.3), y0, method="DOP853", t_eval=ts, rtol=1e-10, atol=1e-13, args=(p, 30.0))
    assert ref.success
    run = sj.simulate(NLG5Params.from_dict(p), 30.0, ts=ts, psi0=0.01, rtol=1e-11, atol=1e-14)
    err = np.max(np.abs(run["psi"] - ref.y[0])) / np.max(np.abs(ref.y[0]))
    assert err < 1e-6, err


def test_cycle_amplitude_scales_with_the_gap():
    """c2 = c3 = 0, eps = b/20: the runs from psi0 = 3 b are proportional to b (spec, homogeneity).

    Exactly so for psi, x_t, x_s, lam and their rates, whose equations do not see delta. The
    bending angle delta is driven through F_z e_eff sin(theta) and l_g F_R cos(theta), which are
    homogeneous only to O(psi^2): there the ratio is off by about b^2 (measured 7e-6 for b = 1e-3).
    """
    base = NLG5Params.defaults().replace(c2=0.0, c3=0.0)
    runs = {}
    for b in (1e-3, 2.5e-3):
        runs[b] = sj.simulate(base.replace(psi_freeplay=b), 20.0, psi0=3 * b, t_final=1.5, n_save=1501,
                              rtol=1e-10, atol=1e-13)
    y1, y2 = runs[1e-3].ys, runs[2.5e-3].ys
    scale = np.max(np.abs(y2), axis=0)
    rel = np.max(np.abs(y2 - 2.5 * y1), axis=0) / scale
    exact = [0, 1, 4, 5, 6, 7, 8]
    assert np.all(rel[exact] < 1e-8), rel
    assert np.all(rel[[2, 3]] < 1e-4), rel
    # Table 1's gear is linearly stable, yet with freeplay it settles on a cycle just outside the gap
    amp = [np.max(np.abs(runs[b]["psi"][-400:])) / b for b in runs]
    assert amp[0] == pytest.approx(amp[1], rel=1e-8)
    assert 1.0 < amp[0] < 1.5, amp


# ----- stability -------------------------------------------------------------------------------------
def _reference_abscissa(p, V):
    """Largest real part of the reference model's Jacobian at straight running (central differences)."""
    h = 1e-7
    J = np.array([(rhs(0, h * e, p, V) - rhs(0, -h * e, p, V)) / (2 * h) for e in np.eye(9)]).T
    return np.max(np.linalg.eigvals(J).real)


def test_stability_reports_inside_and_outside_the_gap(capsys):
    import json

    from shimmy_jax import freeplay_linearisations
    from shimmy_jax.cli import main

    b = math.radians(0.5)
    params = NLG5Params.defaults().replace(psi_freeplay=b)
    assert freeplay_linearisations(NLG5Params.defaults(), 0.5, 80.0, n_grid=40, model=sj.NLG5()) is None
    fp = freeplay_linearisations(params, 0.5, 80.0, n_grid=40, model=sj.NLG5())
    assert fp["stiffness_slope_inside"] == pytest.approx(1 - 1 / math.sqrt(1 + 1 / 400), rel=1e-12)
    assert fp["smoothing_rad"] == pytest.approx(b / 20) and "nonlinear analyses" in fp["note"]
    # Outside the gap: Table 1 is stable everywhere (model-spec); inside: a band from the lowest speed
    assert fp["outside_gap"]["unstable_intervals_mps"] == [] and fp["outside_gap"]["max_real_part"] < 0
    (lo, hi), = fp["inside_gap"]["unstable_intervals_mps"]
    assert lo == 0.5 and 20.0 < hi < 80.0
    # the band's edge against the reference model, whose spring sees the same dead zone
    p = dict(TABLE1, psi_freeplay=b)
    assert _reference_abscissa(p, hi - 0.5) > 0 > _reference_abscissa(p, hi + 0.5)
    rc = main(["stability", "--set", f"psi_freeplay={b}", "--v-max", "80", "--n-grid", "40", "--json"])
    obj = json.loads(capsys.readouterr().out)
    assert rc == 0 and {"critical_speeds_mps", "unstable_intervals_mps", "crossings", "max_real_part"} < set(obj)
    assert obj["freeplay"]["inside_gap"]["unstable_intervals_mps"] == [[lo, pytest.approx(hi, abs=1e-6)]]
    assert obj["unstable_intervals_mps"] == obj["freeplay"]["inside_gap"]["unstable_intervals_mps"]


# ----- the disturbance axis of sweep -----------------------------------------------------------------
def test_sweep_disturbance_axis_is_a_loop_of_single_sweeps(standard_params):
    speeds = np.array([5.0, 30.0])
    psi0 = np.array([1e-3, 4e-3, 2e-3])
    kw = dict(t_final=0.6, window=0.2, progress=False)
    many = sj.sweep(standard_params, speeds, psi0=psi0, **kw)
    assert many.dims == ("speed", "realisation", "disturbance") and many.amplitude_rad.shape == (2, 1, 3)
    assert np.array_equal(many.psi0_rad, psi0) and many.settings["psi0_rad"] == psi0.tolist()
    for d, x in enumerate(psi0):
        one = sj.sweep(standard_params, speeds, psi0=float(x), **kw)
        assert one.psi0_rad is None and one.dims == ("speed", "realisation") and one.settings["psi0_rad"] == x
        assert "psi0_rad" not in one.to_json_dict()
        # lanes never share a step, so each disturbance is the very same solve as on its own
        assert np.array_equal(many.amplitude_rad[:, :, d], one.amplitude_rad)
        assert np.array_equal(many.num_steps[:, :, d], one.num_steps)
    # threshold: the smallest |psi0| whose amplitude exceeds the level, by hand
    level = float(np.sort(many.amplitude_rad[1, 0])[1])  # the middle amplitude at 30 m/s
    expect = np.min(psi0[many.amplitude_rad[1, 0] > level - 1e-15])
    got = many.threshold_disturbance(level - 1e-15)
    assert got[1, 0] == expect and np.isnan(got[0, 0])  # 5 m/s: every disturbance decays
    obj = many.to_json_dict()
    assert obj["psi0_rad"] == psi0.tolist() and obj["dims"] == list(many.dims)
    with pytest.raises(sj.ArgumentError, match="psi0"):
        sj.sweep(standard_params, speeds, psi0=psi0, strategy="vmap", **kw)
    with pytest.raises(sj.ArgumentError, match="psi0"):
        sj.sweep(standard_params, speeds, psi0=np.ones((2, 2)) * 1e-3, **kw)
    with pytest.raises(sj.ArgumentError, match="psi0"):
        sj.sweep(standard_params, speeds, psi0=[1e-3, math.nan], **kw)


def test_cli_sweep_psi0_list(tmp_path, capsys):
    import csv
    import json

    from shimmy_jax.cli import main

    argv = ["sweep", "--set", "K_psi=20000", "--set", "C_psi=15", "--load-rule", "--v-min", "5", "--v-max", "30",
            "--n-v", "2", "--t-final", "0.6", "--window", "0.2", "--no-progress", "--json"]
    assert main(argv + ["--psi0", "0.001,0.004", "--threshold-amplitude", "0.005", "--out", str(tmp_path / "a")]) == 0
    obj = json.loads(capsys.readouterr().out)
    assert obj["psi0_rad"] == [0.001, 0.004] and obj["dims"] == ["speed", "realisation", "disturbance"]
    assert obj["threshold_amplitude_rad"] == 0.005
    amp = np.array(obj["amplitude_rad"])[:, 0, :]
    assert np.all(amp[0] < 0.005) and np.all(amp[1] > 0.005)  # decays at 5 m/s, grows at 30 m/s
    assert obj["threshold_psi0_rad"] == [[None], [0.001]]
    with (tmp_path / "a" / "amplitudes.csv").open(newline="") as fh:
        rows = list(csv.reader(fh))
    assert rows[0][3] == "psi0 [rad]" and len(rows) == 1 + 2 * 2
    assert main(argv + ["--psi0", "0.004", "--out", str(tmp_path / "b")]) == 0
    single = json.loads(capsys.readouterr().out)
    assert "psi0_rad" not in single and "threshold_psi0_rad" not in single
    assert [r[4] for r in rows[1:] if r[3] == "0.004"] == [repr(a[0]) for a in single["amplitude_rad"]]
    assert main(argv + ["--psi0", "0.001,", "--out", str(tmp_path / "c")]) == 2
    assert "--psi0" in capsys.readouterr().err
    assert main(argv + ["--psi0", "0.001,0.002", "--strategy", "lockstep", "--out", str(tmp_path / "d")]) == 2
    assert "--psi0" in capsys.readouterr().err


# ----- gradients ---------------------------------------------------------------------------------------
def test_amplitude_gradient_wrt_new_terms_matches_finite_differences(standard_params):
    """d A / d p of the steady amplitude (peak |psi| over the window) through the solve, against central
    differences with a relative step 1e-4 (tolerances 1e-10: the solver's noise stays near 1e-6 of A)."""
    from shimmy_jax import AmplitudeSettings, amplitude, amplitude_gradients

    settings = AmplitudeSettings(t_final=0.6, window=0.2, rtol=1e-10, atol=1e-12, measure="steady", psi0=0.01)
    p = standard_params.replace(C_psi2=0.5, M_friction=3.0, friction_smoothing=0.05, psi_freeplay=0.002)
    keys = ("C_psi2", "M_friction", "psi_freeplay")
    r = amplitude_gradients(p, (30.0,), wrt=keys, settings=settings, mode="forward")
    assert r.ok
    A = float(r.amplitude_rad[0, 0])
    assert A > settings.psi0  # inside the band: it grows
    for j, k in enumerate(keys):
        x = float(getattr(p, k))
        h = 1e-4 * x
        fd = (float(amplitude(p.replace(**{k: x + h}), 30.0, settings=settings))
              - float(amplitude(p.replace(**{k: x - h}), 30.0, settings=settings))) / (2 * h)
        assert fd != 0.0
        assert abs(r.gradient[0, 0, j] - fd) <= 2e-4 * abs(fd) + 1e-7 * A / x, (k, r.gradient[0, 0, j], fd)


# ----- cycles -----------------------------------------------------------------------------------------
@pytest.mark.slow
def test_freeplay_cycle_by_shooting_is_the_end_of_a_long_simulation():
    """Table 1 (linearly stable) with 0.5 deg of half gap at 20 m/s: a stable cycle just outside the gap."""
    b = math.radians(0.5)
    p = NLG5Params.defaults().replace(psi_freeplay=b)
    cyc = sj.find_cycle(p, 20.0)
    assert cyc.converged and cyc.stable
    run = sj.simulate(p, 20.0, psi0=3 * b, t_final=6.0, dt_save=1e-4, rtol=1e-10, atol=1e-13)
    tail = run.ts > 5.0
    assert cyc.amplitude_rad == pytest.approx(np.max(np.abs(run["psi"][tail])), rel=1e-4)
    psi = run["psi"]
    up = np.flatnonzero(tail[1:] & (psi[:-1] < 0) & (psi[1:] >= 0))
    assert cyc.period_s == pytest.approx(np.mean(np.diff(run.ts[up])), rel=1e-3)
    assert 1.0 < cyc.amplitude_rad / b < 1.5


@pytest.mark.slow
def test_friction_folds_sit_where_the_threshold_disturbance_changes(standard_params):
    """The standard case with 3 N m of friction is linearly stable at every speed, yet a stable cycle
    exists between two folds; just inside a fold a large disturbance shimmies and a small one dies,
    just outside it every disturbance dies."""
    p = standard_params.replace(M_friction=3.0)
    assert sj.critical_speeds(p, 0.5, 90.0, model=sj.NLG5()).report().unstable_intervals_mps == []
    br = sj.continue_cycles(p, 30.0, v_min=0.5, v_max=90.0, psi0=0.05, max_points=80)
    folds = br.fold_points()
    assert len(folds) == 2 and all(f["stable_side"] == "larger" for f in folds)
    lo, hi = sorted(f["value"] for f in folds)
    assert any(s["stable"] for s in br.segments()) and any(not s["stable"] for s in br.segments())
    smallest_stable = min(s["amplitude_rad"][0] for s in br.segments() if s["stable"])
    speeds = np.array([lo - 2.0, lo + 2.0, hi - 2.0, hi + 2.0])
    r = sj.sweep(p, speeds, t_final=5.0, window=0.5, psi0=np.array([1e-3, 0.1]), progress=False)
    amp = r.amplitude_rad[:, 0, :]
    assert np.all(amp[:, 0] < 1e-4), amp  # the small disturbance dies everywhere
    # Outside the folds the large one dies too (slowly so near a fold: the cycle's ghost), far below any
    # stable cycle; inside, it ends on the stable cycle.
    assert amp[0, 1] < 0.5 * smallest_stable and amp[3, 1] < 0.5 * smallest_stable, (amp, smallest_stable)
    assert amp[1, 1] > smallest_stable and amp[2, 1] > smallest_stable, (amp, smallest_stable)


def test_amplitude_objective_tunes_the_quadratic_damper(standard_params):
    """robust_minimise (the amplitude objective) with C_psi2 free, on a gear with every new term set:
    every step lowers the amplitude, by raising C_psi2 (more damping, less shimmy)."""
    from shimmy_jax import AmplitudeSettings, robust_minimise

    p = standard_params.replace(M_friction=1.0, C_psi2=1.0, psi_freeplay=0.002)
    settings = AmplitudeSettings(t_final=0.6, window=0.2, psi0=0.01, rtol=1e-7, atol=1e-9, measure="steady")
    r = robust_minimise(
        p, [30.0], [sj.FlatRunway()], {"C_psi2": (0.5, 500.0)}, settings=settings, iterations=3, learning_rate=0.5,
        model=sj.NLG5(),
    )
    objective = [e["objective"] for e in r.log]
    c2 = [e["C_psi2"] for e in r.log]
    assert not any(e["skipped"] for e in r.log)
    assert np.all(np.diff(objective) < 0) and np.all(np.diff(c2) > 0), (objective, c2)
    assert r.objective_after < 0.75 * r.objective_before


def test_cli_cycles_start_checked_before_any_work(capsys):
    from shimmy_jax.cli import main

    assert main(["cycles", "--start", "95", "--v-max", "90"]) == 2
    err = capsys.readouterr().err
    assert "--start" in err and "95" in err
    assert main(["cycles", "--psi0", "abc"]) == 2
    assert "--psi0" in capsys.readouterr().err


@pytest.mark.slow
def test_cli_cycles_start_in_a_linearly_stable_band(tmp_path, capsys):
    import json

    from shimmy_jax.cli import main

    rc = main(["cycles", "--set", "K_psi=20000", "--set", "C_psi=15", "--set", "M_friction=3", "--load-rule",
               "--start", "30", "--psi0", "0.05", "--max-points", "12", "--json", "--out", str(tmp_path / "c")])
    obj = json.loads(capsys.readouterr().out)
    assert rc == 0 and obj["hopf_speeds_mps"] == []
    br, = obj["branches"]
    assert br["segments"][0]["stable"] and 0.1 < max(br["amplitude_rad"]) < 0.2
    assert json.loads((tmp_path / "c" / "cycles.json").read_text()) == obj
