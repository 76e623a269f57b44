"""Stability analysis against ground truth from outside the package.

References used here: `numpy.linalg.eig` of a central-difference Jacobian of the
independent NumPy model (`reference_nlg5.py`), a bisection written in this file on
those NumPy eigenvalues, `scipy.optimize.fsolve` for equilibria, central finite
differences for derivatives, time simulations for growth rates, and the numbers of
the model specification ("What Table 1 gives").
"""

import json
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
import pytest
from reference_nlg5 import TABLE1, rhs
from scipy.optimize import fsolve  # independent root finder for the equilibrium

import shimmy_jax as sj
from shimmy_jax.analysis import _linearise as st
from shimmy_jax.cli import main

G = 9.81
STANDARD = dict(TABLE1, K_psi=20000.0, C_psi=15.0, M_s=750.0, F_z=750.0 * G)
NAMES = ("psi", "dpsi", "delta", "ddelta", "x_t", "dx_t", "x_s", "dx_s", "lam")


# ----- independent NumPy reference ---------------------------------------------------------------
def fd_jacobian(p, V, y0=None, offset=None, h=1e-6):
    """Central-difference Jacobian of the NumPy model at y0 (default: straight running, y = 0)."""
    y0 = np.zeros(9) if y0 is None else y0
    f = (lambda y: rhs(0.0, y, p, V)) if offset is None else (lambda y: rhs(0.0, y, p, V) + offset)
    J = np.empty((9, 9))
    for j in range(9):
        e = np.zeros(9)
        e[j] = h
        J[:, j] = (f(y0 + e) - f(y0 - e)) / (2 * h)
    return J


def np_abscissa(p, V):
    return float(np.max(np.linalg.eig(fd_jacobian(p, V))[0].real))


def np_critical_speeds(p, v_min=0.5, v_max=90.0, n=180, tol=1e-10):
    """Brackets sign changes of the NumPy spectral abscissa on a grid and bisects each."""
    vs = np.linspace(v_min, v_max, n)
    a = np.array([np_abscissa(p, v) for v in vs])
    out = []
    for i in np.nonzero((a[1:] > 0) != (a[:-1] > 0))[0]:
        lo, hi = vs[i], vs[i + 1]
        s = 1.0 if a[i + 1] > 0 else -1.0  # s * a < 0 at lo
        while hi - lo > tol:
            mid = 0.5 * (lo + hi)
            if s * np_abscissa(p, mid) > 0:
                hi = mid
            else:
                lo = mid
        out.append((0.5 * (lo + hi), "unstable" if s > 0 else "stable"))
    return out


@pytest.fixture(scope="module")
def model():
    return sj.NLG5()


@pytest.fixture(scope="module")
def standard():
    return sj.NLG5Params.from_dict(STANDARD)


@pytest.fixture(scope="module")
def standard_report(model, standard):
    return sj.critical_speeds(standard, model=model).report()


_modes_compiled = eqx.filter_jit(st.modes)


def _modes_jit(model, params, V):
    return _modes_compiled(params, jnp.asarray(V, jnp.float64), model=model)  # V traced: one compilation


# ----- eigenvalues and modes ---------------------------------------------------------------------
@pytest.mark.parametrize("case,V", [("table1", 20.0), ("standard", 30.0), ("standard", 75.0)])
def test_eigenvalues_match_numpy_fd_jacobian(model, case, V):
    d = TABLE1 if case == "table1" else STANDARD
    m = _modes_jit(model, sj.NLG5Params.from_dict(d), V)
    ref = np.linalg.eig(fd_jacobian(d, V))[0]
    ours = np.asarray(m.eigenvalues)
    assert bool(m.equilibrium_ok)
    for lam in ref:
        assert np.min(np.abs(ours - lam)) < 1e-7 * max(1.0, abs(lam)), lam
    # Sorted least damped first; frequencies and damping ratios follow from the eigenvalues.
    assert np.all(np.diff(ours.real) <= 1e-12)
    np.testing.assert_allclose(np.asarray(m.frequency_hz), np.abs(ours.imag) / (2 * np.pi), rtol=1e-14)
    np.testing.assert_allclose(np.asarray(m.damping_ratio), -ours.real / np.abs(ours), rtol=1e-12)
    # Left eigenvectors: l_i J = lambda_i l_i, with l_i r_i = 1.
    L, R = np.asarray(m.left), np.asarray(m.right)
    J = fd_jacobian(d, V)
    np.testing.assert_allclose(L @ J, ours[:, None] * L, atol=1e-6 * np.abs(ours).max())
    np.testing.assert_allclose(L @ R, np.eye(9), atol=1e-10)
    np.testing.assert_allclose(np.asarray(m.participation).sum(axis=0), 1.0, rtol=1e-12)


