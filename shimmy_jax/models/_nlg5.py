"""The paper's five-DOF nose landing gear (model `nlg5`).

Torsion psi, lateral bending delta, tire and strut axial motion x_t and x_s,
and the stretched-string tire deflection lam, with gyroscopic coupling and a
cubic tire law. The equations are the reference form of
`docs/model-spec.md` (eqs. (5)-(9)); `variant="printed"` keeps the paper's
printed tire-force sign and load dependence (spec items 3 and 4).

Reference form, with g = (I_p / l_g)(V / R), theta = psi cos(tau),
e_eff = e cos(tau) + (R + e sin(tau)) tan(tau), alpha = lam / sigma:

    F_v = -K_t (x_t - q + A tau psi)           dynamic vertical tire force
    C   = c1 + c2 (F_z + F_v - F_z0)           cornering coefficient (printed: c1 + c2 (F_z0 - F_z))
    F_R = C alpha + c3 alpha^3                 lateral tire force

    I_z psi''   = -C_psi psi' - K_psi psi - g x_t' + F_R (R tau + n) + F_v A tau
    I_x delta'' = -C_delta delta' - K_delta delta - g x_t' + F_z e_eff sin(theta)
                  + l_g F_R cos(theta) cos(tau)
    M_u x_t''   = C_s (x_s' - x_t') - C_t (x_t' - q') + K_s (x_s - x_t) - K_t (x_t - q)
                  + g psi' - K_t A tau psi
    M_s x_s''   = -C_s (x_s' - x_t') - K_s (x_s - x_t)
    lam'        = -(V / sigma) lam + V psi - a psi'

(The printed variant flips the sign of both F_R terms.)

Real-gear nonlinearities (`docs/freeplay.md`; all zero by default, leaving the equations above
exactly as they are): the torsion equation becomes

    I_z psi'' = -C_psi psi' - C_psi2 psi' |psi'| - M_friction tanh(psi' / w_f) - K_psi d(psi)
                - g x_t' + F_R (R tau + n) + F_v A tau

with the smoothed dead zone of half-width b = psi_freeplay and edge width eps
(freeplay_smoothing, or b/20 where that is 0)

    d(psi) = psi - (1/2) [sqrt((psi + b)^2 + eps^2) - sqrt((psi - b)^2 + eps^2)]

which is psi exactly when b = 0 (`dead_zone`).
"""

from __future__ import annotations

import dataclasses
import math
from typing import ClassVar

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ._base import GearModel
from ._params import G_STANDARD, Parameters, ParamInfo

__all__ = ["NLG5", "NLG5Params", "VARIANTS", "NONLINEAR_KEYS", "dead_zone", "freeplay_slope"]

VARIANTS = ("reference", "printed")

_ANGLE = f"open:{-math.pi / 2}:{math.pi / 2}"

NONLINEAR_KEYS = ("psi_freeplay", "freeplay_smoothing", "M_friction", "friction_smoothing", "C_psi2")
"""The real-gear nonlinearity keys (torsional freeplay, Coulomb friction, quadratic damper)."""


