"""Entry, assignment and labelling: what annotators do.

The assignment is the one contended write path: many workers ask for their
next pair at once. On PostgreSQL each candidate pair's row is locked with
``SELECT ... FOR UPDATE SKIP LOCKED`` before its slots are counted, so two
transactions never count and fill the same pair's quota at once. SQLite has no row locks; there every
write transaction starts with ``BEGIN IMMEDIATE`` (settings), which takes the
database's write lock before the count, so the count-then-insert is
serialised just the same. Unique constraints back both: a worker never holds
a pair twice and holds at most one active assignment.
"""

from __future__ import annotations

import logging
import re
import secrets
from dataclasses import dataclass
from datetime import timedelta

import numpy as np
from django.contrib.auth.models import Group, User
from django.db import IntegrityError, connection, transaction
from django.db.models import Count, Exists, F, IntegerField, OuterRef, Q, Subquery
from django.db.models.functions import Coalesce
from django.utils import timezone

from ..models import (
    Assignment,
    Invitation,
    Label,
    Pair,
    Participation,
    Role,
    Study,
    Video,
)
from .data import ServiceError

logger = logging.getLogger(__name__)

CHOICES = ("left", "equal", "right")
PLATFORM_PARAMS = {
    "PROLIFIC_PID": "prolific_pid",
    "STUDY_ID": "platform_study_id",
    "SESSION_ID": "platform_session_id",
}
# The clip's length at 30 fps: a label set sent faster than this is flagged.
FPS = 30
# Invitation and resume tokens are secrets.token_urlsafe; anything else is not
# one and is refused before it reaches a query.
TOKEN_PATTERN = re.compile(r"[A-Za-z0-9_-]{1,64}")
_SUBMIT_TOKEN = re.compile(r"[A-Za-z0-9_.:-]{8,64}")


class NotYours(ServiceError):
    """The object belongs to someone else (or does not exist)."""


class Conflict(ServiceError):
    """The request clashes with what is stored (a different resend, expiry)."""


# --- entry -----------------------------------------------------------------


def _clean_platform_value(value: str) -> str:
    value = (value or "").strip()
    if len(value) > 64 or not all(c.isalnum() or c in "-_." for c in value):
        raise ServiceError(
            "platform parameters (PROLIFIC_PID, STUDY_ID, SESSION_ID) must be at "
            "most 64 letters, digits, '-', '_' or '.'"
        )
    return value


def participation_enter(
    *,
    study: Study,
    user: User | None,
    params: dict[str, str],
    via: str,
) -> Participation:
    """Join a study (creating an annotator account when none is logged in)."""
    platform = {
        field: _clean_platform_value(params.get(name, ""))
        for name, field in PLATFORM_PARAMS.items()
    }
    with transaction.atomic():
        if user is None or not user.is_authenticated:
            pid = platform["prolific_pid"]
            username = f"w-{pid}" if pid else f"w-{secrets.token_hex(6)}"
            user = User.objects.filter(username=username).first()
            if user is not None and not user_is_platform_worker(user=user):
                # Never hand out an account with a password (an admin named
                # "w-..."): this entry needs no credentials at all.
                user = None
                username = f"w-{secrets.token_hex(6)}"
            if user is None:
                user = User.objects.create_user(username=username)
                user.set_unusable_password()
                user.save()
            group, _ = Group.objects.get_or_create(name=Role.ANNOTATOR.value)
            user.groups.add(group)
        participation, created = Participation.objects.get_or_create(
            user=user, study=study, defaults={**platform, "entered_via": via}
        )
        if not created:
            changed = [
                f for f, v in platform.items() if v and getattr(participation, f) != v
            ]
            for field in changed:
                setattr(participation, field, platform[field])
            if changed:
                participation.save(update_fields=changed)
    return participation


def user_is_platform_worker(*, user: User) -> bool:
    """An account this module made for a worker: no password, no privileges."""
    return (
        not user.has_usable_password()
        and not user.is_staff
        and not user.is_superuser
        and not user.groups.exclude(name=Role.ANNOTATOR.value).exists()
    )


