"""How well probabilities answer a yes/no question: ψ's "prehensile" against simulator labels or the oracle, for
training runs' held-out evaluations (`runs`) and for `gp3 eval-nets` (`eval_nets`)."""

from __future__ import annotations

import numpy as np

CALIBRATION_BINS = 10


def binary_metrics(prob: np.ndarray, truth: np.ndarray, bins: int = CALIBRATION_BINS, threshold: float = 0.5
                   ) -> dict[str, float]:
    """Scores of probabilities prob [n] against boolean truth [n] (prob > threshold says "prehensile"): accuracy,
    precision, recall,
    false_prehensile (false positives over all answers), positives (rate of true ones), ece (expected
    calibration error over `bins` equal-width bins) and the count n."""
    prob, truth = np.asarray(prob, np.float64), np.asarray(truth, bool)
    if prob.shape != truth.shape or prob.ndim != 1:
        raise ValueError(f"prob and truth must be [n] alike, got {prob.shape} and {truth.shape}")
    n = len(prob)
    if n == 0:
        return {"n": 0}
    pred = prob > threshold
    tp, fp = float((pred & truth).sum()), float((pred & ~truth).sum())
    which = np.minimum((prob * bins).astype(int), bins - 1)
    ece = sum(abs(prob[which == b].mean() - truth[which == b].mean()) * (which == b).sum() / n
              for b in range(bins) if (which == b).any())
    return {"n": n, "accuracy": float((pred == truth).mean()), "precision": tp / max(int(pred.sum()), 1),
            "recall": tp / max(int(truth.sum()), 1), "false_prehensile": fp / n, "positives": float(truth.mean()),
            "ece": float(ece)}


def safe_threshold(prob: np.ndarray, truth: np.ndarray, max_false: float = 0.03) -> dict[str, float]:
    """The lowest threshold on a 0.01 grid in [0.5, 0.99] whose false "prehensile" rate is at most `max_false`,
    with the accuracy and recall it gives (threshold None when no grid point gets there): the planner's
    `SearchConfig.threshold` that trades recall for fewer collisions."""
    for t in np.round(np.arange(0.5, 1.0, 0.01), 2):
        m = binary_metrics(prob, truth, threshold=float(t))
        if m["n"] and m["false_prehensile"] <= max_false:
            return {"threshold": float(t), **{k: m[k] for k in ("accuracy", "recall", "false_prehensile")}}
    return {"threshold": None}
