"""Services: the functions that change state. Views and tasks call these.

This package re-exports each module's public names (ruff's F401/F403 are off
for this file in pyproject.toml).
"""

from .datasets import (
    MERGE_EVERY_EPISODES,
    dataset_after_growth,
    dataset_create_generated,
    dataset_enqueue_missing_shards,
    dataset_generate_shard,
    dataset_generate_shards_locally,
    dataset_merge,
    dataset_register_file,
    dataset_shard_claim,
    dataset_shards_done,
)
from .errors import ServiceError
from .estimates import evaluate_estimate, questionnaire_estimate, train_asm_estimate
from .evaluation import evaluation_results, run_evaluate
from .feedback import (
    ImportedFeedback,
    feedback_import,
    feedback_training_pairs,
    imported_feedback_dir,
    imported_feedback_path,
)
from .jobs import (
    JobCancelled,
    ProgressReporter,
    job_cancel,
    job_create,
    job_is_stale,
    job_log,
    job_resume,
    job_run,
    job_run_with_bar,
)
from .labelling import (
    FPS,
    INVITATION_DAYS,
    INVITATION_MAX_DAYS,
    PLATFORM_PARAMS,
    TOKEN_PATTERN,
    AlreadyTakingPart,
    Conflict,
    Next,
    NotYours,
    Submitted,
    account_move_to_this_browser,
    assignment_next,
    entry_refusal_record,
    invitation_accept,
    invitation_create,
    invitation_open,
    invitation_revoke,
    label_set_submit,
    participation_consent,
    participation_enter,
    participation_instructions_seen,
    participation_own,
    platform_fields,
    user_is_platform_worker,
    user_opens_by_link,
)
from .playground import (
    playground_instruct,
    playground_run,
    playground_set_target,
    playground_start,
    playground_state,
    playground_stop,
)
from .quality import *  # it declares __all__
from .questionnaires import (
    DEMOGRAPHICS,
    AlreadyAnswered,
    planner_algorithms,
    planner_attributes,
    planner_label_type,
    question_answer,
    question_current,
    questionnaire_check_open,
    questionnaire_create,
    respondent_consent,
    respondent_demographics_set,
    respondent_enter,
    respondent_own,
    run_video_sets,
    video_set_description,
)
from .segments import SEGMENT_STRIDE
from .studies import default_attributes, study_create, study_extend_pairs
from .training import (  # importing registers the runners
    run_relabel,
    run_train_asm,
    study_feedback_pairs,
)
from .users import roles_ensure, user_create_with_role
from .videos import PAIR_CAPTIONS, pair_videos_ensure, video_get_or_queue, video_render
