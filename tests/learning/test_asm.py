import dataclasses
import json

import numpy as np
import pytest
import torch

from learning.common.checkpoints import curves_path, metrics_path
from learning.data.datasets import BehaviourData
from learning.data.quantities import env_spec
from learning.labels.active import pair_disagreement, select_active_pairs
from learning.labels.pairs import FeedbackPairs
from learning.labels.synthetic_labels import (
    label_segment_pairs,
    sample_segment_pairs,
    split_feedback,
    synthetic_feedback,
)
from learning.models.asm import (
    ASM_PRESETS,
    ASMConfig,
    AttributeStrengthEnsemble,
    bradley_terry_loss,
    load_asm,
    pair_accuracy,
)
from learning.models.train_asm import train_asm

TINY = ASMConfig(
    embed_dim=16,
    n_heads=2,
    n_layers=1,
    ff_mult=2,
    patch=2,
    max_length=32,
    batch_size=8,
    lr=1e-3,
    steps=6,
    eval_every=3,
)
OBS_DIM = 5


def toy_pairs(n=40, length=12, seed=0) -> FeedbackPairs:
    """Attribute "a" is the mean of state dim 0, "b" unlabelled."""
    rng = np.random.default_rng(seed)
    obs1 = rng.normal(size=(n, length, OBS_DIM)).astype(np.float32)
    obs2 = rng.normal(size=(n, length, OBS_DIM)).astype(np.float32)
    diff = obs1[:, :, 0].mean(1) - obs2[:, :, 0].mean(1)
    labels = np.zeros((n, 2), dtype=np.int8)
    labels[:, 0] = np.where(np.abs(diff) < 0.1, 0, np.sign(diff))
    mask = np.zeros((n, 2), dtype=bool)
    mask[:, 0] = True
    return FeedbackPairs(obs1, obs2, labels, mask, ("a", "b"))


def tiny_model(config=TINY, seed=0) -> AttributeStrengthEnsemble:
    config = dataclasses.replace(config, obs_dim=OBS_DIM, n_attributes=2)
    model = AttributeStrengthEnsemble(config)
    model.initialise([seed, seed + 1, seed + 2])
    return model.eval()


# ---------------------------------------------------------------- loss


def test_loss_is_softmax_cross_entropy_of_eq_2():
    out1 = torch.tensor([[2.0, -1.0], [0.3, 0.0]])
    out2 = torch.tensor([[0.5, 1.0], [0.3, 4.0]])
    labels = torch.tensor([[1, -1], [0, 1]])
    mask = torch.ones(2, 2, dtype=torch.bool)
    probs = torch.softmax(torch.stack([out1, out2], -1), dim=-1)  # (N, k, 2)
    target = torch.stack([(labels + 1) / 2, (1 - labels) / 2], -1)
    expected = -(target * probs.log()).sum(-1).mean()
    assert torch.allclose(bradley_terry_loss(out1, out2, labels, mask), expected)


def test_equal_label_targets_one_half_with_zero_gradient_at_equal_outputs():
    out1 = torch.full((4, 3), 1.7, requires_grad=True)
    out2 = torch.full((4, 3), 1.7, requires_grad=True)
    labels = torch.zeros(4, 3, dtype=torch.long)
    loss = bradley_terry_loss(out1, out2, labels, torch.ones(4, 3, dtype=torch.bool))
    loss.backward()
    assert loss.item() == pytest.approx(np.log(2.0))
    assert torch.count_nonzero(out1.grad) == 0
    assert torch.count_nonzero(out2.grad) == 0


def test_equal_label_pulls_unequal_outputs_together():
    out1 = torch.tensor([[2.0]], requires_grad=True)
    out2 = torch.tensor([[0.0]], requires_grad=True)
    bradley_terry_loss(out1, out2, torch.zeros(1, 1), torch.ones(1, 1)).backward()
    assert out1.grad.item() > 0 > out2.grad.item()


def test_masked_attribute_gets_no_gradient():
    out1 = torch.randn(6, 3, requires_grad=True)
    out2 = torch.randn(6, 3, requires_grad=True)
    labels = torch.ones(6, 3, dtype=torch.long)
    mask = torch.ones(6, 3, dtype=torch.bool)
    mask[:, 1] = False
    mask[0, 2] = False
    bradley_terry_loss(out1, out2, labels, mask).backward()
    assert torch.count_nonzero(out1.grad[:, 1]) == 0
    assert torch.count_nonzero(out2.grad[:, 1]) == 0
    assert out1.grad[0, 2] == 0
    assert torch.all(out1.grad[:, 0] != 0)


