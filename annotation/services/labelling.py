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
from django.db.models import F
from django.utils import timezone

from ..models import (
    Assignment,
    EntryRefusal,
    Invitation,
    Label,
    Pair,
    Participation,
    Role,
    Study,
    Video,
)
from .errors import ServiceError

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
#
# Identity comes from the browser session, never from the URL: platform IDs
# (PROLIFIC_PID) are not secrets. An account made here has no password, so the
# only ways into it are the entry that made it (in the browser that made it)
# and its participations' resume links. A platform ID takes part in a study
# once: the same ID arriving from another browser is refused, and the refusal
# is recorded for the quality page.

# How long a new invitation link can be used, unless the admin says otherwise.
INVITATION_DAYS = 14
INVITATION_MAX_DAYS = 365


class AlreadyTakingPart(Conflict):
    """The platform ID takes part already, from another browser."""

    def __init__(self, *, study=None, questionnaire=None, pid: str, via: str):
        self.study, self.questionnaire = study, questionnaire
        self.pid, self.via = pid, via
        what = "study" if study is not None else "questionnaire"
        super().__init__(
            f"the platform ID {pid} is already taking part in this {what} from "
            "another browser"
        )


def entry_refusal_record(*, refusal: AlreadyTakingPart, user_agent: str = "") -> None:
    """Store a refused entry (outside the refused entry's transaction)."""
    EntryRefusal.objects.create(
        study=refusal.study,
        questionnaire=refusal.questionnaire,
        prolific_pid=refusal.pid,
        entered_via=refusal.via,
        user_agent=(user_agent or "")[:200],
    )


def _clean_platform_value(value: str) -> str:
    value = (value or "").strip()
    if len(value) > 64 or not all(c.isalnum() or c in "-_." for c in value):
        raise ServiceError(
            "platform parameters (PROLIFIC_PID, STUDY_ID, SESSION_ID) must be at "
            "most 64 letters, digits, '-', '_' or '.'"
        )
    return value


def platform_fields(params: dict[str, str]) -> dict[str, str]:
    """The platform parameters as model fields, checked."""
    return {
        field: _clean_platform_value(params.get(name, ""))
        for name, field in PLATFORM_PARAMS.items()
    }


def platform_account_create(*, prefix: str, role: Role) -> User:
    """A fresh account without a password for a platform worker."""
    user = User.objects.create_user(username=f"{prefix}-{secrets.token_hex(6)}")
    user.set_unusable_password()
    user.save()
    group, _ = Group.objects.get_or_create(name=role.value)
    user.groups.add(group)
    return user


def entrant(model, *, user: User | None, pid: str, **scope):
    """Who enters, and the row of ``model`` (Participation, Respondent) they
    have in ``scope`` already: the session's user, or (None, None) when nobody
    is logged in or the browser brings someone else's platform ID."""
    if user is None or not user.is_authenticated:
        return None, None
    known = model.objects.filter(user=user).values_list("prolific_pid", flat=True)
    if another_person(user, pid, known):
        return None, None
    return user, model.objects.filter(user=user, **scope).first()


def entry_own(rows, *, user: User | None, params: dict[str, str]):
    """The row of ``rows`` (one study's participations, one questionnaire's
    respondents) that the browser's session has already, if the link it came
    back through is for the same person. Refuses bad platform parameters."""
    pid = platform_fields(params)["prolific_pid"]
    if user is None or not user.is_authenticated:
        return None
    own = rows.filter(user=user).first()
    if own is None:
        return None
    return None if another_person(user, pid, [own.prolific_pid]) else own


def another_person(user: User, pid: str, platform_ids) -> bool:
    """Whether a platform worker's browser now brings a different platform ID
    (someone else at the same computer): they get an account of their own."""
    if not pid or not user_opens_by_link(user=user):
        return False
    return any(known and known != pid for known in platform_ids)


