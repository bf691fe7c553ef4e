"""Map-to-Action planner: action rule, goal lifting, collisions, kinematic rollouts, batching."""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import assume, example, given, settings
from hypothesis import strategies as st

from spnav_jax import mapping
from spnav_jax import planner as pl
from spnav_jax.camera import Camera, point_to_pixel
from spnav_jax.geometry import Pose2D

RES = 0.05
SIZE = 96  # 4.8 m maps
MAPCFG = mapping.MapConfig(size=SIZE, resolution=RES, origin=(0.0, 0.0))
CFG = pl.PlannerConfig(map=MAPCFG)


# ----------------------------------------------------------------------------- helpers
def map_state_from_occupancy(occ: np.ndarray) -> mapping.MapState:
    """A fully explored MapState whose obstacles are exactly ``occ`` (no sensing involved)."""
    log_odds = np.where(occ, 3.0, -2.0).astype(np.float32)
    return mapping.MapState(jnp.asarray(log_odds), jnp.ones(occ.shape, jnp.bool_))


def cell_centre(r, c):
    return (c + 0.5) * RES, (r + 0.5) * RES


class KinematicSim:
    """Discrete actions on a known occupancy; a MoveAhead whose swept disk hits an obstacle of
    ``blocked`` (the true world, which may hold obstacles the map does not) does not move."""

    def __init__(self, blocked: np.ndarray, radius: float = 0.15):
        self.blocked = blocked
        self.radius = radius
        rr, cc = np.nonzero(blocked)
        self.obs = np.stack([(cc + 0.5) * RES, (rr + 0.5) * RES], axis=1)

    def free(self, x, z) -> bool:
        if not (0 <= x < SIZE * RES and 0 <= z < SIZE * RES):
            return False
        if len(self.obs) == 0:
            return True
        # Distance to obstacle cells as squares of side RES.
        dx = np.maximum(np.abs(self.obs[:, 0] - x) - RES / 2, 0)
        dz = np.maximum(np.abs(self.obs[:, 1] - z) - RES / 2, 0)
        return bool(np.min(dx * dx + dz * dz) > self.radius**2)

    def step(self, pose, action):
        x, z, th = pose
        if action == pl.ROTATE_LEFT:
            return (x, z, th + math.radians(30))
        if action == pl.ROTATE_RIGHT:
            return (x, z, th - math.radians(30))
        if action == pl.MOVE_AHEAD:
            nx, nz = x + 0.25 * math.cos(th), z + 0.25 * math.sin(th)
            for t in np.linspace(0.2, 1.0, 5):
                if not self.free(x + t * (nx - x), z + t * (nz - z)):
                    return pose
            return (nx, nz, th)
        return pose


def rollout(occ_map, occ_true, start, goal_xz, max_steps=200, config=CFG, sim_radius=0.15):
    sim = KinematicSim(occ_true, radius=sim_radius)
    ms = map_state_from_occupancy(occ_map)
    state = pl.init_planner(config)
    goal = pl.GoalPoint(
        jnp.float32(goal_xz[0]), jnp.float32(goal_xz[1]), jnp.bool_(True), jnp.int32(pl.GOAL_OK)
    )
    pose = start
    actions, infos = [], []
    for _ in range(max_steps):
        a, state, info = pl.plan_step_jit(state, ms, Pose2D.create(*pose), goal, config)
        a = int(a)
        actions.append(a)
        infos.append(info)
        if a == pl.DONE:
            break
        pose = sim.step(pose, a)
    return pose, actions, infos, state


def walls(*rects) -> np.ndarray:
    occ = np.zeros((SIZE, SIZE), bool)
    occ[:2], occ[-2:], occ[:, :2], occ[:, -2:] = True, True, True, True
    for r0, r1, c0, c1 in rects:
        occ[r0:r1, c0:c1] = True
    return occ


def assert_reached(pose, actions, infos, goal_xz):
    assert actions[-1] == pl.DONE, f"no Done within {len(actions)} steps"
    assert int(infos[-1].status) == pl.STATUS_REACHED
    d = math.hypot(pose[0] - goal_xz[0], pose[1] - goal_xz[1])
    assert d <= CFG.stop_radius_m + 1e-6 < 1.0


