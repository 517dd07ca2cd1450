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
    "fig1e_same-actuators_states.png",
    "fig1f_same-actuators_inputs.png",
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
    words = " ".join(text.split())
    # no noisy run stays within 2 % of x0: the runs' settling uses the noise band
    assert "settling of the 100 noisy runs into max|x| <" in words
    assert "0 of the runs of the designs stay within 2 % of x0" in words
    assert "The paper prints none of these numbers" in " ".join(text.split())


@pytest.mark.slow
def test_paper_png_is_300_dpi_by_default(paper_run):
    _, out, _ = paper_run
    assert png_size(out / "fig1.png") == (3000, 2580)  # 10 x 8.6 in at 300 dpi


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


def _panels(fig):
    """The six response panels of Fig. 1 as a (2, 3) array (rows: states, inputs; columns:
    global, distributed, like for like) and the settling panel (g)."""
    titles = {ax: ax.get_title() or ax.get_title(loc="left") for ax in fig.axes}
    by_letter = {t[1]: ax for ax, t in titles.items() if t[:1] == "(" and t[2:3] == ")"}
    grid = np.array([[by_letter[c] for c in "ace"], [by_letter[c] for c in "bdf"]])
    return grid, by_letter["g"]


def _signal_lines(ax):
    return [line for line in ax.get_lines() if line.get_label().startswith("$")]


@pytest.mark.slow
def test_paper_figure_shows_the_table(paper_result):
    grid, _ = _panels(paper_result.figure)
    # shared y-limits per row: the three designs comparable by eye
    for row in grid:
        assert row[0].get_ylim() == row[1].get_ylim() == row[2].get_ylim()
    # the actuators are in the titles, the like-for-like design drawn beside the others
    assert "pins at nodes 1 and 5" in grid[0, 0].get_title()
    assert "[1,1,1]' on nodes 1-3 and 3-5" in grid[0, 1].get_title()
    assert "like for like" in grid[0, 2].get_title()
    # bold noise-free responses over Monte-Carlo bands
    for ax in grid.ravel():
        lines = _signal_lines(ax)
        assert lines and all(line.get_linewidth() > 2 for line in lines)
        assert len(ax.collections) >= len(lines)
    # the table's settling steps are marked: noise-free and the runs' median
    for ax, row in zip(grid[0], paper_result.rows, strict=True):
        marks = [line for line in ax.get_lines() if line.get_label().startswith("settled")]
        assert [m.get_label() for m in marks] == [
            f"settled, runs: {row['settling_runs'][1]}",
            f"settled, noise-free: {row['settling']}",
        ]
        assert marks[1].get_xdata()[0] == row["settling"]


@pytest.mark.slow
def test_paper_legends_list_the_visibly_distinct_lines(paper_result):
    # by the mirror symmetry x1 = x5, x2 = x4, u1 = u2: three state lines, one input line,
    # each named with the signals it stands for; no two drawn lines coincide
    grid, _ = _panels(paper_result.figure)
    for row, expected in ((0, ["$x_1 = x_5$", "$x_2 = x_4$", "$x_3$"]), (1, ["$u_1 = u_2$"])):
        for ax in grid[row]:
            lines = _signal_lines(ax)
            assert [line.get_label() for line in lines] == expected
            legend = [t.get_text() for t in ax.get_legend().get_texts()]
            labelled = [ln.get_label() for ln in ax.get_lines() if ln.get_label()[0] != "_"]
            assert legend == labelled  # and every labelled line is in the legend
            for i, a in enumerate(lines):
                for b in lines[i + 1 :]:
                    assert np.max(np.abs(a.get_ydata() - b.get_ydata())) > 1e-2


