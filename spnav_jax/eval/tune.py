"""Choose Map-to-Action's planner constants on the val split (issue 14: never on test).

    python -m spnav_jax.eval.tune --data runs/val --out runs/tune \\
        --grid stop_radius_m=0.5,0.75 --grid agent_radius_m=0.15,0.2 --track clean --track noisy

Every combination of the ``--grid`` values (``PlannerConfig`` fields, the map's
``occupied_threshold`` / ``fusion`` on ``RunConfig``, and ``pointer.NAME`` for a field of a
model pointer's ``geometry``; the rest keep their defaults) drives Map-to-Action on every
``--track``. By default it drives to the OraclePointer's goal points, so the navigator alone is
measured; ``--pointer seg-pointer`` (with ``--reasoner``, default rule) tunes the constants for
the agent that sees for itself, whose goal points are off by the pointer's errors (run through
``spnav tune``, the composition root that loads model pointers; the options are the same):

    spnav tune --data runs/val --out runs/tune-seg --pointer seg-pointer \\
        --grid stop_radius_m=0.4,0.75 --grid pointer.area_point=centroid,region

The chosen combination has the highest SR averaged over the
tracks; SR within ``--tie`` of the best is a tie, broken by the averaged SPL, then by the
fewest changes from the defaults. Writes ``tune.json`` (every row, the rule, the choice) and
``tune.md`` (the table) to ``--out``; a finished combination is kept in ``rows/`` and skipped
on a rerun, so a stopped search resumes.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import hashlib
import itertools
import json
import logging
import os
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from spnav_jax import planner as planner_lib
from spnav_jax.core.errors import CLIError
from spnav_jax.eval import agents, metrics, pointers, runner
from spnav_jax.eval.navigators import MapToAction

__all__ = ["parse_grid", "combinations", "choose", "tune", "main"]

log = logging.getLogger(__name__)

_PLANNER_FIELDS = {
    f.name: f for f in dataclasses.fields(planner_lib.PlannerConfig) if f.name != "map"
}
# The map's constants, set through the run configuration (the planner plans on the run's map).
RUN_FIELDS = ("occupied_threshold", "fusion")
_RUN_FIELDS = {f.name: f for f in dataclasses.fields(runner.RunConfig) if f.name in RUN_FIELDS}
_FIELDS = _PLANNER_FIELDS | _RUN_FIELDS
# A grid name "pointer.X" sets field X of the pointer's ``geometry`` (a dataclass).
POINTER_PREFIX = "pointer."
# A grid name "navigator.X" sets field X of Map-to-Action (e.g. its pointing on arrival).
NAVIGATOR_PREFIX = "navigator."
_NAVIGATOR_FIELDS = {
    NAVIGATOR_PREFIX + f.name: f
    for f in dataclasses.fields(MapToAction)
    if f.name not in ("planner", "name")
}
ORACLE_AGENT = "Map-to-Action on the OraclePointer's goal points"


def parse_grid(specs: Sequence[str], pointer_geometry: Any = None) -> dict[str, tuple[Any, ...]]:
    """``["stop_radius_m=0.5,0.75", ...]`` -> ``{"stop_radius_m": (0.5, 0.75), ...}``.

    A name is a ``PlannerConfig`` field, one of :data:`RUN_FIELDS` (the map's constants, on
    ``RunConfig``), ``navigator.FIELD`` (a :class:`MapToAction` field other than its planner,
    e.g. ``navigator.refine_radius_m``) or ``pointer.FIELD``, a field of ``pointer_geometry``
    (the tuned pointer's ``geometry`` dataclass, e.g. the seg-pointer's ``PointerGeometry``).
    Values are cast to the
    type of the field's default (ints stay ints, booleans read true / false, "none" reads None;
    a field whose default is None reads a number, else the text as a name); an unknown field,
    a repeated field or a value that does not parse (or that the geometry rejects) raises
    ValueError naming it.
    """
    grid: dict[str, tuple[Any, ...]] = {}
    for spec in specs:
        name, sep, values = spec.partition("=")
        name = name.strip()
        if not sep or not values.strip():
            raise ValueError(f"--grid {spec!r}: expected NAME=V1,V2,...")
        if name in grid:
            raise ValueError(f"--grid {spec!r}: {name!r} given twice")
        if name.startswith(POINTER_PREFIX):
            default = _pointer_default(name, spec, pointer_geometry)
        elif name in _FIELDS:
            default = _FIELDS[name].default
        elif name in _NAVIGATOR_FIELDS:
            default = _NAVIGATOR_FIELDS[name].default
        else:
            raise ValueError(
                f"--grid {spec!r}: {name!r} is not a PlannerConfig field, one of {RUN_FIELDS}, "
                f"{NAVIGATOR_PREFIX}FIELD (one of "
                f"{', '.join(n[len(NAVIGATOR_PREFIX) :] for n in _NAVIGATOR_FIELDS)}) "
                f"or {POINTER_PREFIX}FIELD"
            )
        grid[name] = tuple(_cast(name, default, v.strip()) for v in values.split(","))
        if name in _NAVIGATOR_FIELDS:
            for v in grid[name]:
                try:  # Map-to-Action's own checks, before anything runs
                    MapToAction(**{name[len(NAVIGATOR_PREFIX) :]: v})
                except (ValueError, TypeError) as e:
                    raise ValueError(f"--grid {spec!r}: {e}") from None
        if name.startswith(POINTER_PREFIX):
            for v in grid[name]:
                try:  # the geometry's own checks, before anything runs
                    dataclasses.replace(pointer_geometry, **{name[len(POINTER_PREFIX) :]: v})
                except (ValueError, TypeError) as e:
                    raise ValueError(f"--grid {spec!r}: {e}") from None
    return grid


def _pointer_default(name: str, spec: str, geometry: Any) -> Any:
    """The pointer's own value of ``pointer.FIELD`` (a checkpoint's choice, not the class's)."""
    key = name[len(POINTER_PREFIX) :]
    if geometry is None or not dataclasses.is_dataclass(geometry):
        raise ValueError(f"--grid {spec!r}: the pointer has no geometry dataclass to set")
    known = [f.name for f in dataclasses.fields(geometry)]
    if key not in known:
        raise ValueError(
            f"--grid {spec!r}: the pointer's geometry has no field {key!r}; "
            f"known: {', '.join(known)}"
        )
    return getattr(geometry, key)


