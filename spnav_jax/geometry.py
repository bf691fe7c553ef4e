"""SE(2) poses, eq. 7 (egocentric -> world), and world <-> map-cell conversion.

World: metres, y up (AI2-THOR / Unity); the map plane holds world (x, z). Heading ``theta`` is in
radians, counter-clockwise from +x in the (x, z) plane: ``theta = radians(90 - yaw)`` with yaw
AI2-THOR's ``rotation.y`` in degrees, so RotateRight lowers theta. Every function broadcasts over
leading batch dimensions.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

__all__ = [
    "Pose2D",
    "ego_to_world",
    "world_to_ego",
    "world_to_cell",
    "cell_to_world",
    "pose_from_thor",
    "pose_to_thor",
    "wrap_angle",
]


class Pose2D(NamedTuple):
    """Agent pose on the map plane: world x, world z (metres) and heading theta (radians)."""

    x: jax.Array
    z: jax.Array
    theta: jax.Array

    @classmethod
    def create(cls, x, z, theta) -> Pose2D:
        """A pose with float32 leaves (scalars or broadcastable arrays)."""
        return cls(*(jnp.asarray(a, jnp.float32) for a in (x, z, theta)))

    def heading_vector(self) -> tuple[jax.Array, jax.Array]:
        """Unit forward direction in world (x, z)."""
        return jnp.cos(self.theta), jnp.sin(self.theta)


def wrap_angle(angle: jax.Array) -> jax.Array:
    """Wrap radians into [-pi, pi)."""
    return (jnp.asarray(angle) + jnp.pi) % (2 * jnp.pi) - jnp.pi


def ego_to_world(forward: jax.Array, left: jax.Array, pose: Pose2D) -> tuple[jax.Array, jax.Array]:
    """Eq. 7: ``[x_w, z_w] = R(theta) [forward, left] + [x, z]``.

    ``forward``/``left`` broadcast against the pose leaves (e.g. ``[H, W]`` points with a scalar
    pose, or ``[B, N]`` points with ``[B, 1]`` poses).
    """
    c, s = jnp.cos(pose.theta), jnp.sin(pose.theta)
    return c * forward - s * left + pose.x, s * forward + c * left + pose.z


def world_to_ego(x_w: jax.Array, z_w: jax.Array, pose: Pose2D) -> tuple[jax.Array, jax.Array]:
    """The inverse of :func:`ego_to_world`: world (x, z) to (forward, left)."""
    c, s = jnp.cos(pose.theta), jnp.sin(pose.theta)
    dx, dz = x_w - pose.x, z_w - pose.z
    return c * dx + s * dz, -s * dx + c * dz


def world_to_cell(
    x_w: jax.Array, z_w: jax.Array, origin: Sequence[float], resolution: float
) -> tuple[jax.Array, jax.Array]:
    """World (x, z) to integer map cell (row, col) = (floor((z - z0)/res), floor((x - x0)/res)).

    ``origin`` is the world (x0, z0) of the map's corner cell (0, 0). No bounds are applied: the
    caller decides what happens outside the map (mapping drops such points).
    """
    x0, z0 = origin
    row = jnp.floor((jnp.asarray(z_w) - z0) / resolution).astype(jnp.int32)
    col = jnp.floor((jnp.asarray(x_w) - x0) / resolution).astype(jnp.int32)
    return row, col


def cell_to_world(
    row: jax.Array, col: jax.Array, origin: Sequence[float], resolution: float
) -> tuple[jax.Array, jax.Array]:
    """Centre of map cell (row, col) in world (x, z)."""
    x0, z0 = origin
    x = x0 + (jnp.asarray(col, jnp.float32) + 0.5) * resolution
    z = z0 + (jnp.asarray(row, jnp.float32) + 0.5) * resolution
    return x, z


def pose_from_thor(position, rotation_y) -> Pose2D:
    """AI2-THOR agent metadata to a Pose2D.

    Args:
      position: a mapping with keys ``x`` and ``z`` (AI2-THOR's ``agent.position``) or an array
        ``[..., 3]`` of (x, y, z).
      rotation_y: yaw in degrees (``agent.rotation.y``); broadcasts with ``position``.
    """
    if isinstance(position, Mapping):
        x, z = position["x"], position["z"]
    else:
        p = np.asarray(position, dtype=np.float64)
        if p.shape[-1] != 3:
            raise ValueError(f"position must be (x, y, z) along the last axis, got {p.shape}")
        x, z = p[..., 0], p[..., 2]
    theta = np.deg2rad(90.0 - np.asarray(rotation_y, dtype=np.float64))
    theta = (theta + np.pi) % (2 * np.pi) - np.pi
    return Pose2D.create(x, z, theta)


def pose_to_thor(pose: Pose2D) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pose2D to AI2-THOR (x, z, yaw degrees in [0, 360))."""
    yaw = (90.0 - np.rad2deg(np.asarray(pose.theta, dtype=np.float64))) % 360.0
    return np.asarray(pose.x), np.asarray(pose.z), yaw
