"""The five-DOF model against ground truth from outside the package."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from reference_nlg5 import TABLE1, energy, rhs
from scipy.integrate import solve_ivp

import shimmy_jax as sj

STANDARD = dict(TABLE1, K_psi=20000.0, C_psi=15.0, M_s=750.0, F_z=750.0 * 9.81)


def _params(d):
    return sj.NLG5Params.from_dict(d)


def test_defaults_are_table1():
    assert sj.NLG5Params.defaults().to_dict() == pytest.approx(TABLE1, rel=0, abs=0)


@pytest.mark.parametrize("variant", ["reference", "printed"])
@pytest.mark.parametrize("case,V", [("table1", 20.0), ("standard", 30.0), ("standard", 5.0)])
def test_vector_field_matches_independent_numpy(variant, case, V):
    p = TABLE1 if case == "table1" else STANDARD
    rng = np.random.default_rng(0)
    model = sj.NLG5(variant=variant)
    params = _params(p)
    for _ in range(5):
        y = rng.normal(size=9) * np.array([0.05, 1, 1e-3, 1, 1e-3, 0.1, 1e-3, 0.1, 0.01])
        ours = np.asarray(model.rhs(0.3, jnp.asarray(y), params, V, sj.FlatRunway()))
        ref = rhs(0.3, y, p, V, variant)
        np.testing.assert_allclose(ours, ref, rtol=1e-12, atol=1e-12 * np.abs(ref).max())


@pytest.mark.parametrize("variant", ["reference", "printed"])
@pytest.mark.parametrize("case,V", [("stable", 20.0), ("unstable", 30.0)])
def test_trajectory_matches_solve_ivp(variant, case, V):
    """psi agrees with scipy's DOP853 at tight tolerance to 1e-7 of its peak."""
    p = TABLE1 if case == "stable" else STANDARD
    t_final = 1.5
    ts = np.linspace(0.0, t_final, 1501)
    y0 = np.zeros(9)
    y0[0] = 1e-3
    ref = solve_ivp(rhs, (0.0, t_final), y0, method="DOP853", t_eval=ts, rtol=1e-13, atol=1e-16,
                    args=(p, V, variant))
    assert ref.success
    run = sj.simulate(_params(p), V, model=sj.NLG5(variant=variant), ts=ts, rtol=1e-12, atol=1e-15)
    psi_ref = ref.y[0]
    err = np.max(np.abs(run["psi"] - psi_ref)) / np.max(np.abs(psi_ref))
    assert err < 1e-7, err
    if case == "unstable" and variant == "reference":
        assert np.max(np.abs(psi_ref[-200:])) > 1e-2  # it really did shimmy


def _conservative_params(**extra):
    """V = 0 case: no tire force (c1 = c2 = c3 = 0), no follower load (F_z = 0), no damping."""
    d = dict(TABLE1, c1=0.0, c2=0.0, c3=0.0, F_z=0.0, C_psi=0.0, C_delta=0.0, C_s=0.0, C_t=0.0)
    d.update(extra)
    return d


def test_energy_conserved_without_damping():
    p = _conservative_params()
    y0 = np.array([2e-3, 0.5, 1e-4, 0.2, 1e-3, 0.0, -2e-3, 0.05, 0.0])
    ts = np.linspace(0, 1.0, 2001)
    run = sj.simulate(_params(p), 0.0, y0=y0, ts=ts, rtol=1e-11, atol=1e-14)
    E = np.array([energy(y, p) for y in run.ys])
    assert np.max(np.abs(E - E[0])) / E[0] < 1e-8


def test_energy_never_increases_with_damping():
    p = _conservative_params(C_psi=45.0, C_delta=1.0, C_s=2300.0, C_t=4066.0)
    y0 = np.array([2e-3, 0.5, 1e-4, 0.2, 1e-3, 0.0, -2e-3, 0.05, 0.0])
    ts = np.linspace(0, 1.0, 4001)
    run = sj.simulate(_params(p), 0.0, y0=y0, ts=ts, rtol=1e-11, atol=1e-14)
    E = np.array([energy(y, p) for y in run.ys])
    assert np.all(np.diff(E) <= 1e-9 * E[0])
    assert E[-1] < 0.5 * E[0]


@pytest.mark.parametrize("variant", ["reference", "printed"])
def test_jacobian_matches_finite_differences(variant):
    model = sj.NLG5(variant=variant)
    params = _params(STANDARD)
    rng = np.random.default_rng(1)
    y = rng.normal(size=9) * np.array([0.05, 1, 1e-3, 1, 1e-3, 0.1, 1e-3, 0.1, 0.01])
    J = np.asarray(jax.jacfwd(lambda x: model.rhs(0.0, x, params, 30.0, sj.FlatRunway()))(jnp.asarray(y)))
    h = 1e-6 * np.maximum(np.abs(y), 1e-3)
    J_fd = np.empty((9, 9))
    for j in range(9):
        e = np.zeros(9)
        e[j] = h[j]
        J_fd[:, j] = (rhs(0, y + e, STANDARD, 30.0, variant) - rhs(0, y - e, STANDARD, 30.0, variant)) / (2 * h[j])
    np.testing.assert_allclose(J, J_fd, rtol=1e-6, atol=1e-6 * np.abs(J).max())


