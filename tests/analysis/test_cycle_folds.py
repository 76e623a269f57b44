"""Fold-of-cycles curves in (speed, M_friction) against independent computations.

References: the fold of the branch of cycles at M_friction = 0.06 N m found without the fold system,
as the minimum over the cycle's phase-section angle a = psi(0) of the speed V(a) at which a cycle
through that angle exists (SciPy `root` on the shooting map in (other states, T, V), SciPy
`minimize_scalar` over a); the Bautin point of the Hopf curve (`bifurcation_diagram`, docs/criticality.md:
M_friction = 0.028480 N m at 10.2745 m/s), where the fold curve is born with zero amplitude.
"""

import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import STANDARD_SHIMMY
from scipy.optimize import minimize_scalar, root

import shimmy_jax as sj
from shimmy_jax.analysis._shooting import CYCLE_ATOL, CYCLE_RTOL, _residual
from shimmy_jax.analysis.criticality._cycle_folds import fold_start, trace_fold_curve

Y = 0.06
BOX = (0.5, 90.0, 0.0, 0.5)
BAUTIN = (10.2745, 0.028480)  # (V m/s, M_friction N m), docs/criticality.md


@pytest.fixture(scope="module")
def fold():
    params = sj.NLG5Params.defaults().replace(**STANDARD_SHIMMY).with_load_rule().replace(friction_smoothing=1.0)
    p = params.replace(M_friction=Y)
    t0 = time.perf_counter()
    branch = sj.continue_cycles(p, 10.6, v_min=5.0, v_max=90.0, ds=0.2, ds_max=0.2, max_points=22)
    (fp,) = branch.fold_points()
    cycle = branch.cycles[fp["index"]]
    us, scale, ok = fold_start(sj.NLG5(), params, "M_friction", cycle, Y, BOX)
    assert ok
    t1 = time.perf_counter()
    curve = trace_fold_curve(sj.NLG5(), params, "M_friction", us, scale, BOX, max_points=80)
    print(f"branch and fold start {t1 - t0:.1f} s, curve {time.perf_counter() - t1:.1f} s")
    n = sj.NLG5().n_states
    z = np.asarray(us[:n + 3] * scale[:n + 3])
    return {"params": p, "cycle": cycle, "z": z, "curve": curve}


def _independent_fold(p, z):
    """min over a of V(a): the cycle through psi(0) = a, by SciPy root on (states 1.., T, V)."""
    model = sj.NLG5()
    n = model.n_states
    tols = (jnp.asarray(CYCLE_RTOL), jnp.asarray(CYCLE_ATOL), 20_000)

    def F(u, a):
        x0 = jnp.concatenate([jnp.asarray([a]), u[:n - 1]])
        return _residual(model, p, u[n], x0, u[n - 1], x0, x0, *tols)

    F_jit = jax.jit(F)
    J_jit = jax.jit(jax.jacfwd(F))
    guess = [np.concatenate([z[1:n], [z[n], z[n + 1]]])]

    def speed(a):
        sol = root(lambda u: np.asarray(F_jit(jnp.asarray(u), a)), guess[0],
                   jac=lambda u: np.asarray(J_jit(jnp.asarray(u), a)), method="hybr", tol=1e-13)
        assert sol.success and np.max(np.abs(sol.fun)) < 1e-9
        guess[0] = sol.x
        return float(sol.x[n])

    a0 = float(z[0])
    lo, hi = sorted((0.8 * a0, 1.2 * a0))
    best = minimize_scalar(speed, bounds=(lo, hi), method="bounded", options={"xatol": 1e-8})
    return best.fun, best.x


@pytest.mark.slow
def test_fold_point_matches_the_minimum_speed_of_the_branch(fold):
    n = sj.NLG5().n_states
    z = fold["z"]
    assert z[n + 2] == pytest.approx(Y, abs=1e-12)  # refined at the line's y
    V_ref, a_ref = _independent_fold(fold["params"], z)
    print(f"fold system V = {z[n + 1]:.10f} m/s, psi(0) = {z[0]:.8f}; independent V = {V_ref:.10f}, a = {a_ref:.8f}")
    assert z[n + 1] == pytest.approx(V_ref, rel=1e-8)
    assert z[0] == pytest.approx(a_ref, rel=2e-3)  # a flat minimum: a to the root of V's tolerance
    # The branch's own fold (a grid point of continue_cycles) is no better than its step.
    assert abs(fold["cycle"].speed_mps - V_ref) < 1e-3


