"""Issue 20's figures: NaviPoint-lite's "goal in view" calibration and the exploration table.

    # 1. calibration on val: visible-goal start frames (label: the peak lies on the goal) and
    #    hidden-goal start frames (label 0); a 2-fold out-of-fold reliability diagram, the
    #    logistic fit on all of val, and the threshold that maximises balanced accuracy
    python bench/explore_results.py calibrate --visible DIR --hidden DIR --out docs/figures/x
    # 2. one row of the table: an agent on a dataset (results JSON per episode + summary)
    python bench/explore_results.py run --data DIR --agent explore --pointer navipoint-lite \
        --out OUT.json [--threshold T] [--max-steps N]

The table rows follow /work/shared/EVALUATION.md: NE, PL, SPL (L = the episode's A* geodesic
distance on the 0.25 m nav grid), SR (Done within 1.0 m; 95% Wilson interval), per SpON, per
SpAN and their mean ("Average"), plus "found": the share of episodes whose goal point handed to
Map-to-Action (the first-frame point for point-once agents) lies within 1.0 m of the true goal.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import time
from pathlib import Path

import numpy as np


def _wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    if n == 0:
        return (0.0, 0.0)
    p = k / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return (c - h, c + h)


def _frames(data: str):
    """(image rgb, goal description, target mask) of every episode's start frame."""
    from PIL import Image

    from spnav_jax.data import qa as qa_mod
    from spnav_jax.data.io import load_episodes

    eps = load_episodes(data)
    masks = qa_mod.target_masks(data)
    for e in eps:
        rgb = np.asarray(Image.open(Path(data) / e.image).convert("RGB"))
        yield e, rgb, np.asarray(masks[e.episode_id], bool)


