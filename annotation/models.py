"""Rows of the annotation app. Business logic lives in services and selectors."""

from __future__ import annotations

import secrets
from pathlib import Path

from django.conf import settings
from django.db import models

# Study and questionnaire codes travel in URLs and are typed in by hand: ten
# characters of Crockford's base32 (no I, L, O or U to misread), 50 random bits.
CODE_ALPHABET = "0123456789ABCDEFGHJKMNPQRSTVWXYZ"
CODE_LENGTH = 10


def public_code() -> str:
    return "".join(secrets.choice(CODE_ALPHABET) for _ in range(CODE_LENGTH))


class Role(models.TextChoices):
    ANNOTATOR = "annotator", "Annotator"
    EVALUATOR = "evaluator", "Evaluator"
    ADMIN = "admin", "Admin"


class BehaviourDataset(models.Model):
    """An HDF5 behaviour dataset on disk, generated here or imported."""

    class Status(models.TextChoices):
        GENERATING = "generating", "Generating"
        READY = "ready", "Ready"
        FAILED = "failed", "Failed"

    name = models.SlugField(max_length=80, unique=True)
    env = models.CharField(max_length=32)
    # Relative to settings.DATASETS_ROOT.
    path = models.CharField(max_length=255)
    status = models.CharField(
        max_length=16, choices=Status.choices, default=Status.GENERATING
    )
    steps_target = models.PositiveIntegerField(default=0)
    episodes_total = models.PositiveIntegerField(default=0)
    # Episodes in the merged file: a contiguous prefix of the generation plan,
    # so the indices of steps already there never change as the file grows.
    episodes_merged = models.PositiveIntegerField(default=0)
    steps_merged = models.PositiveIntegerField(default=0)
    seed = models.IntegerField(default=0)
    error = models.TextField(blank=True)
    metadata = models.JSONField(default=dict, blank=True)
    created_at = models.DateTimeField(auto_now_add=True)
    updated_at = models.DateTimeField(auto_now=True)

    class Meta:
        ordering = ["name"]

    def __str__(self) -> str:
        return f"{self.name} ({self.env})"

    @property
    def file_path(self) -> Path:
        return Path(settings.DATASETS_ROOT) / self.path

    @property
    def shard_dir(self) -> Path:
        return self.file_path.with_name(self.file_path.name + ".parts")


class Study(models.Model):
    """A labelling study over one dataset: which attributes, how many pairs."""

    class PairSelection(models.TextChoices):
        UNIFORM = "uniform", "Uniform"
        # Once an attribute model exists: pairs its ensemble disputes most.
        ACTIVE = "active", "Active (where the attribute model is unsure)"

    name = models.CharField(max_length=120)
    code = models.CharField(max_length=16, unique=True)
    env = models.CharField(max_length=32)
    dataset = models.ForeignKey(
        BehaviourDataset, on_delete=models.PROTECT, related_name="studies"
    )
    # [{"name": "speed", "label": "Speed", "definition": "..."}, ...]
    attributes = models.JSONField(default=list)
    segment_length = models.PositiveIntegerField(default=100)
    pair_selection = models.CharField(
        max_length=8, choices=PairSelection.choices, default=PairSelection.UNIFORM
    )
    n_pairs = models.PositiveIntegerField(default=200)
    labels_per_worker = models.PositiveIntegerField(default=120)
    overlap = models.FloatField(default=0.1)
    gold_rate = models.FloatField(default=0.05)
    assignment_expiry_minutes = models.PositiveIntegerField(default=30)
    instructions = models.TextField(
        blank=True,
        default=(
            "You will watch short videos of a simulated robot, two at a time, side "
            "by side. For each attribute below, say which side shows it more "
            "strongly, or Equal when you cannot tell them apart. Watch the whole "
            "clip (it loops) before answering. You can save and stop at any time "
            "and come back later to continue where you left off."
        ),
    )
    consent_text = models.TextField(
        blank=True,
        default=(
            "This study collects your judgements of robot videos to train "
            "machine-learning models. We store your answers, the time you take "
            "per video pair, and the platform identifiers in your link; nothing "
            "else about you. Taking part is voluntary and you may stop at any "
            "time. There are no known risks."
        ),
    )
    completion_redirect_url = models.URLField(blank=True)
    video_width = models.PositiveIntegerField(default=320)
    video_height = models.PositiveIntegerField(default=240)
    seed = models.IntegerField(default=0)
    created_by = models.ForeignKey(
        settings.AUTH_USER_MODEL,
        null=True,
        blank=True,
        on_delete=models.SET_NULL,
        related_name="studies_created",
    )
    # The admin who manages the study and its jobs, exports, invitations and
    # models; superusers manage every study. A study without an owner (its
    # owner was deleted, or it was made from the command line) is managed by
    # superusers only until one gives it an owner in the Django admin.
    owner = models.ForeignKey(
        settings.AUTH_USER_MODEL,
        null=True,
        blank=True,
        on_delete=models.SET_NULL,
        related_name="studies_owned",
    )
    created_at = models.DateTimeField(auto_now_add=True)

    class Meta:
        ordering = ["-created_at"]
        verbose_name_plural = "studies"
        constraints = [
            models.CheckConstraint(
                condition=models.Q(overlap__gte=0) & models.Q(overlap__lte=1),
                name="study_overlap_is_a_share",
            ),
            models.CheckConstraint(
                condition=models.Q(gold_rate__gte=0) & models.Q(gold_rate__lte=1),
                name="study_gold_rate_is_a_share",
            ),
        ]

    def __str__(self) -> str:
        return self.name

    def save(self, *args, **kwargs):
        if not self.code:
            self.code = public_code()
        super().save(*args, **kwargs)

    def get_absolute_url(self) -> str:
        from django.urls import reverse

        return reverse("study_detail", args=[self.pk])


