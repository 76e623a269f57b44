"""A persistent cache of traced and lowered programs, so that a warm run skips tracing them.

JAX's persistent compilation cache keys an executable on the lowered program, so every run traces
and lowers each kernel before it can find its executable there: in a warm `reproduce --quick`
that is a third of the wall time (docs/performance.md). For the kernels compiled through
`_jit.compiled_for`, this module keeps the lowered program itself (`jax.export`, serialised) in
the folder `exported/` of JAX's cache directory, under a key of everything the trace depends on:

* the package's own files (every file of `shimmy_jax`, by content) and the versions of Python,
  jax, jaxlib, equinox, diffrax, optimistix, lineax and numpy;
* JAX's settings (all but those of caching, logging and dumps), the backend, and the environment
  variables equinox and JAX read (`EQX_*`, `JAX_*`: `EQX_ON_ERROR` changes how checks are traced);
* the kernel (module and name), the arguments' tree structure with its static fields, the values
  of the static arguments, and the shape, dtype, weak type and placement of every array argument;
* whether runtime checks are traced as NaN substitutions (`_jit.checks_without_callbacks`).

A program is kept only where that key names it completely: a function defined at module level in
`shimmy_jax` and jitted there, arguments whose types all come from shimmy_jax or those libraries (a
model subclass defined in a user's script is never kept: its source is not in the key), static
values with a complete, stable text form (no memory address, no array, no class), and outputs
that are arrays in tuples, lists, dicts and named tuples. The package's files are read when this
module is imported, so a file edited later in the process's life cannot lend its key to the
programs of the code that was loaded. Anything else, and any failure to export, save or load, falls back
to tracing as before; a damaged file is replaced. Both runs compile the same exported program, so
the second one finds its executable in JAX's cache. Without a cache directory (JAX's
`jax_compilation_cache_dir`, which the command line sets unless `--no-cache`) nothing is kept.
"""

from __future__ import annotations

import functools
import hashlib
import importlib
import inspect
import json
import os
import re
import sys
import tempfile
from pathlib import Path

import equinox as eqx
import jax
import numpy as np

__all__ = ["compile_exported", "STATS"]

STATS = {"saved": 0, "loaded": 0, "skipped": 0}
"""Programs this process saved, loaded, and compiled without the cache (a kernel or argument it cannot key)."""

_LIBRARIES = ("jax", "jaxlib", "equinox", "diffrax", "optimistix", "lineax", "numpy")
_MODULES = ("shimmy_jax", "builtins", "collections", "typing") + _LIBRARIES
_CONFIG_IGNORED = ("cache", "log", "dump", "explain", "pprint", "traceback", "timeout", "pgle", "transfer", "profil")
"""Words in the names of JAX settings that do not change a trace (caching, logging, dumps, guards)."""
_FORMAT = b"shimmy_jax exported program 1\n"


class _Unkeyable(Exception):
    """The program cannot be named completely by a key: it is compiled without this cache."""


def _files_digest() -> str:
    h = hashlib.sha256()
    root = Path(__file__).resolve().parent
    for path in sorted(root.rglob("*")):
        if path.is_file() and "__pycache__" not in path.parts and path.suffix not in (".pyc", ".pyo"):
            h.update(str(path.relative_to(root)).encode() + b"\0" + path.read_bytes() + b"\0")
    return h.hexdigest()


_FILES = _files_digest()  # at import (9 ms): the files of the code this process runs


@functools.cache
def _environment() -> str:
    """The digest of the package's files (as imported), Python, the library versions and the variables they read."""
    h = hashlib.sha256(_FILES.encode())
    h.update(sys.version.encode())
    for name, value in sorted(os.environ.items()):
        if name.startswith(("EQX_", "JAX_")):
            h.update(f"{name}={value}\0".encode())
    for name in _LIBRARIES:
        module = sys.modules.get(name) or importlib.import_module(name)
        h.update(f"{name}={getattr(module, '__version__', '?')}".encode())
    return h.hexdigest()


def _directory() -> Path | None:
    base = jax.config.jax_compilation_cache_dir
    return Path(base) / "exported" if base else None


def _allowed(cls) -> bool:
    return (getattr(cls, "__module__", "") or "").split(".")[0] in _MODULES and "<locals>" not in cls.__qualname__


