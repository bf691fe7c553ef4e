"""The 0.25 m navigation grid (AI2-THOR's GetReachablePositions) and geodesic distances on it.

Grid points sit at ``origin + grid_m * (col, row)`` in world (x, z); the origin is the house corner
(``Scene.bounds[:2]``), so with the generator's 0.25 m-aligned walls every room has points 0.25 m
from its walls. A point is free when a disc of ``agent_radius_m`` around it touches no active box
whose vertical extent overlaps the agent's collision band ``[COLLISION_Y_MIN_M,
COLLISION_Y_MAX_M]`` (the same predicate as ``env.step``'s collision test); oriented boxes and
cylinders block by their true footprints (:mod:`spnav_jax.sim.shapes`), the parts of a piece of
furniture each by their own (a table blocks by its top, which spans its legs).

Graph: 8-connected over free points with Euclidean edge costs (``grid_m`` or ``grid_m * sqrt 2``);
a diagonal edge also needs both orthogonal neighbours free (no cutting corners).
:func:`reachable_positions` returns the component of the start point (or the largest component),
like AI2-THOR, which floods from the agent.

Geodesic distance between continuous points: each point snaps to its nearest free grid point, and
the result is ``|a - snap(a)| + graph_distance + |snap(b) - b|`` (inf when not connected).
"""

from __future__ import annotations

import dataclasses
import heapq
import math
from collections.abc import Sequence

import numpy as np

from spnav_jax.sim import shapes

__all__ = [
    "COLLISION_Y_MIN_M",
    "COLLISION_Y_MAX_M",
    "DEFAULT_AGENT_RADIUS_M",
    "NavGrid",
    "blocked_xz",
    "shape_arrays",
    "grid_from_boxes",
    "navgrid",
    "reachable_positions",
    "num_components",
    "components",
    "snap",
    "geodesic_distance",
    "shortest_path",
    "distance_field",
]

COLLISION_Y_MIN_M = 0.03
COLLISION_Y_MAX_M = 1.8
DEFAULT_AGENT_RADIUS_M = 0.18

_OFFSETS = ((0, 1), (1, 0), (0, -1), (-1, 0), (1, 1), (1, -1), (-1, 1), (-1, -1))


@dataclasses.dataclass(frozen=True, eq=False)
class NavGrid:
    """Free grid points of a scene.

    Attributes:
      origin: world (x, z) of grid point (row 0, col 0).
      grid_m: spacing in metres.
      free: ``[rows, cols]`` bool; row indexes z, col indexes x.
      agent_radius_m: the radius the grid was built for.
    """

    origin: tuple[float, float]
    grid_m: float
    free: np.ndarray
    agent_radius_m: float = DEFAULT_AGENT_RADIUS_M

    @property
    def shape(self) -> tuple[int, int]:
        return tuple(self.free.shape)

    def xz(self, rows, cols) -> np.ndarray:
        """World (x, z) of grid points: ``[..., 2]``."""
        rows, cols = np.asarray(rows), np.asarray(cols)
        return np.stack(
            [self.origin[0] + cols * self.grid_m, self.origin[1] + rows * self.grid_m], -1
        )

    def points(self) -> np.ndarray:
        """``[P, 2]`` world (x, z) of all free points, row-major order."""
        r, c = np.nonzero(self.free)
        return self.xz(r, c)


def _box_arrays(boxes):
    """(min[N,3], max[N,3]) float64 of the axis-aligned boxes from box dicts or a SceneArrays
    (active boxes only)."""
    if hasattr(boxes, "box_min"):
        act = np.asarray(boxes.active, bool)
        return np.asarray(boxes.box_min, np.float64)[act], np.asarray(boxes.box_max, np.float64)[
            act
        ]
    boxes = shapes.split_boxes(boxes)[0]
    if len(boxes) == 0:
        return np.zeros((0, 3)), np.zeros((0, 3))
    return (
        np.asarray([b["min"] for b in boxes], np.float64),
        np.asarray([b["max"] for b in boxes], np.float64),
    )


