"""Ahead-of-time compilation with one cache, so that compile and run times can be reported apart.

Entry points compile their jitted core explicitly (`.lower(...).compile()`) to time the
compilation; without a cache every call would compile again. `compiled_for` keys the
executable on the jitted function, the arguments' tree structure (static fields included),
the shapes and dtypes of array leaves and the values of the other (static) leaves. `cached` is
the same cache for programs with a key of their own (the sweep's chunk programs, keyed by their
lane layout and devices), and `structure` the key of a pytree's structure and leaf shapes.
"""

from __future__ import annotations

import time

import jax
import numpy as np

__all__ = ["cached", "compiled_for", "structure"]

_CACHE: dict = {}


def _key(fn, args, kwargs):
    leaves, treedef = jax.tree_util.tree_flatten((args, kwargs))
    return (fn, treedef, tuple((tuple(x.shape), str(x.dtype), getattr(x, "sharding", None)) if hasattr(x, "dtype")
                               else x for x in leaves))


def structure(obj) -> tuple:
    """A hashable key of a pytree's structure (static fields included) and its leaves' shapes and dtypes."""
    leaves, treedef = jax.tree_util.tree_flatten(obj)
    return treedef, tuple((np.shape(x), str(getattr(x, "dtype", type(x)))) for x in leaves)


def cached(key, build):
    """The executable cached under `key`, or `build()`'s, timed and cached (None: not cacheable).

    Args:
        key: a hashable key, or None to build without caching.
        build: a function returning a compiled executable.

    Returns:
        (executable, compile time in s): 0.0 when it came from the cache.
    """
    hit = None if key is None else _CACHE.get(key)
    if hit is not None:
        return hit, 0.0
    t0 = time.perf_counter()
    compiled = build()
    elapsed = time.perf_counter() - t0
    if key is not None:
        _CACHE[key] = compiled
    return compiled, elapsed


def compiled_for(fn, *args, **kwargs):
    """The compiled executable of `fn` (an `eqx.filter_jit` or `jax.jit` function) for these arguments.

    Returns:
        (executable, compile time in s): 0.0 when it came from the cache.
    """
    try:
        key = _key(fn, args, kwargs)
        hash(key)
    except TypeError:  # an unhashable static leaf: compile without caching
        key = None
    return cached(key, lambda: fn.lower(*args, **kwargs).compile())
