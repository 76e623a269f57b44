"""Model S: torsion and a stretched-string tire (Somieski type; model `somieski`).

Three states: the torsion angle psi, its rate dpsi and the lateral deflection
lam of the tire's leading contact point. Equations of
`shared/docs/peer-models.md` (model S), with alpha = atan(lam / sigma):

    F_y = D F_z phi cos(0.95 phi),  phi = atan(7 tan(alpha))               side force
    M_z = c_Ma F_z (alpha_g / pi) sin(pi alpha / alpha_g)  (0 for |alpha| > alpha_g)

    I_z psi'' = -c psi - k psi' - e F_y + M_z - (kappa / V) psi'
    lam'      = V sin(psi) + (e - a) psi' cos(psi) - (V / sigma) lam cos(psi)

The tread-width damping term (kappa / V) psi' is singular at V = 0, so the model
accepts only V > 0 (`speed_kind = "positive"`). Straight running (all states 0)
is an equilibrium at every speed.

This module is also the documented example of adding a model (docs/models.md):
a `Parameters` subclass, a `GearModel` subclass, one registration line.
"""

from __future__ import annotations

import math
from typing import ClassVar

import jax.numpy as jnp
from jaxtyping import Array

from ._base import GearModel
from ._params import Parameters, ParamInfo
from ._tire import aligning_shape, side_force, slip_angle

__all__ = ["Somieski", "SomieskiParams"]


class SomieskiParams(Parameters):
    """Parameters of model S (SI units; defaults of `shared/docs/peer-models.md`).

    `F_z` defaults to 10 kN, inside the doc's range of 8-20 kN and equal to the
    default load of the paper's gear (`nlg5`), whose torsion values K_psi, C_psi
    model S shares (c, k).
    """

    MODEL: ClassVar[str] = "somieski"
    INFO: ClassVar[dict[str, ParamInfo]] = {
        "I_z": ParamInfo(1.0, "kg m^2", "positive", "moment of inertia about the strut axis", 0.0001, 100000.0),
        "c": ParamInfo(1e5, "N m/rad", "positive", "torsional stiffness of the strut", 1.0, 1e+09),
        "k": ParamInfo(45.0, "N m s/rad", "nonnegative", "torsional damping of the strut", 0.0, 1e+07),
        "kappa": ParamInfo(270.0, "N m^2/rad", "nonnegative", "tread-width moment coefficient (term kappa/V)",
            0.0, 1e+06),
        "e": ParamInfo(0.12, "m", "positive", "caster length", 0.0001, 2.0),
        "a": ParamInfo(0.1, "m", "positive", "half contact-patch length", 0.0001, 1.0),
        "sigma": ParamInfo(0.3, "m", "positive", "tire relaxation length", 0.001, 10.0),
        "D": ParamInfo(3.0, "-", "positive", "side-force coefficient (cornering slope 7 D F_z per rad)", 0.0001, 100.0),
        "c_Ma": ParamInfo(-2.0, "m/rad", "real", "aligning-moment coefficient", -1000.0, 1000.0),
        "F_z": ParamInfo(10000.0, "N", "nonnegative", "vertical load (doc range 8000-20000)", 0.0, 1e+07),
        "alpha_g": ParamInfo(math.radians(10.0), "rad", f"open:0:{math.pi / 2}", "limiting slip angle of M_z"),
    }

    I_z: Array
    c: Array
    k: Array
    kappa: Array
    e: Array
    a: Array
    sigma: Array
    D: Array
    c_Ma: Array
    F_z: Array
    alpha_g: Array


class Somieski(GearModel):
    """Model S: torsion psi with a stretched-string tire; states (psi, dpsi, lam)."""

    name: ClassVar[str] = "somieski"
    state_names: ClassVar[tuple[str, ...]] = ("psi", "dpsi", "lam")
    state_units: ClassVar[tuple[str, ...]] = ("rad", "rad/s", "m")
    Params: ClassVar[type[Parameters]] = SomieskiParams
    angle: ClassVar[str] = "psi"
    bounds: ClassVar[dict[str, float]] = {"psi": math.pi / 2}
    exact_equilibrium: ClassVar[bool] = True  # straight running solves rhs = 0 exactly (tests/models)
    mode_names: ClassVar[dict[str, str]] = {"psi": "torsion", "lam": "tire lag"}
    speed_kind: ClassVar[str] = "positive"  # the kappa / V term

    def vector_field(self, t, y, args):
        # Model S has no vertical dynamics: the runway profile does not enter.
        p, V, _runway = args
        psi, dpsi, lam = y
        alpha = slip_angle(lam, p.sigma)
        F_y = side_force(alpha, p.D, p.F_z)
        M_z = p.c_Ma * p.F_z * aligning_shape(alpha, p.alpha_g)
        ddpsi = (-p.c * psi - p.k * dpsi - p.e * F_y + M_z - (p.kappa / V) * dpsi) / p.I_z
        dlam = V * jnp.sin(psi) + (p.e - p.a) * dpsi * jnp.cos(psi) - (V / p.sigma) * lam * jnp.cos(psi)
        return jnp.stack([dpsi, ddpsi, dlam])

    def outputs(self, ys, params):
        return {"alpha": (slip_angle(ys[..., self.index("lam")], params.sigma), "rad")}
