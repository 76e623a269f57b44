"""What every study returns, and small helpers shared by the studies."""

from __future__ import annotations

import csv
import dataclasses
from pathlib import Path

import numpy as np

__all__ = ["StudyResult", "write_csv", "paper_params"]


@dataclasses.dataclass
class StudyResult:
    """The outcome of one study.

    Attributes:
        name: registry name (`shimmy-jax reproduce --only NAME`).
        title: section title in the report.
        markdown: the report section's body (figures are linked by file name).
        figures: PNG files written, relative to the output folder.
        data: CSV (or other data) files written, relative to the output folder.
        findings: machine-readable results (numbers) for the summary and tests.
        seconds: wall time of the study.
    """

    name: str
    title: str
    markdown: str
    figures: list = dataclasses.field(default_factory=list)
    data: list = dataclasses.field(default_factory=list)
    findings: dict = dataclasses.field(default_factory=dict)
    seconds: float = float("nan")


def write_csv(path: Path, header: list[str], rows) -> Path:
    """Writes rows with a header naming columns and units."""
    with Path(path).open("w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        for row in rows:
            w.writerow([repr(float(x)) if isinstance(x, (float, np.floating)) else x for x in row])
    return Path(path)


def paper_params(M_s: float = 1000.0):
    """The parameter set the reproduction studies use for the paper's shimmying gear.

    Table 1 as printed does not shimmy anywhere (docs/stability.md), so the studies use
    the standard shimmying case (K_psi = 20000 N m/rad, C_psi = 15 N m s/rad) with the
    load rule F_z = M_s g, the sprung mass given here.
    """
    from .. import NLG5Params

    return NLG5Params.defaults().replace(K_psi=20000.0, C_psi=15.0, M_s=M_s).with_load_rule()
