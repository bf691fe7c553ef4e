import dataclasses
import math

import numpy as np
import pytest

from spnav_jax.core.actions import Action
from spnav_jax.core.goals import GoalDescription, PointResult
from spnav_jax.eval import agents, pointers, runner
from spnav_jax.sim.scene import generate_scene


def _gt_reasoner(episodes):
    """Answers each instruction with its episode's ground-truth goal description."""
    table = {e.instruction: e.goal_description() for e in episodes}
    return lambda instruction, categories=None: table[instruction]


def test_spnav_oracle_reaches_goals_and_metrics_are_consistent(tiny_episodes, small_run):
    res = runner.run_episodes(
        tiny_episodes,
        agents.agent_spec("spnav"),
        _gt_reasoner(tiny_episodes),
        pointers.OraclePointer(),
        small_run,
    )
    assert [r.metrics.episode_id for r in res] == [e.episode_id for e in tiny_episodes]
    assert sum(r.metrics.success for r in res) >= 3
    for r, e in zip(res, tiny_episodes, strict=True):
        m = r.metrics
        assert m.task == ("SpON" if e.kind == "object" else "SpAN")
        assert len(r.positions) == m.steps + 1 == len(r.actions) + 1
        np.testing.assert_allclose(r.positions[0], [e.start_x, e.start_z], atol=1e-5)
        # Moves are 0.25 m or blocked (0); PL is their sum.
        steps = np.hypot(*np.diff(r.positions, axis=0).T)
        assert np.all((np.abs(steps) < 1e-4) | (np.abs(steps - 0.25) < 1e-4))
        assert m.pl == pytest.approx(steps.sum())
        assert m.called_done == (r.actions[-1] == Action.DONE)
        assert m.shortest_path_m == pytest.approx(e.geodesic_distance)


def test_deterministic_and_batch_independent(tiny_episodes, small_run):
    spec = agents.agent_spec("random")
    ptr = pointers.OraclePointer()
    gt = _gt_reasoner(tiny_episodes)
    a = runner.run_episodes(tiny_episodes, spec, gt, ptr, small_run)
    b = runner.run_episodes(tiny_episodes, spec, gt, ptr, small_run)
    assert [r.actions for r in a] == [r.actions for r in b]
    # The same episodes in one padded batch of 4 (other lanes, another compaction path).
    c = runner.run_episodes(
        tiny_episodes, spec, gt, ptr, dataclasses.replace(small_run, batch_size=4)
    )
    assert [r.actions for r in a] == [r.actions for r in c]
    for x, y in zip(a, c, strict=True):
        np.testing.assert_allclose(x.positions, y.positions, atol=1e-5)


def test_lane_groups_on_threads_give_the_same_results(tiny_episodes, small_run):
    """Batches split into lane groups, each stepped by its own thread (two groups of two, and
    a third thread with nothing left to do), equal the single-threaded run for SpNav."""
    spec = agents.agent_spec("spnav")
    ptr = pointers.OraclePointer()
    gt = _gt_reasoner(tiny_episodes)
    one = dataclasses.replace(small_run, batch_size=4, threads=1)
    assert one.lane_groups() == 1
    a = runner.run_episodes(tiny_episodes, spec, gt, ptr, one)
    seen = []
    for threads in (2, 3):
        cfg = dataclasses.replace(one, threads=threads)
        assert cfg.lane_groups() == threads
        b = runner.run_episodes(tiny_episodes, spec, gt, ptr, cfg, on_episode=seen.append)
        assert [r.metrics.episode_id for r in b] == [r.metrics.episode_id for r in a]
        assert [r.actions for r in a] == [r.actions for r in b]
        for x, y in zip(a, b, strict=True):
            np.testing.assert_array_equal(x.positions, y.positions)
            assert x.metrics == y.metrics
    assert sum(seen) == 2 * len(tiny_episodes)
    # The default: one group per core while each keeps min_bucket lanes.
    assert dataclasses.replace(small_run, batch_size=4, min_bucket=4).lane_groups() == 1
    with pytest.raises(ValueError, match="threads"):
        dataclasses.replace(small_run, threads=0)


