"""The jittable residuals of a fit: shooting windows solved by Diffrax, weighted data misfits, defects.

The unknowns are `x = {"theta": (P,), "u": (W, n)}`: the free parameters in a scaled space (log of
value / start for positive parameters, value / start - 1 otherwise) and each window's initial state
as (y0 - guess) / scale. Each window is one Dopri5 solve with forward-mode derivatives
(`diffrax.ForwardMode`, what the Gauss-Newton Jacobian needs), all windows vmapped; the residuals
are the channel misfits divided by their noise level, and, between consecutive windows of a record,
the continuity defects (end state of a window minus initial state of the next, in state scales)
times a large weight, and a weak prior on the states (`PRIOR_WEIGHT`). Padding and fixed components carry zero masks.
"""

from __future__ import annotations

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp

from ..._jit import checks_without_callbacks
from ...models import GearModel
from ...models._params import G_STANDARD
from ...models._runway import FlatRunway

__all__ = ["Kernel", "PRIOR_WEIGHT"]

PRIOR_WEIGHT = 1e-3
"""Weight of a weak prior on the fitted initial states, (y0 - guess) / scale: 1/1000 of a state scale costs
as much as a sample a standard deviation off. It pins the directions the records hardly see (the strut's
slow vertical motion in a short window, say), which would otherwise leave the Gauss-Newton steps
wandering, and changes a well-determined state by a negligible fraction of its uncertainty."""


class Kernel(eqx.Module):
    """The static description of a fit's residual function (hashable: a compile-cache key)."""

    model: GearModel
    free: tuple[str, ...] = eqx.field(static=True)
    channels: tuple[str, ...] = eqx.field(static=True)
    load_rule: bool = eqx.field(static=True)
    rtol: float = eqx.field(static=True)
    atol: float = eqx.field(static=True)
    max_steps: int = eqx.field(static=True)

    def params(self, theta, a):
        """The parameter set at scaled values `theta` (only the entries with theta_mask 1 move)."""
        th = theta * a["theta_mask"]
        vals = a["p0"] * jnp.where(a["log_mask"], jnp.exp(th), 1.0 + th)
        p = eqx.tree_at(lambda q: tuple(getattr(q, k) for k in self.free), a["base"],
                        tuple(vals[i] for i in range(len(self.free))))
        if self.load_rule:
            p = eqx.tree_at(lambda q: q.F_z, p, p.M_s * G_STANDARD)
        return p

    def tolerances(self, a):
        """(rtol, atol) of the window solves: the arguments' "ode_tol" where given (traced, so that stages
        solved to different tolerances share one compiled program), else the kernel's own."""
        return a["ode_tol"] if "ode_tol" in a else (self.rtol, self.atol)

    def _observe(self, ys, p):
        outs = None
        cols = []
        for c in self.channels:
            if c in self.model.state_names:
                cols.append(ys[..., self.model.index(c)])
            else:
                outs = self.model.outputs(ys, p) if outs is None else outs
                cols.append(outs[c][0])
        return jnp.stack(cols, axis=-1)

    def _solve(self, p, y0, t0, t1, ts, tv, vv, tol):
        """One Dopri5 solve of a window: (the states on ts, the end state)."""
        runway = FlatRunway()

        def field(t, y, args):
            return self.model.vector_field(t, y, (args, jnp.interp(t, tv, vv), runway))

        # The windows' sample times come from records checked strictly increasing (`_records`), padded
        # inside each window: valid by construction.
        with checks_without_callbacks():
            sol = diffrax.diffeqsolve(
                diffrax.ODETerm(field), diffrax.Dopri5(), t0=t0, t1=t1, dt0=None, y0=y0, args=p,
                saveat=diffrax.SaveAt(subs=[diffrax.SubSaveAt(ts=ts), diffrax.SubSaveAt(t1=True)]),
                stepsize_controller=diffrax.PIDController(rtol=tol[0], atol=tol[1]),
                max_steps=self.max_steps, adjoint=diffrax.ForwardMode(), throw=False,
                event=diffrax.Event(lambda t, y, args, **kw: self.model.out_of_bounds(y)))
        return sol.ys[0], sol.ys[1][-1]

    def _window(self, theta, y0, win, a):
        """One window: (its channels on its samples (S, C), its end state (n,))."""
        p = self.params(theta, a)
        ys, y_end = self._solve(p, y0, *win, self.tolerances(a))
        return self._observe(ys, p), y_end, ys

    def _windows(self, theta, y0, a):
        """All windows (vmapped), with a JVP from each window's own Jacobian.

        A window depends on the P parameters and its own n initial states only, so its Jacobian is
        P + n forward-mode tangents, whatever the number of windows; pushing every unknown of the fit
        through every window (what a plain JVP of the vmapped solves does once the Jacobian is
        materialised) would cost W times more.
        """
        @jax.custom_jvp
        def run(theta, y0, a):
            win = (a["t0"], a["t1"], a["ts"], a["tv"], a["vv"])
            obs, y_end, _ = jax.vmap(self._window, in_axes=(None, 0, 0, None))(theta, y0, win, a)
            return obs, y_end

        @run.defjvp
        def run_jvp(primals, tangents):
            theta, y0, a = primals  # the data's tangents are zero: no derivative with respect to them
            dtheta, dy0, _ = tangents
            win = (a["t0"], a["t1"], a["ts"], a["tv"], a["vv"])

            def local(y0_w, win_w):
                def f(th, y):
                    obs, y_end, _ = self._window(th, y, win_w, a)
                    return (obs, y_end), (obs, y_end)

                return jax.jacfwd(f, argnums=(0, 1), has_aux=True)(theta, y0_w)

            ((obs_th, obs_y), (end_th, end_y)), (obs, y_end) = jax.vmap(local)(y0, win)
            d_obs = jnp.einsum("wscp,p->wsc", obs_th, dtheta) + jnp.einsum("wscn,wn->wsc", obs_y, dy0)
            d_end = jnp.einsum("wmp,p->wm", end_th, dtheta) + jnp.einsum("wmn,wn->wm", end_y, dy0)
            return (obs, y_end), (d_obs, d_end)

        return run(theta, y0, jax.lax.stop_gradient(a))

    def predict(self, x, a):
        """(the channels on every window's samples (W, S, C), the states there (W, S, n), the end
        states (W, n), the initial states (W, n)); not for differentiation (see `residuals`)."""
        y0 = a["y_guess"] + a["scale"] * x["u"] * a["u_mask"]
        win = (a["t0"], a["t1"], a["ts"], a["tv"], a["vv"])
        obs, y_end, ys = jax.vmap(self._window, in_axes=(None, 0, 0, None))(x["theta"], y0, win, a)
        return obs, ys, y_end, y0

    def residuals(self, x, a):
        """The weighted residual vector: data misfits, then the continuity defects."""
        y0 = a["y_guess"] + a["scale"] * x["u"] * a["u_mask"]
        obs, y_end = self._windows(x["theta"], y0, a)
        data = (obs - a["z"]) * a["winv"][:, None, :] * a["mask"]
        nxt = jnp.maximum(a["nxt"], 0)
        defect = (y_end - y0[nxt]) / a["scale"][nxt] * a["defect_mask"] * a["wc"]
        prior = x["u"] * a["u_mask"] * PRIOR_WEIGHT
        r = jnp.concatenate([data.ravel(), defect.ravel(), prior.ravel()])
        return jnp.where(jnp.isfinite(r), r, 1e6)
