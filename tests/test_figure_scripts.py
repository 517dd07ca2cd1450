"""The scripts in benchmarks/ that produce the figures quoted in closing notes still run and
still give those figures' qualitative results."""

import pathlib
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
@pytest.mark.parametrize("runs", ["40"])
def test_capture_fraction(runs):
    out = run("capture_fraction.py", "--runs", runs)
    rows = [line.split() for line in out.splitlines()[1:]]
    controlled = {float(r[0]): float(r[1]) for r in rows}
    uncontrolled = {float(r[0]): float(r[2]) for r in rows}
    assert controlled[0.3] >= 0.9 and uncontrolled[0.3] == 0.0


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
