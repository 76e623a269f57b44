"""Run settings: the times, initial displacement and tolerances every solve of a run takes, in one object.

`simulate`, `sweep`, `rollout`, `peak_gradient`, `amplitude` and `amplitude_gradients` take
`settings=RunSettings(...)` beside their own keyword arguments of the same names. A keyword given
to the call wins over the settings, and a field left None takes the entry point's own default (a
sweep runs 3 s at rtol 1e-6, one simulated run 5 s at rtol 1e-8, a rollout until its profile
stops), so one `RunSettings` can serve several calls.
"""

from __future__ import annotations

import dataclasses

from .._errors import ArgumentError

__all__ = ["RunSettings", "resolve_settings"]


@dataclasses.dataclass(frozen=True)
class RunSettings:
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

    def to_json_dict(self) -> dict:
        """The fields, None where the entry point's default applies."""
        return dataclasses.asdict(self)


def resolve_settings(settings: RunSettings | None, defaults: dict, **given) -> tuple:
    """The values of `defaults`' keys: a keyword in `given` (not None), else `settings`, else the default.

    Args:
        settings: a `RunSettings` or None.
        defaults: the entry point's defaults by field name, in the order of the returned tuple.
        **given: the entry point's keyword arguments of the same names (None: not given).

    Raises:
        ArgumentError: when `settings` is not a `RunSettings`.
    """
    if settings is not None and not isinstance(settings, RunSettings):
        raise ArgumentError("settings", type(settings).__name__, "a RunSettings (or None)")
    values = []
    for key, default in defaults.items():
        value = given.get(key)
        if value is None and settings is not None:
            value = getattr(settings, key)
        values.append(default if value is None else value)
    return tuple(values)
