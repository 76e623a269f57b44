"""The result of `identify`: estimates with their uncertainties, residuals and the fitted records."""

from __future__ import annotations

import dataclasses

import numpy as np

from ..._json import JsonResult, plain
from ...models._params import Parameters

__all__ = ["Identification"]


@dataclasses.dataclass(frozen=True)
class Identification(JsonResult):
    """Estimates of the free parameters from measured records.

    Attributes:
        free: the free keys, in the order of `correlation`.
        estimates, std_errors, ci95_low, ci95_high: {key: value} (SI units); the interval is
            estimate +- 1.96 standard errors from the Gauss-Newton Jacobian at the optimum.
        correlation: the estimates' correlation matrix, (P, P), in the order of `free`.
        residual_rms: {record: {channel: RMS of model - data}} (channel units).
        noise: {channel: the noise level the residuals were weighted with}; `noise_estimated` says
            which came from the residuals.
        initial_states: {record: {state: value}} at each record's first time.
        estimated_states: the states whose initial values were fitted (the others cannot change the
            measured channels, or `initial="rest"`).
        iterations: Levenberg-Marquardt steps over all stages.
        converged: whether the last stage converged to finite estimates.
        warnings: what the data cannot determine (correlations above 0.99, a near-singular
            information matrix) and other cautions.
        condition_number: of the parameters' (column-scaled) information matrix.
        method: "multiple" (multiple shooting, then a single-shooting polish) or "single".
        window_s: the shooting window, s (None for single shooting).
        params: the fitted parameter set.
        fitted: {record: {channel: (times, model values)}} (not in the JSON).
        run_s: wall time, s.
        profile_low, profile_high: {key: bound} of the 95 % profile-likelihood intervals (`profile=True`;
            a bound is None where it was not found, with a warning); None when not asked for.
    """

    free: tuple[str, ...]
    estimates: dict
    std_errors: dict
    ci95_low: dict
    ci95_high: dict
    correlation: np.ndarray
    residual_rms: dict
    noise: dict
    noise_estimated: dict
    initial_states: dict
    estimated_states: tuple[str, ...]
    iterations: int
    converged: bool
    warnings: tuple[str, ...]
    condition_number: float
    method: str
    window_s: float | None
    params: Parameters
    fitted: dict
    run_s: float
    profile_low: dict | None = None
    profile_high: dict | None = None

    _JSON_SKIP = ("fitted",)

    def covers(self, truth: dict) -> dict:
        """{key: whether the 95 % interval holds truth[key]} for the free keys in `truth`."""
        return {k: bool(self.ci95_low[k] <= truth[k] <= self.ci95_high[k]) for k in self.free if k in truth}

    def to_json_dict(self) -> dict:
        out = super().to_json_dict()
        out["correlation"] = plain(np.asarray(self.correlation))
        return out

    def summary(self) -> str:
        """One line per free key: estimate +- std error [95 % interval]."""
        rows = [f"{k} = {self.estimates[k]:.6g} +- {self.std_errors[k]:.3g} "
                f"[{self.ci95_low[k]:.6g}, {self.ci95_high[k]:.6g}]" for k in self.free]
        head = (f"identify ({self.method} shooting): {'converged' if self.converged else 'NOT converged'} in "
                f"{self.iterations} steps, {self.run_s:.3g} s")
        return "\n".join([head] + rows + [f"warning: {w}" for w in self.warnings])
