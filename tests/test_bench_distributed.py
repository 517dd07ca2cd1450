"""The in-run anchor and the row plumbing of benchmarks/bench_distributed.py: the anchor's
stacked doubling solves its DAREs (against scipy), the memory estimate counts the windows,
and a skipped row keeps the table's columns; a tiny run writes the Markdown and the CSV."""

import csv
import importlib.util
import pathlib
import subprocess
import sys

import numpy as np
import pytest
import scipy.linalg

ROOT = pathlib.Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "benchmarks" / "bench_distributed.py"


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("bench_distributed", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_anchor_doubling_solves_its_dares(bench):
    A, B, Q, R = bench.anchor_problems(count=30, seed=3)
    assert np.all(np.max(np.abs(np.linalg.eigvals(A)), axis=1) > 1.19)  # open-loop unstable
    P = bench.anchor_doubling(A, B, Q, R)
    for k in range(30):
        ref = scipy.linalg.solve_discrete_are(A[k], B[k], Q[k], R[k])
        np.testing.assert_allclose(P[k], ref, rtol=1e-8, atol=1e-10)
    assert bench.anchor_residual(A, B, Q, R, P) < 1e-8
    assert bench.anchor_residual(A, B, Q, R, bench.anchor_doubling(A, B, Q, R, steps=1)) > 1e-3


def test_the_memory_estimate_counts_the_windows(bench):
    """A ring in blocks of 2 has windows of 4 nodes: n bytes-per-node plus (n / 2) 16 entries."""
    A, labels, _, _ = bench.network("ring", 1000)
    expect = (bench._BYTES_PER_NODE * 1000 + bench._BYTES_PER_WINDOW_ENTRY * 500 * 16) / 1e6
    assert bench.estimated_mb(A, labels) == pytest.approx(expect)
    A, labels, _, _ = bench.network("scale-free", 1000)
    assert bench.estimated_mb(A, labels) > expect  # hub windows


def test_a_skipped_row_keeps_the_columns(bench):
    row = bench.run_case("grid", 400, memory_mb=1e-3, central_max=0)
    assert row["skipped"].startswith("needs about")
    cells = bench.cells(row, 1.0)
    assert len(cells) == len(bench.COLUMNS) and cells[-1] == row["skipped"]


@pytest.mark.slow
def test_a_tiny_run_writes_markdown_and_csv(tmp_path):
    out = tmp_path / "bench.csv"
    proc = subprocess.run(
        [sys.executable, str(SCRIPT), "--sizes", "60", "--networks", "ring", "--csv", str(out)],
        capture_output=True,
        text=True,
        timeout=600,
        cwd=ROOT,
    )
    assert proc.returncode == 0, proc.stderr
    assert "| ring | 60 |" in proc.stdout and "anchor (stacked doubling" in proc.stdout
    note, *lines = out.read_text().splitlines()  # the docs' bench-table format
    assert note.startswith("# ``python benchmarks/bench_distributed.py``") and "UTC" in note
    rows = list(csv.reader(lines))
    assert rows[0][0] == "network" and rows[1][:2] == ["ring", "60"]
    assert all(len(r) == 13 for r in rows)
    assert 1.0 <= float(rows[1][10]) < 1.1  # D / D_central of a 60-node ring


def test_append_table_adds_a_run_under_its_own_note(tmp_path):
    """A second run's rows go under their own note (an empty ``#`` line between, a paragraph
    break in the docs); a file with another header is rewritten, not mixed."""
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        from csv_rows import append_table, write_table
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))
    path = tmp_path / "t.csv"
    write_table(path, "run 1", ["a", "b"], [["1", "2"]])
    append_table(path, "run 2", ["a", "b"], [["3", "4"], ["5", "6"]])
    assert path.read_text().splitlines() == ["# run 1", "a,b", "1,2", "#", "# run 2", "3,4", "5,6"]
    append_table(path, "run 3", ["a", "c"], [["7", "8"]])
    assert path.read_text().splitlines() == ["# run 3", "a,c", "7,8"]
    append_table(tmp_path / "new.csv", "fresh", ["x"], [["9"]])
    assert (tmp_path / "new.csv").read_text().splitlines() == ["# fresh", "x", "9"]
