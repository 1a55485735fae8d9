"""``load_policy``: the card, not the file names, decides what a model directory holds; bad directories are
refused in one line."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from pilotcore.errors import PilotcoreError
from pilotcore.evaluate.rollout import WindowPolicyController
from pilotcore.learn.load import load_policy
from pilotcore.learn.policy import N_FEATURES, CompositeLSTMPolicy, PolicyArchitecture, save_model

pytestmark = pytest.mark.unit

TINY = PolicyArchitecture(window=5, encoder_hidden=4, encoder_layers=1, decoder_hidden=4, head_hidden=(4,))


def test_a_composite_policy_directory_flies_as_a_window_policy(tmp_path: Path) -> None:
    model = CompositeLSTMPolicy(TINY, np.zeros(N_FEATURES), np.ones(N_FEATURES))
    save_model(model, tmp_path / "bc", {"stage": "bc", "maneuver": "split_s"})
    controller, card = load_policy(tmp_path / "bc", None, 0.05)
    assert isinstance(controller, WindowPolicyController) and card["stage"] == "bc"


def test_a_directory_without_a_card_is_refused(tmp_path: Path) -> None:
    with pytest.raises(PilotcoreError, match=r"not a model directory \(no card.json\)"):
        load_policy(tmp_path, None, 0.05)


def test_a_card_naming_no_kind_is_refused(tmp_path: Path) -> None:
    (tmp_path / "card.json").write_text(json.dumps({"stage": "bc"}))
    with pytest.raises(PilotcoreError, match="its card names no policy kind"):
        load_policy(tmp_path, None, 0.05)


def test_a_broken_card_is_refused(tmp_path: Path) -> None:
    (tmp_path / "card.json").write_text("{not json")
    with pytest.raises(PilotcoreError, match=r"card\.json: not valid JSON"):
        load_policy(tmp_path, None, 0.05)


def test_weights_that_do_not_match_the_card_are_refused(tmp_path: Path) -> None:
    model = CompositeLSTMPolicy(TINY, np.zeros(N_FEATURES), np.ones(N_FEATURES))
    save_model(model, tmp_path / "bc", {"stage": "bc"})
    weights = tmp_path / "bc" / "weights.pt"
    weights.write_bytes(weights.read_bytes() + b"x")
    with pytest.raises(PilotcoreError):
        load_policy(tmp_path / "bc", None, 0.05)
