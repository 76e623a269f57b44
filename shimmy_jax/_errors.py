"""Exceptions raised by shimmy_jax.

Every error a user can cause with bad input derives from `ShimmyError`, so that
the command line can print it as one clear line instead of a traceback.
"""

from __future__ import annotations


class ShimmyError(Exception):
    """Base class of all errors that shimmy_jax raises on purpose."""


class ParameterError(ShimmyError, ValueError):
    """A parameter key or value was refused.

    Attributes:
        key: the parameter (or argument) name that was refused.
        value: the value that was given.
        accepted: a human-readable description of the accepted values.
    """

    def __init__(self, key: str, value, accepted: str, reason: str | None = None, message: str | None = None):
        self.key = key
        self.value = value
        self.accepted = accepted
        self.reason = reason
        why = f" ({reason})" if reason else ""
        super().__init__(message or f"{key} = {value!r} is not accepted{why}; accepted: {accepted}")


class ArgumentError(ParameterError):
    """A run argument (speed, tolerance, time grid, ...) was refused."""


class SolverFailure(ShimmyError, RuntimeError):
    """A differential-equation solve did not reach its final time.

    Attributes:
        result: the `SimulationResult` holding what was computed before the failure,
            with its `status` and `message`.
    """

    def __init__(self, result):
        self.result = result
        super().__init__(
            f"solve failed at t = {result.t_failed:.6g} s with status "
            f"'{result.status}': {result.message}"
        )


class SweepInterrupted(KeyboardInterrupt):
    """A sweep stopped by SIGINT: the finished chunks are kept (in `out_dir`, if one was given).

    Attributes:
        finished: chunks finished (and saved).
        total: chunks of the sweep.
    """

    def __init__(self, message: str, finished: int = 0, total: int = 0):
        super().__init__(message)
        self.finished, self.total = finished, total


class Terminated(BaseException):
    """Raised by the command line's SIGTERM handler, so that a terminated command ends like an interrupted one."""