def _default(name: str, geometry: Any = None) -> Any:
    if name.startswith(POINTER_PREFIX):
        return getattr(geometry, name[len(POINTER_PREFIX) :])
    if name in _NAVIGATOR_FIELDS:
        return _NAVIGATOR_FIELDS[name].default
    return _FIELDS[name].default


def _cast(name: str, default: Any, text: str) -> Any:
    try:
        if isinstance(default, bool):
            if text.lower() not in ("true", "false"):
                raise ValueError(text)
            return text.lower() == "true"
        if isinstance(default, int):
            return int(text)
        if text.lower() == "none":  # an optional field's "unset", whatever its value now
            return None
        if isinstance(default, str):
            return text
        if default is None:  # an optional field unset by default: a number, else a name
            try:
                return float(text)
            except ValueError:
                return text
        return float(text)
    except ValueError:
        kind = type(default).__name__
        raise ValueError(f"--grid {name}: cannot read {text!r} as {kind}") from None


def combinations(grid: Mapping[str, Sequence[Any]]) -> list[dict[str, Any]]:
    """Every combination of the grid's values, in the grid's order (the last field fastest)."""
    names = list(grid)
    return [dict(zip(names, values, strict=True)) for values in itertools.product(*grid.values())]


def _changes(combo: Mapping[str, Any], geometry: Any = None) -> int:
    return sum(v != _default(k, geometry) for k, v in combo.items())


