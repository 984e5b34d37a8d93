"""The container every learner of feedback reads: pairs of segments with a
label per attribute, in this project's sign convention (+1: the first
segment shows the attribute more strongly)."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np


@dataclass
class FeedbackPairs:
    """Pairs of segments with one label per attribute.

    ``labels[n, i]`` is 1 when the first segment shows attribute i more
    strongly, -1 when the second does, 0 when they are equal; ``mask[n, i]``
    is False when pair n has no label for attribute i (the label is then
    ignored). ``lengths1``/``lengths2`` give the valid states of each
    segment when they are padded to a common L (None: all L are valid).
    """

    obs1: np.ndarray  # (N, L, obs_dim) float32
    obs2: np.ndarray  # (N, L, obs_dim) float32
    labels: np.ndarray  # (N, k) int8 in {1, 0, -1}
    mask: np.ndarray  # (N, k) bool
    attributes: tuple[str, ...]  # (k,) names, in output order
    lengths1: np.ndarray | None = None  # (N,) int64 valid states of obs1
    lengths2: np.ndarray | None = None  # (N,) int64 valid states of obs2

    def __post_init__(self) -> None:
        self.obs1 = np.asarray(self.obs1, dtype=np.float32)
        self.obs2 = np.asarray(self.obs2, dtype=np.float32)
        self.labels = np.asarray(self.labels).astype(np.int8, copy=False)
        self.mask = np.asarray(self.mask).astype(bool, copy=False)
        self.attributes = tuple(self.attributes)
        for name in ("lengths1", "lengths2"):
            value = getattr(self, name)
            if value is not None:
                setattr(self, name, np.asarray(value, dtype=np.int64))
        self.validate()

    def __len__(self) -> int:
        return len(self.labels)

    @property
    def segment_length(self) -> int:
        return int(self.obs1.shape[1])

    @property
    def obs_dim(self) -> int:
        return int(self.obs1.shape[2])

    def validate(self) -> None:
        """Raise ``ValueError`` naming the field whose shape or values are wrong."""
        if self.obs1.ndim != 3:
            raise ValueError(
                f"FeedbackPairs.obs1 must be (N, L, obs_dim), got {self.obs1.shape}"
            )
        if self.obs2.shape != self.obs1.shape:
            raise ValueError(
                f"FeedbackPairs.obs2 has shape {self.obs2.shape}, obs1 {self.obs1.shape}"
            )
        n, length, _ = self.obs1.shape
        k = len(self.attributes)
        if k == 0 or len(set(self.attributes)) != k:
            raise ValueError(
                f"FeedbackPairs.attributes must be distinct names, got {self.attributes}"
            )
        for name in ("labels", "mask"):
            if getattr(self, name).shape != (n, k):
                raise ValueError(
                    f"FeedbackPairs.{name} must have shape {(n, k)}, "
                    f"got {getattr(self, name).shape}"
                )
        if not np.isin(self.labels, (-1, 0, 1)).all():
            raise ValueError("FeedbackPairs.labels must be 1, 0 or -1")
        for name in ("lengths1", "lengths2"):
            value = getattr(self, name)
            if value is None:
                continue
            if value.shape != (n,):
                raise ValueError(
                    f"FeedbackPairs.{name} must have shape {(n,)}, got {value.shape}"
                )
            if n and (value.min() < 1 or value.max() > length):
                raise ValueError(f"FeedbackPairs.{name} must lie in [1, {length}]")
        if not (np.isfinite(self.obs1).all() and np.isfinite(self.obs2).all()):
            raise ValueError("FeedbackPairs observations contain NaN or inf")

    def subset(self, indices: Sequence[int] | np.ndarray) -> FeedbackPairs:
        """The pairs at ``indices``, in that order (copies)."""
        indices = np.asarray(indices, dtype=np.int64)
        return FeedbackPairs(
            obs1=self.obs1[indices],
            obs2=self.obs2[indices],
            labels=self.labels[indices],
            mask=self.mask[indices],
            attributes=self.attributes,
            lengths1=None if self.lengths1 is None else self.lengths1[indices],
            lengths2=None if self.lengths2 is None else self.lengths2[indices],
        )

    @staticmethod
    def concatenate(parts: Sequence[FeedbackPairs]) -> FeedbackPairs:
        """Join pair sets with the same attributes and segment shape."""
        if not parts:
            raise ValueError("concatenate needs at least one FeedbackPairs")
        first = parts[0]
        for part in parts[1:]:
            if part.attributes != first.attributes:
                raise ValueError(
                    f"cannot join pairs of attributes {part.attributes} and {first.attributes}"
                )
        any_lengths = any(
            p.lengths1 is not None or p.lengths2 is not None for p in parts
        )

        def lengths(part: FeedbackPairs, value: np.ndarray | None) -> np.ndarray:
            return np.full(len(part), part.segment_length) if value is None else value

        return FeedbackPairs(
            obs1=np.concatenate([p.obs1 for p in parts]),
            obs2=np.concatenate([p.obs2 for p in parts]),
            labels=np.concatenate([p.labels for p in parts]),
            mask=np.concatenate([p.mask for p in parts]),
            attributes=first.attributes,
            lengths1=np.concatenate([lengths(p, p.lengths1) for p in parts])
            if any_lengths
            else None,
            lengths2=np.concatenate([lengths(p, p.lengths2) for p in parts])
            if any_lengths
            else None,
        )

    def fingerprint(self) -> str:
        """sha256 of every array, to tell whether a checkpoint saw these pairs."""
        digest = hashlib.sha256()
        digest.update(json.dumps(list(self.attributes)).encode())
        for array in (
            self.obs1,
            self.obs2,
            self.labels,
            self.mask,
            self.lengths1,
            self.lengths2,
        ):
            if array is None:
                digest.update(b"none")
                continue
            digest.update(f"{array.dtype.str}:{array.shape}".encode())
            digest.update(np.ascontiguousarray(array).data)
        return digest.hexdigest()
