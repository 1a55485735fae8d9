"""Shared fixtures. Environment defaults keep JSBSim quiet and DVC/Prefect analytics off in every test."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("JSBSIM_DEBUG", "0")
os.environ.setdefault("DVC_NO_ANALYTICS", "1")
os.environ.setdefault("PREFECT_SERVER_ANALYTICS_ENABLED", "false")

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def repo_root() -> Path:
    return REPO
