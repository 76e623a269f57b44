"""Uncertain parameters: independent distributions of parameter keys, parsed from text, sampled by inverse CDF.

A distribution is written `KEY=KIND:ARGS` (the `--uncertain` option and the values of a TOML
`[uncertain]` table, there as `KEY = "KIND:ARGS"`):

| kind | arguments | meaning |
|---|---|---|
| `uniform` | `LO:HI` | uniform on [LO, HI], LO < HI |
| `normal` | `MEAN:STD` | Gaussian, STD > 0 |
| `lognormal` | `MEDIAN:SIGMA` | ln KEY Gaussian with mean ln MEDIAN and standard deviation SIGMA > 0 |
| `truncnormal` | `MEAN:STD:LO:HI` | Gaussian(MEAN, STD) restricted to [LO, HI], LO < HI |

Values are SI, like every parameter. Samples are drawn by the inverse CDF of a uniform number
u in (0, 1) per key and sample, so every sample carries its u (used by the sensitivity estimate,
`shimmy_jax.sobol_first_order`). A draw outside the key's valid range (`ParamInfo` kind and
low/high) is refused with the key and the value, never clipped; a distribution whose whole support
lies outside it (a uniform or truncated range) is refused before drawing.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping

import numpy as np

from .._checks import check_value
from .._errors import ArgumentError, ParameterError
from ..models._params import Parameters

__all__ = ["Uncertain", "KINDS", "parse_uncertain", "uncertain_from_toml", "draw_uniforms"]

KINDS = {
    "uniform": ("LO", "HI"),
    "normal": ("MEAN", "STD"),
    "lognormal": ("MEDIAN", "SIGMA"),
    "truncnormal": ("MEAN", "STD", "LO", "HI"),
}
"""Distribution kinds and the names of their arguments, in order."""

MAX_OUTSIDE = 1e-12
"""The largest accepted probability that one draw of a normal or lognormal leaves the key's valid range:
10^9 samples (the most one run draws) then meet such a draw with probability 1e-3 at most."""

_ACCEPTED = ("KEY=uniform:LO:HI, KEY=normal:MEAN:STD, KEY=lognormal:MEDIAN:SIGMA (SIGMA of ln KEY) or "
             "KEY=truncnormal:MEAN:STD:LO:HI, numbers in SI units, e.g. C_psi=uniform:10:20")


_NDTRI = None


def _ndtri(u):
    """The standard normal quantile of an array of u in (0, 1): JAX's, as one compiled program (op by op,
    it compiled some fifty primitives on first use), on the values padded to a power of two of at least
    1024 (one compilation for the sample sizes a run meets; each value is computed on its own)."""
    global _NDTRI
    if _NDTRI is None:
        import jax
        import jax.scipy.special as jss

        _NDTRI = jax.jit(jss.ndtri)
    u = np.asarray(u, np.float64)
    flat = u.ravel()
    padded = np.full(max(1024, 1 << max(0, flat.size - 1).bit_length()), 0.5)
    padded[:flat.size] = flat
    return np.asarray(_NDTRI(padded))[:flat.size].reshape(u.shape)


def _ndtr(x: float) -> float:
    """The standard normal distribution function of one value, 0.5 erfc(-x / sqrt 2)."""
    return 0.5 * math.erfc(-float(x) / math.sqrt(2.0))


@dataclasses.dataclass(frozen=True)
class Uncertain:
    """One uncertain parameter: its key, distribution kind and arguments (SI units).

    Attributes:
        key: the parameter key (e.g. "C_psi").
        kind: "uniform", "normal", "lognormal" or "truncnormal".
        args: the kind's arguments in the order of `KINDS[kind]`.
    """

    key: str
    kind: str
    args: tuple[float, ...]

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ArgumentError("uncertain", f"{self.key}={self.kind}", _ACCEPTED, f"unknown kind {self.kind!r}")
        names = KINDS[self.kind]
        if len(self.args) != len(names):
            raise ArgumentError("uncertain", self.spec(), _ACCEPTED,
                                f"{self.kind} takes {len(names)} numbers ({':'.join(names)})")
        a = [float(x) for x in self.args]
        if not all(math.isfinite(x) for x in a):
            raise ArgumentError("uncertain", self.spec(), _ACCEPTED, "every number must be finite")
        bad = None
        if self.kind == "uniform" and not a[0] < a[1]:
            bad = "LO < HI"
        elif self.kind in ("normal", "truncnormal") and not a[1] > 0:
            bad = "STD > 0"
        elif self.kind == "lognormal" and not (a[0] > 0 and a[1] > 0):
            bad = "MEDIAN > 0 and SIGMA > 0"
        elif self.kind == "truncnormal" and not a[2] < a[3]:
            bad = "LO < HI"
        if bad:
            raise ArgumentError("uncertain", self.spec(), _ACCEPTED, f"{self.kind} needs {bad}")
        if self.kind == "truncnormal":
            lo, hi = self._truncation_cdf()
            if not hi - lo > 1e-12:
                raise ArgumentError("uncertain", self.spec(), _ACCEPTED,
                                    "the truncation [LO, HI] holds (almost) no probability of the normal: "
                                    "it lies more than 7 STD from MEAN")
        object.__setattr__(self, "args", tuple(a))

    def spec(self) -> str:
        """The distribution as text, `KEY=KIND:ARGS` (parses back to an equal `Uncertain`)."""
        return f"{self.key}={self.kind}:" + ":".join(repr(float(x)) for x in self.args)

    def _truncation_cdf(self) -> tuple[float, float]:
        m, s, lo, hi = self.args
        return float(_ndtr((lo - m) / s)), float(_ndtr((hi - m) / s))

    @property
    def support(self) -> tuple[float, float]:
        """The smallest interval holding every draw (infinite ends for the normal and lognormal)."""
        if self.kind == "uniform":
            return self.args[0], self.args[1]
        if self.kind == "truncnormal":
            return self.args[2], self.args[3]
        if self.kind == "lognormal":
            return 0.0, math.inf
        return -math.inf, math.inf

    @property
    def median(self) -> float:
        """The median, SI units (the nominal value of the key in a risk analysis)."""
        return float(self.ppf(np.array([0.5]))[0])

    def ppf(self, u) -> np.ndarray:
        """The inverse CDF at u in (0, 1): the value of the key, SI units, same shape as u."""
        u = np.asarray(u, np.float64)
        a = self.args
        if self.kind == "uniform":
            return a[0] + u * (a[1] - a[0])
        if self.kind == "normal":
            return a[0] + a[1] * _ndtri(u)
        if self.kind == "lognormal":
            return a[0] * np.exp(a[1] * _ndtri(u))
        m, s, lo, hi = a
        c_lo, c_hi = self._truncation_cdf()
        x = m + s * _ndtri(c_lo + u * (c_hi - c_lo))
        # The inverse CDF maps (0, 1) into [LO, HI] exactly; only round-off can step past an end.
        return np.clip(x, lo, hi)

    def check_against(self, params_cls: type[Parameters]) -> None:
        """Refuses an unknown key, or a bounded support outside the key's valid range (before any draw)."""
        params_cls.check_key(self.key)
        info = params_cls.INFO[self.key]
        p_out = self.outside_probability(params_cls)
        if p_out > MAX_OUTSIDE:  # an unbounded distribution that would stop a run at some sample
            a0, a1 = self.args
            fix = (f"truncate it, {self.key}=truncnormal:{a0:g}:{a1:g}:LO:HI with LO and HI inside the range"
                   if self.kind == "normal" else "use a smaller SIGMA, or a truncnormal")
            raise ParameterError(self.key, self.spec(), f"a distribution inside the valid range of {self.key}",
                                 message=f"uncertain {self.spec()}: a draw leaves the valid range of {self.key} "
                                         f"with probability {p_out:.3g} (about one sample in {1 / p_out:.3g}), which "
                                         f"would stop the run there (draws are never clipped): {fix}")
        lo, hi = self.support
        for end in (lo, hi):
            if math.isfinite(end) and self.kind in ("uniform", "truncnormal"):
                try:
                    check_value(self.key, end, info.kind, info.unit, info.low, info.high)
                except ParameterError as exc:
                    raise ParameterError(self.key, end, exc.accepted, exc.reason,
                                         message=f"uncertain {self.spec()}: its range reaches {self.key} = {end:.6g}, "
                                                 f"which is not accepted ({exc.reason}); accepted: {exc.accepted}"
                                         ) from None

    def outside_probability(self, params_cls: type[Parameters]) -> float:
        """The probability that one draw falls outside the key's valid range (0 for a support inside it)."""
        info = params_cls.INFO[self.key]
        lo = info.low if info.low is not None else (0.0 if info.kind in ("positive", "nonnegative") else -math.inf)
        hi = math.inf if info.high is None else info.high
        if info.kind.startswith("open:"):
            lo, hi = max(lo, float(info.kind.split(":")[1])), min(hi, float(info.kind.split(":")[2]))
        if self.kind == "normal":
            m, sd = self.args
            return float(_ndtr((lo - m) / sd)) + float(_ndtr((m - hi) / sd)) if math.isfinite(lo) or \
                math.isfinite(hi) else 0.0
        if self.kind == "lognormal":
            med, sig = self.args
            below = float(_ndtr((math.log(lo) - math.log(med)) / sig)) if lo > 0 else 0.0
            above = float(_ndtr((math.log(med) - math.log(hi)) / sig)) if math.isfinite(hi) else 0.0
            return below + above
        return 0.0

    def values(self, u, params_cls: type[Parameters], first_sample: int = 0) -> np.ndarray:
        """Draws for uniforms `u`, each checked against the key's valid range (refused, never clipped).

        Raises:
            ParameterError: naming the key, the first value outside the range and its sample index.
        """
        x = self.ppf(u)
        info = params_cls.INFO[self.key]
        try:
            check_value(self.key, x, info.kind, info.unit, info.low, info.high)
        except ParameterError as exc:
            i = int(np.flatnonzero(x == exc.value)[0]) if np.any(x == exc.value) else 0
            raise ParameterError(
                self.key, exc.value, exc.accepted, exc.reason,
                message=f"uncertain {self.spec()}: sample {first_sample + i} drew {self.key} = {exc.value:.6g}, "
                        f"which is not accepted ({exc.reason}; draws are never clipped: narrow the distribution "
                        f"or use truncnormal); accepted: {exc.accepted}") from None
        return x


