import json

import pytest

from spnav_jax import cli
from spnav_jax.data import generate as G


@pytest.fixture(scope="module")
def tiny_data(tmp_path_factory):
    out = tmp_path_factory.mktemp("cli-data")
    G.generate(G.GenerationConfig(split="test", scenes=1, episodes=2, qa=0, seed=1), out)
    return out


def _err(capsys, argv):
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    return err[0]


def test_unknown_names_and_bad_paths_are_one_line_errors(capsys, tmp_path, tiny_data):
    base = ["eval", "--out", str(tmp_path / "o")]
    msg = _err(capsys, base + ["--data", str(tmp_path / "missing")])
    assert "no such directory" in msg
    msg = _err(capsys, base + ["--data", str(tiny_data), "--agent", "teleport"])
    assert "teleport" in msg and "spnav" in msg and "direct-and-avoid" in msg
    msg = _err(capsys, base + ["--data", str(tiny_data), "--pointer", "laser"])
    assert "laser" in msg and "parsed-oracle" in msg and "navipoint-lite" in msg
    msg = _err(capsys, base + ["--data", str(tiny_data), "--reasoner", "oracle9"])
    assert "oracle9" in msg and "rule" in msg
    msg = _err(capsys, ["view", str(tmp_path / "nothing.rrd")])
    assert "no such recording" in msg
    not_data = tmp_path / "empty"
    not_data.mkdir()
    assert "--data" in _err(capsys, base + ["--data", str(not_data)])


def test_eval_writes_tables_and_json(capsys, tmp_path, tiny_data):
    out = tmp_path / "res"
    rrd = tmp_path / "e.rrd"
    argv = ["eval", "--data", str(tiny_data), "--agent", "no-reasoning", "--pointer", "oracle"]
    argv += ["--batch", "2", "--max-steps", "20", "--image-size", "48", "--out", str(out)]
    argv += ["--rerun", str(rrd), "--rerun-episodes", "1"]
    assert cli.main(argv) == 0
    text = capsys.readouterr().out
    assert "| Method |" in text and "episodes/min" in text
    doc = json.loads((out / "results.json").read_text())
    (row,) = doc["results"]
    assert doc["results"][row]["All"]["n"] == 2
    lines = (out / "episodes.jsonl").read_text().splitlines()
    assert len(lines) == 2 and json.loads(lines[0])["goal"]["text"]
    assert (out / "sr_spl.png").stat().st_size > 1000
    assert (out / "results.md").read_text().startswith("**Spatial navigation")
    assert rrd.stat().st_size > 0


def test_dataset_command_is_registered(capsys):
    with pytest.raises(SystemExit):
        cli.main(["dataset", "--help"])
    assert "generate" in capsys.readouterr().out


def test_view_builds_the_viewer_command(monkeypatch, tmp_path):
    rrd = tmp_path / "x.rrd"
    rrd.write_bytes(b"")
    seen = []
    monkeypatch.setattr(cli.subprocess, "call", lambda cmd: seen.append(cmd) or 0)
    assert cli.main(["view", str(rrd), "--web", "--port", "9123"]) == 0
    cmd = seen[0]
    assert "--web-viewer" in cmd and "127.0.0.1" in cmd and "9123" in cmd and str(rrd) in cmd
