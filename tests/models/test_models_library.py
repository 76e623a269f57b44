"""The classical models S (`somieski`) and T7 (`thota7`) against independent NumPy versions.

The NumPy vector fields below are written from `shared/docs/peer-models.md` and share no
code with shimmy_jax. Ground truth: those vector fields, central finite differences of
them, scipy's brentq and solve_ivp, and a small bisection on `numpy.linalg.eigvals` of
a finite-difference Jacobian about the straight-running equilibrium. The five-state
torsion-bending model (T7 without beta, r_b = r) is written here too, as the stiff-strut
limit of T7.
"""

import json
import math
import tomllib

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

import shimmy_jax as sj
from shimmy_jax.cli import main

# ----- independent NumPy reference -----------------------------------------------------------
S_DOC = dict(I_z=1.0, c=1e5, k=45.0, kappa=270.0, e=0.12, a=0.1, sigma=0.3, D=3.0, c_Ma=-2.0,
             F_z=10000.0, alpha_g=math.radians(10.0))
T7_DOC = dict(I_z=100.0, c=3e5, k=110.0, kappa=570.0, e=0.16, a=0.1, sigma=0.3, D=0.01, c_Ma=1.0,
              F_z=60000.0, r=0.2456, k_delta=3.24e6, c_delta=1.0, I_x=600.0, I_y=300.0, k_beta=3e6,
              c_beta=10.0, L=2.5, R=0.362, alpha_g=math.radians(10.0))


def np_tire(lam, p):
    """Side force F_y (N) and the aligning-moment shape (rad) of the doc's shared relations."""
    alpha = math.atan(lam / p["sigma"])
    phi = math.atan(7.0 * math.tan(alpha))
    F_y = p["D"] * p["F_z"] * phi * math.cos(0.95 * phi)
    ag = p["alpha_g"]
    shape = (ag / math.pi) * math.sin(math.pi * alpha / ag) if abs(alpha) <= ag else 0.0
    return F_y, shape


def np_somieski(y, p, V):
    psi, w, lam = y
    F_y, shape = np_tire(lam, p)
    M_z = p["c_Ma"] * p["F_z"] * shape
    acc = (-p["c"] * psi - p["k"] * w - p["e"] * F_y + M_z - p["kappa"] / V * w) / p["I_z"]
    dlam = V * math.sin(psi) + (p["e"] - p["a"]) * w * math.cos(psi) - V / p["sigma"] * lam * math.cos(psi)
    return np.array([w, acc, dlam])


def _np_torsion_bending(psi, w, d, dd, lam, r_b, p, V):
    """Torsion, bending and tire equations of T7 at a given rake r_b (shared by T7 and T5)."""
    ee = p["e"] * math.cos(r_b) + (p["R"] + p["e"] * math.sin(r_b)) * math.tan(r_b)
    th = psi * math.cos(r_b)
    F_y, shape = np_tire(lam, p)
    M_z = -p["F_z"] * p["c_Ma"] * shape
    acc_psi = (-p["c"] * psi - p["k"] * w - ee * F_y + M_z - p["kappa"] * math.cos(r_b) / V * w
               + p["F_z"] * math.sin(r_b) * ee * math.sin(th)) / p["I_z"]
    acc_d = (-p["k_delta"] * d - p["c_delta"] * dd - F_y * math.cos(th) * p["L"] * math.cos(r_b) * math.cos(d)
             + p["F_z"] * ee * math.sin(th)) / p["I_x"]
    dlam = (V * math.sin(th) + (ee - p["a"]) * w * math.cos(th) * math.cos(r_b)
            - V / p["sigma"] * lam * math.cos(th) + p["L"] * math.cos(d) * dd)
    return acc_psi, acc_d, dlam, F_y, th


def np_thota7(y, p, V):
    psi, w, d, dd, b, db, lam = y
    r_b = p["r"] + b
    acc_psi, acc_d, dlam, F_y, th = _np_torsion_bending(psi, w, d, dd, lam, r_b, p, V)
    acc_b = (-p["k_beta"] * b - p["c_beta"] * db - F_y * math.sin(th) * p["L"] * math.cos(r_b)
             + p["F_z"] * p["L"] * math.sin(r_b)) / p["I_y"]
    return np.array([w, acc_psi, dd, acc_d, db, acc_b, dlam])


