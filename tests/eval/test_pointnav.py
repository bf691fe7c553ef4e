"""The PointNav navigator (protocol, pytree / hashing, checkpoint I/O, batching) and the pieces
of its trainer that define what it learns (the JAX expert, the value field, the schedule)."""

import dataclasses
import math
import os
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from spnav_jax.core.actions import DONE, NUM_ACTIONS
from spnav_jax.core.protocols import NavGoal, Navigator, NavObs
from spnav_jax.eval import pointnav as pn
from spnav_jax.eval import pointnav_train as T
from spnav_jax.geometry import Pose2D
from spnav_jax.sim import env as sim_env
from spnav_jax.sim import navgrid

SMALL = pn.PointNavConfig(input_size=32, channels=(8, 8), patches=(4, 2), embed=32, hidden=16)


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory):
    d = tmp_path_factory.mktemp("pointnav")
    params = pn.init_params(SMALL, jax.random.key(3))
    pn.save_checkpoint(d, params, SMALL)
    return d, params


def _goal(x=1.0, z=0.5, valid=True):
    return NavGoal(jnp.float32(x), jnp.float32(z), jnp.bool_(valid), jnp.int32(0))


def _obs(depth, x=0.0, z=0.0, th=0.0, blocked=False):
    return NavObs(
        Pose2D.create(x, z, th), jnp.asarray(depth, jnp.float32), jnp.bool_(blocked), None
    )


def test_checkpoint_round_trip_and_identity(ckpt):
    d, params = ckpt
    a = pn.PointNavNavigator.load(d)
    b = pn.PointNavNavigator.load(d / "params.npz")
    assert isinstance(a, Navigator) and a.name == "pointnav"
    assert a.config == SMALL
    for x, y in zip(
        jax.tree_util.tree_leaves(params), jax.tree_util.tree_leaves(a.params), strict=True
    ):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert a == b and hash(a) == hash(b) and a.digest == pn.params_digest(params)
    other = pn.PointNavNavigator(pn.init_params(SMALL, jax.random.key(4)), SMALL, "x")
    assert other != a
    assert pn.PointNavNavigator.load(d, sample=True) != a


def test_bad_checkpoints_are_named(tmp_path, ckpt):
    with pytest.raises(FileNotFoundError, match="params.npz"):
        pn.load_checkpoint(tmp_path)
    d, params = ckpt
    bad = tmp_path / "bad"
    pn.save_checkpoint(bad, params, SMALL)
    cfg = (bad / "config.json").read_text().replace('"hidden": 16', '"hidden": 8')
    (bad / "config.json").write_text(cfg)
    with pytest.raises(ValueError, match="shapes"):
        pn.load_checkpoint(bad)
    with pytest.raises(ValueError, match="depth"):
        pn.preprocess_depth(jnp.zeros((4, 4, 1)), SMALL)
    with pytest.raises(ValueError, match="multiple"):
        pn.PointNavConfig(input_size=60)


def test_step_is_jittable_and_vmaps_like_a_loop(ckpt):
    nav = pn.PointNavNavigator.load(ckpt[0])
    rng = np.random.default_rng(0)
    depths = rng.uniform(0.3, 4.0, (3, 48, 48)).astype(np.float32)
    goals = NavGoal(
        jnp.array([1.0, -2.0, 0.5]),
        jnp.array([0.5, 1.0, -3.0]),
        jnp.array([True, True, False]),
        jnp.zeros(3, jnp.int32),
    )
    keys = jax.random.split(jax.random.key(0), 3)
    states = jax.vmap(nav.init)(goals, keys)
    obs = NavObs(
        Pose2D.create([0.0, 1.0, 2.0], [0.0, 0.5, 1.0], [0.0, 1.0, -2.0]),
        jnp.asarray(depths),
        jnp.array([False, True, False]),
        None,
    )
    step = jax.jit(jax.vmap(nav.step))
    acts, states2, info = step(states, obs)
    assert acts.dtype == jnp.int32 and acts.shape == (3,)
    assert int(acts[2]) == DONE  # invalid goal
    np.testing.assert_allclose(np.asarray(info.probs).sum(-1), 1.0, rtol=1e-5)
    for i in range(3):
        s_i = jax.tree_util.tree_map(lambda a, i=i: a[i], states)
        o_i = NavObs(
            jax.tree_util.tree_map(lambda a, i=i: a[i], obs.pose),
            obs.depth[i],
            obs.blocked[i],
            None,
        )
        a_i, s2_i, _ = jax.jit(nav.step)(s_i, o_i)
        assert int(a_i) == int(acts[i])
        np.testing.assert_allclose(s2_i.hidden, states2.hidden[i], atol=1e-5)
    assert np.array_equal(np.asarray(states2.prev_action), np.asarray(acts))
    # The navigator is a pytree whose one leaf-holding field is params: jit can take it as an
    # argument (params traced), or close over it (static, hashed by digest).
    leaves = jax.tree_util.tree_leaves(nav)
    assert len(leaves) == len(jax.tree_util.tree_leaves(nav.params))
    a2, *_ = jax.jit(lambda n, s, o: jax.vmap(n.step)(s, o))(nav, states, obs)
    np.testing.assert_array_equal(np.asarray(a2), np.asarray(acts))