def invitation_use(*, token: str) -> Study:
    if not isinstance(token, str) or not TOKEN_PATTERN.fullmatch(token):
        raise NotYours("this invitation link is not valid")
    with transaction.atomic():
        invitation = (
            Invitation.objects.select_related("study").filter(token=token).first()
        )
        if invitation is None:
            raise NotYours("this invitation link is not valid")
        updated = Invitation.objects.filter(
            pk=invitation.pk, uses__lt=F("max_uses")
        ).update(uses=F("uses") + 1)
        if not updated:
            raise Conflict("this invitation link has been used up")
    return invitation.study


def invitation_accept(
    *, token: str, user: User | None, params: dict[str, str]
) -> Participation:
    """Use an invitation link and enter its study, in one transaction: an entry
    refused for its platform parameters does not use up the link."""
    with transaction.atomic():
        study = invitation_use(token=token)
        return participation_enter(
            study=study, user=user, params=params, via="invitation"
        )


def invitation_create(*, study: Study, max_uses: int = 1000) -> Invitation:
    if max_uses < 1:
        raise ServiceError("max_uses must be at least 1")
    return Invitation.objects.create(study=study, max_uses=max_uses)


def participation_consent(*, participation: Participation) -> None:
    if participation.consented_at is None:
        participation.consented_at = timezone.now()
        participation.save(update_fields=["consented_at"])


def participation_instructions_seen(*, participation: Participation) -> None:
    if participation.consented_at is None:
        raise Conflict("consent comes before the instructions")
    if participation.instructions_seen_at is None:
        participation.instructions_seen_at = timezone.now()
        participation.save(update_fields=["instructions_seen_at"])


# --- assignment ------------------------------------------------------------

# How many open pairs one request considers; the first still open under the
# lock is taken.
WINDOW = 20


def _live(now, prefix: str = "") -> Q:
    """Assignments that hold a pair's slot: submitted, or active and not lapsed.

    An active assignment past its expiry frees its slot at once, without any
    sweep; its owner finds it expired when they come back.
    """
    return Q(**{f"{prefix}status": Assignment.Status.SUBMITTED}) | Q(
        **{f"{prefix}status": Assignment.Status.ACTIVE, f"{prefix}expires_at__gte": now}
    )


def _submitted_count(participation: Participation) -> int:
    from ..selectors import participation_done_count

    return participation_done_count(participation=participation)


def _ready_pairs(study: Study):
    return Pair.objects.filter(
        study=study,
        video__status=Video.Status.READY,
        video_swapped__status=Video.Status.READY,
    )


def _wants_gold(participation: Participation, served: int) -> bool:
    rate = participation.study.gold_rate
    if rate <= 0:
        return False
    # Deterministic per worker and position, so a reload does not reroll.
    rng = np.random.default_rng([participation.pk, served, 7])
    return bool(rng.random() < rate)


def _candidate_window(participation: Participation, *, gold: bool, now) -> list[int]:
    """Pairs that look open, read without locks (re-checked under the lock)."""
    study = participation.study
    seen = Assignment.objects.filter(participation=participation, pair=OuterRef("pk"))
    candidates = _ready_pairs(study).filter(is_gold=gold).exclude(Exists(seen))
    if gold:  # every worker may see a gold pair: no quota
        pks = list(candidates.order_by("index").values_list("pk", flat=True)[:50])
        rng = np.random.default_rng([participation.pk, len(pks)])
        return [int(rng.choice(pks))] if pks else []
    live = Assignment.objects.filter(_live(now), pair=OuterRef("pk"))
    taken = Subquery(
        live.order_by().values("pair").annotate(n=Count("pk")).values("n"),
        output_field=IntegerField(),
    )
    # Overlap pairs that have started are filled before new pairs open, so
    # agreement can be computed early.
    started = list(
        candidates.filter(quota__gt=1)
        .annotate(taken=Coalesce(taken, 0))
        .filter(taken__gt=0, taken__lt=F("quota"))
        .order_by("-taken", "index")
        .values_list("pk", flat=True)[:WINDOW]
    )
    fresh = list(
        candidates.exclude(Exists(live))
        .order_by("index")
        .values_list("pk", flat=True)[: WINDOW - len(started)]
    )
    return started + fresh


