"""Where one evaluation step spends its time: planning, simulation + rendering and map fusion,
on box houses against ProcTHOR-style houses.

    python bench/bench_step_split.py [--episodes 64] [--batch 32] [--warm-steps 12] [--reps 15]
        [--styles boxes,procthor] [--out [DIR]]

For each house style, in a fresh process (``spnav_jax.sim.houses.DEFAULT_STYLE`` set there, as
``bench_houses_eval.py`` does, so the generator and the scenes agree), a test split of
``--episodes`` episodes in 8 scenes is generated and ``--batch`` lanes of SpNav (Map-to-Action,
the OraclePointer, the ground-truth goal description) are started with the runner's own
``_fill`` and advanced ``--warm-steps`` steps with the runner's own ``_step`` (finished lanes
take the next episode, as in continuous batching), so maps and navigator state are mid-episode.
On those same lane states four jitted functions are then timed, interleaved
(a, b, c, d, a, b, c, d, ...; each compiled and run once first; every donated input is a fresh
copy made outside the timed region; ``jax.block_until_ready`` on every output):

(a) the runner's full ``_step`` (colourless frames, as the runner renders them unless
    ``step_rgb``), (b) the navigator's ``step_batch`` only (planning: the eikonal distance
    field and the action), (c) ``spnav_jax.sim.env.step_batch`` only (dynamics + colourless
    rendering, on the actions (a) takes), (d) ``spnav_jax.mapping.fuse_batch`` only (the frames
    (c) renders). "other" is (a) - (b) - (c) - (d): the glue in ``_step`` and fusion overlap.

The table gives median ms per batch step, each stage's share of (a) and the ProcTHOR-style /
box-house ratio per stage. The planner's ``PlanInfo`` does not expose the eikonal sweep count
(``DistanceInfo.iterations``), so the navigator stage's main solve is redone on the same lane
states (``planner._prepare`` + ``eikonal.distance_sweep``, grouped as ``plan_batch`` groups it)
to report it, with the number of lanes that reuse last step's field and of those whose goal is
unreachable on the main field (they run the fallback solves). The runner itself splits the
lanes over ``RunConfig.lane_groups()`` threads; here all ``--batch`` lanes are one call.

JSON goes to ``DIR/bench_step_split.json`` (``--out`` alone: ``bench/figures``) only with
``--out``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("JAX_PLATFORMS", "cpu")

STYLES = ("boxes", "procthor")
STAGES = ("step", "navigator", "env", "fuse")
LABELS = {
    "step": "(a) full `_step`",
    "navigator": "(b) navigator step_batch",
    "env": "(c) env.step_batch (colourless)",
    "fuse": "(d) mapping.fuse_batch",
    "other": "(a) - (b) - (c) - (d)",
}


# -- one style, in its own process -----------------------------------------------------------------
def _episodes(style: str, episodes: int):
    """A test split of ``episodes`` episodes in 8 scenes of ``style`` (this process only)."""
    from spnav_jax.sim import houses

    houses.DEFAULT_STYLE = style
    from spnav_jax.data import generate as G
    from spnav_jax.data.io import load_episodes

    tmp = Path(tempfile.mkdtemp(prefix=f"bench-step-split-{style}-"))
    G.generate(
        G.GenerationConfig(split="test", scenes=8, episodes=episodes, qa=0, seed=11),
        tmp,
        workers=1,  # in this process: a spawned worker would build the default style
    )
    return load_episodes(tmp)


def _setup(style: str, eps: list, batch: int):
    """The runner's static configuration and shared host state for SpNav on ``eps``."""
    import collections
    import dataclasses
    import functools
    import threading

    from spnav_jax.eval import agents, pointers
    from spnav_jax.eval import runner as R
    from spnav_jax.eval.navigators import bind_map
    from spnav_jax.sim.houses import generate_scene

    sys.path.insert(0, str(Path(__file__).parent))
    from bench_eval import _gt_reasoner

    config = R.RunConfig(batch_size=batch)
    mcfg = R.map_config(config)
    spec = agents.agent_spec("spnav")
    spec = dataclasses.replace(spec, navigator=bind_map(spec.navigator, mcfg, config.camera))
    static = R._Static(spec, mcfg, config.env_config(), R._repoint_every(spec) > 0)
    lock = threading.Lock()
    loader = functools.partial(generate_scene, style=style)
    shared = R._Shared(
        list(eps),
        list(range(len(eps))),
        collections.deque(range(len(eps))),
        lock,
        R._scene_cache(loader, lock),
        {},
        {},
        _gt_reasoner(eps),
        pointers.OraclePointer(),
        None,
        None,
        None,
    )
    return config, static, shared


