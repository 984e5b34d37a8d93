"""Selectors: functions that read. Views and templates get their data here."""

from __future__ import annotations

import posixpath
from pathlib import Path

from django.contrib.auth.models import User
from django.db.models import Count, Q

from . import services
from .models import (
    Assignment,
    BehaviourDataset,
    Job,
    ModelArtifact,
    Participation,
    Role,
    Study,
    Video,
)


def user_is_admin(user: User) -> bool:
    return user.is_authenticated and (
        user.is_superuser or user.groups.filter(name=Role.ADMIN.value).exists()
    )


# --- what an admin may manage ------------------------------------------------
#
# A study is managed by its owner and by superusers; everything hanging off a
# study (jobs, exports, invitations, workers, models) follows the study. The
# views look objects up through these querysets, so another study's admin
# gets the same 404 as for an id that does not exist.


def studies_manageable_by(*, user: User):
    if not user_is_admin(user):
        return Study.objects.none()
    if user.is_superuser:
        return Study.objects.all()
    return Study.objects.filter(owner=user)


def jobs_manageable_by(*, user: User):
    """Jobs of the studies the user manages (jobs without a study: superusers)."""
    if user.is_authenticated and user.is_superuser:
        return Job.objects.all()
    return Job.objects.filter(study__in=studies_manageable_by(user=user))


def model_artifacts_usable_by(*, user: User):
    """Trained models of the studies the user manages."""
    if user.is_authenticated and user.is_superuser:
        return ModelArtifact.objects.all()
    return ModelArtifact.objects.filter(study__in=studies_manageable_by(user=user))


def media_visible_to(*, user: User, path: str) -> bool:
    """Whether a logged-in user may read a file under MEDIA_ROOT.

    Pair and questionnaire videos (``videos/``) are for everyone logged in:
    annotators and evaluators watch them. Job folders (``jobs/<id>-<stamp>/``) and model versions
    (``models/<kind>/<env>/<folder>/``) belong to their study's admins.
    Anything else is for superusers only.
    """
    if not user.is_authenticated:
        return False
    # As the file will be opened: "videos/../models/..." is a model file.
    normalised = posixpath.normpath(path)
    if normalised.startswith(("/", "..")):
        return False
    parts = normalised.split("/")
    if parts[0] == "videos":
        return True
    if user.is_superuser:
        return True
    if parts[0] == "jobs" and len(parts) >= 3:
        job_id = parts[1].split("-", 1)[0]
        return job_id.isdigit() and (
            jobs_manageable_by(user=user).filter(pk=int(job_id)).exists()
        )
    if parts[0] == "models" and len(parts) >= 5:
        folder = "/".join(parts[:4])
        return model_artifacts_usable_by(user=user).filter(path=folder).exists()
    return False


_PAIR_READY = Q(pairs__video__status=Video.Status.READY) & Q(
    pairs__video_swapped__status=Video.Status.READY
)


def studies_for_admin(*, user: User):
    return (
        studies_manageable_by(user=user)
        .select_related("dataset")
        .annotate(
            pairs_total=Count("pairs", distinct=True),
            videos_ready=Count("pairs", filter=_PAIR_READY, distinct=True),
        )
    )


def dataset_progress(*, dataset: BehaviourDataset) -> dict:
    done = len(services.dataset_shards_done(dataset=dataset))
    total = dataset.episodes_total
    return {
        "name": dataset.name,
        "env": dataset.env,
        "status": dataset.status,
        "episodes_done": done,
        "episodes_total": total,
        "episodes_merged": dataset.episodes_merged,
        "steps_merged": dataset.steps_merged,
        "steps_target": dataset.steps_target,
        "fraction": done / total if total else 1.0,
        "error": dataset.error,
    }


def study_progress(*, study: Study) -> dict:
    pairs = study.pairs.all()
    total = pairs.count()
    ready = pairs.filter(
        video__status=Video.Status.READY, video_swapped__status=Video.Status.READY
    ).count()
    failed = pairs.filter(
        Q(video__status=Video.Status.FAILED)
        | Q(video_swapped__status=Video.Status.FAILED)
    ).count()
    return {
        "study": study.pk,
        "dataset": dataset_progress(dataset=study.dataset),
        # Pairs whose two videos (both side orders) are rendered.
        "videos": {
            "ready": ready,
            "failed": failed,
            "total": total,
            "target": study.n_pairs,
            "fraction": ready / total if total else 0.0,
        },
    }


def study_pairs_with_videos(*, study: Study, limit: int = 12):
    return (
        study.pairs.select_related("video")
        .filter(video__status=Video.Status.READY)
        .order_by("index")[:limit]
    )


def participations_of(*, user: User):
    """The studies a worker has joined, with how far they got (their own only)."""
    return (
        Participation.objects.filter(user=user)
        .select_related("study")
        .annotate(
            done=Count(
                "assignments", filter=Q(assignments__status=Assignment.Status.SUBMITTED)
            )
        )
        .order_by("-created_at")
    )


