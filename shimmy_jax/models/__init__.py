"""The model library: every gear model shimmy_jax can analyse.

To add a model, write one module with a `GearModel` subclass (see `_base.py`)
and register it below by name.
"""

from ._base import GearModel as GearModel
from ._nlg5 import NLG5 as NLG5
from ._nlg5 import NLG5Params as NLG5Params

MODELS: dict[str, type[GearModel]] = {
    "nlg5": NLG5,
}
"""Registered models by name (the command line's `--model`)."""


def get_model(name: str, **options) -> GearModel:
    """Builds the registered model `name` with its options (e.g. `variant`)."""
    from .._errors import ArgumentError

    if name not in MODELS:
        raise ArgumentError("--model", name, " | ".join(MODELS))
    return MODELS[name](**options)
