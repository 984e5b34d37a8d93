"""Estimated durations of the long actions, for the forms that start them.

The figures are `learning.evaluation.durations`' (measured on a 2-core machine); an
action whose settings it has no figure for (the paper-scale presets) says
so instead of guessing.
"""

from __future__ import annotations

from ..models import ModelArtifact, Study
from .errors import ServiceError

MEASURED_PRESET = "cpu-demo"
MACHINE = "2 CPU cores"


def _unmeasured(what: str) -> dict:
    return {
        "seconds": None,
        "text": f"no measured duration for {what} on {MACHINE}",
        "parts": {},
    }


def evaluate_estimate(*, study: Study, spec: dict, trains: bool = True) -> dict:
    """How long an evaluation job with ExperimentSpec fields ``spec`` takes."""
    from learning.evaluation.durations import estimate, experiment_seconds
    from learning.evaluation.experiment import ExperimentSpec

    try:
        parsed = ExperimentSpec.from_dict(spec)
    except (TypeError, ValueError) as error:
        raise ServiceError(f"bad evaluation settings: {error}") from error
    if parsed.preset != MEASURED_PRESET or parsed.asm_preset != MEASURED_PRESET:
        return _unmeasured(f"the {parsed.preset} preset")
    stages = experiment_seconds(
        parsed,
        study.env,
        dataset_steps=study.dataset.steps_target,
        trains=trains,
    )
    total = stages.pop("total")
    return estimate(total, **stages)


def train_asm_estimate(*, preset: str, steps: int | None) -> dict:
    """How long training an attribute model takes."""
    from learning.evaluation.durations import asm_training_seconds, estimate
    from learning.models.asm import ASM_PRESETS

    if preset != MEASURED_PRESET:
        return _unmeasured(f"the {preset} preset")
    seconds = asm_training_seconds(steps or ASM_PRESETS[preset].steps)
    return estimate(seconds, training=seconds)


def questionnaire_estimate(
    *,
    planners: list[ModelArtifact],
    algorithms: list[str],
    attributes: list[str],
    sets_per_cell: int,
    seconds: float,
    before_seconds: float | None,
) -> dict:
    """How long rendering a questionnaire's video sets takes."""
    from learning.evaluation.durations import estimate, video_sets_seconds
    from learning.evaluation.video_sets import VideoSetSettings

    from .questionnaires import questionnaire_conditions

    cells = questionnaire_conditions(planners, list(algorithms), list(attributes))
    sets = len(cells) * sets_per_cell
    video = VideoSetSettings(seconds=seconds, before_seconds=before_seconds)
    total = 0.0
    for planner in planners:
        per = sum(1 for p, _, _ in cells if p == planner) * sets_per_cell
        total += video_sets_seconds(
            sets=per, seconds=seconds, before_seconds=video.before_for(planner.env)
        )
    return estimate(total, video_sets=total) | {"sets": sets}
