"""spnav_vlm: torch + transformers reasoners, category grounding and NaviPoint pointers.

Importing the package imports no torch. Modules: ``grounding`` (phrase -> objectType),
``reasoners`` (RuleReasoner, TransformersReasoner, OpenAIReasoner), ``navipoint`` (Qwen2.5-VL
pointer), ``train`` (``python -m spnav_vlm.train``), ``registry`` (names for the CLI),
``navipoint_lite`` / ``train_lite`` (the CPU pointing model), ``train_cli`` (the trainers'
command lines).
"""

__all__ = ["registry"]
