"""Figure of an identification: a record's channels against the fitted model."""

from __future__ import annotations

from ._base import save_figure

__all__ = ["plot_record_fit", "save_figure"]


def plot_record_fit(record, fitted: dict, title: str | None = None):
    """One panel per channel: the measured samples (dots) and the fitted model (line).

    Args:
        record: a record (read by attribute: `channel(name)` -> (times, values)).
        fitted: {channel: (times, model values)}.
    """
    import matplotlib.pyplot as plt

    names = list(fitted)
    fig, axes = plt.subplots(len(names), 1, figsize=(8, 2.6 * len(names)), squeeze=False, sharex=True,
                             layout="tight")
    for ax, name in zip(axes[:, 0], names):
        t, z = record.channel(name)
        ax.plot(t, z, ".", ms=2, color="0.5", label="measured")
        ax.plot(*fitted[name], "-", lw=1.0, color="C0", label="fitted model")
        ax.set_ylabel(name)
        ax.legend(loc="upper right", fontsize=8)
    axes[-1, 0].set_xlabel("t [s]")
    if title:
        fig.suptitle(title)
    return fig
