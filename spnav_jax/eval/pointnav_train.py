"""Train the PointNav navigator: behaviour cloning + DAgger against an A* expert, in JAX.

Run (the committed checkpoint's command is in its README)::

    python -m spnav_jax.eval.pointnav_train --out spnav_jax/checkpoints/pointnav --seed 0

**Episodes.** Point-goal episodes in train-split scenes (seeds ``[0, train_scenes)``, within the
dataset's train range [0, 1,000,000)): a reachable start on the heading lattice and a goal
whose geodesic distance lies in ``[min_geodesic_m, max_geodesic_m]``; half the goals are
reachable floor points (SpAN-like), half points inside an object's footprint with a reachable
point within ``object_reach_m`` (SpON-like: the runner's lifted goal pixel lies on the
object). Validation: fixed episodes in val-split scenes (seeds from 1,000,000); test seeds
(>= 2,000,000) are never used.

**Expert** (:func:`expert_action`, pure JAX, so labelling runs inside the rollout's scan): the
geodesic distance field to the goal on the 0.25 m navigation grid
(:func:`spnav_jax.sim.navgrid.distance_field`, Dijkstra, once per episode) gives a value for
any point (the best of the surrounding grid points' field plus the straight offset). Done
when the goal is within ``stop_radius``: ``max(stop_m, reach + stop_margin_m)`` with ``reach``
the distance from the goal to its nearest reachable grid point (capped below the 1 m success
radius). Otherwise each of the lattice headings is scored by the value after one MoveAhead
along it (infinite if the simulator's collision test blocks that move) plus
``turn_penalty_m`` per rotation needed; the best heading gives MoveAhead, or the rotation
towards it. The same A* grid and geodesics as the dataset's expert (:mod:`spnav_jax.data.expert`);
a greedy one-step rule instead of pure pursuit, so that it can label *any* state the learner
reaches (DAgger), which the trajectory planner cannot do cheaply.

**Training.** Each iteration rolls out ``batch`` episodes in lockstep with
:func:`spnav_jax.sim.env.step_batch` for ``horizon`` steps, one ``lax.scan`` that runs the
policy, labels every state with the expert action and executes the expert's action with
probability beta, else the learner's (sampled) action. Beta is 1 for the first ``bc_iters``
iterations (behaviour cloning on expert trajectories), then follows ``betas`` for
``round_iters`` iterations each (DAgger rounds on the learner's own states), 0 after. The
labelled episodes join an aggregated buffer (the newest ``buffer_episodes``); each iteration
then takes ``updates`` Adam steps of masked cross-entropy over whole episodes (BPTT through
the GRU from a zero state). Every ``val_every`` iterations the greedy policy is evaluated on
the val episodes (SR: Done within 1 m; SPL), the curve is saved, and the best-SR parameters
go to ``--out``.

**Reproducible and resumable.** Every random draw comes from ``(seed, iteration)``; the full
training state (parameters, Adam state, buffer, curve) is written atomically to ``--work``
after each validation and a rerun of the same command resumes from it.
"""

from __future__ import annotations

import argparse
import dataclasses
import io
import json
import logging
import math
import sys
import time
from functools import partial
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from spnav_jax.camera import Camera
from spnav_jax.core.actions import DONE, MOVE_AHEAD, NUM_ACTIONS, ROTATE_LEFT, ROTATE_RIGHT
from spnav_jax.core.constants import SUCCESS_RADIUS_M
from spnav_jax.data.episodes import SceneContext, sample_start_poses, scene_context
from spnav_jax.eval import metrics
from spnav_jax.eval.pointnav import (
    PointNavConfig,
    core,
    encode,
    init_params,
    pointgoal_features,
    policy_step,
    preprocess_depth,
    save_checkpoint,
)
from spnav_jax.geometry import Pose2D
from spnav_jax.sim import env as sim_env
from spnav_jax.sim import navgrid
from spnav_jax.sim.scene import SceneArrays, generate_scene, stack_arrays

__all__ = [
    "TrainConfig",
    "EpisodeBatch",
    "sample_pointgoal",
    "episode_batch",
    "expert_action",
    "rollout",
    "evaluate",
    "evaluate_episodes",
    "train",
    "write_readme",
    "main",
]

log = logging.getLogger(__name__)

