"""Train the seg-pointer's segmentation network on a dataset split's per-view RGB-D labels.

    python -m spnav_vlm.pointer_seg_train --train DIR --val DIR --out CKPT --steps 6000 \
        --threads 2 --seed 0

``DIR/views/*.npz`` hold, per scene, the split's QA images re-rendered with their depth and
per-pixel category (``spnav_vlm/checkpoints/seg_pointer/make_data.py views``); ``DIR/qa`` holds
the QA pairs and ``DIR/masks`` their target masks (:func:`spnav_jax.data.qa.target_masks`).

Training: cross-entropy over ``vocab.CATEGORIES`` per pixel, at the network's size (labels
subsampled at pixel centres), class weights ``(freq / median freq) ** -0.5`` clipped to
[0.2, 10]; AdamW with a linear warm-up and cosine decay; horizontal flips and brightness /
contrast jitter; with ``--crop``, random crops, a ``--focus-crops`` share of them centred on a
class drawn uniformly from those the view shows (:func:`crop_offsets`). Every
``--eval-every`` steps: val pixel accuracy, mean IoU over the classes present, and the full
pointer's accuracy on the first ``--eval-qa`` val QA pairs (the pointed pixel on the target
mask: :func:`qa_accuracy`); the best by that accuracy is kept in ``--out``.

Resumable: ``--out/state.pt`` (model, optimiser, step, RNG states, history), written atomically
every ``--eval-every`` steps; the same command resumes. ``--max-minutes`` stops cleanly.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from spnav_jax.core.goals import GoalDescription
from spnav_vlm.pointer_seg import (
    NUM_CLASSES,
    SegNet,
    SegNetConfig,
    SegPointer,
    lift,
    preprocess,
    save_checkpoint,
)

log = logging.getLogger(__name__)

__all__ = [
    "Views",
    "load_views",
    "qa_items",
    "qa_accuracy",
    "TrainConfig",
    "train",
    "concat_views",
    "crop_offsets",
    "export_last",
    "main",
]


@dataclasses.dataclass
class Views:
    """A split's views: ``x [N, 5, S, S]`` float16 inputs, ``y [N, S, S]`` uint8 labels, and the
    full-resolution frames for the pointer (``rgb``, ``depth``) keyed by image name."""

    names: list[str]
    x: np.ndarray
    y: np.ndarray
    rgb: dict[str, np.ndarray]
    depth: dict[str, np.ndarray]


def concat_views(parts: list[Views]) -> Views:
    """Several splits' views as one training set (names must not repeat across them).

    Raises:
      ValueError: no parts, input shapes that differ, or an image name in two parts.
    """
    if not parts:
        raise ValueError("concat_views needs at least one Views")
    if len(parts) == 1:
        return parts[0]
    shapes = {p.x.shape[1:] for p in parts}
    if len(shapes) != 1:
        raise ValueError(f"views of different input shapes cannot be joined: {sorted(shapes)}")
    names = [n for p in parts for n in p.names]
    if len(set(names)) != len(names):
        dup = next(n for n in names if names.count(n) > 1)
        raise ValueError(f"image {dup!r} is in more than one training directory")
    return Views(
        names,
        np.concatenate([p.x for p in parts]),
        np.concatenate([p.y for p in parts]),
        {k: v for p in parts for k, v in p.rgb.items()},
        {k: v for p in parts for k, v in p.depth.items()},
    )


def _camera():
    from spnav_jax.camera import Camera

    return Camera.default(256)


def load_views(root: str | Path, size: int, keep_frames: bool = False) -> Views:
    """Read ``root/views/*.npz`` (sorted) into network inputs at ``size``.

    Heights are lifted with the simulator's default camera at a zero pose (height does not
    depend on the pose).
    """
    files = sorted(Path(root, "views").glob("*.npz"))
    if not files:
        raise FileNotFoundError(f"{root}/views has no .npz files (run make_data.py views)")
    # Network inputs are cached beside the views (keyed by the file list and the size), so a
    # resumed run does not lift every frame again.
    key = f"{size}-{len(files)}-{files[-1].stem}"
    cache = Path(root, f"views_cache_{key}.npz")
    if cache.is_file() and not keep_frames:
        z = np.load(cache)
        return Views([str(n) for n in z["names"]], z["x"], z["y"], {}, {})
    names, xs, ys, rgbs, depths = [], [], [], {}, {}
    cam = None
    for f in files:
        z = np.load(f)
        for name, rgb, depth, cat in zip(
            z["names"], z["rgb"], z["depth"], z["category"], strict=True
        ):
            if cam is None or (cam.height, cam.width) != depth.shape:
                cam = _camera()
            d = depth.astype(np.float32)
            xyz, _ = lift(d, cam, (0.0, 0.0, 0.0))
            xs.append(preprocess(rgb, d, xyz[..., 1], size).astype(np.float16))
            f_ = rgb.shape[0] // size
            ys.append(cat[f_ // 2 :: f_, f_ // 2 :: f_])
            names.append(str(name))
            if keep_frames:
                rgbs[str(name)] = rgb
                depths[str(name)] = d
    out = Views(names, np.stack(xs), np.stack(ys), rgbs, depths)
    if not cache.is_file():
        tmp = cache.with_suffix(".tmp.npz")
        np.savez(tmp, names=np.asarray(names), x=out.x, y=out.y)
        os.replace(tmp, cache)
    return out


def qa_items(root: str | Path, limit: int | None = None) -> list[dict]:
    """The split's QA pairs with their target masks: all, or ``limit`` spread evenly over the
    file order (so every scene of the split contributes)."""
    from spnav_jax.data import io
    from spnav_jax.data.qa import target_masks

    rows = io.load_qa(root).to_pylist()
    masks = target_masks(root, rebuild=False)
    out = [dict(r, mask=masks[r["id"]]) for r in rows if r["id"] in masks]
    if limit is None or limit >= len(out):
        return out
    pick = np.linspace(0, len(out) - 1, limit).round().astype(int)
    return [out[i] for i in pick]


def qa_accuracy(pointer, items: list[dict], views: Views, pose_from_row: bool = True) -> dict:
    """The pointer's first pixel on the target mask, over QA pairs; per kind too.

    The pointer gets ``GoalDescription(kind, text=goal_text)`` (it parses the phrase itself),
    the RGB frame and a context with only the frame's depth, the camera and the pose.
    """
    from spnav_jax.eval.pointers import PointerContext

    cam = _camera()
    hits = {"object": [], "area": []}
    for r in items:
        rgb, depth = views.rgb[r["image"]], views.depth[r["image"]]
        pose = (r["pose_x"], r["pose_z"], r["pose_theta"]) if pose_from_row else (0, 0, 0)
        ctx = PointerContext(seg=np.zeros(0), depth=depth, pose=pose, camera=cam, objects=())
        res = pointer(rgb, GoalDescription(kind=r["kind"], text=r["goal_text"]), context=ctx)
        hit = False
        if res.ok:
            u, v = res.points_uv[0]
            m = r["mask"]
            hit = bool(m[min(int(v), m.shape[0] - 1), min(int(u), m.shape[1] - 1)])
        hits[r["kind"]].append(hit)
    allh = hits["object"] + hits["area"]
    return {
        "accuracy": float(np.mean(allh)) if allh else float("nan"),
        **{f"accuracy_{k}": float(np.mean(v)) for k, v in hits.items() if v},
        "n": len(allh),
    }


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    steps: int = 6000
    batch: int = 16
    lr: float = 2e-3
    weight_decay: float = 1e-4
    warmup: int = 100
    eval_every: int = 250
    eval_qa: int = 300
    seed: int = 0
    crop: int | None = None
    eval_views: int | None = None
    focus_crops: float = 0.0


def class_weights(y: np.ndarray) -> torch.Tensor:
    """``(freq / median present freq) ** -0.5`` clipped to [0.2, 10]; absent classes 1."""
    freq = np.bincount(y.ravel(), minlength=NUM_CLASSES).astype(np.float64)
    present = freq > 0
    med = np.median(freq[present])
    w = np.ones(NUM_CLASSES)
    w[present] = np.clip((freq[present] / med) ** -0.5, 0.2, 10.0)
    return torch.tensor(w, dtype=torch.float32)


def crop_offsets(
    labels: np.ndarray, crop: int, rng: np.random.Generator, focus: float = 0.0
) -> np.ndarray:
    """Top-left corners ``[B, 2]`` (row, column) of ``crop``-side crops of ``labels [B, S, S]``.

    Uniform over the frame, except that with probability ``focus`` a crop is centred (then
    clipped into the frame) on a random pixel of one class drawn uniformly from the classes
    other than 0 that its view shows, so a vase is cropped as often as the sofa beside it.
    ``focus`` 0 draws exactly the uniform corners (the same random numbers as before it
    existed). A view showing only class 0 keeps its uniform crop.

    Raises:
      ValueError: ``focus`` outside [0, 1] or ``crop`` outside [1, S].
    """
    if not 0.0 <= focus <= 1.0:
        raise ValueError(f"focus must be in [0, 1], got {focus}")
    b, side = labels.shape[0], labels.shape[-1]
    if not 1 <= crop <= side:
        raise ValueError(f"crop must be in [1, {side}], got {crop}")
    off = rng.integers(0, side - crop + 1, (b, 2))
    if focus == 0.0:
        return off
    for k in np.flatnonzero(rng.random(b) < focus):
        classes = np.unique(labels[k])
        classes = classes[classes != 0]
        if classes.size == 0:
            continue
        rows, cols = np.nonzero(labels[k] == rng.choice(classes))
        i = rng.integers(rows.size)
        off[k] = np.clip([rows[i] - crop // 2, cols[i] - crop // 2], 0, side - crop)
    return off


def _augment(x: torch.Tensor, y: torch.Tensor, g: torch.Generator):
    b = x.shape[0]
    flip = torch.rand(b, generator=g) < 0.5
    x = torch.where(flip[:, None, None, None], x.flip(-1), x)
    y = torch.where(flip[:, None, None], y.flip(-1), y)
    bright = (torch.rand(b, 1, 1, 1, generator=g) - 0.5) * 0.3
    contrast = 1 + (torch.rand(b, 1, 1, 1, generator=g) - 0.5) * 0.4
    rgb = (x[:, :3] * contrast + bright).clamp(-0.5, 0.5)
    return torch.cat([rgb, x[:, 3:]], 1), y


def _miou(conf: np.ndarray) -> float:
    inter = np.diag(conf).astype(np.float64)
    union = conf.sum(0) + conf.sum(1) - inter
    present = conf.sum(1) > 0
    return float(np.mean(inter[present] / np.maximum(union[present], 1)))


@torch.no_grad()
def seg_metrics(model: SegNet, views: Views, batch: int = 32, limit: int | None = None) -> dict:
    """Pixel accuracy and mean IoU (classes present in the labels) on the first ``limit`` views."""
    model.eval()
    conf = np.zeros((NUM_CLASSES, NUM_CLASSES), np.int64)
    ch = 5 if model.config.use_depth else 3
    n = len(views.x) if limit is None else min(limit, len(views.x))
    for i in range(0, n, batch):
        x = torch.from_numpy(views.x[i : min(i + batch, n), :ch].astype(np.float32))
        pred = model(x).argmax(1).numpy().ravel()
        conf += np.bincount(
            views.y[i : min(i + batch, n)].ravel().astype(np.int64) * NUM_CLASSES + pred,
            minlength=NUM_CLASSES**2,
        ).reshape(NUM_CLASSES, NUM_CLASSES)
    model.train()
    return {"pixel_accuracy": float(np.trace(conf) / conf.sum()), "miou": _miou(conf)}


def _lr(step: int, cfg: TrainConfig) -> float:
    if step < cfg.warmup:
        return cfg.lr * (step + 1) / cfg.warmup
    t = (step - cfg.warmup) / max(1, cfg.steps - cfg.warmup)
    return cfg.lr * 0.5 * (1 + np.cos(np.pi * min(1.0, t)))


def _atomic_save(obj, path: Path) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def train(
    train_views: Views,
    val_views: Views,
    val_items: list[dict],
    out: Path,
    model_cfg: SegNetConfig,
    cfg: TrainConfig,
    max_minutes: float | None = None,
    argv: list[str] | None = None,
    init: Path | None = None,
) -> dict:
    """Train (resuming from ``out/state.pt`` when present, else starting from the weights of
    the checkpoint ``init`` when given: a warm restart); returns the history document."""
    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(cfg.seed)
    model = SegNet(model_cfg, pretrained=model_cfg.backbone != "unet")
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    g = torch.Generator().manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    step, history, best = 0, [], -1.0
    state_path = out / "state.pt"
    if state_path.exists():
        st = torch.load(state_path, weights_only=False)
        model.load_state_dict(st["model"])
        opt.load_state_dict(st["opt"])
        g.set_state(st["torch_rng"])
        rng.bit_generator.state = st["np_rng"]
        step, history, best = st["step"], st["history"], st["best"]
        log.info("resumed at step %d (best val QA accuracy %.3f)", step, best)
    elif init is not None:
        from spnav_vlm.pointer_seg import load_checkpoint

        start, _ = load_checkpoint(init)
        if start.config != model_cfg:
            raise ValueError(f"--init {init} has architecture {start.config}, not {model_cfg}")
        model.load_state_dict(start.state_dict())
        log.info("initialised from %s", init)
    start_step = step
    weights = class_weights(train_views.y)
    ch = 5 if model_cfg.use_depth else 3
    n = len(train_views.x)
    t0 = time.perf_counter()
    model.train()
    losses = []
    while step < cfg.steps:
        idx = rng.integers(0, n, cfg.batch)
        xb, yb = train_views.x[idx, :ch], train_views.y[idx]
        if cfg.crop is not None and cfg.crop < xb.shape[-1]:
            c = cfg.crop
            off = crop_offsets(yb, c, rng, cfg.focus_crops)
            xb = np.stack([a[:, i : i + c, j : j + c] for a, (i, j) in zip(xb, off, strict=True)])
            yb = np.stack([a[i : i + c, j : j + c] for a, (i, j) in zip(yb, off, strict=True)])
        x = torch.from_numpy(xb.astype(np.float32))
        y = torch.from_numpy(yb.astype(np.int64))
        x, y = _augment(x, y, g)
        for group in opt.param_groups:
            group["lr"] = _lr(step, cfg)
        loss = F.cross_entropy(model(x), y, weight=weights)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
        step += 1
        if step % 20 == 0:
            log.info(
                "step %d loss %.3f (%.1f s/step over the run)",
                step,
                np.mean(losses[-20:]),
                (time.perf_counter() - t0) / max(1, step - start_step),
            )
        timed_out = max_minutes is not None and time.perf_counter() - t0 > 60 * max_minutes
        if step % cfg.eval_every == 0 or step == cfg.steps or timed_out:
            seg = seg_metrics(model, val_views, limit=cfg.eval_views)
            model.eval()
            qa = qa_accuracy(SegPointer(model=model), val_items, val_views)
            model.train()
            rec = {
                "step": step,
                "train_loss": float(np.mean(losses)),
                "minutes": (time.perf_counter() - t0) / 60,
                **seg,
                **{f"val_qa_{k}": v for k, v in qa.items()},
            }
            losses = []
            history.append(rec)
            log.info("%s", json.dumps(rec))
            if qa["accuracy"] > best:
                best = qa["accuracy"]
                save_checkpoint(
                    model,
                    out / "best",
                    {"train": dataclasses.asdict(cfg), "best": rec, "argv": argv or sys.argv},
                )
            _atomic_save(
                {
                    "model": model.state_dict(),
                    "opt": opt.state_dict(),
                    "torch_rng": g.get_state(),
                    "np_rng": rng.bit_generator.state,
                    "step": step,
                    "history": history,
                    "best": best,
                },
                state_path,
            )
            tmp = out / "metrics.json.tmp"
            tmp.write_text(json.dumps({"history": history, "best": best}, indent=2))
            os.replace(tmp, out / "metrics.json")
        if timed_out:
            log.info("stopped by --max-minutes at step %d", step)
            break
    return {"history": history, "best": best, "step": step}


def combine_stages(stage_dirs: list[str | Path]) -> dict:
    """One history from several stages' ``DIR/metrics.json`` (each a warm restart of the last).

    Steps are made cumulative; every row keeps its ``stage`` (1-based) and ``stage_step``.
    Returns ``{"history": [...], "stages": [{"stage", "run", "steps", "minutes"}, ...]}``, the
    checkpoint's ``metrics.json`` format.

    Raises:
      ValueError: no stage directories, or a stage with an empty history.
    """
    if not stage_dirs:
        raise ValueError("combine_stages needs at least one stage directory")
    hist, stages, offset = [], [], 0
    for i, d in enumerate(stage_dirs, 1):
        h = json.loads(Path(d, "metrics.json").read_text())["history"]
        if not h:
            raise ValueError(f"{d}/metrics.json has an empty history")
        for r in h:
            hist.append({**r, "stage": i, "stage_step": r["step"], "step": r["step"] + offset})
        stages.append(
            {"stage": i, "run": Path(d).name, "steps": h[-1]["step"], "minutes": h[-1]["minutes"]}
        )
        offset += h[-1]["step"]
    return {"history": hist, "stages": stages}


def plot_curve(metrics_json: Path, png: Path, reference: Path | None = None) -> None:
    """Val QA pointing accuracy and mIoU against steps, as a PNG; with ``reference`` (another
    ``metrics.json``) its val QA accuracy and mIoU are drawn behind, in grey."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    hist = json.loads(Path(metrics_json).read_text())["history"]
    steps = [h["step"] for h in hist]
    fig, ax = plt.subplots(figsize=(6, 3.6))
    if reference is not None:
        ref = json.loads(Path(reference).read_text())["history"]
        rs = [h["step"] for h in ref]
        ax.plot(
            rs,
            [h["val_qa_accuracy"] for h in ref],
            "o-",
            color="0.65",
            ms=3,
            label=f"val QA accuracy, {Path(reference).parent.name}",
        )
        ax.plot(rs, [h["miou"] for h in ref], "s-", color="0.8", ms=2, label="  its mIoU")
    ax.plot(steps, [h["val_qa_accuracy"] for h in hist], "o-", label="val QA pointing accuracy")
    ax.plot(steps, [h.get("val_qa_accuracy_object") for h in hist], "--", label="  object")
    ax.plot(steps, [h.get("val_qa_accuracy_area") for h in hist], ":", label="  area")
    ax.plot(steps, [h["miou"] for h in hist], "s-", ms=3, label="val segmentation mIoU")
    for prev, cur in zip(hist, hist[1:], strict=False):
        if cur.get("stage", 1) != prev.get("stage", 1):  # a warm restart (--init)
            ax.axvline(prev["step"], color="grey", lw=0.8, ls="--")
    ax.set_xlabel("training step (dashed: warm restarts)")
    ax.set_ylim(0, 1)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("seg-pointer training (val split)")
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)


class _CachedLogits(SegPointer):
    """The pointer with the network's logits memoised per frame (geometry tuning only)."""

    def __init__(self, model, geometry, memo: dict, members=()):
        super().__init__(model=model, geometry=geometry, members=members)
        self._memo = memo

    def logits(self, rgb, depth, height):
        key = (id(rgb), self.geometry.flip_average)
        if key not in self._memo:
            self._memo[key] = super().logits(rgb, depth, height)
        return self._memo[key]


def export_last(out: str | Path) -> Path:
    """Write a run's final weights (``out/state.pt``) as a checkpoint ``out/last`` beside
    ``out/best`` (whose config document it copies, with the final evaluation as ``"best"``), so
    that the final and the best-by-val weights can both be tuned and compared on val.

    Raises:
      FileNotFoundError: ``out`` has no ``state.pt`` or no ``best`` checkpoint.
    """
    from spnav_vlm.pointer_seg import load_checkpoint, save_checkpoint

    out = Path(out)
    if not (out / "state.pt").is_file():
        raise FileNotFoundError(f"{out} has no state.pt (not a training run's --out)")
    model, doc = load_checkpoint(out / "best")
    state = torch.load(out / "state.pt", map_location="cpu", weights_only=False)
    model.load_state_dict(state["model"])
    # The geometry and the confidence were fitted to the best weights: --tune refits them.
    fitted = ("model", "classes", "geometry", "geometry_search", "confidence")
    extra = {k: v for k, v in doc.items() if k not in fitted}
    extra["best"] = state["history"][-1] if state["history"] else {"step": state["step"]}
    return save_checkpoint(model, out / "last", extra)


def tune_geometry(ckpt: Path, val: Path, grid: dict[str, list]) -> dict:
    """Choose :class:`~spnav_vlm.pointer_seg.PointerGeometry` scalars on the val split's QA
    pairs (every combination of ``grid``; ties keep the earlier one) and store the best in
    ``ckpt/config.json`` under ``"geometry"`` (with the table of all), which
    :class:`~spnav_vlm.pointer_seg.SegPointer` then uses by default. Settings the checkpoint
    already has outside ``grid`` (``area_point``, ``area_margin_px``: chosen on val episodes,
    the QA pairs cannot tell where in an area a point lies) are kept and used while tuning."""
    import itertools

    from spnav_vlm.pointer_seg import PointerGeometry, load_checkpoint, load_members

    model, doc = load_checkpoint(ckpt)
    members = load_members(ckpt, doc)
    views = load_views(val, model.config.image_size, keep_frames=True)
    items = qa_items(val)
    memo: dict = {}
    table, best = [], None
    kept = {k: v for k, v in doc.get("geometry", {}).items() if k not in grid}
    for combo in itertools.product(*grid.values()):
        kw = {**kept, **dict(zip(grid, combo, strict=True))}
        acc = qa_accuracy(_CachedLogits(model, PointerGeometry(**kw), memo, members), items, views)
        table.append({**kw, **acc})
        log.info("geometry %s: %s", kw, acc)
        if best is None or acc["accuracy"] > best[1]["accuracy"]:
            best = (kw, acc)
    doc["geometry"] = best[0]
    doc["geometry_search"] = {"split": str(val), "pairs": len(items), "table": table}
    tmp = Path(ckpt) / "config.json.tmp"
    tmp.write_text(json.dumps(doc, indent=2))
    os.replace(tmp, Path(ckpt) / "config.json")
    return {"geometry": best[0], "val": best[1], "table": table}


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument(
        "--train", type=Path, nargs="+", default=None, help="one or more split directories"
    )
    p.add_argument("--val", type=Path, default=None, help="the val split (training, --tune)")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--image-size", type=int, default=128)
    p.add_argument("--widths", type=int, nargs="+", default=list(SegNetConfig().widths))
    p.add_argument("--no-depth", action="store_true", help="RGB only")
    p.add_argument("--backbone", default="unet", choices=("unet", "efficientnet-lite0"))
    p.add_argument("--crop", type=int, default=None, help="train on random crops of this side")
    p.add_argument(
        "--focus-crops",
        type=float,
        default=0.0,
        help="share of crops centred on a class drawn uniformly from those a view shows (0)",
    )
    p.add_argument("--steps", type=int, default=TrainConfig.steps)
    p.add_argument("--batch", type=int, default=TrainConfig.batch)
    p.add_argument("--lr", type=float, default=TrainConfig.lr)
    p.add_argument("--eval-every", type=int, default=TrainConfig.eval_every)
    p.add_argument("--eval-qa", type=int, default=TrainConfig.eval_qa)
    p.add_argument("--eval-views", type=int, default=None, help="val views for seg metrics")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--max-minutes", type=float, default=None)
    p.add_argument("--init", type=Path, default=None, help="start from this checkpoint's weights")
    p.add_argument("--plot", action="store_true", help="only plot OUT/metrics.json")
    p.add_argument(
        "--combine",
        type=Path,
        nargs="+",
        default=None,
        help="only join these stage directories' histories into OUT/metrics.json and plot it",
    )
    p.add_argument(
        "--reference", type=Path, default=None, help="a metrics.json drawn behind the plot"
    )
    p.add_argument(
        "--tune", action="store_true", help="only choose the geometry of OUT/CKPT on --val"
    )
    p.add_argument(
        "--tune-ckpt", default="best", help="the checkpoint under OUT that --tune tunes (best)"
    )
    p.add_argument(
        "--export-last",
        action="store_true",
        help="only write OUT/last from OUT/state.pt (the final weights, beside OUT/best)",
    )
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")
    torch.set_num_threads(args.threads)
    if args.combine:
        args.out.mkdir(parents=True, exist_ok=True)
        doc = combine_stages(args.combine)
        tmp = args.out / "metrics.json.tmp"
        tmp.write_text(json.dumps(doc, indent=2))
        os.replace(tmp, args.out / "metrics.json")
        log.info("stages: %s", json.dumps(doc["stages"]))
    if args.plot or args.combine:
        plot_curve(args.out / "metrics.json", args.out / "training_curve.png", args.reference)
        return 0
    if args.export_last:
        log.info("wrote %s", export_last(args.out))
        return 0
    if args.val is None or (args.train is None and not args.tune):
        p.error("--val is needed to tune, and --train and --val to train")
    if args.tune:
        grid = {
            "class_threshold": [1.0, 0.5, 0.25],
            "min_pixels": [12, 40],
            "fallback_threshold": [1.0, 0.1, 0.05, 0.03, 0.02, 0.01],
            "flip_average": [False, True],
        }
        res = tune_geometry(args.out / args.tune_ckpt, args.val, grid)
        log.info("chosen: %s", json.dumps({"geometry": res["geometry"], "val": res["val"]}))
        return 0
    mcfg = SegNetConfig(args.image_size, tuple(args.widths), not args.no_depth, args.backbone)
    cfg = TrainConfig(
        steps=args.steps,
        batch=args.batch,
        lr=args.lr,
        eval_every=args.eval_every,
        eval_qa=args.eval_qa,
        seed=args.seed,
        crop=args.crop,
        eval_views=args.eval_views,
        focus_crops=args.focus_crops,
    )
    t0 = time.perf_counter()
    tv = concat_views([load_views(d, mcfg.image_size) for d in args.train])
    vv = load_views(args.val, mcfg.image_size, keep_frames=True)
    items = qa_items(args.val, args.eval_qa)
    log.info(
        "loaded %d train / %d val views, %d val QA pairs in %.0f s",
        len(tv.x),
        len(vv.x),
        len(items),
        time.perf_counter() - t0,
    )
    train(
        tv,
        vv,
        items,
        args.out,
        mcfg,
        cfg,
        args.max_minutes,
        ["pointer_seg_train", *argv],
        args.init,
    )
    plot_curve(args.out / "metrics.json", args.out / "training_curve.png")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
