"""Evaluator questionnaires: building them, handing them out, storing answers.

The paper's human evaluation ("Evaluation by humans"): a planner sets one
attribute to 0.1, 0.5 and 0.9 from one start state; evaluators see the three
videos shuffled and give each a rank 0, 1 or 2 (each once) or None.

* **Building.** `questionnaire_create` stores the questionnaire and starts a
  ``video_sets`` job; its runner (`run_video_sets`) rolls out AlignDiff and the
  chosen baselines of each planner's evaluation run and renders every set
  (`learning.evaluation.video_sets`). Sets already rendered are kept, so a resumed job
  continues; the questionnaire opens when the last set is stored. A set's
  videos have random names and are rendered, and published to a remote media
  storage, in random orders (`video_set_files_render`), so nothing the
  evaluator's browser gets of them tells the level (`annotation.media`).
* **Handing out.** `respondent_enter` gives a new evaluator
  ``sets_per_evaluator`` questions, balanced: the conditions (planner,
  algorithm, attribute) are taken round-robin, least-asked first, and within a
  condition the least-asked set; the questions are then shuffled, and each
  question shuffles its three videos.
* **Answers.** `question_answer` stores one answer per question, once: the
  conditional update that stores it is the only write, so a replayed or
  doubled submit finds the question answered and is refused.
"""

from __future__ import annotations

import logging
import os
import random
import secrets
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from django.conf import settings
from django.contrib.auth.models import User
from django.db import connection, transaction
from django.db.models import Count
from django.utils import timezone

from learning.evaluation.algorithms import ALGORITHM_NAMES, BASELINE_NAMES

from ..media import QUESTIONNAIRE_VIDEOS, media_publish
from ..models import (
    Job,
    ModelArtifact,
    Question,
    Questionnaire,
    Respondent,
    Role,
    Study,
    VideoSet,
)
from .errors import ServiceError
from .jobs import ProgressReporter, job_create, job_log, runner
from .labelling import (
    AlreadyTakingPart,
    Conflict,
    NotYours,
    entrant,
    entry_own,
    platform_account_create,
    platform_fields,
)

if TYPE_CHECKING:
    from learning.evaluation.video_sets import LevelRollouts

logger = logging.getLogger(__name__)

BASELINES = BASELINE_NAMES
MAX_SETS_PER_CELL = 100
MAX_TIME_ON_TASK_MS = 24 * 3600 * 1000
# Where the videos go: under videos/, which every logged-in user may read; the
# names are random, so a URL tells nothing about the level or the algorithm.
VIDEO_FOLDER = QUESTIONNAIRE_VIDEOS.rstrip("/")

# The paper's texts (appendix "Human Evaluation Details"), with the videos'
# real durations filled in.
ENV_INTRODUCTIONS = {
    "hopper": "Hopper is a single-legged robot",
    "walker": "Walker is a bipedal robot",
    "humanoid": "Humanoid is a bipedal robot",
}
_BEFORE_TEXT = (
    "In each task you are first shown a {before:g}-second video of the robot's "
    "past movement and told the current strength of one attribute in it. Next, "
    "we set that attribute "
)
_LEVELS_TEXT = (
    "{intro} that adjusts its movement based on predefined attributes. Each "
    "attribute ranges from 0 to 1, with higher values indicating a stronger "
    "attribute (e.g. a Movement Speed of 1 is the fastest). {start}to three "
    "different levels: 0, 1 and 2 (attribute strengths of 0.1, 0.5 and "
    "0.9) for {seconds:g} seconds of continued movement, in random order. You "
    "will see 3 videos with modified attributes. Your task is to infer the level "
    "of each video: if a video shows the attribute most strongly, choose 2 for "
    "it. Each of 0, 1 and 2 can be chosen once. If you find it hard to tell the "
    "level of a video, mark it None; None can be chosen for any number of videos."
)
ATTRIBUTE_EXPLANATIONS = {
    "speed": (
        "Movement Speed",
        "The speed of movement, with higher attribute values indicating faster "
        "speed. Generally, the faster the floor grid moves past, the faster the "
        "speed.",
    ),
    "jump_height": (
        "Jump Height",
        "The maximum height reached by jumping, with higher attribute values "
        "corresponding to higher jumps. Jump height can be judged from the "
        "jumping posture or against the floor grid.",
    ),
    "stride": (
        "Stride Length",
        "The maximum distance between the feet, with higher attribute values "
        "corresponding to larger strides. Stride length can be judged by the "
        "number of grid squares crossed in a single step.",
    ),
    "leg_preference": (
        "Left-Right Leg Preference",
        "A higher value means Walker tends to lead with the left leg and drag "
        "the right one after it; a lower value, the right leg leading the left; "
        "near 0.5, Walker uses both legs evenly.",
    ),
    "torso_height": (
        "Torso Height",
        "The height of the torso, with higher attribute values indicating a "
        "higher torso. Generally, the smaller the angle between the legs, the "
        "higher the torso.",
    ),
    "head_height": (
        "Head Height",
        "The height of the head, with higher attribute values indicating a "
        "higher head.",
    ),
    "humanness": (
        "Humanness",
        "How similar the robot's behaviour is to human behaviour, with higher "
        "attribute values indicating greater similarity.",
    ),
}


