"""A gymnasium interface to the embedded simulator: :class:`SpNavEnv` and :class:`SpNavVectorEnv`.

The pure dynamics (:mod:`spnav_jax.sim.env`) stay the engine; these classes add what RL code
expects: observation and action spaces, a reward, ``terminated`` / ``truncated`` and an info
dict, seeded resets. gymnasium is an optional extra (``pip install spnav[gym]``); nothing else in
``spnav_jax`` imports this module.

Episodes: a list of :class:`spnav_jax.data.episodes.Episode` records (e.g. a generated dataset,
``load_episodes(dir)``), or, when none is given, episodes sampled on the fly by the dataset's
own rules (:func:`sample_episode`: a start pose whose first view shows the goal, SpON or SpAN
goals from :func:`~spnav_jax.data.episodes.object_goals` / ``area_goals``, the geodesic range
of :class:`~spnav_jax.data.episodes.SamplerConfig`) in scenes drawn from a split's seeds.

Observation (a ``Dict`` space):

- ``rgb``: ``[H, W, 3]`` uint8; ``depth``: ``[H, W]`` float32 planar metres (0: no return);
- ``instruction``: the episode's instruction (a ``Text`` space over printable ASCII);
- ``pointgoal_with_gps_compass``: float32 ``[rho, phi]``, the goal's distance (metres) and
  angle (radians, positive to the agent's left, 0 straight ahead) in the agent's frame, as
  habitat-lab's ``PointGoalWithGPSCompassSensor`` (polar, 2-D: it returns ``[rho, -phi]`` of
  ``atan2(right, forward)``, which is our ``atan2(left, forward)``).

Reward (habitat-lab's PointNav ``reward_measure`` + ``success_reward`` + ``slack_reward``):
``r_t = (d_{t-1} - d_t) + success_reward * [Done called within the success radius] +
slack_reward``, with ``d`` the geodesic distance to the goal on the 0.25 m navigation grid
(:func:`spnav_jax.sim.navgrid.geodesic_distance`'s definition, computed from one distance
field per episode). Defaults: ``success_reward=2.5``, ``slack_reward=-0.01``.

``terminated``: the agent called Done. ``truncated``: ``max_episode_steps`` actions without
Done. ``info`` (every step): ``NE``, ``PL``, ``SPL``, ``SR`` (:mod:`spnav_jax.eval.metrics`;
SR and SPL are 0 until Done is called), ``geodesic_distance``, ``steps``,
``last_action_success``, ``episode_id``, ``scene_seed``, ``task``.

Floor note: this module composes sim, data (episodes) and eval (metrics), so it sits above
them in the import order even though it lives in ``sim/``.
"""

from __future__ import annotations

import dataclasses
import math
import string
from collections import OrderedDict
from collections.abc import Callable, Sequence
from typing import Any

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from spnav_jax.camera import Camera, pixel_rays
from spnav_jax.core.actions import DONE, NUM_ACTIONS
from spnav_jax.core.constants import SUCCESS_RADIUS_M
from spnav_jax.data import episodes as ep
from spnav_jax.data.expert import ExpertConfig, plan_actions
from spnav_jax.data.generate import goal_instruction
from spnav_jax.eval import metrics
from spnav_jax.geometry import Pose2D, world_to_ego
from spnav_jax.sim import env as sim_env
from spnav_jax.sim import navgrid
from spnav_jax.sim.render import FAR_M, render_batch
from spnav_jax.sim.scene import Scene, generate_scene, stack_arrays

__all__ = [
    "SPLIT_SEEDS",
    "INSTRUCTION_CHARSET",
    "pointgoal_polar",
    "GoalGeodesic",
    "sample_episode",
    "SpNavEnv",
    "SpNavVectorEnv",
]

# The dataset's split seed ranges (spnav_jax.data.generate.SPLIT_SEED_BASE / _RANGE).
SPLIT_SEEDS: dict[str, tuple[int, int]] = {
    "train": (0, 1_000_000),
    "val": (1_000_000, 2_000_000),
    "test": (2_000_000, 3_000_000),
}
INSTRUCTION_CHARSET = "".join(c for c in string.printable if c not in "\t\n\r\x0b\x0c")
MAX_INSTRUCTION_LEN = 512
# Bound of the goal distance in the observation space (houses are far smaller).
MAX_GOAL_DISTANCE_M = 1000.0


