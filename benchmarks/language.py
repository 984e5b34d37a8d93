"""Where the language interface's similarity threshold sits.

For every held-out paraphrase (labelled with attribute and direction) and
every unrelated sentence in tests/learning/test_language.py, the best corpus
similarity under all-MiniLM-L6-v2; prints the distributions, the misses and
the widest gap as one JSON line at the end:

    python benchmarks/language.py
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
os.environ.setdefault("HF_HUB_OFFLINE", "1")


def main() -> None:
    from learning import language
    from tests.learning.test_language import HELD_OUT, UNRELATED

    model = language.load_sentence_model()
    interpreters = {
        env: language.InstructionInterpreter(env, model=model, threshold=-1.0)
        for env in language.CORPUS
    }
    paraphrase, misses = [], []
    for env, text, attribute, direction in HELD_OUT:
        answer = interpreters[env].interpret(text)
        paraphrase.append(answer.similarity)
        if (answer.attribute, getattr(answer, "direction", None)) != (
            attribute,
            direction,
        ):
            misses.append(
                {"env": env, "text": text, "got": [answer.attribute, answer.direction]}
            )
    unrelated, worst = [], None
    for text in UNRELATED:
        for env, interpreter in interpreters.items():
            answer = interpreter.interpret(text)
            unrelated.append(answer.similarity)
            if worst is None or answer.similarity > worst["similarity"]:
                worst = {
                    "env": env,
                    "text": text,
                    "matched": answer.matched,
                    "similarity": round(answer.similarity, 3),
                }
    paraphrase, unrelated = np.array(paraphrase), np.array(unrelated)
    for name, values in (
        ("held-out paraphrases", paraphrase),
        ("unrelated", unrelated),
    ):
        print(
            f"{name}: min {values.min():.3f} p5 {np.percentile(values, 5):.3f} "
            f"median {np.median(values):.3f} p95 {np.percentile(values, 95):.3f} "
            f"max {values.max():.3f}"
        )
    threshold = language.DEFAULT_THRESHOLD
    print(
        json.dumps(
            {
                "threshold": threshold,
                "paraphrases": len(paraphrase),
                "paraphrase_min": round(float(paraphrase.min()), 3),
                "paraphrase_p5": round(float(np.percentile(paraphrase, 5)), 3),
                "paraphrases_refused": int((paraphrase < threshold).sum()),
                "wrong_intent": misses,
                "unrelated_checks": len(unrelated),
                "unrelated_max": round(float(unrelated.max()), 3),
                "unrelated_p95": round(float(np.percentile(unrelated, 95)), 3),
                "unrelated_accepted": int((unrelated >= threshold).sum()),
                "unrelated_worst": worst,
            }
        )
    )


if __name__ == "__main__":
    main()
