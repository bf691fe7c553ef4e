"""What the houses cost an evaluation step: the same runner on box houses and ProcTHOR-style houses.

    python bench/bench_houses_eval.py [--episodes 128] [--scenes 8] [--batch 32] [--rounds 2]
        [--baseline REV]

For each house style (``spnav_jax.sim.houses.DEFAULT_STYLE`` set in a fresh process, so the
generator and the runner build the same kind of house from the same scene seeds), a test split
of ``--episodes`` episodes in ``--scenes`` scenes is generated and SpNav (Map-to-Action,
OraclePointer, the ground-truth goal description) runs it at ``--batch`` with continuous
batching, once to compile every bucket and once timed. Styles alternate for ``--rounds``
rounds (the machine's speed drifts), and the table reports agent steps per second and the
ProcTHOR-style / box-house cost per step (issue 13 item 6: at most 1.3x). Writes
``bench_houses_eval.json`` under ``--out``.

``--baseline REV`` adds a third run per round: box houses with the code of git revision REV
(checked out in a temporary worktree, run in its own process with that tree first on the path),
i.e. "today's" evaluation step as the issue meant it when it was filed (REV = a060aad, the
last commit before the round that filed it), timed in the same run as the ProcTHOR-style step.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("JAX_PLATFORMS", "cpu")

STYLES = ("boxes", "procthor")


def one_style(style: str, episodes: int, batch: int, scenes: int = 8) -> dict:
    """Generate and evaluate one style in this process (called in a child process)."""
    try:
        from spnav_jax.sim import houses
    except ImportError:  # a baseline revision from before the house styles: box houses only
        if style != "boxes":
            raise
    else:
        houses.DEFAULT_STYLE = style
    import numpy as np

    import spnav_jax
    from spnav_jax.data import generate as G
    from spnav_jax.data.io import load_episodes
    from spnav_jax.eval import agents, pointers
    from spnav_jax.eval.runner import RunConfig, run_episodes

    sys.path.insert(0, str(Path(__file__).parent))
    from bench_eval import _gt_reasoner

    tmp = Path(tempfile.mkdtemp(prefix=f"bench-houses-{style}-"))
    G.generate(
        G.GenerationConfig(split="test", scenes=scenes, episodes=episodes, qa=0, seed=11),
        tmp,
        workers=1,  # in this process: a spawned worker would build the default style
    )
    eps = load_episodes(tmp)
    spec = agents.agent_spec("spnav")
    gt = _gt_reasoner(eps)
    cfg = RunConfig(batch_size=batch)
    run_episodes(eps, spec, gt, pointers.OraclePointer(), cfg)  # compiles every bucket
    t = time.perf_counter()
    res = run_episodes(eps, spec, gt, pointers.OraclePointer(), cfg)
    seconds = time.perf_counter() - t
    steps = sum(r.metrics.steps for r in res)
    return dict(
        style=style,
        episodes=len(eps),
        seconds=seconds,
        steps=steps,
        steps_per_s=steps / seconds,
        sr=float(np.mean([r.metrics.success for r in res])),
        load_average=os.getloadavg(),
        code=str(Path(spnav_jax.__file__).resolve().parents[1]),
    )


def run_child(style: str, args, root: Path | None = None) -> dict:
    """One style in a fresh process; ``root``: a checkout whose code it runs (default: this one)."""
    script, env, cwd = Path(__file__).resolve(), dict(os.environ), None
    if root is not None:
        # The baseline's own bench_eval (its _gt_reasoner) and package come first on the path;
        # main() put a copy of this script in its bench/.
        script = root / "bench" / Path(__file__).name
        env["PYTHONPATH"] = str(root)
        cwd = str(root)
    cmd = [sys.executable, str(script), "--one", style]
    cmd += ["--episodes", str(args.episodes), "--batch", str(args.batch)]
    cmd += ["--scenes", str(args.scenes)]
    out = subprocess.run(cmd, check=True, capture_output=True, text=True, env=env, cwd=cwd).stdout
    row = json.loads(out.strip().splitlines()[-1])
    if root is not None and Path(row["code"]) != root.resolve():
        raise RuntimeError(f"the baseline child ran the code in {row['code']}, not {root}")
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=128)
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--scenes", type=int, default=8, help="test scenes the episodes come from")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--out", default="bench/figures")
    ap.add_argument("--baseline", metavar="REV", help="also time box houses at git revision REV")
    ap.add_argument("--one", choices=STYLES, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one:
        print(json.dumps(one_style(args.one, args.episodes, args.batch, args.scenes)))
        return
    runs = [(style, style, None) for style in STYLES]
    base = None
    if args.baseline:
        repo = Path(__file__).resolve().parents[1]
        base = Path(tempfile.mkdtemp(prefix="bench-houses-baseline-")) / "tree"
        subprocess.run(
            ["git", "-C", str(repo), "worktree", "add", "--detach", str(base), args.baseline],
            check=True,
            capture_output=True,
        )
        (base / "bench" / Path(__file__).name).write_text(Path(__file__).read_text())
        runs.insert(0, (f"boxes@{args.baseline}", "boxes", base))
    rows = []
    try:
        for r in range(args.rounds):
            for name, style, root in runs:
                row = run_child(style, args, root) | {"round": r, "run": name}
                rows.append(row)
                print(
                    f"round {r} {name}: {row['steps']} steps in {row['seconds']:.1f} s, "
                    f"{row['steps_per_s']:.1f} steps/s, SR {row['sr']:.2f}",
                    flush=True,
                )
    finally:
        if base is not None:
            subprocess.run(
                ["git", "worktree", "remove", "--force", str(base)], cwd=repo, check=False
            )
    names = [name for name, _, _ in runs]
    print(
        "| round | "
        + " | ".join(f"{n} steps/s" for n in names)
        + " | ProcTHOR / box |"
        + (f" ProcTHOR / boxes@{args.baseline} |" if base is not None else "")
    )
    print("|---|" + "---:|" * (len(names) + 1 + (base is not None)))
    ratios, base_ratios = [], []
    for r in range(args.rounds):
        rate = {x["run"]: x["steps_per_s"] for x in rows if x["round"] == r}
        ratios.append(rate["boxes"] / rate["procthor"])
        cells = [f"{rate[n]:.1f}" for n in names] + [f"{ratios[-1]:.2f}x"]
        if base is not None:
            base_ratios.append(rate[names[0]] / rate["procthor"])
            cells.append(f"{base_ratios[-1]:.2f}x")
        print(f"| {r} | " + " | ".join(cells) + " |")
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    doc = {
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "rows": rows,
        "cost_ratio": ratios,
    }
    if base is not None:
        doc |= {"baseline": args.baseline, "cost_ratio_vs_baseline": base_ratios}
    (out_dir / "bench_houses_eval.json").write_text(json.dumps(doc, indent=2))
    print(f"wrote {out_dir / 'bench_houses_eval.json'}")


if __name__ == "__main__":
    main()