def choose(
    rows: Sequence[Mapping[str, Any]], tie: float, pointer_geometry: Any = None
) -> Mapping[str, Any]:
    """The chosen row: highest ``sr`` (track mean); SR within ``tie`` of it -> highest ``spl``,
    then the fewest changes from the defaults (a ``pointer.FIELD``'s default is
    ``pointer_geometry``'s value)."""
    if not rows:
        raise ValueError("no rows to choose from")
    best = max(r["sr"] for r in rows)
    close = [r for r in rows if r["sr"] >= best - tie]
    return max(close, key=lambda r: (r["spl"], -_changes(r["constants"], pointer_geometry)))


def _row_id(
    combo: Mapping[str, Any],
    tracks: Sequence[str],
    n: int,
    data: str,
    config: runner.RunConfig,
    agent: str = "",
) -> str:
    key = [sorted(combo.items()), list(tracks), n, os.path.abspath(data), repr(config)]
    if agent:  # the OraclePointer's rows keep the ids they had before pointers were selectable
        key.append(agent)
    return hashlib.sha256(json.dumps(key).encode()).hexdigest()[:16]


def _with_geometry(pointer: Any, changes: Mapping[str, Any]) -> Any:
    """A shallow copy of ``pointer`` whose ``geometry`` has ``changes`` (the original is kept)."""
    if not changes:
        return pointer
    out = copy.copy(pointer)
    out.geometry = dataclasses.replace(pointer.geometry, **changes)
    return out


def _evaluate(
    episodes: Sequence[Any],
    combo: Mapping[str, Any],
    track: str,
    base: runner.RunConfig,
    on_episode: Callable[[int], None] | None,
    pointer: Any = None,
    reasoner: Any = None,
) -> dict[str, Any]:
    batch = min(base.batch_size, len(episodes))
    run_kw = {k: v for k, v in combo.items() if k in _RUN_FIELDS}
    plan_kw = {k: v for k, v in combo.items() if k in _PLANNER_FIELDS}
    geo_kw = {k[len(POINTER_PREFIX) :]: v for k, v in combo.items() if k.startswith(POINTER_PREFIX)}
    nav_kw = {k[len(NAVIGATOR_PREFIX) :]: v for k, v in combo.items() if k in _NAVIGATOR_FIELDS}
    config = dataclasses.replace(base, batch_size=batch, track=track, **run_kw)
    planner = planner_lib.PlannerConfig(map=runner.map_config(config), **plan_kw)
    nav = MapToAction(planner=planner, **nav_kw)
    if pointer is None:
        if geo_kw:
            raise ValueError(f"pointer.* constants {sorted(geo_kw)} need a model pointer")
        # The OraclePointer reads the episode's goal, not the goal description: no reasoner.
        spec = agents.AgentSpec("Map-to-Action (tuning)", navigator=nav, use_reasoner=False)
        pointer = pointers.OraclePointer()
    else:
        spec = agents.AgentSpec("SpNav (tuning)", navigator=nav, use_reasoner=reasoner is not None)
        pointer = _with_geometry(pointer, geo_kw)
    results = runner.run_episodes(
        episodes, spec, reasoner=reasoner, pointer=pointer, config=config, on_episode=on_episode
    )
    by_task = metrics.aggregate_by_task([r.metrics for r in results])
    avg = by_task["Average"]
    successes = sum(bool(r.metrics.success) for r in results)
    lo, hi = metrics.wilson_interval(successes, len(results))
    tasks = {t: {"sr": by_task[t].sr, "spl": by_task[t].spl} for t in metrics.TASKS}
    return {
        "sr": avg.sr,
        "spl": avg.spl,
        "ne": avg.ne,
        "n": len(results),
        "ci": [lo, hi],
        "tasks": tasks,
    }


