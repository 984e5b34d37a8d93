"""Combining a crowd's overlapping labels: one label per pair and attribute.

A study shows some pairs to several workers (overlap and gold pairs). Training
can take the labels as they are (``all``: every label set is one training
pair, so a pair labelled three times counts three times), or one label per
pair per attribute:

* ``majority``: the most frequent of Left / Equal / Right; a tie is Equal
  (the workers disagree about the direction, or as many say Equal as not).
* ``dawid_skene``: Dawid and Skene's (1979) latent-class model, fitted by EM
  with crowd-kit's maintained implementation, one model per attribute with
  three classes. Each worker gets a 3x3 confusion matrix, so a worker who
  always answers Equal, or answers at random, weighs little, and gold pairs
  (whose script label is known) fix their true class during the fit.

Labels are integers in {-1, 0, 1} in any fixed sign convention (the
aggregation is symmetric in the sign). Each function returns, per pair, the
row of its first label set, so the caller keeps that row's segments and
replaces its labels.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

AGGREGATIONS = {
    "all": "every label set as it is",
    "majority": "majority vote per pair (ties: Equal)",
    "dawid_skene": "Dawid-Skene per attribute (crowd-kit), gold pairs fixed",
}
CLASSES = (-1, 0, 1)


@dataclass(frozen=True)
class Aggregated:
    rows: np.ndarray  # (P,) index of each pair's first label set
    labels: np.ndarray  # (P, A) int8 in {-1, 0, 1}
    # Dawid-Skene only: each worker's estimated chance of giving the true
    # class, averaged over the attributes (weighted by the class priors).
    worker_skill: dict[int, float]


def _check(items: np.ndarray, workers: np.ndarray, labels: np.ndarray) -> None:
    if labels.ndim != 2 or len(items) != len(labels) or len(workers) != len(labels):
        raise ValueError(
            f"items {items.shape}, workers {workers.shape} and labels "
            f"{labels.shape} must describe the same (N,) rows, labels (N, A)"
        )
    bad = ~np.isin(labels, CLASSES)
    if bad.any():
        raise ValueError(f"labels must be -1, 0 or 1, got {labels[bad][0]}")


def _first_rows(items: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(unique items in order of first appearance, their first row index)."""
    _, first = np.unique(items, return_index=True)
    first = np.sort(first)
    return items[first], first


def majority_vote(
    items: np.ndarray, workers: np.ndarray, labels: np.ndarray
) -> Aggregated:
    items, workers, labels = np.asarray(items), np.asarray(workers), np.asarray(labels)
    _check(items, workers, labels)
    unique, rows = _first_rows(items)
    out = np.zeros((len(unique), labels.shape[1]), dtype=np.int8)
    for i, item in enumerate(unique):
        mine = labels[items == item]  # (k, A)
        for a in range(labels.shape[1]):
            counts = np.array([(mine[:, a] == c).sum() for c in CLASSES])
            winners = np.flatnonzero(counts == counts.max())
            out[i, a] = CLASSES[winners[0]] if len(winners) == 1 else 0
    return Aggregated(rows=rows, labels=out, worker_skill={})


def dawid_skene(
    items: np.ndarray,
    workers: np.ndarray,
    labels: np.ndarray,
    *,
    gold: dict[int, np.ndarray] | None = None,
    n_iter: int = 100,
) -> Aggregated:
    """``gold`` maps an item to its known labels (A,), e.g. the script's."""
    import pandas as pd
    from crowdkit.aggregation import DawidSkene

    items, workers, labels = np.asarray(items), np.asarray(workers), np.asarray(labels)
    _check(items, workers, labels)
    unique, rows = _first_rows(items)
    out = np.zeros((len(unique), labels.shape[1]), dtype=np.int8)
    skill_sum: dict[int, float] = {int(w): 0.0 for w in np.unique(workers)}
    for a in range(labels.shape[1]):
        frame = pd.DataFrame(
            {"task": items, "worker": workers, "label": labels[:, a].astype(int)}
        )
        true = (
            pd.Series({item: int(v[a]) for item, v in gold.items()}, dtype=int)
            if gold
            else None
        )
        model = DawidSkene(n_iter=n_iter)
        with warnings.catch_warnings():
            # crowd-kit 1.4 uses pandas' inplace= and copy= (deprecated in
            # pandas 3, which still honours them; pyproject keeps pandas < 4).
            warnings.filterwarnings("ignore", module="crowdkit")
            model.fit(frame, true_labels=true)
        if model.labels_ is None or model.errors_ is None or model.priors_ is None:
            raise RuntimeError("DawidSkene.fit left no labels, errors or priors")
        predicted = model.labels_.reindex(unique)
        out[:, a] = predicted.fillna(0).astype(int).to_numpy()
        # errors_: index (worker, observed label), columns: the true label.
        errors, priors = model.errors_, model.priors_
        for worker in skill_sum:
            skill_sum[worker] += float(
                sum(
                    priors.get(c, 0.0) * errors.at[(worker, c), c]
                    for c in priors.index
                    if (worker, c) in errors.index and c in errors.columns
                )
            )
    skills = {w: s / labels.shape[1] for w, s in skill_sum.items()}
    return Aggregated(rows=rows, labels=out, worker_skill=skills)


def aggregate(
    method: str,
    items: np.ndarray,
    workers: np.ndarray,
    labels: np.ndarray,
    *,
    gold: dict[int, np.ndarray] | None = None,
) -> Aggregated:
    """Aggregate by ``method`` (a key of AGGREGATIONS)."""
    if method == "all":
        items, workers, labels = map(np.asarray, (items, workers, labels))
        _check(items, workers, labels)
        return Aggregated(
            rows=np.arange(len(items)),
            labels=labels.astype(np.int8),
            worker_skill={},
        )
    if method == "majority":
        return majority_vote(items, workers, labels)
    if method == "dawid_skene":
        return dawid_skene(items, workers, labels, gold=gold)
    raise ValueError(
        f"unknown label aggregation {method!r}; choose one of {', '.join(AGGREGATIONS)}"
    )
