"""The batched evaluation runner: lanes of episodes in lockstep, one jitted call per step.

A run keeps ``RunConfig.batch_size`` *lanes* in flight, split into ``RunConfig.lane_groups()``
groups, each stepped by its own thread of a :class:`~spnav_jax.core.executor.HostExecutor` (XLA
releases the GIL while a step runs, so on a CPU the groups run on separate cores). Per lane
group the loop has four stages:

1. **Start** an episode in a free lane (:func:`_start_episode`, host + one small jit): reset
   the simulator at the start pose and fuse the first frame into a fresh map; on the host the
   reasoner turns the instruction into a GoalDescription (or, for "w/o reasoning", the raw
   instruction is passed on) and the pointer marks the goal pixel in the first RGB frame
   (:func:`spnav_jax.eval.pointers.call_pointer` hands ground-truth pointers a
   :class:`~spnav_jax.eval.pointers.PointerContext`); the pixel is lifted into a goal point
   (``planner.goal_from_pixel``) and the navigator's state is initialised.
2. **Step** every lane at once (:func:`_step`, one jit): the navigator's action from the
   agent's observation (:class:`~spnav_jax.core.protocols.NavObs`: its pose estimate, the depth
   frame, whether the last move was blocked, its fused map), ``sim.env.step_batch`` (dynamics +
   rendering), and the fusion of the new frames.
3. **Record** on the host: each running lane's action and true position (metrics always use the
   true pose), and the rerun log.
4. **Finish** an episode when its lane is done (Done, or ``max_steps`` actions: an episode cut
   off there has not called Done, a failure): its metrics. With ``RunConfig.continuous`` the
   lane then takes the next episode at once (continuous batching); otherwise a group takes
   ``b`` episodes, runs them to the end and only then takes the next ``b``. When no episode is
   left to start and few enough lanes still run, they are re-packed into the next smaller
   batch (``_buckets``; each size compiles once), so finished lanes stop costing rendering and
   planning.

The reasoner, pointer, logger and scene cache are called under one lock, one at a time.

Maps are per episode and centred on the house: the fixed ``MapConfig`` (``map_size`` cells of
``map_resolution``, origin at -extent/2) sees each episode's world shifted by the centre of its
scene bounds, so houses up to ``map_size * map_resolution`` metres fit without any per-scene
static configuration (a larger house raises ValueError). Navigators see the goal and their pose
in that map frame.

Tracks: ``RunConfig.track`` "clean" (exact depth, actuation, pose) or "noisy" (the simulator's
seeded depth, actuation and odometry noise, :mod:`spnav_jax.sim.noise`): the agent then maps,
lifts its goal and plans with its odometry estimate, while the metrics use the true pose.

Determinism: an episode's randomness (Random's key, the noise) is derived from
``fold_in(key(seed), episode index in the list)``, and a lane's computation does not depend on
the other lanes, so results do not depend on the batch size, the number of threads, the order in
which lanes pick episodes, or how episodes are sharded (Ray).
"""

from __future__ import annotations

import collections
import dataclasses
import functools
import logging
import math
import threading
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from spnav_jax import mapping
from spnav_jax import planner as planner_lib
from spnav_jax.camera import Camera
from spnav_jax.core.actions import DONE
from spnav_jax.core.executor import HostExecutor, available_cores
from spnav_jax.core.goals import GoalDescription, PointResult
from spnav_jax.core.protocols import NavGoal, NavObs, Pointer, Reasoner
from spnav_jax.data.episodes import Episode
from spnav_jax.eval import mapquality
from spnav_jax.eval.agents import AgentSpec
from spnav_jax.eval.metrics import SUCCESS_MODES, EpisodeMetrics, episode_metrics_for
from spnav_jax.eval.navigators import bind_map
from spnav_jax.eval.pointers import PointerContext, call_pointer
from spnav_jax.geometry import Pose2D
from spnav_jax.sim import env as env_lib
from spnav_jax.sim import navgrid as navgrid_lib
from spnav_jax.sim import noise as noise_lib
from spnav_jax.sim.scene import Scene, SceneArrays, generate_scene

__all__ = ["RunConfig", "EpisodeResult", "run_episodes", "map_config", "task_of"]

log = logging.getLogger(__name__)

TRACKS: tuple[str, ...] = ("clean", "noisy")


