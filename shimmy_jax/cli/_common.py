"""Options and helpers shared by every `shimmy-jax` subcommand; their output is written by `Output` (`_output`)."""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
import tomllib
from pathlib import Path

import numpy as np

from .._errors import ArgumentError, ParameterError
from ..simulation._memory import memory_limit_bytes
from ._outdir import discard_prepared, store_refusal
from ._output import Output

__all__ = ["add_model_options", "add_out_options", "add_devices_option", "sweep_devices", "configure_jax",
           "load_model_and_params", "Output", "check_memory", "translate_errors", "one_cpu_device",
           "discard_prepared", "store_refusal", "given", "refuse_given"]


# ----- shared options ----------------------------------------------------------------------
def add_model_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("model and parameters")
    g.add_argument("--model", default="nlg5", help="gear model (default: nlg5, the paper's five-DOF gear)")
    g.add_argument("--variant", default=None, choices=("reference", "printed"),
                   help="nlg5 only: the spec's reference form (default) or the paper's printed equations")
    g.add_argument("--preset", metavar="NAME", default=None,
                   help="start from a shipped parameter preset instead of the defaults (paper-calibrated)")
    g.add_argument("--params", metavar="FILE", help="TOML parameter file (SI units); unset keys keep their defaults")
    g.add_argument("--set", metavar="KEY=VALUE", action="append", default=[],
                   help="override one parameter (SI units), repeatable, e.g. --set K_psi=20000")
    g.add_argument("--load-rule", action="store_true",
                   help="apply the paper's load rule F_z = M_s g (g = 9.81 m/s^2) after --params and --set")


def add_out_options(p: argparse.ArgumentParser, default: str | None) -> None:
    """--out DIR (optional where default is None) and --force."""
    text = f"output directory (default: {default})" if default else "output directory (default: none, print only)"
    p.add_argument("--out", metavar="DIR", default=default, help=text)
    p.add_argument("--force", action="store_true", help="overwrite files that already exist in DIR")


def add_devices_option(group, help: str | None = None) -> None:
    """--devices N: how many devices a batched command runs on (CPU: one per core by default)."""
    group.add_argument("--devices", default=None, metavar="N",
                       help=help or "devices to run on: on CPU, N CPU devices, each solving its own blocks of runs "
                                    "(default: one per core); on a GPU machine, the first N GPUs (default: all)")


def _devices_count(args) -> int | None:
    value = getattr(args, "devices", None)
    if value is None:
        return None
    try:
        n = int(str(value))
    except ValueError:
        n = None
    if n is None or n < 1 or str(value).strip() != str(n):
        raise ArgumentError("--devices", value, "an integer >= 1 (devices to run on)")
    return n


def given(args, dest: str) -> bool:
    """Whether option `dest` was given a value other than its default (on the command line)."""
    options = getattr(args, "_options", None) or {}
    return dest in options and getattr(args, dest, None) != options[dest][0]


def refuse_given(args, dests, accepted: str) -> None:
    """The one check of options that do not apply: the first of `dests` given (not at its default) is refused,
    naming its flag and value, with `accepted` saying when it applies (e.g. "only with --runway rough")."""
    options = getattr(args, "_options", None) or {}
    for dest in dests:
        if given(args, dest):
            raise ArgumentError(options[dest][1], getattr(args, dest), accepted)


def cache_dir() -> Path:
    """The directory of JAX's persistent compilation cache for the command line."""
    base = os.environ.get("SHIMMY_JAX_CACHE_DIR")
    if base:
        return Path(base)
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "shimmy_jax" / "jax"