def test_coordinates_group_positions_and_rates(model):
    names, member = st.coordinates(model)
    assert names == ("psi", "delta", "x_t", "x_s", "lam")
    assert member.shape == (5, 9) and np.all(member.sum(axis=0) == 1)
    assert member[0, 0] == member[0, 1] == 1 and member[4, 8] == 1
    assert st.mode_labels(model) == ("torsion", "bending", "tire axial", "strut axial", "tire lag")


def test_participation_names_modes_independent_of_state_scaling(model):
    """Participation factors do not change when a state is rescaled: compute them with NumPy
    for the FD Jacobian in rad and m, and in mrad and mm, and compare with ours."""
    d = TABLE1
    J = fd_jacobian(d, 20.0)
    m = _modes_jit(model, sj.NLG5Params.defaults(), 20.0)
    for scale in (np.ones(9), np.array([1e3, 1.0, 1e3, 1e-2, 1e3, 1e3, 1e3, 1e3, 1e3])):
        D = np.diag(scale)
        w, R = np.linalg.eig(D @ J @ np.linalg.inv(D))
        P = np.abs(R * np.linalg.inv(R).T)
        _, member = st.coordinates(model)
        Pc = member @ P
        dom = np.argmax(Pc, axis=0)
        ours = np.asarray(m.eigenvalues)
        for k, lam in enumerate(w):
            i = np.argmin(np.abs(ours - lam))
            assert int(m.dominant[i]) == dom[k]


# ----- the Table 1 finding -----------------------------------------------------------------------
def test_table1_stable_everywhere_with_named_least_damped_modes(model):
    """Spec, 'What Table 1 gives': stable for 0.5 <= V <= 90 m/s and 7.36 kN <= F_z <= 12 kN;
    least damped: bending near 286 Hz with real part -0.5 1/s; torsion near 50 Hz, -19 1/s at 20 m/s."""
    F_z = np.linspace(7357.5, 12000.0, 6)
    res = sj.critical_speeds(sj.NLG5Params.defaults().replace(F_z=F_z), model=model)
    assert res.batch_shape == (6,)
    assert not res.valid.any() and np.all(res.grid_abscissa < 0)
    for j in range(6):
        rep = res.report(j)
        assert rep.never_crosses and rep.unstable_intervals_mps == []
        assert "never crosses: stable at every speed" in rep.verdict()
        # Independent check of the sign on a coarse grid with NumPy eigenvalues.
        d = dict(TABLE1, F_z=float(F_z[j]))
        assert max(np_abscissa(d, v) for v in (0.5, 10.0, 30.0, 60.0, 90.0)) < 0
    m = _modes_jit(model, sj.NLG5Params.defaults(), 20.0)
    names = st.mode_labels(model)
    assert names[int(m.dominant[0])] == "bending"
    assert float(m.frequency_hz[0]) == pytest.approx(286.5, abs=0.5)
    assert float(m.eigenvalues[0].real) == pytest.approx(-0.5, abs=0.01)
    tors = [i for i in range(9) if names[int(m.dominant[i])] == "torsion"]
    assert len(tors) == 2
    assert float(m.frequency_hz[tors[0]]) == pytest.approx(49.6, abs=0.5)
    assert float(m.eigenvalues[tors[0]].real) == pytest.approx(-18.6, abs=0.5)


# ----- critical speeds -----------------------------------------------------------------------------
def test_standard_case_critical_speeds_match_independent_bisection(standard_report):
    ref = np_critical_speeds(STANDARD)
    rep = standard_report
    assert [d for _, d in ref] == ["unstable", "stable"]
    assert len(rep.crossings) == 2
    for (v_ref, d_ref), c in zip(ref, rep.crossings):
        assert c["speed_mps"] == pytest.approx(v_ref, abs=1e-6)
        assert c["direction"] == d_ref and c["mode"] == "torsion"
        # The crossing eigenvalue's frequency, from NumPy at the crossing.
        w = np.linalg.eig(fd_jacobian(STANDARD, v_ref))[0]
        f_ref = abs(w[np.argmax(w.real)].imag) / (2 * np.pi)
        assert c["frequency_hz"] == pytest.approx(f_ref, rel=1e-6)
    # "It shimmies between about 10 and 58 m/s."
    (lo, hi), = rep.unstable_intervals_mps
    assert 9.5 < lo < 11 and 57 < hi < 59
    assert rep.max_real_part > 0


