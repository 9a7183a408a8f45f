"""Static checks of the package: ruff's pyflakes rules (ruff.toml, `make lint`) find nothing, and no
module is over 400 lines without saying why."""
import ast
from pathlib import Path
import shutil
import subprocess
import sys

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = ROOT / "uav_tracking"
MAX_LINES = 400
REASON = "Over 400 lines because"


def _ruff():
    beside = Path(sys.executable).parent / "ruff"
    return str(beside) if beside.exists() else shutil.which("ruff")


def test_ruff_finds_nothing():
    ruff = _ruff()
    if ruff is None:
        pytest.fail("ruff is not installed: it is pinned in requirements.txt (make venv)")
    done = subprocess.run([ruff, "check", "--no-cache", "--output-format", "concise", "uav_tracking"], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, f"ruff check uav_tracking:\n{done.stdout}{done.stderr}"


def test_no_module_is_over_400_lines_without_a_stated_reason():
    too_long = []
    for path in sorted(PACKAGE.rglob("*.py")):
        text = path.read_text()
        lines = len(text.splitlines())
        if lines <= MAX_LINES:
            continue
        docstring = ast.get_docstring(ast.parse(text)) or ""
        if not any(line.strip().startswith(REASON) for line in docstring.splitlines()):
            too_long.append(f"{path.relative_to(ROOT)}: {lines} lines")
    assert not too_long, (f"modules over {MAX_LINES} lines whose docstring has no line starting "
                          f"'{REASON}': " + ", ".join(too_long))
