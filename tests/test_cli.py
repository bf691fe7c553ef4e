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
    assert f"recording: {rrd}" in text and "SpON" in text and "SpAN" in text
    # Provenance: the full configuration, versions and commit; every metric defined.
    prov = doc["meta"]["provenance"]
    assert prov["config"]["batch"] == 2 and prov["config"]["run"]["max_steps"] == 20
    assert prov["config"]["run"]["camera"]["width"] == 48
    assert prov["versions"]["jax"] and "rerun" in prov["versions"] and "torch" in prov["versions"]
    assert "git_commit" in prov
    assert {"SR", "SPL", "SPL_view", "OSR", "nDTW", "SDTW", "NE_geo"} <= set(doc["definitions"])
    # The habitat-lab metrics are computed (the expert path and the navigation grid are known).
    avg = doc["results"][row]["Average"]
    assert avg["ndtw"] is not None and 0 < avg["ndtw"] <= 1 and avg["ne_geodesic"] is not None
    md = (out / "results.md").read_text()
    assert md.count("- SpON: spatial object navigation") == 2  # under both tables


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


# -- every user error: one line, exit 2, no work ------------------------------------------------
@pytest.fixture
def no_work(monkeypatch):
    """Fail the test if an evaluation or a generation starts."""
    from spnav_jax.data import generate
    from spnav_jax.eval import runner

    def boom(*a, **k):
        raise AssertionError("work started before the arguments were checked")

    monkeypatch.setattr(runner, "run_episodes", boom)
    monkeypatch.setattr(generate, "generate", boom)


def _bad_cases(tmp_path, data):
    f = tmp_path / "file.txt"
    f.write_text("x")
    d = tmp_path / "adir"
    d.mkdir()
    ev = ["eval", "--data", str(data)]
    out = ["--out", str(tmp_path / "res")]
    return [
        (ev + ["--out", str(f / "sub")], "eval", "is a file"),
        (ev + ["--out", str(f)], "eval", "not a directory"),
        (ev + out + ["--batch", "0"], "eval", "--batch"),
        (ev + out + ["--max-steps", "0"], "eval", "--max-steps"),
        (ev + out + ["--episodes", "-1"], "eval", "--episodes"),
        (ev + out + ["--episodes", "0"], "eval", "--episodes"),
        (ev + out + ["--image-size", "8"], "eval", "--image-size"),
        (ev + out + ["--seed", "-2"], "eval", "--seed"),
        (ev + out + ["--rerun", str(d)], "eval", "is a directory"),
        (ev + out + ["--rerun", str(f / "x.rrd")], "eval", "is a file"),
        (ev + out + ["--success", "manhattan"], "eval", "--success"),
        (ev + out + ["--agent", "teleport"], "eval", "teleport"),
        (ev + out + ["--rerun", str(tmp_path / "r.rrd"), "--ray-address", "x"], "eval", "--rerun"),
        (["eval", "--out", str(tmp_path / "res")], "eval", "--data"),
        (["demo", "--episodes", "-1", "--out", str(tmp_path / "res")], "demo", "--episodes"),
        (["demo", "--out", str(f)], "demo", "not a directory"),
        (["demo", "--out", str(tmp_path / "res"), "--rerun", str(d)], "demo", "is a directory"),
        (["demo", "--out", str(tmp_path / "res"), "--data", str(f)], "demo", "--data"),
        (["demo", "--out", str(tmp_path / "res"), "--scenes", "0"], "demo", "--scenes"),
        (["demo", "--out", str(tmp_path / "res"), "--reasoner", "x9"], "demo", "x9"),
        (["dataset", "generate", "--out", str(f)], "dataset generate", "not a directory"),
        (["dataset", "generate", "--out", str(f / "d")], "dataset generate", "is a file"),
        (["dataset", "generate", "--out", str(d), "--scenes", "0"], "dataset generate", "--scenes"),
        (["dataset", "info", str(tmp_path / "none")], "dataset info", "no such directory"),
        (
            ["dataset", "export", "--data", str(data), "--out", str(f / "x.json.gz")],
            "dataset export",
            "is a file",
        ),
        (
            ["dataset", "export", "--data", str(data), "--out", str(tmp_path / "x.json")],
            "dataset export",
            ".json.gz",
        ),
        (["view", str(f), "--port", "0"], "view", "--port"),
        (["teleport"], "", "invalid choice"),
    ]