def np_five_state(y, p, V):
    """The five-state torsion-bending model: T7 without beta, r_b = r."""
    psi, w, d, dd, lam = y
    acc_psi, acc_d, dlam, _, _ = _np_torsion_bending(psi, w, d, dd, lam, p["r"], p, V)
    return np.array([w, acc_psi, dd, acc_d, dlam])


def np_beta0(p):
    """beta_0 from k_beta b = F_z L sin(r + b) by Brent's method on [0, pi/4]."""
    return brentq(lambda b: p["k_beta"] * b - p["F_z"] * p["L"] * math.sin(p["r"] + b), 0.0, math.pi / 4,
                  xtol=1e-16, rtol=4 * np.finfo(float).eps)


def fd_jacobian(f, y0, p, V, h=1e-5):
    """Five-point central differences (error O(h^4) + round-off O(eps / h))."""
    n = len(y0)
    J = np.empty((n, n))
    for i in range(n):
        s = np.zeros(n)
        s[i] = h
        J[:, i] = (8.0 * (f(y0 + s, p, V) - f(y0 - s, p, V)) - (f(y0 + 2 * s, p, V) - f(y0 - 2 * s, p, V))) / (12 * h)
    return J


def np_equilibrium(f, p):
    if f is np_thota7:
        y = np.zeros(7)
        y[4] = np_beta0(p)
        return y
    return np.zeros(5 if f is np_five_state else 3)


def abscissa(f, p, V):
    """Largest real part of the eigenvalues about straight running (1/s) and its eigenvalue."""
    ev = np.linalg.eigvals(fd_jacobian(f, np_equilibrium(f, p), p, V))
    top = ev[np.argmax(ev.real)]
    return top.real, top


def bisect_crossing(f, p, lo, hi, tol=1e-6):
    """Speed (m/s) in [lo, hi] where the spectral abscissa changes sign."""
    g_lo = abscissa(f, p, lo)[0]
    assert g_lo * abscissa(f, p, hi)[0] < 0, (lo, hi)
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        g = abscissa(f, p, mid)[0]
        if (g > 0) == (g_lo > 0):
            lo, g_lo = mid, g
        else:
            hi = mid
    return 0.5 * (lo + hi)


def t7_crossings(f, p):
    """Speeds (m/s) where T7 (f = np_thota7) or the five-state model (np_five_state) change stability.

    Returns (bending mode stable above, torsional shimmy starts, torsional shimmy ends), each
    bracketed by the doc's sanity figures (about 1.4, 9.8 and 56 m/s at 60 kN).
    """
    return tuple(bisect_crossing(f, p, lo, hi) for lo, hi in ((0.5, 5.0), (5.0, 30.0), (30.0, 100.0)))


# ----- helpers on the package side -------------------------------------------------------------
CASES = {
    "somieski": (sj.Somieski(), sj.SomieskiParams, S_DOC, np_somieski),
    "thota7": (sj.Thota7(), sj.Thota7Params, T7_DOC, np_thota7),
}


def jax_rhs(model, params):
    return jax.jit(lambda y, V: model.vector_field(0.0, y, (params, V, sj.FlatRunway())))


def random_states(name, rng, n):
    if name == "somieski":
        scale = np.array([0.3, 20.0, 0.08])
    else:
        scale = np.array([0.3, 20.0, 0.05, 5.0, 0.1, 5.0, 0.08])
    # lam up to 0.08 m puts |alpha| on both sides of alpha_g = 0.1745 rad (sigma tan(alpha_g) = 0.053 m).
    return rng.uniform(-1.0, 1.0, (n, scale.size)) * scale


