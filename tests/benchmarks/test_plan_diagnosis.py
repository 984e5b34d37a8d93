"""The fall split of the plan diagnosis: by the gait a trial or episode is in."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from benchmarks import plan_diagnosis
from learning.data.quantities import env_model, segment_quantities


def test_trials_are_split_by_their_start_gait():
    height = np.array([0.75, 0.75, 0.75, 1.1, 0.75])
    speed = np.array([2.0, 2.5, 0.4, 2.0, 1.5])
    fell = np.array([True, True, True, False, False])
    ended = np.array([True, False, False, False, False])
    split = plan_diagnosis.by_start_gait(height, speed, fell, ended)
    # Low and fast: trials 0, 1 and 4; slow (2) and tall (3) are the rest.
    assert split["low_fast"] == {"trials": 3, "fell": 2, "ended_fallen": 1}
    assert split["rest"] == {"trials": 2, "fell": 1, "ended_fallen": 0}


def _walker_steps(n: int, root_z: float, speed: float):
    model = env_model("walker")
    qpos = np.zeros((n, model.nq))
    qpos[:, 0] = root_z  # rootz: the torso's height over its standing one
    qvel = np.zeros((n, model.nv))
    qvel[:, 1] = speed  # rootx
    return qpos, qvel


def test_the_teachers_rewinds_are_counted_per_gait():
    crouch = _walker_steps(40, -0.6, 2.0)
    stand = _walker_steps(60, 0.0, 0.0)
    assert segment_quantities("walker", crouch[0])["torso_z"][0] < 0.8
    assert segment_quantities("walker", stand[0])["torso_z"][0] > 1.0
    data = SimpleNamespace(
        qpos=np.concatenate([crouch[0], stand[0]]),
        qvel=np.concatenate([crouch[1], stand[1]]),
        episode_ids=np.repeat([0, 1], [40, 60]),
        n_steps=100,
        metadata={"episodes": [{"index": 0, "rewinds": 2}, {"index": 1, "rewinds": 3}]},
    )
    split = plan_diagnosis.teacher_falls_by_gait(data, "walker")
    assert split["low_fast"] == {
        "episodes": 1,
        "steps": 40,
        "rewinds": 2,
        "per_1000": 50.0,
    }
    assert split["rest"] == {"episodes": 1, "steps": 60, "rewinds": 3, "per_1000": 50.0}