class NLG5Params(Parameters):
    """Parameters of the five-DOF nose gear: Table 1 of the paper plus the spec's assumptions.

    All values SI. `I_y` is tabulated by the paper but used by no equation.
    """

    MODEL: ClassVar[str] = "nlg5"
    INFO: ClassVar[dict[str, ParamInfo]] = {
        "M_s": ParamInfo(750.0, "kg", "positive", "sprung mass", 1.0, 100000.0),
        "M_u": ParamInfo(38.0, "kg", "positive", "unsprung mass (wheel and tire)", 0.1, 10000.0),
        "e": ParamInfo(0.1, "m", "positive", "caster length", 0.0001, 2.0),
        "tau": ParamInfo(0.08, "rad", _ANGLE, "caster angle"),
        "A": ParamInfo(0.068, "m", "positive", "distance from wheel centre to strut", 0.0001, 2.0),
        "l_g": ParamInfo(0.48, "m", "positive", "distance from wheel centre to hinge (the paper's B)", 0.001, 10.0),
        "K_psi": ParamInfo(100000.0, "N m/rad", "positive", "strut torsional stiffness", 1.0, 1e+09),
        "C_psi": ParamInfo(45.0, "N m s/rad", "nonnegative", "strut torsional damping", 0.0, 1e+07),
        "K_s": ParamInfo(31600.0, "N/m", "positive", "strut vertical stiffness", 10.0, 1e+09),
        "C_s": ParamInfo(2300.0, "N s/m", "nonnegative", "strut vertical damping", 0.0, 1e+08),
        "K_delta": ParamInfo(3240000.0, "N m/rad", "positive", "strut lateral bending stiffness", 10.0, 1e+12),
        "C_delta": ParamInfo(1.0, "N m s/rad", "nonnegative", "strut lateral bending damping", 0.0, 1e+07),
        "I_z": ParamInfo(1.0, "kg m^2", "positive", "moment of inertia about the strut (z) axis", 0.0001, 100000.0),
        "I_x": ParamInfo(1.0, "kg m^2", "positive", "moment of inertia about the x axis (bending)", 0.0001, 100000.0),
        "I_y": ParamInfo(1.0, "kg m^2", "positive", "moment of inertia about the y axis (unused)", 0.0001, 100000.0),
        "R": ParamInfo(0.36, "m", "positive", "wheel radius", 0.01, 10.0),
        "a": ParamInfo(0.1, "m", "positive", "half contact-patch length", 0.0001, 1.0),
        "sigma": ParamInfo(0.3, "m", "positive", "tire relaxation length", 0.001, 10.0),
        "K_t": ParamInfo(260000.0, "N/m", "positive", "tire vertical stiffness", 100.0, 1e+10),
        "C_t": ParamInfo(4066.0, "N s/m", "nonnegative", "tire vertical damping", 0.0, 1e+08),
        "c1": ParamInfo(-30300.0, "N/rad", "real", "tire cornering coefficient", -1e+08, 1e+08),
        "c2": ParamInfo(-7.96, "1/rad", "real", "load dependence of the cornering coefficient", -10000.0, 10000.0),
        "c3": ParamInfo(3250000.0, "N/rad^3", "real", "cubic tire coefficient", -1e+12, 1e+12),
        "F_z0": ParamInfo(4700.0, "N", "positive", "nominal tire load", 1.0, 1e+07),
        "F_z": ParamInfo(10000.0, "N", "nonnegative", "static vertical load (Table 1: 8000-12000)", 0.0, 1e+07),
        "I_p": ParamInfo(1.0, "kg m^2", "positive", "polar moment of inertia of the wheel (assumed)", 0.0001, 10000.0),
        "n": ParamInfo(0.1, "m", "positive", "second part of the tire-force lever arm in (5) (assumed = e)",
            0.0001, 2.0),
        # Real-gear nonlinearities (docs/freeplay.md): zero by default, so the equations are unchanged.
        "psi_freeplay": ParamInfo(0.0, "rad", "nonnegative", "half-width b of the torsional freeplay gap (gap 2b)",
            0.0, 0.2),
        "freeplay_smoothing": ParamInfo(0.0, "rad", "nonnegative",
            "width eps of the smoothed gap edge (0: psi_freeplay/20)", 0.0, 0.2),
        "M_friction": ParamInfo(0.0, "N m", "nonnegative", "Coulomb friction torque about the strut axis",
            0.0, 1e+06),
        "friction_smoothing": ParamInfo(0.01, "rad/s", "positive",
            "rate w_f at which friction reaches tanh(1) = 76 % of M_friction", 1e-06, 100.0),
        "C_psi2": ParamInfo(0.0, "N m s^2/rad^2", "nonnegative", "quadratic (orifice) torsional damping",
            0.0, 1e+07),
    }

    M_s: Array
    M_u: Array
    e: Array
    tau: Array
    A: Array
    l_g: Array
    K_psi: Array
    C_psi: Array
    K_s: Array
    C_s: Array
    K_delta: Array
    C_delta: Array
    I_z: Array
    I_x: Array
    I_y: Array
    R: Array
    a: Array
    sigma: Array
    K_t: Array
    C_t: Array
    c1: Array
    c2: Array
    c3: Array
    F_z0: Array
    F_z: Array
    I_p: Array
    n: Array
    psi_freeplay: Array
    freeplay_smoothing: Array
    M_friction: Array
    friction_smoothing: Array
    C_psi2: Array

    def with_load_rule(self, g: float = G_STANDARD):
        """The paper's load rule: returns a copy with F_z = M_s g (g in m/s^2)."""
        return type(self)(**{**{k: getattr(self, k) for k in self.keys()}, "F_z": self.M_s * g})