@dataclasses.dataclass(frozen=True)
class RunConfig:
    """Static configuration of an evaluation run (hashable).

    Attributes:
      batch_size: lanes (episodes in flight) stepped in lockstep.
      max_steps: the step cap (actions, Done included).
      map_size, map_resolution: the per-episode map (cells, metres per cell).
      camera: the agent's camera (the dataset's: 256 x 256, 90 degree FOV, 1.5 m, 30 degree pitch).
      seed: the run's randomness (Random's keys, the noisy track's noise), per episode.
      track: "clean" or "noisy" (see the module docstring).
      fusion: the map fusion, "log_odds" (the paper's) or "max" (SemExp-style, a baseline).
      occupied_threshold: the map's obstacle log-odds threshold (``MapConfig``): a cell with
        k obstacle hits and j floor sightings is an obstacle when 0.85 k - 0.4 j > t. 0.9 (two
        hits) was chosen on val on both tracks (``spnav_jax.eval.tune``, docs/tuning.md): one
        hit (``MapConfig``'s own default, 0) lets the noisy track's flying pixels wall a goal
        off, and the planner then calls it unreachable.
      map_quality: score each episode's final obstacle map against the scene's ground-truth
        occupancy (:mod:`spnav_jax.eval.mapquality`: IoU over the explored cells), into
        ``EpisodeResult.map_iou``.
      success: "euclidean" (the paper's: Done within 1.0 m of the goal point) or "geodesic"
        (habitat-lab's: by the distance on the scene's navigation grid).
      continuous: a finished lane takes the next episode at once (else whole batches).
      compact: at the end of the run, re-pack the running lanes into the next smaller batch
        (sizes ``b, 3b/4, b/2, 3b/8, b/4, ...`` rounded up, down to ``min_bucket``).
      min_bucket: the smallest compacted batch.
      threads: lane groups the ``batch_size`` lanes are split into, each stepped in lockstep by
        its own thread. None: one per available core, as long as each group keeps at least
        ``min_bucket`` lanes. Results do not depend on it.
    """

    batch_size: int = 32
    max_steps: int = 150
    map_size: int = 256
    map_resolution: float = 0.05
    camera: Camera = dataclasses.field(default_factory=Camera.default)
    seed: int = 0
    track: str = "clean"
    fusion: str = "log_odds"
    occupied_threshold: float = 0.9
    map_quality: bool = False
    success: str = "euclidean"
    continuous: bool = True
    compact: bool = True
    min_bucket: int = 4
    threads: int | None = None

    def __post_init__(self) -> None:
        for name in ("batch_size", "max_steps", "min_bucket"):
            v = getattr(self, name)
            if isinstance(v, bool) or int(v) != v or v < 1:
                raise ValueError(f"{name} must be a positive integer, got {v!r}")
        if self.threads is not None and (int(self.threads) != self.threads or self.threads < 1):
            raise ValueError(f"threads must be None or a positive integer, got {self.threads}")
        if self.track not in TRACKS:
            raise ValueError(f"track must be one of {TRACKS}, got {self.track!r}")
        if self.fusion not in mapping.FUSIONS:
            raise ValueError(f"fusion must be one of {mapping.FUSIONS}, got {self.fusion!r}")
        if self.success not in SUCCESS_MODES:
            raise ValueError(f"success must be one of {SUCCESS_MODES}, got {self.success!r}")

    def lane_groups(self) -> int:
        """How many threads (lane groups) share the lanes (see ``threads``)."""
        if self.threads is not None:
            return max(1, min(int(self.threads), self.batch_size))
        return max(1, min(available_cores(), self.batch_size // max(1, self.min_bucket)))

    def env_config(self) -> env_lib.EnvConfig:
        return env_lib.EnvConfig(
            camera=self.camera,
            max_steps=self.max_steps,
            noise=noise_lib.NoiseConfig.from_track(self.track),
        )


def map_config(config: RunConfig) -> mapping.MapConfig:
    """The map every episode uses (centred on 0: episodes are shifted by their house centre)."""
    return mapping.MapConfig(
        size=config.map_size,
        resolution=config.map_resolution,
        fusion=config.fusion,
        occupied_threshold=config.occupied_threshold,
    )


def task_of(kind: str) -> str:
    """The paper's task name of an episode kind: "SpON" (object) or "SpAN" (area)."""
    return "SpON" if kind == "object" else "SpAN"


@dataclasses.dataclass(frozen=True)
class EpisodeResult:
    """One evaluated episode.

    Attributes:
      metrics: NE / PL / SPL / SR (and the extra metrics) of the episode.
      goal: what the reasoner extracted (or the raw-instruction goal).
      point: the pointer's answer on the first frame.
      goal_xz: the world goal point the agent navigated to (None when there was none).
      positions: ``[T + 1, 2]`` true world (x, z), the start first.
      actions: the actions taken.
      repoints: navigators that point again (``repoint_every > 0``): every pointing
        (:class:`RepointRecord`), the first frame's included; empty otherwise.
      found_step: a searching navigator's hand-over step (None: never, or no such navigator).
      map_iou: IoU of the final obstacle map against the ground-truth occupancy over the
        explored cells (None unless ``RunConfig.map_quality``).
    """

    metrics: EpisodeMetrics
    goal: GoalDescription
    point: PointResult
    goal_xz: tuple[float, float] | None
    positions: np.ndarray
    actions: tuple[int, ...]
    repoints: tuple = ()
    found_step: int | None = None
    map_iou: float | None = None

    def to_dict(self) -> dict:
        return {
            "metrics": self.metrics.to_dict(),
            "goal": self.goal.to_dict(),
            "point_status": self.point.status,
            "point_uv": self.point.points_uv[:1].tolist(),
            "goal_uv": None if self.point.goal_uv is None else self.point.goal_uv.tolist(),
            "goal_xz": None if self.goal_xz is None else list(self.goal_xz),
            "positions": self.positions.tolist(),
            "actions": list(self.actions),
            "map_iou": self.map_iou,
        } | (
            {
                "repoints": [r._asdict() for r in self.repoints],
                "found_step": self.found_step,
            }
            if self.repoints
            else {}
        )


# -- device state -------------------------------------------------------------------------------
class Lanes(NamedTuple):
    """Everything that changes per lane (every leaf has a leading ``[B]`` lane axis).

    Attributes:
      arrays: the lane's scene (static boxes, stacked per lane).
      offset: ``[B, 2]`` world (x, z) of the map frame's origin (the scene's centre).
      env: the simulator state (true pose, and the agent's odometry estimate).
      maps: the fused maps (map frame).
      nav: the navigator's state (any pytree).
      goal: the goal point in the map frame.
      depth: ``[B, H, W]`` the latest depth frame the agent saw (noisy on the noisy track).
      called_done: ``[B]`` bool, whether the lane's episode called Done.
    """

    arrays: SceneArrays
    offset: jax.Array
    env: env_lib.EnvState
    maps: mapping.MapState
    nav: Any
    goal: NavGoal
    depth: jax.Array
    called_done: jax.Array


class _Static(NamedTuple):
    """The hashable configuration a lane group's jitted stages specialise on.

    Equality and hash use the navigator, not the whole agent: the agent's name and whether it
    reasons do not change any compiled stage, so agents that share a navigator (SpNav, its
    upper bounds, "w/o reasoning") share the compiled steps.
    """

    spec: AgentSpec
    mcfg: mapping.MapConfig
    ecfg: env_lib.EnvConfig
    step_rgb: bool = True  # whether a step renders colour (a recording or re-pointing reads it)

    def _key(self) -> tuple:
        return (self.spec.navigator, self.mcfg, self.ecfg, self.step_rgb)

    def __hash__(self) -> int:
        return hash(self._key())

    def __eq__(self, other: object) -> bool:
        return isinstance(other, _Static) and self._key() == other._key()

    def __ne__(self, other: object) -> bool:
        return not self == other


def _map_pose(pose: Pose2D, offset: jax.Array) -> Pose2D:
    return Pose2D(pose.x - offset[..., 0], pose.z - offset[..., 1], pose.theta)


def _agent_pose(state: env_lib.EnvState) -> Pose2D:
    """What the agent believes its pose is (the odometry estimate; the true pose when exact)."""
    return state.pose_est


@functools.partial(jax.jit, static_argnames=("static",))
def _reset_one(
    arrays: SceneArrays, start: Pose2D, offset: jax.Array, key: jax.Array, static: _Static
) -> tuple[env_lib.EnvState, mapping.MapState, Any]:
    """Stage 1 (device): a one-lane reset, the first frame fused into a fresh map."""
    env_state, obs = env_lib.reset_batch(arrays, start, static.ecfg, key)
    maps = jax.vmap(lambda _: mapping.init(static.mcfg))(jnp.arange(1))
    pose = _map_pose(_agent_pose(env_state), offset)
    maps = mapping.fuse_batch(maps, obs.depth, pose, static.ecfg.camera, static.mcfg)
    return env_state, maps, obs


@functools.partial(jax.jit, static_argnames=("static",))
def _lift_goal_one(
    uv: jax.Array,
    ok: jax.Array,
    depth: jax.Array,
    env_state: env_lib.EnvState,
    offset: jax.Array,
    key: jax.Array,
    static: _Static,
) -> tuple[jax.Array, NavGoal, Any]:
    """Stage 1 (device): the pointed pixel -> a goal point (world and map frame) -> nav state."""
    cam, mcfg = static.ecfg.camera, static.mcfg
    pose = _agent_pose(env_state)

    def lift(a, d, p):
        return planner_lib.goal_from_pixel(a[0], a[1], d, cam, p, mcfg)

    g = jax.vmap(lift)(uv, depth, pose)
    valid = ok & g.valid
    goal = NavGoal(g.x - offset[:, 0], g.z - offset[:, 1], valid, g.status)
    nav = jax.vmap(static.spec.navigator.init)(goal, key)
    return jnp.stack([g.x, g.z], -1), goal, nav


@functools.partial(jax.jit, static_argnames=("static",), donate_argnums=(0,))
def _step(lanes: Lanes, static: _Static) -> tuple[Lanes, jax.Array, Any, Any]:
    """Stage 2: one lockstep step of every lane: act, simulate + render, fuse.

    The frame's colour is rendered only when something reads it (``static.step_rgb``): depth
    and instance are the same either way."""
    spec, mcfg = static.spec, static.mcfg
    ecfg = dataclasses.replace(static.ecfg, render_rgb=static.step_rgb)
    nav = spec.navigator
    obs_nav = NavObs(
        pose=_map_pose(_agent_pose(lanes.env), lanes.offset),
        depth=lanes.depth,
        blocked=~lanes.env.last_action_success,
        maps=lanes.maps,
    )
    step_batch = getattr(nav, "step_batch", None)
    if step_batch is None:
        step_batch = jax.vmap(nav.step)
    action, nav_state, info = step_batch(lanes.nav, obs_nav)
    action = jnp.where(lanes.env.done, DONE, action).astype(jnp.int32)
    called = lanes.called_done | (~lanes.env.done & (action == DONE))
    env_state, obs = env_lib.step_batch(lanes.arrays, lanes.env, action, ecfg)
    pose = _map_pose(_agent_pose(env_state), lanes.offset)
    maps = mapping.fuse_batch(lanes.maps, obs.depth, pose, ecfg.camera, mcfg)
    maps = jax.tree_util.tree_map(
        lambda old, new: jnp.where(lanes.env.done.reshape((-1,) + (1,) * (new.ndim - 1)), old, new),
        lanes.maps,
        maps,
    )
    new = lanes._replace(
        env=env_state, maps=maps, nav=nav_state, depth=obs.depth, called_done=called
    )
    return new, action, obs, info


@functools.partial(jax.jit, donate_argnums=(0,))
def _put_lane(lanes: Lanes, one: Lanes, lane: jax.Array) -> Lanes:
    """``lanes`` with lane ``lane`` replaced by the single-lane ``one``."""
    return jax.tree_util.tree_map(lambda a, b: a.at[lane].set(b[0]), lanes, one)


# -- host records -------------------------------------------------------------------------------
@dataclasses.dataclass
class _Running:
    """Host record of an episode in a lane."""

    pos: int  # position in the run's episode list
    episode: Episode
    goal: GoalDescription
    point: PointResult
    goal_xz: tuple[float, float] | None
    positions: list[tuple[float, float]]
    actions: list[int]
    logged: bool
    repoints: list = dataclasses.field(default_factory=list)  # RepointRecord, re-pointing only
    found_step: int | None = None  # when a searching navigator handed its goal over


@dataclasses.dataclass
class _Shared:
    """What the lane groups of one run share (guarded by ``lock``)."""

    episodes: list[Episode]
    index: list[int]
    queue: collections.deque
    lock: threading.Lock
    scenes: Callable[[int], Scene]
    grids: dict[int, navgrid_lib.NavGrid]
    results: dict[int, EpisodeResult]
    reasoner: Reasoner | None
    pointer: Pointer
    logger: Any
    log_episode: Callable[[int], bool] | None
    on_episode: Callable[[int], None] | None

    def next_episode(self) -> int | None:
        with self.lock:
            return self.queue.popleft() if self.queue else None

    def remaining(self) -> int:
        with self.lock:
            return len(self.queue)


def _scene_cache(loader: Callable[[int], Scene], lock: threading.Lock) -> Callable[[int], Scene]:
    cache: dict[int, Scene] = {}

    def get(seed: int) -> Scene:
        with lock:
            if seed not in cache:
                cache[seed] = loader(seed)
            return cache[seed]

    return get


def _goal_for(
    episode: Episode, spec: AgentSpec, reasoner: Reasoner | None, categories: list[str]
) -> GoalDescription:
    if not spec.use_reasoner:
        return GoalDescription(kind="object", text=episode.instruction)
    if reasoner is None:
        raise ValueError(f"agent {spec.name!r} needs a reasoner")
    return reasoner(episode.instruction, categories)


def _check_fits(scene: Scene, mcfg: mapping.MapConfig) -> None:
    x0, z0, x1, z1 = scene.bounds
    if max(x1 - x0, z1 - z0) > mcfg.extent_m - 2 * mcfg.resolution:
        raise ValueError(
            f"scene {scene.seed} spans {x1 - x0:.1f} x {z1 - z0:.1f} m, more than the "
            f"{mcfg.extent_m:.1f} m map; raise RunConfig.map_size or map_resolution"
        )


def _episode_key(seed: int, index: int) -> jax.Array:
    return jax.random.fold_in(jax.random.key(seed), np.uint32(index))[None]


def _start_episode(pos: int, shared: _Shared, static: _Static, seed: int) -> tuple[Lanes, _Running]:
    """Stage 1: episode ``pos`` as a one-lane :class:`Lanes` and its host record."""
    e = shared.episodes[pos]
    scene = shared.scenes(e.scene_seed)
    _check_fits(scene, static.mcfg)
    arrays = jax.tree_util.tree_map(lambda a: a[None], scene.arrays)
    offset = jnp.asarray(
        [[(scene.bounds[0] + scene.bounds[2]) / 2, (scene.bounds[1] + scene.bounds[3]) / 2]],
        jnp.float32,
    )
    start = Pose2D.create([e.start_x], [e.start_z], [e.start_theta])
    key = _episode_key(seed, shared.index[pos])
    noise_key = jax.random.key_data(jax.random.fold_in(key[0], 1))[None]
    env_state, maps, obs = _reset_one(arrays, start, offset, noise_key, static)
    rgb, depth, seg = (np.asarray(a[0]) for a in (obs.rgb, obs.depth, obs.instance))
    with shared.lock:  # models and user callables: one thread at a time
        goal = _goal_for(
            e, static.spec, shared.reasoner, sorted({o["objectType"] for o in scene.objects})
        )
        ctx = PointerContext(
            seg=seg,
            depth=depth,
            pose=(e.start_x, e.start_z, e.start_theta),
            camera=static.ecfg.camera,
            objects=scene.objects,
            goal_xz=(e.goal_x, e.goal_z),
            target_instance=e.target_instance,
            kind=e.kind,
        )
        point = call_pointer(shared.pointer, rgb, goal, ctx)
    if not isinstance(point, PointResult):
        raise TypeError(f"pointer returned {type(point).__name__}, expected PointResult")
    uv = np.zeros((1, 2), np.float32)
    if point.ok:
        uv[0] = point.goal_pixel
    goal_world, goal_map, nav = _lift_goal_one(
        jnp.asarray(uv), jnp.asarray([point.ok]), obs.depth, env_state, offset, key, static
    )
    gw = np.asarray(goal_world[0], np.float64)
    lanes = Lanes(
        arrays, offset, env_state, maps, nav, goal_map, obs.depth, jnp.zeros((1,), jnp.bool_)
    )
    logged = shared.logger is not None and (
        shared.log_episode is None or shared.log_episode(shared.index[pos])
    )
    run = _Running(
        pos,
        e,
        goal,
        point,
        (float(gw[0]), float(gw[1])) if bool(goal_map.valid[0]) else None,
        [(float(env_state.pose.x[0]), float(env_state.pose.z[0]))],
        [],
        logged,
    )
    if logged:
        with shared.lock:
            _log_begin(shared.logger, run, static.spec, scene, obs, lanes, static.mcfg)
    return lanes, run


@functools.partial(jax.jit, static_argnames=("static",))
def _map_iou(lanes: Lanes, lane: jax.Array, static: _Static) -> jax.Array:
    """IoU of one lane's obstacle map against its scene's true occupancy (explored cells)."""
    one = jax.tree_util.tree_map(lambda a: a[lane], lanes)
    truth = mapquality.occupancy_grid(one.arrays, static.mcfg, one.offset, static.ecfg)
    pred = mapping.obstacle(one.maps, static.mcfg)
    return mapquality.obstacle_quality(pred, truth, one.maps.explored).iou


def _finish_episode(
    run: _Running,
    shared: _Shared,
    called_done: bool,
    spec: AgentSpec,
    success: str,
    map_iou: float | None = None,
) -> None:
    """Stage 4: the episode's metrics (from the true positions, with the habitat-lab / VLN-CE
    ones on the scene's navigation grid and against the expert path) into the results."""
    e = run.episode
    traj = np.asarray(run.positions, np.float64)
    scene = shared.scenes(e.scene_seed)
    with shared.lock:
        if e.scene_seed not in shared.grids:
            shared.grids[e.scene_seed] = navgrid_lib.navgrid(scene)
        grid = shared.grids[e.scene_seed]
    m = episode_metrics_for(
        e, traj, called_done, steps=len(run.actions), grid=grid, success=success
    )
    res = EpisodeResult(
        m,
        run.goal,
        run.point,
        run.goal_xz,
        traj,
        tuple(run.actions),
        tuple(run.repoints),
        run.found_step,
        map_iou=map_iou,
    )
    with shared.lock:
        shared.results[run.pos] = res
        if run.logged:
            shared.logger.end_episode(_log_id(e, spec), m)
        if shared.on_episode is not None:
            shared.on_episode(1)


def _concat(parts: Sequence[Lanes]) -> Lanes:
    return jax.tree_util.tree_map(lambda *a: jnp.concatenate(a), *parts)


def _fill(
    positions: list[int], b: int, shared: _Shared, static: _Static, seed: int
) -> tuple[Lanes, list[_Running | None]]:
    """``b`` lanes holding the given episodes; the rest are finished copies of the first."""
    started = [_start_episode(p, shared, static, seed) for p in positions]
    parts = [lanes for lanes, _ in started]
    pad = parts[0]._replace(env=parts[0].env._replace(done=jnp.ones((1,), jnp.bool_)))
    lanes = _concat(parts + [pad] * (b - len(parts)))
    return lanes, [run for _, run in started] + [None] * (b - len(parts))


def _run_group(b: int, shared: _Shared, static: _Static, config: RunConfig) -> None:
    """One lane group: start, step, record, finish until no episode is left."""
    buckets = _buckets(b, config.min_bucket) if config.compact else [b]
    every = _repoint_every(static.spec)
    asks = _asks_points(static.spec)
    while True:
        first = [p for p in (shared.next_episode() for _ in range(b)) if p is not None]
        if not first:
            return
        lanes, runs = _fill(first, b, shared, static, config.seed)
        if every:
            lanes = _repoint(lanes, runs, range(len(first)), None, shared, static)
        while True:
            done = np.asarray(lanes.env.done)
            if config.continuous:
                started = []
                for lane in np.flatnonzero(done):
                    pos = shared.next_episode()
                    if pos is None:
                        break
                    one, runs[lane] = _start_episode(pos, shared, static, config.seed)
                    lanes = _put_lane(lanes, one, jnp.int32(lane))
                    started.append(int(lane))
                if every and started:
                    lanes = _repoint(lanes, runs, started, None, shared, static)
                done = np.asarray(lanes.env.done)
            n_active = int((~done).sum())
            if n_active == 0:
                break
            smaller = [k for k in buckets if k < len(runs) and k >= n_active]
            if smaller and (not config.continuous or shared.remaining() == 0):
                lanes, runs = _compact(lanes, runs, done, min(smaller))
                done = np.asarray(lanes.env.done)
            lanes, action, obs, info = _step(lanes, static)
            _record(lanes, runs, done, action, obs, info, shared, static, config)
            if every or asks:
                lanes = _repoint_due(lanes, runs, obs, shared, static, every)


def _compact(
    lanes: Lanes, runs: list[_Running | None], done: np.ndarray, size: int
) -> tuple[Lanes, list[_Running | None]]:
    """The running lanes re-packed into ``size`` lanes (finished ones fill the rest)."""
    keep = np.flatnonzero(~done)
    pad = np.flatnonzero(done)[: size - len(keep)]
    sel = np.concatenate([keep, pad])
    lanes = jax.tree_util.tree_map(lambda x: x[jnp.asarray(sel)], lanes)
    running = set(keep.tolist())
    return lanes, [runs[i] if i in running else None for i in sel]


def _record(
    lanes: Lanes,
    runs: list[_Running | None],
    was_done: np.ndarray,
    action: jax.Array,
    obs: Any,
    info: Any,
    shared: _Shared,
    static: _Static,
    config: RunConfig,
) -> None:
    """Stage 3 and 4: record each running lane's step; finish the lanes that are now done."""
    act = np.asarray(action)
    xs, zs = np.asarray(lanes.env.pose.x), np.asarray(lanes.env.pose.z)
    now_done = np.asarray(lanes.env.done)
    called = np.asarray(lanes.called_done)
    for lane in np.flatnonzero(~was_done):
        run = runs[lane]
        if run is None:
            continue
        run.actions.append(int(act[lane]))
        run.positions.append((float(xs[lane]), float(zs[lane])))
        if run.logged:
            with shared.lock:
                frame = _frame(obs, lanes, info, lane, int(act[lane]), static.mcfg)
                shared.logger.log_step(_log_id(run.episode, static.spec), len(run.actions), frame)
                _log_layers(shared.logger, run, lanes, lane, static)
        if now_done[lane]:
            iou = None
            if config.map_quality:
                iou = float(_map_iou(lanes, jnp.int32(lane), static))
            _finish_episode(run, shared, bool(called[lane]), static.spec, config.success, iou)
            runs[lane] = None


# -- re-pointing (navigators with ``repoint_every > 0``) -----------------------------------------
class RepointRecord(NamedTuple):
    """One pointing of an episode by a re-pointing navigator (host record).

    Attributes:
      step: actions taken before the frame was pointed at (0: the first frame).
      status, confidence: the pointer's answer (:class:`PointResult`).
      goal_xz: the lifted world goal point, None when there was none.
      searching: the navigator's ``searching`` flag after it saw the point (None without one).
    """

    step: int
    status: str
    confidence: float
    goal_xz: tuple[float, float] | None
    searching: bool | None


def _repoint_every(spec: AgentSpec) -> int:
    """How often the navigator wants the current frame pointed at (0: only the first frame)."""
    return int(getattr(spec.navigator, "repoint_every", 0) or 0)


def _asks_points(spec: AgentSpec) -> bool:
    """Whether the navigator asks for pointings itself (a ``point_due`` flag in its state)."""
    return bool(getattr(spec.navigator, "asks_points", False))


@functools.partial(jax.jit, static_argnames=("static",), donate_argnums=(0,))
def _observe(
    lanes: Lanes,
    uv: jax.Array,
    ok: jax.Array,
    conf: jax.Array,
    ref_conf: jax.Array,
    update: jax.Array,
    static: _Static,
) -> tuple[Lanes, NavGoal]:
    """Stage 3b (device): the lanes' pointed pixels lifted (as at the start) and handed to the
    navigator's ``observe_goal`` with the current frame (lanes not in ``update`` keep theirs)."""
    nav, cam, mcfg = static.spec.navigator, static.ecfg.camera, static.mcfg
    pose = _agent_pose(lanes.env)

    def lift(a, d, p):
        return planner_lib.goal_from_pixel(a[0], a[1], d, cam, p, mcfg)

    g = jax.vmap(lift)(uv, lanes.depth, pose)
    goal = NavGoal(g.x - lanes.offset[:, 0], g.z - lanes.offset[:, 1], ok & g.valid, g.status)
    obs = NavObs(
        _map_pose(pose, lanes.offset), lanes.depth, ~lanes.env.last_action_success, lanes.maps
    )
    new = jax.vmap(nav.observe_goal)(lanes.nav, goal, conf, ref_conf, obs)
    nav_state = jax.tree_util.tree_map(
        lambda a, b: jnp.where(update.reshape((-1,) + (1,) * (a.ndim - 1)), a, b), new, lanes.nav
    )
    return lanes._replace(nav=nav_state), goal


def _type_words(object_type: str) -> str:
    return "".join(
        " " + c.lower() if c.isupper() and i else c.lower() for i, c in enumerate(object_type)
    )


def _repoint(
    lanes: Lanes,
    runs: list[_Running | None],
    todo: Sequence[int],
    obs: Any,
    shared: _Shared,
    static: _Static,
) -> Lanes:
    """Stage 3b: point again on the current frame of lanes ``todo`` and let the navigator see it.

    With ``obs`` None (lanes that just started) the first frame's answer (``run.point``) is
    handed over; otherwise the pointer is called on ``obs`` (the frame the step rendered), only
    for lanes whose navigator state is still ``searching`` (when it has that flag). A navigator
    with ``repoint_reference`` also gets the pointer's confidence for the reference object alone.
    """
    nav = static.spec.navigator
    searching = getattr(lanes.nav, "searching", None)
    srch = None if searching is None else np.asarray(searching)
    b = len(runs)
    uv = np.zeros((b, 2), np.float32)
    ok, update = np.zeros(b, bool), np.zeros(b, bool)
    conf, ref_conf = np.zeros(b, np.float32), np.zeros(b, np.float32)
    points: dict[int, PointResult] = {}
    if obs is not None:
        rgb, seg = np.asarray(obs.rgb), np.asarray(obs.instance)
        depth = np.asarray(lanes.depth)
        px, pz, pt = (np.asarray(a) for a in lanes.env.pose)
    for lane in todo:
        run = runs[lane]
        if run is None or (obs is not None and srch is not None and not srch[lane]):
            continue
        e = run.episode
        if obs is None:
            point = run.point
        else:
            scene = shared.scenes(e.scene_seed)
            ctx = PointerContext(
                seg=seg[lane],
                depth=depth[lane],
                pose=(float(px[lane]), float(pz[lane]), float(pt[lane])),
                camera=static.ecfg.camera,
                objects=scene.objects,
                goal_xz=(e.goal_x, e.goal_z),
                target_instance=e.target_instance,
                kind=e.kind,
            )
            with shared.lock:
                point = call_pointer(shared.pointer, rgb[lane], run.goal, ctx)
                if getattr(nav, "repoint_reference", False) and run.goal.reference:
                    ref = run.goal.reference
                    ref_goal = GoalDescription(
                        kind="object", target=ref, text=f"the {_type_words(ref)}"
                    )
                    ref_ctx = dataclasses.replace(
                        ctx, target_instance=e.reference_instance, kind="object"
                    )
                    ref_conf[lane] = call_pointer(
                        shared.pointer, rgb[lane], ref_goal, ref_ctx
                    ).confidence
        if not isinstance(point, PointResult):
            raise TypeError(f"pointer returned {type(point).__name__}, expected PointResult")
        points[lane] = point
        update[lane] = True
        ok[lane] = point.ok
        conf[lane] = point.confidence
        if point.ok:
            uv[lane] = point.goal_pixel
    if not points:
        return lanes
    lanes, goal = _observe(
        lanes,
        jnp.asarray(uv),
        jnp.asarray(ok),
        jnp.asarray(conf),
        jnp.asarray(ref_conf),
        jnp.asarray(update),
        static,
    )
    gx, gz, gv = (np.asarray(a) for a in (goal.x, goal.z, goal.valid))
    off = np.asarray(lanes.offset)
    after = getattr(lanes.nav, "searching", None)
    after = None if after is None else np.asarray(after)
    for lane, point in points.items():
        run = runs[lane]
        xz = (float(gx[lane] + off[lane, 0]), float(gz[lane] + off[lane, 1])) if gv[lane] else None
        still = None if after is None else bool(after[lane])
        run.repoints.append(
            RepointRecord(len(run.actions), point.status, float(point.confidence), xz, still)
        )
        if still is False and run.found_step is None:
            run.found_step = len(run.actions)
    return lanes


def _repoint_due(
    lanes: Lanes,
    runs: list[_Running | None],
    obs: Any,
    shared: _Shared,
    static: _Static,
    every: int,
) -> Lanes:
    """Stage 3b after a step: the running lanes whose step count is a multiple of ``every``
    (0: none), and those whose navigator state asks for a pointing (``point_due``)."""
    done = np.asarray(lanes.env.done)
    due = getattr(lanes.nav, "point_due", None)
    due = np.zeros(len(runs), bool) if due is None else np.asarray(due)
    todo = [
        i
        for i, r in enumerate(runs)
        if r is not None and not done[i] and ((every and len(r.actions) % every == 0) or due[i])
    ]
    return _repoint(lanes, runs, todo, obs, shared, static) if todo else lanes


def run_episodes(
    episodes: Sequence[Episode],
    spec: AgentSpec,
    reasoner: Reasoner | None = None,
    pointer: Pointer | None = None,
    config: RunConfig = RunConfig(),
    *,
    scene_loader: Callable[[int], Scene] = generate_scene,
    episode_index: Sequence[int] | None = None,
    logger: Any = None,
    log_episode: Callable[[int], bool] | None = None,
    on_episode: Callable[[int], None] | None = None,
    executor: HostExecutor | None = None,
) -> list[EpisodeResult]:
    """Evaluate ``spec`` (with ``reasoner`` and ``pointer``) on ``episodes``.

    Args:
      episodes: the episodes, any number.
      spec: the agent.
      reasoner: ``Reasoner`` (unused when ``spec.use_reasoner`` is False).
      pointer: ``Pointer`` (plain, or a ground-truth pointer with ``needs_context``).
      config: the run configuration.
      scene_loader: ``scene_seed -> Scene`` (default: regenerate it).
      episode_index: global index of each episode (for the per-episode keys; default 0..N-1).
      logger: a :class:`spnav_jax.viz.RerunLogger`, or None.
      log_episode: ``index -> bool``: which episodes the logger records (default all).
      on_episode: called with 1 as each episode finishes (progress bars).
      executor: the host threads the lane groups run on (default: a HostExecutor with
        ``config.lane_groups()`` threads for this call).

    Returns:
      One :class:`EpisodeResult` per episode, in order.
    """
    if pointer is None:
        raise ValueError("run_episodes needs a pointer")
    episodes = list(episodes)
    if not episodes:
        return []
    idx = list(range(len(episodes))) if episode_index is None else [int(i) for i in episode_index]
    if len(idx) != len(episodes):
        raise ValueError(f"episode_index has {len(idx)} entries for {len(episodes)} episodes")
    mcfg = map_config(config)
    spec = dataclasses.replace(spec, navigator=bind_map(spec.navigator, mcfg, config.camera))
    # A step's colour is read only by a recording and by pointing again; the first frame of
    # every episode (the reset) is always rendered in colour for the pointer.
    step_rgb = logger is not None or _repoint_every(spec) > 0
    static = _Static(spec, mcfg, config.env_config(), step_rgb)
    lock = threading.Lock()
    shared = _Shared(
        episodes,
        idx,
        collections.deque(range(len(episodes))),
        lock,
        _scene_cache(scene_loader, lock),
        {},
        {},
        reasoner,
        pointer,
        logger,
        log_episode,
        on_episode,
    )
    groups = min(config.lane_groups(), len(episodes))
    b = math.ceil(min(config.batch_size, len(episodes)) / groups)

    def run(_: int) -> None:
        _run_group(b, shared, static, config)

    if groups == 1:
        run(0)
    elif executor is not None:
        executor.map(run, range(groups))
    else:
        with HostExecutor(groups) as ex:
            ex.map(run, range(groups))
    return [shared.results[i] for i in range(len(episodes))]


def _buckets(b: int, min_bucket: int) -> list[int]:
    """Batch sizes the runner compacts to: b, 3b/4, b/2, 3b/8, b/4, ... (rounded up) down to
    ``min_bucket``; steps in quarter powers of two keep at least ~3/4 of the lanes busy."""
    out, k = [b], b
    while k > min_bucket:
        nxt = max(min_bucket, math.ceil(k * 3 / 4) if k & (k - 1) == 0 else math.ceil(k * 2 / 3))
        if nxt >= k:
            break
        out.append(nxt)
        k = nxt
    return out


# -- rerun --------------------------------------------------------------------------------------
@functools.partial(jax.jit, static_argnames=("nav",))
def _layers_one(nav_state: Any, maps: mapping.MapState, nav: Any) -> dict:
    return nav.layers(nav_state, maps)


def _log_layers(logger, run: _Running, lanes: Lanes, lane: int, static: _Static) -> None:
    """A navigator's per-cell layers (``layers(state, maps) -> {name: [S, S]}``, e.g. the
    explorer's frontiers and value map) into the recording, when both sides support it."""
    nav = static.spec.navigator
    if not (hasattr(nav, "layers") and hasattr(logger, "log_layer")):
        return
    one = jax.tree_util.tree_map(lambda a: a[lane], (lanes.nav, lanes.maps))
    for name, arr in _layers_one(*one, nav=nav).items():
        logger.log_layer(_log_id(run.episode, static.spec), len(run.actions), name, np.asarray(arr))


def _log_id(e: Episode, spec: AgentSpec) -> str:
    safe = "".join(c if c.isalnum() or c in "-_" else "_" for c in spec.name)
    return f"{safe}/{e.episode_id}"


def _plan_xz(info: Any, lanes: Lanes, i: int) -> np.ndarray | None:
    """World (x, z) of the plan to show: the next waypoint, then the goal point."""
    if info is None or not hasattr(info, "waypoint_x"):
        return None
    off = np.asarray(lanes.offset[i], np.float64)
    way = np.array([float(info.waypoint_x[i]), float(info.waypoint_z[i])]) + off
    goal = np.array([float(lanes.goal.x[i]), float(lanes.goal.z[i])]) + off
    return np.stack([way, goal])


def _frame(obs: Any, lanes: Lanes, info: Any, i: int, action: int, mcfg: mapping.MapConfig):
    from spnav_jax.viz import StepFrame

    m = jax.tree_util.tree_map(lambda a: a[i], lanes.maps)
    p = lanes.env.pose
    return StepFrame(
        rgb=np.asarray(obs.rgb[i]),
        depth=np.asarray(obs.depth[i]),
        seg=np.asarray(obs.instance[i]),
        pose=(float(p.x[i]), float(p.z[i]), float(p.theta[i])),
        obstacle=np.asarray(mapping.obstacle(m, mcfg)),
        explored=np.asarray(m.explored),
        plan_xz=_plan_xz(info, lanes, i),
        action=action,
    )


def _log_begin(logger, run: _Running, spec: AgentSpec, scene: Scene, obs, lanes: Lanes, mcfg):
    from spnav_jax.core.vocab import category_id

    e = run.episode
    eid = _log_id(e, spec)
    n_inst = max([b["instanceId"] for b in scene.boxes] + [0]) + 1
    table = np.zeros((n_inst,), np.int64)
    for bx in scene.boxes:
        table[bx["instanceId"]] = category_id(bx["objectType"])
    logger.begin_episode(
        eid,
        instruction=e.instruction,
        task=task_of(e.kind),
        goal_xz=(e.goal_x, e.goal_z),
        instance_to_category=table,
        goal_text=run.goal.text,
        agent=spec.name,
        map_offset=tuple(float(v) for v in np.asarray(lanes.offset[0])),
        scene=scene,
    )
    point = run.point
    logger.log_goal_pixel(eid, point.goal_pixel if point.ok else None, point.status)
    info = getattr(lanes.nav, "info", None)
    logger.log_step(eid, 0, _frame(obs, lanes, info, 0, -1, mcfg))