# ----------------------------------------------------------------------------- action rule
@pytest.mark.parametrize(
    "rel_deg, prev, expected",
    [
        (0.0, -1, pl.MOVE_AHEAD),
        (14.0, -1, pl.MOVE_AHEAD),
        (-14.0, -1, pl.MOVE_AHEAD),
        (16.0, -1, pl.ROTATE_LEFT),  # positive = waypoint to the left (theta CCW)
        (-16.0, -1, pl.ROTATE_RIGHT),
        (179.0, -1, pl.ROTATE_LEFT),  # the shorter way
        (181.0, -1, pl.ROTATE_RIGHT),  # wraps to -179: the shorter way is right
        (-270.0, -1, pl.ROTATE_LEFT),  # wraps to +90
        (-20.0, pl.ROTATE_LEFT, pl.MOVE_AHEAD),  # hysteresis: no immediate reversal
        (20.0, pl.ROTATE_RIGHT, pl.MOVE_AHEAD),
        (-40.0, pl.ROTATE_LEFT, pl.ROTATE_RIGHT),  # beyond one turn step: turn back
        (-20.0, pl.ROTATE_RIGHT, pl.ROTATE_RIGHT),
    ],
)
def test_action_rule_table(rel_deg, prev, expected):
    a = pl.action_rule(jnp.float32(math.radians(rel_deg)), jnp.int32(prev), CFG)
    assert int(a) == expected


@settings(max_examples=30, deadline=None)
@given(
    x=st.floats(-5, 5),
    z=st.floats(-5, 5),
    theta=st.floats(-7, 7),
    dx=st.floats(-3, 3),
    dz=st.floats(-3, 3),
    tol_deg=st.sampled_from([5.0, 15.0, 45.0]),
)
# A point straight behind: the bearing is exactly pi, which wraps to float32 -pi (CI found it).
@example(x=0.0, z=0.0, theta=0.0, dx=-1.0, dz=0.0, tol_deg=5.0)
def test_heading_action_is_eq8_towards_the_point(x, z, theta, dx, dz, tol_deg):
    assume(math.hypot(dx, dz) > 1e-2)
    pose = Pose2D.create(x, z, theta)
    goal = np.float32([x, z]) + np.float32([dx, dz])
    action, rel = pl.heading_action(pose, jnp.asarray(goal), math.radians(tol_deg))
    assert action.dtype == jnp.int32 and rel.dtype == jnp.float32
    # Reference in float64: the bearing minus the heading, wrapped the shorter way.
    ref = math.atan2(float(goal[1]) - np.float32(z), float(goal[0]) - np.float32(x))
    ref = (ref - float(np.float32(theta)) + math.pi) % (2 * math.pi) - math.pi
    # The range is [-pi, pi) in float32, where pi rounds up: float32 -pi lies below -math.pi.
    assert -np.float32(np.pi) <= np.float32(rel) < np.float32(np.pi)
    assert abs(math.remainder(float(rel) - ref, 2 * math.pi)) < 1e-4
    tol = math.radians(tol_deg)
    if abs(abs(ref) - tol) > 1e-3 and abs(ref) > 1e-3 and abs(abs(ref) - math.pi) > 1e-3:
        expected = (
            pl.MOVE_AHEAD if abs(ref) < tol else (pl.ROTATE_LEFT if ref > 0 else pl.ROTATE_RIGHT)
        )
        assert int(action) == expected
    # The planner's rule with no previous turn is the same eq. 8.
    cfg = dataclasses.replace(CFG, forward_tolerance_deg=tol_deg)
    if abs(abs(ref) - tol) > 1e-3 and abs(abs(ref) - math.pi) > 1e-3:
        assert int(pl.action_rule(rel, jnp.int32(-1), cfg)) == int(action)


def test_heading_action_broadcasts_over_a_batch():
    poses = Pose2D.create([0.0, 1.0, 2.0], [0.0, 0.0, 0.0], [0.0, math.pi / 2, math.pi])
    goals = jnp.asarray([[1.0, 1.0, 3.0], [0.0, 1.0, 0.0]])  # [2, B]
    action, rel = pl.heading_action(poses, goals, math.radians(15.0))
    assert action.shape == rel.shape == (3,)
    # ahead; ahead (the goal is at +z, the heading +z); behind (the shorter way is either)
    assert [int(a) for a in action[:2]] == [pl.MOVE_AHEAD, pl.MOVE_AHEAD]
    assert abs(abs(float(rel[2])) - math.pi) < 1e-5


