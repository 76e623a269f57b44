"""An independent NumPy implementation of the five-DOF gear, written from docs/model.md.

It shares no code with shimmy_jax: the tests integrate it with scipy's solve_ivp
and compare. Parameters are a plain dict with the spec's keys. The real-gear terms
(freeplay, Coulomb friction, quadratic damper) follow ../shared/docs/nonlinear-spec.md;
keys missing from the dict take the spec's defaults (no freeplay, no friction).
"""

import math

import numpy as np

TABLE1 = dict(
    M_s=750.0, M_u=38.0, e=0.1, tau=0.08, A=0.068, l_g=0.48, K_psi=1e5, C_psi=45.0,
    K_s=31600.0, C_s=2300.0, K_delta=3.24e6, C_delta=1.0, I_z=1.0, I_x=1.0, I_y=1.0,
    R=0.36, a=0.1, sigma=0.3, K_t=260000.0, C_t=4066.0, c1=-30300.0, c2=-7.96,
    c3=3.25e6, F_z0=4700.0, F_z=10000.0, I_p=1.0, n=0.1,
    psi_freeplay=0.0, freeplay_smoothing=0.0, M_friction=0.0, friction_smoothing=0.01, C_psi2=0.0,
)

def spring_angle(psi, p):
    """The spec's smoothed dead zone d(psi): psi itself without freeplay."""
    b = p.get("psi_freeplay", 0.0)
    if b == 0.0:
        return psi
    eps = p.get("freeplay_smoothing", 0.0) or b / 20.0
    return psi - 0.5 * (math.sqrt((psi + b) ** 2 + eps**2) - math.sqrt((psi - b) ** 2 + eps**2))


def torsion_extra(w, p):
    """C_psi2 w |w| + M_friction tanh(w / w_f) of the spec's eq. (5)."""
    wf = p.get("friction_smoothing", 0.01)
    return p.get("C_psi2", 0.0) * w * abs(w) + p.get("M_friction", 0.0) * math.tanh(w / wf)


def rhs(t, y, p, V, variant="reference", q_fn=None, x=None):
    """dy/dt of eqs. (5)-(9); q_fn(x) -> (q, dq/dx) or None for a flat runway.

    x: the distance run at t, m, where the runway is read (default V t, the constant-speed run);
    a run at changing speed passes V = V(t) and x = x(t) (see `rhs_speed`).
    """
    psi, w, d, dd, xt, vt, xs, vs, lam = y
    if q_fn is None:
        q, dqdx = 0.0, 0.0
    else:
        q, dqdx = q_fn(V * t if x is None else x)
    dq = V * dqdx
    gyro = p["I_p"] / p["l_g"] * V / p["R"]
    tau = p["tau"]
    eff = p["e"] * math.cos(tau) + (p["R"] + p["e"] * math.sin(tau)) * math.tan(tau)
    th = psi * math.cos(tau)
    Fv = -p["K_t"] * (xt - q + p["A"] * tau * psi)
    alpha = lam / p["sigma"]
    if variant == "reference":
        coef = p["c1"] + p["c2"] * (p["F_z"] + Fv - p["F_z0"])
        sign = -1.0  # the F_R terms appear with a minus sign on the left of (5), (6)
    else:
        coef = p["c1"] + p["c2"] * (p["F_z0"] - p["F_z"])
        sign = +1.0
    FR = coef * alpha + p["c3"] * alpha**3
    # Left-hand sides of (5)-(8) without the inertia term, solved for the acceleration.
    lhs5 = (p["C_psi"] * w + torsion_extra(w, p) + p["K_psi"] * spring_angle(psi, p) + gyro * vt
            + sign * FR * (p["R"] * tau + p["n"]) - Fv * p["A"] * tau)
    lhs6 = (p["C_delta"] * dd + p["K_delta"] * d + gyro * vt - p["F_z"] * eff * math.sin(th)
            + sign * p["l_g"] * FR * math.cos(th) * math.cos(tau))
    lhs7 = (-p["C_s"] * (vs - vt) + p["C_t"] * (vt - dq) - p["K_s"] * (xs - xt) + p["K_t"] * (xt - q)
            - gyro * w + p["K_t"] * p["A"] * tau * psi)
    lhs8 = p["C_s"] * (vs - vt) + p["K_s"] * (xs - xt)
    dlam = -(V / p["sigma"]) * lam + V * psi - p["a"] * w
    return np.array([w, -lhs5 / p["I_z"], dd, -lhs6 / p["I_x"], vt, -lhs7 / p["M_u"],
                     vs, -lhs8 / p["M_s"], dlam])


def rhs_speed(t, y, p, V_fn, x_fn, variant="reference", q_fn=None):
    """dy/dt at changing speed (nonlinear-spec "Changing speed"): every V is V(t) = V_fn(t), the runway
    is read at the distance run x(t) = x_fn(t), and dq/dt = V(t) q'(x(t))."""
    return rhs(t, y, p, V_fn(t), variant, q_fn, x_fn(t))


def energy(y, p):
    """T + U of eqs. (2)-(3), with the tire potential K_t (x_t + A tau psi)^2 / 2 (spec item 5)."""
    psi, w, d, dd, xt, vt, xs, vs, lam = y
    T = 0.5 * (p["I_z"] * w**2 + p["I_x"] * dd**2 + p["M_u"] * vt**2 + p["M_s"] * vs**2)
    U = 0.5 * (p["K_psi"] * psi**2 + p["K_delta"] * d**2 + p["K_t"] * (xt + p["A"] * p["tau"] * psi) ** 2
               + p["K_s"] * (xs - xt) ** 2)
    return T + U