def test_interval_still_unstable_at_v_max_ends_at_v_max(model, standard):
    rep = sj.critical_speeds(standard, 20.0, 40.0, model=model).report()
    assert rep.critical_speeds_mps == [] and rep.never_crosses
    assert rep.unstable_intervals_mps == [[20.0, 40.0]]
    assert "never crosses: unstable at every speed" in rep.verdict()
    rep = sj.critical_speeds(standard, 0.5, 30.0, model=model).report()
    assert len(rep.critical_speeds_mps) == 1 and rep.unstable_intervals_mps[0][1] == 30.0


def test_batch_equals_loop_of_single_sets(model, standard):
    M_s = np.array([600.0, 750.0, 900.0, 1000.0, 1200.0, 1500.0])
    batch = sj.hopf_curve(standard, "M_s", M_s, model=model)  # F_z = M_s g at each point
    for j in (1, 3):
        single = sj.critical_speeds(standard.replace(M_s=M_s[j], F_z=M_s[j] * G), model=model)
        np.testing.assert_allclose(batch.speeds[j], single.speeds, rtol=0, atol=1e-9, equal_nan=True)
    # The band widens with M_s (the paper's finding, with F_z = M_s g).
    widths = [np.diff(batch.report(j).unstable_intervals_mps[0])[0] for j in range(4)]
    assert np.all(np.diff(widths) > 0)


# ----- sensitivities ------------------------------------------------------------------------------
@pytest.mark.slow  # kept out of the default run (under 10 minutes)
def test_sensitivities_match_finite_differences(model, standard, standard_report):
    speeds = standard_report.critical_speeds_mps
    sens = sj.critical_speed_sensitivities(standard, speeds, model=model)
    assert set(sens[0]) == set(standard.keys())
    for key in ("K_psi", "C_psi", "sigma", "I_p", "F_z", "l_g"):
        base = float(np.asarray(getattr(standard, key)))
        h = 1e-3 * abs(base)
        up = sj.critical_speeds(standard.replace(**{key: base + h}), model=model).report().critical_speeds_mps
        dn = sj.critical_speeds(standard.replace(**{key: base - h}), model=model).report().critical_speeds_mps
        for i in range(2):
            fd = (up[i] - dn[i]) / (2 * h)
            assert sens[i][key] == pytest.approx(fd, rel=2e-4, abs=1e-7), (key, i)
    # The batched route (every crossing of every set in one call) gives the same numbers.
    res = sj.critical_speeds(standard, model=model)
    batched = res.sensitivities()
    for key in ("K_psi", "sigma"):
        np.testing.assert_allclose(batched[key][:2], [sens[0][key], sens[1][key]], rtol=1e-10)
    assert np.all(np.isnan(batched["K_psi"][2:]))
    # A speed that is not critical is refused.
    with pytest.raises(sj.ArgumentError, match="speeds = 30.0"):
        sj.critical_speed_sensitivities(standard, [30.0], model=model)
    # Parameters that cannot move the torsional crossing (c3 only acts at finite amplitude,
    # I_y is used by no equation).
    assert sens[0]["c3"] == 0.0 and sens[0]["I_y"] == 0.0


@pytest.mark.slow
def test_sensitivity_agrees_with_root_finder_implicit_adjoint(model, standard, standard_report):
    """The other route: optimistix's implicit adjoint through a Newton solve of
    max Re(eigvals) = 0, which uses JAX's eigenvalue JVP for every derivative."""
    v0 = standard_report.critical_speeds_mps[0]

    @jax.jit
    def vc(K_psi, C_psi):
        p = eqx.tree_at(lambda q: (q.K_psi, q.C_psi), standard, (K_psi, C_psi))
        sol = optx.root_find(lambda v, p: st.spectral_abscissa(p, v, model=model), optx.Newton(rtol=1e-12, atol=1e-12),
                             jnp.asarray(v0 + 1e-3), args=p)
        return sol.value

    g = jax.grad(vc, argnums=(0, 1))(standard.K_psi, standard.C_psi)
    sens = sj.critical_speed_sensitivities(standard, [v0], model=model)[0]
    assert float(g[0]) == pytest.approx(sens["K_psi"], rel=1e-8)
    assert float(g[1]) == pytest.approx(sens["C_psi"], rel=1e-8)


