"""The first Lyapunov coefficient against ground truth from outside the code under test.

References: the planar closed form of Guckenheimer and Holmes (eq. (3.4.11)) for
x' = -w y + f(x, y), y' = w x + g(x, y), whose radial equation is r' = a r^3 + ..., so that in
Kuznetsov's normalisation (q = (1, -i)/sqrt 2, |z| = r / sqrt 2) l1 = 2 a / w; an evaluation of
Kuznetsov's formula with NumPy alone on the independent NumPy model (`reference_nlg5.py`):
central-difference Jacobian, `numpy.linalg.eig`, a bisection on its eigenvalues and
finite-difference second and third derivatives; central finite differences of l1 for its
gradient; and limit cycles found by shooting (`find_cycle`, `continue_cycles`), whose amplitude
the normal form predicts near the Hopf point.
"""

import itertools
import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from reference_nlg5 import TABLE1, rhs

import shimmy_jax as sj
from shimmy_jax.analysis.criticality._bautin import second_lyapunov_terms
from shimmy_jax.analysis.criticality._hopf import adjoint_vector
from shimmy_jax.analysis.criticality._lyapunov import criticality_label, hopf_point, lyapunov_gradients, lyapunov_terms

G = 9.81
STANDARD = dict(TABLE1, K_psi=20000.0, C_psi=15.0, M_s=750.0, F_z=750.0 * G)


# ----- the planar closed form ----------------------------------------------------------------------
def _gh_coefficient(w, f, g):
    """Guckenheimer-Holmes a from the partial derivatives of f, g at 0 (dicts 'xx', 'xxx', ...)."""
    return ((f["xxx"] + f["xyy"] + g["xxy"] + g["yyy"]) / 16
            + (f["xy"] * (f["xx"] + f["yy"]) - g["xy"] * (g["xx"] + g["yy"]) - f["xx"] * g["xx"]
               + f["yy"] * g["yy"]) / (16 * w))


@pytest.mark.parametrize("w, c", [(1.0, (0.3, -0.7, 0.2, 0.5, -1.1, 0.4, 0.9, -0.6, 0.25, -0.35)),
                                  (2.5, (0.0,) * 6 + (-1.0, 0.0, 0.0, -1.0)),
                                  (0.7, (1.2, 0.4, -0.3, -0.8, 0.6, 0.1, 0.3, 0.5, -0.2, 0.7))])
def test_planar_l1_matches_the_closed_form(w, c):
    # f = c0 x^2 + c1 x y + c2 y^2 + c6 x^3 + c7 x y^2,  g = c3 x^2 + c4 x y + c5 y^2 + c8 x^2 y + c9 y^3
    def field(z):
        x, y = z
        return jnp.stack([-w * y + c[0] * x**2 + c[1] * x * y + c[2] * y**2 + c[6] * x**3 + c[7] * x * y**2,
                          w * x + c[3] * x**2 + c[4] * x * y + c[5] * y**2 + c[8] * x**2 * y + c[9] * y**3])

    fd = dict(xx=2 * c[0], xy=c[1], yy=2 * c[2], xxx=6 * c[6], xyy=2 * c[7])
    gd = dict(xx=2 * c[3], xy=c[4], yy=2 * c[5], xxy=2 * c[8], yyy=6 * c[9])
    expected = 2 * _gh_coefficient(w, fd, gd) / w
    y0 = jnp.zeros(2)
    A = jax.jacfwd(field)(y0)
    q = jnp.array([1.0, -1.0j]) / math.sqrt(2)
    p = adjoint_vector(A, w, q)
    np.testing.assert_allclose(np.asarray(A.T @ p), -1j * w * np.asarray(p), atol=1e-14)
    assert abs(complex(jnp.vdot(p, q)) - 1) < 1e-14
    terms = jax.jit(lambda q, p: lyapunov_terms(field, y0, A, w, q, p))
    l1, _ = terms(q, p)
    assert float(l1) == pytest.approx(expected, rel=1e-12, abs=1e-14)
    # l1 does not depend on the phase of q (p follows it through <p, q> = 1).
    q2 = q * np.exp(0.7j)
    l1b, _ = terms(q2, adjoint_vector(A, w, q2))
    assert float(l1b) == pytest.approx(expected, rel=1e-12, abs=1e-14)


# ----- the second Lyapunov coefficient: the Bautin normal form in disguise -------------------------
def _bautin_normal_form(w, beta, c2):
    def normal_form(x):  # zeta' = (a + i b) zeta in real arithmetic
        r2 = x[0] ** 2 + x[1] ** 2
        a, b = c2.real * r2**2, w + beta * r2 + c2.imag * r2**2
        return jnp.stack([a * x[0] - b * x[1], a * x[1] + b * x[0]])

    return normal_form


