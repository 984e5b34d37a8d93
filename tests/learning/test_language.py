"""Natural-language instructions to attribute targets, with the real MiniLM model.

The held-out paraphrases and unrelated sentences below are the ones that
``learning.language.DEFAULT_THRESHOLD`` was chosen from; none of them is a
corpus sentence (a test checks that).
"""

import os
import time

import numpy as np
import pytest

# Nothing may be downloaded: the model must come from the installed package.
os.environ["HF_HUB_OFFLINE"] = "1"
os.environ["TRANSFORMERS_OFFLINE"] = "1"

from learning import language  # noqa: E402
from learning.data.attributes import attribute_names  # noqa: E402
from learning.language import (  # noqa: E402
    CORPUS,
    DEFAULT_THRESHOLD,
    MAX_INSTRUCTION_CHARS,
    InstructionInterpreter,
    Intent,
    NotUnderstood,
    apply,
)

# (env, instruction, attribute, direction)
HELD_OUT: list[tuple[str, str, str, str]] = [
    ("walker", "Could you go a bit quicker?", "speed", "increase"),
    ("walker", "I want you to run faster.", "speed", "increase"),
    ("walker", "Increase the pace, please.", "speed", "increase"),
    ("walker", "Pick up speed!", "speed", "increase"),
    ("walker", "quicker please", "speed", "increase"),
    ("walker", "Go as fast as you can.", "speed", "increase"),
    ("walker", "Please reduce your pace.", "speed", "decrease"),
    ("walker", "Slow it down a bit.", "speed", "decrease"),
    ("walker", "Go a little slower.", "speed", "decrease"),
    ("walker", "Easy, not that fast.", "speed", "decrease"),
    ("walker", "walk slower", "speed", "decrease"),
    ("walker", "Straighten up and stand tall.", "torso_height", "increase"),
    ("walker", "Keep your upper body higher.", "torso_height", "increase"),
    ("walker", "Stand up taller, please.", "torso_height", "increase"),
    ("walker", "Raise yourself up.", "torso_height", "increase"),
    ("walker", "Get down low.", "torso_height", "decrease"),
    ("walker", "Bend down and lower yourself.", "torso_height", "decrease"),
    ("walker", "Squat lower.", "torso_height", "decrease"),
    ("walker", "crouch a bit more", "torso_height", "decrease"),
    ("walker", "Make longer strides.", "stride", "increase"),
    ("walker", "Take larger steps.", "stride", "increase"),
    ("walker", "Step out further.", "stride", "increase"),
    ("walker", "longer steps please", "stride", "increase"),
    ("walker", "Use smaller steps.", "stride", "decrease"),
    ("walker", "Make your steps shorter.", "stride", "decrease"),
    ("walker", "Take little steps.", "stride", "decrease"),
    ("walker", "shorter strides", "stride", "decrease"),
    ("walker", "Put your left leg forward more.", "leg_preference", "increase"),
    ("walker", "Lean on the left leg.", "leg_preference", "increase"),
    ("walker", "Rely more on your left foot.", "leg_preference", "increase"),
    ("walker", "Favour the left side.", "leg_preference", "increase"),
    ("walker", "Rely on your right leg more.", "leg_preference", "decrease"),
    ("walker", "Use your legs equally.", "leg_preference", "decrease"),
    ("walker", "Lead with the right foot.", "leg_preference", "decrease"),
    ("walker", "Walk the way a person would.", "humanness", "increase"),
    ("walker", "Make it look more human.", "humanness", "increase"),
    ("walker", "Walk in a more natural, human way.", "humanness", "increase"),
    ("walker", "Be more human.", "humanness", "increase"),
    ("walker", "Move like a robot.", "humanness", "decrease"),
    ("walker", "Walk in a less human way.", "humanness", "decrease"),
    ("walker", "Walk like a machine would.", "humanness", "decrease"),
    ("walker", "Be more robotic.", "humanness", "decrease"),
    ("hopper", "Hop faster.", "speed", "increase"),
    ("hopper", "Move forward more quickly.", "speed", "increase"),
    ("hopper", "Speed it up!", "speed", "increase"),
    ("hopper", "Hop more slowly.", "speed", "decrease"),
    ("hopper", "Slow your pace.", "speed", "decrease"),
    ("hopper", "Go slower now.", "speed", "decrease"),
    ("hopper", "Hop up higher.", "jump_height", "increase"),
    ("hopper", "Jump much higher.", "jump_height", "increase"),
    ("hopper", "Jump up high.", "jump_height", "increase"),
    ("hopper", "Leap as high as possible.", "jump_height", "increase"),
    ("hopper", "Keep the hops small.", "jump_height", "decrease"),
    ("hopper", "Smaller jumps please.", "jump_height", "decrease"),
    ("hopper", "Jump a little lower.", "jump_height", "decrease"),
    ("hopper", "Make lower jumps.", "jump_height", "decrease"),
    ("humanoid", "Run faster.", "speed", "increase"),
    ("humanoid", "Move quicker.", "speed", "increase"),
    ("humanoid", "Hurry, go faster.", "speed", "increase"),
    ("humanoid", "Slow down a little.", "speed", "decrease"),
    ("humanoid", "Move slower.", "speed", "decrease"),
    ("humanoid", "Reduce the speed.", "speed", "decrease"),
    ("humanoid", "Lift your head up high.", "head_height", "increase"),
    ("humanoid", "Head up!", "head_height", "increase"),
    ("humanoid", "Stand up tall.", "head_height", "increase"),
    ("humanoid", "Raise your head up.", "head_height", "increase"),
    ("humanoid", "Keep your head low.", "head_height", "decrease"),
    ("humanoid", "Get your head down.", "head_height", "decrease"),
    ("humanoid", "Crouch lower.", "head_height", "decrease"),
    ("humanoid", "Bend down.", "head_height", "decrease"),
    ("humanoid", "Move the way people do.", "humanness", "increase"),
    ("humanoid", "Act more human.", "humanness", "increase"),
    ("humanoid", "Walk like a person.", "humanness", "increase"),
    ("humanoid", "Look natural when you move.", "humanness", "increase"),
    ("humanoid", "Move less naturally.", "humanness", "decrease"),
    ("humanoid", "Act like a robot.", "humanness", "decrease"),
    ("humanoid", "Move mechanically.", "humanness", "decrease"),
    ("humanoid", "Be less like a human.", "humanness", "decrease"),
]

