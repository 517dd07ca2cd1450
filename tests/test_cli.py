"""The command line: ``paper`` (Fig. 1) and ``lattice`` end to end, and its error handling."""

import importlib.metadata
import os
import pathlib
import re
import subprocess
import sys

import pytest

import fpd_control as fpd
from fpd_control import cli
from fpd_control.cli import main

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
FIG1 = ["fig1a_global_states.png", "fig1b_global_inputs.png", "fig1c_distributed_states.png",
        "fig1d_distributed_inputs.png", "fig1.png"]


def assert_pngs(folder, names):
    for name in names:
        path = pathlib.Path(folder) / name
        assert path.is_file(), f"{name} not written"
        data = path.read_bytes()
        assert data.startswith(PNG_MAGIC) and len(data) > 10_000, name


def table_cells(out):
    """Cells of the two design rows of the paper table: design, settling, KL rate, mean |u|,
    rounds, design time, rho."""
    rows = [re.split(r"\s{2,}", line.strip()) for line in out.splitlines()
            if line.startswith(("global FPD", "distributed"))]
    assert len(rows) == 2 and all(len(r) == 7 for r in rows), out
    return rows


def table_rows(out):
    """The table without the (timing) design-time column."""
    return [r[:5] + r[6:] for r in table_cells(out)]


@pytest.fixture(scope="module")
def paper_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("paper")
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = main(["paper", "--out", str(out)])
    return code, out, buf.getvalue()


# ---------------------------------------------------------------------------------------------
# paper


def test_paper_writes_fig1(paper_run):
    code, out, text = paper_run
    assert code == 0
    assert_pngs(out, FIG1)
    assert "settling: first step after which the noise-free response" in text


def test_paper_table_has_the_papers_designs(paper_run):
    _, _, text = paper_run
    glob, dist = table_cells(text)
    # global pinning design (pins 1, 5; Gamma = 0.1 I): settling step of its mean response
    # (2 % of x0), KL rate, no message passing, rho(A - BK) of the paper's gain
    assert glob[0] == "global FPD (pins 1, 5)"
    assert (glob[1], glob[2], glob[4], glob[6]) == ("14", "5.7640", "—", "0.7179")
    # distributed (paper §IV-C): converges in a few rounds to rho(A_cl) = 0.565 (math.md §5)
    assert (dist[2], dist[6]) == ("6.2384", "0.5654")
    assert 3 <= int(dist[4]) <= 15
    assert 0.0 < float(glob[3]) < 0.2 and 0.0 < float(dist[3]) < 0.2     # mean |u|


def test_paper_is_deterministic_for_a_seed(paper_run, tmp_path, capsys):
    _, _, text = paper_run
    assert main(["paper", "--out", str(tmp_path), "--seed", "0"]) == 0
    assert table_rows(capsys.readouterr().out) == table_rows(text)
    assert main(["paper", "--out", str(tmp_path), "--seed", "1"]) == 0
    other = table_rows(capsys.readouterr().out)
    assert other != table_rows(text)                       # the noise (mean |u|) differs
    # the designs do not: settling, KL rate, rounds, rho
    assert [r[:3] + r[4:] for r in other] == [r[:3] + r[4:] for r in table_rows(text)]


def test_paper_nonlinear_model(tmp_path, capsys):
    assert main(["paper", "--out", str(tmp_path), "--model", "nonlinear", "--steps", "20"]) == 0
    assert "nonlinear lattice model" in capsys.readouterr().out
    assert_pngs(tmp_path, FIG1)


