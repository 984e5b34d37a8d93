"""Celery tasks: thin wrappers that load rows and call a service.

Each task is safe to run twice (acks_late re-delivers a task whose worker
died): shards already on disk are skipped, a video is rendered by the one
delivery that claims it, a job by the one that claims it. Videos and jobs
count their attempts on their rows, dataset shards in a file beside them,
and each ends failed once its worker died ALIGNDIFF_JOB_MAX_ATTEMPTS times. Each queue has a hard time limit
(ALIGNDIFF_QUEUE_TIME_LIMITS_S, config/settings/base.py); nothing reads the
tasks' results, so none are stored.
"""

from __future__ import annotations

from celery import shared_task

from . import services
from .models import BehaviourDataset, Video
from .services.jobs import kill_this_process


@shared_task
def generate_dataset_shard(dataset_id: int, index: int) -> str:
    dataset = BehaviourDataset.objects.get(pk=dataset_id)
    if not services.dataset_shard_claim(dataset=dataset, index=index):
        return ""
    path = services.dataset_generate_shard(dataset=dataset, index=index)
    if services.dataset_merge(dataset=dataset):
        services.dataset_after_growth(dataset=dataset)
    return str(path)


@shared_task
def merge_dataset(dataset_id: int) -> bool:
    dataset = BehaviourDataset.objects.get(pk=dataset_id)
    grew = services.dataset_merge(dataset=dataset, force=True)
    if grew:
        services.dataset_after_growth(dataset=dataset)
    return grew


@shared_task
def render_video(video_id: int) -> str:
    video = Video.objects.select_related("dataset").get(pk=video_id)
    video = services.video_render(video=video)
    return video.file


@shared_task(bind=True, acks_late=True, reject_on_worker_lost=True)
def run_job(self, job_id: int) -> str:
    from .models import Job

    job = services.job_run(
        job=Job.objects.get(pk=job_id),
        task_id=self.request.id or "",
        # Run eagerly (in the caller's process), a hung job kills nothing.
        terminate=None if self.request.is_eager else kill_this_process,
    )
    return job.status


@shared_task(acks_late=False)
def requeue_lost_work() -> dict:
    """Celery beat's periodic sweep (see annotation/services/jobs.py)."""
    from .services.jobs import lost_work_requeue

    return lost_work_requeue()


@shared_task
def run_playground(session_id: int) -> str:
    return services.playground_run(session_id=session_id)
