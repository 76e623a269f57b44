"""Design under uncertainty: the smallest nominal damping C_psi whose probability of shimmy stays below a level.

Two phases (`tune_damper_risk`): a smooth surrogate of the probability, solved by safeguarded Newton steps
in log C_psi with derivatives through the eigenvalues, then an exact Monte Carlo bracket and bisection on
the Routh-Hurwitz count of shimmying sets, judged by the Wilson interval (`shimmy_jax.design.risk._stats`).
"""

from __future__ import annotations

import dataclasses
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..._checks import check_int, check_value
from ..._errors import ArgumentError
from ..._jit import call_compiled, compiled_lightly
from ...models import GearModel
from ...models._convention import default_model, model_keyword
from ...models._params import Parameters
from .._uncertain import Uncertain, draw_uniforms
from ._risk import DEFAULT_CHUNK, MAX_SAMPLES
from ._samples import draw_params
from ._stats import Z95, wilson_interval

__all__ = ["RiskTuneResult", "tune_damper_risk"]


@dataclasses.dataclass(frozen=True)
class RiskTuneResult:
    """The smallest nominal C_psi whose probability of shimmy over the speed range stays below `max_risk`.

    Attributes:
        C_psi: the nominal torsional damping found, N m s/rad.
        p_shimmy: the exact Monte Carlo estimate at C_psi: the fraction of `samples` sets that shimmy
            (unstable straight run) at some grid speed, with its 95 % Wilson interval `ci95`.
        samples: sets of the Monte Carlo check.
        max_risk: the level asked for.
        verified: True when the Wilson interval's upper end is <= max_risk (the answer is below the
            level at 95 % confidence); False when only the estimate is (more samples would decide).
        surrogate_C_psi: where the smooth surrogate reached the level (the start of the exact search).
        surrogate_log: one dict per surrogate iteration (C_psi, log p_smooth, its derivative).
        evaluations: (C_psi, p_shimmy) of every exact Monte Carlo evaluation.
        converged: False when even the upper bound of C_psi is above the level.
        message: what happened, in words.
        params: the nominal set with the C_psi found.
    """

    C_psi: float
    p_shimmy: float
    ci95: tuple[float, float]
    samples: int
    max_risk: float
    verified: bool
    surrogate_C_psi: float
    surrogate_log: list
    evaluations: list
    converged: bool
    message: str
    params: Parameters

    def to_json_dict(self) -> dict:
        return {"C_psi": self.C_psi, "p_shimmy": self.p_shimmy, "ci95_low": self.ci95[0], "ci95_high": self.ci95[1],
                "samples": self.samples, "max_risk": self.max_risk, "verified": self.verified,
                "surrogate_C_psi": self.surrogate_C_psi, "converged": self.converged}

    def summary(self) -> str:
        return (f"tune-damper (risk): C_psi = {self.C_psi:.6g} N m s/rad; probability of shimmy {self.p_shimmy:.4g} "
                f"(95 % interval {self.ci95[0]:.3g}-{self.ci95[1]:.3g}, {self.samples} samples) against the level "
                f"{self.max_risk:g}: {'verified' if self.verified else 'NOT verified at 95 %'}; surrogate start "
                f"{self.surrogate_C_psi:.6g}; {self.message}")


@compiled_lightly
@eqx.filter_jit
def _surrogate(model, batch, c_scale, u, speeds, soft_v, soft_p):
    """log of the smooth probability mean_i sigmoid(softmax_V max Re lambda_i / soft_p), and its u-derivative."""
    from ...analysis._linearise import spectral_abscissa

    def f(u):
        p = eqx.tree_at(lambda q: q.C_psi, batch, c_scale * jnp.exp(u))
        a = jax.vmap(lambda q: jax.vmap(lambda v: spectral_abscissa(q, v, model=model))(speeds))(p)  # (M, S)
        # A soft maximum over speed, between max - soft_v log S and max: never above the true maximum.
        m = soft_v * (jax.scipy.special.logsumexp(a / soft_v, axis=1) - jnp.log(a.shape[1]))
        return jnp.log(jnp.mean(jax.nn.sigmoid(m / soft_p)))

    return jax.value_and_grad(f)(u)



