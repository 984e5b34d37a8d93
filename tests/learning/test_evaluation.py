import numpy as np
import pytest

from learning.evaluation.trials import (
    ASMJudge,
    MatchingSettings,
    ScriptJudge,
    covering_histogram,
    judged_windows,
    mae_area,
    mae_area_authors,
    mae_curve,
    mae_thresholds,
    masked_mae,
    matching_trials,
    switching_run,
)


class ConstantPolicy:
    """Always the same action: a real (if poor) controller for the harness."""

    name = "constant"
    env = "walker"

    def __init__(self, attributes, act_dim=6, value=0.0):
        self.attributes = tuple(attributes)
        self.value = value
        self.act_dim = act_dim
        self.resets = []

    def reset(self, n_trials):
        self.resets.append(n_trials)

    def act(self, observations, target, mask):
        assert observations.shape[0] == target.shape[0] == mask.shape[0]
        return np.full((len(observations), self.act_dim), self.value, np.float32)


def test_thresholds_run_from_one_to_a_hundredth():
    thresholds = mae_thresholds(50)
    assert thresholds[0] == pytest.approx(1.0)
    assert thresholds[-1] == pytest.approx(0.01)
    assert np.all(np.diff(np.log10(thresholds)) < 0)


def test_mae_curve_and_area_by_hand():
    thresholds = np.array([1.0, 0.1, 0.01])
    maes = np.array([0.005, 0.05, 0.5, 2.0])
    # below 1: three of four; below 0.1: two; below 0.01: one
    assert mae_curve(maes, thresholds) == pytest.approx([0.75, 0.5, 0.25])
    assert mae_area(maes, thresholds) == pytest.approx(0.5)
    # NaN trials (nothing judgeable) are left out, not counted as failures.
    assert mae_curve(np.array([0.05, np.nan]), thresholds) == pytest.approx(
        [1.0, 1.0, 0.0]
    )


def _authors_plot_py_area(mae: np.ndarray) -> float:
    """The authors' plot.py for one algorithm and seed, as they wrote it:
    ``mae`` (n_samples, n_seg), the area after the last segment."""
    n_samples, n_seg = mae.shape
    x = np.exp(np.linspace(0, -4.6, 90))
    x = np.concatenate([x, np.linspace(x[-1], 0, 10)])
    t = n_seg - 1
    return (
        np.array(
            [(np.where(mae[:, : (t + 1)].min(-1) < j)[0]).size / n_samples for j in x]
        ).sum()
        * 1
        / 100
    )


def test_the_authors_area_is_their_plot_py():
    rng = np.random.default_rng(0)
    for shape in [(100, 3), (64, 1), (32, 5)]:
        maes = rng.uniform(0.0, 0.6, shape) ** 2
        assert mae_area_authors(maes) == pytest.approx(_authors_plot_py_area(maes))
    one = rng.uniform(0.0, 0.6, 50)
    assert mae_area_authors(one) == pytest.approx(_authors_plot_py_area(one[:, None]))


def test_the_authors_area_by_hand():
    # exp(-4.6 j / 89) > 0.5 for j = 0..13: 14 of the 100 thresholds.
    assert mae_area_authors(np.array([0.5])) == pytest.approx(0.14)
    # The best segment counts; an unjudged one is skipped.
    assert mae_area_authors(np.array([[2.0, 0.5, np.nan]])) == pytest.approx(0.14)
    # 0 is below all thresholds but the last (0 itself): 99 of 100.
    assert mae_area_authors(np.zeros(4)) == pytest.approx(0.99)
    assert mae_area_authors(np.array([[np.nan, np.nan], [0.5, 0.7]])) == pytest.approx(
        0.14
    )
    # Denser near 0 than ours: the same MAEs give a lower area in their units.
    maes = np.random.default_rng(1).uniform(0.0, 0.5, 200)
    assert mae_area_authors(maes) < mae_area(maes)
    with pytest.raises(ValueError, match="trials,"):
        mae_area_authors(np.zeros((2, 2, 2)))


def test_masked_mae_ignores_unasked_and_unjudged_attributes():
    exhibited = np.array([[0.2, 0.9, np.nan], [0.5, 0.5, 0.5], [np.nan, 0.1, 0.3]])
    target = np.array([[0.4, 0.0, 1.0], [0.5, 1.0, 0.0], [0.7, 0.1, 0.3]])
    mask = np.array([[1, 0, 1], [1, 1, 0], [1, 0, 0]], dtype=np.float32)
    maes = masked_mae(exhibited, target, mask)
    assert maes[0] == pytest.approx(0.2)  # only the first is asked and judged
    assert maes[1] == pytest.approx(0.25)
    assert np.isnan(maes[2])  # the one asked for is unjudged


def test_judged_windows_and_too_short_runs():
    assert judged_windows(192, 32, 32).tolist() == [32, 64, 96, 128, 160]
    with pytest.raises(ValueError, match="holds no 32-step window"):
        judged_windows(40, 32, 32)


