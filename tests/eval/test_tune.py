"""Choosing the planner constants on val: the grid, the rule, the runs, the resume."""

import dataclasses
import json

import pytest

from spnav_jax import planner as planner_lib
from spnav_jax.core.goals import PointResult
from spnav_jax.eval import agents, metrics, pointers, runner, tune


def test_parse_grid_casts_to_the_field_types():
    grid = tune.parse_grid(["stop_radius_m=0.5, 0.75", "stall_steps=8,12", "reuse_field=false"])
    assert grid == {"stop_radius_m": (0.5, 0.75), "stall_steps": (8, 12), "reuse_field": (False,)}
    assert all(isinstance(v, int) for v in grid["stall_steps"])


@pytest.mark.parametrize(
    "spec, match",
    [
        ("no_such_field=1", "'no_such_field' is not a PlannerConfig field"),
        ("stall_steps=eight", "cannot read 'eight' as int"),
        ("stop_radius_m", "expected NAME=V1,V2"),
        ("map=1", "'map' is not a PlannerConfig field"),
        ("reuse_field=yes", "cannot read 'yes' as bool"),
    ],
)
def test_parse_grid_names_the_bad_value(spec, match):
    with pytest.raises(ValueError, match=match):
        tune.parse_grid([spec])


def test_the_map_threshold_goes_to_the_run_and_the_radius_to_the_planner(
    tiny_episodes, small_run, monkeypatch
):
    assert tune.parse_grid(["occupied_threshold=0,0.9"]) == {"occupied_threshold": (0.0, 0.9)}
    seen, run = {}, runner.run_episodes

    def spy(episodes, spec, reasoner=None, pointer=None, config=None, on_episode=None):
        seen["threshold"] = runner.map_config(config).occupied_threshold
        seen["planner"] = spec.navigator.planner
        return run(episodes[:1], spec, pointer=pointer, config=config)

    monkeypatch.setattr(runner, "run_episodes", spy)
    combo = {"occupied_threshold": 0.9, "stop_radius_m": 0.5}
    row = tune._evaluate(tiny_episodes, combo, "clean", small_run, None)
    assert seen["threshold"] == 0.9 and seen["planner"].map.occupied_threshold == 0.9
    assert seen["planner"].stop_radius_m == 0.5 and row["n"] == 1


def test_a_navigator_grid_sets_map_to_action_fields(tiny_episodes, small_run, monkeypatch):
    grid = tune.parse_grid(
        ["navigator.refine_radius_m=none,1.5", "navigator.refine_gate_m=0.75", "stall_steps=8"]
    )
    assert grid["navigator.refine_radius_m"] == (None, 1.5)
    assert tune._default("navigator.refine_radius_m") is None
    for spec, match in (
        ("navigator.refine_radius_m=-1", "refine_radius_m must be a positive"),
        ("navigator.refine_times=0", "refine_times must be a positive integer"),
        ("navigator.planner=1", "is not a PlannerConfig field"),
    ):
        with pytest.raises(ValueError, match=match):
            tune.parse_grid([spec])
    seen, run = {}, runner.run_episodes

    def spy(episodes, spec, reasoner=None, pointer=None, config=None, on_episode=None):
        seen["nav"] = spec.navigator
        return run(episodes[:1], spec, pointer=pointer, config=config)

    monkeypatch.setattr(runner, "run_episodes", spy)
    combo = {"navigator.refine_radius_m": 1.5, "navigator.refine_gate_m": 0.75, "stall_steps": 8}
    row = tune._evaluate(tiny_episodes, combo, "clean", small_run, None)
    nav = seen["nav"]
    assert (nav.refine_radius_m, nav.refine_gate_m, nav.planner.stall_steps) == (1.5, 0.75, 8)
    assert row["n"] == 1


def test_parse_grid_rejects_a_repeated_field():
    with pytest.raises(ValueError, match="given twice"):
        tune.parse_grid(["stall_steps=8", "stall_steps=12"])


def test_combinations_are_the_product_in_order():
    combos = tune.combinations({"a": (1, 2), "b": ("x", "y", "z")})
    assert len(combos) == 6
    assert combos[0] == {"a": 1, "b": "x"} and combos[1] == {"a": 1, "b": "y"}
    assert combos[-1] == {"a": 2, "b": "z"}


def _row(sr, spl, **constants):
    return {"sr": sr, "spl": spl, "constants": constants}


