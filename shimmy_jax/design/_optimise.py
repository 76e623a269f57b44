"""Design optimisation with optax: damper tuning on the eigenvalues.

Robust amplitude minimisation (`robust_minimise`, in `_robust`) is described in its docstring
and in docs/optimisation.md; the eigenvalue objective and the fine-grid check are in
`_objective`. The rest of this note is about damper tuning.

Damper tuning (`tune_damper`) looks for the smallest torsional damping C_psi
(optionally with the torsional stiffness K_psi, inside user bounds) for which
straight running is stable with a margin over a speed range and a load range:

    max over V in [v_min, v_max], F_z in [fz_min, fz_max], modes k of Re lambda_k <= -margin.

1. **Smooth phase (optax).** The design variables are u = log(p) (positivity by
   reparametrisation; bounds by projection, i.e. clipping u after each step).
   The constraint is smoothed by a soft maximum over a coarse grid of speeds and
   loads and over every eigenvalue, s * logsumexp(Re lambda / s), which is never
   below the true maximum on that grid (so it errs on the safe side), and
   enforced by a quadratic penalty:

       J(u) = C_psi / C_ref + rho * max(0, softmax + margin)^2.

   Adam (gradient clipped to norm 1, step decaying tenfold over the run) runs
   for a fixed budget; the log holds J, the soft maximum and the
   design at every iteration.
2. **Feasibility restoration (bisection).** With K_psi fixed at the smooth
   phase's value, C_psi is bisected between a design the fine-grid check finds
   unstable and one it finds stable. The fine-grid check evaluates the largest
   real part on `n_check` speeds times the loads and then zooms twice on the
   worst cell, so a narrow peak between grid points is not missed. The answer
   is the stable end of the final bracket, so it passes the check by
   construction; `max_real_part` is that check's value.

Failures are reported, not hidden: if the design is unstable even at the upper
bound of C_psi (and K_psi), `TuneResult.converged` is False with the reason.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Sequence

import jax.numpy as jnp
import numpy as np
import optax

from .._checks import check_arg
from .._errors import ArgumentError
from .._jit import call_compiled
from .._json import plain
from ..analysis._arguments import check_speed_range
from ..models import GearModel
from ..models._convention import default_model, model_keyword
from ..models._params import Parameters
from ._objective import _objective_and_grad, max_real_part_check

__all__ = ["TuneResult", "tune_damper", "TUNABLE"]

TUNABLE = ("C_psi", "K_psi")
"""Parameters `tune_damper` may vary (C_psi always, K_psi optionally)."""


@dataclasses.dataclass(frozen=True)
class TuneResult:
    """The outcome of `tune_damper`.

    Attributes:
        C_psi: tuned torsional damping, N m s/rad (the stable end of the final bisection).
        K_psi: torsional stiffness of the design, N m/rad.
        max_real_part: largest real part of the design on the fine check, 1/s.
        worst_speed_mps, worst_load_n: where it occurs.
        iterations: optax iterations run.
        converged: True only if a design inside the bounds passes the check.
        message: what happened, in words.
        margin: the required margin, 1/s.
        log: one dict per optax iteration (objective, soft maximum, C_psi, K_psi).
        bisection: list of (C_psi, max real part) pairs evaluated in the restoration.
        smooth_C_psi, smooth_K_psi: the design at the end of the optax phase.
        params: the tuned parameter set.
    """

    C_psi: float
    K_psi: float
    max_real_part: float
    worst_speed_mps: float
    worst_load_n: float
    iterations: int
    converged: bool
    message: str
    margin: float
    log: list
    bisection: list
    smooth_C_psi: float
    smooth_K_psi: float
    params: Parameters

    def to_json_dict(self) -> dict:
        """The command line's JSON object."""
        return plain({"C_psi": self.C_psi, "K_psi": self.K_psi, "max_real_part": self.max_real_part,
                "iterations": self.iterations, "converged": self.converged})

    def to_json(self) -> str:
        """`to_json_dict()` as one line of JSON."""
        return json.dumps(self.to_json_dict())

    def summary(self) -> str:
        state = "converged" if self.converged else "NOT converged"
        return (f"tune-damper {state}: C_psi = {self.C_psi:.6g} N m s/rad, K_psi = {self.K_psi:.6g} N m/rad, "
                f"largest real part {self.max_real_part:.4g} 1/s (required <= {0.0 - self.margin:.4g}) at "
                f"{self.worst_speed_mps:.4g} m/s, F_z = {self.worst_load_n:.6g} N; {self.iterations} optax "
                f"iterations (smooth phase ended at C_psi = {self.smooth_C_psi:.6g}, K_psi = "
                f"{self.smooth_K_psi:.6g}), {len(self.bisection)} bisection checks. {self.message}")


