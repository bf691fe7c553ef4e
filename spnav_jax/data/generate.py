"""Parallel, deterministic, resumable generation of the spatial-navigation dataset.

One shard per scene. A shard's work depends only on (generation seed, scene seed, its quotas,
the configuration), never on the worker count, the order or the machine, so the same request
gives the same bytes. Splits use disjoint scene seeds: ``scene_seed = SPLIT_SEED_BASE[split] + i``
for ``i < scenes``; train uses [0, 1,000,000), val [1,000,000, 2,000,000), test [2,000,000,
3,000,000). The generation seed (``--seed``) changes the start poses, goals, wording and points,
not the scenes.

A shard runs as named stages (:func:`generate_shard`), each a small function over NamedTuples:

1. :func:`sample_scene` -> :class:`ShardContext`: the scene, its navigation context, the camera
   and the shard's random generator (seeded by ``[seed, scene_seed]``);
2. :func:`render_views` -> :class:`RenderedBatch`: ``view_batch`` random start poses rendered in
   one jitted ``render_batch``;
3. :func:`derive_view` -> :class:`ViewGoals`: relations and SpON / SpAN goal candidates of one
   frame (:mod:`spnav_jax.data.episodes`);
4. :func:`choose_episode` -> :class:`EpisodeDraft`: at most one episode per view, the task
   furthest behind its quota first; SpON prefers goals with a same-type distractor in view, then
   (both tasks) the relation used least so far in the scene; kept when the geodesic start-to-goal
   distance is in range and the expert (:mod:`spnav_jax.data.expert`) reaches it in 10-30 steps;
   with ``goal_visibility`` "hidden" (every episode) or "mixed" (every second one of a task) the
   start is instead the first of ``hidden.start_tries`` fresh poses (:func:`hidden_start`)
   whose view holds no pixel of the goal, within the relaxed
   :class:`~spnav_jax.data.episodes.HiddenGoalConfig` limits;
5. :func:`draw_qa` -> :class:`QADraft`: up to ``qa_per_image`` NaviPoint pairs per view,
   alternating object / area;
6. :func:`confirm_episodes`: every batch's drafts replayed in the simulator (``env.step_batch``);
   the ones it does not confirm are dropped;
7. :func:`shard_records` -> :class:`ShardRecords`: Episode and QAPair rows with their images
   and target masks; :func:`write_shard` writes them.

Every random draw happens in stages 2-5 in a fixed order per view, so the stages reproduce the
pre-split generator byte for byte.

Files (layout in :mod:`spnav_jax.data.io`, plus ``masks/scene-<seed>.parquet``, see
:mod:`spnav_jax.data.qa`) are written atomically; a shard's ``done/scene-<seed>.json`` marker is
written last. Resuming (running the same request on the same directory) skips shards with a
marker, removes temporary files left by a killed run and rewrites anything else, so a resumed run
ends byte-identical to an uninterrupted one. ``qa.jsonl`` and ``summary.json`` are written once
every shard is done.

Execution: in-process (``workers=1``), on a ``concurrent.futures.ProcessPoolExecutor`` with a
spawn context (``workers > 1``; a worker that dies raises :class:`GenerationError` and the
finished shards stay for the next run to resume from), or on Ray
(``ray_address``, :mod:`spnav_jax.data.ray_gen`); all three write the same bytes.
"""

from __future__ import annotations

import concurrent.futures as cf
import dataclasses
import io as _io
import json
import logging
import math
import multiprocessing
from collections.abc import Callable
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import NamedTuple

import jax
import numpy as np

from spnav_jax.camera import Camera, pixel_rays
from spnav_jax.data import instructions as ins
from spnav_jax.data import io
from spnav_jax.data import qa as qa_mod
from spnav_jax.data.episodes import (
    GOAL_VISIBILITY,
    Episode,
    GoalCandidate,
    HiddenGoalConfig,
    SamplerConfig,
    SceneContext,
    area_goals,
    distances_ok,
    goal_pixels,
    make_view,
    object_goals,
    sample_start_poses,
    scene_context,
)
from spnav_jax.data.expert import ExpertConfig, plan_actions, replay
from spnav_jax.data.qa import (
    QAPair,
    conversation_line,
    qa_to_table,
    question_text,
    sample_mask_points,
)
from spnav_jax.geometry import Pose2D
from spnav_jax.sim import env as sim_env
from spnav_jax.sim import navgrid
from spnav_jax.sim.render import render_batch
from spnav_jax.sim.scene import SceneArrays, generate_scene