# ----- non-zero equilibrium -----------------------------------------------------------------------
class _SteeredNLG5(sj.NLG5):
    """The five-DOF gear with a constant steering moment and a constant strut force, so that
    straight running has psi, x_t, x_s != 0 while `equilibrium` still guesses zero."""

    def vector_field(self, t, y, args):
        p = args[0]
        f = super().vector_field(t, y, args)
        return f.at[1].add(400.0 / p.I_z).at[7].add(-2000.0 / p.M_s)


def test_nonzero_equilibrium_is_found_and_linearised(standard):
    model = _SteeredNLG5()
    offset = np.zeros(9)
    offset[1] = 400.0 / STANDARD["I_z"]
    offset[7] = -2000.0 / STANDARD["M_s"]
    V = 30.0
    f = lambda y: rhs(0.0, y, STANDARD, V) + offset  # noqa: E731
    y_ref = fsolve(f, np.zeros(9), xtol=1e-10)
    for _ in range(3):  # polish with NumPy Newton steps on the central-difference Jacobian
        y_ref = y_ref - np.linalg.solve(fd_jacobian(STANDARD, V, y0=y_ref, offset=offset, h=1e-7), f(y_ref))
    assert np.max(np.abs(f(y_ref))) < 1e-9
    y_eq, ok = jax.jit(lambda p: st.straight_running(p, V, model=model))(standard)
    assert bool(ok) and abs(y_ref[0]) > 1e-3
    np.testing.assert_allclose(np.asarray(y_eq), y_ref, rtol=1e-9, atol=1e-14)
    ref = np.linalg.eig(fd_jacobian(STANDARD, V, y0=y_ref, offset=offset, h=1e-7))[0]
    ours = np.asarray(_modes_jit(model, standard, V).eigenvalues)
    for lam in ref:
        assert np.min(np.abs(ours - lam)) < 1e-5 * max(1.0, abs(lam)), lam
    # It differs from the linearisation about zero (the cubic tire term and sin(theta) act).
    zero = np.linalg.eig(fd_jacobian(STANDARD, V, offset=offset))[0]
    assert np.max(np.abs(np.sort_complex(ref) - np.sort_complex(zero))) > 1e-3


# ----- other models: only the GearModel interface is used -----------------------------------------
@pytest.mark.slow  # kept out of the default run (under 10 minutes)
def test_thota7_crossings_match_published_values():
    """T7 (7 states, strut bent at straight running: beta_0 != 0) against the critical speeds
    measured with an independent NumPy bisection and recorded in docs/models.md (6 decimals)."""
    model = sj.Thota7()
    res = sj.critical_speeds(None, 0.5, 90.0, model=model)
    rep = res.report()
    assert rep.critical_speeds_mps == pytest.approx([1.432666, 9.765634, 55.777493], abs=1.5e-6)
    assert [c["direction"] for c in rep.crossings] == ["stable", "unstable", "stable"]
    assert [c["mode"] for c in rep.crossings] == ["lateral bending", "torsion", "torsion"]
    np.testing.assert_allclose([c["frequency_hz"] * 2 * np.pi for c in rep.crossings], [74.19, 58.03, 59.39],
                               atol=0.006)
    assert rep.unstable_intervals_mps[0] == [0.5, rep.critical_speeds_mps[0]]
    assert bool(res.equilibrium_ok)
    y_eq, ok = jax.jit(lambda p: st.straight_running(p, 20.0, model=model))(model.Params.defaults())
    assert bool(ok) and float(y_eq[model.index("beta")]) == pytest.approx(0.0128, abs=5e-5)


@pytest.mark.slow
def test_somieski_crossings_match_published_values():
    model = sj.Somieski()
    F_z = np.array([8000.0, 10000.0, 20000.0])
    res = sj.critical_speeds(model.Params.defaults().replace(F_z=F_z), 0.5, 300.0, model=model)
    assert res.report(1).critical_speeds_mps == pytest.approx([49.827812, 217.103747], abs=1.5e-6)
    assert res.report(0).critical_speeds_mps[0] == pytest.approx(80.685892, abs=1.5e-6)
    assert res.report(2).critical_speeds_mps == pytest.approx([23.422541], abs=1.5e-6)
    assert res.report(2).unstable_intervals_mps[0][1] == 300.0