def tune(
    episodes: Sequence[Any],
    grid: Mapping[str, Sequence[Any]],
    tracks: Sequence[str],
    out: Path,
    *,
    data: str = "",
    config: runner.RunConfig | None = None,
    tie: float = 0.01,
    progress: Callable[[str, int], Callable[[int], None] | None] | None = None,
    pointer: Any = None,
    reasoner: Any = None,
    agent: str = "",
) -> dict[str, Any]:
    """Run the grid (resuming from ``out/rows``) and write ``tune.json`` / ``tune.md``.

    ``config`` is the run configuration of every cell (default ``RunConfig()``; its ``track``
    is replaced by each of ``tracks``; map, camera, step cap, seed and batch as given).
    ``pointer`` (default: the OraclePointer, ground truth) and ``reasoner`` (None: the pointer
    gets the raw instruction) make the agent tuned; ``agent`` names them in the row ids and the
    report, and is required with a ``pointer`` (the rows are keyed by it: tune another
    checkpoint of the same pointer into another ``out``).

    Returns the ``tune.json`` document: ``rows`` (constants, per-track sr / spl / ne / n / ci,
    the track means ``sr`` / ``spl``), ``chosen`` (one of the rows), ``defaults`` and ``rule``.
    """
    if not episodes:
        raise ValueError("no episodes to tune on")
    if pointer is not None and not agent:
        raise ValueError("tune(pointer=...) needs agent=, the name its rows are kept under")
    config = runner.RunConfig() if config is None else config
    rows_dir = out / "rows"
    rows_dir.mkdir(parents=True, exist_ok=True)
    rows = []
    for combo in combinations(grid):
        rid = _row_id(combo, tracks, len(episodes), data, config, agent)
        path = rows_dir / f"{rid}.json"
        if path.exists():
            row = json.loads(path.read_text())
        else:
            per_track = {}
            for track in tracks:
                bar = progress(f"{combo} {track}", len(episodes)) if progress else None
                per_track[track] = _evaluate(episodes, combo, track, config, bar, pointer, reasoner)
            row = {
                "constants": dict(combo),
                "tracks": per_track,
                "sr": sum(t["sr"] for t in per_track.values()) / len(per_track),
                "spl": sum(t["spl"] for t in per_track.values()) / len(per_track),
            }
            tmp = path.with_suffix(".tmp")
            tmp.write_text(json.dumps(row, indent=1) + "\n")
            tmp.replace(path)
        log.info("%s: SR %.3f SPL %.3f", combo, row["sr"], row["spl"])
        rows.append(row)
    geometry = getattr(pointer, "geometry", None)
    chosen = choose(rows, tie, geometry)
    doc = {
        "data": data,
        "agent": agent or ORACLE_AGENT,
        "episodes": len(episodes),
        "tracks": list(tracks),
        "grid": {k: list(v) for k, v in grid.items()},
        "defaults": {k: _default(k, geometry) for k in grid},
        "rule": f"highest track-mean SR; within {tie:.3f} of it: highest SPL, then the fewest "
        "changes from the defaults",
        "rows": rows,
        "chosen": chosen,
    }
    _write(out / "tune.json", json.dumps(doc, indent=1) + "\n")
    _write(out / "tune.md", markdown(doc))
    return doc


def _write(path: Path, text: str) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(text)
    tmp.replace(path)