def questionnaires_of(*, user: User):
    """The questionnaires an evaluator has started, with how many of their
    video sets they have sorted and how many they were given (their own only)."""
    from .models import Respondent

    if not user.is_authenticated:
        return Respondent.objects.none()
    return (
        Respondent.objects.filter(user=user)
        .select_related("questionnaire")
        .annotate(
            given=Count("questions"),
            answered=Count("questions", filter=Q(questions__answered_at__isnull=False)),
        )
        .order_by("-pk")
    )


def participation_in_study(*, user: User, code: str) -> Participation | None:
    """The user's participation in the study with this code, its study
    loaded. Two plain queries: this runs on every labelling request, where
    compiling the ORM's join would cost more than answering it."""
    participation = next(
        iter(
            Participation.objects.raw(
                f"SELECT p.* FROM {Participation._meta.db_table} p "
                f"JOIN {Study._meta.db_table} s ON s.id = p.study_id "
                f"WHERE s.code = %s AND p.user_id = %s",
                [code, user.pk],
            )
        ),
        None,
    )
    if participation is not None:
        (participation.study,) = Study.objects.raw(
            f"SELECT * FROM {Study._meta.db_table} WHERE id = %s",
            [participation.study_id],
        )
    return participation


def participation_done_count(*, participation: Participation) -> int:
    """Label sets the worker has stored (the server's count, not the page's)."""
    return participation.assignments.filter(status=Assignment.Status.SUBMITTED).count()


def _job_curves(job) -> Path:
    """The picture a job's page shows: an evaluation's MAE curves once drawn,
    before that the loss curves of the learner training now (newest file)."""
    if job.kind == job.Kind.EVALUATE:
        final = job.work_dir / "mae_curves.png"
        if final.is_file():
            return final
        drawn = [p for p in job.work_dir.rglob("*.curves.png") if p.is_file()]
        if drawn:
            return max(drawn, key=lambda p: p.stat().st_mtime)
    return next(iter(sorted(job.work_dir.glob("*.curves.png"))), job.work_dir / "-")


def job_status(*, job) -> dict:
    from django.conf import settings

    from .services.jobs import job_is_stale

    curves = _job_curves(job)
    return {
        "id": job.pk,
        "kind": job.kind,
        "status": job.status,
        "progress": job.progress,
        "progress_text": job.progress_text,
        "metrics": job.metrics,
        "error": job.error,
        "log": job.log[-5000:],
        "finished": job.finished,
        "stale": job_is_stale(job=job),
        "cancel_requested": job.cancel_requested,
        "curves_url": (
            settings.MEDIA_URL
            + str(curves.relative_to(settings.MEDIA_ROOT))
            + f"?v={int(curves.stat().st_mtime)}"
            if curves.is_file()
            else ""
        ),
        "artifact": str(job.artifact) if job.artifact_id else "",
        "remaining_s": job_remaining_s(job=job),
    }


def job_remaining_s(*, job, now=None) -> float | None:
    """How long a running job still needs, extrapolated from its progress
    since its current run started: None until there is enough progress (2%)
    to extrapolate from, or when it is not running."""
    from django.utils import timezone

    from .models import Job

    if job.status != Job.Status.RUNNING or job.started_at is None:
        return None
    progress = float(job.progress or 0.0)
    if not 0.02 <= progress < 1.0:
        return None
    elapsed = ((now or timezone.now()) - job.started_at).total_seconds()
    if elapsed <= 0:
        return None
    return elapsed * (1.0 - progress) / progress


def study_jobs(*, study):
    return study.jobs.select_related("artifact").order_by("-created_at")[:20]


# --- evaluator questionnaires ------------------------------------------------
#
# A questionnaire follows its study: its owner and superusers manage it. The
# statistics themselves are `learning.evaluation.human`'s; these read the
# stored answers into its inputs.


def questionnaire_answer_count(*, questionnaire) -> int:
    """Answered questions of the questionnaire so far (the results page
    refreshes when it changes)."""
    from .models import Question

    return Question.objects.filter(
        respondent__questionnaire=questionnaire, answered_at__isnull=False
    ).count()


def questionnaires_manageable_by(*, user: User):
    from .models import Questionnaire

    return Questionnaire.objects.filter(study__in=studies_manageable_by(user=user))