def _check_design(model, params, v_min, v_max, max_risk, criterion):
    """(params, v_min, v_max): the nominal set (with a C_psi), the speed range, and the level and criterion checked."""
    from ...analysis._arguments import _check_params, check_speed_range

    params = _check_params(model, params)
    if "C_psi" not in params.INFO:
        raise ArgumentError("model", model.name, "a model with a torsional damping C_psi")
    v_min, v_max = check_speed_range(v_min, v_max)
    if not (isinstance(max_risk, (int, float)) and 0 < max_risk < 1):
        raise ArgumentError("max_risk", max_risk, "a probability 0 < max_risk < 1")
    if criterion not in ("upper", "estimate"):
        raise ArgumentError("criterion", criterion, "'upper' (Wilson 95 % upper end <= max_risk) or 'estimate'")
    return params, v_min, v_max


def _check_bounds(c_bounds) -> tuple[float, float]:
    """(c_lo, c_hi): the search bounds of C_psi, N m s/rad, 0 < lower < upper."""
    c_lo, c_hi = (float(x) for x in c_bounds)
    if not 0 < c_lo < c_hi:
        raise ArgumentError("c_bounds", c_bounds, "0 < lower < upper (N m s/rad)")
    return c_lo, c_hi


def _check_tolerances(params, uncertain, load_rule) -> list:
    """The distributions as a non-empty list, each checked against the parameter class and the load rule."""
    uncertain = list(uncertain or [])
    if not uncertain:
        raise ArgumentError("uncertain", uncertain, "a non-empty list of Uncertain distributions")
    for d in uncertain:
        d.check_against(type(params))
    if load_rule and any(d.key == "F_z" for d in uncertain):
        raise ArgumentError("load_rule", load_rule, "False when F_z is uncertain (the rule sets F_z = M_s g)")
    return uncertain


def _tolerance_sets(params, uncertain, u, m, load_rule):
    """Sets for uniforms u with C_psi at 1 (a tolerance factor or 1) times the design value later."""
    # An uncertain C_psi is a tolerance around the nominal: its draws scale the design value by draw / median.
    c_dist = next((d for d in uncertain if d.key == "C_psi"), None)
    others = [d for d in uncertain if d.key != "C_psi"]
    b = draw_params(params, others, u[:, [i for i, d in enumerate(uncertain) if d.key != "C_psi"]],
                    load_rule=load_rule) if others else draw_params(params, [], u[:, :0], load_rule=load_rule)
    if c_dist is not None:
        factor = c_dist.ppf(u[:, [d.key for d in uncertain].index("C_psi")]) / c_dist.median
    else:
        factor = np.ones(m)
    return b, factor


def _allowed_count(criterion, max_risk, samples) -> int:
    """Shimmying samples allowed at the answer (checked before any solve)."""
    if criterion == "estimate":
        allowed = math.floor(max_risk * samples + 1e-9)
    else:  # the largest count whose Wilson upper end is <= max_risk (-1: none, more samples needed)
        counts = np.arange(0, int(max_risk * samples) + 2)
        fine = wilson_interval(counts, samples)[1] <= max_risk
        allowed = int(counts[fine].max()) if fine.any() else -1
    if allowed < 0:
        raise ArgumentError("samples", samples, f"at least {math.ceil(Z95**2 * (1 - max_risk) / max_risk)} samples "
                            f"for criterion 'upper' at max_risk = {max_risk:g} (the 95 % interval of zero shimmying "
                            "samples must lie below it)")
    return allowed


def _surrogate_search(model, b_s, f_s, sp, c0, c_lo, c_hi, max_risk, soft_v, soft_p) -> tuple[float, list]:
    """(C_psi, log): safeguarded Newton steps in log C on log p_smooth(C) = log max_risk, at most x4 per step."""
    u, lo_u, hi_u = math.log(c0), math.log(c_lo), math.log(c_hi)
    known_lo = known_hi = None  # log C with p above / below the level
    target = math.log(max_risk)
    log = []
    for _ in range(30):
        g, dg = call_compiled(_surrogate, model, b_s, f_s, jnp.asarray(u), sp, soft_v, soft_p)
        g, dg = float(g) - target, float(dg)
        log.append({"C_psi": math.exp(u), "log_p_smooth": g + target, "dlogp_dlogC": dg})
        if not math.isfinite(g):
            break
        if g > 0:
            known_lo = u
        else:
            known_hi = u
        if abs(g) < 0.05 or (known_lo is not None and known_hi is not None and known_hi - known_lo < 1e-3):
            break
        step = u - g / dg if (math.isfinite(dg) and dg < 0) else None
        a = known_lo if known_lo is not None else lo_u
        b = known_hi if known_hi is not None else hi_u
        if step is None or not a < step < b:
            if known_lo is not None and known_hi is not None:
                step = 0.5 * (known_lo + known_hi)
            else:
                step = u + (math.log(2.0) if g > 0 else -math.log(2.0))
        u = min(hi_u, max(lo_u, u + max(-math.log(4.0), min(math.log(4.0), step - u))))  # at most x4 per step
        if (u == hi_u and known_lo == hi_u) or (u == lo_u and known_hi == lo_u):
            break
    return math.exp(u), log