class Video(models.Model):
    """A rendered mp4, cached by content: one row per cache key."""

    class Kind(models.TextChoices):
        PAIR = "pair", "Pair"
        SINGLE = "single", "Single clip"

    class Status(models.TextChoices):
        QUEUED = "queued", "Queued"
        RENDERING = "rendering", "Rendering"
        READY = "ready", "Ready"
        FAILED = "failed", "Failed"

    key = models.CharField(max_length=64, unique=True)
    kind = models.CharField(max_length=8, choices=Kind.choices)
    dataset = models.ForeignKey(
        BehaviourDataset, on_delete=models.CASCADE, related_name="videos"
    )
    # Dataset step indices and lengths of the segments, left first, and the
    # hash of their states: with the size and renderer version, what decides
    # the pixels (the key is derived from these).
    segments = models.JSONField(default=list)
    source_hash = models.CharField(max_length=64)
    width = models.PositiveIntegerField()
    height = models.PositiveIntegerField()
    status = models.CharField(
        max_length=16, choices=Status.choices, default=Status.QUEUED
    )
    # Relative to MEDIA_ROOT.
    file = models.CharField(max_length=255, blank=True)
    duration_s = models.FloatField(null=True, blank=True)
    error = models.TextField(blank=True)
    # Renders started (a claim each, annotation/services/videos.py); a video
    # whose renders all died is failed once they reach ALIGNDIFF_JOB_MAX_ATTEMPTS.
    render_attempts = models.PositiveSmallIntegerField(default=0)
    # When the running render claimed it: one older than the render queue's
    # time limit lost its worker.
    claimed_at = models.DateTimeField(null=True, blank=True)
    created_at = models.DateTimeField(auto_now_add=True)
    rendered_at = models.DateTimeField(null=True, blank=True)

    def __str__(self) -> str:
        return f"{self.kind} video {self.key[:10]} ({self.status})"

    @property
    def url(self) -> str:
        return self.url_of(self.file)

    @staticmethod
    def url_of(file: str) -> str:
        """The address of a stored video file ("" for none)."""
        return settings.MEDIA_URL + file if file else ""


