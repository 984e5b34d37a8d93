"""Rows of the annotation app. Business logic lives in services and selectors."""

from __future__ import annotations

import secrets
from pathlib import Path

from django.conf import settings
from django.db import models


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

    name = models.CharField(max_length=120)
    code = models.CharField(max_length=16, unique=True)
    env = models.CharField(max_length=32)
    dataset = models.ForeignKey(
        BehaviourDataset, on_delete=models.PROTECT, related_name="studies"
    )
    # [{"name": "speed", "label": "Speed", "definition": "..."}, ...]
    attributes = models.JSONField(default=list)
    segment_length = models.PositiveIntegerField(default=100)
    n_pairs = models.PositiveIntegerField(default=200)
    labels_per_worker = models.PositiveIntegerField(default=120)
    overlap = models.FloatField(default=0.1)
    gold_rate = models.FloatField(default=0.05)
    assignment_expiry_minutes = models.PositiveIntegerField(default=30)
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
            self.code = secrets.token_hex(4).upper()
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
    # Dataset step indices of the segments, left first.
    segments = models.JSONField(default=list)
    width = models.PositiveIntegerField()
    height = models.PositiveIntegerField()
    status = models.CharField(
        max_length=16, choices=Status.choices, default=Status.QUEUED
    )
    # Relative to MEDIA_ROOT.
    file = models.CharField(max_length=255, blank=True)
    duration_s = models.FloatField(null=True, blank=True)
    error = models.TextField(blank=True)
    created_at = models.DateTimeField(auto_now_add=True)
    rendered_at = models.DateTimeField(null=True, blank=True)

    def __str__(self) -> str:
        return f"{self.kind} video {self.key[:10]} ({self.status})"

    @property
    def url(self) -> str:
        return settings.MEDIA_URL + self.file if self.file else ""


class Pair(models.Model):
    """Two segments of a study's dataset shown side by side."""

    study = models.ForeignKey(Study, on_delete=models.CASCADE, related_name="pairs")
    index = models.PositiveIntegerField()
    # Dataset step indices where the two segments start.
    first_start = models.PositiveIntegerField()
    second_start = models.PositiveIntegerField()
    # The pair video with the first segment on the left.
    video = models.ForeignKey(
        Video, null=True, blank=True, on_delete=models.SET_NULL, related_name="pairs"
    )
    # Script values per segment and the synthetic label ("left" = first):
    # {"first": {...}, "second": {...}, "labels": {...}}
    synthetic = models.JSONField(default=dict, blank=True)
    is_gold = models.BooleanField(default=False)
    created_at = models.DateTimeField(auto_now_add=True)

    class Meta:
        ordering = ["study", "index"]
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
