"""The Django admin: every row the app keeps, for looking things up.

Rows whose fields carry a rule (a token, a code, a count kept by a service, a
job's state) are read-only here: changing them goes through the app's own
pages (exclusion, revoking an invitation, cancelling a job), whose services
keep the rules. What the admin may change is listed per model.
"""

from django.contrib import admin

from .models import (
    BehaviourDataset,
    EntryRefusal,
    Invitation,
    Job,
    ModelArtifact,
    Pair,
    Participation,
    Questionnaire,
    Respondent,
    Study,
    Video,
)


class ReadOnlyAdmin(admin.ModelAdmin):
    """Shown, searched and filtered; never added or changed here."""

    def has_add_permission(self, request) -> bool:
        return False

    def has_change_permission(self, request, obj=None) -> bool:
        return False


@admin.register(BehaviourDataset)
class BehaviourDatasetAdmin(admin.ModelAdmin):
    list_display = ("name", "env", "status", "episodes_merged", "episodes_total")


@admin.register(Study)
class StudyAdmin(admin.ModelAdmin):
    list_display = ("name", "code", "env", "dataset", "n_pairs")
    readonly_fields = ("code", "dataset", "env", "seed", "created_at")


@admin.register(Pair)
class PairAdmin(admin.ModelAdmin):
    list_display = ("study", "index", "first_start", "second_start", "is_gold")
    list_filter = ("study",)


@admin.register(Video)
class VideoAdmin(admin.ModelAdmin):
    list_display = ("key", "kind", "status", "file", "rendered_at")
    list_filter = ("status", "kind")


@admin.register(Participation)
class ParticipationAdmin(admin.ModelAdmin):
    """Only the exclusion can change (as on the quality page)."""

    list_display = (
        "user",
        "study",
        "prolific_pid",
        "entered_via",
        "completed_at",
        "excluded",
    )
    list_filter = ("study", "excluded", "entered_via")
    search_fields = ("prolific_pid", "user__username")
    fields = (
        "user",
        "study",
        "prolific_pid",
        "platform_study_id",
        "platform_session_id",
        "entered_via",
        "consented_at",
        "instructions_seen_at",
        "completed_at",
        "completion_code",
        "created_at",
        "excluded",
        "excluded_reason",
    )
    readonly_fields = tuple(
        f for f in fields if f not in ("excluded", "excluded_reason")
    )

    def has_add_permission(self, request) -> bool:
        return False


@admin.register(Invitation)
class InvitationAdmin(admin.ModelAdmin):
    """The expiry, the number of uses and the withdrawal can change; the token
    and the count of uses cannot."""

    list_display = ("study", "uses", "max_uses", "expires_at", "revoked_at")
    list_filter = ("study",)
    fields = (
        "study",
        "token",
        "uses",
        "max_uses",
        "created_at",
        "expires_at",
        "revoked_at",
    )
    readonly_fields = ("study", "token", "uses", "created_at")

    def has_add_permission(self, request) -> bool:
        return False  # made on the study page, which shows the link


@admin.register(Job)
class JobAdmin(ReadOnlyAdmin):
    list_display = ("__str__", "kind", "study", "status", "progress", "created_at")
    list_filter = ("kind", "status")


@admin.register(ModelArtifact)
class ModelArtifactAdmin(ReadOnlyAdmin):
    list_display = ("__str__", "kind", "env", "version", "study", "created_at")
    list_filter = ("kind", "env")


@admin.register(Questionnaire)
class QuestionnaireAdmin(admin.ModelAdmin):
    """The name, texts and redirect can change; what was built cannot."""

    list_display = ("name", "study", "status", "sets_per_evaluator", "created_at")
    list_filter = ("status",)
    readonly_fields = (
        "study",
        "code",
        "status",
        "sets_per_evaluator",
        "config",
        "build_job",
        "created_by",
        "created_at",
    )

    def has_add_permission(self, request) -> bool:
        return False  # built from a trained planner on the results page


@admin.register(Respondent)
class RespondentAdmin(ReadOnlyAdmin):
    list_display = ("user", "questionnaire", "prolific_pid", "completed_at")
    list_filter = ("questionnaire",)
    search_fields = ("prolific_pid", "user__username")
    exclude = ("resume_token",)


@admin.register(EntryRefusal)
class EntryRefusalAdmin(ReadOnlyAdmin):
    list_display = (
        "created_at",
        "prolific_pid",
        "study",
        "questionnaire",
        "entered_via",
    )
    list_filter = ("study", "questionnaire")
    search_fields = ("prolific_pid",)
