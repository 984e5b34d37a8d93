"""Active pair selection: ask annotators about the pairs the ensemble disputes.

Each member m of a trained ensemble gives P_m,i = P_i[tau1 > tau2] (eq. (1)
of `learning.models.asm`) for a candidate pair. Where the members agree the label
would teach little; where they disagree about which side is stronger, a
label settles it. Two scores per pair, summed over the chosen attributes:

* ``"variance"``: Var_m(P_m,i), the spread of the members' probabilities;
* ``"vote"``: the fraction of members whose preferred side (P_m,i > 0.5)
  differs from the ensemble mean's.

    chosen = select_active_pairs(asm, pool_obs1, pool_obs2, k=100)
    chosen.indices   # (100,) into the pool, most disputed first
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal, Protocol

import numpy as np

Method = Literal["variance", "vote"]


class PairScorer(Protocol):
    """What selection needs of a model (`learning.models.asm.TrainedASM` has it)."""

    attributes: tuple[str, ...]

    def pair_probabilities(
        self,
        obs1: np.ndarray,
        obs2: np.ndarray,
        *,
        batch_size: int = ...,
        progress: bool = ...,
    ) -> np.ndarray: ...


@dataclass(frozen=True)
class ActiveSelection:
    indices: np.ndarray  # (k,) int64 into the candidates, highest score first
    scores: np.ndarray  # (N,) float64 score of every candidate


def pair_disagreement(
    probabilities: np.ndarray,
    *,
    attribute_mask: np.ndarray | None = None,
    method: Method = "variance",
) -> np.ndarray:
    """Disagreement score (N,) from member probabilities (E, N, k).

    ``attribute_mask`` (k,) bool chooses the attributes that count (None:
    all); a higher score means the members dispute the pair more.
    """
    probabilities = np.asarray(probabilities, dtype=np.float64)
    if probabilities.ndim != 3:
        raise ValueError(f"probabilities must be (E, N, k), got {probabilities.shape}")
    k = probabilities.shape[2]
    weights = (
        np.ones(k) if attribute_mask is None else np.asarray(attribute_mask, float)
    )
    if weights.shape != (k,):
        raise ValueError(f"attribute_mask must have shape ({k},), got {weights.shape}")
    if method == "variance":
        per_attribute = probabilities.var(axis=0)  # (N, k)
    elif method == "vote":
        mean_side = probabilities.mean(axis=0) > 0.5  # (N, k)
        member_side = probabilities > 0.5  # (E, N, k)
        per_attribute = (member_side != mean_side).mean(axis=0)  # (N, k)
    else:
        raise ValueError(f"method must be 'variance' or 'vote', got {method!r}")
    return per_attribute @ weights  # (N,)


def select_active_pairs(
    asm: PairScorer,
    obs1: np.ndarray,
    obs2: np.ndarray,
    k: int,
    *,
    attributes: Sequence[str] | None = None,
    method: Method = "variance",
    exclude: np.ndarray | None = None,
    batch_size: int = 512,
    progress: bool = False,
) -> ActiveSelection:
    """The ``k`` candidate pairs (N, L, d) x 2 the ensemble disputes most.

    ``attributes`` limits the score to those attributes (None: all the
    model's). ``exclude`` (N,) bool marks candidates never to choose (already
    labelled). Ties keep the candidates' order.
    """
    if k < 0:
        raise ValueError(f"k must be >= 0, got {k}")
    names = tuple(asm.attributes)
    if attributes is None:
        attribute_mask = np.ones(len(names), dtype=bool)
    else:
        unknown = sorted(set(attributes) - set(names))
        if unknown:
            raise ValueError(
                f"unknown attributes {unknown}; the model has {list(names)}"
            )
        attribute_mask = np.isin(names, list(attributes))
    probabilities = asm.pair_probabilities(
        obs1, obs2, batch_size=batch_size, progress=progress
    )  # (E, N, k)
    scores = pair_disagreement(
        probabilities, attribute_mask=attribute_mask, method=method
    )
    ranking = np.argsort(-scores, kind="stable")  # (N,)
    if exclude is not None:
        exclude = np.asarray(exclude, dtype=bool)
        if exclude.shape != scores.shape:
            raise ValueError(
                f"exclude must have shape {scores.shape}, got {exclude.shape}"
            )
        ranking = ranking[~exclude[ranking]]
    return ActiveSelection(indices=ranking[:k].astype(np.int64), scores=scores)