def questionnaire_answer_rows(*, questionnaire) -> list[dict]:
    """One dict per answered question: who, the video set, the truth, the answer."""
    from .models import Question

    questions = (
        Question.objects.filter(
            respondent__questionnaire=questionnaire, answered_at__isnull=False
        )
        .select_related("respondent__user", "video_set__planner")
        .order_by("respondent__created_at", "respondent_id", "position")
    )
    rows = []
    for q in questions:
        r, s = q.respondent, q.video_set
        rows.append(
            {
                "questionnaire": questionnaire.code,
                "respondent_id": r.pk,
                "evaluator": r.user.username,
                "prolific_pid": r.prolific_pid,
                "gender": r.gender,
                "age_band": r.age_band,
                "education": r.education,
                "ai_experience": r.ai_experience,
                "question_id": q.pk,
                "position": q.position + 1,
                "video_set_id": s.pk,
                "planner": str(s.planner) if s.planner_id else "",
                "algorithm": s.algorithm,
                "env": s.env,
                "attribute": s.attribute,
                "label_type": s.label_type,
                "start_step": s.start_step,
                "levels": s.levels,
                "shown_levels": [s.levels[clip] for clip in q.order],
                "answer": q.answer,
                "ranks_by_level": q.ranks,
                "correct": q.correct,
                "served_at": q.served_at.isoformat(),
                "answered_at": q.answered_at.isoformat(),
                "time_on_task_ms": q.time_on_task_ms,
                "server_time_ms": q.server_time_ms,
            }
        )
    return rows


def questionnaire_accuracy_table(*, questionnaire) -> dict:
    """The sorting-accuracy table (`learning.evaluation.human.sorting_table`)."""
    from learning.evaluation.human import sorting_table, table_block

    from .models import Question

    answers = Question.objects.filter(
        respondent__questionnaire=questionnaire, answered_at__isnull=False
    ).values_list(
        "video_set__label_type",
        "video_set__env",
        "video_set__attribute",
        "video_set__algorithm",
        "correct",
    )
    return sorting_table(
        (table_block(label, attribute), env, attribute, algorithm, correct)
        for label, env, attribute, algorithm, correct in answers
    )


def respondent_accuracies(*, questionnaire) -> list[dict]:
    """Each evaluator with an answer: their demographics and their accuracy."""
    from django.db.models import Count, Q

    from .services.questionnaires import DEMOGRAPHICS

    respondents = (
        questionnaire.respondents.annotate(
            answered=Count("questions", filter=Q(questions__answered_at__isnull=False)),
            correct=Count("questions", filter=Q(questions__correct=True)),
        )
        .filter(answered__gt=0)
        .order_by("pk")
    )
    return [
        {
            "respondent": r.pk,
            **{field: getattr(r, field) for field in DEMOGRAPHICS},
            "answered": r.answered,
            "correct": r.correct,
            "accuracy": r.correct / r.answered,
        }
        for r in respondents
    ]


def _values_label(field: str, values) -> str:
    from .services.questionnaires import DEMOGRAPHICS

    labels = dict(DEMOGRAPHICS[field].choices)
    return " or ".join(labels[v] for v in values)


# The paper's two splits (its t-test table): gender, and experience with AI.
DEFAULT_SPLITS = (
    {"field": "gender", "a": ("male",), "b": ("female",), "label": "Male/Female"},
    {
        "field": "ai_experience",
        "a": ("none",),
        "b": ("studied", "work"),
        "label": "No experience/Experienced",
    },
)


def questionnaire_t_tests(*, questionnaire, splits=DEFAULT_SPLITS) -> list[dict]:
    """Welch's t-test of evaluator accuracy per split of the evaluators.

    A split is ``{"field", "a", "b"}`` (demographic field, the values of group
    A and of group B; an optional "label"). Evaluators in neither group, as
    those who preferred not to say, are left out.
    """
    from learning.evaluation.human import welch_t_test

    people = respondent_accuracies(questionnaire=questionnaire)
    rows = []
    for split in splits:
        field = split["field"]
        a = [p["accuracy"] for p in people if p[field] in split["a"]]
        b = [p["accuracy"] for p in people if p[field] in split["b"]]
        test = welch_t_test(a, b)
        rows.append(
            {
                "label": split.get("label")
                or f"{_values_label(field, split['a'])}/"
                f"{_values_label(field, split['b'])}",
                "field": field,
                "a": _values_label(field, split["a"]),
                "b": _values_label(field, split["b"]),
                "test": test,
            }
        )
    return rows


def imported_feedback_list(
    *, dataset: BehaviourDataset
) -> list[services.ImportedFeedback]:
    """The dataset's imported feedback files, by name (unreadable ones left out)."""
    from learning.labels.feedback import FeedbackFileError, feedback_h5_summary

    folder = services.imported_feedback_dir(dataset)
    if not folder.is_dir():
        return []
    found = []
    for path in sorted(folder.glob("*.h5")):
        try:
            summary = feedback_h5_summary(path)
        except FeedbackFileError:
            continue
        found.append(
            services.ImportedFeedback(
                name=path.stem,
                path=path,
                pairs=summary["pairs"],
                attributes=tuple(summary["attributes"]),
                segment_length=summary["segment_length"],
                source_file=str(summary["metadata"].get("source_file", "")),
            )
        )
    return found
