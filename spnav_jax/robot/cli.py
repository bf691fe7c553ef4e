"""``spnav map`` and ``spnav plan``: a recorded ROS bag / MCAP file through mapping and planning.

    spnav map BAG --out map.rrd [--resolution 0.05] [--map-size N] [topic / frame flags]
    spnav plan BAG --frame N (--goal-pixel U,V | --instruction TEXT [--reasoner rule]
               [--pointer navipoint-lite]) [--steps 10] [--out plan.rrd]

BAG is a ROS 1 ``.bag`` file, a ROS 2 bag directory (sqlite3 or MCAP storage) or a ``.mcap`` /
``.db3`` file. Topics are detected by message type unless given (``--depth-topic``,
``--color-topic``, ``--info-topic``, ``--odom-topic``); poses come from /tf, /tf_static and
odometry (``--world-frame``, ``--base-frame``, ``--camera-frame``). ``register`` adds both
commands to a parser; errors are :class:`~spnav_jax.core.errors.CLIError` (one line).
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import math
import time

import numpy as np

from spnav_jax.core.errors import CLIError

__all__ = ["register", "cmd_map", "cmd_plan", "ROBOT_POINTERS"]

log = logging.getLogger(__name__)

# Pointers that read the simulator's ground truth cannot run on a recording.
_GROUND_TRUTH_POINTERS = ("oracle", "parsed-oracle", "random-floor")
ROBOT_POINTERS = ("centre",)  # local ones; model pointers come from spnav_vlm.registry


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {v}")
    return v


def _positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (v > 0 and math.isfinite(v)):
        raise argparse.ArgumentTypeError(f"expected a positive number, got {v}")
    return v


def _pixel(text: str) -> tuple[float, float]:
    parts = text.replace(" ", "").split(",")
    try:
        u, v = (float(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected U,V pixel coordinates, got {text!r}") from None
    if not (math.isfinite(u) and math.isfinite(v)):
        raise argparse.ArgumentTypeError(f"expected finite U,V, got {text!r}")
    return u, v


def _reading_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("bag", help="a .bag file, a ROS 2 bag directory, or a .mcap / .db3 file")
    g = p.add_argument_group("topics and frames (detected when not given)")
    g.add_argument("--depth-topic")
    g.add_argument("--color-topic", help="'' for none")
    g.add_argument("--info-topic", help="the depth camera's sensor_msgs/CameraInfo")
    g.add_argument("--odom-topic")
    g.add_argument("--world-frame", help="default: map, else odom, else the tf root")
    g.add_argument("--base-frame", help="default: base_link / base_footprint")
    g.add_argument("--camera-frame", help="default: the depth images' frame_id")
    g.add_argument(
        "--tolerance", type=float, default=0.05, help="seconds (colour matching, tf hold)"
    )
    g.add_argument("--floor-z", type=float, default=0.0, help="floor height in the world frame")
    g.add_argument(
        "--rectified",
        choices=("auto", "yes", "no"),
        default="auto",
        help="depth already rectified (use CameraInfo P); auto: 'rect' in the topic name",
    )
    m = p.add_argument_group("map")
    m.add_argument("--resolution", type=_positive_float, default=0.05, help="metres per cell")
    m.add_argument("--map-size", type=_positive_int, default=None, help="cells per side")
    m.add_argument("--max-depth", type=_positive_float, default=5.0, help="metres")
    m.add_argument("--batch", type=_positive_int, default=16, help="frames per fuse_batch")
    m.add_argument("--threads", type=_positive_int, default=None, help="default: all cores")


def _options(args):
    from spnav_jax.robot.bag import ReadOptions

    if not (args.tolerance >= 0 and math.isfinite(args.tolerance)):
        raise CLIError(f"--tolerance must be >= 0 seconds, got {args.tolerance}")
    rectified = {"auto": None, "yes": True, "no": False}[args.rectified]
    return ReadOptions(
        depth_topic=args.depth_topic,
        color_topic=args.color_topic,
        info_topic=args.info_topic,
        odom_topic=args.odom_topic,
        world_frame=args.world_frame,
        base_frame=args.base_frame,
        camera_frame=args.camera_frame,
        tolerance_s=args.tolerance,
        floor_z=args.floor_z,
        rectified=rectified,
    )


@contextlib.contextmanager
def _open(args):
    """The opened RobotBag; the reader's errors become one-line CLI errors."""
    try:
        from spnav_jax.robot.bag import BagError, RobotBag, TFError
    except ImportError as e:  # rosbags missing
        raise CLIError(
            f"reading bags needs the robot extra (pip install 'spnav[robot]'): {e}"
        ) from None
    try:
        bag = RobotBag(args.bag, _options(args)).open()
    except (BagError, TFError) as e:
        raise CLIError(f"{args.bag}: {e}") from None
    try:
        yield bag
    except (BagError, TFError) as e:
        raise CLIError(f"{args.bag}: {e}") from None
    finally:
        bag.close()


