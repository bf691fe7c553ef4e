"""Goals and points: what reasoners, pointers, the dataset and the runner exchange.

``RELATIONS`` is the one list of spatial relation names (its order is part of NaviPoint-lite's
conditioning vector, so it never changes); :class:`GoalDescription` is a reasoner's output,
:class:`PointResult` a pointer's; :func:`parse_points` is the one reader of "[(x, y), ...]"
answer strings (the dataset's answers, a VLM's free text). They live in ``spnav_jax`` so nothing
here needs torch; the protocols over them are in :mod:`spnav_jax.core.protocols`.
"""

from __future__ import annotations

import dataclasses
import math
import re
from typing import Literal

import numpy as np

__all__ = [
    "RELATIONS",
    "GOAL_KINDS",
    "GoalStatus",
    "PointStatus",
    "GoalDescription",
    "PointResult",
    "parse_points",
]

RELATIONS: tuple[str, ...] = (
    "left_of",
    "right_of",
    "above",
    "below",
    "near",
    "next_to",
    "in_front_of",
    "behind",
    "closer",
    "farther",
)
GOAL_KINDS: tuple[str, ...] = ("object", "area")

GoalStatus = Literal["ok", "no_goal"]
PointStatus = Literal["ok", "no_point", "parse_error", "not_found"]


@dataclasses.dataclass(frozen=True)
class GoalDescription:
    """What a reasoner extracts from an instruction.

    Attributes:
      kind: "object" (SpON) or "area" (SpAN).
      target: an AI2-THOR objectType, or None (always None for an area).
      relation: one of :data:`RELATIONS`, or None.
      reference: the objectType the relation refers to, or None.
      text: the goal phrase handed to the pointer, e.g. "the open space left of the sofa".
      confidence: in [0, 1]; 0 when ``status == "no_goal"``.
      status: "ok", or "no_goal" when nothing could be extracted.
    """

    kind: str
    target: str | None = None
    relation: str | None = None
    reference: str | None = None
    text: str = ""
    confidence: float = 1.0
    status: GoalStatus = "ok"

    def __post_init__(self) -> None:
        if self.kind not in GOAL_KINDS:
            raise ValueError(f"kind must be one of {GOAL_KINDS}, got {self.kind!r}")
        if self.relation is not None and self.relation not in RELATIONS:
            raise ValueError(f"relation must be one of {RELATIONS} or None, got {self.relation!r}")
        if not 0.0 <= float(self.confidence) <= 1.0:
            raise ValueError(f"confidence must lie in [0, 1], got {self.confidence}")
        if self.status not in ("ok", "no_goal"):
            raise ValueError(f"status must be 'ok' or 'no_goal', got {self.status!r}")

    @classmethod
    def no_goal(cls, text: str = "") -> GoalDescription:
        """The defined result for an instruction nothing could be extracted from."""
        return cls(kind="object", text=text, confidence=0.0, status="no_goal")

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> GoalDescription:
        fields = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in fields})


@dataclasses.dataclass(frozen=True)
class PointResult:
    """A pointer's answer: pixel points (u right, v down) in the image it was given.

    Attributes:
      points_uv: float array ``[N, 2]`` of pixel coordinates, best first; ``N == 0`` unless
        ``status == "ok"``.
      status: "ok", or why there is no point ("no_point", "parse_error", "not_found").
      confidence: the pointer's "goal in view" score in [0, 1]; None (the default) means 1.0
        for an ok result and 0.0 for a failed one.
      goal_uv: ``[2]`` the pixel whose lifted point the navigator heads for, when the pointer
        tells it apart from its answer (None, the default: ``points_uv[0]``). The answer is a
        pixel on what the description names (what pointing accuracy scores); the goal pixel
        may lie elsewhere on it, e.g. nearest the centre of an area whose near side is all the
        frame shows. Only an ok result has one.
    """

    points_uv: np.ndarray
    status: PointStatus = "ok"
    confidence: float | None = None
    goal_uv: np.ndarray | None = None

    def __post_init__(self) -> None:
        pts = np.asarray(self.points_uv, dtype=np.float32).reshape(-1, 2)
        object.__setattr__(self, "points_uv", pts)
        if self.status == "ok" and len(pts) == 0:
            raise ValueError("a PointResult with status 'ok' needs at least one point")
        conf = self.confidence
        conf = (1.0 if self.status == "ok" else 0.0) if conf is None else float(conf)
        if not 0.0 <= conf <= 1.0:
            raise ValueError(f"PointResult.confidence must lie in [0, 1], got {self.confidence}")
        object.__setattr__(self, "confidence", conf)
        if self.goal_uv is not None:
            g = np.asarray(self.goal_uv, dtype=np.float32)
            if g.shape != (2,) or not np.isfinite(g).all():
                raise ValueError(
                    f"PointResult.goal_uv must be 2 finite numbers, got {self.goal_uv}"
                )
            if self.status != "ok":
                raise ValueError(f"a PointResult with status {self.status!r} has no goal_uv")
            object.__setattr__(self, "goal_uv", g)

    @property
    def goal_pixel(self) -> np.ndarray:
        """``[2]`` the pixel the navigator lifts: ``goal_uv``, or the best answer
        ``points_uv[0]``. Raises ValueError on a failed result (it has no pixel)."""
        if not self.ok:
            raise ValueError(f"a PointResult with status {self.status!r} has no goal pixel")
        return self.points_uv[0] if self.goal_uv is None else self.goal_uv

    @classmethod
    def failed(cls, status: PointStatus) -> PointResult:
        return cls(np.zeros((0, 2), np.float32), status)

    @property
    def ok(self) -> bool:
        return self.status == "ok"


_NUM = r"[-+]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][-+]?\d+)?"
_PAIR = re.compile(r"[\(\[]\s*(" + _NUM + r")\s*[,;\s]\s*(" + _NUM + r")\s*[\)\]]")
_BARE_PAIR = re.compile(r"(?<![\w.])(" + _NUM + r")\s*,\s*(" + _NUM + r")(?![\w.])")


def parse_points(text: object, max_points: int | None = None) -> np.ndarray:
    """The finite (x, y) pairs of an answer string, ``[N, 2]`` float64, in order.

    Reads "[(0.42, 0.61), (0.5, 0.5)]" inside any other text, "[x, y]" brackets, or one bare
    "0.4, 0.6" when there is no bracketed pair. Pairs with a NaN or infinite value are dropped.
    ``N == 0`` when nothing can be read (not a string, empty, no pair): callers decide whether
    that is an error. ``max_points`` keeps the first ones.
    """
    if not isinstance(text, str):
        return np.zeros((0, 2), np.float64)
    pairs = _PAIR.findall(text) or _BARE_PAIR.findall(text)
    vals = [(float(a), float(b)) for a, b in pairs]
    vals = [(x, y) for x, y in vals if math.isfinite(x) and math.isfinite(y)]
    if max_points is not None:
        vals = vals[: max(0, int(max_points))]
    return np.asarray(vals, np.float64).reshape(-1, 2)