def e_eff(p: NLG5Params) -> Float[Array, ""]:
    """Effective caster length e cos(tau) + (R + e sin(tau)) tan(tau), m."""
    return p.e * jnp.cos(p.tau) + (p.R + p.e * jnp.sin(p.tau)) * jnp.tan(p.tau)


def _gap_edge(p: NLG5Params):
    """(b, eps, eps_safe): the half gap, the edge width (b/20 where freeplay_smoothing is 0), and eps
    with 0 replaced by 1 so that no square root is taken of 0 (its derivative would be NaN)."""
    b = p.psi_freeplay
    eps = jnp.where(p.freeplay_smoothing > 0, p.freeplay_smoothing, b / 20.0)
    return b, eps, jnp.where(eps > 0, eps, 1.0)


def dead_zone(p: NLG5Params, psi):
    """The smoothed torsional dead zone d(psi), rad (the spring of the strut sees d, not psi).

    d(psi) = psi - (1/2) [sqrt((psi + b)^2 + eps^2) - sqrt((psi - b)^2 + eps^2)], with
    b = psi_freeplay and eps = freeplay_smoothing (b/20 where that is 0). Smooth, odd; tends to
    the exact dead zone (0 for |psi| < b, psi -+ b outside) as eps -> 0.

    With b = 0 the two square roots are the same number, so d(psi) = psi bit for bit and
    d'(psi) = 1 exactly (today's equations). With b = 0 and freeplay_smoothing = 0 the
    derivative with respect to b is returned as 0 (the function is not differentiable in b
    there: eps = b/20 vanishes with it).
    """
    b, eps, eps_safe = _gap_edge(p)
    smooth = psi - 0.5 * (jnp.sqrt((psi + b) ** 2 + eps_safe**2) - jnp.sqrt((psi - b) ** 2 + eps_safe**2))
    return jnp.where(eps > 0, smooth, psi)


def freeplay_slope(p: NLG5Params):
    """d'(0) = 1 - b / sqrt(b^2 + eps^2): the share of K_psi left at the centre of the gap.

    1 without freeplay; 1 - 1/sqrt(1 + 1/400) = 0.00125 with the relative smoothing eps = b/20.
    """
    b, eps, eps_safe = _gap_edge(p)
    return jnp.where(eps > 0, 1.0 - b / jnp.sqrt(b**2 + eps_safe**2), 1.0)


def torsion_losses(p: NLG5Params, dpsi):
    """C_psi2 dpsi |dpsi| + M_friction tanh(dpsi / w_f), N m: the quadratic damper and dry friction.

    Both are exactly 0 with their default keys (C_psi2 = M_friction = 0).
    """
    return p.C_psi2 * dpsi * jnp.abs(dpsi) + p.M_friction * jnp.tanh(dpsi / p.friction_smoothing)


