"""Pure, batched dynamics of the embedded simulator (the gymnax / brax shape).

``reset(arrays, start_pose, config, key)`` and ``step(arrays, state, action, config)`` are pure
JAX functions of a pytree state; a batch is one ``jax.vmap`` over (arrays, state, action), and
``reset_batch`` / ``step_batch`` do that with the faster grouped renderer.

Noise (``config.noise``, :mod:`spnav_jax.sim.noise`; off by default, the clean track): the state
carries its PRNG key (``EnvState.key``, raw ``uint32[2]``). Each step splits it into the next key
and the keys of the actuation and odometry noise; a frame's depth noise uses a key folded from
the state key, so a frozen (done) episode keeps rendering the same frame. Actuation noise moves
the true ``pose``, and the collision test below sees the noisy motion (a turn whose small noisy
translation is blocked still turns); ``pose_est`` is the pose integrated from noisy odometry,
which is what the agent should see; metrics use ``pose``. Without odometry noise ``pose_est``
equals ``pose``. With the noise off, ``pose``, the flags and the frames are bit-identical to the
simulator without noise.

Actions (DESIGN.md): 0 MoveAhead (``step_m``), 1 RotateLeft (theta + ``turn_deg``), 2 RotateRight
(theta - ``turn_deg``), 3 Done. MoveAhead is blocked when a disc of ``agent_radius_m`` at the
half-way point or at the end of the move touches an active box whose vertical extent overlaps
the collision band ``navgrid.COLLISION_Y_*`` (the predicate the navigation grid uses); a blocked
move leaves the pose unchanged and sets ``last_action_success`` False, as AI2-THOR's
``lastActionSuccess`` does. Any other action value is a no-op reported as unsuccessful. After
Done (or ``max_steps`` steps) the episode is ``done`` and further actions change nothing.

Default camera: 256 x 256, 90 degree vertical FOV, 1.5 m high, pitched 30 degrees down, so the
floor from ~0.4 m ahead is in view (a goal on the floor near the agent stays visible); AI2-THOR's
default horizon is 0 and its default image 300 x 300.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from spnav_jax.camera import Camera
from spnav_jax.core.actions import DONE, MOVE_AHEAD, ROTATE_LEFT, ROTATE_RIGHT
from spnav_jax.geometry import Pose2D, wrap_angle
from spnav_jax.sim import navgrid, shapes
from spnav_jax.sim import noise as noise_lib
from spnav_jax.sim.render import Observation, render, render_batch
from spnav_jax.sim.scene import CEILING_M, SceneArrays

__all__ = [
    "MOVE_AHEAD",
    "ROTATE_LEFT",
    "ROTATE_RIGHT",
    "DONE",
    "NUM_ACTIONS",
    "EnvConfig",
    "EnvState",
    "collides",
    "reset",
    "step",
    "reset_batch",
    "step_batch",
]

NUM_ACTIONS = 4


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """Static simulator configuration (hashable; a pytree with no leaves, so it is static under
    jit and passes through vmap unmapped).

    Attributes:
      step_m: MoveAhead distance.
      turn_deg: RotateLeft / RotateRight angle.
      agent_radius_m: collision radius.
      camera: the agent's camera.
      ceiling_m: ceiling height for rendering.
      max_steps: the episode ends (``done``) after this many actions.
      collision_y_min_m, collision_y_max_m: boxes overlapping this height band block the agent.
      noise: depth, actuation and odometry noise (default: none, the clean track).
      render_rgb: False renders depth and instance only (``render(colour=False)``: the same
        values, a black RGB, ~1.5x faster on the ProcTHOR-style houses); for steps whose colour
        nobody reads (the evaluation runner's, unless it records or points again).
    """

    step_m: float = 0.25
    turn_deg: float = 30.0
    agent_radius_m: float = navgrid.DEFAULT_AGENT_RADIUS_M
    camera: Camera = dataclasses.field(default_factory=Camera.default)
    ceiling_m: float = CEILING_M
    max_steps: int = 500
    collision_y_min_m: float = navgrid.COLLISION_Y_MIN_M
    collision_y_max_m: float = navgrid.COLLISION_Y_MAX_M
    noise: noise_lib.NoiseConfig = dataclasses.field(default_factory=noise_lib.NoiseConfig)
    render_rgb: bool = True

    def __post_init__(self) -> None:
        if not (self.step_m > 0 and math.isfinite(self.step_m)):
            raise ValueError(f"step_m must be positive, got {self.step_m}")
        if not (0 < self.turn_deg <= 180):
            raise ValueError(f"turn_deg must lie in (0, 180], got {self.turn_deg}")
        if not self.agent_radius_m >= 0:
            raise ValueError(f"agent_radius_m must be >= 0, got {self.agent_radius_m}")
        if int(self.max_steps) != self.max_steps or self.max_steps < 1:
            raise ValueError(f"max_steps must be a positive integer, got {self.max_steps}")
        if not isinstance(self.camera, Camera):
            raise TypeError(f"camera must be a Camera, got {type(self.camera).__name__}")
        if not self.collision_y_min_m < self.collision_y_max_m:
            raise ValueError(
                f"need collision_y_min_m < collision_y_max_m, got {self.collision_y_min_m}, "
                f"{self.collision_y_max_m}"
            )
        if not isinstance(self.render_rgb, bool):
            raise TypeError(f"render_rgb must be a bool, got {self.render_rgb!r}")
        if not isinstance(self.noise, noise_lib.NoiseConfig):
            raise TypeError(f"noise must be a NoiseConfig, got {type(self.noise).__name__}")


jax.tree_util.register_dataclass(
    EnvConfig, data_fields=[], meta_fields=[f.name for f in dataclasses.fields(EnvConfig)]
)


class EnvState(NamedTuple):
    """Per-episode dynamic state (scalar leaves; ``[B]`` leaves for a batch).

    Attributes:
      pose: the agent pose.
      last_action_success: False after a blocked MoveAhead or an invalid action.
      steps: int32 actions taken.
      done: bool, True after Done or ``max_steps`` actions.
      distance: float32 metres travelled (true pose).
      pose_est: the pose integrated from odometry, what the agent sees (``pose`` when the
        odometry is exact).
      key: ``uint32[2]`` raw PRNG key of the noise (unused on the clean track).
    """

    pose: Pose2D
    last_action_success: jax.Array
    steps: jax.Array
    done: jax.Array
    distance: jax.Array
    pose_est: Pose2D
    key: jax.Array


def collides(arrays: SceneArrays, x: jax.Array, z: jax.Array, config: EnvConfig) -> jax.Array:
    """Bool: a disc of ``agent_radius_m`` at world (x, z) touches a box or shape in the band."""
    lo, hi = arrays.box_min, arrays.box_max
    in_band = (lo[:, 1] < config.collision_y_max_m) & (hi[:, 1] > config.collision_y_min_m)
    dx = jnp.maximum(jnp.maximum(lo[:, 0] - x, x - hi[:, 0]), 0.0)
    dz = jnp.maximum(jnp.maximum(lo[:, 2] - z, z - hi[:, 2]), 0.0)
    r = jnp.float32(config.agent_radius_m)
    boxes = jnp.any(arrays.active & in_band & (dx * dx + dz * dz < r * r))
    band = (config.collision_y_min_m, config.collision_y_max_m)
    return boxes | shapes.shapes_collide(arrays, x, z, r, *band)  # oriented boxes, cylinders


def _reset_state(start_pose: Pose2D, key: jax.Array) -> EnvState:
    pose = Pose2D.create(start_pose.x, start_pose.z, wrap_angle(start_pose.theta))
    return EnvState(
        pose=pose,
        last_action_success=jnp.ones(jnp.shape(pose.x), jnp.bool_),
        steps=jnp.zeros(jnp.shape(pose.x), jnp.int32),
        done=jnp.zeros(jnp.shape(pose.x), jnp.bool_),
        distance=jnp.zeros(jnp.shape(pose.x), jnp.float32),
        pose_est=pose,
        key=key,
    )


def _dynamics(arrays: SceneArrays, state: EnvState, action: jax.Array, config: EnvConfig):
    action = jnp.asarray(action, jnp.int32)
    if config.noise.actuation is not None or config.noise.odometry is not None:
        return _noisy_dynamics(arrays, state, action, config)
    pose = state.pose
    c, s = jnp.cos(pose.theta), jnp.sin(pose.theta)
    step = jnp.float32(config.step_m)
    nx, nz = pose.x + step * c, pose.z + step * s
    mx, mz = pose.x + 0.5 * step * c, pose.z + 0.5 * step * s
    blocked = collides(arrays, mx, mz, config) | collides(arrays, nx, nz, config)
    turn = jnp.float32(math.radians(config.turn_deg))
    is_move = action == MOVE_AHEAD
    moved = is_move & ~blocked
    dtheta = jnp.where(action == ROTATE_LEFT, turn, jnp.where(action == ROTATE_RIGHT, -turn, 0.0))
    new_pose = Pose2D(
        jnp.where(moved, nx, pose.x),
        jnp.where(moved, nz, pose.z),
        wrap_angle(pose.theta + dtheta),
    )
    valid = (action >= 0) & (action < NUM_ACTIONS)
    success = valid & ~(is_move & blocked)
    steps = state.steps + 1
    done = (action == DONE) | (steps >= config.max_steps)
    new = EnvState(
        pose=new_pose,
        last_action_success=success,
        steps=steps,
        done=done,
        distance=state.distance + jnp.where(moved, step, 0.0),
        pose_est=new_pose,
        key=jax.random.split(state.key)[0],
    )
    # A finished episode is frozen.
    return jax.tree_util.tree_map(lambda old, nw: jnp.where(state.done, old, nw), state, new)


def _noisy_dynamics(arrays: SceneArrays, state: EnvState, action: jax.Array, config: EnvConfig):
    """:func:`_dynamics` with actuation and / or odometry noise (``config.noise``)."""
    nz = config.noise
    next_key, k_act, k_odo = jax.random.split(state.key, 3)
    turn = math.radians(config.turn_deg)
    if nz.actuation is None:
        motion = noise_lib.nominal_motion(action, config.step_m, turn)
    else:
        motion = noise_lib.actuation_motion(k_act, action, config.step_m, turn, nz.actuation)
    pose = state.pose
    c, s = jnp.cos(pose.theta), jnp.sin(pose.theta)
    dx = c * motion.forward - s * motion.left
    dz = s * motion.forward + c * motion.left
    translates = (motion.forward != 0) | (motion.left != 0)
    blocked = translates & (
        collides(arrays, pose.x + 0.5 * dx, pose.z + 0.5 * dz, config)
        | collides(arrays, pose.x + dx, pose.z + dz, config)
    )
    is_move = action == MOVE_AHEAD
    shifted = translates & ~blocked
    # A blocked MoveAhead leaves the pose as it was; a turn still turns.
    rotates = ~(is_move & blocked)
    true = noise_lib.Motion(
        jnp.where(shifted, motion.forward, 0.0),
        jnp.where(shifted, motion.left, 0.0),
        jnp.where(rotates, motion.dtheta, 0.0),
    )
    new_pose = Pose2D(
        jnp.where(shifted, pose.x + dx, pose.x),
        jnp.where(shifted, pose.z + dz, pose.z),
        wrap_angle(pose.theta + true.dtheta),
    )
    if nz.odometry is None:
        pose_est = new_pose
    else:
        measured = noise_lib.odometry_delta(k_odo, true, nz.odometry)
        pose_est = noise_lib.integrate(state.pose_est, measured)
    valid = (action >= 0) & (action < NUM_ACTIONS)
    steps = state.steps + 1
    new = EnvState(
        pose=new_pose,
        last_action_success=valid & ~(is_move & blocked),
        steps=steps,
        done=(action == DONE) | (steps >= config.max_steps),
        distance=state.distance + jnp.where(shifted, jnp.hypot(true.forward, true.left), 0.0),
        pose_est=pose_est,
        key=next_key,
    )
    return jax.tree_util.tree_map(lambda old, nw: jnp.where(state.done, old, nw), state, new)


def _observe(arrays: SceneArrays, state: EnvState, config: EnvConfig) -> Observation:
    obs = render(arrays, state.pose, config.camera, config.ceiling_m, colour=config.render_rgb)
    return _noisy_depth(obs, state.key, config)


def _noisy_depth(obs: Observation, key: jax.Array, config: EnvConfig) -> Observation:
    """``obs`` with depth noise (one frame and key ``[2]``, or ``[B]`` frames and ``[B, 2]``)."""
    cfg = config.noise.depth
    if cfg is None:
        return obs

    def one(k, d):
        return noise_lib.depth_noise(noise_lib.frame_key(k), d, cfg)

    depth = one(key, obs.depth) if key.ndim == 1 else jax.vmap(one)(key, obs.depth)
    return obs._replace(depth=depth)


def _key(key, shape: tuple[int, ...]) -> jax.Array:
    """Raw ``uint32[*shape, 2]`` keys; None: key 0 (lane ``i`` of a batch: ``fold_in(0, i)``)."""
    if key is None:
        base = jax.random.PRNGKey(0)
        if not shape:
            return base
        return jax.vmap(lambda i: jax.random.fold_in(base, i))(jnp.arange(shape[0]))
    key = noise_lib.as_raw_key(key)
    if key.shape[:-1] != shape:
        want = "one key" if not shape else f"{shape[0]} keys"
        raise ValueError(f"expected {want}, got keys of shape {key.shape}")
    return key


@jax.jit
def reset(
    arrays: SceneArrays, start_pose: Pose2D, config: EnvConfig, key: jax.Array | None = None
) -> tuple[EnvState, Observation]:
    """Start an episode at ``start_pose`` (scalar leaves) and render the first frame.

    ``key``: the episode's noise key (``jax.random.key`` or raw ``uint32[2]``; default key 0).
    """
    state = _reset_state(start_pose, _key(key, ()))
    return state, _observe(arrays, state, config)


@jax.jit
def step(
    arrays: SceneArrays, state: EnvState, action: jax.Array, config: EnvConfig
) -> tuple[EnvState, Observation]:
    """Apply one action (int32 scalar) and render the new frame."""
    state = _dynamics(arrays, state, action, config)
    return state, _observe(arrays, state, config)


@jax.jit
def reset_batch(
    arrays: SceneArrays, start_poses: Pose2D, config: EnvConfig, keys: jax.Array | None = None
) -> tuple[EnvState, Observation]:
    """``reset`` for ``[B]`` poses; arrays shared ``[N, ...]`` or per episode ``[B, N, ...]``.

    ``keys``: ``[B]`` episode keys (typed, or raw ``[B, 2]``); default: lane ``i`` gets
    ``fold_in(PRNGKey(0), i)``. Lane ``i`` equals ``reset(..., key=keys[i])``.
    """
    b = jnp.shape(start_poses.x)[0]
    state = jax.vmap(_reset_state)(start_poses, _key(keys, (b,)))
    obs = render_batch(
        arrays, state.pose, config.camera, config.ceiling_m, colour=config.render_rgb
    )
    return state, _noisy_depth(obs, state.key, config)


@jax.jit
def step_batch(
    arrays: SceneArrays, state: EnvState, action: jax.Array, config: EnvConfig
) -> tuple[EnvState, Observation]:
    """``step`` for ``[B]`` states and actions, rendering with :func:`render_batch`.

    Equal to ``jax.vmap(step, in_axes=(0 or None, 0, 0, None))``, but faster on CPU.
    """
    shared = arrays.box_min.ndim == 2
    dyn = jax.vmap(_dynamics, in_axes=(None if shared else 0, 0, 0, None))
    state = dyn(arrays, state, action, config)
    obs = render_batch(
        arrays, state.pose, config.camera, config.ceiling_m, colour=config.render_rgb
    )
    return state, _noisy_depth(obs, state.key, config)