def test_loss_is_per_member_with_a_leading_ensemble_dim():
    out1, out2 = torch.randn(3, 5, 2), torch.randn(3, 5, 2)
    labels = torch.ones(5, 2, dtype=torch.long)
    mask = torch.ones(5, 2, dtype=torch.bool)
    per_member = bradley_terry_loss(out1, out2, labels, mask)
    assert per_member.shape == (3,)
    assert torch.allclose(
        per_member[1], bradley_terry_loss(out1[1], out2[1], labels, mask)
    )


# ---------------------------------------------------------------- network


@pytest.mark.parametrize("patch", [1, 2, 3])
def test_outputs_do_not_depend_on_padding_length_or_content(patch):
    model = tiny_model(dataclasses.replace(TINY, patch=patch))
    rng = np.random.default_rng(1)
    segment = torch.from_numpy(rng.normal(size=(2, 7, OBS_DIM)).astype(np.float32))
    outputs = []
    for padded_length in (7, 10, 16):
        obs = torch.from_numpy(
            rng.normal(size=(2, padded_length, OBS_DIM)).astype(np.float32)
        )
        obs[:, :7] = segment
        pad = torch.arange(padded_length)[None, :].expand(2, -1) >= 7  # (2, L)
        with torch.no_grad():
            outputs.append(model(obs, pad))
    assert outputs[0].shape == (3, 2, 2)
    for other in outputs[1:]:
        torch.testing.assert_close(other, outputs[0], atol=1e-5, rtol=1e-5)


def test_outputs_are_bounded_and_members_differ():
    config = dataclasses.replace(TINY, output_bound=0.5)
    model = tiny_model(config)
    with torch.no_grad():
        model.head.weight.mul_(1000)
        out = model(torch.randn(4, 10, OBS_DIM) * 10)
    assert out.abs().max() <= 0.5  # tanh saturates to the bound in float32
    assert not torch.allclose(out[0], out[1])


def test_observations_are_normalised_with_stored_stats():
    model = tiny_model()
    mean, std = np.arange(OBS_DIM, dtype=np.float32), np.full(OBS_DIM, 3.0, np.float32)
    raw = torch.randn(2, 6, OBS_DIM)
    with torch.no_grad():
        plain = model(raw)
        model.set_observation_stats(mean, std)
        shifted = model(raw * 3.0 + torch.from_numpy(mean))
    torch.testing.assert_close(shifted, plain, atol=1e-5, rtol=1e-5)


def test_pair_accuracy_ignores_equal_and_masked_labels():
    out1 = np.array([[1.0], [0.0], [5.0], [2.0]])
    out2 = np.array([[0.0], [1.0], [0.0], [3.0]])
    labels = np.array([[1], [1], [0], [-1]])  # right, wrong, equal, right
    mask = np.array([[True], [True], [True], [True]])
    assert pair_accuracy(out1, out2, labels, mask, ["a"]) == {"a": pytest.approx(2 / 3)}
    mask[1] = False
    assert pair_accuracy(out1, out2, labels, mask, ["a"]) == {"a": 1.0}
    assert pair_accuracy(out1, out2, np.zeros((4, 1)), mask, ["a"]) == {"a": None}


def test_presets_are_the_paper_table_and_a_smaller_cpu_demo():
    paper = ASM_PRESETS["paper"]
    assert (paper.embed_dim, paper.n_heads, paper.n_layers, paper.dropout) == (
        128,
        4,
        2,
        0.1,
    )
    assert (
        paper.n_ensemble,
        paper.batch_size,
        paper.lr,
        paper.weight_decay,
        paper.steps,
    ) == (
        3,
        256,
        1e-4,
        1e-4,
        3000,
    )
    assert ASM_PRESETS["cpu-demo"].n_ensemble == 3
    with pytest.raises(ValueError, match="multiple of n_heads"):
        ASMConfig(embed_dim=10, n_heads=4)


# ---------------------------------------------------------------- training


