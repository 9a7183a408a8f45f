"""The shell commands of README.md and docs/*.md run as written.

Every fenced ```sh block of README.md and docs/*.md is collected. Its first line says what it is:

- ``# example``: a quick example. The whole block runs in bash (``set -euo pipefail``) with the
  repository root as working directory, ``.venv/bin`` first on PATH (so ``uav-tracking`` and the
  node executables are the pinned venv's), a ROS domain of its own (held with the lock
  ``uav-tracking system`` uses, discovery limited to localhost), and must exit 0 within
  :data:`BLOCK_TIMEOUT_S` seconds.
- ``# example: slow``, or no marker: not run here (a Monte Carlo, a 1000 s ROS mission). Each
  command line is checked instead, and the check can fail: ``uav-tracking ...`` is parsed by the
  real argument parser (an unknown subcommand, flag or choice, or a missing argument, fails) and
  its ``--config``/``--faults``/``--set`` are loaded as the command would load them (an unknown
  key or a bad value fails); ``make T`` must be a target (``make -n T``); a node executable must
  be on PATH and its ``--params-file`` must exist; ``python -m M`` must name an importable module.
  Any other command fails the check: give it a marker and a checker, or leave it out of ```sh.

Outputs: examples write under ``/tmp/uav_tracking_docs/``; the test substitutes a fresh
directory for that prefix, one per document, shared by that document's blocks, which run in
order (a later block may read what an earlier one wrote, e.g. ``analyze`` of a ``system`` bag).

The README must stay within :data:`README_MAX_LINES` lines (issue 17), and its links into docs/
must resolve.
"""
from __future__ import annotations

import os
from pathlib import Path
import re
import shlex
import shutil
import signal
import subprocess

import pytest

ROOT = Path(__file__).resolve().parent.parent
VENV_BIN = ROOT / ".venv" / "bin"
DOCUMENTS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
PLACEHOLDER = "/tmp/uav_tracking_docs"
BLOCK_TIMEOUT_S = 90
README_MAX_LINES = 250
NODE_EXECUTABLES = {"uav_node", "vehicle_sim", "radar_node", "target_sim", "orchestrator"}
SHELL_WORDS = {"wait", "export", "time"}        # skipped by the check (environment, job control)

FENCE = re.compile(r"^```sh[ \t]*\n(.*?)^```[ \t]*$", re.MULTILINE | re.DOTALL)


def sh_blocks(path: Path):
    """[(line number, marker, text)] of the ```sh blocks of a document; marker 'quick', 'slow'
    or 'unmarked'."""
    text = path.read_text()
    out = []
    for match in FENCE.finditer(text):
        body = match.group(1)
        first = body.splitlines()[0].strip() if body.strip() else ""
        marker = {"# example": "quick", "# example: slow": "slow"}.get(first, "unmarked")
        out.append((text.count("\n", 0, match.start()) + 1, marker, body))
    return out


def command_lines(body: str):
    """The commands of a block: continuation lines joined, comments dropped, each line split at
    ``&&``, ``||``, ``;``, ``|`` and ``&`` into argv lists (leading VAR=value assignments dropped)."""
    joined = re.sub(r"\\\n", " ", body)
    commands = []
    for line in joined.splitlines():
        lexer = shlex.shlex(line, posix=True, punctuation_chars=";&|")
        lexer.whitespace_split = True
        lexer.commenters = "#"
        current = []
        for token in lexer:
            if set(token) <= set(";&|"):
                commands.append(current)
                current = []
            else:
                current.append(token)
        commands.append(current)
    out = []
    for argv in commands:
        while argv and re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*=.*", argv[0]):
            argv = argv[1:]
        if argv:
            out.append(argv)
    return out


def check_command(argv, env) -> str | None:
    """None if ``argv`` would start as written (see the module docstring), else why not."""
    head = argv[0]
    if head in SHELL_WORDS:
        return check_command(argv[1:], env) if head == "time" and len(argv) > 1 else None
    if head == "uav-tracking":
        return check_cli(argv[1:])
    if head == "make":
        targets = [a for a in argv[1:] if not a.startswith("-") and "=" not in a]
        result = subprocess.run(["make", "-n", *targets], cwd=ROOT, env=env, capture_output=True, text=True,
                                timeout=30)
        return None if result.returncode == 0 else f"make -n {' '.join(targets)}: {result.stderr.strip()}"
    if head in NODE_EXECUTABLES or (head.endswith("python") and argv[1:2] == ["-m"]):
        if head in NODE_EXECUTABLES and shutil.which(head, path=env["PATH"]) is None:
            return f"{head}: no such executable on PATH (setup.py console_scripts)"
        if head.endswith("python"):
            module = argv[2] if len(argv) > 2 else ""
            import importlib.util

            if not module or importlib.util.find_spec(module) is None:
                return f"python -m {module}: no such module"
        if "--params-file" in argv:
            params = argv[argv.index("--params-file") + 1]
            if not (ROOT / params).is_file():
                return f"--params-file {params}: no such file"
        return None
    return f"{head}: the docs test has no checker for this command (mark the block # example to run it)"