__all__ = [
    "SPLITS",
    "SPLIT_SEED_BASE",
    "SPLIT_SEED_RANGE",
    "TEST_SPON_FRACTION",
    "GenerationConfig",
    "GenerationError",
    "ShardSpec",
    "ShardContext",
    "RenderedBatch",
    "ViewGoals",
    "EpisodeDraft",
    "QADraft",
    "ShardTally",
    "ShardRecords",
    "shard_specs",
    "sample_scene",
    "render_views",
    "derive_view",
    "choose_episode",
    "draw_qa",
    "confirm_episodes",
    "shard_records",
    "write_shard",
    "collect",
    "image_name",
    "generate_shard",
    "run_local",
    "generate",
]

log = logging.getLogger(__name__)

KINDS = ("object", "area")


class GenerationError(RuntimeError):
    """Generation stopped before every shard was done (the message says how to resume)."""


SPLITS = ("train", "val", "test")
SPLIT_SEED_BASE = {"train": 0, "val": 1_000_000, "test": 2_000_000}
SPLIT_SEED_RANGE = 1_000_000
# The paper's benchmark: 713 SpON + 602 SpAN = 1,315 episodes.
TEST_SPON_FRACTION = 713 / 1315


@dataclasses.dataclass(frozen=True)
class GenerationConfig:
    """What to generate (hashable; recorded in the manifest).

    Attributes:
      split: "train", "val" or "test".
      scenes: number of scenes (shards).
      episodes: total episodes; ``round(episodes * spon_fraction)`` of them SpON.
      qa: total QA pairs.
      seed: generation seed.
      spon_fraction: share of SpON episodes; None: 713/1315 for test, 0.5 otherwise.
      qa_per_image: QA pairs drawn from one observation at most.
      max_points: answer points per QA pair at most.
      view_batch: views rendered per batch.
      sampler: goal sampling rules; expert: expert rules.
      goal_visibility: "visible" (the paper's: the goal is in the first observation), "hidden"
        (never: :func:`hidden_start`) or "mixed" (every second episode of a task hidden).
      hidden: the hidden-goal limits (unused, and left out of the manifest, when "visible").
      first_scene: the split's scene seeds start at its base + ``first_scene`` (EVALUATION.md:
        each new round of results moves to a fresh test range; 0 keeps old manifests' bytes).
    """

    split: str
    scenes: int
    episodes: int
    qa: int
    seed: int = 0
    spon_fraction: float | None = None
    qa_per_image: int = 4
    max_points: int = 5
    view_batch: int = 16
    sampler: SamplerConfig = SamplerConfig()
    expert: ExpertConfig = ExpertConfig()
    goal_visibility: str = "visible"
    hidden: HiddenGoalConfig = HiddenGoalConfig()
    first_scene: int = 0

    def __post_init__(self) -> None:
        if self.goal_visibility not in GOAL_VISIBILITY:
            raise ValueError(
                f"goal_visibility must be one of {GOAL_VISIBILITY}, got {self.goal_visibility!r}"
            )
        if self.split not in SPLITS:
            raise ValueError(f"split must be one of {SPLITS}, got {self.split!r}")
        for name in ("scenes", "episodes", "qa", "seed"):
            v = getattr(self, name)
            if int(v) != v or v < 0:
                raise ValueError(f"{name} must be a non-negative integer, got {v!r}")
        if not 1 <= self.scenes <= SPLIT_SEED_RANGE:
            raise ValueError(f"scenes must lie in [1, {SPLIT_SEED_RANGE}], got {self.scenes}")
        if int(self.first_scene) != self.first_scene or self.first_scene < 0:
            raise ValueError(f"first_scene must be a non-negative integer, got {self.first_scene}")
        if self.first_scene + self.scenes > SPLIT_SEED_RANGE:
            raise ValueError(
                f"first_scene + scenes = {self.first_scene + self.scenes} leaves the split's "
                f"{SPLIT_SEED_RANGE} scene seeds"
            )
        if self.spon_fraction is not None and not 0.0 <= self.spon_fraction <= 1.0:
            raise ValueError(f"spon_fraction must lie in [0, 1], got {self.spon_fraction}")
        if self.qa_per_image < 1 or self.max_points < 1 or self.view_batch < 1:
            raise ValueError("qa_per_image, max_points and view_batch must be >= 1")

    @property
    def spon_episodes(self) -> int:
        frac = self.spon_fraction
        if frac is None:
            frac = TEST_SPON_FRACTION if self.split == "test" else 0.5
        return int(round(self.episodes * frac))

    def scene_seeds(self) -> list[int]:
        base = SPLIT_SEED_BASE[self.split] + self.first_scene
        return [base + i for i in range(self.scenes)]

    def to_manifest(self) -> dict:
        d = dataclasses.asdict(self)
        if self.goal_visibility == "visible":  # visible datasets keep their manifest bytes
            del d["goal_visibility"], d["hidden"]
        if self.first_scene == 0:
            del d["first_scene"]
        d["spon_episodes"] = self.spon_episodes
        d["scene_seeds"] = self.scene_seeds()
        d["mask_version"] = qa_mod.MASK_VERSION
        return d