def test_planar_l2_of_the_bautin_normal_form_itself():
    # No change of coordinates: only the fifth-order term counts (every h_jk is zero), a quick check of
    # E's polarisation and the normalisation (zeta = sqrt 2 z: l2 = 4 Re c2 / w).
    @jax.jit
    def terms(w, beta, c2):
        field, y0 = _bautin_normal_form(w, beta, c2), jnp.zeros(2)
        A = jax.jacfwd(field)(y0)
        q = jnp.array([1.0, -1.0j]) / math.sqrt(2)
        return second_lyapunov_terms(field, y0, A, w, q, adjoint_vector(A, w, q))

    for w, beta, c2 in ((1.3, 0.7, -0.45 + 0.3j), (0.8, -1.1, 0.6 - 0.9j)):
        t = terms(w, beta, c2)
        assert float(t.lyapunov_2) == pytest.approx(4 * c2.real / w, rel=1e-12)
        assert float(t.g32.imag) == pytest.approx(12 * 4 * c2.imag, rel=1e-12)  # G32 = 12 c2


@jax.jit
def _disguised_bautin(w, beta, c2, Q, K, phase):
    """(l1, l2, G21) of zeta' = i w zeta + i beta zeta |zeta|^2 + c2 zeta |zeta|^4 (zeta = x + i y, c2
    complex) in the coordinates u of x = u + Q(u) + K(u) (every quadratic and cubic monomial in both
    components), with q rotated by `phase`."""

    def chart(u):
        x, y = u
        return u + Q @ jnp.stack([x * x, x * y, y * y]) + K @ jnp.stack([x**3, x * x * y, x * y * y, y**3])

    normal_form = _bautin_normal_form(w, beta, c2)

    def field(u):  # u' = (d chart / du)^-1 g(chart(u)), the 2 x 2 inverse written out
        (a, b), (c, d) = jax.jacfwd(chart)(u)
        g = normal_form(chart(u))
        return jnp.stack([d * g[0] - b * g[1], a * g[1] - c * g[0]]) / (a * d - b * c)

    y0 = jnp.zeros(2)
    A = jax.jacfwd(field)(y0)
    q = jnp.array([1.0, -1.0j]) / math.sqrt(2) * jnp.exp(1j * phase)
    t = second_lyapunov_terms(field, y0, A, w, q, adjoint_vector(A, w, q))
    return t.lyapunov_1, t.lyapunov_2, t.g21


@pytest.mark.slow  # 8-16 s: one compilation of fifth derivatives through the chart's Jacobian
@pytest.mark.parametrize("w, beta, c2, seed", [(1.3, 0.7, -0.45 + 0.3j, 0), (0.8, -1.1, 0.6 - 0.9j, 1),
                                               (2.0, 0.0, -0.2 + 0.0j, 2)])
def test_planar_l2_matches_the_bautin_normal_form(w, beta, c2, seed):
    # The normal form has l1 = 0 and, in Kuznetsov's normalisation (zeta = sqrt 2 z), l2 = 4 Re c2 / w.
    # A random near-identity change of coordinates fills every term of the formula (h20, h11, h30, h21,
    # h31, h22 all nonzero) and leaves l2 unchanged: it is invariant where l1 = 0.
    rng = np.random.default_rng(seed)
    Q, K = rng.normal(size=(2, 3)) * 0.8, rng.normal(size=(2, 4)) * 0.5
    for phase in (0.0, 0.9):
        l1, l2, g21 = _disguised_bautin(w, beta, c2, Q, K, phase)
        assert abs(float(l1)) < 1e-14
        assert float(l2) == pytest.approx(4 * c2.real / w, rel=1e-12, abs=1e-14)
        assert float(g21.imag) == pytest.approx(4 * beta, rel=1e-12, abs=1e-14)  # G21 = 2 c1, c1 = 2 i beta


def test_criticality_labels():
    assert criticality_label(-1e-3, 1e-3) == "supercritical"
    assert criticality_label(2e-3, 3e-3) == "subcritical"
    assert criticality_label(1e-12, 1e-3) == "degenerate"
    assert criticality_label(float("nan"), 1.0) is None