def video_set_description(*, video_set: VideoSet) -> str:
    """The environment's task description for this set, as the paper gave it."""
    intro = ENV_INTRODUCTIONS.get(video_set.env, f"{video_set.env.title()} is a robot")
    start = (
        _BEFORE_TEXT.format(before=video_set.before_seconds)
        if video_set.before_clip
        else "In each task, we set one attribute "
    )
    return _LEVELS_TEXT.format(intro=intro, start=start, seconds=video_set.seconds)


class AlreadyAnswered(Conflict):
    """The question has its answer; an answer is stored once and never changed."""


# --- what a planner offers ---------------------------------------------------


def planner_label_type(*, planner: ModelArtifact) -> str:
    """Synthetic or human: the labels the planner's attribute model learnt from."""
    job = Job.objects.filter(pk=planner.config.get("evaluation_job")).first()
    model_id = job.config.get("model") if job else None
    if not model_id:
        return VideoSet.LabelType.SYNTHETIC
    asm = ModelArtifact.objects.filter(pk=model_id).first()
    source = (asm.metrics.get("source") or asm.config.get("source")) if asm else None
    if source == "synthetic":
        return VideoSet.LabelType.SYNTHETIC
    return VideoSet.LabelType.HUMAN


def _baseline_checkpoint(planner: ModelArtifact, name: str) -> Path | None:
    from learning.evaluation.experiment import model_checkpoint

    job = Job.objects.filter(pk=planner.config.get("evaluation_job")).first()
    if job is None:
        return None
    path = model_checkpoint(job.work_dir, name)
    return path if path.is_file() else None


def planner_algorithms(*, planner: ModelArtifact) -> list[str]:
    """AlignDiff, and the baselines whose checkpoints its evaluation run kept."""
    return ["AlignDiff"] + [
        name for name in BASELINES if _baseline_checkpoint(planner, name)
    ]


def planner_attributes(*, planner: ModelArtifact) -> list[str]:
    """The attributes the planner learnt (those with labels in its run)."""
    return list(planner.config.get("labelled") or planner.config.get("attributes", []))


def questionnaire_conditions(
    planners: list[ModelArtifact], algorithms: list[str], attributes: list[str]
) -> list[tuple[ModelArtifact, str, str]]:
    """The conditions to render: (planner, algorithm, attribute)."""
    cells = []
    for planner in planners:
        learnt = planner_attributes(planner=planner)
        available = planner_algorithms(planner=planner)
        missing = [a for a in algorithms if a not in available]
        if missing:
            raise ServiceError(
                f"planner {planner}'s evaluation run has no {', '.join(missing)} "
                f"model; it has {', '.join(available)}"
            )
        for attribute in attributes:
            if attribute in learnt:
                cells += [(planner, algorithm, attribute) for algorithm in algorithms]
    if not cells:
        raise ServiceError(
            "none of the chosen planners learnt any of the chosen attributes ("
            + "; ".join(
                f"{p}: {', '.join(planner_attributes(planner=p)) or 'none'}"
                for p in planners
            )
            + ")"
        )
    return cells


# --- building ------------------------------------------------------------------


