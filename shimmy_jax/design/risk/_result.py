"""The result of a risk run: the probability of shimmy against speed, its intervals, drivers and JSON."""

from __future__ import annotations

import dataclasses

import numpy as np

__all__ = ["RiskResult"]


@dataclasses.dataclass(frozen=True)
class RiskResult:
    """The probability of shimmy against speed under parameter uncertainty.

    Attributes:
        speeds_mps: the speeds, m/s, shape (n_v,).
        p_unstable: the fraction of samples that shimmy at each speed.
        ci95_low, ci95_high: its 95 % Wilson score interval.
        unstable_counts: samples that shimmy at each speed.
        samples: samples used (N).
        p_any: the fraction of samples that shimmy somewhere on the speed grid, with `p_any_ci95`.
        drivers: {key: first-order Sobol index of the margin} (NaN where undefined).
        drivers_measure: what the indices are of, in words.
        drivers_speed_mps: V* for the stability measure (None for amplitude).
        failed: samples whose equilibrium solve (stability) or some run (amplitude) failed; they are
            counted as shimmying.
        stopped_by: "samples" (N reached), "target_ci" (the widest interval fell below the target) or
            "max_samples" (the target was not reached within `max_samples`).
        settings: the run's settings (those of its chunk store).
        run_s, compile_s: wall times, s (compile: the first chunk's extra time, an estimate).
    """

    speeds_mps: np.ndarray
    p_unstable: np.ndarray
    ci95_low: np.ndarray
    ci95_high: np.ndarray
    unstable_counts: np.ndarray
    samples: int
    p_any: float
    p_any_ci95: tuple[float, float]
    drivers: dict
    drivers_measure: str
    drivers_speed_mps: float | None
    failed: int
    stopped_by: str
    settings: dict
    run_s: float
    chunks_computed: int
    chunks_reused: int

    @property
    def widest_ci(self) -> float:
        return float(np.max(self.ci95_high - self.ci95_low))

    def to_json_dict(self) -> dict:
        """The command line's `--json` object."""
        return {"speeds_mps": self.speeds_mps.tolist(), "p_unstable": self.p_unstable.tolist(),
                "ci95_low": self.ci95_low.tolist(), "ci95_high": self.ci95_high.tolist(),
                "samples": int(self.samples), "drivers": {k: float(v) for k, v in self.drivers.items()}}

    def summary(self) -> str:
        i = int(np.argmax(self.p_unstable))
        ranked = sorted(self.drivers.items(), key=lambda kv: -np.nan_to_num(kv[1], nan=-1.0))
        drv = ", ".join(f"{k} {v:.3g}" for k, v in ranked) or "none"
        return (f"risk: {self.samples} samples x {self.speeds_mps.size} speeds; p_unstable peaks at "
                f"{self.p_unstable[i]:.4g} [{self.ci95_low[i]:.4g}, {self.ci95_high[i]:.4g}] at "
                f"{self.speeds_mps[i]:.4g} m/s; shimmy somewhere in the range {self.p_any:.4g}; drivers (first-order "
                f"Sobol of {self.drivers_measure}): {drv}; {self.failed} failed samples; run {self.run_s:.3g} s "
                f"({self.chunks_computed} chunks computed, {self.chunks_reused} reused)")