# ----- maps -----------------------------------------------------------------------------------------
def test_stability_map_matches_numpy(model, standard):
    xs = np.array([5.0, 30.0, 80.0])
    ys = np.array([10.0, 15.0, 40.0])
    smap = sj.stability_map(standard, "speed", xs, "C_psi", ys, model=model)
    assert smap.max_real_part.shape == (3, 3) and not smap.load_rule
    for j, c in enumerate(ys):
        for i, v in enumerate(xs):
            assert smap.max_real_part[j, i] == pytest.approx(np_abscissa(dict(STANDARD, C_psi=c), v), abs=1e-6)
    # An M_s axis applies F_z = M_s g; neither axis speed needs a fixed speed.
    smap = sj.stability_map(
        standard, "M_s", np.array([600.0, 1000.0]), "K_psi", np.array([2e4, 1e5]), speed=30.0, model=model,
    )
    assert smap.load_rule and smap.speed == 30.0
    ref = np_abscissa(dict(STANDARD, M_s=1000.0, F_z=1000.0 * G, K_psi=2e4), 30.0)
    assert smap.max_real_part[0, 1] == pytest.approx(ref, abs=1e-6)


# ----- time simulation cross-check ------------------------------------------------------------------
def _envelope_rate(run, t_from):
    """Slope of log|psi| at its local maxima after t_from: the growth rate, 1/s."""
    psi = np.abs(run["psi"])
    t = run.ts
    peak = (psi[1:-1] > psi[:-2]) & (psi[1:-1] >= psi[2:]) & (t[1:-1] > t_from)
    return np.polyfit(t[1:-1][peak], np.log(psi[1:-1][peak]), 1)[0]


@pytest.mark.parametrize("V", [20.0, pytest.param(45.0, marks=pytest.mark.slow)])
def test_growth_rate_matches_real_part(standard, V):
    run = sj.simulate(standard, V, psi0=1e-6, t_final=1.5, dt_save=2e-4)
    m = _modes_jit(sj.NLG5(), standard, V)
    rate = float(m.eigenvalues[0].real)
    assert rate > 1.0  # inside the band, away from its edges
    assert abs(run["psi"]).max() < 1e-3  # small amplitude: the cubic tire term is negligible
    assert _envelope_rate(run, 0.5) == pytest.approx(rate, rel=1e-3)  # measured: 5e-5


@pytest.mark.parametrize("V", [4.0, pytest.param(75.0, marks=pytest.mark.slow)])
def test_small_responses_decay_where_stable(standard, V):
    run = sj.simulate(standard, V, psi0=1e-6, t_final=1.5, dt_save=2e-4)
    m = _modes_jit(sj.NLG5(), standard, V)
    names = st.mode_labels(sj.NLG5())
    tors = [i for i in range(9) if names[int(m.dominant[i])] == "torsion"][0]
    assert float(m.eigenvalues[0].real) < 0
    psi = np.abs(run["psi"])
    assert psi[run.ts > 1.0].max() < 0.1 * psi[run.ts < 0.1].max()
    # The torsional decay rate is what psi shows while torsion dominates it.
    assert _envelope_rate(run, 0.05) < 0.5 * float(m.eigenvalues[tors].real)


# ----- errors -----------------------------------------------------------------------------------------
@pytest.mark.parametrize("v_min,v_max,match", [
    (50.0, 10.0, "v_max = 10.0"),
    (10.0, 10.0, "v_max = 10.0"),
    (-1.0, 10.0, "v_min = -1.0"),
    (0.0, 10.0, "v_min = 0.0"),
    (1.0, float("inf"), "v_max = inf"),
    (float("nan"), 10.0, "v_min = nan"),
])
def test_bad_ranges_are_refused(model, v_min, v_max, match):
    with pytest.raises(sj.ArgumentError, match=match):
        sj.critical_speeds(None, v_min, v_max, model=model)


