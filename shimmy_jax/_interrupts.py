"""Prompt interrupts: SIGINT and SIGTERM honoured within a fraction of a second, even while XLA computes.

XLA:CPU runs a computation on the calling thread, so a Python signal handler runs only when the
computation returns, which for one chunk of a long sweep can be a minute. `call` runs the computation
on a helper thread and waits for it in short slices, so the main thread handles a signal at once; the
computation left running is abandoned (the command line then ends its process without waiting for it).

The command line installs `on_signal` for SIGINT and SIGTERM (`install`). It records the signal
before raising, so that an interrupt swallowed by code in between (a library that catches
`BaseException`) is raised again at the next `check` or `call`, and the command still ends as
interrupted. A signal that arrives inside a garbage-collection callback or a finaliser (JAX's
`_xla_gc_callback`, say) raises where Python cannot propagate it and prints "Exception ignored"
with a traceback: while a signal is recorded, `install`'s hook for unraisable exceptions drops
that report for the interrupt itself (it is raised again at the next `check` or `call`) and passes
every other one on.
"""

from __future__ import annotations

import signal
import sys
import threading

import jax

from ._errors import Terminated

__all__ = ["call", "check", "install", "pending"]

_POLL_S = 0.05
_pending: list[int] = []


def pending() -> int | None:
    """The signal received since `install` (SIGINT or SIGTERM), or None."""
    return _pending[0] if _pending else None


def _raise(signum: int):
    if signum == signal.SIGTERM:
        raise Terminated()
    raise KeyboardInterrupt()


def on_signal(signum, frame):
    """The command line's handler of SIGINT and SIGTERM: records the signal and raises."""
    if not _pending:
        _pending.append(signum)
    _raise(signum)


def install():
    """Installs `on_signal` for SIGINT and SIGTERM; returns a function that restores the previous handlers.

    Outside the main thread (where handlers cannot be installed) it installs nothing.
    """
    _pending.clear()
    try:
        previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    except ValueError:  # not the main thread
        return lambda: None
    previous_hook = sys.unraisablehook

    def unraisable(info):
        if _pending and isinstance(info.exc_value, (KeyboardInterrupt, Terminated)):
            return  # our own interrupt, recorded: raised again at the next check or call
        previous_hook(info)

    sys.unraisablehook = unraisable

    def restore():
        for s, handler in previous.items():
            signal.signal(s, handler)
        sys.unraisablehook = previous_hook

    return restore


def check() -> None:
    """Raises the interrupt recorded by `on_signal` again (KeyboardInterrupt, or Terminated for SIGTERM)."""
    if _pending:
        _raise(_pending[0])


def call(fn, *args, **kwargs):
    """`jax.block_until_ready(fn(*args, **kwargs))`, computed on a helper thread while this one waits.

    The wait is in slices of 50 ms, so SIGINT or SIGTERM raise here within that time; the
    abandoned computation runs on to its end on its daemon thread. Exceptions of `fn` are
    raised here.
    """
    check()
    box: dict = {}

    def work():
        try:
            box["out"] = jax.block_until_ready(fn(*args, **kwargs))
        except BaseException as exc:  # handed to the waiting thread
            box["exc"] = exc

    worker = threading.Thread(target=work, name="shimmy-jax-compute", daemon=True)
    worker.start()
    while worker.is_alive():
        worker.join(_POLL_S)
        check()
    if "exc" in box:
        raise box["exc"]
    return box["out"]