def test_user_errors_are_one_line_exit_2_and_no_work(capsys, tmp_path, tiny_data, no_work):
    for argv, command, fragment in _bad_cases(tmp_path, tiny_data):
        code = cli.main(argv)
        captured = capsys.readouterr()
        lines = captured.err.strip().splitlines()
        assert code == 2, (argv, captured.err)
        assert len(lines) == 1, (argv, lines)
        prefix = f"spnav {command}: error: " if command else "spnav: error: "
        assert lines[0].startswith(prefix), (argv, lines[0])
        assert fragment in lines[0], (argv, lines[0])
        assert "Traceback" not in captured.err and captured.out == ""
        assert not (tmp_path / "res").exists(), argv  # nothing was written


def test_unexpected_errors_are_one_line_unless_verbose(capsys, monkeypatch, tmp_path):
    def fail(args):
        raise RuntimeError("disk on fire")

    rrd = tmp_path / "x.rrd"
    rrd.write_bytes(b"")
    monkeypatch.setattr(cli, "cmd_view", fail)
    assert cli.main(["view", str(rrd)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["spnav view: error: RuntimeError: disk on fire (run with -v for the traceback)"]
    with pytest.raises(RuntimeError, match="disk on fire"):
        cli.main(["-v", "view", str(rrd)])
    with pytest.raises(RuntimeError, match="disk on fire"):
        cli.main(["view", str(rrd), "-v"])


def test_help_texts_show_defaults_task_names_and_no_developer_note(capsys):
    with pytest.raises(SystemExit):
        cli.main(["-h"])
    top = capsys.readouterr().out
    assert "SpON" in top and "SpAN" in top
    assert "composition root" not in top and "spnav_vlm" not in top
    for argv, default in (
        (["eval", "-h"], "(default: 32)"),
        (["demo", "-h"], "(default: demo.rrd)"),
        (["dataset", "generate", "-h"], "(default: test)"),
        (["dataset", "export", "-h"], "(default: habitat)"),
    ):
        with pytest.raises(SystemExit):
            cli.main(argv)
        text = capsys.readouterr().out
        assert default in text and "SpON" in text, argv
        assert "(default: None)" not in text


def test_dataset_generate_refuses_a_different_request_in_one_line(capsys, tmp_path, tiny_data):
    argv = ["dataset", "generate", "--out", str(tiny_data), "--scenes", "1", "--episodes", "2"]
    argv += ["--qa", "0", "--seed", "7"]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("spnav dataset generate: error: ")
    assert "different dataset" in err[0] and "seed" in err[0]


def test_provenance_is_taken_before_the_run(monkeypatch, tmp_path, tiny_data):
    """A commit made while a long run is going must not be recorded as the run's code."""
    state = {"running": False}
    real_run, real_meta = cli._run, cli._run_meta

    def run(*a, **kw):
        state["running"] = True
        return real_run(*a, **kw)

    def meta(*a, **kw):
        return {**real_meta(*a, **kw), "taken_while_running": state["running"]}

    monkeypatch.setattr(cli, "_run", run)
    monkeypatch.setattr(cli, "_run_meta", meta)
    out = tmp_path / "p"
    argv = ["eval", "--data", str(tiny_data), "--agent", "random", "--pointer", "oracle"]
    assert cli.main(argv + ["--batch", "2", "--max-steps", "5", "--out", str(out)]) == 0
    prov = json.loads((out / "results.json").read_text())["meta"]["provenance"]
    assert prov["taken_while_running"] is False