def _first_open(window: list[int], *, now) -> int | None:
    """Under the transaction: the first pair of the window still open.

    PostgreSQL: each candidate's row is locked on its own, skipping rows
    another request holds (it is filling that pair right now), and counted
    after the lock is taken; every insert of an assignment for a pair happens
    while its row is locked, so the count is exact and requests spread over
    the window instead of waiting on each other. SQLite: the transaction
    began IMMEDIATE and holds the database's write lock, which serialises the
    same way; one grouped count serves the whole window, keeping the lock
    held for as short as possible.
    """
    if connection.features.has_select_for_update_skip_locked:
        for pk in window:
            quota = (
                Pair.objects.filter(pk=pk)
                .select_for_update(skip_locked=True)
                .values_list("quota", flat=True)
                .first()
            )
            if quota is None:
                continue  # locked by a concurrent request
            if Assignment.objects.filter(_live(now), pair_id=pk).count() < quota:
                return pk
        return None
    quotas = dict(Pair.objects.filter(pk__in=window).values_list("pk", "quota"))
    counts = dict(
        Assignment.objects.filter(_live(now), pair_id__in=window)
        .values("pair")
        .annotate(n=Count("pk"))
        .values_list("pair", "n")
    )
    return next((pk for pk in window if counts.get(pk, 0) < quotas.get(pk, 0)), None)


@dataclass(frozen=True)
class Next:
    assignment: Assignment | None
    done: int
    quota: int

    @property
    def finished(self) -> bool:
        return self.assignment is None and self.done >= self.quota


def _active(participation: Participation) -> Assignment | None:
    return (
        participation.assignments.select_related("pair__video", "pair__video_swapped")
        .filter(status=Assignment.Status.ACTIVE)
        .first()
    )


def assignment_next(*, participation: Participation) -> Next:
    """The worker's unfinished assignment, or a new one; none when finished
    or when no pair is open right now.

    The reads that pick candidates run outside any transaction; only the
    re-count and the insert hold the lock, so workers asking at once queue
    for milliseconds, not for the whole selection.
    """
    study = participation.study
    quota = study.labels_per_worker
    now = timezone.now()
    active = _active(participation)
    if active is not None and active.expires_at >= now:
        return Next(active, _submitted_count(participation), quota)
    done = _submitted_count(participation)
    if active is not None:
        Assignment.objects.filter(pk=active.pk, status=Assignment.Status.ACTIVE).update(
            status=Assignment.Status.EXPIRED
        )
    if done >= quota:
        return Next(None, done, quota)
    gold = _wants_gold(participation, participation.assignments.count())
    for _ in range(3):
        window = _candidate_window(participation, gold=gold, now=now)
        if not window and gold:
            gold = False
            window = _candidate_window(participation, gold=False, now=now)
        if not window:
            return Next(None, done, quota)
        with transaction.atomic():
            pair_id = window[0] if gold else _first_open(window, now=now)
            if pair_id is None:
                continue  # the window filled up meanwhile; look again
            swap_rng = np.random.default_rng([participation.pk, pair_id, 11])
            try:
                with transaction.atomic():
                    Assignment.objects.create(
                        participation=participation,
                        pair_id=pair_id,
                        swapped=bool(swap_rng.integers(2)),
                        is_gold=gold,
                        expires_at=now
                        + timedelta(minutes=study.assignment_expiry_minutes),
                    )
            except IntegrityError:
                pass  # the same worker asked twice at once; the other one won
        # Read back after the lock is released: the new assignment, or the one
        # a concurrent request of the same worker created.
        assignment = _active(participation)
        if assignment is not None:
            return Next(assignment, done, quota)
        now = timezone.now()
    return Next(None, done, quota)


# --- submitting labels -----------------------------------------------------


@dataclass(frozen=True)
class Submitted:
    assignment: Assignment
    created: bool
    done: int
    quota: int


def _preference(choice: str, swapped: bool) -> int:
    value = {"left": 1, "equal": 0, "right": -1}[choice]
    return -value if swapped else value


