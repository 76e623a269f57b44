"""Named parameter presets shipped with the package (TOML files in `shimmy_jax/presets/`)."""

from __future__ import annotations

from importlib import resources

from .._errors import ArgumentError
from ._params import Parameters

__all__ = ["PRESETS", "preset", "preset_path"]

PRESETS: dict[str, tuple[str, str]] = {
    "paper-calibrated": ("nlg5", "paper_calibrated.toml"),
}
"""Preset name -> (model name, file in shimmy_jax/presets/)."""


def preset_path(name: str):
    """The file of preset `name` (an importlib.resources Traversable)."""
    if name not in PRESETS:
        raise ArgumentError("preset", name, " | ".join(PRESETS))
    return resources.files("shimmy_jax").joinpath("presets", PRESETS[name][1])


def preset(name: str) -> Parameters:
    """The parameter set of preset `name`, e.g. `preset("paper-calibrated")`.

    "paper-calibrated": Table 1 and the spec's defaults with K_psi, C_psi, I_p and n fitted
    so that the reference model reproduces the paper's unstable bands (docs/calibration.md).
    Apply `.with_load_rule()` (F_z = M_s g) and set M_s for the paper's cases.

    Raises:
        ArgumentError: for an unknown name (listing the accepted ones).
    """
    from . import MODELS

    path = preset_path(name)
    model = MODELS[PRESETS[name][0]]
    import tomllib

    data = tomllib.loads(path.read_text(encoding="utf-8"))
    return model.Params.from_toml_data(data, source=f"preset {name}")
