"""Ahead-of-time compilation with a cache, so that compile and run times can be reported apart.

Entry points compile their jitted core explicitly (`.lower(...).compile()`) to time the
compilation; without a cache every call would compile again. `compiled_for` keys the
executable on the jitted function, the arguments' tree structure (static fields included),
the shapes and dtypes of array leaves and the values of the other (static) leaves.
"""

from __future__ import annotations

import time

import jax

__all__ = ["compiled_for"]

_CACHE: dict = {}


def _key(fn, args, kwargs):
    leaves, treedef = jax.tree_util.tree_flatten((args, kwargs))
    return (fn, treedef, tuple((tuple(x.shape), str(x.dtype), getattr(x, "sharding", None)) if hasattr(x, "dtype")
                               else x for x in leaves))


def compiled_for(fn, *args, **kwargs):
    """The compiled executable of `fn` (an `eqx.filter_jit` or `jax.jit` function) for these arguments.

    Returns:
        (executable, compile time in s): 0.0 when it came from the cache.
    """
    try:
        key = _key(fn, args, kwargs)
        hit = _CACHE.get(key)
    except TypeError:  # an unhashable static leaf: compile without caching
        key, hit = None, None
    if hit is not None:
        return hit, 0.0
    t0 = time.perf_counter()
    compiled = fn.lower(*args, **kwargs).compile()
    elapsed = time.perf_counter() - t0
    if key is not None:
        _CACHE[key] = compiled
    return compiled, elapsed