def test_config_validation_and_hashable():
    assert hash(CFG) == hash(pl.PlannerConfig(map=MAPCFG))
    with pytest.raises(ValueError, match="downsample"):
        pl.PlannerConfig(map=MAPCFG, downsample=5)
    with pytest.raises(ValueError, match="stop_radius_m"):
        pl.PlannerConfig(map=MAPCFG, stop_radius_m=0.0)
    with pytest.raises(ValueError, match="snap_weight"):
        pl.PlannerConfig(map=MAPCFG, snap_weight=0.5)
    with pytest.raises(ValueError, match="stall_steps"):
        pl.PlannerConfig(map=MAPCFG, stall_steps=0)
    with pytest.raises(ValueError, match="fallback_radius_m"):
        pl.PlannerConfig(map=MAPCFG, fallback_radius_m=-0.1)


# ----------------------------------------------------------------------------- goal lifting
def test_goal_from_pixel_roundtrip_and_window():
    cam = Camera.from_fov(64, 48, 90.0, 1.5, pitch_deg=30.0)
    pose = Pose2D.create(1.0, 2.0, 0.7)
    world = np.array([2.0, 0.5, 0.3])  # an agent-frame point (forward, left, up)
    uv, depth_val = point_to_pixel(jnp.asarray(world), cam)
    u, v = float(uv[0]), float(uv[1])
    depth = np.full((48, 64), float(depth_val), np.float32)
    g = pl.goal_from_pixel(u, v, jnp.asarray(depth), cam, pose, MAPCFG)
    # Constant planar depth: the pixel itself lifts back onto the point's ray at that depth.
    c, s = math.cos(0.7), math.sin(0.7)
    ex, ez = 1.0 + c * world[0] - s * world[1], 2.0 + s * world[0] + c * world[1]
    assert bool(g.valid) and int(g.status) == pl.GOAL_OK
    assert abs(float(g.x) - ex) < 0.05 and abs(float(g.z) - ez) < 0.05
    # Invalid depth at the pixel: the nearest valid one in the window is used.
    hole = depth.copy()
    hole[int(v) - 1 : int(v) + 2, int(u) - 1 : int(u) + 2] = np.nan
    g2 = pl.goal_from_pixel(u, v, jnp.asarray(hole), cam, pose, MAPCFG)
    assert bool(g2.valid) and int(g2.status) == pl.GOAL_NEAREST_DEPTH
    assert abs(float(g2.x) - ex) < 0.3 and abs(float(g2.z) - ez) < 0.3
    # Nothing valid near: a status, not a point.
    g3 = pl.goal_from_pixel(u, v, jnp.zeros_like(jnp.asarray(depth)), cam, pose, MAPCFG)
    assert not bool(g3.valid) and int(g3.status) == pl.GOAL_NO_DEPTH
    g4 = pl.goal_from_pixel(-3.0, v, jnp.asarray(depth), cam, pose, MAPCFG)
    assert not bool(g4.valid) and int(g4.status) == pl.GOAL_OUTSIDE_IMAGE


# ----------------------------------------------------------------------------- rollouts
def test_rollout_corridor_with_turn():
    # An L-shaped corridor: go up the left side, then right along the top.
    occ = walls((20, SIZE, 24, SIZE))
    start, goal = (0.6, 4.2, math.radians(-90)), (4.0, 0.5)
    pose, actions, infos, _ = rollout(occ, occ, start, goal)
    assert_reached(pose, actions, infos, goal)


def test_rollout_doorway():
    occ = walls((46, 50, 0, 40), (46, 50, 56, SIZE))  # a wall with a 0.8 m door
    start, goal = (0.5, 4.2, 0.0), (4.2, 0.5)
    pose, actions, infos, _ = rollout(occ, occ, start, goal)
    assert_reached(pose, actions, infos, goal)
    # It crossed the wall through the door: never an over-turn of more than 180 degrees.
    turns = [a for a in actions if a in (pl.ROTATE_LEFT, pl.ROTATE_RIGHT)]
    runs = [len(list(g)) for _, g in __import__("itertools").groupby(turns)]
    assert max(runs) * 30 <= 180


def test_rollout_u_shaped_obstacle():
    # A U open away from the agent: the straight line leads into the pocket.
    occ = walls((30, 34, 28, 68), (30, 66, 28, 32), (30, 66, 64, 68))
    start, goal = (2.4, 0.6, math.radians(90)), (2.4, 4.2)
    pose, actions, infos, _ = rollout(occ, occ, start, goal)
    assert_reached(pose, actions, infos, goal)


