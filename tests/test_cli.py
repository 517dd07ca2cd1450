"""The command line: ``paper`` (Fig. 1) and ``lattice`` end to end, and its error handling."""

import importlib.metadata
import os
import pathlib
import re
import subprocess
import sys

import numpy as np
import pytest

import fpd_control as fpd
from fpd_control import cli
from fpd_control.cli import main

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
FIG1 = [
    "fig1a_global_states.png",
    "fig1b_global_inputs.png",
    "fig1c_distributed_states.png",
    "fig1d_distributed_inputs.png",
    "fig1.png",
]
LATTICE_30 = "lattice_N30_a3.9_eps0.33_block2_seed3"


def assert_pngs(folder, names):
    for name in names:
        path = pathlib.Path(folder) / name
        assert path.is_file(), f"{name} not written"
        data = path.read_bytes()
        assert data.startswith(PNG_MAGIC) and len(data) > 10_000, name


def png_size(path):
    """(width, height) in pixels from the PNG header."""
    data = pathlib.Path(path).read_bytes()[16:24]
    return int.from_bytes(data[:4], "big"), int.from_bytes(data[4:], "big")


def table_cells(out):
    """Cells of the three design rows of the paper table: design, settling, KL rate, KL with
    Gamma, mean |u|, rounds, design time, rho."""
    rows = [
        re.split(r"\s{2,}", line.strip())
        for line in out.splitlines()
        if line.startswith(("global FPD", "distributed FPD"))
    ]
    assert len(rows) == 3 and all(len(r) == 8 for r in rows), out
    return rows


def table_rows(out):
    """The table without the (timing) design-time column."""
    return [r[:6] + r[7:] for r in table_cells(out)]


@pytest.fixture(scope="module")
def paper_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("paper")
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = main(["paper", "--out", str(out), "--runs", "100"])
    return code, out, buf.getvalue()


@pytest.fixture(scope="module")
def paper_result(tmp_path_factory):
    import io

    return cli.run_paper(
        out=str(tmp_path_factory.mktemp("paper_result")), runs=50, dpi=40, stream=io.StringIO()
    )


# ---------------------------------------------------------------------------------------------
# paper


@pytest.mark.slow
def test_paper_writes_fig1(paper_run):
    code, out, text = paper_run
    assert code == 0
    assert_pngs(out, FIG1)
    assert "settling: first step after which the noise-free response" in text
    assert "The paper prints none of these numbers" in " ".join(text.split())


@pytest.mark.slow
def test_paper_png_is_300_dpi_by_default(paper_run):
    _, out, _ = paper_run
    assert png_size(out / "fig1.png") == (3750, 2340)  # 12.5 x 7.8 in at 300 dpi


@pytest.mark.slow
def test_paper_table_has_the_designs(paper_run):
    _, _, text = paper_run
    glob, dist, same = table_cells(text)
    # global pinning design (pins 1, 5; Gamma = 0.1 I): settling step of its noise-free
    # response (2 % of x0), KL rate, no message passing, rho(A - BK) of the gain of
    # eqs (22)-(23) for the paper's example data
    assert glob[0] == "global FPD, pins 1, 5"
    assert (glob[1], glob[2], glob[5], glob[7]) == ("14", "5.7640", "—", "0.7179")
    # distributed (paper §IV-C): converges in a few rounds to rho(A_cl) = 0.5654
    assert (dist[0], dist[1], dist[2], dist[7]) == ("distributed FPD", "6", "6.2384", "0.5654")
    assert 3 <= int(dist[5]) <= 15
    # like for like: the global design with the distributed design's actuators is optimal
    # over all linear Gaussian controllers with those actuators, so its KL rate is lower
    assert same[0] == "global FPD, distributed's actuators"
    assert float(same[2]) < float(dist[2])
    # the optimal controller covariance has a lower KL rate than Gamma, for every design
    for row in (glob, dist, same):
        assert float(row[2]) < float(row[3])
    for row in (glob, dist, same):
        assert 0.0 < float(row[4]) < 0.2  # mean |u|
    words = " ".join(text.split())
    assert "pins at nodes 1 and 5" in words and "[1,1,1]' on nodes 1-3 and 3-5" in words