def test_no_recompilation_across_batches(tiny_episodes, small_run):
    spec = agents.agent_spec("direct-and-avoid")
    ptr = pointers.OraclePointer()
    gt = _gt_reasoner(tiny_episodes)
    runner.run_episodes(tiny_episodes[:3], spec, gt, ptr, small_run)
    before = runner._step._cache_size()
    # Two more batches (the second padded) over other episodes: nothing new to compile.
    runner.run_episodes(tiny_episodes[::-1] + tiny_episodes[:2], spec, gt, ptr, small_run)
    assert runner._step._cache_size() == before


def test_plain_pointer_and_failed_pointer(tiny_episodes, small_run):
    calls = []

    def centre(rgb, goal):  # a plain two-argument Pointer
        calls.append((rgb.shape, goal.text))
        return PointResult(np.array([[rgb.shape[1] / 2, rgb.shape[0] * 0.9]]))

    spec = agents.agent_spec("no-reasoning")
    eps = tiny_episodes[:2]
    res = runner.run_episodes(eps, spec, None, centre, small_run)
    assert [c[1] for c in calls] == [e.instruction for e in eps]  # w/o reasoning: raw text
    assert all(c[0] == (96, 96, 3) for c in calls)
    assert all(r.goal_xz is not None for r in res)

    def nothing(rgb, goal):
        return PointResult.failed("not_found")

    res = runner.run_episodes(eps, spec, None, nothing, small_run)
    for r in res:
        assert r.actions == (Action.DONE,) and r.goal_xz is None and not r.metrics.success


def test_the_navigator_lifts_the_goal_pixel_not_the_answer(tiny_episodes, small_run):
    """A pointer whose answer is the frame's corner but whose ``goal_uv`` is the oracle's pixel
    drives exactly as the oracle does; the record keeps both pixels."""
    oracle = pointers.OraclePointer()

    def split(rgb, goal, *, context):
        res = oracle(rgb, goal, context=context)
        if not res.ok:
            return res
        return PointResult(
            np.array([[0.5, 0.5]]), confidence=res.confidence, goal_uv=res.points_uv[0]
        )

    spec, gt = agents.agent_spec("spnav"), _gt_reasoner(tiny_episodes)
    split.needs_context = True
    want = runner.run_episodes(tiny_episodes, spec, gt, oracle, small_run)
    got = runner.run_episodes(tiny_episodes, spec, gt, split, small_run)
    for a, b in zip(want, got, strict=True):
        assert a.actions == b.actions and a.goal_xz == b.goal_xz
        if b.point.ok:
            d = b.to_dict()
            assert d["point_uv"] == [[0.5, 0.5]]
            assert d["goal_uv"] == a.to_dict()["point_uv"][0]
    assert a.to_dict()["goal_uv"] is None


def test_point_result_goal_uv_is_checked():
    res = PointResult(np.array([[1.0, 2.0]]), goal_uv=(3, 4))
    assert res.goal_uv.dtype == np.float32
    np.testing.assert_array_equal(res.goal_pixel, [3.0, 4.0])
    np.testing.assert_array_equal(PointResult(np.array([[1.0, 2.0]])).goal_pixel, [1.0, 2.0])
    for bad in ((1.0,), (1.0, float("nan")), np.zeros((2, 2))):
        with pytest.raises(ValueError, match="goal_uv must be 2 finite numbers"):
            PointResult(np.array([[1.0, 2.0]]), goal_uv=bad)
    with pytest.raises(ValueError, match="has no goal_uv"):
        PointResult(np.zeros((0, 2)), "not_found", goal_uv=(1.0, 2.0))
    with pytest.raises(ValueError, match="has no goal pixel"):
        _ = PointResult.failed("not_found").goal_pixel


def test_reasoner_mistake_counts(tiny_episodes, small_run):
    wrong = lambda instruction, categories=None: GoalDescription("object", "Toilet", None, None)  # noqa: E731
    res = runner.run_episodes(
        tiny_episodes[:2],
        agents.agent_spec("spnav"),
        wrong,
        pointers.ParsedOraclePointer(),
        small_run,
    )
    assert all(r.point.status == "not_found" for r in res)