def shape_arrays(boxes) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(centre [M, 3], half [M, 3], rot [M, 2], kind [M]) of the oriented boxes and cylinders of
    box dicts or a SceneArrays (active ones only)."""
    if hasattr(boxes, "shape_center"):
        act = np.asarray(boxes.shape_active, bool)
        return (
            np.asarray(boxes.shape_center, np.float64)[act],
            np.asarray(boxes.shape_half, np.float64)[act],
            np.asarray(boxes.shape_rot, np.float64)[act],
            np.asarray(boxes.shape_kind)[act],
        )
    params = [shapes.shape_params(b) for b in shapes.split_boxes(boxes)[1]]
    if not params:
        return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 2)), np.zeros((0,), np.int32)
    c, h, r, k = zip(*params, strict=True)
    return np.asarray(c), np.asarray(h), np.asarray(r), np.asarray(k, np.int32)


def blocked_xz(
    points_xz: np.ndarray,
    box_min: np.ndarray,
    box_max: np.ndarray,
    radius: float,
    band: tuple[float, float] = (COLLISION_Y_MIN_M, COLLISION_Y_MAX_M),
    shape_params: tuple | None = None,
) -> np.ndarray:
    """``[P]`` bool: a disc of ``radius`` at each point touches a box in the height band.

    ``shape_params``: optional (centre, half, rot, kind) of oriented boxes / cylinders
    (:func:`shape_arrays`), tested with :func:`shapes.footprint_distance_np`.
    """
    pts = np.asarray(points_xz, np.float64).reshape(-1, 2)
    lo, hi = np.asarray(box_min, np.float64), np.asarray(box_max, np.float64)
    keep = (lo[:, 1] < band[1]) & (hi[:, 1] > band[0])
    lo, hi = lo[keep], hi[keep]
    hit = np.zeros(len(pts), bool)
    if shape_params is not None and len(shape_params[0]):
        c, h, r, k = shape_params
        sk = (c[:, 1] - h[:, 1] < band[1]) & (c[:, 1] + h[:, 1] > band[0])
        if np.any(sk):
            dist = shapes.footprint_distance_np(pts, c[sk], h[sk], r[sk], k[sk])
            hit = np.any(dist < radius, axis=1)
    if len(lo) == 0:
        return hit
    dx = np.maximum(
        np.maximum(lo[None, :, 0] - pts[:, None, 0], pts[:, None, 0] - hi[None, :, 0]), 0
    )
    dz = np.maximum(
        np.maximum(lo[None, :, 2] - pts[:, None, 1], pts[:, None, 1] - hi[None, :, 2]), 0
    )
    return hit | np.any(dx * dx + dz * dz < radius * radius, axis=1)


def grid_from_boxes(
    boxes,
    bounds: Sequence[float],
    grid_m: float = 0.25,
    agent_radius_m: float = DEFAULT_AGENT_RADIUS_M,
) -> NavGrid:
    """Free points of a grid over ``bounds = (x0, z0, x1, z1)`` (box dicts or SceneArrays)."""
    if not grid_m > 0:
        raise ValueError(f"grid_m must be positive, got {grid_m}")
    if not agent_radius_m >= 0:
        raise ValueError(f"agent_radius_m must be >= 0, got {agent_radius_m}")
    x0, z0, x1, z1 = (float(v) for v in bounds)
    if not (x1 > x0 and z1 > z0):
        raise ValueError(f"bounds must be (x0, z0, x1, z1) with x1 > x0, z1 > z0, got {bounds}")
    cols = int(math.floor((x1 - x0) / grid_m + 1e-6)) + 1
    rows = int(math.floor((z1 - z0) / grid_m + 1e-6)) + 1
    rr, cc = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
    pts = np.stack([x0 + cc * grid_m, z0 + rr * grid_m], -1).reshape(-1, 2)
    lo, hi = _box_arrays(boxes)
    free = ~blocked_xz(pts, lo, hi, agent_radius_m, shape_params=shape_arrays(boxes))
    return NavGrid((x0, z0), float(grid_m), free.reshape(rows, cols), float(agent_radius_m))


def navgrid(scene, grid_m: float = 0.25, agent_radius_m: float = DEFAULT_AGENT_RADIUS_M) -> NavGrid:
    """The navigation grid of a Scene (all free points, every component)."""
    return grid_from_boxes(scene.boxes, scene.bounds, grid_m, agent_radius_m)


def _neighbours(free: np.ndarray, r: int, c: int):
    rows, cols = free.shape
    for dr, dc in _OFFSETS:
        rr, cc = r + dr, c + dc
        if not (0 <= rr < rows and 0 <= cc < cols) or not free[rr, cc]:
            continue
        if dr and dc and not (free[r + dr, c] and free[r, c + dc]):
            continue
        yield rr, cc, (math.sqrt(2.0) if dr and dc else 1.0)


def components(grid: NavGrid) -> np.ndarray:
    """``[rows, cols]`` int32 component label per free point (-1 where not free).

    Labels count from 0 in the raster order of each component's first point. A diagonal edge
    needs both orthogonal neighbours free, so two points joined by one are also joined through
    those neighbours: the graph's components are the free points' 4-connected components
    (``scipy.ndimage.label``), with no per-point Python loop.
    """
    from scipy import ndimage

    free = np.asarray(grid.free, bool)
    lab, n = ndimage.label(free)
    out = np.full(free.shape, -1, np.int32)
    if n == 0:
        return out
    flat = lab.ravel()
    ids, first = np.unique(flat, return_index=True)
    keep = ids > 0
    order = np.empty(n + 1, np.int32)
    order[ids[keep][np.argsort(first[keep])]] = np.arange(n, dtype=np.int32)
    out[free] = order[lab[free]]
    return out


def _graph(free: np.ndarray):
    """The grid graph as a ``scipy.sparse`` CSR matrix over raster indices of ``free``
    (8-connected, edge lengths in grid steps, no corner cutting), directed both ways."""
    from scipy import sparse

    rows, cols = free.shape
    idx = np.arange(rows * cols).reshape(rows, cols)
    src, dst, w = [], [], []
    for dr, dc in _OFFSETS:
        r0, r1 = max(0, -dr), rows - max(0, dr)
        c0, c1 = max(0, -dc), cols - max(0, dc)
        ok = free[r0:r1, c0:c1] & free[r0 + dr : r1 + dr, c0 + dc : c1 + dc]
        if dr and dc:
            ok &= free[r0 + dr : r1 + dr, c0:c1] & free[r0:r1, c0 + dc : c1 + dc]
        src.append(idx[r0:r1, c0:c1][ok])
        dst.append(idx[r0 + dr : r1 + dr, c0 + dc : c1 + dc][ok])
        w.append(np.full(int(ok.sum()), math.sqrt(2.0) if dr and dc else 1.0))
    n = rows * cols
    src, dst, w = (np.concatenate(a) for a in (src, dst, w))
    return sparse.csr_matrix((w, (src, dst)), shape=(n, n))


def num_components(grid: NavGrid) -> int:
    """Number of connected components of the free points (0 when none is free)."""
    label = components(grid)
    return int(label.max()) + 1 if label.size else 0


def snap(grid: NavGrid, xz: Sequence[float]) -> tuple[int, int]:
    """(row, col) of the free grid point nearest to world (x, z); ValueError if none is free."""
    r, c = np.nonzero(grid.free)
    if len(r) == 0:
        raise ValueError("the navigation grid has no free point")
    p = grid.xz(r, c)
    i = int(np.argmin(np.sum((p - np.asarray(xz, np.float64)[None, :2]) ** 2, axis=1)))
    return int(r[i]), int(c[i])


def reachable_positions(
    scene_or_grid,
    grid_m: float = 0.25,
    agent_radius_m: float = DEFAULT_AGENT_RADIUS_M,
    start_xz: Sequence[float] | None = None,
) -> np.ndarray:
    """``[P, 2]`` world (x, z) grid points reachable from ``start_xz`` (default: largest component).

    Like AI2-THOR's GetReachablePositions (which floods from the agent); y is the floor, 0.
    """
    grid = _as_grid(scene_or_grid, grid_m, agent_radius_m)
    label = components(grid)
    if label.max() < 0:
        return np.zeros((0, 2))
    if start_xz is None:
        counts = np.bincount(label[label >= 0])
        keep = int(np.argmax(counts))
    else:
        keep = int(label[snap(grid, start_xz)])
    r, c = np.nonzero(label == keep)
    return grid.xz(r, c)


def _as_grid(scene_or_grid, grid_m, agent_radius_m) -> NavGrid:
    if isinstance(scene_or_grid, NavGrid):
        return scene_or_grid
    return navgrid(scene_or_grid, grid_m, agent_radius_m)


def _dijkstra(free: np.ndarray, src: tuple[int, int], dst: tuple[int, int] | None):
    """A* (Euclidean heuristic; plain Dijkstra when dst is None). Returns (dist, parent)."""
    rows, cols = free.shape
    dist = np.full(free.shape, np.inf)
    parent = np.full(free.shape + (2,), -1, np.int64)
    dist[src] = 0.0

    def h(r, c):
        return 0.0 if dst is None else math.hypot(r - dst[0], c - dst[1])

    heap = [(h(*src), 0.0, src)]
    done = np.zeros(free.shape, bool)
    while heap:
        _, g, (r, c) = heapq.heappop(heap)
        if done[r, c]:
            continue
        done[r, c] = True
        if dst is not None and (r, c) == dst:
            break
        for rr, cc, w in _neighbours(free, r, c):
            ng = g + w
            if ng < dist[rr, cc] - 1e-12:
                dist[rr, cc] = ng
                parent[rr, cc] = (r, c)
                heapq.heappush(heap, (ng + h(rr, cc), ng, (rr, cc)))
    return dist, parent


def shortest_path(
    scene_or_grid,
    a_xz: Sequence[float],
    b_xz: Sequence[float],
    grid_m: float = 0.25,
    agent_radius_m: float = DEFAULT_AGENT_RADIUS_M,
) -> np.ndarray:
    """``[K, 2]`` world (x, z) grid points from snap(a) to snap(b) (empty if not connected)."""
    grid = _as_grid(scene_or_grid, grid_m, agent_radius_m)
    src, dst = snap(grid, a_xz), snap(grid, b_xz)
    dist, parent = _dijkstra(grid.free, src, dst)
    if not np.isfinite(dist[dst]):
        return np.zeros((0, 2))
    path = [dst]
    while path[-1] != src:
        path.append(tuple(int(v) for v in parent[path[-1]]))
    path.reverse()
    r, c = zip(*path, strict=True)
    return grid.xz(np.asarray(r), np.asarray(c))


def geodesic_distance(
    scene_or_grid,
    a_xz: Sequence[float],
    b_xz: Sequence[float],
    grid_m: float = 0.25,
    agent_radius_m: float = DEFAULT_AGENT_RADIUS_M,
) -> float:
    """Shortest-path distance in metres between world points (see the module docstring)."""
    grid = _as_grid(scene_or_grid, grid_m, agent_radius_m)
    src, dst = snap(grid, a_xz), snap(grid, b_xz)
    dist, _ = _dijkstra(grid.free, src, dst)
    d = float(dist[dst]) * grid.grid_m
    if not math.isfinite(d):
        return math.inf
    pa, pb = grid.xz(*src), grid.xz(*dst)
    return (
        d
        + float(np.hypot(*(np.asarray(a_xz[:2], float) - pa)))
        + float(np.hypot(*(np.asarray(b_xz[:2], float) - pb)))
    )


def distance_field(
    scene_or_grid,
    goal_xz: Sequence[float],
    grid_m: float = 0.25,
    agent_radius_m: float = DEFAULT_AGENT_RADIUS_M,
) -> np.ndarray:
    """``[rows, cols]`` geodesic metres from every grid point to snap(goal) (inf: unreachable)."""
    from scipy.sparse import csgraph

    grid = _as_grid(scene_or_grid, grid_m, agent_radius_m)
    free = np.asarray(grid.free, bool)
    r, c = snap(grid, goal_xz)
    dist = csgraph.dijkstra(_graph(free), indices=r * free.shape[1] + c)
    return dist.reshape(free.shape) * grid.grid_m
