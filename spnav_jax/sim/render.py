"""Ray casting RGB, planar depth and instance segmentation against boxes, oriented boxes and
vertical cylinders (:mod:`spnav_jax.sim.shapes`).

The camera is ``spnav_jax.camera``'s pinhole: ``pixel_rays(camera)`` gives each pixel's ray in the
agent frame (forward, left, up) scaled so its optical-axis component is 1, hence the ray parameter
of a hit *is* the planar depth. The rays go to the world by eq. 7 (``geometry.ego_to_world`` with
the pose's heading; world y = up) from the camera origin ``(pose.x, camera.height_m, pose.z)``.

The scene is the primitives of a :class:`~spnav_jax.sim.scene.SceneArrays` plus the floor plane
y = 0 and a ceiling plane y = ``ceiling_m``. A ray that hits nothing within ``far_m`` (possible
only outside a closed house) gets depth 0 ("no return", which ``depth_to_points`` treats as
invalid), instance 0 and a black pixel. Instance 0 is also the floor and the ceiling.

Speed (PERFORMANCE-NOTES, then measured in bench/bench_sim.py): the image is cut into tiles of
about ``tile`` x ``tile`` pixels; each tile keeps only the primitives that can intersect its
frustum (the cone of its 4 corner rays), sorts them first (oriented boxes, then cylinders, each
kind with its own intersection) and visits them in chunks of ``chunk`` (a dynamic trip count)
with a running nearest hit, laid out [chunk, rays] so the reduction is elementwise. The nearest
hit's (depth, index) is packed into one int32 (positive float32 bit patterns sort like the
floats) so one ``min`` finds it; the winner's columns are gathered (one column at a time) and
it is intersected once more in its own frame for the exact depth, normal and colour. ``tile=0``
visits every primitive for every ray (the PERFORMANCE-NOTES baseline). ``render_batch`` maps
over small groups of cameras (``lax.map`` of a ``vmap``), which beat one wide vmap on CPU; on
the ProcTHOR-style houses 96-pixel tiles and pairs of cameras measured best, on the box houses
64-pixel tiles and groups of 4 (bench/README.md).
Visiting the primitives front to back with an early exit once every ray of a tile had a nearer
hit was measured too: no faster (a tile almost always has a ray that sees to the far wall).
One ``render_batch`` call keeps about 1.3 of 2 cores busy; :func:`render_batch_threaded` splits
a batch over a :class:`~spnav_jax.core.executor.HostExecutor`'s threads (one XLA call each) for
the rest (1.45-1.65x at B = 8-32 on 2 cores).
"""

from __future__ import annotations

import functools
import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from spnav_jax.camera import Camera, pixel_rays
from spnav_jax.core.executor import HostExecutor
from spnav_jax.geometry import Pose2D, ego_to_world
from spnav_jax.sim import shapes
from spnav_jax.sim.scene import CEILING_M, SceneArrays, category_color

__all__ = [
    "Observation",
    "render",
    "render_batch",
    "render_batch_threaded",
    "world_rays",
    "FLOOR_TILE_M",
    "FAR_M",
]

FLOOR_TILE_M = 0.5
# AI2-THOR's default camera far plane.
FAR_M = 20.0
DEFAULT_CHUNK = 8
# (tile, group) measured best (bench/README.md): box-only scenes, scenes with shapes. The box
# houses keep the values they were tuned and recorded with (their frames stay bit for bit).
BOX_DEFAULTS = (64, 4)
SHAPE_DEFAULTS = (96, 2)


def _defaults(arrays: SceneArrays, tile: int | None, group: int | None) -> tuple[int, int]:
    """(tile, group): the given values, or the defaults of the scene's kind."""
    dt, dg = SHAPE_DEFAULTS if arrays.shape_center.shape[-2] else BOX_DEFAULTS
    return (dt if tile is None else tile), (dg if group is None else group)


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


def _shape_table(arrays: SceneArrays) -> jax.Array:
    """``[15, M]`` columns (centre, half, cos, sin, kind, rgb, instance, active, texture)."""
    return jnp.concatenate(
        [
            arrays.shape_center.T,
            arrays.shape_half.T,
            arrays.shape_rot.T,
            arrays.shape_kind[None].astype(jnp.float32),
            arrays.shape_color.T,
            arrays.shape_instance[None].astype(jnp.float32),
            arrays.shape_active[None].astype(jnp.float32),
            arrays.shape_texture[None].astype(jnp.float32),
        ],
        axis=0,
    ).astype(jnp.float32)


