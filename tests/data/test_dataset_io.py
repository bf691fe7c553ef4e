"""Parquet schema, atomic writes and the validating loader."""

import os

import pyarrow as pa
import pytest

from spnav_jax.data import io
from spnav_jax.data.episodes import Episode, load_episodes


def _episode(i, kind="object"):
    return Episode(
        episode_id=f"test-1-{kind}-{i}",
        split="test",
        scene_seed=1,
        start_x=0.25 * i,
        start_z=-1.0,
        start_theta=0.5,
        instruction="Bring me the mug left of the laptop.",
        kind=kind,
        target_type="Mug" if kind == "object" else None,
        relation="left_of",
        reference_type="Laptop",
        target_instance=5 if kind == "object" else -1,
        reference_instance=6,
        goal_text="the mug left of the laptop",
        goal_x=1.0,
        goal_z=2.0,
        geodesic_distance=3.5,
        has_distractor=bool(i % 2),
        expert_actions=(0, 0, 1, 0, 3),
        template_id=3,
        image="images/s0000001_0000.png",
    )


def _write(tmp_path, seeds=(1, 2)):
    for s in seeds:
        eps = [_episode(i) for i in range(3)] + [_episode(9, "area")]
        io.write_parquet(
            io.episodes_to_table(eps), tmp_path / "episodes" / f"{io.shard_name(s)}.parquet"
        )
    io.write_manifest(tmp_path, {"scene_seeds": list(seeds)})


def test_roundtrip(tmp_path):
    _write(tmp_path)
    eps = load_episodes(tmp_path)
    assert len(eps) == 8
    assert eps[0] == _episode(0) and eps[3] == _episode(9, "area")
    assert eps[3].target_type is None
    assert not [p for p in tmp_path.rglob("*") if ".tmp" in p.name]


def test_missing_shard_is_named(tmp_path):
    _write(tmp_path)
    os.remove(tmp_path / "episodes" / "scene-0000002.parquet")
    with pytest.raises(io.DatasetError, match="missing shard .*scene-0000002.parquet"):
        load_episodes(tmp_path)


def test_corrupt_shard_is_named(tmp_path):
    _write(tmp_path)
    path = tmp_path / "episodes" / "scene-0000001.parquet"
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(io.DatasetError, match="corrupt shard .*scene-0000001.parquet"):
        load_episodes(tmp_path)


def test_off_schema_shard_is_named(tmp_path):
    _write(tmp_path)
    table = io.episodes_to_table([_episode(0)]).drop_columns(["goal_x"])
    io.write_parquet(table, tmp_path / "episodes" / "scene-0000002.parquet")
    with pytest.raises(io.DatasetError, match="scene-0000002.*goal_x"):
        load_episodes(tmp_path)
    plain = pa.table({"a": [1]})
    io.write_parquet(plain, tmp_path / "episodes" / "scene-0000002.parquet")
    with pytest.raises(io.DatasetError, match="schema version"):
        load_episodes(tmp_path)


def test_missing_or_bad_manifest(tmp_path):
    with pytest.raises(io.DatasetError, match="missing manifest"):
        load_episodes(tmp_path)
    (tmp_path / "manifest.json").write_text("{nope")
    with pytest.raises(io.DatasetError, match="corrupt manifest"):
        load_episodes(tmp_path)


def test_same_rows_same_bytes(tmp_path):
    a, b = tmp_path / "a.parquet", tmp_path / "b.parquet"
    io.write_parquet(io.episodes_to_table([_episode(i) for i in range(4)]), a)
    io.write_parquet(io.episodes_to_table([_episode(i) for i in range(4)]), b)
    assert a.read_bytes() == b.read_bytes()