def test_scene_too_large_for_map(tiny_episodes, small_run):
    small_map = dataclasses.replace(small_run, map_size=32)
    with pytest.raises(ValueError, match="map"):
        runner.run_episodes(
            tiny_episodes[:1],
            agents.agent_spec("random"),
            _gt_reasoner(tiny_episodes),
            pointers.OraclePointer(),
            small_map,
            scene_loader=generate_scene,
        )


def test_compaction_buckets():
    assert runner._buckets(16, 4) == [16, 12, 8, 6, 4]
    assert runner._buckets(32, 4) == [32, 24, 16, 12, 8, 6, 4]
    assert runner._buckets(3, 4) == [3]
    for b in range(1, 70):
        sizes = runner._buckets(b, 4)
        assert sizes[0] == b and sizes == sorted(sizes, reverse=True)
        assert all(k >= min(b, 4) for k in sizes)
        # consecutive sizes keep at least 2/3 of the lanes of the larger one busy
        assert all(
            small >= 2 * large / 3 - 1 for large, small in zip(sizes[:-1], sizes[1:], strict=True)
        )


def test_continuous_batching_refills_lanes_and_changes_no_result(
    tiny_episodes, small_run, monkeypatch
):
    """A finished lane takes the next episode at once: fewer lockstep steps than whole batches,
    the same trajectories (results do not depend on which lane runs an episode, or when)."""
    spec = agents.agent_spec("spnav")
    ptr = pointers.OraclePointer()
    gt = _gt_reasoner(tiny_episodes)
    eps = tiny_episodes + tiny_episodes[::-1]
    calls = []
    real_step = runner._step

    def counting(lanes, static):
        calls.append(int(lanes.offset.shape[0]))
        return real_step(lanes, static)

    monkeypatch.setattr(runner, "_step", counting)
    out = {}
    for continuous in (True, False):
        cfg = dataclasses.replace(small_run, batch_size=2, threads=1, continuous=continuous)
        calls.clear()
        out[continuous] = (runner.run_episodes(eps, spec, gt, ptr, cfg), sum(calls))
    (cont, lane_steps_cont), (whole, lane_steps_whole) = out[True], out[False]
    assert [r.actions for r in cont] == [r.actions for r in whole]
    for x, y in zip(cont, whole, strict=True):
        np.testing.assert_array_equal(x.positions, y.positions)
    assert lane_steps_cont < lane_steps_whole


def test_noisy_track_is_seeded_and_metrics_use_the_true_pose(tiny_episodes, small_run):
    spec = agents.agent_spec("spnav")
    ptr = pointers.OraclePointer()
    gt = _gt_reasoner(tiny_episodes)
    noisy = dataclasses.replace(small_run, track="noisy")
    a = runner.run_episodes(tiny_episodes, spec, gt, ptr, noisy)
    b = runner.run_episodes(tiny_episodes, spec, gt, ptr, dataclasses.replace(noisy, batch_size=4))
    clean = runner.run_episodes(tiny_episodes, spec, gt, ptr, small_run)
    assert [r.actions for r in a] == [r.actions for r in b]
    assert any(
        x.positions.shape != y.positions.shape or not np.allclose(x.positions, y.positions)
        for x, y in zip(a, clean, strict=True)
    )
    moves = []
    for r, e in zip(a, tiny_episodes, strict=True):
        # PL and NE come from the true positions, not from the agent's odometry estimate.
        steps = np.hypot(*np.diff(r.positions, axis=0).T)
        moves.extend(steps[steps > 1e-6])
        assert r.metrics.pl == pytest.approx(steps.sum())
        end = r.positions[-1]
        assert r.metrics.ne == pytest.approx(math.hypot(end[0] - e.goal_x, end[1] - e.goal_z))
    # Actuation noise: moves are no longer exactly 0.25 m.
    assert np.std(moves) > 1e-3
    with pytest.raises(ValueError, match="track"):
        dataclasses.replace(small_run, track="bumpy")


