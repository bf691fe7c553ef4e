"""The built-in navigators: how an agent reaches the goal point it was given.

Each is a :class:`spnav_jax.core.protocols.Navigator`: a frozen dataclass (its configuration;
hashable, so the runner jit-specialises on it) with pure ``init(goal, key) -> state`` and
``step(state, obs) -> (action, state, info)`` for one episode. The runner batches them with
``jax.vmap``, or with ``step_batch`` where a navigator has a faster batched form. Goal and pose
are in one frame (the runner's map frame), so only differences of positions matter.

- :class:`MapToAction` (SpNav's): the fused map, a fast-marching distance field to the goal, the
  eq. 8 action rule, replanning every step (:func:`spnav_jax.planner.plan_step`; batched by
  :func:`spnav_jax.planner.plan_batch`, whose grouped eikonal solves beat a vmap).
- :class:`DirectAndAvoid`: turn towards the goal point, go straight; after a blocked MoveAhead
  turn away (``avoid_turns`` rotations, to the goal's side at the first block and the same side
  after) and go ``avoid_moves`` steps straight before heading for the goal again; Done within
  ``stop_radius_m``, or within ``stop_blocked_m`` when blocked. No map.
- :class:`RandomWalk`: uniform over MoveAhead / RotateLeft / RotateRight, Done with probability
  ``done_p`` per step (so it walks about ``1 / done_p`` steps); ignores the goal.

Map-to-Action and Direct-and-Avoid call Done at once when the goal is not valid (no pointed
pixel, no depth there): the episode fails, which is how reasoner and pointer mistakes count.
Random ignores the goal, a missing one included.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from spnav_jax import mapping
from spnav_jax import planner as planner_lib
from spnav_jax.core.actions import DONE, MOVE_AHEAD, ROTATE_LEFT, ROTATE_RIGHT
from spnav_jax.core.protocols import NavGoal, NavObs

__all__ = [
    "MapToAction",
    "MapToActionState",
    "DirectAndAvoid",
    "DirectAndAvoidState",
    "RandomWalk",
    "RandomWalkState",
    "bind_map",
]


def bind_map(navigator, map_config: mapping.MapConfig, camera=None):
    """The navigator configured for the runner's map (navigators without a map: unchanged) and,
    when given and the navigator has ``bind_camera``, for the agent's camera."""
    bind = getattr(navigator, "bind_map", None)
    navigator = navigator if bind is None else bind(map_config)
    bind_cam = getattr(navigator, "bind_camera", None)
    return navigator if camera is None or bind_cam is None else bind_cam(camera)


# -- Map-to-Action ------------------------------------------------------------------------------
class MapToActionState(NamedTuple):
    """Map-to-Action's state for one episode.

    Attributes:
      plan: the planner's state (collision layer, previous field, stall counters).
      goal: the goal point.
      info: the last step's :class:`~spnav_jax.planner.PlanInfo` (for logging the waypoint).
      belief: ``[3]`` float32 when re-pointing (``repoint_every > 0``), None otherwise:
        ``repoint_fusion="mean"``: the sum of the confidences and the confidence-weighted sums
        of x and z of the goal estimates so far; ``"max"``: the best confidence so far and its
        estimate's x and z.
      refines: int32 pointings on arrival left (``refine_radius_m`` set), None otherwise.
      point_due: bool, the navigator asks the runner to point at the frame its last action
        rendered (``refine_radius_m`` set: it has just come within that radius of its goal
        point), None without ``refine_radius_m``.
    """

    plan: planner_lib.PlannerState
    goal: NavGoal
    info: planner_lib.PlanInfo
    belief: jax.Array | None = None
    refines: jax.Array | None = None
    point_due: jax.Array | None = None


