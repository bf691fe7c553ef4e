"""Dataset storage: a versioned Parquet schema, atomic shard writes and a validating loader.

Layout of a dataset directory (one shard per scene)::

    DIR/manifest.json                      what was asked for; the list of expected shards
    DIR/episodes/scene-<seed:07d>.parquet  EPISODE_SCHEMA rows of one scene
    DIR/qa/scene-<seed:07d>.parquet        QA_SCHEMA rows of one scene
    DIR/qa_parts/scene-<seed:07d>.jsonl    the scene's QA in conversation form
    DIR/images/s<seed:07d>_<k:04d>.png     RGB observations, shared by episodes and QA
    DIR/qa.jsonl                           every QA conversation (written once all shards exist)

Schema version :data:`SCHEMA_VERSION` (stored in each file's schema metadata under
``spnav.schema_version`` and in the manifest). Episode columns follow
:class:`spnav_jax.data.episodes.Episode` field for field (``target_type`` is null for an area;
``expert_actions`` is ``list<int8>``). QA columns:

- ``id`` (string): unique, ``"<split>-<seed>-qa-<k>"``; ``split`` (string); ``scene_seed`` (int64);
- ``image`` (string): ``"images/<name>.png"`` relative to the dataset root;
- ``question`` (string): the human turn without the ``<image>`` tag;
- ``answer`` (list<fixed_size_list<float32, 2>>): points (x, y) normalised to [0, 1] (x = u / W,
  y = v / H, pixel centres), inside the target's visible mask (object) or on the area's visible
  free floor (area);
- ``kind``, ``goal_text``, ``target_type`` (nullable), ``relation``, ``reference_type``,
  ``target_instance`` (-1 for areas), ``reference_instance``;
- ``pose_x``, ``pose_z``, ``pose_theta`` (float64): the viewer's pose.

Every file is written to a temporary name in the same directory and moved into place with
``os.replace``, so a killed writer never leaves a partial file under a final name. The loader
raises :class:`DatasetError` naming the file for a missing, corrupt or wrongly-shaped shard.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Sequence
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from spnav_jax.data.episodes import Episode

__all__ = [
    "SCHEMA_VERSION",
    "EPISODE_SCHEMA",
    "QA_SCHEMA",
    "DatasetError",
    "shard_name",
    "atomic_write_bytes",
    "write_parquet",
    "read_parquet",
    "episodes_to_table",
    "table_to_episodes",
    "write_manifest",
    "read_manifest",
    "load_episodes",
    "load_qa",
]

SCHEMA_VERSION = 1
_META_KEY = b"spnav.schema_version"
_NAME_KEY = b"spnav.table"


class DatasetError(RuntimeError):
    """A dataset file is missing, corrupt or does not match the schema (the message names it)."""


def _schema(name: str, fields: list[pa.Field]) -> pa.Schema:
    return pa.schema(
        fields, metadata={_META_KEY: str(SCHEMA_VERSION).encode(), _NAME_KEY: name.encode()}
    )


EPISODE_SCHEMA = _schema(
    "episodes",
    [
        pa.field("episode_id", pa.string(), nullable=False),
        pa.field("split", pa.string(), nullable=False),
        pa.field("scene_seed", pa.int64(), nullable=False),
        pa.field("start_x", pa.float64(), nullable=False),
        pa.field("start_z", pa.float64(), nullable=False),
        pa.field("start_theta", pa.float64(), nullable=False),
        pa.field("instruction", pa.string(), nullable=False),
        pa.field("kind", pa.string(), nullable=False),
        pa.field("target_type", pa.string(), nullable=True),
        pa.field("relation", pa.string(), nullable=False),
        pa.field("reference_type", pa.string(), nullable=False),
        pa.field("target_instance", pa.int64(), nullable=False),
        pa.field("reference_instance", pa.int64(), nullable=False),
        pa.field("goal_text", pa.string(), nullable=False),
        pa.field("goal_x", pa.float64(), nullable=False),
        pa.field("goal_z", pa.float64(), nullable=False),
        pa.field("geodesic_distance", pa.float64(), nullable=False),
        pa.field("has_distractor", pa.bool_(), nullable=False),
        pa.field("expert_actions", pa.list_(pa.int8()), nullable=False),
        pa.field("template_id", pa.int64(), nullable=False),
        pa.field("image", pa.string(), nullable=False),
    ],
)

QA_SCHEMA = _schema(
    "qa",
    [
        pa.field("id", pa.string(), nullable=False),
        pa.field("split", pa.string(), nullable=False),
        pa.field("scene_seed", pa.int64(), nullable=False),
        pa.field("image", pa.string(), nullable=False),
        pa.field("question", pa.string(), nullable=False),
        pa.field("answer", pa.list_(pa.list_(pa.float32(), 2)), nullable=False),
        pa.field("kind", pa.string(), nullable=False),
        pa.field("goal_text", pa.string(), nullable=False),
        pa.field("target_type", pa.string(), nullable=True),
        pa.field("relation", pa.string(), nullable=False),
        pa.field("reference_type", pa.string(), nullable=False),
        pa.field("target_instance", pa.int64(), nullable=False),
        pa.field("reference_instance", pa.int64(), nullable=False),
        pa.field("pose_x", pa.float64(), nullable=False),
        pa.field("pose_z", pa.float64(), nullable=False),
        pa.field("pose_theta", pa.float64(), nullable=False),
    ],
)


def shard_name(scene_seed: int) -> str:
    """The file stem of a scene's shard."""
    return f"scene-{int(scene_seed):07d}"


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` via a temporary file in the same directory and ``os.replace``.

    Atomic against a killed writer (what resuming relies on); no fsync, so not against power loss.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    with open(tmp, "wb") as f:
        f.write(data)
    os.replace(tmp, path)


def write_parquet(table: pa.Table, path: str | Path) -> None:
    """Write a table atomically (temporary file, then ``os.replace``)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    pq.write_table(table, tmp, compression="zstd")
    os.replace(tmp, path)


def read_parquet(path: str | Path, schema: pa.Schema) -> pa.Table:
    """Read a shard and check it against ``schema``; :class:`DatasetError` names a bad file."""
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"missing shard {path}")
    try:
        table = pq.read_table(path)
    except (pa.ArrowException, OSError) as e:
        raise DatasetError(f"corrupt shard {path}: {e}") from e
    meta = table.schema.metadata or {}
    version = meta.get(_META_KEY)
    if version != str(SCHEMA_VERSION).encode():
        raise DatasetError(
            f"shard {path} has schema version {version!r}, expected {SCHEMA_VERSION}"
        )
    got = table.schema.remove_metadata()
    want = schema.remove_metadata()
    if not got.equals(want):
        diff = [
            f"{f.name}: {f.type}"
            for f in want
            if f.name not in got.names or got.field(f.name).type != f.type
        ]
        extra = [n for n in got.names if n not in want.names]
        raise DatasetError(
            f"shard {path} does not match the {meta.get(_NAME_KEY, b'?').decode()} schema: "
            f"missing or mistyped {diff or '-'}, unexpected {extra or '-'}"
        )
    return table


def episodes_to_table(episodes: Sequence[Episode]) -> pa.Table:
    """Episodes as an :data:`EPISODE_SCHEMA` table (rows in the given order)."""
    cols = {f.name: [getattr(e, f.name) for e in episodes] for f in EPISODE_SCHEMA}
    cols["expert_actions"] = [list(e.expert_actions) for e in episodes]
    return pa.Table.from_pydict(cols, schema=EPISODE_SCHEMA)


def table_to_episodes(table: pa.Table) -> list[Episode]:
    """The inverse of :func:`episodes_to_table`."""
    rows = table.to_pylist()
    return [Episode(**{**r, "expert_actions": tuple(r["expert_actions"])}) for r in rows]


def write_manifest(directory: str | Path, manifest: dict) -> None:
    """Write ``manifest.json`` atomically (keys sorted, so equal manifests are equal bytes)."""
    data = json.dumps({**manifest, "schema_version": SCHEMA_VERSION}, indent=2, sort_keys=True)
    atomic_write_bytes(Path(directory) / "manifest.json", (data + "\n").encode())


def read_manifest(directory: str | Path) -> dict:
    """The dataset's manifest; :class:`DatasetError` when it is missing or unreadable."""
    path = Path(directory) / "manifest.json"
    if not path.is_file():
        raise DatasetError(f"missing manifest {path} (is {directory} a spnav dataset?)")
    try:
        manifest = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise DatasetError(f"corrupt manifest {path}: {e}") from e
    if manifest.get("schema_version") != SCHEMA_VERSION:
        raise DatasetError(
            f"manifest {path} has schema version {manifest.get('schema_version')!r}, "
            f"expected {SCHEMA_VERSION}"
        )
    if not isinstance(manifest.get("scene_seeds"), list):
        raise DatasetError(f"manifest {path} has no scene_seeds list")
    return manifest


def _tables(directory: str | Path, sub: str, schema: pa.Schema) -> Iterable[pa.Table]:
    directory = Path(directory)
    manifest = read_manifest(directory)
    for seed in manifest["scene_seeds"]:
        yield read_parquet(directory / sub / f"{shard_name(seed)}.parquet", schema)


def load_episodes(directory: str | Path) -> list[Episode]:
    """Every episode of the dataset in shard (scene) order, each shard validated.

    Raises:
      DatasetError: the manifest or a shard it lists is missing, corrupt or off-schema.
    """
    out: list[Episode] = []
    for table in _tables(directory, "episodes", EPISODE_SCHEMA):
        out.extend(table_to_episodes(table))
    return out


def load_qa(directory: str | Path) -> pa.Table:
    """The QA table of the dataset (all shards concatenated in scene order), validated."""
    tables = list(_tables(directory, "qa", QA_SCHEMA))
    if not tables:
        return QA_SCHEMA.empty_table()
    return pa.concat_tables(tables)
