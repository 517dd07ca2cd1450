"""The CI stages of ``.ci/run``: together exactly the README's ``python -m pytest``, each test in
one stage, and one line per stage that says what failed (``.ci/summary.py``)."""

import ast
import importlib.util
import itertools
import pathlib
import re

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
RUN = (ROOT / ".ci" / "run").read_text()
README = (ROOT / "README.md").read_text()

pytestmark = pytest.mark.lint


def stages():
    """The stage names in the order run, and each stage's marker expression."""
    (names,) = re.findall(r"^STAGES=\(([^)]*)\)", RUN, flags=re.M)
    (block,) = re.findall(r"^declare -A SELECT=\((.*?)^\)", RUN, flags=re.M | re.S)
    select = dict(re.findall(r'\[(\w+)\]="([^"]*)"', block))
    return names.split(), select


def registered_markers():
    """The markers registered in pyproject.toml (--strict-markers allows no others)."""
    text = (ROOT / "pyproject.toml").read_text()
    (section,) = re.findall(r"^\[tool\.pytest\.ini_options\]\n(.*?)^\[", text, flags=re.M | re.S)
    assert re.search(r"^addopts = .*--strict-markers", section, flags=re.M)
    (block,) = re.findall(r"^markers = \[(.*?)^\]", section, flags=re.M | re.S)
    return re.findall(r'^\s*"(\w+): ', block, flags=re.M)


def selects(expression, marks):
    """Whether ``pytest -m expression`` selects a test with ``marks`` (the grammar of -m is
    Python's: names, and, or, not, parentheses)."""
    names = set(re.findall(r"\b\w+\b", expression)) - {"and", "or", "not"}
    return eval(expression, {"__builtins__": {}}, {n: n in marks for n in names})


def test_every_test_is_in_exactly_one_stage():
    order, select = stages()
    assert order == ["lint", "fast", "slow", "docs"] and set(select) == set(order)
    markers = registered_markers()
    assert set(markers) == {"lint", "slow", "docs"}
    for used in select.values():
        assert set(re.findall(r"\b\w+\b", used)) - {"and", "or", "not"} <= set(markers), used
    for r in range(len(markers) + 1):
        for marks in itertools.combinations(markers, r):
            chosen = [s for s in order if selects(select[s], set(marks))]
            assert len(chosen) == 1, f"a test marked {marks or 'nothing'} runs in {chosen}"
    assert selects(select["fast"], set()) and selects(select["docs"], {"docs", "slow"})


def test_ci_runs_the_readme_command_and_fails_a_stage_without_tests():
    assert 'python -m pip install -e ".[test,docs]" && python -m pytest --collect-only' in RUN
    assert 'python -m pytest -m "${SELECT[$name]}"' in RUN
    assert 'exit "$failed"' in RUN
    summary = load_summary()
    ok, line = summary.stage_line("docs", 5, 3, "/nonexistent.xml")
    assert not ok and "no tests collected (pytest exit code 5)" in line


def test_docs_tests_are_slow_so_the_quick_command_skips_the_build():
    """``python -m pytest -m "not slow"`` (the README's quick command) must not build the site."""
    assert 'python -m pytest -m "not slow"' in README
    for path in (ROOT / "tests").rglob("test_*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.FunctionDef):
                marks = {ast.unparse(d) for d in node.decorator_list}
                if "pytest.mark.docs" in marks:
                    assert "pytest.mark.slow" in marks, f"{path.name}::{node.name}"


# ---------------------------------------------------------------------------------------------
# .ci/summary.py: one line per stage


def load_summary():
    spec = importlib.util.spec_from_file_location("ci_summary", ROOT / ".ci" / "summary.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


JUNIT = """<?xml version="1.0" encoding="utf-8"?>
<testsuites><testsuite name="pytest" tests="4">
<testcase classname="tests.test_lint" name="test_ruff_check_finds_nothing"
  file="tests/test_lint.py" line="30">
  <failure message="Failed: ruff check found 3 errors (ruff check .):&#10;a.py:1:1: F401">
  details</failure></testcase>
<testcase classname="tests.test_lint" name="test_ruff_format_changes_nothing"
  file="tests/test_lint.py" line="40"/>
<testcase classname="tests.test_x" name="test_setup" file="tests/test_x.py" line="1">
  <error message="failed on setup with &quot;ValueError: bad fixture&quot;">trace</error>
</testcase>
<testcase classname="fpd_control.numerics.kl" name="fpd_control.numerics.kl.kl_rate"
  file="fpd_control/numerics/kl.py" line="79"><skipped message="skip"/></testcase>
</testsuite></testsuites>
"""


def test_a_stage_line_names_what_failed(tmp_path):
    summary = load_summary()
    report = tmp_path / "lint.xml"
    report.write_text(JUNIT)
    ok, line = summary.stage_line("lint", 1, 12, report)
    assert not ok and "\n" not in line
    assert line.startswith("CI stage 'lint' failed (2 of 4 tests, in 12 s): ")
    assert "tests/test_lint.py::test_ruff_check_finds_nothing: ruff check found 3 errors" in line
    assert 'tests/test_x.py::test_setup: error: failed on setup with "ValueError' in line
    ok, line = summary.stage_line("fast", 0, 7, report)  # exit code 0: the report's count
    assert ok and line == "CI stage 'fast' passed: 4 tests in 7 s"
    ok, line = summary.stage_line("slow", 2, 1, tmp_path / "missing.xml")
    assert not ok and "interrupted" in line


def test_the_stages_together_must_run_what_pytest_collects(tmp_path):
    summary = load_summary()
    report = tmp_path / "a.xml"
    report.write_text(JUNIT)
    collected = tmp_path / "collected.txt"
    collected.write_text("tests/test_lint.py::test_a\n\n4 tests collected in 1.00s\n")
    assert summary.total_line(collected, [report])[0]
    collected.write_text("5 tests collected in 1.00s\n")
    ok, line = summary.total_line(collected, [report])
    assert not ok and "the stages ran 4 tests, python -m pytest collects 5" in line
