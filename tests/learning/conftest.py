import numpy as np
import pytest


@pytest.fixture(scope="session")
def tiny_behaviour(tiny_shards, tmp_path_factory):
    """The two-episode Walker dataset merged into memory (BehaviourData)."""
    from learning.data.generate import merge_shards

    out = tmp_path_factory.mktemp("tiny-merged") / "tiny.h5"
    return merge_shards(tiny_shards, out)


@pytest.fixture(scope="session")
def tiny_planning(tiny_behaviour):
    """`PlanningData` over the tiny dataset, strengths from the attribute scripts.

    Every 32-step window (stride 2) gets its scripted values min-max mapped to
    [0, 1]; humanness has no script, so it is unlabelled. No attribute model is
    trained: learners' tests only need consistent labels.
    """
    from learning.data.attributes import attribute_names
    from learning.data.datasets import segment_starts
    from learning.labels.synthetic_labels import script_values
    from learning.models.policy import PlanningData
    from learning.models.relabel import StrengthLabels

    horizon = 32
    starts = np.asarray(segment_starts(tiny_behaviour, horizon, stride=2))
    values = script_values(tiny_behaviour, starts, horizon)
    names = tuple(attribute_names("walker"))
    columns, labelled = [], []
    for name in names:
        if name in values:
            column = values[name]
            span = max(column.max() - column.min(), 1e-6)
            columns.append((column - column.min()) / span)
            labelled.append(True)
        else:
            columns.append(np.full(len(starts), 0.5))
            labelled.append(False)
    normalised = np.stack(columns, axis=1).astype(np.float32)
    k = len(names)
    labels = StrengthLabels(
        window_starts=starts.astype(np.int64),
        raw=normalised,
        normalised=normalised,
        std=np.zeros_like(normalised),
        raw_min=np.zeros(k, np.float32),
        raw_max=np.ones(k, np.float32),
        labelled=np.array(labelled),
        attributes=names,
        horizon=horizon,
        stride=2,
        model_version="scripts",
        dataset_sha256="",
        env="walker",
    )
    return PlanningData.from_labels(tiny_behaviour, labels)


@pytest.fixture(scope="module")
def one_torch_thread():
    """torch on one thread for a module's tests (as the workers run), restored after."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)
