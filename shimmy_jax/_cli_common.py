"""Options and helpers shared by every `shimmy-jax` subcommand."""

from __future__ import annotations

import argparse
from pathlib import Path

from ._errors import ArgumentError

__all__ = ["add_model_options", "add_out_options", "load_model_and_params", "prepare_out"]


# ----- shared options ----------------------------------------------------------------------
def add_model_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("model and parameters")
    g.add_argument("--model", default="nlg5", help="gear model (default: nlg5, the paper's five-DOF gear)")
    g.add_argument("--variant", default="reference", choices=("reference", "printed"),
                   help="nlg5 equations: the spec's reference form (default) or the paper's print")
    g.add_argument("--preset", metavar="NAME", default=None,
                   help="start from a shipped parameter preset instead of the defaults (paper-calibrated)")
    g.add_argument("--params", metavar="FILE", help="TOML parameter file (SI units); unset keys keep their defaults")
    g.add_argument("--set", metavar="KEY=VALUE", action="append", default=[],
                   help="override one parameter (SI units), repeatable, e.g. --set K_psi=20000")
    g.add_argument("--load-rule", action="store_true",
                   help="apply the paper's load rule F_z = M_s g (g = 9.81 m/s^2) after --params and --set")


def add_out_options(p: argparse.ArgumentParser, default: str | None) -> None:
    """--out DIR (optional where default is None) and --force."""
    text = f"output directory (default: {default})" if default else "output directory (default: none, print only)"
    p.add_argument("--out", metavar="DIR", default=default, help=text)
    p.add_argument("--force", action="store_true", help="overwrite files that already exist in DIR")


def load_model_and_params(args):
    """The model and parameter set named by the shared options."""
    from .models import get_model

    options = {"variant": args.variant} if args.model == "nlg5" else {}
    model = get_model(args.model, **options)
    params = model.Params.defaults()
    if getattr(args, "preset", None):
        from ._presets import PRESETS, preset

        if args.preset in PRESETS and PRESETS[args.preset][0] != model.name:
            raise ArgumentError("--preset", args.preset, f"a preset of model '{model.name}'")
        params = preset(args.preset)
    if args.params:
        params = model.Params.from_toml(args.params, base=params)
    params = params.replace(**model.Params.parse_overrides(args.set))
    if args.load_rule:
        if not hasattr(params, "with_load_rule"):
            raise ArgumentError("--load-rule", True, f"models with M_s and F_z (not '{model.name}')")
        params = params.with_load_rule()
    return model, params


def prepare_out(out: str, names: list[str], force: bool) -> Path:
    """Creates DIR and refuses to overwrite any of `names` in it unless `force`."""
    path = Path(out)
    if path.exists() and not path.is_dir():
        raise ArgumentError("--out", out, "a directory (this path is a file)")
    path.mkdir(parents=True, exist_ok=True)
    existing = [n for n in names if (path / n).exists()]
    if existing and not force:
        raise ArgumentError("--out", out, "a directory without earlier results, or add --force",
                            f"would overwrite {', '.join(existing)}")
    return path
