"""Live planner runs steered from the results page (see `PlaygroundSession`).

The web process only writes the session row (target, mask, stop) and reads the
files the worker leaves in the session's media folder: ``frame.jpg`` (the
latest frame) and ``state.json`` (step, target, running script values). Both
are replaced atomically, so a poll never sees half a frame.
"""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path

from django.conf import settings
from django.db import transaction
from django.utils import timezone

from ..models import ModelArtifact, PlaygroundSession, Study
from .errors import ServiceError

logger = logging.getLogger(__name__)

IDLE_STOP_S = 30  # stop when the page has not polled for this long
MAX_SECONDS = 15 * 60  # and in any case after this long
FRAME_EVERY = 2  # control steps between two published frames
SEEN_EVERY_S = 2.0  # write last_seen_at at most this often
MAX_INSTRUCTION_CHARS = 300


def _evaluated_settings(artifact: ModelArtifact) -> dict:
    """The planner settings ``artifact`` was evaluated with (its bundle.json;
    none when the file cannot be read, and loading the bundle will say why)."""
    try:
        meta = json.loads(
            (Path(settings.MEDIA_ROOT) / artifact.path / "bundle.json").read_text()
        )
    except (OSError, ValueError):
        return {}
    planner = meta.get("planner") if isinstance(meta, dict) else None
    return planner if isinstance(planner, dict) else {}


def _planner_attributes(artifact: ModelArtifact) -> list[str]:
    spec_attrs = artifact.metrics.get("attributes") or artifact.config.get("attributes")
    if spec_attrs:
        return list(spec_attrs)
    from learning.data.attributes import attribute_names

    return attribute_names(artifact.env)


def playground_start(
    *,
    study: Study,
    artifact: ModelArtifact,
    user,
    options: dict | None = None,
    target: dict | None = None,
    mask: list | None = None,
) -> PlaygroundSession:
    """A new live run of ``artifact``; ``target`` and ``mask``, when given, are
    the first preference asked, checked as `playground_set_target` checks them
    before anything is made or stopped, and stored before the worker starts,
    so its first decision plans for them."""
    from .. import tasks

    if artifact.kind != ModelArtifact.Kind.PLANNER:
        raise ServiceError(f"model {artifact} is not a planner")
    if artifact.env != study.env:
        raise ServiceError(
            f"planner {artifact} is for {artifact.env}, the study is {study.env}"
        )
    from learning.planning.playground import playground_planner

    merged = playground_planner(_evaluated_settings(artifact), artifact.env)
    for key, value in (options or {}).items():
        if key not in merged:
            raise ServiceError(f"unknown playground option {key!r}")
        merged[key] = value
    first = {}  # none asked: the row's defaults, nothing asked yet
    if target is not None or mask is not None:
        first = _checked_preference(artifact, target or {}, mask or [])
    # One live run per user and study: an older one is asked to stop.
    PlaygroundSession.objects.filter(
        study=study,
        created_by=user,
        status__in=[
            PlaygroundSession.Status.STARTING,
            PlaygroundSession.Status.RUNNING,
        ],
    ).update(stop_requested=True)
    session = PlaygroundSession.objects.create(
        study=study,
        artifact=artifact,
        created_by=user,
        options=merged,
        last_seen_at=timezone.now(),
        **first,
    )
    transaction.on_commit(lambda: tasks.run_playground.delay(session.pk))
    return session


def playground_set_target(
    *, session: PlaygroundSession, target: dict, mask: list
) -> PlaygroundSession:
    """Validate and store a new target; the running loop picks it up."""
    preference = _checked_preference(session.artifact, target, mask)
    if session.finished:
        raise ServiceError("this playground run has ended; start a new one")
    PlaygroundSession.objects.filter(pk=session.pk).update(**preference)
    session.refresh_from_db()
    return session


def _checked_preference(artifact: ModelArtifact, target, mask) -> dict:
    """``{"target": ..., "mask": ...}`` for the session row; a ServiceError
    names what is wrong with them."""
    names = _planner_attributes(artifact)
    if not isinstance(target, dict) or not isinstance(mask, list):
        raise ServiceError("target must be an object and mask a list of names")
    unknown = sorted((set(target) | set(mask)) - set(names))
    if unknown:
        raise ServiceError(
            f"unknown attributes {unknown}; this planner has {', '.join(names)}"
        )
    clean = {}
    for name, value in target.items():
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ServiceError(f"target for {name} must be a number")
        if not 0.0 <= float(value) <= 1.0:
            raise ServiceError(f"target for {name} must lie in [0, 1], got {value}")
        clean[name] = float(value)
    return {"target": clean, "mask": sorted(set(mask))}


_INTERPRETERS: dict[tuple[str, tuple[str, ...]], object] = {}


def _interpreter(env: str, names: list[str]):
    """One `InstructionInterpreter` per (env, attributes) in the process: the
    corpus is embedded once."""
    from learning.language import InstructionInterpreter

    key = (env, tuple(names))
    if key not in _INTERPRETERS:
        _INTERPRETERS[key] = InstructionInterpreter(env, attributes=names)
    return _INTERPRETERS[key]