def test_other_bad_arguments(model, standard):
    with pytest.raises(sj.ArgumentError, match="n_grid"):
        sj.critical_speeds(standard, n_grid=2, model=model)
    with pytest.raises(sj.ArgumentError, match="speed"):
        sj.stability_map(standard, "M_s", [1, 2], "K_psi", [1, 2], model=model)
    with pytest.raises(sj.ParameterError, match="did you mean 'K_psi'"):
        sj.stability_map(standard, "speed", [1, 2], "K_psy", [1, 2], model=model)
    with pytest.raises(sj.ParameterError, match="M_s = -1.0"):
        sj.stability_map(standard, "speed", [1, 2], "M_s", [-1, 2], model=model)
    with pytest.raises(sj.ArgumentError, match="speeds = -3.0"):
        sj.critical_speed_sensitivities(standard, [-3.0], model=model)


# ----- command line ---------------------------------------------------------------------------------
def test_cli_stability_json(capsys, standard_report):
    rc = main(["stability", "--set", "K_psi=20000", "--set", "C_psi=15", "--load-rule", "--v-min", "0.5",
               "--v-max", "90", "--json"])
    out = capsys.readouterr().out
    assert rc == 0
    obj = json.loads(out)
    assert set(obj) == {"critical_speeds_mps", "unstable_intervals_mps", "crossings", "max_real_part"}
    assert obj["critical_speeds_mps"] == pytest.approx(standard_report.critical_speeds_mps, abs=1e-9)
    assert obj["crossings"][0]["mode"] == "torsion" and obj["crossings"][0]["direction"] == "unstable"
    assert set(obj["crossings"][0]) == {"speed_mps", "mode", "direction", "frequency_hz", "lyapunov_1", "criticality"}
    assert len(obj["unstable_intervals_mps"]) == 1 and math.isfinite(obj["max_real_part"])


def test_cli_stability_table_and_never_crosses(capsys):
    assert main(["stability"]) == 0
    out = capsys.readouterr().out
    assert "never crosses: stable at every speed in 0.5-90 m/s" in out


@pytest.mark.parametrize("argv,match", [
    (["--v-min", "50", "--v-max", "10"], "--v-max = 10.0"),
    (["--v-min", "-3"], "--v-min = -3.0"),
    (["--v-max", "nan"], "--v-max = nan"),
    (["--v-min", "abc"], "--v-min = 'abc'"),
])
def test_cli_bad_ranges_are_one_line(capsys, argv, match):
    rc = main(["stability"] + argv)
    err = capsys.readouterr().err
    assert rc == 2 and match in err and "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_cli_stability_map_writes_files(tmp_path, capsys):
    out = tmp_path / "map"
    argv = ["stability-map", "--x", "speed", "--y", "M_s", "--set", "K_psi=20000", "--set", "C_psi=15",
            "--nx", "8", "--ny", "6", "--y-min", "600", "--y-max", "1500", "--out", str(out)]
    assert main(argv) == 0
    for name in ("stability_map.csv", "stability_map.png", "summary.json", "params.toml"):
        assert (out / name).stat().st_size > 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["load_rule_F_z_equals_M_s_g"] is True and len(summary["hopf_curve"]) == 6
    assert 0 < summary["unstable_fraction"] < 1
    rows = (out / "stability_map.csv").read_text().splitlines()
    assert rows[0].startswith("speed [m/s],M_s [kg],max_real_part [1/s]") and len(rows) == 1 + 48
    capsys.readouterr()
    assert main(argv) == 2 and "--force" in capsys.readouterr().err
    assert main(["stability-map", "--x", "speed", "--y", "K_psy", "--out", str(tmp_path / "b")]) == 2
    assert "--y = 'K_psy'" in capsys.readouterr().err


def test_cli_help_says_load_rule(capsys):
    with pytest.raises(SystemExit):
        main(["stability-map", "--help"])
    assert "F_z = M_s g" in capsys.readouterr().out.replace("\n", " ")


@pytest.mark.slow
def test_cli_stability_out_writes_figures(tmp_path, capsys):
    out = tmp_path / "s"
    assert main(["stability", "--set", "K_psi=20000", "--set", "C_psi=15", "--load-rule", "--sensitivities",
                 "--map-n", "20", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "sensitivities of V_c" in text and "torsion" in text
    for name in ("stability.json", "root_locus.png", "stability_map.png", "params.toml"):
        assert (out / name).stat().st_size > 0
    obj = json.loads((out / "stability.json").read_text())
    assert len(obj["sensitivities"]) == 2