@dataclasses.dataclass(frozen=True)
class ShardSpec:
    """One scene's quotas."""

    scene_seed: int
    n_object: int
    n_area: int
    n_qa: int


def _spread(total: int, n: int, i: int, offset: int = 0) -> int:
    """Share of shard i when ``total`` is split over n shards (extras rotate by ``offset``)."""
    return total // n + (1 if (i - offset) % n < total % n else 0)


def shard_specs(cfg: GenerationConfig) -> list[ShardSpec]:
    """The shards and their quotas (SpON, SpAN and QA extras land on different shards)."""
    n = cfg.scenes
    spon, span = cfg.spon_episodes, cfg.episodes - cfg.spon_episodes
    return [
        ShardSpec(
            s,
            _spread(spon, n, i),
            _spread(span, n, i, offset=spon % n),
            _spread(cfg.qa, n, i, offset=(spon + span) % n),
        )
        for i, s in enumerate(cfg.scene_seeds())
    ]


def _png(rgb: np.ndarray) -> bytes:
    from PIL import Image

    buf = _io.BytesIO()
    Image.fromarray(np.asarray(rgb, np.uint8)).save(buf, format="PNG", compress_level=1)
    return buf.getvalue()


class ShardContext(NamedTuple):
    """What every stage of one shard reads (built once by :func:`sample_scene`).

    Attributes:
      spec, cfg: the shard and the request.
      env: the simulator configuration (its camera renders the views).
      rays: ``[H, W, 3]`` camera-frame pixel rays of ``env.camera``.
      scene: the scene's :class:`~spnav_jax.data.episodes.SceneContext`.
      host_arrays: the scene's arrays as numpy (for the numpy expert).
      rng: the shard's generator; every stage draws from it in a fixed order.
    """

    spec: ShardSpec
    cfg: GenerationConfig
    env: sim_env.EnvConfig
    rays: np.ndarray
    scene: SceneContext
    host_arrays: SceneArrays
    rng: np.random.Generator

    @property
    def camera(self) -> Camera:
        return self.env.camera


class RenderedBatch(NamedTuple):
    """``B`` rendered start views: ``starts [B, 3]`` (x, z, theta), ``rgb [B, H, W, 3]`` uint8,
    ``depth [B, H, W]`` float32, ``instance [B, H, W]`` int32 (numpy, on the host)."""

    starts: np.ndarray
    rgb: np.ndarray
    depth: np.ndarray
    instance: np.ndarray


class ViewGoals(NamedTuple):
    """One view and its goal candidates per kind (``goals["object"]``, ``goals["area"]``)."""

    view_id: int
    pose: tuple[float, float, float]
    rgb: np.ndarray
    goals: dict[str, list[GoalCandidate]]


class EpisodeDraft(NamedTuple):
    """An episode before the replay check: its view, goal, start pose and expert actions."""

    kind: str
    view_id: int
    goal: GoalCandidate
    pose: tuple[float, float, float]
    actions: list[int]
    geodesic_m: float
    instruction: ins.Instruction


class QADraft(NamedTuple):
    """A QA pair before its record: its view, goal, wording and ``points [K, 2]``."""

    view_id: int
    goal: GoalCandidate
    instruction: ins.Instruction
    points: np.ndarray


@dataclasses.dataclass
class ShardTally:
    """What a shard has collected so far (the one mutable object of the stages).

    Attributes:
      kept: confirmed episodes per kind, in order; qa: QA drafts in order.
      qa_kinds: QA pairs per kind; rel_counts: episodes per kind and relation (balancing).
      views: view id -> (pose, rgb) of every view an episode or a pair uses.
      n_views: views rendered; replays: replay batches run.
    """

    kept: dict[str, list[EpisodeDraft]] = dataclasses.field(
        default_factory=lambda: {k: [] for k in KINDS}
    )
    qa: list[QADraft] = dataclasses.field(default_factory=list)
    qa_kinds: dict[str, int] = dataclasses.field(default_factory=lambda: dict.fromkeys(KINDS, 0))
    rel_counts: dict[str, dict[str, int]] = dataclasses.field(
        default_factory=lambda: {k: {} for k in KINDS}
    )
    views: dict[int, tuple[tuple[float, float, float], np.ndarray]] = dataclasses.field(
        default_factory=dict
    )
    n_views: int = 0
    replays: int = 0
    n_starts: int = 0  # hidden-goal start views rendered (view ids HIDDEN_VIEW_BASE + k)

    def wanted(self, spec: ShardSpec) -> bool:
        """Whether any quota of ``spec`` is still open."""
        return (
            len(self.kept["object"]) < spec.n_object
            or len(self.kept["area"]) < spec.n_area
            or len(self.qa) < spec.n_qa
        )


