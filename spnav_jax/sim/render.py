"""Ray casting RGB, planar depth and instance segmentation against axis-aligned boxes.

The camera is ``spnav_jax.camera``'s pinhole: ``pixel_rays(camera)`` gives each pixel's ray in the
agent frame (forward, left, up) scaled so its optical-axis component is 1, hence the ray parameter
of a hit *is* the planar depth. The rays go to the world by eq. 7 (``geometry.ego_to_world`` with
the pose's heading; world y = up) from the camera origin ``(pose.x, camera.height_m, pose.z)``.

The scene is the boxes of a :class:`~spnav_jax.sim.scene.SceneArrays` plus the floor plane y = 0
and a ceiling plane y = ``ceiling_m``. A ray that hits nothing within ``far_m`` (possible only
outside a closed house) gets depth 0 ("no return", which ``depth_to_points`` treats as
invalid), instance 0 and a black pixel. Instance 0 is also the floor and the ceiling.

Speed (PERFORMANCE-NOTES): boxes are visited in chunks of ``chunk`` boxes with a running nearest
hit per ray, the box arrays laid out [chunk, rays] so the reduction is elementwise; the nearest
hit's (depth, box index) is packed into one int32 (positive float32 bit patterns sort like the
floats) so one ``min`` finds it, and the winner's exact depth and face are recomputed afterwards.
``render_batch`` maps over small groups of cameras (``lax.map``), which beat one wide vmap on CPU.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from spnav_jax.camera import Camera, pixel_rays
from spnav_jax.geometry import Pose2D, ego_to_world
from spnav_jax.sim.scene import CEILING_M, SceneArrays, category_color

__all__ = ["Observation", "render", "render_batch", "world_rays", "FLOOR_TILE_M", "FAR_M"]

FLOOR_TILE_M = 0.5
# AI2-THOR's default camera far plane.
FAR_M = 20.0
_INT_MAX = jnp.iinfo(jnp.int32).max
# Face shading: +y (top) faces brightest, then x faces, z faces, -y (bottom) faces.
_SHADE_TOP, _SHADE_X, _SHADE_Z, _SHADE_BOTTOM = 1.0, 0.82, 0.68, 0.55


class Observation(NamedTuple):
    """One frame.

    Attributes:
      rgb: ``[H, W, 3]`` uint8.
      depth: ``[H, W]`` float32 planar depth in metres (0 where nothing was hit).
      instance: ``[H, W]`` int32 instance id (0: nothing, floor or ceiling).
    """

    rgb: jax.Array
    depth: jax.Array
    instance: jax.Array


def world_rays(pose: Pose2D, camera: Camera) -> tuple[jax.Array, jax.Array]:
    """Camera origin ``[3]`` and per-pixel world ray directions ``[H, W, 3]`` (x, y, z).

    A ray's component along the optical axis is 1 (planar-depth scaling).
    """
    rays = pixel_rays(camera)
    heading = Pose2D(jnp.zeros_like(pose.theta), jnp.zeros_like(pose.theta), pose.theta)
    dx, dz = ego_to_world(rays[..., 0], rays[..., 1], heading)
    dirs = jnp.stack([dx, rays[..., 2], dz], axis=-1)
    origin = jnp.stack(
        [
            jnp.asarray(pose.x, jnp.float32),
            jnp.asarray(camera.height_m, jnp.float32),
            jnp.asarray(pose.z, jnp.float32),
        ]
    )
    return origin, dirs


def _safe_inv(d: jax.Array) -> jax.Array:
    tiny = jnp.float32(1e-12)
    return 1.0 / jnp.where(jnp.abs(d) < tiny, jnp.where(d < 0, -tiny, tiny), d)


def _nearest_box(arrays: SceneArrays, origin, inv, chunk: int) -> jax.Array:
    """``[R]`` packed (depth bits | box index) of each ray's nearest box hit (INT_MAX: none)."""
    n = arrays.box_min.shape[0]
    bits = max(1, math.ceil(math.log2(n)))
    idx_mask = (1 << bits) - 1
    n_pad = -(-n // chunk) * chunk
    pad = n_pad - n
    lo = jnp.pad(arrays.box_min - origin[None], ((0, pad), (0, 0)))
    hi = jnp.pad(arrays.box_max - origin[None], ((0, pad), (0, 0)))
    active = jnp.pad(arrays.active, (0, pad))
    box_idx = jnp.arange(n_pad, dtype=jnp.int32)
    ix, iy, iz = inv[:, 0], inv[:, 1], inv[:, 2]
    best = jnp.full(inv.shape[:1], _INT_MAX, jnp.int32)
    for k in range(n_pad // chunk):
        sl = slice(k * chunk, (k + 1) * chunk)
        bl, bh = lo[sl], hi[sl]
        tx1, tx2 = bl[:, 0:1] * ix[None], bh[:, 0:1] * ix[None]
        ty1, ty2 = bl[:, 1:2] * iy[None], bh[:, 1:2] * iy[None]
        tz1, tz2 = bl[:, 2:3] * iz[None], bh[:, 2:3] * iz[None]
        tnear = jnp.maximum(
            jnp.maximum(jnp.minimum(tx1, tx2), jnp.minimum(ty1, ty2)), jnp.minimum(tz1, tz2)
        )
        tfar = jnp.minimum(
            jnp.minimum(jnp.maximum(tx1, tx2), jnp.maximum(ty1, ty2)), jnp.maximum(tz1, tz2)
        )
        hit = (tnear <= tfar) & (tnear > 0) & active[sl, None]
        key = (jax.lax.bitcast_convert_type(tnear, jnp.int32) & ~idx_mask) | box_idx[sl, None]
        best = jnp.minimum(best, jnp.min(jnp.where(hit, key, _INT_MAX), axis=0))
    return best, idx_mask


def _render(
    arrays: SceneArrays, pose: Pose2D, camera: Camera, ceiling_m: float, chunk: int, far_m: float
) -> Observation:
    h, w = camera.height, camera.width
    origin, dirs = world_rays(pose, camera)
    d = dirs.reshape(-1, 3)
    inv = _safe_inv(d)
    best, idx_mask = _nearest_box(arrays, origin, inv, chunk)
    box_hit = best != _INT_MAX
    idx = jnp.where(box_hit, best & idx_mask, 0)
    # Exact depth and face of the winning box.
    t1 = (arrays.box_min[idx] - origin[None]) * inv
    t2 = (arrays.box_max[idx] - origin[None]) * inv
    tmin_axes = jnp.minimum(t1, t2)
    t_box = jnp.where(box_hit, jnp.max(tmin_axes, axis=-1), jnp.inf)
    face = jnp.argmax(tmin_axes, axis=-1)
    dy = d[:, 1]
    t_floor = jnp.where(dy < 0, -origin[1] * inv[:, 1], jnp.inf)
    t_ceil = jnp.where(dy > 0, (ceiling_m - origin[1]) * inv[:, 1], jnp.inf)
    t_plane = jnp.minimum(t_floor, t_ceil)
    use_box = t_box <= t_plane
    t = jnp.minimum(t_box, t_plane)
    valid = jnp.isfinite(t) & (t <= far_m)
    depth = jnp.where(valid, t, 0.0)

    shade = jnp.where(
        face == 0,
        _SHADE_X,
        jnp.where(face == 2, _SHADE_Z, jnp.where(dy < 0, _SHADE_TOP, _SHADE_BOTTOM)),
    )
    box_rgb = arrays.color[idx] * shade[:, None]
    px = origin[0] + t_plane * d[:, 0]
    pz = origin[2] + t_plane * d[:, 2]
    tile = (jnp.floor(px / FLOOR_TILE_M) + jnp.floor(pz / FLOOR_TILE_M)) % 2
    floor_rgb = jnp.asarray(category_color("Floor"), jnp.float32)[None] * (
        0.88 + 0.12 * tile[:, None]
    )
    ceil_rgb = jnp.broadcast_to(jnp.asarray(category_color("Ceiling"), jnp.float32), box_rgb.shape)
    plane_rgb = jnp.where((t_floor <= t_ceil)[:, None], floor_rgb, ceil_rgb)
    rgb = jnp.where(use_box[:, None], box_rgb, plane_rgb)
    rgb = jnp.where(valid[:, None], rgb, 0.0)
    rgb = jnp.clip(jnp.round(rgb * 255.0), 0, 255).astype(jnp.uint8)
    instance = jnp.where(valid & use_box & box_hit, arrays.instance[idx], 0)
    return Observation(rgb.reshape(h, w, 3), depth.reshape(h, w), instance.reshape(h, w))


@functools.partial(jax.jit, static_argnames=("ceiling_m", "chunk", "far_m"))
def render(
    arrays: SceneArrays,
    pose: Pose2D,
    camera: Camera,
    ceiling_m: float = CEILING_M,
    chunk: int = 32,
    far_m: float = FAR_M,
) -> Observation:
    """Render one frame (jit-compiled; vmap over ``arrays``/``pose`` for a batch).

    Args:
      arrays: the scene, ``N`` boxes (unbatched leaves).
      pose: agent pose with scalar leaves.
      camera: the camera (its width/height are static).
      ceiling_m: height of the ceiling plane (static).
      chunk: boxes per ray-casting chunk (static; a speed knob only).
      far_m: far clipping distance (static): hits beyond it are "no return" (depth 0).
    """
    return _render(arrays, pose, camera, ceiling_m, chunk, far_m)


@functools.partial(jax.jit, static_argnames=("ceiling_m", "chunk", "group", "far_m"))
def render_batch(
    arrays: SceneArrays,
    poses: Pose2D,
    camera: Camera,
    ceiling_m: float = CEILING_M,
    chunk: int = 32,
    group: int = 4,
    far_m: float = FAR_M,
) -> Observation:
    """Render ``B`` frames: ``[B]`` poses; arrays shared ``[N, ...]`` or per frame ``[B, N, ...]``.

    Cameras are rendered ``group`` at a time (vmap inside ``lax.map``); B need not be a multiple
    of ``group`` (the batch is padded and the padding dropped). Returns ``[B, ...]`` leaves.
    """
    b = poses.x.shape[0]
    shared = arrays.box_min.ndim == 2
    g = max(1, min(group, b))
    n_groups = -(-b // g)
    pad = n_groups * g - b

    def grouped(x):
        x = jnp.concatenate([x, jnp.repeat(x[-1:], pad, axis=0)], axis=0) if pad else x
        return x.reshape((n_groups, g) + x.shape[1:])

    poses_g = jax.tree_util.tree_map(grouped, poses)
    one = functools.partial(_render, camera=camera, ceiling_m=ceiling_m, chunk=chunk, far_m=far_m)
    if shared:
        out = jax.lax.map(lambda p: jax.vmap(lambda q: one(arrays, q))(p), poses_g)
    else:
        arrays_g = jax.tree_util.tree_map(grouped, arrays)
        out = jax.lax.map(lambda ap: jax.vmap(one)(*ap), (arrays_g, poses_g))
    return jax.tree_util.tree_map(lambda x: x.reshape((n_groups * g,) + x.shape[2:])[:b], out)
