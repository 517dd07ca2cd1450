"""The scripts in benchmarks/ that produce the figures quoted in closing notes still run and
still give those figures' qualitative results."""

import csv
import pathlib
import re
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]


def run(script, *args):
    proc = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / script), *args],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=ROOT,
    )
    assert proc.returncode == 0, proc.stderr
    return proc.stdout


@pytest.mark.slow
def test_distributed_figures():
    out = run("distributed_figures.py")
    ratios = [
        float(line.rsplit("|", 2)[-2])
        for line in out.splitlines()
        if line.startswith("| a=") and "| True | True |" in line
    ]
    assert len(ratios) == 3 and all(1.0 <= r < 1.05 for r in ratios)
    (blocks3,) = [line for line in out.splitlines() if "blocks of 3" in line]
    assert "| False |" in blocks3  # not certified stable, and says so
    assert out.count("rho 0.56540") == 3  # seed-independent L=5 fixed point


@pytest.mark.slow
def test_capture_fraction(tmp_path):
    table = tmp_path / "capture.csv"
    out = run("capture_fraction.py", "--runs", "40", "--csv", str(table))
    lines = out.splitlines()
    assert re.split(r"\s{2,}", lines[0])[3:] == [
        f"captured, threshold {t}" for t in ("0.3", "0.2", "0.15")
    ]
    rows = {
        tuple(c[:2]): [float(x) for x in c[3:]]
        for c in map(lambda x: re.split(r"\s{2,}", x), lines[1:])
    }
    ring = rows[("DistributedFPD, 30-node ring, blocks of 2", "within 0.05 of z*")]
    assert ring[0] >= 0.9 and rows[("uncontrolled, 30-node ring", "within 0.05 of z*")] == [0, 0, 0]
    near, anywhere = (
        rows[("global FPD, 5-node lattice, pins 1 and 5", s)]
        for s in ("within 0.05 of z*", "uniform in [0, 1]")
    )
    for fractions in (ring, near, anywhere):  # a lower threshold captures fewer runs
        assert fractions == sorted(fractions, reverse=True)
    assert anywhere[0] < near[0] < ring[0]  # linear feedback captures only near z*
    # the CSV for the docs: a comment that names the command, then the same table
    text = table.read_text().splitlines()
    assert text[0].startswith("# ``python benchmarks/capture_fraction.py --runs 40``")
    assert list(csv.reader(text[1:]))[1:] == [
        [*k, "40", *(f"{v:.3f}" for v in f)] for k, f in rows.items()
    ]


@pytest.mark.slow
def test_bench_kl_scale_reports_the_kl_rate_against_the_fit():
    """benchmarks/bench_kl_scale.py on a 20 x 20 torus: one row with the fit, the KL rate
    (positive and finite), its time and the ratio of the two times."""
    import re

    out = run("bench_kl_scale.py", "grid", "400")
    match = re.search(
        r"^grid n=400 build [\d.]+ s  fit ([\d.]+) s \(\d+ rounds\)  kl_rate ([\d.e+]+) in "
        r"([\d.]+) s  kl/fit ([\d.]+)  peak RSS [\d.]+ GB$",
        out.strip(),
    )
    assert match, out
    assert 0 < float(match.group(2)) < float("inf")