def test_blocked_move_ahead_routes_around_unmapped_obstacle():
    empty = walls()
    # The true world holds a box straight between start and goal that the map does not show.
    truth = walls((36, 60, 40, 56))
    start, goal = (2.4, 0.8, math.radians(90)), (2.4, 4.0)
    pose, actions, infos, state = rollout(empty, truth, start, goal, max_steps=300)
    assert any(bool(i.collided) for i in infos), "the planner never noticed the block"
    assert bool(jnp.any(state.collision))
    assert_reached(pose, actions, infos, goal)


def test_goal_inside_obstacle_is_snapped():
    occ = walls((40, 56, 40, 56))  # a 0.8 m table; the goal is its centre
    start, goal = (0.6, 0.6, 0.0), (2.4, 2.4)
    pose, actions, infos, _ = rollout(occ, occ, start, goal)
    assert actions[-1] == pl.DONE
    assert int(infos[-1].status) in (pl.STATUS_REACHED, pl.STATUS_REACHED_NEAREST)
    # Not at stop_radius_m: on to the nearest reachable cell, 0.4 + 0.15 + ~a cell away.
    assert math.hypot(pose[0] - goal[0], pose[1] - goal[1]) < 0.7


def test_unreachable_and_invalid_goal_statuses():
    occ = walls((40, 44, 0, SIZE))  # a wall across the whole map
    ms = map_state_from_occupancy(occ)
    st = pl.init_planner(CFG)
    pose = Pose2D.create(2.4, 0.5, 0.0)
    goal = pl.GoalPoint(jnp.float32(2.4), jnp.float32(4.2), jnp.bool_(True), jnp.int32(0))
    a, _, info = pl.plan_step_jit(st, ms, pose, goal, CFG)
    assert int(a) == pl.DONE and int(info.status) == pl.STATUS_UNREACHABLE
    bad = goal._replace(valid=jnp.bool_(False), status=jnp.int32(pl.GOAL_NO_DEPTH))
    a, _, info = pl.plan_step_jit(st, ms, pose, bad, CFG)
    assert int(a) == pl.DONE and int(info.status) == pl.STATUS_INVALID_GOAL


def test_agent_inside_dilated_obstacle_is_not_trapped():
    occ = walls()
    occ[40:42, 40:56] = True
    ms = map_state_from_occupancy(occ)
    # The agent stands 0.1 m from the obstacle, i.e. inside its dilation by 0.18 m.
    pose = Pose2D.create(2.4, 1.95, math.radians(-90))
    goal = pl.GoalPoint(jnp.float32(2.4), jnp.float32(0.5), jnp.bool_(True), jnp.int32(0))
    a, _, info = pl.plan_step_jit(pl.init_planner(CFG), ms, pose, goal, CFG)
    assert int(info.status) == pl.STATUS_MOVING and int(a) == pl.MOVE_AHEAD


def test_downsampled_planning_reaches_goal():
    cfg = pl.PlannerConfig(map=MAPCFG, downsample=2)
    occ = walls((46, 50, 0, 40), (46, 50, 56, SIZE))
    start, goal = (0.5, 4.2, 0.0), (4.2, 0.5)
    pose, actions, infos, _ = rollout(occ, occ, start, goal, config=cfg)
    assert_reached(pose, actions, infos, goal)


# ----------------------------------------------------------------------------- batching
def _batch_inputs(b: int):
    rng = np.random.default_rng(0)
    occs = [walls((int(r), int(r) + 4, 0, 40 + int(c))) for r, c in rng.integers(20, 60, (b, 2))]
    ms = mapping.MapState(
        jnp.stack([map_state_from_occupancy(o).log_odds for o in occs]),
        jnp.ones((b, SIZE, SIZE), jnp.bool_),
    )
    poses = Pose2D.create(rng.uniform(0.5, 4.3, b), rng.uniform(0.3, 0.9, b), rng.uniform(-3, 3, b))
    goals = pl.GoalPoint(
        jnp.asarray(rng.uniform(0.5, 4.3, b), jnp.float32),
        jnp.asarray(rng.uniform(3.8, 4.4, b), jnp.float32),
        jnp.ones(b, jnp.bool_),
        jnp.zeros(b, jnp.int32),
    )
    states = jax.tree.map(lambda x: jnp.stack([x] * b), pl.init_planner(CFG))
    return states, ms, poses, goals


