"""The first Lyapunov coefficient at a Hopf point: is the onset of shimmy safe or explosive?

Kuznetsov's n-dimensional formula (Elements of Applied Bifurcation Theory, 3rd ed., eq. (3.20)
and section 5.4). With A the Jacobian at the equilibrium, A q = i omega q, A^T p = -i omega p,
<q, q> = 1, <p, q> = 1 (<a, b> = conj(a) . b), and B, C the second and third derivatives of the
vector field there (`_multilinear`),

    l1 = 1 / (2 omega) Re[ <p, C(q, q, conj q)> - 2 <p, B(q, A^-1 B(q, conj q))>
                           + <p, B(conj q, (2 i omega I - A)^-1 B(q, q))> ].

The normal form on the centre manifold is z' = (mu + i omega) z + omega l1 z |z|^2 + ..., with
x = y_eq + z q + conj(z q) + ..., so l1 < 0: a small stable cycle grows gently from the Hopf point
(supercritical); l1 > 0: an unstable cycle bounds a shrinking basin, a finite disturbance sets off a
large shimmy below the critical speed (subcritical). Near the Hopf speed V_c the cycle has
|z|^2 = -mu' (V - V_c) / (omega l1), mu' = d Re(lambda) / dV, so the amplitude of the state k is

    2 |q_k| sqrt(-mu' (V - V_c) / (omega l1))     (`HopfPoint.predicted_amplitude_rad`).

Units: l1 is in the model's state units (SI: rad, rad/s, m), 1 / (s unit^2) with q normalised in
those units; its sign does not depend on them. Degenerate: |l1| <= `DEGENERATE_RTOL` * scale, with
scale = (|t_C| + |t_B1| + |t_B2|) / (2 omega) the sum of the moduli of the three terms whose
cancellation makes l1 vanish (the same units), i.e. the terms cancel to six digits.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..._checks import check_arg
from ..._errors import ArgumentError
from ..._jit import compiled_lightly
from ..._json import JsonResult
from ...models import GearModel
from ...models._convention import default_model, model_keyword
from ...models._params import Parameters
from ...models._runway import FlatRunway
from .._arguments import _check_params
from ._hopf import adjoint_vector, jacobian_at, refine_hopf
from ._multilinear import hopf_forms, second_derivatives

__all__ = ["DEGENERATE_RTOL", "HopfPoint", "criticality_label", "first_lyapunov", "hopf_point",
           "lyapunov_at_crossings", "lyapunov_gradients", "lyapunov_terms"]

_FLAT = FlatRunway()
DEGENERATE_RTOL = 1e-6
"""|l1| at or below this fraction of the sum of its terms' moduli counts as degenerate (a Bautin point)."""
CONVERGED_RTOL = 1e-8
"""The Hopf defining system's relative residual |(A - i omega) q| / (omega |q|) accepted as converged."""


def lyapunov_terms(f, y, A, omega, q, p):
    """(l1, scale) of the vector field `f` at `y` for the Hopf pair (omega, q, p). Jittable, differentiable.

    Args:
        f: the vector field of the state alone, y -> dy/dt.
        y: the equilibrium, shape (n,).
        A: the Jacobian there; omega > 0 (rad/s); q, p as in the module docstring.
    """
    n = y.shape[0]
    b_qqb, b_qq, c_qqqb = hopf_forms(f, y, q)
    h11 = jnp.linalg.solve(A, b_qqb)  # real
    h20 = jnp.linalg.solve(2j * omega * jnp.eye(n) - A, b_qq)
    # B(q, h11) (h11 is real) and B(conj q, h20) by multilinearity, in six real forms of one vmapped call.
    a, b, c, d = q.real, q.imag, h20.real, h20.imag
    r = second_derivatives(f, y, jnp.stack([a, b, a, b, a, b]), jnp.stack([h11, h11, c, d, d, c]))
    t_c = jnp.vdot(p, c_qqqb)
    t_b1 = -2.0 * jnp.vdot(p, r[0] + 1j * r[1])
    t_b2 = jnp.vdot(p, (r[2] + r[3]) + 1j * (r[4] - r[5]))
    l1 = (t_c + t_b1 + t_b2).real / (2.0 * omega)
    scale = (jnp.abs(t_c) + jnp.abs(t_b1) + jnp.abs(t_b2)) / (2.0 * jnp.abs(omega))
    return l1, scale


class _Hopf(NamedTuple):
    speed: jax.Array
    omega: jax.Array
    lyapunov_1: jax.Array
    scale: jax.Array
    transversality: jax.Array
    angle_factor: jax.Array
    equilibrium_ok: jax.Array
    residual: jax.Array