class ShardRecords(NamedTuple):
    """A shard's rows: ``episodes``, ``pairs``, the PNG of each used view (``images``: relative
    path -> RGB, sorted) and the target mask of each pair and episode (``masks``: (id, mask))."""

    episodes: list[Episode]
    pairs: list[QAPair]
    images: dict[str, np.ndarray]
    masks: list[tuple[str, np.ndarray]]


def _quota(spec: ShardSpec) -> dict[str, int]:
    return {"object": spec.n_object, "area": spec.n_area}


def goal_instruction(
    goal: GoalCandidate, rng: np.random.Generator, paraphrase=None
) -> ins.Instruction:
    """The templated instruction (optionally paraphrased) for a sampled SpON / SpAN goal."""
    if goal.kind == "object":
        return ins.object_instruction(
            goal.target_type,
            goal.relation,
            goal.reference_type,
            goal.target_instance,
            goal.reference_instance,
            rng,
            paraphrase,
        )
    return ins.area_instruction(
        goal.relation, goal.reference_type, goal.reference_instance, rng, paraphrase
    )


def _pick(
    goals: list[GoalCandidate],
    rng: np.random.Generator,
    prefer_distractor: bool,
    counts: dict[str, int],
) -> GoalCandidate | None:
    """A random goal, preferring a distractor in view, then the relation used least so far."""
    if not goals:
        return None
    if prefer_distractor:
        with_d = [g for g in goals if g.has_distractor]
        goals = with_d or goals
    least = min(counts.get(g.relation, 0) for g in goals)
    goals = [g for g in goals if counts.get(g.relation, 0) == least]
    return goals[int(rng.integers(len(goals)))]


def sample_scene(spec: ShardSpec, cfg: GenerationConfig) -> ShardContext:
    """Stage 1: the shard's scene (``generate_scene(spec.scene_seed)``) and shared state."""
    env_cfg = sim_env.EnvConfig()
    scene = generate_scene(spec.scene_seed)
    return ShardContext(
        spec=spec,
        cfg=cfg,
        env=env_cfg,
        rays=np.asarray(pixel_rays(env_cfg.camera)),
        scene=scene_context(scene, env_cfg.agent_radius_m),
        host_arrays=jax.tree_util.tree_map(np.asarray, scene.arrays),
        rng=np.random.default_rng([cfg.seed, spec.scene_seed]),
    )


def render_views(sc: ShardContext) -> RenderedBatch:
    """Stage 2: ``cfg.view_batch`` start poses drawn from ``sc.rng``, rendered in one batch."""
    starts = sample_start_poses(sc.scene, sc.rng, sc.cfg.view_batch, sc.env.turn_deg)
    return RenderedBatch(*_render(sc, starts))


def _render(sc: ShardContext, starts: np.ndarray) -> tuple[np.ndarray, ...]:
    """``(starts, rgb, depth, instance)`` of the ``[B, 3]`` poses, rendered in one batch."""
    poses = Pose2D.create(starts[:, 0], starts[:, 1], starts[:, 2])
    obs = render_batch(sc.scene.scene.arrays, poses, sc.camera)
    rgb, depth, inst = (np.asarray(a) for a in jax.device_get(obs))
    return starts, rgb, depth, inst


def derive_view(sc: ShardContext, batch: RenderedBatch, i: int, view_id: int) -> ViewGoals:
    """Stage 3: view ``i`` of ``batch`` with its SpON and SpAN goal candidates (no draws)."""
    pose = tuple(float(v) for v in batch.starts[i])
    view = make_view(
        sc.scene,
        pose,
        batch.rgb[i],
        batch.depth[i],
        batch.instance[i],
        sc.rays,
        sc.camera,
        sc.cfg.sampler,
    )
    goals = {
        "object": object_goals(sc.scene, view, sc.cfg.sampler),
        "area": area_goals(sc.scene, view, sc.camera, sc.cfg.sampler),
    }
    return ViewGoals(view_id, pose, batch.rgb[i], goals)