# ----- parameter sets ---------------------------------------------------------------------------
def test_parameter_keys_and_defaults_are_the_docs():
    s_keys = ["I_z", "c", "k", "kappa", "e", "a", "sigma", "D", "c_Ma", "F_z"]
    t7_keys = s_keys + ["r", "k_delta", "c_delta", "I_x", "I_y", "k_beta", "c_beta", "L", "R"]
    assert list(sj.SomieskiParams.keys()) == s_keys + ["alpha_g"]
    assert list(sj.Thota7Params.keys()) == t7_keys + ["alpha_g"]
    assert sj.SomieskiParams.defaults().to_dict() == pytest.approx(S_DOC, rel=1e-15)
    assert sj.Thota7Params.defaults().to_dict() == pytest.approx(T7_DOC, rel=1e-15)
    assert sj.get_model("somieski").Params is sj.SomieskiParams
    assert sj.get_model("thota7").Params is sj.Thota7Params
    assert {"nlg5", "somieski", "thota7"} <= set(sj.MODELS)


# ----- vector fields and Jacobians ---------------------------------------------------------------
@pytest.mark.parametrize("name", ["somieski", "thota7"])
def test_vector_field_matches_numpy(name):
    model, P, doc, f_np = CASES[name]
    rng = np.random.default_rng(5)
    # Random loads too, so that every F_z-dependent term is exercised away from the defaults.
    for F_z in (doc["F_z"], doc["F_z"] * 1.7):
        p_np = {**doc, "F_z": F_z}
        rhs = jax_rhs(model, P.defaults().replace(F_z=F_z))
        n_outside = 0
        for y in random_states(name, rng, 40):
            V = rng.uniform(0.5, 120.0)
            want = f_np(y, p_np, V)
            got = np.asarray(rhs(jnp.asarray(y), jnp.asarray(V)))
            np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12 * np.abs(want).max())
            n_outside += abs(math.atan(y[-1] / doc["sigma"])) > doc["alpha_g"]
        assert 5 <= n_outside <= 35  # both branches of the aligning moment were compared


@pytest.mark.parametrize("name", ["somieski", "thota7"])
def test_jacobian_matches_finite_differences(name):
    model, P, doc, f_np = CASES[name]
    params = P.defaults()
    jac = jax.jit(jax.jacfwd(lambda y, V: model.vector_field(0.0, y, (params, V, sj.FlatRunway()))))
    rng = np.random.default_rng(7)
    points = [np_equilibrium(f_np, doc)] + list(0.5 * random_states(name, rng, 6))
    for y in points:
        V = rng.uniform(1.0, 100.0)
        want = fd_jacobian(f_np, y, doc, V)
        got = np.asarray(jac(jnp.asarray(y), jnp.asarray(V)))
        # The stencil is good to about 1e-11 of the row's scale (largest entry plus |f_i|,
        # which bounds the round-off); 1e-9 leaves a margin of 100.
        scale = np.abs(want).max(axis=1, keepdims=True) + np.abs(f_np(y, doc, V))[:, None]
        assert np.abs(got - want).max() > 0  # two independent computations, not one
        assert np.all(np.abs(got - want) <= 1e-9 * scale), np.abs(got - want).max()


# ----- T7's equilibrium ------------------------------------------------------------------------
def test_t7_equilibrium_solves_strut_bending_and_zeroes_the_vector_field():
    model, params = sj.Thota7(), sj.Thota7Params.defaults()
    y_eq = np.asarray(model.equilibrium(params, 20.0))
    beta0 = y_eq[4]
    assert np.all(np.delete(y_eq, 4) == 0.0)
    assert beta0 == pytest.approx(np_beta0(T7_DOC), rel=1e-14)
    k_beta, F_z, L, r = (T7_DOC[k] for k in ("k_beta", "F_z", "L", "r"))
    assert abs(k_beta * beta0 - F_z * L * math.sin(r + beta0)) <= 1e-14 * k_beta * beta0
    assert abs(beta0 - 0.0128) < 5e-5  # the doc: "about 0.0128 rad at 60 kN"
    rhs = jax_rhs(model, params)
    for V in (0.5, 9.8, 56.0, 120.0):
        # Zero to round-off (k_beta beta_0 / I_y = 128 rad/s^2 cancels in the beta equation).
        assert np.abs(np.asarray(rhs(jnp.asarray(y_eq), jnp.asarray(V)))).max() < 1e-12
        assert np.abs(np_thota7(y_eq, T7_DOC, V)).max() < 1e-12
    # The simulation starts from the equilibrium, displaced in psi only.
    y0 = np.asarray(model.initial_state(params, 20.0, 1e-3))
    np.testing.assert_array_equal(y0 - y_eq, [1e-3, 0, 0, 0, 0, 0, 0])