def test_batched_equals_looped_and_no_recompilation():
    b = 4
    states, ms, poses, goals = _batch_inputs(b)
    acts, new_states, infos = pl.plan_batch(states, ms, poses, goals, CFG)
    vm = jax.jit(jax.vmap(lambda s, m, p, g: pl.plan_step(s, m, p, g, CFG)))(
        states, ms, poses, goals
    )
    for i in range(b):
        one = lambda t, i=i: jax.tree.map(lambda x: x[i], t)  # noqa: E731
        a, s, info = pl.plan_step_jit(one(states), one(ms), one(poses), one(goals), CFG)
        assert int(a) == int(acts[i]) == int(vm[0][i])
        np.testing.assert_allclose(float(info.geodesic_m), float(infos.geodesic_m[i]), rtol=1e-6)
        np.testing.assert_array_equal(np.asarray(s.collision), np.asarray(new_states.collision[i]))
    n_batch, n_step = pl.plan_batch._cache_size(), pl.plan_step_jit._cache_size()
    # Another step with new values (same shapes) compiles nothing new.
    poses2 = poses._replace(theta=poses.theta + 0.3)
    pl.plan_batch(new_states, ms, poses2, goals, CFG)
    pl.plan_step_jit(one(new_states), one(ms), one(poses2), one(goals), CFG)
    assert pl.plan_batch._cache_size() == n_batch
    assert pl.plan_step_jit._cache_size() == n_step


def _fallback_lanes():
    """Five lanes (not a multiple of the eikonal group): the narrow-door lane needs the fallback
    radius, the sealed-corridor lane the collision-layer reset, one goal is invalid."""
    door = map_state_from_occupancy(walls((46, 50, 0, 45), (46, 50, 51, SIZE)))
    open_ = map_state_from_occupancy(walls())
    sealed = pl.init_planner(CFG)
    sealed = sealed._replace(collision=sealed.collision.at[40:44, :].set(True))
    fresh = pl.init_planner(CFG)
    lanes = [
        (fresh, door, (2.4, 1.0, 1.57), (2.4, 4.0, True)),
        (sealed, open_, (2.4, 1.0, 1.57), (2.4, 4.0, True)),
        (fresh, open_, (1.0, 1.0, 0.0), (3.0, 3.5, True)),
        (fresh, door, (1.0, 4.0, -1.57), (4.0, 0.5, True)),
        (fresh, open_, (1.0, 1.0, 0.0), (3.0, 3.5, False)),
    ]
    stack = lambda xs: jax.tree.map(lambda *a: jnp.stack(a), *xs)  # noqa: E731
    states = stack([ln[0] for ln in lanes])
    ms = stack([ln[1] for ln in lanes])
    poses = stack([Pose2D.create(*ln[2]) for ln in lanes])
    goals = stack(
        [
            pl.GoalPoint(jnp.float32(x), jnp.float32(z), jnp.bool_(v), jnp.int32(0))
            for x, z, v in (ln[3] for ln in lanes)
        ]
    )
    return lanes, states, ms, poses, goals


def test_batch_with_fallback_lanes_equals_looped():
    lanes, states, ms, poses, goals = _fallback_lanes()
    acts, new_states, infos = pl.plan_batch(states, ms, poses, goals, CFG)
    for i, (lane_state, m, pose, (x, z, v)) in enumerate(lanes):
        g = pl.GoalPoint(jnp.float32(x), jnp.float32(z), jnp.bool_(v), jnp.int32(0))
        a, s, info = pl.plan_step_jit(lane_state, m, Pose2D.create(*pose), g, CFG)
        assert int(a) == int(acts[i]) and int(info.status) == int(infos.status[i])
        np.testing.assert_array_equal(float(info.geodesic_m), float(infos.geodesic_m[i]))
        np.testing.assert_array_equal(np.asarray(s.collision), np.asarray(new_states.collision[i]))
    assert np.isfinite(np.asarray(infos.geodesic_m[:4])).all()  # fallbacks found the ways
    assert not bool(jnp.any(new_states.collision[1]))
    assert int(infos.status[4]) == pl.STATUS_INVALID_GOAL
    # A second step in place: the lanes whose grids did not change reuse their fields.
    acts2, states2, infos2 = pl.plan_batch(new_states, ms, poses, goals, CFG)
    assert bool(jnp.any(infos2.reused))
    one = lambda t, i: jax.tree.map(lambda x: x[i], t)  # noqa: E731
    for i in range(len(lanes)):
        a, st, info = pl.plan_step_jit(
            one(new_states, i), one(ms, i), one(poses, i), one(goals, i), CFG
        )
        assert int(a) == int(acts2[i]) and bool(info.reused) == bool(infos2.reused[i])
        np.testing.assert_array_equal(float(info.geodesic_m), float(infos2.geodesic_m[i]))
        np.testing.assert_array_equal(np.asarray(st.field), np.asarray(states2.field[i]))


