"""Embedded simulator throughput: JAX ray caster vs a plain numpy ray caster, same scenes, same run.

    python bench/bench_sim.py                 # default table (~2-3 minutes on 2 cores)
    python bench/bench_sim.py --quick         # a smaller grid for a smoke run
    python bench/bench_sim.py --out DIR       # where bench_sim.json / bench_sim.png go

Rows: frames/s of ``render_batch`` for B cameras in one generated house padded to N boxes
(N = 32 / 64 / 128; every padded box costs the same as an active one), at 256 x 256 and AI2-THOR's
default 300 x 300; ``env.step_batch`` (dynamics + rendering) at B = 8; and the numpy reference
(``spnav_jax.sim.raycast_numpy.render_numpy``, one frame at a time) on the same scene and
resolution; then ProcTHOR-style houses as generated (``style="procthor"``: parts, oriented boxes,
cylinders, textures and lighting) at 256 x 256, B = 8 and 32, as one ``render_batch`` call and
split over one thread per core (``render_batch_threaded`` with a ``HostExecutor``; one call keeps
about 1.3 of 2 cores busy).
"f/s wall" is from the median batch wall time, "best" from the fastest, "f/s CPU"
from the median process CPU time (the machine is shared: CPU time is not charged while other
jobs hold the cores); "untiled" (CPU) is the JAX caster without frustum culling (``tile=0``,
chunks of 32: the PERFORMANCE-NOTES design) at B = 8; "numpy" is the reference's CPU frames/s
and ratio is JAX CPU frames/s over numpy CPU frames/s.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import platform
import time
from pathlib import Path

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from spnav_jax.camera import Camera  # noqa: E402
from spnav_jax.core.executor import HostExecutor  # noqa: E402
from spnav_jax.geometry import Pose2D  # noqa: E402
from spnav_jax.sim import env, navgrid  # noqa: E402
from spnav_jax.sim.houses import generate_scene  # noqa: E402
from spnav_jax.sim.raycast_numpy import render_numpy  # noqa: E402
from spnav_jax.sim.render import render_batch, render_batch_threaded  # noqa: E402
from spnav_jax.sim.scene import scene_arrays  # noqa: E402


def _scene_with_boxes(n: int, seed: int = 3):
    """A 4-room box house (``style="boxes"``) whose arrays hold exactly ``n`` boxes (extra small
    boxes pad a full house)."""
    s = generate_scene(seed, num_rooms=4, max_boxes=128, style="boxes")
    boxes = list(s.boxes)
    rng = np.random.default_rng(0)
    x0, z0, x1, z1 = s.bounds
    while len(boxes) < n:  # clutter on the floor keeps every padded slot a real box
        cx, cz = rng.uniform(x0 + 0.5, x1 - 0.5), rng.uniform(z0 + 0.5, z1 - 0.5)
        boxes.append(
            {
                "min": [cx - 0.05, 0.0, cz - 0.05],
                "max": [cx + 0.05, 0.1, cz + 0.05],
                "instanceId": len(boxes) + 1,
                "objectType": "Book",
                "color": [0.2, 0.3, 0.7],
            }
        )
    return s, scene_arrays(boxes[:n], n)


def _poses(scene, b: int, seed: int = 0) -> Pose2D:
    pts = navgrid.reachable_positions(scene)
    rng = np.random.default_rng(seed)
    i = rng.integers(len(pts), size=b)
    return Pose2D.create(pts[i, 0], pts[i, 1], rng.uniform(-np.pi, np.pi, b))


def _time(fn, min_time: float, min_reps: int = 3, warmup: bool = True) -> tuple[float, ...]:
    """Seconds per call after one warm-up call: (median wall, best wall, median process CPU).

    On a shared machine the wall median is what a user sees now, the best what the code can do;
    CPU time (all threads of this process) is not charged while other jobs hold the cores.
    """
    if warmup:
        jax.block_until_ready(fn())
    walls, cpus = [], []
    t_start = time.perf_counter()
    while len(walls) < min_reps or time.perf_counter() - t_start < min_time:
        t, c = time.perf_counter(), time.process_time()
        jax.block_until_ready(fn())
        walls.append(time.perf_counter() - t)
        cpus.append(time.process_time() - c)
    return float(np.median(walls)), float(np.min(walls)), float(np.median(cpus))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="fewer configurations")
    ap.add_argument("--out", default="bench/figures", help="output directory")
    ap.add_argument("--min-time", type=float, default=1.0, help="seconds per measurement")
    args = ap.parse_args()

    sizes = [256, 300]
    batches = [1, 8] if args.quick else [1, 8, 32]
    box_counts = [64] if args.quick else [32, 64, 128]
    rows = []
    numpy_fps: dict[tuple[int, int], float] = {}
    print(
        f"jax {jax.__version__} on {platform.processor() or platform.machine()}, "
        f"{os.cpu_count()} CPUs, devices {jax.devices()}"
    )
    print(
        f"{'res':>7} {'N':>4} {'B':>3} {'ms/batch':>9} {'f/s wall':>9} {'best':>7} {'f/s CPU':>8} "
        f"{'untiled':>8} {'numpy':>6} {'ratio':>6}"
    )
    for n in box_counts:
        scene, arrays = _scene_with_boxes(n)
        for size in sizes:
            cam = Camera.from_fov(size, size, 90.0, 1.5, 30.0)
            p0 = jax.tree_util.tree_map(lambda x: x[0], _poses(scene, 1))
            reference = functools.partial(render_numpy, arrays, p0, cam)
            t_np = _time(reference, 0.0, 2, warmup=False)[2]
            numpy_fps[(n, size)] = 1.0 / t_np
            for b in batches:
                poses = _poses(scene, b)
                ours = functools.partial(render_batch, arrays, poses, cam)
                t, t_best, t_cpu = _time(ours, args.min_time)
                fps, best, cpu_fps = b / t, b / t_best, b / t_cpu
                # The PERFORMANCE-NOTES baseline: every box for every ray, chunks of 32.
                untiled = float("nan")
                if b == 8:
                    baseline = functools.partial(ours, tile=0, chunk=32)
                    untiled = b / _time(baseline, args.min_time)[2]
                rows.append(
                    dict(
                        kind="render",
                        res=size,
                        boxes=n,
                        batch=b,
                        sec=t,
                        fps=fps,
                        best_fps=best,
                        cpu_fps=cpu_fps,
                        untiled_cpu_fps=untiled,
                        numpy_cpu_fps=1 / t_np,
                        ratio_cpu=cpu_fps * t_np,
                    )
                )
                print(
                    f"{size:>3}x{size:<3} {n:>4} {b:>3} {1e3 * t:>9.1f} {fps:>9.1f} {best:>7.1f} "
                    f"{cpu_fps:>8.1f} {untiled:>8.1f} {1 / t_np:>6.2f} {cpu_fps * t_np:>6.0f}"
                )
    # ProcTHOR-style houses (furniture of parts, oriented boxes, cylinders, lighting, textures),
    # as generated: 256 x 256, B = 8 and 32, one house per batch, against the numpy caster.
    cam = Camera.from_fov(256, 256, 90.0, 1.5, 30.0)
    executor = HostExecutor()  # one thread per available core
    for seed in (3, 5) if not args.quick else (3,):
        house = generate_scene(seed, style="procthor")
        arrays = house.arrays
        p0 = jax.tree_util.tree_map(lambda x: x[0], _poses(house, 1))
        t_np = _time(functools.partial(render_numpy, arrays, p0, cam), 0.0, 2, warmup=False)[2]
        for b in (8, 32):
            poses = _poses(house, b)
            ours = functools.partial(render_batch, arrays, poses, cam)
            t, t_best, t_cpu = _time(ours, args.min_time)
            # The same batch split over one thread per core (one XLA call per thread).
            threaded = functools.partial(render_batch_threaded, arrays, poses, cam, executor)
            t_th, t_th_best, t_th_cpu = _time(threaded, args.min_time)
            rows.append(
                dict(
                    kind="render_procthor",
                    res=256,
                    seed=seed,
                    boxes=int(np.asarray(arrays.active).sum()),
                    shapes=int(np.asarray(arrays.shape_active).sum()),
                    batch=b,
                    sec=t,
                    fps=b / t,
                    best_fps=b / t_best,
                    cpu_fps=b / t_cpu,
                    numpy_cpu_fps=1 / t_np,
                    ratio_cpu=b / t_cpu * t_np,
                    threads=executor.num_threads,
                    threaded_fps=b / t_th,
                    threaded_best_fps=b / t_th_best,
                    threaded_cpu_fps=b / t_th_cpu,
                )
            )
            print(
                f"procthor house {seed} ({rows[-1]['boxes']} boxes + {rows[-1]['shapes']} shapes) "
                f"256x256 B={b}: {b / t:.1f} f/s wall (best {b / t_best:.1f}), "
                f"{b / t_cpu:.1f} f/s CPU; numpy {1 / t_np:.2f} f/s, ratio {b / t_cpu * t_np:.0f}; "
                f"{executor.num_threads} threads {b / t_th:.1f} f/s wall (best {b / t_th_best:.1f})"
            )
    # The full step (dynamics + render) at B = 8, 256 x 256, 64 boxes, shared scene.
    scene, arrays = _scene_with_boxes(64)
    cfg = env.EnvConfig()
    b = 8
    state, _ = env.reset_batch(arrays, _poses(scene, b), cfg)
    actions = jnp.asarray(np.random.default_rng(0).integers(0, 3, b), jnp.int32)
    t, t_best, t_cpu = _time(lambda: env.step_batch(arrays, state, actions, cfg), args.min_time)
    t_np = 1.0 / numpy_fps[(64, 256)]
    rows.append(
        dict(
            kind="step_batch",
            res=256,
            boxes=64,
            batch=b,
            sec=t,
            fps=b / t,
            best_fps=b / t_best,
            cpu_fps=b / t_cpu,
            numpy_cpu_fps=1 / t_np,
            ratio_cpu=b / t_cpu * t_np,
        )
    )
    print(
        f"step_batch 256x256 N=64 B=8: {1e3 * t:.1f} ms, {b / t:.1f} steps/s wall "
        f"(best {b / t_best:.1f}), {b / t_cpu:.1f} steps/s CPU, CPU ratio to the numpy render "
        f"{b / t_cpu * t_np:.0f}"
    )

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    meta = dict(
        date=time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        cpus=os.cpu_count(),
        jax=jax.__version__,
        rows=rows,
    )
    (out / "bench_sim.json").write_text(json.dumps(meta, indent=1))
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(1, 2, figsize=(10, 4), sharey=True)
        for ax, size in zip(axes, sizes, strict=True):
            for n in box_counts:
                r = [
                    x
                    for x in rows
                    if x["kind"] == "render" and x["res"] == size and x["boxes"] == n
                ]
                ax.plot([x["batch"] for x in r], [x["cpu_fps"] for x in r], "o-", label=f"N={n}")
                ax.plot(
                    [x["batch"] for x in r],
                    [x["fps"] for x in r],
                    "x--",
                    color=ax.lines[-1].get_color(),
                )
                ax.axhline(numpy_fps[(n, size)], ls=":", color=ax.lines[-1].get_color())
            ax.set_xscale("log", base=2)
            ax.set_title(f"{size} x {size} (o CPU time, x wall median, dotted numpy)")
            ax.set_xlabel("batch B")
            ax.legend()
        axes[0].set_ylabel("frames / s")
        fig.tight_layout()
        fig.savefig(out / "bench_sim.png", dpi=100)
    except ImportError:
        pass
    print(f"wrote {out / 'bench_sim.json'}")


if __name__ == "__main__":
    main()
