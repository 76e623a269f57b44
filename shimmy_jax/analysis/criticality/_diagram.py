"""The two-parameter bifurcation diagram of straight running: Hopf curves in (speed, y) and their points.

`bifurcation_diagram` finds the Hopf points on a few lines y = const (`critical_speeds`, each
refined by Newton), follows the Hopf curve through each by pseudo-arclength (`_curve`) in both
directions until it leaves the box [v_min, v_max] x [y_min, y_max], closes on itself, or reaches the
point limit, carries omega and l1 along it, and labels and refines its Bautin, double-Hopf and fold
points (`_codim2`). A start that lies on a curve already followed is skipped.
"""

from __future__ import annotations

import dataclasses
import math

import jax.numpy as jnp
import numpy as np

from ..._errors import ArgumentError, ParameterError
from ..._jit import call_compiled
from ..._json import plain
from ...models import GearModel
from ...models._convention import default_model
from ...models._params import Parameters
from .._arguments import _check_params, check_speed_range
from .._critical import critical_speeds
from ._bautin import bautin_terms
from ._codim2 import TESTS, event_frequencies, refine_event, test_values
from ._curve import curve_correct, curve_tangent, unpack, with_value
from ._cycle_folds import fold_cycle_curves
from ._hopf import refine_hopf_jit

__all__ = ["BifurcationDiagram", "bifurcation_diagram"]

@dataclasses.dataclass(frozen=True)
class BifurcationDiagram:
    """Hopf curves in (speed, y) and their codimension-two points (plain values).

    Attributes:
        model: model name.
        parameter: the second parameter's key (y).
        hopf_curves: one dict per curve: `speed_mps`, `y`, `frequency_hz`, `lyapunov_1` (lists, in
            order along the curve) and `end_reasons` (why each end stopped).
        points: one dict per point: `type` ("bautin", "double_hopf" or "fold"), `speed_mps`, `y`,
            `frequency_hz` ([f], or [f1, f2] at a double Hopf point), `lyapunov_2` (the second
            Lyapunov coefficient at a Bautin point, `_bautin`; None at the other points), `converged`
            (the refinement met its tolerance).
        fold_cycle_curves: the fold-of-cycles curves (empty unless `folds=True`): one dict per curve,
            `speed_mps`, `y`, `amplitude_rad` (the cycle's max |angle - equilibrium|, rad) and
            `end_reasons` (module `_cycle_folds`).
    """

    model: str
    parameter: str
    hopf_curves: list
    points: list
    fold_cycle_curves: list

    def to_json_dict(self) -> dict:
        """The `bifurcation` command's JSON object."""
        return plain({"parameter": self.parameter,
                      "hopf_curves": [{k: c[k] for k in ("speed_mps", "y", "frequency_hz", "lyapunov_1")}
                                      for c in self.hopf_curves],
                      "points": [{k: p[k] for k in ("type", "speed_mps", "y", "frequency_hz", "lyapunov_2")}
                                 for p in self.points],
                      "fold_cycle_curves": [{k: c[k] for k in ("speed_mps", "y", "amplitude_rad")}
                                            for c in self.fold_cycle_curves]})


def _starts(model, params, key, ys, v_min, v_max) -> list:
    """(u, c) of every Hopf point on the lines y = const, Newton-refined at fixed y."""
    out = []
    for y in ys:
        p = params.replace(**{key: float(y)})
        for cr in critical_speeds(p, v_min, v_max, model=model).report(lyapunov=False).crossings:
            if cr["frequency_hz"] <= 0:
                continue
            # as `bautin_terms`: one program
            h = call_compiled(refine_hopf_jit, model, p, jnp.asarray(cr["speed_mps"], jnp.float64))
            q = np.asarray(h.q)
            u = np.concatenate([[float(h.speed), float(y), float(h.omega)], q.real, q.imag])
            out.append((u, q))
    return out


