"""Services: the functions that change state. Views and tasks call these."""

from .data import *  # noqa: F401,F403
from .data import (  # noqa: F401
    MERGE_EVERY_EPISODES,
    SEGMENT_STRIDE,
    ServiceError,
    _load_segments,
)
from .labelling import *  # noqa: F401,F403
from .labelling import Conflict, Next, NotYours, Submitted  # noqa: F401
from .quality import *  # noqa: F401,F403
