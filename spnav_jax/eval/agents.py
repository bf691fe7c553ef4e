"""Agents: how a goal is found (reasoner -> pointer) and how it is reached (a navigator).

An agent is an :class:`AgentSpec` (static, hashable: the runner jit-specialises on it) plus the
reasoner and pointer objects the runner is handed. Every agent gets its goal the same way, once,
on the first observation: ``instruction --reasoner--> GoalDescription --pointer(rgb_0)--> (u, v)``,
then the planner's ``goal_from_pixel`` lifts the pixel into the world. Only the navigator that
drives to that goal point differs (the paper's Table 4 compares them on the same goal point): any
:class:`spnav_jax.core.protocols.Navigator`, e.g. those of :mod:`spnav_jax.eval.navigators`.

``use_reasoner=False`` is Table 2's "w/o reasoning": the raw instruction goes to the pointer as
``GoalDescription(kind="object", text=instruction)``.
"""

from __future__ import annotations

import dataclasses

from spnav_jax.core.protocols import Navigator
from spnav_jax.eval.explore import Explore
from spnav_jax.eval.navigators import DirectAndAvoid, MapToAction, RandomWalk

__all__ = ["AgentSpec", "AGENTS", "LAZY_AGENTS", "agent_spec", "with_pointer_threshold"]


@dataclasses.dataclass(frozen=True)
class AgentSpec:
    """What an agent is (static under jit).

    Attributes:
      name: the row name in the results tables.
      navigator: the goal-reaching policy (a hashable :class:`Navigator`).
      use_reasoner: False = "w/o reasoning" (the raw instruction to the pointer).
    """

    name: str
    navigator: Navigator = MapToAction()
    use_reasoner: bool = True

    def __post_init__(self) -> None:
        nav = self.navigator
        if not (callable(getattr(nav, "init", None)) and callable(getattr(nav, "step", None))):
            raise TypeError(
                f"navigator must have init(goal, key) and step(state, obs), got {nav!r}"
            )
        try:
            hash(nav)
        except TypeError:
            raise TypeError(f"navigator {nav!r} must be hashable (a frozen dataclass)") from None


AGENTS: dict[str, AgentSpec] = {
    "spnav": AgentSpec("SpNav"),
    "map-to-action": AgentSpec("Map-to-Action"),
    "direct-and-avoid": AgentSpec("Direct-and-Avoid", navigator=DirectAndAvoid()),
    "random": AgentSpec("Random", navigator=RandomWalk()),
    "no-reasoning": AgentSpec("SpNav (w/o Reasoning)", use_reasoner=False),
    # Issue 20: goals out of view (spnav_jax.eval.explore).
    "explore": AgentSpec("SpNav + Exploration", navigator=Explore()),
    "frontier": AgentSpec(
        "SpNav + Exploration (frontier only)", navigator=Explore(value_weight_m=0.0)
    ),
    "spnav-repoint": AgentSpec("SpNav (pointing again)", navigator=MapToAction(repoint_every=5)),
    "spnav-repoint-max": AgentSpec(
        "SpNav (pointing again, most confident)",
        navigator=MapToAction(repoint_every=5, repoint_fusion="max"),
    ),
    # Points once more on arrival (1.5 m from the goal point), keeping a new estimate within
    # 0.75 m of the old: chosen on val (spnav tune, docs/pointers.md); not the default.
    "spnav-arrival": AgentSpec(
        "SpNav (pointing again on arrival)",
        navigator=MapToAction(refine_radius_m=1.5, refine_gate_m=0.75),
    ),
}


# Agents whose navigator loads a checkpoint: built on first use, not at import.
LAZY_AGENTS: dict[str, str] = {"pointnav": "PointNav"}


def agent_spec(name: str) -> AgentSpec:
    """The built-in agent called ``name`` (ValueError listing the choices otherwise).

    ``pointnav`` loads the committed PointNav checkpoint
    (:data:`spnav_jax.eval.pointnav.DEFAULT_CHECKPOINT`).
    """
    if name in LAZY_AGENTS:
        from spnav_jax.eval.pointnav import PointNavNavigator

        return AgentSpec(LAZY_AGENTS[name], navigator=PointNavNavigator.load())
    try:
        return AGENTS[name]
    except KeyError:
        choices = ", ".join([*AGENTS, *LAZY_AGENTS])
        raise ValueError(f"unknown agent {name!r}; choose from: {choices}") from None


def with_pointer_threshold(spec: AgentSpec, pointer) -> AgentSpec:
    """``spec`` with its navigator's ``confidence_threshold`` (the exploration hand-over) set to
    the pointer's val-chosen ``view_threshold`` when both exist; otherwise ``spec`` itself."""
    threshold = getattr(pointer, "view_threshold", None)
    nav = spec.navigator
    if threshold is None or not hasattr(nav, "confidence_threshold"):
        return spec
    return dataclasses.replace(
        spec, navigator=dataclasses.replace(nav, confidence_threshold=float(threshold))
    )