class Pair(models.Model):
    """Two segments of a study's dataset shown side by side."""

    study = models.ForeignKey(Study, on_delete=models.CASCADE, related_name="pairs")
    index = models.PositiveIntegerField()
    # Dataset step indices where the two segments start.
    first_start = models.PositiveIntegerField()
    second_start = models.PositiveIntegerField()
    # The pair video with the first segment on the left, and the one with the
    # second segment on the left: each assignment shows one of them at random.
    video = models.ForeignKey(
        Video, null=True, blank=True, on_delete=models.SET_NULL, related_name="pairs"
    )
    video_swapped = models.ForeignKey(
        Video,
        null=True,
        blank=True,
        on_delete=models.SET_NULL,
        related_name="pairs_swapped",
    )
    # How many workers label this pair: 3 on overlap pairs (for agreement).
    # Gold pairs are shown to every worker who draws one and have no quota.
    quota = models.PositiveSmallIntegerField(default=1)
    # Script values per segment and the synthetic label ("left" = first):
    # {"first": {...}, "second": {...}, "labels": {...}}
    synthetic = models.JSONField(default=dict, blank=True)
    is_gold = models.BooleanField(default=False)
    # Set when every quota slot holds a submitted label set, which is for
    # good: the selector skips filled pairs without counting their slots. A
    # hint only; the count under the lock decides. Gold pairs (no quota)
    # never fill.
    filled = models.BooleanField(default=False)
    created_at = models.DateTimeField(auto_now_add=True)

    class Meta:
        ordering = ["study", "index"]
        indexes = [
            models.Index(
                fields=["study", "is_gold", "filled", "index"],
                name="pair_open_in_order",
            )
        ]
        constraints = [
            models.UniqueConstraint(
                fields=["study", "index"], name="pair_index_unique_in_study"
            ),
            models.UniqueConstraint(
                fields=["study", "first_start", "second_start"],
                name="pair_segments_unique_in_study",
            ),
            models.CheckConstraint(
                condition=~models.Q(first_start=models.F("second_start")),
                name="pair_segments_differ",
            ),
        ]

    def __str__(self) -> str:
        return f"{self.study} pair {self.index}"


class Participation(models.Model):
    """A worker (annotator) in one study: how they entered, where they are."""

    user = models.ForeignKey(
        settings.AUTH_USER_MODEL,
        on_delete=models.CASCADE,
        related_name="participations",
    )
    study = models.ForeignKey(
        Study, on_delete=models.CASCADE, related_name="participations"
    )
    # Crowdsourcing-platform parameters from the entry URL.
    prolific_pid = models.CharField(max_length=64, blank=True)
    platform_study_id = models.CharField(max_length=64, blank=True)
    platform_session_id = models.CharField(max_length=64, blank=True)
    entered_via = models.CharField(max_length=16, default="code")
    consented_at = models.DateTimeField(null=True, blank=True)
    instructions_seen_at = models.DateTimeField(null=True, blank=True)
    completed_at = models.DateTimeField(null=True, blank=True)
    completion_code = models.CharField(max_length=16, blank=True)
    # Excluded workers' labels stay stored but are left out of training data.
    excluded = models.BooleanField(default=False)
    excluded_reason = models.CharField(max_length=200, blank=True)
    # A personal link to resume from another browser.
    resume_token = models.CharField(max_length=43, unique=True, null=True, blank=True)
    created_at = models.DateTimeField(auto_now_add=True)

    class Meta:
        constraints = [
            models.UniqueConstraint(
                fields=["user", "study"], name="participation_one_per_user_and_study"
            ),
            # A platform ID takes part once; a second browser is refused.
            models.UniqueConstraint(
                fields=["study", "prolific_pid"],
                condition=~models.Q(prolific_pid=""),
                name="participation_one_per_platform_id_and_study",
            ),
        ]

    def __str__(self) -> str:
        return f"{self.user} in {self.study}"

    def save(self, *args, **kwargs):
        if not self.resume_token:
            self.resume_token = secrets.token_urlsafe(24)
        super().save(*args, **kwargs)


class Invitation(models.Model):
    """A link that lets people join a study without an account.

    Opening the link shows a start page; a slot is used (and an account made)
    only when the visitor starts, so link previews and scanners use nothing.
    """

    study = models.ForeignKey(
        Study, on_delete=models.CASCADE, related_name="invitations"
    )
    token = models.CharField(max_length=43, unique=True)
    max_uses = models.PositiveIntegerField(default=1000)
    uses = models.PositiveIntegerField(default=0)
    created_at = models.DateTimeField(auto_now_add=True)
    # Null for links made before invitations expired; new ones always expire.
    expires_at = models.DateTimeField(null=True, blank=True)
    revoked_at = models.DateTimeField(null=True, blank=True)

    class Meta:
        ordering = ["-created_at"]
        constraints = [
            models.CheckConstraint(
                condition=models.Q(uses__lte=models.F("max_uses")),
                name="invitation_uses_within_max",
            )
        ]

    def __str__(self) -> str:
        return f"invitation to {self.study}"

    def refusal(self, now) -> str:
        """Why the link cannot be used now ('' when it can)."""
        if self.revoked_at is not None:
            return "this invitation link has been withdrawn by the researcher"
        if self.expires_at is not None and self.expires_at <= now:
            return "this invitation link has expired"
        if self.uses >= self.max_uses:
            return "this invitation link has been used up"
        return ""

    def save(self, *args, **kwargs):
        if not self.token:
            self.token = secrets.token_urlsafe(24)
        super().save(*args, **kwargs)