def _trace(model, params, key, u0, q0, scale, box, ds, max_points):
    """Both halves of the curve through u0: (points, tangents, cs, end reasons), in order."""
    n = model.n_states
    halves, reasons = [], []
    closed = False
    for sign in (1.0, -1.0):
        if closed:
            halves.append([])
            reasons.append("the curve closed on itself")
            continue
        c = jnp.asarray(q0 / np.vdot(q0, q0))
        u = jnp.asarray(u0)
        t = call_compiled(curve_tangent, model, params, key, u, c, scale,
                          jnp.zeros(u0.size).at[1].set(sign).at[0].set(1e-3))
        if sign > 0:
            t_start = np.asarray(t)
        pts, step, reason = [], ds, "reached the point limit"
        while len(pts) < max_points // 2:
            u_new, res = call_compiled(curve_correct, model, params, key, u + step * t * scale, t, c, scale)
            if not float(res) < 1e-8:
                step /= 2
                if step < ds * 1e-3:
                    reason = "the corrector failed at the smallest step"
                    break
                continue
            V, y = float(u_new[0]), float(u_new[1])
            if not (box[0] <= V <= box[1] and box[2] <= y <= box[3]):
                reason = "left the parameter box"
                break
            q = np.asarray(unpack(u_new, n)[3])
            c = jnp.asarray(q / np.vdot(q, q))
            t = call_compiled(curve_tangent, model, params, key, u_new, c, scale, t)
            pts.append((np.asarray(u_new), np.asarray(t), c))
            u = u_new
            if len(pts) > 3 and np.linalg.norm((np.asarray(u)[:3] - u0[:3]) / np.asarray(scale)[:3]) < 0.6 * step:
                reason, closed = "the curve closed on itself", True
                break
            step = min(step * 1.3, 4 * ds)
        halves.append(pts)
        reasons.append(reason)
    c0 = jnp.asarray(q0 / np.vdot(q0, q0))
    ordered = list(reversed([(u, -t, c) for u, t, c in halves[1]])) + [(u0, t_start, c0)] + halves[0]
    return ordered, [reasons[1], reasons[0]]


def _events(model, params, key, ordered, scale) -> list:
    """Every sign change of a test function between neighbouring points, refined."""
    values = [test_values(model, params, key, jnp.asarray(u), t) for u, t, _ in ordered]
    points = []
    for i in range(len(ordered) - 1):
        (a, ta, ca), (b, _, _) = ordered[i], ordered[i + 1]
        for test in TESTS:
            ga, gb = values[i][test], values[i + 1][test]
            if not (math.isfinite(ga) and math.isfinite(gb)) or ga * gb > 0 or ga == gb:
                continue
            u, ok = refine_event(model, params, key, test, jnp.asarray(a), jnp.asarray(b), ga, gb, ca, scale,
                                 jnp.asarray(ta))
            u = np.asarray(u)
            l2 = None
            if test == "bautin":
                l2 = float(bautin_terms(model, with_value(params, key, float(u[1])), float(u[0])).lyapunov_2)
            points.append({"type": test, "speed_mps": float(u[0]), "y": float(u[1]),
                           "frequency_hz": event_frequencies(model, params, key, test, jnp.asarray(u)),
                           "lyapunov_2": l2 if l2 is None or math.isfinite(l2) else None, "converged": bool(ok)})
    return points, values


def _seen(point, points, scale) -> bool:
    """Whether `point` was found already (a double Hopf point lies on two curves)."""
    return any(p["type"] == point["type"] and abs(p["speed_mps"] - point["speed_mps"]) < 1e-6 * float(scale[0])
               and abs(p["y"] - point["y"]) < 1e-6 * float(scale[1]) for p in points)


def _on_curve(u, curves_u, scale, tol) -> bool:
    return any(np.min(np.linalg.norm((cu[:, :2] - u[:2]) / np.asarray(scale)[:2], axis=1)) < tol for cu in curves_u)