def configure_jax(args) -> None:
    """Sets up JAX for a command, before it starts its backend: CPU devices and the compilation cache.

    As many CPU devices as `--devices` asks (default: one per core), so that a sweep runs blocks of
    runs on every core; and JAX's persistent compilation cache under the user's cache directory
    (`cache_dir`), so that a second run of any command starts warm, unless `--no-cache`. Where the
    backend has already started (the command line called from Python), the devices stay as they are
    and an explicit `--devices` that differs is refused.
    """
    import jax

    n = _devices_count(args)
    from jax._src import xla_bridge

    if not xla_bridge.backends_are_initialized():
        # Never more CPU devices than cores: more only share the same cores (8 on 2 cores made a 0.27 s
        # rollout take 23.6 s), and a larger --devices is refused on CPU by `sweep_devices`.
        cores = os.cpu_count() or 1
        jax.config.update("jax_num_cpu_devices", min(n, cores) if n else cores)
    elif n is not None and jax.default_backend() == "cpu" and len(jax.devices()) < n:
        raise ArgumentError("--devices", n, f"at most {len(jax.devices())} (JAX started with that many CPU devices "
                            "before this command: set jax_num_cpu_devices before JAX starts)")
    if not getattr(args, "no_cache", False):
        path = cache_dir()
        try:
            path.mkdir(parents=True, exist_ok=True)
        except OSError:
            return  # no cache where none can be written: every command still works, it compiles
        jax.config.update("jax_compilation_cache_dir", str(path))
        # Every program, however quick to compile: a command compiles dozens of small ones (0.01-0.5 s
        # each), which together cost a warm run seconds; a cache entry loads in milliseconds.
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)


def sweep_devices(args):
    """The devices a batched command runs on: the first `--devices` of `jax.devices()`, or all (None)."""
    import jax

    n = _devices_count(args)
    if n is None:
        return None
    devices = jax.devices()
    if jax.default_backend() == "cpu":
        cores = min(len(devices), os.cpu_count() or 1)
        if n > cores:
            raise ArgumentError("--devices", n, f"at most {cores} on this machine's CPU (one device per core: more "
                                "devices only share the same cores and slow the run down)")
    if n > len(devices):
        raise ArgumentError("--devices", n, f"at most {len(devices)} ({jax.default_backend()} devices here)")
    return devices[:n]


def one_cpu_device(args):
    """`--devices`, or by default one device on CPU and every device elsewhere, for commands whose chunks
    XLA already spreads over every core of one CPU device (risk: 10^5 samples x 100 speeds took 12.1 s on
    one CPU device and 12.8 s shared among two, docs/performance.md; rollouts)."""
    import jax

    devices = sweep_devices(args)
    if devices is None and jax.default_backend() == "cpu":
        devices = jax.devices()[:1]
    return devices


# Library argument names of the shared options -> their flags.
SHARED_FLAGS = {"model": "--model", "preset": "--preset", "params_file": "--params", "overrides": "--set"}


def load_model_and_params(args):
    """The model and parameter set named by the shared options."""
    with translate_errors(SHARED_FLAGS):
        return _load_model_and_params(args)


def _load_model_and_params(args):
    from ..models import get_model

    if args.variant is not None and args.model != "nlg5":
        raise ArgumentError("--variant", args.variant, "only with --model nlg5 (the other models have no variants)")
    options = {"variant": args.variant or "reference"} if args.model == "nlg5" else {}
    model = get_model(args.model, **options)
    params = model.Params.defaults()
    if getattr(args, "preset", None):
        from ..models._presets import PRESETS, preset

        if args.preset in PRESETS and PRESETS[args.preset][0] != model.name:
            raise ArgumentError("--preset", args.preset, f"a preset of model '{model.name}'")
        params = preset(args.preset)
    if args.params:
        params = model.Params.from_toml(args.params, base=params)
        _refuse_batches(params, args.params)
        params = _uncertain_medians(args, model, params)
    params = params.replace(**model.Params.parse_overrides(args.set))
    if args.load_rule:
        if not hasattr(params, "with_load_rule"):
            raise ArgumentError("--load-rule", True, f"models with M_s and F_z (not '{model.name}')")
        params = params.with_load_rule()
    return model, params