def test_train_checkpoint_resume_and_load(tmp_path):
    pairs, held_out = toy_pairs(40), toy_pairs(16, seed=1)
    mean, std = np.zeros(OBS_DIM, np.float32), np.ones(OBS_DIM, np.float32)
    common = dict(
        obs_mean=mean,
        obs_std=std,
        pairs=pairs,
        held_out=held_out,
        seed=3,
        progress=False,
    )
    path = tmp_path / "asm.pt"
    seen = []
    first = train_asm(
        dataclasses.replace(TINY, steps=3),
        checkpoint_path=path,
        on_step=lambda step, metrics: seen.append(step),
        **common,
    )
    assert first.step == 3 and seen == [1, 2, 3]
    assert (
        path.is_file() and curves_path(path).is_file() and metrics_path(path).is_file()
    )
    assert json.loads(metrics_path(path).read_text())["step"] == 3

    seen.clear()
    resumed = train_asm(
        TINY,
        checkpoint_path=path,
        on_step=lambda step, metrics: seen.append(step),
        **common,
    )
    assert seen == [4, 5, 6]  # continues, does not restart
    assert resumed.step == 6
    assert [step for step, _ in resumed.metrics["loss"]] == [1, 2, 3, 4, 5, 6]
    assert [h["step"] for h in resumed.metrics["held_out"]] == [3, 6]

    straight = train_asm(TINY, **common)  # the same six steps without a break
    for key, value in straight.model.state_dict().items():
        torch.testing.assert_close(resumed.model.state_dict()[key], value, msg=key)

    loaded = load_asm(path)
    assert loaded.step == 6 and loaded.config == resumed.config
    assert loaded.attributes == ("a", "b") and loaded.version == resumed.version
    np.testing.assert_allclose(
        loaded.member_outputs(held_out.obs1),
        resumed.member_outputs(held_out.obs1),
        atol=1e-6,
    )
    np.testing.assert_array_equal(loaded.obs_mean, mean)

    with pytest.raises(ValueError, match="different pairs"):
        train_asm(
            TINY, checkpoint_path=path, **{**common, "pairs": toy_pairs(40, seed=5)}
        )


def test_on_step_returning_false_stops_and_the_run_resumes(tmp_path):
    pairs = toy_pairs(24)
    common = dict(
        obs_mean=np.zeros(OBS_DIM),
        obs_std=np.ones(OBS_DIM),
        pairs=pairs,
        seed=0,
        progress=False,
        checkpoint_path=tmp_path / "asm.pt",
    )
    stopped = train_asm(TINY, on_step=lambda step, metrics: step < 2, **common)
    assert stopped.step == 2 and stopped.metrics["stopped"]
    finished = train_asm(TINY, **common)
    assert finished.step == TINY.steps and "stopped" not in finished.metrics


def test_training_learns_a_simple_attribute():
    pairs, held_out = toy_pairs(200, seed=2), toy_pairs(100, seed=3)
    config = dataclasses.replace(TINY, steps=60, batch_size=32, lr=3e-3, dropout=0.0)
    asm = train_asm(
        config,
        obs_mean=np.zeros(OBS_DIM),
        obs_std=np.ones(OBS_DIM),
        pairs=pairs,
        held_out=held_out,
        seed=0,
        progress=False,
    )
    assert asm.metrics["held_out_accuracy"]["a"] > 0.8
    assert asm.metrics["held_out_accuracy"]["b"] is None  # never labelled
    mean, std = asm.predict(held_out.obs1)
    assert mean.shape == std.shape == (100, 2) and (std >= 0).all()


def test_variable_length_pairs_train():
    pairs = toy_pairs(20)
    pairs.lengths1 = np.full(20, 9)
    pairs.lengths2 = np.arange(20) % 12 + 1
    pairs.validate()
    asm = train_asm(
        dataclasses.replace(TINY, steps=2),
        obs_mean=np.zeros(OBS_DIM),
        obs_std=np.ones(OBS_DIM),
        pairs=pairs,
        held_out=pairs,
        seed=0,
        progress=False,
    )
    assert asm.step == 2


def test_feedback_pairs_reject_bad_labels():
    pairs = toy_pairs(4)
    with pytest.raises(ValueError, match="labels"):
        FeedbackPairs(pairs.obs1, pairs.obs2, pairs.labels * 2, pairs.mask, ("a", "b"))
    with pytest.raises(ValueError, match="mask"):
        FeedbackPairs(
            pairs.obs1, pairs.obs2, pairs.labels, pairs.mask[:, :1], ("a", "b")
        )


# ---------------------------------------------------------------- active selection


class ScriptedEnsemble:
    """Members that agree on attribute "agree" and split on "split".

    Strength "agree" is the mean of state dim 0 for every member; strength
    "split" is the mean of state dim 1 with sign +1, +1, -1 per member.
    """

    attributes = ("agree", "split")

    def pair_probabilities(self, obs1, obs2, *, batch_size=512, progress=False):
        def outputs(obs):
            agree = obs[:, :, 0].mean(1)
            split = obs[:, :, 1].mean(1)
            return np.stack(
                [np.stack([agree, sign * split], -1) for sign in (1.0, 1.0, -1.0)]
            )  # (3, N, 2)

        return 1 / (1 + np.exp(-(outputs(obs1) - outputs(obs2))))