def _refill(lanes, shared, static, seed: int):
    """Finished lanes take the next episode (the runner's continuous batching)."""
    import jax.numpy as jnp
    import numpy as np

    from spnav_jax.eval import runner as R

    for lane in np.flatnonzero(np.asarray(lanes.env.done)):
        pos = shared.next_episode()
        if pos is None:
            break
        one, _ = R._start_episode(pos, shared, static, seed)
        lanes = R._put_lane(lanes, one, jnp.int32(lane))
    return lanes


def _warm_lanes(batch: int, warm_steps: int, shared, static, seed: int):
    """``batch`` lanes started with the runner's ``_fill`` and advanced with its ``_step``."""
    from spnav_jax.eval import runner as R

    first = [p for p in (shared.next_episode() for _ in range(batch)) if p is not None]
    lanes, _ = R._fill(first, batch, shared, static, seed)
    for _ in range(warm_steps):
        lanes = _refill(lanes, shared, static, seed)
        lanes = R._step(lanes, static)[0]
    return _refill(lanes, shared, static, seed)


def _stage_fns(static):
    """The jitted stages (b), (c), (d); each takes what ``_step`` hands that stage."""
    import dataclasses
    import functools

    import jax

    from spnav_jax import mapping
    from spnav_jax.core.protocols import NavObs
    from spnav_jax.eval import runner as R
    from spnav_jax.sim import env as env_lib

    nav = static.spec.navigator
    step_batch = getattr(nav, "step_batch", None) or jax.vmap(nav.step)
    ecfg = dataclasses.replace(static.ecfg, render_rgb=static.step_rgb)

    @functools.partial(jax.jit, donate_argnums=(0,))
    def navigator(nav_state, lanes):
        obs = NavObs(
            pose=R._map_pose(R._agent_pose(lanes.env), lanes.offset),
            depth=lanes.depth,
            blocked=~lanes.env.last_action_success,
            maps=lanes.maps,
        )
        return step_batch(nav_state, obs)

    @jax.jit
    def env(arrays, env_state, action):
        return env_lib.step_batch(arrays, env_state, action, ecfg)

    @functools.partial(jax.jit, donate_argnums=(0,))
    def fuse(maps, depth, pose):
        return mapping.fuse_batch(maps, depth, pose, ecfg.camera, static.mcfg)

    return navigator, env, fuse