@pytest.mark.slow
def test_paper_kl_rates_are_the_librarys(paper_result):
    # the table's numbers are those of the library calls, not copies
    A = fpd.cml_jacobian(5, 3.0, 0.33)
    B = fpd.pinning_matrix(5, [0, 4])
    Sigma, Gamma = 1e-3 * np.eye(5), 0.1 * np.eye(2)
    design = fpd.fpd_design(A, B, Sigma=Sigma, Gamma=Gamma)
    glob = paper_result.rows[0]
    assert glob["kl_rate"] == pytest.approx(design.kl_rate, rel=1e-12)
    assert glob["kl_rate_gamma"] == pytest.approx(
        fpd.kl_rate(A, B, design.K, Gamma, Sigma=Sigma, Gamma=Gamma), rel=1e-12
    )
    assert glob["kl_rate_gamma"] > 10 * glob["kl_rate"]
    assert [r["settling"] for r in paper_result.rows] == [14, 6, 6]


@pytest.mark.slow
def test_paper_figure_shows_the_table(paper_result):
    fig = paper_result.figure
    (a, c), (b, d) = np.array(fig.axes[:4]).reshape(2, 2)  # the four panels, row by row
    # shared y-limits per row: global and distributed comparable by eye
    assert a.get_ylim() == c.get_ylim() and b.get_ylim() == d.get_ylim()
    # the actuators are in the titles
    assert "pins at nodes 1 and 5" in a.get_title() and "pins at nodes 1 and 5" in b.get_title()
    assert "[1,1,1]' on nodes 1-3 and 3-5" in c.get_title()
    # bold noise-free responses over Monte-Carlo bands
    lines = [line for line in a.get_lines() if line.get_label().startswith("$x")]
    assert len(lines) == 5 and all(line.get_linewidth() > 2 for line in lines)
    assert len(a.collections) >= 5
    # the table's settling steps are marked
    for ax, row in ((a, paper_result.rows[0]), (c, paper_result.rows[1])):
        marks = [line for line in ax.get_lines() if line.get_label().startswith("settled")]
        assert len(marks) == 1 and marks[0].get_xdata()[0] == row["settling"]
        assert marks[0].get_label() == f"settled at t = {row['settling']}"


@pytest.mark.slow
def test_paper_formats(tmp_path, capsys):
    assert (
        main(["paper", "--out", str(tmp_path), "--runs", "10", "--format", "pdf", "--dpi", "50"])
        == 0
    )
    assert (tmp_path / "fig1.pdf").read_bytes().startswith(b"%PDF")
    assert (
        main(["paper", "--out", str(tmp_path), "--runs", "10", "--format", "svg", "--dpi", "50"])
        == 0
    )
    assert b"<svg" in (tmp_path / "fig1c_distributed_states.svg").read_bytes()[:2000]
    capsys.readouterr()


@pytest.mark.slow
def test_paper_dpi(paper_result):
    png = [f for f in paper_result.files if f.endswith("fig1.png")][0]
    assert png_size(png) == (500, 312)  # 12.5 x 7.8 in at 40 dpi


@pytest.mark.slow
def test_paper_controller_noise_as_in_the_paper(paper_run, tmp_path, capsys):
    _, _, optimal = paper_run
    assert (
        main(
            [
                "paper",
                "--out",
                str(tmp_path),
                "--controller-noise",
                "paper",
                "--runs",
                "100",
                "--dpi",
                "40",
            ]
        )
        == 0
    )
    text = capsys.readouterr().out
    assert "controller covariance: Gamma (as the paper writes it)" in " ".join(text.split())
    for name in FIG1:
        assert (tmp_path / name.replace(".png", "_paper-noise.png")).is_file()
    opt_rows, paper_rows = table_cells(optimal), table_cells(text)
    for o, g in zip(opt_rows, paper_rows, strict=True):
        assert o[:4] == g[:4]  # designs and both KL rates unchanged
        assert float(g[4]) > 3 * float(o[4])  # Gamma spreads the inputs far more


@pytest.mark.slow
def test_paper_is_deterministic_for_a_seed(paper_run, tmp_path, capsys):
    _, _, text = paper_run
    fast = ["--runs", "100", "--dpi", "20"]
    assert main(["paper", "--out", str(tmp_path), "--seed", "0", *fast]) == 0
    assert table_rows(capsys.readouterr().out) == table_rows(text)
    assert main(["paper", "--out", str(tmp_path), "--seed", "1", *fast]) == 0
    other = table_rows(capsys.readouterr().out)
    assert other != table_rows(text)  # the noise (mean |u|) differs
    # the designs do not: settling, KL rates, rounds, rho
    assert [r[:4] + r[5:] for r in other] == [r[:4] + r[5:] for r in table_rows(text)]