def participation_enter(
    *,
    study: Study,
    user: User | None,
    params: dict[str, str],
    via: str,
) -> Participation:
    """Join a study as ``user`` (the browser's session), or with a new account
    when nobody is logged in. Raises AlreadyTakingPart when the platform ID
    takes part already from another browser."""
    platform = platform_fields(params)
    pid = platform["prolific_pid"]
    with transaction.atomic():
        user, own = entrant(Participation, user=user, pid=pid, study=study)
        if own is not None:
            changed = [
                f
                for f, v in platform.items()
                if v and not getattr(own, f) and f != "prolific_pid"
            ]
            if pid and not own.prolific_pid:
                if Participation.objects.filter(study=study, prolific_pid=pid).exists():
                    raise AlreadyTakingPart(study=study, pid=pid, via=via)
                changed.append("prolific_pid")
            for field in changed:
                setattr(own, field, platform[field])
            if changed:
                own.save(update_fields=changed)
            return own
        if pid and Participation.objects.filter(study=study, prolific_pid=pid).exists():
            raise AlreadyTakingPart(study=study, pid=pid, via=via)
        if user is None:
            user = platform_account_create(prefix="w", role=Role.ANNOTATOR)
        try:
            with transaction.atomic():
                return Participation.objects.create(
                    user=user, study=study, entered_via=via, **platform
                )
        except IntegrityError:
            # The same ID entered at the same moment from two browsers.
            raise AlreadyTakingPart(study=study, pid=pid, via=via) from None


def _passwordless_in(user: User, roles: set[str]) -> bool:
    return (
        not user.has_usable_password()
        and not user.is_staff
        and not user.is_superuser
        and not user.groups.exclude(name__in=roles).exists()
    )


def user_is_platform_worker(*, user: User) -> bool:
    """An account this module made for a worker: no password, no privileges."""
    return _passwordless_in(user, {Role.ANNOTATOR.value})


def user_opens_by_link(*, user: User) -> bool:
    """An account made for a platform worker (no password, no privileges):
    a resume link may open it."""
    return _passwordless_in(user, {Role.ANNOTATOR.value, Role.EVALUATOR.value})


def account_move_to_this_browser(*, user: User) -> None:
    """A resume link opened in another browser: the account's sessions
    elsewhere end (a new unusable password changes the session hash that
    Django checks on every request), so the work continues in one browser.
    Call it before logging the new browser in."""
    user.set_unusable_password()
    user.save(update_fields=["password"])


def _invitation(token: str) -> Invitation:
    if not isinstance(token, str) or not TOKEN_PATTERN.fullmatch(token):
        raise NotYours("this invitation link is not valid")
    invitation = Invitation.objects.select_related("study").filter(token=token).first()
    if invitation is None:
        raise NotYours("this invitation link is not valid")
    return invitation


def participation_own(
    *, study: Study, user: User | None, params: dict[str, str]
) -> Participation | None:
    """The participation the browser's session has in ``study`` already, if
    the link it came back through is for the same person."""
    return entry_own(study.participations.all(), user=user, params=params)


def invitation_open(
    *, token: str, user: User | None, params: dict[str, str]
) -> tuple[Invitation, Participation | None]:
    """What opening a link (a GET) finds: the invitation, and the browser's
    own participation when it takes part already (it continues, whatever the
    link's state). Raises when a newcomer cannot use the link; uses nothing."""
    invitation = _invitation(token)
    own = participation_own(study=invitation.study, user=user, params=params)
    if own is None:
        refusal = invitation.refusal(timezone.now())
        if refusal:
            raise Conflict(refusal)
    return invitation, own


def _invitation_take(invitation: Invitation) -> None:
    """Take one slot of a link found usable: a conditional UPDATE, so two
    entries never take its last slot, nor one after it was withdrawn."""
    now = timezone.now()
    updated = (
        Invitation.objects.filter(
            pk=invitation.pk, uses__lt=F("max_uses"), revoked_at__isnull=True
        )
        .exclude(expires_at__lte=now)
        .update(uses=F("uses") + 1)
    )
    if not updated:
        invitation.refresh_from_db()
        raise Conflict(
            invitation.refusal(now) or "this invitation link has been used up"
        )


