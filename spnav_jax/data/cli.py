"""``spnav dataset generate`` and ``spnav dataset info`` (``register`` adds them to a CLI).

    spnav dataset generate --out DIR --split test|train|val --scenes N --episodes N --qa N
                           --seed S [--workers K]
    spnav dataset info DIR

Defaults per split (when a count is not given): test 20 scenes, 1,315 episodes (713 SpON + 602
SpAN), 0 QA; val 20 scenes, 500 episodes, 10,000 QA; train 200 scenes, 10,000 episodes,
200,000 QA (the paper's dataset).
"""

from __future__ import annotations

import argparse
import collections
import json
import sys
from pathlib import Path

__all__ = ["SPLIT_DEFAULTS", "register", "cmd_generate", "cmd_info"]

SPLIT_DEFAULTS: dict[str, dict[str, int]] = {
    "test": {"scenes": 20, "episodes": 1315, "qa": 0},
    "val": {"scenes": 20, "episodes": 500, "qa": 10_000},
    "train": {"scenes": 200, "episodes": 10_000, "qa": 200_000},
}


def _non_negative(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"expected a non-negative integer, got {v}")
    return v


def _positive(text: str) -> int:
    v = _non_negative(text)
    if v == 0:
        raise argparse.ArgumentTypeError("expected a positive integer, got 0")
    return v


def cmd_generate(args: argparse.Namespace) -> int:
    """Generate (or resume) a dataset with a progress bar."""
    from tqdm import tqdm

    from spnav_jax.data.generate import GenerationConfig, generate
    from spnav_jax.data.io import DatasetError

    defaults = SPLIT_DEFAULTS[args.split]
    cfg = GenerationConfig(
        split=args.split,
        scenes=args.scenes if args.scenes is not None else defaults["scenes"],
        episodes=args.episodes if args.episodes is not None else defaults["episodes"],
        qa=args.qa if args.qa is not None else defaults["qa"],
        seed=args.seed,
    )
    bar = tqdm(total=cfg.scenes, desc=f"{cfg.split} scenes", unit="scene", disable=args.quiet)

    def progress(summary: dict) -> None:
        bar.update(1)
        bar.set_postfix(episodes=summary["object"] + summary["area"], qa=summary["qa"])

    try:
        total = generate(cfg, args.out, workers=args.workers, progress=progress)
    except DatasetError as e:
        bar.close()
        print(f"error: {e}", file=sys.stderr)
        return 2
    bar.close()
    print(
        f"wrote {total['object']} SpON + {total['area']} SpAN episodes, {total['qa']} QA pairs, "
        f"{total['images']} images from {total['shards']} scenes to {args.out}"
    )
    short = {k: v for k, v in total["shortfall"].items() if v}
    if short:
        print(f"short of the request by {short} (scenes without enough valid views)")
    return 0


def _table(title: str, counts: collections.Counter, width: int = 28) -> list[str]:
    lines = [title]
    for key, n in sorted(counts.items(), key=lambda kv: (-kv[1], str(kv[0]))):
        lines.append(f"  {str(key):<{width}} {n:>8}")
    return lines


def cmd_info(args: argparse.Namespace) -> int:
    """Counts per task, relation and category, and a sample episode and QA pair."""
    from spnav_jax.data.io import DatasetError, load_episodes, load_qa, read_manifest

    try:
        manifest = read_manifest(args.dir)
        episodes = load_episodes(args.dir)
        qa = load_qa(args.dir)
    except DatasetError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    qa_rows = qa.to_pylist()
    out = [
        f"dataset {args.dir}: split {manifest['split']}, seed {manifest['seed']}, "
        f"{len(manifest['scene_seeds'])} scenes, schema v{manifest['schema_version']}",
        f"episodes: {len(episodes)}   QA pairs: {len(qa_rows)}",
    ]
    out += _table("episodes per task:", collections.Counter(e.kind for e in episodes))
    out += _table("episodes per relation:", collections.Counter(e.relation for e in episodes))
    out += _table(
        "episodes per target category (SpON):",
        collections.Counter(e.target_type for e in episodes if e.kind == "object"),
    )
    out += _table(
        "episodes per reference category:", collections.Counter(e.reference_type for e in episodes)
    )
    if episodes:
        n_d = sum(e.has_distractor for e in episodes)
        steps = [len(e.expert_actions) for e in episodes]
        out.append(f"with a distractor in view: {n_d} ({100.0 * n_d / len(episodes):.1f}%)")
        out.append(
            f"expert steps: min {min(steps)}, mean {sum(steps) / len(steps):.1f}, max {max(steps)}"
        )
    out += _table("QA per kind:", collections.Counter(r["kind"] for r in qa_rows))
    out += _table("QA per relation:", collections.Counter(r["relation"] for r in qa_rows))
    if episodes:
        e = episodes[0]
        out.append("sample episode:")
        out.append(
            json.dumps(
                {
                    "episode_id": e.episode_id,
                    "instruction": e.instruction,
                    "goal": [e.kind, e.target_type, e.relation, e.reference_type],
                    "goal_xz": [round(e.goal_x, 3), round(e.goal_z, 3)],
                    "geodesic_distance": round(e.geodesic_distance, 3),
                    "expert_actions": list(e.expert_actions),
                }
            )
        )
    qa_path = Path(args.dir) / "qa.jsonl"
    if qa_rows and qa_path.is_file():
        with open(qa_path) as f:
            out.append("sample QA line:")
            out.append(f.readline().rstrip("\n"))
    print("\n".join(out))
    return 0


def register(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add the ``dataset`` command (with ``generate`` and ``info``) to a CLI's subparsers."""
    dataset = subparsers.add_parser("dataset", help="generate or inspect the spatial-nav dataset")
    sub = dataset.add_subparsers(dest="dataset_command", required=True)
    gen = sub.add_parser("generate", help="generate (or resume) a dataset")
    gen.add_argument("--out", required=True, help="dataset directory")
    gen.add_argument("--split", choices=("test", "train", "val"), default="test")
    gen.add_argument("--scenes", type=_positive, default=None, help="number of scenes")
    gen.add_argument("--episodes", type=_non_negative, default=None, help="total episodes")
    gen.add_argument("--qa", type=_non_negative, default=None, help="total QA pairs")
    gen.add_argument("--seed", type=_non_negative, default=0, help="generation seed")
    gen.add_argument("--workers", type=_positive, default=1, help="worker processes")
    gen.add_argument("--quiet", action="store_true", help="no progress bar")
    gen.set_defaults(func=cmd_generate)
    info = sub.add_parser("info", help="counts per task, relation and category; a sample")
    info.add_argument("dir", help="dataset directory")
    info.set_defaults(func=cmd_info)
    return dataset
