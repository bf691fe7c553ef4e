"""Geodesic distance fields on occupancy grids (the eikonal equation |grad T| = 1).

All backends solve the same first-order upwind (Godunov) discretisation that
``skfmm.distance(phi, dx=cell_size, order=1)`` solves in the ObjectNav convention (obstacles
masked, goal cells fixed at 0): for a cell with smaller neighbour values ``a`` (along x) and
``b`` (along z), in cell units,

    T = min(a, b) + 1                                   if |a - b| >= 1
    T = (a + b + sqrt(2 - (a - b)^2)) / 2               otherwise,

iterated to its fixed point. The solve runs in cell units (so straight runs add exactly 1) and
is scaled by ``cell_size`` at the end: float32 then stays within ~1e-5 to 1.3e-4 m of
scikit-fmm's float64 on 24 m room maps (round-off grows with the path length).

Backends (``backend=``):
  * ``"sweep"``: parallel fast sweeping (Detrixhe, Gibou & Min 2013). The grid is stored skewed
    so each anti-diagonal is one contiguous row; a sweep updates one whole diagonal per step, in
    four directions (two skews x forward/backward). Each sweep starts at the first diagonal that
    a cell changed near in the previous sweep and stops once it is past that region and a
    diagonal changed nothing; the solve stops at the first sweep that changes nothing (a sweep
    without change means every cell is at the fixed point, whatever its direction). Latency
    bound: the right schedule on a CPU.
  * ``"numba"``: the same sweeps (order, dirty boxes, stopping rule, fixed point) as a numba
    host kernel (:mod:`spnav_jax.eikonal_numba`): one vectorised loop per anti-diagonal instead
    of a dozen XLA kernels, ~6x scikit-fmm on one thread at 480 x 480 (bench/README.md). A host
    function on numpy arrays; inside your ``jit``, :func:`distance_numba` calls it through
    ``jax.pure_callback`` (CPU only).
  * ``"jacobi"``: every cell updated at once per iteration (~ the longest geodesic in cells
    iterations). Many cheap, fully parallel steps: the right schedule on a GPU / TPU.
  * ``"skfmm"``: scikit-fmm ``order=1`` (reference and fallback; float64 internally).
  * ``"auto"``: on the CPU ``"numba"`` where numba imports, else ``"sweep"``; ``"jacobi"`` on
    GPU / TPU.

Replans: :func:`distance_sweep_warm` starts from the previous field when obstacles were only
added since (exact: the cells nearer the goal than every newly blocked cell keep their values;
``bench/bench_eikonal_warm.py`` measures what it saves: 0-25% here).

Defined results: +inf where a cell is not traversable or not reachable from a goal cell. Goal
cells that are not traversable are ignored (a goal inside an obstacle is the planner's job to
snap); with no traversable goal cell, or no traversable cell at all, the whole field is +inf
and the solve reports converged after 0 iterations. Goals on the map border and one-cell maps
need nothing special.

Batches: :func:`distance` accepts any leading batch dimensions. On the CPU the maps are split
over the threads of the :class:`~spnav_jax.core.executor.HostExecutor` passed as ``executor``
(none: the calling thread): XLA and the numba kernel release the GIL while they run,
scikit-fmm does not. ``"numba"`` solves one map at a time per thread. With ``"sweep"`` each
thread solves its maps in groups of up to :data:`GROUP_SIZE`, interleaved along
a trailing axis of the skewed grid, so that one sweep step updates the same diagonal of every
map in the group: the sweep loop is bound by per-step overhead (a dozen small kernels per
diagonal), not by arithmetic, so a group of 4 costs about 3 single solves. The group sweeps
the union of its dirty boxes until no map changes; each map's field is its own fixed point (the
tests check equality with single solves), and its DistanceInfo is the group's. ``"jacobi"``
off the CPU solves the whole batch in one vmapped call. Inside your own ``jit``, call
:func:`distance_sweep` / :func:`distance_jacobi`; under ``jax.vmap`` the sweep solver runs the
batch as a ``lax.map`` over such groups (vmapping its data-dependent loops would turn every row
access into a gather).
"""

from __future__ import annotations

import functools
import importlib.util
import logging
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from spnav_jax.core.executor import HostExecutor

__all__ = [
    "BACKENDS",
    "DistanceInfo",
    "distance",
    "distance_sweep",
    "distance_sweep_warm",
    "distance_jacobi",
    "distance_numba",
    "distance_skfmm",
    "default_backend",
    "numba_available",
]

logger = logging.getLogger(__name__)

BACKENDS = ("auto", "sweep", "numba", "jacobi", "skfmm")
_JACOBI_CHECK_EVERY = 16


class DistanceInfo(NamedTuple):
    """Solver diagnostics, one entry per map (leading batch shape of the input).

    Attributes:
      converged: bool; False when the iteration cap stopped the solve first.
      iterations: int32; directional sweeps ("sweep"), Jacobi steps ("jacobi", a multiple of 16)
        or 0 ("skfmm", which is exact by construction).
    """

    converged: jax.Array
    iterations: jax.Array