def _sweeps(lanes, static) -> dict:
    """The navigator's main eikonal solve redone on ``lanes``: sweeps, reuse, fallbacks."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from spnav_jax import eikonal
    from spnav_jax import planner as P
    from spnav_jax.eval import runner as R

    cfg = static.spec.navigator.planner

    @jax.jit
    def solve(lanes):
        pose = R._map_pose(R._agent_pose(lanes.env), lanes.offset)
        goal = P.GoalPoint(*lanes.nav.goal)
        pre = jax.vmap(lambda *a: P._prepare(*a, cfg))(lanes.nav.plan, lanes.maps, pose, goal)
        # As plan_batch: reusing lanes have no sources and go last (their groups are empty).
        order = jnp.argsort(pre.reuse, stable=True)
        back = jnp.argsort(order)
        src = (pre.sources & ~pre.reuse[:, None, None])[order]
        field, info = jax.vmap(
            lambda t, s, o: eikonal.distance_sweep(
                t, s, cfg.plan_resolution, cfg.max_iters, True, source_values=o
            )
        )(pre.trav[order], src, pre.offsets[order])
        field = jnp.where(pre.reuse[:, None, None], lanes.nav.plan.field, field[back])
        r, c = cfg.plan_grid.cell(pre.pose.x, pre.pose.z, clip=True)
        here = field[jnp.arange(field.shape[0]), r, c]
        return info.iterations[back], pre.reuse, ~jnp.isfinite(here) & pre.finite

    sweeps, reuse, fallback = (np.asarray(a) for a in solve(lanes))
    done = np.asarray(lanes.env.done)
    solving = ~reuse & ~done
    return dict(
        lanes_running=int((~done).sum()),
        lanes_reusing=int((reuse & ~done).sum()),
        lanes_fallback=int((fallback & ~done).sum()),
        sweeps_mean=float(sweeps[solving].mean()) if solving.any() else 0.0,
        sweeps_max=int(sweeps[solving].max()) if solving.any() else 0,
        planner_steps_mean=float(np.asarray(lanes.nav.plan.steps)[~done].mean()),
        sweeps=sweeps.tolist(),  # per lane (a group's count for each of its lanes)
        reused=reuse.tolist(),
        done=done.tolist(),
    )


def _copy(tree):
    import jax
    import jax.numpy as jnp

    return jax.block_until_ready(jax.tree_util.tree_map(jnp.copy, tree))


def _timed(fn, *args) -> float:
    import jax

    t = time.perf_counter()
    jax.block_until_ready(fn(*args))
    return 1e3 * (time.perf_counter() - t)


def _time_stages(lanes, static, reps: int) -> dict[str, list[float]]:
    """ms per call of each stage on the same ``lanes``, interleaved, after one warm-up each."""
    from spnav_jax.eval import runner as R

    navigator, env, fuse = _stage_fns(static)
    action = R._step(_copy(lanes), static)[1]
    env_state, obs = env(lanes.arrays, lanes.env, action)
    pose = R._map_pose(R._agent_pose(env_state), lanes.offset)
    calls = {
        "step": lambda: (R._step, _copy(lanes), static),
        "navigator": lambda: (navigator, _copy(lanes.nav), lanes._replace(nav=None)),
        "env": lambda: (env, lanes.arrays, lanes.env, action),
        "fuse": lambda: (fuse, _copy(lanes.maps), obs.depth, pose),
    }
    for make in calls.values():  # compile and warm up
        _timed(*make())
    times: dict[str, list[float]] = {s: [] for s in STAGES}
    for _ in range(reps):
        for stage, make in calls.items():
            times[stage].append(_timed(*make()))
    return times


def one_style(style: str, episodes: int, batch: int, warm_steps: int, reps: int) -> dict:
    """Build, warm and time one style in this process (called in a child process)."""
    import jax

    load_before = os.getloadavg()
    t0 = time.perf_counter()
    eps = _episodes(style, episodes)
    config, static, shared = _setup(style, eps, batch)
    lanes = _warm_lanes(batch, warm_steps, shared, static, config.seed)
    setup_s = time.perf_counter() - t0
    sweep = _sweeps(lanes, static)
    times = _time_stages(lanes, static, reps)
    med = {s: statistics.median(v) for s, v in times.items()}
    med["other"] = med["step"] - med["navigator"] - med["env"] - med["fuse"]
    arrays = lanes.arrays
    scene = dict(
        boxes=int(arrays.box_min.shape[-2]),  # padded (static) counts, what the caster loops over
        shapes=int(arrays.shape_center.shape[-2]),
        active_boxes=float(arrays.active.sum(-1).mean()),
        active_shapes=float(arrays.shape_active.sum(-1).mean()),
    )
    return dict(
        style=style,
        episodes=len(eps),
        batch=batch,
        warm_steps=warm_steps,
        reps=reps,
        scene=scene,
        median_ms=med,
        times_ms=times,
        navigator=sweep,
        setup_s=setup_s,
        total_s=time.perf_counter() - t0,
        load_average_before=load_before,
        load_average_after=os.getloadavg(),
        jax=jax.__version__,
    )


# -- the parent ------------------------------------------------------------------------------------
def run_child(style: str, args) -> dict:
    cmd = [sys.executable, str(Path(__file__).resolve()), "--one", style]
    for flag in ("episodes", "batch", "warm_steps", "reps"):
        cmd += [f"--{flag.replace('_', '-')}", str(getattr(args, flag))]
    # The child's stderr (warnings, errors) passes through; its stdout ends with the JSON row.
    out = subprocess.run(cmd, check=True, stdout=subprocess.PIPE, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def print_tables(rows: dict[str, dict]) -> None:
    styles = list(rows)
    ratio = "boxes" in rows and "procthor" in rows
    head = "| stage | " + " | ".join(f"{s} ms | {s} share" for s in styles)
    print(head + (" | ProcTHOR / box |" if ratio else " |"))
    print("|---|" + "---:|---:|" * len(styles) + ("---:|" if ratio else ""))
    for stage in (*STAGES, "other"):
        cells = []
        for s in styles:
            m = rows[s]["median_ms"]
            cells += [f"{m[stage]:.1f}", f"{100 * m[stage] / m['step']:.0f}%"]
        if ratio:
            b, p = rows["boxes"]["median_ms"][stage], rows["procthor"]["median_ms"][stage]
            cells.append(f"{p / b:.2f}x" if stage != "other" and b > 0 else "")
        print(f"| {LABELS[stage]} | " + " | ".join(cells) + " |")
    print()
    print(
        "| style | boxes / shapes (active) | lanes running | reuse field | fallback | "
        "sweeps mean | max |"
    )
    print("|---|---|---:|---:|---:|---:|---:|")
    for s in styles:
        n, sc = rows[s]["navigator"], rows[s]["scene"]
        print(
            f"| {s} | {sc['boxes']} ({sc['active_boxes']:.0f}) / {sc['shapes']} "
            f"({sc['active_shapes']:.0f}) | {n['lanes_running']} | {n['lanes_reusing']} | "
            f"{n['lanes_fallback']} | {n['sweeps_mean']:.1f} | {n['sweeps_max']} |"
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=64)
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--warm-steps", type=int, default=12)
    ap.add_argument("--reps", type=int, default=15)
    ap.add_argument("--styles", default=",".join(STYLES), help="comma-separated house styles")
    ap.add_argument("--out", nargs="?", const="bench/figures", default=None, metavar="DIR")
    ap.add_argument("--one", choices=STYLES, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one:
        row = one_style(args.one, args.episodes, args.batch, args.warm_steps, args.reps)
        print(json.dumps(row))
        return
    rows = {}
    for style in args.styles.split(","):
        if style not in STYLES:
            raise SystemExit(f"unknown style {style!r}; known: {', '.join(STYLES)}")
        rows[style] = run_child(style, args)
        r = rows[style]
        print(
            f"{style}: {r['median_ms']['step']:.1f} ms per step (setup {r['setup_s']:.0f} s, "
            f"total {r['total_s']:.0f} s, load {r['load_average_after'][0]:.2f})",
            flush=True,
        )
    print_tables(rows)
    if args.out is not None:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        doc = {"date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "rows": rows}
        (out / "bench_step_split.json").write_text(json.dumps(doc, indent=2))
        print(f"wrote {out / 'bench_step_split.json'}")


if __name__ == "__main__":
    main()
