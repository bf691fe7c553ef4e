"""Fixtures for the spnav_vlm tests: one tiny Qwen2.5-VL and one MiniLM encoder per session."""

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


@pytest.fixture(scope="module")
def torch_one_thread():
    """One intra-op thread for the tiny models: on a shared 2-core CPU more threads only thrash."""
    torch = pytest.importorskip("torch")
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
