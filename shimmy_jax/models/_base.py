"""The model interface every analysis in shimmy_jax depends on.

A gear model supplies a diffrax vector field, a parameter set with units and
defaults, the names and units of its states, and its straight-running
equilibrium. Simulation, sweeps and stability analysis only ever call the
members defined here, so a new model is one module with one subclass of
`GearModel` and one registration line in `shimmy_jax/models/__init__.py`.
"""

from __future__ import annotations

import math
from typing import ClassVar

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float

from .._checks import check_arg
from .._errors import ArgumentError
from ._params import Parameters
from ._runway import Runway

__all__ = ["GearModel", "MAX_SPEED"]

MAX_SPEED = 300.0
"""Highest forward speed any model accepts, m/s (1080 km/h).

Nose-gear shimmy happens on the ground: taxi, take-off and landing roll. The fastest
ground speeds of aircraft on wheels are about 100 m/s (airliner and fighter take-off
and landing, ~200 kt); 300 m/s leaves a factor of three of margin while refusing values
that are unit slips (km/h given as m/s twice over) or typos, which used to come back as
"critical speeds" of 1e11 m/s.
"""


class GearModel(eqx.Module):
    """Abstract gear model.

    Class attributes a subclass sets:
        name: registry name (used by `--model`).
        state_names: names of the state components, in order.
        state_units: SI unit of each state component.
        Params: the `Parameters` subclass holding the model's parameters.
        angle: the state that measures shimmy (amplitudes are taken on it).
        bounds: physical bounds per state name; a run that leaves them is
            stopped and reported as diverged.
        speed_kind: the speeds the model accepts, as a `ParamInfo` kind:
            "nonnegative" (V >= 0, the default) or "positive" (V > 0, for models
            whose equations divide by V). `check_speed` enforces it, and the upper
            bound `max_speed`.
        max_speed: highest accepted speed, m/s (default `MAX_SPEED` = 300 m/s).
        mode_names: name of the vibration mode dominated by a state, by state
            name (e.g. {"psi": "torsion"}); a state not listed names its mode
            itself. Used by the stability analysis to label eigenvalues.
        exact_equilibrium: True where `equilibrium` is the exact straight-running
            state on a flat runway for every parameter set and speed (rhs = 0 there).
            The stability analyses then take it as it is instead of refining it by
            Newton (`straight_running`), which leaves a Newton solve out of every
            stability kernel they compile. It holds for the class that declares it:
            a subclass that defines any method of its own is refined by Newton
            unless it declares `exact_equilibrium` itself (`equilibrium_is_exact`).
    """

    name: ClassVar[str] = ""
    state_names: ClassVar[tuple[str, ...]] = ()
    state_units: ClassVar[tuple[str, ...]] = ()
    Params: ClassVar[type[Parameters]] = Parameters
    angle: ClassVar[str] = "psi"
    bounds: ClassVar[dict[str, float]] = {"psi": math.pi / 2}
    speed_kind: ClassVar[str] = "nonnegative"
    max_speed: ClassVar[float] = MAX_SPEED
    mode_names: ClassVar[dict[str, str]] = {}
    exact_equilibrium: ClassVar[bool] = False

    # ----- what a model must provide ---------------------------------------------------
    def vector_field(self, t, y: Float[Array, " state"], args) -> Float[Array, " state"]:
        """dy/dt with diffrax's signature; `args = (params, V, runway)`."""
        raise NotImplementedError

    def equilibrium(self, params: Parameters, V) -> Float[Array, " state"]:
        """The straight-running equilibrium on a flat runway (zero unless overridden)."""
        del params, V
        return jnp.zeros(len(self.state_names), jnp.float64)

    def outputs(self, ys: Float[Array, "... state"], params: Parameters) -> dict[str, tuple]:
        """Derived outputs as {name: (values, unit)}; none unless overridden."""
        del ys, params
        return {}

    def check_params(self, params: Parameters) -> None:
        """Eager checks that involve several parameters together (none unless overridden).

        Each value is range-checked on its own when it enters a `Parameters` set; a model
        overrides this for conditions between values (e.g. a load below a buckling load).
        Called by `simulate` on concrete values, never inside `jit`.

        Raises:
            ParameterError: naming the key, the value and the accepted range.
        """
        del params

    def specialise(self, params: Parameters) -> GearModel:
        """The model to solve `params` with: the same equations, with terms that vanish for these
        (concrete) values left out when the solve is traced (less work per step, the same numbers).

        The engines call it on concrete parameters before they compile (sweeps); the model itself
        stays general for gradients and for traced parameters. Default: `self`.
        """
        del params
        return self

    # ----- shared behaviour ---------------------------------------------------------------
    @property
    def equilibrium_is_exact(self) -> bool:
        """Whether this model's `equilibrium` is exact (`exact_equilibrium`, declared by this class or
        by a base class of which this one changes no method)."""
        for cls in type(self).__mro__:
            if "exact_equilibrium" in cls.__dict__:
                return bool(cls.exact_equilibrium)
            if any(callable(v) or isinstance(v, property) for k, v in cls.__dict__.items()
                   if not k.startswith("__")):
                return False
        return False

    def check_speed(self, V, name: str = "V"):
        """Checks forward speed(s) eagerly: `speed_kind` and V <= `max_speed` (300 m/s, see `MAX_SPEED`).

        Args:
            V: forward speed, m/s (scalar or array; every element is checked).
            name: the argument name to report.

        Returns:
            `V` as a float64 NumPy array.

        Raises:
            ArgumentError: naming the argument, the value, the accepted range and the model.
        """
        try:
            low = 0.0 if self.speed_kind == "nonnegative" else None
            return check_arg(name, V, self.speed_kind, "m/s", low, self.max_speed)
        except ArgumentError as exc:
            raise ArgumentError(exc.key, exc.value, f"{exc.accepted} for model '{self.name}'",
                                exc.reason) from None

    @property
    def n_states(self) -> int:
        return len(self.state_names)

    def index(self, name: str) -> int:
        """Position of a state by name."""
        try:
            return self.state_names.index(name)
        except ValueError:
            raise KeyError(f"model '{self.name}' has no state {name!r}; states: {self.state_names}") from None

    def initial_state(self, params: Parameters, V, psi0=1e-3) -> Float[Array, " state"]:
        """The equilibrium with the shimmy angle displaced by `psi0` (rad)."""
        y = self.equilibrium(params, V)
        return y.at[self.index(self.angle)].add(psi0)

    def rhs(self, t, y, params: Parameters, V, runway: Runway):
        """The vector field with explicit arguments."""
        return self.vector_field(t, y, (params, V, runway))

    def out_of_bounds(self, y: Float[Array, " state"]) -> Float[Array, ""]:
        """True where the state has left its physical bounds or is not finite."""
        bad = jnp.any(~jnp.isfinite(y))
        for key, limit in self.bounds.items():
            bad = bad | (jnp.abs(y[self.index(key)]) > limit)
        return bad