# ----- Kuznetsov's formula in NumPy on the independent model ---------------------------------------
def _np_l1(p, V, h=2e-3):
    """l1 at the Hopf point near V: NumPy eig, a bisection, finite-difference B and C."""
    f = lambda y: np.asarray(rhs(0.0, y, p, V), float)  # noqa: E731
    n = 9

    def jac(v):
        J = np.empty((n, n))
        for j in range(n):
            e = np.zeros(n)
            e[j] = 1e-6
            J[:, j] = (rhs(0.0, e, p, v) - rhs(0.0, -e, p, v)) / 2e-6
        return J

    lo, hi = V - 0.1, V + 0.1
    s = np.sign(np.max(np.linalg.eigvals(jac(lo)).real))
    for _ in range(50):
        mid = 0.5 * (lo + hi)
        if np.sign(np.max(np.linalg.eigvals(jac(mid)).real)) == s:
            lo = mid
        else:
            hi = mid
    V = 0.5 * (lo + hi)
    f = lambda y: np.asarray(rhs(0.0, y, p, V), float)  # noqa: E731
    A = jac(V)
    w, R = np.linalg.eig(A)
    k = np.argmax(w.real)
    k = k if w[k].imag > 0 else np.argmin(np.abs(w - np.conj(w[k])))
    omega, q = w[k].imag, R[:, k] / np.linalg.norm(R[:, k])
    wl, L = np.linalg.eig(A.T)
    pv = L[:, np.argmin(np.abs(wl + 1j * omega))]
    pv = pv / np.conj(np.vdot(pv, q))

    def b_real(u, v):
        return sum(s1 * s2 * f(h * (s1 * u + s2 * v)) for s1, s2 in itertools.product((1, -1), repeat=2)) / (4 * h * h)

    def c_real(u, v, x):
        return sum(s1 * s2 * s3 * f(h * (s1 * u + s2 * v + s3 * x))
                   for s1, s2, s3 in itertools.product((1, -1), repeat=3)) / (8 * h**3)

    def complex_form(form, *vs):
        return sum((1j ** sum(ks)) * form(*[v.imag if k else v.real for v, k in zip(vs, ks)])
                   for ks in itertools.product((0, 1), repeat=len(vs)))

    qb = np.conj(q)
    h11 = np.linalg.solve(A, complex_form(b_real, q, qb))
    h20 = np.linalg.solve(2j * omega * np.eye(n) - A, complex_form(b_real, q, q))
    total = (np.vdot(pv, complex_form(c_real, q, q, qb)) - 2 * np.vdot(pv, complex_form(b_real, q, h11))
             + np.vdot(pv, complex_form(b_real, qb, h20)))
    return V, omega, total.real / (2 * omega)


# Measured: 1.5e-8 and 1.7e-8 for the standard case; 1.7e-5 with friction, whose tanh(dpsi / 1 rad/s)
# makes the finite differences' O(h^2) error (h = 2e-3 along q) larger.
@pytest.mark.parametrize("extra, v_guess, rel", [({}, 10.25, 1e-6), ({}, 58.3, 1e-6),
                                                 ({"M_friction": 0.5, "friction_smoothing": 1.0}, 10.7, 1e-4)])
def test_nlg5_l1_matches_a_numpy_finite_difference_evaluation(extra, v_guess, rel):
    ref = dict(STANDARD, **extra)
    V_ref, omega_ref, l1_ref = _np_l1(ref, v_guess)
    params = sj.NLG5Params.defaults().replace(K_psi=20000.0, C_psi=15.0, M_s=750.0, **extra).with_load_rule()
    point = hopf_point(params, v_guess)
    assert point.status == "ok"
    assert point.speed_mps == pytest.approx(V_ref, rel=1e-7)
    assert 2 * math.pi * point.frequency_hz == pytest.approx(omega_ref, rel=1e-7)
    assert point.lyapunov_1 == pytest.approx(l1_ref, rel=rel)


@pytest.mark.slow  # 30 s: three models' critical speeds and Hopf kernels compiled
def test_every_model_has_a_classified_hopf_point():
    nlg5 = sj.NLG5Params.defaults().replace(K_psi=20000.0, C_psi=15.0, M_s=750.0).with_load_rule()
    for model, params in ((sj.NLG5(), nlg5), (sj.Somieski(), None), (sj.Thota7(), None)):
        report = sj.critical_speeds(params, 0.5, 90.0, model=model).report()
        hopf = [c for c in report.crossings if c["frequency_hz"] > 0]
        assert hopf, model.name
        for c in hopf:
            point = hopf_point(params, c["speed_mps"], model=model)
            assert point.status == "ok" and point.residual < 1e-10
            assert point.speed_mps == pytest.approx(c["speed_mps"], abs=1e-7)
            assert point.criticality in ("supercritical", "subcritical")
            # The transversality has the sign of the crossing's direction.
            assert np.sign(point.transversality) == (1 if c["direction"] == "unstable" else -1)


def test_hopf_point_refuses_bad_input_and_reports_no_pair():
    with pytest.raises(sj.ArgumentError, match="V"):
        hopf_point(None, -1.0)
    with pytest.raises(sj.ArgumentError, match="params"):
        hopf_point(sj.NLG5Params.defaults().replace(C_psi=np.array([1.0, 2.0])), 10.0)
    # Far from any Hopf point Newton wanders off: reported, never a silent NaN.
    point = hopf_point(sj.NLG5Params.defaults(), 1.0)
    assert point.status in ("ok", "did not converge", "no complex pair")
    if point.status != "ok":
        assert point.criticality is None and math.isnan(point.lyapunov_1)


