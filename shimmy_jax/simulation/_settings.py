"""Run settings: the times, initial displacement and tolerances every solve of a run takes, in one object.

`simulate`, `sweep`, `rollout`, `peak_gradient`, `amplitude` and `amplitude_gradients` take
`settings=RunSettings(...)` beside their own keyword arguments of the same names. A keyword given
to the call wins over the settings, and a field left None takes the entry point's own default (a
sweep runs 3 s at rtol 1e-6, one simulated run 5 s at rtol 1e-8, a rollout until its profile
stops), so one `RunSettings` can serve several calls. `AmplitudeSettings` is one amplitude
measurement's settings with every value filled in (and the measure), which the gradients hold as
a static argument; the entry points take it wherever they take a `RunSettings`.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .._checks import check_arg, check_tolerances
from .._errors import ArgumentError
from .._json import JsonResult
from ._metrics import window_grid
from ._solve import default_max_steps

__all__ = ["AmplitudeSettings", "MEASURES", "RunSettings", "resolve_settings"]

MEASURES = ("smooth", "steady")
"""The amplitude measures: sqrt(2) x RMS ("smooth") or the peak with parabolic refinement ("steady")."""


@dataclasses.dataclass(frozen=True)
class RunSettings(JsonResult):
    """How a run is solved and measured. Every field None means "the entry point's default".

    Each entry point checks the fields it uses, with the same messages as its keyword arguments,
    and ignores the others (`simulate` has no amplitude window, a sweep saves no time series).

    Attributes:
        t_final: length of the run, s.
        window: final window over which amplitudes are measured, s.
        dt_sample: spacing of the samples in the window, s.
        dt_save: spacing of the saved time series, s.
        psi0: initial displacement of the shimmy angle from equilibrium, rad.
        rtol, atol: tolerances of the Dopri5 PID step-size controller.
        max_steps: solver step limit (None: grows with t_final and rtol).

    Examples:
        >>> import shimmy_jax as sj
        >>> quick = sj.RunSettings(t_final=1.0, window=0.5, rtol=1e-7)
        >>> quick.replace(t_final=2.0).t_final, quick.atol is None  # None: each entry point's default
        (2.0, True)
        >>> sj.AmplitudeSettings.of(quick).atol  # the gradients' default filled in
        1e-10
    """

    t_final: float | None = None
    window: float | None = None
    dt_sample: float | None = None
    dt_save: float | None = None
    psi0: float | None = None
    rtol: float | None = None
    atol: float | None = None
    max_steps: int | None = None

    def replace(self, **changes) -> RunSettings:
        """A copy with some fields changed."""
        return dataclasses.replace(self, **changes)


@dataclasses.dataclass(frozen=True)
class AmplitudeSettings(JsonResult):
    """How one amplitude is measured, every value filled in (static in the gradients: a change recompiles).

    `amplitude` and `amplitude_gradients` also take a `RunSettings`, whose None fields get the
    defaults below (tighter tolerances than a sweep's: gradients need them); `simulate`, `sweep`
    and `rollout` take an `AmplitudeSettings` like a `RunSettings`.

    Attributes:
        t_final: length of the run, s.
        window: final window over which the amplitude is taken, s.
        dt_sample: spacing of the samples in the window, s.
        measure: "smooth" (sqrt(2) RMS) or "steady" (peak with parabolic refinement).
        psi0: initial displacement of the shimmy angle, rad (one number).
        rtol, atol: tolerances of the Dopri5 PID controller.
        max_steps: solver step limit (None: `default_max_steps(t_final, rtol)`).
    """

    t_final: float = 3.0
    window: float = 1.0
    dt_sample: float = 5e-4
    measure: str = "smooth"
    psi0: float = 1e-3
    rtol: float = 1e-8
    atol: float = 1e-10
    max_steps: int | None = None

    def __post_init__(self):
        if self.measure not in MEASURES:
            raise ArgumentError("measure", self.measure, " or ".join(MEASURES))
        window_grid(self.t_final, self.window, self.dt_sample)  # checks the three times
        check_arg("psi0", self.psi0, "real", "rad")
        if np.ndim(self.psi0) != 0:
            raise ArgumentError("psi0", self.psi0, "one number, rad (a disturbance axis is a sweep's)")
        check_tolerances(self.rtol, self.atol)
        if self.max_steps is not None and (int(self.max_steps) != self.max_steps or self.max_steps < 1):
            raise ArgumentError("max_steps", self.max_steps, "an integer >= 1")

    @classmethod
    def of(cls, settings, base: AmplitudeSettings | None = None) -> AmplitudeSettings:
        """`settings` as `AmplitudeSettings`: an `AmplitudeSettings` as it is; a `RunSettings`'s fields
        that are not None over `base` (default `AmplitudeSettings()`); None gives `base`."""
        base = cls() if base is None else base
        if settings is None:
            return base
        if isinstance(settings, cls):
            return settings
        if not isinstance(settings, RunSettings):
            raise ArgumentError("settings", type(settings).__name__, "a RunSettings or AmplitudeSettings (or None)")
        given = {f.name: getattr(settings, f.name) for f in dataclasses.fields(cls)
                 if getattr(settings, f.name, None) is not None}
        return dataclasses.replace(base, **given)

    @property
    def save_times(self) -> np.ndarray:
        """0 followed by the window's sample grid, s."""
        return np.concatenate([[0.0], window_grid(self.t_final, self.window, self.dt_sample)])

    @property
    def steps(self) -> int:
        return default_max_steps(self.t_final, self.rtol) if self.max_steps is None else int(self.max_steps)



def resolve_settings(settings: RunSettings | None, defaults: dict, **given) -> tuple:
    """The values of `defaults`' keys: a keyword in `given` (not None), else `settings`, else the default.

    Args:
        settings: a `RunSettings`, an `AmplitudeSettings` (it has no `dt_save`) or None.
        defaults: the entry point's defaults by field name, in the order of the returned tuple.
        **given: the entry point's keyword arguments of the same names (None: not given).

    Raises:
        ArgumentError: when `settings` is not a `RunSettings`.
    """
    if settings is not None and not isinstance(settings, (RunSettings, AmplitudeSettings)):
        raise ArgumentError("settings", type(settings).__name__, "a RunSettings or AmplitudeSettings (or None)")
    values = []
    for key, default in defaults.items():
        value = given.get(key)
        if value is None and settings is not None:
            value = getattr(settings, key, None)
        values.append(default if value is None else value)
    return tuple(values)
