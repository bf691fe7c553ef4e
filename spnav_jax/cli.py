"""The ``spnav`` command: the composition root (only here may spnav_vlm be imported, lazily).

Every subcommand checks all of its arguments and the writability of its outputs before any
work; a user error is one line ``spnav <command>: error: <message>`` with exit status 2
(argparse's own errors too), an unexpected failure one line with exit status 1, and a
traceback only with ``-v``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from spnav_jax.core.errors import CLIError
from spnav_jax.data.cli import (
    HelpFormatter,
    check_input_dir,
    check_output_dir,
    check_output_file,
    non_negative_int,
    positive_int,
)

log = logging.getLogger("spnav")

LOCAL_POINTERS = ("oracle", "parsed-oracle", "centre", "random-floor")
SUCCESS_CHOICES = ("euclidean", "geodesic")

DESCRIPTION = """\
spnav: JAX mapping and planning for spatial navigation. An agent hears an instruction, finds the
goal object (SpON, spatial object navigation) or goal area (SpAN, spatial area navigation) in its
camera image and drives there with MoveAhead / RotateLeft / RotateRight / Done (success: Done
within 1.0 m of the goal).

commands:
  demo      fresh SpON / SpAN test episodes on the embedded simulator, SpNav and the baselines,
            the paper's tables printed, a rerun recording written
  eval      evaluate one agent on a generated dataset (batched; --ray-address to scale out)
  view      open a recording in the rerun viewer (--web: the bundled web viewer, localhost)
  dataset   generate, inspect or export the dataset (see `spnav dataset -h`)
  tune      choose planner, map or pointer constants on val episodes (`spnav tune -h`)

