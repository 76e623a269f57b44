"""Synthetic measured records for the identification tests, made outside the code under test: the
independent NumPy gear (reference_nlg5.rhs) integrated by scipy's DOP853, plus Gaussian noise."""

import numpy as np
from reference_nlg5 import TABLE1, rhs
from scipy.integrate import solve_ivp

TRUTH = dict(TABLE1, K_psi=20000.0, C_psi=15.0, M_s=750.0, F_z=750.0 * 9.81)
"""The standard shimmying case (Table 1, K_psi = 20 kN m/rad, C_psi = 15 N m s/rad, F_z = M_s g)."""


def synthetic_psi(V: float, psi0: float, t_final: float, rate_hz: float, noise: float, seed: int, p=None):
    """(times, noisy psi, exact psi) of a run from rest with psi(0) = psi0 at constant speed V."""
    p = TRUTH if p is None else p
    y0 = np.zeros(9)
    y0[0] = psi0
    t = np.arange(0.0, t_final + 1e-12, 1.0 / rate_hz)
    sol = solve_ivp(lambda tt, y: rhs(tt, y, p, V), (0.0, t[-1]), y0, method="DOP853", t_eval=t,
                    rtol=1e-10, atol=1e-12)
    assert sol.success
    exact = sol.y[0]
    return t, exact + np.random.default_rng(seed).normal(0.0, noise, t.size), exact


def write_csv(path, t, V, columns: dict) -> None:
    """A record file: header t,V,NAME..., one row per time."""
    names = list(columns)
    with open(path, "w", encoding="utf-8") as fh:
        fh.write(",".join(["t", "V"] + names) + "\n")
        for i, ti in enumerate(t):
            fh.write(",".join([repr(float(ti)), repr(float(V))] + [repr(float(columns[n][i])) for n in names]) + "\n")
