"""The one XLA:CPU setting shimmy_jax changes: the concurrency-optimised HLO scheduler is off.

With it on (XLA's default), XLA:CPU can hang for ever inside one call, with every thread
idle: measured on this project's damper-tuning objective (a vmap over 60 speeds and 5 loads
of the gradient of `eigvals` of a `jacfwd`), where 14 of 14 processes deadlocked (those
timed, within 20 calls of the same compiled function); off, 3 processes ran 500 calls each without one.
The flag only changes the order in which independent operations are scheduled; results
are unchanged.

XLA reads `XLA_FLAGS` once, when the CPU backend starts, so the flag is added to the
environment at import, before shimmy_jax builds an array. A user's own setting of the flag
(either value) is left as it is. If the backend was started before shimmy_jax was imported,
the flag cannot take effect any more, and a warning says so.
"""

import os
import warnings

FLAG = "--xla_cpu_enable_concurrency_optimized_scheduler=false"
_NAME = FLAG.split("=")[0]


def apply() -> bool:
    """Add `FLAG` to `XLA_FLAGS` unless the user set it. Returns whether the flag was added."""
    flags = os.environ.get("XLA_FLAGS", "")
    if _NAME in flags:
        return False
    try:
        from jax._src.xla_bridge import backends_are_initialized

        started = backends_are_initialized()
    except (ImportError, AttributeError):  # pragma: no cover - a JAX without the helper
        started = False
    os.environ["XLA_FLAGS"] = f"{flags} {FLAG}".strip()
    if started:
        warnings.warn(
            "JAX's CPU backend was started before shimmy_jax was imported, so the XLA flag "
            f"{FLAG} (it avoids a hang of XLA:CPU in batched eigen-analyses) does not apply to "
            f"this process: import shimmy_jax first, or set XLA_FLAGS='{FLAG}' before starting Python",
            RuntimeWarning, stacklevel=3)
    return True