def playground_instruct(*, session: PlaygroundSession, text: str) -> dict:
    """Interpret a plain-language instruction and apply it to the target."""
    import numpy as np

    from learning.language import NotUnderstood, apply

    if not isinstance(text, str) or not text.strip():
        raise ServiceError("type an instruction, e.g. 'please move faster'")
    if len(text) > MAX_INSTRUCTION_CHARS:
        raise ServiceError(
            f"instructions are limited to {MAX_INSTRUCTION_CHARS} characters"
        )
    if session.finished:
        raise ServiceError("this playground run has ended; start a new one")
    names = _planner_attributes(session.artifact)
    controllable = session.artifact.config.get("labelled") or names
    intent = _interpreter(session.study.env, list(controllable)).interpret(text)
    if isinstance(intent, NotUnderstood):
        return {
            "understood": False,
            "message": "Not understood.",
            "detail": intent.reason,
        }
    target = np.array([session.target.get(n, 0.5) for n in names], np.float32)
    mask = np.array([1.0 if n in session.mask else 0.0 for n in names], np.float32)
    target, mask = apply(intent, target, mask, names)
    session = playground_set_target(
        session=session,
        target={n: float(v) for n, v in zip(names, target, strict=True)},
        mask=[n for n, m in zip(names, mask, strict=True) if m > 0],
    )
    return {
        "understood": True,
        "attribute": intent.attribute,
        "direction": intent.direction,
        "matched": intent.matched,
        "similarity": round(float(intent.similarity), 3),
        "target": session.target,
        "mask": session.mask,
        "message": f"{intent.direction} {intent.attribute} "
        f"to {session.target[intent.attribute]:.2f}",
    }


def playground_stop(*, session: PlaygroundSession) -> None:
    PlaygroundSession.objects.filter(pk=session.pk).update(stop_requested=True)


def playground_state(*, session: PlaygroundSession) -> dict:
    """What the page shows: status, the worker's last state, the frame number."""
    now = timezone.now()
    if (
        session.last_seen_at is None
        or (now - session.last_seen_at).total_seconds() > SEEN_EVERY_S
    ):
        PlaygroundSession.objects.filter(pk=session.pk).update(last_seen_at=now)
    state_path = session.media_dir / "state.json"
    state = {}
    if state_path.exists():
        try:
            state = json.loads(state_path.read_text())
        except (OSError, ValueError):
            state = {}
    return {
        "status": session.status,
        "error": session.error,
        "target": session.target,
        "mask": session.mask,
        **state,
    }


def _write_atomic(path: Path, data: bytes) -> None:
    from learning.common.atomic import atomic_path

    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def playground_run(*, session_id: int) -> str:
    """The worker's loop (the Celery task calls this)."""
    import numpy as np
    import torch

    from learning.evaluation.experiment import load_planner_bundle
    from learning.planning.playground import PlaygroundRun, start_step

    session = PlaygroundSession.objects.select_related("artifact", "study").get(
        pk=session_id
    )
    if session.stop_requested or session.finished:
        PlaygroundSession.objects.filter(pk=session.pk).update(
            status=PlaygroundSession.Status.STOPPED, finished_at=timezone.now()
        )
        return "stopped before it started"
    torch.set_num_threads(1)
    folder = Path(settings.MEDIA_ROOT) / session.artifact.path
    try:
        policy, data, labels = load_planner_bundle(folder, session.options)
        step = start_step(data, np.random.default_rng(session.pk))
        run = PlaygroundRun(
            policy,
            labels.env,
            data.qpos[step],
            data.qvel[step],
            horizon=labels.horizon,
        )
    except Exception as error:  # a broken bundle must show on the page
        logger.exception("playground %s could not start", session.pk)
        PlaygroundSession.objects.filter(pk=session.pk).update(
            status=PlaygroundSession.Status.FAILED,
            error=f"{type(error).__name__}: {error}",
            finished_at=timezone.now(),
        )
        return "failed"
    names = list(labels.attributes)
    session.media_dir.mkdir(parents=True, exist_ok=True)
    PlaygroundSession.objects.filter(pk=session.pk).update(
        status=PlaygroundSession.Status.RUNNING
    )
    started = time.monotonic()
    dt = run.env.control_timestep
    history: list[dict] = []
    reason = "stopped"
    try:
        while True:
            session.refresh_from_db(
                fields=["target", "mask", "stop_requested", "last_seen_at"]
            )
            if session.stop_requested:
                break
            idle = (timezone.now() - session.last_seen_at).total_seconds()
            if idle > IDLE_STOP_S:
                reason = "the page went away"
                break
            if time.monotonic() - started > MAX_SECONDS:
                reason = "time limit"
                break
            target = np.array([session.target.get(n, 0.5) for n in names], np.float32)
            mask = np.array([1.0 if n in session.mask else 0.0 for n in names])
            run.set_preference(target, mask)
            tick = time.monotonic()
            run.advance(FRAME_EVERY)
            frame = run.frame()
            history.append(
                {
                    "step": frame.step,
                    "target": {n: float(target[i]) for i, n in enumerate(names)},
                    "physical": frame.physical,
                }
            )
            history = history[-200:]
            _write_atomic(session.media_dir / "frame.jpg", frame.jpeg)
            state = {
                "step": frame.step,
                "seconds": round(frame.step * dt, 2),
                "physical": frame.physical,
                "decisions_per_second": round(frame.decisions_per_second, 1),
                "diverged": run.diverged,
                "history": history,
            }
            _write_atomic(session.media_dir / "state.json", json.dumps(state).encode())
            if run.diverged:
                reason = "the simulation failed"
                break
            # Never faster than real time, so what the page shows is the motion.
            spare = FRAME_EVERY * dt - (time.monotonic() - tick)
            if spare > 0:
                time.sleep(spare)
    except Exception as error:
        logger.exception("playground %s failed", session.pk)
        PlaygroundSession.objects.filter(pk=session.pk).update(
            status=PlaygroundSession.Status.FAILED,
            error=f"{type(error).__name__}: {error}",
            finished_at=timezone.now(),
        )
        return "failed"
    PlaygroundSession.objects.filter(pk=session.pk).update(
        status=PlaygroundSession.Status.STOPPED,
        error="" if reason == "stopped" else f"ended: {reason}",
        finished_at=timezone.now(),
    )
    return reason