def invitation_accept(
    *, token: str, user: User | None, params: dict[str, str]
) -> Participation:
    """Use an invitation link and enter its study, in one transaction: an entry
    refused for its platform parameters does not use up the link, and a
    browser that already takes part continues without using a slot."""
    with transaction.atomic():
        invitation, own = invitation_open(token=token, user=user, params=params)
        if own is not None:
            return own
        participation = participation_enter(
            study=invitation.study, user=user, params=params, via="invitation"
        )
        _invitation_take(invitation)
        return participation


def invitation_create(
    *, study: Study, max_uses: int = 1000, days: float = INVITATION_DAYS
) -> Invitation:
    if max_uses < 1:
        raise ServiceError("max_uses must be at least 1")
    if not 0 < days <= INVITATION_MAX_DAYS:
        raise ServiceError(
            f"an invitation is valid for more than 0 and at most "
            f"{INVITATION_MAX_DAYS} days, got {days}"
        )
    return Invitation.objects.create(
        study=study,
        max_uses=max_uses,
        expires_at=timezone.now() + timedelta(days=days),
    )


def invitation_revoke(*, invitation: Invitation) -> Invitation:
    """Withdraw a link: nobody new enters through it; those who entered stay."""
    if invitation.revoked_at is None:
        invitation.revoked_at = timezone.now()
        invitation.save(update_fields=["revoked_at"])
    return invitation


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


# Selecting and submitting run on every labelling request, so their queries
# are plain SQL: the ORM takes longer to compile them than the database takes
# to answer them. Names come from the models; values are parameters, each
# converted by its model field where the row is written.
_PAIR = Pair._meta.db_table
_ASSIGNMENT = Assignment._meta.db_table
_VIDEO = Video._meta.db_table


def _rows(sql: str, params: list) -> list[tuple]:
    with connection.cursor() as cursor:
        cursor.execute(sql, params)
        return cursor.fetchall()


def _insert(instance) -> None:
    """INSERT one new row as ``instance.save()`` would (defaults, auto_now_add,
    each field's own conversion), without compiling a query; sets its pk."""
    meta = instance._meta
    fields = [f for f in meta.concrete_fields if f is not meta.pk]
    values = [
        f.get_db_prep_save(f.pre_save(instance, True), connection) for f in fields
    ]
    quote = connection.ops.quote_name
    ((pk,),) = _rows(
        f"INSERT INTO {meta.db_table} ({', '.join(quote(f.column) for f in fields)}) "
        f"VALUES ({', '.join(['%s'] * len(fields))}) RETURNING {quote(meta.pk.column)}",
        values,
    )
    instance.pk = pk
    instance._state.adding, instance._state.db = False, connection.alias


def _update(instance, names: list[str]) -> None:
    """``instance.save(update_fields=names)`` as one plain UPDATE."""
    meta = instance._meta
    fields = [meta.get_field(name) for name in names]
    quote = connection.ops.quote_name
    with connection.cursor() as cursor:
        cursor.execute(
            f"UPDATE {meta.db_table} SET "
            + ", ".join(f"{quote(f.column)} = %s" for f in fields)
            + f" WHERE {quote(meta.pk.column)} = %s",
            [
                *(
                    f.get_db_prep_save(getattr(instance, f.attname), connection)
                    for f in fields
                ),
                instance.pk,
            ],
        )


def _live_sql(alias: str, now) -> tuple[str, list]:
    """The condition (and its parameters) that the assignment row `alias`
    holds a pair's slot: submitted, or active and not lapsed.

    An active assignment past its expiry frees its slot at once, without any
    sweep; its owner finds it expired when they come back.
    """
    return (
        f"({alias}.status = %s OR ({alias}.status = %s AND {alias}.expires_at >= %s))",
        [
            Assignment.Status.SUBMITTED,
            Assignment.Status.ACTIVE,
            connection.ops.adapt_datetimefield_value(now),
        ],
    )


def _taken_sql(now) -> tuple[str, list]:
    """The count of slots taken on pair row ``p`` (a correlated subquery)."""
    live, live_params = _live_sql("a", now)
    return (
        f"(SELECT COUNT(*) FROM {_ASSIGNMENT} a WHERE a.pair_id = p.id AND {live})",
        live_params,
    )


