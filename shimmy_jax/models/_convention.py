"""One calling convention for the entry points: the parameter set first, the model as the keyword `model`.

`simulate(params, V, model=...)`, `sweep(params, speeds, model=...)` and `find_cycle(params, V,
model=...)` always took this form; the analysis and design functions took the model first. They now
take it as a keyword too, and `model_keyword` keeps the old order working for one release, with a
`DeprecationWarning` naming the new call.
"""

from __future__ import annotations

import functools
import warnings

from .._errors import ArgumentError
from ._base import GearModel
from ._nlg5 import NLG5
from ._params import Parameters

__all__ = ["default_model", "model_and_params", "model_keyword"]


def default_model(model: GearModel | None) -> GearModel:
    """`model`, or the paper's nose gear (`NLG5()`) when it is None."""
    return NLG5() if model is None else model


def model_and_params(model: GearModel | None, params: Parameters | None) -> tuple[GearModel, Parameters]:
    """The model (default `NLG5()`) and a parameter set of it (default: its defaults), both type-checked.

    Each entry point adds its own conditions (batch shape, `model.check_params`) after this.

    Raises:
        ArgumentError: naming `model` or `params` when either is of the wrong type.
    """
    model = default_model(model)
    if not isinstance(model, GearModel):
        raise ArgumentError("model", type(model).__name__, "a GearModel instance (e.g. shimmy_jax.NLG5())")
    params = model.Params.defaults() if params is None else params
    if not isinstance(params, model.Params):
        raise ArgumentError("params", type(params).__name__, f"a {model.Params.__name__} for model '{model.name}'")
    return model, params


def model_keyword(fn):
    """Accepts the old order `fn(model, params, ...)` for one release, with a `DeprecationWarning`.

    A call whose first positional argument is a `GearModel` is rewritten to
    `fn(params, ..., model=model)`; every other call goes through unchanged.
    """
    name = fn.__name__

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        if args and isinstance(args[0], GearModel):
            if "model" in kwargs:
                raise TypeError(f"{name}() got a model both as its first argument and as model=")
            warnings.warn(f"{name}(model, params, ...) is deprecated and will be removed in the next release; "
                          f"call {name}(params, ..., model=model)", DeprecationWarning, stacklevel=2)
            kwargs["model"] = args[0]
            args = args[1:]
        return fn(*args, **kwargs)

    return wrapper
