"""Evaluation throughput: the batched runner at B = 1, 8, 32 against a sequential reference.

The reference pipeline runs one episode at a time, as ObjectNav codebases do: the same embedded
simulator (one jitted ``env.step`` per action), numpy map fusion (``np.maximum.at`` of the
per-pixel floor / obstacle codes, the same log-odds rule as ``spnav_jax.mapping``), and
scikit-fmm planning (``skfmm.distance(order=1)`` on the traversable mask from scipy's disk
dilation, the same waypoint ring, eq. 8 with hysteresis, collision patches and stop rules as
``spnav_jax.planner``, a goal in an obstacle snapped to the nearest free cell). Both use the
same episodes, the ground-truth goal description and the OraclePointer, so their success rates
should agree closely; the table reports them beside the throughput.

Run: ``python bench/bench_eval.py [--episodes 32] [--ref-episodes N] [--out bench/figures]``.
Writes ``bench_eval.json`` and ``bench_eval.png``. Compilation is excluded for ours (a warm-up
pass over the same episodes runs first, compiling every compaction bucket) and for the
reference (its env.step warm-up).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import skfmm  # noqa: E402
from scipy import ndimage  # noqa: E402

from spnav_jax import mapping  # noqa: E402
from spnav_jax.core import actions  # noqa: E402
from spnav_jax.data import generate as G  # noqa: E402
from spnav_jax.data.io import load_episodes  # noqa: E402
from spnav_jax.eval import agents, metrics, pointers  # noqa: E402
from spnav_jax.eval.pointers import PointerContext  # noqa: E402
from spnav_jax.eval.runner import RunConfig, map_config, run_episodes, task_of  # noqa: E402
from spnav_jax.geometry import Pose2D  # noqa: E402
from spnav_jax.planner import PlannerConfig  # noqa: E402
from spnav_jax.sim import env as env_lib  # noqa: E402
from spnav_jax.sim.scene import generate_scene  # noqa: E402


# -- the sequential reference ------------------------------------------------------------------
def _rays_np(cam) -> np.ndarray:
    """Agent-frame rays ``[H, W, 3]`` (forward, left, up) with optical component 1 (numpy)."""
    f = (cam.height / 2.0) / math.tan(math.radians(cam.vfov_deg) / 2.0)
    u = (np.arange(cam.width) + 0.5 - cam.width / 2.0) / f
    v = (np.arange(cam.height) + 0.5 - cam.height / 2.0) / f
    p = math.radians(cam.pitch_deg)
    right = np.array([0.0, -1.0, 0.0])
    down = np.array([-math.sin(p), 0.0, -math.cos(p)])
    optical = np.array([math.cos(p), 0.0, -math.sin(p)])
    return optical + u[None, :, None] * right + v[:, None, None] * down


class NumpyMap:
    """Log-odds obstacle map + explored mask, fused with numpy (mapping.fuse's rule)."""

    def __init__(self, cfg: mapping.MapConfig, cam):
        self.cfg, self.cam = cfg, cam
        self.rays = _rays_np(cam)
        self.log_odds = np.zeros((cfg.size, cfg.size), np.float32)
        self.explored = np.zeros((cfg.size, cfg.size), bool)

    def fuse(self, depth: np.ndarray, pose) -> None:
        c = self.cfg
        d = np.asarray(depth, np.float64)
        valid = np.isfinite(d) & (d > 0) & (d <= c.max_depth_m)
        pts = d[..., None] * self.rays
        fwd, left, up = pts[..., 0], pts[..., 1], pts[..., 2] + self.cam.height_m
        x, z, th = pose
        xw = math.cos(th) * fwd - math.sin(th) * left + x
        zw = math.sin(th) * fwd + math.cos(th) * left + z
        x0, z0 = c.origin_xz
        row = np.floor((zw - z0) / c.resolution).astype(np.int64)
        col = np.floor((xw - x0) / c.resolution).astype(np.int64)
        code = np.where((up >= c.obstacle_min_m) & (up <= c.obstacle_max_m), 2, 0)
        code = np.where(up < c.floor_max_m, 1, code)
        keep = valid & (code > 0) & (row >= 0) & (row < c.size) & (col >= 0) & (col < c.size)
        frame = np.zeros((c.size, c.size), np.uint8)
        np.maximum.at(frame, (row[keep], col[keep]), code[keep].astype(np.uint8))
        delta = np.where(frame == 2, c.log_odds_hit, np.where(frame == 1, c.log_odds_miss, 0.0))
        self.log_odds = np.clip(self.log_odds + delta, c.log_odds_min, c.log_odds_max)
        self.explored |= frame > 0


class SkfmmPlanner:
    """Map-to-Action with scikit-fmm (the planner's rules, one episode, numpy)."""

    def __init__(self, pc: PlannerConfig):
        self.pc = pc
        mc = pc.map
        r = math.ceil(pc.agent_radius_m / mc.resolution - 1e-9)
        d = np.arange(-r, r + 1)
        self.disk = (d[:, None] ** 2 + d[None, :] ** 2) <= r * r + 1e-6
        self.collision = np.zeros((mc.size, mc.size), bool)
        self.prev_pose, self.prev_action, self.steps = None, -1, 0
        cen = (np.arange(mc.size) + 0.5) * mc.resolution
        self.xc = mc.origin_xz[0] + cen
        self.zc = mc.origin_xz[1] + cen

    def _cell(self, x, z):
        mc = self.pc.map
        r = int(np.clip(math.floor((z - mc.origin_xz[1]) / mc.resolution), 0, mc.size - 1))
        c = int(np.clip(math.floor((x - mc.origin_xz[0]) / mc.resolution), 0, mc.size - 1))
        return r, c

    def _mark(self, pose):
        x, z, th = pose
        dx, dz = self.xc[None, :] - x, self.zc[:, None] - z
        fwd = math.cos(th) * dx + math.sin(th) * dz
        left = -math.sin(th) * dx + math.cos(th) * dz
        res = self.pc.map.resolution
        self.collision |= (
            (fwd > 0.5 * res)
            & (fwd <= self.pc.collision_length_m)
            & (np.abs(left) <= self.pc.collision_half_width_m)
        )

    def step(self, m: NumpyMap, pose, goal_xz) -> int:
        pc, mc = self.pc, self.pc.map
        x, z, th = pose
        if self.prev_pose is not None and self.prev_action == actions.MOVE_AHEAD:
            if math.hypot(x - self.prev_pose[0], z - self.prev_pose[1]) <= pc.moved_epsilon_m:
                self._mark(pose)
        blocked = ndimage.binary_dilation(m.log_odds > mc.occupied_threshold, self.disk)
        trav = ~blocked & ~self.collision
        ar, ac = self._cell(x, z)
        trav[ar, ac] = True
        gx, gz = goal_xz
        gr, gc = self._cell(gx, gz)
        sources = np.zeros_like(trav)
        snapped = not trav[gr, gc]
        if snapped:
            # SemExp-style: the free cells near the goal (within 0.1 m of the nearest one) are
            # all goal cells, so one unreachable pocket next to the goal cannot trap the plan.
            dist = np.hypot(self.zc[:, None] - gz, self.xc[None, :] - gx)
            cand = trav & (dist <= pc.snap_radius_m)
            if cand.any():
                sources = cand & (dist <= dist[cand].min() + 0.1)
        else:
            sources[gr, gc] = True
        if not sources.any():
            self.prev_pose, self.prev_action = pose, actions.DONE
            return actions.DONE
        phi = np.where(sources, 0.0, 1.0)
        field = skfmm.distance(np.ma.MaskedArray(phi, ~trav), dx=mc.resolution, order=1)
        field = np.ma.filled(field.astype(np.float64), np.inf)
        field[sources] = 0.0
        here = field[ar, ac]
        rw = max(1, math.ceil(pc.step_m / mc.resolution))
        r0, r1 = max(0, ar - rw), min(mc.size, ar + rw + 1)
        c0, c1 = max(0, ac - rw), min(mc.size, ac + rw + 1)
        win = field[r0:r1, c0:c1]
        ring = np.hypot(self.zc[r0:r1, None] - z, self.xc[None, c0:c1] - x) <= pc.step_m + 1e-6
        score = np.where(ring, win, np.inf)
        k = np.unravel_index(np.argmin(score), score.shape)
        descends = score[k] < here - 1e-4
        aim = (self.xc[c0 + k[1]], self.zc[r0 + k[0]]) if descends else (gx, gz)
        rel = (math.atan2(aim[1] - z, aim[0] - x) - th + math.pi) % (2 * math.pi) - math.pi
        tol, turn = math.radians(pc.forward_tolerance_deg), math.radians(pc.turn_deg)
        act = (
            actions.MOVE_AHEAD
            if abs(rel) < tol
            else (actions.ROTATE_LEFT if rel > 0 else actions.ROTATE_RIGHT)
        )
        reversal = {self.prev_action, act} == {actions.ROTATE_LEFT, actions.ROTATE_RIGHT}
        if reversal and abs(rel) < turn:
            act = actions.MOVE_AHEAD
        if math.hypot(gx - x, gz - z) <= pc.stop_radius_m or not math.isfinite(here):
            act = actions.DONE
        elif snapped and not descends:
            act = actions.DONE  # a snapped goal's nearest reachable cells are reached
        self.prev_pose, self.prev_action, self.steps = pose, act, self.steps + 1
        return act


def run_reference(
    episodes, config: RunConfig, replay=None, step_rgb: bool = True
) -> list[metrics.EpisodeMetrics]:
    """One episode at a time: env.step (jitted, B = 1), NumpyMap, SkfmmPlanner.

    ``replay``: per episode, actions to execute instead of the planner's own (it still maps
    and plans every step, so the work per step is the same): the reference then walks exactly
    the given trajectories, and its time compares with ours episode for episode.
    ``step_rgb`` False: the steps render depth only (``EnvConfig.render_rgb``), as ours do.
    """
    mcfg = map_config(config)
    ecfg = config.env_config()
    step_ecfg = dataclasses.replace(ecfg, render_rgb=step_rgb)
    pc = PlannerConfig(map=mcfg)
    pointer = pointers.OraclePointer()
    out = []
    for k, e in enumerate(episodes):
        scene = generate_scene(e.scene_seed)
        cx, cz = (scene.bounds[0] + scene.bounds[2]) / 2, (scene.bounds[1] + scene.bounds[3]) / 2
        state, obs = env_lib.reset(
            scene.arrays, Pose2D.create(e.start_x, e.start_z, e.start_theta), ecfg
        )
        depth, seg, rgb = np.asarray(obs.depth), np.asarray(obs.instance), np.asarray(obs.rgb)
        ctx = PointerContext(
            seg,
            depth,
            (e.start_x, e.start_z, e.start_theta),
            config.camera,
            scene.objects,
            (e.goal_x, e.goal_z),
            e.target_instance,
            e.kind,
        )
        pt = pointer(rgb, e.goal_description(), context=ctx)
        m, plan = NumpyMap(mcfg, config.camera), SkfmmPlanner(pc)
        pose = (e.start_x - cx, e.start_z - cz, e.start_theta)
        m.fuse(depth, pose)
        positions, called = [(e.start_x, e.start_z)], False
        if pt.ok:
            u, v = (int(c) for c in pt.points_uv[0])
            xyz, valid = pointers.lift_pixels(depth, config.camera, pose)
            goal = (xyz[v, u, 0], xyz[v, u, 2]) if valid[v, u] else None
        else:
            goal = None
        todo = None if replay is None else list(replay[k])
        for _ in range(config.max_steps):
            act = actions.DONE if goal is None else plan.step(m, pose, goal)
            if todo is not None:
                if not todo:
                    break
                act = plan.prev_action = todo.pop(0)
            state, obs = env_lib.step(scene.arrays, state, jnp.int32(act), step_ecfg)
            p = state.pose
            positions.append((float(p.x), float(p.z)))
            if act == actions.DONE:
                called = True
                break
            pose = (float(p.x) - cx, float(p.z) - cz, float(p.theta))
            m.fuse(np.asarray(obs.depth), pose)
        out.append(
            metrics.episode_metrics(
                np.array(positions),
                (e.goal_x, e.goal_z),
                called,
                e.geodesic_distance,
                task=task_of(e.kind),
                episode_id=e.episode_id,
            )
        )
    return out


# -- the benchmark -----------------------------------------------------------------------------
def bench_episodes(data: str | None, n: int) -> list:
    """The episodes of the dataset at ``data``, or ``n`` freshly generated test episodes in 8
    scenes (seed 11: the same in every bench that uses this)."""
    if data:
        return load_episodes(data)
    tmp = Path(tempfile.mkdtemp(prefix="bench-eval-"))
    G.generate(
        G.GenerationConfig(split="test", scenes=8, episodes=n, qa=0, seed=11), tmp, workers=2
    )
    return load_episodes(tmp)


def _gt_reasoner(episodes):
    table = {e.instruction: e.goal_description() for e in episodes}
    return lambda instruction, categories=None: table[instruction]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=32, help="episodes for ours at each B")
    ap.add_argument(
        "--ref-episodes",
        type=int,
        default=None,
        help="episodes for the reference (default: the same episodes as ours)",
    )
    ap.add_argument("--batches", default="1,8,32")
    ap.add_argument("--data", default=None, help="a generated dataset (default: generate one)")
    ap.add_argument("--out", default="bench/figures")
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    episodes = bench_episodes(args.data, max(args.episodes, args.ref_episodes or 0))
    eps = episodes[: args.episodes]
    ref_eps = episodes[: args.ref_episodes or args.episodes]
    spec = agents.agent_spec("spnav")
    gt = _gt_reasoner(episodes)
    rows = []

    t = time.perf_counter()
    ref = run_reference(ref_eps[:1], RunConfig())  # warm-up: env.step compilation
    t = time.perf_counter()
    ref = run_reference(ref_eps, RunConfig())
    ref_s = time.perf_counter() - t
    ref_epm = 60 * len(ref_eps) / ref_s
    ref_sr = float(np.mean([m.success for m in ref]))
    ref_steps = sum(m.steps for m in ref)
    rows.append(("reference (B=1, numpy + skfmm)", len(ref_eps), ref_s, ref_epm, ref_sr, ref_steps))
    print(f"reference: {len(ref_eps)} episodes in {ref_s:.1f} s, SR {ref_sr:.2f}", flush=True)

    for b in (int(x) for x in args.batches.split(",")):
        cfg = RunConfig(batch_size=b)
        # Warm-up on the same episodes: compiles every compaction bucket the timed run uses.
        run_episodes(eps, spec, gt, pointers.OraclePointer(), cfg)
        t = time.perf_counter()
        res = run_episodes(eps, spec, gt, pointers.OraclePointer(), cfg)
        s = time.perf_counter() - t
        sr = float(np.mean([r.metrics.success for r in res]))
        n_steps = sum(r.metrics.steps for r in res)
        rows.append((f"ours B={b}", len(eps), s, 60 * len(eps) / s, sr, n_steps))
        print(f"ours B={b}: {len(eps)} episodes in {s:.1f} s, SR {sr:.2f}", flush=True)

    # The independent reference fails more episodes, and its failures are often short (an
    # early Done), so it does less work per episode than ours. The same pipeline replaying our
    # trajectories (mapping and planning every step, executing our actions) does the same
    # work: episodes per minute compare like for like.
    t = time.perf_counter()
    rep = run_reference(eps, RunConfig(), replay=[r.actions for r in res])
    rep_s = time.perf_counter() - t
    rep_steps = sum(m.steps for m in rep)
    assert rep_steps == n_steps, (rep_steps, n_steps)
    rep_sr = float(np.mean([m.success for m in rep]))
    rows.insert(
        1,
        ("reference, our trajectories", len(eps), rep_s, 60 * len(eps) / rep_s, rep_sr, rep_steps),
    )
    print(f"reference replaying ours: {len(eps)} episodes in {rep_s:.1f} s", flush=True)
    # Ours renders no colour after the first frame (nothing reads it); the same for the
    # reference, so that the simulator's saving is not counted as the pipeline's.
    t = time.perf_counter()
    rep_d = run_reference(eps, RunConfig(), replay=[r.actions for r in res], step_rgb=False)
    rep_d_s = time.perf_counter() - t
    assert sum(m.steps for m in rep_d) == n_steps
    rows.insert(
        2,
        (
            "reference, our trajectories, depth-only steps",
            len(eps),
            rep_d_s,
            60 * len(eps) / rep_d_s,
            float(np.mean([m.success for m in rep_d])),
            n_steps,
        ),
    )
    print(f"reference replaying ours, depth-only steps: {rep_d_s:.1f} s", flush=True)

    print()
    # Episodes differ in length (and the reference fails more, often early), so the agent
    # steps per second are reported beside the episodes per minute.
    ref_sps = ref_steps / ref_s
    rep_epm = 60 * len(eps) / rep_s
    rep_d_epm = 60 * len(eps) / rep_d_s
    head = ["pipeline", "episodes", "seconds", "episodes/min", "x ref", "x ref (same traj.)"]
    head += ["x depth-only ref (same traj.)", "steps/s", "x ref", "SR"]
    print("| " + " | ".join(head) + " |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for name, n, s, epm, sr, st in rows:
        sps = st / s
        print(
            f"| {name} | {n} | {s:.1f} | {epm:.1f} | {epm / ref_epm:.2f} | {epm / rep_epm:.2f} | "
            f"{epm / rep_d_epm:.2f} | {sps:.1f} | {sps / ref_sps:.2f} | {sr:.2f} |"
        )
    doc = {
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "jax": jax.__version__,
        "rows": [
            dict(
                zip(
                    ("pipeline", "episodes", "seconds", "episodes_per_min", "sr", "steps"),
                    r,
                    strict=True,
                )
            )
            for r in rows
        ],
        "load_average": os.getloadavg(),
    }
    (out / "bench_eval.json").write_text(json.dumps(doc, indent=2))
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.2), dpi=120)
    ax.bar(
        [r[0] for r in rows], [r[3] for r in rows], color=["#999"] + ["#3b7dd8"] * (len(rows) - 1)
    )
    ax.set_ylabel("episodes / minute")
    ax.set_title("Evaluation throughput (SpNav, OraclePointer, 256x256, 256^2 map)")
    plt.setp(ax.get_xticklabels(), rotation=15, ha="right", fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "bench_eval.png")
    print(f"wrote {out}/bench_eval.json and bench_eval.png")


if __name__ == "__main__":
    main()
