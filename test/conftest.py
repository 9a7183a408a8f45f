"""Shared fixtures: paths and small helpers for the tests."""
from pathlib import Path
import sys

import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
CONFIG = ROOT / "config"


@pytest.fixture
def paper_config() -> Path:
    return CONFIG / "paper_2uav.yaml"