def bifurcation_diagram(
    params: Parameters | None = None,
    key: str = "M_friction",
    y_min: float = 0.0,
    y_max: float = 1.0,
    v_min: float = 0.5,
    v_max: float = 90.0,
    *,
    model: GearModel | None = None,
    ds: float = 0.02,
    max_points: int = 200,
    n_lines: int = 3,
    folds: bool = False,
) -> BifurcationDiagram:
    """Hopf curves of straight running in (speed, `key`) with their Bautin, double-Hopf and fold points.

    Args:
        params: the base parameter set (one set; the model's defaults if omitted).
        key: the second parameter (a key of the model's parameters), varied over [y_min, y_max].
        v_min, v_max: the speed range, m/s.
        model: the gear model.
        ds: the arclength step in scaled unknowns (V and y by their ranges); up to 4 ds.
        max_points: points per curve (Hopf and fold of cycles) at most.
        n_lines: lines y = const searched for starting Hopf points (>= 1).
        folds: also follow the fold-of-cycles curves (`_cycle_folds.fold_cycle_curves`), started on the
            same lines and on the lines y_B +- (y_max - y_min) / 100 and / 10 beside each Bautin point y_B, from the
            folds of cycle branches continued from their subcritical Hopf points. Slow: cycles by shooting.

    Returns:
        `BifurcationDiagram`; its `points` are refined on the curve (module `_codim2`).

    Raises:
        ArgumentError / ParameterError: naming the bad argument, its value and the accepted range.
    """
    model = default_model(model)
    params = _check_params(model, params)
    if params.batch_shape:
        raise ArgumentError("params", f"batch of shape {params.batch_shape}", "one parameter set")
    model.Params.check_key(key)
    bounds = []
    for name, value in (("y_min", y_min), ("y_max", y_max)):
        try:
            bounds.append(float(getattr(params.replace(**{key: value}), key)))  # the key's own range check
        except ParameterError as exc:
            raise ArgumentError(name, value, f"{exc.accepted}, the range of {key}", exc.reason) from None
    y_min, y_max = bounds
    if not y_min < y_max:
        raise ArgumentError("y_max", y_max, f"a value > y_min = {y_min:.6g}")
    v_min, v_max = check_speed_range(v_min, v_max)
    for name, value, low in (("max_points", max_points, 3), ("n_lines", n_lines, 1)):
        if int(value) != value or value < low:
            raise ArgumentError(name, value, f"an integer >= {low}")
    if not (math.isfinite(ds) and 0 < ds <= 0.25):
        raise ArgumentError("ds", ds, "0 < ds <= 0.25")
    box = (v_min, v_max, y_min, y_max)
    curves, points, curves_u = [], [], []
    for u0, q0 in _starts(model, params, key, np.linspace(y_min, y_max, int(n_lines)), v_min, v_max):
        scale = jnp.asarray(np.concatenate([[v_max - v_min, y_max - y_min, abs(u0[2])], np.ones(u0.size - 3)]))
        if _on_curve(u0, curves_u, scale, 2 * ds):
            continue
        ordered, reasons = _trace(model, params, key, u0, q0, scale, box, ds, int(max_points))
        found, values = _events(model, params, key, ordered, scale)
        us = np.array([u for u, _, _ in ordered])
        curves_u.append(us)
        points.extend(f for f in found if not _seen(f, points, scale))
        curves.append({"speed_mps": us[:, 0].tolist(), "y": us[:, 1].tolist(),
                       "frequency_hz": (us[:, 2] / (2 * math.pi)).tolist(),
                       "lyapunov_1": [v["bautin"] for v in values], "end_reasons": reasons})
    fold_curves = []
    if folds:
        ys = list(np.linspace(y_min, y_max, int(n_lines)))
        for p in points:
            if p["type"] == "bautin":
                ys += [p["y"] + sign * frac * (y_max - y_min) for sign in (-1, 1) for frac in (0.01, 0.1)
                       if y_min <= p["y"] + sign * frac * (y_max - y_min) <= y_max]
        fold_curves = fold_cycle_curves(model, params, key, sorted(ys), box, ds=ds, max_points=int(max_points))
    return BifurcationDiagram(model=model.name, parameter=key, hopf_curves=curves, points=points,
                              fold_cycle_curves=fold_curves)
