"""Tire relations shared by the classical models (`somieski`, `thota7`).

These are the relations of `shared/docs/peer-models.md` ("Shared tire
relations"): the slip angle from the stretched-string deflection, a
Magic-Formula-like side force, and the shape of the aligning moment, which
vanishes outside the limiting slip angle alpha_g. Each model applies its own
sign and load factor to the aligning moment (see its module).
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Float

__all__ = ["slip_angle", "side_force", "aligning_shape"]


def slip_angle(lam, sigma) -> Float[Array, "*shape"]:
    """Slip angle alpha = atan(lam / sigma), rad.

    Args:
        lam: lateral deflection of the leading contact point, m (any shape).
        sigma: relaxation length, m.
    """
    return jnp.arctan(lam / sigma)


def side_force(alpha, D, F_z) -> Float[Array, "*shape"]:
    """Side force F_y = D F_z phi cos(0.95 phi) with phi = atan(7 tan(alpha)), N.

    The initial cornering slope is 7 D F_z per rad.

    Args:
        alpha: slip angle, rad.
        D: side-force coefficient, dimensionless.
        F_z: vertical load, N.
    """
    phi = jnp.arctan(7.0 * jnp.tan(alpha))
    return D * F_z * phi * jnp.cos(0.95 * phi)


def aligning_shape(alpha, alpha_g) -> Float[Array, "*shape"]:
    """(alpha_g / pi) sin(pi alpha / alpha_g) for |alpha| <= alpha_g, else 0; rad.

    Continuous at |alpha| = alpha_g (the sine is zero there); its slope jumps.

    Args:
        alpha: slip angle, rad.
        alpha_g: limiting slip angle, rad.
    """
    inside = jnp.abs(alpha) <= alpha_g
    # Clip the argument so the branch that is not taken cannot produce a NaN gradient.
    arg = jnp.pi * jnp.clip(alpha, -alpha_g, alpha_g) / alpha_g
    return jnp.where(inside, (alpha_g / jnp.pi) * jnp.sin(arg), 0.0)