def _check_label_set(study: Study, labels, submit_token, time_on_task_ms) -> None:
    names = [a["name"] for a in study.attributes]
    if not isinstance(labels, dict):
        raise ServiceError("labels must be an object mapping attribute to choice")
    unknown = sorted(set(labels) - set(names))
    if unknown:
        shown = ", ".join(
            name[:40] if name.isprintable() else repr(name[:40]) for name in unknown[:5]
        )
        raise ServiceError(f"attributes not in this study: {shown}")
    missing = [n for n in names if n not in labels]
    if missing:
        raise ServiceError(f"missing labels for: {', '.join(missing)}")
    bad = {k: v for k, v in labels.items() if v not in CHOICES}
    if bad:
        name = sorted(bad)[0]
        raise ServiceError(
            f"label for {name} must be one of left, equal, right; "
            f"got {repr(bad[name])[:40]}"
        )
    if not isinstance(submit_token, str) or not _SUBMIT_TOKEN.fullmatch(submit_token):
        raise ServiceError(
            "submit_token must be a string of 8 to 64 letters, digits, "
            "'-', '_', '.' or ':'"
        )
    if time_on_task_ms is not None and (
        not isinstance(time_on_task_ms, int)
        or isinstance(time_on_task_ms, bool)
        or not 0 <= time_on_task_ms <= 24 * 3600 * 1000
    ):
        raise ServiceError("time_on_task_ms must be an integer from 0 to 86400000")


def label_set_submit(
    *,
    participation: Participation,
    assignment_id: int,
    labels: dict,
    submit_token: str,
    time_on_task_ms: int | None,
) -> Submitted:
    """Store one label set. A resend with the same token returns the stored one."""
    study = participation.study
    assignment = (
        Assignment.objects.select_related("pair")
        .filter(pk=assignment_id, participation=participation)
        .first()
    )
    if assignment is None:
        raise NotYours(f"assignment {assignment_id} is not one of yours")
    _check_label_set(study, labels, submit_token, time_on_task_ms)

    with transaction.atomic():
        # PostgreSQL: a double click's two requests queue here, and the second
        # finds the first's label set (SQLite: BEGIN IMMEDIATE does the same).
        locked = Assignment.objects.select_related("pair")
        if connection.features.has_select_for_update:
            locked = locked.select_for_update(of=("self",))
        assignment = locked.get(pk=assignment.pk)
        if assignment.status == Assignment.Status.SUBMITTED:
            if assignment.submit_token == submit_token:
                return Submitted(
                    assignment,
                    False,
                    _submitted_count(participation),
                    study.labels_per_worker,
                )
            raise Conflict(f"assignment {assignment_id} has been submitted already")
        now = timezone.now()
        if (
            assignment.status == Assignment.Status.EXPIRED
            or assignment.expires_at < now
        ):
            raise Conflict(
                f"assignment {assignment_id} expired; the page will load your next pair"
            )
        Label.objects.bulk_create(
            [
                Label(
                    assignment=assignment,
                    attribute=name,
                    choice=labels[name],
                    preference=_preference(labels[name], assignment.swapped),
                )
                for name in (a["name"] for a in study.attributes)
            ]
        )
        server_ms = int((now - assignment.created_at).total_seconds() * 1000)
        clip_ms = int(study.segment_length / FPS * 1000)
        measured = time_on_task_ms if time_on_task_ms is not None else server_ms
        assignment.status = Assignment.Status.SUBMITTED
        assignment.submitted_at = now
        assignment.submit_token = submit_token
        assignment.time_on_task_ms = time_on_task_ms
        assignment.server_time_ms = server_ms
        assignment.flagged_fast = min(measured, server_ms) < clip_ms
        assignment.save(
            update_fields=[
                "status",
                "submitted_at",
                "submit_token",
                "time_on_task_ms",
                "server_time_ms",
                "flagged_fast",
            ]
        )
        done = _submitted_count(participation)
        if done >= study.labels_per_worker and not participation.completed_at:
            participation.completed_at = now
            participation.completion_code = secrets.token_hex(4).upper()
            participation.save(update_fields=["completed_at", "completion_code"])
    return Submitted(assignment, True, done, study.labels_per_worker)
