"""Reasoners and pointers by name, for the ``spnav`` CLI (the composition root).

Importing this module imports no torch; each factory imports what its backend needs.

Reasoners: ``rule`` (RuleReasoner, MiniLM grounding loaded lazily, synonym-only where
sentence-transformers is missing), ``rule-synonyms`` (never loads MiniLM), ``transformers`` (a local
chat model: ``model_path`` or ``$SPNAV_REASONER_MODEL``), ``openai`` (``base_url`` / ``model`` or
``$SPNAV_OPENAI_BASE_URL`` / ``$SPNAV_OPENAI_MODEL``, key from ``$OPENAI_API_KEY`` or the variable
named by ``api_key_env``).

Pointers: ``navipoint`` (Qwen2.5-VL: ``model_path`` or ``$SPNAV_NAVIPOINT_MODEL``),
``navipoint-lite`` (the committed NaviPoint-lite checkpoint, or ``checkpoint_dir``),
``seg-pointer`` (RGB-D category segmentation + the dataset's relation geometry: the committed
checkpoint, or ``checkpoint_dir`` or ``$SPNAV_SEG_POINTER_CHECKPOINT``, e.g. a run of
``spnav_vlm.pointer_seg_train``; :mod:`spnav_vlm.pointer_seg`).
"""

from __future__ import annotations

import os
from typing import Any

__all__ = ["REASONERS", "POINTERS", "make_reasoner", "make_pointer"]

REASONERS: tuple[str, ...] = ("rule", "rule-synonyms", "transformers", "openai")
POINTERS: tuple[str, ...] = ("navipoint", "navipoint-lite", "seg-pointer")


def _path(kw: dict[str, Any], key: str, env: str, what: str) -> str:
    path = kw.pop(key, None) or os.environ.get(env)
    if not path:
        raise ValueError(f"the {what} needs {key}=... or the environment variable {env}")
    return str(path)


def make_reasoner(name: str, **kw: Any):
    """A reasoner by name (see the module docstring); ``kw`` go to its constructor."""
    if name == "rule":
        from spnav_vlm.grounding import Grounder, try_default_encoder
        from spnav_vlm.reasoners import RuleReasoner

        return RuleReasoner(Grounder(encoder_factory=try_default_encoder, **kw))
    if name == "rule-synonyms":
        from spnav_vlm.grounding import Grounder
        from spnav_vlm.reasoners import RuleReasoner

        return RuleReasoner(Grounder(None, **kw))
    if name == "transformers":
        from spnav_vlm.reasoners import TransformersReasoner

        path = _path(kw, "model_path", "SPNAV_REASONER_MODEL", "transformers reasoner")
        return TransformersReasoner(path, **kw)
    if name == "openai":
        from spnav_vlm.reasoners import OpenAIReasoner

        kw.setdefault(
            "base_url", os.environ.get("SPNAV_OPENAI_BASE_URL", "https://api.openai.com/v1")
        )
        kw.setdefault("model", os.environ.get("SPNAV_OPENAI_MODEL", "gpt-4o"))
        return OpenAIReasoner(**kw)
    raise ValueError(f"unknown reasoner {name!r}; choose from: {', '.join(REASONERS)}")


def make_pointer(name: str, **kw: Any):
    """A pointer by name (see the module docstring); ``kw`` go to its constructor."""
    if name == "navipoint":
        from spnav_vlm.navipoint import NaviPointPointer

        path = _path(kw, "model_path", "SPNAV_NAVIPOINT_MODEL", "navipoint pointer")
        return NaviPointPointer(path, **kw)
    if name == "navipoint-lite":
        from spnav_vlm.navipoint_lite import NaviPointLitePointer

        return NaviPointLitePointer(**kw)
    if name == "seg-pointer":
        from spnav_vlm.pointer_seg import SegPointer

        kw.setdefault("checkpoint_dir", os.environ.get("SPNAV_SEG_POINTER_CHECKPOINT") or None)
        return SegPointer(**kw)
    raise ValueError(f"unknown pointer {name!r}; choose from: {', '.join(POINTERS)}")