class NLG5(GearModel):
    """The paper's five-DOF nose landing gear.

    Args:
        variant: "reference" (the spec's reading, default) or "printed" (the paper's
            printed tire-force sign and cornering-coefficient load law).
    """

    name: ClassVar[str] = "nlg5"
    state_names: ClassVar[tuple[str, ...]] = (
        "psi", "dpsi", "delta", "ddelta", "x_t", "dx_t", "x_s", "dx_s", "lam",
    )
    state_units: ClassVar[tuple[str, ...]] = (
        "rad", "rad/s", "rad", "rad/s", "m", "m/s", "m", "m/s", "m",
    )
    Params: ClassVar[type[Parameters]] = NLG5Params
    angle: ClassVar[str] = "psi"
    bounds: ClassVar[dict[str, float]] = {"psi": math.pi / 2, "delta": math.pi / 2}
    exact_equilibrium: ClassVar[bool] = True  # straight running solves rhs = 0 exactly (tests/models)
    mode_names: ClassVar[dict[str, str]] = {
        "psi": "torsion", "delta": "bending", "x_t": "tire axial", "x_s": "strut axial", "lam": "tire lag",
    }

    variant: str = eqx.field(static=True, default="reference")
    real_gear: bool = eqx.field(static=True, default=True)
    """Whether eq. (5) carries the freeplay, friction and quadratic-damper terms (`specialise` turns
    them off for parameters where they all vanish: the same numbers with less work per step)."""

    def __check_init__(self):
        if self.variant not in VARIANTS:
            from .._errors import ArgumentError

            raise ArgumentError("variant", self.variant, " or ".join(VARIANTS))

    def specialise(self, params: NLG5Params) -> NLG5:
        """Without the real-gear terms where no parameter set has freeplay, friction or a quadratic damper."""
        vanish = all(np.all(np.asarray(getattr(params, k)) == 0) for k in ("psi_freeplay", "M_friction", "C_psi2"))
        return dataclasses.replace(self, real_gear=False) if vanish and self.real_gear else self

    def tire_force(self, p: NLG5Params, lam, psi, x_t, q):
        """Lateral tire force F_R (N) and dynamic vertical force F_v (N)."""
        alpha = lam / p.sigma
        F_v = -p.K_t * (x_t - q + p.A * p.tau * psi)
        if self.variant == "reference":
            C = p.c1 + p.c2 * (p.F_z + F_v - p.F_z0)
        else:
            C = p.c1 + p.c2 * (p.F_z0 - p.F_z)
        F_R = C * alpha + p.c3 * alpha**3
        return F_R, F_v

    def vector_field(self, t, y, args):
        p, V, runway = args
        psi, dpsi, delta, ddelta, x_t, dx_t, x_s, dx_s, lam = y
        q, dq_dx = runway.profile(V * t)
        dq = V * dq_dx
        g = (p.I_p / p.l_g) * (V / p.R)
        theta = psi * jnp.cos(p.tau)
        F_R, F_v = self.tire_force(p, lam, psi, x_t, q)
        s = 1.0 if self.variant == "reference" else -1.0  # sign of the tire-force terms

        torque = -p.C_psi * dpsi - p.K_psi * psi - g * dx_t
        if self.real_gear:
            # The real-gear terms as one torque, exactly 0 with the default keys: K_psi d(psi) = K_psi psi +
            # K_psi (d(psi) - psi). Kept apart so that the default sum is today's, term for term.
            torque = torque - (torsion_losses(p, dpsi) + p.K_psi * (dead_zone(p, psi) - psi))
        ddpsi = (torque + s * F_R * (p.R * p.tau + p.n) + F_v * p.A * p.tau) / p.I_z
        dddelta = (
            -p.C_delta * ddelta - p.K_delta * delta - g * dx_t
            + p.F_z * e_eff(p) * jnp.sin(theta)
            + s * p.l_g * F_R * jnp.cos(theta) * jnp.cos(p.tau)
        ) / p.I_x
        ddx_t = (
            p.C_s * (dx_s - dx_t) - p.C_t * (dx_t - dq) + p.K_s * (x_s - x_t)
            - p.K_t * (x_t - q) + g * dpsi - p.K_t * p.A * p.tau * psi
        ) / p.M_u
        ddx_s = (-p.C_s * (dx_s - dx_t) - p.K_s * (x_s - x_t)) / p.M_s
        dlam = -(V / p.sigma) * lam + V * psi - p.a * dpsi
        return jnp.stack([dpsi, ddpsi, ddelta, dddelta, dx_t, ddx_t, dx_s, ddx_s, dlam])

    def outputs(self, ys, params):
        lam = ys[..., self.index("lam")]
        return {"alpha": (lam / params.sigma, "rad")}
