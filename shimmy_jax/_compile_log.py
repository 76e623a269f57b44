"""Counting and timing JAX's compilations per kernel, from `jax.monitoring`'s compile events.

`record()` is a context manager: every XLA compilation (and persistent-cache load) that JAX runs
inside it is counted with its kernel's name and seconds, as are tracing and lowering to MLIR.
The report of `shimmy-jax reproduce` gives each study its compile time next to its wall time, and
`benchmarks/bench_compile.py` prints the table per kernel. Recording costs nothing when no
`record()` is open (one listener, registered once, that finds no open log).
"""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import threading

__all__ = ["CompileLog", "record"]

_EVENTS = {
    "/jax/core/compile/backend_compile_duration": "compile",
    "/jax/core/compile/jaxpr_trace_duration": "trace",
    "/jax/core/compile/jaxpr_to_mlir_module_duration": "lower",
}
_OPEN: list[CompileLog] = []
_LOCK = threading.Lock()
_REGISTERED = False


@dataclasses.dataclass(eq=False)  # open logs are told apart by identity (they may hold the same events)
class CompileLog:
    """Compilations seen while a `record()` was open.

    Attributes:
        events: per phase ("compile", "trace", "lower"), a list of (kernel name, seconds) in order.
    """

    events: dict = dataclasses.field(default_factory=lambda: {phase: [] for phase in _EVENTS.values()})

    def seconds(self, phase: str = "compile") -> float:
        """Total seconds of one phase ("compile": XLA, "trace", "lower")."""
        return float(sum(s for _, s in self.events[phase]))

    def count(self, phase: str = "compile") -> int:
        """Number of events of one phase (compilations for "compile")."""
        return len(self.events[phase])

    def by_kernel(self, phase: str = "compile") -> list[tuple[str, int, float]]:
        """(kernel, count, seconds) of one phase, the most expensive first."""
        n, total = collections.Counter(), collections.Counter()
        for name, s in self.events[phase]:
            n[name] += 1
            total[name] += s
        return [(name, n[name], total[name]) for name, _ in total.most_common()]


def _listener(event: str, duration: float, **kwargs) -> None:
    phase = _EVENTS.get(event)
    if phase is None or not _OPEN:
        return
    name = str(kwargs.get("fun_name", "?"))
    with _LOCK:
        for log in _OPEN:
            log.events[phase].append((name, float(duration)))


@contextlib.contextmanager
def record():
    """Records JAX's compilations (any thread) until the block ends; yields the `CompileLog`."""
    global _REGISTERED
    import jax

    with _LOCK:
        if not _REGISTERED:
            jax.monitoring.register_event_duration_secs_listener(_listener)
            _REGISTERED = True
        log = CompileLog()
        _OPEN.append(log)
    try:
        yield log
    finally:
        with _LOCK:
            _OPEN.remove(log)