def pointgoal_polar(pose_x, pose_z, pose_theta, goal_x, goal_z):
    """``(rho, phi)``: the goal's distance and angle (CCW from ahead) in the agent's frame.

    Works on numpy or jax arrays (any broadcastable shapes).
    """
    fwd, left = world_to_ego(goal_x, goal_z, Pose2D(pose_x, pose_z, pose_theta))
    return jnp.hypot(fwd, left), jnp.arctan2(left, fwd)


class GoalGeodesic:
    """Geodesic distance to one goal from any point, from one Dijkstra field.

    Equal to ``navgrid.geodesic_distance(grid, xz, goal_xz)``: both ends snap to their nearest
    free grid point; the snap offsets are added to the graph distance (inf: not connected).
    """

    def __init__(self, grid: navgrid.NavGrid, goal_xz: Sequence[float]):
        self.grid = grid
        self.goal = np.asarray(goal_xz[:2], np.float64)
        self.field = navgrid.distance_field(grid, self.goal)
        r, c = np.nonzero(grid.free)
        self._rc = np.stack([r, c], 1)
        self._pts = grid.xz(r, c)
        g = self._pts[self._nearest(self.goal)]
        self._goal_offset = float(np.hypot(*(self.goal - g)))

    def _nearest(self, xz: np.ndarray) -> int:
        return int(np.argmin(np.sum((self._pts - xz[None, :2]) ** 2, axis=1)))

    def __call__(self, xz: Sequence[float]) -> float:
        xz = np.asarray(xz, np.float64)
        i = self._nearest(xz)
        d = float(self.field[tuple(self._rc[i])])
        if not math.isfinite(d):
            return math.inf
        return d + float(np.hypot(*(xz[:2] - self._pts[i]))) + self._goal_offset


def sample_episode(
    ctx: ep.SceneContext,
    rng: np.random.Generator,
    split: str = "train",
    config: sim_env.EnvConfig | None = None,
    sampler: ep.SamplerConfig | None = None,
    expert: ExpertConfig | None = None,
    kind: str | None = None,
    views: int = 8,
    episode_id: str = "",
) -> ep.Episode | None:
    """One SpON / SpAN episode in ``ctx``'s scene by the dataset's rules, or None.

    Renders ``views`` start views (reachable points, lattice headings), derives their goals and
    keeps the first goal (random order) whose geodesic distance lies in the sampler's range and
    which the A* expert reaches. ``kind``: "object", "area" or None (either). The expert's
    trajectory is not replayed in the simulator here (generation does that).
    """
    if kind not in (None, "object", "area"):
        raise ValueError(f"kind must be 'object', 'area' or None, got {kind!r}")
    config = config or sim_env.EnvConfig()
    sampler = sampler or ep.SamplerConfig()
    expert = expert or ExpertConfig()
    cam = config.camera
    scene = ctx.scene
    starts = ep.sample_start_poses(ctx, rng, views, config.turn_deg)
    obs = render_batch(scene.arrays, Pose2D.create(starts[:, 0], starts[:, 1], starts[:, 2]), cam)
    rgb, depth, inst = (np.asarray(a) for a in jax.device_get(obs))
    rays = np.asarray(pixel_rays(cam))
    host = jax.tree_util.tree_map(np.asarray, scene.arrays)
    for i in range(len(starts)):
        pose = tuple(float(v) for v in starts[i])
        view = ep.make_view(ctx, pose, rgb[i], depth[i], inst[i], rays, cam, sampler)
        goals = []
        if kind in (None, "object"):
            goals += ep.object_goals(ctx, view, sampler)
        if kind in (None, "area"):
            goals += ep.area_goals(ctx, view, cam, sampler)
        for j in rng.permutation(len(goals)):
            goal = goals[int(j)]
            geo = navgrid.geodesic_distance(ctx.grid, pose[:2], goal.goal_xz)
            if not sampler.min_geodesic_m <= geo <= sampler.max_geodesic_m:
                continue
            stop = expert.object_stop_m if goal.kind == "object" else expert.stop_m
            acts = plan_actions(host, ctx.grid, pose, goal.goal_xz, config, expert, stop)
            if acts is None:
                continue
            instr = goal_instruction(goal, rng)
            return ep.Episode.from_goal(episode_id, split, scene.seed, pose, goal, instr, geo, acts)
    return None