def test_t7_equilibrium_batches_and_differentiates():
    model = sj.Thota7()
    base = sj.Thota7Params.defaults()
    loads = np.array([30e3, 60e3, 120e3, 0.0])

    def beta0_of(F_z, k_beta):
        p = sj.Thota7Params(**{**{k: getattr(base, k) for k in base.keys()}, "F_z": F_z, "k_beta": k_beta})
        return model.equilibrium(p, 10.0)[4]

    batched = np.asarray(jax.jit(jax.vmap(beta0_of, in_axes=(0, None)))(jnp.asarray(loads), 3e6))
    want = [np_beta0({**T7_DOC, "F_z": F}) for F in loads]
    np.testing.assert_allclose(batched, want, rtol=1e-13)
    assert batched[-1] == 0.0
    # Implicit-function derivative: d beta_0 / dF_z = L sin(r + b) / (k_beta - F_z L cos(r + b)).
    g_F, g_k = jax.grad(beta0_of, argnums=(0, 1))(60e3, 3e6)
    b, L, r, F, k = want[1], T7_DOC["L"], T7_DOC["r"], 60e3, 3e6
    denom = k - F * L * math.cos(r + b)
    assert float(g_F) == pytest.approx(L * math.sin(r + b) / denom, rel=1e-12)
    assert float(g_k) == pytest.approx(-b / denom, rel=1e-12)
    fd = (np_beta0({**T7_DOC, "F_z": F + 1.0}) - np_beta0({**T7_DOC, "F_z": F - 1.0})) / 2.0
    assert float(g_F) == pytest.approx(fd, rel=1e-6)


@pytest.mark.slow  # kept out of the default run (under 10 minutes)
def test_t7_gradient_through_equilibrium_and_solve_matches_finite_differences():
    # d/dF_z of a short run's mean psi^2: the load enters through beta_0 (optimistix's implicit
    # adjoint) and through the vector field (diffrax's adjoint).
    model, base = sj.Thota7(), sj.Thota7Params.defaults()
    ts = jnp.linspace(0.0, 0.2, 21)

    def loss(F_z):
        p = sj.Thota7Params(**{**{k: getattr(base, k) for k in base.keys()}, "F_z": F_z})
        out = sj.solve(
            p, 20.0, sj.FlatRunway(), model.initial_state(p, 20.0, 1e-3), ts, rtol=1e-10, atol=1e-13, max_steps=4096,
            model=model,
        )
        return jnp.mean(out.ys[:, 0] ** 2)

    value_and_grad = jax.jit(jax.value_and_grad(loss))
    _, g = value_and_grad(60e3)
    h = 5.0
    fd = (value_and_grad(60e3 + h)[0] - value_and_grad(60e3 - h)[0]) / (2 * h)
    assert float(g) == pytest.approx(float(fd), rel=1e-5)


