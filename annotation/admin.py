from django.contrib import admin

from .models import BehaviourDataset, Pair, Study, Video


@admin.register(BehaviourDataset)
class BehaviourDatasetAdmin(admin.ModelAdmin):
    list_display = ("name", "env", "status", "episodes_merged", "episodes_total")


@admin.register(Study)
class StudyAdmin(admin.ModelAdmin):
    list_display = ("name", "code", "env", "dataset", "n_pairs")


@admin.register(Pair)
class PairAdmin(admin.ModelAdmin):
    list_display = ("study", "index", "first_start", "second_start", "is_gold")
    list_filter = ("study",)


@admin.register(Video)
class VideoAdmin(admin.ModelAdmin):
    list_display = ("key", "kind", "status", "file", "rendered_at")
    list_filter = ("status", "kind")