def _check_types(treedef) -> None:
    data = treedef.node_data()
    if data is not None and not _allowed(data[0]):
        raise _Unkeyable(f"argument type {data[0]!r}")
    for child in treedef.children():
        _check_types(child)


def _stable(text: str) -> str:
    """`text`, where it names its value completely: no memory address, no (possibly summarised) array, no class."""
    if any(w in text for w in (" at 0x", "object at", "array(", "<class ", "...")):
        raise _Unkeyable("a static value without a complete, stable text form")
    return text


def _kernel(fn):
    """The function an `eqx.filter_jit` kernel wraps (its arrays traced, everything else static): a plain
    function of a shimmy_jax module, jitted at module level in that module (no bound method, no callable
    object, no closure, no jit made at run time: their state is not in the key)."""
    if not (type(fn).__module__.startswith("equinox") and hasattr(fn, "lower")):
        raise _Unkeyable("not an equinox filter_jit kernel")
    inner = getattr(fn, "__wrapped__", None)
    if not inspect.isfunction(inner) or inner.__closure__:
        raise _Unkeyable("not a plain function")
    module, name = inner.__module__ or "", inner.__qualname__
    attribute = getattr(sys.modules.get(module), name, None)
    if module.split(".")[0] != "shimmy_jax" or "." in name or (attribute is not inner and attribute is not fn):
        raise _Unkeyable("a kernel defined outside shimmy_jax's modules")
    if not any(v is fn for v in vars(sys.modules[module]).values()):
        raise _Unkeyable("a kernel that is not a module attribute (a jit made at run time)")
    return inner


def _key(fn, leaves, treedef, mask, nan_checks: bool) -> str:
    inner = _kernel(fn)
    _check_types(treedef)
    parts = [_environment(), inner.__module__, inner.__qualname__, _stable(str(treedef)), str(nan_checks),
             jax.default_backend()]
    parts += [_stable(f"{k}={v!r}") for k, v in sorted(jax.config.values.items())
              if not any(w in k for w in _CONFIG_IGNORED)]
    for x, is_array in zip(leaves, mask):
        if is_array:
            sharding = getattr(x, "sharding", None)
            parts.append(f"{np.shape(x)}|{x.dtype}|{getattr(x, 'weak_type', False)}|{sharding}")
        else:
            if not _allowed(type(x)) or isinstance(x, (np.ndarray, type)):
                raise _Unkeyable(f"static argument of type {type(x)!r}")
            parts.append(f"{type(x).__module__}.{type(x).__qualname__}:{_stable(repr(x))}")
    return hashlib.sha256("\n".join(parts).encode()).hexdigest()


def _spec(treedef):
    """A JSON description of an output tree (arrays in tuples, lists, dicts, named tuples, None)."""
    data = treedef.node_data()
    if data is None:
        return "*"
    cls, aux = data
    children = [_spec(c) for c in treedef.children()]
    if cls is type(None):
        return ["none"]
    if cls is tuple or cls is list:
        return [cls.__name__, children]
    if cls is dict:
        return ["dict", [str(k) for k in aux], children] if all(isinstance(k, str) for k in aux) else _unsupported(cls)
    if issubclass(cls, tuple) and hasattr(cls, "_fields") and _allowed(cls):
        return ["namedtuple", cls.__module__, cls.__qualname__, children]
    return _unsupported(cls)


def _unsupported(cls):
    raise _Unkeyable(f"output type {cls!r}")


def _build(spec, leaves):
    if spec == "*":
        return next(leaves)
    kind = spec[0]
    if kind == "none":
        return None
    if kind in ("tuple", "list"):
        items = [_build(s, leaves) for s in spec[1]]
        return tuple(items) if kind == "tuple" else items
    if kind == "dict":
        return {k: _build(s, leaves) for k, s in zip(spec[1], spec[2])}
    cls = importlib.import_module(spec[1])
    for part in spec[2].split("."):
        cls = getattr(cls, part)
    return cls(*[_build(s, leaves) for s in spec[3]])


class _Call:
    """An exported program's executable, called as the kernel's own executable is: with every argument."""

    def __init__(self, compiled, mask, spec):
        self.compiled, self.mask, self.spec = compiled, mask, spec

    def __call__(self, *args, **kwargs):
        leaves = jax.tree_util.tree_leaves((args, kwargs))
        out = self.compiled(*[x for x, m in zip(leaves, self.mask) if m])
        return _build(self.spec, iter(out))


