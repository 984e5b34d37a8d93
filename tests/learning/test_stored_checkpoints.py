"""Checkpoints written by the code before the shared training loop
(`learning.common.training`) still load, to the same weights.

``stored_checkpoints/`` holds tiny models of every kind trained and saved by
that code, and ``expected.json`` the digests of their weights (and a few
predictions) as the writing code saw them.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from learning.baselines import load_baseline
from learning.models.asm import load_asm
from learning.models.diffusion import load_diffuser
from learning.models.inverse_dynamics import load_inverse_dynamics

STORED = Path(__file__).with_name("stored_checkpoints")
EXPECTED = json.loads((STORED / "expected.json").read_text())


def digest(module) -> str:
    h = hashlib.sha256()
    for key, value in sorted(module.state_dict().items()):
        h.update(key.encode())
        h.update(value.detach().cpu().numpy().tobytes())
    return h.hexdigest()


def test_an_attribute_model_checkpoint_loads_and_predicts_the_same():
    asm = load_asm(STORED / "asm.pt", device="cpu")
    assert digest(asm.model) == EXPECTED["asm"]["weights"]
    assert asm.step == EXPECTED["asm"]["step"]
    probe = np.random.default_rng(0).normal(size=(2, 12, asm.config.obs_dim))
    strength, _ = asm.predict(probe.astype(np.float32))
    # atol for the entry near zero (-2e-06), where another CPU's arithmetic
    # moves the last digits (2.6e-09 on an AMD EPYC with AVX-512).
    np.testing.assert_allclose(
        strength, EXPECTED["asm"]["predict"], rtol=1e-5, atol=1e-7
    )


def test_a_diffuser_checkpoint_loads():
    trained = load_diffuser(STORED / "diffuser.pt", device="cpu")
    assert digest(trained.network) == EXPECTED["diffuser"]["weights"]
    assert trained.step == EXPECTED["diffuser"]["step"]


def test_an_inverse_dynamics_checkpoint_loads_and_predicts_the_same():
    idm = load_inverse_dynamics(STORED / "idm.pt")
    assert digest(idm.network) == EXPECTED["idm"]["weights"]
    stored = EXPECTED["idm"]
    actions = idm.predict(
        np.asarray(stored["observations"], np.float32),
        np.asarray(stored["next_observations"], np.float32),
    )
    np.testing.assert_allclose(actions, stored["predict"], rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("name", ["GC", "SM", "TDL"])
def test_a_baseline_checkpoint_loads(name):
    trained = load_baseline(STORED / f"{name}.pt", name, device="cpu")
    assert digest(trained.model) == EXPECTED[name]["weights"]
    assert trained.step == EXPECTED[name]["step"]
