"""Eikonal distance fields against scikit-fmm order=1 (ObjectNav convention) and edge cases."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from spnav_jax import eikonal
from spnav_jax.core.executor import HostExecutor
from tests.eikonal_maps import indoor_map, maze_map, skfmm_distance

H = 0.05


def check_against_skfmm(trav, goal, dist, tol):
    ref = skfmm_distance(trav, goal, H)
    fin = np.isfinite(ref)
    d = np.asarray(dist)
    assert d.dtype == np.float32
    np.testing.assert_array_equal(np.isfinite(d), fin, err_msg="reachable sets differ")
    if fin.any():
        err = np.abs(d[fin] - ref[fin]).max()
        assert err <= tol, f"max abs error {err:.3e} m > {tol}"


@pytest.mark.slow
@pytest.mark.parametrize("backend", ["sweep", "numba"])
@pytest.mark.parametrize("seed", [0, 7])
def test_full_size_rooms_match_skfmm(seed, backend):
    trav, goal = indoor_map(480, seed)
    d, info = eikonal.distance(trav, goal, H, backend=backend, return_info=True)
    assert bool(info.converged)
    check_against_skfmm(trav, goal, d, 2e-4)


@pytest.mark.parametrize("backend", ["sweep", "numba", "jacobi", "skfmm"])
@pytest.mark.parametrize("seed", [1, 2])
def test_rooms_128_match_skfmm(backend, seed):
    trav, goal = indoor_map(128, seed)
    check_against_skfmm(trav, goal, eikonal.distance(trav, goal, H, backend=backend), 5e-5)


@pytest.mark.parametrize("backend", ["sweep", "numba", "jacobi"])
@pytest.mark.parametrize("size, corridor", [(64, 2), (128, 4)])
def test_mazes_match_skfmm(backend, size, corridor):
    trav, goal = maze_map(size, seed=size, corridor=corridor)
    d, info = eikonal.distance(trav, goal, H, backend=backend, return_info=True)
    assert bool(info.converged)
    # Maze paths run to ~60 m: float32 round-off grows with the path (relative ~1e-6).
    check_against_skfmm(trav, goal, d, 2e-4)


@pytest.mark.parametrize("backend", ["sweep", "numba", "jacobi"])
def test_empty_map_single_cell_goal(backend):
    trav = np.ones((96, 80), bool)  # not square on purpose
    goal = np.zeros_like(trav)
    goal[30, 61] = True
    d = eikonal.distance(trav, goal, H, backend=backend)
    check_against_skfmm(trav, goal, d, 2e-5)
    # Along the goal's row and column the first-order scheme is exact: |offset| * h.
    np.testing.assert_allclose(np.asarray(d)[30, :], np.abs(np.arange(80) - 61) * H, atol=1e-5)
    np.testing.assert_allclose(np.asarray(d)[:, 61], np.abs(np.arange(96) - 30) * H, atol=1e-5)


@settings(max_examples=15, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    shape=st.sampled_from([(48, 48), (23, 41)]),  # few shapes: each one compiles the solver
    density=st.floats(0.0, 0.45),
    backend=st.sampled_from(["sweep", "numba"]),
)
def test_random_maps_match_skfmm(seed, shape, density, backend):
    h, w = shape
    rng = np.random.default_rng(seed)
    trav = rng.random((h, w)) >= density
    goal = np.zeros((h, w), bool)
    goal[rng.integers(h), rng.integers(w)] = True
    d = eikonal.distance(trav, goal, H, backend=backend)
    if not (trav & goal).any():
        assert np.isinf(np.asarray(d)).all()
    else:
        check_against_skfmm(trav, goal, d, 2e-5)


# ----------------------------------------------------------------------------- edge cases
@pytest.mark.parametrize("backend", ["sweep", "numba", "jacobi", "skfmm"])
def test_edge_cases(backend):
    dist = lambda t, g: np.asarray(eikonal.distance(t, g, H, backend=backend))  # noqa: E731
    # No traversable cell: everything +inf.
    t = np.zeros((8, 9), bool)
    g = np.zeros_like(t)
    g[3, 3] = True
    assert np.isinf(dist(t, g)).all()
    # Goal not traversable (and no other goal): everything +inf, even free cells.
    t = np.ones((8, 9), bool)
    t[3, 3] = False
    assert np.isinf(dist(t, g)).all()
    # No goal at all.
    assert np.isinf(dist(t, np.zeros_like(t))).all()
    # Goal on the border / corner.
    t = np.ones((10, 12), bool)
    g = np.zeros_like(t)
    g[0, 11] = True
    d = dist(t, g)
    check_against_skfmm(t, g, d, 1e-5)
    assert d[0, 11] == 0 and d[0, 0] == pytest.approx(11 * H)
    # Unreachable pocket: a walled-off square stays +inf though traversable.
    t = np.ones((20, 20), bool)
    t[5:12, 5] = t[5:12, 11] = t[5, 5:12] = t[11, 5:12] = False
    g = np.zeros_like(t)
    g[1, 1] = True
    d = dist(t, g)
    assert np.isinf(d[6:11, 6:11]).all() and np.isfinite(d[15, 15])
    check_against_skfmm(t, g, d, 1e-5)
    # One-cell maps.
    assert dist(np.ones((1, 1), bool), np.ones((1, 1), bool)).tolist() == [[0.0]]
    assert np.isinf(dist(np.ones((1, 1), bool), np.zeros((1, 1), bool))).all()
    # A single row.
    t = np.ones((1, 7), bool)
    g = np.zeros_like(t)
    g[0, 2] = True
    np.testing.assert_allclose(dist(t, g)[0], np.abs(np.arange(7) - 2) * H, atol=1e-6)


def test_info_and_iteration_cap():
    trav, goal = maze_map(64, seed=3, corridor=2)
    full, info = eikonal.distance(trav, goal, H, backend="sweep", return_info=True)
    assert bool(info.converged) and int(info.iterations) > 4
    capped, cinfo = eikonal.distance(trav, goal, H, backend="sweep", max_iters=1, return_info=True)
    assert not bool(cinfo.converged) and int(cinfo.iterations) == 4
    # The iteration only ever lowers values towards the fixed point: capped >= converged.
    f = np.isfinite(np.asarray(full))
    assert (np.asarray(capped)[f] >= np.asarray(full)[f] - 1e-6).all()
    _, jinfo = eikonal.distance(trav, goal, H, backend="jacobi", max_iters=16, return_info=True)
    assert not bool(jinfo.converged)
    assert eikonal.default_backend() == "numba"  # these tests run on the CPU, with numba


def test_source_values_offset_the_field():
    trav, goal = indoor_map(64, 3)
    solve = jax.jit(lambda t, g, v: eikonal.distance_sweep(t, g, H, source_values=v))
    base = np.asarray(solve(trav, goal, jnp.zeros(trav.shape)))
    off = np.asarray(solve(trav, goal, jnp.full(trav.shape, 0.7)))
    f = np.isfinite(base)
    np.testing.assert_array_equal(np.isfinite(off), f)
    np.testing.assert_allclose(off[f], base[f] + 0.7, atol=1e-5)


_warm = jax.jit(lambda t, g, p, pt, v: eikonal.distance_sweep_warm(t, g, H, p, pt, None, True, v))
_cold = jax.jit(lambda t, g, v: eikonal.distance_sweep(t, g, H, None, True, v))


@settings(max_examples=30, deadline=None)
@given(
    st.integers(0, 2**31 - 1),
    st.lists(st.tuples(st.integers(0, 63), st.integers(0, 63), st.integers(1, 12)), max_size=4),
    st.booleans(),
    st.booleans(),
)
def test_warm_start_equals_a_cold_solve(seed, blocks, snapped, open_one):
    """Added obstacles (rectangles, possibly over the goal or walling a room off): the warm
    solve from the previous field equals a cold solve; a cell that became traversable (an
    obstacle cell opened) makes it a cold solve, equal too."""
    trav, goal = indoor_map(64, seed % 50)
    rng = np.random.default_rng(seed)
    values = jnp.zeros(trav.shape)
    if snapped:  # sources offset by their distance to a point, as the planner snaps a goal
        goal = np.zeros_like(goal)
        r, c = np.argwhere(trav)[rng.integers(trav.sum())]
        rr, cc = np.mgrid[:64, :64]
        dist = np.hypot(rr - r, cc - c)
        goal = trav & (dist <= 6)
        values = jnp.asarray(4.0 * H * dist, jnp.float32)
    prev, info = _cold(trav, goal, values)
    assert bool(info.converged)
    new = trav.copy()
    for r, c, k in blocks:
        new[r : r + k, c : c + 2 * k] = False
    if open_one:
        r, c = np.argwhere(~trav)[rng.integers((~trav).sum())]
        new[r, c] = True
    want, _ = _cold(new, goal, values)
    got, ginfo = _warm(new, goal, prev, trav, values)
    want, got = np.asarray(want), np.asarray(got)
    np.testing.assert_array_equal(np.isfinite(got), np.isfinite(want))
    fin = np.isfinite(want)
    if fin.any():
        assert np.abs(got[fin] - want[fin]).max() <= 1e-5 + 1e-6 * want[fin].max()
    assert bool(ginfo.converged)


def test_warm_start_keeps_what_is_nearer_than_the_new_obstacle_and_batches():
    trav, goal = indoor_map(64, 4)
    prev = np.asarray(_cold(trav, goal, jnp.zeros(trav.shape))[0])
    new = trav.copy()
    far = np.unravel_index(np.argmax(np.where(np.isfinite(prev), prev, -1)), prev.shape)
    new[far[0] - 1 : far[0] + 2, far[1] - 1 : far[1] + 2] = False  # near the farthest cell
    got, info = _warm(new, goal, prev, trav, jnp.zeros(trav.shape))
    d0 = prev[trav & ~new].min()
    keep = new & (prev < d0)
    assert keep.sum() > 0.8 * np.isfinite(prev).sum()
    # kept as they were, up to the rounding of metres -> cells -> metres (an ulp)
    np.testing.assert_allclose(np.asarray(got)[keep], prev[keep], rtol=1e-6)
    cold_info = _cold(new, goal, jnp.zeros(trav.shape))[1]
    assert int(info.iterations) < int(cold_info.iterations)
    # under vmap (the planner's batch): the same fields as one at a time, warm and cold lanes
    prevs = np.stack([prev, np.full_like(prev, np.inf)])
    vm = jax.vmap(lambda p: eikonal.distance_sweep_warm(new, goal, H, p, trav))(prevs)
    # (a lane's kept cells may be swept in a batch, landing an ulp lower: the conversion)
    np.testing.assert_allclose(np.asarray(vm[0]), np.asarray(got), rtol=1e-6)
    np.testing.assert_array_equal(
        np.asarray(vm[1]), np.asarray(eikonal.distance_sweep(new, goal, H))
    )
    with pytest.raises(ValueError, match="previous"):
        eikonal.distance_sweep_warm(new, goal, H, prev[:10], trav)
    # a NaN in the previous field is solved again, not kept as unreachable
    holed = prev.copy()
    near = np.where(np.isfinite(prev) & (prev > 0.3), prev, np.inf)  # far from the new block
    r, c = np.unravel_index(np.argmin(near), prev.shape)
    holed[r, c] = np.nan
    fixed = np.asarray(_warm(new, goal, holed, trav, 0.0)[0])
    cold = np.asarray(eikonal.distance_sweep(new, goal, H))
    np.testing.assert_array_equal(np.isfinite(fixed), np.isfinite(cold))
    fin = np.isfinite(cold)
    np.testing.assert_allclose(fixed[fin], cold[fin], rtol=1e-6)


# ----------------------------------------------------------------------------- batching
def test_batched_threads_vmap_and_loop_agree():
    pairs = [indoor_map(64, s) for s in range(6)]
    trav = np.stack([p[0] for p in pairs]).reshape(2, 3, 64, 64)
    goal = np.stack([p[1] for p in pairs]).reshape(2, 3, 64, 64)
    with HostExecutor(2) as ex:
        batched, info = eikonal.distance(
            trav, goal, H, backend="sweep", return_info=True, executor=ex
        )
    assert batched.shape == (2, 3, 64, 64) and info.converged.shape == (2, 3)
    one_thread = eikonal.distance(trav, goal, H, backend="sweep")
    np.testing.assert_array_equal(np.asarray(batched), np.asarray(one_thread))
    vm = jax.jit(jax.vmap(lambda t, g: eikonal.distance_sweep(t, g, H)))(
        trav.reshape(6, 64, 64), goal.reshape(6, 64, 64)
    )
    for k in range(6):
        single = eikonal.distance(
            trav.reshape(6, 64, 64)[k], goal.reshape(6, 64, 64)[k], H, backend="sweep"
        )
        np.testing.assert_array_equal(np.asarray(single), np.asarray(batched).reshape(6, 64, 64)[k])
        np.testing.assert_array_equal(np.asarray(single), np.asarray(vm[k]))
    jac = jax.jit(jax.vmap(lambda t, g: eikonal.distance_jacobi(t, g, H)))(
        trav.reshape(6, 64, 64), goal.reshape(6, 64, 64)
    )
    np.testing.assert_allclose(np.asarray(jac), np.asarray(vm), atol=1e-5)
    # The accelerator path of distance(backend="jacobi"): one vmapped call for the batch.
    jb, jinfo = eikonal._distance_jacobi_batch_jit(
        trav.reshape(6, 64, 64), goal.reshape(6, 64, 64), H
    )
    np.testing.assert_array_equal(np.asarray(jb), np.asarray(jac))
    assert bool(jnp.all(jinfo.converged))


def test_interleaved_groups_equal_single_solves():
    """Groups of maps solved in one sweep loop: a maze (many sweeps), a room map, a map without
    a goal, a fully blocked map and a padded remainder give each map its own single solution."""
    maze_t, maze_g = maze_map(64, seed=5, corridor=2)
    room_t, room_g = indoor_map(64, 7)
    trav = np.stack([maze_t, room_t, room_t, np.zeros_like(room_t), room_t])
    goal = np.stack([maze_g, room_g, np.zeros_like(room_g), room_g, np.roll(room_g, 9, 0)])
    sweep = dict(backend="sweep", return_info=True)
    singles = [eikonal.distance(t, g, H, **sweep) for t, g in zip(trav, goal, strict=True)]
    for threads in (1, 2):
        assert eikonal.group_size(64, 64) == eikonal.GROUP_SIZE
        with HostExecutor(threads) as ex:
            d, info = eikonal.distance(trav, goal, H, executor=ex, **sweep)
        for k, (sd, si) in enumerate(singles):
            np.testing.assert_array_equal(np.asarray(d[k]), np.asarray(sd))
            assert bool(info.converged[k]) and int(info.iterations[k]) >= int(si.iterations)
    assert np.isinf(np.asarray(d[2])).all() and np.isinf(np.asarray(d[3])).all()
    # The cap applies to the group: the maze needs more than one iteration, so all report it.
    _, capped = eikonal.distance(trav[:4], goal[:4], H, max_iters=1, **sweep)
    assert not bool(np.any(np.asarray(capped.converged)))
    # Large maps fall back to one map per loop (the group would not fit the caches).
    assert eikonal.group_size(960, 960) == 1


def test_no_recompilation_between_calls():
    t1, g1 = indoor_map(64, 11)
    t2, g2 = indoor_map(64, 12)
    eikonal.distance(t1, g1, H, backend="sweep")
    n = eikonal._distance_sweep_jit._cache_size()
    eikonal.distance(t2, g2, 0.1, backend="sweep")  # other values and cell size: same solver
    eikonal.distance(np.stack([t1, t2]), np.stack([g1, g2]), H, backend="sweep")
    assert eikonal._distance_sweep_jit._cache_size() == n


def test_bad_inputs():
    t = np.ones((4, 4), bool)
    with pytest.raises(ValueError, match="backend"):
        eikonal.distance(t, t, H, backend="fmm")
    with pytest.raises(ValueError, match="same shape"):
        eikonal.distance(t, t[:3], H)
    with pytest.raises(ValueError, match="cell_size"):
        eikonal.distance(t, t, 0.0)
    with pytest.raises(TypeError, match="bool"):
        eikonal.distance(t.astype(np.float32), t, H)
    with pytest.raises(ValueError, match="at least one cell"):
        eikonal.distance(np.ones((0, 4), bool), np.ones((0, 4), bool), H)
    with pytest.raises(ValueError, match="max_iters"):
        eikonal.distance(t, t, H, max_iters=0)


@pytest.mark.parametrize("shape", [(1, 5), (3, 3), (2, 40), (40, 2)])
def test_jacobi_converged_flag_is_right_on_small_and_narrow_maps(shape, caplog):
    trav = np.ones(shape, bool)
    goal = np.zeros(shape, bool)
    goal[0, 0] = True
    with caplog.at_level("WARNING"):
        d, info = eikonal.distance(trav, goal, H, backend="jacobi", return_info=True)
    assert bool(info.converged), f"{shape}: exact field reported as not converged"
    assert "converging" not in caplog.text
    check_against_skfmm(trav, goal, d, 5e-5)
    # A cap the field really does not fit in still says so.
    if max(shape) > 20:
        _, capped = eikonal.distance(trav, goal, H, backend="jacobi", max_iters=1, return_info=True)
        assert not bool(capped.converged)


# ----------------------------------------------------------------------------- numba kernel
def test_numba_kernel_is_the_jax_sweep():
    """The same sweeps in the same order: the same fixed point (to float32 rounding: XLA may
    fuse a multiply-add) and the same sweep count, on mazes and room maps."""
    for trav, goal in (maze_map(64, seed=5, corridor=2), indoor_map(128, 7), indoor_map(96, 8)):
        want, winfo = eikonal.distance(trav, goal, H, backend="sweep", return_info=True)
        got, ginfo = eikonal.distance(trav, goal, H, backend="numba", return_info=True)
        want, got = np.asarray(want), np.asarray(got)
        np.testing.assert_array_equal(np.isfinite(got), np.isfinite(want))
        fin = np.isfinite(want)
        np.testing.assert_allclose(got[fin], want[fin], rtol=2e-6, atol=1e-6)
        assert int(ginfo.iterations) == int(winfo.iterations)
        assert bool(ginfo.converged)


def test_numba_batches_threads_and_the_iteration_cap():
    maze_t, maze_g = maze_map(64, seed=5, corridor=2)
    room_t, room_g = indoor_map(64, 7)
    trav = np.stack([maze_t, room_t, room_t, np.zeros_like(room_t), room_t]).reshape(5, 64, 64)
    goal = np.stack([maze_g, room_g, np.zeros_like(room_g), room_g, np.roll(room_g, 9, 0)])
    singles = [eikonal.distance(t, g, H, backend="numba") for t, g in zip(trav, goal, strict=True)]
    with HostExecutor(2) as ex:
        d, info = eikonal.distance(trav, goal, H, backend="numba", executor=ex, return_info=True)
    assert d.dtype == jnp.float32 and d.shape == (5, 64, 64) and info.converged.shape == (5,)
    for k in range(5):
        np.testing.assert_array_equal(np.asarray(d[k]), np.asarray(singles[k]))
    assert np.isinf(np.asarray(d[2])).all() and np.isinf(np.asarray(d[3])).all()
    assert int(info.iterations[2]) == 0 and bool(info.converged[2])
    full = np.asarray(d[0])
    capped, cinfo = eikonal.distance(
        maze_t, maze_g, H, backend="numba", max_iters=1, return_info=True
    )
    assert not bool(cinfo.converged) and int(cinfo.iterations) == 4
    f = np.isfinite(full)
    assert (np.asarray(capped)[f] >= full[f] - 1e-6).all()


def test_auto_keeps_the_jax_sweep_without_numba(monkeypatch):
    monkeypatch.setattr(eikonal, "numba_available", lambda: False)
    assert eikonal.default_backend() == "sweep"
    trav, goal = indoor_map(64, 3)
    np.testing.assert_array_equal(
        np.asarray(eikonal.distance(trav, goal, H)),
        np.asarray(eikonal.distance(trav, goal, H, backend="sweep")),
    )
    with pytest.raises(ImportError, match="numba"):
        eikonal.distance(trav, goal, H, backend="numba")


def test_distance_numba_under_jit_and_vmap_is_distance_sweep():
    """The callback form (what PlannerConfig(eikonal="numba") calls): a batched, offset,
    traced-cell-size solve gives distance_sweep's fields and info."""
    pairs = [indoor_map(64, s) for s in (3, 4, 5)]
    trav = np.stack([p[0] for p in pairs])
    goal = np.stack([p[1] for p in pairs])
    values = np.stack([np.zeros((64, 64)), np.full((64, 64), 0.7), np.zeros((64, 64))])

    def both(solver):
        f = jax.jit(
            jax.vmap(lambda t, g, v, c: solver(t, g, c, None, True, v), in_axes=(0, 0, 0, None))
        )
        return f(trav, goal, jnp.asarray(values, jnp.float32), jnp.float32(H))

    (want, winfo), (got, ginfo) = both(eikonal.distance_sweep), both(eikonal.distance_numba)
    want, got = np.asarray(want), np.asarray(got)
    np.testing.assert_array_equal(np.isfinite(got), np.isfinite(want))
    fin = np.isfinite(want)
    np.testing.assert_allclose(got[fin], want[fin], rtol=2e-6, atol=1e-6)
    # (a vmapped sweep reports its interleaved group's count; the kernel each map's own)
    singles = [int(eikonal.distance(t, g, H, return_info=True)[1].iterations) for t, g in pairs]
    assert np.asarray(ginfo.iterations).tolist() == singles
    assert (np.asarray(ginfo.iterations) <= np.asarray(winfo.iterations)).all()
    assert bool(np.all(np.asarray(ginfo.converged)))
    with pytest.raises(ValueError, match="max_iters"):
        eikonal.distance_numba(trav[0], goal[0], H, max_iters=0)