@dataclasses.dataclass
class _Live:
    """One running episode's host-side bookkeeping."""

    episode: ep.Episode
    ctx: ep.SceneContext
    geodesic: GoalGeodesic
    positions: list
    prev_geo: float
    done_called: bool = False


def _observation_space(camera: Camera) -> spaces.Dict:
    h, w = camera.height, camera.width
    return spaces.Dict(
        {
            "rgb": spaces.Box(0, 255, (h, w, 3), np.uint8),
            "depth": spaces.Box(0.0, np.float32(FAR_M), (h, w), np.float32),
            "instruction": spaces.Text(
                max_length=MAX_INSTRUCTION_LEN, min_length=0, charset=INSTRUCTION_CHARSET
            ),
            "pointgoal_with_gps_compass": spaces.Box(
                np.array([0.0, -np.pi], np.float32),
                np.array([MAX_GOAL_DISTANCE_M, np.pi], np.float32),
                (2,),
                np.float32,
            ),
        }
    )


class _EpisodeSource:
    """Episodes for resets: from a list, or sampled in scenes drawn from a split's seeds."""

    def __init__(
        self,
        episodes: Sequence[ep.Episode] | None,
        split: str,
        num_scenes: int | None,
        config: sim_env.EnvConfig,
        scene_loader: Callable[[int], Scene],
        sampler: ep.SamplerConfig,
        cache_size: int = 16,
    ):
        if episodes is not None:
            episodes = list(episodes)
            if not episodes:
                raise ValueError("episodes is empty")
            for e in episodes:
                if not isinstance(e, ep.Episode):
                    raise TypeError(f"episodes must hold Episode records, got {type(e).__name__}")
        if split not in SPLIT_SEEDS:
            raise ValueError(f"split must be one of {tuple(SPLIT_SEEDS)}, got {split!r}")
        lo, hi = SPLIT_SEEDS[split]
        if num_scenes is not None and not 1 <= num_scenes <= hi - lo:
            raise ValueError(f"num_scenes must lie in [1, {hi - lo}], got {num_scenes}")
        self.episodes = episodes
        self.split = split
        self.seed_range = (lo, hi if num_scenes is None else lo + int(num_scenes))
        self.config = config
        self.scene_loader = scene_loader
        self.sampler = sampler
        self._cache: OrderedDict[int, ep.SceneContext] = OrderedDict()
        self._cache_size = cache_size

    def context(self, seed: int) -> ep.SceneContext:
        if seed in self._cache:
            self._cache.move_to_end(seed)
            return self._cache[seed]
        ctx = ep.scene_context(self.scene_loader(int(seed)), self.config.agent_radius_m)
        self._cache[seed] = ctx
        if len(self._cache) > self._cache_size:
            self._cache.popitem(last=False)
        return ctx

    def draw(self, rng: np.random.Generator, options: dict | None) -> ep.Episode:
        options = options or {}
        unknown = set(options) - {"episode_index", "scene_seed", "kind"}
        if unknown:
            raise ValueError(f"unknown reset options {sorted(unknown)}")
        if self.episodes is not None:
            i = options.get("episode_index")
            if i is None:
                i = int(rng.integers(len(self.episodes)))
            if not 0 <= int(i) < len(self.episodes):
                raise ValueError(f"episode_index {i} outside [0, {len(self.episodes)})")
            return self.episodes[int(i)]
        for _ in range(64):
            seed = options.get("scene_seed")
            if seed is None:
                seed = int(rng.integers(*self.seed_range))
            e = sample_episode(
                self.context(int(seed)),
                rng,
                self.split,
                self.config,
                self.sampler,
                kind=options.get("kind"),
                # From the generator, not a counter: the same seed gives the same episode id.
                episode_id=f"gym-{self.split}-{int(seed):07d}-{int(rng.integers(1 << 32)):08x}",
            )
            if e is not None:
                return e
        raise RuntimeError(f"no episode found in 64 tries (options {options})")

    def live(self, episode: ep.Episode) -> _Live:
        ctx = self.context(episode.scene_seed)
        geo = GoalGeodesic(ctx.grid, (episode.goal_x, episode.goal_z))
        start = (episode.start_x, episode.start_z)
        return _Live(episode, ctx, geo, [start], geo(start))


