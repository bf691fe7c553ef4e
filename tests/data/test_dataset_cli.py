"""``spnav dataset generate`` / ``info`` through argparse (as the CLI's ``register`` wires them)."""

import argparse
import json

import pytest

from spnav_jax.data import cli as data_cli


def _parser():
    p = argparse.ArgumentParser(prog="spnav")
    data_cli.register(p.add_subparsers(dest="command", required=True))
    return p


def _run(argv):
    args = _parser().parse_args(argv)
    return args.func(args)


def test_generate_then_info(tmp_path, capsys):
    out = tmp_path / "ds"
    argv = ["dataset", "generate", "--out", str(out), "--split", "train", "--scenes", "1"]
    argv += ["--episodes", "2", "--qa", "3", "--seed", "1", "--quiet"]
    assert _run(argv) == 0
    text = capsys.readouterr().out
    assert "1 SpON + 1 SpAN episodes, 3 QA pairs" in text
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["split"] == "train" and manifest["scene_seeds"] == [0]
    assert _run(["dataset", "info", str(out)]) == 0
    info = capsys.readouterr().out
    for part in ("episodes per task:", "episodes per relation:", "target category", "sample QA"):
        assert part in info
    assert "object" in info and "area" in info
    # A different request into the same directory is refused with a clear message.
    argv[argv.index("--seed") + 1] = "2"
    assert _run(argv) == 2
    assert "different dataset" in capsys.readouterr().err


def test_info_on_a_missing_dataset(tmp_path, capsys):
    assert _run(["dataset", "info", str(tmp_path)]) == 2
    assert "missing manifest" in capsys.readouterr().err


def test_bad_arguments_are_rejected(capsys):
    for argv in (
        ["dataset", "generate", "--out", "x", "--split", "dev"],
        ["dataset", "generate", "--out", "x", "--scenes", "0"],
        ["dataset", "generate", "--out", "x", "--episodes", "-3"],
        ["dataset", "generate", "--split", "test"],
    ):
        with pytest.raises(SystemExit):
            _parser().parse_args(argv)
    defaults = data_cli.SPLIT_DEFAULTS["test"]
    assert defaults == {"scenes": 20, "episodes": 1315, "qa": 0}
