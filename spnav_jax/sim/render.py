"""Ray casting RGB, planar depth and instance segmentation against axis-aligned boxes.

The camera is ``spnav_jax.camera``'s pinhole: ``pixel_rays(camera)`` gives each pixel's ray in the
agent frame (forward, left, up) scaled so its optical-axis component is 1, hence the ray parameter
of a hit *is* the planar depth. The rays go to the world by eq. 7 (``geometry.ego_to_world`` with
the pose's heading; world y = up) from the camera origin ``(pose.x, camera.height_m, pose.z)``.

The scene is the boxes of a :class:`~spnav_jax.sim.scene.SceneArrays` plus the floor plane y = 0
and a ceiling plane y = ``ceiling_m``. A ray that hits nothing within ``far_m`` (possible only
outside a closed house) gets depth 0 ("no return", which ``depth_to_points`` treats as
invalid), instance 0 and a black pixel. Instance 0 is also the floor and the ceiling.

Speed (PERFORMANCE-NOTES, then measured in bench/bench_sim.py): the image is cut into tiles of
about ``tile`` x ``tile`` pixels; each tile keeps only the boxes that can intersect its frustum
(the cone of its 4 corner rays; ~5 of 64 boxes at 64 px tiles in our houses), sorts them first,
and visits them in chunks of ``chunk`` boxes (a dynamic trip count) with a running nearest hit,
laid out [chunk, rays] so the reduction is elementwise. The nearest hit's (depth, box index) is
packed into one int32 (positive float32 bit patterns sort like the floats) so one ``min`` finds
it; the winner's exact depth, face and colour are gathered (per column) afterwards. ``tile=0``
visits every box for every ray (the PERFORMANCE-NOTES baseline). ``render_batch`` maps over
small groups of cameras (``lax.map`` of a ``vmap``), which beat one wide vmap on CPU.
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
DEFAULT_CHUNK = 8
DEFAULT_TILE = 64
DEFAULT_GROUP = 4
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
    return _origin(pose, camera), dirs


def _origin(pose: Pose2D, camera: Camera) -> jax.Array:
    return jnp.stack(
        [
            jnp.asarray(pose.x, jnp.float32),
            jnp.asarray(camera.height_m, jnp.float32),
            jnp.asarray(pose.z, jnp.float32),
        ]
    )


def _safe_inv(d: jax.Array) -> jax.Array:
    tiny = jnp.float32(1e-12)
    return 1.0 / jnp.where(jnp.abs(d) < tiny, jnp.where(d < 0, -tiny, tiny), d)


# Inactive (padding) boxes become a point this far away: never nearer than a real hit and
# beyond any far plane, so the inner loop needs no mask.
_FAR_POINT = 1.0e7


def _chunk_key(lo, hi, idx, ix, iy, iz, idx_mask: int) -> jax.Array:
    """``[R]`` min packed key of rays (inverse directions ``ix, iy, iz [R]``) against a chunk.

    ``lo, hi [C, 3]`` are box corners relative to the camera origin, ``idx [C]`` box indices.
    """
    tx1, tx2 = lo[:, 0:1] * ix[None], hi[:, 0:1] * ix[None]
    ty1, ty2 = lo[:, 1:2] * iy[None], hi[:, 1:2] * iy[None]
    tz1, tz2 = lo[:, 2:3] * iz[None], hi[:, 2:3] * iz[None]
    tnear = jnp.maximum(
        jnp.maximum(jnp.minimum(tx1, tx2), jnp.minimum(ty1, ty2)), jnp.minimum(tz1, tz2)
    )
    tfar = jnp.minimum(
        jnp.minimum(jnp.maximum(tx1, tx2), jnp.maximum(ty1, ty2)), jnp.maximum(tz1, tz2)
    )
    hit = (tnear <= tfar) & (tnear > 0)
    key = (jax.lax.bitcast_convert_type(tnear, jnp.int32) & ~idx_mask) | idx[:, None]
    return jnp.min(jnp.where(hit, key, _INT_MAX), axis=0)


def _relative_boxes(arrays: SceneArrays, origin, chunk: int):
    """Box corners relative to the origin, padded to a multiple of ``chunk`` with far points."""
    n = arrays.box_min.shape[0]
    n_pad = -(-n // chunk) * chunk
    act = arrays.active[:, None]
    far = jnp.float32(_FAR_POINT)
    lo = jnp.where(act, arrays.box_min, far) - origin[None]
    hi = jnp.where(act, arrays.box_max, far) - origin[None]
    pad = ((0, n_pad - n), (0, 0))
    lo = jnp.pad(lo, pad, constant_values=_FAR_POINT)
    hi = jnp.pad(hi, pad, constant_values=_FAR_POINT)
    active = jnp.pad(arrays.active, (0, n_pad - n))
    return lo, hi, active, jnp.arange(n_pad, dtype=jnp.int32)


def _nearest_box(lo, hi, idx, inv, chunk: int, idx_mask: int) -> jax.Array:
    """``[R]`` packed (depth bits | box index) of each ray's nearest box hit (INT_MAX: none)."""
    ix, iy, iz = inv[:, 0], inv[:, 1], inv[:, 2]
    best = jnp.full(inv.shape[:1], _INT_MAX, jnp.int32)
    for k in range(lo.shape[0] // chunk):
        sl = slice(k * chunk, (k + 1) * chunk)
        best = jnp.minimum(best, _chunk_key(lo[sl], hi[sl], idx[sl], ix, iy, iz, idx_mask))
    return best


def _tile_shape(n: int, tile: int) -> tuple[int, int]:
    """(tiles, tile size) covering ``n`` pixels with tiles of about ``tile`` pixels."""
    count = max(1, round(n / tile))
    return count, -(-n // count)


def _frustum_visible(lo, hi, active, corners) -> jax.Array:
    """``[N]`` bool: the box may intersect the cone spanned by 4 corner rays ``[4, 3]`` (in order
    around the tile). Conservative: a box is dropped only when it lies wholly outside a plane."""
    centre = jnp.sum(corners, axis=0)
    normals = jnp.cross(corners, jnp.roll(corners, -1, axis=0))
    normals = jnp.where((normals @ centre)[:, None] < 0, -normals, normals)
    normals = jnp.concatenate([normals, centre[None]], axis=0)  # + the near half-space
    normals = normals / jnp.maximum(jnp.linalg.norm(normals, axis=-1, keepdims=True), 1e-20)
    far_vertex = jnp.where(normals[:, None, :] > 0, hi[None], lo[None])  # [5, N, 3]
    inside = jnp.sum(far_vertex * normals[:, None, :], axis=-1) >= -1e-4
    return active & jnp.all(inside, axis=0)


def _box_table(arrays: SceneArrays) -> jax.Array:
    """``[11, N]`` columns (min xyz, max xyz, rgb, instance, active) of the boxes."""
    return jnp.concatenate(
        [
            arrays.box_min.T,
            arrays.box_max.T,
            arrays.color.T,
            arrays.instance[None].astype(jnp.float32),
            arrays.active[None].astype(jnp.float32),
        ],
        axis=0,
    ).astype(jnp.float32)


def _shade(table, origin, d, inv, best, idx_mask: int, ceiling_m: float, far_m: float):
    """Exact depth, face shading, floor / ceiling, colour and instance of ``[R]`` rays.

    Returns ``((r, g, b) uint8 [R] each, depth [R], instance [R])``.
    """
    n = table.shape[1]
    idx = best & idx_mask
    # A padding box (a far point) can only be "hit" by a ray through that exact point.
    box_hit = (best != _INT_MAX) & (idx < n)
    # One 1-D gather per column: ~4x cheaper than gathering [R, 11] rows on XLA:CPU.
    col = [c[jnp.where(box_hit, idx, 0)] for c in table]
    box_hit = box_hit & (col[10] > 0.5)
    # Exact depth and face of the winning box.
    tmin_axes = [
        jnp.minimum((col[a] - origin[a]) * inv[:, a], (col[3 + a] - origin[a]) * inv[:, a])
        for a in range(3)
    ]
    t_near = jnp.maximum(jnp.maximum(tmin_axes[0], tmin_axes[1]), tmin_axes[2])
    t_box = jnp.where(box_hit, t_near, jnp.inf)
    face = jnp.where(
        tmin_axes[0] >= jnp.maximum(tmin_axes[1], tmin_axes[2]),
        0,
        jnp.where(tmin_axes[1] >= tmin_axes[2], 1, 2),
    )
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
    px = origin[0] + t_plane * d[:, 0]
    pz = origin[2] + t_plane * d[:, 2]
    checker = (jnp.floor(px / FLOOR_TILE_M) + jnp.floor(pz / FLOOR_TILE_M)) % 2
    floor_gain = 0.88 + 0.12 * checker
    is_floor = t_floor <= t_ceil
    # Planar channels ([R] each): interleaving to [..., 3] once at the end is much cheaper on
    # XLA:CPU than carrying a minor dimension of 3 through the shading and the untiling.
    rgb = []
    for c, floor_c, ceil_c in zip(
        col[6:9], category_color("Floor"), category_color("Ceiling"), strict=True
    ):
        plane_c = jnp.where(is_floor, jnp.float32(floor_c) * floor_gain, jnp.float32(ceil_c))
        v = jnp.where(use_box, c * shade, plane_c)
        v = jnp.where(valid, v, 0.0)
        rgb.append(jnp.clip(jnp.round(v * 255.0), 0, 255).astype(jnp.uint8))
    instance = jnp.where(valid & use_box & box_hit, col[9].astype(jnp.int32), 0)
    return tuple(rgb), depth, instance


def _render(
    arrays: SceneArrays,
    pose: Pose2D,
    camera: Camera,
    ceiling_m: float,
    chunk: int,
    far_m: float,
    tile: int,
) -> Observation:
    h, w = camera.height, camera.width
    origin = _origin(pose, camera)
    lo, hi, active, idx = _relative_boxes(arrays, origin, chunk)
    idx_mask = (1 << max(1, math.ceil(math.log2(lo.shape[0])))) - 1
    table = _box_table(arrays)
    heading = Pose2D(jnp.zeros_like(pose.theta), jnp.zeros_like(pose.theta), pose.theta)
    rays = pixel_rays(camera)  # agent frame (forward, left, up)
    if tile <= 0:
        ty, th, tx, tw = 1, h, 1, w
    else:
        (ty, th), (tx, tw) = _tile_shape(h, tile), _tile_shape(w, tile)
    # Edge-replicated padding keeps every padded ray inside its tile's corner cone.
    rays = jnp.pad(rays, ((0, ty * th - h), (0, tx * tw - w), (0, 0)), mode="edge")
    rays = rays.reshape(ty, th, tx, tw, 3).transpose(0, 2, 1, 3, 4).reshape(ty * tx, th * tw, 3)
    corner_ids = jnp.array([0, tw - 1, th * tw - 1, (th - 1) * tw])

    def one_tile(ego):
        dx, dz = ego_to_world(ego[:, 0], ego[:, 1], heading)
        d = jnp.stack([dx, ego[:, 2], dz], axis=-1)
        inv = _safe_inv(d)
        if tile <= 0:
            best = _nearest_box(lo, hi, idx, inv, chunk, idx_mask)
        else:
            best = _nearest_box_culled(lo, hi, active, idx, inv, d[corner_ids], chunk, idx_mask)
        return _shade(table, origin, d, inv, best, idx_mask, ceiling_m, far_m)

    rgb, depth, instance = jax.lax.map(one_tile, rays)

    def untile(x):
        x = x.reshape((ty, tx, th, tw) + x.shape[2:])
        x = jnp.swapaxes(x, 1, 2).reshape((ty * th, tx * tw) + x.shape[4:])
        return x[:h, :w]

    rgb = jnp.stack([untile(c) for c in rgb], axis=-1)
    return Observation(rgb, untile(depth), untile(instance))


def _nearest_box_culled(lo, hi, active, idx, inv, corners, chunk: int, idx_mask: int):
    """``[Rt]`` packed keys of one tile, visiting only the chunks of boxes in its frustum."""
    vis = _frustum_visible(lo, hi, active, corners)
    order = jnp.argsort(~vis, stable=True)
    lo_s, hi_s, idx_s = lo[order], hi[order], idx[order]
    n_chunks = (jnp.sum(vis, dtype=jnp.int32) + chunk - 1) // chunk
    ix, iy, iz = inv[:, 0], inv[:, 1], inv[:, 2]

    def body(k, best):
        start = k * chunk
        bl = jax.lax.dynamic_slice_in_dim(lo_s, start, chunk)
        bh = jax.lax.dynamic_slice_in_dim(hi_s, start, chunk)
        bi = jax.lax.dynamic_slice_in_dim(idx_s, start, chunk)
        return jnp.minimum(best, _chunk_key(bl, bh, bi, ix, iy, iz, idx_mask))

    return jax.lax.fori_loop(0, n_chunks, body, jnp.full(inv.shape[:1], _INT_MAX, jnp.int32))


@functools.partial(jax.jit, static_argnames=("ceiling_m", "chunk", "far_m", "tile"))
def render(
    arrays: SceneArrays,
    pose: Pose2D,
    camera: Camera,
    ceiling_m: float = CEILING_M,
    chunk: int = DEFAULT_CHUNK,
    far_m: float = FAR_M,
    tile: int = DEFAULT_TILE,
) -> Observation:
    """Render one frame (jit-compiled; vmap over ``arrays``/``pose`` for a batch).

    Args:
      arrays: the scene, ``N`` boxes (unbatched leaves).
      pose: agent pose with scalar leaves.
      camera: the camera (its width/height are static).
      ceiling_m: height of the ceiling plane (static).
      chunk: boxes per ray-casting chunk (static; a speed knob only).
      far_m: far clipping distance (static): hits beyond it are "no return" (depth 0).
      tile: image tile side in pixels for per-tile frustum culling (static; 0: no culling).
    """
    return _render(arrays, pose, camera, ceiling_m, chunk, far_m, tile)


@functools.partial(jax.jit, static_argnames=("ceiling_m", "chunk", "group", "far_m", "tile"))
def render_batch(
    arrays: SceneArrays,
    poses: Pose2D,
    camera: Camera,
    ceiling_m: float = CEILING_M,
    chunk: int = DEFAULT_CHUNK,
    group: int = DEFAULT_GROUP,
    far_m: float = FAR_M,
    tile: int = DEFAULT_TILE,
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
    one = functools.partial(
        _render, camera=camera, ceiling_m=ceiling_m, chunk=chunk, far_m=far_m, tile=tile
    )
    if shared:
        out = jax.lax.map(lambda p: jax.vmap(lambda q: one(arrays, q))(p), poses_g)
    else:
        arrays_g = jax.tree_util.tree_map(grouped, arrays)
        out = jax.lax.map(lambda ap: jax.vmap(one)(*ap), (arrays_g, poses_g))
    return jax.tree_util.tree_map(lambda x: x.reshape((n_groups * g,) + x.shape[2:])[:b], out)