def _map_config(args, bag):
    from spnav_jax.robot.mapper import map_config_for

    try:
        return map_config_for(
            bag.poses()[:, :2],
            resolution=args.resolution,
            size=args.map_size,
            max_depth_m=args.max_depth,
        )
    except ValueError as e:
        raise CLIError(f"{e} (--resolution / --map-size)") from None


def _describe(bag) -> str:
    t = bag.topics
    color = t.color or "none"
    return (
        f"{bag.n_frames} frames ({bag.skipped} without a transform) | depth {t.depth} | colour "
        f"{color} | info {t.info} | poses {bag.world_frame} -> {bag.camera_frame}"
        + (f" (base {bag.base_frame})" if bag.base_frame else "")
    )


def _fuse(args, bag, cfg, stop, recorder=None, log_every=0, map_every=0, color=False):
    """Fuse frames ``0 .. stop - 1`` with a progress bar; returns (map, last frame, seconds)."""
    from tqdm import tqdm

    from spnav_jax.core.executor import HostExecutor
    from spnav_jax.robot.mapper import MapFuser

    cam0 = bag.camera(0)
    last = None
    t0 = time.perf_counter()
    with HostExecutor(args.threads) as ex:
        fuser = MapFuser(cfg, cam0.width, cam0.height, batch=args.batch, executor=ex)
        frames = bag.frames(0, stop, color=color or recorder is not None)
        for frame in tqdm(frames, total=stop, desc="fusing", unit="frame", dynamic_ncols=True):
            fuser.add(frame.depth, frame.pose, frame.camera)
            last = frame
            if recorder is not None:
                images = log_every > 0 and frame.index % log_every == 0
                recorder.log_frame(frame, bag.t_world_camera[frame.index], images=images)
                if map_every > 0 and (frame.index + 1) % map_every == 0:
                    recorder.log_map(fuser.state, frame.index, frame.stamp_ns)
        state = fuser.state
    return state, last, time.perf_counter() - t0


def _recorder(path, bag, cfg):
    from spnav_jax.robot.record import RobotRecorder

    tgt = bag.rectifier.target
    return RobotRecorder(path, cfg, tgt.k, (tgt.width, tgt.height), int(bag.stamps_ns[0]))


