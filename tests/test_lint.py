"""The source passes the linter and the formatter as configured in pyproject.toml (the lint
stage of CI: ``python -m pytest -m lint``)."""

import importlib.util
import pathlib
import re
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.lint


def ruff(*args):
    """Run ruff (the one the test extra installs) from the repository root."""
    if importlib.util.find_spec("ruff") is None:
        pytest.fail(
            'ruff is not installed: run python -m pip install -e ".[test,docs]", the README\'s '
            "test command"
        )
    return subprocess.run(
        [sys.executable, "-m", "ruff", *args],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=300,
    )


def test_ruff_check_finds_nothing():
    proc = ruff("check", "--output-format", "concise", "--no-cache", ".")
    found = re.search(r"Found (\d+) errors?", proc.stdout)
    count = found[1] if found else "some"
    if proc.returncode:
        pytest.fail(
            f"ruff check found {count} errors (ruff check .):\n{proc.stdout}{proc.stderr}",
            pytrace=False,
        )


def test_ruff_format_changes_nothing():
    proc = ruff("format", "--check", "--no-cache", ".")
    files = re.findall(r"^Would reformat: (.+)$", proc.stdout, flags=re.M)
    if proc.returncode:
        pytest.fail(
            f"ruff format would reformat {len(files)} files (ruff format --check .): "
            f"{', '.join(files)}\n{proc.stderr}",
            pytrace=False,
        )
