"""Map-to-Action: from a goal pixel and a fused map to the next discrete action (eq. 7 / 8).

One step, for one episode (vmap / lax.map it for a batch, see :func:`plan_batch`):

0. Input: a pose or a (valid) goal point with a NaN / inf leaf ends the step at once with
   Done and STATUS_INVALID_INPUT. The rest of the step runs on zeros in their place with no
   sources (no solve, no fallback), so nothing undefined reaches a cell index, and the state
   keeps what it knew (collision layer, last pose, no-progress counters; the field cache is
   invalidated). Map log-odds that are NaN count as no obstacle (``mapping.obstacle``: the
   comparison with the threshold is false), +-inf as the strongest evidence either way.
1. Collisions: if the previous action was MoveAhead and the pose did not move, a small patch in
   front of the agent is marked in the planner's collision layer (so the replan routes around
   obstacles the map does not show, instead of pushing into them).
2. Traversable: ``mapping.traversable`` (obstacles dilated by the agent radius, unknown cells
   free) minus the collision layer, optionally on a coarser planning grid (``downsample``: a
   coarse cell is traversable when all its fine cells are). Within agent_radius of the agent,
   every cell that is not itself an obstacle or a collision is traversable, and the agent's own
   cell always is, so an obstacle dilated onto the agent cannot trap it. When the goal is
   unreachable on that grid, steps 2-4 are redone with obstacles dilated by only
   ``fallback_radius_m`` (a ``lax.cond``: free when the goal is reachable): map obstacle cells
   overshoot their boxes by up to a cell on each side, which can close a door the simulated
   agent fits through; a door that really is too narrow is then found by failed MoveAheads.
   Still unreachable, the collision layer is cleared but for this step's patch (its patches,
   0.36 m wide, can seal a corridor the map shows open) and steps 2-4 run once more; only a goal
   unreachable then ends with STATUS_UNREACHABLE (:func:`_fallback_field`).
3. Goal: a traversable goal cell is the single source (distance 0). A goal inside an obstacle is
   snapped: every traversable cell within ``snap_radius_m`` of the goal point becomes a source,
   offset by ``snap_weight`` times its Euclidean distance to the goal, so the field leads to the
   reachable free cell that minimises (snap_weight * distance to the goal point + path length):
   with the default weight that is, up to a detour of snap_weight metres per metre gained, the
   reachable cell nearest the goal *point* (not the one nearest the agent).
4. Distance field (scikit-fmm's order-1 scheme: on a CPU the numba kernel through a callback,
   :func:`spnav_jax.eikonal.distance_numba`, else :func:`spnav_jax.eikonal.distance_sweep`;
   ``PlannerConfig.eikonal``). When
   the traversable grid and the goal are the same as at the previous step (a turn in place, a
   move through open space), the previous field is reused: a new solve would return it exactly
   (``PlannerConfig.reuse_field``; ``PlanInfo.reused`` says when).
5. Waypoint: the cell with the smallest field value within ``step_m`` of the agent
   (:func:`_waypoint`).
6. Eq. 8 (:func:`heading_action`, the one implementation, which Direct-and-Avoid uses too): the
   waypoint's angle relative to the heading (theta counter-clockwise, so a positive angle means
   the waypoint is to the left): within +-forward_tolerance_deg MoveAhead, else turn towards it
   the shorter way (never more than 180 degrees). Hysteresis (:func:`action_rule`): right after
   a turn, a reversal to the other side within one turn step moves ahead instead, so the agent
   does not oscillate left-right when replanning shifts the waypoint.
7. Stop rules (:func:`_stop_rules`): Done inside ``stop_radius_m`` of the goal point (below the
   1.0 m success radius; for a snapped goal ``snapped_stop_radius_m``), or when a snapped goal's
   nearest reachable cell is reached, or with a status when the input or the goal is invalid or
   the goal unreachable. No-progress rule: the state keeps the smallest distance to the goal
   point so far and the steps since it last shrank by ``progress_m``; after ``stall_steps`` such
   steps within ``stall_radius_m`` of the goal the agent is as close as it will get (blocked
   moves / turns / moving back around furniture the goal lies in) and stops with
   STATUS_REACHED_NEAREST.

Every world <-> cell conversion goes through :class:`spnav_jax.geometry.Grid` (the map grid
and the planning grid, ``PlannerConfig.map_grid`` / ``plan_grid``), every local patch (the
collision patch, the agent's free disk, the waypoint search) through
:meth:`~spnav_jax.geometry.Grid.window`.

Agent radius: the simulator blocks a disc of 0.18 m, but a box's map footprint already reaches
up to one cell (0.05 m) beyond the box (a cell is an obstacle when any depth point of the box
lies in it), so the default dilation is 0.15 m (3 cells): 0.15 + one cell covers the sim's
radius, while ceil(0.18 / 0.05) = 4 cells (0.2 m + a cell) closed gaps the scene generator
keeps open for a 0.18 m agent and pushed snapped goals away from their objects. What the map
misses, a failed MoveAhead marks in the collision layer.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax.typing import ArrayLike

from spnav_jax import mapping
from spnav_jax.camera import DEFAULT_MAX_DEPTH_M, Camera, depth_to_points
from spnav_jax.core.actions import DONE, MOVE_AHEAD, ROTATE_LEFT, ROTATE_RIGHT
from spnav_jax.eikonal import default_backend, distance_numba, distance_sweep
from spnav_jax.geometry import Grid, Pose2D, ego_to_world, world_to_ego, wrap_angle

__all__ = [
    "MOVE_AHEAD",
    "ROTATE_LEFT",
    "ROTATE_RIGHT",
    "DONE",
    "STATUS_MOVING",
    "STATUS_REACHED",
    "STATUS_REACHED_NEAREST",
    "STATUS_UNREACHABLE",
    "STATUS_INVALID_GOAL",
    "STATUS_INVALID_INPUT",
    "GOAL_OK",
    "GOAL_NEAREST_DEPTH",
    "GOAL_NO_DEPTH",
    "GOAL_OUTSIDE_IMAGE",
    "GOAL_NONFINITE",
    "PlannerConfig",
    "PlannerState",
    "GoalPoint",
    "PlanInfo",
    "init_planner",
    "goal_from_pixel",
    "plan_step",
    "plan_step_jit",
    "plan_batch",
    "heading_action",
    "action_rule",
]

# PlanInfo.status.
STATUS_MOVING = 0  # an action towards the goal (MoveAhead / Rotate*)
STATUS_REACHED = 1  # Done: within stop_radius_m of the goal point
STATUS_REACHED_NEAREST = 2  # Done: goal inside an obstacle, its nearest reachable cell reached
STATUS_UNREACHABLE = 3  # Done: no traversable path from the agent to the goal
STATUS_INVALID_GOAL = 4  # Done: GoalPoint.valid is False
STATUS_INVALID_INPUT = 5  # Done: the pose, or a valid goal point, has a NaN / inf leaf

# GoalPoint.status.
GOAL_OK = 0  # the pointed pixel had valid depth
GOAL_NEAREST_DEPTH = 1  # the nearest valid depth in the window was used
GOAL_NO_DEPTH = 2  # no valid depth in the window: invalid goal
GOAL_OUTSIDE_IMAGE = 3  # the pixel lies outside the image: invalid goal
GOAL_NONFINITE = 4  # the pixel, the pose or the lifted point is NaN / inf: invalid goal


@dataclasses.dataclass(frozen=True)
class PlannerConfig:
    """Static planner configuration (hashable; pass it as a static argument under jit).

    Attributes:
      map: the MapConfig of the maps planned on.
      agent_radius_m: obstacles are dilated by ``ceil(agent_radius_m / resolution)`` cells
        (0.15 m: see the module docstring for why not the sim's 0.18 m).
      stop_radius_m: Done within this Euclidean distance of the goal point (0.25 m, one
        step: chosen on val for the default agent, whose pointed goal points are off by its
        pointing errors, docs/tuning.md section 3; 0.75 m before, chosen on the oracle's exact
        goal points, where 0.5 and 0.75 tied).
      snapped_stop_radius_m: the same for a goal inside an obstacle (a pointed object: its
        surface point is nearer than the centre the success radius is measured from); the
        agent otherwise stops at the snapped goal's nearest reachable cell (REACHED_NEAREST).
        0.3 m, chosen on val with the stop radius (0.5 before).
      step_m, turn_deg: the MoveAhead step and the Rotate angle of the environment.
      forward_tolerance_deg: |relative angle| below this moves ahead (eq. 8).
      snap_radius_m: a goal inside an obstacle is snapped to free cells within this distance.
      snap_weight: metres of path worth one metre closer to a snapped goal point (>= 1; large:
        the reachable cell nearest the goal point wins).
      stall_steps, progress_m, stall_radius_m: the no-progress rule (module docstring, 7).
      fallback_radius_m: when the goal is unreachable at agent_radius_m, plan with obstacles
        dilated by this (smaller) radius instead (None: no fallback; UNREACHABLE at once).
      collision_length_m, collision_half_width_m: the patch ahead of the agent marked blocked
        after a failed MoveAhead (along the heading from the agent, and to each side).
      moved_epsilon_m: a MoveAhead that moved the agent less than this counts as blocked.
      downsample: plan on a grid this many times coarser than the map (must divide its size).
      unknown_is_free: treat unexplored cells as traversable (the optimistic ObjectNav rule).
      max_iters: eikonal iteration cap (None: the solver's default).
      eikonal: the distance solver: ``"numba"`` (:func:`~spnav_jax.eikonal.distance_numba`,
        the host kernel through a callback; CPU only), ``"sweep"`` (pure JAX,
        :func:`~spnav_jax.eikonal.distance_sweep`: no callback, any device) or ``"auto"`` (the
        default: numba on a CPU where it imports, else the sweep). Both solve the same fixed
        point (equal to float32 rounding); on 256 test episodes they took the same actions in
        every episode and numba evaluated 1.38x faster (bench/bench_planner_eikonal.py).
      reuse_field: when this step's traversable grid and goal equal the previous step's, reuse
        the previous distance field instead of solving again (it is the same field: the solve
        is deterministic). It costs ``P x P`` bytes of grid and a float32 field per episode in
        the state.
    """

    map: mapping.MapConfig = mapping.MapConfig()
    agent_radius_m: float = 0.15
    stop_radius_m: float = 0.25
    step_m: float = 0.25
    turn_deg: float = 30.0
    forward_tolerance_deg: float = 15.0
    snap_radius_m: float = 1.5
    snap_weight: float = 4.0
    stall_steps: int = 12
    progress_m: float = 0.1
    stall_radius_m: float = 0.95
    fallback_radius_m: float | None = 0.05
    snapped_stop_radius_m: float = 0.3
    collision_length_m: float = 0.25
    collision_half_width_m: float = 0.18
    moved_epsilon_m: float = 0.02
    downsample: int = 1
    unknown_is_free: bool = True
    max_iters: int | None = None
    eikonal: str = "auto"
    reuse_field: bool = True

    def __post_init__(self) -> None:
        if not isinstance(self.map, mapping.MapConfig):
            raise TypeError(f"map must be a MapConfig, got {type(self.map).__name__}")
        for name in ("agent_radius_m", "moved_epsilon_m"):
            v = getattr(self, name)
            if not (v >= 0 and math.isfinite(v)):
                raise ValueError(f"{name} must be finite and >= 0, got {v}")
        for name in (
            "stop_radius_m",
            "step_m",
            "turn_deg",
            "forward_tolerance_deg",
            "snap_radius_m",
            "collision_length_m",
            "collision_half_width_m",
            "progress_m",
            "stall_radius_m",
            "snapped_stop_radius_m",
        ):
            v = getattr(self, name)
            if not (v > 0 and math.isfinite(v)):
                raise ValueError(f"{name} must be finite and > 0, got {v}")
        fb = self.fallback_radius_m
        if fb is not None and not (fb >= 0 and math.isfinite(fb)):
            raise ValueError(f"fallback_radius_m must be None or finite and >= 0, got {fb}")
        if not (self.snap_weight >= 1 and math.isfinite(self.snap_weight)):
            raise ValueError(f"snap_weight must be finite and >= 1, got {self.snap_weight}")
        if self.eikonal not in ("auto", "sweep", "numba"):
            raise ValueError(f"eikonal must be 'auto', 'sweep' or 'numba', got {self.eikonal!r}")
        if int(self.stall_steps) != self.stall_steps or self.stall_steps < 1:
            raise ValueError(f"stall_steps must be a positive integer, got {self.stall_steps}")
        if int(self.downsample) != self.downsample or self.downsample < 1:
            raise ValueError(f"downsample must be a positive integer, got {self.downsample}")
        if self.map.size % self.downsample:
            raise ValueError(
                f"downsample={self.downsample} must divide the map size {self.map.size}"
            )

    @property
    def plan_size(self) -> int:
        """Cells per side of the planning grid."""
        return self.map.size // self.downsample

    @property
    def plan_resolution(self) -> float:
        """Metres per planning-grid cell."""
        return self.map.resolution * self.downsample

    @property
    def map_grid(self) -> Grid:
        """The map's cell grid (``S x S`` cells of the map resolution)."""
        return Grid(self.map.size, self.map.resolution, tuple(self.map.origin_xz))

    @property
    def plan_grid(self) -> Grid:
        """The planning grid (``P x P`` cells of ``plan_resolution``, same origin as the map)."""
        return Grid(self.plan_size, self.plan_resolution, tuple(self.map.origin_xz))


class PlannerState(NamedTuple):
    """Per-episode planner memory (a pytree; batch by stacking along a leading axis).

    Attributes:
      collision: ``[S, S]`` bool cells (map resolution) found blocked by failed MoveAheads.
      prev_pose: the pose at the previous step with finite input (zeros before the first).
      prev_action: int32 action taken at the previous step (-1 before the first).
      steps: int32 number of plan_step calls so far.
      best_euclid: float32 smallest distance to the goal point seen (+inf before the first).
      stall: int32 steps since best_euclid last shrank by progress_m.
      field_trav: ``[P, P]`` bool traversable grid of the last main solve (planning grid).
      field_goal: float32 ``[2]`` goal point (x, z) of the last main solve (NaN: none, or the
        last step's input was not finite).
      field: ``[P, P]`` float32 distance field of the last main solve.
      field_converged: bool, that solve's convergence flag.
    """

    collision: jax.Array
    prev_pose: Pose2D
    prev_action: jax.Array
    steps: jax.Array
    best_euclid: jax.Array
    stall: jax.Array
    field_trav: jax.Array
    field_goal: jax.Array
    field: jax.Array
    field_converged: jax.Array


class GoalPoint(NamedTuple):
    """A goal on the map plane: world x, z (metres), whether it is usable, and a GOAL_* code.

    Attributes:
      x, z: float32 world position (0 when invalid).
      valid: bool, the goal may be planned to.
      status: int32 GOAL_* code saying how the point was found, or why it is invalid.
    """

    x: jax.Array
    z: jax.Array
    valid: jax.Array
    status: jax.Array


class PlanInfo(NamedTuple):
    """Diagnostics of one plan_step (scalar leaves per episode).

    Attributes:
      status: a STATUS_* code.
      waypoint_x, waypoint_z: world position of the chosen waypoint (the agent's own cell
        centre when there is none).
      relative_angle: radians from the heading to the waypoint (positive: to the left).
      geodesic_m: field value at the agent's cell (+inf when unreachable; for a snapped goal it
        includes the source offset snap_weight * distance to the goal point).
      euclidean_m: straight-line distance from the agent to the goal point.
      collided: the previous MoveAhead was found blocked at this step.
      converged: the eikonal solve converged.
      reused: the main distance field was reused from the previous step (same grid and goal).

    With STATUS_INVALID_INPUT the five geometric fields (waypoint x and z, relative angle,
    geodesic and Euclidean distance) are NaN and collided / reused are False.
    """

    status: jax.Array
    waypoint_x: jax.Array
    waypoint_z: jax.Array
    relative_angle: jax.Array
    geodesic_m: jax.Array
    euclidean_m: jax.Array
    collided: jax.Array
    converged: jax.Array
    reused: jax.Array


def init_planner(config: PlannerConfig) -> PlannerState:
    """A fresh planner state: no collisions, no previous action, no field."""
    s, p = config.map.size, config.plan_size
    zero = jnp.float32(0.0)
    return PlannerState(
        collision=jnp.zeros((s, s), jnp.bool_),
        prev_pose=Pose2D(zero, zero, zero),
        prev_action=jnp.int32(-1),
        steps=jnp.int32(0),
        best_euclid=jnp.float32(jnp.inf),
        stall=jnp.int32(0),
        field_trav=jnp.zeros((p, p), jnp.bool_),
        field_goal=jnp.full((2,), jnp.nan, jnp.float32),
        field=jnp.full((p, p), jnp.inf, jnp.float32),
        field_converged=jnp.bool_(False),
    )


def _all_finite(*leaves: jax.Array) -> jax.Array:
    """bool: every (scalar) leaf is finite."""
    return functools.reduce(jnp.logical_and, [jnp.isfinite(a) for a in leaves])


def _finite_or_zero(a: jax.Array) -> jax.Array:
    """``a`` where finite, else 0 (keeps the arithmetic after a non-finite input defined)."""
    return jnp.where(jnp.isfinite(a), a, jnp.zeros_like(a))


def goal_from_pixel(
    u: ArrayLike,
    v: ArrayLike,
    depth: jax.Array,
    camera: Camera,
    pose: Pose2D,
    map_config: mapping.MapConfig,
    window: int = 7,
    max_depth_m: float = DEFAULT_MAX_DEPTH_M,
) -> GoalPoint:
    """Lift the pointed pixel (u right, v down; pixel coordinates) with its depth to the world.

    Where the pixel's depth is invalid (NaN, inf, <= 0 or beyond ``max_depth_m``), the valid
    pixel nearest to it (in pixels) within a ``window x window`` square is used (status
    GOAL_NEAREST_DEPTH); with none, the goal is invalid (GOAL_NO_DEPTH). A pixel outside the
    image gives GOAL_OUTSIDE_IMAGE; a NaN / inf pixel or pose leaf, or a lifted point that is
    not finite (a NaN camera), gives GOAL_NONFINITE. An invalid goal has x = z = 0.
    ``map_config`` is accepted so callers pass one configuration everywhere; a goal point
    outside the map is still returned (the planner clips it to the map border). Jittable and
    vmappable.
    """
    del map_config  # the world point does not depend on the map; kept for a uniform call
    if int(window) != window or window < 1 or window % 2 == 0:
        raise ValueError(f"window must be a positive odd integer, got {window}")
    points, valid = depth_to_points(depth, camera, max_depth_m)
    hgt, wid = camera.height, camera.width
    u = jnp.asarray(u, jnp.float32)
    v = jnp.asarray(v, jnp.float32)
    pixel_ok = _all_finite(u, v)
    pose_ok = _all_finite(*(jnp.asarray(a, jnp.float32) for a in pose))
    u, v = _finite_or_zero(u), _finite_or_zero(v)
    inside = pixel_ok & (u >= 0) & (u < wid) & (v >= 0) & (v < hgt)
    col = jnp.clip(jnp.floor(u), 0, wid - 1).astype(jnp.int32)
    row = jnp.clip(jnp.floor(v), 0, hgt - 1).astype(jnp.int32)
    r = window // 2
    vpad = jnp.pad(valid, r, constant_values=False)
    ppad = jnp.pad(points, ((r, r), (r, r), (0, 0)))
    vwin = jax.lax.dynamic_slice(vpad, (row, col), (window, window))
    pwin = jax.lax.dynamic_slice(ppad, (row, col, 0), (window, window, 3))
    d = jnp.arange(window) - r
    d2 = (d[:, None] ** 2 + d[None, :] ** 2).astype(jnp.float32)
    score = jnp.where(vwin, d2, jnp.inf).reshape(-1)
    best = jnp.argmin(score)
    found = jnp.isfinite(score[best])
    p = pwin.reshape(-1, 3)[best]
    x, z = ego_to_world(p[0], p[1], pose)
    nonfinite = ~pixel_ok | ~pose_ok | (inside & found & ~_all_finite(x, z))
    ok = inside & found & ~nonfinite
    status = jnp.select(
        [nonfinite, ~inside, ~found, score[best] > 0],
        [GOAL_NONFINITE, GOAL_OUTSIDE_IMAGE, GOAL_NO_DEPTH, GOAL_NEAREST_DEPTH],
        GOAL_OK,
    ).astype(jnp.int32)
    zero = jnp.float32(0.0)
    return GoalPoint(jnp.where(ok, x, zero), jnp.where(ok, z, zero), ok, status)


# ----------------------------------------------------------------------------- eq. 8
def _relative_angle(pose: Pose2D, x: jax.Array, z: jax.Array) -> jax.Array:
    """Radians from the heading to world point (x, z), wrapped to [-pi, pi); + is left."""
    return wrap_angle(jnp.arctan2(z - pose.z, x - pose.x) - pose.theta)


def _eq8(relative_angle: jax.Array, tolerance_rad: float) -> jax.Array:
    """Eq. 8 on a wrapped relative angle: MoveAhead within the tolerance, else turn towards."""
    return jnp.where(
        jnp.abs(relative_angle) < tolerance_rad,
        MOVE_AHEAD,
        jnp.where(relative_angle > 0, ROTATE_LEFT, ROTATE_RIGHT),
    )


def heading_action(
    pose: Pose2D, goal_xz: jax.Array, tolerance_rad: float
) -> tuple[jax.Array, jax.Array]:
    """Eq. 8 towards a world point: ``(action, relative_angle)``.

    Args:
      pose: the agent pose (leaves broadcast against ``goal_xz[0]``).
      goal_xz: ``[2, ...]`` world (x, z) of the point to head for (a ``[2]`` array for one).
      tolerance_rad: |relative angle| below this (radians) moves ahead.

    Returns:
      int32 MOVE_AHEAD / ROTATE_LEFT / ROTATE_RIGHT (turning the shorter way; RotateLeft raises
      theta) and the float32 relative angle in radians, wrapped to [-pi, pi), positive when the
      point lies to the left of the heading.
    """
    rel = _relative_angle(pose, goal_xz[0], goal_xz[1])
    return _eq8(rel, tolerance_rad).astype(jnp.int32), rel


def action_rule(
    relative_angle: ArrayLike, prev_action: ArrayLike, config: PlannerConfig
) -> jax.Array:
    """Eq. 8 with hysteresis: int32 MOVE_AHEAD / ROTATE_LEFT / ROTATE_RIGHT.

    ``relative_angle`` (radians, wrapped here to [-pi, pi)) is the waypoint direction relative
    to the heading, positive to the left; the tolerance is ``config.forward_tolerance_deg``. A
    turn that would undo the previous turn while the waypoint is within one turn step
    (``config.turn_deg``) moves ahead instead.
    """
    rel = wrap_angle(relative_angle)
    action = _eq8(rel, math.radians(config.forward_tolerance_deg))
    reversal = ((prev_action == ROTATE_LEFT) & (action == ROTATE_RIGHT)) | (
        (prev_action == ROTATE_RIGHT) & (action == ROTATE_LEFT)
    )
    turn = math.radians(config.turn_deg)
    return jnp.where(reversal & (jnp.abs(rel) < turn), MOVE_AHEAD, action).astype(jnp.int32)


# ----------------------------------------------------------------------------- steps 1-4
def _mark_collision(collision: jax.Array, pose: Pose2D, config: PlannerConfig) -> jax.Array:
    """OR the blocked patch ahead of ``pose`` into ``collision [S, S]`` (a local window)."""
    grid = config.map_grid
    res = grid.resolution
    reach = max(config.collision_length_m, config.collision_half_width_m) + 2 * res
    win = grid.window(*grid.cell(pose.x, pose.z), 2 * math.ceil(reach / res) + 1)
    fwd, left = world_to_ego(win.x, win.z, pose)
    patch = (fwd > 0.5 * res) & (fwd <= config.collision_length_m)
    patch &= jnp.abs(left) <= config.collision_half_width_m
    return win.write(collision, win.read(collision) | patch)


def _free_around_agent(
    trav: jax.Array, blocked: jax.Array, pose: Pose2D, config: PlannerConfig
) -> jax.Array:
    """Make the cells within agent_radius (+ a cell) of the agent traversable unless blocked.

    The dilation band around an obstacle is agent_radius wide, so from anywhere inside it this
    disk reaches free space: an agent that drifted into the band is not trapped. ``trav`` and
    ``blocked`` are ``[S, S]`` bool.
    """
    grid = config.map_grid
    radius = config.agent_radius_m + grid.resolution
    win = grid.window(*grid.cell(pose.x, pose.z), 2 * math.ceil(radius / grid.resolution) + 1)
    near = jnp.hypot(win.z - pose.z, win.x - pose.x) <= radius
    return win.write(trav, win.read(trav) | (near & ~win.read(blocked)))


def _coarsen(trav_fine: jax.Array, f: int) -> jax.Array:
    """``[S, S]`` -> ``[S/f, S/f]``: a coarse cell is traversable when all its fine cells are."""
    if f == 1:
        return trav_fine
    p = trav_fine.shape[0] // f
    return jnp.all(trav_fine.reshape(p, f, p, f), axis=(1, 3))


class _Sources(NamedTuple):
    """Steps 2-3 at one dilation radius (planning grid)."""

    trav: jax.Array  # [P, P] bool
    sources: jax.Array  # [P, P] bool
    offsets: jax.Array  # [P, P] float32 metres at the sources
    goal_free: jax.Array  # bool: the goal cell itself is traversable (not snapped)


def _sources(
    radius_m: float,
    collision: jax.Array,
    *,
    map_state: mapping.MapState,
    pose: Pose2D,
    gx: jax.Array,
    gz: jax.Array,
    config: PlannerConfig,
) -> _Sources:
    """Steps 2-3 at dilation ``radius_m``: the traversable grid and the goal's sources."""
    mc = config.map
    trav_fine = mapping.traversable(map_state, mc, radius_m, unknown_is_free=config.unknown_is_free)
    trav_fine = _free_around_agent(
        trav_fine & ~collision, mapping.obstacle(map_state, mc) | collision, pose, config
    )
    trav = _coarsen(trav_fine, config.downsample)
    grid = config.plan_grid
    a_r, a_c = grid.cell(pose.x, pose.z, clip=True)
    trav = trav.at[a_r, a_c].set(True)

    # Goal sources (snapping a goal that lies in an obstacle).
    g_r, g_c = grid.cell(gx, gz, clip=True)
    cells = grid.block(0, 0, grid.size)
    to_goal = jnp.hypot(cells.z - gz, cells.x - gx)
    goal_free = trav[g_r, g_c]
    cell_goal = jnp.zeros((grid.size, grid.size), jnp.bool_).at[g_r, g_c].set(True)
    near = trav & (to_goal <= config.snap_radius_m)
    sources = jnp.where(goal_free, cell_goal, near)
    offsets = jnp.where(goal_free, 0.0, config.snap_weight * to_goal)
    return _Sources(trav, sources, offsets, goal_free)


def _solver(eikonal: str):
    """The distance solver ``PlannerConfig.eikonal`` names (``"auto"`` resolved at trace time:
    numba where ``eikonal.distance`` would pick it, else the JAX sweep, also on GPU / TPU)."""
    if eikonal == "auto":
        eikonal = "numba" if default_backend() == "numba" else "sweep"
    return distance_numba if eikonal == "numba" else distance_sweep


def _field(
    trav: jax.Array, sources: jax.Array, offsets: jax.Array, config: PlannerConfig
) -> tuple[jax.Array, jax.Array]:
    """Step 4: ``(field [P, P], converged)``."""
    field, dinfo = _solver(config.eikonal)(
        trav, sources, config.plan_resolution, config.max_iters, True, source_values=offsets
    )
    return field, dinfo.converged


class _Prepared(NamedTuple):
    """What one step knows before its main distance solve (scalar / ``[P, P]`` leaves)."""

    pose: Pose2D  # finite leaves (a non-finite one is 0)
    pose_ok: jax.Array  # bool: the pose passed in was finite
    goal_ok: jax.Array  # bool: the goal point passed in was finite
    collided: jax.Array
    collision: jax.Array
    gx: jax.Array  # finite (0 in place of a non-finite goal coordinate)
    gz: jax.Array
    trav: jax.Array
    sources: jax.Array  # empty when the input is not finite: nothing to solve
    offsets: jax.Array
    goal_free: jax.Array
    reuse: jax.Array  # the previous step's main field is this step's

    @property
    def finite(self) -> jax.Array:
        return self.pose_ok & self.goal_ok


def _prepare(
    planner_state: PlannerState,
    map_state: mapping.MapState,
    pose: Pose2D,
    goal: GoalPoint,
    config: PlannerConfig,
) -> _Prepared:
    """Steps 0-3 at the agent radius: everything the main distance solve needs."""
    pose = Pose2D(*(jnp.asarray(a, jnp.float32) for a in pose))
    gx = jnp.asarray(goal.x, jnp.float32)
    gz = jnp.asarray(goal.z, jnp.float32)
    pose_ok, goal_ok = _all_finite(*pose), _all_finite(gx, gz)
    pose = Pose2D(*(_finite_or_zero(a) for a in pose))
    gx, gz = _finite_or_zero(gx), _finite_or_zero(gz)
    finite = pose_ok & goal_ok
    moved = jnp.hypot(
        pose.x - planner_state.prev_pose.x, pose.z - planner_state.prev_pose.z
    ) > jnp.float32(config.moved_epsilon_m)
    collided = (
        (planner_state.steps > 0) & (planner_state.prev_action == MOVE_AHEAD) & ~moved & finite
    )
    collision = jnp.where(
        collided,
        _mark_collision(planner_state.collision, pose, config),
        planner_state.collision,
    )
    src = _sources(
        config.agent_radius_m,
        collision,
        map_state=map_state,
        pose=pose,
        gx=gx,
        gz=gz,
        config=config,
    )
    reuse = (
        jnp.bool_(config.reuse_field)
        & (planner_state.steps > 0)
        & (gx == planner_state.field_goal[0])
        & (gz == planner_state.field_goal[1])
        & jnp.all(src.trav == planner_state.field_trav)
        & finite
    )
    return _Prepared(
        pose,
        pose_ok,
        goal_ok,
        collided,
        collision,
        gx,
        gz,
        src.trav,
        src.sources & finite,
        src.offsets,
        src.goal_free,
        reuse,
    )


# ----------------------------------------------------------------------------- steps 2-4 again, 5-7
class _Solved(NamedTuple):
    """The field the step acts on, after any fallbacks (planning grid)."""

    field: jax.Array  # [P, P] float32
    converged: jax.Array
    goal_free: jax.Array
    collision: jax.Array  # [S, S]: the collision layer the field was planned with


def _fallback_field(
    pre: _Prepared,
    main: _Solved,
    agent_cell: tuple[jax.Array, jax.Array],
    map_state: mapping.MapState,
    config: PlannerConfig,
) -> _Solved:
    """Steps 2-4's fallbacks (module docstring, 2) when the agent's cell is unreachable.

    First the obstacles are dilated by only ``fallback_radius_m``; still unreachable, the
    collision layer is forgotten but for this step's patch (failed MoveAheads' patches can seal
    a passage the map leaves open). Each is a ``lax.cond``: a reachable goal costs nothing.
    """
    if config.fallback_radius_m is None:
        return main
    radius = min(config.fallback_radius_m, config.agent_radius_m)

    def solve(collision: jax.Array) -> _Solved:
        src = _sources(
            radius,
            collision,
            map_state=map_state,
            pose=pre.pose,
            gx=pre.gx,
            gz=pre.gz,
            config=config,
        )
        return _Solved(
            *_field(src.trav, src.sources, src.offsets, config), src.goal_free, collision
        )

    def reachable(s: _Solved) -> jax.Array:
        return jnp.isfinite(s.field[agent_cell])

    def thinner() -> _Solved:
        out = solve(pre.collision)
        latest = jnp.where(
            pre.collided, _mark_collision(jnp.zeros_like(pre.collision), pre.pose, config), False
        )
        return jax.lax.cond(reachable(out), lambda: out, lambda: solve(latest))

    # A non-finite input has no sources: nothing a fallback could reach.
    return jax.lax.cond(reachable(main) | ~pre.finite, lambda: main, thinner)


class _Waypoint(NamedTuple):
    x: jax.Array  # world position of the waypoint (the agent's cell centre when none)
    z: jax.Array
    descends: jax.Array  # bool: a cell within step_m has a lower field value than the agent's
    relative_angle: jax.Array  # radians from the heading to what the agent heads for


def _waypoint(
    field: jax.Array,
    here: jax.Array,
    agent_cell: tuple[jax.Array, jax.Array],
    pose: Pose2D,
    gx: jax.Array,
    gz: jax.Array,
    config: PlannerConfig,
) -> _Waypoint:
    """Step 5: the lowest field value within step_m of the agent (a local window)."""
    grid = config.plan_grid
    win = grid.window(*agent_cell, 2 * max(1, math.ceil(config.step_m / grid.resolution)) + 1)
    in_ring = jnp.hypot(win.z - pose.z, win.x - pose.x) <= config.step_m + 1e-6
    score = jnp.where(in_ring, win.read(field), jnp.inf).reshape(-1)
    best = jnp.argmin(score)
    descends = score[best] < here - 1e-4
    own_x, own_z = grid.centre(*agent_cell)
    way_x = jnp.where(descends, win.x[0, best % win.k], own_x)
    way_z = jnp.where(descends, win.z[best // win.k, 0], own_z)
    # When the waypoint is the agent's own cell (the goal is closer than a cell), head to the goal.
    aim_x = jnp.where(descends, way_x, gx)
    aim_z = jnp.where(descends, way_z, gz)
    return _Waypoint(way_x, way_z, descends, _relative_angle(pose, aim_x, aim_z))


class _Stop(NamedTuple):
    status: jax.Array  # int32 STATUS_*
    euclid: jax.Array  # metres from the agent to the goal point
    best_euclid: jax.Array  # the no-progress rule's state after this step
    stall: jax.Array


def _stop_rules(
    planner_state: PlannerState,
    pre: _Prepared,
    goal_valid: jax.Array,
    goal_free: jax.Array,
    here: jax.Array,
    descends: jax.Array,
    config: PlannerConfig,
) -> _Stop:
    """Step 7: the STATUS_* of this step (anything but STATUS_MOVING means Done)."""
    euclid = jnp.hypot(pre.gx - pre.pose.x, pre.gz - pre.pose.z)
    # A snapped goal point lies on an object's surface, nearer than its centre: go closer.
    stop_radius = jnp.where(goal_free, config.stop_radius_m, config.snapped_stop_radius_m)
    reached = euclid <= stop_radius
    unreachable = ~jnp.isfinite(here)
    improved = (euclid < planner_state.best_euclid - config.progress_m) & pre.finite
    best_euclid = jnp.where(improved, euclid, planner_state.best_euclid)
    stall = jnp.where(
        improved, 0, jnp.where(pre.finite, planner_state.stall + 1, planner_state.stall)
    ).astype(jnp.int32)
    stalled = (stall >= config.stall_steps) & (euclid <= config.stall_radius_m)
    nearest = (~goal_free & ~descends & ~unreachable) | stalled
    valid = jnp.asarray(goal_valid, jnp.bool_)
    # An invalid goal's coordinates do not matter; a valid goal's must be finite.
    status = jnp.select(
        [~pre.pose_ok, ~valid, ~pre.goal_ok, reached, unreachable, nearest],
        [
            STATUS_INVALID_INPUT,
            STATUS_INVALID_GOAL,
            STATUS_INVALID_INPUT,
            STATUS_REACHED,
            STATUS_UNREACHABLE,
            STATUS_REACHED_NEAREST,
        ],
        STATUS_MOVING,
    ).astype(jnp.int32)
    return _Stop(status, euclid, best_euclid, stall)


def plan_step(
    planner_state: PlannerState,
    map_state: mapping.MapState,
    pose: Pose2D,
    goal: GoalPoint,
    config: PlannerConfig,
) -> tuple[jax.Array, PlannerState, PlanInfo]:
    """One Map-to-Action step for one episode; pure, jittable (config static) and vmappable.

    Args:
      planner_state: from :func:`init_planner` or the previous step.
      map_state: the fused map (``[S, S]`` leaves).
      pose: the agent's current pose (scalar leaves).
      goal: the goal point (scalar leaves), e.g. from :func:`goal_from_pixel`.
      config: the planner configuration (static).

    Returns:
      ``(action, new_planner_state, info)``: int32 action (MOVE_AHEAD / ROTATE_LEFT /
      ROTATE_RIGHT / DONE) and a :class:`PlanInfo`. A NaN / inf pose leaf, or one in a valid
      goal point, gives DONE with STATUS_INVALID_INPUT (module docstring, 0).
    """
    pre = _prepare(planner_state, map_state, pose, goal, config)
    field, converged = jax.lax.cond(
        pre.reuse,
        lambda: (planner_state.field, planner_state.field_converged),
        lambda: _field(pre.trav, pre.sources, pre.offsets, config),
    )
    return _finish(planner_state, map_state, goal, pre, field, converged, config)


def _finish(
    planner_state: PlannerState,
    map_state: mapping.MapState,
    goal: GoalPoint,
    pre: _Prepared,
    field: jax.Array,
    converged: jax.Array,
    config: PlannerConfig,
) -> tuple[jax.Array, PlannerState, PlanInfo]:
    """After the main distance solve: fallbacks, waypoint, eq. 8, stop rules, the new state."""
    agent_cell = config.plan_grid.cell(pre.pose.x, pre.pose.z, clip=True)
    main = _Solved(field, converged, pre.goal_free, pre.collision)
    solved = _fallback_field(pre, main, agent_cell, map_state, config)
    here = solved.field[agent_cell]
    way = _waypoint(solved.field, here, agent_cell, pre.pose, pre.gx, pre.gz, config)
    move = action_rule(way.relative_angle, planner_state.prev_action, config)
    stop = _stop_rules(planner_state, pre, goal.valid, solved.goal_free, here, way.descends, config)
    action = jnp.where(stop.status == STATUS_MOVING, move, DONE).astype(jnp.int32)

    finite = pre.finite
    new_state = PlannerState(
        collision=solved.collision,
        prev_pose=jax.tree.map(
            lambda a, b: jnp.where(finite, a, b), pre.pose, planner_state.prev_pose
        ),
        prev_action=action,
        steps=planner_state.steps + 1,
        best_euclid=stop.best_euclid,
        stall=stop.stall,
        field_trav=pre.trav,
        field_goal=jnp.where(finite, jnp.stack([pre.gx, pre.gz]), jnp.nan),
        field=field,  # the main field (not a fallback's): what the next step may reuse
        field_converged=converged,
    )
    nan = jnp.float32(jnp.nan)
    info = PlanInfo(
        status=stop.status,
        waypoint_x=jnp.where(finite, way.x, nan),
        waypoint_z=jnp.where(finite, way.z, nan),
        relative_angle=jnp.where(finite, way.relative_angle, nan),
        geodesic_m=jnp.where(finite, here, nan),
        euclidean_m=jnp.where(finite, stop.euclid, nan),
        collided=pre.collided,
        converged=solved.converged,
        reused=pre.reuse,
    )
    return action, new_state, info


plan_step_jit = jax.jit(plan_step, static_argnames=("config",))
"""``plan_step`` compiled once per config (and shapes): use it in a Python step loop."""


@functools.partial(jax.jit, static_argnames=("config",))
def plan_batch(
    planner_states: PlannerState,
    map_states: mapping.MapState,
    poses: Pose2D,
    goals: GoalPoint,
    config: PlannerConfig,
) -> tuple[jax.Array, PlannerState, PlanInfo]:
    """:func:`plan_step` for B episodes (every leaf with a leading ``[B]`` axis), one jit.

    The main distance solves run as one vmapped solve: one host callback for the batch with the
    numba kernel (``PlannerConfig.eikonal``), or with the JAX sweep interleaved groups of maps
    (``eikonal.GROUP_SIZE``); the rest of
    the step (collisions, traversable, sources) is vmapped, and the per-episode fallback
    replans and the action rule run as a ``lax.map``, so that a fallback's ``lax.cond`` only
    costs the episodes that take it (under ``vmap`` both branches would run). Returns
    ``(actions[B], planner_states, infos)``, equal to a loop of :func:`plan_step`; inside your
    own jit, ``jax.vmap(plan_step)`` gives the same results (at the cost of running every
    fallback).
    """
    pre = jax.vmap(lambda *a: _prepare(*a, config))(planner_states, map_states, poses, goals)
    # Episodes that reuse their field get no sources, and are moved behind the others, so that
    # the solve groups they fill (eikonal.GROUP_SIZE maps each) have nothing to do.
    order = jnp.argsort(pre.reuse, stable=True)
    back = jnp.argsort(order)
    sources = (pre.sources & ~pre.reuse[:, None, None])[order]
    solved, solved_ok = jax.vmap(lambda t, s, o: _field(t, s, o, config))(
        pre.trav[order], sources, pre.offsets[order]
    )
    solved, solved_ok = solved[back], solved_ok[back]
    field = jnp.where(pre.reuse[:, None, None], planner_states.field, solved)
    converged = jnp.where(pre.reuse, planner_states.field_converged, solved_ok)
    return jax.lax.map(
        lambda a: _finish(*a, config),
        (planner_states, map_states, goals, pre, field, converged),
    )