def cmd_map(args: argparse.Namespace) -> int:
    """Fuse every synchronised frame into one map and write a rerun recording."""
    from spnav_jax import mapping

    with _open(args) as bag:
        print(_describe(bag))
        cfg = _map_config(args, bag)
        n = bag.n_frames
        log_every = args.log_every if args.log_every is not None else max(1, n // 300)
        map_every = args.batch * max(1, math.ceil(n / 100 / args.batch))
        recorder = _recorder(args.out, bag, cfg) if args.out else None
        state, last, wall = _fuse(args, bag, cfg, n, recorder, log_every, map_every)
        if recorder is not None:
            recorder.log_map(state, last.index, last.stamp_ns)
            recorder.close()
    obstacle = np.asarray(mapping.obstacle(state, cfg))
    explored = np.asarray(state.explored)
    duration = (bag.stamps_ns[-1] - bag.stamps_ns[0]) / 1e9 if n > 1 else 0.0
    print(
        f"map {cfg.size} x {cfg.size} at {cfg.resolution} m (origin {cfg.origin_xz[0]:.2f}, "
        f"{cfg.origin_xz[1]:.2f}): {int(explored.sum())} cells explored, "
        f"{int((obstacle & explored).sum())} obstacle"
    )
    print(
        f"{n} frames in {wall:.1f} s ({n / wall:.1f} frames/s; the recording spans "
        f"{duration:.1f} s)"
    )
    if args.save_map:
        np.savez_compressed(
            args.save_map,
            log_odds=np.asarray(state.log_odds),
            explored=explored,
            origin=np.asarray(cfg.origin_xz),
            resolution=cfg.resolution,
        )
        print(f"wrote {args.save_map}")
    if args.out:
        print(f"wrote {args.out}  (open it with `spnav view {args.out}`)")
    return 0


def _resolve_pointer(name: str):
    """A pointer that needs no simulator ground truth, by name (model ones lazily)."""
    if name in _GROUND_TRUTH_POINTERS:
        raise CLIError(f"--pointer {name} reads the simulator's ground truth; not on a recording")
    if name == "centre":
        from spnav_jax.eval.pointers import CentrePointer

        return CentrePointer()
    try:
        from spnav_vlm import registry
    except ImportError:
        raise CLIError(f"--pointer {name} needs spnav_vlm (pip install 'spnav[vlm]')") from None
    choices = ROBOT_POINTERS + tuple(registry.POINTERS)
    if name not in choices:
        raise CLIError(f"unknown pointer {name!r}; choose from: {', '.join(choices)}")
    try:
        return registry.make_pointer(name)
    except (ValueError, OSError) as e:
        raise CLIError(f"pointer {name!r}: {e}") from None


def _resolve_reasoner(name: str):
    try:
        from spnav_vlm import registry
    except ImportError:
        raise CLIError("--instruction needs spnav_vlm (pip install 'spnav[vlm]')") from None
    if name not in registry.REASONERS:
        raise CLIError(f"unknown reasoner {name!r}; choose from: {', '.join(registry.REASONERS)}")
    try:
        return registry.make_reasoner(name)
    except (ValueError, OSError) as e:
        raise CLIError(f"reasoner {name!r}: {e}") from None


def _point(args, frame, models) -> tuple[tuple[float, float], str]:
    """The goal pixel: given, or the reasoner + pointer's answer on the frame's colour image."""
    if args.goal_pixel is not None:
        return args.goal_pixel, f"goal pixel {args.goal_pixel[0]:g}, {args.goal_pixel[1]:g}"
    from spnav_jax.core.vocab import CATEGORIES

    if frame.rgb is None:
        raise CLIError(f"--instruction: frame {frame.index} has no colour image to point in")
    reasoner, pointer = models
    goal = reasoner(args.instruction, list(CATEGORIES))
    if goal.status != "ok":
        raise CLIError(f"the reasoner found no goal in {args.instruction!r}")
    point = pointer(frame.rgb, goal)
    if not point.ok:
        raise CLIError(f"the pointer found no goal pixel for {goal.text!r} ({point.status})")
    u, v = (float(c) for c in point.goal_pixel)
    return (u, v), f"{args.instruction!r} -> {goal.text!r} -> pixel {u:.1f}, {v:.1f}"


def cmd_plan(args: argparse.Namespace) -> int:
    """Map-to-Action from one frame of a recording: goal, distance field, first actions."""
    from spnav_jax import planner
    from spnav_jax.robot.mapper import action_names, plan_from_frame

    if (args.goal_pixel is None) == (args.instruction is None):
        raise CLIError("give exactly one of --goal-pixel U,V and --instruction TEXT")
    with _open(args) as bag:
        print(_describe(bag))
        if not 0 <= args.frame < bag.n_frames:
            raise CLIError(f"--frame {args.frame}: the bag has frames 0..{bag.n_frames - 1}")
        cam = bag.camera(args.frame)
        if args.goal_pixel is not None:
            u, v = args.goal_pixel
            if not (0 <= u < cam.width and 0 <= v < cam.height):
                raise CLIError(
                    f"--goal-pixel {u:g},{v:g} is outside the {cam.width}x{cam.height} image"
                )
            models = None
        else:  # resolved before any work, so a bad name fails at once
            if bag.topics.color is None:
                raise CLIError("--instruction needs colour images; the bag has none")
            models = (_resolve_reasoner(args.reasoner), _resolve_pointer(args.pointer))
        cfg = _map_config(args, bag)
        recorder = _recorder(args.out, bag, cfg) if args.out else None
        state, frame, _ = _fuse(
            args, bag, cfg, args.frame + 1, recorder, color=args.instruction is not None
        )
        uv, how = _point(args, frame, models)
        cam = frame.camera
        pcfg = planner.PlannerConfig(map=cfg)
        result = plan_from_frame(
            state, pcfg, frame.depth, cam, frame.pose, frame.base_pose, uv, steps=args.steps
        )
        g = result.goal
        if not bool(g.valid):
            raise CLIError(f"frame {args.frame}: no valid depth near pixel {uv[0]:g},{uv[1]:g}")
        names = action_names(result.actions)
        start = result.poses[0]
        lines = [
            f"frame {frame.index} ({(frame.stamp_ns - bag.stamps_ns[0]) / 1e9:.2f} s): {how}",
            f"goal point x={float(g.x):.2f} z={float(g.z):.2f} (world {bag.world_frame}: "
            f"x={float(g.x):.2f} y={float(g.z):.2f}), status {int(g.status)}",
            f"robot at x={start[0]:.2f} z={start[1]:.2f} theta={math.degrees(start[2]):.0f} deg; "
            f"geodesic {result.geodesic_m:.2f} m, straight line "
            f"{math.hypot(float(g.x) - start[0], float(g.z) - start[1]):.2f} m",
            f"first actions: {' '.join(names)}",
        ]
        if recorder is not None:
            recorder.log_frame(frame, bag.t_world_camera[frame.index], images=True)
            recorder.log_map(state, frame.index, frame.stamp_ns)
            recorder.log_plan(result, frame.index, frame.stamp_ns, "\n\n".join(lines))
            recorder.close()
    print("\n".join(lines))
    if args.out:
        print(f"wrote {args.out}  (open it with `spnav view {args.out}`)")
    return 0


def register(subparsers) -> None:
    """Add ``map`` and ``plan`` to an ``argparse`` subparsers object."""
    m = subparsers.add_parser(
        "map",
        help="fuse a ROS bag / MCAP recording into a map (rerun recording)",
        description=cmd_map.__doc__,
    )
    _reading_args(m)
    m.add_argument("--out", default="map.rrd", help="rerun recording ('' for none)")
    m.add_argument(
        "--log-every", type=_positive_int, default=None, help="log every Nth frame's images"
    )
    m.add_argument("--save-map", default=None, help="also write the map as .npz")
    m.set_defaults(func=cmd_map, cmd="map")

    p = subparsers.add_parser(
        "plan",
        help="Map-to-Action from one frame of a recording",
        description=cmd_plan.__doc__,
    )
    _reading_args(p)
    p.add_argument("--frame", type=int, required=True, help="the frame index (0-based)")
    p.add_argument("--goal-pixel", type=_pixel, default=None, help="U,V in the depth image")
    p.add_argument("--instruction", default=None, help="reasoner + pointer on the frame's colour")
    p.add_argument("--reasoner", default="rule")
    p.add_argument("--pointer", default="navipoint-lite")
    p.add_argument("--steps", type=_positive_int, default=10, help="actions to roll out")
    p.add_argument("--out", default="plan.rrd", help="rerun recording ('' for none)")
    p.set_defaults(func=cmd_plan, cmd="plan")
