import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scene_analytic as sa
from hypothesis import given, settings
from hypothesis import strategies as st

from spnav_jax.camera import Camera, depth_to_points, pixel_rays, point_to_pixel

SETTINGS = settings(max_examples=15, deadline=None)


def test_from_fov_validates():
    for bad in [
        dict(width=0, height=10, vfov_deg=60, height_m=1.5),
        dict(width=10.5, height=10, vfov_deg=60, height_m=1.5),
        dict(width=10, height=10, vfov_deg=180, height_m=1.5),
        dict(width=10, height=10, vfov_deg=0, height_m=1.5),
        dict(width=10, height=10, vfov_deg=60, height_m=float("nan")),
        dict(width=10, height=10, vfov_deg=60, height_m=1.5, pitch_deg=90),
    ]:
        with pytest.raises(ValueError):
            Camera.from_fov(**bad)


def test_focal_length_and_intrinsics_from_vertical_fov():
    cam = Camera.from_fov(200, 100, 90.0, 1.5)
    # tan(45 deg) = 1: the half height (50 px) is the focal length.
    np.testing.assert_allclose(float(cam.focal_px), 50.0, rtol=1e-6)
    k = np.asarray(cam.intrinsics())
    np.testing.assert_allclose(k, [[50, 0, 100], [0, 50, 50], [0, 0, 1]], rtol=1e-6)
    assert k.dtype == np.float32
    # The horizontal FOV follows from the aspect ratio (2 atan(100 / 50)); the leftmost pixel
    # centre sits half a pixel inside it, and the left of the image is +left.
    rays = np.asarray(pixel_rays(cam))
    edge = math.degrees(math.atan2(rays[50, 0, 1], rays[50, 0, 0]))
    np.testing.assert_allclose(edge, math.degrees(math.atan(99.5 / 50)), atol=1e-3)


@pytest.mark.parametrize("pitch", [-20.0, 0.0, 15.0, 45.0])
def test_pixel_rays_match_an_independent_construction(pitch):
    cam = Camera.from_fov(20, 14, 75.0, 1.2, pitch)
    ours = np.asarray(pixel_rays(cam))
    assert ours.shape == (14, 20, 3) and ours.dtype == np.float32
    np.testing.assert_allclose(ours, sa.rays(20, 14, 75.0, pitch), atol=1e-5)
    optical = sa.camera_basis(pitch)[:, 2]
    np.testing.assert_allclose(ours @ optical, 1.0, atol=1e-5)


def test_pitched_down_camera_sees_floor_at_analytic_distance():
    h, pitch = 1.5, 30.0
    cam = Camera.from_fov(33, 25, 60.0, h, pitch)  # odd sizes: a pixel sits on the optical axis
    depth, _ = sa.render(33, 25, 60.0, h, pitch)
    # The optical axis meets the floor at slant range h / sin(pitch), i.e. planar depth.
    np.testing.assert_allclose(depth[12, 16], h / math.sin(math.radians(pitch)), rtol=1e-9)
    points, valid = depth_to_points(jnp.asarray(depth, jnp.float32), cam, max_depth_m=100.0)
    points, valid = np.asarray(points), np.asarray(valid)
    np.testing.assert_allclose(
        points[12, 16], [h / math.tan(math.radians(pitch)), 0.0, 0.0], atol=1e-5
    )
    # Rows above the horizon (vfov/2 = 30 deg = pitch: row 0 is just above it) see nothing.
    assert valid.sum() == np.isfinite(depth).sum() and valid.sum() > 0
    np.testing.assert_allclose(points[valid][:, 2], 0.0, atol=2e-5)
    # Lower rows land nearer, and the camera looks forward: every floor point is ahead.
    assert (points[valid][:, 0] > 0).all()
    fwd = points[:, 16, 0]
    ok = valid[:, 16]
    assert (np.diff(fwd[ok]) < 0).all()


def test_pitch_up_is_the_other_sign():
    # Looking up 20 degrees with a 30 degree vertical FOV: no ray reaches the floor.
    depth, _ = sa.render(16, 12, 30.0, 1.5, -20.0)
    assert not np.isfinite(depth).any()
    down, _ = sa.render(16, 12, 30.0, 1.5, 20.0)
    assert np.isfinite(down).all()


@jax.jit
def _round_trip(depth, cam):
    points, valid = depth_to_points(depth, cam)
    uv, z = point_to_pixel(points, cam)
    return valid, uv, z