def test_choose_breaks_sr_ties_by_spl_then_by_fewest_changes():
    best_sr = _row(0.90, 0.70, stop_radius_m=0.5)
    tied_better_spl = _row(0.895, 0.80, stop_radius_m=0.6)
    far = _row(0.80, 0.95, stop_radius_m=0.4)
    assert tune.choose([best_sr, tied_better_spl, far], tie=0.01) is tied_better_spl
    assert tune.choose([best_sr, tied_better_spl, far], tie=0.0) is best_sr
    default_radius = planner_lib.PlannerConfig().stop_radius_m
    default = _row(0.9, 0.8, stop_radius_m=default_radius)
    changed = _row(0.9, 0.8, stop_radius_m=default_radius + 0.25)
    assert tune.choose([changed, default], tie=0.01) is default
    with pytest.raises(ValueError):
        tune.choose([], tie=0.01)


def test_a_default_cell_equals_the_runner_and_a_rerun_resumes(
    tiny_episodes, small_run, tmp_path, monkeypatch
):
    default_radius = planner_lib.PlannerConfig().stop_radius_m  # the plain Map-to-Action
    grid = {"stop_radius_m": (default_radius, 0.5)}
    doc = tune.tune(tiny_episodes, grid, ["clean"], tmp_path, data="tiny", config=small_run)
    assert [r["constants"]["stop_radius_m"] for r in doc["rows"]] == [default_radius, 0.5]
    assert doc["chosen"] in doc["rows"]
    # The reference: the runner's own Map-to-Action agent on the same episodes and config.
    plain = dataclasses.replace(agents.AGENTS["map-to-action"], use_reasoner=False)
    ref = runner.run_episodes(
        tiny_episodes,
        plain,  # the OraclePointer ignores the goal description: no reasoner
        pointer=pointers.OraclePointer(),
        config=small_run,
    )
    ref_sr = metrics.aggregate_by_task([r.metrics for r in ref])["Average"].sr
    assert doc["rows"][0]["tracks"]["clean"]["sr"] == pytest.approx(ref_sr)
    assert doc["rows"][0]["tracks"]["clean"]["n"] == len(tiny_episodes)
    md = (tmp_path / "tune.md").read_text()
    assert "**" in md and "clean SR [95% CI]" in md
    on_disk = json.loads((tmp_path / "tune.json").read_text())
    assert on_disk["chosen"] == doc["chosen"]

    def no_runs(*a, **k):
        raise AssertionError("a finished cell was run again")

    monkeypatch.setattr(tune, "_evaluate", no_runs)
    again = tune.tune(tiny_episodes, grid, ["clean"], tmp_path, data="tiny", config=small_run)
    assert again["rows"] == doc["rows"]


def test_main_refuses_a_test_split(tiny_episodes, tmp_path, capsys):
    from spnav_jax.data import generate as G

    data = tmp_path / "test-data"
    G.generate(G.GenerationConfig(split="test", scenes=1, episodes=2, qa=0, seed=5), data)
    with pytest.raises(SystemExit) as exc:
        tune.main(["--data", str(data), "--out", str(tmp_path / "o"), "--grid", "stall_steps=8"])
    assert exc.value.code == 2
    assert "'test' split: tune on val" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        tune.main(["--data", str(data), "--out", str(tmp_path / "o")])  # no --grid


@dataclasses.dataclass(frozen=True)
class _Geometry:
    """A model pointer's non-learned settings, as the seg-pointer's PointerGeometry."""

    give_up: bool = True
    margin: float = 0.0
    rule: str | None = None
    limit: float | None = None

    def __post_init__(self):
        if self.margin < 0:
            raise ValueError(f"margin must be >= 0, got {self.margin}")
        if self.rule not in (None, "near", "far"):
            raise ValueError(f"rule must be None, near or far, got {self.rule!r}")


class _GeometryPointer:
    """The OraclePointer behind a geometry switch: ``give_up`` fails every pointing."""

    needs_context = True

    def __init__(self):
        self.geometry = _Geometry()
        self.oracle = pointers.OraclePointer()

    def __call__(self, rgb, goal, *, context=None):
        if self.geometry.give_up:
            return PointResult.failed("not_found")
        return self.oracle(rgb, goal, context=context)