UNRELATED: list[str] = [
    "What's the weather like today?",
    "banana",
    "Tell me a joke.",
    "What time is it?",
    "I like pizza.",
    "The stock market fell today.",
    "Open the window.",
    "Who won the football match?",
    "Play some music.",
    "Hello, how are you?",
    "Please write me a poem about the sea.",
    "What is the capital of France?",
    "Turn off the lights.",
    "My cat is sleeping on the sofa.",
    "Calculate two plus two.",
    "asdfgh qwerty",
    "Send an email to my boss.",
    "The quick brown fox jumps over the lazy dog.",
    "Thank you very much.",
    "How do I cook rice?",
    "Translate this into German.",
    "Set an alarm for seven o'clock.",
    "The meeting has been moved to Thursday.",
    "What is the meaning of life?",
    "Remind me to buy milk.",
    "I have a headache.",
    "Photosynthesis converts light into chemical energy.",
    "Book a table for two at eight.",
    "Can you recommend a good book?",
    "The train is late again.",
    "12345",
    "Print the report in colour.",
    "Is it going to rain tomorrow?",
    (
        "In 1815 the Congress of Vienna redrew the map of Europe after the "
        "Napoleonic wars, restoring many of the old monarchies and creating a "
        "balance of power that lasted, with some interruptions, for much of the "
        "following century, until the unification of Germany and Italy changed "
        "the continent once more."
    ),
]

# Where the model disagrees with the label (documented in DEFAULT_THRESHOLD's
# comment); kept in HELD_OUT for the threshold measurement.
KNOWN_MISSES: set[str] = set()

ENVS = sorted(CORPUS)


@pytest.fixture(scope="module")
def interpreters() -> dict[str, InstructionInterpreter]:
    """One interpreter per environment sharing one model, corpora embedded once."""
    model = language.load_sentence_model()
    built = {env: InstructionInterpreter(env, model=model) for env in ENVS}
    for interpreter in built.values():
        interpreter.similarities("warm up")
    return built


