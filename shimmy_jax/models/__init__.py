"""The model library: every gear model shimmy_jax can analyse.

To add a model, write one module with a `GearModel` subclass (see `_base.py`,
and `_somieski.py` for the smallest example) and register it below by name.
See docs/models.md.
"""

from ._base import MAX_SPEED as MAX_SPEED
from ._base import GearModel as GearModel
from ._nlg5 import NLG5 as NLG5
from ._nlg5 import NLG5Params as NLG5Params
from ._somieski import Somieski as Somieski
from ._somieski import SomieskiParams as SomieskiParams
from ._thota7 import Thota7 as Thota7
from ._thota7 import Thota7Params as Thota7Params

MODELS: dict[str, type[GearModel]] = {
    "nlg5": NLG5,
    "somieski": Somieski,
    "thota7": Thota7,
}
"""Registered models by name (the command line's `--model`)."""


def get_model(name: str, **options) -> GearModel:
    """Builds the registered model `name` with its options (e.g. `variant`)."""
    from .._errors import ArgumentError

    if name not in MODELS:
        raise ArgumentError("model", name, " | ".join(MODELS))
    return MODELS[name](**options)