@functools.cache
def numba_available() -> bool:
    """Whether numba is installed here (the ``"numba"`` backend; ``"auto"`` picks it on a CPU)."""
    return importlib.util.find_spec("numba") is not None


def default_backend() -> str:
    """The backend ``"auto"`` resolves to: on a CPU ``"numba"`` (``"sweep"`` where numba does
    not import), ``"jacobi"`` on GPU / TPU."""
    if jax.default_backend() != "cpu":
        return "jacobi"
    return "numba" if numba_available() else "sweep"


def _godunov(a: jax.Array, b: jax.Array) -> jax.Array:
    """Godunov update in cell units from the smaller x-neighbour ``a`` and z-neighbour ``b``.

    Clamping |a - b| at 1 gives exactly min(a, b) + 1 there (sqrt(1) == 1), so no select is
    needed. Both neighbours +inf gives NaN, which never compares below a cell's value.
    """
    lo = jnp.minimum(a, b)
    dc = jnp.minimum(jnp.abs(a - b), 1.0)
    return lo + 0.5 * (dc + jnp.sqrt(2.0 - dc * dc))


# ----------------------------------------------------------------------------- skewed layout
# Layout A: F[d + 1, i + 1] = u[i, d - i] for the anti-diagonal d = i + j; layout B is layout A
# of the column-flipped grid (anti-diagonals of i - j). Row 0 / D + 1 and column 0 / H + 1 are
# +inf (non-traversable) padding, so neighbour reads never leave the array.


def _skew(u: jax.Array, fill) -> jax.Array:
    """``[H, W]`` -> ``[H + W + 1, H + 2]`` layout A; ``[M, H, W]`` -> ``[H + W + 1, H + 2, M]``.

    With several maps, they are interleaved along a trailing axis, so that a diagonal of all M
    maps is still one contiguous row and a sweep step updates M maps at once.
    """
    h, w = u.shape[-2:]
    r = jnp.arange(h + w + 1)[:, None]
    k = jnp.arange(h + 2)[None, :]
    i, j = k - 1, r - k
    valid = (i >= 0) & (i < h) & (j >= 0) & (j < w)
    if u.ndim == 3:
        u, valid = jnp.moveaxis(u, 0, -1), valid[..., None]
    return jnp.where(valid, u[jnp.clip(i, 0, h - 1), jnp.clip(j, 0, w - 1)], fill)


def _unskew(f: jax.Array, h: int, w: int) -> jax.Array:
    """Inverse of :func:`_skew`: ``[H, W]``, or ``[M, H, W]`` for interleaved maps."""
    i = jnp.arange(h)[:, None]
    j = jnp.arange(w)[None, :]
    u = f[i + j + 1, i + 1]
    return jnp.moveaxis(u, -1, 0) if f.ndim == 3 else u


def _flip_layout(f: jax.Array, h: int, w: int, fill) -> jax.Array:
    """Layout A <-> layout B (an involution): a per-column reversal and shift of the rows."""
    rows = f.shape[0]
    r = jnp.arange(rows)[:, None]
    k = jnp.arange(h + 2)[None, :]
    src = 2 * (k - 1) + w + 1 - r
    ok = (src >= 0) & (src < rows) & (k >= 1) & (k <= h)
    src = jnp.clip(src, 0, rows - 1)
    if f.ndim == 3:
        src, ok = src[..., None], ok[..., None]
    out = jnp.take_along_axis(f, src, axis=0)
    return jnp.where(ok, out, fill)


def _sweep_once(f, trav, s, r_start, r_edge):
    """One directional sweep over the rows of a skewed layout (one map or M interleaved).

    ``s`` = +1 walks rows upwards from ``r_start``, -1 downwards. Rows up to ``r_edge`` may hold
    cells whose neighbours changed; past it the sweep stops at the first row without a change
    (nothing upstream changed, so nothing further can). Returns the layout, the lowest / highest
    changed row (``rows`` / -1 when nothing changed) and which columns changed.
    """
    rows, width = f.shape[:2]
    h = width - 2
    r_end = jnp.where(s > 0, rows - 1, 0)
    tail = (0,) * (f.ndim - 2)  # the trailing map axis of interleaved maps

    def cond(c):
        _, r, _, _, _, last = c
        past = jnp.where(s > 0, r > r_edge, r < r_edge)
        return (r != r_end) & ~(past & ~last)

    def body(c):
        f, r, lo, hi, cols, _ = c
        prev = jax.lax.dynamic_index_in_dim(f, r - s, 0, keepdims=False)
        old = jax.lax.dynamic_index_in_dim(f, r, 0, keepdims=False)
        nxt = jax.lax.dynamic_index_in_dim(f, r + s, 0, keepdims=False)
        tr = jax.lax.dynamic_index_in_dim(trav, r, 0, keepdims=False)
        a = jnp.minimum(prev[1:-1], nxt[1:-1])
        b = jnp.minimum(
            jax.lax.dynamic_slice_in_dim(prev, 1 - s, h),
            jax.lax.dynamic_slice_in_dim(nxt, 1 + s, h),
        )
        cand = _godunov(a, b)
        cur = old[1:-1]
        upd = tr[1:-1] & (cand < cur)
        f = jax.lax.dynamic_update_slice(f, jnp.where(upd, cand, cur)[None], (r, 1, *tail))
        if upd.ndim == 2:  # interleaved maps: one changed flag per grid row, over the maps
            upd = jnp.any(upd, axis=1)
        changed = jnp.any(upd)
        lo = jnp.where(changed, jnp.minimum(lo, r), lo)
        hi = jnp.where(changed, jnp.maximum(hi, r), hi)
        return f, r + s, lo, hi, cols | upd, changed

    init = (f, r_start, rows, -1, jnp.zeros((h,), jnp.bool_), jnp.bool_(True))
    f, _, lo, hi, cols, _ = jax.lax.while_loop(cond, body, init)
    return f, lo, hi, cols


