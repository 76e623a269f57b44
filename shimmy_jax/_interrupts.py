"""Prompt interrupts: SIGINT and SIGTERM honoured within a fraction of a second, even while XLA computes.

XLA:CPU runs a computation on the calling thread, so a Python signal handler runs only when the
computation returns, which for one chunk of a long sweep can be a minute. `call` runs the computation
on a helper thread and waits for it in short slices, so the main thread handles a signal at once; the
computation left running is abandoned (the command line then ends its process without waiting for it).

The command line runs each command itself on a helper thread (`run_command`) and waits for it in the
same slices, so that a signal is honoured at once even where the command compiles or computes
outside `call` (XLA compiles on the calling thread too, for seconds); the command gets a moment to
stop at its own next check, so that its exception (which says what it saved) is the one raised.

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

__all__ = ["call", "check", "install", "pending", "run_command"]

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


_COMPUTING = threading.Lock()
"""Held by the helper thread of `call` while it computes: computations started by `call` run one at a time.

Two threads computing at once (a user's threads, or a computation started while an abandoned one still
runs) can hang XLA:CPU for ever, every thread idle inside the computations: two threads of `critical_speeds`
on 1 or 2 CPU devices hung in 3 of 3 processes, and finished in 4 s with the computations taken in turn
(`tests/cli/test_interrupts.py`)."""


def _computed(fn, args, kwargs):
    with _COMPUTING:
        return jax.block_until_ready(fn(*args, **kwargs))


def call(fn, *args, **kwargs):
    """`jax.block_until_ready(fn(*args, **kwargs))`, computed on a helper thread while this one waits.

    The wait is in slices of 50 ms, so SIGINT or SIGTERM raise here within that time; the
    abandoned computation runs on to its end on its daemon thread, and the next `call` waits for
    it (`_COMPUTING`: one computation at a time). Exceptions of `fn` are raised here.
    """
    check()
    box, done = _start(lambda: _computed(fn, args, kwargs), "shimmy-jax-compute")
    while not done.wait(_POLL_S):
        check()
    check()
    if "exc" in box:
        raise box["exc"]
    return box["out"]


GRACE_S = 1.0
"""After a signal, how long `run_command` waits for the command to stop at its own next check."""


def run_command(fn, *args):
    """`fn(*args)` on a helper thread while this (the main) thread waits in slices of 50 ms.

    On SIGINT or SIGTERM the command has `GRACE_S` to stop by itself (at its next `check` or
    `call`, raising its own interrupt: a sweep's says which chunks it saved); that exception is raised
    here, or else the signal's own. The command, if still running, is abandoned on its daemon thread.
    Exceptions of `fn` are raised here.
    """
    box, done = _start(lambda: fn(*args), "shimmy-jax-command")
    try:
        while not done.wait(_POLL_S):
            pass
    except (KeyboardInterrupt, Terminated):
        done.wait(GRACE_S)
        if isinstance(box.get("exc"), (KeyboardInterrupt, Terminated)):
            raise box["exc"] from None
        raise
    if "exc" in box:
        raise box["exc"]
    return box.get("out")


def _start(fn, name: str):
    """Runs `fn()` on a daemon thread; returns the box its result or exception lands in, and the event set
    when it has. (Waiting on an event, not on `Thread.join`: a join interrupted by a signal handler's
    exception while the thread runs marks the thread as stopped in Python 3.11, so a later join would not
    wait.)"""
    box: dict = {}
    done = threading.Event()

    def work():
        try:
            box["out"] = fn()
        except BaseException as exc:  # handed to the waiting thread
            box["exc"] = exc
        finally:
            done.set()

    threading.Thread(target=work, name=name, daemon=True).start()
    return box, done
