"""Supervised fine-tuning of NaviPoint (Qwen2.5-VL) on the dataset's QA conversations.

``python -m spnav_vlm.train --data DIR --model PATH --out DIR``

``DIR/qa.jsonl`` holds one conversation per line (written by ``spnav_jax.data.qa``)::

    {"id": str, "image": "images/....png", "kind": "object" | "area", "goal_text": str,
     "conversations": [{"from": "human", "value": "<image>\\n<question>"},
                       {"from": "gpt", "value": "[(0.42, 0.61), ...]"}]}

Each example is chat-formatted as Qwen2.5-VL expects (:func:`spnav_vlm.navipoint.chat_prompt`);
the loss is the token cross-entropy on the answer only (eq. 6 of the paper; the closing
``<|im_end|>`` counts as an answer token so the model learns to stop), averaged over the answer
tokens of one effective batch. AdamW at 1e-5 with an effective batch of 32 by gradient accumulation
(the paper: 4 per GPU x 2 steps x 4 GPUs; here ``micro_batch`` x ``accumulation`` on one device).

Checkpoints are ``OUT/checkpoint-<step>/`` (``save_pretrained`` model, tokenizer and image
processor, plus ``optimizer.pt`` and ``trainer_state.json``); ``--resume`` continues from the latest
one with the same data order; the last one is also copied to ``OUT/final/``. An epoch is
``len(data) // effective_batch`` optimizer steps (the remainder waits for the next epoch's
shuffle); a dataset smaller than one effective batch is cycled.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import shutil
from pathlib import Path
from typing import Any

import numpy as np

log = logging.getLogger(__name__)

__all__ = ["TrainConfig", "load_conversations", "latest_checkpoint", "train"]


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Fine-tuning settings (defaults: the paper's).

    Attributes:
      data: dataset directory with ``qa.jsonl`` and the images it names.
      model: local Qwen2.5-VL checkpoint to start from.
      out: output directory for checkpoints.
      lr: AdamW learning rate. weight_decay: AdamW weight decay.
      effective_batch: examples per optimizer step; micro_batch: examples per forward pass
        (``effective_batch`` must be a multiple of it).
      epochs: passes over the data; max_steps: stop after this many optimizer steps (None: epochs).
      save_every: optimizer steps between checkpoints (the last step is always saved).
      seed: data order and any randomness. device / dtype: torch placement.
      min_pixels / max_pixels: image area bounds for the image processor (None: the model's).
      freeze_vision: train only the language model and the merger.
      resume: continue from the latest checkpoint in ``out``.
      max_grad_norm: gradient clipping (None: off).
      progress: show a tqdm bar.
    """

    data: str
    model: str
    out: str
    lr: float = 1e-5
    weight_decay: float = 0.0
    effective_batch: int = 32
    micro_batch: int = 4
    epochs: int = 1
    max_steps: int | None = None
    save_every: int = 500
    seed: int = 0
    device: str = "cpu"
    dtype: str = "auto"
    min_pixels: int | None = None
    max_pixels: int | None = None
    freeze_vision: bool = False
    resume: bool = False
    max_grad_norm: float | None = 1.0
    progress: bool = True

    def __post_init__(self) -> None:
        if self.micro_batch < 1 or self.effective_batch < 1:
            raise ValueError(
                f"batch sizes must be >= 1, got micro_batch={self.micro_batch}, "
                f"effective_batch={self.effective_batch}"
            )
        if self.effective_batch % self.micro_batch:
            raise ValueError(
                f"effective_batch {self.effective_batch} is not a multiple of micro_batch "
                f"{self.micro_batch}"
            )
        if not self.lr > 0:
            raise ValueError(f"lr must be positive, got {self.lr}")
        if self.epochs < 1:
            raise ValueError(f"epochs must be >= 1, got {self.epochs}")

    @property
    def accumulation(self) -> int:
        return self.effective_batch // self.micro_batch


def load_conversations(data_dir: str | Path) -> list[dict]:
    """The QA conversations of ``data_dir/qa.jsonl`` as ``{"id", "image" (abs path), "question",
    "answer"}``; raises ValueError naming the first bad line."""
    root = Path(data_dir)
    path = root / "qa.jsonl"
    if not path.exists():
        raise FileNotFoundError(f"no qa.jsonl in {root}")
    out = []
    with open(path, encoding="utf-8") as fh:
        for n, line in enumerate(fh, 1):
            if not line.strip():
                continue
            try:
                rec = json.loads(line)
                conv = rec["conversations"]
                human = next(c["value"] for c in conv if c["from"] == "human")
                gpt = next(c["value"] for c in conv if c["from"] == "gpt")
                image = root / rec["image"]
            except (json.JSONDecodeError, KeyError, StopIteration, TypeError) as e:
                raise ValueError(f"{path}:{n}: not a QA conversation ({e!r})") from None
            if not image.exists():
                raise FileNotFoundError(f"{path}:{n}: image {image} does not exist")
            out.append(
                {"id": str(rec.get("id", n)), "image": str(image), "question": human, "answer": gpt}
            )
    if not out:
        raise ValueError(f"{path} holds no conversations")
    return out


def latest_checkpoint(out_dir: str | Path) -> Path | None:
    """The ``checkpoint-<step>`` directory with the highest step that has a trainer state."""
    best, best_step = None, -1
    for p in Path(out_dir).glob("checkpoint-*"):
        try:
            step = int(p.name.split("-", 1)[1])
        except ValueError:
            continue
        if (p / "trainer_state.json").exists() and step > best_step:
            best, best_step = p, step
    return best