def test_numba_eikonal_plans_as_the_jax_sweep():
    """PlannerConfig(eikonal="numba") (what "auto" is here): the host kernel through a
    callback, in the main solves and the fallback replans, gives the sweep's actions, statuses
    and fields (float32)."""
    numba_cfg = dataclasses.replace(CFG, eikonal="numba")
    sweep_cfg = dataclasses.replace(CFG, eikonal="sweep")
    assert pl._solver(CFG.eikonal) is pl.distance_numba  # "auto" on this CPU, with numba
    lanes, states, ms, poses, goals = _fallback_lanes()
    want = pl.plan_batch(states, ms, poses, goals, sweep_cfg)
    got = pl.plan_batch(states, ms, poses, goals, numba_cfg)
    np.testing.assert_array_equal(np.asarray(want[0]), np.asarray(got[0]))
    np.testing.assert_array_equal(np.asarray(want[2].status), np.asarray(got[2].status))
    np.testing.assert_allclose(
        np.asarray(want[2].geodesic_m), np.asarray(got[2].geodesic_m), rtol=1e-5
    )
    fin = np.isfinite(np.asarray(want[1].field))
    np.testing.assert_array_equal(np.isfinite(np.asarray(got[1].field)), fin)
    np.testing.assert_allclose(
        np.asarray(got[1].field)[fin], np.asarray(want[1].field)[fin], rtol=1e-5, atol=1e-6
    )
    one = lambda t, i: jax.tree.map(lambda x: x[i], t)  # noqa: E731
    a, _, info = pl.plan_step_jit(
        one(states, 0), one(ms, 0), one(poses, 0), one(goals, 0), numba_cfg
    )
    assert int(a) == int(want[0][0]) and int(info.status) == int(want[2].status[0])
    with pytest.raises(ValueError, match="eikonal"):
        pl.PlannerConfig(map=MAPCFG, eikonal="fmm")


def test_field_reuse_is_exact_and_only_when_nothing_changed():
    # The U-shaped-obstacle rollout with and without field reuse: identical actions and infos.
    occ = walls((30, 34, 20, 76), (34, 60, 20, 24), (34, 60, 72, 76))
    start, goal = (2.4, 0.6, math.radians(90)), (2.4, 4.0)
    no_reuse = dataclasses.replace(CFG, reuse_field=False)
    pose_a, acts_a, infos_a, _ = rollout(occ, occ, start, goal)
    pose_b, acts_b, infos_b, _ = rollout(occ, occ, start, goal, config=no_reuse)
    assert acts_a == acts_b and pose_a == pose_b
    for x, y in zip(infos_a, infos_b, strict=True):
        assert float(x.geodesic_m) == float(y.geodesic_m) and int(x.status) == int(y.status)
    reused = [bool(i.reused) for i in infos_a]
    assert not reused[0] and any(reused) and not any(bool(i.reused) for i in infos_b)
    # A turn in place on an unchanged map reuses; a new obstacle, or a new goal, does not.
    ms = map_state_from_occupancy(occ)
    g = pl.GoalPoint(jnp.float32(goal[0]), jnp.float32(goal[1]), jnp.bool_(True), jnp.int32(0))
    _, st, i0 = pl.plan_step_jit(pl.init_planner(CFG), ms, Pose2D.create(*start), g, CFG)
    turned = Pose2D.create(start[0], start[1], start[2] + 0.5)
    _, st1, i1 = pl.plan_step_jit(st, ms, turned, g, CFG)
    assert not bool(i0.reused) and bool(i1.reused)
    np.testing.assert_array_equal(np.asarray(st1.field), np.asarray(st.field))
    blocked = map_state_from_occupancy(walls((30, 34, 20, 76), (70, 74, 0, 40)))
    assert not bool(pl.plan_step_jit(st1, blocked, turned, g, CFG)[2].reused)
    g2 = g._replace(x=jnp.float32(1.0))
    assert not bool(pl.plan_step_jit(st1, ms, turned, g2, CFG)[2].reused)