@dataclasses.dataclass(frozen=True)
class MapToAction:
    """SpNav's navigator over the fused map.

    Attributes:
      planner: the planner configuration; None until :meth:`bind_map` gives it the runner's
        map (the planner's defaults on that map).
      repoint_every: 0 points once, on the first frame (the paper's). k > 0: the runner points
        again every k steps and :meth:`observe_goal` fuses the valid estimates into one goal
        belief (issue 15's "pointing again").
      repoint_fusion: how: ``"mean"``, the confidence-weighted mean of the valid estimates;
        ``"max"``, the most confident valid estimate so far (ties keep the earlier one), which
        does not average two different objects into a point between them.
      refine_radius_m: None points once (or every ``repoint_every`` steps). A distance: the
        first time the agent comes within it of its goal point (Euclidean, before the step's
        action), it asks the runner to point at the frame that action renders
        (``MapToActionState.point_due``), and a valid new estimate replaces the goal: seen from
        nearer, an object or an area shows more of itself than on the first frame. Must exceed
        the planner's stop radius, or the agent would stop first. Not with ``repoint_every``.
      refine_gate_m: a new estimate farther than this from the current goal point is ignored
        (another object seen on arrival); None accepts any valid one.
      refine_times: how many pointings on arrival: while some are left, every step that
        starts within the radius of the (possibly new) goal point asks again, whether the
        last estimate was kept or not.
    """

    planner: planner_lib.PlannerConfig | None = None
    name: str = "map-to-action"
    repoint_every: int = 0
    repoint_fusion: str = "mean"
    refine_radius_m: float | None = None
    refine_gate_m: float | None = None
    refine_times: int = 1

    def __post_init__(self) -> None:
        v = self.repoint_every
        if isinstance(v, bool) or int(v) != v or v < 0:
            raise ValueError(f"repoint_every must be a non-negative integer, got {v!r}")
        if self.repoint_fusion not in ("mean", "max"):
            raise ValueError(f"repoint_fusion must be 'mean' or 'max', got {self.repoint_fusion!r}")
        for name in ("refine_radius_m", "refine_gate_m"):
            x = getattr(self, name)
            if x is not None and (isinstance(x, bool) or not math.isfinite(x) or x <= 0):
                raise ValueError(f"{name} must be a positive finite number or None, got {x!r}")
        t = self.refine_times
        if isinstance(t, bool) or int(t) != t or t < 1:
            raise ValueError(f"refine_times must be a positive integer, got {t!r}")
        if self.refine_radius_m is not None and v:
            raise ValueError(
                "refine_radius_m (point on arrival) and repoint_every (point every k steps) "
                "are two ways of pointing again: choose one"
            )
        if self.refine_radius_m is not None and self.planner is not None:
            self._check_refine_radius(self.planner)

    def _check_refine_radius(self, planner: planner_lib.PlannerConfig) -> None:
        stop = max(planner.stop_radius_m, planner.snapped_stop_radius_m)
        if self.refine_radius_m <= stop:
            raise ValueError(
                f"refine_radius_m={self.refine_radius_m!r} must exceed the planner's stop radius "
                f"({stop} m), or the agent stops before it points again"
            )

    @property
    def asks_points(self) -> bool:
        """Whether the runner must watch ``point_due`` (pointing on arrival)."""
        return self.refine_radius_m is not None

    def bind_map(self, map_config: mapping.MapConfig) -> MapToAction:
        """This navigator on ``map_config`` (ValueError if its planner names another map)."""
        if self.planner is None:
            return dataclasses.replace(self, planner=planner_lib.PlannerConfig(map=map_config))
        if self.planner.map != map_config:
            raise ValueError(f"the planner's map {self.planner.map} != the run's map {map_config}")
        return self

    def _config(self) -> planner_lib.PlannerConfig:
        if self.planner is None:
            raise ValueError("MapToAction has no planner configuration: call bind_map first")
        return self.planner

    def init(self, goal: NavGoal, key: jax.Array) -> MapToActionState:
        del key  # deterministic
        zf, zi, zb = jnp.float32(0.0), jnp.int32(0), jnp.bool_(False)
        info = planner_lib.PlanInfo(zi, goal.x, goal.z, zf, zf, zf, zb, zb, zb)
        belief = jnp.zeros((3,), jnp.float32) if self.repoint_every else None
        refines = point_due = None
        if self.asks_points:
            refines, point_due = jnp.int32(self.refine_times), zb
        plan = planner_lib.init_planner(self._config())
        return MapToActionState(plan, goal, info, belief, refines, point_due)

    def observe_goal(
        self,
        state: MapToActionState,
        goal: NavGoal,
        confidence: jax.Array,
        reference_confidence: jax.Array,
        obs: NavObs,
    ) -> MapToActionState:
        """Fuse a new goal estimate (the runner's re-pointing hook): the goal becomes the
        confidence-weighted mean (``repoint_fusion="mean"``) or the most confident
        (``"max"``) of the valid estimates so far, the first frame's included; with none valid
        yet it stays as it was. With ``refine_radius_m`` (pointing on arrival): a valid
        estimate within ``refine_gate_m`` replaces the goal point (:meth:`_refine`)."""
        del reference_confidence, obs
        if self.asks_points:
            return self._refine(state, goal)
        if state.belief is None:
            raise ValueError("observe_goal needs MapToAction(repoint_every > 0)")
        w = jnp.where(goal.valid, jnp.asarray(confidence, jnp.float32), 0.0)
        if self.repoint_fusion == "max":
            better = w > state.belief[0]
            belief = jnp.where(better, jnp.stack([w, goal.x, goal.z]), state.belief)
            has = belief[0] > 0
            fused = NavGoal(
                jnp.where(has, belief[1], state.goal.x),
                jnp.where(has, belief[2], state.goal.z),
                state.goal.valid | has,
                jnp.where(has & ~state.goal.valid, goal.status, state.goal.status),
            )
            return state._replace(goal=fused, belief=belief)
        belief = state.belief + w * jnp.stack([jnp.float32(1.0), goal.x, goal.z])
        has = belief[0] > 0
        safe = jnp.where(has, belief[0], 1.0)
        fused = NavGoal(
            jnp.where(has, belief[1] / safe, state.goal.x),
            jnp.where(has, belief[2] / safe, state.goal.z),
            state.goal.valid | has,
            jnp.where(has & ~state.goal.valid, goal.status, state.goal.status),
        )
        return state._replace(goal=fused, belief=belief)

    def _refine(self, state: MapToActionState, goal: NavGoal) -> MapToActionState:
        """Pointing on arrival: a valid estimate within the gate replaces the goal point (and
        restarts the no-progress rule, which measured progress to the old point)."""
        near = jnp.bool_(True)
        if self.refine_gate_m is not None:
            gap = jnp.hypot(goal.x - state.goal.x, goal.z - state.goal.z)
            near = gap <= jnp.float32(self.refine_gate_m)
        take = goal.valid & state.goal.valid & near
        new_goal = NavGoal(
            jnp.where(take, goal.x, state.goal.x),
            jnp.where(take, goal.z, state.goal.z),
            state.goal.valid,
            state.goal.status,
        )
        plan = state.plan._replace(
            best_euclid=jnp.where(take, jnp.float32(jnp.inf), state.plan.best_euclid),
            stall=jnp.where(take, jnp.int32(0), state.plan.stall),
        )
        return state._replace(
            plan=plan,
            goal=new_goal,
            refines=jnp.maximum(state.refines - 1, 0).astype(jnp.int32),
            point_due=jnp.bool_(False),
        )

    def step(
        self, state: MapToActionState, obs: NavObs
    ) -> tuple[jax.Array, MapToActionState, planner_lib.PlanInfo]:
        action, plan, info = planner_lib.plan_step(
            state.plan, obs.maps, obs.pose, planner_lib.GoalPoint(*state.goal), self._config()
        )
        return self._out(action, plan, info, state)

    def step_batch(
        self, states: MapToActionState, obs: NavObs
    ) -> tuple[jax.Array, MapToActionState, planner_lib.PlanInfo]:
        """:meth:`step` for a batch (leading axis on every leaf): :func:`planner.plan_batch`."""
        action, plan, info = planner_lib.plan_batch(
            states.plan, obs.maps, obs.pose, planner_lib.GoalPoint(*states.goal), self._config()
        )
        return self._out(action, plan, info, states)

    def _out(self, action, plan, info, state: MapToActionState):
        action = jnp.where(state.goal.valid, action, DONE).astype(jnp.int32)
        point_due = state.point_due
        if self.asks_points:
            point_due = (
                (state.refines > 0)
                & state.goal.valid
                & (info.euclidean_m < jnp.float32(self.refine_radius_m))
                & (action != DONE)
            )
        new = MapToActionState(plan, state.goal, info, state.belief, state.refines, point_due)
        return action, new, info