class _ExactCheck:
    """The exact Monte Carlo count of sets that shimmy at a nominal C_psi, cached, every evaluation logged.

    The sets are the first `samples` of the seed's stream in stability chunks, evaluated on the
    Routh-Hurwitz grid `speeds` (m/s).
    """

    def __init__(self, model, params, uncertain, speeds, *, samples, seed, load_rule, c_bounds):
        self.model, self.params, self.speeds, self.samples, self.c_bounds = model, params, speeds, samples, c_bounds
        chunk = DEFAULT_CHUNK["stability"]
        self.parts = []
        for c in range(-(-samples // chunk)):
            m = min(chunk, samples - c * chunk)
            uu = draw_uniforms(seed, c, chunk, len(uncertain))[:m]
            self.parts.append(_tolerance_sets(params, uncertain, uu, m, load_rule))
        self.evaluations = []
        self.cache = {}

    def count(self, cval) -> int:
        """Sets that shimmy (unstable at some grid speed) with the nominal C_psi = cval, N m s/rad."""
        from ...analysis._hurwitz import unstable_grid

        if cval in self.cache:
            return self.cache[cval]
        info = self.params.INFO["C_psi"]
        n_any = 0
        for b, factor in self.parts:
            cv = cval * factor
            try:
                check_value("C_psi", cv, info.kind, info.unit, info.low, info.high)
            except Exception as exc:
                raise ArgumentError("c_bounds", self.c_bounds, "bounds whose scaled C_psi draws stay in C_psi's range",
                                    f"C_psi = {cval:.6g} makes a draw {exc}") from None
            un, ok = unstable_grid(self.model, eqx.tree_at(lambda q: q.C_psi, b, jnp.asarray(cv)), self.speeds)
            n_any += int(np.any(un, axis=1).sum())
        self.cache[cval] = n_any
        self.evaluations.append((cval, n_any / self.samples))
        return n_any


def _bracket_and_bisect(ok, c_s, c_lo, c_hi, rtol_c):
    """(lo, hi, converged): from c_s, the bracket of the smallest C_psi that passes `ok`, bisected to `rtol_c`.

    hi passes; lo is None when the lower bound passes already (the bound is active); converged is False
    when even the upper bound fails.
    """
    lo = hi = float(np.clip(c_s, c_lo, c_hi))
    converged = True
    if ok(hi):
        while lo > c_lo:
            lo = max(c_lo, lo / 1.25)
            if not ok(lo):
                break
            hi = lo
        else:
            lo = None
    else:
        while not ok(hi):
            if hi >= c_hi:
                converged = False
                break
            lo, hi = hi, min(c_hi, hi * 1.25)
    if converged and lo is not None and ok(lo):
        lo = None  # the lower bound is below the level already
    if converged and lo is not None:
        while hi - lo > rtol_c * hi:
            mid = 0.5 * (lo + hi)
            if ok(mid):
                hi = mid
            else:
                lo = mid
    return lo, hi, converged


def _tune_message(converged, lo, hi, c_lo, c_hi, n_any, samples) -> str:
    """What the exact search found, in words."""
    if not converged:
        return f"even C_psi = {c_hi:.6g} N m s/rad (the upper bound) shimmies in {n_any} of {samples} samples"
    if lo is None:
        return f"the lower bound C_psi = {c_lo:.6g} N m s/rad is already below the level: the bound is active"
    return f"smallest C_psi bracketed in [{lo:.6g}, {hi:.6g}] N m s/rad; the end below the level is returned"


@model_keyword
def tune_damper_risk(
    params: Parameters,
    uncertain: list[Uncertain],
    v_min: float = 1.0,
    v_max: float = 80.0,
    *,
    model: GearModel | None = None,
    max_risk: float = 1e-3,
    samples: int = 10_000,
    seed: int = 0,
    load_rule: bool = False,
    c_bounds: tuple[float, float] = (0.1, 2000.0),
    n_speeds: int = 100,
    surrogate_samples: int = 256,
    surrogate_speeds: int = 40,
    soft_v: float = 0.05,
    soft_p: float = 0.02,
    rtol_c: float = 1e-3,
    criterion: str = "upper",
) -> RiskTuneResult:
    """The smallest nominal C_psi whose probability of shimmy anywhere in [v_min, v_max] is at most `max_risk`.

    "Shimmy" is an unstable straight run at some speed of an `n_speeds` grid. An uncertain C_psi is a
    tolerance around the nominal: its draws are scaled by C_psi / median. Two phases:

    1. **Smooth surrogate** on `surrogate_samples` fixed sets and a `surrogate_speeds` grid:
       p_smooth(C) = mean_i sigmoid(m_i / soft_p), m_i a soft maximum over speed (scale `soft_v`) of
       max Re lambda; safeguarded Newton steps on log p_smooth(C) = log max_risk in log C, the
       derivative by `jax.grad` through the eigenvalues.
    2. **Exact Monte Carlo**: from the surrogate's answer, bracket and bisect C (to `rtol_c`) on the
       number of `samples` sets (seed `seed`, the Routh-Hurwitz grid) that shimmy: the smallest C whose
       95 % Wilson interval lies below max_risk (`criterion="upper"`, the default: the level holds at 95 %
       confidence; it needs samples >= 3.84 / max_risk) or whose estimate is at most max_risk
       (`criterion="estimate"`).

    `soft_p` (1/s) must be well below the least damping of the modes that never go unstable (the
    lateral bending mode of nlg5 sits near -0.5 1/s): sigmoid(-0.5 / 0.02) = 1.4e-11 is the surrogate's floor.

    Raises:
        ArgumentError: for bad arguments (named); ParameterError when a draw leaves a key's range.
    """
    model = default_model(model)
    params, v_min, v_max = _check_design(model, params, v_min, v_max, max_risk, criterion)
    c_lo, c_hi = _check_bounds(c_bounds)
    samples = check_int("samples", samples, 1, MAX_SAMPLES)
    seed = check_int("seed", seed, 0, 2**32 - 1)
    uncertain = _check_tolerances(params, uncertain, load_rule)
    allowed = _allowed_count(criterion, max_risk, samples)

    # ----- 1. smooth surrogate ---------------------------------------------------------------------
    # A stream apart from the exact check's chunks.
    u_s = draw_uniforms(seed, 2**31, int(surrogate_samples), len(uncertain))
    b_s, f_s = _tolerance_sets(params, uncertain, u_s, int(surrogate_samples), load_rule)
    sp = jnp.linspace(v_min, v_max, int(surrogate_speeds))
    c0 = float(np.clip(float(params.C_psi), c_lo, c_hi)) if float(params.C_psi) > 0 else c_lo
    c_s, log = _surrogate_search(model, b_s, jnp.asarray(f_s), sp, c0, c_lo, c_hi, max_risk, soft_v, soft_p)

    # ----- 2. exact Monte Carlo ------------------------------------------------------------------
    exact = _ExactCheck(model, params, uncertain, np.linspace(v_min, v_max, int(n_speeds)), samples=samples,
                        seed=seed, load_rule=load_rule, c_bounds=c_bounds)
    lo, hi, converged = _bracket_and_bisect(lambda cval: exact.count(cval) <= allowed, c_s, c_lo, c_hi, rtol_c)
    n_any = exact.count(hi)
    low, high = wilson_interval(np.array([n_any]), samples)
    return RiskTuneResult(
        C_psi=hi, p_shimmy=n_any / samples, ci95=(float(low[0]), float(high[0])), samples=samples,
        max_risk=float(max_risk), verified=bool(converged and high[0] <= max_risk), surrogate_C_psi=c_s,
        surrogate_log=log, evaluations=exact.evaluations, converged=converged,
        message=_tune_message(converged, lo, hi, c_lo, c_hi, n_any, samples), params=params.replace(C_psi=hi))
