"""Analytic RGB-D scenes in float64 numpy, written without the code under test.

A pinhole camera at height ``h`` above an infinite floor, optionally facing a vertical wall that
is perpendicular to the agent's heading at forward distance ``wall_m``. Depth is the planar depth
(distance along the optical axis) of the first surface each pixel's ray hits; rays that hit
nothing get ``inf``. Also a per-cell reference of the map update (which cells receive obstacle
and floor points) straight from the analytic points.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage


def camera_basis(pitch_deg: float) -> np.ndarray:
    """``[3, 3]``: columns are the camera right, down, optical axes in the agent frame.

    Built as a level camera (right = -left, down = -up, optical = forward) rotated about the left
    axis so that a positive pitch tilts the optical axis towards the floor.
    """
    level = np.array(
        [[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]
    )  # cols: right, down, fwd
    p = np.deg2rad(pitch_deg)
    # Rotation about +left by -p maps forward (1, 0, 0) to (cos p, 0, -sin p): looking down.
    rot = np.array([[np.cos(p), 0.0, np.sin(p)], [0.0, 1.0, 0.0], [-np.sin(p), 0.0, np.cos(p)]])
    return rot @ level


def rays(width: int, height: int, vfov_deg: float, pitch_deg: float) -> np.ndarray:
    """``[H, W, 3]`` agent-frame rays whose optical-axis component is 1 (so t == planar depth)."""
    f = (height / 2.0) / np.tan(np.deg2rad(vfov_deg) / 2.0)
    xn = (np.arange(width) + 0.5 - width / 2.0) / f
    yn = (np.arange(height) + 0.5 - height / 2.0) / f
    cam = np.stack(np.broadcast_arrays(xn[None, :], yn[:, None], np.ones((1, 1))), axis=-1)
    return cam @ camera_basis(pitch_deg).T


def render(
    width: int,
    height: int,
    vfov_deg: float,
    cam_height_m: float,
    pitch_deg: float,
    wall_m: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Planar depth ``[H, W]`` (float64, inf where nothing is hit) and hit points ``[H, W, 3]``."""
    r = rays(width, height, vfov_deg, pitch_deg)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_floor = np.where(r[..., 2] < -1e-12, cam_height_m / -r[..., 2], np.inf)
        t = t_floor
        if wall_m is not None:
            t_wall = np.where(r[..., 0] > 1e-12, wall_m / r[..., 0], np.inf)
            t = np.minimum(t_floor, t_wall)
    origin = np.array([0.0, 0.0, cam_height_m])
    points = np.where(np.isfinite(t)[..., None], origin + t[..., None] * r, np.nan)
    return t, points


def ego_to_world(fwd, left, x, z, theta):
    c, s = np.cos(theta), np.sin(theta)
    return x + c * fwd - s * left, z + s * fwd + c * left


def reference_codes(points: np.ndarray, depth: np.ndarray, pose, config) -> np.ndarray:
    """``[S, S]`` int: per cell the max code (0 none, 1 floor, 2 obstacle) of this frame's points.

    ``points`` are agent-frame (fwd, left, up) points in float64, ``pose`` is (x, z, theta).
    """
    s = config.size
    x0, z0 = config.origin_xz
    ok = np.isfinite(depth) & (depth > 0) & (depth <= config.max_depth_m)
    p = points[ok]
    xw, zw = ego_to_world(p[:, 0], p[:, 1], *pose)
    row = np.floor((zw - z0) / config.resolution).astype(np.int64)
    col = np.floor((xw - x0) / config.resolution).astype(np.int64)
    up = p[:, 2]
    code = np.where(
        (up >= config.obstacle_min_m) & (up <= config.obstacle_max_m),
        2,
        np.where(up < config.floor_max_m, 1, 0),
    )
    keep = (row >= 0) & (row < s) & (col >= 0) & (col < s) & (code > 0)
    out = np.zeros((s, s), np.int64)
    np.maximum.at(out, (row[keep], col[keep]), code[keep])
    return out


def assert_masks_within_one_cell(actual: np.ndarray, expected: np.ndarray, what: str) -> None:
    """Every True cell of each mask lies within one cell (8-neighbourhood) of the other's."""
    actual, expected = np.asarray(actual, bool), np.asarray(expected, bool)
    k = np.ones((3, 3), bool)
    extra = actual & ~ndimage.binary_dilation(expected, k)
    missing = expected & ~ndimage.binary_dilation(actual, k)
    assert not extra.any(), f"{what}: {extra.sum()} cells set more than one cell from expected"
    assert not missing.any(), f"{what}: {missing.sum()} expected cells missing (beyond one cell)"