def choose_episode(
    sc: ShardContext,
    tally: ShardTally,
    vg: ViewGoals,
    pending: list[EpisodeDraft],
    paraphrase: ins.Paraphraser | None = None,
) -> EpisodeDraft | None:
    """Stage 4: at most one episode from this view (the kind furthest behind its quota first).

    Counts ``pending`` drafts towards the quotas and records the chosen relation in
    ``tally.rel_counts``. None when no candidate has a geodesic distance in range and an expert
    trajectory.
    """
    cfg, quota = sc.cfg, _quota(sc.spec)
    have = {k: len(tally.kept[k]) + sum(p.kind == k for p in pending) for k in quota}
    order = sorted((k for k in KINDS if have[k] < quota[k]), key=lambda k: have[k] / quota[k])
    for kind in order:
        cands = list(vg.goals[kind])
        while cands:
            goal = _pick(cands, sc.rng, kind == "object", tally.rel_counts[kind])
            cands.remove(goal)
            if _hidden_episode(cfg.goal_visibility, have[kind]):
                found = hidden_start(sc, tally, goal)
                if found is None:
                    continue
                instr = goal_instruction(goal, sc.rng, paraphrase)
                counts = tally.rel_counts[kind]
                counts[goal.relation] = counts.get(goal.relation, 0) + 1
                return EpisodeDraft(kind, *found, instr)
            geo = navgrid.geodesic_distance(sc.scene.grid, vg.pose[:2], goal.goal_xz)
            if not distances_ok(vg.pose[:2], goal.goal_xz, geo, cfg.sampler):
                continue
            stop = cfg.expert.object_stop_m if kind == "object" else cfg.expert.stop_m
            acts = plan_actions(
                sc.host_arrays, sc.scene.grid, vg.pose, goal.goal_xz, sc.env, cfg.expert, stop
            )
            if acts is None:
                continue
            instr = goal_instruction(goal, sc.rng, paraphrase)
            counts = tally.rel_counts[kind]
            counts[goal.relation] = counts.get(goal.relation, 0) + 1
            return EpisodeDraft(kind, vg.view_id, goal, vg.pose, acts, geo, instr)
    return None


HIDDEN_VIEW_BASE = 1_000_000


def _hidden_episode(goal_visibility: str, index: int) -> bool:
    """Whether a task's episode number ``index`` starts out of sight of its goal."""
    return goal_visibility == "hidden" or (goal_visibility == "mixed" and index % 2 == 1)


def hidden_start(
    sc: ShardContext, tally: ShardTally, goal: GoalCandidate
) -> tuple[int, GoalCandidate, tuple[float, float, float], list[int], float] | None:
    """A start pose that does not see ``goal``: ``(view_id, goal, pose, actions, geodesic)``.

    Draws ``hidden.start_tries`` start poses from ``sc.rng``, renders them in one batch and keeps
    the first whose view has no goal pixel (:func:`~spnav_jax.data.episodes.goal_pixels`), whose
    distances pass the hidden limits and the straight-line floor, and from which the A* expert
    reaches the goal within ``hidden.min_steps..max_steps``. Its view is stored in
    ``tally.views``; the returned goal carries an empty mask (no goal pixel at the start).
    None when no try passes.
    """
    cfg, h = sc.cfg, sc.cfg.hidden
    batch = RenderedBatch(
        *_render(sc, sample_start_poses(sc.scene, sc.rng, h.start_tries, sc.env.turn_deg))
    )
    sampler = dataclasses.replace(
        cfg.sampler, min_geodesic_m=h.min_geodesic_m, max_geodesic_m=h.max_geodesic_m
    )
    expert = dataclasses.replace(cfg.expert, min_steps=h.min_steps, max_steps=h.max_steps)
    stop = cfg.expert.object_stop_m if goal.kind == "object" else cfg.expert.stop_m
    for i in range(len(batch.starts)):
        pose = tuple(float(v) for v in batch.starts[i])
        view = make_view(
            sc.scene,
            pose,
            batch.rgb[i],
            batch.depth[i],
            batch.instance[i],
            sc.rays,
            sc.camera,
            cfg.sampler,
        )
        if goal_pixels(view, goal, sc.scene) > 0:
            continue
        geo = navgrid.geodesic_distance(sc.scene.grid, pose[:2], goal.goal_xz)
        if not distances_ok(pose[:2], goal.goal_xz, geo, sampler):
            continue
        acts = plan_actions(sc.host_arrays, sc.scene.grid, pose, goal.goal_xz, sc.env, expert, stop)
        if acts is None:
            continue
        view_id = HIDDEN_VIEW_BASE + tally.n_starts
        tally.n_starts += 1
        tally.views[view_id] = (pose, batch.rgb[i].copy())
        hidden = dataclasses.replace(goal, mask=np.zeros_like(goal.mask))
        return view_id, hidden, pose, acts, geo
    return None