def questionnaire_create(
    *,
    study: Study,
    name: str,
    planners: list[ModelArtifact],
    algorithms: list[str],
    attributes: list[str],
    sets_per_cell: int,
    sets_per_evaluator: int,
    created_by: User | None,
    seconds: float = 5.0,
    before_seconds: float | None = None,
    width: int = 320,
    height: int = 240,
    planner_options: dict | None = None,
    seed: int = 0,
    completion_redirect_url: str = "",
) -> Questionnaire:
    """Store a questionnaire and start the job that renders its video sets."""
    from learning.evaluation.video_sets import VideoSetSettings

    if not planners:
        raise ServiceError("choose at least one planner")
    wrong = [p for p in planners if p.kind != ModelArtifact.Kind.PLANNER]
    if wrong:
        raise ServiceError(f"{', '.join(map(str, wrong))} is not a planner")
    unknown = sorted(set(algorithms) - set(ALGORITHM_NAMES))
    if unknown or not algorithms:
        raise ServiceError(
            f"choose algorithms from {', '.join(ALGORITHM_NAMES)}; got {algorithms}"
        )
    if not 1 <= sets_per_cell <= MAX_SETS_PER_CELL:
        raise ServiceError(
            f"sets per condition must be from 1 to {MAX_SETS_PER_CELL}, got "
            f"{sets_per_cell}"
        )
    try:
        VideoSetSettings(
            seconds=seconds, before_seconds=before_seconds, width=width, height=height
        )
    except ValueError as error:
        raise ServiceError(f"bad video settings: {error}") from error
    cells = questionnaire_conditions(planners, list(algorithms), list(attributes))
    total = len(cells) * sets_per_cell
    if not 1 <= sets_per_evaluator <= total:
        raise ServiceError(
            f"sets per evaluator must be from 1 to the {total} video sets this "
            f"questionnaire will have ({len(cells)} conditions x {sets_per_cell}), "
            f"got {sets_per_evaluator}"
        )
    with transaction.atomic():
        questionnaire = Questionnaire.objects.create(
            study=study,
            name=name,
            sets_per_evaluator=sets_per_evaluator,
            completion_redirect_url=completion_redirect_url,
            created_by=created_by,
            config={
                "planners": [p.pk for p in planners],
                "algorithms": list(algorithms),
                "attributes": list(attributes),
                "sets_per_cell": sets_per_cell,
                "seconds": seconds,
                "before_seconds": before_seconds,
                "width": width,
                "height": height,
                "planner_options": dict(planner_options or {}),
                "seed": seed,
                "total_sets": total,
            },
        )
        job = job_create(
            kind=Job.Kind.VIDEO_SETS,
            study=study,
            config={"questionnaire": questionnaire.pk},
            created_by=created_by,
        )
        questionnaire.build_job = job
        questionnaire.save(update_fields=["build_job"])
    return questionnaire


def _video_path() -> str:
    return f"{VIDEO_FOLDER}/{secrets.token_urlsafe(12)}.mp4"


@dataclass(frozen=True)
class VideoSetFiles:
    clips: list[str]  # relative to MEDIA_ROOT, in level order
    before_clip: str  # "" when the set shows no motion before the change


def video_set_files_render(
    *, rollouts: LevelRollouts, width: int, height: int
) -> VideoSetFiles:
    """Render a video set's videos under VIDEO_FOLDER and publish them to the
    media storage.

    Every file has a random name; the levels are rendered in a random order
    and the files published in another (a bucket dates each object by its
    upload), so neither a name, a file's time nor the order of the files
    tells the level. Files of a failed render are removed from MEDIA_ROOT.
    """
    from learning.evaluation.video_sets import render_video_set

    media = Path(settings.MEDIA_ROOT)
    clips = [_video_path() for _ in rollouts.levels]
    before_clip = _video_path() if rollouts.before_qpos is not None else ""
    files = [*clips, before_clip] if before_clip else list(clips)
    try:
        render_video_set(
            rollouts,
            [media / clip for clip in clips],
            media / before_clip if before_clip else None,
            width=width,
            height=height,
        )
        for relative in random.SystemRandom().sample(files, len(files)):
            media_publish(relative_path=relative)
    except BaseException:
        for relative in files:
            (media / relative).unlink(missing_ok=True)
        raise
    return VideoSetFiles(clips=clips, before_clip=before_clip)


def _policies(planner: ModelArtifact, algorithms: list[str], options: dict):
    """(policies by algorithm, dataset, strength labels) of one planner's run."""
    from learning.baselines import baseline_policy, load_baseline
    from learning.evaluation.experiment import load_planner_bundle

    folder = Path(settings.MEDIA_ROOT) / planner.path
    planner_policy, data, labels = load_planner_bundle(folder, options)
    policies = {"AlignDiff": planner_policy}
    for name in algorithms:
        if name == "AlignDiff":
            continue
        checkpoint = _baseline_checkpoint(planner, name)
        if checkpoint is None:
            raise ServiceError(f"planner {planner}'s run has no {name} model")
        policies[name] = baseline_policy(load_baseline(checkpoint, name))
    return policies, data, labels