def hopf_core(model: GearModel, params: Parameters, V0, refine: bool = True, transversality: bool = True) -> _Hopf:
    """The Hopf point nearest V0 (m/s) and its first Lyapunov coefficient. Jittable, differentiable.

    `transversality=False` leaves d Re(lambda)/dV out (NaN): less to compile where it is not read.
    """
    h = refine_hopf(model, params, V0, refine=refine)
    p = adjoint_vector(h.A, h.omega, h.q)
    l1, scale = lyapunov_terms(lambda y: model.rhs(0.0, y, params, h.speed, _FLAT), h.y_eq, h.A, h.omega, h.q, p)
    if transversality:
        dA = jax.jvp(lambda v: jacobian_at(model, params, v)[0], (h.speed,), (jnp.ones_like(h.speed),))[1]
        mu_v = jnp.vdot(p, dA @ h.q).real
    else:
        mu_v = jnp.asarray(jnp.nan)
    qa = jnp.abs(h.q[model.index(model.angle)])
    return _Hopf(h.speed, h.omega, l1, scale, mu_v, 2.0 * qa, h.equilibrium_ok, h.residual)


def criticality_label(l1: float, scale: float) -> str | None:
    """"supercritical" (l1 < 0), "subcritical" (l1 > 0), "degenerate" (|l1| <= DEGENERATE_RTOL scale),
    or None where l1 is not finite (no Hopf point: a real eigenvalue crossing, a failed solve)."""
    if not (math.isfinite(l1) and math.isfinite(scale)):
        return None
    if abs(l1) <= DEGENERATE_RTOL * scale:
        return "degenerate"
    return "supercritical" if l1 < 0 else "subcritical"


@model_keyword
def first_lyapunov(params: Parameters, V, *, model: GearModel | None = None, refine: bool = True):
    """The first Lyapunov coefficient at the Hopf point nearest the speed V (m/s). Jittable, differentiable.

    The Hopf point is refined by Newton from V (`refine=False`: taken at V as it is), so derivatives
    in a parameter include the move of the Hopf speed with it. In the model's state units (see the
    module docstring); no checks (use `hopf_point` for a checked call with a status).
    """
    return hopf_core(default_model(model), params, V, refine).lyapunov_1


@eqx.filter_jit
def _hopf_jit(model, params, V0):
    return hopf_core(model, params, V0)


@eqx.filter_jit
def _gradient_jit(model, params, V0):
    # Forward mode: it compiles faster than reverse mode here (15 s against 22 s for Somieski).
    return jax.jacfwd(lambda p: hopf_core(model, p, V0).lyapunov_1)(params)


SET_BUCKETS = (16,)
"""Parameter sets per call of the crossings' l1 kernel (`_jit.in_buckets`): one size, one compilation per
model and `max_crossings`."""


@compiled_lightly
@eqx.filter_jit
def _sets_jit(model, params, speeds):
    def one(p, vs):
        h = jax.vmap(lambda v: hopf_core(model, p, v, refine=False, transversality=False))(vs)
        return h.lyapunov_1, h.scale, h.equilibrium_ok

    return jax.vmap(one)(params, speeds)


def lyapunov_at_crossings(model: GearModel, params: Parameters, speeds, is_hopf) -> tuple[np.ndarray, list]:
    """l1 and the criticality at the crossing speeds of a flat batch of parameter sets.

    The speeds are already on the boundary (bisection to 1e-8 m/s), so they are not refined again.

    Args:
        model: the gear model.
        params: a flat batch of parameter sets, leading axis b.
        speeds: crossing speeds, m/s, shape (b, k) (any positive value in unused slots).
        is_hopf: which slots hold a crossing of a complex pair, shape (b, k).

    Returns:
        (l1, kinds): l1 of shape (b, k), NaN where there is none (a real eigenvalue's crossing, an
        unused slot, a failed solve), and per set a list of k criticality labels (None there).
    """
    from ..._jit import call_compiled, in_buckets

    speeds, is_hopf = np.asarray(speeds, float), np.asarray(is_hopf, bool)
    b, k = speeds.shape
    if not is_hopf.any():
        return np.full((b, k), np.nan), [[None] * k for _ in range(b)]
    safe = np.where(is_hopf, speeds, speeds[is_hopf][0])
    l1, scale, ok = in_buckets(lambda piece: call_compiled(_sets_jit, model, piece[0], jnp.asarray(piece[1])),
                               (params, safe), SET_BUCKETS)
    good = is_hopf & ok & np.isfinite(l1)
    l1 = np.where(good, l1, np.nan)
    kinds = [[criticality_label(float(l1[i, j]), float(scale[i, j])) if good[i, j] else None for j in range(k)]
             for i in range(b)]
    return l1, kinds