def markdown(doc: Mapping[str, Any]) -> str:
    """The tuning table: one row per combination, the chosen one in bold."""
    names = list(doc["grid"])
    tracks = doc["tracks"]
    head = names + [f"{t} SR [95% CI]" for t in tracks] + [f"{t} SPL" for t in tracks]
    head += ["mean SR", "mean SPL"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for row in doc["rows"]:
        mark = "**" if row == doc["chosen"] else ""
        cells = [f"{mark}{row['constants'][k]}{mark}" for k in names]
        for t in tracks:
            r = row["tracks"][t]
            cells.append(f"{100 * r['sr']:.1f}% [{100 * r['ci'][0]:.1f}, {100 * r['ci'][1]:.1f}]")
        cells += [f"{100 * row['tracks'][t]['spl']:.1f}" for t in tracks]
        cells += [f"{100 * row['sr']:.1f}%", f"{100 * row['spl']:.1f}"]
        lines.append("| " + " | ".join(cells) + " |")
    n = doc["episodes"]
    lines += [
        "",
        f"N = {n} val episodes per cell, {doc.get('agent', ORACLE_AGENT)}. "
        f"Rule: {doc['rule']}. Chosen: {doc['chosen']['constants']} "
        f"(defaults before: {doc['defaults']}).",
    ]
    return "\n".join(lines) + "\n"


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m spnav_jax.eval.tune",
        description=__doc__.splitlines()[0],
    )
    p.add_argument("--data", required=True, help="a val-split dataset (spnav dataset generate)")
    p.add_argument("--out", required=True, help="where tune.json, tune.md and rows/ go")
    p.add_argument("--grid", action="append", default=[], help="NAME=V1,V2 (repeat)")
    p.add_argument("--track", action="append", default=[], help="clean / noisy (repeat)")
    p.add_argument("--episodes", type=int, default=None, help="the first N episodes only")
    p.add_argument("--batch", type=int, default=32)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--tie", type=float, default=0.01, help="SR difference counted as a tie")
    p.add_argument("--allow-test", action="store_true", help="tune on a non-val split (don't)")
    p.add_argument(
        "--pointer",
        default="oracle",
        help="the agent's pointer (default oracle: the navigator alone; seg-pointer: the "
        "default agent, whose geometry fields the grid may set as pointer.FIELD)",
    )
    p.add_argument("--reasoner", default="rule", help="the reasoner of a non-oracle pointer")
    return p


def main(
    argv: list[str] | None = None,
    make_agent: Callable[[str, str], tuple[Any, Any]] | None = None,
    prog: str | None = None,
) -> int:
    """The command line. ``make_agent(pointer_name, reasoner_name) -> (pointer, reasoner)``
    builds a non-oracle agent (the composition root, ``spnav tune``, passes it: model pointers
    live in spnav_vlm); it raises :class:`~spnav_jax.core.errors.CLIError` for a bad name."""
    ap = _parser()
    if prog is not None:
        ap.prog = prog
    args = ap.parse_args(argv)
    from spnav_jax.data.io import DatasetError, load_episodes, read_manifest

    pointer = reasoner = None
    agent = ""
    if args.pointer != "oracle":
        if make_agent is None:  # model pointers live in spnav_vlm, which spnav_jax never imports
            ap.error(f"--pointer {args.pointer}: run `spnav tune`, which loads model pointers")
        try:
            pointer, reasoner = make_agent(args.pointer, args.reasoner)
        except CLIError as e:
            ap.error(str(e))
        agent = f"SpNav ({args.reasoner} + {args.pointer}) with Map-to-Action"
    try:
        grid = parse_grid(args.grid, getattr(pointer, "geometry", None))
    except ValueError as e:
        ap.error(str(e))
    if not grid:
        ap.error("give at least one --grid NAME=V1,V2")
    tracks = args.track or ["clean", "noisy"]
    for t in tracks:
        if t not in ("clean", "noisy"):
            ap.error(f"--track {t!r}: choose clean or noisy")
    try:
        split = read_manifest(args.data).get("split")
        episodes = load_episodes(args.data)
    except (DatasetError, OSError) as e:
        ap.error(f"--data {args.data}: {e}")
    if split != "val" and not args.allow_test:
        ap.error(f"--data {args.data} is the {split!r} split: tune on val (or --allow-test)")
    if args.episodes is not None:
        episodes = episodes[: args.episodes]
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    from tqdm import tqdm

    bars: list[Any] = []

    def progress(label: str, total: int) -> Callable[[int], None]:
        for b in bars:
            b.close()
        bars[:] = [tqdm(total=total, desc=label, unit="ep")]
        return bars[0].update

    doc = tune(
        episodes,
        grid,
        tracks,
        Path(args.out),
        data=args.data,
        config=runner.RunConfig(batch_size=args.batch, seed=args.seed),
        tie=args.tie,
        progress=progress,
        pointer=pointer,
        reasoner=reasoner,
        agent=agent,
    )
    for b in bars:
        b.close()
    log.info("chosen: %s (see %s)", doc["chosen"]["constants"], Path(args.out) / "tune.md")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
