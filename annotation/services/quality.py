"""Services for label quality: excluding and re-including workers.

An excluded worker's labels stay stored (the quality dashboard can still show
them) but are left out of the agreement figures and of training exports
unless those are asked to include them.
"""

from __future__ import annotations

from django.db import transaction

from ..models import Participation, Study
from .errors import ServiceError

__all__ = [
    "MIN_GOLD_LABELS",
    "worker_set_excluded",
    "workers_exclude_below",
]

# Gold judgements (one per scripted attribute of a gold pair) a worker needs
# before a gold-accuracy threshold is applied: with fewer, one slip decides.
MIN_GOLD_LABELS = 6
_REASON_MAX = Participation._meta.get_field("excluded_reason").max_length


def worker_set_excluded(
    *, participation: Participation, excluded: bool, reason: str = ""
) -> Participation:
    """Exclude a worker from the study's training data, or include them again."""
    reason = (reason or "").strip()
    if excluded and not reason:
        reason = "excluded by an admin"
    participation.excluded = bool(excluded)
    participation.excluded_reason = reason[:_REASON_MAX] if excluded else ""
    participation.save(update_fields=["excluded", "excluded_reason"])
    return participation


def workers_exclude_below(
    *,
    study: Study,
    min_gold_accuracy: float,
    min_gold_labels: int = MIN_GOLD_LABELS,
) -> list[Participation]:
    """Exclude every included worker whose gold accuracy is below the threshold.

    ``min_gold_accuracy`` is a share from 0 to 1. Workers with fewer than
    ``min_gold_labels`` gold judgements are left alone, and no one is
    included again. Returns the workers excluded now.
    """
    from ..quality import worker_quality

    if not 0.0 <= min_gold_accuracy <= 1.0:
        raise ServiceError(
            f"min_gold_accuracy must be a share from 0 to 1, got {min_gold_accuracy}"
        )
    if min_gold_labels < 1:
        raise ServiceError(f"min_gold_labels must be at least 1, got {min_gold_labels}")
    below = {
        w.participation_id: w.gold
        for w in worker_quality(study=study, with_skill=False)
        if not w.excluded
        and w.gold.n >= min_gold_labels
        and w.gold.value < min_gold_accuracy
    }
    excluded = []
    with transaction.atomic():
        for participation in Participation.objects.filter(
            study=study, pk__in=list(below)
        ).order_by("pk"):
            gold = below[participation.pk]
            excluded.append(
                worker_set_excluded(
                    participation=participation,
                    excluded=True,
                    reason=(
                        f"gold accuracy {gold.percent:.0f}% ({gold.agree}/{gold.n}) "
                        f"below {100 * min_gold_accuracy:.0f}%"
                    ),
                )
            )
    return excluded