# ----- eigenvalues: the doc's sanity figures -----------------------------------------------------
def test_t7_sanity_figures_at_60kN():
    p = T7_DOC
    v_bend, v_on, v_off = t7_crossings(np_thota7, p)
    assert abs(v_bend - 1.4) < 0.1 and abs(v_on - 9.8) < 0.1 and abs(v_off - 56.0) < 1.0
    # Unstable below v_bend, stable between, unstable in (v_on, v_off), stable above.
    for V, sign in ((0.9 * v_bend, 1), (1.1 * v_bend, -1), (0.95 * v_on, -1), (20.0, 1), (1.05 * v_off, -1)):
        assert np.sign(abscissa(np_thota7, p, V)[0]) == sign, V
    # Which mode crosses: lateral bending (sqrt(k_delta/I_x) = 73.5 rad/s) at v_bend,
    # torsion (sqrt(c/I_z) = 54.8 rad/s) at v_on and v_off.
    w_bend = abs(abscissa(np_thota7, p, v_bend)[1].imag)
    w_tors = [abs(abscissa(np_thota7, p, V)[1].imag) for V in (v_on, v_off)]
    assert abs(w_bend - 73.5) < 3.0 and all(abs(w - 56.0) < 5.0 for w in w_tors)
    # The package's exact Jacobian (jacfwd about its own equilibrium) puts the same modes
    # on the imaginary axis there.
    model, params = sj.Thota7(), sj.Thota7Params.defaults()
    jac = jax.jit(jax.jacfwd(lambda y, V: model.vector_field(0.0, y, (params, V, sj.FlatRunway()))))
    y_eq = model.equilibrium(params, 1.0)
    for V in (v_bend, v_on, v_off):
        ev = np.linalg.eigvals(np.asarray(jac(y_eq, jnp.asarray(V))))
        assert abs(ev.real.max()) < 1e-5, (V, ev.real.max())


def test_t7_with_stiff_strut_approaches_the_five_state_model():
    t5 = t7_crossings(np_five_state, T7_DOC)
    stiff = t7_crossings(np_thota7, {**T7_DOC, "k_beta": 1e12})
    default = t7_crossings(np_thota7, T7_DOC)
    # The strut's bending (beta_0 = 3.7e-8 rad at k_beta = 1e12) is the only difference left.
    np.testing.assert_allclose(stiff, t5, rtol=1e-5)
    # ... while the default strut (beta_0 = 0.0128 rad) moves the torsional band visibly.
    assert max(abs(a - b) / b for a, b in zip(default, t5)) > 1e-3


def test_somieski_critical_speed_at_10kN():
    v_crit = bisect_crossing(np_somieski, S_DOC, 20.0, 80.0)
    assert 40.0 < v_crit < 60.0
    assert abscissa(np_somieski, S_DOC, 0.95 * v_crit)[0] < 0 < abscissa(np_somieski, S_DOC, 1.05 * v_crit)[0]
    model, params = sj.Somieski(), sj.SomieskiParams.defaults()
    jac = jax.jit(jax.jacfwd(lambda y, V: model.vector_field(0.0, y, (params, V, sj.FlatRunway()))))
    ev = np.linalg.eigvals(np.asarray(jac(jnp.zeros(3), jnp.asarray(v_crit))))
    assert abs(ev.real.max()) < 1e-5


# ----- simulation and speeds ----------------------------------------------------------------------
@pytest.mark.parametrize("name,V,t_final", [("somieski", 60.0, 0.3), ("thota7", 20.0, 0.5)])
def test_simulate_matches_scipy(name, V, t_final):
    model, P, doc, f_np = CASES[name]
    run = sj.simulate(None, V, model=model, t_final=t_final, n_save=101, rtol=1e-10, atol=1e-12)
    assert run.ok and run.model == name and run.state_names == model.state_names
    y0 = np_equilibrium(f_np, doc)
    y0[0] += 1e-3
    ref = solve_ivp(lambda t, y: f_np(y, doc, V), (0.0, t_final), y0, method="DOP853", t_eval=run.ts,
                    rtol=1e-12, atol=1e-14)
    scale = np.abs(ref.y).max(axis=1)
    err = np.abs(run.ys - ref.y.T).max(axis=0)
    assert np.all(err <= 1e-6 * scale), err / scale
    np.testing.assert_allclose(run["alpha"], np.arctan(ref.y[-1] / doc["sigma"]), rtol=0, atol=1e-6 * scale[-1])


@pytest.mark.parametrize("model", [sj.Somieski(), sj.Thota7()])
@pytest.mark.parametrize("V", [0.0, -3.0])
def test_nonpositive_speed_is_refused(model, V):
    with pytest.raises(sj.ArgumentError, match=rf"V = {V!r}.*> 0 .*'{model.name}'"):
        sj.simulate(None, V, model=model, t_final=0.1)
    # nlg5 has no 1/V term and still accepts V = 0.
    assert float(sj.NLG5().check_speed(0.0)) == 0.0