@pytest.mark.slow
def test_paper_nonlinear_model(tmp_path, capsys):
    assert (
        main(
            [
                "paper",
                "--out",
                str(tmp_path),
                "--model",
                "nonlinear",
                "--steps",
                "20",
                "--runs",
                "20",
                "--dpi",
                "100",
            ]
        )
        == 0
    )
    assert "nonlinear lattice model" in capsys.readouterr().out
    assert_pngs(tmp_path, FIG1)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(model="cubic"), "model must be one of 'linear', 'nonlinear'"),
        (dict(controller_noise="ideal"), "controller_noise must be one of 'optimal', 'paper'"),
        (dict(fmt="jpg"), "fmt must be one of 'png', 'pdf', 'svg'"),
        (dict(runs=1), "runs must be an integer >= 2"),
        (dict(dpi=0), "dpi must be an integer >= 1"),
        (dict(steps=True), "steps must be an integer >= 1"),
    ],
)
def test_run_paper_validates(kwargs, match, tmp_path):
    with pytest.raises(fpd.FPDArgumentError, match=match):
        cli.run_paper(out=str(tmp_path), **kwargs)


@pytest.mark.slow
def test_python_dash_m_paper(tmp_path):
    env = dict(os.environ, MPLBACKEND="Agg")
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "fpd_control",
            "paper",
            "--out",
            str(tmp_path),
            "--runs",
            "20",
            "--dpi",
            "100",
        ],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    assert "global FPD" in proc.stdout and "distributed FPD" in proc.stdout
    assert_pngs(tmp_path, FIG1)


def test_console_script_is_registered():
    (ep,) = [
        e
        for e in importlib.metadata.entry_points(group="console_scripts")
        if e.name == "fpd-control"
    ]
    assert ep.value == "fpd_control.cli:main"


# ---------------------------------------------------------------------------------------------
# lattice


@pytest.mark.slow
def test_lattice_small(tmp_path, capsys):
    code = main(
        ["lattice", "--nodes", "30", "--steps", "45", "--out", str(tmp_path), "--seed", "3"]
    )
    captured = capsys.readouterr()
    assert code == 0, captured.err
    assert "DistributedFPD rounds" in captured.err  # the progress bar
    out = captured.out
    for key in (
        "message-passing rounds",
        "spectral radius",
        "KL rate",
        "design time",
        "final max |z - z*|",
    ):
        assert key in out
    assert "captured (max |z - z*| < 0.3 over the last 10 steps)" in out
    assert out.rstrip().splitlines()[-2].split()[-1] == "yes"
    names = [f"{LATTICE_30}_spacetime.png", f"{LATTICE_30}_convergence.png"]
    assert_pngs(tmp_path, names)
    assert f"wrote {tmp_path / names[0]}, {tmp_path / names[1]}" in out


@pytest.mark.slow
def test_lattice_runs_do_not_overwrite_each_other(tmp_path, capsys):
    for args in (["--a", "3.8"], ["--a-range", "3.7:3.9"]):
        assert (
            main(
                [
                    "lattice",
                    "--nodes",
                    "12",
                    "--steps",
                    "12",
                    "--no-progress",
                    "--out",
                    str(tmp_path),
                    "--format",
                    "svg",
                    *args,
                ]
            )
            == 0
        )
    capsys.readouterr()
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "lattice_N12_a3.7-3.9_eps0.33_block2_seed0_convergence.svg",
        "lattice_N12_a3.7-3.9_eps0.33_block2_seed0_spacetime.svg",
        "lattice_N12_a3.8_eps0.33_block2_seed0_convergence.svg",
        "lattice_N12_a3.8_eps0.33_block2_seed0_spacetime.svg",
    ]


@pytest.mark.slow
def test_lattice_figures_show_deviation_on_a_centred_scale(tmp_path):
    import io

    from matplotlib.colors import SymLogNorm

    summary = cli.run_lattice(
        30, steps=45, seed=3, out=str(tmp_path), progress=False, stream=io.StringIO(), dpi=50
    )
    spacetime, convergence = summary["figures"]
    ax = spacetime.axes[0]
    (im,) = ax.images
    # the deviation z - z*, on a symmetric-log scale centred at zero
    assert isinstance(im.norm, SymLogNorm) and im.norm.vmin == -im.norm.vmax
    x = np.asarray(im.get_array())
    assert x.shape == (30, 46)
    before, after = np.abs(x[:, 5:15]).max(), np.abs(x[:, -10:]).max()
    assert before > 0.4 and after < 0.1  # chaos, then the controlled residual
    assert im.norm(after) - im.norm(0.0) > 0.2  # the residual is visibly coloured
    assert ax.get_legend() is None  # "control on" is labelled above
    # residual and spectral radius in two panels, one per quantity
    top, bottom = convergence.axes
    assert top.get_yscale() == "log" and bottom.get_ylabel() == "spectral radius ρ"


