"""What several studies need, computed once per process and shared within a `reproduce` run.

The calibrated gear of the reproduction (`paper_params(M_s)`) is analysed by more than one study:
its critical speeds and unstable band on 0.5-90 m/s (Fig. 4 and the critical-speed table) and its
branch of limit cycles continued from the middle of that band (drawn beside Fig. 4, its peak
amplitude in the table). Each is computed on first use with one set of settings and kept, so a
`reproduce` run continues each branch once; the results are the same objects for every study.
"""

from __future__ import annotations

import functools

from ._common import paper_params

__all__ = ["calibrated_report", "calibrated_branch"]

V_MIN, V_MAX = 0.5, 90.0
"""The speed range of the shared analyses, m/s."""


@functools.cache
def calibrated_report(M_s: float):
    """The `StabilityReport` of the calibrated gear with sprung mass M_s (kg, F_z = M_s g) on 0.5-90 m/s."""
    from ..analysis._critical import critical_speeds
    from ..models import NLG5

    return critical_speeds(paper_params(M_s), V_MIN, V_MAX, model=NLG5()).report()


@functools.cache
def calibrated_branch(M_s: float):
    """The calibrated gear's branch of limit cycles (a `CycleBranch`) from the middle of its first unstable
    band, or None where it has none (pseudo-arclength continuation, ds 0.05, at most 0.15, up to 90 m/s)."""
    from ..analysis._continuation import continue_cycles
    from ..models import NLG5

    band = calibrated_report(M_s).unstable_intervals_mps
    if not band:
        return None
    return continue_cycles(paper_params(M_s), 0.5 * (band[0][0] + band[0][1]), model=NLG5(), v_max=V_MAX, ds=0.05,
                           ds_max=0.15)