def parse_uncertain(items, params_cls: type[Parameters], option: str = "uncertain") -> list[Uncertain]:
    """Parses `KEY=KIND:ARGS` strings (or a {KEY: "KIND:ARGS"} mapping) into checked distributions.

    Args:
        items: a list of strings, or a mapping of keys to "KIND:ARGS" strings (a TOML table).
        params_cls: the model's `Parameters` class (for the keys and their valid ranges).
        option: the name reported in errors ("uncertain" in the library, "--uncertain" on the command line).

    Raises:
        ArgumentError: for a malformed string or bad numbers (naming `option`, the value and the format).
        ParameterError: for an unknown key or a range outside the key's valid range.
    """
    if isinstance(items, Mapping):
        pairs = []
        for key, text in items.items():
            if not isinstance(text, str):
                raise ArgumentError(option, f"{key} = {text!r}", _ACCEPTED + "; in a TOML [uncertain] table "
                                    'KEY = "KIND:ARGS", e.g. C_psi = "uniform:10:20"', "not a string")
            pairs.append((str(key), text, f"{key}={text}"))
    else:
        pairs = []
        for item in items or []:
            if not isinstance(item, str) or "=" not in item:
                raise ArgumentError(option, item, _ACCEPTED, "no '=' between KEY and the distribution")
            key, _, text = item.partition("=")
            pairs.append((key.strip(), text.strip(), item))
    out: list[Uncertain] = []
    seen = set()
    for key, text, item in pairs:
        if not key:
            raise ArgumentError(option, item, _ACCEPTED, "no KEY before '='")
        kind, _, rest = text.partition(":")
        kind = kind.strip().lower()
        if kind not in KINDS:
            raise ArgumentError(option, item, _ACCEPTED, f"unknown distribution {kind!r}")
        parts = rest.split(":") if rest else []
        if len(parts) != len(KINDS[kind]):
            raise ArgumentError(option, item, _ACCEPTED,
                                f"{kind} takes {len(KINDS[kind])} numbers ({':'.join(KINDS[kind])}), got {len(parts)}")
        nums = []
        for name, part in zip(KINDS[kind], parts):
            try:
                nums.append(float(part))
            except ValueError:
                raise ArgumentError(option, item, _ACCEPTED, f"{name} = {part!r} is not a number") from None
        params_cls.check_key(key)
        if key in seen:
            raise ArgumentError(option, item, _ACCEPTED + "; each key at most once", f"{key} is given twice")
        seen.add(key)
        try:
            dist = Uncertain(key, kind, tuple(nums))
        except ArgumentError as exc:
            raise ArgumentError(option, item, exc.accepted, exc.reason) from None
        dist.check_against(params_cls)
        out.append(dist)
    return out


