"""Navigation grid and geodesics, checked against networkx."""

import math

import networkx as nx
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from spnav_jax.sim import navgrid
from spnav_jax.sim.houses import generate_scene


def _nx_graph(grid):
    g = nx.Graph()
    rows, cols = grid.free.shape
    for r in range(rows):
        for c in range(cols):
            if not grid.free[r, c]:
                continue
            g.add_node((r, c))
            for dr, dc in ((0, 1), (1, 0), (1, 1), (1, -1)):
                rr, cc = r + dr, c + dc
                if not (0 <= rr < rows and 0 <= cc < cols) or not grid.free[rr, cc]:
                    continue
                if dr and dc and not (grid.free[r + dr, c] and grid.free[r, c + dc]):
                    continue
                g.add_edge((r, c), (rr, cc), weight=math.hypot(dr, dc) * grid.grid_m)
    return g


@pytest.fixture(scope="module")
def scene():
    return generate_scene(4, num_rooms=3)


def test_reachable_one_component(scene):
    grid = navgrid.navgrid(scene)
    g = _nx_graph(grid)
    assert nx.number_connected_components(g) == 1
    assert navgrid.num_components(grid) == 1
    pts = navgrid.reachable_positions(scene)
    assert len(pts) == grid.free.sum() == g.number_of_nodes()
    # every reachable point is collision free and inside the house
    lo = np.asarray(scene.arrays.box_min)[np.asarray(scene.arrays.active)]
    hi = np.asarray(scene.arrays.box_max)[np.asarray(scene.arrays.active)]
    assert not navgrid.blocked_xz(pts, lo, hi, grid.agent_radius_m).any()
    x0, z0, x1, z1 = scene.bounds
    assert (pts[:, 0] > x0).all() and (pts[:, 0] < x1).all()
    assert (pts[:, 1] > z0).all() and (pts[:, 1] < z1).all()


def test_geodesic_matches_networkx(scene):
    grid = navgrid.navgrid(scene)
    g = _nx_graph(grid)
    rng = np.random.default_rng(0)
    nodes = list(g.nodes)
    for _ in range(8):
        a = nodes[rng.integers(len(nodes))]
        b = nodes[rng.integers(len(nodes))]
        pa, pb = grid.xz(*a), grid.xz(*b)
        ref = nx.shortest_path_length(g, a, b, weight="weight")
        assert navgrid.geodesic_distance(grid, pa, pb) == pytest.approx(ref, abs=1e-9)
        path = navgrid.shortest_path(grid, pa, pb)
        np.testing.assert_allclose(path[0], pa)
        np.testing.assert_allclose(path[-1], pb)
        assert np.sum(np.hypot(*np.diff(path, axis=0).T)) == pytest.approx(ref, abs=1e-9)
        assert navgrid.distance_field(grid, pb)[a] == pytest.approx(ref, abs=1e-9)


def test_geodesic_adds_snap_offsets_and_handles_disconnection():
    boxes = [  # a wall splitting a 4 x 2 m area, no doorway
        {"min": [1.95, 0.0, -0.1], "max": [2.05, 2.5, 2.1]},
    ]
    grid = navgrid.grid_from_boxes(boxes, (0.0, 0.0, 4.0, 2.0), 0.25, 0.18)
    assert navgrid.num_components(grid) == 2
    assert math.isinf(navgrid.geodesic_distance(grid, (0.5, 1.0), (3.5, 1.0)))
    assert len(navgrid.shortest_path(grid, (0.5, 1.0), (3.5, 1.0))) == 0
    d = navgrid.geodesic_distance(grid, (0.5, 1.1), (1.0, 1.0))
    assert d == pytest.approx(0.5 + 0.1)
    with pytest.raises(ValueError, match="bounds"):
        navgrid.grid_from_boxes(boxes, (1.0, 0.0, 0.0, 1.0))


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    shape=st.tuples(st.integers(1, 14), st.integers(1, 14)),
    p_free=st.floats(0.2, 0.9),
)
def test_components_and_distance_field_match_networkx_on_random_grids(seed, shape, p_free):
    rng = np.random.default_rng(seed)
    free = rng.random(shape) < p_free
    grid = navgrid.NavGrid(origin=(0.0, 0.0), grid_m=0.25, free=free, agent_radius_m=0.2)
    g = _nx_graph(grid)
    label = navgrid.components(grid)
    assert (label[~free] == -1).all()
    comps = list(nx.connected_components(g))
    assert navgrid.num_components(grid) == len(comps)
    for comp in comps:  # one label per networkx component, a different one for each
        assert len({int(label[p]) for p in comp}) == 1
    assert len({int(label[next(iter(c))]) for c in comps}) == len(comps)
    # Labels count from 0 in the raster order of each component's first point.
    firsts = sorted(min(c) for c in comps)
    assert [int(label[p]) for p in firsts] == list(range(len(comps)))
    if not comps:
        return
    nodes = sorted(g.nodes)
    goal = nodes[rng.integers(len(nodes))]
    field = navgrid.distance_field(grid, grid.xz(*goal))
    ref = nx.single_source_dijkstra_path_length(g, goal, weight="weight")
    for r in range(shape[0]):
        for c in range(shape[1]):
            want = ref.get((r, c), math.inf)
            assert field[r, c] == pytest.approx(want, abs=1e-9) or want == field[r, c] == math.inf