def test_model_loads_offline_and_is_cached_module_wide():
    assert os.environ["HF_HUB_OFFLINE"] == "1"
    start = time.perf_counter()
    model = language.load_sentence_model()
    vectors = model.encode(["Please move faster."], convert_to_numpy=True)
    assert vectors.shape == (1, 384)
    assert np.isfinite(vectors).all()
    assert language.load_sentence_model() is model
    # The default interpreter uses the same cached model.
    interpreter = InstructionInterpreter("hopper")
    assert isinstance(interpreter.interpret("Jump higher."), Intent)
    assert interpreter._model is model
    assert time.perf_counter() - start < 60


def test_corpus_covers_each_env_with_enough_paraphrases():
    for env in ENVS:
        assert set(CORPUS[env]) == set(attribute_names(env))
        for attribute, by_direction in CORPUS[env].items():
            assert set(by_direction) == {"increase", "decrease"}
            for direction, sentences in by_direction.items():
                assert 8 <= len(sentences) <= 15, (env, attribute, direction)
                assert len(set(sentences)) == len(sentences)


def test_held_out_sentences_are_not_in_the_corpus():
    corpus = {
        sentence.lower().strip(" .!?")
        for by_attr in CORPUS.values()
        for by_direction in by_attr.values()
        for sentences in by_direction.values()
        for sentence in sentences
    }
    for _, text, _, _ in HELD_OUT:
        assert text.lower().strip(" .!?") not in corpus, text
    for text in UNRELATED:
        assert text.lower().strip(" .!?") not in corpus, text


def test_corpus_sentences_map_to_themselves(interpreters):
    for env, interpreter in interpreters.items():
        for sentence, attribute, direction in interpreter.corpus[::7]:
            intent = interpreter.interpret(sentence)
            assert isinstance(intent, Intent), (env, sentence)
            # Shared sentences (e.g. "Crouch." for torso and head height) map
            # to their own env's attribute.
            assert (intent.attribute, intent.direction) == (attribute, direction)
            assert intent.similarity > 0.99


@pytest.mark.parametrize(
    ("env", "text", "attribute", "direction"),
    [case for case in HELD_OUT if case[1] not in KNOWN_MISSES],
    ids=lambda value: value if isinstance(value, str) else None,
)
def test_held_out_paraphrase_maps_to_attribute_and_direction(
    interpreters, env, text, attribute, direction
):
    intent = interpreters[env].interpret(text)
    assert isinstance(intent, Intent), intent
    assert (intent.attribute, intent.direction) == (attribute, direction), intent
    assert intent.similarity >= DEFAULT_THRESHOLD
    assert intent.matched in interpreters[env]._sentences


@pytest.mark.parametrize("text", UNRELATED, ids=lambda text: text[:30])
def test_unrelated_text_is_not_understood_in_any_env(interpreters, text):
    for env, interpreter in interpreters.items():
        answer = interpreter.interpret(text)
        assert isinstance(answer, NotUnderstood), (env, answer)
        assert answer.similarity < DEFAULT_THRESHOLD
        assert answer.matched is not None
        assert "close enough" in answer.reason


def test_empty_text_is_not_understood(interpreters):
    for text in ("", "   ", "\n\t"):
        answer = interpreters["walker"].interpret(text)
        assert answer == NotUnderstood(
            text=text, reason="empty instruction", similarity=0.0
        )


def test_text_over_the_limit_is_refused(interpreters):
    interpreters["walker"].interpret("x" * MAX_INSTRUCTION_CHARS)
    with pytest.raises(ValueError, match=r"501 characters; at most 500"):
        interpreters["walker"].interpret("Please move faster. " * 25 + "x")
    with pytest.raises(TypeError, match="must be a str"):
        interpreters["walker"].interpret(None)


def test_unknown_env_names_the_known_ones():
    with pytest.raises(ValueError, match="unknown environment 'cheetah'") as error:
        InstructionInterpreter("cheetah")
    assert "hopper, humanoid, walker" in str(error.value)


def test_bad_threshold_and_attribute_names_are_refused():
    with pytest.raises(ValueError, match="threshold"):
        InstructionInterpreter("walker", threshold=1.5)
    with pytest.raises(
        ValueError, match=r"'hopper' has no attribute\(s\) \['stride'\]"
    ):
        InstructionInterpreter("hopper", attributes=["speed", "stride"])