def _relative_shapes(arrays: SceneArrays, origin, chunk: int):
    """Shape centres relative to the origin (padding: far points), half extents, rotation, kind
    and world-box corners for culling, all padded to a multiple of ``chunk``."""
    m = arrays.shape_center.shape[0]
    m_pad = -(-m // chunk) * chunk
    act = arrays.shape_active[:, None]
    far = jnp.float32(_FAR_POINT)
    centre = jnp.where(act, arrays.shape_center, far) - origin[None]
    half = jnp.where(act, arrays.shape_half, 0.0)
    c, s = jnp.abs(arrays.shape_rot[:, 0]), jnp.abs(arrays.shape_rot[:, 1])
    cyl = arrays.shape_kind == shapes.CYLINDER
    ex = jnp.where(cyl, half[:, 0], c * half[:, 0] + s * half[:, 2])
    ez = jnp.where(cyl, half[:, 0], s * half[:, 0] + c * half[:, 2])
    ext = jnp.stack([ex, half[:, 1], ez], axis=-1)
    pad = ((0, m_pad - m), (0, 0))
    centre = jnp.pad(centre, pad, constant_values=_FAR_POINT)
    half = jnp.pad(half, pad)
    ext = jnp.pad(ext, pad)
    rot = jnp.pad(arrays.shape_rot, pad, constant_values=1.0)
    kind = jnp.pad(arrays.shape_kind, (0, m_pad - m))
    active = jnp.pad(arrays.shape_active, (0, m_pad - m))
    return centre, half, rot, kind, centre - ext, centre + ext, active


def _shape_interval(cx, cy, cz, hx, hy, hz, cs, sn, kind, dx, dy, dz, iy):
    """Ray parameters (t_near, t_far, t_xz_near) of rays from the origin against shapes.

    Shapes: centres relative to the origin ``c*``, half extents ``h*``, yaw ``cs, sn``, ``kind``;
    rays: directions ``d*`` and ``iy = 1 / dy``. Broadcasts (``[C, 1]`` against ``[1, R]`` in the
    inner loop, ``[R]`` against ``[R]`` when shading). ``t_near > t_far`` means a miss.
    """
    ox, oz = -cx, -cz  # the origin relative to the shape's centre
    olx, olz = ox * cs - oz * sn, ox * sn + oz * cs  # world -> local (inverse yaw)
    dlx, dlz = dx * cs - dz * sn, dx * sn + dz * cs
    ilx, ilz = _safe_inv(dlx), _safe_inv(dlz)
    tx1, tx2 = (-hx - olx) * ilx, (hx - olx) * ilx
    tz1, tz2 = (-hz - olz) * ilz, (hz - olz) * ilz
    box_near = jnp.maximum(jnp.minimum(tx1, tx2), jnp.minimum(tz1, tz2))
    box_far = jnp.minimum(jnp.maximum(tx1, tx2), jnp.maximum(tz1, tz2))
    a = jnp.maximum(dlx * dlx + dlz * dlz, 1e-12)
    b = olx * dlx + olz * dlz
    disc = b * b - a * (olx * olx + olz * olz - hx * hx)
    root = jnp.sqrt(jnp.maximum(disc, 0.0))
    ia = 1.0 / a
    cyl_near = jnp.where(disc >= 0, (-b - root) * ia, jnp.inf)
    cyl_far = jnp.where(disc >= 0, (-b + root) * ia, -jnp.inf)
    is_cyl = kind == shapes.CYLINDER
    xz_near = jnp.where(is_cyl, cyl_near, box_near)
    xz_far = jnp.where(is_cyl, cyl_far, box_far)
    ty1, ty2 = (cy - hy) * iy, (cy + hy) * iy
    t_near = jnp.maximum(xz_near, jnp.minimum(ty1, ty2))
    t_far = jnp.minimum(xz_far, jnp.maximum(ty1, ty2))
    return t_near, t_far, xz_near


def _shape_chunk_key(centre, half, rot, kind, idx, d, iy, idx_mask: int) -> jax.Array:
    """``[R]`` min packed key of rays (directions ``d [R, 3]``) against a chunk of shapes."""
    t_near, t_far, _ = _shape_interval(
        centre[:, 0:1],
        centre[:, 1:2],
        centre[:, 2:3],
        half[:, 0:1],
        half[:, 1:2],
        half[:, 2:3],
        rot[:, 0:1],
        rot[:, 1:2],
        kind[:, None],
        d[None, :, 0],
        d[None, :, 1],
        d[None, :, 2],
        iy[None],
    )
    hit = (t_near <= t_far) & (t_near > 0)
    key = (jax.lax.bitcast_convert_type(t_near, jnp.int32) & ~idx_mask) | idx[:, None]
    return jnp.min(jnp.where(hit, key, _INT_MAX), axis=0)


def _tri(x):
    """Triangle wave in [0, 1] with period 1 (a cheap stand-in for sin in the textures)."""
    return 2.0 * jnp.abs(x - jnp.floor(x) - 0.5)


def _texture_gain(tex, px, py, pz, nx, ny, nz, phase):
    """``[R]`` brightness factor of procedural textures at world hit points (1 for plain).

    wood: distorted rings along the grain; fabric: a fine weave; tiles: 0.3 m tiles with dark
    grout (on the two axes across the surface); paint: a faint low-frequency mottle. ``phase``
    (per instance) shifts the pattern so two pieces of one type differ.
    """
    q = 0.7 * px + 0.3 * pz + 0.2 * py + phase
    wood = 0.8 + 0.2 * _tri(22.0 * q + 1.5 * _tri(2.5 * (pz - px) + phase))
    fabric = 0.86 + 0.14 * _tri(90.0 * (px + py)) * _tri(90.0 * (pz - py))
    grout = jnp.maximum(
        jnp.maximum(
            jnp.where(jnp.abs(nx) < 0.5, _tri(px / 0.3), 0.0),
            jnp.where(jnp.abs(ny) < 0.5, _tri(py / 0.3), 0.0),
        ),
        jnp.where(jnp.abs(nz) < 0.5, _tri(pz / 0.3), 0.0),
    )
    tiles = jnp.where(grout > 0.93, 0.62, 0.96 + 0.04 * _tri(0.5 * (px + pz) / 0.3 + phase))
    paint = 0.95 + 0.05 * _tri(0.6 * px + 0.35 * pz + 0.45 * py + phase)
    return jnp.where(
        tex == 1,
        wood,
        jnp.where(tex == 2, fabric, jnp.where(tex == 3, tiles, jnp.where(tex == 4, paint, 1.0))),
    )


def _shade_boxes(table, origin, d, inv, best, idx_mask: int, light, ceiling_m, far_m):
    """:func:`_shade` for scenes of axis-aligned boxes only (the box houses, no shape arrays):
    the winner's exact depth and face from its slabs in the world axes. ``table``: the box
    columns (:func:`_box_table`). With ``light[0] == 0`` the colours are the box houses' fixed
    face shading, bit for bit as before the shapes existed.
    """
    n = table.shape[1]
    idx = best & idx_mask
    any_hit = best != _INT_MAX
    # A padding box (a far point) can only be "hit" by a ray through that exact point.
    box_hit = any_hit & (idx < n)
    # One 1-D gather per column: ~4x cheaper than gathering [R, 12] rows on XLA:CPU.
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
    # Box face normals (for the lit shading): against the ray along the face axis.
    nrm = [jnp.where(face == a, -jnp.sign(d[:, a]), 0.0) for a in range(3)]
    color = col[6:9]
    inst_f, tex_f = col[9], col[11]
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
    # The lit look (light[0] = 1): Lambert shading under the scene's sun and ambient light,
    # procedural textures on boxes, shapes and the floor.
    lit = light[0] > 0.5
    sun = light[3:6]
    lambert = jnp.maximum(nrm[0] * sun[0] + nrm[1] * sun[1] + nrm[2] * sun[2], 0.0)
    lit_shade = light[1] + light[2] * lambert
    hit_t = jnp.where(use_box, t_box, t_plane)
    hx, hy, hz = (origin[a] + hit_t * d[:, a] for a in range(3))
    gain = _texture_gain(tex_f, hx, hy, hz, nrm[0], nrm[1], nrm[2], 0.173 * inst_f)
    floor_tex = _texture_gain(light[9], hx, hy, hz, 0.0, 1.0, 0.0, 0.0)
    floor_shade = light[1] + light[2] * jnp.maximum(sun[1], 0.0)
    # Planar channels ([R] each): interleaving to [..., 3] once at the end is much cheaper on
    # XLA:CPU than carrying a minor dimension of 3 through the shading and the untiling.
    rgb = []
    for k, (c, floor_c, ceil_c) in enumerate(
        zip(color, category_color("Floor"), category_color("Ceiling"), strict=True)
    ):
        plane_c = jnp.where(is_floor, jnp.float32(floor_c) * floor_gain, jnp.float32(ceil_c))
        v = jnp.where(use_box, c * shade, plane_c)
        lit_plane = jnp.where(
            is_floor, light[6 + k] * floor_tex * floor_shade, light[10 + k] * light[1]
        )
        v = jnp.where(lit, jnp.where(use_box, c * gain * lit_shade, lit_plane), v)
        v = jnp.where(valid, v, 0.0)
        rgb.append(jnp.clip(jnp.round(v * 255.0), 0, 255).astype(jnp.uint8))
    instance = jnp.where(valid & use_box & box_hit, inst_f.astype(jnp.int32), 0)
    return tuple(rgb), depth, instance


def _box_table(arrays: SceneArrays) -> jax.Array:
    """``[12, N]`` columns (min xyz, max xyz, rgb, instance, active, texture) of the boxes."""
    return jnp.concatenate(
        [
            arrays.box_min.T,
            arrays.box_max.T,
            arrays.color.T,
            arrays.instance[None].astype(jnp.float32),
            arrays.active[None].astype(jnp.float32),
            arrays.texture[None].astype(jnp.float32),
        ],
        axis=0,
    ).astype(jnp.float32)


def _prim_table(arrays: SceneArrays, n_box: int) -> jax.Array:
    """``[15, n_box + M]`` columns (centre xyz, half xyz, cos, sin, kind, rgb, instance, active,
    texture) of every primitive, indexed like the packed keys: the ``N`` boxes (as oriented boxes
    of yaw 0), inactive padding up to ``n_box``, then the ``M`` shapes."""
    n = arrays.box_min.shape[0]
    lo, hi = arrays.box_min, arrays.box_max
    one, zero = jnp.ones((1, n), jnp.float32), jnp.zeros((1, n), jnp.float32)
    boxes = jnp.concatenate(
        [
            ((lo + hi) * 0.5).T,
            ((hi - lo) * 0.5).T,
            one,
            zero,
            zero + shapes.OBB,
            arrays.color.T,
            arrays.instance[None].astype(jnp.float32),
            arrays.active[None].astype(jnp.float32),
            arrays.texture[None].astype(jnp.float32),
        ],
        axis=0,
    ).astype(jnp.float32)
    parts = [boxes, jnp.zeros((15, n_box - n), jnp.float32), _shape_table(arrays)]
    return jnp.concatenate(parts, axis=1)


def _shade(table, origin, d, inv, best, idx_mask: int, light, ceiling_m, far_m):
    """Exact depth, shading, floor / ceiling, colour and instance of ``[R]`` rays.

    ``table``: :func:`_prim_table`'s columns. The winner of each ray (its packed key) is gathered
    once, one column at a time (~4x cheaper than gathering rows on XLA:CPU), and intersected again
    in its own frame: boxes and oriented boxes by slabs, cylinders by the quadratic. With
    ``light[0] == 0`` the colours are the box houses' fixed face shading.
    Returns ``((r, g, b) uint8 [R] each, depth [R], instance [R])``.
    """
    total = table.shape[1]
    idx = best & idx_mask
    # A padding primitive (a far point) can only be "hit" by a ray through that exact point.
    hit = (best != _INT_MAX) & (idx < total)
    col = [c[jnp.where(hit, idx, 0)] for c in table]
    hit = hit & (col[13] > 0.5)
    cx, cy, cz = col[0] - origin[0], col[1] - origin[1], col[2] - origin[2]
    hx, hy, hz, cs, sn = col[3], col[4], col[5], col[6], col[7]
    is_cyl = col[8] == shapes.CYLINDER
    dx, dy, dz = d[:, 0], d[:, 1], d[:, 2]
    ox, oz = -cx, -cz  # the camera relative to the centre, then in the primitive's frame
    olx, olz = ox * cs - oz * sn, ox * sn + oz * cs
    dlx, dlz = dx * cs - dz * sn, dx * sn + dz * cs
    ilx, ilz = _safe_inv(dlx), _safe_inv(dlz)
    tx = jnp.minimum((-hx - olx) * ilx, (hx - olx) * ilx)
    tz = jnp.minimum((-hz - olz) * ilz, (hz - olz) * ilz)
    a = jnp.maximum(dlx * dlx + dlz * dlz, 1e-12)
    b = olx * dlx + olz * dlz
    disc = b * b - a * (olx * olx + olz * olz - hx * hx)
    cyl_near = jnp.where(disc >= 0, (-b - jnp.sqrt(jnp.maximum(disc, 0.0))) * (1.0 / a), jnp.inf)
    xz_near = jnp.where(is_cyl, cyl_near, jnp.maximum(tx, tz))
    ty = jnp.minimum((cy - hy) * inv[:, 1], (cy + hy) * inv[:, 1])
    t_near = jnp.maximum(xz_near, ty)
    t_prim = jnp.where(hit, t_near, jnp.inf)
    # Normal: a cap (top / bottom) when the y slab decides t_near; else the side the slab test
    # entered (a box face, against the ray) or the cylinder's radius through the hit point.
    cap = ty > xz_near
    on_x = tx >= tz
    inv_r = 1.0 / jnp.maximum(hx, 1e-6)
    lnx = jnp.where(is_cyl, (olx + t_near * dlx) * inv_r, jnp.where(on_x, -jnp.sign(dlx), 0.0))
    lnz = jnp.where(is_cyl, (olz + t_near * dlz) * inv_r, jnp.where(on_x, 0.0, -jnp.sign(dlz)))
    wnx, wnz = shapes.local_to_world_xz(lnx, lnz, cs, sn)
    nrm = (jnp.where(cap, 0.0, wnx), jnp.where(cap, -jnp.sign(dy), 0.0), jnp.where(cap, 0.0, wnz))
    face = jnp.where(cap, 1, jnp.where(jnp.abs(wnx) >= jnp.abs(wnz), 0, 2))
    color, inst_f = col[9:12], col[12]
    t_floor = jnp.where(dy < 0, -origin[1] * inv[:, 1], jnp.inf)
    t_ceil = jnp.where(dy > 0, (ceiling_m - origin[1]) * inv[:, 1], jnp.inf)
    t_plane = jnp.minimum(t_floor, t_ceil)
    use_box = t_prim <= t_plane
    t = jnp.minimum(t_prim, t_plane)
    valid = jnp.isfinite(t) & (t <= far_m)
    depth = jnp.where(valid, t, 0.0)
    shade = jnp.where(
        face == 0,
        _SHADE_X,
        jnp.where(face == 2, _SHADE_Z, jnp.where(dy < 0, _SHADE_TOP, _SHADE_BOTTOM)),
    )
    px = origin[0] + t_plane * dx
    pz = origin[2] + t_plane * dz
    checker = (jnp.floor(px / FLOOR_TILE_M) + jnp.floor(pz / FLOOR_TILE_M)) % 2
    floor_gain = 0.88 + 0.12 * checker
    is_floor = t_floor <= t_ceil
    # The lit look (light[0] = 1): Lambert shading under the scene's sun and ambient light,
    # procedural textures on boxes, shapes and the floor (one texture lookup per ray: the
    # primitive's, or the floor's where the ray ends on a plane).
    lit = light[0] > 0.5
    sun = light[3:6]
    lambert = jnp.maximum(nrm[0] * sun[0] + nrm[1] * sun[1] + nrm[2] * sun[2], 0.0)
    lit_shade = light[1] + light[2] * lambert
    hit_t = jnp.where(use_box, t_prim, t_plane)
    hx_w, hy_w, hz_w = (origin[k] + hit_t * d[:, k] for k in range(3))
    gain = _texture_gain(
        jnp.where(use_box, col[14], light[9]),
        hx_w,
        hy_w,
        hz_w,
        jnp.where(use_box, nrm[0], 0.0),
        jnp.where(use_box, nrm[1], 1.0),
        jnp.where(use_box, nrm[2], 0.0),
        jnp.where(use_box, 0.173 * inst_f, 0.0),
    )
    floor_shade = light[1] + light[2] * jnp.maximum(sun[1], 0.0)
    # Planar channels ([R] each): interleaving to [..., 3] once at the end is much cheaper on
    # XLA:CPU than carrying a minor dimension of 3 through the shading and the untiling.
    rgb = []
    for k, (c, floor_c, ceil_c) in enumerate(
        zip(color, category_color("Floor"), category_color("Ceiling"), strict=True)
    ):
        plane_c = jnp.where(is_floor, jnp.float32(floor_c) * floor_gain, jnp.float32(ceil_c))
        v = jnp.where(use_box, c * shade, plane_c)
        lit_plane = jnp.where(is_floor, light[6 + k] * gain * floor_shade, light[10 + k] * light[1])
        v = jnp.where(lit, jnp.where(use_box, c * gain * lit_shade, lit_plane), v)
        v = jnp.where(valid, v, 0.0)
        rgb.append(jnp.clip(jnp.round(v * 255.0), 0, 255).astype(jnp.uint8))
    instance = jnp.where(valid & use_box & hit, inst_f.astype(jnp.int32), 0)
    return tuple(rgb), depth, instance


def _render(
    arrays: SceneArrays,
    pose: Pose2D,
    camera: Camera,
    ceiling_m: float,
    chunk: int,
    far_m: float,
    tile: int,
    colour: bool = True,
) -> Observation:
    h, w = camera.height, camera.width
    origin = _origin(pose, camera)
    lo, hi, active, idx = _relative_boxes(arrays, origin, chunk)
    n_box = lo.shape[0]
    m = arrays.shape_center.shape[0]
    if m:
        s_centre, s_half, s_rot, s_kind, s_lo, s_hi, s_active = _relative_shapes(
            arrays, origin, chunk
        )
        s_idx = n_box + jnp.arange(s_centre.shape[0], dtype=jnp.int32)
        total = n_box + s_centre.shape[0]
    else:
        total = n_box
    idx_mask = (1 << max(1, math.ceil(math.log2(total)))) - 1
    if m:
        table = _prim_table(arrays, n_box)
    else:  # box houses: the box-only shading (no oriented boxes or cylinders to intersect)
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
            if m:
                best = jnp.minimum(
                    best,
                    _nearest_shape_all(
                        s_centre, s_half, s_rot, s_kind, s_idx, d, inv, chunk, idx_mask
                    ),
                )
        else:
            corners = d[corner_ids]
            best = _nearest_box_culled(lo, hi, active, idx, inv, corners, chunk, idx_mask)
            if m:
                vis = _frustum_visible(s_lo, s_hi, s_active, corners)
                best = _nearest_shape_culled(
                    (s_centre, s_half, s_rot), s_kind, vis, s_idx, d, inv, best, chunk, idx_mask
                )
        shade = _shade if m else _shade_boxes
        rgb, depth, instance = shade(
            table, origin, d, inv, best, idx_mask, arrays.light, ceiling_m, far_m
        )
        if not colour:  # XLA drops the colour arithmetic that nothing reads any more
            rgb = tuple(jnp.zeros_like(c) for c in rgb)
        return rgb, depth, instance

    rgb, depth, instance = jax.lax.map(one_tile, rays)

    def untile(x):
        x = x.reshape((ty, tx, th, tw) + x.shape[2:])
        x = jnp.swapaxes(x, 1, 2).reshape((ty * th, tx * tw) + x.shape[4:])
        return x[:h, :w]

    rgb = jnp.stack([untile(c) for c in rgb], axis=-1)
    return Observation(rgb, untile(depth), untile(instance))


def _stable_partition(groups: tuple[jax.Array, ...]) -> jax.Array:
    """``[N]`` int32 order that lists the indices of ``groups[0]`` first, then ``groups[1]``'s,
    ..., then the rest, each in increasing index order (disjoint ``[N]`` bool masks).

    The same permutation as a stable argsort of the group number, from running counts and one
    scatter: a sort on XLA:CPU calls a comparator per comparison, ~N log N calls per tile.
    """
    n = groups[0].shape[0]
    rest = ~functools.reduce(jnp.logical_or, groups)
    pos = jnp.zeros(n, jnp.int32)
    start = jnp.int32(0)
    for g in (*groups, rest):
        pos = jnp.where(g, start + jnp.cumsum(g, dtype=jnp.int32) - 1, pos)
        start = start + jnp.sum(g, dtype=jnp.int32)
    return jnp.zeros(n, jnp.int32).at[pos].set(jnp.arange(n, dtype=jnp.int32), unique_indices=True)


def _nearest_box_culled(lo, hi, active, idx, inv, corners, chunk: int, idx_mask: int):
    """``[Rt]`` packed keys of one tile, visiting only the chunks of boxes in its frustum."""
    vis = _frustum_visible(lo, hi, active, corners)
    order = _stable_partition((vis,))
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


def _nearest_shape_culled(leaves, kind, vis, idx, d, inv, best, chunk: int, idx_mask: int):
    """``[Rt]`` packed keys of one tile after its visible shapes (``best``: the boxes' keys).

    One sort puts the visible oriented boxes first and the visible cylinders after them; each
    kind is visited ``chunk`` at a time with its own intersection (slabs in the box's frame, or
    the circle's quadratic), so no shape is tested as both.
    """
    is_obb = vis & (kind == shapes.OBB)
    is_cyl = vis & (kind == shapes.CYLINDER)
    order = _stable_partition((is_obb, is_cyl))
    sorted_leaves = tuple(x[order] for x in leaves)
    idx_s = idx[order]
    n = idx.shape[0]
    n_obb = jnp.sum(is_obb, dtype=jnp.int32)
    n_cyl = jnp.sum(is_cyl, dtype=jnp.int32)
    cyl_terms = _cylinder_ray_terms(d)

    def visit(first, count, chunk_fn, ray_args, best):
        def body(k, best):
            # dynamic_slice would clamp a window past the end: clamp it here and mask the
            # slots outside [first, first + count) (the other kind or culled shapes)
            start = jnp.minimum(first + k * chunk, n - chunk)
            pos = start + jnp.arange(chunk, dtype=jnp.int32)
            ok = (pos >= first) & (pos < first + count)

            def sl(x):
                return jax.lax.dynamic_slice_in_dim(x, start, chunk)

            part = chunk_fn(tuple(sl(x) for x in sorted_leaves), ok, sl(idx_s), ray_args, idx_mask)
            return jnp.minimum(best, part)

        return jax.lax.fori_loop(0, (count + chunk - 1) // chunk, body, best)

    best = visit(0, n_obb, _obb_chunk, (d, inv), best)
    return visit(n_obb, n_cyl, _cylinder_chunk, (d, inv, *cyl_terms), best)


def _obb_chunk(leaves, ok, bi, ray_args, idx_mask: int) -> jax.Array:
    """``[R]`` packed keys of a chunk of oriented boxes (slots with ``ok`` False are ignored)."""
    (c, h, rot), (d, inv) = leaves, ray_args
    cs, sn = rot[:, 0:1], rot[:, 1:2]
    ox, oz = -c[:, 0:1], -c[:, 2:3]  # the camera relative to each centre
    olx, olz = ox * cs - oz * sn, ox * sn + oz * cs  # world -> local (the inverse yaw)
    dx, dz = d[None, :, 0], d[None, :, 2]
    ilx = _safe_inv(dx * cs - dz * sn)
    ilz = _safe_inv(dx * sn + dz * cs)
    hx, hz = h[:, 0:1], h[:, 2:3]
    tx1, tx2 = (-hx - olx) * ilx, (hx - olx) * ilx
    tz1, tz2 = (-hz - olz) * ilz, (hz - olz) * ilz
    iy = inv[None, :, 1]
    ty1, ty2 = (c[:, 1:2] - h[:, 1:2]) * iy, (c[:, 1:2] + h[:, 1:2]) * iy
    t_near = jnp.maximum(
        jnp.maximum(jnp.minimum(tx1, tx2), jnp.minimum(tz1, tz2)), jnp.minimum(ty1, ty2)
    )
    t_far = jnp.minimum(
        jnp.minimum(jnp.maximum(tx1, tx2), jnp.maximum(tz1, tz2)), jnp.maximum(ty1, ty2)
    )
    return _masked_key(t_near, t_far, ok, bi, idx_mask)


def _cylinder_ray_terms(d) -> tuple[jax.Array, jax.Array]:
    """``[R]`` squared length of each ray in the floor plane (the quadratic's ``a``) and 1 / a."""
    a = jnp.maximum(d[:, 0] * d[:, 0] + d[:, 2] * d[:, 2], 1e-12)
    return a, 1.0 / a


def _cylinder_chunk(leaves, ok, bi, ray_args, idx_mask: int) -> jax.Array:
    """``[R]`` packed keys of a chunk of vertical cylinders (radius ``half[:, 0]``)."""
    (c, h, _), (d, inv, a, ia) = leaves, ray_args
    ox, oz = -c[:, 0:1], -c[:, 2:3]  # the camera relative to each axis
    dx, dz, a, ia = d[None, :, 0], d[None, :, 2], a[None], ia[None]
    b = ox * dx + oz * dz
    disc = b * b - a * (ox * ox + oz * oz - h[:, 0:1] * h[:, 0:1])
    root = jnp.sqrt(jnp.maximum(disc, 0.0))
    xz_near = jnp.where(disc >= 0, (-b - root) * ia, jnp.inf)
    xz_far = jnp.where(disc >= 0, (-b + root) * ia, -jnp.inf)
    iy = inv[None, :, 1]
    ty1, ty2 = (c[:, 1:2] - h[:, 1:2]) * iy, (c[:, 1:2] + h[:, 1:2]) * iy
    t_near = jnp.maximum(xz_near, jnp.minimum(ty1, ty2))
    t_far = jnp.minimum(xz_far, jnp.maximum(ty1, ty2))
    return _masked_key(t_near, t_far, ok, bi, idx_mask)


def _masked_key(t_near, t_far, ok, bi, idx_mask: int) -> jax.Array:
    hit = (t_near <= t_far) & (t_near > 0) & ok[:, None]
    key = (jax.lax.bitcast_convert_type(t_near, jnp.int32) & ~idx_mask) | bi[:, None]
    return jnp.min(jnp.where(hit, key, _INT_MAX), axis=0)


def _nearest_shape_all(centre, half, rot, kind, idx, d, inv, chunk: int, idx_mask: int):
    """``[R]`` packed keys of rays against every shape (no culling: the ``tile=0`` baseline)."""
    best = jnp.full(d.shape[:1], _INT_MAX, jnp.int32)
    for k in range(centre.shape[0] // chunk):
        sl = slice(k * chunk, (k + 1) * chunk)
        key = _shape_chunk_key(
            centre[sl], half[sl], rot[sl], kind[sl], idx[sl], d, inv[:, 1], idx_mask
        )
        best = jnp.minimum(best, key)
    return best


@functools.partial(jax.jit, static_argnames=("ceiling_m", "chunk", "far_m", "tile", "colour"))
def render(
    arrays: SceneArrays,
    pose: Pose2D,
    camera: Camera,
    ceiling_m: float = CEILING_M,
    chunk: int = DEFAULT_CHUNK,
    far_m: float = FAR_M,
    tile: int | None = None,
    colour: bool = True,
) -> Observation:
    """Render one frame (jit-compiled; vmap over ``arrays``/``pose`` for a batch).

    Args:
      arrays: the scene, ``N`` boxes (unbatched leaves).
      pose: agent pose with scalar leaves.
      camera: the camera (its width/height are static).
      ceiling_m: height of the ceiling plane (static).
      chunk: boxes per ray-casting chunk (static; a speed knob only).
      far_m: far clipping distance (static): hits beyond it are "no return" (depth 0).
      tile: image tile side in pixels for per-tile frustum culling (static; 0: no culling;
        None: 64 for box-only scenes, 96 with shapes).
      colour: False renders depth and instance only (static): the same values, a black RGB,
        and none of the shading's texture and lighting work (~1.5x faster on the ProcTHOR-style
        houses).
    """
    tile, _ = _defaults(arrays, tile, 1)
    return _render(arrays, pose, camera, ceiling_m, chunk, far_m, tile, colour)


@functools.partial(
    jax.jit, static_argnames=("ceiling_m", "chunk", "group", "far_m", "tile", "colour")
)
def render_batch(
    arrays: SceneArrays,
    poses: Pose2D,
    camera: Camera,
    ceiling_m: float = CEILING_M,
    chunk: int = DEFAULT_CHUNK,
    group: int | None = None,
    far_m: float = FAR_M,
    tile: int | None = None,
    colour: bool = True,
) -> Observation:
    """Render ``B`` frames: ``[B]`` poses; arrays shared ``[N, ...]`` or per frame ``[B, N, ...]``.

    Cameras are rendered ``group`` at a time (vmap inside ``lax.map``); B need not be a multiple
    of ``group`` (the batch is padded and the padding dropped). ``tile`` / ``group`` None: the
    measured defaults of the scene's kind (:data:`BOX_DEFAULTS`, :data:`SHAPE_DEFAULTS`).
    ``colour`` False: depth and instance only, as in :func:`render`.
    Returns ``[B, ...]`` leaves.
    """
    tile, group = _defaults(arrays, tile, group)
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
        _render,
        camera=camera,
        ceiling_m=ceiling_m,
        chunk=chunk,
        far_m=far_m,
        tile=tile,
        colour=colour,
    )
    if shared:
        out = jax.lax.map(lambda p: jax.vmap(lambda q: one(arrays, q))(p), poses_g)
    else:
        arrays_g = jax.tree_util.tree_map(grouped, arrays)
        out = jax.lax.map(lambda ap: jax.vmap(one)(*ap), (arrays_g, poses_g))
    return jax.tree_util.tree_map(lambda x: x.reshape((n_groups * g,) + x.shape[2:])[:b], out)


def render_batch_threaded(
    arrays: SceneArrays,
    poses: Pose2D,
    camera: Camera,
    executor: HostExecutor | None,
    **kwargs: Any,
) -> Observation:
    """:func:`render_batch` split over ``executor``'s threads: one call per contiguous part.

    One XLA call keeps about one core busy; the parts run at once, one per thread, so a batch
    uses every core the executor has. The parts are equal whole groups of cameras (the last
    padded with its last pose, the padding dropped), so one part size compiles and every camera
    is rendered in the same vmap as in one call: the images are :func:`render_batch`'s (the
    same pixels and instances; XLA may fuse a part of a single camera group differently, which
    can move a depth by its last bit). Host-level (not jittable). ``executor`` None or of one
    thread, or a batch of one group: one call.

    Args:
      arrays: the scene, shared ``[N, ...]`` or per frame ``[B, N, ...]`` leaves.
      poses: ``[B]`` poses.
      camera: the camera.
      executor: the threads to use.
      **kwargs: :func:`render_batch`'s keyword arguments (``ceiling_m``, ``tile``, ...).
    Returns:
      ``[B, ...]`` leaves.
    """
    b = int(poses.x.shape[0])
    threads = 1 if executor is None else executor.num_threads
    # Parts hold whole camera groups, so every part vmaps exactly the groups one call would.
    _, group = _defaults(arrays, kwargs.get("tile"), kwargs.get("group"))
    g = max(1, min(group, b))
    size = math.ceil(math.ceil(b / threads) / g) * g
    k = math.ceil(b / size)
    if k <= 1:
        return render_batch(arrays, poses, camera, **kwargs)
    pad = size * k - b
    shared = arrays.box_min.ndim == 2

    def padded(x):
        return jnp.concatenate([x, jnp.repeat(x[-1:], pad, axis=0)], axis=0) if pad else x

    poses_p = jax.tree_util.tree_map(padded, poses)
    arrays_p = arrays if shared else jax.tree_util.tree_map(padded, arrays)

    def part(i: int) -> Observation:
        sl = slice(i * size, (i + 1) * size)
        a = arrays_p if shared else jax.tree_util.tree_map(lambda x: x[sl], arrays_p)
        p = jax.tree_util.tree_map(lambda x: x[sl], poses_p)
        return jax.block_until_ready(render_batch(a, p, camera, **kwargs))

    outs = executor.map(part, range(k))
    return jax.tree_util.tree_map(lambda *xs: jnp.concatenate(xs, axis=0)[:b], *outs)
