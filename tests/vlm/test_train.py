"""NaviPoint fine-tuning on a tiny random Qwen2.5-VL: the loss falls, checkpoints reload, resume."""

import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytestmark = pytest.mark.usefixtures("torch_one_thread")

from spnav_vlm.navipoint import build_inputs, load_image_processor  # noqa: E402
from spnav_vlm.train import TrainConfig, latest_checkpoint, load_conversations, train  # noqa: E402
from spnav_vlm.train_cli import train_main as main  # noqa: E402


def _write_dataset(root, n=4, seed=0):
    from PIL import Image

    rng = np.random.default_rng(seed)
    (root / "images").mkdir(parents=True)
    goals = ["the sofa", "the open space left of the bed", "the mug", "the free area near the door"]
    with open(root / "qa.jsonl", "w") as fh:
        for i in range(n):
            img = rng.integers(0, 255, (56, 56, 3), np.uint8)
            Image.fromarray(img).save(root / "images" / f"{i:04d}.png")
            x, y = rng.uniform(0, 1, 2)
            rec = {
                "id": f"q{i}",
                "image": f"images/{i:04d}.png",
                "conversations": [
                    {
                        "from": "human",
                        "value": f"<image>\nPoint to {goals[i % 4]}. Answer with a "
                        "list of points [(x, y), ...] in normalised image coordinates.",
                    },
                    {"from": "gpt", "value": f"[({x:.2f}, {y:.2f})]"},
                ],
                "kind": "area" if i % 2 else "object",
                "goal_text": goals[i % 4],
            }
            fh.write(json.dumps(rec) + "\n")
    return root


@pytest.fixture(scope="module")
def qa_dir(tmp_path_factory):
    return _write_dataset(tmp_path_factory.mktemp("qa"))


def _cfg(qa_dir, model, out, **kw):
    base = dict(
        data=str(qa_dir),
        model=str(model),
        out=str(out),
        lr=5e-3,
        effective_batch=4,
        micro_batch=2,
        save_every=1000,
        progress=False,
        max_grad_norm=None,
    )
    base.update(kw)
    return TrainConfig(**base)


def test_config_rejects_bad_batches(qa_dir, tmp_path):
    with pytest.raises(ValueError, match="not a multiple"):
        TrainConfig(data="d", model="m", out="o", effective_batch=32, micro_batch=5)
    with pytest.raises(FileNotFoundError, match="qa.jsonl"):
        load_conversations(tmp_path)
    assert len(load_conversations(qa_dir)) == 4


def test_loss_falls_and_checkpoint_reloads_identically(qa_dir, tiny_qwen_dir, tmp_path):
    from transformers import AutoTokenizer, Qwen2_5_VLForConditionalGeneration

    res = train(_cfg(qa_dir, tiny_qwen_dir, tmp_path / "run", max_steps=15))
    losses = res["losses"]
    assert len(losses) == 15
    assert losses[-1] < 0.6 * losses[0], losses
    ckpt = tmp_path / "run" / "final"
    assert (ckpt / "config.json").exists() and (tmp_path / "run" / "checkpoint-15").exists()

    tok = AutoTokenizer.from_pretrained(str(ckpt))
    proc = load_image_processor(ckpt)
    recs = load_conversations(qa_dir)[:2]
    from PIL import Image

    imgs = [np.asarray(Image.open(r["image"]).convert("RGB")) for r in recs]
    x = build_inputs(tok, proc, imgs, [r["question"] for r in recs], [r["answer"] for r in recs])
    kw = {k: v for k, v in x.model_kwargs().items() if k != "labels"}
    a = Qwen2_5_VLForConditionalGeneration.from_pretrained(str(ckpt)).eval()
    b = Qwen2_5_VLForConditionalGeneration.from_pretrained(str(tmp_path / "run" / "checkpoint-15"))
    base = Qwen2_5_VLForConditionalGeneration.from_pretrained(str(tiny_qwen_dir)).eval()
    with torch.no_grad():
        la, lb, l0 = a(**kw).logits, b.eval()(**kw).logits, base(**kw).logits
    assert torch.equal(la, lb)
    assert not torch.allclose(la, l0)  # training changed the model


def test_resume_continues_exactly(qa_dir, tiny_qwen_dir, tmp_path):
    from transformers import Qwen2_5_VLForConditionalGeneration

    full = train(_cfg(qa_dir, tiny_qwen_dir, tmp_path / "full", max_steps=4))
    train(_cfg(qa_dir, tiny_qwen_dir, tmp_path / "half", max_steps=2))
    assert latest_checkpoint(tmp_path / "half").name == "checkpoint-2"
    resumed = train(_cfg(qa_dir, tiny_qwen_dir, tmp_path / "half", max_steps=4, resume=True))
    np.testing.assert_allclose(resumed["losses"], full["losses"], rtol=1e-5)
    wa = Qwen2_5_VLForConditionalGeneration.from_pretrained(str(tmp_path / "full" / "final"))
    wb = Qwen2_5_VLForConditionalGeneration.from_pretrained(str(tmp_path / "half" / "final"))
    for (na, pa), (_, pb) in zip(wa.named_parameters(), wb.named_parameters(), strict=True):
        torch.testing.assert_close(pa, pb, rtol=1e-5, atol=1e-6, msg=na)


def test_cli_runs_and_reports_errors(qa_dir, tiny_qwen_dir, tmp_path, capsys):
    rc = main(
        [
            "--data",
            str(qa_dir),
            "--model",
            str(tiny_qwen_dir),
            "--out",
            str(tmp_path / "cli"),
            "--effective-batch",
            "2",
            "--micro-batch",
            "1",
            "--max-steps",
            "1",
            "--no-progress",
        ]
    )
    assert rc == 0
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["step"] == 1
    rc = main(["--data", str(tmp_path / "nope"), "--model", str(tiny_qwen_dir), "--out", "x"])
    assert rc == 2 and "qa.jsonl" in capsys.readouterr().err


def test_reads_the_dataset_writers_conversations(tiny_qwen_dir, tmp_path):
    """qa.jsonl as spnav_jax.data.qa writes it trains without conversion."""
    qa = pytest.importorskip("spnav_jax.data.qa")
    from PIL import Image

    root = tmp_path / "ds"
    (root / "images").mkdir(parents=True)
    lines = []
    for i in range(2):
        Image.fromarray(np.full((56, 70, 3), 40 * i, np.uint8)).save(root / "images" / f"{i}.png")
        goal = "the open space left of the sofa"
        pair = qa.QAPair(
            f"p{i}", "train", 0, f"images/{i}.png", qa.question_text(goal),
            ((0.25, 0.5), (0.3, 0.55)), "area", goal, None, "left_of", "Sofa", -1, 3, 0.0, 0.0, 0.0,
        )  # fmt: skip
        lines.append(qa.conversation_line(pair))
    (root / "qa.jsonl").write_text("".join(lines))
    recs = load_conversations(root)
    assert recs[0]["answer"] == "[(0.25, 0.50), (0.30, 0.55)]"
    assert recs[0]["question"].startswith("<image>\nPoint to the open space left of the sofa.")
    res = train(_cfg(root, tiny_qwen_dir, tmp_path / "o", effective_batch=2, micro_batch=1,
                     max_steps=1))  # fmt: skip
    assert res["step"] == 1 and np.isfinite(res["losses"][0])