def test_sampling_navigator_is_seeded(ckpt):
    nav = pn.PointNavNavigator.load(ckpt[0], sample=True)
    depth = np.full((32, 32), 2.0, np.float32)
    runs = []
    for _ in range(2):
        s = nav.init(_goal(), jax.random.key(7))
        seq = []
        for _ in range(6):
            a, s, _ = jax.jit(nav.step)(s, _obs(depth))
            seq.append(int(a))
        runs.append(seq)
    assert runs[0] == runs[1]
    assert all(0 <= a < NUM_ACTIONS for a in runs[0])


def test_depth_resize_matches_the_low_resolution_render():
    # A 4x upsampled (nearest) frame resizes back to exactly the original's pixel centres.
    rng = np.random.default_rng(1)
    lo = rng.uniform(0.2, 6.0, (32, 32)).astype(np.float32)
    hi = np.kron(lo, np.ones((4, 4), np.float32))
    a = pn.preprocess_depth(jnp.asarray(lo), SMALL)
    b = pn.preprocess_depth(jnp.asarray(hi), SMALL)
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert float(a.max()) == 1.0  # clipped at max_depth_m
    q = np.asarray(a) * 255  # quantised to the trainer's uint8 storage
    np.testing.assert_allclose(q, np.round(q), atol=1e-3)


def test_depth_holes_are_filled_from_their_neighbours_and_the_policy_stays_finite(ckpt):
    """The noisy track's NaN dropouts (4 x 4 blocks), 0 returns and infs: filled, never NaN."""
    ramp = np.linspace(0.5, 4.0, 128, dtype=np.float32)
    depth = np.tile(ramp[:, None], (1, 128))  # a smooth frame: depth grows down the rows
    holed = depth.copy()
    holed[8:12, 20:24] = np.nan
    holed[40:44, 60:64] = 0.0
    holed[90, 5] = np.inf
    filled = np.asarray(pn.fill_depth_holes(jnp.asarray(holed), SMALL.max_depth_m))
    assert np.isfinite(filled).all()
    np.testing.assert_allclose(filled, depth, atol=4 * (ramp[1] - ramp[0]) + 1e-6)
    none = np.full((16, 16), np.nan, np.float32)  # nothing to fill from: far
    assert (np.asarray(pn.fill_depth_holes(jnp.asarray(none), 5.0)) == 5.0).all()
    a = np.asarray(pn.preprocess_depth(jnp.asarray(holed), SMALL))
    b = np.asarray(pn.preprocess_depth(jnp.asarray(depth), SMALL))
    assert np.isfinite(a).all() and np.abs(a - b).max() <= 2 / 255 + 1e-6
    nav = pn.PointNavNavigator.load(ckpt[0])
    s = nav.init(_goal(), jax.random.key(0))
    a1, s1, _ = jax.jit(nav.step)(s, _obs(holed))
    floats = [x for x in jax.tree_util.tree_leaves(s1) if jnp.issubdtype(x.dtype, jnp.floating)]
    assert floats and all(np.isfinite(np.asarray(x)).all() for x in floats)
    assert 0 <= int(a1) < NUM_ACTIONS