def _check_bounds(name, lo, hi, unit):
    """Checks (lower, upper) bounds of parameter `name`; errors name `"<name> lower bound"` etc."""
    lo = float(check_arg(f"{name} lower bound", lo, "positive", unit))
    hi = float(check_arg(f"{name} upper bound", hi, "positive", unit))
    if not lo < hi:
        raise ArgumentError(f"{name} bounds", (lo, hi), f"lower < upper ({unit})")
    return lo, hi


def check_tune_args(model, params, v_min, v_max, *, fz_range=None, margin=0.0, free=("C_psi",),
                    c_bounds=(0.1, 2000.0), k_bounds=None, n_speeds=60, n_loads=5, n_check=401, iterations=200):
    """The eager checks of `tune_damper` (same arguments), without any computation.

    Returns:
        (v_min, v_max, margin, free, c_lo, c_hi, k_lo, k_hi, loads), checked.

    Raises:
        ArgumentError: naming the library argument (`v_min`, `C_psi bounds`, `k_bounds`, ...).
    """
    for k in ("C_psi", "K_psi", "F_z"):
        if k not in params.keys():
            raise ArgumentError("model", model.name, "a model with parameters C_psi, K_psi and F_z")
    if params.batch_shape != ():
        raise ArgumentError("params", f"batch shape {params.batch_shape}", "a single parameter set")
    v_min, v_max = check_speed_range(v_min, v_max, names=("v_min", "v_max"))
    margin = float(check_arg("margin", margin, "nonnegative", "1/s"))
    free = tuple(free)
    if not free or free[0] != "C_psi" or any(f not in TUNABLE for f in free) or len(set(free)) != len(free):
        raise ArgumentError("free", ",".join(free), "C_psi or C_psi,K_psi")
    c_lo, c_hi = _check_bounds("C_psi", *c_bounds, "N m s/rad")
    if "K_psi" in free:
        if k_bounds is None:
            raise ArgumentError("k_bounds", None, "bounds of K_psi (N m/rad) when K_psi is free")
        k_lo, k_hi = _check_bounds("K_psi", *k_bounds, "N m/rad")
    else:
        k_lo = k_hi = float(params.K_psi)
    if fz_range is None:
        loads = np.array([float(params.F_z)])
    else:
        fz_lo = float(check_arg("fz_min", fz_range[0], "nonnegative", "N"))
        fz_hi = float(check_arg("fz_max", fz_range[1], "nonnegative", "N"))
        if not fz_lo <= fz_hi:
            raise ArgumentError("fz_max", fz_hi, f"a load >= fz_min = {fz_lo:.6g} N")
        loads = np.linspace(fz_lo, fz_hi, max(1, int(n_loads)) if fz_hi > fz_lo else 1)
    for name, value, lo in (("n_speeds", n_speeds, 3), ("n_check", n_check, 3), ("iterations", iterations, 0)):
        if int(value) != value or value < lo:
            raise ArgumentError(name, value, f"an integer >= {lo}")

    return v_min, v_max, margin, free, c_lo, c_hi, k_lo, k_hi, loads



