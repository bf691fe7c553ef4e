"""Dynamics: moves, turns, collisions, Done, vmap == loop, and depth fused into a map."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from spnav_jax import mapping
from spnav_jax.camera import Camera
from spnav_jax.core.actions import Action
from spnav_jax.geometry import Pose2D, cell_to_world
from spnav_jax.sim import env, navgrid
from spnav_jax.sim.houses import generate_scene
from spnav_jax.sim.scene import scene_arrays, stack_arrays

CAM = Camera.from_fov(32, 24, 90.0, 1.5, 30.0)
CFG = env.EnvConfig(camera=CAM, max_steps=50)


def _wall(lo, hi, iid):
    return {"min": lo, "max": hi, "instanceId": iid, "objectType": "Wall", "color": [0.8] * 3}


def _room():
    """A closed 4 x 4 m room centred on the origin, 0.1 m walls, a box at (1, 1)."""
    h = 2.6
    boxes = [
        _wall([-2.05, 0, -2.05], [-1.95, h, 2.05], 1),
        _wall([1.95, 0, -2.05], [2.05, h, 2.05], 2),
        _wall([-1.95, 0, -2.05], [1.95, h, -1.95], 3),
        _wall([-1.95, 0, 1.95], [1.95, h, 2.05], 4),
        {
            "min": [0.8, 0, 0.8],
            "max": [1.2, 0.5, 1.2],
            "instanceId": 5,
            "objectType": "Sofa",
            "color": [0.3, 0.3, 0.6],
        },
    ]
    return boxes, scene_arrays(boxes, 16)


def test_move_turn_and_collision_stops():
    _, arr = _room()
    state, obs = env.reset(arr, Pose2D.create(0.0, -1.0, 0.0), CFG)
    assert obs.depth.shape == (24, 32) and bool(state.last_action_success)
    xs = []
    for _ in range(12):
        state, _ = env.step(arr, state, Action.MOVE_AHEAD, CFG)
        xs.append((float(state.pose.x), bool(state.last_action_success)))
    moved = [x for x, ok in xs if ok]
    # moves in 0.25 m steps along +x until the disc would touch the wall face at x = 1.95
    np.testing.assert_allclose(moved, 0.25 * np.arange(1, len(moved) + 1), atol=1e-5)
    assert moved[-1] + 0.25 + CFG.agent_radius_m > 1.95 >= moved[-1] + CFG.agent_radius_m
    assert not xs[-1][1] and xs[-1][0] == pytest.approx(moved[-1])
    assert float(state.distance) == pytest.approx(0.25 * len(moved))
    assert int(state.steps) == 12
    state, _ = env.step(arr, state, Action.ROTATE_LEFT, CFG)
    assert float(state.pose.theta) == pytest.approx(math.radians(30), abs=1e-6)
    state, _ = env.step(arr, state, Action.ROTATE_RIGHT, CFG)
    state, _ = env.step(arr, state, Action.ROTATE_RIGHT, CFG)
    assert float(state.pose.theta) == pytest.approx(-math.radians(30), abs=1e-6)


def test_low_box_blocks_and_done_freezes():
    _, arr = _room()
    state, _ = env.reset(arr, Pose2D.create(1.0, 0.3, math.pi / 2), CFG)  # facing +z at the box
    state, _ = env.step(arr, state, Action.MOVE_AHEAD, CFG)  # (1.0, 0.55): 0.25 from the box
    assert bool(state.last_action_success)
    state, _ = env.step(arr, state, Action.MOVE_AHEAD, CFG)
    assert not bool(state.last_action_success)
    assert float(state.pose.z) == pytest.approx(0.55)
    state, _ = env.step(arr, state, 7, CFG)  # invalid action: no-op, unsuccessful
    assert not bool(state.last_action_success) and float(state.pose.z) == pytest.approx(0.55)
    state, _ = env.step(arr, state, Action.DONE, CFG)
    assert bool(state.done)
    frozen, _ = env.step(arr, state, Action.ROTATE_LEFT, CFG)
    for a, b in zip(
        jax.tree_util.tree_leaves(frozen), jax.tree_util.tree_leaves(state), strict=True
    ):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_max_steps_ends_episode():
    _, arr = _room()
    state, _ = env.reset(arr, Pose2D.create(0.0, 0.0, 0.0), CFG)
    for _ in range(CFG.max_steps - 1):
        state, _ = env.step(arr, state, Action.ROTATE_LEFT, CFG)
    assert not bool(state.done)
    state, _ = env.step(arr, state, Action.ROTATE_LEFT, CFG)
    assert bool(state.done) and int(state.steps) == CFG.max_steps


def test_collision_matches_navgrid_predicate():
    boxes, arr = _room()
    rng = np.random.default_rng(0)
    pts = rng.uniform(-2.2, 2.2, (200, 2))
    lo = np.array([b["min"] for b in boxes])
    hi = np.array([b["max"] for b in boxes])
    want = navgrid.blocked_xz(pts, lo, hi, CFG.agent_radius_m)
    got = jax.vmap(lambda p: env.collides(arr, p[0], p[1], CFG))(jnp.asarray(pts, jnp.float32))
    assert (np.asarray(got) == want).mean() > 0.99  # float32 vs float64 at the boundary


def test_vmapped_steps_equal_looped():
    scenes = [generate_scene(s, num_rooms=2) for s in (1, 2)]
    arrays = stack_arrays([s.arrays for s in scenes])
    starts = [navgrid.reachable_positions(s)[7] for s in scenes]
    poses = [Pose2D.create(p[0], p[1], t) for p, t in zip(starts, (0.0, 2.0), strict=True)]
    loop = [env.reset(s.arrays, p, CFG) for s, p in zip(scenes, poses, strict=True)]
    vstate = bstate = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *[lp[0] for lp in loop])
    actions = np.array([[0, 1], [0, 0], [2, 0], [0, 0]], np.int32)
    vstep = jax.vmap(env.step, in_axes=(0, 0, 0, None))
    for a in jnp.asarray(actions):
        vstate, vobs = vstep(arrays, vstate, a, CFG)
        bstate, bobs = env.step_batch(arrays, bstate, a, CFG)
        loop = [env.step(scenes[i].arrays, loop[i][0], a[i], CFG) for i in range(2)]
        for i in range(2):
            want = jax.tree_util.tree_leaves(loop[i])
            for got in ((vstate, vobs), (bstate, bobs)):
                for x, y in zip(jax.tree_util.tree_leaves(got), want, strict=True):
                    np.testing.assert_array_equal(np.asarray(x)[i], np.asarray(y))
    assert not np.all(np.asarray(bstate.pose.x) == [p.x for p in poses])  # somebody moved


def test_reset_batch_equals_reset():
    _, arr = _room()
    poses = Pose2D.create(jnp.array([0.0, -1.0]), jnp.array([0.5, 0.0]), jnp.array([0.3, 2.0]))
    keys = jax.random.split(jax.random.key(4), 2)
    bstate, bobs = env.reset_batch(arr, poses, CFG, keys)
    for i in range(2):
        s, o = env.reset(arr, jax.tree_util.tree_map(lambda x, i=i: x[i], poses), CFG, keys[i])
        for x, y in zip(
            jax.tree_util.tree_leaves((bstate, bobs)),
            jax.tree_util.tree_leaves((s, o)),
            strict=True,
        ):
            np.testing.assert_array_equal(np.asarray(x)[i], np.asarray(y))


def test_config_validation():
    with pytest.raises(ValueError, match="step_m"):
        env.EnvConfig(step_m=0.0)
    with pytest.raises(ValueError, match="turn_deg"):
        env.EnvConfig(turn_deg=0.0)
    assert hash(env.EnvConfig()) == hash(env.EnvConfig())
    with pytest.raises(TypeError, match="render_rgb"):
        env.EnvConfig(render_rgb=1)


def test_depth_only_steps_equal_coloured_ones():
    _, arr = _room()
    bare = env.EnvConfig(camera=CAM, max_steps=50, render_rgb=False)
    poses = Pose2D.create(jnp.array([-0.5, 0.5]), jnp.array([-0.5, 0.2]), jnp.array([0.0, 2.0]))
    s_full, o_full = env.reset_batch(arr, poses, CFG)
    s_bare, o_bare = env.reset_batch(arr, poses, bare)
    act = jnp.array([Action.MOVE_AHEAD, Action.ROTATE_LEFT], jnp.int32)
    (_, f), (_, b) = env.step_batch(arr, s_full, act, CFG), env.step_batch(arr, s_bare, act, bare)
    for full, plain in ((o_full, o_bare), (f, b)):
        np.testing.assert_array_equal(plain.depth, full.depth)
        np.testing.assert_array_equal(plain.instance, full.instance)
        assert not np.asarray(plain.rgb).any() and np.asarray(full.rgb).any()
    one = env.step(arr, jax.tree_util.tree_map(lambda x: x[0], s_bare), act[0], bare)[1]
    np.testing.assert_array_equal(one.depth, f.depth[0])


def test_rendered_depth_fused_puts_walls_in_the_right_cells():
    boxes, arr = _room()
    cam = Camera.from_fov(64, 48, 90.0, 1.5, 20.0)
    cfg = env.EnvConfig(camera=cam)
    config = mapping.MapConfig(size=96, resolution=0.05, max_depth_m=6.0)
    state = mapping.init(config)
    for theta in np.arange(0, 2 * np.pi, np.pi / 3):
        _, obs = env.reset(arr, Pose2D.create(-0.5, -0.5, theta), cfg)
        state = mapping.fuse(state, obs.depth, Pose2D.create(-0.5, -0.5, theta), cam, config)
    occ = np.asarray(mapping.obstacle(state, config))
    rows, cols = np.nonzero(occ)
    x, z = (np.asarray(v) for v in cell_to_world(rows, cols, config.origin_xz, config.resolution))
    lo = np.array([b["min"] for b in boxes])[:, [0, 2]]
    hi = np.array([b["max"] for b in boxes])[:, [0, 2]]
    d = np.min(
        np.hypot(
            np.maximum(np.maximum(lo[None, :, 0] - x[:, None], x[:, None] - hi[None, :, 0]), 0),
            np.maximum(np.maximum(lo[None, :, 1] - z[:, None], z[:, None] - hi[None, :, 1]), 0),
        ),
        axis=1,
    )
    assert len(d) > 200
    assert np.all(d <= 1.5 * config.resolution)  # every obstacle cell lies on a wall or the box
    # each wall got obstacle cells
    for b in boxes[:4]:
        inside = (x >= b["min"][0] - 0.08) & (x <= b["max"][0] + 0.08)
        inside &= (z >= b["min"][2] - 0.08) & (z <= b["max"][2] + 0.08)
        assert inside.sum() > 20
    # the floor in the middle of the room is free
    free = np.asarray(mapping.free(state, config))
    r, c = int((-0.5 - config.origin_xz[1]) / 0.05), int((0.5 - config.origin_xz[0]) / 0.05)
    assert free[r, c]
