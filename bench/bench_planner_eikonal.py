"""The planner's eikonal inside an evaluation: PlannerConfig(eikonal="numba") against the default
pure-JAX sweep, the same episodes, the same runner, in the same run.

Both runs use the default SpNav agent with the ground-truth goal description and the
OraclePointer (so that pointing costs nothing and the planner's share is as large as it gets),
at B = 32 with continuous batching. Each configuration runs once to compile, then ``--reps``
timed rounds, interleaved; the best round counts. The table gives episodes / min, agent
steps / s, the ratio, and how many episodes took exactly the same actions (the fields agree to
float32 rounding, so an action can differ only where two moves tie).

Run: ``python bench/bench_planner_eikonal.py [--episodes 64] [--reps 2] [--out bench/figures]``.
Writes ``bench_planner_eikonal.json``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("JAX_PLATFORMS", "cpu")
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from bench.bench_eval import _gt_reasoner, bench_episodes  # noqa: E402
from spnav_jax.eval import agents, pointers  # noqa: E402
from spnav_jax.eval.runner import RunConfig, map_config, run_episodes  # noqa: E402
from spnav_jax.planner import PlannerConfig  # noqa: E402


def spec_with(eikonal: str, cfg: RunConfig) -> agents.AgentSpec:
    """The default SpNav agent whose planner solves with ``eikonal``."""
    spec = agents.agent_spec("spnav")
    nav = spec.navigator
    base = nav.planner or PlannerConfig(map=map_config(cfg))
    planner = dataclasses.replace(base, map=map_config(cfg), eikonal=eikonal)
    return dataclasses.replace(spec, navigator=dataclasses.replace(nav, planner=planner))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=64)
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--reps", type=int, default=2)
    ap.add_argument("--data", default=None, help="a generated dataset (default: generate one)")
    ap.add_argument("--out", default=str(ROOT / "bench" / "figures"))
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    eps = bench_episodes(args.data, args.episodes)[: args.episodes]
    cfg = RunConfig(batch_size=args.batch)
    gt = _gt_reasoner(eps)
    specs = {k: spec_with(k, cfg) for k in ("sweep", "numba")}
    results, best = {}, {k: float("inf") for k in specs}
    for spec in specs.values():  # compile every compaction bucket the timed runs use
        run_episodes(eps, spec, gt, pointers.OraclePointer(), cfg)
    for _ in range(args.reps):
        for k, spec in specs.items():
            t = time.perf_counter()
            results[k] = run_episodes(eps, spec, gt, pointers.OraclePointer(), cfg)
            best[k] = min(best[k], time.perf_counter() - t)
    rows = {}
    for k, res in results.items():
        steps = sum(r.metrics.steps for r in res)
        rows[k] = dict(
            seconds=best[k],
            episodes_per_min=60 * len(res) / best[k],
            steps_per_s=steps / best[k],
            steps=steps,
            sr=float(np.mean([r.metrics.success for r in res])),
            spl=float(np.mean([r.metrics.spl for r in res])),
        )
    same = sum(
        list(a.actions) == list(b.actions)
        for a, b in zip(results["sweep"], results["numba"], strict=True)
    )
    ratio = best["sweep"] / best["numba"]
    print(f"{len(eps)} episodes, B = {args.batch}, best of {args.reps}")
    print(
        f"{'planner eikonal':>16} {'s':>8} {'episodes/min':>13} {'steps/s':>8} {'SR':>6} {'SPL':>6}"
    )
    for k, r in rows.items():
        print(
            f"{k:>16} {r['seconds']:8.1f} {r['episodes_per_min']:13.1f} "
            f"{r['steps_per_s']:8.1f} {r['sr']:6.3f} {r['spl']:6.3f}"
        )
    print(f"numba / sweep speed: {ratio:.2f}x; episodes with identical actions: {same}/{len(eps)}")
    summary = dict(
        episodes=len(eps), batch=args.batch, rows=rows, ratio=ratio, identical_actions=same
    )
    (out / "bench_planner_eikonal.json").write_text(json.dumps(summary, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
