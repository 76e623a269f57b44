"""The solve of a run at changing speed, and its vmap over (profile, realisation, parameter set) lanes.

The models take a constant speed V in their arguments and read the runway at V t. A run at
speed V(t) passes them, at each time t, the speed V(t) and a runway adapter (`AtDistance`)
that returns the wrapped runway's profile at the distance run x(t) whatever position the model
asks for. So the model sees q = q(x(t)) and, since it forms dq/dt = V dq/dx with V = V(t),
dq/dt = V(t) q'(x(t)), as the spec's "Changing speed" section requires; every other V in the
equations (gyroscopic coefficient, tire lag) is V(t) too. With a constant profile the adapter
returns exactly the value the model would have read (x = V0 t), so the vector field is unchanged.

`rollout_core` is one such run (jittable and differentiable); `_lanes_solve` is a chunk of them in
one `jax.vmap`; the helpers below lay the inputs out with the leading axes (profile P, realisation
R, parameter set S) that the lanes index.
"""

from __future__ import annotations

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..._jit import checks_without_callbacks
from ...models import GearModel
from ...models._params import Parameters
from ...models._runway import RoughRunway, Runway
from .._metrics import steady_amplitude
from .._solve import _status_code
from .._speed import LinearSpeed, SpeedProfile

__all__ = ["AtDistance", "rollout_core", "peak_amplitude"]


class AtDistance(Runway):
    """A runway read at a fixed distance `x` whatever position it is asked for.

    Built inside the vector field at each time t with x = x(t), the distance run: a model that
    evaluates `runway.profile(V t)` then gets the wrapped runway at x(t). Exact for every profile
    (no approximation of x(t) by V(t) t).
    """

    runway: Runway
    x: jax.Array

    def profile(self, x):
        del x
        return self.runway.profile(self.x)


class _Field(eqx.Module):
    model: GearModel

    def __call__(self, t, y, args):
        params, profile, runway = args
        V = profile.speed(t)
        return self.model.vector_field(t, y, (params, V, AtDistance(runway, profile.distance(t))))


def rollout_core(model: GearModel, params: Parameters, profile: SpeedProfile, runway: Runway, y0, ts, *,
                 rtol, atol, max_steps: int, adjoint=None):
    """One run along `profile` from `ts[0]` to `ts[-1]`, saving on `ts`. Jittable and differentiable.

    `ts` must be increasing: diffrax's check of it is traced without a host callback
    (`_jit.checks_without_callbacks`), as every caller passes a rollout's own save grid.

    Returns:
        (ys (n_save, n_states), NaN past a failure; t_end, s; status code (`STATUS_NAMES`); steps).
    """
    # Every caller (`_lanes_solve`, the rollout tuning) passes the rollout's own save grid, increasing
    # from 0: valid by construction.
    with checks_without_callbacks():
        sol = diffrax.diffeqsolve(
            diffrax.ODETerm(_Field(model)), diffrax.Dopri5(), t0=ts[0], t1=ts[-1], dt0=None,
            y0=jnp.asarray(y0, jnp.float64), args=(params, profile, runway),
            saveat=diffrax.SaveAt(subs=[diffrax.SubSaveAt(ts=ts), diffrax.SubSaveAt(t1=True)]),
            stepsize_controller=diffrax.PIDController(rtol=rtol, atol=atol), max_steps=max_steps,
            adjoint=diffrax.RecursiveCheckpointAdjoint() if adjoint is None else adjoint,
            event=diffrax.Event(lambda t, y, args, **kw: model.out_of_bounds(y)), throw=False)
    ys = sol.ys[0]
    t_end = sol.ts[1][-1]
    status = _status_code(sol.result, jnp.where((ts <= t_end)[:, None], ys, 0.0))
    ys = jnp.where((ts <= t_end)[:, None] & ~jnp.all(jnp.isinf(ys), axis=-1, keepdims=True), ys, jnp.nan)
    return ys, t_end, status, sol.stats["num_steps"]