def draw_qa(sc: ShardContext, tally: ShardTally, vg: ViewGoals) -> int:
    """Stage 5: up to ``qa_per_image`` QA pairs from this view into ``tally.qa``; how many.

    Each pair takes a goal (without replacement) of the kind with fewer pairs so far; a goal
    whose mask has no pixel is used up without a pair. QA wording is never paraphrased.
    """
    n_q = min(sc.cfg.qa_per_image, sc.spec.n_qa - len(tally.qa))
    pool = {k: list(v) for k, v in vg.goals.items()}
    added = 0
    for _ in range(max(n_q, 0)):
        order = sorted(KINDS, key=lambda k: tally.qa_kinds[k])
        kind = next((k for k in order if pool[k]), None)
        if kind is None:
            break
        goal = pool[kind].pop(int(sc.rng.integers(len(pool[kind]))))
        pts = sample_mask_points(goal.mask, sc.rng, sc.cfg.max_points)
        if len(pts) == 0:
            continue
        tally.qa.append(QADraft(vg.view_id, goal, goal_instruction(goal, sc.rng), pts))
        tally.qa_kinds[kind] += 1
        added += 1
    return added


def confirm_episodes(sc: ShardContext, pending: list[EpisodeDraft]) -> list[EpisodeDraft]:
    """Stage 6: the drafts whose actions the simulator replays to Done, unblocked, within
    ``expert.success_m`` of the goal (one ``replay`` batch; no draws)."""
    if not pending:
        return []
    final, done, ok = replay(
        sc.scene.scene.arrays,
        np.array([p.pose for p in pending]),
        [p.actions for p in pending],
        sc.env,
        num_steps=sc.cfg.expert.max_steps,
    )
    out = []
    for p, fin, d, o in zip(pending, final, done, ok, strict=True):
        dist = math.hypot(fin[0] - p.goal.goal_xz[0], fin[1] - p.goal.goal_xz[1])
        if d and o and dist <= sc.cfg.expert.success_m:
            out.append(p)
        else:
            log.debug("scene %d: replay rejected a %s episode", sc.spec.scene_seed, p.kind)
    return out


def _quotas_met(spec: ShardSpec, tally: ShardTally, pending: list[EpisodeDraft]) -> bool:
    """Whether every quota is met counting ``pending`` drafts (no view can add anything)."""
    have = {k: len(tally.kept[k]) + sum(p.kind == k for p in pending) for k in KINDS}
    return (
        have["object"] >= spec.n_object
        and have["area"] >= spec.n_area
        and len(tally.qa) >= spec.n_qa
    )


def collect(sc: ShardContext, paraphrase: ins.Paraphraser | None = None) -> ShardTally:
    """Stages 2-6 until every quota is met or the view budget is spent.

    The budget is ``8`` views per episode plus ``2`` per ``qa_per_image`` pairs, plus four
    batches.
    """
    spec, cfg = sc.spec, sc.cfg
    tally = ShardTally()
    need = 8 * (spec.n_object + spec.n_area) + 2 * math.ceil(spec.n_qa / cfg.qa_per_image)
    max_views = need + 4 * cfg.view_batch
    while tally.wanted(spec) and tally.n_views < max_views:
        batch = render_views(sc)
        pending: list[EpisodeDraft] = []
        for i in range(len(batch.starts)):
            if _quotas_met(spec, tally, pending):
                # The rest of the batch can take nothing (and would draw nothing): count the
                # views, skip their derivation.
                tally.n_views += len(batch.starts) - i
                break
            vg = derive_view(sc, batch, i, tally.n_views)
            tally.n_views += 1
            draft = choose_episode(sc, tally, vg, pending, paraphrase)
            if draft is not None:
                pending.append(draft)
            n_qa = draw_qa(sc, tally, vg)
            if draft is not None or n_qa:
                tally.views[vg.view_id] = (vg.pose, vg.rgb.copy())
        if pending:
            tally.replays += 1
            for d in confirm_episodes(sc, pending):
                tally.kept[d.kind].append(d)
    return tally


def image_name(scene_seed: int, view_id: int) -> str:
    """A view's PNG path relative to the dataset root."""
    return f"images/s{scene_seed:07d}_{view_id:04d}.png"


