"""The ``spnav`` command (the composition root: only here may spnav_vlm be imported, lazily)."""

from __future__ import annotations

import argparse
import logging
import sys

import numpy as np

log = logging.getLogger("spnav")


def _square_room_depth(rays: np.ndarray, pose_xz_theta, half_m: float, cam_h: float) -> np.ndarray:
    """Planar depth of a square room (walls at |x|, |z| = half_m, floor y=0) by ray casting."""
    x, z, th = pose_xz_theta
    c, s = np.cos(th), np.sin(th)
    fwd, left, up = rays[..., 0], rays[..., 1], rays[..., 2]
    dx, dz = c * fwd - s * left, s * fwd + c * left
    with np.errstate(divide="ignore", invalid="ignore"):
        ts = [
            np.where(dx > 0, (half_m - x) / dx, np.inf),
            np.where(dx < 0, (-half_m - x) / dx, np.inf),
        ]
        ts += [
            np.where(dz > 0, (half_m - z) / dz, np.inf),
            np.where(dz < 0, (-half_m - z) / dz, np.inf),
        ]
        ts.append(np.where(up < 0, -cam_h / up, np.inf))
    return np.min(np.stack(ts), axis=0).astype(np.float32)


def cmd_demo(args: argparse.Namespace) -> int:
    """A short end-to-end map-building run in an analytic square room."""
    import jax
    from tqdm import tqdm

    from spnav_jax import camera, geometry, mapping

    cam = camera.Camera.from_fov(128, 128, 90.0, 1.5, 30.0)
    cfg = mapping.MapConfig(size=160, resolution=0.05)
    rays = np.asarray(camera.pixel_rays(cam))
    state = mapping.init(cfg)
    steps = 12
    for i in tqdm(range(steps), desc="fusing frames"):
        pose = (0.5, -0.5, 2 * np.pi * i / steps)
        depth = _square_room_depth(rays, pose, 3.0, cam.height_m)
        state = mapping.fuse(state, depth, geometry.Pose2D.create(*pose), cam, cfg)
    jax.block_until_ready(state)
    trav = mapping.traversable(state, cfg, agent_radius_m=0.2)
    print(f"fused {steps} frames of a 6 m x 6 m room into a {cfg.size}x{cfg.size} map")
    print(f"explored cells:   {int(state.explored.sum())}")
    print(f"obstacle cells:   {int(mapping.obstacle(state, cfg).sum())}")
    print(f"traversable cells:{int(trav.sum())}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="spnav", description=__doc__)
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser("demo", help="the main job on the embedded simulator")
    demo.set_defaults(func=cmd_demo)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(levelname)s %(name)s: %(message)s",
    )
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
