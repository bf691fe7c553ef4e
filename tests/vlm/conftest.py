"""Fixtures shared by the spnav_vlm tests: one tiny Qwen2.5-VL and one MiniLM encoder per session."""

import pytest

from tests.vlm.tiny_qwen import make_tiny_qwen


@pytest.fixture(scope="session")
def tiny_qwen_dir(tmp_path_factory):
    """A directory holding a random tiny Qwen2.5-VL, its BPE tokenizer and image processor."""
    pytest.importorskip("transformers")
    return make_tiny_qwen(tmp_path_factory.mktemp("tiny_qwen"))


@pytest.fixture(scope="session")
def minilm():
    """The packaged MiniLM sentence encoder (loads offline, ~5 s)."""
    pytest.importorskip("sentence_transformers")
    from spnav_vlm.embeddings import MiniLMEncoder

    return MiniLMEncoder()