class Assignment(models.Model):
    """One pair given to one worker; its label set once submitted."""

    class Status(models.TextChoices):
        ACTIVE = "active", "Active"
        SUBMITTED = "submitted", "Submitted"
        EXPIRED = "expired", "Expired"

    participation = models.ForeignKey(
        Participation, on_delete=models.CASCADE, related_name="assignments"
    )
    pair = models.ForeignKey(Pair, on_delete=models.CASCADE, related_name="assignments")
    status = models.CharField(
        max_length=16, choices=Status.choices, default=Status.ACTIVE
    )
    # True when the pair's second segment is shown on the left.
    swapped = models.BooleanField()
    is_gold = models.BooleanField(default=False)
    created_at = models.DateTimeField(auto_now_add=True)
    expires_at = models.DateTimeField()
    submitted_at = models.DateTimeField(null=True, blank=True)
    # Milliseconds the page was visible with this pair, as the page measured,
    # and the server's own count from first serving to submit.
    time_on_task_ms = models.PositiveIntegerField(null=True, blank=True)
    server_time_ms = models.PositiveIntegerField(null=True, blank=True)
    flagged_fast = models.BooleanField(default=False)
    # The submit's idempotency key: a resent submit carries the same one.
    submit_token = models.CharField(max_length=64, blank=True)

    class Meta:
        ordering = ["created_at"]
        constraints = [
            models.UniqueConstraint(
                fields=["participation", "pair"], name="assignment_pair_once_per_worker"
            ),
            models.UniqueConstraint(
                fields=["participation"],
                condition=models.Q(status="active"),
                name="assignment_one_active_per_worker",
            ),
        ]
        indexes = [models.Index(fields=["pair", "status"])]

    def __str__(self) -> str:
        return f"{self.participation} · pair {self.pair.index} ({self.status})"


class Label(models.Model):
    """One attribute's judgement in one assignment."""

    class Choice(models.TextChoices):
        LEFT = "left", "Left side"
        EQUAL = "equal", "Equal"
        RIGHT = "right", "Right side"

    assignment = models.ForeignKey(
        Assignment, on_delete=models.CASCADE, related_name="labels"
    )
    attribute = models.CharField(max_length=32)
    # What the worker clicked, as the sides were shown to them.
    choice = models.CharField(max_length=8, choices=Choice.choices)
    # The same judgement relative to the pair's segments: +1 when the first
    # segment shows the attribute more strongly, -1 the second, 0 equal.
    preference = models.SmallIntegerField()
    created_at = models.DateTimeField(auto_now_add=True)

    class Meta:
        constraints = [
            models.UniqueConstraint(
                fields=["assignment", "attribute"], name="label_one_per_attribute"
            ),
            models.CheckConstraint(
                condition=models.Q(choice__in=["left", "equal", "right"]),
                name="label_choice_valid",
            ),
            models.CheckConstraint(
                condition=models.Q(preference__in=[-1, 0, 1]),
                name="label_preference_valid",
            ),
        ]

    def __str__(self) -> str:
        return f"{self.attribute}={self.choice}"


