"""The stability of one parameter set over a speed range, as plain values, a verdict, JSON and a table."""

from __future__ import annotations

import dataclasses
import json

from .._json import plain

__all__ = ["StabilityReport"]


@dataclasses.dataclass(frozen=True)
class StabilityReport:
    """The stability of one parameter set over a speed range (plain Python values).

    Attributes:
        model: model name.
        v_min, v_max: the speed range searched, m/s.
        critical_speeds_mps: every crossing speed, increasing, m/s.
        crossings: one dict per crossing: `speed_mps`, `mode` (name of the crossing
            mode's dominant coordinate), `direction` ("unstable": stable below and
            unstable above; "stable": the reverse), `frequency_hz` (0 for a real
            eigenvalue, a divergence rather than a Hopf crossing), `lyapunov_1` (the first
            Lyapunov coefficient there, `first_lyapunov`) and `criticality` ("supercritical",
            "subcritical" or "degenerate"; both None for a divergence, a failed solve, or a report
            made with `lyapunov=False`).
        unstable_intervals_mps: [lo, hi] pairs where some eigenvalue has a positive
            real part; an interval still unstable at v_max ends at v_max.
        max_real_part: the largest real part of any eigenvalue on the search grid, 1/s.
        truncated: True if more crossings were bracketed than `max_crossings` kept.
        converged: False if a bisection or an equilibrium solve missed its tolerance.
    """

    model: str
    v_min: float
    v_max: float
    critical_speeds_mps: list
    crossings: list
    unstable_intervals_mps: list
    max_real_part: float
    truncated: bool = False
    converged: bool = True

    @property
    def never_crosses(self) -> bool:
        return not self.critical_speeds_mps

    def verdict(self) -> str:
        """One sentence on the stability over the range."""
        rng = f"{self.v_min:.6g}-{self.v_max:.6g} m/s"
        if self.never_crosses:
            state = "unstable" if self.unstable_intervals_mps else "stable"
            return (f"never crosses: {state} at every speed in {rng} "
                    f"(largest real part {self.max_real_part:.6g} 1/s)")
        bands = ", ".join(f"{lo:.6g}-{hi:.6g} m/s" for lo, hi in self.unstable_intervals_mps)
        return f"{len(self.critical_speeds_mps)} critical speed(s) in {rng}; unstable in {bands or 'no band'}"

    def to_json_dict(self) -> dict:
        """The command line's JSON object."""
        return plain({
            "critical_speeds_mps": self.critical_speeds_mps,
            "unstable_intervals_mps": self.unstable_intervals_mps,
            "crossings": self.crossings,
            "max_real_part": self.max_real_part,
        })

    def to_json(self) -> str:
        """`to_json_dict()` as one line of JSON."""
        return json.dumps(self.to_json_dict())

    def table(self) -> str:
        """A readable table of the crossings and the unstable bands."""
        lines = [f"stability of '{self.model}' over {self.v_min:.6g}-{self.v_max:.6g} m/s: {self.verdict()}"]
        if self.crossings:
            lines.append(f"{'speed [m/s]':>14} {'speed [km/h]':>13} {'mode':>12} {'becomes':>9} {'freq [Hz]':>10}")
            for c in self.crossings:
                lines.append(f"{c['speed_mps']:14.8f} {c['speed_mps'] * 3.6:13.6f} {c['mode']:>12} "
                             f"{c['direction']:>9} {c['frequency_hz']:10.4f}")
        for lo, hi in self.unstable_intervals_mps:
            lines.append(f"unstable band: {lo:.8g} to {hi:.8g} m/s ({lo * 3.6:.6g} to {hi * 3.6:.6g} km/h)")
        if self.truncated:
            lines.append("warning: more crossings than max_crossings; raise it to see all")
        if not self.converged:
            lines.append("warning: a bisection or an equilibrium solve did not meet its tolerance")
        return "\n".join(lines)


def _unstable_intervals(speeds, dirs, unstable_at_start: bool, v_min: float, v_max: float) -> list:
    """The [lo, hi] bands where the crossings (speeds, directions) leave some eigenvalue unstable."""
    intervals = []
    start = v_min if unstable_at_start else None
    for v, d in zip(speeds, dirs):
        if d > 0:
            start = v
        elif start is not None:
            intervals.append([start, v])
            start = None
    if start is not None:
        intervals.append([start, v_max])
    return intervals