def _task(e: ep.Episode) -> str:
    return "SpON" if e.kind == "object" else "SpAN"


def _finite(v: float) -> float:
    return v if math.isfinite(v) else 0.0


class _Rewarder:
    """Reward and info of one step from the new true pose (shared by both env classes)."""

    def __init__(self, success_reward: float, slack_reward: float, success_radius_m: float):
        self.success_reward = float(success_reward)
        self.slack_reward = float(slack_reward)
        self.success_radius_m = float(success_radius_m)

    def step(self, live: _Live, xz, called_done: bool, steps: int, moved_ok: bool):
        live.positions.append((float(xz[0]), float(xz[1])))
        live.done_called = called_done
        geo = live.geodesic(xz)
        e = live.episode
        m = metrics.episode_metrics(
            np.asarray(live.positions),
            (e.goal_x, e.goal_z),
            called_done,
            e.geodesic_distance,
            task=_task(e),
            episode_id=e.episode_id,
            steps=steps,
            success_radius_m=self.success_radius_m,
        )
        progress = live.prev_geo - geo if math.isfinite(geo + live.prev_geo) else 0.0
        live.prev_geo = geo
        reward = progress + self.slack_reward + (self.success_reward if m.success else 0.0)
        return float(reward), self.info(live, m, geo, steps, moved_ok)

    @staticmethod
    def info(live: _Live, m: metrics.EpisodeMetrics, geo: float, steps: int, ok: bool) -> dict:
        e = live.episode
        return {
            "NE": float(m.ne),
            "PL": float(m.pl),
            "SPL": float(m.spl),
            "SR": float(m.success),
            "geodesic_distance": float(geo),
            "steps": int(steps),
            "last_action_success": bool(ok),
            "episode_id": e.episode_id,
            "scene_seed": int(e.scene_seed),
            "task": _task(e),
        }

    def reset_info(self, live: _Live) -> dict:
        e = live.episode
        start = np.asarray(live.positions)
        m = metrics.episode_metrics(
            start, (e.goal_x, e.goal_z), False, e.geodesic_distance, task=_task(e), steps=0
        )
        return self.info(live, m, live.prev_geo, 0, True)


def _check_instruction(text: str) -> str:
    bad = sorted(set(text) - set(INSTRUCTION_CHARSET))
    if bad or len(text) > MAX_INSTRUCTION_LEN:
        raise ValueError(
            f"instruction {text!r} has characters {bad} outside the Text space or is longer "
            f"than {MAX_INSTRUCTION_LEN}"
        )
    return text