@model_keyword
def tune_damper(
    params: Parameters,
    v_min: float = 1.0,
    v_max: float = 80.0,
    *,
    model: GearModel | None = None,
    fz_range: tuple[float, float] | None = None,
    margin: float = 0.0,
    free: Sequence[str] = ("C_psi",),
    c_bounds: tuple[float, float] = (0.1, 2000.0),
    k_bounds: tuple[float, float] | None = None,
    n_speeds: int = 60,
    n_loads: int = 5,
    n_check: int = 401,
    iterations: int = 200,
    learning_rate: float = 0.05,
    rho: float = 100.0,
    scale: float = 0.05,
    rtol_c: float = 1e-4,
) -> TuneResult:
    """The smallest C_psi (and a K_psi within bounds) free of shimmy with a margin.

    Args:
        model: gear model with parameters C_psi, K_psi and F_z (e.g. `NLG5()`).
        params: the starting parameter set (its C_psi and K_psi start the search).
        v_min, v_max: speed range, m/s (0 < v_min < v_max).
        fz_range: (fz_min, fz_max) static vertical load range, N; None keeps `params.F_z`.
        margin: required stability margin, 1/s: largest real part <= -margin (>= 0).
        free: parameters to vary: ("C_psi",) or ("C_psi", "K_psi").
        c_bounds: (lower, upper) bounds of C_psi, N m s/rad.
        k_bounds: (lower, upper) bounds of K_psi, N m/rad (required when K_psi is free).
        n_speeds, n_loads: coarse grid of the smooth phase.
        n_check: speeds of the fine feasibility check (then two zooms on the worst cell).
        iterations: optax (Adam) iterations of the smooth phase.
        learning_rate: Adam step on log(p).
        rho: penalty weight, per (1/s)^2.
        scale: soft-maximum scale, 1/s.
        rtol_c: relative width of the final C_psi bracket.

    Returns:
        `TuneResult`; `converged` is False when no design inside the bounds is stable.

    Raises:
        ArgumentError: for bad ranges, bounds or free parameters.
    """
    model = default_model(model)
    v_min, v_max, margin, free, c_lo, c_hi, k_lo, k_hi, loads = check_tune_args(
        model, params, v_min, v_max, fz_range=fz_range, margin=margin, free=free, c_bounds=c_bounds,
        k_bounds=k_bounds, n_speeds=n_speeds, n_loads=n_loads, n_check=n_check, iterations=iterations)

    def check(c, k):
        p = params.replace(C_psi=c, K_psi=k)
        return max_real_part_check(model, p, v_min, v_max, loads, n_check=n_check)

    c_s, k_s, log = _smooth_phase(model, params, free, loads, v_min, v_max, (c_lo, c_hi), (k_lo, k_hi),
                                  n_speeds=n_speeds, iterations=iterations, learning_rate=learning_rate, rho=rho,
                                  margin=margin, scale=scale)

    # ----- feasibility restoration by bisection on C_psi at K_psi = k_s ---------------------------
    bisection = []

    def feasible(c):
        r = check(c, k_s)
        bisection.append((c, r[0]))
        return r[0] <= -margin, r

    lo, hi, r_hi, ok = _bracket(feasible, c_s, c_lo, c_hi)
    if not ok:
        msg = (f"no stable design inside the bounds: at C_psi = {c_hi:.6g} (upper bound) and K_psi = "
               f"{k_s:.6g} the largest real part is {r_hi[0]:.4g} 1/s > {-margin:.4g} 1/s (at "
               f"{r_hi[1]:.4g} m/s, F_z = {r_hi[2]:.6g} N)")
        return TuneResult(C_psi=c_hi, K_psi=k_s, max_real_part=r_hi[0], worst_speed_mps=r_hi[1],
                          worst_load_n=r_hi[2], iterations=len(log), converged=False, message=msg,
                          margin=margin, log=log, bisection=bisection, smooth_C_psi=c_s, smooth_K_psi=k_s,
                          params=params.replace(C_psi=c_hi, K_psi=k_s))
    if hi <= c_lo:
        message = f"the lower bound C_psi = {c_lo:.6g} N m s/rad is already stable: the bound is active"
    else:
        lo, hi, r_hi = _bisect(feasible, lo, hi, r_hi, rtol_c)
        message = (f"smallest stable C_psi bracketed in [{lo:.6g}, {hi:.6g}] N m s/rad "
                   f"(relative width {(hi - lo) / hi:.1e}); the stable end is returned")
    return TuneResult(C_psi=hi, K_psi=k_s, max_real_part=r_hi[0], worst_speed_mps=r_hi[1], worst_load_n=r_hi[2],
                      iterations=len(log), converged=True, message=message, margin=margin, log=log,
                      bisection=bisection, smooth_C_psi=c_s, smooth_K_psi=k_s,
                      params=params.replace(C_psi=hi, K_psi=k_s))