@runner(Job.Kind.VIDEO_SETS)
def run_video_sets(job: Job, report: ProgressReporter) -> dict:
    """Render every video set of the job's questionnaire, then open it."""
    questionnaire = Questionnaire.objects.get(pk=job.config["questionnaire"])
    Questionnaire.objects.filter(pk=questionnaire.pk).update(
        status=Questionnaire.Status.BUILDING
    )
    try:
        made = _render_sets(job, questionnaire, report)
    except BaseException:
        Questionnaire.objects.filter(pk=questionnaire.pk).update(
            status=Questionnaire.Status.FAILED
        )
        raise
    Questionnaire.objects.filter(pk=questionnaire.pk).update(
        status=Questionnaire.Status.OPEN
    )
    job_log(job=job, line=f"questionnaire {questionnaire.code} is open")
    return made


def _render_sets(
    job: Job, questionnaire: Questionnaire, report: ProgressReporter
) -> dict:
    import numpy as np
    import torch

    from learning.data.envs import make_env
    from learning.evaluation.video_sets import (
        VideoSetSettings,
        current_strength,
        rollout_levels,
        start_steps,
        steps_for,
    )

    torch.set_num_threads(int(os.environ.get("ALIGNDIFF_TORCH_THREADS", "1")))
    config = questionnaire.config
    video = VideoSetSettings(
        seconds=config["seconds"],
        before_seconds=config["before_seconds"],
        width=config["width"],
        height=config["height"],
    )
    planners = list(ModelArtifact.objects.filter(pk__in=config["planners"]))
    if len(planners) != len(config["planners"]):
        raise ServiceError("a planner of this questionnaire was deleted")
    algorithms, per_cell = config["algorithms"], config["sets_per_cell"]
    cells = questionnaire_conditions(planners, algorithms, config["attributes"])
    total = len(cells) * per_cell
    done = VideoSet.objects.filter(questionnaire=questionnaire).count()
    job_log(
        job=job,
        line=f"rendering {total} video sets ({len(cells)} conditions x {per_cell}); "
        f"{done} already rendered",
    )
    report(done, total, f"{done} of {total} video sets", force=True)
    for planner in planners:
        attributes = sorted({a for p, _, a in cells if p == planner})
        if not attributes:
            continue
        label_type = planner_label_type(planner=planner)
        policies, data, labels = _policies(
            planner, algorithms, config.get("planner_options") or {}
        )
        dt = make_env(labels.env).control_timestep
        before = steps_for(video.before_for(labels.env), dt)
        rng = np.random.default_rng([int(config["seed"]), planner.pk])
        try:
            starts = start_steps(
                data, per_cell, history=max(before, labels.horizon - 1), rng=rng
            )
        except ValueError as error:
            raise ServiceError(f"planner {planner}: {error}") from error
        for index, start in enumerate(starts):
            for attribute in attributes:
                strength = None
                if before:
                    strength = current_strength(
                        policies["AlignDiff"].scorer,
                        data,
                        int(start),
                        horizon=labels.horizon,
                        attribute=attribute,
                    )
                for algorithm in algorithms:
                    cell = dict(
                        questionnaire=questionnaire,
                        planner=planner,
                        algorithm=algorithm,
                        attribute=attribute,
                        index=index,
                    )
                    if VideoSet.objects.filter(**cell).exists():
                        continue
                    rollouts = rollout_levels(
                        policies[algorithm], data, int(start), attribute, video
                    )
                    files = video_set_files_render(
                        rollouts=rollouts, width=video.width, height=video.height
                    )
                    VideoSet.objects.create(
                        **cell,
                        env=labels.env,
                        label_type=label_type,
                        start_step=int(start),
                        levels=list(rollouts.levels),
                        clips=files.clips,
                        before_clip=files.before_clip,
                        current_strength=strength,
                        seconds=video.seconds,
                        before_seconds=before * dt,
                        diverged=[bool(d) for d in rollouts.diverged],
                    )
                    done += 1
                    report(
                        done,
                        total,
                        f"{done} of {total} video sets ({labels.env}, "
                        f"{attribute}, set {index + 1} of {per_cell})",
                    )
    report(total, total, f"{total} of {total} video sets", force=True)
    return {"video_sets": total, "conditions": len(cells)}


