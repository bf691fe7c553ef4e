import numpy as np


def test_minilm_batches_and_memoises(minilm):
    texts = ["sofa", "couch", "sofa", "coffee table"]
    vecs = minilm(texts)
    assert vecs.shape == (4, minilm.dim) and vecs.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(vecs, axis=1), 1.0, atol=1e-5)
    np.testing.assert_array_equal(vecs[0], vecs[2])
    # synonyms are closer than unrelated furniture
    assert vecs[0] @ vecs[1] > vecs[0] @ vecs[3]
    # a cached text returns the same vector as a fresh batch containing it
    np.testing.assert_allclose(minilm(["couch"])[0], vecs[1], atol=1e-6)
    assert minilm([]).shape == (0, minilm.dim)


def test_minilm_rejects_a_bare_string(minilm):
    import pytest

    with pytest.raises(TypeError, match="list of texts"):
        minilm("sofa")
