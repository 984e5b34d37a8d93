from .admin_pages import (  # noqa: F401
    study_exclude_below,
    study_export,
    study_invitation_create,
    study_invitation_revoke,
    study_new,
    study_quality,
    worker_exclusion,
)
from .annotate import (  # noqa: F401
    annotate,
    api_next,
    api_submit,
    consent,
    done,
    instructions,
    join_code,
    join_invitation,
    paused,
    resume,
)
from .common import healthz, home, media, study_detail, study_progress  # noqa: F401
from .estimates import study_estimate  # noqa: F401
from .jobs import (  # noqa: F401
    job_cancel,
    job_detail,
    job_relabel,
    job_resume,
    job_status,
    job_train_asm,
    study_feedback_import,
)
from .questionnaires import (  # noqa: F401
    questionnaire_about,
    questionnaire_answer,
    questionnaire_consent,
    questionnaire_detail,
    questionnaire_done,
    questionnaire_export,
    questionnaire_join,
    questionnaire_new,
    questionnaire_paused,
    questionnaire_question,
    questionnaire_results,
    questionnaire_resume,
    questionnaire_status,
)
from .results import (  # noqa: F401
    job_evaluate,
    playground_frame,
    playground_instruct,
    playground_start,
    playground_state,
    playground_stop,
    playground_target,
    study_results,
)