def test_pointgoal_features_follow_the_gps_compass_convention():
    f = pn.pointgoal_features(Pose2D.create(1.0, 1.0, math.pi / 2), 1.0, 3.0)  # 2 m straight ahead
    np.testing.assert_allclose(np.asarray(f), [math.log1p(2.0), 1.0, 0.0], atol=1e-6)
    f = pn.pointgoal_features(Pose2D.create(0.0, 0.0, 0.0), 0.0, 1.0)  # to the left
    np.testing.assert_allclose(np.asarray(f), [math.log1p(1.0), 0.0, 1.0], atol=1e-6)


@pytest.fixture(scope="module")
def scene_ep():
    scenes = T._Scenes(sim_env.EnvConfig().agent_radius_m)
    cfg = T.TrainConfig()
    batch = T.episode_batch([5, 6], 2, np.random.default_rng(0), cfg, scenes)
    return scenes, cfg, batch


def test_value_field_equals_navgrid_geodesics(scene_ep):
    scenes, _, batch = scene_ep
    ctx = scenes(5)
    goal = np.asarray(batch.goal[0], np.float64)
    rng = np.random.default_rng(2)
    value = jax.jit(T._value)
    for p in ctx.points[rng.integers(len(ctx.points), size=8)]:
        # At grid points the value is the graph distance to snap(goal) (A* via navgrid).
        want = navgrid.geodesic_distance(ctx.grid, p, goal)
        r0, c0 = navgrid.snap(ctx.grid, goal)
        want -= float(np.hypot(*(goal - ctx.grid.xz(r0, c0))))
        got = float(value(batch.field[0], batch.origin[0], jnp.asarray(p, jnp.float32)))
        assert got == pytest.approx(want, abs=1e-4)


def test_expert_reaches_its_goals_in_the_simulator(scene_ep):
    _, cfg, batch = scene_ep
    ecfg = cfg.env_config(200)
    expert = jax.jit(lambda *a: T.expert_action(*a, ecfg, cfg.turn_penalty_m))
    for i in range(batch.goal.shape[0]):
        arrays = jax.tree_util.tree_map(lambda a, i=i: a[i], batch.arrays)
        pose = jax.tree_util.tree_map(lambda a, i=i: a[i], batch.start)
        state, _ = sim_env.reset(arrays, pose, ecfg)
        for _ in range(120):
            a = expert(
                arrays,
                batch.field[i],
                batch.origin[i],
                batch.goal[i],
                batch.stop_radius[i],
                state.pose,
            )
            state, _ = sim_env.step(arrays, state, a, ecfg)
            if int(a) == DONE:
                break
        assert int(a) == DONE
        ne = math.hypot(
            float(state.pose.x - batch.goal[i, 0]), float(state.pose.z - batch.goal[i, 1])
        )
        assert ne <= float(batch.stop_radius[i]) + 1e-6 < 1.0


def test_train_config_schedule_and_splits():
    cfg = T.TrainConfig(bc_iters=2, round_iters=3, betas=(0.5, 0.2))
    assert [cfg.beta(i) for i in range(10)] == [1, 1, 0.5, 0.5, 0.5, 0.2, 0.2, 0.2, 0, 0]
    with pytest.raises(ValueError, match="train_scenes"):
        T.TrainConfig(train_scenes=1_000_001)
    with pytest.raises(ValueError, match="multiple"):
        T.TrainConfig(batch=30, scenes_per_iter=8)


def test_buffer_keeps_the_newest_episodes():
    buf = T._Buffer(capacity=3, horizon=4, size=2)
    for k in range(2):
        traj = T.Trajectories(
            depth=np.full((4, 2, 2, 2), k, np.uint8),
            feat=np.zeros((4, 2, 3), np.float32),
            prev=np.zeros((4, 2), np.int32),
            blocked=np.zeros((4, 2), bool),
            label=np.full((4, 2), k, np.int32),
            valid=np.arange(4)[:, None] < np.array([[1, 2]]),
            called_done=None,
            final_xz=None,
            path_m=None,
            steps=None,
        )
        buf.add(traj)
    assert buf.size == 3 and buf.count == 4
    assert sorted(buf.label[:, 0].tolist()) == [0, 1, 1]  # the first episode was overwritten
    d, f, p, b, y, m = buf.sample(np.random.default_rng(0), 3)
    assert d.shape[:2] == (3, 2)  # every sampled episode fits half the horizon