def _uncertain_medians(args, model, params):
    """`params` with every key of the --params file's [uncertain] table at its median: the nominal gear.

    A key the file also sets to a number must agree with the median (else which one is nominal is unclear:
    refused). `risk` and `tune-damper --max-risk` draw from the table; any other command runs the nominal
    set, and says so rather than ignore the table silently.
    """
    from ..design._uncertain import uncertain_from_toml

    dists = uncertain_from_toml(args.params, model.Params, option="--params")
    if not dists:
        return params
    with open(args.params, "rb") as fh:
        data = tomllib.load(fh)
    given = data.get("parameters", data)
    for d in dists:
        if d.key in given and not np.isclose(float(np.asarray(getattr(params, d.key))), d.median, rtol=1e-9, atol=0):
            raise ParameterError(d.key, given[d.key], f"{d.median:.6g} (the median of its [uncertain] distribution "
                                 f"{d.spec()}) or no value", f"in {args.params}: the file gives {d.key} both a "
                                 "value and a distribution; the nominal value of an uncertain key is its median")
    params = params.replace(**{d.key: d.median for d in dists})
    if not (args.command == "risk" or (args.command == "tune-damper" and getattr(args, "max_risk", None) is not None)):
        medians = ", ".join(f"{d.key} = {d.median:.6g}" for d in dists)
        print(f"shimmy-jax {args.command}: warning: the [uncertain] table of {args.params} is read only by "
              f"`risk` and `tune-damper --max-risk`; this command runs the nominal values (every uncertain key "
              f"at its median: {medians})", file=sys.stderr)
    return params


def _refuse_batches(params, source: str) -> None:
    """The command line runs one parameter set: an array value in a file is refused up front.

    (Batches of parameter sets stay a library feature: `Parameters.from_dict` and `replace`
    take arrays.)
    """
    for key in params.keys():
        value = np.asarray(getattr(params, key))
        if value.ndim:
            raise ParameterError(key, value.tolist(), "a single number (SI units)",
                                 f"in {source}: the command line runs one parameter set; batches of sets "
                                 "are a library feature (Parameters.from_dict with arrays)")


@contextlib.contextmanager
def translate_errors(flags: dict[str, str], speed_flag: str | None = None):
    """Re-raises a library `ParameterError` naming a library argument with the command-line flag.

    `flags` maps argument names to flags; with `speed_flag` (a km/h option), a refused speed
    `V` is reported as that flag with the value in km/h.
    """
    try:
        yield
    except ParameterError as exc:
        if exc.key in flags:
            raise type(exc)(flags[exc.key], exc.value, exc.accepted, exc.reason) from None
        if not isinstance(exc, ArgumentError):
            raise
        if speed_flag and exc.key == "V":
            value = exc.value * 3.6 if isinstance(exc.value, (int, float)) else exc.value
            accepted = exc.accepted.replace("(unit m/s)", "(m/s; the option is in km/h = 3.6 x m/s)")
            raise ArgumentError(speed_flag, value, accepted, exc.reason) from None
        raise


# ----- the end of tune-damper ---------------------------------------------------------------
def finish_tuning(args, result, out: Output, obj: dict, *, wrote_inline: bool = False) -> int:
    """The end of every `tune-damper` objective: `obj` as JSON with --json, else the summary and where the
    files went; exit status 1, with the reason on stderr, for no design (not converged and not feasible); a
    feasible design whose search stopped early exits 0 with a warning."""
    if args.json:
        out.emit(obj)
    elif wrote_inline:
        print(result.summary() + out.wrote())
    else:
        print(result.summary())
        if out.dir is not None:
            print(f"wrote {out.dir}/")
    if not result.converged:
        if getattr(result, "feasible", False):  # a design that meets the bound, its bracket not narrowed
            print(f"shimmy-jax tune-damper: warning: {result.message}", file=sys.stderr)
            return 0
        print(f"shimmy-jax tune-damper: {result.message}", file=sys.stderr)
        return 1
    return 0


# ----- resource estimates ------------------------------------------------------------------
def check_memory(option: str, value, need_bytes: float, what: str) -> None:
    """Refuses a request whose estimated memory exceeds `memory_limit_bytes()`, before any work."""
    limit = memory_limit_bytes()
    if need_bytes > limit:
        raise ArgumentError(option, value, f"a request needing at most {limit / 2**30:.3g} GiB "
                            "(half of this machine's memory)",
                            f"estimated {need_bytes / 2**30:.3g} GiB for {what}")