@pytest.mark.slow
def test_lattice_heterogeneous_with_capture_radius(tmp_path, capsys):
    code = main(
        [
            "lattice",
            "--nodes",
            "20",
            "--a-range",
            "3.8:3.95",
            "--steps",
            "30",
            "--capture-radius",
            "0.5",
            "--saturation",
            "0",
            "--no-progress",
            "--out",
            str(tmp_path),
        ]
    )
    captured = capsys.readouterr()
    assert code == 0 and captured.err == ""
    assert "a ~ U(3.8, 3.95) per site" in captured.out


@pytest.mark.slow
def test_lattice_unstable_design_exits_1(tmp_path, capsys):
    """One symmetric actuator per block of 3 on a ring of 10 blocks: the local designs
    converge, the global loop is not stable; the summary is printed and the exit code is 1."""
    assert (
        main(
            [
                "lattice",
                "--nodes",
                "30",
                "--block",
                "3",
                "--steps",
                "30",
                "--no-progress",
                "--out",
                str(tmp_path),
            ]
        )
        == 1
    )
    captured = capsys.readouterr()
    assert "NOT CERTIFIED STABLE" in captured.out
    assert "did not give a stable global loop" in captured.err


# ---------------------------------------------------------------------------------------------
# errors: exit code 2, a message, no traceback


@pytest.mark.parametrize(
    "argv, message",
    [
        ([], "required"),
        (["bogus"], "invalid choice"),
        (["lattice"], "--nodes"),
        (["lattice", "--nodes", "x"], "expected an integer"),
        (["lattice", "--nodes", "2"], "expected an integer >= 3"),
        (["lattice", "--nodes", "10", "--a", "3", "--a-range", "3:4"], "not allowed with"),
        (["lattice", "--nodes", "10", "--a-range", "4:3"], "LO < HI"),
        (["lattice", "--nodes", "10", "--a-range", "3"], "LO:HI"),
        (["lattice", "--nodes", "10", "--a-range=-1:1"], "a must be in (0, 4], got -1"),
        (["lattice", "--nodes", "10", "--a", "0"], "a must be in (0, 4], got 0"),
        (["lattice", "--nodes", "10", "--a", "5"], "a must be in (0, 4], got 5: the logistic map"),
        (["lattice", "--nodes", "10", "--a", "4.0001"], "a must be in (0, 4]"),
        (["lattice", "--nodes", "10", "--a-range", "3.5:4.2"], "a must be in (0, 4], got 4.2"),
        (["lattice", "--nodes", "10", "--format", "gif"], "invalid choice"),
        (["lattice", "--nodes", "10", "--dpi", "0"], ">= 1"),
        (["paper", "--format", "jpg"], "invalid choice"),
        (["paper", "--controller-noise", "ideal"], "invalid choice"),
        (["paper", "--runs", "1"], ">= 2"),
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
    ],
)
def test_bad_arguments_exit_2(argv, message, tmp_path, capsys):
    if argv[:1] == ["lattice"] and "--nodes" in argv:
        argv = argv + ["--out", str(tmp_path), "--no-progress"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "error" in err and message in err and "Traceback" not in err


def test_library_errors_are_reported_not_raised(tmp_path, capsys):
    """An error of the library (here a numerically singular ideal covariance) is a message
    and exit code 2, not a traceback."""
    assert (
        main(
            [
                "lattice",
                "--nodes",
                "30",
                "--noise",
                "1e-320",
                "--steps",
                "30",
                "--no-progress",
                "--out",
                str(tmp_path),
            ]
        )
        == 2
    )
    err = capsys.readouterr().err
    assert err.startswith("fpd-control lattice: error: Sigma ") and "Traceback" not in err


def test_unwritable_output_exits_1(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    assert main(["paper", "--out", str(blocker / "sub")]) == 1
    assert "error" in capsys.readouterr().err


def test_help_exits_0(capsys):
    assert main(["lattice", "--help"]) == 0
    assert "--a-range LO:HI" in capsys.readouterr().out


def test_the_lattice_summary_says_when_stability_is_estimated_not_proved():
    from fpd_control.cli.lattice import _verdict_note
    from fpd_control.numerics.stability import StabilityCertificate

    proved = StabilityCertificate(0.9, 0.95, 1e-12, "arpack+norm")
    estimated = StabilityCertificate(0.9, np.inf, 1e-12, "arpack")
    unstable = StabilityCertificate(1.2, np.inf, 1e-12, "arpack")
    assert _verdict_note(proved) == ""
    assert _verdict_note(estimated) == " (estimated stable, not proved)"
    assert _verdict_note(unstable) == " (NOT CERTIFIED STABLE)"
