"""One line per CI stage, from the stage's pytest exit code and JUnit XML report.

Used by ``.ci/run``; standard library only (it runs before anything is known to work).

    python .ci/summary.py stage NAME EXIT_CODE SECONDS REPORT.xml
        prints "CI stage 'NAME' passed: ..." or "CI stage 'NAME' failed: <what failed>";
        exits 1 if the stage failed (pytest's exit code 5, no test collected, included).
    python .ci/summary.py total COLLECTED.txt REPORT.xml...
        checks that the stages ran, together, every test that ``python -m pytest`` collects
        (the output of ``python -m pytest --collect-only -q``); exits 1 if not.
"""

import pathlib
import re
import sys
import xml.etree.ElementTree as ET

MAX_SHOWN = 4  # failing tests named in the line; the rest are counted
MAX_MESSAGE = 160

EXIT_CODES = {
    2: "pytest was interrupted (a collection error or Ctrl-C)",
    3: "pytest had an internal error",
    4: "pytest was called wrongly (usage error)",
    5: "no tests collected (pytest exit code 5): a stage that selects nothing is a failure",
    124: "timed out",
}


def read_report(path):
    """(tests, failures as [(test id, first line of the message)]) of a JUnit XML report."""
    try:
        root = ET.parse(path).getroot()
    except (OSError, ET.ParseError):
        return None, []
    tests, failed = 0, []
    for case in root.iter("testcase"):
        tests += 1
        for tag in ("failure", "error"):
            bad = case.find(tag)
            if bad is not None:
                failed.append((test_id(case), first_line(bad, tag)))
                break
    return tests, failed


def test_id(case):
    """``tests/test_x.py::test_name`` (or the module's dotted name for a doctest)."""
    file = case.get("file")
    name = case.get("name", "?")
    if file and not name.startswith(case.get("classname", "\0")):
        return f"{file}::{name}"
    return name


def first_line(element, tag):
    """The failure's own message, without pytest's "AssertionError: " or "Failed: "."""
    text = element.get("message") or (element.text or "").strip() or tag
    line = text.strip().splitlines()[0] if text.strip() else tag
    line = re.sub(r"^(AssertionError|Failed): ", "", line).rstrip(":")
    if tag == "error" and not line.startswith("error"):
        line = f"error: {line}"
    return line if len(line) <= MAX_MESSAGE else line[: MAX_MESSAGE - 3] + "..."


def stage_line(name, code, seconds, report):
    tests, failed = read_report(report)
    took = f"in {seconds} s"
    if code == 0 and tests:
        return True, f"CI stage '{name}' passed: {tests} tests {took}"
    if failed:
        shown = "; ".join(f"{tid}: {msg}" for tid, msg in failed[:MAX_SHOWN])
        more = f"; and {len(failed) - MAX_SHOWN} more" if len(failed) > MAX_SHOWN else ""
        return False, (
            f"CI stage '{name}' failed ({len(failed)} of {tests} tests, {took}): {shown}{more}"
        )
    what = EXIT_CODES.get(code, f"pytest exited {code}")
    if code == 0:  # passed, but no report: nothing ran that we can see
        what = "pytest wrote no test report"
    return False, f"CI stage '{name}' failed ({took}): {what}"


def total_line(collected, reports):
    text = pathlib.Path(collected).read_text() if pathlib.Path(collected).is_file() else ""
    match = re.search(r"(\d+) tests? collected", text)
    if not match:
        return False, "CI check 'stages' failed: python -m pytest --collect-only collected nothing"
    expected = int(match[1])
    ran = sum(read_report(r)[0] or 0 for r in reports)
    if ran != expected:
        return False, (
            f"CI check 'stages' failed: the stages ran {ran} tests, python -m pytest collects "
            f"{expected}"
        )
    return (
        True,
        f"CI check 'stages' passed: the stages ran all {expected} tests of python -m pytest",
    )


def main(argv):
    if argv[:1] == ["stage"] and len(argv) == 5:
        ok, line = stage_line(argv[1], int(argv[2]), int(argv[3]), argv[4])
    elif argv[:1] == ["total"] and len(argv) >= 2:
        ok, line = total_line(argv[1], argv[2:])
    else:
        print(__doc__, file=sys.stderr)
        return 2
    print(line)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
