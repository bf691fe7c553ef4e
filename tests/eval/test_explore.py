"""Exploration for goals out of view (spnav_jax.eval.explore) and the runner's re-pointing hook."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.ndimage as ndi
from hypothesis import given, settings
from hypothesis import strategies as st

from spnav_jax import mapping
from spnav_jax.camera import Camera
from spnav_jax.core.goals import PointResult
from spnav_jax.core.protocols import NavGoal, NavObs
from spnav_jax.data import generate as G
from spnav_jax.data.io import load_episodes
from spnav_jax.eikonal import distance_skfmm, distance_sweep
from spnav_jax.eval import agents, pointers, runner
from spnav_jax.eval.explore import (
    Explore,
    coarsen_all,
    coarsen_any,
    coarsen_max,
    frame_cells,
    frontier_mask,
    frontier_sources,
)
from spnav_jax.eval.navigators import MapToAction
from spnav_jax.geometry import Grid, Pose2D

MC = mapping.MapConfig(size=64, resolution=0.1)
CAM = Camera.from_fov(32, 32, 90.0, 1.5, 30.0)


def _nav(**kw) -> Explore:
    return Explore(**kw).bind_map(MC).bind_camera(CAM)


def _goal(x, z, valid=True):
    return NavGoal(jnp.float32(x), jnp.float32(z), jnp.bool_(valid), jnp.int32(0))


def _obs(maps, pose=(0.0, 0.0, 0.0), depth=None):
    d = jnp.full((32, 32), 2.0, jnp.float32) if depth is None else depth
    return NavObs(Pose2D(*(jnp.float32(v) for v in pose)), d, jnp.bool_(False), maps)


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_frontier_mask_matches_scipy(seed):
    rng = np.random.default_rng(seed)
    explored = ndi.binary_opening(rng.random((48, 48)) < 0.6)
    obstacle = rng.random((48, 48)) < 0.1
    trav = rng.random((48, 48)) < 0.9
    cross = ndi.generate_binary_structure(2, 1)
    cross[1, 1] = False  # neighbours only
    want = explored & ~obstacle & trav & ndi.binary_dilation(~explored, cross, border_value=0)
    got = np.asarray(frontier_mask(jnp.asarray(explored), jnp.asarray(obstacle), jnp.asarray(trav)))
    np.testing.assert_array_equal(got, want)


def test_coarsening_matches_block_reductions():
    rng = np.random.default_rng(0)
    m = rng.random((2, 12, 12)).astype(np.float32)
    b = m.reshape(2, 6, 2, 6, 2)
    np.testing.assert_array_equal(np.asarray(coarsen_max(jnp.asarray(m), 2)), b.max(axis=(2, 4)))
    mask = m > 0.3
    bm = mask.reshape(2, 6, 2, 6, 2)
    np.testing.assert_array_equal(np.asarray(coarsen_any(jnp.asarray(mask), 2)), bm.any((2, 4)))
    np.testing.assert_array_equal(np.asarray(coarsen_all(jnp.asarray(mask), 2)), bm.all((2, 4)))
    assert coarsen_any(jnp.asarray(mask), 1) is not None


def test_frontier_field_at_agent_is_min_of_offset_plus_geodesic_from_agent():
    """One solve from the offset frontier sources equals, at the agent, the solve *from the
    agent* (scikit-fmm, a reference we did not write) read at every frontier plus its offset."""
    rng = np.random.default_rng(3)
    trav = np.ones((48, 48), bool)
    trav[20, 5:44] = False  # a wall with a gap
    trav[20, 30:33] = True
    grid = Grid(48, 0.1, (0.0, 0.0))
    front = np.zeros((48, 48), bool)
    front[[5, 40, 44, 10], [40, 8, 40, 10]] = True
    value = rng.random((48, 48)).astype(np.float32)
    pose = Pose2D(jnp.float32(1.05), jnp.float32(3.05), jnp.float32(0.0))  # cell (30, 10)
    src, off = frontier_sources(jnp.asarray(front), jnp.asarray(value), pose, grid, 1.0, 3.0)
    src, off = np.asarray(src), np.asarray(off)
    assert src[10, 10] and not src[28, 10]  # 2.0 m and 0.2 m from the agent
    np.testing.assert_allclose(off, 3.0 * (1.0 - value), rtol=1e-6)
    field = np.asarray(distance_sweep(jnp.asarray(trav), jnp.asarray(src), 0.1, source_values=off))
    agent = np.zeros_like(trav)
    agent[30, 10] = True
    from_agent = distance_skfmm(trav, agent, 0.1)
    want = np.min(np.where(src, off + from_agent, np.inf))
    assert field[30, 10] == pytest.approx(want, abs=2e-3)


def test_frontier_sources_drop_cells_near_the_agent():
    grid = Grid(32, 0.1, (0.0, 0.0))
    front = jnp.ones((32, 32), bool)
    pose = Pose2D(jnp.float32(1.6), jnp.float32(1.6), jnp.float32(0.0))
    src, _ = frontier_sources(front, jnp.zeros((32, 32)), pose, grid, 1.0, 0.0)
    cells = grid.block(0, 0, 32)
    d = np.hypot(np.asarray(cells.x) - 1.6, np.asarray(cells.z) - 1.6)
    np.testing.assert_array_equal(np.asarray(src), d >= 1.0)


def test_frame_cells_are_the_lifted_depth_points():
    grid = Grid(64, 0.1, (-3.2, -3.2))
    depth = jnp.asarray(np.random.default_rng(1).uniform(0.5, 4.0, (32, 32)), jnp.float32)
    pose = Pose2D(jnp.float32(0.3), jnp.float32(-0.2), jnp.float32(0.7))
    got = np.asarray(frame_cells(depth, pose, CAM, grid, stride=1, max_depth_m=5.0))
    xyz, valid = pointers.lift_pixels(np.asarray(depth), CAM, (0.3, -0.2, 0.7))
    want = np.zeros((64, 64), bool)
    r = np.floor((xyz[..., 2] + 3.2) / 0.1).astype(int)
    c = np.floor((xyz[..., 0] + 3.2) / 0.1).astype(int)
    ok = valid & (r >= 0) & (r < 64) & (c >= 0) & (c < 64)
    want[r[ok], c[ok]] = True
    # XLA's fused multiply-add can move a point on a cell boundary by one cell
    assert np.sum(got ^ want) <= 0.05 * want.sum()
    assert ndi.binary_dilation(want).__and__(got).sum() == got.sum()


def test_observe_goal_hands_over_only_when_confident():
    nav = _nav(confidence_threshold=0.6)
    maps = mapping.init(MC)
    s = nav.init(_goal(0, 0, False), None)
    s1 = nav.observe_goal(s, _goal(1.0, 2.0), 0.4, 0.0, _obs(maps))
    assert bool(s1.searching)
    assert float(s1.best_confidence) == pytest.approx(0.4)
    seen = np.asarray(s1.value_weight) > 0
    assert seen.any() and not seen.all()
    np.testing.assert_allclose(np.asarray(s1.value)[seen], 0.4)
    assert np.all(np.asarray(s1.value)[~seen] == 0)
    s2 = nav.observe_goal(s1, _goal(1.0, 2.0, valid=False), 0.9, 0.0, _obs(maps))
    assert bool(s2.searching)  # an invalid lift is never handed over
    s3 = nav.observe_goal(s2, _goal(1.5, -2.0), 0.7, 0.0, _obs(maps))
    assert not bool(s3.searching)
    assert float(s3.inner.goal.x) == 1.5 and bool(s3.inner.goal.valid)
    # the reference counts at reference_weight
    s4 = nav.observe_goal(s, _goal(0, 0, False), 0.0, 1.0, _obs(maps))
    np.testing.assert_allclose(np.asarray(s4.value)[np.asarray(s4.value_weight) > 0], 0.5)


def test_explore_spins_first_then_heads_for_a_frontier_and_step_batch_equals_step():
    nav = _nav(spin_steps=2, value_weight_m=0.0, min_frontier_m=0.5)
    maps = mapping.init(MC)
    explored = np.zeros((64, 64), bool)
    explored[20:44, 20:44] = True  # a known free square round the agent, unknown outside
    maps = maps._replace(explored=jnp.asarray(explored))
    state = nav.init(_goal(0, 0, False), None)
    acts, states = [], []
    for _ in range(4):
        # heading +x (theta 0); the square's nearest frontier is 1.2 m away on every side
        a, state, info = jax.jit(nav.step)(state, _obs(maps))
        acts.append(int(a))
        states.append(state)
    assert acts[:2] == [1, 1]  # RotateLeft while spinning
    assert acts[2] in (0, 1, 2) and int(info.status) == 11
    batch = jax.tree.map(lambda *x: jnp.stack(x), states[1], states[1])
    obs = jax.tree.map(lambda *x: jnp.stack(x), _obs(maps), _obs(maps))
    ab, _, _ = jax.jit(nav.step_batch)(batch, obs)
    a1, _, _ = jax.jit(nav.step)(states[1], _obs(maps))
    assert list(np.asarray(ab)) == [int(a1), int(a1)]


def test_explore_calls_done_with_nothing_left_and_no_estimate():
    nav = _nav(spin_steps=0)
    maps = mapping.init(MC)._replace(explored=jnp.ones((64, 64), bool))  # all seen: no frontier
    state = nav.init(_goal(0, 0, False), None)
    a, state, info = jax.jit(nav.step)(state, _obs(maps))
    assert int(a) == 3 and int(info.status) == 12
    # ... but hands over its best estimate when it has one
    state = nav.init(_goal(0, 0, False), None)
    state = nav.observe_goal(state, _goal(1.0, 1.0), 0.2, 0.0, _obs(maps))
    a, state, _ = jax.jit(nav.step)(state, _obs(maps))
    assert int(a) != 3 and not bool(state.searching)


def test_map_to_action_repoint_fuses_valid_estimates():
    nav = MapToAction(repoint_every=3).bind_map(MC)
    maps = mapping.init(MC)
    s = nav.init(_goal(1.0, 1.0), None)
    s = nav.observe_goal(s, _goal(1.0, 1.0), 0.5, 0.0, _obs(maps))
    s = nav.observe_goal(s, _goal(4.0, 1.0), 1.0, 0.0, _obs(maps))
    s = nav.observe_goal(s, _goal(100.0, 100.0, valid=False), 1.0, 0.0, _obs(maps))
    assert float(s.goal.x) == pytest.approx(3.0) and float(s.goal.z) == pytest.approx(1.0)
    assert MapToAction().bind_map(MC).init(_goal(0, 0), None).belief is None
    with pytest.raises(ValueError, match="repoint_every"):
        MapToAction(repoint_every=-1)
    # "max": the most confident valid estimate, the earlier one on a tie, jittable
    nav = MapToAction(repoint_every=3, repoint_fusion="max").bind_map(MC)
    obs = jax.jit(nav.observe_goal)
    s = nav.init(_goal(0.0, 0.0, valid=False), None)
    s = obs(s, _goal(100.0, 100.0, valid=False), 1.0, 0.0, _obs(maps))
    assert not bool(s.goal.valid)  # nothing valid yet: unchanged
    s = obs(s, _goal(1.0, 1.0), 0.5, 0.0, _obs(maps))
    s = obs(s, _goal(4.0, 2.0), 0.9, 0.0, _obs(maps))
    s = obs(s, _goal(7.0, 7.0), 0.9, 0.0, _obs(maps))
    s = obs(s, _goal(9.0, 9.0), 0.2, 0.0, _obs(maps))
    assert bool(s.goal.valid) and (float(s.goal.x), float(s.goal.z)) == (4.0, 2.0)
    with pytest.raises(ValueError, match="repoint_fusion"):
        MapToAction(repoint_every=1, repoint_fusion="median")
    with pytest.raises(ValueError, match="downsample"):
        Explore(downsample=0)


def test_map_to_action_points_on_arrival_once_and_keeps_the_gated_estimate():
    nav = MapToAction(refine_radius_m=1.5, refine_gate_m=1.0).bind_map(MC)
    maps = mapping.init(MC)
    step = jax.jit(nav.step)
    s = nav.init(_goal(3.0, 0.0), None)
    assert not bool(s.point_due) and int(s.refines) == 1
    _, s, _ = step(s, _obs(maps, pose=(0.0, 0.0, 0.0)))  # 3 m away: not yet
    assert not bool(s.point_due)
    _, s, _ = step(s, _obs(maps, pose=(1.75, 0.0, 0.0)))  # 1.25 m: asks for a pointing
    assert bool(s.point_due)
    s = s._replace(plan=s.plan._replace(best_euclid=jnp.float32(0.4), stall=jnp.int32(7)))
    far = jax.jit(nav.observe_goal)(s, _goal(3.0, 2.5), 0.9, 0.0, _obs(maps))
    assert (float(far.goal.x), float(far.goal.z)) == (3.0, 0.0)  # beyond the gate: ignored
    assert not bool(far.point_due) and int(far.refines) == 0
    assert float(far.plan.best_euclid) == pytest.approx(0.4)
    near = nav.observe_goal(s, _goal(3.4, 0.5), 0.9, 0.0, _obs(maps))
    assert (float(near.goal.x), float(near.goal.z)) == pytest.approx((3.4, 0.5))
    assert float(near.plan.best_euclid) == np.inf and int(near.plan.stall) == 0
    invalid = nav.observe_goal(s, _goal(3.1, 0.0, valid=False), 0.9, 0.0, _obs(maps))
    assert (float(invalid.goal.x), bool(invalid.goal.valid)) == (3.0, True)
    _, again, _ = step(near, _obs(maps, pose=(2.5, 0.0, 0.0)))  # no pointing left
    assert not bool(again.point_due)
    # without a gate any valid estimate is taken; with two pointings the radius applies again
    two = MapToAction(refine_radius_m=1.5, refine_times=2).bind_map(MC)
    t = two.observe_goal(two.init(_goal(3.0, 0.0), None), _goal(9.0, 9.0), 0.1, 0.0, _obs(maps))
    assert (float(t.goal.x), int(t.refines)) == (9.0, 1)
    _, t, _ = jax.jit(two.step)(t, _obs(maps, pose=(8.0, 9.0, 0.0)))
    assert bool(t.point_due)
    assert MapToAction().bind_map(MC).init(_goal(0, 0), None).point_due is None
    for bad in (0.0, -1.0, float("nan"), True):
        with pytest.raises(ValueError, match="refine_radius_m"):
            MapToAction(refine_radius_m=bad)
        with pytest.raises(ValueError, match="refine_gate_m"):
            MapToAction(refine_radius_m=1.5, refine_gate_m=bad)
    with pytest.raises(ValueError, match="refine_times"):
        MapToAction(refine_radius_m=1.5, refine_times=0)
    with pytest.raises(ValueError, match="choose one"):
        MapToAction(refine_radius_m=1.5, repoint_every=5)
    with pytest.raises(ValueError, match="stop radius"):
        MapToAction(refine_radius_m=0.2).bind_map(MC)


def test_point_result_confidence_defaults_and_range():
    assert PointResult(np.zeros((1, 2))).confidence == 1.0
    assert PointResult.failed("not_found").confidence == 0.0
    assert PointResult(np.zeros((1, 2)), confidence=0.25).confidence == 0.25
    with pytest.raises(ValueError, match="confidence"):
        PointResult(np.zeros((1, 2)), confidence=1.5)
    assert pointers.view_confidence(0, (256, 256)) == 0.0
    assert pointers.view_confidence(30, (256, 256)) == pytest.approx(0.5)
    assert pointers.view_confidence(10**6, (96, 96)) == 1.0


@pytest.fixture(scope="module")
def hidden_episodes(tmp_path_factory):
    out = tmp_path_factory.mktemp("hidden-bench")
    G.generate(
        G.GenerationConfig(
            split="val", scenes=2, episodes=4, qa=0, seed=5, goal_visibility="hidden"
        ),
        out,
    )
    return load_episodes(out)


def test_runner_explore_finds_hidden_goals_that_point_once_cannot(hidden_episodes, small_run):
    eps = hidden_episodes
    table = {e.instruction: e.goal_description() for e in eps}

    def gt(instruction, categories=None):
        return table[instruction]

    cfg = dataclasses.replace(small_run, max_steps=120, threads=1)
    ptr = pointers.OraclePointer()
    once = runner.run_episodes(eps, agents.agent_spec("spnav"), gt, ptr, cfg)
    # nothing of a hidden goal is in the first frame: the oracle is not confident
    assert all(r.point.confidence < 0.5 for r in once)
    assert all("repoints" not in r.to_dict() for r in once)  # repoint_every == 0: unchanged
    ex = runner.run_episodes(eps, agents.agent_spec("explore"), gt, ptr, cfg)
    found = [r for r in ex if r.found_step is not None]
    assert len(found) >= len(eps) // 2
    assert sum(r.metrics.success for r in ex) >= max(
        len(eps) // 2, 1 + sum(r.metrics.success for r in once)
    )
    for r in ex:
        assert r.repoints[0].step == 0  # the first frame is handed over too
        d = r.to_dict()
        assert d["found_step"] == r.found_step and len(d["repoints"]) == len(r.repoints)
        steps = [p.step for p in r.repoints]
        assert steps == sorted(steps)
    # a different batch size gives the same trajectories
    ex2 = runner.run_episodes(
        eps, agents.agent_spec("explore"), gt, ptr, dataclasses.replace(cfg, batch_size=2)
    )
    assert [r.actions for r in ex] == [r.actions for r in ex2]


def test_a_pointers_val_threshold_becomes_the_explorers_hand_over():
    from spnav_jax.eval import agents

    class Calibrated:
        view_threshold = 0.42

    class Plain:
        pass

    spec = agents.agent_spec("explore")
    got = agents.with_pointer_threshold(spec, Calibrated())
    assert got.navigator.confidence_threshold == 0.42
    assert got.navigator.value_weight_m == spec.navigator.value_weight_m
    assert agents.with_pointer_threshold(spec, Plain()) is spec
    spnav = agents.agent_spec("spnav")  # no hand-over to set
    assert agents.with_pointer_threshold(spnav, Calibrated()) is spnav