# --- entry ---------------------------------------------------------------------


def questionnaire_check_open(*, questionnaire: Questionnaire) -> None:
    """Raise Conflict, saying why, unless newcomers can enter now."""
    if questionnaire.status != Questionnaire.Status.OPEN:
        raise Conflict(
            "this questionnaire is not open yet; its videos are still being made"
            if questionnaire.status == Questionnaire.Status.BUILDING
            else "this questionnaire is closed"
        )


def respondent_own(
    *, questionnaire: Questionnaire, user: User | None, params: dict[str, str]
) -> Respondent | None:
    """The browser's session's respondent in ``questionnaire`` already, if the
    link it came back through is for the same person."""
    return entry_own(questionnaire.respondents.all(), user=user, params=params)


def respondent_enter(
    *,
    questionnaire: Questionnaire,
    user: User | None,
    params: dict[str, str],
    via: str = "link",
) -> Respondent:
    """Join a questionnaire as ``user`` (the browser's session), or with a new
    evaluator account when nobody is logged in, and get its questions, once.
    Raises AlreadyTakingPart when the platform ID takes part already from
    another browser (see the entry rules in labelling.py)."""
    platform = platform_fields(params)
    pid = platform["prolific_pid"]
    questionnaire_check_open(questionnaire=questionnaire)
    with transaction.atomic():
        locked = Questionnaire.objects.all()
        if connection.features.has_select_for_update:
            locked = locked.select_for_update()
        questionnaire = locked.get(pk=questionnaire.pk)  # one entry at a time
        user, own = entrant(Respondent, user=user, pid=pid, questionnaire=questionnaire)
        if own is not None:
            return own
        taken = pid and questionnaire.respondents.filter(prolific_pid=pid).exists()
        if taken:
            raise AlreadyTakingPart(questionnaire=questionnaire, pid=pid, via=via)
        if user is None:
            user = platform_account_create(prefix="e", role=Role.EVALUATOR)
        respondent = Respondent.objects.create(
            user=user, questionnaire=questionnaire, **platform
        )
        _assign_questions(respondent)
    return respondent


def _assign_questions(respondent: Respondent) -> None:
    """``sets_per_evaluator`` questions, balanced (see the module docstring)."""
    questionnaire = respondent.questionnaire
    rng = random.Random(f"{questionnaire.pk}-{respondent.pk}-{questionnaire.code}")
    sets = list(
        questionnaire.video_sets.annotate(asked=Count("questions")).order_by("pk")
    )
    cells: dict[tuple, list[VideoSet]] = {}
    for video_set in sets:
        key = (video_set.planner_id, video_set.algorithm, video_set.attribute)
        cells.setdefault(key, []).append(video_set)
    for members in cells.values():
        rng.shuffle(members)  # ties between equally asked sets go either way
        members.sort(key=lambda s: s.asked)
    order = list(cells)
    rng.shuffle(order)
    order.sort(key=lambda key: sum(s.asked for s in cells[key]))
    chosen: list[VideoSet] = []
    n = min(questionnaire.sets_per_evaluator, len(sets))
    while len(chosen) < n:
        for key in order:
            if cells[key] and len(chosen) < n:
                chosen.append(cells[key].pop(0))
    rng.shuffle(chosen)
    Question.objects.bulk_create(
        [
            Question(
                respondent=respondent,
                video_set=video_set,
                position=position,
                order=_shown_order(len(video_set.clips)),
            )
            for position, video_set in enumerate(chosen)
        ]
    )


def _shown_order(n: int) -> list[int]:
    """The order a question shows its ``n`` videos in, from the OS's randomness:
    never from a seed an evaluator could know (the questionnaire's code is in
    their link), which would tell them the levels."""
    return random.SystemRandom().sample(range(n), n)


def respondent_consent(*, respondent: Respondent) -> Respondent:
    if respondent.consented_at is None:
        respondent.consented_at = timezone.now()
        respondent.save(update_fields=["consented_at"])
    return respondent


DEMOGRAPHICS = {
    "gender": Respondent.Gender,
    "age_band": Respondent.AgeBand,
    "education": Respondent.Education,
    "ai_experience": Respondent.AIExperience,
}


