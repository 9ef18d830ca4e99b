"""The thesis' leave-one-out study: each map image in turn is matched against all the others.

Pairwise counts are computed once per unordered pair (brute force reads both directions off one
distance matrix), so held-out image i against image j uses forward = F[i, j], reverse = F[j, i].
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from visloc.engine import Executor
from visloc.matching.nn import KdTreeIndex, match_counts, use_brute_force
from visloc.matching.options import MatchOptions
from visloc.matching.scores import image_scores

LOO_SCORES = ("sum", "max", "2min")


@dataclass(frozen=True)
class PairwiseCounts:
    """forward[i, j]: ratio-test matches from image i to image j; mutual is symmetric."""

    forward: np.ndarray
    mutual: np.ndarray
    seconds: float


def pairwise_counts(
    descriptors: list[np.ndarray],
    options: MatchOptions,
    executor: Executor,
    progress: Callable[[int, int], None] | None = None,
) -> PairwiseCounts:
    """Match counts between every pair of images (diagonal left at zero)."""
    n = len(descriptors)
    forward = np.zeros((n, n), dtype=np.int32)
    mutual = np.zeros((n, n), dtype=np.int32)
    trees: list[KdTreeIndex | None] = [
        None
        if all(use_brute_force(len(d), len(e), options) for e in descriptors)
        else KdTreeIndex(d, options)
        for d in descriptors
    ]
    started = time.perf_counter()

    def row(i: int) -> tuple[int, list[tuple[int, int, int]]]:
        out = []
        for j in range(i + 1, n):
            c = match_counts(descriptors[i], descriptors[j], options, trees[i], trees[j])
            out.append((c.forward, c.reverse, c.mutual))
        return i, out

    for done, (i, out) in enumerate(executor.map(row, range(n)), start=1):
        if out:
            values = np.array(out, dtype=np.int32)
            forward[i, i + 1 :] = values[:, 0]
            forward[i + 1 :, i] = values[:, 1]
            mutual[i, i + 1 :] = mutual[i + 1 :, i] = values[:, 2]
        if progress is not None:
            progress(done, n)
    return PairwiseCounts(forward, mutual, time.perf_counter() - started)


def place_scores(
    counts: PairwiseCounts, place_index: np.ndarray, n_places: int, score: str
) -> np.ndarray:
    """(n_images, n_places): each held-out image's best score over every other place image."""
    # ``score`` is a ScoreName the caller checked (a Literal, typed here as a plain string).
    scores = image_scores(counts.forward, counts.forward.T, counts.mutual, score)  # type: ignore[arg-type]
    np.fill_diagonal(scores, -np.inf)
    result = np.full((len(scores), n_places), -np.inf)
    for p in range(n_places):
        members = place_index == p
        if members.any():
            result[:, p] = scores[:, members].max(axis=1)
    return result


@dataclass(frozen=True)
class LooResult:
    """Per-score classification results of a leave-one-out run."""

    score: str
    predicted: np.ndarray
    truth: np.ndarray
    place_scores: np.ndarray
    fpr: np.ndarray
    tpr: np.ndarray
    auc: float

    @property
    def accuracy(self) -> float:
        """Share of held-out images classified into their own place."""
        return float(np.mean(self.predicted == self.truth))


def evaluate_loo(
    counts: PairwiseCounts, place_index: np.ndarray, n_places: int, score: str
) -> LooResult:
    """Classify every held-out image by the place with the highest score; ROC of the score.

    The ROC pairs each held-out image with every place that has another image: the true place
    is a positive, the others negatives, as the score threshold moves.
    """
    per_place = place_scores(counts, place_index, n_places, score)
    predicted = per_place.argmax(axis=1)
    labels = np.zeros_like(per_place, dtype=bool)
    labels[np.arange(len(place_index)), place_index] = True
    valid = np.isfinite(per_place)
    y_true, y_score = labels[valid], per_place[valid]
    if y_true.all() or not y_true.any():
        fpr, tpr, auc = np.array([0.0, 1.0]), np.array([0.0, 1.0]), float("nan")
    else:
        from sklearn.metrics import roc_auc_score, roc_curve  # slow to import: only here

        fpr, tpr, _ = roc_curve(y_true, y_score)
        auc = float(roc_auc_score(y_true, y_score))
    return LooResult(score, predicted, place_index.copy(), per_place, fpr, tpr, auc)


def per_place_table(result: LooResult, place_names: list[str]) -> list[dict[str, object]]:
    """Rows (place, images, misclassified, error %) like the thesis' Table 2, plus a total."""
    rows: list[dict[str, object]] = []
    for p, name in enumerate(place_names):
        members = result.truth == p
        n = int(members.sum())
        if n == 0:
            continue
        wrong = int((result.predicted[members] != p).sum())
        rows.append(
            {
                "place": name,
                "images": n,
                "misclassified": wrong,
                "error_pct": round(100.0 * wrong / n, 2),
            }
        )
    total = len(result.truth)
    wrong = int((result.predicted != result.truth).sum())
    rows.append(
        {
            "place": "all",
            "images": total,
            "misclassified": wrong,
            "error_pct": round(100.0 * wrong / max(total, 1), 2),
        }
    )
    return rows
