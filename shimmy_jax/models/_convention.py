"""One calling convention for the entry points: the parameter set first, the model as the keyword `model`.

`simulate(params, V, model=...)`, `sweep(params, speeds, model=...)` and `find_cycle(params, V,
model=...)` always took this form; the analysis and design functions took the model first. They now
take it as a keyword too, and `model_keyword` keeps the old order working for one release, with a
`DeprecationWarning` naming the new call.
"""

from __future__ import annotations

import functools
import warnings

from ._base import GearModel
from ._nlg5 import NLG5

__all__ = ["default_model", "model_keyword"]


def default_model(model: GearModel | None) -> GearModel:
    """`model`, or the paper's nose gear (`NLG5()`) when it is None."""
    return NLG5() if model is None else model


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
