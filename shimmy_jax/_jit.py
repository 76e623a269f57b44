"""Ahead-of-time compilation with one cache, so that compile and run times can be reported apart.

Entry points compile their jitted core explicitly (`.lower(...).compile()`) to time the
compilation; without a cache every call would compile again. `compiled_for` keys the
executable on the jitted function, the arguments' tree structure (static fields included),
the shapes and dtypes of array leaves and the values of the other (static) leaves. `cached` is
the same cache for programs with a key of their own (the sweep's chunk programs, keyed by their
lane layout and devices), and `structure` the key of a pytree's structure and leaf shapes.

JAX's persistent compilation cache does not keep a program with a host callback (its key holds the
callback's address), so a second run compiles such a program again. Diffrax checks its save times
with `eqx.error_if`, which is a host callback when the times are traced; `checks_without_callbacks`
traces a solve whose inputs are valid by construction with those checks as NaN substitutions
instead, so that its program is kept.

Compile time is user time, so a batched kernel sees only a few fixed batch sizes: `in_buckets`
cuts a batch into pieces of a kernel's largest bucket and pads the last (or only) piece with
copies of its last entry to the smallest bucket that holds it, so that a command compiles each
kernel once per model and bucket whatever the sizes of the batches it meets. Every entry is
computed on its own (the kernels vmap over the batch), so padding changes no result.

Kernels whose run time goes to LAPACK (eigenvalues, linear solves) and small glue around it, the
critical speeds, loci, maps, Lyapunov coefficients and the Hopf-curve kernels, abscissa grids, the
damper's objective and the risk surrogate, are marked `compiled_lightly`: they are compiled with
LLVM's optimisation off (XLA's own optimisation of the program still runs), which took a quarter to
two fifths off their compile time and left their run time within the noise (docs/performance.md).
Integrators, whose run time is XLA's own loops, keep the default.
"""

from __future__ import annotations

import contextlib
import threading
import time

import jax
import numpy as np

from . import _exported

__all__ = ["bucket", "cached", "call_compiled", "checks_without_callbacks", "compiled_for", "compiled_lightly",
           "in_buckets", "structure"]

_CACHE: dict = {}

LIGHT_OPTIONS = {"xla_backend_optimization_level": 0}
"""XLA compile options of the kernels marked `compiled_lightly`: LLVM's optimisation level 0."""
_LIGHT: list = []  # the kernels marked `compiled_lightly`


def compiled_lightly(fn):
    """Marks the jitted kernel `fn` to be compiled by `compiled_for` with `LIGHT_OPTIONS`; returns `fn`.

    For a kernel whose run time goes to library calls (LAPACK) rather than to code XLA generates, so that
    LLVM's optimisation costs compile time and buys no run time. JAX's persistent cache keys executables
    on the compile options too, so such a kernel never shares an executable with a default compilation.
    """
    _LIGHT.append(fn)
    return fn


