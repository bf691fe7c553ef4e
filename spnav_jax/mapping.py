"""Probabilistic top-down map: obstacle log-odds and explored evidence fused from RGB-D + pose.

One frame updates the map in two passes. First every valid depth point is classified with a
one-byte code (0 ignored, 1 floor, 2 obstacle) and scatter-maxed into its map cell, so a cell that
holds any obstacle point this frame is an obstacle hit, a cell with only floor points a miss. Then
one fused elementwise pass adds ``log_odds_hit`` or ``log_odds_miss`` and clamps. Because misses
subtract evidence, a cell seen occupied once and free many times ends free (unlike a max map).

Outside the map: points whose cell falls outside ``[0, size)`` are dropped, never wrapped. A pose
outside the map is allowed: only the points that land inside the map are fused (possibly none,
leaving the state unchanged).
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from spnav_jax.camera import Camera, depth_to_points
from spnav_jax.geometry import Pose2D, ego_to_world, world_to_cell

__all__ = [
    "MapConfig",
    "MapState",
    "init",
    "fuse",
    "frame_codes",
    "obstacle_probability",
    "obstacle",
    "explored",
    "free",
    "traversable",
    "dilate",
    "disk_footprint",
    "CODE_NONE",
    "CODE_FLOOR",
    "CODE_OBSTACLE",
]

CODE_NONE, CODE_FLOOR, CODE_OBSTACLE = 0, 1, 2


@dataclasses.dataclass(frozen=True)
class MapConfig:
    """Static map configuration (hashable: pass it as a static argument under jit).

    Attributes:
      size: cells per side (the map is ``size x size``).
      resolution: metres per cell.
      origin: world (x0, z0) of cell (0, 0)'s corner; None centres the map on the world origin.
      floor_max_m: points below this height (metres above the floor) are floor (free evidence).
      obstacle_min_m, obstacle_max_m: points in this height band are obstacles; points above it
        (ceiling, lamps above the agent) and between floor_max_m and obstacle_min_m are ignored.
      max_depth_m: depth beyond this is not used.
      log_odds_hit, log_odds_miss: evidence added per frame for an obstacle hit (> 0) and for a
        floor-only observation (< 0).
      log_odds_min, log_odds_max: clamps, so old evidence can always be overturned.
      occupied_threshold: log-odds above which a cell counts as an obstacle (0 is p = 0.5).
    """

    size: int = 480
    resolution: float = 0.05
    origin: tuple[float, float] | None = None
    floor_max_m: float = 0.05
    obstacle_min_m: float = 0.10
    obstacle_max_m: float = 1.80
    max_depth_m: float = 5.0
    log_odds_hit: float = 0.85
    log_odds_miss: float = -0.4
    log_odds_min: float = -2.0
    log_odds_max: float = 3.5
    occupied_threshold: float = 0.0

    def __post_init__(self) -> None:
        if int(self.size) != self.size or self.size < 1:
            raise ValueError(f"MapConfig.size must be a positive integer, got {self.size}")
        if not (self.resolution > 0 and math.isfinite(self.resolution)):
            raise ValueError(f"MapConfig.resolution must be positive, got {self.resolution}")
        if not self.floor_max_m <= self.obstacle_min_m < self.obstacle_max_m:
            raise ValueError(
                "need floor_max_m <= obstacle_min_m < obstacle_max_m, got "
                f"{self.floor_max_m}, {self.obstacle_min_m}, {self.obstacle_max_m}"
            )
        if not (self.log_odds_hit > 0 > self.log_odds_miss):
            raise ValueError(
                f"need log_odds_hit > 0 > log_odds_miss, got {self.log_odds_hit}, "
                f"{self.log_odds_miss}"
            )
        if not self.log_odds_min < 0 < self.log_odds_max:
            raise ValueError(
                f"need log_odds_min < 0 < log_odds_max, got {self.log_odds_min}, "
                f"{self.log_odds_max}"
            )
        if self.origin is not None:
            object.__setattr__(self, "origin", (float(self.origin[0]), float(self.origin[1])))

    @property
    def origin_xz(self) -> tuple[float, float]:
        """World (x0, z0) of the map corner (the default centres the map on the world origin)."""
        if self.origin is None:
            half = self.size * self.resolution / 2.0
            return (-half, -half)
        return self.origin

    @property
    def extent_m(self) -> float:
        return self.size * self.resolution


class MapState(NamedTuple):
    """Per-episode map (a pytree; batch by stacking along a leading axis).

    Attributes:
      log_odds: ``[S, S]`` float32 obstacle log-odds (0 = unknown).
      explored: ``[S, S]`` bool, True once any valid point landed in the cell.
    """

    log_odds: jax.Array
    explored: jax.Array


def init(config: MapConfig) -> MapState:
    """An empty map: all log-odds 0, nothing explored."""
    s = config.size
    return MapState(jnp.zeros((s, s), jnp.float32), jnp.zeros((s, s), jnp.bool_))


def frame_codes(
    depth: jax.Array, pose: Pose2D, camera: Camera, config: MapConfig
) -> tuple[jax.Array, jax.Array]:
    """Classify each pixel's point and find its map cell.

    Returns ``cells[H, W, 2]`` int32 (row, col), with ``config.size`` (out of range) for pixels
    that are invalid or fall outside the map, and ``codes[H, W]`` uint8 (CODE_*).
    """
    points, valid = depth_to_points(depth, camera, config.max_depth_m)
    xw, zw = ego_to_world(points[..., 0], points[..., 1], pose)
    row, col = world_to_cell(xw, zw, config.origin_xz, config.resolution)
    s = config.size
    up = points[..., 2]
    inside = valid & (row >= 0) & (row < s) & (col >= 0) & (col < s)
    is_floor = up < config.floor_max_m
    is_obstacle = (up >= config.obstacle_min_m) & (up <= config.obstacle_max_m)
    codes = jnp.where(is_obstacle, CODE_OBSTACLE, jnp.where(is_floor, CODE_FLOOR, CODE_NONE))
    keep = inside & (codes > 0)
    # Negative indices would wrap under .at[]; send every dropped pixel to a positive
    # out-of-range index instead, which mode="drop" discards.
    row = jnp.where(keep, row, s)
    col = jnp.where(keep, col, s)
    return jnp.stack([row, col], axis=-1), jnp.where(keep, codes, CODE_NONE).astype(jnp.uint8)


def _fuse(
    state: MapState, depth: jax.Array, pose: Pose2D, camera: Camera, config: MapConfig
) -> MapState:
    cells, codes = frame_codes(depth, pose, camera, config)
    s = config.size
    # Keep the index arrays 2-D: flattening them made the scatter ~2.5x slower on CPU.
    frame = jnp.zeros((s, s), jnp.uint8).at[cells[..., 0], cells[..., 1]].max(codes, mode="drop")
    delta = jnp.where(
        frame == CODE_OBSTACLE,
        jnp.float32(config.log_odds_hit),
        jnp.where(frame == CODE_FLOOR, jnp.float32(config.log_odds_miss), jnp.float32(0.0)),
    )
    log_odds = jnp.clip(state.log_odds + delta, config.log_odds_min, config.log_odds_max)
    return MapState(log_odds, state.explored | (frame > 0))


_fuse_jit = jax.jit(_fuse, static_argnames=("config",))


def _check_state(state: MapState, config: MapConfig, batch_ndim: int = 0) -> None:
    s = config.size
    for name, leaf, dtype in (
        ("log_odds", state.log_odds, jnp.float32),
        ("explored", state.explored, jnp.bool_),
    ):
        if tuple(leaf.shape[batch_ndim:]) != (s, s):
            raise ValueError(f"MapState.{name} has shape {leaf.shape}, expected (..., {s}, {s})")
        if leaf.dtype != dtype:
            raise TypeError(f"MapState.{name} has dtype {leaf.dtype}, expected {dtype}")


def fuse(
    state: MapState, depth: jax.Array, pose: Pose2D, camera: Camera, config: MapConfig
) -> MapState:
    """Fuse one RGB-D frame's depth into the map (jit-compiled; vmap it for a batch).

    Args:
      state: the map so far (``[S, S]`` leaves).
      depth: ``[H, W]`` planar depth in metres; NaN / inf / <= 0 / beyond ``max_depth_m`` is
        ignored.
      pose: the agent pose (scalar leaves).
      camera: the camera the depth came from.
      config: the map configuration (static).

    Returns:
      The updated MapState. Shapes and dtypes are checked here (also under vmap, where the
      batch axis is already stripped) and a mismatch raises ValueError / TypeError.
    """
    if not isinstance(config, MapConfig):
        raise TypeError(f"config must be a MapConfig, got {type(config).__name__}")
    _check_state(state, config)
    depth = jnp.asarray(depth)
    if depth.shape != (camera.height, camera.width):
        raise ValueError(
            f"depth has shape {depth.shape}, expected (H, W) = ({camera.height}, {camera.width})"
        )
    if not jnp.issubdtype(depth.dtype, jnp.floating):
        raise TypeError(f"depth must be a floating array in metres, got dtype {depth.dtype}")
    return _fuse_jit(state, depth, pose, camera, config)


def obstacle_probability(state: MapState) -> jax.Array:
    """``[..., S, S]`` float32 probability that a cell is occupied (0.5 where unknown)."""
    return jax.nn.sigmoid(state.log_odds)


def obstacle(state: MapState, config: MapConfig) -> jax.Array:
    """``[..., S, S]`` bool: occupancy log-odds above the threshold."""
    return state.log_odds > config.occupied_threshold


def explored(state: MapState) -> jax.Array:
    """``[..., S, S]`` bool: cells any valid point has landed in."""
    return state.explored


def free(state: MapState, config: MapConfig) -> jax.Array:
    """``[..., S, S]`` bool: explored and not an obstacle."""
    return state.explored & ~obstacle(state, config)


def disk_footprint(radius_cells: int) -> jax.Array:
    """``[2r+1, 2r+1]`` bool disk of cells whose centres lie within ``radius_cells``."""
    r = int(radius_cells)
    d = jnp.arange(-r, r + 1, dtype=jnp.float32)
    return (d[:, None] ** 2 + d[None, :] ** 2) <= (r + 1e-6) ** 2


def dilate(mask: jax.Array, radius_cells: int) -> jax.Array:
    """Binary dilation of ``mask[..., S, S]`` by a disk of ``radius_cells`` (0: unchanged)."""
    r = int(radius_cells)
    if r <= 0:
        return mask
    lead = mask.shape[:-2]
    x = mask.reshape((-1, 1) + mask.shape[-2:]).astype(jnp.float32)
    k = disk_footprint(r).astype(jnp.float32)[None, None]
    y = jax.lax.conv_general_dilated(x, k, (1, 1), [(r, r), (r, r)])
    return (y > 0.5).reshape(lead + mask.shape[-2:])


def traversable(
    state: MapState, config: MapConfig, agent_radius_m: float, unknown_is_free: bool = True
) -> jax.Array:
    """``[..., S, S]`` bool cells the agent's centre may occupy.

    Obstacles are dilated by ``ceil(agent_radius_m / resolution)`` cells; unexplored cells count
    as traversable when ``unknown_is_free`` (the optimistic rule ObjectNav planners use).
    """
    if agent_radius_m < 0 or not math.isfinite(agent_radius_m):
        raise ValueError(f"agent_radius_m must be finite and >= 0, got {agent_radius_m}")
    r = math.ceil(agent_radius_m / config.resolution - 1e-9)
    blocked = dilate(obstacle(state, config), r)
    known = jnp.ones_like(blocked) if unknown_is_free else state.explored
    return ~blocked & known
