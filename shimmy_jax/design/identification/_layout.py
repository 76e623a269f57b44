"""The fixed-shape arrays of a fit: records cut into shooting windows, samples padded to buckets.

Every record is cut into windows of about `window` seconds (one window per record for single
shooting). A window holds the samples in [t0, t1) (the last one of a record also its end), on the
union of its channels' sample times; the windows, their samples and the speed tables are padded to
a few bucket sizes (powers of two, `_jit.bucket`), so the compiled kernels of a fit see the same
shapes for any records of similar size. Padding carries a zero mask and never enters a residual.
"""

from __future__ import annotations

import numpy as np

from ..._jit import bucket

__all__ = ["build_layout", "POW2"]

POW2 = tuple(2**k for k in range(0, 21))


def _windows_of(t_start: float, t_end: float, window: float | None) -> np.ndarray:
    n = 1 if window is None else max(1, int(round((t_end - t_start) / window)))
    return np.linspace(t_start, t_end, n + 1)


def build_layout(records, channels: tuple[str, ...], window: float | None, at_least=(1, 1, 1)) -> dict:
    """The padded window arrays of `records` (NumPy), with the index bookkeeping.

    Args:
        records: checked `Record`s.
        channels: the channel names of the fit, in the order of the channel axis.
        window: window length, s (None: one window per record, single shooting).
        at_least: (windows, samples, speed points): pad to at least these (another layout's shape, so
            that both run one compiled program).

    Returns:
        a dict of arrays: t0, t1 (W,), ts (W, S), z and mask (W, S, C), tv, vv (W, K), rec, nxt (W,)
        (the record of each window, the next window of the same record or -1), first (W,) (the first
        window of its record), valid (W,), n_windows (the real windows) and shape ((W, S, K)).
    """
    wins = []
    for ri, r in enumerate(records):
        t = np.asarray(r.t, np.float64)
        edges = _windows_of(t[0], t[-1], window)
        data = [r.channel(c) if c in r.channels else (np.zeros(0), np.zeros(0)) for c in channels]
        tv, vv = r.speed_table()
        for k in range(len(edges) - 1):
            lo, hi = edges[k], edges[k + 1]
            last = k == len(edges) - 2
            picks = [(tc >= lo) & ((tc <= hi) if last else (tc < hi)) for tc, _ in data]
            times = np.unique(np.concatenate([tc[m] for (tc, _), m in zip(data, picks)]))
            z = np.zeros((times.size, len(channels)))
            mask = np.zeros_like(z)
            for ci, ((tc, zc), m) in enumerate(zip(data, picks)):
                pos = np.searchsorted(times, tc[m])
                z[pos, ci], mask[pos, ci] = zc[m], 1.0
            wins.append(dict(t0=lo, t1=hi, ts=times, z=z, mask=mask, tv=tv, vv=vv, rec=ri,
                             nxt=len(wins) + 1 if not last else -1, first=k == 0))
    n_w = len(wins)
    W = max(bucket(n_w, POW2), at_least[0])
    S = max(bucket(max(max(w["ts"].size for w in wins), 8), POW2), at_least[1])
    K = max(bucket(max(max(w["tv"].size for w in wins), 2), POW2), at_least[2])
    C = len(channels)
    out = dict(t0=np.zeros(W), t1=np.zeros(W), ts=np.zeros((W, S)), z=np.zeros((W, S, C)),
               mask=np.zeros((W, S, C)), tv=np.zeros((W, K)), vv=np.zeros((W, K)),
               rec=np.zeros(W, np.int64), nxt=np.full(W, -1, np.int64), first=np.zeros(W, bool),
               valid=np.zeros(W, bool))
    for i in range(W):
        w = wins[min(i, n_w - 1)]
        n, m = w["ts"].size, w["tv"].size
        out["t0"][i], out["t1"][i] = w["t0"], w["t1"]
        out["ts"][i] = np.concatenate([w["ts"], np.full(S - n, w["t1"])])
        out["z"][i, :n], out["mask"][i, :n] = w["z"], w["mask"] if i < n_w else 0.0
        # V(t) beyond the record's last time: its last value (times continued by 1 s steps).
        out["tv"][i] = np.concatenate([w["tv"], w["tv"][-1] + np.arange(1, K - m + 1)])
        out["vv"][i] = np.concatenate([w["vv"], np.full(K - m, w["vv"][-1])])
        out["rec"][i], out["first"][i], out["valid"][i] = w["rec"], w["first"] and i < n_w, i < n_w
        out["nxt"][i] = w["nxt"] if i < n_w else -1
    out["n_windows"] = n_w
    out["shape"] = (W, S, K)
    return out