class ModelArtifact(models.Model):
    """A trained model version: config, weights, metrics and data hash on disk.

    Later jobs pick a model by (kind, env, version); files live under
    MEDIA_ROOT/models/<kind>/<env>/v<version>/.
    """

    class Kind(models.TextChoices):
        ASM = "asm", "Attribute strength model"
        PLANNER = "planner", "Diffusion planner"

    kind = models.CharField(max_length=16, choices=Kind.choices)
    env = models.CharField(max_length=32)
    version = models.PositiveIntegerField()
    study = models.ForeignKey(
        Study, null=True, blank=True, on_delete=models.SET_NULL, related_name="models"
    )
    # Relative to MEDIA_ROOT: the directory with checkpoint.pt, curves.png, ...
    path = models.CharField(max_length=255)
    config = models.JSONField(default=dict)
    metrics = models.JSONField(default=dict)
    data_hash = models.CharField(max_length=64)
    created_at = models.DateTimeField(auto_now_add=True)

    class Meta:
        ordering = ["kind", "env", "-version"]
        constraints = [
            models.UniqueConstraint(
                fields=["kind", "env", "version"], name="model_version_unique"
            )
        ]

    def __str__(self) -> str:
        return f"{self.kind} {self.env} v{self.version}"


class Job(models.Model):
    """A long piece of work an admin started: training, relabelling, evaluation."""

    class Kind(models.TextChoices):
        TRAIN_ASM = "train_asm", "Train attribute model"
        RELABEL = "relabel", "Relabel dataset"
        EVALUATE = "evaluate", "Train and evaluate planners"
        VIDEO_SETS = "video_sets", "Render questionnaire video sets"

    kind = models.CharField(max_length=16, choices=Kind.choices)
    study = models.ForeignKey(
        Study, null=True, blank=True, on_delete=models.CASCADE, related_name="jobs"
    )

    class Status(models.TextChoices):
        QUEUED = "queued", "Queued"
        RUNNING = "running", "Running"
        DONE = "done", "Done"
        FAILED = "failed", "Failed"
        CANCELLED = "cancelled", "Cancelled"

    status = models.CharField(
        max_length=16, choices=Status.choices, default=Status.QUEUED
    )
    config = models.JSONField(default=dict)
    metrics = models.JSONField(default=dict, blank=True)
    progress = models.FloatField(default=0.0)
    progress_text = models.CharField(max_length=200, blank=True)
    log = models.TextField(blank=True)
    error = models.TextField(blank=True)
    cancel_requested = models.BooleanField(default=False)
    attempts = models.PositiveSmallIntegerField(default=0)
    # The model version this job made, or the one it used (relabel).
    artifact = models.ForeignKey(
        ModelArtifact,
        null=True,
        blank=True,
        on_delete=models.SET_NULL,
        related_name="jobs",
    )
    created_by = models.ForeignKey(
        settings.AUTH_USER_MODEL, null=True, blank=True, on_delete=models.SET_NULL
    )
    created_at = models.DateTimeField(auto_now_add=True)
    started_at = models.DateTimeField(null=True, blank=True)
    # Stamped every few seconds by a thread of the running process: a running
    # job whose heartbeat is old lost its worker and can be resumed from its
    # last checkpoint.
    heartbeat_at = models.DateTimeField(null=True, blank=True)
    # The runner's last progress report (the heartbeat thread beats on while
    # the runner hangs): a job without one for ALIGNDIFF_JOB_NO_PROGRESS_S is
    # failed and its process terminated.
    progress_at = models.DateTimeField(null=True, blank=True)
    # The Celery task running the current attempt, to terminate it.
    task_id = models.CharField(max_length=64, blank=True)
    finished_at = models.DateTimeField(null=True, blank=True)

    class Meta:
        ordering = ["-created_at"]
        constraints = [
            models.CheckConstraint(
                condition=models.Q(progress__gte=0) & models.Q(progress__lte=1),
                name="job_progress_is_a_share",
            )
        ]

    def __str__(self) -> str:
        return f"{self.get_kind_display()} #{self.pk} ({self.status})"

    def get_absolute_url(self) -> str:
        from django.urls import reverse

        return reverse("job_detail", args=[self.pk])

    @property
    def work_dir(self) -> Path:
        """Checkpoints and plots while the job runs.

        Named by id and creation time, so a job never resumes from the
        checkpoint of an older job that had the same id (a reset database).
        """
        stamp = self.created_at.strftime("%Y%m%dT%H%M%S%f")
        return Path(settings.MEDIA_ROOT) / "jobs" / f"{self.pk}-{stamp}"

    @property
    def finished(self) -> bool:
        return self.status in (
            self.Status.DONE,
            self.Status.FAILED,
            self.Status.CANCELLED,
        )