def uncertain_from_toml(path, params_cls: type[Parameters], option: str = "params_file") -> list[Uncertain]:
    """The `[uncertain]` table of a TOML parameter file (empty list when it has none).

    The table holds `KEY = "KIND:ARGS"` pairs, e.g. `C_psi = "uniform:10:20"`.
    """
    import tomllib
    from pathlib import Path

    try:
        data = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ArgumentError(option, str(path), "a readable TOML file", str(exc)) from None
    table = data.get("uncertain")
    if table is None:
        return []
    if not isinstance(table, Mapping):
        raise ArgumentError(option, str(path), 'a TOML table [uncertain] of KEY = "KIND:ARGS"',
                            "'uncertain' is not a table")
    try:
        return parse_uncertain(table, params_cls, option=f"{path}: [uncertain]")
    except ParameterError as exc:
        if isinstance(exc, ArgumentError):
            raise
        raise ParameterError(exc.key, exc.value, exc.accepted, exc.reason,
                             message=f"{path}: [uncertain]: {exc}") from None


def draw_uniforms(seed: int, chunk: int, n: int, k: int) -> np.ndarray:
    """The uniforms of chunk `chunk`: shape (n, k), each in (0, 1), from NumPy's PCG64 seeded by (seed, chunk).

    A chunk's draws depend only on the seed, its index and its size, never on how many chunks a run uses.
    """
    rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([int(seed), int(chunk)])))
    u = rng.random((n, k))
    return np.where(u > 0.0, u, 2.0**-54)