def test_python_dash_m_paper(tmp_path):
    env = dict(os.environ, MPLBACKEND="Agg")
    proc = subprocess.run([sys.executable, "-m", "fpd_control", "paper", "--out", str(tmp_path)],
                          capture_output=True, text=True, env=env, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "global FPD" in proc.stdout and "distributed FPD" in proc.stdout
    assert_pngs(tmp_path, FIG1)


def test_console_script_is_registered():
    (ep,) = [e for e in importlib.metadata.entry_points(group="console_scripts")
             if e.name == "fpd-control"]
    assert ep.value == "fpd_control.cli:main"


# ---------------------------------------------------------------------------------------------
# lattice


def test_lattice_small(tmp_path, capsys):
    code = main(["lattice", "--nodes", "30", "--steps", "45", "--out", str(tmp_path),
                 "--seed", "3"])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    assert "DistributedFPD rounds" in captured.err            # the progress bar
    out = captured.out
    for key in ("message-passing rounds", "spectral radius", "KL rate", "design time",
                "final max |z - z*|"):
        assert key in out
    assert "captured (max |z - z*| < 0.3 over the last 10 steps)" in out
    assert out.rstrip().splitlines()[-2].split()[-1] == "yes"
    assert_pngs(tmp_path, ["spacetime.png", "convergence.png"])


def test_lattice_heterogeneous_with_capture_radius(tmp_path, capsys):
    code = main(["lattice", "--nodes", "20", "--a-range", "3.8:3.95", "--steps", "30",
                 "--capture-radius", "0.5", "--saturation", "0", "--no-progress",
                 "--out", str(tmp_path)])
    captured = capsys.readouterr()
    assert code == 0 and captured.err == ""
    assert "a ~ U(3.8, 3.95) per site" in captured.out


def test_lattice_unstable_design_exits_1(tmp_path, capsys, monkeypatch):
    summary = {"converged": False, "spectral_radius": 1.3}
    monkeypatch.setattr(cli, "run_lattice", lambda *a, **k: summary)
    assert main(["lattice", "--nodes", "12", "--block", "3", "--out", str(tmp_path)]) == 1
    assert "did not give a stable global loop" in capsys.readouterr().err


# ---------------------------------------------------------------------------------------------
# errors: exit code 2, a message, no traceback


@pytest.mark.parametrize("argv, message", [
    ([], "required"),
    (["bogus"], "invalid choice"),
    (["lattice"], "--nodes"),
    (["lattice", "--nodes", "x"], "expected an integer"),
    (["lattice", "--nodes", "2"], "expected an integer >= 3"),
    (["lattice", "--nodes", "10", "--a", "3", "--a-range", "3:4"], "not allowed with"),
    (["lattice", "--nodes", "10", "--a-range", "4:3"], "LO < HI"),
    (["lattice", "--nodes", "10", "--a-range", "3"], "LO:HI"),
    (["lattice", "--nodes", "10", "--a-range=-1:1"], "a = 0"),
    (["lattice", "--nodes", "10", "--a", "0"], "non-zero"),
    (["lattice", "--nodes", "10", "--eps", "nan"], "finite"),
    (["lattice", "--nodes", "10", "--noise", "0"], "positive"),
    (["lattice", "--nodes", "10", "--saturation", "-1"], ">= 0"),
    (["lattice", "--nodes", "10", "--block", "11"], "--block must be at most"),
    (["lattice", "--nodes", "20", "--a-range", "0.1:2.5", "--eps", "0.4"], "no fixed point"),
    (["paper", "--seed", "-1"], ">= 0"),
    (["paper", "--steps", "0"], ">= 1"),
    (["paper", "--model", "cubic"], "invalid choice"),
    (["paper", "--steps", "10000000000000"], "too large to simulate"),
    (["lattice", "--nodes", "10", "--steps", "10000000000000"], "too large to simulate"),
    (["lattice", "--nodes", "1000000000000"], "too large to simulate"),
])
def test_bad_arguments_exit_2(argv, message, tmp_path, capsys):
    if argv[:1] == ["lattice"] and "--nodes" in argv:
        argv = argv + ["--out", str(tmp_path), "--no-progress"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "error" in err and message in err and "Traceback" not in err


def test_library_errors_are_reported_not_raised(monkeypatch, capsys):
    def fail(**kwargs):
        raise fpd.FPDValueError("Sigma must be positive definite")

    monkeypatch.setattr(cli, "run_paper", fail)
    assert main(["paper"]) == 2
    assert capsys.readouterr().err == "fpd-control paper: error: Sigma must be positive definite\n"


def test_unwritable_output_exits_1(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    assert main(["paper", "--out", str(blocker / "sub")]) == 1
    assert "error" in capsys.readouterr().err


def test_help_exits_0(capsys):
    assert main(["lattice", "--help"]) == 0
    assert "--a-range LO:HI" in capsys.readouterr().out