class PlaygroundSession(models.Model):
    """A live planner run an admin steers from the results page.

    The worker running it reads ``target``/``mask`` before every decision, so
    a change takes effect at once; it writes the latest frame and the running
    strengths into ``media/playground/<pk>/`` for the page to poll, and stops
    when asked, when the page has not polled for a while, or at its time limit.
    """

    class Status(models.TextChoices):
        STARTING = "starting", "Starting"
        RUNNING = "running", "Running"
        STOPPED = "stopped", "Stopped"
        FAILED = "failed", "Failed"

    study = models.ForeignKey(
        Study, on_delete=models.CASCADE, related_name="playground_sessions"
    )
    artifact = models.ForeignKey(
        ModelArtifact, on_delete=models.CASCADE, related_name="playground_sessions"
    )
    created_by = models.ForeignKey(
        settings.AUTH_USER_MODEL, null=True, blank=True, on_delete=models.SET_NULL
    )
    status = models.CharField(
        max_length=16, choices=Status.choices, default=Status.STARTING
    )
    # Strength per attribute name in [0, 1], and the asked-for attribute names.
    target = models.JSONField(default=dict)
    mask = models.JSONField(default=list)
    options = models.JSONField(default=dict)  # planner settings of this run
    stop_requested = models.BooleanField(default=False)
    error = models.TextField(blank=True)
    created_at = models.DateTimeField(auto_now_add=True)
    last_seen_at = models.DateTimeField(null=True, blank=True)
    finished_at = models.DateTimeField(null=True, blank=True)

    class Meta:
        ordering = ["-created_at"]

    def __str__(self) -> str:
        return f"playground #{self.pk} ({self.status})"

    @property
    def finished(self) -> bool:
        return self.status in (self.Status.STOPPED, self.Status.FAILED)

    @property
    def media_dir(self) -> Path:
        return Path(settings.MEDIA_ROOT) / "playground" / str(self.pk)


# --- evaluator questionnaires (the paper's "Evaluation by humans") -----------


class Questionnaire(models.Model):
    """Video sets to sort, handed out to evaluators a few at a time.

    A questionnaire is built from trained planners (and their baselines) by a
    job that renders its video sets; it opens when they are all rendered.
    """

    class Status(models.TextChoices):
        BUILDING = "building", "Rendering video sets"
        OPEN = "open", "Open"
        FAILED = "failed", "Failed"

    study = models.ForeignKey(
        Study, on_delete=models.CASCADE, related_name="questionnaires"
    )
    name = models.CharField(max_length=120)
    code = models.CharField(max_length=16, unique=True)
    status = models.CharField(
        max_length=16, choices=Status.choices, default=Status.BUILDING
    )
    sets_per_evaluator = models.PositiveIntegerField()
    # What the build job renders: planner ids, algorithms, attributes, sets per
    # (planner, algorithm, attribute), video settings, seed.
    config = models.JSONField(default=dict)
    consent_text = models.TextField(
        blank=True,
        default=(
            "This questionnaire asks you to sort short videos of simulated robots "
            "by how strongly they show a behaviour. We store your answers, the "
            "time you take per question, your answers to four questions about "
            "yourself (each of which you may decline) and the platform "
            "identifiers in your link; nothing else about you. Taking part is "
            "voluntary and you may stop at any time. There are no known risks."
        ),
    )
    completion_redirect_url = models.URLField(blank=True)
    build_job = models.ForeignKey(
        Job, null=True, blank=True, on_delete=models.SET_NULL, related_name="+"
    )
    created_by = models.ForeignKey(
        settings.AUTH_USER_MODEL, null=True, blank=True, on_delete=models.SET_NULL
    )
    created_at = models.DateTimeField(auto_now_add=True)

    class Meta:
        ordering = ["-created_at"]
        constraints = [
            models.CheckConstraint(
                condition=models.Q(sets_per_evaluator__gte=1),
                name="questionnaire_asks_something",
            )
        ]

    def __str__(self) -> str:
        return self.name

    def save(self, *args, **kwargs):
        if not self.code:
            self.code = public_code()
        super().save(*args, **kwargs)

    def get_absolute_url(self) -> str:
        from django.urls import reverse

        return reverse("questionnaire_detail", args=[self.pk])