TRAIN_SEED_BASE = 0
VAL_SEED_BASE = 1_000_000
TEST_SEED_BASE = 2_000_000
FIELD_SIZE = 64  # padded nav-grid field: 16 m at 0.25 m


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Everything a training run depends on (recorded in the checkpoint's training.json)."""

    seed: int = 0
    iters: int = 300
    batch: int = 32
    horizon: int = 80
    image_size: int = 64
    train_scenes: int = 1000
    scenes_per_iter: int = 8
    min_geodesic_m: float = 1.0
    max_geodesic_m: float = 8.0
    object_goal_frac: float = 0.5
    object_reach_m: float = 0.8
    stop_m: float = 0.5
    stop_margin_m: float = 0.15
    turn_penalty_m: float = 0.01
    bc_iters: int = 40
    round_iters: int = 40
    betas: tuple[float, ...] = (0.5, 0.25, 0.1)
    updates: int = 6
    minibatch: int = 16
    lr: float = 5e-4
    buffer_episodes: int = 1200
    val_every: int = 10
    val_scenes: int = 32
    val_per_scene: int = 2
    val_max_steps: int = 150
    house_style: str = "boxes"
    network: PointNavConfig = PointNavConfig()
    init: str | None = None  # fine-tune from this checkpoint directory instead of random init

    def __post_init__(self) -> None:
        object.__setattr__(self, "betas", tuple(float(b) for b in self.betas))
        for name in ("iters", "batch", "horizon", "train_scenes", "scenes_per_iter", "updates"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.train_scenes > VAL_SEED_BASE - TRAIN_SEED_BASE:
            raise ValueError(f"train_scenes must be <= 1,000,000, got {self.train_scenes}")
        if self.val_scenes > TEST_SEED_BASE - VAL_SEED_BASE:
            raise ValueError(f"val_scenes must be <= 1,000,000, got {self.val_scenes}")
        if self.batch % self.scenes_per_iter:
            raise ValueError("batch must be a multiple of scenes_per_iter")
        if not 0 < self.min_geodesic_m < self.max_geodesic_m:
            raise ValueError("need 0 < min_geodesic_m < max_geodesic_m")
        if not self.stop_m + 0.0 < SUCCESS_RADIUS_M:
            raise ValueError(f"stop_m must be below the success radius, got {self.stop_m}")

    def beta(self, it: int) -> float:
        """Probability of executing the expert's action at iteration ``it``."""
        if it < self.bc_iters:
            return 1.0
        k = (it - self.bc_iters) // max(1, self.round_iters)
        return self.betas[k] if k < len(self.betas) else 0.0

    def env_config(self, max_steps: int) -> sim_env.EnvConfig:
        cam = Camera.default(self.image_size)
        return sim_env.EnvConfig(camera=cam, max_steps=int(max_steps))

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["betas"] = list(self.betas)
        d["network"] = self.network.to_dict()
        return d


class EpisodeBatch(NamedTuple):
    """``B`` point-goal episodes ready for a rollout (leading ``[B]`` axis everywhere).

    Attributes:
      arrays: per-episode scenes ``[B, N, ...]``.
      start: start poses.
      goal: ``[B, 2]`` goal (x, z).
      stop_radius: ``[B]`` the expert's Done radius.
      field: ``[B, G, G]`` geodesic metres to the goal per nav-grid point (inf: blocked/pad).
      origin: ``[B, 2]`` world (x, z) of field cell (0, 0).
      geodesic: ``[B]`` start-to-goal geodesic distance (SPL's L).
    """

    arrays: SceneArrays
    start: Pose2D
    goal: jax.Array
    stop_radius: jax.Array
    field: jax.Array
    origin: jax.Array
    geodesic: jax.Array


def sample_pointgoal(
    ctx: SceneContext, rng: np.random.Generator, cfg: TrainConfig, turn_deg: float, tries: int = 64
):
    """One ``(start[3], goal[2], stop_radius, field, geodesic)`` in ``ctx``'s scene, or None."""
    grid = ctx.grid
    for _ in range(tries):
        start = sample_start_poses(ctx, rng, 1, turn_deg)[0]
        if rng.uniform() < cfg.object_goal_frac:
            boxes = [b for b in ctx.scene.boxes if b["objectType"] != "Wall"]
            if not boxes:
                continue
            b = boxes[int(rng.integers(len(boxes)))]
            goal = np.array(
                [rng.uniform(b["min"][0], b["max"][0]), rng.uniform(b["min"][2], b["max"][2])]
            )
        else:
            goal = ctx.points[int(rng.integers(len(ctx.points)))].astype(np.float64)
        reach = float(np.min(np.hypot(*(ctx.points - goal[None]).T)))
        if reach > cfg.object_reach_m:
            continue
        field = navgrid.distance_field(grid, goal)
        r, c = navgrid.snap(grid, start[:2])
        r0, c0 = navgrid.snap(grid, goal)
        d = float(field[r, c])
        if not math.isfinite(d):
            continue
        geo = (
            d
            + float(np.hypot(*(start[:2] - grid.xz(r, c))))
            + float(np.hypot(*(goal - grid.xz(r0, c0))))
        )
        if not cfg.min_geodesic_m <= geo <= cfg.max_geodesic_m:
            continue
        stop = min(max(cfg.stop_m, reach + cfg.stop_margin_m), SUCCESS_RADIUS_M - 0.05)
        return start, goal, stop, field, geo
    return None


class _Scenes:
    """Scene contexts by seed (kept: a few hundred small scenes) of one house style."""

    def __init__(self, agent_radius_m: float, style: str = "boxes"):
        self.radius = agent_radius_m
        self.style = style
        self._ctx: dict[int, SceneContext] = {}

    def __call__(self, seed: int) -> SceneContext:
        if seed not in self._ctx:
            scene = generate_scene(int(seed), style=self.style)
            self._ctx[seed] = scene_context(scene, self.radius)
        return self._ctx[seed]


def episode_batch(
    scene_seeds: list[int], per_scene: int, rng: np.random.Generator, cfg: TrainConfig, scenes
) -> EpisodeBatch:
    """``len(scene_seeds) * per_scene`` episodes (scenes where none is found are replaced by
    the next seed's)."""
    turn = sim_env.EnvConfig().turn_deg
    rows = []
    arrays = []
    for seed in scene_seeds:
        ctx = scenes(seed)
        g = ctx.grid
        if max(g.shape) > FIELD_SIZE:
            raise ValueError(f"scene {seed}: nav grid {g.shape} exceeds {FIELD_SIZE} cells")
        for _ in range(per_scene):
            ep = sample_pointgoal(ctx, rng, cfg, turn)
            if ep is None:
                raise RuntimeError(f"scene {seed}: no point-goal episode found")
            start, goal, stop, field, geo = ep
            pad = np.full((FIELD_SIZE, FIELD_SIZE), np.inf, np.float32)
            pad[: field.shape[0], : field.shape[1]] = field
            rows.append((start, goal, stop, pad, np.asarray(g.origin, np.float32), geo))
            arrays.append(ctx.scene.arrays)
    start = np.array([r[0] for r in rows], np.float32)
    return EpisodeBatch(
        arrays=stack_arrays(arrays),
        start=Pose2D.create(start[:, 0], start[:, 1], start[:, 2]),
        goal=jnp.asarray(np.array([r[1] for r in rows], np.float32)),
        stop_radius=jnp.asarray(np.array([r[2] for r in rows], np.float32)),
        field=jnp.asarray(np.stack([r[3] for r in rows])),
        origin=jnp.asarray(np.stack([r[4] for r in rows])),
        geodesic=jnp.asarray(np.array([r[5] for r in rows], np.float32)),
    )


def _value(field: jax.Array, origin: jax.Array, p: jax.Array, grid_m: float = 0.25):
    """Geodesic metres from world point ``p`` [2] via the best nearby free grid point.

    The 4 surrounding grid points first (all within 0.36 m, closer than any point across a
    wall, which lies >= 2 agent radii + the wall away); a 4 x 4 window when none is free.
    """
    rows, cols = field.shape
    fc = (p[0] - origin[0]) / grid_m
    fr = (p[1] - origin[1]) / grid_m
    c0 = jnp.floor(fc).astype(jnp.int32)
    r0 = jnp.floor(fr).astype(jnp.int32)

    def best(dr, dc):
        rr = (r0 + dr).reshape(-1)
        cc = (c0 + dc).reshape(-1)
        ok = (rr >= 0) & (rr < rows) & (cc >= 0) & (cc < cols)
        f = field[jnp.clip(rr, 0, rows - 1), jnp.clip(cc, 0, cols - 1)]
        off = jnp.hypot(
            origin[0] + cc * grid_m - p[0],
            origin[1] + rr * grid_m - p[1],
        )
        return jnp.min(jnp.where(ok, f + off, jnp.inf))

    near = best(*jnp.meshgrid(jnp.arange(2), jnp.arange(2), indexing="ij"))
    wide = best(*jnp.meshgrid(jnp.arange(-1, 3), jnp.arange(-1, 3), indexing="ij"))
    return jnp.where(jnp.isfinite(near), near, wide)


def expert_action(
    arrays: SceneArrays,
    field: jax.Array,
    origin: jax.Array,
    goal: jax.Array,
    stop_radius: jax.Array,
    pose: Pose2D,
    config: sim_env.EnvConfig,
    turn_penalty_m: float,
) -> jax.Array:
    """The expert's action (int32) for one episode at ``pose`` (see the module docstring)."""
    p = jnp.stack([pose.x, pose.z])
    k = int(round(360.0 / config.turn_deg))
    js = jnp.arange(-(k - 1) // 2, k // 2 + 1)
    turn = jnp.float32(math.radians(config.turn_deg))
    th = pose.theta + js * turn
    d = jnp.stack([jnp.cos(th), jnp.sin(th)], -1)
    step = jnp.float32(config.step_m)
    ends = p[None] + step * d
    mids = p[None] + 0.5 * step * d
    hit = jax.vmap(lambda q: sim_env.collides(arrays, q[0], q[1], config))
    blocked = hit(mids) | hit(ends)
    val = jax.vmap(lambda q: _value(field, origin, q))(ends)
    cost = jnp.where(blocked, jnp.inf, val + turn_penalty_m * jnp.abs(js))
    j = js[jnp.argmin(cost)]
    a = jnp.where(j == 0, MOVE_AHEAD, jnp.where(j > 0, ROTATE_LEFT, ROTATE_RIGHT))
    a = jnp.where(jnp.isfinite(jnp.min(cost)), a, ROTATE_RIGHT)
    near = jnp.hypot(goal[0] - p[0], goal[1] - p[1]) <= stop_radius
    return jnp.where(near, DONE, a).astype(jnp.int32)


class Trajectories(NamedTuple):
    """A rollout's records ``[T, B, ...]`` and its episode outcomes ``[B]``."""

    depth: jax.Array  # uint8 [T, B, S, S]
    feat: jax.Array  # float32 [T, B, 3]
    prev: jax.Array  # int32 [T, B]
    blocked: jax.Array  # bool [T, B]
    label: jax.Array  # int32 [T, B] expert action
    valid: jax.Array  # bool [T, B]
    called_done: jax.Array  # bool [B]
    final_xz: jax.Array  # float32 [B, 2]
    path_m: jax.Array  # float32 [B]
    steps: jax.Array  # int32 [B]


@partial(jax.jit, static_argnames=("net", "env_cfg", "horizon", "greedy", "turn_penalty_m"))
def rollout(
    params,
    batch: EpisodeBatch,
    beta: jax.Array,
    key: jax.Array,
    *,
    net: PointNavConfig,
    env_cfg: sim_env.EnvConfig,
    horizon: int,
    greedy: bool,
    turn_penalty_m: float,
) -> Trajectories:
    """Roll ``B`` episodes for ``horizon`` steps (see the module docstring), one jit."""
    b = batch.goal.shape[0]
    state, obs = sim_env.reset_batch(batch.arrays, batch.start, env_cfg)
    act_net = jax.vmap(lambda h, d, f, p, bl: policy_step(params, net, h, d, f, p, bl))
    expert = jax.vmap(
        lambda ar, f, o, g, s, pose: expert_action(ar, f, o, g, s, pose, env_cfg, turn_penalty_m)
    )
    carry0 = (
        state,
        obs.depth,
        jnp.zeros((b, net.hidden), jnp.float32),
        jnp.full((b,), NUM_ACTIONS, jnp.int32),
        jnp.zeros((b,), jnp.bool_),
        jnp.zeros((b,), jnp.bool_),
        key,
    )

    def body(carry, _):
        st, depth, h, prev, blocked, ended, k = carry
        feat = jax.vmap(pointgoal_features)(st.pose, batch.goal[:, 0], batch.goal[:, 1])
        d01 = jax.vmap(lambda x: preprocess_depth(x, net))(depth)
        logits, h2 = act_net(h, d01, feat, prev, blocked)
        a_exp = expert(
            batch.arrays, batch.field, batch.origin, batch.goal, batch.stop_radius, st.pose
        )
        k, k1, k2 = jax.random.split(k, 3)
        if greedy:
            a_learn = jnp.argmax(logits, -1).astype(jnp.int32)
        else:
            a_learn = jax.random.categorical(k1, logits).astype(jnp.int32)
        use_exp = jax.random.uniform(k2, (b,)) < beta
        a = jnp.where(use_exp, a_exp, a_learn)
        a = jnp.where(ended, DONE, a)
        rec = (
            jnp.round(d01 * 255.0).astype(jnp.uint8),
            feat,
            prev,
            blocked,
            a_exp,
            ~ended,
        )
        st2, obs2 = sim_env.step_batch(batch.arrays, st, a, env_cfg)
        blocked2 = (a == MOVE_AHEAD) & ~st2.last_action_success
        ended2 = ended | (a == DONE)
        return (st2, obs2.depth, h2, a, blocked2, ended2, k), rec

    (st, *_rest), recs = jax.lax.scan(body, carry0, None, length=horizon)
    ended = _rest[4]
    return Trajectories(
        *recs,
        called_done=ended,
        final_xz=jnp.stack([st.pose.x, st.pose.z], -1),
        path_m=st.distance,
        steps=st.steps,
    )


def _outcomes(traj: Trajectories, batch: EpisodeBatch) -> dict:
    goal = np.asarray(batch.goal)
    fin = np.asarray(traj.final_xz)
    ne = np.hypot(*(fin - goal).T)
    done = np.asarray(traj.called_done)
    geo = np.asarray(batch.geodesic)
    pl = np.asarray(traj.path_m)
    sr = [metrics.is_success(d, e) for d, e in zip(done, ne, strict=True)]
    spl = [metrics.spl(s, g, p) for s, g, p in zip(sr, geo, pl, strict=True)]
    return {"sr": float(np.mean(sr)), "spl": float(np.mean(spl)), "ne": float(np.mean(ne))}


def val_batches(cfg: TrainConfig, scenes) -> list[EpisodeBatch]:
    """The fixed validation episodes (val-split scenes), in batches of ``cfg.batch``."""
    rng = np.random.default_rng([cfg.seed, 1])
    seeds = [VAL_SEED_BASE + i for i in range(cfg.val_scenes)]
    per = cfg.val_per_scene
    step = max(1, cfg.batch // per)
    return [
        episode_batch(seeds[i : i + step], per, rng, cfg, scenes)
        for i in range(0, len(seeds), step)
    ]


def evaluate(params, cfg: TrainConfig, batches: list[EpisodeBatch], expert: bool = False) -> dict:
    """Greedy policy (or the expert, ``expert=True``) on ``batches``: mean SR, SPL, NE."""
    env_cfg = cfg.env_config(cfg.val_max_steps)
    outs = []
    for i, b in enumerate(batches):
        traj = rollout(
            params,
            b,
            jnp.float32(1.0 if expert else 0.0),
            jax.random.key(i),
            net=cfg.network,
            env_cfg=env_cfg,
            horizon=cfg.val_max_steps,
            greedy=True,
            turn_penalty_m=cfg.turn_penalty_m,
        )
        outs.append(_outcomes(traj, b))
    return {k: float(np.mean([o[k] for o in outs])) for k in outs[0]}


class _Buffer:
    """The aggregated DAgger data: the newest ``capacity`` labelled episodes."""

    def __init__(self, capacity: int, horizon: int, size: int):
        self.depth = np.zeros((capacity, horizon, size, size), np.uint8)
        self.feat = np.zeros((capacity, horizon, 3), np.float32)
        self.prev = np.zeros((capacity, horizon), np.int8)
        self.blocked = np.zeros((capacity, horizon), bool)
        self.label = np.zeros((capacity, horizon), np.int8)
        self.valid = np.zeros((capacity, horizon), bool)
        self.count = 0  # episodes ever added
        self.capacity = capacity

    @property
    def size(self) -> int:
        return min(self.count, self.capacity)

    def add(self, traj: Trajectories) -> None:
        parts = [np.swapaxes(np.asarray(a), 0, 1) for a in traj[:6]]
        for i in range(parts[0].shape[0]):
            j = self.count % self.capacity
            for name, a in zip(
                ("depth", "feat", "prev", "blocked", "label", "valid"), parts, strict=True
            ):
                getattr(self, name)[j] = a[i]
            self.count += 1

    def sample(self, rng: np.random.Generator, n: int):
        idx = np.sort(rng.choice(self.size, size=min(n, self.size), replace=False))
        length = int(self.valid[idx].sum(1).max())
        # Two compiled shapes: half the horizon when every sampled episode fits in it.
        half = self.valid.shape[1] // 2
        length = half if length <= half else self.valid.shape[1]
        sl = (idx, slice(0, length))
        return (
            self.depth[sl],
            self.feat[sl],
            self.prev[sl].astype(np.int32),
            self.blocked[sl],
            self.label[sl].astype(np.int32),
            self.valid[sl],
        )

    def arrays(self) -> dict:
        n = self.size
        out = {
            k: getattr(self, k)[:n] for k in ("depth", "feat", "prev", "blocked", "label", "valid")
        }
        out["count"] = np.int64(self.count)
        return out

    def load(self, arrays) -> None:
        n = int(arrays["depth"].shape[0])
        for k in ("depth", "feat", "prev", "blocked", "label", "valid"):
            getattr(self, k)[:n] = arrays[k]
        self.count = int(arrays["count"])


def _loss(params, net: PointNavConfig, depth, feat, prev, blocked, label, valid):
    """Masked cross-entropy over ``[M, T]`` steps: every frame is encoded in one batched
    convolution, then the GRU runs over T (BPTT from a zero state)."""
    m, t = label.shape
    enc = jax.vmap(lambda d, f, p, b: encode(params, net, d, f, p, b))
    x = enc(
        depth.reshape(m * t, *depth.shape[2:]).astype(jnp.float32) / 255.0,
        feat.reshape(m * t, -1),
        prev.reshape(-1),
        blocked.reshape(-1),
    ).reshape(m, t, -1)

    def body(h, xt):
        logits, h = jax.vmap(lambda hh, xx: core(params, net, hh, xx))(h, xt)
        return h, logits

    h0 = jnp.zeros((m, net.hidden), jnp.float32)
    _, logits = jax.lax.scan(body, h0, jnp.swapaxes(x, 0, 1))
    logits = jnp.swapaxes(logits, 0, 1)
    ce = optax.softmax_cross_entropy_with_integer_labels(logits, label)
    acc = jnp.argmax(logits, -1) == label
    n = jnp.maximum(jnp.sum(valid), 1)
    return jnp.sum(ce * valid) / n, jnp.sum(acc * valid) / n


def _optimizer(cfg: TrainConfig):
    return optax.chain(optax.clip_by_global_norm(1.0), optax.adam(cfg.lr))


@partial(jax.jit, static_argnames=("net", "opt"))
def _update(params, opt_state, data, *, net, opt):
    (loss, acc), grads = jax.value_and_grad(_loss, has_aux=True)(params, net, *data)
    upd, opt_state = opt.update(grads, opt_state, params)
    return optax.apply_updates(params, upd), opt_state, loss, acc


def _atomic_bytes(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_bytes(data)
    tmp.replace(path)


def _npz_bytes(arrays: dict) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def _save_state(work: Path, cfg: TrainConfig, it: int, params, opt_state, buf, history, best):
    leaves = jax.tree_util.tree_leaves((params, opt_state))
    _atomic_bytes(work / "buffer.npz", _npz_bytes(buf.arrays()))
    _atomic_bytes(
        work / "state.npz", _npz_bytes({f"l{i:04d}": np.asarray(v) for i, v in enumerate(leaves)})
    )
    meta = {"config": cfg.to_dict(), "iteration": it, "history": history, "best": best}
    _atomic_bytes(work / "state.json", (json.dumps(meta, indent=1) + "\n").encode())


def _load_state(work: Path, cfg: TrainConfig, params, opt_state, buf):
    if not (work / "state.json").is_file():
        return None
    meta = json.loads((work / "state.json").read_text())
    # ``iters`` may grow between runs (extending one); everything else must match.
    # Runs from before house_style existed used the then-default "boxes" houses.
    old = {"house_style": "boxes", "init": None, **meta["config"], "iters": cfg.iters}
    same = old == json.loads(json.dumps(cfg.to_dict()))
    if not same:
        raise ValueError(f"{work} holds a run with another configuration; use another --work")
    treedef = jax.tree_util.tree_structure((params, opt_state))
    with np.load(work / "state.npz") as z:
        leaves = [jnp.asarray(z[f"l{i:04d}"]) for i in range(len(z.files))]
    params, opt_state = jax.tree_util.tree_unflatten(treedef, leaves)
    with np.load(work / "buffer.npz") as z:
        buf.load({k: z[k] for k in z.files})
    return meta["iteration"], params, opt_state, meta["history"], meta["best"]


def _plot(history: list[dict], expert: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x = [h["env_steps"] for h in history]
    fig, ax = plt.subplots(figsize=(6, 3.6), dpi=110)
    ax.plot(x, [100 * h["val_sr"] for h in history], "o-", label="PointNav val SR")
    ax.plot(x, [100 * h["val_spl"] for h in history], "s--", label="PointNav val SPL", alpha=0.7)
    if expert:
        ax.axhline(100 * expert["sr"], color="gray", ls=":", label="A* expert SR")
    ax.set_xlabel("environment steps (training rollouts)")
    ax.set_ylabel("%")
    ax.set_ylim(0, 105)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)
    ax.set_title("PointNav (BC + DAgger) on val point goals")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    _atomic_bytes(path, buf.getvalue())


def write_readme(out: Path, summary: dict) -> None:
    """``out/README.md`` from a training summary (every figure read from ``summary``)."""
    cfg, best, hist = summary["config"], summary["best"], summary["history"]
    net = cfg["network"]
    n_params, size_mb = 0, 0.0
    if (out / "params.npz").is_file():
        with np.load(out / "params.npz") as z:
            n_params = int(sum(z[k].size for k in z.files))
        size_mb = (out / "params.npz").stat().st_size / 2**20
    command = summary.get("command") or (
        "python -m spnav_jax.eval.pointnav_train --out spnav_jax/checkpoints/pointnav --seed 0"
    )
    lines = [
        "# PointNav checkpoint (BC + DAgger against an A* expert)",
        "",
        "A learned point-goal navigator: depth + GPS/compass goal (+ previous action, blocked",
        "flag) -> MoveAhead / RotateLeft / RotateRight / Done. Load it with",
        '`spnav_jax.eval.pointnav.PointNavNavigator.load("spnav_jax/checkpoints/pointnav")`.',
        "",
        "## Command",
        "",
        "```",
        command,
        "```",
        "",
        f"Seed {cfg['seed']}; every random draw is keyed by (seed, iteration), the training "
        "state is checkpointed atomically after each validation (outside git, `--work`) and "
        "the same command resumes. The whole configuration is in `training.json`.",
        "",
        "## Data",
        "",
        f"- Train: point-goal episodes in train-split scenes, seeds 0..{cfg['train_scenes'] - 1}"
        f" (the dataset's train range is [0, 1,000,000)), {cfg['batch']} episodes per "
        f"iteration from {cfg['scenes_per_iter']} scenes; geodesic start-goal distance "
        f"{cfg['min_geodesic_m']}-{cfg['max_geodesic_m']} m; {cfg['object_goal_frac']:.0%} of "
        "goals inside an object's footprint (SpON-like), the rest reachable floor points "
        "(SpAN-like).",
        f"- Val: {cfg['val_scenes'] * cfg['val_per_scene']} fixed episodes in val-split scenes "
        f"1,000,000..{1_000_000 + cfg['val_scenes'] - 1:,}, greedy policy, "
        f"{cfg['val_max_steps']} steps, success = Done within 1 m. Test seeds (>= 2,000,000) "
        "were never used.",
        f"- Houses: `generate_scene(seed, style={cfg.get('house_style', 'boxes')!r})`.",
        f"- Rendering: {cfg['image_size']} x {cfg['image_size']} depth from the dataset's "
        "camera (90 degree FOV, 1.5 m, 30 degree pitch); the navigator resizes any frame to "
        f"{net['input_size']} x {net['input_size']}.",
        "",
        "## Method",
        "",
        f"{cfg['bc_iters']} iterations of behaviour cloning (the expert drives), then DAgger "
        f"rounds of {cfg['round_iters']} iterations with beta = {cfg['betas']} (probability "
        "that the expert's action is executed; the learner's sampled action otherwise), "
        "beta = 0 after. Every visited state is labelled by the expert (greedy descent of the "
        "A* geodesic field of the 0.25 m navigation grid, with the simulator's collision "
        f"test); labelled episodes join a buffer of the newest {cfg['buffer_episodes']}; "
        f"{cfg['updates']} Adam steps (lr {cfg['lr']}) of masked cross-entropy per iteration "
        f"over {cfg['minibatch']} whole episodes (BPTT). Network: patch layers "
        f"{net['channels']} (patches {net['patches']}), dense {net['embed']}, GRU "
        f"{net['hidden']}; {n_params:,} parameters, params.npz {size_mb:.1f} MiB.",
        "",
        "## Metrics",
        "",
        f"- A* expert on the val episodes: SR {100 * best['expert']['sr']:.1f} %, SPL "
        f"{100 * best['expert']['spl']:.1f} % (it calls Done as soon as the goal is within its "
        "stop radius, so its path is never longer than the geodesic L).",
        "- Kept checkpoint (best val SR, so the val figure is optimistic: the best of "
        f"{len(hist)} validations on the same episodes): iteration {best.get('iteration')}, "
        f"{best.get('env_steps', 0):,} environment steps: val SR "
        f"{100 * best['val_sr']:.1f} %, SPL {100 * best.get('val_spl', 0):.1f} %, NE "
        f"{best.get('val_ne', float('nan')):.2f} m.",
    ]
    if best.get("init"):
        ini = best["init"]
        lines.insert(
            lines.index("## Metrics") - 1,
            f"\nFine-tuned from `{ini['path']}` (params {ini['params_sha256'][:12]}), not "
            "from a random initialisation.",
        )
        lines.append(
            f"- The initial checkpoint on the same val episodes, before fine-tuning: SR "
            f"{100 * ini['sr']:.1f} %, SPL {100 * ini['spl']:.1f} %, NE {ini['ne']:.2f} m."
        )
    if hist:
        last = hist[-1]
        lines.append(
            f"- Last validation: iteration {last['iteration']}, {last['env_steps']:,} steps, "
            f"SR {100 * last['val_sr']:.1f} %, SPL {100 * last['val_spl']:.1f} %, after "
            f"{last['wall_s'] / 60:.0f} min of wall time (the 2-core CPU, shared with other jobs)."
        )
    for style, v in summary.get("style_eval", {}).items():
        lines.append(
            f"- The same val point-goal recipe in `style={style!r}` houses (not in this run's "
            "training data): "
            f"SR {100 * v['sr']:.1f} %, SPL {100 * v['spl']:.1f} %, NE {v['ne']:.2f} m."
        )
    ev = summary.get("dataset_eval")
    if ev:
        lines += [
            "",
            f"On {ev['episodes']} generated SpON / SpAN episodes (`{ev.get('generate', '')}`, "
            f"{ev.get('house_style') or 'default'!r} houses: the dataset's own sampler, "
            "expert-verified; other episodes than the val point goals, in the same val scenes), "
            "driving to each episode's goal point (the oracle goal: a perfect pointer's), "
            "256 x 256 camera, 150 steps:",
            "",
            "| task | n | SR % | SPL % | NE m |",
            "|---|---|---|---|---|",
        ]
        for k in ("SpON", "SpAN", "Average"):
            a = ev[k]
            lines.append(
                f"| {k} | {a['n']} | {100 * a['sr']:.1f} | {100 * a['spl']:.1f} | {a['ne']:.2f} |"
            )
    lines += ["", "Curve: `val_curve.png` (val SR and SPL against training environment steps)."]
    if summary.get("notes"):
        lines += ["", "## Notes", "", *(f"- {n}" for n in summary["notes"])]
    _atomic_bytes(out / "README.md", ("\n".join(lines) + "\n").encode())


def train(cfg: TrainConfig, out: Path, work: Path, command: str = "") -> dict:
    """Run (or resume) training; returns the final summary (also ``out/training.json``)."""
    out, work = Path(out), Path(work)
    scenes = _Scenes(sim_env.EnvConfig().agent_radius_m, cfg.house_style)
    net = cfg.network
    opt = _optimizer(cfg)
    key = jax.random.key(cfg.seed)
    params = init_params(net, jax.random.fold_in(key, 0))
    init_digest = None
    if cfg.init is not None:
        from spnav_jax.eval.pointnav import load_checkpoint

        params, init_net, init_digest = load_checkpoint(cfg.init)
        if init_net != net:
            raise ValueError(
                f"--init {cfg.init}: its network {init_net} differs from the configured {net}"
            )
        log.info("initialised from %s (params %s)", cfg.init, init_digest[:12])
    opt_state = opt.init(params)
    buf = _Buffer(cfg.buffer_episodes, cfg.horizon, net.input_size)
    env_cfg = cfg.env_config(cfg.horizon)
    vals = val_batches(cfg, scenes)
    start_it, history, best = 0, [], {"val_sr": -1.0}
    resumed = _load_state(work, cfg, params, opt_state, buf)
    if resumed is not None:
        start_it, params, opt_state, history, best = resumed
        log.info("resumed at iteration %d (%d episodes in the buffer)", start_it, buf.size)
    if "expert" not in best:
        best["expert"] = evaluate(params, cfg, vals, expert=True)
        log.info("A* expert on val: %s", best["expert"])
    if init_digest is not None and "init" not in best:
        best["init"] = {"path": cfg.init, "params_sha256": init_digest}
        best["init"].update(evaluate(params, cfg, vals))
        log.info("the initial checkpoint on val: %s", best["init"])
    env_steps = history[-1]["env_steps"] if history else 0
    t0 = time.time()
    for it in range(start_it, cfg.iters):
        rng = np.random.default_rng([cfg.seed, 2, it])
        seeds = rng.integers(
            TRAIN_SEED_BASE, TRAIN_SEED_BASE + cfg.train_scenes, cfg.scenes_per_iter
        )
        batch = episode_batch(list(seeds), cfg.batch // cfg.scenes_per_iter, rng, cfg, scenes)
        beta = cfg.beta(it)
        traj = rollout(
            params,
            batch,
            jnp.float32(beta),
            jax.random.fold_in(key, 1_000_000 + it),
            net=net,
            env_cfg=env_cfg,
            horizon=cfg.horizon,
            greedy=False,
            turn_penalty_m=cfg.turn_penalty_m,
        )
        env_steps += int(np.asarray(traj.valid).sum())
        buf.add(traj)
        roll = _outcomes(traj, batch)
        losses = []
        for _ in range(cfg.updates):
            data = buf.sample(rng, cfg.minibatch)
            params, opt_state, loss, acc = _update(params, opt_state, data, net=net, opt=opt)
            losses.append((float(loss), float(acc)))
        loss, acc = np.mean(losses, axis=0)
        log.info(
            "it %d beta %.2f steps %d rollout SR %.2f loss %.3f acc %.3f (%.0f s)",
            it,
            beta,
            env_steps,
            roll["sr"],
            loss,
            acc,
            time.time() - t0,
        )
        if (it + 1) % cfg.val_every == 0 or it + 1 == cfg.iters:
            v = evaluate(params, cfg, vals)
            history.append(
                {
                    "iteration": it + 1,
                    "env_steps": env_steps,
                    "beta": beta,
                    "val_sr": v["sr"],
                    "val_spl": v["spl"],
                    "val_ne": v["ne"],
                    "loss": float(loss),
                    "accuracy": float(acc),
                    "wall_s": time.time() - t0,
                }
            )
            log.info("val it %d: SR %.3f SPL %.3f NE %.2f", it + 1, v["sr"], v["spl"], v["ne"])
            if v["sr"] >= best["val_sr"]:
                best.update(val_sr=v["sr"], val_spl=v["spl"], val_ne=v["ne"], iteration=it + 1)
                best["env_steps"] = env_steps
                best["params_sha256"] = save_checkpoint(out, params, net)
            _save_state(work, cfg, it + 1, params, opt_state, buf, history, best)
            _plot(history, best["expert"], out / "val_curve.png")
            summary = {
                "config": cfg.to_dict(),
                "command": command,
                "best": best,
                "history": history,
            }
            _atomic_bytes(out / "training.json", (json.dumps(summary, indent=1) + "\n").encode())
            write_readme(out, summary)
    summary = {"config": cfg.to_dict(), "command": command, "best": best, "history": history}
    if history:
        _plot(history, best["expert"], out / "val_curve.png")
    return summary


def evaluate_episodes(
    nav,
    episodes: list,
    camera: Camera | None = None,
    max_steps: int = 150,
    batch: int = 32,
    house_style: str | None = None,
) -> dict[str, metrics.Aggregate]:
    """A navigator on dataset :class:`~spnav_jax.data.episodes.Episode` records, driving to
    each episode's goal point (the oracle goal: what a perfect pointer would lift), at the
    runner's camera. Returns :func:`spnav_jax.eval.metrics.aggregate_by_task`.

    ``nav`` is any :class:`~spnav_jax.core.protocols.Navigator` that ignores ``NavObs.maps``;
    ``house_style``: the style the dataset was generated with (None: the simulator's default).
    """
    from spnav_jax.core.protocols import NavGoal, NavObs

    camera = camera or Camera.default()
    ecfg = sim_env.EnvConfig(camera=camera, max_steps=max_steps)
    cache: dict[int, object] = {}
    step = jax.jit(jax.vmap(nav.step))
    out = []
    for i in range(0, len(episodes), batch):
        chunk = list(episodes[i : i + batch])
        n = len(chunk)
        chunk += [chunk[-1]] * (batch - n)  # one compiled shape
        for e in chunk:
            if e.scene_seed not in cache:
                cache[e.scene_seed] = generate_scene(e.scene_seed, style=house_style).arrays
        arrays = stack_arrays([cache[e.scene_seed] for e in chunk])
        start = Pose2D.create(
            [e.start_x for e in chunk], [e.start_z for e in chunk], [e.start_theta for e in chunk]
        )
        goal = NavGoal(
            jnp.asarray([e.goal_x for e in chunk], jnp.float32),
            jnp.asarray([e.goal_z for e in chunk], jnp.float32),
            jnp.ones((batch,), jnp.bool_),
            jnp.zeros((batch,), jnp.int32),
        )
        keys = jax.random.split(jax.random.key(i), batch)
        ns = jax.vmap(nav.init)(goal, keys)
        state, obs = sim_env.reset_batch(arrays, start, ecfg)
        blocked = jnp.zeros((batch,), jnp.bool_)
        positions = [np.stack([np.asarray(state.pose.x), np.asarray(state.pose.z)], 1)]
        done = np.zeros(batch, bool)
        called = np.zeros(batch, bool)
        for _ in range(max_steps):
            a, ns, _ = step(ns, NavObs(state.pose, obs.depth, blocked, None))
            a = jnp.where(jnp.asarray(done), DONE, a)
            state, obs = sim_env.step_batch(arrays, state, a, ecfg)
            blocked = (a == MOVE_AHEAD) & ~state.last_action_success
            a_np = np.asarray(a)
            called |= (a_np == DONE) & ~done
            done |= (a_np == DONE) | (np.asarray(state.steps) >= max_steps)
            positions.append(np.stack([np.asarray(state.pose.x), np.asarray(state.pose.z)], 1))
            if done.all():
                break
        pos = np.stack(positions, 1)
        steps = np.asarray(state.steps)
        for j, e in enumerate(chunk[:n]):
            out.append(
                metrics.episode_metrics(
                    pos[j, : steps[j] + 1],
                    (e.goal_x, e.goal_z),
                    bool(called[j]),
                    e.geodesic_distance,
                    task="SpON" if e.kind == "object" else "SpAN",
                    episode_id=e.episode_id,
                    steps=int(steps[j]),
                )
            )
    return metrics.aggregate_by_task(out)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m spnav_jax.eval.pointnav_train",
        description="Train the PointNav navigator (BC + DAgger against an A* expert).",
    )
    p.add_argument("--out", required=True, help="checkpoint directory (best val SR is kept)")
    p.add_argument(
        "--work",
        default=None,
        help="training state for resuming (default: OUT/../.pointnav-work-seedN, outside git)",
    )
    p.add_argument("--seed", type=int, default=0)
    d = TrainConfig()
    for name in (
        "iters",
        "batch",
        "horizon",
        "train_scenes",
        "bc_iters",
        "round_iters",
        "updates",
        "minibatch",
        "val_every",
        "val_scenes",
        "buffer_episodes",
    ):
        p.add_argument(f"--{name.replace('_', '-')}", type=int, default=getattr(d, name))
    p.add_argument("--lr", type=float, default=d.lr)
    p.add_argument(
        "--init",
        default=None,
        help="fine-tune from this PointNav checkpoint directory (its network must match)",
    )
    p.add_argument("--hidden", type=int, default=d.network.hidden)
    p.add_argument(
        "--house-style",
        default=d.house_style,
        help="generate_scene style of the training and val houses (default: %(default)s)",
    )
    p.add_argument(
        "--eval-house-style",
        default=None,
        help="house style the --eval-dataset was generated with (default: the simulator's)",
    )
    p.add_argument(
        "--eval-dataset",
        default=None,
        help="after training, evaluate the best checkpoint on this generated dataset's "
        "episodes (oracle goal points, 256 x 256 camera, 150 steps)",
    )
    p.add_argument(
        "--eval-style",
        action="append",
        default=[],
        help="after training, evaluate the best checkpoint on the val point goals built in "
        "houses of this style (repeatable)",
    )
    p.add_argument("-v", "--verbose", action="store_true")
    return p


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(asctime)s %(levelname)s %(message)s",
    )
    cfg = TrainConfig(
        seed=args.seed,
        iters=args.iters,
        batch=args.batch,
        horizon=args.horizon,
        train_scenes=args.train_scenes,
        bc_iters=args.bc_iters,
        round_iters=args.round_iters,
        updates=args.updates,
        minibatch=args.minibatch,
        val_every=args.val_every,
        val_scenes=args.val_scenes,
        buffer_episodes=args.buffer_episodes,
        lr=args.lr,
        house_style=args.house_style,
        network=PointNavConfig(hidden=args.hidden),
        init=args.init,
    )
    out = Path(args.out)
    work = (
        Path(args.work)
        if args.work
        else Path.home() / ".cache" / "spnav" / f"pointnav-work-seed{args.seed}"
    )
    command = "python -m spnav_jax.eval.pointnav_train " + " ".join(
        argv if argv is not None else sys.argv[1:]
    )
    summary = train(cfg, out, work, command)
    if args.eval_style:
        from spnav_jax.eval.pointnav import load_checkpoint

        best_params = load_checkpoint(out)[0]
        summary["style_eval"] = {}
        for style in args.eval_style:
            other = dataclasses.replace(cfg, house_style=style)
            vals = val_batches(other, _Scenes(sim_env.EnvConfig().agent_radius_m, style))
            summary["style_eval"][style] = evaluate(best_params, other, vals)
        _atomic_bytes(out / "training.json", (json.dumps(summary, indent=1) + "\n").encode())
        write_readme(out, summary)
    if args.eval_dataset:
        from spnav_jax.data.io import load_episodes
        from spnav_jax.eval.pointnav import PointNavNavigator

        eps = load_episodes(args.eval_dataset)
        agg = evaluate_episodes(PointNavNavigator.load(out), eps, house_style=args.eval_house_style)
        manifest = json.loads((Path(args.eval_dataset) / "manifest.json").read_text())
        summary["dataset_eval"] = {
            "dataset": str(args.eval_dataset),
            "generate": (
                f"spnav dataset generate --out {args.eval_dataset} --split {manifest['split']} "
                f"--scenes {manifest['scenes']} --episodes {manifest['episodes']} "
                f"--qa {manifest['qa']} --seed {manifest['seed']}"
            ),
            "episodes": len(eps),
            "house_style": args.eval_house_style,
            **{k: v.to_dict() for k, v in agg.items()},
        }
        _atomic_bytes(out / "training.json", (json.dumps(summary, indent=1) + "\n").encode())
        write_readme(out, summary)
    best = {"best": summary["best"], "dataset_eval": summary.get("dataset_eval")}
    log.info("result: %s", json.dumps(best, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