def respondent_demographics_set(
    *, respondent: Respondent, answers: dict[str, str]
) -> Respondent:
    """Store the four answers about the evaluator (each may be "prefer not to
    say"); once stored they are not changed."""
    if respondent.consented_at is None:
        raise Conflict("consent to the questionnaire first")
    if respondent.demographics_at is not None:
        raise Conflict("your answers about yourself are stored already")
    for field, choices in DEMOGRAPHICS.items():
        value = answers.get(field)
        if value not in choices.values:
            raise ServiceError(
                f"{field} must be one of {', '.join(choices.values)}, got "
                f"{str(value)[:20]!r}"
            )
    for field in DEMOGRAPHICS:
        setattr(respondent, field, answers[field])
    respondent.demographics_at = timezone.now()
    respondent.save(update_fields=[*DEMOGRAPHICS, "demographics_at"])
    return respondent


# --- questions and answers -------------------------------------------------------


@dataclass(frozen=True)
class Progress:
    question: Question | None  # the one to answer now; None when all are
    done: int
    total: int

    @property
    def finished(self) -> bool:
        return self.question is None


def question_current(*, respondent: Respondent) -> Progress:
    """The first unanswered question, marked as served (the server's clock)."""
    questions = respondent.questions.select_related("video_set")
    total = questions.count()
    question = questions.filter(answered_at__isnull=True).order_by("position").first()
    done = questions.filter(answered_at__isnull=False).count()
    if question is not None and question.served_at is None:
        now = timezone.now()
        Question.objects.filter(pk=question.pk, served_at__isnull=True).update(
            served_at=now
        )
        question.refresh_from_db(fields=["served_at"])
    return Progress(question, done, total)


@dataclass(frozen=True)
class Answered:
    question: Question
    done: int
    total: int

    @property
    def finished(self) -> bool:
        return self.done >= self.total


def _check_time(time_on_task_ms) -> None:
    if time_on_task_ms is not None and (
        isinstance(time_on_task_ms, bool)
        or not isinstance(time_on_task_ms, int)
        or not 0 <= time_on_task_ms <= MAX_TIME_ON_TASK_MS
    ):
        raise ServiceError(
            f"time_on_task_ms must be an integer from 0 to {MAX_TIME_ON_TASK_MS}"
        )


def question_answer(
    *,
    respondent: Respondent,
    question_id: int,
    answer: object,
    time_on_task_ms: int | None,
) -> Answered:
    """Store the answer to one of the respondent's questions, once.

    ``answer`` holds one value per video as shown: 0, 1, 2 or None, each of
    0, 1, 2 at most once.
    """
    from learning.evaluation.human import check_ranks, is_correct

    question = (
        Question.objects.select_related("video_set")
        .filter(pk=question_id, respondent=respondent)
        .first()
    )
    if question is None:
        raise NotYours(f"question {question_id} is not one of yours")
    if respondent.consented_at is None:
        raise Conflict("consent to the questionnaire first")
    if respondent.demographics_at is None:
        raise Conflict("answer the questions about yourself first")
    number = question.position + 1
    if question.answered_at is not None:
        raise AlreadyAnswered(
            f"question {number} is answered already; an answer is stored once "
            "and cannot be sent again"
        )
    if question.served_at is None:
        raise Conflict(f"question {number} has not been shown to you yet")
    try:
        shown = check_ranks(answer, len(question.order))
    except ValueError as error:
        raise ServiceError(str(error)) from error
    _check_time(time_on_task_ms)
    ranks: list[int | None] = [None] * len(shown)
    for position, clip in enumerate(question.order):
        ranks[clip] = shown[position]
    now = timezone.now()
    with transaction.atomic():
        stored = Question.objects.filter(
            pk=question.pk, answered_at__isnull=True
        ).update(
            answered_at=now,
            answer=shown,
            ranks=ranks,
            correct=is_correct(ranks),
            time_on_task_ms=time_on_task_ms,
            server_time_ms=int((now - question.served_at).total_seconds() * 1000),
        )
        if not stored:  # a second request of a double submit got here second
            raise AlreadyAnswered(
                f"question {number} is answered already; an answer is stored once "
                "and cannot be sent again"
            )
        answered = respondent.questions.filter(answered_at__isnull=False).count()
        total = respondent.questions.count()
        if answered >= total and not respondent.completed_at:
            respondent.completed_at = now
            respondent.completion_code = secrets.token_hex(4).upper()
            respondent.save(update_fields=["completed_at", "completion_code"])
    question.refresh_from_db()
    return Answered(question, answered, total)