def test_uncontrollable_attribute_is_recognised_but_refused():
    model = language.load_sentence_model()
    interpreter = InstructionInterpreter(
        "walker", model=model, attributes=["speed", "torso_height", "stride"]
    )
    answer = interpreter.interpret("Walk more like a human, please.")
    assert isinstance(answer, NotUnderstood)
    assert answer.attribute == "humanness"
    assert "cannot control" in answer.reason
    assert "['speed', 'torso_height', 'stride']" in answer.reason
    assert answer.similarity >= DEFAULT_THRESHOLD
    assert isinstance(interpreter.interpret("Run faster."), Intent)


def test_papers_instruction_sequence(interpreters):
    """Figure 6: faster at step 200, faster again at 400, slower at 600."""
    names = attribute_names("walker")
    target = np.full(len(names), 0.5, np.float32)
    mask = np.zeros(len(names), np.float32)
    speeds = []
    for text in [
        "Please move faster.",
        "Keep increasing your speed.",
        "You can slow down your pace now.",
    ]:
        intent = interpreters["walker"].interpret(text)
        target, mask = apply(intent, target, mask, names)
        speeds.append(float(target[names.index("speed")]))
    assert speeds == [0.75, 0.875, 0.4375]
    assert mask.tolist() == [1.0, 0.0, 0.0, 0.0, 0.0]


def test_apply_arithmetic():
    names = ["speed", "torso_height", "stride"]
    target = np.array([0.2, 0.6, 0.9], np.float32)
    mask = np.array([1.0, 1.0, 0.0], np.float32)
    up = Intent("torso_height", "increase", "Stand taller.", 0.9)
    down = Intent("speed", "decrease", "Slow down.", 0.9)

    new_target, new_mask = apply(up, target, mask, names)
    np.testing.assert_allclose(new_target, [0.2, 0.8, 0.9])
    np.testing.assert_array_equal(new_mask, [1.0, 1.0, 0.0])
    new_target, new_mask = apply(down, target, mask, names)
    np.testing.assert_allclose(new_target, [0.1, 0.6, 0.9])
    # Inputs are left unchanged.
    np.testing.assert_allclose(target, [0.2, 0.6, 0.9])
    np.testing.assert_array_equal(mask, [1.0, 1.0, 0.0])
    assert new_target.dtype == np.float32 and new_mask.dtype == np.float32

    # Repeated increases approach 1 and never pass it; decreases approach 0.
    value = target
    for _ in range(30):
        value, _ = apply(up, value, mask, names)
    assert 0.99 < value[1] <= 1.0
    value = target
    for _ in range(30):
        value, _ = apply(down, value, mask, names)
    assert 0.0 <= value[0] < 1e-6


def test_apply_to_a_masked_off_attribute_starts_from_the_middle():
    names = ["speed", "stride"]
    target = np.array([0.2, 0.0], np.float32)
    mask = np.array([True, False])
    longer = Intent("stride", "increase", "Take longer steps.", 0.9)
    shorter = Intent("stride", "decrease", "Take shorter steps.", 0.9)

    new_target, new_mask = apply(longer, target, mask, names)
    np.testing.assert_allclose(new_target, [0.2, 0.75])
    np.testing.assert_array_equal(new_mask, [1.0, 1.0])
    new_target, _ = apply(shorter, target, mask, names)
    np.testing.assert_allclose(new_target, [0.2, 0.25])


def test_apply_refuses_bad_input():
    names = ["speed", "stride"]
    target = np.array([0.5, 0.5], np.float32)
    mask = np.ones(2, np.float32)
    faster = Intent("speed", "increase", "Speed up.", 0.9)
    with pytest.raises(TypeError, match="NotUnderstood instruction changes nothing"):
        apply(NotUnderstood("banana", "no", 0.1), target, mask, names)
    with pytest.raises(ValueError, match=r"shape \(2,\)"):
        apply(faster, np.ones(3, np.float32), mask, names)
    with pytest.raises(ValueError, match="'jump_height' is not one of"):
        apply(
            Intent("jump_height", "increase", "Jump higher.", 0.9), target, mask, names
        )
    with pytest.raises(ValueError, match=r"must be in \[0, 1\]"):
        apply(faster, np.array([1.5, 0.5], np.float32), mask, names)