`spnav <command> -h` lists a command's options with their defaults.
"""


class _UsageError(Exception):
    def __init__(self, prog: str, message: str) -> None:
        super().__init__(message)
        self.prog = prog


class _Parser(argparse.ArgumentParser):
    """argparse that reports a bad argument as one line (``<prog>: error: ...``), not a usage
    block, so every user error of the command looks the same."""

    def error(self, message: str):  # noqa: D401 - argparse's hook
        raise _UsageError(self.prog, message)


# -- composition --------------------------------------------------------------------------------
def _vlm_names(kind: str) -> tuple[str, ...]:
    try:
        from spnav_vlm import registry
    except ImportError:
        return ("rule",) if kind == "reasoner" else ()
    names = getattr(registry, "REASONERS" if kind == "reasoner" else "POINTERS", ())
    return tuple(names)


def reasoner_names() -> tuple[str, ...]:
    return _vlm_names("reasoner")


def make_reasoner(name: str):
    """A reasoner by name (all reasoners live in spnav_vlm, imported here only)."""
    choices = reasoner_names()
    if name not in choices:
        raise CLIError(f"unknown reasoner {name!r}; choose from: {', '.join(choices)}")
    from spnav_vlm import registry

    try:
        return registry.make_reasoner(name)
    except (ValueError, OSError) as e:
        raise CLIError(f"reasoner {name!r}: {e}") from None


def pointer_names() -> tuple[str, ...]:
    return LOCAL_POINTERS + tuple(n for n in _vlm_names("pointer") if n not in LOCAL_POINTERS)


def make_pointer(name: str):
    """A pointer by name: the ground-truth oracles here, model pointers from spnav_vlm."""
    from spnav_jax.eval import pointers

    if name == "oracle":
        return pointers.OraclePointer()
    if name == "parsed-oracle":
        return pointers.ParsedOraclePointer()
    if name == "centre":
        return pointers.CentrePointer()
    if name == "random-floor":
        return pointers.RandomFloorPointer()
    if name not in pointer_names():
        raise CLIError(f"unknown pointer {name!r}; choose from: {', '.join(pointer_names())}")
    from spnav_vlm import registry

    try:
        return registry.make_pointer(name)
    except (ValueError, OSError) as e:
        raise CLIError(f"pointer {name!r}: {e}") from None


def _agent(name: str):
    from spnav_jax.eval import agents

    try:
        return agents.agent_spec(name)
    except ValueError as e:
        raise CLIError(str(e)) from None


def _check_names(args: argparse.Namespace) -> None:
    """Agent, pointer and reasoner names, before anything is loaded."""
    if getattr(args, "agent", None) is not None:
        _agent(args.agent)
    if getattr(args, "pointer", None) is not None and args.pointer not in pointer_names():
        raise CLIError(
            f"unknown pointer {args.pointer!r}; choose from: {', '.join(pointer_names())}"
        )
    if getattr(args, "reasoner", None) is not None and args.reasoner not in reasoner_names():
        raise CLIError(
            f"unknown reasoner {args.reasoner!r}; choose from: {', '.join(reasoner_names())}"
        )


def _check_recording(args: argparse.Namespace) -> None:
    if args.rerun:
        check_output_file(args.rerun, "--rerun")


def _load(data: str):
    from spnav_jax.data.io import load_episodes

    p = check_input_dir(data, "--data", "generate one with `spnav dataset generate`")
    try:
        return load_episodes(p)
    except Exception as e:  # the loader's own errors name the bad shard
        raise CLIError(f"--data {data}: {e}") from None


def _run(
    episodes,
    spec,
    reasoner,
    pointer,
    config,
    *,
    ray_address=None,
    logger=None,
    log_episode=None,
    desc="episodes",
):
    from tqdm import tqdm

    from spnav_jax.eval.runner import run_episodes

    with tqdm(total=len(episodes), desc=desc, unit="ep", dynamic_ncols=True) as bar:
        if ray_address:
            from spnav_jax.eval.ray_exec import run_on_ray

            return run_on_ray(
                episodes, spec, reasoner, pointer, config, ray_address, on_shard=bar.update
            )
        return run_episodes(
            episodes,
            spec,
            reasoner,
            pointer,
            config,
            logger=logger,
            log_episode=log_episode,
            on_episode=bar.update,
        )


def _run_meta(args: argparse.Namespace, **configs) -> dict:
    from spnav_jax.eval.provenance import provenance

    argv = {k: v for k, v in vars(args).items() if k not in ("func", "cmd")}
    return provenance(argv, **configs)


def _write_outputs(out: Path, results: dict, meta: dict, success: str) -> dict:
    """results: row name -> list[EpisodeResult]. Writes JSON, Markdown, PNG, JSONL."""
    from spnav_jax.eval import metrics, reports

    out.mkdir(parents=True, exist_ok=True)
    agg = {k: metrics.aggregate_by_task([r.metrics for r in v]) for k, v in results.items()}
    eps = {k: [r.metrics for r in v] for k, v in results.items()}
    defs = metrics.definitions(success)
    reports.write_json(out / "results.json", reports.results_json(agg, eps, meta, defs))
    with open(out / "episodes.jsonl", "w") as f:
        for name, rs in results.items():
            for r in rs:
                f.write(json.dumps({"agent": name, **r.to_dict()}) + "\n")
    reports.bar_plot(agg, out / "sr_spl.png")
    return agg


def _mean_iou(results: list) -> float | None:
    """The mean obstacle-map IoU of a run (None when it was not scored: ``--map-iou``)."""
    ious = [r.map_iou for r in results if r.map_iou is not None]
    return round(sum(ious) / len(ious), 4) if ious else None


def _probe_writable(out: Path) -> None:
    """Create the output directory now and prove a file can be written there."""
    try:
        out.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=out, prefix=".spnav-probe-"):
            pass
    except OSError as e:
        raise CLIError(f"--out {out}: cannot write there ({e.strerror or e})") from None


# -- commands -----------------------------------------------------------------------------------
def cmd_eval(args: argparse.Namespace) -> int:
    # Everything the user gave is checked before any episode is loaded or run.
    out = check_output_dir(args.out, "--out")
    _check_recording(args)
    _check_names(args)
    if args.rerun and args.ray_address:
        raise CLIError("--rerun records local runs only; drop it or --ray-address")
    config = _run_config(args)
    spec = _agent(args.agent)
    episodes = _load(args.data)
    if not episodes:
        raise CLIError(f"--data {args.data}: holds no episodes")
    if args.episodes is not None:
        episodes = episodes[: args.episodes]
    _probe_writable(out)
    pointer = make_pointer(args.pointer)
    from spnav_jax.eval import agents, reports

    spec = agents.with_pointer_threshold(spec, pointer)  # the pointer's val-chosen hand-over
    reasoner = make_reasoner(args.reasoner) if spec.use_reasoner else None

    logger = _logger(args.rerun, config) if args.rerun else None
    prov = _run_meta(args, run=config)  # the code as the run starts, not as it ends
    t0 = time.perf_counter()
    res = _run(
        episodes,
        spec,
        reasoner,
        pointer,
        config,
        ray_address=args.ray_address,
        logger=logger,
        log_episode=lambda i: i < args.rerun_episodes,
        desc=spec.name,
    )
    wall = time.perf_counter() - t0
    if logger is not None:
        logger.close()
    name = f"{spec.name} ({args.reasoner} + {args.pointer})"
    n_on = sum(e.kind == "object" for e in episodes)
    meta = {
        "data": str(args.data),
        "agent": args.agent,
        "reasoner": args.reasoner,
        "pointer": args.pointer,
        "episodes": len(episodes),
        "episodes_per_task": {"SpON": n_on, "SpAN": len(episodes) - n_on},
        "batch": args.batch,
        "seed": args.seed,
        "track": config.track,
        "fusion": config.fusion,
        "confidence_threshold": getattr(spec.navigator, "confidence_threshold", None),
        "map_iou_mean": _mean_iou(res),
        "success": args.success,
        "wall_s": round(wall, 2),
        "rerun": str(args.rerun) if args.rerun else None,
        "provenance": prov,
    }
    agg = _write_outputs(out, {name: res}, meta, args.success)
    from spnav_jax.eval import metrics

    defs = metrics.definitions(args.success)
    md = "\n".join(
        [
            reports.table1_markdown(agg, defs=defs, track=config.track),
            reports.habitat_markdown(agg, defs=defs, track=config.track),
        ]
    )
    (out / "results.md").write_text(md)
    print(md)
    print(
        f"{len(episodes)} episodes ({n_on} SpON + {len(episodes) - n_on} SpAN) in {wall:.1f} s "
        f"({60 * len(episodes) / wall:.1f} episodes/min)"
    )
    print(f"wrote {out}/results.json, results.md, episodes.jsonl, sr_spl.png")
    if args.rerun:
        print(f"recording: {args.rerun}  (open it with `spnav view {args.rerun}`)")
    return 0


def _camera(size: int):
    from spnav_jax.camera import Camera

    if size < 16:
        raise CLIError(f"--image-size must be >= 16, got {size}")
    return Camera.default(size)


def _run_config(args: argparse.Namespace, batch: int | None = None):
    from spnav_jax.eval.runner import RunConfig

    try:
        return RunConfig(
            batch_size=args.batch if batch is None else batch,
            max_steps=args.max_steps,
            seed=args.seed,
            camera=_camera(args.image_size),
            track=getattr(args, "track", "clean"),
            fusion=getattr(args, "fusion", "log_odds"),
            occupied_threshold=getattr(args, "occupied_threshold", 0.9),
            map_quality=getattr(args, "map_iou", False),
            success=args.success,
        )
    except ValueError as e:
        raise CLIError(str(e)) from None


def _logger(path, config):
    from spnav_jax.core.vocab import CATEGORIES
    from spnav_jax.eval.runner import map_config
    from spnav_jax.viz import RerunLogger

    return RerunLogger(path, list(CATEGORIES), config.camera, map_config(config))


def _demo_episodes(args) -> tuple[list, Path]:
    from spnav_jax.data import generate
    from spnav_jax.data.io import DatasetError, load_episodes

    data = Path(args.data) if args.data else Path(tempfile.mkdtemp(prefix="spnav-demo-"))
    try:
        cfg = generate.GenerationConfig(
            split="test", scenes=args.scenes, episodes=args.episodes, qa=0, seed=args.seed
        )
    except ValueError as e:
        raise CLIError(str(e)) from None
    print(
        f"generating {args.episodes} test episodes (SpON + SpAN) in {args.scenes} fresh scenes "
        f"-> {data}"
    )
    try:
        generate.generate(cfg, data, workers=args.workers)
        return load_episodes(data), data
    except DatasetError as e:
        raise CLIError(f"--data {data}: {e}") from None


# The default agent sees for itself: RuleReasoner + this learned pointer + Map-to-Action.
DEFAULT_POINTER = "seg-pointer"
UPPER_BOUND = " (upper bound: ground-truth pointing)"
ORACLE_GOAL = " (ground-truth goal point)"


def _demo_runs(learned: str, agents) -> list[tuple[str, str, str, str, int]]:
    """The demo's runs: (row, agent, pointer, track, episodes logged to rerun).

    Table 4's Map-to-Action row is the oracle SpNav row (the same navigator on the same
    ground-truth goal points); the noisy track runs the default agent and Map-to-Action only,
    to keep the demo within minutes (docs/results.md has every row on both tracks)."""
    rows = [
        ("SpNav (rule + " + learned + ")", "spnav", learned, "clean", 3),
        ("SpNav (rule + parsed-oracle)" + UPPER_BOUND, "spnav", "parsed-oracle", "clean", 0),
        ("SpNav (rule + oracle)" + UPPER_BOUND, "spnav", "oracle", "clean", 0),
        (
            f"SpNav w/o reasoning (raw instruction to {learned})",
            "no-reasoning",
            learned,
            "clean",
            1,
        ),
    ]
    for name in ("random", "direct-and-avoid", "pointnav"):
        rows.append((agents.agent_spec(name).name + ORACLE_GOAL, name, "oracle", "clean", 1))
    rows += [
        ("SpNav (rule + " + learned + ") [noisy]", "spnav", learned, "noisy", 1),
        ("Map-to-Action" + ORACLE_GOAL + " [noisy]", "map-to-action", "oracle", "noisy", 0),
    ]
    return rows


def cmd_demo(args: argparse.Namespace) -> int:
    # Everything the user gave is checked before the episodes are generated.
    out = check_output_dir(args.out, "--out")
    if args.data:
        check_output_dir(args.data, "--data")
    _check_recording(args)
    _check_names(args)
    if args.pointer not in pointer_names():
        raise CLIError(
            f"unknown pointer {args.pointer!r}; choose from: {', '.join(pointer_names())}"
        )
    _run_config(args, batch=min(args.batch, args.episodes))
    _probe_writable(out)
    from spnav_jax.eval import agents, metrics, reports

    t0 = time.perf_counter()
    episodes, data = _demo_episodes(args)
    if not episodes:
        raise CLIError(f"the {args.scenes} scenes gave no valid episodes; raise --scenes")
    t_gen = time.perf_counter() - t0
    reasoner = make_reasoner(args.reasoner)
    pointers = {}
    # No compaction: at a demo's few episodes, compiling every smaller batch size for each of
    # the nine runs costs more than the idle lanes it saves (the same results either way;
    # 316 s -> 223 s for the default demo, bench/README "the main job").
    config = dataclasses.replace(
        _run_config(args, batch=min(args.batch, len(episodes))), compact=False
    )
    logger = _logger(args.rerun, config) if args.rerun else None
    prov = _run_meta(args, run=config)  # the code as the runs start, not as they end
    runs = _demo_runs(args.pointer, agents)
    results, timing = {}, {}
    for row, agent, pointer, track, n_log in runs:
        if pointer not in pointers:
            pointers[pointer] = make_pointer(pointer)
        t = time.perf_counter()
        results[row] = _run(
            episodes,
            _agent(agent),
            reasoner,
            pointers[pointer],
            dataclasses.replace(config, track=track),
            logger=logger,
            log_episode=lambda i, n=n_log: i < n,
            desc=row,
        )
        timing[row] = time.perf_counter() - t
    if logger is not None:
        logger.close()
    wall = time.perf_counter() - t0
    n_on = sum(e.kind == "object" for e in episodes)
    meta = {
        "episodes": len(episodes),
        "episodes_per_task": {"SpON": n_on, "SpAN": len(episodes) - n_on},
        "data": str(data),
        "seed": args.seed,
        "pointer": args.pointer,
        "tracks": {row: track for row, _, _, track, _ in runs},
        "success": args.success,
        "generation_s": round(t_gen, 1),
        "wall_s": round(wall, 1),
        "run_s": {k: round(v, 1) for k, v in timing.items()},
        "rerun": str(args.rerun) if args.rerun else None,
        "provenance": prov,
    }
    agg = _write_outputs(out, results, meta, args.success)
    defs = metrics.definitions(args.success)
    names = [row for row, *_ in runs]
    default, parsed, oracle, noreason = names[:4]
    t1 = {k: agg[k] for k in (default, parsed, oracle)}
    t2 = {noreason: agg[noreason], "SpNav (w/ RuleReasoner + " + args.pointer + ")": agg[default]}
    md = [
        reports.table1_markdown(t1, defs=defs, track="clean"),
        reports.table2_markdown(t2, defs, track="clean"),
    ]
    t4 = {row: agg[row] for row, agent, _, tr, _ in runs if tr == "clean" and agent != "spnav"}
    t4.pop(noreason)
    t4["Map-to-Action" + ORACLE_GOAL] = agg[oracle]
    md.append(reports.table4_markdown(t4, defs, track="clean"))
    noisy = {row: agg[row] for row, _, _, tr, _ in runs if tr == "noisy"}
    clean_twins = {default: agg[default], "Map-to-Action" + ORACLE_GOAL + " [clean]": agg[oracle]}
    md.append(
        reports.overall_markdown(
            clean_twins | noisy, "Method", "Clean and noisy tracks side by side", defs
        )
    )
    md.append(reports.habitat_markdown(agg, defs=defs))
    text = (
        f"Demo: {len(episodes)} fresh test episodes (N is small: a demo, not a result; "
        "docs/results.md has N >= 300). Rows marked upper bound read the simulator's ground "
        "truth.\n\n" + "\n".join(md)
    )
    (out / "results.md").write_text(text)
    print()
    print(text)
    print(
        f"{len(episodes)} episodes ({n_on} SpON + {len(episodes) - n_on} SpAN) x {len(runs)} "
        f"runs in {wall:.0f} s (generation {t_gen:.0f} s); results in {out}/"
    )
    if args.rerun:
        print(f"recording: {args.rerun}  (open it with `spnav view {args.rerun}`)")
    return 0


def cmd_view(args: argparse.Namespace) -> int:
    from spnav_jax.viz import viewer_command

    p = Path(args.file)
    if not p.is_file():
        raise CLIError(f"{args.file}: no such recording (write one with `spnav demo` or --rerun)")
    if not 1 <= args.port <= 65535:
        raise CLIError(f"--port must lie in [1, 65535], got {args.port}")
    cmd = viewer_command(p, web=args.web, port=args.port)
    if args.web:
        print(f"serving the rerun web viewer on http://127.0.0.1:{args.port} (Ctrl-C stops it)")
    log.debug("running %s", " ".join(cmd))
    return subprocess.call(cmd)


# -- parser -------------------------------------------------------------------------------------
def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "-v",
        "--verbose",
        action="store_true",
        default=argparse.SUPPRESS,
        help="debug logging and tracebacks",
    )


def _run_options(p: argparse.ArgumentParser, batch_help: str) -> None:
    p.add_argument("--batch", type=positive_int, default=32, help=batch_help)
    p.add_argument(
        "--max-steps", type=positive_int, default=150, help="step cap per episode (Done included)"
    )
    p.add_argument(
        "--image-size", type=positive_int, default=256, help="camera width = height (pixels)"
    )
    p.add_argument(
        "--seed", type=non_negative_int, default=0, help="seed (episodes, Random's actions)"
    )
    p.add_argument(
        "--success",
        choices=SUCCESS_CHOICES,
        default="euclidean",
        help="distance SR and OSR use: the paper's Euclidean one, or habitat-lab's geodesic "
        "(no success through a wall)",
    )


def _track_option(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--track",
        choices=("clean", "noisy"),
        default="clean",
        help="clean: exact depth, actuation and pose; noisy: seeded depth, actuation and "
        "odometry noise (the agent sees its odometry, metrics use the true pose)",
    )
    p.add_argument(
        "--fusion",
        choices=("log_odds", "max"),
        default="log_odds",
        help="map fusion: the paper's probabilistic log-odds, or SemExp-style max (any hit is an "
        "obstacle for good)",
    )
    p.add_argument(
        "--occupied-threshold",
        type=float,
        default=0.9,
        help="obstacle log-odds threshold of the map (0.9: two hits, chosen on val, "
        "docs/tuning.md; 0: one hit)",
    )
    p.add_argument(
        "--map-iou",
        action="store_true",
        help="score each episode's final obstacle map against the true occupancy (IoU)",
    )


def build_parser() -> argparse.ArgumentParser:
    fmt = HelpFormatter
    parser = _Parser(
        prog="spnav", description=DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging and tracebacks")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    demo = sub.add_parser(
        "demo",
        help="the main job: SpON / SpAN episodes on the embedded simulator, all agents",
        description="Generate fresh SpON / SpAN test episodes in unseen scenes, evaluate SpNav, "
        "its oracle upper bound, 'w/o reasoning', Direct-and-Avoid and Random, print the "
        "paper's Tables 1, 2 and 4 and habitat's metrics, and write a rerun recording.",
        formatter_class=fmt,
    )
    _common(demo)
    demo.add_argument("--episodes", type=positive_int, default=20, help="SpON + SpAN test episodes")
    demo.add_argument("--scenes", type=positive_int, default=5, help="unseen test scenes")
    _run_options(demo, "episodes stepped in lockstep (at most --episodes)")
    demo.add_argument("--reasoner", default="rule", help="the SpNav rows' reasoner")
    demo.add_argument(
        "--pointer",
        default=DEFAULT_POINTER,
        help="the default agent's learned pointer (the oracle rows are upper bounds beside it)",
    )
    demo.add_argument(
        "--workers",
        type=positive_int,
        default=min(2, os.cpu_count() or 1),
        help="generation processes",
    )
    demo.add_argument(
        "--data", default=None, help="where to write the fresh episodes (default: a temporary dir)"
    )
    demo.add_argument("--out", default="demo_out", help="results directory")
    demo.add_argument("--rerun", default="demo.rrd", help="recording to write ('' for none)")
    demo.set_defaults(func=cmd_demo, cmd="demo")

    ev = sub.add_parser(
        "eval",
        help="evaluate an agent on a generated SpON / SpAN dataset",
        description="Evaluate one agent on a generated dataset's SpON and SpAN episodes; write "
        "results.json (metrics, their definitions, the run's configuration, versions and git "
        "commit), results.md, episodes.jsonl and sr_spl.png to --out.",
        formatter_class=fmt,
    )
    _common(ev)
    ev.add_argument("--data", required=True, help="dataset directory (spnav dataset generate)")
    ev.add_argument(
        "--agent",
        default="spnav",
        help="spnav, map-to-action, direct-and-avoid, random, no-reasoning; for goals out of "
        "view: explore (frontiers + value map, then Map-to-Action), frontier (nearest frontier "
        "only), spnav-repoint (points again every 5 steps, the confidence-weighted mean of the "
        "estimates), spnav-repoint-max (the same, keeping the most confident estimate), "
        "spnav-arrival (points once more 1.5 m before the goal point, keeping an estimate "
        "within 0.75 m of it), pointnav",
    )
    ev.add_argument(
        "--pointer",
        default=DEFAULT_POINTER,
        help="oracle and parsed-oracle read ground truth (upper bounds); also centre, "
        "random-floor, navipoint, navipoint-lite, seg-pointer",
    )
    ev.add_argument(
        "--reasoner", default="rule", help="rule, rule-synonyms, transformers or openai"
    )
    _run_options(ev, "episodes stepped in lockstep")
    _track_option(ev)
    ev.add_argument(
        "--episodes", type=positive_int, default=None, help="the first N episodes (default: all)"
    )
    ev.add_argument("--out", required=True, help="results directory")
    ev.add_argument("--rerun", default=None, help="write a recording of the first episodes here")
    ev.add_argument("--rerun-episodes", type=non_negative_int, default=4, help="episodes to record")
    ev.add_argument("--ray-address", default=None, help="shard over Ray ('local' starts one)")
    ev.set_defaults(func=cmd_eval, cmd="eval")

    view = sub.add_parser(
        "view",
        help="open a recording in the rerun viewer",
        description="Open a .rrd recording in the native rerun viewer, or serve rerun's web "
        "viewer on 127.0.0.1 only.",
        formatter_class=fmt,
    )
    _common(view)
    view.add_argument("file", help="the .rrd recording")
    view.add_argument("--web", action="store_true", help="serve the web viewer on 127.0.0.1")
    view.add_argument("--port", type=positive_int, default=9090, help="web viewer port")
    view.set_defaults(func=cmd_view, cmd="view")

    tune = sub.add_parser(
        "tune",
        help="choose planner / map / pointer constants on val episodes (see spnav tune -h)",
        description="python -m spnav_jax.eval.tune with model pointers (--pointer seg-pointer)",
        formatter_class=fmt,
        add_help=False,
    )
    tune.set_defaults(func=lambda args: cmd_tune([]), cmd="tune")

    from spnav_jax.data import cli as data_cli

    data_cli.register(sub)
    from spnav_jax.robot import cli as robot_cli

    robot_cli.register(sub)
    return parser


def _tune_agent(pointer: str, reasoner: str):
    """``spnav tune``'s agent: a pointer and a reasoner by name (CLIError for a bad one)."""
    return make_pointer(pointer), make_reasoner(reasoner)


def cmd_tune(argv: list[str]) -> int:
    """``spnav tune ARGS``: ``python -m spnav_jax.eval.tune ARGS`` with model pointers."""
    from spnav_jax.eval import tune

    return tune.main(argv, make_agent=_tune_agent, prog="spnav tune")


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["tune"]:  # its own parser: every option goes to the tuning command line
        return cmd_tune(argv[1:])
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except _UsageError as e:
        print(f"{e.prog}: error: {e}", file=sys.stderr)
        return 2
    verbose = bool(getattr(args, "verbose", False))
    logging.basicConfig(
        level=logging.DEBUG if verbose else logging.WARNING,
        format="%(levelname)s %(name)s: %(message)s",
    )
    name = getattr(args, "cmd", None) or args.command
    try:
        return int(args.func(args) or 0)
    except CLIError as e:
        if verbose:
            log.debug("user error", exc_info=True)
        print(f"spnav {name}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"spnav {name}: interrupted", file=sys.stderr)
        return 130
    except Exception as e:
        if verbose:
            raise
        print(
            f"spnav {name}: error: {type(e).__name__}: {e} (run with -v for the traceback)",
            file=sys.stderr,
        )
        return 1


if __name__ == "__main__":
    sys.exit(main())
