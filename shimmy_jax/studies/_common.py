"""What every study returns, and small helpers shared by the studies."""

from __future__ import annotations

import csv
import dataclasses
from pathlib import Path

import numpy as np

__all__ = ["StudyResult", "write_csv", "paper_params", "describe"]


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
        compile_seconds, compilations: XLA compile time (s) and compilations inside the study, when
            `shimmy-jax reproduce` recorded them (`shimmy_jax._compile_log`); NaN and 0 otherwise.
        conclusions: the paper's conclusions this study checks, each (conclusion, verdict, evidence).
    """

    name: str
    title: str
    markdown: str
    figures: list = dataclasses.field(default_factory=list)
    data: list = dataclasses.field(default_factory=list)
    findings: dict = dataclasses.field(default_factory=dict)
    seconds: float = float("nan")
    conclusions: list = dataclasses.field(default_factory=list)
    compile_seconds: float = float("nan")
    compilations: int = 0


def write_csv(path: Path, header: list[str], rows) -> Path:
    """Writes rows with a header naming columns and units."""
    with Path(path).open("w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        for row in rows:
            w.writerow([repr(float(x)) if isinstance(x, (float, np.floating)) else x for x in row])
    return Path(path)


def paper_params(M_s: float = 1000.0):
    """The parameter set the reproduction studies use for the paper's gear.

    Table 1 as printed does not shimmy anywhere (docs/stability.md), so the studies use the
    calibrated preset "paper-calibrated" (Table 1 with K_psi, C_psi, I_p and n fitted to the
    paper's unstable bands, docs/calibration.md) with the load rule F_z = M_s g, for the
    sprung mass given here (kg).
    """
    from ..models._presets import preset

    return preset("paper-calibrated").replace(M_s=M_s).with_load_rule()


def describe(params) -> str:
    """One line naming the gear the studies use."""
    return (f"the calibrated preset `paper-calibrated` (K_psi = {float(params.K_psi):.6g} N m/rad, "
            f"C_psi = {float(params.C_psi):.5g} N m s/rad, I_p = {float(params.I_p):.4g} kg m^2, "
            f"n = {float(params.n):.4g} m; the rest Table 1) with F_z = M_s g")
