"""Sharing a batch among several JAX devices: one call per device on its own share, joined on the host."""

from __future__ import annotations

import jax
import numpy as np

__all__ = ["map_devices"]


def map_devices(fn, params, *args, devices=None):
    """`fn(piece, *args)` on each device's equal share of a flat batch of sets; outputs joined on the host.

    Each device gets its own contiguous share of the set axis (the batch padded with copies of its
    first set to a whole number of sets per device, the padding cut from the outputs) and its own call,
    dispatched before any result is read, so the devices work at the same time. No computation
    spans two devices: a program partitioned over several CPU devices (a `NamedSharding` of the
    set axis) was seen to hang XLA:CPU for ever with every thread idle, on 2 devices of 2 cores.

    Args:
        fn: a jitted function of (params piece, *args) returning arrays (or a tuple of arrays) whose
            first axis is the set axis.
        params: a flat batch of parameter sets (host or device arrays, every field of shape (N,)), or
            any pytree of arrays with the same leading axis N (a rollout's lane indices).
        *args: further arguments, the same on every device (arrays are copied to each device).
        devices: JAX devices; None or one device runs a single call (on the default device for None).

    Returns:
        `fn`'s outputs as NumPy arrays, the shares concatenated in order.
    """
    devices = [] if devices is None else list(devices)
    if len(devices) <= 1:
        # On the default device for None, placed there explicitly: a call on uncommitted host arrays and
        # one on arrays of that device would otherwise compile `fn` twice (their shardings differ).
        params, args = jax.device_put((params, args), devices[0] if devices else jax.devices()[0])
        return jax.tree_util.tree_map(np.asarray, fn(params, *args))
    n = int(np.shape(jax.tree_util.tree_leaves(params)[0])[0])
    share = -(-n // len(devices))
    sel = np.concatenate([np.arange(n), np.zeros(share * len(devices) - n, np.int64)])
    outs = []
    for i, d in enumerate(devices):
        piece = jax.tree_util.tree_map(lambda a, i=i: np.asarray(a)[sel[i * share:(i + 1) * share]], params)
        outs.append(fn(*jax.device_put((piece, *args), d)))
    return jax.tree_util.tree_map(lambda *xs: np.concatenate([np.asarray(x) for x in xs])[:n], *outs)
