"""Model T7: torsion, lateral bending, fore-aft strut bending and a tire (model `thota7`).

Seven states (psi, dpsi, delta, ddelta, beta, dbeta, lam): torsion psi, lateral
bending delta, fore-aft bending beta of the strut (which adds to the rake,
r_b = r + beta) and the lateral deflection lam of the tire's leading contact
point. Equations of `shared/docs/peer-models.md` (model T7, after Thota,
Krauskopf and Lowenberg), with alpha = atan(lam / sigma):

    e_eff = e cos(r_b) + (R + e sin(r_b)) tan(r_b)        effective caster length
    theta = psi cos(r_b)
    F_y   = D F_z phi cos(0.95 phi),  phi = atan(7 tan(alpha))
    M_z   = -F_z c_Ma (alpha_g / pi) sin(pi alpha / alpha_g)  (0 for |alpha| > alpha_g)

    I_z psi''   = -c psi - k psi' - e_eff F_y + M_z - (kappa cos(r_b) / V) psi'
                  + F_z sin(r_b) e_eff sin(theta)
    I_x delta'' = -k_delta delta - c_delta delta' - F_y cos(theta) L cos(r_b) cos(delta)
                  + F_z e_eff sin(theta)
    I_y beta''  = -k_beta beta - c_beta beta' - F_y sin(theta) L cos(r_b) + F_z L sin(r_b)
    lam'        = V sin(theta) + (e_eff - a) psi' cos(theta) cos(r_b)
                  - (V / sigma) lam cos(theta) + L cos(delta) delta'

Straight running is not the zero state: the load bends the strut. With psi,
dpsi, delta, ddelta, dbeta and lam all zero, theta = 0, alpha = 0 and F_y = M_z
= 0, so every right-hand side vanishes except the beta equation, which leaves
`k_beta beta_0 = F_z L sin(r + beta_0)`. That state is therefore an exact
equilibrium of the full flat-runway vector field at every speed;
`Thota7.equilibrium` solves for beta_0 with an optimistix Newton root finder.

The term (kappa cos(r_b) / V) psi' is singular at V = 0, so the model accepts
only V > 0 (`speed_kind = "positive"`).
"""

from __future__ import annotations

import math
from typing import ClassVar

import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jaxtyping import Array, Float

from .._errors import ParameterError
from ._base import GearModel
from ._params import Parameters, ParamInfo
from ._tire import aligning_shape, side_force, slip_angle

__all__ = ["Thota7", "Thota7Params", "strut_bending_equilibrium"]

# Rake r and fore-aft bending beta are each bounded by pi/4, so r_b = r + beta stays
# inside (-pi/2, pi/2), where tan(r_b) in e_eff is finite.
_RAKE_LIMIT = math.pi / 4


