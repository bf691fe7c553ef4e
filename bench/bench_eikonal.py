"""Eikonal benchmark: spnav_jax.eikonal (fast sweeping, threads) vs a Python loop of scikit-fmm.

Indoor-like maps (rooms split by walls with doorways, ~12% furniture, a 3-cell goal disk), at
0.05 m per cell. Times ours and the reference in the same run and prints the ratios:
  * B = 1 and B = 32 at 480 x 480: ours ("auto": the numba kernel; and the pure-JAX "sweep")
    vs skfmm order=1 (same discretisation; accuracy checked) and order=2 (what ObjectNav
    planners call; for information);
  * the cost per map at 120 / 240 / 480 / 960 cells, plotted to bench/eikonal_scaling.png.

Run: ``JAX_PLATFORMS=cpu python bench/bench_eikonal.py [--reps N] [--quick]``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from spnav_jax import eikonal  # noqa: E402
from spnav_jax.core.executor import HostExecutor  # noqa: E402
from tests.eikonal_maps import indoor_map  # noqa: E402

CELL = 0.05


def best_of(fns: dict, reps: int) -> dict:
    """Minimum wall time of each callable over ``reps`` rounds, the candidates interleaved in
    every round so that load from other jobs on a shared machine hits them alike."""
    times = {k: [] for k in fns}
    for _ in range(reps):
        for k, fn in fns.items():
            t0 = time.perf_counter()
            fn()
            times[k].append(time.perf_counter() - t0)
    return {k: min(v) for k, v in times.items()}


def skfmm_loop(trav, goal, order):
    return [
        eikonal.distance_skfmm(t, g, CELL, order=order) for t, g in zip(trav, goal, strict=True)
    ]


def ours(trav, goal, executor=None, backend="auto"):
    return eikonal.distance(
        trav, goal, CELL, backend=backend, executor=executor
    ).block_until_ready()


def maps(size: int, n: int, seed0: int = 0):
    pairs = [indoor_map(size, seed0 + s) for s in range(n)]
    return np.stack([p[0] for p in pairs]), np.stack([p[1] for p in pairs])


def accuracy(trav, goal, backend):
    d = np.asarray(eikonal.distance(trav, goal, CELL, backend=backend))
    worst, same = 0.0, True
    for k in range(len(trav)):
        ref = eikonal.distance_skfmm(trav[k], goal[k], CELL, order=1)
        fin = np.isfinite(ref)
        same &= bool(np.array_equal(np.isfinite(d[k]), fin))
        worst = max(worst, float(np.abs(d[k][fin] - ref[fin]).max()))
    return same, worst


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--quick", action="store_true", help="B=8 and sizes up to 480 only")
    ap.add_argument("--out", default=str(ROOT / "bench"))
    args = ap.parse_args(argv)
    batch = 8 if args.quick else 32
    out = Path(args.out)

    executor = HostExecutor()  # one thread per available core
    trav, goal = maps(480, batch)
    print(f"maps: {batch} x 480 x 480, occupied {1 - trav.mean():.1%}, cores {os.cpu_count()}")
    auto = eikonal.default_backend()
    print(f"backend 'auto' resolves to {auto!r}")
    acc = {}
    for backend in dict.fromkeys((auto, "sweep")):
        ours(trav[:1], goal[:1], backend=backend)  # compile
        same, err = accuracy(trav, goal, backend)
        acc[backend] = dict(reachable_identical=same, max_abs_err_m=err)
        print(
            f"{backend}: accuracy vs skfmm order=1: reachable sets identical: {same}, "
            f"max |err| {err:.2e} m"
        )

    rows = []
    for b in (1, batch):
        t, g = trav[:b], goal[:b]
        r = best_of(
            {
                "ours": lambda t=t, g=g: ours(t, g, executor),
                "one": lambda t=t, g=g: ours(t, g),
                "sweep": lambda t=t, g=g: ours(t, g, executor, "sweep"),
                "o1": lambda t=t, g=g: skfmm_loop(t, g, 1),
                "o2": lambda t=t, g=g: skfmm_loop(t, g, 2),
            },
            args.reps,
        )
        rows.append((b, r["ours"], r["o1"], r["o2"], r["one"], r["sweep"]))
    print(
        f"\n{'B':>3} {'ours s':>9} {'1 thread s':>11} {'sweep s':>9} {'skfmm o1 s':>11} "
        f"{'skfmm o2 s':>11} {'o1/ours':>8} {'o2/ours':>8} {'o1/1thr':>8} {'o1/sweep':>9}"
    )
    for b, a, o1, o2, one, sw in rows:
        print(
            f"{b:>3} {a:9.4f} {one:11.4f} {sw:9.4f} {o1:11.4f} {o2:11.4f} {o1 / a:8.2f} "
            f"{o2 / a:8.2f} {o1 / one:8.2f} {o1 / sw:9.2f}"
        )

    sizes = (120, 240, 480) if args.quick else (120, 240, 480, 960)
    scale = []
    print(
        f"\n{'size':>5} {'ours ms/map':>12} {'ours B=8 ms/map':>16} {'skfmm o1 ms':>12} "
        f"{'ratio B=8':>10}"
    )
    for size in sizes:
        st, sg = maps(size, 8, seed0=100)
        ours(st[:1], sg[:1])
        reps = args.reps if size <= 480 else 1
        r = best_of(
            {
                "one": lambda st=st, sg=sg: ours(st[:1], sg[:1]),
                "eight": lambda st=st, sg=sg: ours(st, sg, executor),
                "ref": lambda st=st, sg=sg: skfmm_loop(st, sg, 1),
            },
            reps,
        )
        one, eight, ref = r["one"], r["eight"] / 8, r["ref"] / 8
        scale.append((size, one, eight, ref))
        print(
            f"{size:>5} {one * 1e3:12.2f} {eight * 1e3:16.2f} {ref * 1e3:12.2f} {ref / eight:10.2f}"
        )

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 4))
    s = [r[0] for r in scale]
    ax.loglog(s, [r[1] * 1e3 for r in scale], "o-", label="ours, one map")
    ax.loglog(s, [r[2] * 1e3 for r in scale], "s-", label="ours, batch of 8 (per map)")
    ax.loglog(s, [r[3] * 1e3 for r in scale], "^-", label="scikit-fmm order=1 loop")
    ax.set_xlabel("map side (cells)")
    ax.set_ylabel("ms per map")
    ax.set_title("Eikonal distance field, indoor maps")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "eikonal_scaling.png", dpi=120)
    results = {
        "backend": auto,
        "batch": [
            dict(B=b, ours_s=a, ours_1thread_s=one, sweep_s=sw, skfmm_o1_s=o1, skfmm_o2_s=o2)
            for b, a, o1, o2, one, sw in rows
        ],
        "scaling": [dict(size=z, one=a, per_map_b8=e, skfmm_o1=r) for z, a, e, r in scale],
        "accuracy": acc,
    }
    (out / "eikonal_results.json").write_text(json.dumps(results, indent=1))
    print(f"\nwrote {out / 'eikonal_scaling.png'} and {out / 'eikonal_results.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
