"""Binary classifier metrics for Stage I: accuracy, balanced accuracy, ROC-AUC, F1, ECE."""

from __future__ import annotations

from typing import Any

import numpy as np


def roc_auc(y: np.ndarray, p: np.ndarray) -> float | None:
    """Mann–Whitney form (ties count half); None when only one class is present."""
    y = y.astype(bool)
    n_pos, n_neg = int(y.sum()), int((~y).sum())
    if n_pos == 0 or n_neg == 0:
        return None
    order = np.argsort(p, kind="mergesort")
    ranks = np.empty(len(p))
    sorted_p = p[order]
    # Average ranks over ties.
    i = 0
    while i < len(p):
        j = i
        while j + 1 < len(p) and sorted_p[j + 1] == sorted_p[i]:
            j += 1
        ranks[order[i : j + 1]] = 0.5 * (i + j) + 1
        i = j + 1
    return float((ranks[y].sum() - n_pos * (n_pos + 1) / 2) / (n_pos * n_neg))


def calibration(
    y: np.ndarray, p: np.ndarray, bins: int = 10
) -> tuple[float, list[dict[str, float]]]:
    """Expected calibration error over equal-width bins, and the reliability table."""
    edges = np.linspace(0, 1, bins + 1)
    idx = np.clip(np.digitize(p, edges) - 1, 0, bins - 1)
    ece = 0.0
    table = []
    for b in range(bins):
        sel = idx == b
        if not sel.any():
            continue
        conf = float(p[sel].mean())
        freq = float(y[sel].mean())
        ece += sel.mean() * abs(conf - freq)
        table.append({"lo": float(edges[b]), "hi": float(edges[b + 1]), "n": int(sel.sum()),
                      "mean_p": conf, "frac_coop": freq})  # fmt: skip
    return float(ece), table


def classifier_metrics(y: np.ndarray, p: np.ndarray, threshold: float = 0.5) -> dict[str, Any]:
    y = y.astype(int)
    pred = (p >= threshold).astype(int)
    tp = int(((pred == 1) & (y == 1)).sum())
    tn = int(((pred == 0) & (y == 0)).sum())
    fp = int(((pred == 1) & (y == 0)).sum())
    fn = int(((pred == 0) & (y == 1)).sum())
    n = len(y)
    tpr = tp / (tp + fn) if tp + fn else None
    tnr = tn / (tn + fp) if tn + fp else None
    bal = None if tpr is None or tnr is None else (tpr + tnr) / 2
    prec = tp / (tp + fp) if tp + fp else None
    f1 = 2 * prec * tpr / (prec + tpr) if prec and tpr else 0.0
    ece, table = calibration(y, p)
    return {
        "n": n,
        "coop_share": float(y.mean()) if n else None,
        "accuracy": (tp + tn) / n if n else None,
        "balanced_accuracy": bal,
        "roc_auc": roc_auc(y, p),
        "f1": f1,
        "confusion": {"tp": tp, "fp": fp, "tn": tn, "fn": fn},
        "ece": ece,
        "mean_p": float(p.mean()) if n else None,
        "reliability": table,
    }
