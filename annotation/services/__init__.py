"""Services: the functions that change state. Views and tasks call these."""

from .data import *  # noqa: F401,F403
from .data import (  # noqa: F401
    MERGE_EVERY_EPISODES,
    SEGMENT_STRIDE,
    ServiceError,
    _load_segments,
)
from .jobs import (  # noqa: F401
    JobCancelled,
    ProgressReporter,
    job_cancel,
    job_create,
    job_is_stale,
    job_log,
    job_resume,
    job_run,
)
from .labelling import *  # noqa: F401,F403
from .labelling import Conflict, Next, NotYours, Submitted  # noqa: F401
from .quality import *  # noqa: F401,F403
from .training import run_relabel, run_train_asm  # noqa: F401
