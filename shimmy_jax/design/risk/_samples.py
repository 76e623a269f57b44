"""Risk samples: the parameter sets of a chunk's uniforms, and the nominal set (every uncertain key at its median)."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from ...models._params import G_STANDARD, Parameters
from .._uncertain import Uncertain

__all__ = ["draw_params", "nominal"]


def draw_params(params: Parameters, uncertain: list[Uncertain], u, *, load_rule: bool = False,
                g: float = G_STANDARD, first_sample: int = 0) -> Parameters:
    """The parameter sets of uniforms u (m, k): `params` with each uncertain key drawn; fields of shape (m,)."""
    cls = type(params)
    values = {d.key: d.values(u[:, i], cls, first_sample) for i, d in enumerate(uncertain)}
    m = u.shape[0]
    fields = {k: np.broadcast_to(np.asarray(getattr(params, k), np.float64), (m,)) for k in params.keys()}
    fields.update(values)
    if load_rule:
        fields["F_z"] = fields["M_s"] * g
    return cls(**{k: jnp.asarray(v) for k, v in fields.items()})


def nominal(params: Parameters, uncertain: list[Uncertain], *, load_rule: bool = False,
            g: float = G_STANDARD) -> Parameters:
    """`params` with every uncertain key at its distribution's median (and F_z = M_s g with `load_rule`)."""
    p = params.replace(**{d.key: d.median for d in uncertain})
    return p.with_load_rule(g) if load_rule else p