def compile_options(fn) -> dict | None:
    """The XLA compile options `compiled_for` uses for `fn` (None: JAX's defaults)."""
    return dict(LIGHT_OPTIONS) if any(fn is k for k in _LIGHT) else None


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

    Where JAX's persistent cache is on, the program is kept exported across runs (`_exported`), so a
    later process compiles it, from JAX's cache, without tracing it again.

    Returns:
        (executable, compile time in s): 0.0 when it came from the cache.
    """
    try:
        key = _key(fn, args, kwargs)
        hash(key)
    except TypeError:  # an unhashable static leaf: compile without caching
        key = None

    def build():
        options = compile_options(fn)
        exported = _exported.compile_exported(fn, args, kwargs, _CHECKS.depth > 0, options)
        return exported if exported is not None else fn.lower(*args, **kwargs).compile(compiler_options=options)

    return cached(key, build)


def call_compiled(fn, *args, **kwargs):
    """`fn(*args, **kwargs)` through `compiled_for`: for a kernel called directly, so that a warm run takes its
    program from the cache of exported programs instead of tracing it."""
    return compiled_for(fn, *args, **kwargs)[0](*args, **kwargs)


class _Checks(threading.local):
    depth = 0  # open `checks_without_callbacks` blocks in this thread


_CHECKS = _Checks()
_INSTALLED = False  # the dispatcher in equinox's place


def _install_dispatch():
    """Puts a dispatching check in place of equinox's jitted one, once per process: in a thread with an open
    block it calls a jitted copy of equinox's check of its own with `on_error="nan"`, elsewhere equinox's.
    Returns False where equinox's layout is not the expected one (nothing installed)."""
    global _INSTALLED
    if _INSTALLED:
        return True
    import equinox as eqx
    import equinox._errors as eqx_errors

    original = getattr(eqx_errors, "branched_error_if_impl_jit", None)
    impl = getattr(eqx_errors, "branched_error_if_impl", None)
    if original is None or impl is None:
        return False

    def nan_checks(*args, **kwargs):  # a function of its own: equinox keys its traces on the function
        return impl(*args, **kwargs)

    ours = eqx.filter_jit(nan_checks)

    def dispatch(x, pred, index, msgs, *, on_error):
        if _CHECKS.depth > 0:
            return ours(x, pred, index, msgs, on_error="nan" if on_error == "default" else on_error)
        return original(x, pred, index, msgs, on_error=on_error)

    eqx_errors.branched_error_if_impl_jit = dispatch
    _INSTALLED = True
    return True


@contextlib.contextmanager
def checks_without_callbacks():
    """While tracing inside this block (in this thread), equinox's runtime checks (`eqx.error_if`) substitute
    NaN for their value when they fail instead of raising from a host callback (`on_error="nan"`).

    For solves whose checked inputs are valid by construction, with `throw=False` and their failures read
    from the result code: diffrax's save-time checks ("saveat.ts must be increasing", "... between t0 and
    t1") on save times built by shimmy_jax, and the sign check of a resumed segment's `dt0`. The program
    then holds no host callback and JAX's persistent cache keeps it (`tests/test_cacheable.py`).

    The NaN checks are traced by a jitted copy of equinox's check of their own, so they never share a
    trace with a check outside the block (equinox keeps one per argument shapes), and other threads and
    code outside the block keep equinox's checks as they are. A reverse-mode pass traced after the block
    has its callbacks back (it is then not cached; no shimmy_jax solve in a block is differentiated in
    reverse mode). Where equinox's module layout is not the expected one, nothing changes and the checks
    stay callbacks.
    """
    if not _install_dispatch():
        yield
        return
    _CHECKS.depth += 1
    try:
        yield
    finally:
        _CHECKS.depth -= 1


def bucket(n: int, sizes: tuple[int, ...]) -> int:
    """The smallest of `sizes` (increasing) that holds `n` entries, else the largest."""
    for size in sizes:
        if n <= size:
            return size
    return sizes[-1]


def in_buckets(call, batched, sizes: tuple[int, ...]):
    """`call(piece)` on pieces of a batch of fixed bucket sizes; the outputs joined and cut to the batch.

    Args:
        call: a function of one piece (a pytree like `batched`) returning a pytree of arrays whose
            leading axis is the piece's.
        batched: a pytree of arrays sharing a leading axis of n >= 1 entries.
        sizes: the kernel's bucket sizes, increasing. A batch larger than the largest is cut into
            pieces of the largest; the last piece, or a smaller batch, is padded with copies of its
            last entry to the smallest size that holds it.

    Returns:
        `call`'s outputs as NumPy arrays with a leading axis of n.
    """
    n = int(np.shape(jax.tree_util.tree_leaves(batched)[0])[0])
    step = bucket(n, sizes)
    outs = []
    for start in range(0, n, step):
        stop = min(start + step, n)
        sel = np.minimum(np.arange(start, start + bucket(stop - start, sizes)), stop - 1)
        out = call(jax.tree_util.tree_map(lambda a, sel=sel: np.asarray(a)[sel], batched))
        outs.append(jax.tree_util.tree_map(lambda x, m=stop - start: np.asarray(x)[:m], out))
    if len(outs) == 1:
        return outs[0]
    return jax.tree_util.tree_map(lambda *xs: np.concatenate(xs), *outs)
