"""spnav_vlm: torch + transformers reasoners, category grounding and NaviPoint pointers."""
