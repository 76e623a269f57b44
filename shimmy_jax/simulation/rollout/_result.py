"""The outcome of `rollout`: one run per (profile, realisation, parameter set), as NumPy arrays."""

from __future__ import annotations

import csv
import dataclasses
import math
from pathlib import Path

import numpy as np

from ..._errors import ArgumentError
from ..._json import JsonResult
from .._solve import STATUS_MESSAGES, STATUS_NAMES

__all__ = ["RolloutResult", "status_messages"]


@dataclasses.dataclass(frozen=True)
class RolloutResult(JsonResult):
    """The outcome of `rollout`: one run per (profile, realisation, parameter set), as NumPy arrays.

    Axes: P profiles (decelerations), R runway realisations, S parameter sets.

    Attributes:
        model: model name.
        ts: save times, s, shape (n_save,).
        speed_mps: V(t) of each profile on `ts`, m/s, shape (P, n_save).
        distance_m: x(t) of each profile on `ts`, m, shape (P, n_save).
        ys: states of the kept runs (`kept`), shape (K, n_save, n_states); NaN past a failure.
        kept: the (profile, realisation, parameter set) index of each kept run, in the order of `ys`
            (profile-major, as `runs`).
        state_names, state_units: names and units of the states.
        decel_mps2: deceleration of each profile, m/s^2 (> 0 slows down, < 0 accelerates; NaN for a
            tabulated profile), shape (P,).
        threshold_rad: the shimmy threshold on |psi - psi_eq|, rad.
        psi_eq_rad: the straight-running angle psi_eq the threshold is measured from, shape (S,).
        max_amplitude_rad: peak |psi - psi_eq| (`peak_amplitude`), shape (P, R, S); NaN for a run
            without a finite sample.
        t_onset_s, t_decay_s: the first and the last time at which |psi - psi_eq| exceeds the
            threshold (linear interpolation between samples), s; NaN where it never does.
        v_onset_mps, v_decay_mps: the speeds V at those times, m/s (NaN where never).
        above_at_end: True where |psi - psi_eq| still exceeds the threshold at the last sample (the
            shimmy had not decayed: `t_decay_s` is then the end of the run).
        status: status code per run (index into `STATUS_NAMES`), shape (P, R, S).
        t_end_s: time at which each solve stopped, s.
        num_steps: solver steps per run.
        settings: the run's settings (tolerances, grid, runway, seed, ...).
        compile_s, run_s: wall times of compilation (0 when reused; NaN on several devices, where each
            device compiles on its first chunk) and of the solves, s.
        chunks_computed, chunks_reused: chunks solved by this call and read back from `out_dir`.
    """

    model: str
    ts: np.ndarray
    speed_mps: np.ndarray
    distance_m: np.ndarray
    ys: np.ndarray
    kept: tuple
    state_names: tuple
    state_units: tuple
    decel_mps2: np.ndarray
    threshold_rad: float
    psi_eq_rad: np.ndarray
    max_amplitude_rad: np.ndarray
    t_onset_s: np.ndarray
    t_decay_s: np.ndarray
    v_onset_mps: np.ndarray
    v_decay_mps: np.ndarray
    above_at_end: np.ndarray
    status: np.ndarray
    t_end_s: np.ndarray
    num_steps: np.ndarray
    settings: dict
    compile_s: float = float("nan")
    run_s: float = float("nan")
    chunks_computed: int = 0
    chunks_reused: int = 0

    @property
    def angle(self) -> np.ndarray:
        """psi (the model's shimmy angle) of every kept run, rad, shape (K, n_save), in the order of `kept`."""
        return self.ys[..., self.state_names.index(self.settings["angle"])]

    def history(self, p: int = 0, r: int = 0, s: int = 0) -> np.ndarray:
        """The states of run (profile p, realisation r, parameter set s), shape (n_save, n_states).

        Raises:
            ArgumentError: when that run's history was not kept (`rollout(keep=...)`).
        """
        index = (int(p), int(r), int(s))
        if index not in self.kept:
            raise ArgumentError("keep", self.settings.get("keep"), f"a keep that includes the run {index}",
                                f"the histories kept are those of {list(self.kept)[:8]}"
                                f"{' ...' if len(self.kept) > 8 else ''}")
        return self.ys[self.kept.index(index)]

    def angle_history(self, p: int = 0, r: int = 0, s: int = 0) -> np.ndarray:
        """psi of run (p, r, s), rad, shape (n_save,) (`history`)."""
        return self.history(p, r, s)[:, self.state_names.index(self.settings["angle"])]

    @property
    def ok(self) -> bool:
        return bool(np.all(self.status == 0))

    def runs(self) -> list[dict]:
        """One dict per run (profile-major, then realisation, then parameter set), NaN for missing values."""
        out = []
        P, R, S = self.status.shape
        for i in range(P):
            for r in range(R):
                for s in range(S):
                    out.append({
                        "decel_mps2": float(self.decel_mps2[i]),
                        "max_amplitude_rad": float(self.max_amplitude_rad[i, r, s]),
                        "t_onset_s": float(self.t_onset_s[i, r, s]),
                        "t_decay_s": float(self.t_decay_s[i, r, s]),
                        "v_onset_mps": float(self.v_onset_mps[i, r, s]),
                        "v_decay_mps": float(self.v_decay_mps[i, r, s]),
                        "status": STATUS_NAMES[int(self.status[i, r, s])],
                    })
        return out

    def to_csv(self, path: str | Path) -> Path:
        """The time history: t, then V and x of each profile, then psi of each kept run (p, r, s) as columns."""
        path = Path(path)
        P = self.status.shape[0]
        psi = self.angle
        with path.open("w", newline="", encoding="utf-8") as fh:
            w = csv.writer(fh)
            head = ["t [s]"] + [f"V[{i}] [m/s]" for i in range(P)] + [f"x[{i}] [m]" for i in range(P)]
            head += [f"psi[{i},{r},{s}] [rad]" for i, r, s in self.kept]
            w.writerow(head)
            cols = [self.ts] + list(self.speed_mps) + list(self.distance_m) + list(psi)
            for row in np.column_stack(cols):
                w.writerow([repr(float(v)) for v in row])
        return path

    def _label(self, i: int) -> str:
        """The profile in words: a deceleration, a take-off run's acceleration, or a tabulated V(t)."""
        a = float(self.decel_mps2[i])
        if not math.isfinite(a):
            return "speed profile" + (f" {i}" if self.decel_mps2.size > 1 else "")
        return f"accel {-a:.4g} m/s^2" if a < 0 else f"decel {a:.4g} m/s^2"

    def summary(self) -> str:
        lines = []
        at_end = np.asarray(self.above_at_end).reshape(-1)
        for n, (run, idx) in enumerate(zip(self.runs(), np.ndindex(self.status.shape))):
            def f(v, unit, scale=1.0):
                return "never" if not math.isfinite(v) else f"{v * scale:.4g} {unit}"
            decay = ("none: still above the threshold at the end" if at_end[n] else
                     f"{f(run['t_decay_s'], 's')} at {f(run['v_decay_mps'], 'km/h', 3.6)}")
            lines.append(f"{self._label(idx[0])}: max|psi| {f(run['max_amplitude_rad'], 'rad')}, "
                         f"onset {f(run['t_onset_s'], 's')} at {f(run['v_onset_mps'], 'km/h', 3.6)}, "
                         f"decay {decay}, status {run['status']}")
        lines.append(f"compile {self.compile_s:.3g} s, run {self.run_s:.3g} s")
        return "\n".join(lines)


def status_messages(result: RolloutResult) -> list[str]:
    """The message of each failed run's status."""
    return [STATUS_MESSAGES[int(s)] for s in np.unique(result.status) if s != 0]
