"""What the houses cost an evaluation step: the same runner on box houses and ProcTHOR-style houses.

    python bench/bench_houses_eval.py [--episodes 128] [--batch 32] [--rounds 2]

For each house style (``spnav_jax.sim.houses.DEFAULT_STYLE`` set in a fresh process, so the
generator and the runner build the same kind of house from the same scene seeds), a test split
of ``--episodes`` episodes in 8 scenes is generated and SpNav (Map-to-Action, OraclePointer, the
ground-truth goal description) runs it at ``--batch`` with continuous batching, once to compile
every bucket and once timed. Styles alternate for ``--rounds`` rounds (the machine's speed
drifts), and the table reports agent steps per second and the ProcTHOR-style / box-house cost
per step (issue 13 item 6: at most 1.3x). Writes ``bench_houses_eval.json`` under ``--out``.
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


def one_style(style: str, episodes: int, batch: int) -> dict:
    """Generate and evaluate one style in this process (called in a child process)."""
    from spnav_jax.sim import houses

    houses.DEFAULT_STYLE = style
    import numpy as np

    from spnav_jax.data import generate as G
    from spnav_jax.data.io import load_episodes
    from spnav_jax.eval import agents, pointers
    from spnav_jax.eval.runner import RunConfig, run_episodes

    sys.path.insert(0, str(Path(__file__).parent))
    from bench_eval import _gt_reasoner

    tmp = Path(tempfile.mkdtemp(prefix=f"bench-houses-{style}-"))
    G.generate(
        G.GenerationConfig(split="test", scenes=8, episodes=episodes, qa=0, seed=11),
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
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=128)
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--out", default="bench/figures")
    ap.add_argument("--one", choices=STYLES, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one:
        print(json.dumps(one_style(args.one, args.episodes, args.batch)))
        return
    rows = []
    for r in range(args.rounds):
        for style in STYLES:
            cmd = [sys.executable, __file__, "--one", style]
            cmd += ["--episodes", str(args.episodes), "--batch", str(args.batch)]
            out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
            row = json.loads(out.strip().splitlines()[-1]) | {"round": r}
            rows.append(row)
            print(
                f"round {r} {style}: {row['steps']} steps in {row['seconds']:.1f} s, "
                f"{row['steps_per_s']:.1f} steps/s, SR {row['sr']:.2f}",
                flush=True,
            )
    print("| round | box houses steps/s | ProcTHOR-style steps/s | cost per step, ProcTHOR / box |")
    print("|---|---:|---:|---:|")
    ratios = []
    for r in range(args.rounds):
        box, pro = (next(x for x in rows if x["round"] == r and x["style"] == s) for s in STYLES)
        ratios.append(box["steps_per_s"] / pro["steps_per_s"])
        print(f"| {r} | {box['steps_per_s']:.1f} | {pro['steps_per_s']:.1f} | {ratios[-1]:.2f}x |")
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    doc = {
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "rows": rows,
        "cost_ratio": ratios,
    }
    (out_dir / "bench_houses_eval.json").write_text(json.dumps(doc, indent=2))
    print(f"wrote {out_dir / 'bench_houses_eval.json'}")


if __name__ == "__main__":
    main()