def test_active_selection_prefers_pairs_the_members_disagree_on():
    n, length = 10, 4
    obs1 = np.zeros((n, length, 2), np.float32)
    obs2 = np.zeros((n, length, 2), np.float32)
    obs1[:5, :, 0] = 3.0  # pairs 0-4 differ where all members agree
    obs1[5:, :, 1] = np.arange(1, 6)[:, None]  # pairs 5-9 differ where they split
    chosen = select_active_pairs(ScriptedEnsemble(), obs1, obs2, 3)
    assert sorted(chosen.indices) == [7, 8, 9]  # the largest disputes
    assert (chosen.scores[:5] < 1e-12).all() and (chosen.scores[5:] > 0.01).all()

    vote = select_active_pairs(ScriptedEnsemble(), obs1, obs2, 5, method="vote")
    assert sorted(vote.indices) == [5, 6, 7, 8, 9]

    only_agree = select_active_pairs(
        ScriptedEnsemble(), obs1, obs2, 3, attributes=["agree"]
    )
    assert only_agree.scores.max() < 1e-12

    exclude = np.zeros(n, bool)
    exclude[9] = True
    assert (
        9
        not in select_active_pairs(
            ScriptedEnsemble(), obs1, obs2, 3, exclude=exclude
        ).indices
    )


def test_disagreement_scores():
    probs = np.array([[[0.9]], [[0.9]], [[0.1]]])  # (E=3, N=1, k=1)
    assert pair_disagreement(probs, method="vote") == pytest.approx([1 / 3])
    assert pair_disagreement(probs) == pytest.approx([np.var([0.9, 0.9, 0.1])])


def test_active_selection_on_a_trained_ensemble():
    asm = train_asm(
        dataclasses.replace(TINY, steps=2),
        obs_mean=np.zeros(OBS_DIM),
        obs_std=np.ones(OBS_DIM),
        pairs=toy_pairs(16),
        seed=0,
        progress=False,
    )
    pool = toy_pairs(12, seed=4)
    chosen = select_active_pairs(asm, pool.obs1, pool.obs2, 4)
    assert chosen.indices.shape == (4,) and chosen.scores.shape == (12,)
    assert len(set(chosen.indices.tolist())) == 4


# ---------------------------------------------------------------- synthetic labels


def walker_data(episode_lengths=(130, 150), seed=0) -> BehaviourData:
    """Random joint states: the scripts only need kinematics."""
    spec = env_spec("walker")
    rng = np.random.default_rng(seed)
    n = sum(episode_lengths)
    qpos = rng.normal(scale=0.3, size=(n, spec.nq))
    qpos[:, 1] = np.cumsum(rng.uniform(0, 0.05, n))  # rootx: moves forward
    return BehaviourData(
        observations=rng.normal(size=(n, spec.obs_dim)).astype(np.float32),
        actions=np.zeros((n, spec.act_dim), np.float32),
        rewards=np.zeros(n, np.float32),
        terminals=np.zeros(n, bool),
        timeouts=np.zeros(n, bool),
        qpos=qpos,
        qvel=rng.normal(size=(n, spec.nv)),
        episode_ids=np.repeat(np.arange(len(episode_lengths)), episode_lengths).astype(
            np.int32
        ),
        metadata={"env": "walker"},
    )


def test_synthetic_labels_are_deterministic_and_mask_humanness():
    data = walker_data()
    first = synthetic_feedback(data, 30, seed=7, progress=False)
    again = synthetic_feedback(data, 30, seed=7, progress=False)
    np.testing.assert_array_equal(first.labels, again.labels)
    np.testing.assert_array_equal(first.obs1, again.obs1)
    assert first.attributes == (
        "speed",
        "torso_height",
        "stride",
        "leg_preference",
        "humanness",
    )
    assert first.obs1.shape == (30, 100, env_spec("walker").obs_dim)
    assert first.mask[:, :4].all() and not first.mask[:, 4].any()
    assert set(np.unique(first.labels[:, :4])) <= {-1, 0, 1}

    pairs = sample_segment_pairs(data, 50, seed=7)
    for starts in (pairs.starts1, pairs.starts2):
        episode_of_start = data.episode_ids[starts]
        assert (
            data.episode_ids[starts + 99] == episode_of_start
        ).all()  # inside an episode
    assert (pairs.starts1 != pairs.starts2).all()

    # Swapping the sides flips every label.
    swapped = label_segment_pairs(
        data, type(pairs)(pairs.starts2, pairs.starts1, pairs.length), progress=False
    )
    np.testing.assert_array_equal(
        swapped.labels, -label_segment_pairs(data, pairs, progress=False).labels
    )

    train, held_out = split_feedback(first, 10, seed=0)
    assert len(train) == 20 and len(held_out) == 10