def test_planner_traversable_matches_scipy_disk_dilation():
    from scipy import ndimage

    rng = np.random.default_rng(5)
    occ = rng.random((SIZE, SIZE)) < 0.03
    occ[0, :5] = occ[-1, -3:] = occ[:, 0] = True  # touching the borders
    ms = map_state_from_occupancy(occ)
    explored = rng.random((SIZE, SIZE)) < 0.8
    ms = ms._replace(explored=jnp.asarray(explored))
    obstacle = np.asarray(mapping.obstacle(ms, MAPCFG))
    for radius in (0.0, 0.05, 0.18, 0.3):
        r = int(np.ceil(radius / MAPCFG.resolution - 1e-9))
        d = np.arange(-r, r + 1)
        disk = (d[:, None] ** 2 + d[None, :] ** 2) <= r * r
        blocked = ndimage.binary_dilation(obstacle, structure=disk) if r else obstacle
        for unknown_free in (True, False):
            cfg = pl.PlannerConfig(map=MAPCFG, agent_radius_m=radius, unknown_is_free=unknown_free)
            ref = ~blocked & (True if unknown_free else explored)
            np.testing.assert_array_equal(
                np.asarray(
                    mapping.traversable(
                        ms, cfg.map, cfg.agent_radius_m, unknown_is_free=cfg.unknown_is_free
                    )
                ),
                ref,
            )


# ----------------------------------------------------------------------------- regressions
def test_default_radius_keeps_open_a_door_a_sim_agent_fits():
    # A 0.40 m door (8 cells): a 0.18 m disc passes (0.2 m to each jamb). Dilating by
    # ceil(0.18 / 0.05) = 4 cells closed it (the old default); the default 0.15 m keeps it open.
    occ = walls((46, 50, 0, 44), (46, 50, 52, SIZE))
    start, goal = (2.4, 1.0, math.radians(90)), (2.4, 4.0)
    ms = map_state_from_occupancy(occ)
    g = pl.GoalPoint(jnp.float32(goal[0]), jnp.float32(goal[1]), jnp.bool_(True), jnp.int32(0))
    old = pl.PlannerConfig(map=MAPCFG, agent_radius_m=0.18, fallback_radius_m=None)
    _, _, info = pl.plan_step_jit(pl.init_planner(old), ms, Pose2D.create(*start), g, old)
    assert int(info.status) == pl.STATUS_UNREACHABLE
    pose, _, infos, _ = rollout(occ, occ, start, goal, max_steps=60, sim_radius=0.18)
    assert int(infos[-1].status) == pl.STATUS_REACHED
    assert math.hypot(pose[0] - goal[0], pose[1] - goal[1]) <= CFG.stop_radius_m


def test_snapped_goal_goes_to_the_free_side_nearest_the_goal_point():
    # A 1.8 x 1.3 m bed; the goal (a pillow) lies 0.05 m inside its far edge. The near side's
    # free cells are ~1.4 m from the goal: with path length and goal distance weighed 1:1 the
    # agent stopped there (a miss); snap_weight makes it walk around to the far side.
    occ = walls((30, 56, 30, 66))
    start, goal = (2.4, 0.6, math.radians(90)), (2.4, 2.75)
    pose, actions, infos, _ = rollout(occ, occ, start, goal)
    assert actions[-1] == pl.DONE
    # The far side, half a metre at most from the goal point (a hit): the snapped stop radius
    # or, where the agent's disc keeps it farther, the nearest reachable cell.
    assert int(infos[-1].status) in (pl.STATUS_REACHED, pl.STATUS_REACHED_NEAREST)
    assert math.hypot(pose[0] - goal[0], pose[1] - goal[1]) <= 0.5
    one = pl.PlannerConfig(map=MAPCFG, snap_weight=1.0)
    pose1, actions1, infos1, _ = rollout(occ, occ, start, goal, config=one)
    assert int(infos1[-1].status) == pl.STATUS_REACHED_NEAREST
    assert math.hypot(pose1[0] - goal[0], pose1[1] - goal[1]) > 1.0