def _box(mask_rows: jax.Array, mask_cols: jax.Array, h: int, w: int):
    """Bounding box (i0, i1, j0, j1) of the marked rows / columns, grown by one cell."""
    ar, ac = jnp.arange(h), jnp.arange(w)
    i0 = jnp.min(jnp.where(mask_rows, ar, h))
    i1 = jnp.max(jnp.where(mask_rows, ar, -1))
    j0 = jnp.min(jnp.where(mask_cols, ac, w))
    j1 = jnp.max(jnp.where(mask_cols, ac, -1))
    return (
        jnp.maximum(i0 - 1, 0),
        jnp.minimum(i1 + 1, h - 1),
        jnp.maximum(j0 - 1, 0),
        jnp.minimum(j1 + 1, w - 1),
    )


def _sweep_cells(
    trav: jax.Array,
    goal: jax.Array,
    init: jax.Array,
    max_sweeps: int,
    active: jax.Array | None = None,
):
    """Fast sweeping in cell units from ``init`` at the goal cells: (dist, converged, sweeps).

    ``[H, W]`` inputs solve one map. ``[M, H, W]`` inputs solve M maps interleaved, as one
    problem: every step updates the same diagonal of all M, the dirty box is their union and
    the solve runs until none changes (the fixed point of each is the same as alone; the
    reported convergence flag and sweep count are the group's).

    ``active`` (same shape, bool; default the traversable goal cells): the first sweep's dirty
    box. Every cell outside it must already be at its update's fixed point given its
    neighbours' initial values (true of the default: only cells next to a source can change
    first). A warm start (:func:`_warm_inputs`) passes the cells it invalidated, not the
    sources it keeps.
    """
    h, w = trav.shape[-2:]
    src = goal & trav
    f0 = _skew(jnp.where(src, init, jnp.inf).astype(jnp.float32), jnp.inf)
    trav_a = _skew(trav, False)
    trav_b = _flip_layout(trav_a, h, w, False)
    first = src if active is None else active
    any_first = jnp.any(first, axis=0) if first.ndim == 3 else first
    box0 = _box(jnp.any(any_first, axis=1), jnp.any(any_first, axis=0), h, w)

    def body(c):
        f, n, box, _, layout = c
        i0, i1, j0, j1 = box
        k = n % 4
        new_layout = k // 2
        f = jax.lax.cond(
            new_layout != layout, lambda f: _flip_layout(f, h, w, jnp.inf), lambda f: f, f
        )
        tr = jnp.where(new_layout == 0, trav_a, trav_b)
        # Rows (anti-diagonals + 1) the dirty box spans in this layout.
        lo = jnp.where(new_layout == 0, i0 + j0, i0 + w - 1 - j1) + 1
        hi = jnp.where(new_layout == 0, i1 + j1, i1 + w - 1 - j0) + 1
        s = jnp.where(k % 2 == 0, 1, -1)
        f, clo, chi, cols = _sweep_once(
            f, tr, s, jnp.where(s > 0, lo, hi), jnp.where(s > 0, hi, lo)
        )
        # Changed cells: grid rows from `cols`, columns bounded by the changed diagonals.
        ai = jnp.arange(h)
        ci0 = jnp.min(jnp.where(cols, ai, h))
        ci1 = jnp.max(jnp.where(cols, ai, -1))
        jl, jh = (clo - 1) - ci1, (chi - 1) - ci0
        cj0 = jnp.where(new_layout == 0, jl, w - 1 - jh)
        cj1 = jnp.where(new_layout == 0, jh, w - 1 - jl)
        box = (
            jnp.maximum(ci0 - 1, 0),
            jnp.minimum(ci1 + 1, h - 1),
            jnp.maximum(cj0 - 1, 0),
            jnp.minimum(cj1 + 1, w - 1),
        )
        return f, n + 1, box, chi >= 0, new_layout

    any_src = jnp.any(src)
    init = (f0, jnp.int32(0), box0, any_src, jnp.int32(0))
    f, n, _, changed, layout = jax.lax.while_loop(lambda c: c[3] & (c[1] < max_sweeps), body, init)
    f = jax.lax.cond(layout == 1, lambda f: _flip_layout(f, h, w, jnp.inf), lambda f: f, f)
    # The last sweep changing nothing is the fixed point; with no source there is nothing to do.
    return _unskew(f, h, w), ~changed, n


