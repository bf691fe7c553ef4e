"""Spatial-navigation episodes (SpON / SpAN): the record and its sampling from a scene.

An :class:`Episode` is what the evaluation runner consumes: a scene (by seed, regenerated with
``spnav_jax.sim.scene.generate_scene``), a start pose, the instruction with its structured goal,
the goal point, the geodesic shortest-path length on the 0.25 m navigation grid (for SPL) and the
expert actions. Load a generated dataset with :func:`load_episodes`.

Sampling ("what you see is what you reach"): a start pose is kept only if the goal is visible in
its first observation: for SpON enough pixels of the target instance, for SpAN enough free
floor pixels of the area. SpON goal: the target's floor-projected box centre, kept only when a
reachable nav-grid cell lies within ``SUCCESS_RADIUS_M``. SpAN goal: the centroid of the
reachable nav-grid cells of the area (:func:`spnav_jax.data.relations.area_mask`), snapped to the
nearest such cell when the centroid is not itself reachable.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from spnav_jax.eval.protocols import GoalDescription
from spnav_jax.geometry import Pose2D

__all__ = ["SUCCESS_RADIUS_M", "Episode", "load_episodes"]

SUCCESS_RADIUS_M = 1.0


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
      relation: relation of the goal to the reference (``spnav_jax.eval.protocols.RELATIONS``).
      reference_type: objectType of the reference object.
      target_instance: instance id of the target object (SpON); -1 for an area.
      reference_instance: instance id of the reference object.
      goal_text: the goal noun phrase, e.g. "the open space to the left of the sofa".
      goal_x, goal_z: the goal point (world metres); success is Done within 1.0 m of it.
      geodesic_distance: shortest-path length (metres) from the start to the goal on the nav grid.
      has_distractor: whether another object of the target's type (SpON) or of the reference's
        type (SpAN) is visible in the first observation, so the relation is needed.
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


def load_episodes(directory: str | Path) -> list[Episode]:
    """All episodes of a generated dataset directory, validated (see :mod:`spnav_jax.data.io`)."""
    from spnav_jax.data.io import load_episodes as _load

    return _load(directory)
