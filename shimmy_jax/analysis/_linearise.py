"""Linearisation at straight running: the equilibrium, its Jacobian, eigenvalues and named modes.

Everything in the stability analyses uses only the `GearModel` interface (`rhs`,
`equilibrium`, `state_names`, `mode_names`, `Params`), so it works for any registered model.

Method:

1. **Equilibrium.** The model's straight-running equilibrium on a flat runway,
   `model.equilibrium(params, V)`, refined by an optimistix Newton solve of
   `rhs(y) = 0`, so parameter sets whose equilibrium is not the model's guess
   (e.g. a non-zero straight-running state) are handled.
2. **Linearisation.** `J = d rhs / d y` at the equilibrium by `jax.jacfwd`;
   eigenvalues and right eigenvectors by `jnp.linalg.eig`, left eigenvectors
   as the rows of the inverse of the right-eigenvector matrix (so `L R = I`).
3. **Mode names.** A mode is named by the coordinate with the largest
   *participation factor* `|R[k, i] L[i, k]|` (summed over a coordinate's
   position and rate states `X`, `dX`). Participation factors are
   dimensionless and do not change when a state is rescaled (m vs rad), and
   they need no position/velocity structure: a first-order state such as the
   tire lag `lam` is a coordinate of its own.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jaxtyping import Array, Bool, Complex, Float, Int

from .._json import plain
from ..models import GearModel
from ..models._convention import default_model, model_keyword
from ..models._params import Parameters
from ..models._runway import FlatRunway

__all__ = [
    "Modes",
    "coordinates",
    "mode_labels",
    "straight_running",
    "linearise",
    "spectral_abscissa",
    "modes",
]

_FLAT = FlatRunway()


# ----- coordinates and mode names --------------------------------------------------------------
def coordinates(model: GearModel) -> tuple[tuple[str, ...], np.ndarray]:
    """The model's coordinates and which states belong to each.

    A state `dX` whose name is `d` + the name of another state `X` is the rate of
    `X` and belongs to the coordinate `X`; every other state is a coordinate.

    Returns:
        (names, membership): coordinate names (the position-like state of each)
        and a 0/1 matrix of shape (n_coordinates, n_states).
    """
    names = model.state_names
    owner = []
    for s in names:
        owner.append(s[1:] if s.startswith("d") and s[1:] in names else s)
    coords = tuple(dict.fromkeys(owner))
    member = np.array([[1.0 if o == c else 0.0 for o in owner] for c in coords])
    return coords, member


def mode_labels(model: GearModel) -> tuple[str, ...]:
    """The mode name of each coordinate (`model.mode_names`, else the state name)."""
    coords, _ = coordinates(model)
    return tuple(model.mode_names.get(c, c) for c in coords)


# ----- equilibrium and linearisation -----------------------------------------------------------
@model_keyword
def straight_running(params: Parameters, V, *, model: GearModel | None = None, max_steps: int = 32):
    """The straight-running equilibrium on a flat runway, refined by Newton. Jittable.

    Args:
        model: the gear model.
        params: one parameter set (scalar fields; vmap for batches).
        V: forward speed, m/s (> 0: at V = 0 the tire-lag equation degenerates).
        max_steps: Newton iteration limit.

    Returns:
        (y_eq, ok): the equilibrium state, shape (n_states,), and whether Newton
        converged (where it did not, `y_eq` is the model's own guess). A model whose
        `equilibrium` is exact (`GearModel.equilibrium_is_exact`) needs no Newton: its
        equilibrium is returned as it is, ok where it is finite.
    """
    model = default_model(model)
    guess = jnp.asarray(model.equilibrium(params, V), jnp.float64)
    if model.equilibrium_is_exact:
        return guess, jnp.all(jnp.isfinite(guess))

    def fn(y, args):
        p, v = args
        return model.rhs(0.0, y, p, v, _FLAT)

    # Newton converges quadratically, so stopping at a step of 1e-10 (relative) leaves an
    # error near 1e-20; much tighter tolerances stall on the round-off of rhs itself.
    sol = optx.root_find(fn, optx.Newton(rtol=1e-10, atol=1e-12), guess, args=(params, V),
                         max_steps=max_steps, throw=False)
    ok = sol.result == optx.RESULTS.successful
    ok = ok & jnp.all(jnp.isfinite(sol.value))
    return jnp.where(ok, sol.value, guess), ok


def _linearise_checked(model: GearModel, params: Parameters, V):
    """The Jacobian at the straight-running equilibrium and whether that equilibrium converged."""
    y_eq, ok = straight_running(params, V, model=model)
    return jax.jacfwd(lambda y: model.rhs(0.0, y, params, V, _FLAT))(y_eq), ok


@model_keyword
def linearise(params: Parameters, V, *, model: GearModel | None = None) -> Float[Array, "state state"]:
    """The Jacobian d(rhs)/dy at the straight-running equilibrium, 1/s units per state. Jittable.

    Differentiable in `params` and `V` (through the equilibrium solve).
    """
    model = default_model(model)
    return _linearise_checked(model, params, V)[0]


@model_keyword
def spectral_abscissa(params: Parameters, V, *, model: GearModel | None = None) -> Float[Array, ""]:
    """The largest real part of the eigenvalues at speed V, 1/s. Jittable and differentiable."""
    model = default_model(model)
    return jnp.max(jnp.linalg.eigvals(linearise(params, V, model=model)).real)


class Modes(NamedTuple):
    """Eigen-analysis at one speed, sorted by decreasing real part (least damped first).

    For a complex pair the member with positive imaginary part comes first.

    Attributes:
        eigenvalues: complex eigenvalues, 1/s, shape (n,).
        right: right eigenvectors as columns, shape (n_states, n).
        left: left eigenvectors as rows, normalised so that `left @ right = I`.
        participation: participation of each coordinate in each mode, shape
            (n_coordinates, n), each column summing to 1.
        dominant: index of the dominant coordinate of each mode (into
            `coordinates(model)[0]`), shape (n,).
        frequency_hz: damped frequency |Im lambda| / (2 pi), Hz.
        damping_ratio: -Re lambda / |lambda| (1 for a decaying real mode, < 0 if unstable).
        equilibrium_ok: whether the equilibrium solve converged.
    """

    eigenvalues: Complex[Array, " n"]
    right: Complex[Array, "state n"]
    left: Complex[Array, "n state"]
    participation: Float[Array, "coord n"]
    dominant: Int[Array, " n"]
    frequency_hz: Float[Array, " n"]
    damping_ratio: Float[Array, " n"]
    equilibrium_ok: Bool[Array, ""]

    def to_json_dict(self) -> dict:
        """Every field as plain JSON values: arrays as lists, NaN as None, complex as [re, im]."""
        return plain(self._asdict())


@model_keyword
def modes(params: Parameters, V, *, model: GearModel | None = None) -> Modes:
    """Eigenvalues, eigenvectors and named modes at speed V (m/s). Jittable.

    Not differentiable (JAX differentiates eigenvalues, not eigenvectors); use
    `spectral_abscissa` or `critical_speed_sensitivities` for derivatives.
    """
    model = default_model(model)
    J, ok = _linearise_checked(model, params, V)
    w, R = jnp.linalg.eig(J)
    # Least damped first; within a conjugate pair the positive frequency first.
    order = jnp.lexsort((-w.imag, -w.real))
    w, R = w[order], R[:, order]
    L = jnp.linalg.inv(R)
    _, member = coordinates(model)
    p_state = jnp.abs(R * L.T)  # |R[k, i] L[i, k]|, shape (n_states, n)
    p_coord = jnp.asarray(member) @ p_state
    p_coord = p_coord / jnp.sum(p_coord, axis=0, keepdims=True)
    mag = jnp.abs(w)
    zeta = jnp.where(mag > 0, -w.real / jnp.where(mag > 0, mag, 1.0), 0.0)
    return Modes(
        eigenvalues=w,
        right=R,
        left=L,
        participation=p_coord,
        dominant=jnp.argmax(p_coord, axis=0).astype(jnp.int32),
        frequency_hz=jnp.abs(w.imag) / (2 * math.pi),
        damping_ratio=zeta,
        equilibrium_ok=ok,
    )