def test_script_judge_maps_dataset_windows_onto_their_labels(
    tiny_behaviour, tiny_planning
):
    judge = ScriptJudge(tiny_behaviour, tiny_planning, max_windows=200)
    assert judge.judged.tolist() == [True, True, True, True, False]
    mapped = judge.to_strength(judge.dataset_values)
    labels = judge.dataset_strengths
    for i in np.flatnonzero(judge.judged):
        # The fixture's labels are a monotone map of the scripts, which the
        # quantile map recovers up to its grid resolution.
        assert np.nanmax(np.abs(mapped[:, i] - labels[:, i])) < 0.05
    assert np.all(np.isnan(mapped[:, ~judge.judged]))
    # Monotone: a faster window never maps to a weaker speed.
    order = np.argsort(judge.dataset_values[:, 0])
    assert np.all(np.diff(mapped[order, 0]) >= -1e-9)


class ScriptScorer:
    """A StrengthScorer that scores nothing but a fixed column (tests only)."""

    def __init__(self, attributes):
        self.attributes = tuple(attributes)

    def __call__(self, observations):
        # Strength = the window's mean of its first observation feature, squashed.
        return np.repeat(
            1 / (1 + np.exp(-observations[:, :, 0].mean(axis=1, keepdims=True))),
            len(self.attributes),
            axis=1,
        ).astype(np.float32)


def test_matching_trials_run_every_judge_and_are_seeded(tiny_behaviour, tiny_planning):
    policy = ConstantPolicy(tiny_planning.attributes)
    judges = [
        ASMJudge(ScriptScorer(tiny_planning.attributes), tiny_planning.labelled),
        ScriptJudge(tiny_behaviour, tiny_planning, max_windows=100),
    ]
    settings = MatchingSettings(n_trials=3, steps=70, settle=4, batch=2)
    calls = []
    first = matching_trials(
        policy,
        tiny_behaviour,
        tiny_planning,
        judges,
        settings,
        seed=3,
        on_step=lambda done, total: calls.append((done, total)),
    )
    assert set(first.maes) == {"asm", "script"}
    assert first.exhibited["script"].shape == (3, 5)
    assert np.all(np.isnan(first.exhibited["script"][:, 4]))  # humanness
    assert first.masks[:, 4].sum() == 0  # never asks for an unlabelled attribute
    assert np.all(first.masks.sum(axis=1) >= 1)
    assert policy.resets == [2, 1]  # trials run in batches of two
    assert calls[-1] == (3 * 70, 3 * 70)
    # With no torque the walker collapses within the 70 steps (1.75 s).
    assert first.fallen_share == 1.0
    assert first.ended_fallen.tolist() == [True, True, True]
    # Each trial's first fallen step: not at the start (upright data steps).
    assert first.fell_at.shape == (3,) and np.all(
        (first.fell_at > 0) & (first.fell_at <= 70)
    )
    for name in ("asm", "script"):
        assert 0.0 <= first.areas[name] <= 1.0
        # The authors' area (walker): each trial's best judged window counts.
        windows = first.segment_maes[name]
        assert windows.shape == (3, len(judged_windows(70, tiny_planning.horizon, 4)))
        assert first.best_segment
        assert first.areas_authors[name] == mae_area_authors(windows)
    again = matching_trials(
        policy, tiny_behaviour, tiny_planning, judges, settings, seed=3
    )
    np.testing.assert_allclose(again.maes["script"], first.maes["script"])
    other = matching_trials(
        policy, tiny_behaviour, tiny_planning, judges, settings, seed=4
    )
    assert not np.allclose(other.targets, first.targets)


def test_switching_changes_target_on_schedule(tiny_behaviour, tiny_planning):
    judge = ScriptJudge(tiny_behaviour, tiny_planning, max_windows=100)
    result = switching_run(
        ConstantPolicy(tiny_planning.attributes),
        tiny_behaviour,
        tiny_planning,
        judge,
        steps=40,
        change_every=10,
        schedule=((0.1, 0.9), (0.5, 0.5), (0.9, 0.1), (0.2, 0.2)),
    )
    assert result.targets.shape == (40, 2)
    assert result.targets[0].tolist() == pytest.approx([0.1, 0.9])
    assert result.targets[15].tolist() == pytest.approx([0.5, 0.5])
    assert result.targets[39].tolist() == pytest.approx([0.2, 0.2])
    assert result.actual.shape == (40, 2)
    assert np.all((result.actual >= 0) & (result.actual <= 1))


def test_covering_histogram_sums_to_one():
    v = np.array([0.05, 0.15, 0.95, 0.55])
    u = np.array([1.0, 2.0, 3.0, np.nan])
    p, u_edges, v_edges = covering_histogram(v, u, bins=4)
    assert p.sum() == pytest.approx(1.0)
    assert p.shape == (4, 4)
    assert u_edges[0] == 1.0 and u_edges[-1] == 3.0
    assert p[0, 0] == pytest.approx(1 / 3)  # u=1 in the first row, v=.05 first col