def test_a_pointer_grid_sets_the_pointers_geometry_on_a_copy(tiny_episodes, small_run, tmp_path):
    pointer = _GeometryPointer()
    grid = tune.parse_grid(["pointer.give_up=true,false"], pointer.geometry)
    assert grid == {"pointer.give_up": (True, False)}
    doc = tune.tune(
        tiny_episodes, grid, ["clean"], tmp_path, data="tiny", config=small_run,
        pointer=pointer, agent="fake pointer",
    )  # fmt: skip
    gave_up, pointed = (r["tracks"]["clean"]["sr"] for r in doc["rows"])
    assert gave_up == 0.0 and pointed > 0.0  # the switch reached the pointer
    assert set(doc["rows"][1]["tracks"]["clean"]["tasks"]) == {"SpON", "SpAN"}
    assert doc["chosen"]["constants"] == {"pointer.give_up": False}
    assert pointer.geometry.give_up  # the caller's pointer is not changed
    assert doc["defaults"] == {"pointer.give_up": True} and doc["agent"] == "fake pointer"
    assert "fake pointer" in (tmp_path / "tune.md").read_text()
    # The same cells under another agent are other rows, not a resume of these.
    rows = sorted(p.name for p in (tmp_path / "rows").iterdir())
    tune.tune(
        tiny_episodes, {"pointer.give_up": (True,)}, ["clean"], tmp_path, data="tiny",
        config=small_run, pointer=pointer, agent="another pointer",
    )  # fmt: skip
    assert len(list((tmp_path / "rows").iterdir())) == len(rows) + 1


def test_a_tuned_pointer_needs_an_agent_name_and_a_known_name(tiny_episodes, tmp_path, capsys):
    with pytest.raises(ValueError, match="needs agent="):
        tune.tune(tiny_episodes, {"stall_steps": (8,)}, ["clean"], tmp_path, pointer=object())
    argv = ["--data", str(tmp_path), "--out", str(tmp_path / "o"), "--grid", "stall_steps=8"]
    # Model pointers live in spnav_vlm: only the composition root (spnav tune) builds them.
    with pytest.raises(SystemExit) as exc:
        tune.main([*argv, "--pointer", "seg-pointer"])
    assert exc.value.code == 2 and "run `spnav tune`" in capsys.readouterr().err
    from spnav_jax import cli

    with pytest.raises(SystemExit) as exc:
        cli.main(["tune", *argv, "--pointer", "no-such-pointer"])
    assert exc.value.code == 2
    assert "unknown pointer 'no-such-pointer'" in capsys.readouterr().err


def test_a_pointer_field_unset_by_default_reads_none_a_number_or_a_name():
    grid = tune.parse_grid(["pointer.rule=none,near,far", "pointer.limit=0.5,None"], _Geometry())
    assert grid == {"pointer.rule": (None, "near", "far"), "pointer.limit": (0.5, None)}
    with pytest.raises(ValueError, match="rule must be None, near or far, got 'middle'"):
        tune.parse_grid(["pointer.rule=middle"], _Geometry())
    # A checkpoint that sets the field: "none" still reads None.
    grid = tune.parse_grid(["pointer.rule=none,near"], _Geometry(rule="far"))
    assert grid == {"pointer.rule": (None, "near")}


def test_choose_counts_a_pointer_field_default_as_the_pointers_own_value():
    geometry = _Geometry(margin=12.0)  # a checkpoint's choice, not the class default 0
    own = _row(0.9, 0.8, **{"pointer.margin": 12.0})
    other = _row(0.9, 0.8, **{"pointer.margin": 0.0})
    assert tune.choose([other, own], tie=0.01, pointer_geometry=geometry) is own


@pytest.mark.parametrize(
    "spec, geometry, match",
    [
        ("pointer.margin=1", None, "no geometry dataclass"),
        ("pointer.width=1", _Geometry(), "no field 'width'; known: give_up, margin, rule, limit"),
        ("pointer.margin=-1", _Geometry(), "margin must be >= 0, got -1.0"),
        ("pointer.give_up=maybe", _Geometry(), "cannot read 'maybe' as bool"),
    ],
)
def test_a_bad_pointer_grid_names_the_value(spec, geometry, match):
    with pytest.raises(ValueError, match=match):
        tune.parse_grid([spec], geometry)


def test_a_pointer_field_needs_a_model_pointer(tiny_episodes, small_run):
    with pytest.raises(ValueError, match="need a model pointer"):
        tune._evaluate(tiny_episodes, {"pointer.margin": 1.0}, "clean", small_run, None)


def test_the_oracle_row_ids_are_the_ones_before_pointers_were_selectable(small_run):
    # A search stopped before this change resumes from its rows/ (ids hash the same key).
    import hashlib
    import os

    combo = {"stop_radius_m": 0.5}
    key = [sorted(combo.items()), ["clean"], 3, os.path.abspath("d"), repr(small_run)]
    old = hashlib.sha256(json.dumps(key).encode()).hexdigest()[:16]
    assert tune._row_id(combo, ["clean"], 3, "d", small_run) == old
    assert tune._row_id(combo, ["clean"], 3, "d", small_run, "seg") != old