def test_committed_checkpoint_loads_and_is_small():
    d = pn.DEFAULT_CHECKPOINT
    if not (d / "params.npz").is_file():
        pytest.skip("no committed PointNav checkpoint")
    assert os.path.getsize(d / "params.npz") <= 10 * 2**20
    nav = pn.PointNavNavigator.load()
    a, _, _ = jax.jit(nav.step)(
        nav.init(_goal(), jax.random.key(0)), _obs(np.full((256, 256), 2.0))
    )
    assert 0 <= int(a) < NUM_ACTIONS
    assert Path(d / "README.md").is_file()


class _DoneAfter:
    """A map-free navigator that turns left ``k`` times, then calls Done."""

    name = "done-after"

    def __init__(self, k: int):
        self.k = k

    def init(self, goal, key):
        return jnp.int32(0)

    def step(self, state, obs):
        a = jnp.where(state >= self.k, DONE, 1).astype(jnp.int32)
        return a, state + 1, ()


def test_evaluate_episodes_scores_with_the_metrics(scene_ep):
    from spnav_jax.camera import Camera
    from spnav_jax.data.episodes import Episode

    scenes, _, _ = scene_ep
    p = scenes(5).points[0]
    eps = [
        Episode(
            episode_id=f"e{i}",
            split="val",
            scene_seed=5,
            start_x=float(p[0]),
            start_z=float(p[1]),
            start_theta=0.0,
            instruction="go",
            kind=kind,
            target_type=None,
            relation="near",
            reference_type="Sofa",
            target_instance=-1,
            reference_instance=1,
            goal_text="x",
            goal_x=float(p[0]) + off,
            goal_z=float(p[1]),
            geodesic_distance=off,
            has_distractor=False,
            expert_actions=(3,),
        )
        for i, (kind, off) in enumerate([("area", 0.5), ("object", 2.0), ("area", 0.9)])
    ]
    cam = Camera.from_fov(16, 16, 90.0, 1.5, 30.0)
    agg = T.evaluate_episodes(_DoneAfter(2), eps, camera=cam, max_steps=10, batch=2)
    assert agg["SpAN"].n == 2 and agg["SpON"].n == 1
    assert agg["SpAN"].sr == 1.0 and agg["SpON"].sr == 0.0  # 0.5 and 0.9 m in, 2 m out
    assert agg["SpON"].ne == pytest.approx(2.0, abs=1e-5)
    assert agg["SpAN"].pl == 0.0 and agg["SpAN"].spl == 1.0  # rotations only: P = 0 <= L


def test_training_fine_tunes_from_a_checkpoint_and_records_it(tmp_path, ckpt):
    d, params = ckpt
    cfg = T.TrainConfig(
        iters=1,
        batch=2,
        scenes_per_iter=1,
        horizon=3,
        image_size=32,
        bc_iters=0,
        updates=1,
        minibatch=1,
        val_every=1,
        val_scenes=1,
        val_per_scene=1,
        val_max_steps=3,
        buffer_episodes=4,
        network=SMALL,
        init=str(d),
    )
    summary = T.train(cfg, tmp_path / "out", tmp_path / "work")
    ini = summary["best"]["init"]
    assert ini["params_sha256"] == pn.params_digest(params) and 0.0 <= ini["sr"] <= 1.0
    assert summary["config"]["init"] == str(d)
    assert "Fine-tuned from" in (tmp_path / "out" / "README.md").read_text()
    other = pn.PointNavConfig(input_size=32, channels=(8, 8), patches=(4, 2), embed=32, hidden=8)
    with pytest.raises(ValueError, match="differs"):
        T.train(dataclasses.replace(cfg, network=other), tmp_path / "o2", tmp_path / "w2")