# ----- gradients through the moving Hopf point -----------------------------------------------------
def _fd_gradient(params, V, key, model, rel=1e-5):
    x = float(getattr(params, key))
    h = rel * abs(x)
    up = hopf_point(params.replace(**{key: x + h}), V, model=model).lyapunov_1
    down = hopf_point(params.replace(**{key: x - h}), V, model=model).lyapunov_1
    return (up - down) / (2 * h)


def test_somieski_l1_gradient_matches_finite_differences():
    model = sj.Somieski()
    params = model.Params.defaults()
    V = hopf_point(params, 49.8, model=model).speed_mps
    grads = lyapunov_gradients(params, V, model=model)
    for key in ("c", "k", "kappa", "e", "sigma", "F_z"):
        assert grads[key] == pytest.approx(_fd_gradient(params, V, key, model), rel=1e-7), key  # measured: < 5e-10


@pytest.mark.slow
def test_nlg5_l1_gradient_matches_finite_differences(standard_params):
    grads = lyapunov_gradients(standard_params, 10.25)
    for key in ("K_psi", "C_psi", "sigma", "a", "tau"):
        assert grads[key] == pytest.approx(_fd_gradient(standard_params, 10.25, key, sj.NLG5()), rel=1e-5), key


# ----- the normal form against the cycles ----------------------------------------------------------
@pytest.mark.slow  # 14 s: shooting at three speeds
def test_cycle_amplitude_near_the_hopf_point_matches_the_normal_form(standard_params):
    point = hopf_point(standard_params, 10.25)
    assert point.criticality == "supercritical" and point.transversality > 0
    errors = []
    for dV in (0.02, 0.08):
        V = point.speed_mps + dV
        cycle = sj.find_cycle(standard_params, V)
        assert cycle.converged and cycle.stable
        errors.append(cycle.amplitude_rad / float(point.predicted_amplitude_rad(V)) - 1)
    # The normal form's error is first order in V - V_c (measured: 0.077 per m/s).
    assert abs(errors[0]) < 3e-3 and abs(errors[1]) < 1e-2
    assert abs(errors[1]) / abs(errors[0]) == pytest.approx(4.0, rel=0.25)
    assert np.isnan(point.predicted_amplitude_rad(point.speed_mps - 0.1))


@pytest.mark.slow
def test_continued_branch_approaches_the_normal_form(standard_params):
    point = hopf_point(standard_params, 10.25)
    branch = sj.continue_cycles(standard_params, 10.6, v_min=point.speed_mps + 1e-3, v_max=11.0, ds=0.01)
    near = branch.values < point.speed_mps + 0.1
    assert np.count_nonzero(near) >= 2
    ratio = branch.amplitude_rad[near] / point.predicted_amplitude_rad(branch.values[near])
    assert np.all(np.abs(ratio - 1) < 1e-2)


# ----- the crossings of critical_speeds and stability --json ----------------------------------------
def test_crossings_carry_l1_and_criticality(standard_params, capsys):
    report = sj.critical_speeds(standard_params, 0.5, 90.0).report()
    assert len(report.crossings) == 2
    for c in report.crossings:
        point = hopf_point(standard_params, c["speed_mps"])
        assert c["lyapunov_1"] == pytest.approx(point.lyapunov_1, rel=1e-6)
        assert c["criticality"] == point.criticality == "supercritical"
    from shimmy_jax.cli import main
    args = ["stability", "--set", "K_psi=20000", "--set", "C_psi=15", "--set", "M_s=750", "--load-rule", "--json"]
    assert main(args) == 0
    out = json.loads(capsys.readouterr().out)
    assert [c["criticality"] for c in out["crossings"]] == ["supercritical", "supercritical"]
    assert out["crossings"][0]["lyapunov_1"] == pytest.approx(report.crossings[0]["lyapunov_1"], rel=1e-9)
    assert set(out["crossings"][0]) == {"speed_mps", "mode", "direction", "frequency_hz", "lyapunov_1",
                                        "criticality"}


def test_report_without_lyapunov_has_the_same_crossings_and_no_l1(standard_params):
    batch = sj.critical_speeds(standard_params, 0.5, 90.0)
    plain, full = batch.report(lyapunov=False), batch.report()
    assert [c["lyapunov_1"] for c in plain.crossings] == [None, None]
    assert [c["criticality"] for c in plain.crossings] == [None, None]
    drop = ("lyapunov_1", "criticality")
    assert [{k: v for k, v in c.items() if k not in drop} for c in plain.crossings] == \
        [{k: v for k, v in c.items() if k not in drop} for c in full.crossings]
    assert plain.unstable_intervals_mps == full.unstable_intervals_mps