def shard_records(sc: ShardContext, tally: ShardTally) -> ShardRecords:
    """Stage 7: Episode and QAPair rows (ids in order per kind), used images and masks."""
    cfg, seed, quota = sc.cfg, sc.spec.scene_seed, _quota(sc.spec)
    episodes: list[Episode] = []
    masks: list[tuple[str, np.ndarray]] = []
    used: set[int] = set()
    for kind in KINDS:
        for k, d in enumerate(tally.kept[kind][: quota[kind]]):
            g = d.goal
            e = Episode.from_goal(
                f"{cfg.split}-{seed:07d}-{kind}-{k:04d}",
                cfg.split,
                seed,
                d.pose,
                d.goal,
                d.instruction,
                d.geodesic_m,
                d.actions,
                image=image_name(seed, d.view_id),
            )
            episodes.append(e)
            masks.append((e.episode_id, g.mask))
            used.add(d.view_id)
    pairs: list[QAPair] = []
    for k, q in enumerate(tally.qa):
        pose = tally.views[q.view_id][0]
        g = q.goal
        pair = QAPair(
            id=f"{cfg.split}-{seed:07d}-qa-{k:05d}",
            split=cfg.split,
            scene_seed=seed,
            image=image_name(seed, q.view_id),
            question=question_text(q.instruction.goal_text),
            answer=tuple((float(x), float(y)) for x, y in q.points),
            kind=g.kind,
            goal_text=q.instruction.goal_text,
            target_type=g.target_type,
            relation=g.relation,
            reference_type=g.reference_type,
            target_instance=g.target_instance,
            reference_instance=g.reference_instance,
            pose_x=pose[0],
            pose_z=pose[1],
            pose_theta=pose[2],
        )
        pairs.append(pair)
        masks.append((pair.id, g.mask))
        used.add(q.view_id)
    images = {image_name(seed, v): tally.views[v][1] for v in sorted(used)}
    return ShardRecords(episodes, pairs, images, masks)


def _summary(sc: ShardContext, tally: ShardTally, rec: ShardRecords) -> dict:
    quota = _quota(sc.spec)
    return {
        "scene_seed": sc.spec.scene_seed,
        "object": len(tally.kept["object"][: quota["object"]]),
        "area": len(tally.kept["area"][: quota["area"]]),
        "qa": len(rec.pairs),
        "images": len(rec.images),
        "views": tally.n_views,
        "shortfall": {
            "object": max(0, quota["object"] - len(tally.kept["object"])),
            "area": max(0, quota["area"] - len(tally.kept["area"])),
            "qa": max(0, sc.spec.n_qa - len(rec.pairs)),
        },
    }


def write_shard(out_dir: str | Path, scene_seed: int, rec: ShardRecords, summary: dict) -> dict:
    """Write a shard's files atomically, its ``done/`` marker (the summary) last; the summary."""
    out, stem = Path(out_dir), io.shard_name(scene_seed)
    for name, rgb in rec.images.items():
        io.atomic_write_bytes(out / name, _png(rgb))
    io.atomic_write_bytes(
        out / "qa_parts" / f"{stem}.jsonl",
        "".join(conversation_line(q) for q in rec.pairs).encode(),
    )
    io.write_parquet(qa_to_table(rec.pairs), out / "qa" / f"{stem}.parquet")
    io.write_parquet(io.episodes_to_table(rec.episodes), out / "episodes" / f"{stem}.parquet")
    io.write_parquet(qa_mod.masks_to_table(rec.masks), out / "masks" / f"{stem}.parquet")
    if any(summary["shortfall"].values()):
        log.warning("scene %d fell short of its quota: %s", scene_seed, summary["shortfall"])
    marker = out / "done" / f"{stem}.json"
    io.atomic_write_bytes(marker, (json.dumps(summary, sort_keys=True) + "\n").encode())
    return summary


def generate_shard(
    spec: ShardSpec,
    cfg: GenerationConfig,
    out_dir: str | Path,
    paraphrase: ins.Paraphraser | None = None,
) -> dict:
    """Generate one scene's shard into ``out_dir`` and return its summary (also its marker).

    Skips the work when the shard's marker exists. ``paraphrase`` (off by default) rewrites
    episode instructions (see :mod:`spnav_jax.data.instructions`); QA goal phrases are kept.
    """
    marker = Path(out_dir) / "done" / f"{io.shard_name(spec.scene_seed)}.json"
    if marker.is_file():
        return json.loads(marker.read_text())
    sc = sample_scene(spec, cfg)
    tally = collect(sc, paraphrase)
    rec = shard_records(sc, tally)
    return write_shard(out_dir, spec.scene_seed, rec, _summary(sc, tally, rec))


def _clean_temporaries(out: Path) -> None:
    for sub in ("", "images", "qa", "qa_parts", "episodes", "masks", "done"):
        d = out / sub
        if d.is_dir():
            for p in d.iterdir():
                if p.name.startswith(".") and ".tmp" in p.name:
                    p.unlink()


def _read_marker(out: Path, scene_seed: int) -> dict | None:
    marker = out / "done" / f"{io.shard_name(scene_seed)}.json"
    return json.loads(marker.read_text()) if marker.is_file() else None


def _worker_init() -> None:
    """Spawned workers render on the CPU (a GPU is not shared between processes)."""
    jax.config.update("jax_platforms", "cpu")


