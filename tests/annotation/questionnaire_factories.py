"""Test data for questionnaires: open questionnaires whose video sets are rows.

The answering, balancing and statistics code only needs video set rows; making
them directly keeps those tests fast. `test_questionnaires` builds one from a
trained planner for real, and `tests/learning/test_video_sets.py` tests the
rollouts and videos.
"""

from __future__ import annotations

import itertools
import secrets
import shutil
from pathlib import Path

from django.conf import settings

from annotation import services
from annotation.models import ModelArtifact, Questionnaire, Respondent, Study, VideoSet

_ids = itertools.count()

DEMOGRAPHICS = {
    "gender": "female",
    "age_band": "25-34",
    "education": "master",
    "ai_experience": "none",
}


def make_planner(study: Study, attributes=("speed", "torso_height")) -> ModelArtifact:
    """A planner version row (no files): what the build form lists."""
    version = ModelArtifact.objects.filter(kind="planner", env=study.env).count() + 1
    return ModelArtifact.objects.create(
        kind=ModelArtifact.Kind.PLANNER,
        env=study.env,
        version=version,
        study=study,
        path=f"models/planner/{study.env}/v{version}-q{next(_ids)}",
        config={"attributes": list(attributes), "labelled": list(attributes)},
        data_hash="x",
    )


def make_questionnaire(
    study: Study,
    *,
    algorithms=("AlignDiff", "GC"),
    attributes=("speed", "torso_height"),
    sets_per_cell: int = 2,
    sets_per_evaluator: int = 4,
    label_type: str = VideoSet.LabelType.SYNTHETIC,
    env: str | None = None,
    planner: ModelArtifact | None = None,
    video: Path | None = None,
    before: bool = False,
    status: str = Questionnaire.Status.OPEN,
) -> Questionnaire:
    """An open questionnaire with ``sets_per_cell`` sets per (algorithm,
    attribute). With ``video``, every clip is a copy of that mp4."""
    planner = planner or make_planner(study, attributes)
    questionnaire = Questionnaire.objects.create(
        study=study,
        name=f"Questionnaire {next(_ids)}",
        sets_per_evaluator=sets_per_evaluator,
        status=status,
        config={"total_sets": len(algorithms) * len(attributes) * sets_per_cell},
    )
    for algorithm in algorithms:
        for attribute in attributes:
            for index in range(sets_per_cell):
                clips = [_clip(video) for _ in range(3)]
                VideoSet.objects.create(
                    questionnaire=questionnaire,
                    planner=planner,
                    algorithm=algorithm,
                    env=env or study.env,
                    attribute=attribute,
                    label_type=label_type,
                    index=index,
                    start_step=100 + index,
                    levels=[0.1, 0.5, 0.9],
                    clips=clips,
                    before_clip=_clip(video) if before else "",
                    before_seconds=3.0 if before else 0.0,
                    current_strength=0.42 if before else None,
                    seconds=5.0,
                    diverged=[False, False, False],
                )
    return questionnaire


def _clip(video: Path | None) -> str:
    relative = f"videos/questionnaires/{secrets.token_urlsafe(12)}.mp4"
    if video is not None:
        target = Path(settings.MEDIA_ROOT) / relative
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(video, target)
    return relative


def make_respondent(
    questionnaire: Questionnaire,
    user=None,
    *,
    demographics: dict | None = None,
    pid: str = "",
) -> Respondent:
    """An evaluator who consented and answered the four questions about them."""
    respondent = services.respondent_enter(
        questionnaire=questionnaire,
        user=user,
        params={"PROLIFIC_PID": pid} if pid else {},
    )
    services.respondent_consent(respondent=respondent)
    if demographics is not False:
        services.respondent_demographics_set(
            respondent=respondent, answers={**DEMOGRAPHICS, **(demographics or {})}
        )
    return respondent


def answer_by_levels(question, ranks_by_level):
    """The page's answer (per shown video) that gives level i the rank
    ``ranks_by_level[i]``."""
    return [ranks_by_level[clip] for clip in question.order]


def answer_next(respondent: Respondent, ranks_by_level=(0, 1, 2)):
    """Serve the respondent's current question and answer it."""
    question = services.question_current(respondent=respondent).question
    return services.question_answer(
        respondent=respondent,
        question_id=question.pk,
        answer=answer_by_levels(question, list(ranks_by_level)),
        time_on_task_ms=4000,
    )


def questionnaire_world(w: dict) -> dict:
    """Questionnaires in ``make_world``'s world, made once and kept in it.

    ``ready``: the world's evaluator (eve) has consented and answered the
    questions about her; her first question is answered, her second served
    (the current one). A platform evaluator has questions too. ``about``: eve
    has only consented. ``building``: still rendering. ``planner``: a planner
    a build form can use (AlignDiff only: its run kept no baselines).
    """
    if "questionnaires" in w:
        return w["questionnaires"]
    study = w["study"]
    eve = w["users"]["evaluator"]
    ready = make_questionnaire(study)
    respondent = make_respondent(ready, eve)
    answer_next(respondent)
    current = services.question_current(respondent=respondent).question
    platform = make_respondent(ready, None, pid="matrixpid")
    about = make_questionnaire(study, sets_per_cell=1, sets_per_evaluator=2)
    about_respondent = make_respondent(about, eve, demographics=False)
    building = make_questionnaire(
        study, sets_per_cell=1, status=Questionnaire.Status.BUILDING
    )
    questions = list(respondent.questions.order_by("position"))
    w["questionnaires"] = {
        "ready": ready,
        "respondent": respondent,
        "answered": questions[0],
        "current": current,
        "unserved": questions[2],
        "platform": platform,
        "platform_question": platform.questions.order_by("position").first(),
        "about": about,
        "about_respondent": about_respondent,
        "building": building,
        "planner": make_planner(study),
    }
    return w["questionnaires"]
