"""Calibrating a pointer's "goal in view" score on val (issue 20): logistic fits, reliability.

A pointer's raw evidence (a peak's mass, a mask's class probability and size, ...) is mapped to a
probability that the goal is in view *and* the pointer points on it, by logistic regression on
val frames. Everything here is plain numpy on small arrays: N frames, F features.

- :func:`fit_logistic`: ridge-regularised logistic regression by Newton's method.
- :func:`out_of_fold`: the same fit's predictions, each frame scored by a fit that did not see it.
- :func:`reliability`: the reliability diagram's bins; :func:`expected_calibration_error`.
- :func:`balanced_threshold`: the threshold that maximises balanced accuracy.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "fit_logistic",
    "predict",
    "out_of_fold",
    "reliability",
    "expected_calibration_error",
    "balanced_threshold",
    "auc",
]


def _design(x) -> np.ndarray:
    x = np.asarray(x, np.float64)
    if x.ndim == 1:
        x = x[:, None]
    if x.ndim != 2:
        raise ValueError(f"features must be [N] or [N, F], got shape {x.shape}")
    if not np.isfinite(x).all():
        raise ValueError("features must be finite")
    return x


def fit_logistic(x, y, ridge: float = 1e-3, iters: int = 100) -> tuple[np.ndarray, float]:
    """Weights ``[F]`` and bias of ``P(y=1|x) = sigmoid(x @ w + b)``.

    Minimises the mean negative log-likelihood plus ``ridge / 2 * (|w|^2 + b^2)`` (the ridge
    keeps separable data finite) by Newton steps.

    Args:
      x: ``[N]`` or ``[N, F]`` finite features.
      y: ``[N]`` labels in {0, 1}.
    """
    x = _design(x)
    y = np.asarray(y, np.float64).reshape(-1)
    if len(y) != len(x) or len(y) == 0:
        raise ValueError(f"need as many labels as frames (>0), got {len(y)} and {len(x)}")
    if not np.isin(y, (0.0, 1.0)).all():
        raise ValueError("labels must be 0 or 1")
    if ridge <= 0:
        raise ValueError(f"ridge must be > 0, got {ridge}")
    n, f = x.shape
    a = np.concatenate([x, np.ones((n, 1))], axis=1)
    theta = np.zeros(f + 1)
    for _ in range(iters):
        p = 1.0 / (1.0 + np.exp(-(a @ theta)))
        grad = a.T @ (p - y) / n + ridge * theta
        hess = (a * (p * (1 - p))[:, None]).T @ a / n + ridge * np.eye(f + 1)
        step = np.linalg.solve(hess, grad)
        theta -= step
        if np.abs(step).max() < 1e-10:
            break
    return theta[:f].copy(), float(theta[f])


def predict(x, w, b: float) -> np.ndarray:
    """``[N]`` calibrated probabilities ``sigmoid(x @ w + b)``."""
    z = _design(x) @ np.asarray(w, np.float64).reshape(-1) + float(b)
    return 1.0 / (1.0 + np.exp(-z))


def out_of_fold(x, y, folds: int = 2, ridge: float = 1e-3) -> np.ndarray:
    """``[N]`` predictions where frame ``i`` is scored by the fit on the frames of the other
    folds (frame ``i`` lies in fold ``i % folds``)."""
    x = _design(x)
    y = np.asarray(y, np.float64).reshape(-1)
    if folds < 2:
        raise ValueError(f"folds must be >= 2, got {folds}")
    fold = np.arange(len(y)) % folds
    out = np.zeros(len(y))
    for k in range(folds):
        w, b = fit_logistic(x[fold != k], y[fold != k], ridge)
        out[fold == k] = predict(x[fold == k], w, b)
    return out


def reliability(conf, y, n_bins: int = 10) -> list[dict]:
    """The reliability diagram: for each of ``n_bins`` equal-width bins of ``conf`` in [0, 1],
    its frame count, mean confidence and observed frequency of ``y`` (None when empty)."""
    conf = np.asarray(conf, np.float64).reshape(-1)
    y = np.asarray(y, np.float64).reshape(-1)
    edges = np.linspace(0.0, 1.0, n_bins + 1)
    idx = np.clip(np.searchsorted(edges, conf, side="right") - 1, 0, n_bins - 1)
    rows = []
    for k in range(n_bins):
        sel = idx == k
        rows.append(
            {
                "bin": [float(edges[k]), float(edges[k + 1])],
                "n": int(sel.sum()),
                "mean_confidence": float(conf[sel].mean()) if sel.any() else None,
                "frequency": float(y[sel].mean()) if sel.any() else None,
            }
        )
    return rows


def expected_calibration_error(rows: list[dict]) -> float:
    """The count-weighted mean |confidence - frequency| over :func:`reliability`'s bins."""
    n = sum(r["n"] for r in rows)
    if n == 0:
        return float("nan")
    return float(
        sum(r["n"] * abs(r["mean_confidence"] - r["frequency"]) for r in rows if r["n"]) / n
    )


def balanced_threshold(conf, y, grid=None) -> tuple[float, float]:
    """``(threshold, balanced accuracy)``: the grid value ``t`` maximising the mean of the true
    positive rate of ``conf >= t`` and the true negative rate of ``conf < t`` (first on ties)."""
    conf = np.asarray(conf, np.float64).reshape(-1)
    y = np.asarray(y).reshape(-1).astype(bool)
    grid = np.linspace(0.02, 0.98, 49) if grid is None else np.asarray(grid, np.float64)
    best_t, best = float(grid[0]), -1.0
    for t in grid:
        tpr = float(np.mean(conf[y] >= t)) if y.any() else 0.0
        tnr = float(np.mean(conf[~y] < t)) if (~y).any() else 0.0
        if (tpr + tnr) / 2 > best + 1e-12:
            best_t, best = float(t), (tpr + tnr) / 2
    return best_t, best


def auc(score, y) -> float:
    """The area under the ROC curve of ``score`` for labels ``y`` (ties count half)."""
    score = np.asarray(score, np.float64).reshape(-1)
    y = np.asarray(y).reshape(-1).astype(bool)
    pos, neg = score[y], score[~y]
    if len(pos) == 0 or len(neg) == 0:
        return float("nan")
    gt = np.mean(pos[:, None] > neg[None, :])
    eq = np.mean(pos[:, None] == neg[None, :])
    return float(gt + 0.5 * eq)