def _smooth_phase(model, params, free, loads, v_min, v_max, c_bounds, k_bounds, *, n_speeds, iterations,
                  learning_rate, rho, margin, scale):
    """The optax phase: Adam on u = log(p) against the penalised soft maximum; returns (C_psi, K_psi, log)."""
    (c_lo, c_hi), (k_lo, k_hi) = c_bounds, k_bounds
    c0 = float(np.clip(float(params.C_psi), c_lo, c_hi)) if float(params.C_psi) > 0 else c_lo
    k0 = float(np.clip(float(params.K_psi), k_lo, k_hi))
    u_lo = np.log([c_lo, k_lo])[: len(free)]
    u_hi = np.log([c_hi, k_hi])[: len(free)]
    u = jnp.asarray(np.log([c0, k0])[: len(free)])
    speeds = jnp.linspace(v_min, v_max, int(n_speeds))
    # The penalty's gradient is orders of magnitude larger than the cost's while the design is
    # unstable: clipping keeps Adam's second-moment estimate from freezing the later, small steps,
    # and the decaying step lets the iterate settle at the constraint.
    schedule = optax.exponential_decay(learning_rate, transition_steps=max(1, int(iterations)), decay_rate=0.1)
    opt = optax.chain(optax.clip_by_global_norm(1.0), optax.adam(schedule))
    state = opt.init(u)
    log = []
    for it in range(int(iterations)):
        val, smax, g = call_compiled(_objective_and_grad, model, params, free, u, speeds, jnp.asarray(loads), c0,
                                     rho, margin, scale)
        val, smax, g = float(val), float(smax), np.asarray(g)
        design = np.exp(np.asarray(u))
        log.append({"iteration": it, "objective": val, "soft_max_real_part": smax, "C_psi": float(design[0]),
                    "K_psi": float(design[1]) if len(free) > 1 else k0, "skipped": False})
        if not (math.isfinite(val) and np.all(np.isfinite(g))):
            # A failed eigen-analysis: keep the last good design and stop the smooth phase.
            log[-1]["skipped"] = True
            break
        updates, state = opt.update(jnp.asarray(g), state, u)
        u = jnp.clip(optax.apply_updates(u, updates), u_lo, u_hi)
    # exp(log(bound)) can land one rounding step outside the bound: clip in linear space.
    design = np.clip(np.exp(np.asarray(u)), [c_lo, k_lo][: len(free)], [c_hi, k_hi][: len(free)])
    c_s = float(design[0])
    k_s = float(design[1]) if len(free) > 1 else k0
    return c_s, k_s, log


def _bracket(feasible, c_s, c_lo, c_hi):
    """A bracket [lo, hi] of the smallest stable C_psi, walked from `c_s` by factors of 1.5.

    Returns:
        (lo, hi, check at hi, ok): `hi` passes `feasible`; ok is False when not even `c_hi` does.
    """
    ok_s, r_s = feasible(c_s)
    if ok_s:
        hi, r_hi = c_s, r_s
        lo = c_s
        while True:  # walk down until infeasible or the lower bound
            lo = max(c_lo, lo / 1.5)
            ok_lo, r_lo = feasible(lo)
            if not ok_lo:
                break
            hi, r_hi = lo, r_lo
            if lo <= c_lo:
                break
        return lo, hi, r_hi, True
    lo = c_s
    hi, r_hi = c_s, r_s  # the smooth design itself when it already sits at the upper bound
    ok_hi = False
    while hi < c_hi:
        hi = min(c_hi, hi * 1.5)
        ok_hi, r_hi = feasible(hi)
        if ok_hi:
            break
        lo = hi
    return lo, hi, r_hi, ok_hi


def _bisect(feasible, lo, hi, r_hi, rtol_c):
    """Halves [lo, hi] (`lo` unstable, `hi` stable) until its relative width is at most `rtol_c`."""
    while hi - lo > rtol_c * hi:
        mid = 0.5 * (lo + hi)
        ok_m, r_m = feasible(mid)
        if ok_m:
            hi, r_hi = mid, r_m
        else:
            lo = mid
    return lo, hi, r_hi
