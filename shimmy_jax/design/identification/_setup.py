"""What `identify` decides before any solve: the checked free keys, noise levels, the observable
initial states, the window length, and the initial guesses of the states.

All of it is NumPy or a single evaluation of the model's right-hand side; the refusals name the
argument (`free`, `noise`, `initial`, `records`, ...), the value and the accepted values.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..._errors import ArgumentError
from ...models._runway import FlatRunway

__all__ = ["check_free", "check_noise", "observable_states", "default_window", "noise_from_data",
           "rest_state", "check_sample_count"]


def check_free(free, params, load_rule: bool) -> tuple[str, ...]:
    """The free keys as a tuple, each a parameter of the set, not fixed by a rule, with a nonzero start."""
    if isinstance(free, str):
        free = tuple(k.strip() for k in free.split(",") if k.strip())
    free = tuple(free)
    if not free:
        raise ArgumentError("free", free, "one or more parameter keys, e.g. K_psi,C_psi")
    for key in free:
        params.check_key(key)
        if free.count(key) > 1:
            raise ArgumentError("free", key, "each key once", "the key is listed twice")
        if load_rule and key == "F_z":
            raise ArgumentError("free", key, "a key not fixed by a rule",
                                "F_z is fixed by the load rule F_z = M_s g (free M_s instead)")
        value = np.asarray(getattr(params, key))
        if value.ndim != 0:
            raise ArgumentError("params", f"batch{value.shape}", "a single parameter set (no batch axis)")
        if value == 0:
            raise ArgumentError("free", key, "a key whose start value is nonzero (the fit moves it relative to "
                                "its start)", f"{key} = 0")
    return free


def check_noise(noise, channels: tuple[str, ...]) -> dict[str, float]:
    """{channel: std} with each channel one of the records' channels and std > 0 and finite."""
    out = {}
    for key, value in dict(noise or {}).items():
        if key not in channels:
            raise ArgumentError("noise", key, f"a channel of the records: {', '.join(channels)}")
        v = float(value)
        if not np.isfinite(v) or v <= 0:
            raise ArgumentError("noise", f"{key}={value}", "a positive, finite standard deviation")
        out[key] = v
    return out


@eqx.filter_jit
def _jacobians(model, params, V, shift, outputs: tuple[str, ...]):
    """The right-hand side's Jacobian and the output channels' gradients near the equilibrium, one program."""
    y = model.equilibrium(params, V) + shift
    A = jax.jacfwd(lambda s: model.vector_field(0.0, s, (params, V, FlatRunway())))(y)
    return A, [jax.jacfwd(lambda s, c=c: model.outputs(s[None], params)[c][0][0])(y) for c in outputs]


def observable_states(model, params, channels: tuple[str, ...], V: float) -> np.ndarray:
    """Which states can change the measured channels (bool, per state): those from which a chain of
    nonzero entries of the right-hand side's Jacobian reaches a measured state or a state an output
    channel depends on. The rest (the bending angle under a psi record, say) cannot be fitted and
    keep their guess."""
    n = model.n_states
    outputs = tuple(c for c in channels if c not in model.state_names)
    A, gs = _jacobians(model, params, jnp.asarray(V, jnp.float64),
                       jnp.asarray(1e-3 * np.random.default_rng(0).standard_normal(n)), outputs)
    A = np.asarray(A)
    seen = np.zeros(n, bool)
    for c in channels:
        if c in model.state_names:
            seen[model.index(c)] = True
        else:
            seen |= np.asarray(gs[outputs.index(c)]) != 0
    while True:
        more = seen | np.any(A[seen] != 0, axis=0)
        if np.array_equal(more, seen):
            return seen
        seen = more


def _uniform(t, z):
    dt = float(np.median(np.diff(t)))
    grid = np.arange(t[0], t[-1], dt)
    return grid, np.interp(grid, t, z), dt


def default_window(records, cycles: float = 3.0) -> float:
    """`cycles` periods of the dominant frequency of the first record's first channel (its spectrum)."""
    r = records[0]
    t, z = r.channel(next(iter(r.channels)))
    if t.size < 8:
        return float(t[-1] - t[0])
    _, zu, dt = _uniform(t, z)
    spec = np.abs(np.fft.rfft((zu - zu.mean()) * np.hanning(zu.size)))
    f = np.fft.rfftfreq(zu.size, dt)
    spec[0] = 0.0
    f_peak = float(f[int(np.argmax(spec))])
    if f_peak <= 0:
        return float(t[-1] - t[0])
    return cycles / f_peak


def noise_from_data(records, channel: str) -> float:
    """A first noise level of a channel from its second differences (white noise: var = 6 sigma^2),
    pooled over the records; the fit replaces it by the residuals' level."""
    d2 = []
    for r in records:
        if channel in r.channels:
            _, z = r.channel(channel)
            if z.size >= 3:
                d2.append(np.diff(z, 2))
    d2 = np.concatenate(d2) if d2 else np.zeros(0)
    s = float(np.sqrt(np.mean(d2**2) / 6.0)) if d2.size else 0.0
    return s if s > 0 else 1.0


def rest_state(model, params, record, t: float) -> np.ndarray:
    """The equilibrium at the record's speed with its measured states set to their values at t."""
    tv, vv = record.speed_table()
    y = np.array(model.equilibrium(params, float(np.interp(t, tv, vv))), np.float64)
    for c in record.channels:
        if c in model.state_names:
            tc, zc = record.channel(c)
            y[model.index(c)] = np.interp(t, tc, zc)
    return y


def check_sample_count(records, n_free: int, n_states_free: int) -> None:
    """Refuses records with no more samples than unknowns (in all, and each record for its own states)."""
    total = 0
    for r in records:
        n = sum(r.channel(c)[0].size for c in r.channels)
        total += n
        if n <= n_states_free:
            raise ArgumentError("records", r.name, f"more samples than the record's {n_states_free} unknown "
                                "initial states", f"{n} samples")
    need = n_free + n_states_free * len(records)
    if total <= need:
        raise ArgumentError("records", [r.name for r in records], f"more samples in all than the {need} unknowns "
                            f"({n_free} parameters, {n_states_free} initial states per record)", f"{total} samples")