# -- Direct-and-Avoid ---------------------------------------------------------------------------
class DirectAndAvoidState(NamedTuple):
    """Direct-and-Avoid's state for one episode.

    Attributes:
      goal: the goal point.
      avoid: int32 steps left of the escape manoeuvre (0 = heading for the goal).
      turn: int32 the escape's rotation action (-1 until the first blocked move).
    """

    goal: NavGoal
    avoid: jax.Array
    turn: jax.Array


@dataclasses.dataclass(frozen=True)
class DirectAndAvoid:
    """Head straight for the goal point; escape sideways after a blocked move.

    Attributes:
      stop_radius_m: Done radius around the goal point.
      stop_blocked_m: also Done when a move is blocked this close to the goal point (a goal on
        or in furniture or a wall cannot be reached closer).
      turn_tolerance_deg: the eq. 8 tolerance.
      avoid_turns, avoid_moves: the escape manoeuvre after a blocked move.
    """

    stop_radius_m: float = 0.6
    stop_blocked_m: float = 0.9
    turn_tolerance_deg: float = 15.0
    avoid_turns: int = 3
    avoid_moves: int = 2
    name: str = "direct-and-avoid"

    def init(self, goal: NavGoal, key: jax.Array) -> DirectAndAvoidState:
        del key
        return DirectAndAvoidState(goal, jnp.int32(0), jnp.int32(-1))

    def step(
        self, state: DirectAndAvoidState, obs: NavObs
    ) -> tuple[jax.Array, DirectAndAvoidState, None]:
        pose, blocked, goal = obs.pose, obs.blocked, state.goal
        goal_xz = jnp.stack([goal.x, goal.z])
        head, rel = planner_lib.heading_action(pose, goal_xz, math.radians(self.turn_tolerance_deg))
        dist = jnp.hypot(goal.x - pose.x, goal.z - pose.z)
        escape_len = self.avoid_turns + self.avoid_moves
        # A blocked move (re)starts the escape. The first one picks the goal's side of the
        # heading; later ones keep that side, so the agent works round an obstacle instead of
        # oscillating.
        side = jnp.where(rel >= 0, ROTATE_LEFT, ROTATE_RIGHT)
        turn = jnp.where(blocked & (state.turn < 0), side, state.turn)
        avoid = jnp.where(blocked, escape_len, state.avoid)
        escape_act = jnp.where(avoid > self.avoid_moves, jnp.maximum(turn, ROTATE_LEFT), MOVE_AHEAD)
        act = jnp.where(avoid > 0, escape_act, head)
        stop = (dist < self.stop_radius_m) | (blocked & (dist < self.stop_blocked_m)) | ~goal.valid
        act = jnp.where(stop, DONE, act).astype(jnp.int32)
        new = DirectAndAvoidState(
            goal, jnp.maximum(avoid - 1, 0).astype(jnp.int32), turn.astype(jnp.int32)
        )
        return act, new, None


# -- Random -------------------------------------------------------------------------------------
class RandomWalkState(NamedTuple):
    """The Random navigator's state: its PRNG key."""

    key: jax.Array


@dataclasses.dataclass(frozen=True)
class RandomWalk:
    """Uniform random motions; Done with probability ``done_p`` per step.

    Attributes:
      done_p: per-step Done probability, in (0, 1].
    """

    done_p: float = 0.03
    name: str = "random"

    def __post_init__(self) -> None:
        if not 0.0 < self.done_p <= 1.0:
            raise ValueError(f"done_p must lie in (0, 1], got {self.done_p}")

    def init(self, goal: NavGoal, key: jax.Array) -> RandomWalkState:
        del goal  # Random ignores the goal, even a missing one
        return RandomWalkState(key)

    def step(self, state: RandomWalkState, obs: NavObs) -> tuple[jax.Array, RandomWalkState, None]:
        del obs
        key, k_motion, k_done = jax.random.split(state.key, 3)
        motion = jax.random.randint(k_motion, (), 0, 3, dtype=jnp.int32)
        done = jax.random.uniform(k_done) < self.done_p
        return jnp.where(done, DONE, motion).astype(jnp.int32), state._replace(key=key), None