class Thota7Params(Parameters):
    """Parameters of model T7 (SI units; defaults of `shared/docs/peer-models.md`).

    `F_z` defaults to 60 kN, the load at which the doc's sanity figures are given
    (and where the authors' continuation runs start).
    """

    MODEL: ClassVar[str] = "thota7"
    INFO: ClassVar[dict[str, ParamInfo]] = {
        "I_z": ParamInfo(100.0, "kg m^2", "positive", "moment of inertia about the strut (z) axis", 0.0001, 100000.0),
        "c": ParamInfo(3e5, "N m/rad", "positive", "torsional stiffness of the strut", 1.0, 1e+09),
        "k": ParamInfo(110.0, "N m s/rad", "nonnegative", "torsional damping of the strut", 0.0, 1e+07),
        "kappa": ParamInfo(570.0, "N m^2/rad", "nonnegative", "tread-width moment coefficient (term kappa/V)",
            0.0, 1e+06),
        "e": ParamInfo(0.16, "m", "positive", "caster length", 0.0001, 2.0),
        "a": ParamInfo(0.1, "m", "positive", "half contact-patch length", 0.0001, 1.0),
        "sigma": ParamInfo(0.3, "m", "positive", "tire relaxation length", 0.001, 10.0),
        "D": ParamInfo(0.01, "-", "positive", "side-force coefficient (cornering slope 7 D F_z per rad)",
            0.0001, 100.0),
        "c_Ma": ParamInfo(1.0, "m/rad", "real", "aligning-moment coefficient", -1000.0, 1000.0),
        "F_z": ParamInfo(60000.0, "N", "nonnegative", "vertical load", 0.0, 1e+07),
        "r": ParamInfo(0.2456, "rad", f"open:{-_RAKE_LIMIT}:{_RAKE_LIMIT}", "rake angle of the unloaded strut"),
        "k_delta": ParamInfo(3.24e6, "N m/rad", "positive", "lateral bending stiffness of the strut", 10.0, 1e+12),
        "c_delta": ParamInfo(1.0, "N m s/rad", "nonnegative", "lateral bending damping of the strut", 0.0, 1e+07),
        "I_x": ParamInfo(600.0, "kg m^2", "positive", "moment of inertia about the x axis (lateral bending)",
            0.0001, 100000.0),
        "I_y": ParamInfo(300.0, "kg m^2", "positive", "moment of inertia about the y axis (fore-aft bending)",
            0.0001, 100000.0),
        "k_beta": ParamInfo(3e6, "N m/rad", "positive", "fore-aft bending stiffness of the strut", 10.0, 1e+13),
        "c_beta": ParamInfo(10.0, "N m s/rad", "nonnegative", "fore-aft bending damping of the strut", 0.0, 1e+07),
        "L": ParamInfo(2.5, "m", "positive", "strut length", 0.01, 20.0),
        "R": ParamInfo(0.362, "m", "positive", "wheel radius", 0.01, 10.0),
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
    r: Array
    k_delta: Array
    c_delta: Array
    I_x: Array
    I_y: Array
    k_beta: Array
    c_beta: Array
    L: Array
    R: Array
    alpha_g: Array


def strut_bending_equilibrium(p: Thota7Params) -> Float[Array, ""]:
    """The static fore-aft bending beta_0 (rad) solving k_beta beta_0 = F_z L sin(r + beta_0).

    Solved in the dimensionless form beta - s sin(r + beta) = 0, s = F_z L / k_beta,
    with optimistix's Newton method from beta = s sin(r); its implicit adjoint makes
    the result differentiable in every parameter (jit- and vmap-compatible). The root
    is unique when s < 1 (the residual is then strictly increasing); for s >= 1 the
    strut is past its buckling load and Newton may find another root or fail.

    Args:
        p: T7 parameters (scalar fields; vmap for batches).

    Returns:
        beta_0, rad, shape (); NaN where Newton did not converge.
    """
    # One program for every eager call (the continuation checks the equilibrium at each of its points):
    # optimistix traces its solve anew on every call otherwise. Inside a trace the jit is inlined.
    return _beta0(jnp.asarray(p.F_z * p.L / p.k_beta, jnp.float64), jnp.asarray(p.r, jnp.float64))


def _residual(beta, args):
    s, r = args
    return beta - s * jnp.sin(r + beta)


@jax.jit
def _beta0(s, r):
    # Cauchy termination on a dimensionless residual of size |beta|: atol 1e-15 stops
    # once a Newton step is below 1e-15 rad, after which the error is at round-off.
    solver = optx.Newton(rtol=1e-12, atol=1e-15)
    # throw=False: a failed solve is NaN (reported as a failed equilibrium by every caller) rather than a
    # runtime error raised through a host callback, which would also keep every program holding this
    # solve out of the persistent compilation cache.
    sol = optx.root_find(_residual, solver, s * jnp.sin(r), args=(s, r), max_steps=64, throw=False)
    return jnp.where(sol.result == optx.RESULTS.successful, sol.value, jnp.nan)


class Thota7(GearModel):
    """Model T7: torsion, lateral and fore-aft strut bending, stretched-string tire.

    States (psi, dpsi, delta, ddelta, beta, dbeta, lam); the straight-running
    equilibrium has beta = beta_0 (see `strut_bending_equilibrium`).
    """

    name: ClassVar[str] = "thota7"
    state_names: ClassVar[tuple[str, ...]] = ("psi", "dpsi", "delta", "ddelta", "beta", "dbeta", "lam")
    state_units: ClassVar[tuple[str, ...]] = ("rad", "rad/s", "rad", "rad/s", "rad", "rad/s", "m")
    Params: ClassVar[type[Parameters]] = Thota7Params
    angle: ClassVar[str] = "psi"
    bounds: ClassVar[dict[str, float]] = {"psi": math.pi / 2, "delta": math.pi / 2, "beta": _RAKE_LIMIT}
    exact_equilibrium: ClassVar[bool] = True  # straight running solves rhs = 0 exactly (tests/models)
    mode_names: ClassVar[dict[str, str]] = {"psi": "torsion", "delta": "lateral bending", "beta": "fore-aft bending",
                                            "lam": "tire lag"}
    speed_kind: ClassVar[str] = "positive"  # the kappa cos(r_b) / V term

    def vector_field(self, t, y, args):
        # T7 has no vertical dynamics: the runway profile does not enter.
        p, V, _runway = args
        psi, dpsi, delta, ddelta, beta, dbeta, lam = y
        r_b = p.r + beta
        cos_rb, sin_rb = jnp.cos(r_b), jnp.sin(r_b)
        e_eff = p.e * cos_rb + (p.R + p.e * sin_rb) * jnp.tan(r_b)
        theta = psi * cos_rb
        cos_th, sin_th = jnp.cos(theta), jnp.sin(theta)
        alpha = slip_angle(lam, p.sigma)
        F_y = side_force(alpha, p.D, p.F_z)
        M_z = -p.F_z * p.c_Ma * aligning_shape(alpha, p.alpha_g)

        ddpsi = (
            -p.c * psi - p.k * dpsi - e_eff * F_y + M_z - (p.kappa * cos_rb / V) * dpsi
            + p.F_z * sin_rb * e_eff * sin_th
        ) / p.I_z
        dddelta = (
            -p.k_delta * delta - p.c_delta * ddelta - F_y * cos_th * p.L * cos_rb * jnp.cos(delta)
            + p.F_z * e_eff * sin_th
        ) / p.I_x
        ddbeta = (
            -p.k_beta * beta - p.c_beta * dbeta - F_y * sin_th * p.L * cos_rb + p.F_z * p.L * sin_rb
        ) / p.I_y
        dlam = (
            V * sin_th + (e_eff - p.a) * dpsi * cos_th * cos_rb - (V / p.sigma) * lam * cos_th
            + p.L * jnp.cos(delta) * ddelta
        )
        return jnp.stack([dpsi, ddpsi, ddelta, dddelta, dbeta, ddbeta, dlam])

    def check_params(self, params):
        """Refuses a load at or above the strut's buckling load, F_z L >= k_beta.

        Below it, `k_beta beta_0 = F_z L sin(r + beta_0)` has one root; at or above it the
        strut buckles and straight running has no unique equilibrium.

        Raises:
            ParameterError: naming k_beta, its value and the accepted range.
        """
        F_z, L, k_beta = (np.asarray(getattr(params, k)) for k in ("F_z", "L", "k_beta"))
        buckling = np.broadcast_to(F_z * L, np.broadcast_shapes(F_z.shape, L.shape, k_beta.shape))
        k_beta = np.broadcast_to(k_beta, buckling.shape)
        bad = k_beta <= buckling
        if np.any(bad):
            i = np.argmax(bad.ravel())
            raise ParameterError(
                "k_beta", float(k_beta.ravel()[i]),
                f"k_beta > F_z L = {float(buckling.ravel()[i]):.6g} N m/rad (unit N m/rad)",
                "the strut buckles under this load: straight running has no unique equilibrium",
            )

    def equilibrium(self, params, V):
        """Straight running: beta = beta_0, every other state 0 (exact; independent of V)."""
        del V
        beta0 = strut_bending_equilibrium(params)
        y = jnp.zeros(len(self.state_names), jnp.result_type(beta0, jnp.float64))
        return y.at[self.index("beta")].set(beta0)

    def outputs(self, ys, params):
        return {"alpha": (slip_angle(ys[..., self.index("lam")], params.sigma), "rad")}