def _served_and_done(participation: Participation) -> tuple[int, int]:
    """Pairs the worker has been given, and label sets they have stored."""
    ((served, done),) = _rows(
        f"SELECT COUNT(*), COALESCE(SUM(CASE WHEN status = %s THEN 1 ELSE 0 END), 0) "
        f"FROM {_ASSIGNMENT} WHERE participation_id = %s",
        [Assignment.Status.SUBMITTED, participation.pk],
    )
    return int(served), int(done)


def _wants_gold(participation: Participation, served: int) -> bool:
    rate = participation.study.gold_rate
    if rate <= 0:
        return False
    # Deterministic per worker and position, so a reload does not reroll.
    rng = np.random.default_rng([participation.pk, served, 7])
    return bool(rng.random() < rate)


def _candidate_window(participation: Participation, *, gold: bool, now) -> list[int]:
    """Pairs that look open, read without locks (re-checked under the lock):
    both videos ready, not filled, never given to this worker."""
    index = connection.ops.quote_name("index")
    ready = Video.Status.READY
    candidates = (
        f"FROM {_PAIR} p "
        f"JOIN {_VIDEO} v ON v.id = p.video_id AND v.status = %s "
        f"JOIN {_VIDEO} vs ON vs.id = p.video_swapped_id AND vs.status = %s "
        f"WHERE p.study_id = %s AND p.is_gold = %s AND p.filled = %s "
        f"AND NOT EXISTS (SELECT 1 FROM {_ASSIGNMENT} seen "
        f"WHERE seen.pair_id = p.id AND seen.participation_id = %s)"
    )
    params = [ready, ready, participation.study_id, gold, False, participation.pk]
    if gold:  # every worker may see a gold pair: no quota
        pks = [
            pk
            for (pk,) in _rows(
                f"SELECT p.id {candidates} ORDER BY p.{index} LIMIT 50", params
            )
        ]
        rng = np.random.default_rng([participation.pk, len(pks)])
        return [int(rng.choice(pks))] if pks else []
    live, live_params = _live_sql("a", now)
    taken, taken_params = _taken_sql(now)
    # Overlap pairs that have started are filled before new pairs open, so
    # agreement can be computed early.
    started = [
        pk
        for (pk,) in _rows(
            f"SELECT id FROM (SELECT p.id, p.{index} AS position, p.quota, "
            f"{taken} AS taken {candidates} AND p.quota > 1) c "
            f"WHERE c.taken > 0 AND c.taken < c.quota "
            f"ORDER BY c.taken DESC, c.position LIMIT %s",
            [*taken_params, *params, WINDOW],
        )
    ]
    fresh = [
        pk
        for (pk,) in _rows(
            f"SELECT p.id {candidates} AND NOT EXISTS "
            f"(SELECT 1 FROM {_ASSIGNMENT} a WHERE a.pair_id = p.id AND {live}) "
            f"ORDER BY p.{index} LIMIT %s",
            [*params, *live_params, WINDOW - len(started)],
        )
    ]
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
    taken_sql, taken_params = _taken_sql(now)
    if connection.features.has_select_for_update_skip_locked:
        for pk in window:
            locked = _rows(
                f"SELECT quota FROM {_PAIR} WHERE id = %s FOR UPDATE SKIP LOCKED", [pk]
            )
            if not locked:
                continue  # locked by a concurrent request
            # Counted in a statement of its own, after the lock is held.
            ((taken,),) = _rows(
                f"SELECT {taken_sql} FROM {_PAIR} p WHERE p.id = %s",
                [*taken_params, pk],
            )
            if taken < locked[0][0]:
                return pk
        return None
    marks = ", ".join(["%s"] * len(window))
    open_now = {
        pk
        for pk, quota, taken in _rows(
            f"SELECT p.id, p.quota, {taken_sql} FROM {_PAIR} p WHERE p.id IN ({marks})",
            [*taken_params, *window],
        )
        if taken < quota
    }
    return next((pk for pk in window if pk in open_now), None)


@dataclass(frozen=True)
class Next:
    assignment: Assignment | None
    done: int
    quota: int

    @property
    def finished(self) -> bool:
        return self.assignment is None and self.done >= self.quota

    @property
    def video_url(self) -> str:
        """The pair video as this assignment shows it (sides swapped or not)."""
        if self.assignment is None:
            return ""
        return Video.url_of(self.assignment.shown_file or "")


