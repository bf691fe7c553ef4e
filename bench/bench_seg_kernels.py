"""The seg-pointer's per-frame kernels against the plain numpy / torch calls they replace.

    python bench/bench_seg_kernels.py [--repeats 30] [--out FILE.json]

One torch thread (the latency budget's), the committed checkpoint, one 256 x 256 frame's
shapes (130 classes at 128 x 128). Each row times the reference and ours in the same run,
alternating, checks that they agree (bit for bit, or to float rounding where stated), and
prints the ratio:

- ``channel_argmax`` against ``logits.argmax(0)`` (numpy);
- ``class_probability`` at the geometry's fallback floor (0.02) against the whole map's softmax,
  for a class the argmax shows nowhere (where the floor is used);
- ``upsample_cat`` against ``torch.cat([F.interpolate(nearest), skip])`` at each decoder level;
- the mirrored average: the head once on the mean features against the mean of two heads;
- the whole ``SegPointer.logits`` (network + mirrored average) and the reference path
  (``F.interpolate`` + ``torch.cat`` in the decoder, two heads).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import numpy as np
import torch
import torch.nn.functional as F

from spnav_vlm import pointer_seg as ps


def _timed(fn, repeats: int) -> float:
    """Median seconds of ``fn()`` over ``repeats`` calls (after one warm-up)."""
    fn()
    out = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t)
    return float(np.median(out))


def _pair(name: str, ref, ours, repeats: int, rows: list) -> None:
    t_ref, t_ours = [], []
    for _ in range(3):  # alternate, so a change in load hits both
        t_ref.append(_timed(ref, repeats))
        t_ours.append(_timed(ours, repeats))
    r, o = float(np.median(t_ref)), float(np.median(t_ours))
    rows.append({"kernel": name, "reference_ms": 1e3 * r, "ours_ms": 1e3 * o, "ratio": r / o})
    print(f"{name:44s} reference {1e3 * r:7.2f} ms  ours {1e3 * o:7.2f} ms  ratio {r / o:5.2f}x")


def _reference_features(model: ps.SegNet, x: torch.Tensor) -> torch.Tensor:
    """The U-Net decoder as it was: interpolation, then concatenation."""
    skips = [model.stem(x)]
    for d in model.down:
        skips.append(d(skips[-1]))
    y = skips.pop()
    for up in reversed(model.up):
        s = skips.pop()
        y = up(torch.cat([F.interpolate(y, size=s.shape[-2:], mode="nearest"), s], 1))
    return y


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=30)
    p.add_argument("--out", default=None, help="write the rows as JSON here")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    ptr = ps.SegPointer()
    model = ptr.model.eval()
    size = model.config.image_size
    rng = np.random.default_rng(0)
    x = torch.from_numpy(rng.normal(size=(1, 5, size, size)).astype(np.float32))
    rows: list = []
    with torch.inference_mode():
        logits = model(x)[0].numpy()
        assert np.array_equal(ps.channel_argmax(logits), logits.argmax(0))
        _pair(
            "channel_argmax vs ndarray.argmax(0)",
            lambda: logits.argmax(0),
            lambda: ps.channel_argmax(logits),
            args.repeats,
            rows,
        )
        # The floor's use: a class the argmax shows nowhere (the fallback's second look); of
        # those, the one with the most pixels that could reach the floor (the costliest).
        shown = np.bincount(logits.argmax(0).ravel(), minlength=logits.shape[0]) > 0
        reach = (logits - logits.max(0) >= np.log(0.02)).sum((1, 2))
        cid = int(np.argmax(np.where(shown, -1, reach)))
        full = torch.softmax(torch.from_numpy(logits), 0)[cid].numpy()
        got = ps.class_probability(logits, cid, 0.02)
        keep = full >= 0.02
        assert np.allclose(got[keep], full[keep], rtol=1e-5) and np.all(got[~keep] < 0.02 + 1e-6)

        def softmax_map():
            top = logits.max(0)
            return np.exp(logits[cid] - top) / np.exp(logits - top).sum(0)

        _pair(
            "class_probability(floor 0.02) vs softmax map",
            softmax_map,
            lambda: ps.class_probability(logits, cid, 0.02),
            args.repeats,
            rows,
        )
        xx = torch.cat([x, x.flip(-1)])
        skips = [model.stem(xx)]
        for d in model.down:
            skips.append(d(skips[-1]))
        for i in range(len(skips) - 1, 0, -1):
            y, s = skips[i], skips[i - 1]
            ref = torch.cat([F.interpolate(y, size=s.shape[-2:], mode="nearest"), s], 1)
            assert torch.equal(ps.upsample_cat(y, s), ref)
            _pair(
                f"upsample_cat {tuple(y.shape[1:])} + {s.shape[1]} ch",
                lambda y=y, s=s: torch.cat(
                    [F.interpolate(y, size=s.shape[-2:], mode="nearest"), s], 1
                ),
                lambda y=y, s=s: ps.upsample_cat(y, s),
                args.repeats,
                rows,
            )
        feats = model.features(xx)

        def two_heads():
            out = model.head(feats)
            return 0.5 * (out[0] + out[1].flip(-1))

        def one_head():
            return model.head(0.5 * (feats[:1] + feats[1:].flip(-1)))[0]

        assert torch.allclose(two_heads(), one_head(), atol=1e-4)
        _pair("mirrored mean: one head vs two", two_heads, one_head, args.repeats, rows)

        def reference_logits():
            f = _reference_features(model, xx)
            out = model.head(f)
            return (0.5 * (out[0] + out[1].flip(-1))).numpy()

        def our_logits():
            f = model.features(xx)
            return model.head(0.5 * (f[:1] + f[1:].flip(-1)))[0].numpy()

        assert np.allclose(reference_logits(), our_logits(), atol=1e-4)
        _pair("network + mirrored mean (logits)", reference_logits, our_logits, args.repeats, rows)
    load = os.getloadavg()[0]
    print(f"{time.strftime('%a %b %d %Y %H:%M UTC', time.gmtime())}; {platform.machine()}, ")
    print(f"{os.cpu_count()} cores, load {load:.2f}; torch {torch.__version__}, 1 thread")
    if args.out:
        with open(args.out, "w") as f:
            json.dump({"rows": rows, "load": load, "date": time.ctime()}, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
