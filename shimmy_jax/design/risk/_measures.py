"""The two shimmy measures of a risk chunk, and the worst nominal speed V* of the stability drivers.

Each chunk measure returns, per sample, whether it shimmies at each speed, the continuous margin whose
Sobol indices rank the drivers, and whether the sample failed: ``"stability"`` by the Routh-Hurwitz
criterion (margin: max Re lambda at V*), ``"amplitude"`` by a sweep run against a limit (margin: the
largest steady amplitude).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ... import _interrupts
from ..._jit import compiled_lightly


@compiled_lightly
@eqx.filter_jit
def _abscissa_speeds(model, params, speeds):
    from ...analysis._linearise import spectral_abscissa

    return jax.vmap(lambda v: spectral_abscissa(params, v, model=model))(speeds)


def _worst_nominal_speed(model, nom, speeds) -> float:
    """The grid speed where the nominal set has its largest max Re lambda, m/s."""
    from ..._jit import call_compiled

    absc = np.asarray(call_compiled(_abscissa_speeds, model, nom, jnp.asarray(speeds)))
    return float(speeds[int(np.nanargmax(absc))])


@compiled_lightly
@eqx.filter_jit
def _abscissa_batch(model, params, v):
    from ...analysis._linearise import spectral_abscissa

    return jax.vmap(lambda p: spectral_abscissa(p, v, model=model))(params)


def _abscissa_at(model, params, v, devices=None):
    """max Re lambda of every set of a flat batch at one speed v (m/s), 1/s; shared among `devices`."""
    from ..._jit import call_compiled, in_buckets
    from ...analysis._hurwitz import set_buckets
    from ...simulation._devices import map_devices

    def one(p, vv):
        return call_compiled(_abscissa_batch, model, p, vv)

    return in_buckets(lambda piece: map_devices(one, piece, np.float64(v), devices=devices), params,
                      set_buckets(devices))


def _chunk_stability(model, params, speeds, v_star, devices=None):
    from ...analysis._hurwitz import unstable_grid

    # On a helper thread, waited on in slices (`_interrupts.call`): an interrupt stops the chunk at once.
    unstable, ok = _interrupts.call(unstable_grid, model, params, speeds, devices)
    margin = _interrupts.call(_abscissa_at, model, params, v_star, devices)
    return unstable, margin, ~ok


def _chunk_amplitude(model, params, speeds, limit, sweep_options, devices=None):
    from ...simulation.sweep._sweep import sweep

    if devices is not None:
        sweep_options = dict(sweep_options, devices=devices)
    res = sweep(params, speeds, model=model, progress=False, **sweep_options)
    amp = res.amplitude_rad[:, 0, :].T  # (m, n_v)
    status = res.status[:, 0, :].T
    diverged = status == 3
    failed_other = (status != 0) & ~diverged
    unstable = (np.nan_to_num(amp, nan=0.0) > limit) | diverged | failed_other
    cap = float(model.bounds.get(model.angle, np.pi / 2))
    # fmax ignores NaN like nanmax, and gives NaN for a sample whose every run failed, without a warning
    margin = np.fmax.reduce(np.where(diverged, cap, np.where(np.isfinite(amp), amp, np.nan)), axis=1) \
        if amp.size else np.zeros(0)
    return unstable, margin, np.any(failed_other, axis=1)