class SpNavEnv(gymnasium.Env):
    """One spatial-navigation episode at a time over the embedded simulator.

    Args:
      episodes: Episode records to draw from (uniformly with the env's seeded ``np_random``, or
        ``reset(options={"episode_index": i})``); None: sample episodes on the fly (see
        :func:`sample_episode`) in scenes ``split``'s first ``num_scenes`` seeds (all of them
        when None); ``options={"scene_seed": s, "kind": "object" | "area"}`` pins them.
      split: "train", "val" or "test" (only used when sampling).
      camera: the agent's camera (default: the dataset's 256 x 256 one).
      max_episode_steps: the step cap (truncation).
      success_reward, slack_reward, success_radius_m: the reward (see the module docstring).
      scene_loader: scene seed -> Scene (default :func:`~spnav_jax.sim.scene.generate_scene`).
      render_mode: None or "rgb_array" (``render()`` returns the last RGB frame).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}

    def __init__(
        self,
        episodes: Sequence[ep.Episode] | None = None,
        *,
        split: str = "train",
        num_scenes: int | None = None,
        camera: Camera | None = None,
        max_episode_steps: int = 500,
        success_reward: float = 2.5,
        slack_reward: float = -0.01,
        success_radius_m: float = SUCCESS_RADIUS_M,
        scene_loader: Callable[[int], Scene] = generate_scene,
        sampler: ep.SamplerConfig | None = None,
        render_mode: str | None = None,
    ):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.config = sim_env.EnvConfig(
            camera=camera or Camera.default(), max_steps=int(max_episode_steps)
        )
        self.max_episode_steps = int(max_episode_steps)
        self._source = _EpisodeSource(
            episodes, split, num_scenes, self.config, scene_loader, sampler or ep.SamplerConfig()
        )
        self._rewarder = _Rewarder(success_reward, slack_reward, success_radius_m)
        self.render_mode = render_mode
        self.observation_space = _observation_space(self.config.camera)
        self.action_space = spaces.Discrete(NUM_ACTIONS)
        self._live: _Live | None = None
        self._state = None
        self._frame = None

    @property
    def episode(self) -> ep.Episode | None:
        """The current episode (None before the first reset)."""
        return None if self._live is None else self._live.episode

    def _obs(self, frame, pose) -> dict[str, Any]:
        e = self._live.episode
        rho, phi = pointgoal_polar(
            float(pose.x), float(pose.z), float(pose.theta), e.goal_x, e.goal_z
        )
        return {
            "rgb": np.asarray(frame.rgb, np.uint8),
            "depth": np.clip(np.asarray(frame.depth, np.float32), 0.0, np.float32(FAR_M)),
            "instruction": _check_instruction(e.instruction),
            "pointgoal_with_gps_compass": np.array([rho, phi], np.float32),
        }

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        episode = self._source.draw(self.np_random, options)
        self._live = self._source.live(episode)
        arrays = self._live.ctx.scene.arrays
        self._state, self._frame = sim_env.reset(arrays, episode.start_pose(), self.config)
        return self._obs(self._frame, self._state.pose), self._rewarder.reset_info(self._live)

    def step(self, action):
        if self._live is None:
            raise RuntimeError("call reset() before step()")
        if bool(self._state.done):
            raise RuntimeError("the episode has ended; call reset()")
        if not self.action_space.contains(action):
            raise ValueError(f"action must be an int in [0, {NUM_ACTIONS}), got {action!r}")
        a = int(action)
        arrays = self._live.ctx.scene.arrays
        self._state, self._frame = sim_env.step(arrays, self._state, jnp.int32(a), self.config)
        st = self._state
        pose = st.pose
        steps = int(st.steps)
        terminated = a == DONE
        truncated = not terminated and steps >= self.max_episode_steps
        reward, info = self._rewarder.step(
            self._live,
            (float(pose.x), float(pose.z)),
            terminated,
            steps,
            bool(st.last_action_success),
        )
        return self._obs(self._frame, pose), reward, terminated, truncated, info

    def render(self):
        if self.render_mode == "rgb_array" and self._frame is not None:
            return np.asarray(self._frame.rgb, np.uint8)
        return None


class SpNavVectorEnv(VectorEnv):
    """``num_envs`` episodes stepped in lockstep by one :func:`spnav_jax.sim.env.step_batch`.

    Each sub-environment draws its episodes like :class:`SpNavEnv` (same arguments), each with
    its own generator seeded from ``reset(seed=...)`` (``seed + i``), so sub-environment ``i``
    of a vector env reset with seed ``s`` sees the episodes of ``SpNavEnv`` reset with ``s + i``.

    Autoreset: gymnasium's default **next-step** mode (``metadata["autoreset_mode"]``). The step
    that ends a sub-environment's episode (terminated or truncated) returns that episode's last
    observation, reward and info; the *next* ``step`` call ignores that sub-environment's
    action, resets it and returns the new episode's first observation with reward 0,
    ``terminated = truncated = False`` and its reset info.

    Info: a dict of ``[num_envs]`` arrays (gymnasium's vector convention; each key ``k`` comes
    with a boolean ``_k`` mask).
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(self, num_envs: int, episodes: Sequence[ep.Episode] | None = None, **kwargs):
        if int(num_envs) != num_envs or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        self.num_envs = int(num_envs)
        self.envs = [SpNavEnv(episodes, **kwargs) for _ in range(self.num_envs)]
        first = self.envs[0]
        self.config = first.config
        self.max_episode_steps = first.max_episode_steps
        self.single_observation_space = first.observation_space
        self.single_action_space = first.action_space
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._state = None
        self._arrays = None
        self._autoreset = np.zeros(self.num_envs, bool)

    def _restack(self) -> None:
        self._arrays = stack_arrays([e._live.ctx.scene.arrays for e in self.envs])

    def _batch_obs(self, frames, states) -> dict[str, Any]:
        rgb = np.asarray(frames.rgb, np.uint8)
        depth = np.clip(np.asarray(frames.depth, np.float32), 0.0, np.float32(FAR_M))
        px, pz, pt = (np.asarray(v) for v in states.pose)
        gx = np.array([e._live.episode.goal_x for e in self.envs])
        gz = np.array([e._live.episode.goal_z for e in self.envs])
        rho, phi = pointgoal_polar(px, pz, pt, gx, gz)
        return {
            "rgb": rgb,
            "depth": depth,
            "instruction": tuple(
                _check_instruction(e._live.episode.instruction) for e in self.envs
            ),
            "pointgoal_with_gps_compass": np.stack([rho, phi], -1).astype(np.float32),
        }

    def _merge_infos(self, infos: list[dict]) -> dict:
        out: dict = {}
        for i, info in enumerate(infos):
            out = self._add_info(out, info, i)
        return out

    def _reset_lanes(self, lanes: np.ndarray, options: dict | None) -> list[dict]:
        infos = []
        for i in np.flatnonzero(lanes):
            env = self.envs[i]
            episode = env._source.draw(env.np_random, options)
            env._live = env._source.live(episode)
            infos.append((int(i), env._rewarder.reset_info(env._live)))
        return infos

    def _start_poses(self) -> Pose2D:
        eps = [e._live.episode for e in self.envs]
        return Pose2D.create(
            [e.start_x for e in eps], [e.start_z for e in eps], [e.start_theta for e in eps]
        )

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        for i, env in enumerate(self.envs):
            # What SpNavEnv.reset draws, without rendering one frame per lane.
            gymnasium.Env.reset(env, seed=None if seed is None else int(seed) + i)
            env._live = env._source.live(env._source.draw(env.np_random, options))
        self._restack()
        self._state, frames = sim_env.reset_batch(self._arrays, self._start_poses(), self.config)
        self._autoreset[:] = False
        infos = [env._rewarder.reset_info(env._live) for env in self.envs]
        return self._batch_obs(frames, self._state), self._merge_infos(infos)

    def step(self, actions):
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        actions = np.asarray(actions)
        if actions.shape != (self.num_envs,) or not self.action_space.contains(
            actions.astype(np.int64)
        ):
            raise ValueError(
                f"actions must be {self.num_envs} ints in [0, {NUM_ACTIONS}), got {actions!r}"
            )
        resetting = self._autoreset.copy()
        reset_infos = dict(self._reset_lanes(resetting, None)) if resetting.any() else {}
        if resetting.any():
            self._restack()
            fresh, _ = sim_env.reset_batch(self._arrays, self._start_poses(), self.config)
            sel = jnp.asarray(resetting)
            self._state = jax.tree_util.tree_map(
                lambda a, b: jnp.where(sel.reshape(sel.shape + (1,) * (a.ndim - 1)), a, b),
                fresh,
                self._state,
            )
        # Resetting lanes take Done on a frozen (already done) copy so their pose stays the start.
        acts = np.where(resetting, DONE, actions).astype(np.int32)
        prev = self._state
        frozen = prev._replace(done=prev.done | jnp.asarray(resetting))
        new_state, frames = sim_env.step_batch(self._arrays, frozen, jnp.asarray(acts), self.config)
        new_state = new_state._replace(done=new_state.done & ~jnp.asarray(resetting))
        self._state = new_state
        px, pz = np.asarray(new_state.pose.x), np.asarray(new_state.pose.z)
        steps = np.asarray(new_state.steps)
        ok = np.asarray(new_state.last_action_success)
        rewards = np.zeros(self.num_envs, np.float64)
        term = np.zeros(self.num_envs, bool)
        trunc = np.zeros(self.num_envs, bool)
        infos = []
        for i, env in enumerate(self.envs):
            if resetting[i]:
                infos.append(reset_infos[i])
                continue
            a = int(acts[i])
            term[i] = a == DONE
            trunc[i] = not term[i] and int(steps[i]) >= self.max_episode_steps
            rewards[i], info = env._rewarder.step(
                env._live, (px[i], pz[i]), bool(term[i]), int(steps[i]), bool(ok[i])
            )
            infos.append(info)
        self._autoreset = term | trunc
        obs = self._batch_obs(frames, new_state)
        return obs, rewards, term, trunc, self._merge_infos(infos)
