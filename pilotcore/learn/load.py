"""A trained policy from its model directory, as the evaluator's controller: what ``pilot eval --policy DIR`` flies.

The card decides the kind (never the file names): a residual TD3 card (``net_arch`` and ``env``: stages
``adapt`` and ``adapt_scratch``) gives TL + C_RL * residual, its base policy checked against the hash the card
recorded; a composite LSTM card (``architecture``: bc, cdagger, dagger, tl, tl_scratch) gives the policy alone.
Weights are loaded with ``weights_only=True`` after their SHA-256 is checked against the card.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from pilotcore.errors import PilotcoreError
from pilotcore.evaluate.rollout import WindowPolicyController
from pilotcore.learn import residual
from pilotcore.learn.bc import TorchPolicy
from pilotcore.learn.env import EnvConfig
from pilotcore.learn.policy import CARD_FILE
from pilotcore.learn.transfer import load_transferred


def read_card(directory: Path) -> dict[str, Any]:
    """The JSON card of a model directory."""
    path = directory / CARD_FILE
    if not path.is_file():
        raise PilotcoreError(f"{directory}: not a model directory (no {CARD_FILE})")
    try:
        card: dict[str, Any] = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise PilotcoreError(f"{path}: not valid JSON ({exc.msg} at line {exc.lineno})") from None
    return card


def residual_controller(directory: Path, reference: Any) -> tuple[residual.ResidualController, dict[str, Any]]:
    """The combined policy of a residual model directory, its base policy checked against the card's hash."""
    actor, card = residual.load_residual(directory)
    base = None
    if card.get("base"):
        base_model, base_card = load_transferred(Path(card["base"]["path"]))
        if base_card["weights_sha256"] != card["base"]["weights_sha256"]:
            raise PilotcoreError(f"{directory}: its base policy {card['base']['path']} changed since training "
                                 "(weights SHA-256 differs); re-run the adapt stage")
        base = TorchPolicy(base_model)
    return residual.ResidualController(base, actor, reference, EnvConfig(**card["env"])), card


def load_policy(directory: Path, reference: Any, sample_dt_s: float) -> tuple[Any, dict[str, Any]]:
    """The controller of ``directory`` (a residual or a composite LSTM policy, by its card) and the card."""
    card = read_card(directory)
    if "net_arch" in card and "env" in card:
        return residual_controller(directory, reference)
    if "architecture" in card:
        model, card = load_transferred(directory)
        return WindowPolicyController(TorchPolicy(model), sample_dt_s), card
    raise PilotcoreError(f"{directory}: its card names no policy kind (neither a composite LSTM 'architecture' nor "
                         "a residual 'net_arch')")