def test_stiffness_block_symmetric_at_rest():
    """At V = 0 the mass-weighted stiffness of (psi, x_t, x_s) is symmetric (one potential);
    the follower term F_z e_eff sin(theta) couples delta to psi one way only."""
    model = sj.NLG5()
    params = sj.NLG5Params.defaults()
    J = np.asarray(jax.jacfwd(lambda x: model.rhs(0.0, x, params, 0.0, sj.FlatRunway()))(jnp.zeros(9)))
    pos = [0, 2, 4, 6]  # psi, delta, x_t, x_s
    acc = [1, 3, 5, 7]
    mass = np.array([params.I_z, params.I_x, params.M_u, params.M_s], dtype=float)
    K = -mass[:, None] * J[np.ix_(acc, pos)]
    sym = [0, 2, 3]
    Ks = K[np.ix_(sym, sym)]
    np.testing.assert_allclose(Ks, Ks.T, rtol=1e-12, atol=1e-9)
    assert K[0, 2] == pytest.approx(float(params.K_t * params.A * params.tau), rel=1e-12)
    # delta feels psi through the follower load, psi does not feel delta:
    assert K[0, 1] == 0.0 and K[1, 0] < 0.0


def test_table1_eigenvalues_at_20mps():
    model = sj.NLG5()
    params = sj.NLG5Params.defaults()
    J = jax.jacfwd(lambda x: model.rhs(0.0, x, params, 20.0, sj.FlatRunway()))(jnp.zeros(9))
    ev = np.linalg.eigvals(np.asarray(J))
    for target in (-18.6 + 311.6j, -0.5 + 1800j):
        nearest = ev[np.argmin(np.abs(ev - target))]
        assert abs(nearest - target) / abs(target) < 1e-3, nearest


# ----- the exact straight-running equilibrium ----------------------------------------------------
_EXACT_MODELS = [sj.NLG5(), sj.NLG5(variant="printed"), sj.Somieski(), sj.Thota7()]


@pytest.mark.parametrize("model", _EXACT_MODELS, ids=lambda m: f"{m.name}-{getattr(m, 'variant', '')}")
def test_declared_exact_equilibrium_zeroes_the_vector_field(model):
    """Every registered model declares `exact_equilibrium`: its `equilibrium` must zero rhs on a flat
    runway for any parameter set, so that the stability analyses may skip the Newton refinement.
    Checked on 40 random sets (every default scaled by 0.5-1.5, the real-gear keys of nlg5 switched
    on in every other set) at three speeds, against SciPy's fsolve of the same rhs from that state."""
    from scipy.optimize import fsolve

    assert model.equilibrium_is_exact
    rng = np.random.default_rng(7)
    base = model.Params.defaults()
    rhs_at = jax.jit(lambda y, p, v: model.rhs(0.0, y, p, v, sj.FlatRunway()))
    jac_at = jax.jit(jax.jacfwd(lambda y, p, v: model.rhs(0.0, y, p, v, sj.FlatRunway())))
    equilibrium_at = jax.jit(model.equilibrium)  # as the stability kernels call it (eager, thota7's takes 0.2 s)
    for trial in range(40):
        values = {}
        for k in base.keys():
            v = float(getattr(base, k))
            values[k] = v * rng.uniform(0.5, 1.5) if v != 0 else (rng.uniform(0.0, 0.01) if trial % 2 else 0.0)
        p = base.replace(**values)
        for V in (1.0, 20.0, 80.0):
            y = np.asarray(equilibrium_at(p, V))
            r = np.asarray(rhs_at(y, p, V))
            scale = np.max(np.abs(np.asarray(jac_at(y, p, V)))) + 1.0
            assert np.max(np.abs(r)) <= 1e-13 * scale, (trial, V, r)
            root = fsolve(lambda yy, p=p, V=V: np.asarray(rhs_at(yy, p, V)), y, xtol=1e-13)
            np.testing.assert_allclose(root, y, atol=1e-12)


class _Refined(sj.NLG5):
    """nlg5 with a method of its own: no longer assumed exact, so refined by Newton."""

    def vector_field(self, t, y, args):
        return super().vector_field(t, y, args)


def test_exact_equilibrium_gives_the_newton_result_and_subclasses_are_refined():
    """`straight_running` of the exact model equals the Newton refinement of a subclass that defines a
    method (and so is not assumed exact), bit for bit on nlg5, whose rhs vanishes exactly there."""
    from shimmy_jax.analysis._linearise import straight_running

    assert not _Refined().equilibrium_is_exact and sj.NLG5().equilibrium_is_exact
    p = sj.NLG5Params.defaults().replace(K_psi=20000.0, C_psi=15.0).with_load_rule()
    for V in (5.0, 30.0):
        y_exact, ok_exact = jax.jit(lambda q, V=V: straight_running(q, V, model=sj.NLG5()))(p)
        y_newton, ok_newton = jax.jit(lambda q, V=V: straight_running(q, V, model=_Refined()))(p)
        assert bool(ok_exact) and bool(ok_newton)
        np.testing.assert_array_equal(np.asarray(y_exact), np.asarray(y_newton))