@pytest.mark.slow
def test_paper_settling_of_the_runs(paper_result):
    grid, g = _panels(paper_result.figure)
    for ax, row in zip(grid[0], paper_result.rows, strict=True):
        lo, med, hi = row["settling_runs"]
        assert lo is not None and lo <= med <= hi  # 5 % <= median <= 95 %
        # the noisy runs settle (into the noise band) before the noise-free response
        # settles into 2 % of x0
        assert med <= row["settling"]
        # the shaded 5-95 % range of the runs
        spans = [p for p in ax.patches if p.get_x() == lo]
        assert len(spans) == 1 and spans[0].get_width() == hi - lo
    # panel (g): one error bar (median, 5-95 %) and one noise-free marker per design
    bars = [c for c in g.containers]
    assert len(bars) == 3
    meds = sorted(float(b.lines[0].get_xdata()[0]) for b in bars)
    assert meds == sorted(float(r["settling_runs"][1]) for r in paper_result.rows)


@pytest.mark.slow
def test_paper_figure_has_no_text_over_other_text(paper_result):
    # titles, axis labels, legends, tick labels and the suptitle of all panels: drawn boxes
    # pairwise apart
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    fig = paper_result.figure
    FigureCanvasAgg(fig)
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    boxes = [(fig.get_suptitle(), fig._suptitle.get_window_extent(renderer))]
    for ax in fig.axes:
        parts = [ax.title, ax._left_title, ax.xaxis.label, ax.yaxis.label]
        for labels, (lo, hi), k in (
            (ax.get_xticklabels(), sorted(ax.get_xlim()), 0),
            (ax.get_yticklabels(), sorted(ax.get_ylim()), 1),
        ):  # the tick labels drawn: those within the view
            parts += [t for t in labels if t.get_visible() and lo <= t.get_position()[k] <= hi]
        for text in parts:
            if text.get_text():
                boxes.append((text.get_text(), text.get_window_extent(renderer)))
        if ax.get_legend() is not None:
            boxes.append(("legend", ax.get_legend().get_window_extent(renderer)))
    assert len(boxes) > 40
    for i, (a, box_a) in enumerate(boxes):
        for b, box_b in boxes[i + 1 :]:
            assert not box_a.overlaps(box_b), (a, b)


def test_settling_summary_quantiles():
    from fpd_control.cli.paper_figure import settling_summary

    steps = np.r_[np.arange(100.0), np.nan]  # one run never settles
    lo, med, hi = settling_summary(steps)
    assert (lo, med, hi) == (5, 50, 95)
    assert settling_summary(np.r_[np.ones(10), np.full(90, np.nan)]) == (1, None, None)


def test_distinct_groups():
    from fpd_control.cli.paper_figure import distinct_groups

    t = np.arange(10.0)
    Y = np.array([np.sin(t), np.cos(t), np.sin(t) + 1e-6, np.cos(t), 2 * np.sin(t)])
    assert distinct_groups(Y) == [[0, 2], [1, 3], [4]]
    Y[2] += 0.1  # visibly apart
    assert distinct_groups(Y) == [[0], [1, 3], [2], [4]]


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
    assert png_size(png) == (400, 344)  # 10 x 8.6 in at 40 dpi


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
    words = " ".join(text.split())
    assert "controller covariance: Gamma (as the paper writes it)" in words
    # with Gamma the noise band of the runs is wider than x0: no settling to report
    assert "settling of the noisy runs: not defined" in words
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
        (dict(dpi=0), "dpi must be an integer >= 10"),
        (dict(dpi=5), r"dpi must be an integer >= 10 \(at lower resolutions the text"),
        (dict(dpi=72.0), "dpi must be an integer >= 10"),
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
        (["lattice", "--nodes", "10", "--dpi", "0"], "at least 10 dpi"),
        (["lattice", "--nodes", "10", "--dpi", "1"], "at least 10 dpi (below, the text"),
        (["paper", "--dpi", "1"], "expected a resolution of at least 10 dpi"),
        (["paper", "--dpi", "6"], "got 6"),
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


def test_run_lattice_refuses_a_tiny_dpi_before_it_computes(tmp_path):
    """A resolution at which matplotlib's font renderer fails (a raw RuntimeError at the end
    of the run) is refused before the design."""
    with pytest.raises(fpd.FPDArgumentError, match="dpi must be an integer >= 10"):
        cli.run_lattice(6, steps=6, out=str(tmp_path), progress=False, dpi=3)
    assert not os.listdir(tmp_path)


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