def test_no_progress_near_goal_ends_with_reached_nearest():
    # The goal sits on a table the map does not show: blocked moves, turns and moves back
    # around it never get within stop_radius; the no-progress rule stops within 1.0 m.
    empty = walls()
    truth = walls((36, 60, 36, 60))
    start, goal = (2.4, 0.8, math.radians(90)), (2.4, 2.4)
    pose, actions, infos, state = rollout(empty, truth, start, goal, max_steps=150)
    assert actions[-1] == pl.DONE and int(infos[-1].status) == pl.STATUS_REACHED_NEAREST
    assert math.hypot(pose[0] - goal[0], pose[1] - goal[1]) <= CFG.stall_radius_m + 1e-6
    assert int(state.stall) >= CFG.stall_steps
    never = pl.PlannerConfig(map=MAPCFG, stall_steps=10_000)
    _, actions_n, _, _ = rollout(empty, truth, start, goal, max_steps=150, config=never)
    assert actions_n[-1] != pl.DONE, "the no-progress case should cycle without the rule"


def test_stall_counter_resets_on_progress():
    ms = map_state_from_occupancy(walls())
    goal = pl.GoalPoint(jnp.float32(2.4), jnp.float32(4.0), jnp.bool_(True), jnp.int32(0))
    st = pl.init_planner(CFG)
    _, st, _ = pl.plan_step_jit(st, ms, Pose2D.create(2.4, 1.0, 0.0), goal, CFG)
    assert int(st.stall) == 0 and abs(float(st.best_euclid) - 3.0) < 1e-5
    _, st, _ = pl.plan_step_jit(st, ms, Pose2D.create(2.4, 1.05, 0.0), goal, CFG)
    assert int(st.stall) == 1  # 0.05 m < progress_m
    _, st, _ = pl.plan_step_jit(st, ms, Pose2D.create(2.4, 1.25, 0.0), goal, CFG)
    assert int(st.stall) == 0 and abs(float(st.best_euclid) - 2.75) < 1e-5


def test_unreachable_goal_replans_with_the_fallback_radius():
    # A 0.30 m door (6 cells) is closed at the 0.15 m dilation; a 0.12 m agent fits through.
    occ = walls((46, 50, 0, 45), (46, 50, 51, SIZE))
    start, goal = (2.4, 1.0, math.radians(90)), (2.4, 4.0)
    ms = map_state_from_occupancy(occ)
    g = pl.GoalPoint(jnp.float32(goal[0]), jnp.float32(goal[1]), jnp.bool_(True), jnp.int32(0))
    none = pl.PlannerConfig(map=MAPCFG, fallback_radius_m=None)
    _, _, info = pl.plan_step_jit(pl.init_planner(none), ms, Pose2D.create(*start), g, none)
    assert int(info.status) == pl.STATUS_UNREACHABLE
    pose, _, infos, _ = rollout(occ, occ, start, goal, max_steps=60, sim_radius=0.12)
    assert int(infos[-1].status) == pl.STATUS_REACHED
    assert math.hypot(pose[0] - goal[0], pose[1] - goal[1]) <= CFG.stop_radius_m


def test_collision_layer_that_seals_the_only_way_is_forgotten():
    # Failed-MoveAhead patches across the whole corridor (the map shows it open): rather than
    # UNREACHABLE, the planner clears the layer and plans through.
    ms = map_state_from_occupancy(walls())
    st = pl.init_planner(CFG)
    st = st._replace(collision=st.collision.at[40:44, :].set(True))
    pose = Pose2D.create(2.4, 1.0, math.radians(90))
    goal = pl.GoalPoint(jnp.float32(2.4), jnp.float32(4.0), jnp.bool_(True), jnp.int32(0))
    none = pl.PlannerConfig(map=MAPCFG, fallback_radius_m=None)
    _, kept, info = pl.plan_step_jit(st, ms, pose, goal, none)
    assert int(info.status) == pl.STATUS_UNREACHABLE and bool(jnp.any(kept.collision))
    a, new, info = pl.plan_step_jit(st, ms, pose, goal, CFG)
    assert int(info.status) == pl.STATUS_MOVING and int(a) == pl.MOVE_AHEAD
    assert not bool(jnp.any(new.collision))
    np.testing.assert_allclose(float(info.geodesic_m), 3.0, atol=0.1)