def _reliability_plot(rows, ece: float, label: str, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(4, 4))
    xs = [r["mean_confidence"] for r in rows if r["n"]]
    ys = [r["frequency"] for r in rows if r["n"]]
    ax.plot([0, 1], [0, 1], "k--", lw=1)
    ax.plot(xs, ys, "o-", label=f"{label} (ECE {ece:.3f})")
    for r in rows:
        if r["n"]:
            ax.annotate(str(r["n"]), (r["mean_confidence"], r["frequency"]), fontsize=7)
    ax.set_xlabel("calibrated confidence (out of fold)")
    ax.set_ylabel("frequency: goal in view and pointed on it")
    ax.set_title("val: visible + hidden start frames", fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def _on_mask(res, mask: np.ndarray) -> bool:
    if not res.ok:
        return False
    u, v = res.points_uv[0]
    return bool(mask[min(int(v), mask.shape[0] - 1), min(int(u), mask.shape[1] - 1)])


def cmd_calibrate(args) -> int:
    if args.pointer == "seg-pointer":
        return _calibrate_seg(args)
    from spnav_jax.eval import calibration as cal
    from spnav_vlm.navipoint_lite import NaviPointLitePointer

    ptr = NaviPointLitePointer()
    mass, label = [], []
    for data, visible in ((args.visible, True), (args.hidden, False)):
        for e, rgb, mask in _frames(data):
            goal = e.goal_description()
            mass.append(ptr.raw_confidence(rgb, goal))
            label.append(visible and _on_mask(ptr(rgb, goal), mask))
    m = np.clip(np.asarray(mass), 1e-6, 1 - 1e-6)
    x, y = np.log(m / (1 - m)), np.asarray(label, float)
    n = len(x)
    ridge = 1e-3 / n  # a ridge of 1e-3 on the summed log-likelihood
    oof = cal.out_of_fold(x, y, folds=2, ridge=ridge)
    w, b = cal.fit_logistic(x, y, ridge=ridge)
    conf = cal.predict(x, w, b)
    best_t, best_ba = cal.balanced_threshold(conf, y, np.linspace(0.05, 0.95, 91))
    # the same on the raw peak mass (what the pointer reports with the identity calibration)
    raw_t, raw_ba = cal.balanced_threshold(m, y, np.linspace(0.02, 0.98, 97))
    rows = cal.reliability(oof, y)
    ece = cal.expected_calibration_error(rows)
    out = {
        "frames": n,
        "positives": int(y.sum()),
        "scale": float(w[0]),
        "bias": b,
        "threshold": best_t,
        "balanced_accuracy": best_ba,
        "ece_out_of_fold": ece,
        "auc_raw_mass": cal.auc(m, y),
        "threshold_raw_mass": raw_t,
        "balanced_accuracy_raw_mass": raw_ba,
        "visible_on_goal": int(y.sum()),
        "mean_raw_mass_positive": float(m[y == 1].mean()) if (y == 1).any() else None,
        "mean_raw_mass_negative": float(m[y == 0].mean()) if (y == 0).any() else None,
        "reliability_out_of_fold": rows,
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out + ".json").write_text(json.dumps(out, indent=2) + "\n")
    _reliability_plot(rows, ece, "NaviPoint-lite", args.out + ".png")
    print(json.dumps({k: v for k, v in out.items() if k != "reliability_out_of_fold"}, indent=2))
    return 0


def _start_frames(data: str):
    """(episode, rgb, depth, target mask) of every episode's start pose, rendered by the
    simulator at the runner's camera (the frame the agent's pointer sees first)."""
    from spnav_jax.data import qa as qa_mod
    from spnav_jax.data.io import load_episodes
    from spnav_jax.eval import runner
    from spnav_jax.geometry import Pose2D
    from spnav_jax.sim import env as sim_env
    from spnav_jax.sim.scene import generate_scene

    cam = runner.RunConfig().camera
    ecfg = sim_env.EnvConfig(camera=cam)
    masks = qa_mod.target_masks(data)
    scenes: dict = {}
    for e in load_episodes(data):
        if e.scene_seed not in scenes:
            scenes = {e.scene_seed: generate_scene(e.scene_seed)}
        pose = Pose2D.create(e.start_x, e.start_z, e.start_theta)
        _, obs = sim_env.reset(scenes[e.scene_seed].arrays, pose, ecfg)
        yield e, np.asarray(obs.rgb), np.asarray(obs.depth), np.asarray(masks[e.episode_id], bool)


def _calibrate_seg(args) -> int:
    """The seg-pointer's evidence -> "goal in view" logistic fit on val start frames, with the
    goal from the rule reasoner (as in an episode); optionally stored in its checkpoint."""
    import os

    from spnav_jax.eval import calibration as cal
    from spnav_jax.eval import runner
    from spnav_jax.eval.pointers import PointerContext
    from spnav_vlm import pointer_seg as ps
    from spnav_vlm.reasoners import RuleReasoner

    ptr = ps.SegPointer(args.checkpoint, calibration=None)
    reasoner = RuleReasoner()
    cam = runner.RunConfig().camera
    feats, label, found, raw, kinds = [], [], [], [], []
    for data, visible in ((args.visible, True), (args.hidden, False)):
        for e, rgb, depth, mask in _start_frames(data):
            pose = (e.start_x, e.start_z, e.start_theta)
            ctx = PointerContext(seg=np.zeros(0), depth=depth, pose=pose, camera=cam, objects=())
            res, ev = ptr.point_with_evidence(rgb, reasoner(e.instruction), context=ctx)
            found.append(ev is not None)
            feats.append(ev if ev is not None else np.zeros(len(ps.EVIDENCE_FEATURES)))
            label.append(visible and _on_mask(res, mask))
            raw.append(res.confidence)
            kinds.append(e.kind)
    x, y = np.asarray(feats), np.asarray(label, float)
    ok, raw = np.asarray(found), np.asarray(raw)
    # Fit on the frames where the pointer points (a failed answer is confidence 0 anyway).
    w, b = cal.fit_logistic(x[ok], y[ok], ridge=args.ridge)
    conf = np.where(ok, cal.predict(x, w, b), 0.0)
    oof = np.zeros(len(y))
    oof[ok] = cal.out_of_fold(x[ok], y[ok], folds=2, ridge=args.ridge)
    rows = cal.reliability(oof, y)
    ece = cal.expected_calibration_error(rows)
    rows_raw = cal.reliability(raw, y)
    thr, ba = cal.balanced_threshold(conf, y, np.linspace(0.05, 0.95, 91))
    thr_oof, ba_oof = cal.balanced_threshold(oof, y, np.linspace(0.05, 0.95, 91))
    hand_over = conf >= thr
    out = {
        "pointer": "seg-pointer",
        "checkpoint": str(args.checkpoint or ps.default_checkpoint_dir()),
        "visible": str(args.visible),
        "hidden": str(args.hidden),
        "frames": int(len(y)),
        "pointed": int(ok.sum()),
        "positives": int(y.sum()),
        "features": list(ps.EVIDENCE_FEATURES),
        "weights": [float(v) for v in w],
        "bias": b,
        "ridge": args.ridge,
        "threshold": thr,
        "balanced_accuracy": ba,
        "threshold_out_of_fold": thr_oof,
        "balanced_accuracy_out_of_fold": ba_oof,
        "hand_over_rate": float(hand_over.mean()),
        "precision_at_threshold": float(y[hand_over].mean()) if hand_over.any() else None,
        "auc_calibrated_out_of_fold": cal.auc(oof, y),
        "auc_uncalibrated": cal.auc(raw, y),
        "ece_out_of_fold": ece,
        "ece_uncalibrated": cal.expected_calibration_error(rows_raw),
        "reliability_out_of_fold": rows,
        "reliability_uncalibrated": rows_raw,
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out + ".json").write_text(json.dumps(out, indent=2) + "\n")
    _reliability_plot(rows, ece, "seg-pointer", args.out + ".png")
    if args.write_checkpoint:
        cfg_path = Path(args.checkpoint or ps.default_checkpoint_dir()) / "config.json"
        doc = json.loads(cfg_path.read_text())
        doc["confidence"] = {
            "features": list(ps.EVIDENCE_FEATURES),
            "weights": out["weights"],
            "bias": b,
            "threshold": thr,
            "fitted_on": {"visible": str(args.visible), "hidden": str(args.hidden)},
            "command": "python bench/explore_results.py calibrate --pointer seg-pointer "
            f"--visible {args.visible} --hidden {args.hidden} --out {args.out} "
            "--write-checkpoint",
        }
        tmp = cfg_path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(doc, indent=2))
        os.replace(tmp, cfg_path)
    skip = ("reliability_out_of_fold", "reliability_uncalibrated")
    print(json.dumps({k: v for k, v in out.items() if k not in skip}, indent=2))
    return 0


