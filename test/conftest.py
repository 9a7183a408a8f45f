"""Shared fixtures: paths and small helpers for the tests."""
from pathlib import Path
import signal
import sys

import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
CONFIG = ROOT / "config"


@pytest.fixture
def paper_config() -> Path:
    return CONFIG / "paper_2uav.yaml"


def signals_as_default():
    """``preexec_fn`` of a child a test signals: SIGINT and SIGHUP at their default. A test run
    started in the background (SIGINT ignored, as a shell does for ``&``) or under nohup (SIGHUP
    ignored) passes those on, and a command rightly keeps what it was started ignoring."""
    for signum in (signal.SIGINT, signal.SIGHUP):
        signal.signal(signum, signal.SIG_DFL)