def peak_amplitude(samples, equilibrium=0.0):
    """The peak |psi - psi_eq| of a run: the largest sample refined by the vertex of the parabola
    through it and its two neighbours (`steady_amplitude` over the whole run).

    Differentiable wherever the largest sample does not change; where it changes the refined value
    is continuous (both neighbouring vertices give the same peak to O((2 pi f dt)^4)), which is what
    makes its gradient agree with finite differences.
    """
    return steady_amplitude(samples, equilibrium)


@eqx.filter_jit
def _lanes_solve(lanes, model, params, profile, runways, y0s, ts, rtol, atol, max_steps):
    """The runs of `lanes` (shape (m, 3): profile, realisation, parameter-set index) in one vmap of `rollout_core`.

    `profile`, `runways` and `params` carry leading axes P, R and S (a runway without arrays, such as
    the flat one, has no axis); `y0s` has shape (P, S, n_states). Returns arrays with leading axis m.
    """

    def lane(idx):
        i, r, k = idx[0], idx[1], idx[2]
        pr = jax.tree_util.tree_map(lambda a: a[i], profile)
        rw = jax.tree_util.tree_map(lambda a: a[r], runways)
        p = jax.tree_util.tree_map(lambda a: a[k], params)
        return rollout_core(model, p, pr, rw, y0s[i, k], ts, rtol=rtol, atol=atol, max_steps=max_steps)

    return jax.vmap(lane)(lanes)


@eqx.filter_jit
def _prepare(model, params, profile, ts, psi0):
    """Initial states (P, S, n) (the equilibrium at V(0), psi displaced by psi0), psi_eq (S,) (the straight-running
    angle at V(0) of the first profile: independent of V for every shipped model), V and x on `ts` (P, n_save)."""
    k = model.index(model.angle)
    v_start = jax.vmap(lambda pr: pr.speed(0.0))(profile)
    y0s = jax.vmap(lambda v: jax.vmap(lambda p: model.initial_state(p, v, psi0))(params))(v_start)
    psi_eq = jax.vmap(lambda p: model.equilibrium(p, v_start[0])[k])(params)
    speeds = jax.vmap(lambda pr: jax.vmap(pr.speed)(ts))(profile)
    dist = jax.vmap(lambda pr: jax.vmap(pr.distance)(ts))(profile)
    return y0s, psi_eq, speeds, dist


@eqx.filter_jit
def _lane_speeds(profile, ip, tq):
    """V of profile ip[j] at the times tq[j], shape (m, q)."""
    return jax.vmap(lambda i, t: jax.vmap(jax.tree_util.tree_map(lambda a: a[i], profile).speed)(t))(ip, tq)


def _lane_params(params):
    """The parameter sets as a flat batch of shape (S,) (S = 1 for one set), and S."""
    shape = params.batch_shape
    n = int(np.prod(shape)) if shape else 1
    fields = {k: jnp.broadcast_to(jnp.asarray(getattr(params, k), jnp.float64), (n,)) for k in params.keys()}
    return type(params)(**fields), n


def _batched_profile(profile):
    """The profile with a leading profile axis P (P = 1 for a single profile)."""
    if isinstance(profile, LinearSpeed):
        return jax.tree_util.tree_map(lambda a: jnp.atleast_1d(a), profile)
    return jax.tree_util.tree_map(lambda a: a[None], profile)


def _lane_runways(runway, realisations: int, seed: int):
    """The runway of each realisation, leading axis R: `fold_in(key(seed), r)` for a rough runway, else R = 1."""
    if isinstance(runway, RoughRunway):
        keys = jax.vmap(lambda r: jax.random.fold_in(jax.random.key(seed), r))(jnp.arange(realisations))
        return jax.vmap(runway.realise)(keys)
    return jax.tree_util.tree_map(lambda x: x[None], runway)
