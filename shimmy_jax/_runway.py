"""Runway profiles: the height q(x) under the tire and its slope, x in metres.

A runway is an `equinox.Module` with a method `profile(x) -> (q, dq_dx)`, both
in SI (m and m/m). The models evaluate it at x = V t and use dq/dt = V dq/dx,
so every runway is smooth in time whenever it is smooth in distance.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float

__all__ = ["Runway", "FlatRunway"]


class Runway(eqx.Module):
    """Base class of runway profiles."""

    def profile(self, x: Float[Array, ""]) -> tuple[Float[Array, ""], Float[Array, ""]]:
        """Height q (m) and slope dq/dx (-) at distance x (m)."""
        raise NotImplementedError

    def __call__(self, x):
        return self.profile(x)


class FlatRunway(Runway):
    """The flat runway: q = 0 everywhere."""

    def profile(self, x):
        zero = jnp.zeros_like(jnp.asarray(x, jnp.float64))
        return zero, zero
