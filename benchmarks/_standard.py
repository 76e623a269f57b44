"""The standard case every benchmark measures, shared by the benchmark scripts (which never import each other).

The standard shimmying case: Table 1 and the spec's defaults except K_psi = 20000 N m/rad,
C_psi = 15 N m s/rad, M_s = 750 kg and F_z = M_s g. The standard sweep: 1000 speeds evenly from 1
to 80 m/s, t_final 3 s (amplitude over the last 1 s, sampled every 0.5 ms), rtol 1e-6, atol 1e-9,
psi0 = 0.001 rad, flat runway.
"""

from __future__ import annotations

N_SPEEDS, V_MIN, V_MAX = 1000, 1.0, 80.0
T_FINAL, WINDOW, DT_SAMPLE = 3.0, 1.0, 5e-4
RTOL, ATOL, PSI0 = 1e-6, 1e-9, 1e-3


def standard_params():
    """The standard shimmying case (an `NLG5Params`)."""
    import shimmy_jax as sj

    return sj.NLG5Params.defaults().replace(K_psi=20000.0, C_psi=15.0, M_s=750.0).with_load_rule()