GROUP_SIZE = 4
"""At most this many maps one sweep loop solves together (interleaved) in batched solves: the
loop is bound by per-step overhead, not arithmetic, so a step over 4 maps costs far less than 4
steps (bench/README.md has the measurements)."""
GROUP_BYTES = 8 << 20
"""...as long as the group's skewed float32 grids fit in this many bytes (about the caches one
core sees here): at 960 x 960 four maps thrash the cache and one map per loop is faster."""


def group_size(h: int, w: int) -> int:
    """Maps per interleaved sweep loop for ``[H, W]`` maps (see GROUP_SIZE and GROUP_BYTES)."""
    per_map = (h + w + 1) * (h + 2) * 4
    return max(1, min(GROUP_SIZE, GROUP_BYTES // per_map))


def _sweep_groups(trav, goal, init, active, *, max_sweeps: int):
    """``[B, H, W]`` maps solved as a ``lax.map`` over interleaved groups of :func:`group_size`.

    The batch is padded to a multiple of the group size with empty maps (no source: they add
    nothing to a group's work). Returns ``(dist[B, H, W], converged[B], sweeps[B])`` in cell units.
    """
    b, h, w = trav.shape
    m = max(1, min(group_size(h, w), b))
    pad = (-b) % m
    if pad:
        trav = jnp.concatenate([trav, jnp.zeros((pad, h, w), trav.dtype)])
        goal = jnp.concatenate([goal, jnp.zeros((pad, h, w), goal.dtype)])
        init = jnp.concatenate([init, jnp.zeros((pad, h, w), init.dtype)])
        active = jnp.concatenate([active, jnp.zeros((pad, h, w), active.dtype)])
    grouped = [x.reshape((-1, m, h, w)) for x in (trav, goal, init, active)]

    def solve(x):
        t, g, v, a = (y[0] for y in x) if m == 1 else x
        # A group without any source (e.g. episodes that reuse a field) skips even the layout.
        return jax.lax.cond(
            jnp.any(t & g),
            lambda: _sweep_cells(t, g, v, max_sweeps, a),
            lambda: (jnp.full(t.shape, jnp.inf, jnp.float32), jnp.bool_(True), jnp.int32(0)),
        )

    cells, conv, n = jax.lax.map(solve, tuple(grouped))
    cells = cells.reshape((-1, h, w))[:b]
    if m == 1:
        return cells, conv[:b], n[:b]
    return cells, jnp.repeat(conv, m)[:b], jnp.repeat(n, m)[:b]


def _default_iters(h: int, w: int, backend: str) -> int:
    # Sweeps: each 4-direction iteration carries characteristics around one more turn; H + W
    # iterations cover mazes (a 480 x 480 maze with 6-cell corridors needs ~115).
    # Jacobi: one step per cell of the longest geodesic, which is below H * W.
    return h + w if backend == "sweep" else h * w


def _iters(h: int, w: int, backend: str, max_iters: int | None) -> int:
    """The iteration cap: ``max_iters`` (ValueError below 1) or :func:`_default_iters`."""
    iters = _default_iters(h, w, backend) if max_iters is None else int(max_iters)
    if iters < 1:
        raise ValueError(f"max_iters must be >= 1, got {max_iters}")
    return iters


def _check_single(trav, goal, source_values, cell_size):
    """Validate one map's inputs; returns bool trav / goal and the initial values in cells."""
    trav = jnp.asarray(trav)
    goal = jnp.asarray(goal)
    if trav.ndim != 2 or trav.shape != goal.shape:
        raise ValueError(
            f"traversable and goal must both be [H, W] with the same shape, got {trav.shape} "
            f"and {goal.shape}"
        )
    if 0 in trav.shape:
        raise ValueError(f"map must have at least one cell, got shape {trav.shape}")
    if source_values is None:
        init = jnp.zeros(trav.shape, jnp.float32)
    else:
        init = jnp.broadcast_to(jnp.asarray(source_values, jnp.float32), trav.shape)
        init = init / jnp.asarray(cell_size, jnp.float32)
    return trav.astype(jnp.bool_), goal.astype(jnp.bool_), init


def distance_sweep(
    traversable: jax.Array,
    goal: jax.Array,
    cell_size,
    max_iters: int | None = None,
    return_info: bool = False,
    source_values: jax.Array | None = None,
):
    """Fast-sweeping distance for one map; pure and jittable (use inside your own jit).

    Args:
      traversable: ``[H, W]`` bool.
      goal: ``[H, W]`` bool goal cells (only traversable ones count).
      cell_size: metres per cell (a Python float or a traced scalar).
      max_iters: cap on 4-direction iterations (static); None: ``H + W``.
      return_info: also return a :class:`DistanceInfo`.
      source_values: optional ``[H, W]`` metres at the goal cells (default 0): the result is then
        ``min over goal cells g of source_values[g] + geodesic(g, x)``, e.g. to snap a goal that
        lies in an obstacle to the nearby free cells, each offset by its distance to the goal.

    Returns:
      ``dist[H, W]`` float32 metres (+inf unreachable), and the info when asked. Under
      ``jax.vmap`` the batch runs as a ``lax.map`` of this solver.
    """
    trav, goal, init = _check_single(traversable, goal, source_values, cell_size)
    return _sweep_solve(trav, goal, init, goal & trav, cell_size, max_iters, return_info)


def _sweep_solve(trav, goal, init, active, cell_size, max_iters, return_info):
    """:func:`distance_sweep` after its checks, with the first sweep's ``active`` cells."""
    h, w = trav.shape
    iters = _iters(h, w, "sweep", max_iters)
    max_sweeps = 4 * iters

    @jax.custom_batching.custom_vmap
    def solve(t, g, v, a):
        return _sweep_cells(t, g, v, max_sweeps, a)

    @solve.def_vmap
    def _solve_vmap(axis_size, in_batched, *args):
        args = [
            a if b else jnp.broadcast_to(a, (axis_size,) + a.shape)
            for a, b in zip(args, in_batched, strict=True)
        ]
        return _sweep_groups(*args, max_sweeps=max_sweeps), (True, True, True)

    cells, converged, sweeps = solve(trav, goal, init, active)
    dist = cells * jnp.asarray(cell_size, jnp.float32)
    if return_info:
        return dist, DistanceInfo(converged, sweeps)
    return dist


def _numba_host(trav, goal, init, cell, max_sweeps):
    """The numba kernel on ``[..., H, W]`` maps, one after another (the host side of
    :func:`distance_numba` and of ``distance(backend="numba")``): ``(dist, converged,
    sweeps)`` as numpy, ``init`` in cells, ``cell`` metres per cell (scalar or ``[...]``)."""
    from spnav_jax import eikonal_numba

    trav, goal, init = np.asarray(trav), np.asarray(goal), np.asarray(init, np.float32)
    lead, (h, w) = trav.shape[:-2], trav.shape[-2:]
    t, g, v = (np.reshape(x, (-1, h, w)) for x in (trav, goal, init))
    cell = np.broadcast_to(np.asarray(cell, np.float32), lead).reshape(-1)
    dist = np.empty(t.shape, np.float32)
    converged = np.empty(t.shape[0], np.bool_)
    sweeps = np.empty(t.shape[0], np.int32)
    for k in range(t.shape[0]):
        cells, converged[k], sweeps[k] = eikonal_numba.solve_cells(
            t[k], g[k] & t[k], v[k], max_sweeps
        )
        np.multiply(cells, cell[k], out=dist[k])
    return dist.reshape(trav.shape), converged.reshape(lead), sweeps.reshape(lead)


def distance_numba(
    traversable: jax.Array,
    goal: jax.Array,
    cell_size,
    max_iters: int | None = None,
    return_info: bool = False,
    source_values: jax.Array | None = None,
):
    """:func:`distance_sweep` computed by the numba kernel, callable inside your ``jit``.

    Same arguments and result as :func:`distance_sweep` (the same fixed point, to float32
    rounding). The solve runs on the host through ``jax.pure_callback`` (so only where the
    arrays live on the CPU, and not under ``grad``); under ``jax.vmap`` one callback solves the
    whole batch, map after map, on the calling thread.
    """
    if not numba_available():
        raise ImportError("eikonal backend 'numba' needs numba: pip install numba")
    trav, goal, init = _check_single(traversable, goal, source_values, cell_size)
    h, w = trav.shape
    iters = _iters(h, w, "sweep", max_iters)
    cell = jnp.asarray(cell_size, jnp.float32)
    out = (
        jax.ShapeDtypeStruct((h, w), jnp.float32),
        jax.ShapeDtypeStruct((), jnp.bool_),
        jax.ShapeDtypeStruct((), jnp.int32),
    )
    dist, converged, sweeps = jax.pure_callback(
        functools.partial(_numba_host, max_sweeps=4 * iters),
        out,
        trav,
        goal,
        init,
        cell,
        vmap_method="broadcast_all",
    )
    if return_info:
        return dist, DistanceInfo(converged, sweeps)
    return dist


def _warm_inputs(trav, src, init, prev_cells, prev_trav):
    """A warm start's sources, their values and the first sweep's cells (cell units).

    When obstacles were only added (no cell of ``trav`` outside ``prev_trav``) and
    ``prev_cells`` is the fixed point on ``prev_trav`` from the same sources, every cell whose
    previous value is below ``d0``, the smallest previous value of a newly blocked cell, keeps
    it: an upwind update reads only neighbours with smaller values, none of which changed. Those
    cells become sources at their values, the other reachable ones start again from +inf (an
    upper bound, from which sweeping descends to the fixed point) and are the first sweep's
    cells. Cells that were unreachable (+inf) stay so; a NaN previous value is solved again.
    Otherwise: the cold solve's inputs. Returns ``(sources, values, active)``.
    """
    warm = ~jnp.any(trav & ~prev_trav)
    d0 = jnp.min(jnp.where(prev_trav & ~trav, prev_cells, jnp.inf))
    keep = trav & (prev_cells < d0) & warm
    redo = trav & ~keep & ~jnp.isposinf(prev_cells) & warm
    sources = src | keep
    values = jnp.where(keep, jnp.minimum(prev_cells, jnp.where(src, init, jnp.inf)), init)
    # Sources not kept (all of them when ``prev_cells`` is +inf: a cold solve) start it too.
    active = jnp.where(warm, redo | (src & ~keep), src) & trav
    return sources, values, active


def distance_sweep_warm(
    traversable: jax.Array,
    goal: jax.Array,
    cell_size,
    previous: jax.Array,
    previous_traversable: jax.Array,
    max_iters: int | None = None,
    return_info: bool = False,
    source_values: jax.Array | None = None,
):
    """:func:`distance_sweep` started from a previous field: an exact replan after obstacles
    were added; pure and jittable (a vmap runs as :func:`distance_sweep`'s does).

    Args:
      traversable, goal, cell_size, max_iters, return_info, source_values: as for
        :func:`distance_sweep`; ``goal`` and ``source_values`` must be those of the previous
        solve (a goal cell that is now blocked simply drops out).
      previous: ``[H, W]`` float32 metres, the converged field of the previous solve.
      previous_traversable: ``[H, W]`` bool, the grid it was solved on.

    Returns:
      What :func:`distance_sweep` returns for these inputs (within float32 rounding of the
      metres-to-cells conversion of the kept values). When no cell became traversable, only the
      cells at least as far as the nearest newly blocked cell are solved again; otherwise (or
      with a non-converged ``previous``: pass ``+inf`` then) it is a cold solve.
    """
    trav, goal, init = _check_single(traversable, goal, source_values, cell_size)
    prev = jnp.asarray(previous, jnp.float32)
    prev_trav = jnp.asarray(previous_traversable).astype(jnp.bool_)
    if prev.shape != trav.shape or prev_trav.shape != trav.shape:
        raise ValueError(
            f"previous {prev.shape} and previous_traversable {prev_trav.shape} must have the "
            f"map's shape {trav.shape}"
        )
    prev_cells = prev / jnp.asarray(cell_size, jnp.float32)
    sources, values, active = _warm_inputs(trav, goal & trav, init, prev_cells, prev_trav)
    return _sweep_solve(trav, sources, values, active, cell_size, max_iters, return_info)


def _jacobi_cells(trav: jax.Array, goal: jax.Array, init: jax.Array, max_steps: int):
    src = goal & trav
    u0 = jnp.pad(jnp.where(src, init, jnp.inf).astype(jnp.float32), 1, constant_values=jnp.inf)
    tp = jnp.pad(trav, 1, constant_values=False)

    def step(_, u):
        a = jnp.minimum(u[1:-1, :-2], u[1:-1, 2:])
        b = jnp.minimum(u[:-2, 1:-1], u[2:, 1:-1])
        cur = u[1:-1, 1:-1]
        cand = _godunov(a, b)
        # A comparison, not jnp.minimum: the candidate is NaN where both neighbours are +inf.
        return u.at[1:-1, 1:-1].set(jnp.where(tp[1:-1, 1:-1] & (cand < cur), cand, cur))

    def body(c):
        u, n, _ = c
        # Converged means the block's last step changed nothing (a Jacobi fixed point stays
        # one), so a field that settles inside the block is confirmed by that same block: a
        # small or narrow map whose iteration cap is below one block still reports converged.
        before_last = jax.lax.fori_loop(0, _JACOBI_CHECK_EVERY - 1, step, u)
        nu = step(0, before_last)
        return nu, n + _JACOBI_CHECK_EVERY, jnp.any(nu < before_last)

    u, n, changed = jax.lax.while_loop(
        lambda c: c[2] & (c[1] < max_steps), body, (u0, jnp.int32(0), jnp.any(src))
    )
    return u[1:-1, 1:-1], ~changed, n


def distance_jacobi(
    traversable: jax.Array,
    goal: jax.Array,
    cell_size,
    max_iters: int | None = None,
    return_info: bool = False,
    source_values: jax.Array | None = None,
):
    """Jacobi-iteration distance for one map; pure, jittable and vmappable.

    Same arguments and result as :func:`distance_sweep`; ``max_iters`` caps Jacobi steps
    (checked every 16), default ``H * W``.
    """
    trav, goal, init = _check_single(traversable, goal, source_values, cell_size)
    h, w = trav.shape
    iters = _iters(h, w, "jacobi", max_iters)
    cells, converged, steps = _jacobi_cells(trav, goal, init, iters)
    dist = cells * jnp.asarray(cell_size, jnp.float32)
    if return_info:
        return dist, DistanceInfo(converged, steps)
    return dist


_distance_sweep_jit = jax.jit(distance_sweep, static_argnames=("max_iters", "return_info"))
_distance_jacobi_jit = jax.jit(distance_jacobi, static_argnames=("max_iters", "return_info"))


@functools.partial(jax.jit, static_argnames=("max_iters",))
def _sweep_group_jit(trav, goal, cell_size, max_iters=None):
    """``[M, H, W]`` maps solved interleaved in one sweep loop (the CPU batch path)."""
    h, w = trav.shape[-2:]
    iters = _iters(h, w, "sweep", max_iters)
    init = jnp.zeros(trav.shape, jnp.float32)
    cells, converged, sweeps = _sweep_cells(trav, goal, init, 4 * iters)
    m = trav.shape[0]
    dist = cells * jnp.asarray(cell_size, jnp.float32)
    return dist, jnp.broadcast_to(converged, (m,)), jnp.broadcast_to(sweeps, (m,))


@functools.partial(jax.jit, static_argnames=("max_iters",))
def _distance_jacobi_batch_jit(trav, goal, cell_size, max_iters=None):
    # One fully parallel call for the whole batch: the accelerator path.
    return jax.vmap(lambda t, g: distance_jacobi(t, g, cell_size, max_iters, True))(trav, goal)


def distance_skfmm(traversable: np.ndarray, goal: np.ndarray, cell_size: float, order: int = 1):
    """scikit-fmm in the ObjectNav convention for one map: float64 ``[H, W]``, +inf unreachable.

    Obstacles are masked, traversable goal cells set to 0. ``order=2`` is what ObjectNav planners
    call by default; it solves a different (second-order) discretisation.
    """
    import numpy.ma as ma
    import skfmm

    trav = np.asarray(traversable, dtype=bool)
    src = trav & np.asarray(goal, dtype=bool)
    if not src.any():
        return np.full(trav.shape, np.inf)
    phi = ma.masked_array(np.ones(trav.shape), mask=~trav)
    phi[src] = 0.0
    d = skfmm.distance(phi, dx=float(cell_size), order=order)
    return ma.filled(ma.masked_invalid(d), np.inf).astype(np.float64)


def _distance_numba(trav, goal, cell_size: float, max_iters, executor):
    """``[B, H, W]`` bool maps solved by the numba kernel, split over the executor's threads.

    Returns ``(dist[B, H, W] float32 numpy, DistanceInfo of numpy [B] arrays)``.
    """
    if not numba_available():
        raise ImportError("eikonal backend 'numba' needs numba: pip install numba")
    b, h, w = trav.shape
    iters = _iters(h, w, "sweep", max_iters)
    zeros = np.zeros((h, w), np.float32)

    def solve(idx: np.ndarray):
        init = np.broadcast_to(zeros, (len(idx), h, w))
        return _numba_host(trav[idx], goal[idx], init, cell_size, 4 * iters)

    threads = 1 if executor is None else min(b, executor.num_threads)
    if threads == 1:
        dist, converged, sweeps = solve(np.arange(b))
        return dist, DistanceInfo(converged, sweeps)
    # Interleaved shares: neighbouring maps of a batch are often alike in cost.
    shares = [np.arange(t, b, threads) for t in range(threads)]
    dist = np.empty((b, h, w), np.float32)
    converged, sweeps = np.empty(b, np.bool_), np.empty(b, np.int32)
    for idx, part in zip(shares, executor.map(solve, shares), strict=True):
        dist[idx], converged[idx], sweeps[idx] = part
    return dist, DistanceInfo(converged, sweeps)


def distance(
    traversable,
    goal,
    cell_size: float,
    *,
    backend: str = "auto",
    max_iters: int | None = None,
    return_info: bool = False,
    executor: HostExecutor | None = None,
):
    """Geodesic distance in metres from the goal cells, for one map or a batch.

    Args:
      traversable: ``[..., H, W]`` bool (numpy or JAX): cells the agent may occupy.
      goal: ``[..., H, W]`` bool, same shape: goal cells (only traversable ones count).
      cell_size: metres per cell, > 0.
      backend: ``"auto"`` | ``"sweep"`` | ``"numba"`` | ``"jacobi"`` | ``"skfmm"`` (see the
        module docstring).
      max_iters: iteration cap (see :func:`distance_sweep` / :func:`distance_jacobi`); ignored by
        ``"skfmm"``.
      return_info: also return a :class:`DistanceInfo` with leading shape ``[...]``.
      executor: host threads a CPU batch is split over (None: the calling thread only).

    Returns:
      ``dist[..., H, W]`` float32 jax.Array, +inf where not traversable / unreachable; with
      ``return_info``, ``(dist, info)``.
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    if not (isinstance(cell_size, (int, float)) and cell_size > 0 and math.isfinite(cell_size)):
        raise ValueError(f"cell_size must be a positive finite number, got {cell_size!r}")
    trav = np.asarray(traversable)
    goal_np = np.asarray(goal)
    if trav.shape != goal_np.shape or trav.ndim < 2:
        raise ValueError(
            f"traversable and goal must have the same shape [..., H, W], got {trav.shape} and "
            f"{goal_np.shape}"
        )
    if 0 in trav.shape[-2:]:
        raise ValueError(f"map must have at least one cell, got shape {trav.shape}")
    if trav.dtype != np.bool_ or goal_np.dtype != np.bool_:
        raise TypeError(f"traversable and goal must be bool, got {trav.dtype} and {goal_np.dtype}")
    if max_iters is not None and int(max_iters) < 1:
        raise ValueError(f"max_iters must be >= 1, got {max_iters}")
    if executor is not None and not isinstance(executor, HostExecutor):
        raise TypeError(f"executor must be a HostExecutor or None, got {type(executor).__name__}")
    lead, (h, w) = trav.shape[:-2], trav.shape[-2:]
    flat_t = trav.reshape((-1, h, w))
    flat_g = goal_np.reshape((-1, h, w))
    n = flat_t.shape[0]
    if backend == "auto":
        backend = default_backend()

    if backend == "skfmm":
        dists = [distance_skfmm(t, g, cell_size) for t, g in zip(flat_t, flat_g, strict=True)]
        dist = jnp.asarray(np.stack(dists).astype(np.float32)).reshape(trav.shape)
        info = DistanceInfo(jnp.ones(lead, jnp.bool_), jnp.zeros(lead, jnp.int32))
        return (dist, info) if return_info else dist

    mi = None if max_iters is None else int(max_iters)
    on_cpu = jax.default_backend() == "cpu"
    if backend == "numba":
        dist, info = _distance_numba(flat_t, flat_g, cell_size, mi, executor)
        dist = jnp.asarray(dist.reshape(trav.shape))
        info = DistanceInfo(
            jnp.asarray(info.converged.reshape(lead)), jnp.asarray(info.iterations.reshape(lead))
        )
        if not bool(jnp.all(info.converged)):
            logger.warning("eikonal numba solve hit max_iters=%s before converging", max_iters)
        return (dist, info) if return_info else dist
    fn = _distance_sweep_jit if backend == "sweep" else _distance_jacobi_jit
    if backend == "jacobi" and not on_cpu:
        dist, info = _distance_jacobi_batch_jit(flat_t, flat_g, cell_size, max_iters=mi)
        dist = dist.reshape(trav.shape)
        info = DistanceInfo(info.converged.reshape(lead), info.iterations.reshape(lead))
        if not bool(jnp.all(info.converged)):
            logger.warning("eikonal jacobi solve hit max_iters=%s before converging", max_iters)
        return (dist, info) if return_info else dist

    threads = min(n, executor.num_threads) if (on_cpu and executor is not None) else 1
    # Work units: groups of maps solved interleaved by one sweep loop (one map each for the
    # Jacobi schedule, or when there are too few maps to give every thread a group).
    m = 1 if backend != "sweep" else max(1, min(group_size(h, w), n // threads))
    units = [range(k, min(k + m, n)) for k in range(0, n, m)]

    def solve_unit(idx: range):
        if m == 1:
            d, info = fn(flat_t[idx[0]], flat_g[idx[0]], cell_size, max_iters=mi, return_info=True)
            return d[None], info.converged[None], info.iterations[None]
        t, g = flat_t[idx.start : idx.stop], flat_g[idx.start : idx.stop]
        if len(idx) < m:  # pad with empty maps: no source, so no work
            t = np.concatenate([t, np.zeros((m - len(idx), h, w), bool)])
            g = np.concatenate([g, np.zeros((m - len(idx), h, w), bool)])
        d, conv, its = _sweep_group_jit(t, g, cell_size, max_iters=mi)
        return d[: len(idx)], conv[: len(idx)], its[: len(idx)]

    def solve_units(us: list[range]):
        return jax.block_until_ready([solve_unit(u) for u in us])

    if threads == 1:
        parts = [solve_units(units)]
        order = units
    else:
        shares = [units[k::threads] for k in range(threads)]
        parts = executor.map(solve_units, shares)
        order = [u for share in shares for u in share]
    # Units are consecutive ranges: put them back in order, then one concatenation (a gather
    # by a permutation would copy the whole batch once more).
    outs = [
        o
        for _, o in sorted(
            zip(order, (o for p in parts for o in p), strict=True), key=lambda uo: uo[0].start
        )
    ]
    dist = jnp.concatenate([o[0] for o in outs]).reshape(trav.shape)
    info = DistanceInfo(
        jnp.concatenate([o[1] for o in outs]).reshape(lead),
        jnp.concatenate([o[2] for o in outs]).reshape(lead),
    )
    if not bool(jnp.all(info.converged)):
        logger.warning("eikonal %s solve hit max_iters=%s before converging", backend, max_iters)
    return (dist, info) if return_info else dist
