"""Ray-cast RGB-D + instances: analytic scenes, the numpy reference, batching."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from spnav_jax.camera import Camera
from spnav_jax.core.executor import HostExecutor
from spnav_jax.geometry import Pose2D
from spnav_jax.sim.houses import generate_scene
from spnav_jax.sim.raycast_numpy import render_numpy
from spnav_jax.sim.render import (
    FAR_M,
    _stable_partition,
    render,
    render_batch,
    render_batch_threaded,
    world_rays,
)
from spnav_jax.sim.scene import CEILING_M, scene_arrays, stack_arrays


def _box(lo, hi, iid, kind="Sofa"):
    return {"min": lo, "max": hi, "instanceId": iid, "objectType": kind, "color": [0.5, 0.4, 0.3]}


LEVEL = Camera.from_fov(48, 32, 90.0, 1.5, 0.0)


def test_fronto_parallel_face_planar_depth():
    # face at x = 3 filling the view (a 40 degree FOV sees the floor only beyond 4.1 m):
    # planar depth 3 at every pixel, on and off axis
    cam = Camera.from_fov(48, 32, 40.0, 1.5, 0.0)
    arr = scene_arrays([_box([3.0, 0.0, -10.0], [3.5, 10.0, 10.0], 7)], 8)
    obs = render(arr, Pose2D.create(0.0, 0.0, 0.0), cam, ceiling_m=50.0)
    np.testing.assert_allclose(np.asarray(obs.depth), 3.0, rtol=1e-6)
    assert (np.asarray(obs.instance) == 7).all()
    assert obs.rgb.dtype == jnp.uint8 and obs.rgb.shape == (32, 48, 3)


def test_box_position_and_left_convention():
    # theta = 0: forward is +x and left is +z, so a box at +z shows in the image's left half
    arr = scene_arrays([_box([2.0, 0.0, 0.5], [2.5, 2.0, 1.5], 3)], 8)
    obs = render(arr, Pose2D.create(0.0, 0.0, 0.0), LEVEL)
    cols = np.nonzero((np.asarray(obs.instance) == 3).any(axis=0))[0]
    assert cols.size and cols.max() < LEVEL.width / 2
    # analytic image columns of the box's left/right edges on its front face (x = 2)
    f = LEVEL.height / 2 / math.tan(math.radians(45))
    u_edge = LEVEL.width / 2 - f * np.array([1.5, 0.5]) / 2.0
    assert abs(cols.min() - u_edge[0]) <= 1 and abs(cols.max() + 1 - u_edge[1]) <= 1
    d = np.asarray(obs.depth)[np.asarray(obs.instance) == 3]
    assert np.all(d >= 2.0 - 1e-5)
    # facing +z (theta = pi/2) the same box is straight ahead
    obs = render(arr, Pose2D.create(1.0 + 1.25, -2.0, math.pi / 2), LEVEL)
    inst = np.asarray(obs.instance)
    assert inst[LEVEL.height // 2, LEVEL.width // 2] == 3
    assert np.asarray(obs.depth)[LEVEL.height // 2, LEVEL.width // 2] == pytest.approx(2.5)


def test_floor_and_ceiling_depth_analytic():
    cam = Camera.from_fov(32, 32, 90.0, 1.5, 30.0)
    obs = render(scene_arrays([], 8), Pose2D.create(0.3, -0.2, 1.0), cam)
    f = cam.height / 2 / math.tan(math.radians(45))
    y = (np.arange(cam.height) + 0.5 - cam.height / 2) / f  # image-down offsets
    p = math.radians(30)
    up = -math.sin(p) - y * math.cos(p)  # ray up component per row
    want = np.where(up < 0, -1.5 / up, (CEILING_M - 1.5) / up)
    want = np.where(want <= FAR_M, want, 0.0)  # beyond the far plane: no return
    assert (want == 0).any() and (want > 0).any()
    np.testing.assert_allclose(np.asarray(obs.depth), want[:, None].repeat(32, 1), rtol=1e-5)
    assert (np.asarray(obs.instance) == 0).all()


def test_nearest_box_occludes_and_inactive_ignored():
    arr = scene_arrays([_box([4.0, 0, -3], [4.2, 3, 3], 1), _box([2.0, 0, -3], [2.2, 3, 3], 2)], 8)
    obs = render(arr, Pose2D.create(0.0, 0.0, 0.0), LEVEL)
    assert np.asarray(obs.instance)[16, 24] == 2
    assert np.asarray(obs.depth)[16, 24] == pytest.approx(2.0)
    arr = arr._replace(active=arr.active.at[1].set(False))
    obs = render(arr, Pose2D.create(0.0, 0.0, 0.0), LEVEL)
    assert np.asarray(obs.instance)[16, 24] == 1
    assert np.asarray(obs.depth)[16, 24] == pytest.approx(4.0)


def test_no_hit_gives_zero_depth():
    obs = render(scene_arrays([], 8), Pose2D.create(0.0, 0.0, 0.0), LEVEL, ceiling_m=1e3)
    # the upper half looks at a ceiling beyond the far plane: nothing is hit there
    assert (np.asarray(obs.depth)[:16] == 0).all() and (np.asarray(obs.rgb)[:16] == 0).all()
    assert (np.asarray(obs.depth)[-4:] > 0).all()  # the floor below is within range


@pytest.fixture(scope="module")
def house():
    return generate_scene(2, num_rooms=4)


@pytest.mark.parametrize("tile", [0, 12])
def test_matches_numpy_reference(house, tile):
    cam = Camera.from_fov(40, 32, 90.0, 1.5, 30.0)
    rng = np.random.default_rng(1)
    from spnav_jax.sim import navgrid

    pts = navgrid.reachable_positions(house)
    for _ in range(4):
        x, z = pts[rng.integers(len(pts))]
        pose = Pose2D.create(x, z, rng.uniform(-math.pi, math.pi))
        obs = render(house.arrays, pose, cam, tile=tile, chunk=8)
        d_ref, i_ref = render_numpy(house.arrays, pose, cam)
        np.testing.assert_allclose(np.asarray(obs.depth), d_ref, rtol=2e-4, atol=2e-4)
        agree = np.mean(np.asarray(obs.instance) == i_ref)
        assert agree >= 0.995  # ties at shared box faces may pick either box


def test_world_rays_unit_optical_component():
    cam = Camera.from_fov(16, 12, 70.0, 1.2, 20.0)
    origin, dirs = world_rays(Pose2D.create(1.0, 2.0, 0.7), cam)
    np.testing.assert_allclose(np.asarray(origin), [1.0, 1.2, 2.0])
    p, th = math.radians(20.0), 0.7
    optical = np.array([math.cos(p) * math.cos(th), -math.sin(p), math.cos(p) * math.sin(th)])
    np.testing.assert_allclose(np.asarray(dirs) @ optical, 1.0, rtol=1e-5)


def test_render_batch_equals_single(house):
    cam = Camera.from_fov(24, 16, 90.0, 1.5, 30.0)
    poses = Pose2D.create(jnp.array([2.0, 3.0, 1.5]), jnp.array([2.0, 1.5, 3.0]), jnp.arange(3.0))
    # 6 x 4 tiles of 4 x 4 pixels, groups of 2 cameras (B = 3 is padded to 4)
    tiled = render_batch(house.arrays, poses, cam, group=2, tile=4, chunk=8)
    for i in range(3):
        one = render(house.arrays, jax.tree_util.tree_map(lambda x, i=i: x[i], poses), cam)
        for a, b in zip(tiled, one, strict=True):
            np.testing.assert_array_equal(np.asarray(a[i]), np.asarray(b))
    other = generate_scene(9).arrays
    batched = stack_arrays([house.arrays, other, other])
    out = render_batch(batched, poses, cam)
    vm = jax.vmap(render, in_axes=(0, 0, None))(batched, poses, cam)
    for a, b in zip(out, vm, strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


@pytest.mark.parametrize("b", [1, 3, 4])
def test_render_batch_threaded_equals_one_call(house, b):
    """Split over two threads (B = 3: the last part padded), shared and per-frame scenes."""
    cam = Camera.from_fov(24, 16, 90.0, 1.5, 30.0)
    poses = Pose2D.create(
        jnp.linspace(1.5, 3.0, b), jnp.linspace(3.0, 1.5, b), jnp.arange(b, dtype=jnp.float32)
    )
    other = generate_scene(9).arrays
    per_frame = stack_arrays([house.arrays if i % 2 else other for i in range(b)])
    with HostExecutor(2) as ex:
        for arrays in (house.arrays, per_frame):
            want = render_batch(arrays, poses, cam, tile=4)
            for executor in (ex, None):
                got = render_batch_threaded(arrays, poses, cam, executor, tile=4)
                assert [a.shape for a in got] == [w.shape for w in want]
                # XLA may fuse a part of one camera group differently: the last bit of depth
                np.testing.assert_allclose(got.depth, want.depth, rtol=1e-6, atol=0)
                np.testing.assert_array_equal(got.instance, want.instance)
                diff = np.abs(np.asarray(got.rgb, int) - np.asarray(want.rgb, int))
                assert diff.max() <= 1


@settings(max_examples=40, deadline=None)
@given(st.lists(st.integers(0, 2), min_size=40, max_size=40))
def test_stable_partition_matches_stable_argsort(groups):
    """The culling's partition is the permutation of a stable argsort of the group number
    (one length: every example reuses one compiled program)."""
    g = np.asarray(groups)
    order = _stable_partition((jnp.asarray(g == 0), jnp.asarray(g == 1)))
    np.testing.assert_array_equal(np.asarray(order), np.argsort(g, kind="stable"))
    one = _stable_partition((jnp.asarray(g == 1),))
    np.testing.assert_array_equal(np.asarray(one), np.argsort(g != 1, kind="stable"))


def test_colour_off_renders_the_same_depth_and_instance(house):
    cam = Camera.from_fov(24, 16, 90.0, 1.5, 30.0)
    poses = Pose2D.create(jnp.array([2.0, 3.0]), jnp.array([2.0, 1.5]), jnp.array([0.3, 2.0]))
    for arrays in (house.arrays, generate_scene(4, style="boxes").arrays):
        full = render_batch(arrays, poses, cam)
        bare = render_batch(arrays, poses, cam, colour=False)
        np.testing.assert_array_equal(bare.depth, full.depth)
        np.testing.assert_array_equal(bare.instance, full.instance)
        assert bare.rgb.shape == full.rgb.shape and not np.asarray(bare.rgb).any()
        assert np.asarray(full.rgb).any()
        one = render(arrays, jax.tree_util.tree_map(lambda x: x[0], poses), cam, colour=False)
        np.testing.assert_array_equal(one.depth, full.depth[0])
