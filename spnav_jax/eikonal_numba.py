"""The CPU host kernel of the eikonal sweep: the same solve as ``eikonal.distance_sweep``, compiled
by numba so that one anti-diagonal is one vectorised loop with its bookkeeping inside.

Why a host kernel: the anti-diagonal sweep is latency bound (~20,000 dependent row updates a
solve). In XLA every row update is about a dozen small kernels and costs ~3 us whatever the row
holds (bench/README.md, "What a sweep step costs"); here a 480-cell row costs ~0.2 us.
The arithmetic, the order of the updates (Gauss-Seidel along anti-diagonals, two skewed layouts,
sweeps A+ A- B+ B-), the dirty boxes and the stopping rule are those of
:func:`spnav_jax.eikonal._sweep_cells`, so the fixed point is the same (equal to float32
rounding: XLA may contract a multiply-add that numba does not), except that the layouts are
both kept current instead of copied across at every change of layout. It is a host function on
numpy arrays: ``eikonal.distance(backend="numba")`` calls it, and inside a ``jit``
``eikonal.distance_numba`` does through ``jax.pure_callback`` (the planner's default on a CPU).
The kernel releases the GIL, so ``distance`` runs it on the threads of a
:class:`~spnav_jax.core.executor.HostExecutor`.

numba compiles the kernel on first use (~7 s here) and caches it on disk (``__pycache__`` next to
this module, or numba's user cache directory), so later processes load it in well under a
second. Importing this module imports numba; ``eikonal`` imports it only when the backend is used,
and without numba ``"auto"`` keeps the JAX sweep.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["solve_cells"]

# nogil: ``eikonal.distance`` runs maps on several threads; cache: compiled once per machine.
njit = numba.njit(nogil=True, cache=True, boundscheck=False)

# Cell (i, j) is at row i + j + 1 (layout A) or i + W - j (layout B), column i + 1, of a
# skewed grid. Copies between the grid and the layouts walk 16 grid rows (16 skewed columns)
# at a time, j outermost: the 16 source and 16 destination cache lines in use stay in L1
# (one cell at a time down a skewed column would touch a new line per cell).
TILE = 16


@njit
def skew_caps(trav):
    """``[H, W]`` bool -> its layouts A and B, each ``[H + W + 1, H + 2]`` float32: 0 at the
    traversable cells, +inf elsewhere (padding included)."""
    h, w = trav.shape
    inf = np.float32(np.inf)
    a = np.full((h + w + 1, h + 2), inf, dtype=np.float32)
    b = np.full((h + w + 1, h + 2), inf, dtype=np.float32)
    for i0 in range(0, h, TILE):
        i1 = min(i0 + TILE, h)
        for j in range(w):
            for i in range(i0, i1):
                v = np.float32(0.0) if trav[i, j] else inf
                a[i + j + 1, i + 1] = v
                b[i + w - j, i + 1] = v
    return a, b


@njit
def unskew(f, h, w):
    """Layout A ``[H + W + 1, H + 2]`` -> ``[H, W]``."""
    out = np.empty((h, w), dtype=f.dtype)
    for i0 in range(0, h, TILE):
        i1 = min(i0 + TILE, h)
        for j in range(w):
            for i in range(i0, i1):
                out[i, j] = f[i + j + 1, i + 1]
    return out


@njit
def sweep_row(f, cap, r, out, cols, other):
    """Update skewed row ``r`` of ``f`` in place, and its changed cells in the ``other``
    layout; returns whether a cell changed (``cols`` marks which columns did).

    Three loops, the first two vectorised: the new values into ``out`` (a conditional
    store in place would compile to a masked vector store, ~10x a plain one on AVX2
    CPUs), an integer OR for "any changed" (a float reduction would not vectorise), and
    only for a changed row the scalar merge. ``cap`` is 0 where traversable and +inf
    elsewhere (a max, not a branch). Python's ``min`` / ``max`` keep their first argument
    unless the second compares smaller / larger, so a NaN never gets through: both
    neighbours +inf give a NaN difference, ``dc`` 1 and a +inf candidate, no update.
    """
    h = f.shape[1] - 2
    w = f.shape[0] - 1 - h
    k0 = max(1, r - w + 1)
    n = min(h, r) - k0 + 1
    xa, xb = f[r - 1, k0 : k0 + n], f[r + 1, k0 : k0 + n]  # the j -/+ 1 neighbours
    za, zb = f[r - 1, k0 - 1 : k0 - 1 + n], f[r + 1, k0 + 1 : k0 + 1 + n]  # i -/+ 1
    cur, cp, cl = f[r, k0 : k0 + n], cap[r, k0 : k0 + n], cols[k0 : k0 + n]
    for k in range(n):
        a = min(xa[k], xb[k])
        b = min(za[k], zb[k])
        d = abs(a - b)
        dc = min(np.float32(1.0), d)
        cand = min(a, b) + np.float32(0.5) * (dc + np.sqrt(np.float32(2.0) - dc * dc))
        out[k] = min(cur[k], max(cand, cp[k]))
    changed = np.int32(0)
    for k in range(n):
        changed |= np.int32(out[k] < cur[k])
    if changed:
        w1 = w - 1 - r
        for k in range(n):
            v = out[k]
            if v < cur[k]:
                cur[k] = v
                cl[k] = 1
                # The same cell in the other layout (row 2 (i + 1) + W - 1 - r either way).
                kk = k0 + k
                other[2 * kk + w1, kk] = v
    return changed != 0


@njit
def sweep_once(f, cap, s, r_start, r_edge, out, cols, other):
    """One directional sweep from row ``r_start`` (``s`` = +1 upwards, -1 downwards): every
    row up to ``r_edge``, then on until a row changes nothing. Returns the lowest / highest
    changed row (``rows`` / -1 when none); ``cols`` (zeroed here) marks changed columns."""
    rows = f.shape[0]
    cols[:] = 0
    lo, hi = rows, -1
    r = r_start
    while 1 <= r <= rows - 2:
        changed = sweep_row(f, cap, r, out, cols, other)
        if changed:
            lo, hi = min(lo, r), max(hi, r)
        past = r > r_edge if s > 0 else r < r_edge
        if past and not changed:
            break
        r += s
    return lo, hi


@njit
def solve(trav, src, init, max_sweeps):
    """Fast sweeping in cell units: (cells[H, W] float32, converged, sweeps)."""
    h, w = trav.shape
    # Box of the cells that may change first (next to a source), as in _sweep_cells.
    i0, i1, j0, j1 = h, -1, w, -1
    for i in range(h):
        for j in range(w):
            if src[i, j]:
                i0, i1 = min(i0, i), max(i1, i)
                j0, j1 = min(j0, j), max(j1, j)
    if i1 < 0:  # no source: nothing to solve
        return np.full((h, w), np.inf, dtype=np.float32), True, 0
    i0, i1, j0, j1 = max(i0 - 1, 0), min(i1 + 1, h - 1), max(j0 - 1, 0), min(j1 + 1, w - 1)
    # Both layouts are kept current: a row update writes each changed cell into the other
    # one as well (a cell changes ~1.4 times a solve), which is cheaper than copying the
    # changed box across at every change of layout.
    fields = (
        np.full((h + w + 1, h + 2), np.inf, dtype=np.float32),
        np.full((h + w + 1, h + 2), np.inf, dtype=np.float32),
    )
    for i in range(i0, i1 + 1):
        for j in range(j0, j1 + 1):
            if src[i, j]:
                fields[0][i + j + 1, i + 1] = init[i, j]
                fields[1][i + w - j, i + 1] = init[i, j]
    caps = skew_caps(trav)
    out = np.empty(h + 2, np.float32)
    cols = np.zeros(h + 2, np.int32)
    n = 0
    changed = True
    while changed and n < max_sweeps:
        layout = (n % 4) // 2  # A+ A- B+ B-
        s = 1 if n % 2 == 0 else -1
        # Rows (anti-diagonals + 1) the dirty box spans in this layout.
        if layout == 0:
            lo, hi = i0 + j0 + 1, i1 + j1 + 1
        else:
            lo, hi = i0 + w - j1, i1 + w - j0
        r0, r1 = (lo, hi) if s > 0 else (hi, lo)
        f, other = fields[layout], fields[1 - layout]
        clo, chi = sweep_once(f, caps[layout], s, r0, r1, out, cols, other)
        n += 1
        changed = chi >= 0
        if changed:  # the changed cells' box, grown by one cell: the next sweep's
            ci0, ci1 = h, -1
            for c in range(1, h + 1):
                if cols[c]:
                    ci0, ci1 = min(ci0, c - 1), c - 1
            jl, jh = (clo - 1) - ci1, (chi - 1) - ci0
            cj0 = jl if layout == 0 else w - 1 - jh
            cj1 = jh if layout == 0 else w - 1 - jl
            i0, i1 = max(ci0 - 1, 0), min(ci1 + 1, h - 1)
            j0, j1 = max(cj0 - 1, 0), min(cj1 + 1, w - 1)
    return unskew(fields[0], h, w), not changed, n


def solve_cells(
    traversable: np.ndarray, sources: np.ndarray, init: np.ndarray, max_sweeps: int
) -> tuple[np.ndarray, bool, int]:
    """Fast sweeping in cell units for one map (host, releases the GIL).

    Args:
      traversable: ``[H, W]`` bool.
      sources: ``[H, W]`` bool, traversable source cells.
      init: ``[H, W]`` float32 values at the sources (cell units).
      max_sweeps: cap on directional sweeps (4 per iteration).

    Returns:
      ``(cells[H, W] float32, converged, sweeps)``: +inf where not reachable.
    """
    cells, converged, sweeps = solve(
        np.ascontiguousarray(traversable, np.bool_),
        np.ascontiguousarray(sources, np.bool_),
        np.ascontiguousarray(init, np.float32),
        int(max_sweeps),
    )
    return cells, bool(converged), int(sweeps)
