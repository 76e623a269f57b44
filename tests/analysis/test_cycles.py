"""Limit cycles by shooting and continuation, against time simulation and linear theory."""

import jax
import numpy as np
import pytest
from reference_nlg5 import TABLE1, rhs

import shimmy_jax as sj
from shimmy_jax import continue_cycles, cycle_amplitude, find_cycle

STANDARD = dict(TABLE1, K_psi=20000.0, C_psi=15.0, M_s=750.0, F_z=750.0 * 9.81)


def _fd_jacobian(V, h=1e-7):
    J = np.empty((9, 9))
    for j in range(9):
        e = np.zeros(9)
        e[j] = h
        J[:, j] = (rhs(0, e, STANDARD, V) - rhs(0, -e, STANDARD, V)) / (2 * h)
    return J


def _torsion_eig(V):
    ev = np.linalg.eigvals(_fd_jacobian(V))
    ev = ev[(ev.imag > 100) & (ev.imag < 1000)]  # the torsional pair (about 45 Hz here)
    return ev[np.argmax(ev.real)]


def _hopf(lo, hi):
    """Independent bisection on the torsional eigenvalue's real part."""
    f_lo = _torsion_eig(lo).real
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if np.sign(_torsion_eig(mid).real) == np.sign(f_lo):
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


@pytest.fixture(scope="module")
def branch(standard_params_module):
    return continue_cycles(standard_params_module, 30.0)


@pytest.fixture(scope="module")
def standard_params_module():
    return sj.NLG5Params.from_dict(STANDARD)


@pytest.mark.slow  # kept out of the default run (under 10 minutes)
def test_cycle_matches_long_simulation(standard_params_module):
    p = standard_params_module
    cyc = find_cycle(p, 30.0)
    assert cyc.converged and cyc.stable
    run = sj.simulate(p, 30.0, t_final=8.0, dt_save=2e-5, rtol=1e-11, atol=1e-14, ts=None)
    last = run.ts >= run.ts[-1] - 3 * cyc.period_s
    sim_amp = np.max(np.abs(run["psi"][last]))
    assert cyc.amplitude_rad == pytest.approx(sim_amp, rel=1e-5)
    # The trivial Floquet multiplier is 1; the frequency is the torsional one (~23 Hz).
    assert np.min(np.abs(cyc.multipliers - 1.0)) < 1e-6
    assert 15 < cyc.frequency_hz < 30


@pytest.mark.slow  # kept out of the default run (under 10 minutes)
def test_branch_joins_the_two_hopf_points(branch):
    v_lo, v_hi = _hopf(5.0, 20.0), _hopf(40.0, 70.0)
    assert branch.end_reasons[0].endswith("(Hopf point)") and branch.end_reasons[1].endswith("(Hopf point)")
    assert branch.values[0] == pytest.approx(v_lo, abs=0.05)
    assert branch.values[-1] == pytest.approx(v_hi, abs=0.15)
    assert branch.stable.all() and branch.folds == [] and branch.period_doublings == []
    # Near each Hopf point the amplitude grows like sqrt(|V - V_H|): A^2 is linear in V and
    # extrapolates to zero at the Hopf speed from the eigenvalues.
    for end, v_h in ((slice(0, 4), v_lo), (slice(-4, None), v_hi)):
        v = branch.values[end]
        a2 = branch.amplitude_rad[end] ** 2
        slope, icpt = np.polyfit(v, a2, 1)
        assert -icpt / slope == pytest.approx(v_h, abs=0.02 * max(1.0, abs(v[-1] - v[0]) * 10))
        assert np.max(np.abs(np.polyval([slope, icpt], v) - a2)) < 0.05 * np.max(a2)
    # The period next to a Hopf point is 2 pi over the eigenvalue's imaginary part.
    for idx in (0, -1):
        w = _torsion_eig(branch.values[idx]).imag
        assert branch.period_s[idx] == pytest.approx(2 * np.pi / w, rel=2e-3)


def test_nonconvergence_is_reported(standard_params_module):
    p = standard_params_module
    # A stable speed: the time simulation shows no cycle, and says so.
    with pytest.raises(sj.ArgumentError, match="no sustained oscillation"):
        find_cycle(p, 5.0)
    # A wrong guess with too few iterations is not passed off as a cycle.
    y0 = np.zeros(9)
    y0[0] = 0.5
    cyc = find_cycle(p, 30.0, guess=(y0, 0.01), max_iter=2)
    assert not cyc.converged


@pytest.mark.slow
def test_cycle_amplitude_gradient_matches_finite_differences(standard_params_module):
    p = standard_params_module
    cyc = find_cycle(p, 30.0)
    g = jax.grad(lambda q: cycle_amplitude(q, 30.0, cyc))(p)
    for key in ("K_psi", "C_psi", "c1", "c3", "sigma", "F_z", "M_s"):
        x = float(getattr(p, key))
        h = 1e-5 * abs(x)
        up = find_cycle(p.replace(**{key: x + h}), 30.0, guess=(cyc.y0, cyc.period_s)).amplitude_rad
        dn = find_cycle(p.replace(**{key: x - h}), 30.0, guess=(cyc.y0, cyc.period_s)).amplitude_rad
        fd = (up - dn) / (2 * h)
        assert float(getattr(g, key)) == pytest.approx(fd, rel=1e-5, abs=1e-9 * abs(fd) + 1e-14), key
