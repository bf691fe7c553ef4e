"""Warm-started replans (issue 18's third eikonal lever): after obstacles were added.

Map-to-Action replans every step; between two steps the map usually only gains obstacles
(unexplored cells are traversable, so what a new frame adds is walls and furniture). Then
``eikonal.distance_sweep_warm`` keeps every cell nearer the goal than the nearest newly blocked
cell and sweeps only the rest. This times, on the bench's
480 x 480 indoor maps at B = 32 (``bench_eikonal.py``'s maps), after one new obstacle per map
(a 6 x 20-cell block over a reachable cell drawn uniformly, as a piece of furniture newly
seen):

  * the reference: a Python loop of ``skfmm.distance(order=1)`` on the new maps (it has no
    warm start, so it solves from scratch, as a planner calling it does);
  * ours, cold: ``jax.vmap(eikonal.distance_sweep)`` on half the batch in each of 2 threads;
  * ours, warm: ``jax.vmap(eikonal.distance_sweep_warm)`` from each map's previous field, the
    same way;
  * both one map at a time in one thread (a planner's ``plan_step`` loop);

candidates interleaved in every round, minimum over the rounds, and checks the warm fields
against the cold ones and against scikit-fmm. Writes ``bench/figures/eikonal_warm.json``.

Run: ``JAX_PLATFORMS=cpu python bench/bench_eikonal_warm.py [--reps 5] [--batch 32]``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import jax
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.bench_eikonal import CELL, best_of, maps, skfmm_loop  # noqa: E402
from spnav_jax import eikonal  # noqa: E402
from spnav_jax.core.executor import HostExecutor  # noqa: E402


def add_obstacles(trav: np.ndarray, prev: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """``[B, H, W]`` grids with one 6 x 20-cell block each over a reachable cell."""
    out = trav.copy()
    for k in range(len(trav)):
        cells = np.argwhere(trav[k] & np.isfinite(prev[k]) & (prev[k] > 0))
        r, c = cells[rng.integers(len(cells))]
        out[k, max(r - 3, 0) : r + 3, max(c - 10, 0) : c + 10] = False
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--size", type=int, default=480)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "figures")
    args = ap.parse_args(argv)

    trav, goal = maps(args.size, args.batch)
    cold = jax.jit(jax.vmap(lambda t, g: eikonal.distance_sweep(t, g, CELL)))
    warm = jax.jit(jax.vmap(lambda t, g, p, pt: eikonal.distance_sweep_warm(t, g, CELL, p, pt)))
    prev = np.asarray(cold(trav, goal))
    new = add_obstacles(trav, prev, np.random.default_rng(args.seed))
    half = args.batch // 2
    parts = [slice(0, half), slice(half, args.batch)]

    with HostExecutor(2) as ex:

        def ours_cold():
            return jax.block_until_ready(ex.map(lambda s: cold(new[s], goal[s]), parts))

        def ours_warm():
            return jax.block_until_ready(
                ex.map(lambda s: warm(new[s], goal[s], prev[s], trav[s]), parts)
            )

        cold1 = jax.jit(lambda t, g: eikonal.distance_sweep(t, g, CELL))
        warm1 = jax.jit(lambda t, g, p, pt: eikonal.distance_sweep_warm(t, g, CELL, p, pt))

        def one_map(fn, *xs):  # every map alone, one thread: a planner's plan_step loop
            return [fn(*(x[k] for x in xs)).block_until_ready() for k in range(args.batch)]

        ours_cold(), ours_warm()  # compile
        one_map(cold1, new, goal), one_map(warm1, new, goal, prev, trav)
        times = best_of(
            {
                "skfmm_o1_loop": lambda: skfmm_loop(new, goal, 1),
                "ours_cold": ours_cold,
                "ours_warm": ours_warm,
                "ours_cold_one_map": lambda: one_map(cold1, new, goal),
                "ours_warm_one_map": lambda: one_map(warm1, new, goal, prev, trav),
            },
            args.reps,
        )
        got = np.concatenate([np.asarray(x) for x in ours_warm()])
        want = np.concatenate([np.asarray(x) for x in ours_cold()])

    same_cold = bool(np.array_equal(np.isfinite(got), np.isfinite(want)))
    fin = np.isfinite(want)
    vs_cold = float(np.abs(got[fin] - want[fin]).max())
    worst, same = 0.0, True
    for k in range(args.batch):
        ref = eikonal.distance_skfmm(new[k], goal[k], CELL, order=1)
        f = np.isfinite(ref)
        same &= bool(np.array_equal(np.isfinite(got[k]), f))
        worst = max(worst, float(np.abs(got[k][f] - ref[f]).max()))
    kept = []
    for k in range(args.batch):
        blocked = trav[k] & ~new[k]
        d0 = prev[k][blocked].min()
        reach = np.isfinite(prev[k]) & new[k]
        kept.append(float((reach & (prev[k] < d0)).sum() / max(reach.sum(), 1)))

    ref_t = times["skfmm_o1_loop"]
    rows = [
        ("scikit-fmm order 1, loop (cold)", ref_t, 1.0),
        ("ours cold (vmap, 2 threads)", times["ours_cold"], ref_t / times["ours_cold"]),
        ("ours warm (vmap, 2 threads)", times["ours_warm"], ref_t / times["ours_warm"]),
        ("ours cold, one map at a time", times["ours_cold_one_map"], 0.0),
        ("ours warm, one map at a time", times["ours_warm_one_map"], 0.0),
    ]
    rows = [(n, t, r if r else ref_t / t) for n, t, r in rows]
    n, side = args.batch, args.size
    print(f"B = {n}, {side} x {side}, one new obstacle per map, best of {args.reps}")
    print(f"{'what':36s} {'time':>10s} {'skfmm / it':>11s}")
    for name, t, r in rows:
        print(f"{name:36s} {t * 1e3:8.1f} ms {r:10.2f}x")
    print(f"warm / cold, batched: {times['ours_cold'] / times['ours_warm']:.2f}x faster")
    one = times["ours_cold_one_map"] / times["ours_warm_one_map"]
    print(f"warm / cold, one map at a time: {one:.2f}x faster")
    print(f"cells kept (fraction of reachable): median {np.median(kept):.2f}")
    print(f"warm vs cold: same reachable set {same_cold}, max |diff| {vs_cold:.2e} m")
    print(f"warm vs skfmm o1: same reachable set {same}, max |error| {worst:.2e} m")
    args.out.mkdir(parents=True, exist_ok=True)
    result = {
        "batch": args.batch,
        "size": args.size,
        "reps": args.reps,
        "seconds": times,
        "skfmm_over_cold": ref_t / times["ours_cold"],
        "skfmm_over_warm": ref_t / times["ours_warm"],
        "cold_over_warm": times["ours_cold"] / times["ours_warm"],
        "cold_over_warm_one_map": one,
        "kept_fraction_median": float(np.median(kept)),
        "warm_vs_cold_max_abs_m": vs_cold,
        "warm_vs_skfmm_max_abs_m": worst,
        "same_reachable_sets": same and same_cold,
        "load_avg": os.getloadavg(),
        "date_utc": time.strftime("%a %b %d %H:%M UTC %Y", time.gmtime()),
    }
    (args.out / "eikonal_warm.json").write_text(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