class VideoSet(models.Model):
    """One attribute at three strengths from one start state, by one algorithm.

    ``clips`` are the videos in level order (``levels[i]`` made ``clips[i]``);
    the file names are random, so nothing an evaluator can see tells the level
    or the algorithm.
    """

    class LabelType(models.TextChoices):
        SYNTHETIC = "synthetic", "Synthetic"
        HUMAN = "human", "Human"

    questionnaire = models.ForeignKey(
        Questionnaire, on_delete=models.CASCADE, related_name="video_sets"
    )
    planner = models.ForeignKey(
        ModelArtifact, null=True, on_delete=models.SET_NULL, related_name="+"
    )
    algorithm = models.CharField(max_length=16)
    env = models.CharField(max_length=32)
    attribute = models.CharField(max_length=32)
    # The labels the planner's attribute model learnt from.
    label_type = models.CharField(max_length=16, choices=LabelType.choices)
    # Which of the cell's sets this is; sets of one index share a start state.
    index = models.PositiveIntegerField()
    start_step = models.PositiveIntegerField()
    levels = models.JSONField(default=list)
    clips = models.JSONField(default=list)  # relative to MEDIA_ROOT, level order
    before_clip = models.CharField(max_length=255, blank=True)
    # The attribute's strength over the motion before the change (Walker).
    current_strength = models.FloatField(null=True, blank=True)
    seconds = models.FloatField()  # of motion per level
    before_seconds = models.FloatField(default=0.0)  # of motion before the change
    diverged = models.JSONField(default=list)  # per level
    created_at = models.DateTimeField(auto_now_add=True)

    class Meta:
        ordering = ["questionnaire", "pk"]
        constraints = [
            models.UniqueConstraint(
                fields=["questionnaire", "planner", "algorithm", "attribute", "index"],
                name="video_set_once_per_cell_and_index",
            )
        ]

    def __str__(self) -> str:
        return f"{self.algorithm} {self.env} {self.attribute} #{self.index}"

    @property
    def urls(self) -> list[str]:
        return [settings.MEDIA_URL + clip for clip in self.clips]

    @property
    def before_url(self) -> str:
        return settings.MEDIA_URL + self.before_clip if self.before_clip else ""

    @property
    def level_urls(self) -> list[tuple[float, str]]:
        """(level, video URL) in level order, for admins."""
        return list(zip(self.levels, self.urls, strict=True))


class Respondent(models.Model):
    """An evaluator in one questionnaire: how they entered, who they are, where
    they got to."""

    questionnaire = models.ForeignKey(
        Questionnaire, on_delete=models.CASCADE, related_name="respondents"
    )
    user = models.ForeignKey(
        settings.AUTH_USER_MODEL, on_delete=models.CASCADE, related_name="+"
    )
    prolific_pid = models.CharField(max_length=64, blank=True)
    platform_study_id = models.CharField(max_length=64, blank=True)
    platform_session_id = models.CharField(max_length=64, blank=True)
    consented_at = models.DateTimeField(null=True, blank=True)

    class Gender(models.TextChoices):
        MALE = "male", "Male"
        FEMALE = "female", "Female"
        OTHER = "other", "Another gender"
        UNSAID = "unsaid", "Prefer not to say"

    gender = models.CharField(max_length=16, choices=Gender.choices, blank=True)

    class AgeBand(models.TextChoices):
        UNDER_25 = "18-24", "18 to 24"
        UNDER_35 = "25-34", "25 to 34"
        UNDER_45 = "35-44", "35 to 44"
        UNDER_55 = "45-54", "45 to 54"
        OLDER = "55+", "55 or older"
        UNSAID = "unsaid", "Prefer not to say"

    age_band = models.CharField(max_length=16, choices=AgeBand.choices, blank=True)

    class Education(models.TextChoices):
        SCHOOL = "school", "Secondary school or less"
        BACHELOR = "bachelor", "Bachelor's degree or equivalent"
        MASTER = "master", "Master's degree or equivalent"
        DOCTORATE = "doctorate", "Doctorate"
        UNSAID = "unsaid", "Prefer not to say"

    education = models.CharField(max_length=16, choices=Education.choices, blank=True)

    class AIExperience(models.TextChoices):
        NONE = "none", "No experience with AI"
        STUDIED = "studied", "I have studied AI or machine learning"
        WORK = "work", "I work with AI or machine learning"
        UNSAID = "unsaid", "Prefer not to say"

    ai_experience = models.CharField(
        max_length=16, choices=AIExperience.choices, blank=True
    )

    demographics_at = models.DateTimeField(null=True, blank=True)
    completed_at = models.DateTimeField(null=True, blank=True)
    completion_code = models.CharField(max_length=16, blank=True)
    resume_token = models.CharField(max_length=43, unique=True)
    created_at = models.DateTimeField(auto_now_add=True)

    class Meta:
        ordering = ["created_at"]
        constraints = [
            models.UniqueConstraint(
                fields=["user", "questionnaire"],
                name="respondent_one_per_user_and_questionnaire",
            ),
            models.UniqueConstraint(
                fields=["questionnaire", "prolific_pid"],
                condition=~models.Q(prolific_pid=""),
                name="respondent_one_per_platform_id_and_questionnaire",
            ),
            models.CheckConstraint(
                condition=models.Q(demographics_at__isnull=True)
                | (
                    ~models.Q(gender="")
                    & ~models.Q(age_band="")
                    & ~models.Q(education="")
                    & ~models.Q(ai_experience="")
                ),
                name="respondent_demographics_whole",
            ),
        ]

    def __str__(self) -> str:
        return f"{self.user} in {self.questionnaire}"

    def save(self, *args, **kwargs):
        if not self.resume_token:
            self.resume_token = secrets.token_urlsafe(24)
        super().save(*args, **kwargs)


