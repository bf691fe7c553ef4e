"""Spatial-navigation episodes (SpON / SpAN): the record and its sampling from a scene.

An :class:`Episode` is what the evaluation runner consumes: a scene (by seed, regenerated with
``spnav_jax.sim.scene.generate_scene``), a start pose, the instruction with its structured goal,
the goal point, the geodesic shortest-path length on the 0.25 m navigation grid (for SPL) and the
expert actions. Load a generated dataset with :func:`spnav_jax.data.io.load_episodes`.

Sampling ("what you see is what you reach"): a start pose is kept only if the goal is visible in
its first observation: for SpON enough pixels of the target instance, for SpAN enough free
floor pixels of the area. SpON goal: the target's floor-projected box centre, kept only when a
reachable nav-grid cell lies within ``SUCCESS_RADIUS_M``. SpAN goal: the centroid of the
reachable nav-grid cells of the area (:func:`spnav_jax.data.relations.area_mask`), snapped to the
nearest such cell when the centroid is not itself reachable.

Hidden goals (``goal_visibility`` "hidden" / "mixed" in :mod:`spnav_jax.data.generate`): the goal
is still found and described from a view that sees it (the relation is the one that holds from
that view), but the episode starts from another pose whose first observation holds no pixel of
it (:func:`goal_pixels`: SpON no pixel of the target instance, SpAN no free-floor pixel on a
nav-grid cell of the area), within :class:`HiddenGoalConfig`'s relaxed distance and step limits.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from spnav_jax.camera import Camera
from spnav_jax.core.constants import SUCCESS_RADIUS_M
from spnav_jax.core.goals import GoalDescription
from spnav_jax.core.vocab import LARGE_TYPES, SMALL_TYPES
from spnav_jax.data import relations as rel
from spnav_jax.geometry import Pose2D

__all__ = [
    "SUCCESS_RADIUS_M",
    "MIN_GEODESIC_M",
    "MIN_STRAIGHT_LINE_M",
    "AREA_REFERENCE_TYPES",
    "Episode",
    "SamplerConfig",
    "SceneContext",
    "View",
    "GoalCandidate",
    "scene_context",
    "sample_start_poses",
    "make_view",
    "object_goals",
    "area_goals",
    "GOAL_VISIBILITY",
    "HiddenGoalConfig",
    "goal_pixels",
    "distances_ok",
]

# Start-goal distance floors of the benchmark. The geodesic floor alone let a start lie 0.93 m
# from its goal (a long way round a wall, one step through it): the straight line must be long
# too, or success within SUCCESS_RADIUS_M is nearly free.
MIN_GEODESIC_M = 2.5
MIN_STRAIGHT_LINE_M = 1.5

# Floor areas are described relative to floor-standing furniture, doors and windows.
AREA_REFERENCE_TYPES: frozenset[str] = frozenset(LARGE_TYPES | {"Door", "Window"})
GOAL_VISIBILITY: tuple[str, ...] = ("visible", "hidden", "mixed")


@dataclasses.dataclass(frozen=True)
class Episode:
    """One spatial-navigation episode.

    Attributes:
      episode_id: unique in a dataset, e.g. ``"test-1000003-object-0002"``.
      split: "train", "val" or "test".
      scene_seed: the scene is ``spnav_jax.sim.scene.generate_scene(scene_seed)``.
      start_x, start_z, start_theta: start pose (world metres; theta radians CCW from +x).
      instruction: the high-level instruction.
      kind: "object" (SpON) or "area" (SpAN).
      target_type: objectType of the target object; None for an area.
      relation: relation of the goal to the reference (``spnav_jax.core.goals.RELATIONS``).
      reference_type: objectType of the reference object.
      target_instance: instance id of the target object (SpON); -1 for an area.
      reference_instance: instance id of the reference object.
      goal_text: the goal noun phrase, e.g. "the open space to the left of the sofa".
      goal_x, goal_z: the goal point (world metres); success is Done within 1.0 m of it.
      geodesic_distance: shortest-path length (metres) from the start to the goal on the nav grid.
      has_distractor: SpON: another object of the target's type is visible in the first
        observation; SpAN: another side of the same reference also offers a visible free area.
        Either way the relation is needed to pick the goal.
      expert_actions: the expert's actions (0 MoveAhead, 1 RotateLeft, 2 RotateRight, 3 Done),
        ending in Done, verified by replay in the simulator.
      template_id: the instruction template (index into the task's template table).
      image: the first observation's RGB, relative to the dataset root ("images/<name>.png").
    """

    episode_id: str
    split: str
    scene_seed: int
    start_x: float
    start_z: float
    start_theta: float
    instruction: str
    kind: str
    target_type: str | None
    relation: str
    reference_type: str
    target_instance: int
    reference_instance: int
    goal_text: str
    goal_x: float
    goal_z: float
    geodesic_distance: float
    has_distractor: bool
    expert_actions: tuple[int, ...]
    template_id: int = -1
    image: str = ""

    def __post_init__(self) -> None:
        if self.kind not in ("object", "area"):
            raise ValueError(f"Episode.kind must be 'object' or 'area', got {self.kind!r}")
        object.__setattr__(self, "expert_actions", tuple(int(a) for a in self.expert_actions))

    @classmethod
    def from_goal(
        cls,
        episode_id: str,
        split: str,
        scene_seed: int,
        pose: tuple[float, float, float],
        goal: GoalCandidate,
        instruction,
        geodesic_m: float,
        actions,
        image: str = "",
    ) -> Episode:
        """An episode from a start ``pose`` (x, z, theta), a :class:`GoalCandidate`, its
        instruction (``.text``, ``.goal_text``, ``.template_id``), the geodesic distance and
        the expert's actions."""
        return cls(
            episode_id=episode_id,
            split=split,
            scene_seed=int(scene_seed),
            start_x=float(pose[0]),
            start_z=float(pose[1]),
            start_theta=float(pose[2]),
            instruction=instruction.text,
            kind=goal.kind,
            target_type=goal.target_type,
            relation=goal.relation,
            reference_type=goal.reference_type,
            target_instance=goal.target_instance,
            reference_instance=goal.reference_instance,
            goal_text=instruction.goal_text,
            goal_x=float(goal.goal_xz[0]),
            goal_z=float(goal.goal_xz[1]),
            geodesic_distance=float(geodesic_m),
            has_distractor=bool(goal.has_distractor),
            expert_actions=tuple(actions),
            template_id=instruction.template_id,
            image=image,
        )

    def start_pose(self) -> Pose2D:
        return Pose2D.create(self.start_x, self.start_z, self.start_theta)

    def goal_description(self) -> GoalDescription:
        """The ground-truth goal description of the instruction."""
        return GoalDescription(
            kind=self.kind,
            target=self.target_type,
            relation=self.relation,
            reference=self.reference_type,
            text=self.goal_text,
        )


@dataclasses.dataclass(frozen=True)
class SamplerConfig:
    """Episode and goal sampling parameters (hashable).

    Attributes:
      relation: the relation rules.
      goal_reach_m: a SpON goal needs a reachable nav-grid point within this distance.
      min_area_cells: a SpAN area needs at least this many reachable nav-grid points.
      min_area_pixels: ... and at least this many visible free-floor pixels.
      floor_max_m: a pixel whose world point lies below this height is floor.
      occlusion_tol_m: the goal point counts as visible when its projected pixel's depth is
        within this of the goal's own depth.
      min_geodesic_m, max_geodesic_m: accepted start-to-goal geodesic distances (outside
        them the 10-30-step expert mostly fails anyway).
      min_straight_line_m: ... and the accepted straight-line (Euclidean) distance floor.
    """

    relation: rel.RelationConfig = rel.RelationConfig()
    goal_reach_m: float = 0.9
    min_area_cells: int = 2
    min_area_pixels: int = 300
    floor_max_m: float = 0.05
    occlusion_tol_m: float = 0.25
    min_geodesic_m: float = MIN_GEODESIC_M
    max_geodesic_m: float = 7.0
    min_straight_line_m: float = MIN_STRAIGHT_LINE_M


@dataclasses.dataclass(frozen=True)
class HiddenGoalConfig:
    """Sampling of hidden-goal episodes (the start does not see the goal).

    Such a start is often in another room or facing away, so the visible split's 2.5-7 m and
    10-30 expert steps are relaxed: the goal sits up to ``max_geodesic_m`` away along the nav
    grid (about a house of four 4-5 m rooms across) and the A* expert may take up to
    ``max_steps`` actions (the path plus turning round, up to six 30-degree turns, and the turns
    at doorways). The straight-line floor is the visible split's.

    Attributes:
      start_tries: start poses drawn (and rendered in one batch) per goal; the first hidden one
        in range with an expert trajectory is kept.
      min_geodesic_m, max_geodesic_m: accepted start-to-goal geodesic distances.
      min_steps, max_steps: accepted expert trajectory lengths (actions, Done included).
    """

    start_tries: int = 8
    min_geodesic_m: float = 2.5
    max_geodesic_m: float = 12.0
    min_steps: int = 10
    max_steps: int = 80

    def __post_init__(self) -> None:
        if int(self.start_tries) != self.start_tries or self.start_tries < 1:
            raise ValueError(f"start_tries must be a positive integer, got {self.start_tries}")
        if not 0 <= self.min_geodesic_m <= self.max_geodesic_m:
            raise ValueError(
                f"need 0 <= min_geodesic_m <= max_geodesic_m, got {self.min_geodesic_m}, "
                f"{self.max_geodesic_m}"
            )
        if not 1 <= self.min_steps <= self.max_steps:
            raise ValueError(
                f"need 1 <= min_steps <= max_steps, got {self.min_steps}, {self.max_steps}"
            )


@dataclasses.dataclass(frozen=True, eq=False)
class SceneContext:
    """Per-scene precomputation: the scene, its nav grid and the reachable points.

    Attributes:
      scene: a ``spnav_jax.sim.scene.Scene``.
      grid: its ``NavGrid``.
      reachable: ``[rows, cols]`` bool, the largest connected component of free points.
      points: ``[P, 2]`` world (x, z) of the reachable points.
      objects: instanceId -> object metadata.
    """

    scene: object
    grid: object
    reachable: np.ndarray
    points: np.ndarray
    objects: dict


def scene_context(scene, agent_radius_m: float) -> SceneContext:
    """Build the :class:`SceneContext` of a scene (0.25 m grid, the simulator's agent radius)."""
    from spnav_jax.sim import navgrid

    grid = navgrid.navgrid(scene, 0.25, agent_radius_m)
    label = navgrid.components(grid)
    if label.max() < 0:
        raise ValueError(f"scene {scene.seed} has no free navigation point")
    keep = int(np.argmax(np.bincount(label[label >= 0])))
    reachable = label == keep
    r, c = np.nonzero(reachable)
    return SceneContext(scene, grid, reachable, grid.xz(r, c), scene.object_by_instance())


def sample_start_poses(
    ctx: SceneContext, rng: np.random.Generator, n: int, turn_deg: float
) -> np.ndarray:
    """``[n, 3]`` start poses: reachable points and headings on the rotation lattice."""
    idx = rng.integers(len(ctx.points), size=n)
    k = int(round(360.0 / turn_deg))
    theta = 2 * np.pi * rng.integers(k, size=n) / k
    theta = (theta + np.pi) % (2 * np.pi) - np.pi
    return np.concatenate([ctx.points[idx], theta[:, None]], axis=1)


@dataclasses.dataclass(frozen=True, eq=False)
class View:
    """One observation with what the dataset derives from it.

    Attributes:
      pose: (x, z, theta).
      rgb: ``[H, W, 3]`` uint8; depth: ``[H, W]`` float32; instance: ``[H, W]`` int32.
      seen: the seen objects; triplets: the relations among them.
      free_floor: ``[H, W]`` bool, floor pixels over a reachable nav-grid point.
      floor_xz: ``[H, W, 2]`` world (x, z) of every pixel's point.
    """

    pose: tuple[float, float, float]
    rgb: np.ndarray
    depth: np.ndarray
    instance: np.ndarray
    seen: list
    triplets: list
    free_floor: np.ndarray
    floor_xz: np.ndarray


def make_view(
    ctx: SceneContext,
    pose: tuple[float, float, float],
    rgb: np.ndarray,
    depth: np.ndarray,
    instance: np.ndarray,
    rays: np.ndarray,
    camera: Camera,
    cfg: SamplerConfig,
) -> View:
    """Derive a :class:`View` from a rendered frame; ``rays = np.asarray(pixel_rays(camera))``."""
    pose = tuple(float(v) for v in pose)
    depth = np.asarray(depth, np.float32)
    instance = np.asarray(instance)
    pts = depth[..., None] * rays
    up = pts[..., 2] + camera.height_m
    c, s = math.cos(pose[2]), math.sin(pose[2])
    xw = c * pts[..., 0] - s * pts[..., 1] + pose[0]
    zw = s * pts[..., 0] + c * pts[..., 1] + pose[1]
    floor = (instance == 0) & (depth > 0) & (up < cfg.floor_max_m)
    g = ctx.grid
    rows, cols = ctx.reachable.shape
    gi = np.rint((zw - g.origin[1]) / g.grid_m).astype(np.int64)
    gj = np.rint((xw - g.origin[0]) / g.grid_m).astype(np.int64)
    inside = (gi >= 0) & (gi < rows) & (gj >= 0) & (gj < cols)
    reach = np.zeros_like(floor)
    reach[inside] = ctx.reachable[gi[inside], gj[inside]]
    seen = rel.seen_objects(instance, list(ctx.objects.values()), pose, cfg.relation)
    return View(
        pose=pose,
        rgb=np.asarray(rgb),
        depth=depth,
        instance=instance,
        seen=seen,
        triplets=rel.extract_triplets(seen, cfg.relation),
        free_floor=floor & reach,
        floor_xz=np.stack([xw, zw], axis=-1),
    )


@dataclasses.dataclass(frozen=True, eq=False)
class GoalCandidate:
    """A goal that a view supports.

    Attributes:
      kind, target_type, relation, reference_type, target_instance, reference_instance: the
        structured goal (``target_type`` None and ``target_instance`` -1 for an area).
      goal_xz: the goal point.
      has_distractor: see :class:`Episode`.
      mask: ``[H, W]`` bool, the goal's visible pixels (target mask or visible free area).
      area_cells: SpAN: ``[rows, cols]`` bool nav-grid cells of the area (reachable ones);
        None for an object.
    """

    kind: str
    target_type: str | None
    relation: str
    reference_type: str
    target_instance: int
    reference_instance: int
    goal_xz: tuple[float, float]
    has_distractor: bool
    mask: np.ndarray
    area_cells: np.ndarray | None = None


def goal_pixels(view: View, goal: GoalCandidate, ctx: SceneContext) -> int:
    """How many pixels of ``view`` show ``goal``: SpON the target instance's pixels, SpAN the
    free-floor pixels whose nearest nav-grid point is a cell of the area."""
    if goal.kind == "object":
        return int(np.count_nonzero(view.instance == goal.target_instance))
    if goal.area_cells is None:
        raise ValueError("an area GoalCandidate needs area_cells to count its pixels")
    g = ctx.grid
    xz = view.floor_xz[view.free_floor]
    gi = np.rint((xz[:, 1] - g.origin[1]) / g.grid_m).astype(np.int64)
    gj = np.rint((xz[:, 0] - g.origin[0]) / g.grid_m).astype(np.int64)
    # free_floor pixels map to reachable cells, which are inside the grid
    return int(np.count_nonzero(goal.area_cells[gi, gj]))


def distances_ok(start_xz, goal_xz, geodesic_m: float, cfg: SamplerConfig) -> bool:
    """Whether a start-goal pair passes the distance floors: ``min_geodesic_m <= geodesic_m <=
    max_geodesic_m`` and straight-line distance ``>= min_straight_line_m`` (world x, z)."""
    straight = math.hypot(
        float(goal_xz[0]) - float(start_xz[0]), float(goal_xz[1]) - float(start_xz[1])
    )
    return (
        cfg.min_geodesic_m <= float(geodesic_m) <= cfg.max_geodesic_m
        and straight >= cfg.min_straight_line_m
    )


def _nearest_reachable(ctx: SceneContext, xz) -> float:
    return float(np.min(np.hypot(ctx.points[:, 0] - xz[0], ctx.points[:, 1] - xz[1])))


def object_goals(ctx: SceneContext, view: View, cfg: SamplerConfig) -> list[GoalCandidate]:
    """SpON goals of a view: unambiguous triplets whose target has a reachable point nearby.

    Large furniture is never described relative to a small object.

    A triplet (t, r, ref) is ambiguous, and dropped, when another seen object of t's type stands
    in the same relation to a seen object of ref's type.
    """
    by_id = {o.instance_id: o for o in view.seen}
    keyed: dict[tuple[str, str, str], set[int]] = {}
    for t in view.triplets:
        key = (by_id[t.target].object_type, t.relation, by_id[t.reference].object_type)
        keyed.setdefault(key, set()).add(t.target)
    out = []
    for t in view.triplets:
        tgt, ref = by_id[t.target], by_id[t.reference]
        if tgt.object_type in LARGE_TYPES and ref.object_type in SMALL_TYPES:
            continue  # "the sofa right of the remote" is not how people name a sofa
        if len(keyed[(tgt.object_type, t.relation, ref.object_type)]) != 1:
            continue
        goal = (tgt.centre_world[0], tgt.centre_world[2])
        if _nearest_reachable(ctx, goal) > cfg.goal_reach_m:
            continue
        distractor = any(
            o.object_type == tgt.object_type and o.instance_id != tgt.instance_id for o in view.seen
        )
        out.append(
            GoalCandidate(
                kind="object",
                target_type=tgt.object_type,
                relation=t.relation,
                reference_type=ref.object_type,
                target_instance=tgt.instance_id,
                reference_instance=ref.instance_id,
                goal_xz=goal,
                has_distractor=distractor,
                mask=view.instance == tgt.instance_id,
            )
        )
    return out


def _goal_visible(view: View, goal_xz, camera: Camera, cfg: SamplerConfig) -> bool:
    x, z, th = view.pose
    c, s = math.cos(th), math.sin(th)
    dx, dz = goal_xz[0] - x, goal_xz[1] - z
    fwd, left = c * dx + s * dz, -s * dx + c * dz
    p = math.radians(camera.pitch_deg)
    # Camera frame: optical = (cos p, 0, -sin p), down = (-sin p, 0, -cos p), right = (0, -1, 0).
    up = -camera.height_m
    zc = fwd * math.cos(p) - up * math.sin(p)
    if zc <= 1e-6:
        return False
    f = (camera.height / 2.0) / math.tan(math.radians(camera.vfov_deg) / 2.0)
    u = f * (-left) / zc + camera.width / 2.0
    v = f * (-fwd * math.sin(p) - up * math.cos(p)) / zc + camera.height / 2.0
    if not (0 <= u < camera.width and 0 <= v < camera.height):
        return False
    iu, iv = int(u), int(v)
    return (
        bool(view.free_floor[iv, iu]) and abs(float(view.depth[iv, iu]) - zc) <= cfg.occlusion_tol_m
    )


def _cells_grid(ctx: SceneContext, cells: np.ndarray) -> np.ndarray:
    """``[rows, cols]`` bool of the reachable points selected by ``cells [P]``."""
    out = np.zeros(ctx.reachable.shape, bool)
    r, c = np.nonzero(ctx.reachable)  # ctx.points is in this order
    out[r[cells], c[cells]] = True
    return out


def area_goals(
    ctx: SceneContext, view: View, camera: Camera, cfg: SamplerConfig
) -> list[GoalCandidate]:
    """SpAN goals of a view: areas around seen references whose type is unique in the view.

    Each area needs ``min_area_cells`` reachable nav points, ``min_area_pixels`` visible free
    floor pixels, and its goal point (centroid of its reachable points, snapped to the nearest
    one when the centroid is farther than half a grid step from any) must itself be visible.
    """
    counts: dict[str, int] = {}
    for o in view.seen:
        counts[o.object_type] = counts.get(o.object_type, 0) + 1
    floor_idx = np.flatnonzero(view.free_floor)
    floor_pts = view.floor_xz.reshape(-1, 2)[floor_idx]
    out = []
    for ref in view.seen:
        if ref.object_type not in AREA_REFERENCE_TYPES or counts[ref.object_type] != 1:
            continue
        found = []
        for relation in rel.AREA_RELATIONS:
            cells = rel.area_mask(ctx.points, ref, relation, view.pose, cfg.relation)
            if cells.sum() < cfg.min_area_cells:
                continue
            region = ctx.points[cells]
            centre = region.mean(axis=0)
            d = np.hypot(region[:, 0] - centre[0], region[:, 1] - centre[1])
            if d.min() > ctx.grid.grid_m / 2:
                centre = region[int(np.argmin(d))]
            goal = (float(centre[0]), float(centre[1]))
            if not _goal_visible(view, goal, camera, cfg):
                continue
            # Only free-floor pixels can belong to the area: test just those.
            sel = rel.area_mask(floor_pts, ref, relation, view.pose, cfg.relation)
            if sel.sum() < cfg.min_area_pixels:
                continue
            pix = np.zeros(view.free_floor.shape, bool)
            pix.flat[floor_idx[sel]] = True
            found.append((relation, goal, pix, cells))
        for relation, goal, pix, cells in found:
            out.append(
                GoalCandidate(
                    kind="area",
                    target_type=None,
                    relation=relation,
                    reference_type=ref.object_type,
                    target_instance=-1,
                    reference_instance=ref.instance_id,
                    goal_xz=goal,
                    has_distractor=len(found) > 1,
                    mask=pix,
                    area_cells=_cells_grid(ctx, cells),
                )
            )
    return out
