"""A tabulated runway's few cells around one step: what a fused rough lane evaluates its stages on.

A `TabulatedRunway` evaluates its profile by reading one cell's quintic (a gather) at every call;
a fused lane calls it at the six stages of every step. A lane's step covers far less than a cell,
so the fused loop instead reads, once per step, the `size` consecutive cells that the step can
reach (`cell_window`, one gather of `size` x 6 numbers), and the stages evaluate a `CellWindow`,
which picks the cell by a select. Inside the window it computes the same operations on the same
coefficients as `TabulatedRunway.profile` (both call `quintic`), so the results are the same bits.
Outside the window it returns NaN: a caller must only evaluate it where `cell_window` said the
step fits (the fused loop falls back to the table for the whole block otherwise).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

__all__ = ["CellWindow", "cell_window", "quintic", "SLACK"]

SLACK = 1e-12
"""Relative margin of `cell_window`'s reach, |x| SLACK on either side: covers the rounding of the
stage positions x = V (t0 + c h) against V t0 and V t1 (a few ULPs) with room to spare."""


def quintic(a, u, dx):
    """q and dq/dx of a cell's quintic a_0 + a_1 u + ... + a_5 u^5 at u, for spacing dx.

    `a`: the coefficients, an array (..., 6) or a sequence of six arrays shaped as u.
    """
    a = [a[..., i] for i in range(6)] if hasattr(a, "shape") else a
    q = a[5]
    dq = 5 * a[5]
    for i in (4, 3, 2, 1):  # Horner for q and its derivative in u
        q = q * u + a[i]
        dq = dq * u + i * a[i]
    return q * u + a[0], dq / dx


def _cell(x, dx, last):
    """The cell index of x (clipped to the table, as `TabulatedRunway.profile`) and x in cell units."""
    u = jnp.asarray(x, jnp.float64) / dx
    return jnp.clip(jnp.floor(u), 0, last).astype(jnp.int32), u


class CellWindow(eqx.Module):
    """`size` consecutive cells of one realisation's table, the first of them `first`.

    Attributes:
        cells: the cells' quintics, cells[i][c] the coefficient c of cell first + i (as
            `TabulatedRunway.cells[row, first + i, c]`): one leaf per coefficient, so that lanes
            batched under `vmap` read each as one row.
        first: index of the first cell in the table.
        dx: node spacing, m.
        last: index of the table's last cell (static).
    """

    cells: tuple[tuple[Float[Array, ""], ...], ...]
    first: Array
    dx: Float[Array, ""]
    last: int = eqx.field(static=True)

    def profile(self, x):
        """q and dq/dx at x (m) as `TabulatedRunway.profile`; NaN outside the window's cells."""
        j, u = _cell(x, self.dx, self.last)
        k = j - self.first
        size = len(self.cells)
        a = []
        for c in range(6):  # each coefficient picked by selects, one value per position
            a_c = self.cells[0][c]
            for i in range(1, size):
                a_c = jnp.where(k == i, self.cells[i][c], a_c)
            a.append(a_c)
        q, dq = quintic(a, u - j, self.dx)
        inside = (k >= 0) & (k < size)
        return jnp.where(inside, q, jnp.nan), jnp.where(inside, dq, jnp.nan)

    def __call__(self, x):
        return self.profile(x)


def cell_window(cells, dx, row, x0, x1, size: int):
    """The `size` cells of realisation `row` from the first that x0..x1 reaches, and whether all fit.

    Args:
        cells: the table's cells, shape (realisations, n_cells, 6); dx: spacing, m; row: realisation.
        x0, x1: the ends of the distances the runway will be evaluated at, m (either order).
        size: cells in the window (static).

    Returns:
        (CellWindow, fits): fits is True where every x between x0 and x1 (widened by `SLACK`)
        lies in the window's cells, so that the window evaluates them exactly as the table.
    """
    n_cells = cells.shape[-2]
    size = min(size, n_cells)
    lo, hi = jnp.minimum(x0, x1), jnp.maximum(x0, x1)
    margin = SLACK * jnp.maximum(jnp.abs(lo), jnp.abs(hi))
    j_lo, _ = _cell(lo - margin, dx, n_cells - 1)
    j_hi, _ = _cell(hi + margin, dx, n_cells - 1)
    first = jnp.minimum(j_lo, n_cells - size)
    start = (jnp.asarray(row, jnp.int32), first, jnp.int32(0))
    part = jax.lax.dynamic_slice(cells, start, (1, size, cells.shape[-1]))[0]
    part = tuple(tuple(part[i, c] for c in range(cells.shape[-1])) for i in range(size))
    return CellWindow(part, first, dx, n_cells - 1), j_hi < first + size