def test_t7_refuses_a_load_above_the_strut_buckling_load(tmp_path, capsys):
    # F_z L = 150 kN m with the defaults: k_beta must exceed it for a unique beta_0.
    with pytest.raises(sj.ParameterError, match=r"k_beta = 150000.0 .*k_beta > F_z L = 150000 N m/rad"):
        sj.simulate(sj.Thota7Params.defaults().replace(k_beta=1.5e5), 10.0, model=sj.Thota7(), t_final=0.1)
    sj.Thota7().check_params(sj.Thota7Params.defaults().replace(k_beta=1.5001e5))  # just below: accepted
    rc = main(["simulate", "--model", "thota7", "--set", "F_z=2e6", "--out", str(tmp_path / "x")])
    err = capsys.readouterr().err
    assert rc == 2 and "k_beta = 3000000.0" in err and "5e+06" in err and "Traceback" not in err


# ----- command line and parameter files ---------------------------------------------------------
@pytest.mark.parametrize("name", ["somieski", "thota7"])
def test_cli_simulate_with_model(tmp_path, capsys, name):
    out = tmp_path / name
    rc = main(["simulate", "--model", name, "--speed-kmh", "100", "--t-final", "0.2", "--out", str(out)])
    assert rc == 0, capsys.readouterr().err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["model"] == name and summary["status"] == "ok"
    header = (out / "timeseries.csv").read_text().splitlines()[0]
    assert "lam [m]" in header and "alpha [rad]" in header
    assert tomllib.loads((out / "params.toml").read_text())["model"] == name
    capsys.readouterr()
    rc = main(["simulate", "--model", name, "--speed-kmh", "0", "--out", str(tmp_path / "v0")])
    err = capsys.readouterr().err
    assert rc == 2 and "--speed-kmh = 0.0" in err and name in err and "Traceback" not in err


def test_cli_params_toml_and_parameter_files(tmp_path, capsys):
    assert main(["params", "--model", "thota7", "--toml"]) == 0
    data = tomllib.loads(capsys.readouterr().out)
    assert data.pop("model") == "thota7"
    assert data == pytest.approx(T7_DOC, rel=1e-15)
    # A file with the doc's symbols as keys loads, for both models, and --set applies on top.
    f7 = tmp_path / "t7.toml"
    f7.write_text('model = "thota7"\nF_z = 90000.0\nk_beta = 4e6\nr = 0.2\nc_delta = 2.0\n')
    assert main(["params", "--model", "thota7", "--params", str(f7), "--set", "L=2.0", "--toml"]) == 0
    got = tomllib.loads(capsys.readouterr().out)
    assert (got["F_z"], got["k_beta"], got["r"], got["c_delta"], got["L"], got["R"]) == (
        90000.0, 4e6, 0.2, 2.0, 2.0, 0.362)
    fs = tmp_path / "s.toml"
    fs.write_text("[parameters]\nI_z = 2.0\nc = 2e5\nk = 50.0\nkappa = 300.0\nc_Ma = -1.5\nF_z = 15000.0\n")
    p = sj.SomieskiParams.from_toml(fs)
    assert (float(p.I_z), float(p.c), float(p.kappa), float(p.c_Ma), float(p.F_z)) == (2.0, 2e5, 300.0, -1.5, 15000.0)
    # Another model's file and keys are refused, naming them.
    with pytest.raises(sj.ParameterError, match="thota7"):
        sj.SomieskiParams.from_toml(f7)
    assert main(["params", "--model", "somieski", "--set", "k_beta=1"]) == 2
    assert "unknown parameter 'k_beta'" in capsys.readouterr().err
    assert main(["params", "--model", "thota7", "--set", "r=1.0"]) == 2
    assert "r = 1.0" in capsys.readouterr().err
    assert main(["params", "--model", "thota7", "--load-rule"]) == 2
    assert "--load-rule" in capsys.readouterr().err