def run_local(
    todo: list[ShardSpec],
    cfg: GenerationConfig,
    out: Path,
    workers: int,
    on_done: Callable[[dict], None],
    paraphrase: ins.Paraphraser | None = None,
) -> None:
    """Generate ``todo`` in-process (``workers == 1``) or on a spawn-context process pool.

    Raises:
      GenerationError: a worker process died (killed, out of memory); the shards finished so
        far are on disk and the same request resumes from them.
    """
    if workers == 1 or len(todo) <= 1:
        for spec in todo:
            on_done(generate_shard(spec, cfg, out, paraphrase))
        return
    ctx = multiprocessing.get_context("spawn")
    with cf.ProcessPoolExecutor(
        max_workers=min(workers, len(todo)), mp_context=ctx, initializer=_worker_init
    ) as ex:
        futures = {ex.submit(generate_shard, s, cfg, str(out), paraphrase): s for s in todo}
        try:
            for fut in cf.as_completed(futures):
                on_done(fut.result())
        except BrokenProcessPool as e:
            for f in futures:
                f.cancel()
            n_done = sum(_read_marker(out, s.scene_seed) is not None for s in todo)
            raise GenerationError(
                f"a generation worker process died (killed or out of memory) with "
                f"{len(todo) - n_done} of {len(todo)} shards unfinished; the finished shards "
                f"are kept in {out}: run the same command again to resume"
            ) from e
        except BaseException:
            for f in futures:
                f.cancel()
            raise


def generate(
    cfg: GenerationConfig,
    out_dir: str | Path,
    workers: int = 1,
    progress: Callable[[dict], None] | None = None,
    paraphrase: ins.Paraphraser | None = None,
    ray_address: str | None = None,
) -> dict:
    """Generate (or resume) a dataset into ``out_dir``; returns the summary.

    Args:
      cfg: what to generate.
      out_dir: the dataset directory; an existing one must hold the same request (resume).
      workers: processes (a ``spawn``-context ``ProcessPoolExecutor``, CPU rendering in each);
        1 runs in-process. Ignored with ``ray_address``.
      progress: called with each shard's summary as it finishes (done shards included).
      paraphrase: optional instruction rewriter (e.g. an LLM from spnav_vlm, composed by the
        CLI); off by default. It must be picklable when ``workers > 1`` or on Ray, and
        deterministic for same-seed runs and resumes to stay byte-identical.
      ray_address: generate the shards as Ray tasks (:mod:`spnav_jax.data.ray_gen`): "local"
        starts a local Ray, else a cluster address ("auto", "ray://host:10001"). The driver
        writes every file, so workers need no shared file system; same bytes as a local run.

    Raises:
      io.DatasetError: ``out_dir`` holds a different request.
      GenerationError: a worker died; rerun the same request to resume.
    """
    if int(workers) != workers or workers < 1:
        raise ValueError(f"workers must be a positive integer, got {workers!r}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    # Created exclusively: of two generators racing into one directory, one writes the manifest
    # and the other resumes the same request (after the lock) or refuses a different one.
    io.create_manifest(out, cfg.to_manifest())
    with io.generation_lock(out):
        return _generate_locked(cfg, out, workers, progress, paraphrase, ray_address)


def _generate_locked(
    cfg: GenerationConfig,
    out: Path,
    workers: int,
    progress: Callable[[dict], None] | None,
    paraphrase: ins.Paraphraser | None,
    ray_address: str | None,
) -> dict:
    _clean_temporaries(out)
    specs = shard_specs(cfg)
    summaries: dict[int, dict] = {}

    def on_done(summary: dict) -> None:
        summaries[summary["scene_seed"]] = summary
        if progress:
            progress(summary)

    todo = []
    for spec in specs:
        done = _read_marker(out, spec.scene_seed)
        if done is None:
            todo.append(spec)
        else:
            on_done(done)
    if todo and ray_address is not None:
        from spnav_jax.data.ray_gen import run_on_ray

        run_on_ray(generate_shard, todo, cfg, out, ray_address, on_done, paraphrase)
    elif todo:
        run_local(todo, cfg, out, workers, on_done, paraphrase)
    ordered = [summaries[s.scene_seed] for s in specs]
    parts = [
        (out / "qa_parts" / f"{io.shard_name(s.scene_seed)}.jsonl").read_bytes() for s in specs
    ]
    io.atomic_write_bytes(out / "qa.jsonl", b"".join(parts))
    io.record_checksums(out)  # every shard exists: their SHA-256 into the manifest
    total = {
        "object": sum(s["object"] for s in ordered),
        "area": sum(s["area"] for s in ordered),
        "qa": sum(s["qa"] for s in ordered),
        "images": sum(s["images"] for s in ordered),
        "views": sum(s["views"] for s in ordered),
        "shortfall": {k: sum(s["shortfall"][k] for s in ordered) for k in ("object", "area", "qa")},
        "shards": len(ordered),
    }
    io.atomic_write_bytes(
        out / "summary.json", (json.dumps(total, indent=2, sort_keys=True) + "\n").encode()
    )
    return total