def _active(participation: Participation) -> Assignment | None:
    """The worker's active assignment, carrying the file of the video it
    shows as `shown_file`."""
    found = list(
        Assignment.objects.raw(
            f"SELECT a.*, CASE WHEN a.swapped THEN vs.file ELSE v.file END "
            f"AS shown_file FROM {_ASSIGNMENT} a "
            f"JOIN {_PAIR} p ON p.id = a.pair_id "
            f"LEFT JOIN {_VIDEO} v ON v.id = p.video_id "
            f"LEFT JOIN {_VIDEO} vs ON vs.id = p.video_swapped_id "
            f"WHERE a.participation_id = %s AND a.status = %s",
            [participation.pk, Assignment.Status.ACTIVE],
        )
    )
    return found[0] if found else None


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
    served, done = _served_and_done(participation)
    if active is not None and active.expires_at >= now:
        return Next(active, done, quota)
    if active is not None:
        Assignment.objects.filter(pk=active.pk, status=Assignment.Status.ACTIVE).update(
            status=Assignment.Status.EXPIRED
        )
    if done >= quota:
        return Next(None, done, quota)
    gold = _wants_gold(participation, served)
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
                    _insert(
                        Assignment(
                            participation=participation,
                            pair_id=pair_id,
                            swapped=bool(swap_rng.integers(2)),
                            is_gold=gold,
                            expires_at=now
                            + timedelta(minutes=study.assignment_expiry_minutes),
                        )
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
    mine = f"SELECT * FROM {_ASSIGNMENT} WHERE id = %s AND participation_id = %s"
    in_range = 0 < assignment_id < 2**63  # a database id; larger ones exist nowhere
    if not in_range or not _rows(mine, [assignment_id, participation.pk]):
        raise NotYours(f"assignment {assignment_id} is not one of yours")
    _check_label_set(study, labels, submit_token, time_on_task_ms)

    with transaction.atomic():
        # PostgreSQL: a double click's two requests queue here, and the second
        # finds the first's label set (SQLite: BEGIN IMMEDIATE does the same).
        if connection.features.has_select_for_update:
            mine += " FOR UPDATE"
        (assignment,) = Assignment.objects.raw(mine, [assignment_id, participation.pk])
        if assignment.status == Assignment.Status.SUBMITTED:
            if assignment.submit_token == submit_token:
                return Submitted(
                    assignment,
                    False,
                    _served_and_done(participation)[1],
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
        # One multi-row INSERT (bulk_create builds a model per label first).
        rows = [
            (
                assignment.pk,
                name,
                labels[name],
                _preference(labels[name], assignment.swapped),
                connection.ops.adapt_datetimefield_value(now),
            )
            for name in (a["name"] for a in study.attributes)
        ]
        with connection.cursor() as cursor:
            cursor.execute(
                f"INSERT INTO {Label._meta.db_table} "
                f"(assignment_id, attribute, choice, preference, created_at) VALUES "
                + ", ".join(["(%s, %s, %s, %s, %s)"] * len(rows)),
                [value for row in rows for value in row],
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
        _update(
            assignment,
            [
                "status",
                "submitted_at",
                "submit_token",
                "time_on_task_ms",
                "server_time_ms",
                "flagged_fast",
            ],
        )
        with connection.cursor() as cursor:
            cursor.execute(
                f"UPDATE {_PAIR} SET filled = %s WHERE id = %s AND is_gold = %s "
                f"AND quota <= (SELECT COUNT(*) FROM {_ASSIGNMENT} "
                f"WHERE pair_id = %s AND status = %s)",
                [
                    True,
                    assignment.pair_id,
                    False,
                    assignment.pair_id,
                    Assignment.Status.SUBMITTED,
                ],
            )
        done = _served_and_done(participation)[1]
        if done >= study.labels_per_worker and not participation.completed_at:
            participation.completed_at = now
            participation.completion_code = secrets.token_hex(4).upper()
            participation.save(update_fields=["completed_at", "completion_code"])
    return Submitted(assignment, True, done, study.labels_per_worker)