@dataclasses.dataclass(frozen=True)
class HopfPoint(JsonResult):
    """A Hopf point of straight running and its criticality (plain values).

    Attributes:
        model: model name.
        speed_mps: the Hopf speed V_c, m/s (Newton-refined).
        frequency_hz: omega / (2 pi), Hz.
        lyapunov_1: the first Lyapunov coefficient (module docstring; NaN where status is not "ok").
        scale: the sum of its terms' moduli, the yardstick of "degenerate".
        criticality: "supercritical", "subcritical", "degenerate", or None (status not "ok").
        transversality: d Re(lambda) / dV at V_c, 1/m (> 0: the pair becomes unstable with speed).
        angle_factor: 2 |q_angle|: the angle's amplitude per unit |z| of the normal form.
        status: "ok", "equilibrium solve failed", "no complex pair" or "did not converge".
        residual: the relative residual of the defining system.
    """

    model: str
    speed_mps: float
    frequency_hz: float
    lyapunov_1: float
    scale: float
    criticality: str | None
    transversality: float
    angle_factor: float
    status: str
    residual: float

    def predicted_amplitude_rad(self, V):
        """The angle's amplitude of the normal form's cycle at speed(s) V, rad (NaN where none exists)."""
        omega = 2 * math.pi * self.frequency_hz
        r2 = -self.transversality * (np.asarray(V, float) - self.speed_mps) / (omega * self.lyapunov_1)
        return np.where(r2 >= 0, self.angle_factor * np.sqrt(np.abs(r2)), np.nan)


def _status(h: _Hopf) -> str:
    if not bool(h.equilibrium_ok):
        return "equilibrium solve failed"
    if not float(h.omega) > 0:
        return "no complex pair"
    if not (float(h.residual) <= CONVERGED_RTOL and np.isfinite(float(h.lyapunov_1))):
        return "did not converge"
    return "ok"


@model_keyword
def hopf_point(params: Parameters | None = None, V: float = 10.0, *, model: GearModel | None = None) -> HopfPoint:
    """The Hopf point nearest the speed V (m/s), Newton-refined, with its first Lyapunov coefficient.

    Args:
        params: one parameter set (the model's defaults if omitted).
        V: a speed near the Hopf point, m/s (e.g. a `critical_speeds` crossing).
        model: the gear model.

    Returns:
        `HopfPoint`, with a status per point (never a silent NaN).

    Raises:
        ArgumentError: for a bad speed or parameter set.
    """
    model = default_model(model)
    params = _check_params(model, params)
    if params.batch_shape:
        raise ArgumentError("params", f"batch of shape {params.batch_shape}", "one parameter set")
    V = float(model.check_speed(V, "V"))
    h = jax.tree_util.tree_map(np.asarray, _hopf_jit(model, params, jnp.asarray(V)))
    status = _status(h)
    ok = status == "ok"
    l1 = float(h.lyapunov_1) if ok else float("nan")
    scale = float(h.scale)
    return HopfPoint(model=model.name, speed_mps=float(h.speed), frequency_hz=float(h.omega) / (2 * math.pi),
                     lyapunov_1=l1, scale=scale, criticality=criticality_label(l1, scale) if ok else None,
                     transversality=float(h.transversality), angle_factor=float(h.angle_factor),
                     status=status, residual=float(h.residual))


@model_keyword
def lyapunov_gradients(params: Parameters | None = None, V: float = 10.0, *,
                       model: GearModel | None = None) -> dict[str, float]:
    """d l1 / d key for every parameter key, through the Hopf point nearest V (m/s).

    The Hopf speed moves with the parameter; its move is included (implicit differentiation of the
    Newton-refined defining system, `_hopf`). Units: l1's per unit of the key.

    Raises:
        ArgumentError: for a bad speed or parameter set, or where no Hopf point is found near V.
    """
    model = default_model(model)
    point = hopf_point(params, V, model=model)
    if point.status != "ok":
        raise ArgumentError("V", V, "a speed near a Hopf point of straight running", point.status)
    params = _check_params(model, params)
    g = _gradient_jit(model, params, jnp.asarray(check_arg("V", V, "positive", "m/s")))
    return {k: float(getattr(g, k)) for k in params.keys()}
