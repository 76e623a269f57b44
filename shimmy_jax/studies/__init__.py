"""The studies that reproduce and extend the paper, and the report that gathers them.

Each study is a module with `NAME`, `TITLE` and `run(out, quick=False) -> StudyResult`;
`studies/NAME.py` at the top of the repository runs one of them as a script, and
`shimmy-jax reproduce` runs them all and writes `report.md`.
"""

from __future__ import annotations

import importlib

from ._common import StudyResult as StudyResult

_ORDER = (
    "fig4_amplitude_vs_speed",
    "time_responses",
    "critical_speeds_table",
    "stability_maps",
    "damper_tuning",
    "classical_models",
    "freeplay",
    "criticality",
    "rollout",
    "risk",
    "identification",
)


def available() -> list[str]:
    """Names of the studies this installation has, in report order."""
    names = []
    for name in _ORDER:
        try:
            importlib.import_module(f"{__name__}.{name}")
        except ModuleNotFoundError as exc:
            if exc.name != f"{__name__}.{name}":
                raise
            continue
        names.append(name)
    return names


def get(name: str):
    """The study module `name`."""
    from .._errors import ArgumentError

    if name not in available():
        raise ArgumentError("study", name, ", ".join(available()))
    return importlib.import_module(f"{__name__}.{name}")
