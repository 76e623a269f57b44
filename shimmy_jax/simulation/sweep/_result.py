"""The result of a sweep: `SweepResult`, its labelled arrays and their machine-readable form."""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np

from ..._checks import check_arg
from ..._errors import ArgumentError
from ..._json import plain
from .._solve import STATUS_NAMES

__all__ = ["SweepResult"]


@dataclasses.dataclass(frozen=True)
class SweepResult:
    """Amplitudes and solver status of a sweep, as labelled NumPy arrays.

    Every per-case array has shape ``(n_speeds, n_realisations, *param_batch_shape)``,
    its axes named by `dims`.

    Attributes:
        speeds_mps: the speeds, m/s, shape (n_speeds,).
        amplitude_rad: steady amplitude max |angle - equilibrium| over the final window
            (unit of the model's angle, rad); NaN where the lane failed.
        smooth_amplitude_rad: sqrt(2) RMS of angle - equilibrium over the window; NaN where failed.
        status: status codes, indices into `STATUS_NAMES` (0 = ok).
        t_end_s: time each lane reached, s (earlier than t_final where it failed).
        num_steps: solver steps per lane (accepted and rejected; shared by all lanes of a
            block for the lock-step strategy).
        num_rejected: rejected steps per lane.
        dims: axis names, ("speed", "realisation", "param0", ...).
        settings: the sweep's settings (model, runway, seed, tolerances, window, ...).
        compile_s: compilation time, s (0 when a compiled chunk solve was reused).
        run_s: wall time of the sweep excluding compilation, s.
        trajectories: full trajectories of the lanes asked for with `keep`, or None.
        psi0_rad: the initial disturbances, rad, shape (n_disturbances,), where `sweep` was given
            several (`psi0` as a 1-D array): the per-case arrays then have a "disturbance" axis
            after "realisation", shape (n_speeds, n_realisations, n_disturbances, *param_batch_shape).
            None for a single psi0 (no such axis).
    """

    speeds_mps: np.ndarray
    amplitude_rad: np.ndarray
    smooth_amplitude_rad: np.ndarray
    status: np.ndarray
    t_end_s: np.ndarray
    num_steps: np.ndarray
    num_rejected: np.ndarray
    dims: tuple[str, ...]
    settings: dict
    compile_s: float
    run_s: float
    trajectories: dict | None = None
    psi0_rad: np.ndarray | None = None

    @property
    def status_names(self) -> np.ndarray:
        """Status of each case in words (`STATUS_NAMES`)."""
        return np.asarray(STATUS_NAMES, dtype=object)[self.status]

    @property
    def ok(self) -> np.ndarray:
        return self.status == 0

    def failures(self) -> list[tuple[tuple[int, ...], str, float]]:
        """(index, status name, t_end in s) for every failed case."""
        idx = np.argwhere(self.status != 0)
        return [(tuple(int(j) for j in i), STATUS_NAMES[self.status[tuple(i)]], float(self.t_end_s[tuple(i)]))
                for i in idx]

    def to_json_dict(self) -> dict:
        """The machine-readable result: amplitude and status indexed `[speed][realisation]`."""
        amp = np.where(np.isfinite(self.amplitude_rad), self.amplitude_rad, np.nan)
        return {
            "speeds_mps": self.speeds_mps.tolist(),
            "amplitude_rad": plain(amp),
            "status": self.status_names.tolist(),
            "timing": {"compile_s": self.compile_s, "run_s": self.run_s},
            "steps": {"mean": float(np.mean(self.num_steps)), "max": int(np.max(self.num_steps))},
            **({} if self.psi0_rad is None else {"psi0_rad": self.psi0_rad.tolist(), "dims": list(self.dims)}),
        }

    def threshold_disturbance(self, amplitude: float) -> np.ndarray:
        """The smallest initial disturbance psi0 (rad) whose steady amplitude exceeds `amplitude` (rad).

        Needs the disturbance axis (`psi0` given as an array). Disturbances are taken in increasing
        |psi0|; NaN where no disturbance of the sweep exceeds `amplitude` (or its lanes failed).

        Returns:
            Shape (n_speeds, n_realisations, *param_batch_shape).
        """
        if self.psi0_rad is None:
            raise ArgumentError("psi0", "a single value", "a sweep with several psi0 (a disturbance axis)")
        amplitude = float(check_arg("amplitude", amplitude, "positive", "rad"))
        order = np.argsort(np.abs(self.psi0_rad), kind="stable")
        amp = np.take(self.amplitude_rad, order, axis=2)
        above = np.nan_to_num(amp, nan=-np.inf) > amplitude
        first = np.argmax(above, axis=2)
        values = np.abs(self.psi0_rad[order])[first]
        return np.where(np.any(above, axis=2), values, np.nan)

    def summary(self) -> str:
        """One line: cases, failures, the speed band where the amplitude exceeds 1e-3 rad, timing."""
        amp = self.amplitude_rad
        n_fail = int(np.sum(self.status != 0))
        with warnings.catch_warnings():  # speeds where every lane failed have no mean
            warnings.simplefilter("ignore", RuntimeWarning)
            mean_amp = np.nanmean(amp.reshape(amp.shape[0], -1), axis=1)
        band = self.speeds_mps[np.nan_to_num(mean_amp, nan=0.0) > 1e-3]
        band_txt = (f"mean amplitude > 1e-3 rad from {band.min():.4g} to {band.max():.4g} m/s, "
                    f"peak {np.nanmax(amp):.4g} rad" if band.size else "no speed with mean amplitude > 1e-3 rad")
        sets = amp.shape[2:] if self.psi0_rad is None else amp.shape[3:]
        dist = "" if self.psi0_rad is None else f" x {amp.shape[2]} disturbances"
        return (f"sweep: {amp.size} cases ({amp.shape[0]} speeds x {amp.shape[1]} realisations{dist}"
                f"{' x ' + 'x'.join(map(str, sets)) + ' parameter sets' if sets else ''}), "
                f"{n_fail} failed; {band_txt}; steps mean {np.mean(self.num_steps):.0f} max "
                f"{np.max(self.num_steps)}; compile {self.compile_s:.3g} s, run {self.run_s:.3g} s")
