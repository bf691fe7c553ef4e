"""Pointer-confidence calibration, checked against scipy's optimiser and an explicit ROC area."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import minimize

from spnav_jax.eval import calibration as cal


def _objective(theta, x, y, ridge):
    z = x @ theta[:-1] + theta[-1]
    nll = np.mean(np.logaddexp(0.0, z) - y * z)
    return nll + ridge / 2 * np.sum(theta**2)


def test_fit_matches_scipy_on_the_same_objective():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(4000, 3))
    y = (rng.uniform(size=4000) < 1 / (1 + np.exp(-(x @ [2.0, -1.0, 0.5] - 0.3)))).astype(float)
    w, b = cal.fit_logistic(x, y, ridge=1e-2)
    ref = minimize(_objective, np.zeros(4), args=(x, y, 1e-2), method="BFGS", tol=1e-10).x
    np.testing.assert_allclose(np.r_[w, b], ref, atol=1e-4)
    # and, with a weak ridge, close to the generating coefficients
    w, b = cal.fit_logistic(x, y, ridge=1e-5)
    np.testing.assert_allclose(np.r_[w, b], [2.0, -1.0, 0.5, -0.3], atol=0.4)


def test_separable_data_stays_finite_and_ranks_perfectly():
    x = np.r_[np.linspace(-2, -0.1, 20), np.linspace(0.1, 2, 20)]
    y = (x > 0).astype(float)
    w, b = cal.fit_logistic(x, y)
    p = cal.predict(x, w, b)
    assert np.isfinite(w).all() and np.isfinite(b)
    assert cal.auc(p, y) == 1.0
    t, ba = cal.balanced_threshold(p, y)
    assert ba == 1.0 and p[y == 1].min() >= t > p[y == 0].max()


def test_reliability_bins_and_ece():
    conf = np.array([0.05, 0.05, 0.95, 0.95, 0.55])
    y = np.array([0, 0, 1, 1, 0])
    rows = cal.reliability(conf, y, n_bins=10)
    assert [r["n"] for r in rows] == [2, 0, 0, 0, 0, 1, 0, 0, 0, 2]
    assert rows[9]["frequency"] == 1.0 and rows[1]["mean_confidence"] is None
    # |0.05-0|*2 + |0.55-0|*1 + |0.95-1|*2, over 5
    assert cal.expected_calibration_error(rows) == pytest.approx((0.1 + 0.55 + 0.1) / 5)
    assert cal.reliability([1.0], [1])[-1]["n"] == 1  # 1.0 lands in the last bin


def test_out_of_fold_never_scores_a_frame_with_its_own_fit():
    rng = np.random.default_rng(1)
    x = rng.normal(size=(60, 1))
    y = (x[:, 0] > 0).astype(float)
    oof = cal.out_of_fold(x, y, folds=2)
    fold = np.arange(60) % 2
    w, b = cal.fit_logistic(x[fold == 1], y[fold == 1])
    np.testing.assert_allclose(oof[fold == 0], cal.predict(x[fold == 0], w, b))


@settings(max_examples=30, deadline=None)
@given(st.lists(st.tuples(st.floats(0, 1), st.booleans()), min_size=2, max_size=30))
def test_auc_equals_the_pairwise_definition(pairs):
    s = np.array([p[0] for p in pairs])
    y = np.array([p[1] for p in pairs])
    got = cal.auc(s, y)
    if y.all() or not y.any():
        assert np.isnan(got)
        return
    wins = [1.0 if a > b else 0.5 if a == b else 0.0 for a in s[y] for b in s[~y]]
    assert got == pytest.approx(np.mean(wins))


def test_bad_input_is_named():
    with pytest.raises(ValueError, match="labels"):
        cal.fit_logistic([0.0, 1.0], [0, 2])
    with pytest.raises(ValueError, match="finite"):
        cal.fit_logistic([0.0, np.nan], [0, 1])
    with pytest.raises(ValueError, match="as many"):
        cal.fit_logistic([0.0, 1.0], [0])
    with pytest.raises(ValueError, match="ridge"):
        cal.fit_logistic([0.0, 1.0], [0, 1], ridge=0)