class Question(models.Model):
    """One video set put to one respondent, and their answer once given.

    ``order`` is the shuffled display order: video ``j`` on the page is clip
    ``order[j]`` of the set. ``answer`` is what the respondent gave per shown
    video; ``ranks`` the same per level (rank given to the level-i clip).
    """

    respondent = models.ForeignKey(
        Respondent, on_delete=models.CASCADE, related_name="questions"
    )
    video_set = models.ForeignKey(
        VideoSet, on_delete=models.CASCADE, related_name="questions"
    )
    position = models.PositiveIntegerField()
    order = models.JSONField()
    served_at = models.DateTimeField(null=True, blank=True)
    answered_at = models.DateTimeField(null=True, blank=True)
    answer = models.JSONField(null=True, blank=True)
    ranks = models.JSONField(null=True, blank=True)
    correct = models.BooleanField(null=True, blank=True)
    # Milliseconds the page was visible with this question, as the page
    # measured, and the server's count from first serving to the answer.
    time_on_task_ms = models.PositiveIntegerField(null=True, blank=True)
    server_time_ms = models.PositiveIntegerField(null=True, blank=True)

    class Meta:
        ordering = ["respondent", "position"]
        constraints = [
            models.UniqueConstraint(
                fields=["respondent", "position"], name="question_position_unique"
            ),
            models.UniqueConstraint(
                fields=["respondent", "video_set"], name="question_set_once_each"
            ),
            models.CheckConstraint(
                condition=(
                    models.Q(answered_at__isnull=True, correct__isnull=True)
                    | models.Q(
                        answered_at__isnull=False,
                        correct__isnull=False,
                        served_at__isnull=False,
                    )
                ),
                name="question_answer_whole",
            ),
        ]

    def __str__(self) -> str:
        return f"{self.respondent} · question {self.position + 1}"


class EntryRefusal(models.Model):
    """A platform ID that arrived from a browser other than the one taking part
    with it, and was refused (its resume link is the way to change browser)."""

    study = models.ForeignKey(
        Study,
        null=True,
        blank=True,
        on_delete=models.CASCADE,
        related_name="entry_refusals",
    )
    questionnaire = models.ForeignKey(
        Questionnaire,
        null=True,
        blank=True,
        on_delete=models.CASCADE,
        related_name="entry_refusals",
    )
    prolific_pid = models.CharField(max_length=64)
    entered_via = models.CharField(max_length=16)
    user_agent = models.CharField(max_length=200, blank=True)
    created_at = models.DateTimeField(auto_now_add=True)

    class Meta:
        ordering = ["-created_at"]
        constraints = [
            models.CheckConstraint(
                condition=(
                    models.Q(study__isnull=False, questionnaire__isnull=True)
                    | models.Q(study__isnull=True, questionnaire__isnull=False)
                ),
                name="entry_refusal_for_a_study_or_a_questionnaire",
            )
        ]

    def __str__(self) -> str:
        return f"refused {self.prolific_pid} in {self.study or self.questionnaire}"
