"""Procedural occupancy maps for the eikonal tests and benchmark (numpy, seeded).

``indoor_map``: rooms split by walls with doorways, about 12% of the free area covered by
furniture rectangles, and a goal disk of 3 cells radius on a free cell. ``maze_map``: a
depth-first maze with corridors a few cells wide. All return ``(traversable, goal)`` bool
``[S, S]`` arrays. The bench imports this module from the repository root.
"""

from __future__ import annotations

import numpy as np


def _goal_disk(trav: np.ndarray, rng: np.random.Generator, radius: int) -> np.ndarray:
    free = np.argwhere(trav)
    r, c = free[rng.integers(len(free))]
    rr, cc = np.mgrid[: trav.shape[0], : trav.shape[1]]
    return ((rr - r) ** 2 + (cc - c) ** 2 <= radius**2) & trav


def indoor_map(
    size: int = 480,
    seed: int = 0,
    furniture_frac: float = 0.12,
    goal_radius: int = 3,
    wall: int | None = None,
    door: int | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Rooms with doorways and furniture; wall/door widths scale with ``size`` (480: 3 / 20)."""
    rng = np.random.default_rng(seed)
    wall = wall if wall is not None else max(1, round(3 * size / 480))
    door = door if door is not None else max(3, round(20 * size / 480))
    occ = np.zeros((size, size), bool)
    occ[:wall], occ[-wall:], occ[:, :wall], occ[:, -wall:] = True, True, True, True
    min_room = max(4 * door // 2, 8)

    def split(r0: int, r1: int, c0: int, c1: int, depth: int) -> None:
        h, w = r1 - r0, c1 - c0
        if depth == 0 or max(h, w) <= 2 * min_room + 1:
            return
        if h >= w:
            r = int(rng.integers(r0 + min_room, r1 - min_room))
            occ[r : r + wall, c0:c1] = True
            d = int(rng.integers(c0 + wall, max(c0 + wall + 1, c1 - door - wall)))
            occ[r : r + wall, d : d + door] = False
            split(r0, r, c0, c1, depth - 1)
            split(r + wall, r1, c0, c1, depth - 1)
        else:
            c = int(rng.integers(c0 + min_room, c1 - min_room))
            occ[r0:r1, c : c + wall] = True
            d = int(rng.integers(r0 + wall, max(r0 + wall + 1, r1 - door - wall)))
            occ[d : d + door, c : c + wall] = False
            split(r0, r1, c0, c, depth - 1)
            split(r0, r1, c + wall, c1, depth - 1)

    split(wall, size - wall, wall, size - wall, 3)
    target = furniture_frac * size * size
    fmax = max(2, size // 16)
    furniture = np.zeros_like(occ)
    while furniture.sum() < target:
        h, w = rng.integers(max(1, fmax // 4), fmax + 1, size=2)
        r, c = rng.integers(0, size - h), rng.integers(0, size - w)
        furniture[r : r + h, c : c + w] = True
    trav = ~(occ | furniture)
    return trav, _goal_disk(trav, rng, goal_radius)


def maze_map(
    size: int = 128, seed: int = 0, corridor: int = 4, goal_radius: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """A depth-first maze: corridors of ``corridor`` cells, walls of one cell."""
    rng = np.random.default_rng(seed)
    pitch = corridor + 1
    n = (size - 1) // pitch
    occ = np.ones((size, size), bool)
    seen = np.zeros((n, n), bool)
    stack = [(0, 0)]
    seen[0, 0] = True

    def carve(a: int, b: int) -> None:
        occ[1 + a * pitch : 1 + a * pitch + corridor, 1 + b * pitch : 1 + b * pitch + corridor] = (
            False
        )

    carve(0, 0)
    while stack:
        a, b = stack[-1]
        nbrs = [
            (a + da, b + db)
            for da, db in ((1, 0), (-1, 0), (0, 1), (0, -1))
            if 0 <= a + da < n and 0 <= b + db < n and not seen[a + da, b + db]
        ]
        if not nbrs:
            stack.pop()
            continue
        na, nb = nbrs[rng.integers(len(nbrs))]
        seen[na, nb] = True
        carve(na, nb)
        r0, r1 = sorted((1 + a * pitch, 1 + na * pitch))
        c0, c1 = sorted((1 + b * pitch, 1 + nb * pitch))
        occ[r0 : r1 + corridor, c0 : c1 + corridor] = False
        stack.append((na, nb))
    trav = ~occ
    return trav, _goal_disk(trav, rng, goal_radius)


def skfmm_distance(trav: np.ndarray, goal: np.ndarray, cell_size: float, order: int = 1):
    """scikit-fmm in the ObjectNav convention, float64, +inf where masked / unreachable."""
    import numpy.ma as ma
    import skfmm

    phi = ma.masked_array(np.ones(trav.shape), mask=~trav)
    phi[goal & trav] = 0.0
    d = skfmm.distance(phi, dx=cell_size, order=order)
    return ma.filled(d.astype(np.float64), np.inf)