_CUSTOM_CALL = re.compile(r"stablehlo\.custom_call @([A-Za-z0-9_.]+)")


def _export(jitted, dyn):
    """`jax.export` of the jitted kernel for this backend.

    Export refuses custom calls (LAPACK's, say) that JAX does not promise to keep across versions;
    the key holds the exact versions, so a program is only ever read back by the versions that wrote
    it, and those checks are switched off for the targets the program calls (named from its own
    lowering, which JAX caches: neither is traced twice).
    """
    from jax import export

    platforms = (jax.default_backend(),)
    try:
        return export.export(jitted, platforms=platforms)(*dyn)
    except ValueError as exc:
        if "custom call" not in str(exc):
            raise
    targets = sorted(set(_CUSTOM_CALL.findall(jitted.trace(*dyn).lower().as_text())))
    checks = [export.DisabledSafetyCheck.custom_call(t) for t in targets]
    return export.export(jitted, platforms=platforms, disabled_checks=checks)(*dyn)


def _compile(exported, name: str, dyn, options: dict | None = None):
    """The executable of an exported program, compiled under the kernel's name (as JAX's logs show it), with
    the XLA compile options `options` (None: JAX's defaults)."""

    def call(*arrays):
        return exported.call(*arrays)

    call.__name__ = call.__qualname__ = name
    return jax.jit(call).lower(*dyn).compile(compiler_options=options)


def _save(path: Path, spec, blob: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(_FORMAT + json.dumps(spec).encode() + b"\n" + blob)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _load(path: Path):
    data = path.read_bytes()
    if not data.startswith(_FORMAT):
        raise ValueError("not an exported program of this format")
    header, blob = data[len(_FORMAT):].split(b"\n", 1)
    from jax import export

    return json.loads(header), export.deserialize(bytearray(blob))


def compile_exported(fn, args, kwargs, nan_checks: bool = False, options: dict | None = None):
    """The executable of the `eqx.filter_jit` kernel `fn` for these arguments through the cache of exported
    programs, or None where the cache is off or cannot name the program (then the caller traces as before).

    `nan_checks`: whether the trace is made inside `_jit.checks_without_callbacks` (part of the key).
    `options`: XLA compile options of the executable (not part of the key: they do not change the program).
    """
    folder = _directory()
    if folder is None:
        return None
    leaves, treedef = jax.tree_util.tree_flatten((args, kwargs))
    mask = [eqx.is_array(x) for x in leaves]
    try:
        key = _key(fn, leaves, treedef, mask, nan_checks)
    except _Unkeyable:
        STATS["skipped"] += 1
        return None
    dyn = [x for x, m in zip(leaves, mask) if m]
    path = folder / f"{key}.bin"
    if path.exists():
        try:
            spec, exported = _load(path)
            compiled = _compile(exported, _kernel(fn).__name__, dyn, options)
            STATS["loaded"] += 1
            return _Call(compiled, mask, spec)
        except Exception:  # damaged, or written by another layout: export it again below
            path.unlink(missing_ok=True)
    try:
        statics = [None if m else x for x, m in zip(leaves, mask)]
        inner = _kernel(fn)
        out = {}

        def flat(*arrays):
            it = iter(arrays)
            a, k = jax.tree_util.tree_unflatten(treedef, [next(it) if m else s for m, s in zip(mask, statics)])
            result_leaves, result_tree = jax.tree_util.tree_flatten(inner(*a, **k))
            out["spec"] = _spec(result_tree)
            return result_leaves

        flat.__name__ = flat.__qualname__ = inner.__name__
        exported = _export(jax.jit(flat), dyn)
        blob = exported.serialize()
    except Exception:  # a program export cannot hold (a host callback), an output it cannot describe, no flatbuffers
        STATS["skipped"] += 1
        return None
    try:
        compiled = _compile(exported, inner.__name__, dyn, options)
    except Exception:  # arguments on another platform than the default backend's, say: trace as before
        STATS["skipped"] += 1
        return None
    try:
        _save(path, out["spec"], blob)
        STATS["saved"] += 1
    except OSError:
        pass  # a read-only cache: this run still has its executable
    return _Call(compiled, mask, out["spec"])