@SETTINGS
@given(
    # A few image sizes (each compiles once); everything else varies freely.
    size=st.sampled_from([(3, 4), (16, 12), (33, 25)]),
    vfov=st.floats(20.0, 120.0),
    pitch=st.floats(-60.0, 60.0),
    cam_h=st.floats(0.2, 2.0),
    seed=st.integers(0, 2**31 - 1),
)
def test_depth_to_points_point_to_pixel_round_trip(size, vfov, pitch, cam_h, seed):
    w, h = size
    cam = Camera.from_fov(w, h, vfov, cam_h, pitch)
    depth = np.random.default_rng(seed).uniform(0.1, 9.0, (h, w)).astype(np.float32)
    valid, uv, z = _round_trip(depth, cam)
    assert bool(valid.all())
    vv, uu = np.meshgrid(np.arange(h) + 0.5, np.arange(w) + 0.5, indexing="ij")
    np.testing.assert_allclose(np.asarray(uv[..., 0]), uu, atol=2e-3)
    np.testing.assert_allclose(np.asarray(uv[..., 1]), vv, atol=2e-3)
    np.testing.assert_allclose(np.asarray(z), depth, rtol=1e-4)


@SETTINGS
@given(
    fwd=st.floats(0.2, 8.0),
    left=st.floats(-5.0, 5.0),
    up=st.floats(0.0, 3.0),
    pitch=st.floats(-40.0, 40.0),
)
def test_point_to_pixel_then_back_returns_the_point(fwd, left, up, pitch):
    cam = Camera.from_fov(32, 24, 90.0, 1.5, pitch)
    point = jnp.array([fwd, left, up], jnp.float32)
    uv, z = point_to_pixel(point, cam)
    if float(z) <= 0.05:
        return  # behind or beside the camera: no pixel to go back through
    f = 12.0 / math.tan(math.radians(45.0))
    xn, yn = (float(uv[0]) - 16.0) / f, (float(uv[1]) - 12.0) / f
    basis = sa.camera_basis(pitch)
    ray = basis @ np.array([xn, yn, 1.0])
    back = np.array([0.0, 0.0, 1.5]) + float(z) * ray
    np.testing.assert_allclose(back, [fwd, left, up], atol=1e-3)


def test_bad_depth_is_invalid_and_never_nan():
    cam = Camera.from_fov(6, 1, 60.0, 1.5)
    depth = jnp.array([[np.nan, np.inf, -np.inf, 0.0, -1.0, 2.0]], jnp.float32)
    points, valid = depth_to_points(depth, cam, max_depth_m=5.0)
    assert np.asarray(valid).tolist() == [[False] * 5 + [True]]
    assert np.isfinite(np.asarray(points)).all()
    np.testing.assert_array_equal(np.asarray(points)[0, :5], 0.0)
    _, valid = depth_to_points(jnp.array([[5.0, 5.0001, 50.0, 1, 1, 1]]), cam, max_depth_m=5.0)
    assert np.asarray(valid).tolist() == [[True, False, False, True, True, True]]


def test_depth_shape_and_dtype_errors_name_the_value():
    cam = Camera.from_fov(8, 6, 60.0, 1.5)
    with pytest.raises(ValueError, match=r"\(5, 8\)"):
        depth_to_points(jnp.ones((5, 8)), cam)
    with pytest.raises(TypeError, match="int32"):
        depth_to_points(jnp.ones((6, 8), jnp.int32), cam)


def test_float32_throughout_even_for_float64_input():
    cam = Camera.from_fov(8, 6, 60.0, 1.5, 10.0)
    points, valid = depth_to_points(np.ones((6, 8), np.float64), cam)
    assert points.dtype == jnp.float32 and valid.dtype == jnp.bool_
    assert pixel_rays(cam).dtype == jnp.float32
    uv, z = point_to_pixel(points, cam)
    assert uv.dtype == jnp.float32 and z.dtype == jnp.float32


def test_vmap_over_camera_pitch_equals_loop():
    cams = [Camera.from_fov(10, 8, 60.0, 1.5, p) for p in (0.0, 10.0, 35.0)]
    batched = Camera(10, 8, jnp.full(3, 60.0), jnp.full(3, 1.5), jnp.array([0.0, 10.0, 35.0]))
    depth = jnp.full((8, 10), 2.0)
    out = jax.vmap(lambda c: depth_to_points(depth, c)[0])(batched)
    for i, cam in enumerate(cams):
        np.testing.assert_allclose(
            np.asarray(out[i]), np.asarray(depth_to_points(depth, cam)[0]), atol=1e-6
        )