def _epoch_order(n: int, seed: int, epoch: int) -> np.ndarray:
    return np.random.default_rng([seed, epoch]).permutation(n)


def _load_image(path: str) -> np.ndarray:
    from PIL import Image

    with Image.open(path) as im:
        return np.asarray(im.convert("RGB"))


def _save(model, tokenizer, image_processor, optimizer, state: dict, path: Path) -> None:
    import torch

    tmp = path.with_name(path.name + ".tmp")
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    model.save_pretrained(str(tmp))
    tokenizer.save_pretrained(str(tmp))
    image_processor.save_pretrained(str(tmp))
    torch.save(optimizer.state_dict(), tmp / "optimizer.pt")
    (tmp / "trainer_state.json").write_text(json.dumps(state, indent=2))
    if path.exists():
        shutil.rmtree(path)
    tmp.rename(path)  # a checkpoint appears only once complete


def train(cfg: TrainConfig) -> dict[str, Any]:
    """Fine-tune; returns ``{"step", "losses" (per optimizer step), "checkpoint"}``."""
    import torch
    from transformers import AutoTokenizer, Qwen2_5_VLForConditionalGeneration

    from spnav_vlm.navipoint import build_inputs, load_image_processor, resolve_dtype

    records = load_conversations(cfg.data)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    start = latest_checkpoint(out) if cfg.resume else None
    src = str(start) if start is not None else cfg.model
    if not Path(src).is_dir():
        raise FileNotFoundError(f"model directory not found: {src}")
    torch.manual_seed(cfg.seed)
    dtype = resolve_dtype(cfg.dtype, cfg.device)
    tokenizer = AutoTokenizer.from_pretrained(src)
    image_processor = load_image_processor(src, cfg.min_pixels, cfg.max_pixels)
    model = Qwen2_5_VLForConditionalGeneration.from_pretrained(src, dtype=dtype).to(cfg.device)
    if cfg.freeze_vision:
        for name, p in model.named_parameters():
            if ".visual." in f".{name}" and ".merger." not in name:
                p.requires_grad_(False)
    params = [p for p in model.parameters() if p.requires_grad]
    optimizer = torch.optim.AdamW(params, lr=cfg.lr, weight_decay=cfg.weight_decay)
    step, losses = 0, []
    if start is not None:
        state = json.loads((start / "trainer_state.json").read_text())
        optimizer.load_state_dict(torch.load(start / "optimizer.pt", weights_only=True))
        step, losses = int(state["step"]), list(state["losses"])
        log.info("resuming from %s at step %d", start, step)
    n = len(records)
    steps_per_epoch = max(1, n // cfg.effective_batch) if n >= cfg.effective_batch else 1
    total = cfg.max_steps if cfg.max_steps is not None else steps_per_epoch * cfg.epochs
    bar = None
    if cfg.progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=total, initial=step, desc="navipoint sft", unit="step")
    model.train()
    last_ckpt = start
    while step < total:
        epoch, within = divmod(step, steps_per_epoch)
        order = _epoch_order(n, cfg.seed, epoch)
        idx = [order[(within * cfg.effective_batch + k) % n] for k in range(cfg.effective_batch)]
        batch = [records[i] for i in idx]
        micro = [batch[k : k + cfg.micro_batch] for k in range(0, len(batch), cfg.micro_batch)]
        # normalise by the answer tokens of the whole effective batch: eq. 6 summed, then averaged
        encoded = [
            build_inputs(
                tokenizer,
                image_processor,
                [_load_image(r["image"]) for r in mb],
                [r["question"] for r in mb],
                [r["answer"] for r in mb],
            )
            for mb in micro
        ]
        n_tokens = sum(int((x.labels[:, 1:] != -100).sum()) for x in encoded)
        optimizer.zero_grad(set_to_none=True)
        total_loss = 0.0
        for x in encoded:
            x = x.to(cfg.device, dtype)
            logits = model(**{k: v for k, v in x.model_kwargs().items() if k != "labels"}).logits
            shift_logits = logits[:, :-1].float()
            shift_labels = x.labels[:, 1:]
            loss_sum = torch.nn.functional.cross_entropy(
                shift_logits.reshape(-1, shift_logits.shape[-1]),
                shift_labels.reshape(-1),
                ignore_index=-100,
                reduction="sum",
            )
            (loss_sum / max(n_tokens, 1)).backward()
            total_loss += float(loss_sum.detach())
        if cfg.max_grad_norm is not None:
            torch.nn.utils.clip_grad_norm_(params, cfg.max_grad_norm)
        optimizer.step()
        step += 1
        loss_value = total_loss / max(n_tokens, 1)
        if not math.isfinite(loss_value):
            raise FloatingPointError(f"loss is {loss_value} at step {step}")
        losses.append(loss_value)
        if bar is not None:
            bar.update(1)
            bar.set_postfix(loss=f"{loss_value:.4f}")
        if step % cfg.save_every == 0 or step == total:
            last_ckpt = out / f"checkpoint-{step}"
            state = {"step": step, "losses": losses, "config": dataclasses.asdict(cfg)}
            _save(model, tokenizer, image_processor, optimizer, state, last_ckpt)
    if bar is not None:
        bar.close()
    if last_ckpt is not None:
        final = out / "final"
        if final.exists():
            shutil.rmtree(final)
        shutil.copytree(last_ckpt, final, ignore=shutil.ignore_patterns("optimizer.pt"))
    return {"step": step, "losses": losses, "checkpoint": str(last_ckpt) if last_ckpt else None}


if __name__ == "__main__":
    from spnav_vlm.train_cli import train_main

    raise SystemExit(train_main())