def _pointer(name: str, scale: float | None, bias: float | None):
    from spnav_jax.eval import pointers

    if name == "oracle":
        return pointers.OraclePointer()
    if name == "parsed-oracle":
        return pointers.ParsedOraclePointer()
    if name == "seg-pointer":  # its checkpoint's val-fitted calibration, when it has one
        from spnav_vlm.pointer_seg import SegPointer

        return SegPointer()
    if name == "seg-pointer-uncalibrated":  # the mask's share of a sighting's 60 pixels
        from spnav_vlm.pointer_seg import SegPointer

        return SegPointer(calibration=None)
    from spnav_vlm.navipoint_lite import NaviPointLitePointer

    kw = {}
    if scale is not None:
        kw = {"confidence_scale": scale, "confidence_bias": bias}
    return NaviPointLitePointer(**kw)


def cmd_run(args) -> int:
    from spnav_jax.data.io import load_episodes
    from spnav_jax.eval import agents, runner

    eps = load_episodes(args.data)
    if args.limit:
        eps = eps[: args.limit]
    spec = agents.agent_spec(args.agent)
    from spnav_vlm import registry

    reasoner = registry.make_reasoner("rule")
    ptr = _pointer(args.pointer, args.scale, args.bias)
    # the hand-over threshold: given, else the pointer's val-chosen one, else the explorer's
    spec = agents.with_pointer_threshold(spec, ptr)
    if args.threshold is not None and hasattr(spec.navigator, "confidence_threshold"):
        spec = dataclasses.replace(
            spec,
            navigator=dataclasses.replace(spec.navigator, confidence_threshold=args.threshold),
        )
    cfg = runner.RunConfig(batch_size=args.batch, max_steps=args.max_steps, map_size=args.map_size)
    logger = None
    if args.record:
        from spnav_jax.core.vocab import CATEGORIES
        from spnav_jax.viz import RerunLogger

        logger = RerunLogger(args.record, list(CATEGORIES), cfg.camera, runner.map_config(cfg))
    t0 = time.time()
    res = runner.run_episodes(
        eps,
        spec,
        reasoner,
        ptr,
        cfg,
        logger=logger,
        log_episode=(lambda i: i < args.record_n) if logger else None,
    )
    if logger is not None:
        logger.close()
    wall = time.time() - t0
    per = []
    for e, r in zip(eps, res, strict=True):
        m = r.metrics
        if r.repoints:
            handed = [p for p in r.repoints if p.searching is False]
            gxz = handed[0].goal_xz if handed else None
            if not handed and all(p.searching is None for p in r.repoints) and r.repoints:
                gxz = next((p.goal_xz for p in reversed(r.repoints) if p.goal_xz), None)
        else:
            gxz = r.goal_xz
        found = gxz is not None and math.hypot(gxz[0] - e.goal_x, gxz[1] - e.goal_z) <= 1.0
        per.append(
            {
                "episode_id": e.episode_id,
                "task": m.task,
                "ne": m.ne,
                "pl": m.pl,
                "spl": m.spl,
                "success": bool(m.success),
                "found": bool(found),
                "found_step": r.found_step,
                "steps": m.steps,
            }
        )
    summary = {"agent": spec.name, "pointer": args.pointer, "data": args.data, "wall_s": wall}
    for task in ("SpON", "SpAN"):
        rows = [p for p in per if p["task"] == task]
        k = sum(p["success"] for p in rows)
        summary[task] = {
            "n": len(rows),
            **{
                key: float(np.mean([p[key] for p in rows])) if rows else None
                for key in ("ne", "pl", "spl", "success", "found")
            },
            "sr_wilson95": _wilson(k, len(rows)),
        }
    summary["Average"] = {
        key: float(np.mean([summary[t][key] for t in ("SpON", "SpAN") if summary[t]["n"]]))
        for key in ("ne", "pl", "spl", "success", "found")
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    summary["confidence_threshold"] = getattr(spec.navigator, "confidence_threshold", None)
    Path(args.out).write_text(json.dumps({"summary": summary, "episodes": per}, indent=2) + "\n")
    print(json.dumps(summary))
    return 0


def cmd_table(args) -> int:
    """A markdown table of ``run`` outputs: ``--row "label=FILE.json"`` in order."""
    head = (
        "| row | N (SpON / SpAN) | NE | PL | SPL | SR [95% CI] | SR SpON | SR SpAN | found |\n"
        "|-----|-----------------|----|----|-----|-------------|---------|---------|-------|"
    )
    lines = [head]
    for spec in args.row:
        label, path = spec.split("=", 1)
        s = json.loads(Path(path).read_text())["summary"]
        on, an, av = s["SpON"], s["SpAN"], s["Average"]
        n = on["n"] + an["n"]
        k = round(on["success"] * on["n"] + an["success"] * an["n"])
        lo, hi = (max(0.0, v) for v in _wilson(k, n))
        lines.append(
            f"| {label} | {on['n']} / {an['n']} | {av['ne']:.2f} | {av['pl']:.2f} | "
            f"{av['spl']:.3f} | {av['success']:.3f} [{lo:.2f}, {hi:.2f}] | {on['success']:.3f} | "
            f"{an['success']:.3f} | {av['found']:.3f} |"
        )
    print("\n".join(lines))
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    sub = ap.add_subparsers(required=True)
    c = sub.add_parser("calibrate")
    c.add_argument("--visible", required=True)
    c.add_argument("--hidden", required=True)
    c.add_argument("--out", required=True, help="path stem: writes STEM.png and STEM.json")
    c.add_argument("--pointer", choices=("navipoint-lite", "seg-pointer"), default="navipoint-lite")
    c.add_argument("--checkpoint", default=None, help="seg-pointer checkpoint (default: committed)")
    c.add_argument("--ridge", type=float, default=1e-2, help="seg-pointer fit's ridge")
    c.add_argument(
        "--write-checkpoint",
        action="store_true",
        help="seg-pointer: store the fit and threshold in the checkpoint's config.json",
    )
    c.set_defaults(func=cmd_calibrate)
    r = sub.add_parser("run")
    r.add_argument("--data", required=True)
    r.add_argument("--agent", required=True)
    r.add_argument("--pointer", default="navipoint-lite")
    r.add_argument("--threshold", type=float, default=None)
    r.add_argument("--scale", type=float, default=None)
    r.add_argument("--bias", type=float, default=None)
    r.add_argument("--max-steps", type=int, default=200)
    r.add_argument("--map-size", type=int, default=320)
    r.add_argument("--batch", type=int, default=16)
    r.add_argument("--limit", type=int, default=0)
    r.add_argument("--record", default=None, help="rerun .rrd file")
    r.add_argument("--record-n", type=int, default=2)
    r.add_argument("--out", required=True)
    r.set_defaults(func=cmd_run)
    t = sub.add_parser("table")
    t.add_argument("--row", action="append", required=True, help="LABEL=run-output.json")
    t.set_defaults(func=cmd_table)
    args = ap.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    raise SystemExit(main())