def check_cli(args) -> str | None:
    """Parse ``uav-tracking ARGS`` with the real parser; load its scenario as the command would."""
    import contextlib
    import io

    from uav_tracking.cli import build_parser
    from uav_tracking.sim.scenario import ConfigError, load_scenario

    stderr = io.StringIO()
    try:
        with contextlib.redirect_stderr(stderr), contextlib.redirect_stdout(io.StringIO()):
            parsed = build_parser().parse_args(args)
    except SystemExit as stop:
        if stop.code in (0, None) and "--help" in args:
            return None
        return f"uav-tracking {' '.join(args)}: {stderr.getvalue().strip()}"
    config = getattr(parsed, "config", None)
    if config is not None:
        settings = getattr(parsed, "set", None) or []
        if parsed.command == "sweep":           # KEY=V1,V2,...: checked by the sweep's own grid
            from uav_tracking.sim.sweep import Grid

            try:
                Grid(str(ROOT / config), settings)
            except ConfigError as error:
                return f"uav-tracking {' '.join(args)}: {error}"
            return None
        faults = getattr(parsed, "faults", None)
        try:
            load_scenario(ROOT / config, faults=None if faults is None else ROOT / faults, settings=settings)
        except ConfigError as error:
            return f"uav-tracking {' '.join(args)}: {error}"
    return None


@pytest.fixture(scope="module")
def ros_env():
    """The environment every block runs in: the venv first on PATH, a ROS domain of its own."""
    from uav_tracking.ros.system import claim_domain

    claim = claim_domain()
    env = dict(os.environ, PATH=f"{VENV_BIN}{os.pathsep}{os.environ.get('PATH', '')}",
               ROS_DOMAIN_ID=str(claim.domain_id), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               PYTHONUNBUFFERED="1")
    yield env
    claim.release()


def test_readme_is_short():
    lines = (ROOT / "README.md").read_text().count("\n")
    assert lines <= README_MAX_LINES, f"README.md has {lines} lines; at most {README_MAX_LINES} (move it to docs/)"


def test_readme_links_resolve():
    text = (ROOT / "README.md").read_text()
    targets = re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", text)
    local = [t for t in targets if "://" not in t]
    assert any(t.startswith("docs/") for t in local)
    missing = [t for t in local if not (ROOT / t).exists()]
    assert not missing, f"README.md links to missing files: {missing}"
    for figure in (t for t in local if t.endswith(".png")):
        assert (ROOT / figure).stat().st_size < 300_000, f"{figure}: keep committed figures under 300 KB"


def test_the_readme_has_examples_that_run():
    markers = [marker for _, marker, _ in sh_blocks(ROOT / "README.md")]
    assert markers.count("quick") >= 3, "the README's tour should be runnable examples (# example)"
    assert "unmarked" not in markers, "every ```sh block of the README says whether it is run (# example[: slow])"


def test_the_block_parser():
    body = "# example: slow\nA=1 uav-tracking simulate --config x.yaml && make test # comment\nfoo & \\\n  bar\n"
    assert command_lines(body) == [["uav-tracking", "simulate", "--config", "x.yaml"], ["make", "test"],
                                   ["foo"], ["bar"]]
    assert check_command(["uav-tracking", "simulate", "--no-such-flag"], dict(os.environ)) is not None
    assert check_command(["uav-tracking", "simulate", "--config", "config/paper_2uav.yaml", "--set",
                          "no_such.key=1"], dict(os.environ)) is not None
    assert check_command(["no-such-tool"], dict(os.environ)) is not None


def test_scenario_snippets_load():
    """A ```yaml block holding a ``/**`` section is a scenario: it must load as one."""
    from uav_tracking.sim.scenario import load_yaml_text, scenario_from_parameters, parameters_section

    found = 0
    for document in DOCUMENTS:
        for match in re.finditer(r"^```yaml[ \t]*\n(.*?)^```", document.read_text(), re.MULTILINE | re.DOTALL):
            if "/**:" in match.group(1):
                source = f"{document.relative_to(ROOT)} (yaml block)"
                scenario_from_parameters(parameters_section(load_yaml_text(match.group(1), source), source), source)
                found += 1
    assert found >= 1


@pytest.mark.parametrize("document", DOCUMENTS, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_documented_commands(document, ros_env, tmp_path):
    failures = []
    for line, marker, body in sh_blocks(document):
        where = f"{document.relative_to(ROOT)}:{line}"
        if marker != "quick":
            for argv in command_lines(body):
                why = check_command(argv, ros_env)
                if why:
                    failures.append(f"{where} (not run, checked): {why}")
            continue
        script = "set -euo pipefail\n" + body.replace(PLACEHOLDER, str(tmp_path))
        process = subprocess.Popen(["bash", "-c", script], cwd=ROOT, env=ros_env, stdout=subprocess.PIPE,
                                   stderr=subprocess.STDOUT, text=True, start_new_session=True)
        try:
            output, _ = process.communicate(timeout=BLOCK_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            os.killpg(process.pid, signal.SIGTERM)      # the block's own process group only
            try:
                output, _ = process.communicate(timeout=10)
            except subprocess.TimeoutExpired:
                os.killpg(process.pid, signal.SIGKILL)
                output, _ = process.communicate()
            failures.append(f"{where}: did not finish within {BLOCK_TIMEOUT_S} s\n{output[-2000:]}")
            continue
        if process.returncode != 0:
            failures.append(f"{where}: exit status {process.returncode}\n{output[-2000:]}")
    assert not failures, "\n\n".join(failures)