def test_map_quality_scores_each_final_map(tiny_episodes, small_run):
    spec = agents.agent_spec("spnav")
    gt = _gt_reasoner(tiny_episodes)
    cfg = dataclasses.replace(small_run, map_quality=True)
    res = runner.run_episodes(tiny_episodes[:2], spec, gt, pointers.OraclePointer(), cfg)
    plain = runner.run_episodes(tiny_episodes[:2], spec, gt, pointers.OraclePointer(), small_run)
    for r, p in zip(res, plain, strict=True):
        assert r.actions == p.actions and p.map_iou is None
        # Clean depth and pose: the explored obstacle cells mostly agree with the boxes.
        assert 0.5 < r.map_iou <= 1.0
        assert r.to_dict()["map_iou"] == r.map_iou


def test_steps_render_no_colour_unless_read_and_results_do_not_change(
    tiny_episodes, small_run, monkeypatch
):
    """Without a recording or re-pointing, a step's frame has depth but no colour (nothing reads
    it); forcing colour on changes no action or position."""
    spec, ptr = agents.agent_spec("spnav"), pointers.OraclePointer()
    gt = _gt_reasoner(tiny_episodes)
    step = runner._step
    seen = []

    def spy(force):
        def run_step(lanes, static):
            out = step(lanes, static._replace(step_rgb=True) if force else static)
            obs = out[2]
            seen.append((force, bool(np.asarray(obs.rgb).any()), bool(np.asarray(obs.depth).any())))
            return out

        return run_step

    monkeypatch.setattr(runner, "_step", spy(False))
    plain = runner.run_episodes(tiny_episodes, spec, gt, ptr, small_run)
    monkeypatch.setattr(runner, "_step", spy(True))
    coloured = runner.run_episodes(tiny_episodes, spec, gt, ptr, small_run)
    assert {(rgb, depth) for force, rgb, depth in seen if not force} == {(False, True)}
    assert all(rgb for force, rgb, _ in seen if force)
    assert [r.actions for r in plain] == [r.actions for r in coloured]
    for a, b in zip(plain, coloured, strict=True):
        np.testing.assert_array_equal(a.positions, b.positions)


def test_pointing_on_arrival_replaces_a_first_guess_with_the_later_frames_answer(
    tiny_episodes, small_run
):
    """A pointer that first answers a floor pixel just ahead, and the oracle's pixel on every
    later frame: pointing once drives to the wrong point; pointing on arrival (the wrong point
    is within the radius at once) asks on the next frame and then drives to the oracle's goal,
    the same way for any batch size."""
    oracle = pointers.OraclePointer()
    seen: set[str] = set()

    def late(rgb, goal, *, context):
        key = goal.text
        if key not in seen:
            seen.add(key)
            return PointResult(np.array([[rgb.shape[1] / 2, rgb.shape[0] - 2.0]]))
        return oracle(rgb, goal, context=context)

    late.needs_context = True
    gt = _gt_reasoner(tiny_episodes)
    once = runner.run_episodes(tiny_episodes, agents.agent_spec("spnav"), gt, late, small_run)
    seen.clear()
    nav = agents.agent_spec("spnav").navigator
    spec = dataclasses.replace(
        agents.agent_spec("spnav"), navigator=dataclasses.replace(nav, refine_radius_m=1.5)
    )
    got = runner.run_episodes(tiny_episodes, spec, gt, late, small_run)
    seen.clear()
    one = runner.run_episodes(
        tiny_episodes, spec, gt, late, dataclasses.replace(small_run, batch_size=1)
    )
    want = runner.run_episodes(tiny_episodes, agents.agent_spec("spnav"), gt, oracle, small_run)
    assert all(not r.metrics.success for r in once)  # the floor just ahead is not the goal
    assert all(r.metrics.success for r in want)
    for r in got:
        assert [p.step for p in r.repoints] == [1]  # one pointing, on the frame after step 1
    # where the goal is still in view after that step, the oracle's answer takes over
    seen_again = [r for r in got if r.repoints[0].status == "ok"]
    assert len(seen_again) >= 2 and all(r.metrics.success for r in seen_again)
    assert all(r.repoints[0].goal_xz is None for r in got if r not in seen_again)
    assert [r.actions for r in got] == [r.actions for r in one]
