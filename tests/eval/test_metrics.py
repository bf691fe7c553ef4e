import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.distance import euclidean

from spnav_jax.eval import metrics as M


def test_navigation_error_and_path_length_against_scipy():
    rng = np.random.default_rng(0)
    p = rng.normal(size=(12, 2))
    goal = np.array([0.3, -1.2])
    ref_pl = sum(euclidean(p[i], p[i + 1]) for i in range(len(p) - 1))
    assert M.path_length(p) == pytest.approx(ref_pl, rel=1e-12)
    assert M.navigation_error(p[-1], goal) == pytest.approx(euclidean(p[-1], goal))
    assert M.path_length(p[:1]) == 0.0


def test_success_needs_done_and_radius():
    assert M.is_success(True, 1.0)
    assert not M.is_success(True, 1.0001)
    assert not M.is_success(False, 0.0)


def test_spl_definition_and_edges():
    assert M.spl(True, 2.0, 4.0) == pytest.approx(0.5)
    assert M.spl(True, 2.0, 1.0) == pytest.approx(1.0)  # P < L (goal radius): capped at 1
    assert M.spl(False, 2.0, 2.0) == 0.0
    assert M.spl(True, 0.0, 0.0) == 1.0
    with pytest.raises(ValueError, match="shortest_path_m"):
        M.spl(True, math.inf, 1.0)
    with pytest.raises(ValueError, match="path_length_m"):
        M.spl(True, 1.0, -1.0)


def test_episode_metrics_straight_run():
    # An agent moving 0.25 m per step straight to a goal 2 m away and calling Done.
    pos = np.stack([np.arange(9) * 0.25, np.zeros(9)], axis=1)
    m = M.episode_metrics(pos, (2.5, 0.0), True, 2.25, task="SpON", episode_id="e0")
    assert m.ne == pytest.approx(0.5)
    assert m.pl == pytest.approx(2.0)
    assert m.success and m.called_done
    assert m.spl == pytest.approx(1.0)
    assert m.steps == 8
    capped = M.episode_metrics(pos, (2.5, 0.0), False, 2.25, task="SpAN")
    assert not capped.success and capped.spl == 0.0
    with pytest.raises(ValueError, match="task"):
        M.episode_metrics(pos, (0, 0), True, 1.0, task="ObjectNav")
    with pytest.raises(ValueError, match="positions_xz"):
        M.episode_metrics(np.zeros((3, 3)), (0, 0), True, 1.0, task="SpON")


@settings(max_examples=20, deadline=None)
@given(
    st.lists(st.tuples(st.floats(-5, 5), st.floats(-5, 5)), min_size=2, max_size=20),
    st.booleans(),
)
def test_spl_bounds_and_triangle_inequality(points, done):
    p = np.array(points)
    goal = p[-1] + np.array([0.1, 0.0])
    L = float(np.hypot(*(goal - p[0])))  # the straight line is a lower bound of any path
    m = M.episode_metrics(p, goal, done, L, task="SpON")
    assert 0.0 <= m.spl <= 1.0
    assert m.pl + 0.1 + 1e-9 >= L
    assert m.success == done  # NE is 0.1 m


def _ep(task, ne, pl, spl, ok):
    return M.EpisodeMetrics("x", task, ne, pl, spl, ok, ok, 1.0, 3)


def test_aggregate_by_task_average_is_mean_of_task_means():
    eps = [_ep("SpON", 1.0, 2.0, 0.5, True), _ep("SpON", 3.0, 4.0, 0.0, False)]
    eps += [_ep("SpAN", 2.0, 2.0, 1.0, True)]
    agg = M.aggregate_by_task(eps)
    assert agg["SpON"].n == 2 and agg["SpON"].sr == 0.5 and agg["SpON"].ne == 2.0
    assert agg["SpAN"].sr == 1.0
    assert agg["Average"].sr == pytest.approx(0.75)  # not the pooled 2/3
    assert agg["All"].sr == pytest.approx(2 / 3)
    assert agg["Average"].n == 3
    only_on = M.aggregate_by_task(eps[:2])
    assert only_on["SpAN"].n == 0 and math.isnan(only_on["SpAN"].ne)
    assert only_on["Average"] == only_on["SpON"]


def test_episode_metrics_roundtrip_dict():
    e = _ep("SpAN", 1.5, 2.0, 0.3, True)
    assert M.EpisodeMetrics.from_dict(e.to_dict()) == e