@pytest.mark.slow
def test_fold_curve_is_born_at_the_bautin_point(fold):
    curve = fold["curve"]
    print({k: [round(x, 6) for x in v] if k != "end_reasons" else v for k, v in curve.items()})
    assert "Bautin" in curve["end_reasons"][0]
    amp = np.asarray(curve["amplitude_rad"])
    y = np.asarray(curve["y"])
    V = np.asarray(curve["speed_mps"])
    assert np.all(np.diff(y) > 0) and np.all(np.diff(amp) > 0)  # the fold shrinks as friction falls
    # Near a Bautin point y - y_B is proportional to the amplitude squared: extrapolate to zero amplitude.
    k = np.polyfit(amp[:4] ** 2, y[:4], 1)
    kv = np.polyfit(amp[:4] ** 2, V[:4], 1)
    print(f"end y = {y[0]:.6f}, V = {V[0]:.6f}; extrapolated y = {k[1]:.6f}, V = {kv[1]:.6f}")
    assert k[1] == pytest.approx(BAUTIN[1], abs=2e-4)
    assert kv[1] == pytest.approx(BAUTIN[0], abs=2e-3)


def test_fold_cycle_curves_in_the_json():
    curve = {"speed_mps": [10.29, 10.30], "y": [0.05, 0.06], "amplitude_rad": [0.0074, 0.0087],
             "end_reasons": ["amplitude fell below amp_stop (a Bautin point)", "reached the point limit"]}
    d = sj.BifurcationDiagram(model="nlg5", parameter="M_friction", hopf_curves=[], points=[],
                              fold_cycle_curves=[curve])
    (c,) = d.to_json_dict()["fold_cycle_curves"]
    assert c == {k: curve[k] for k in ("speed_mps", "y", "amplitude_rad")}


def test_bistable_region_is_drawn_between_fold_and_hopf_curves(tmp_path):
    from shimmy_jax.plot._criticality import _bistable_polygon, plot_bifurcation_plane

    ys = np.linspace(0.0, 0.2, 11)
    hopf = {"speed_mps": list(10.0 + ys), "y": list(ys), "frequency_hz": [21.0] * 11,
            "lyapunov_1": [-1.0] * 3 + [1.0] * 8}
    fold = {"speed_mps": list(10.0 + ys[2:] - 0.05 * (ys[2:] - 0.04)), "y": list(ys[2:]),
            "amplitude_rad": list(np.sqrt(ys[2:] - 0.04 + 1e-4)), "end_reasons": ["", ""]}
    band = _bistable_polygon(fold, [hopf])
    assert band.shape == (9 + 9, 2)  # the fold curve, then the Hopf curve back from y = 0.2 to y = 0.04
    assert band[9, 1] == pytest.approx(0.2) and band[-1, 1] == pytest.approx(0.04)
    d = sj.BifurcationDiagram(model="nlg5", parameter="M_friction", hopf_curves=[hopf], points=[],
                              fold_cycle_curves=[fold])
    plot_bifurcation_plane(d).savefig(tmp_path / "plane.png")
    assert (tmp_path / "plane.png").stat().st_size > 1000


@pytest.mark.slow
def test_fold_curve_leaves_the_bautin_point_as_the_second_lyapunov_coefficient_says(fold):
    # Near the Bautin point r' = r (mu + omega l1 r^2 + omega l2 r^4): the fold of cycles has
    # |z|^2 = -l1 / (2 l2), with l1 = l1' (y - y_B) along the Hopf curve and the angle's amplitude
    # 2 |q_angle| |z|, so y - y_B = -2 l2 amp^2 / (angle_factor^2 l1') to first order in amp^2.
    curve = fold["curve"]
    amp, y = np.asarray(curve["amplitude_rad"]), np.asarray(curve["y"])
    base = fold["params"].replace(M_friction=BAUTIN[1])
    point = sj.hopf_point(base, BAUTIN[0], model=sj.NLG5())
    l2 = float(sj.second_lyapunov(base, point.speed_mps, model=sj.NLG5()))
    dl1 = sj.lyapunov_gradients(base, point.speed_mps, model=sj.NLG5())["M_friction"]
    predicted = -2 * l2 / (point.angle_factor**2 * dl1)
    slopes = [np.polyfit(amp[:m] ** 2, y[:m], 1)[0] for m in (3, 4, 6)]
    print(f"l2 = {l2:.6e}, dl1/dM = {dl1:.6e}, predicted dy/d(amp^2) = {predicted:.6g}, fitted {slopes}, "
          f"amplitudes {amp[:6]}")
    assert l2 < 0  # the fold curve leaves on the subcritical side (l1 > 0 there)
    assert slopes[0] == pytest.approx(predicted, rel=0.02)
