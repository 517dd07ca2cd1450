"""fpd_control.plotting: figures with the expected axes and artists (Agg backend)."""

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

import fpd_control as fpd  # noqa: E402
from fpd_control.plotting import (  # noqa: E402
    plot_convergence,
    plot_spacetime,
    plot_trajectories,
)


@pytest.fixture(autouse=True)
def no_show_and_close(monkeypatch):
    def show(*args, **kwargs):
        raise AssertionError("plotting functions must never call plt.show()")

    monkeypatch.setattr(plt, "show", show)
    yield
    plt.close("all")


def data_lines(ax):
    return [line for line in ax.get_lines() if not line.get_label().startswith("_")]


def outside_right(fig, ax, legend):
    """The legend's box lies to the right of the axes' data area."""
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    return legend.get_window_extent(renderer).x0 >= ax.get_window_extent(renderer).x1 - 1e-6


# ---------------------------------------------------------------------------------------------
# trajectories (time last: (n, T))


def test_trajectories_states_and_inputs():
    t = np.arange(11)
    X = 0.25 * 0.5**t * np.ones((5, 1))  # (5, 11)
    U = np.ones((2, 10))
    fig = plot_trajectories(t, X, U, title="(a) states")
    assert isinstance(fig, Figure)
    top, bottom = fig.axes
    assert len(data_lines(top)) == 5 and len(data_lines(bottom)) == 2
    np.testing.assert_array_equal(data_lines(top)[2].get_ydata(), X[2])
    np.testing.assert_array_equal(data_lines(bottom)[0].get_xdata(), t[:10])
    assert top.get_title() == "(a) states"
    assert [t.get_text() for t in top.get_legend().get_texts()] == [f"x{k}" for k in range(5)]
    assert bottom.get_xlabel() == "time step t"
    assert outside_right(fig, top, top.get_legend())
    assert not top.collections  # no band without runs


def test_trajectories_band_of_runs():
    t = np.arange(6)
    mean = np.vstack([np.linspace(1, 0, 6), np.zeros(6)])
    runs = mean + np.random.default_rng(0).normal(0, 0.1, (200, 2, 6))
    fig = plot_trajectories(t, mean, state_runs=runs, band=(10, 90))
    (ax,) = fig.axes
    assert len(ax.collections) == 2  # one band per state
    lines = data_lines(ax)
    assert all(line.get_linewidth() > 2 for line in lines)  # the response drawn bold
    assert all(line.get_zorder() > c.get_zorder() for line in lines for c in ax.collections)
    # the shaded band spans the 10th to 90th percentile of the runs at every time point
    verts = ax.collections[0].get_paths()[0].vertices
    lo, hi = np.percentile(runs[:, 0], [10, 90], axis=0)
    for k in range(6):
        ys = verts[np.isclose(verts[:, 0], k), 1]
        assert np.isclose(ys.min(), lo[k]) and np.isclose(ys.max(), hi[k])


def test_trajectories_input_band():
    t = np.arange(5)
    fig = plot_trajectories(
        t,
        np.zeros((1, 5)),
        np.zeros((1, 4)),
        input_runs=np.random.default_rng(1).normal(size=(20, 1, 4)),
    )
    top, bottom = fig.axes
    assert not top.collections and len(bottom.collections) == 1


def test_trajectories_into_given_axes_and_labels():
    fig, ax = plt.subplots()
    out = plot_trajectories(
        np.arange(4), np.arange(4.0), ax=ax, state_labels=["z"], state_ylabel="value"
    )
    assert out is fig and len(fig.axes) == 1
    assert ax.get_ylabel() == "value"
    assert ax.get_legend().get_texts()[0].get_text() == "z"
    fig2, axes = plt.subplots(2, 1)
    assert plot_trajectories(np.arange(3), np.zeros((2, 3)), np.zeros((1, 3)), ax=axes) is fig2
    assert len(data_lines(axes[1])) == 1


def test_trajectories_many_series_no_legend():
    fig = plot_trajectories(np.arange(5), np.zeros((30, 5)))
    assert fig.axes[0].get_legend() is None and len(data_lines(fig.axes[0])) == 30


@pytest.mark.parametrize(
    "kwargs, exc, match",
    [
        (dict(states=np.zeros((2, 4))), fpd.FPDDimensionError, "5 columns"),
        (dict(states=np.zeros((5, 2))), fpd.FPDDimensionError, r"time last\), got shape \(5, 2\)"),
        (dict(inputs=np.zeros((1, 3))), fpd.FPDDimensionError, "inputs must have 5 or 4 columns"),
        (dict(states=np.zeros((2, 2, 5))), fpd.FPDDimensionError, r"\(T,\) or \(k, T\)"),
        (dict(states=[["a"] * 5] * 2), fpd.FPDArgumentError, "real numbers"),
        (dict(state_labels=["a"]), fpd.FPDDimensionError, "state_labels must have 2"),
        (dict(ax="axes"), fpd.FPDArgumentError, "ax must be"),
        (dict(ax=[[object()], [object(), object()]]), fpd.FPDArgumentError, "ax must be an Axes"),
        (dict(t="abc"), fpd.FPDArgumentError, "t must be a 1-D array of real time points"),
        (dict(t=[str(k) for k in range(5)]), fpd.FPDArgumentError, "t must be .*real time points"),
        (dict(t=None), fpd.FPDArgumentError, "t must be .* got None"),
        (dict(t=[0.0, 1.0, np.nan, 3.0, 4.0]), fpd.FPDValueError, "t must be finite"),
        (dict(state_labels=5), fpd.FPDArgumentError, "state_labels must be a sequence of 2 str"),
        (dict(state_labels="ab"), fpd.FPDArgumentError, "state_labels .* single string 'ab'"),
        (
            dict(inputs=np.zeros((1, 4)), input_labels=5),
            fpd.FPDArgumentError,
            "input_labels must be a sequence of 1 str",
        ),
        (
            dict(states=[["1"] * 5, ["2"] * 5]),
            fpd.FPDArgumentError,
            "states must be .*real numbers",
        ),
        (dict(states=None), fpd.FPDArgumentError, "states must be an array of real numbers"),
        (dict(states=[[0.0] * 5, [0.0] * 4]), fpd.FPDArgumentError, "states must be an array"),
        (
            dict(state_runs=np.zeros((3, 2, 4))),
            fpd.FPDDimensionError,
            r"state_runs must be \(n_runs, 2, 5\)",
        ),
        (dict(state_runs=np.zeros((1, 2, 5))), fpd.FPDValueError, "at least 2 runs"),
        (dict(state_runs="x"), fpd.FPDArgumentError, "state_runs must be"),
        (dict(input_runs=np.zeros((3, 1, 4))), fpd.FPDArgumentError, "input_runs needs inputs"),
        (
            dict(inputs=np.zeros((1, 4)), input_runs=np.zeros((3, 2, 4))),
            fpd.FPDDimensionError,
            r"input_runs must be \(n_runs, 1, 4\)",
        ),
        (dict(band=(95, 5)), fpd.FPDValueError, "0 <= lo < hi <= 100"),
        (dict(band=(0, 101)), fpd.FPDValueError, "0 <= lo < hi <= 100"),
        (dict(band=5), fpd.FPDArgumentError, "band must be two percentiles"),
    ],
)
def test_trajectories_errors(kwargs, exc, match):
    args = dict(t=np.arange(5), states=np.zeros((2, 5)))
    args.update(kwargs)
    with pytest.raises(exc, match=match):
        plot_trajectories(args.pop("t"), args.pop("states"), **args)


def test_trajectories_with_inputs_need_two_axes():
    _, ax = plt.subplots()
    with pytest.raises(fpd.FPDArgumentError, match="2 Axes"):
        plot_trajectories(np.arange(3), np.zeros(3), np.zeros(3), ax=ax)


# ---------------------------------------------------------------------------------------------
# space-time (time last: (L, T))


def test_spacetime_image_colorbar_and_switch_line():
    z = np.random.default_rng(0).uniform(size=(12, 40))
    fig = plot_spacetime(z, t_on=20, title="chaos", vmin=0, vmax=1)
    ax = fig.axes[0]
    assert len(fig.axes) == 2  # image + colour bar
    (im,) = ax.images
    np.testing.assert_array_equal(im.get_array(), z)  # sites vertical, time across
    assert im.get_extent() == [-0.5, 39.5, -0.5, 11.5]
    assert im.get_clim() == (0, 1) and im.get_cmap().name == "viridis"
    vlines = [line for line in ax.get_lines() if line.get_label() == "control on"]
    assert len(vlines) == 1 and np.all(np.asarray(vlines[0].get_xdata()) == 20)
    # the label of the line sits above the axes, outside the image, and there is no legend
    (note,) = [t for t in ax.texts if t.get_text() == "control on"]
    assert note.xy == (20.0, 1.0) and ax.get_legend() is None
    assert ax.get_title() == "chaos" and ax.get_ylabel() == "site j"
    assert fig.axes[1].get_ylabel() == "z"


@pytest.mark.parametrize("font_size", [10.0, 16.0])
@pytest.mark.parametrize("t_on", [50, 120])
@pytest.mark.parametrize("figsize", [(10, 4.8), (9, 4.5), (6.4, 4.0)])
def test_spacetime_switch_on_label_clears_the_title(figsize, t_on, font_size):
    # the CLI's and the gallery's figures: a long title centred over the axes, the label at
    # the switch-on line; their drawn boxes must not overlap, with a gap of 3 points at least
    import matplotlib

    x = np.random.default_rng(1).uniform(-0.7, 0.7, size=(50, 150))
    title = "a = 3.9, eps = 0.33, N = 200: uncontrolled, then distributed FPD from t = 50"
    with matplotlib.rc_context({"font.size": font_size}):
        fig = plt.figure(figsize=figsize, layout="constrained", dpi=100)
        plot_spacetime(x, ax=fig.add_subplot(), t_on=t_on, norm="symlog", title=title)
        fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    ax = fig.axes[0]
    (note,) = [t for t in ax.texts if t.get_text() == "control on"]
    label, head = note.get_window_extent(renderer), ax.title.get_window_extent(renderer)
    frame = ax.get_window_extent(renderer)
    assert label.y0 >= frame.y1  # above the image
    assert not label.overlaps(head)
    assert head.y0 - label.y1 >= 3 * fig.dpi / 72  # the gap, in pixels
    assert frame.x0 <= label.x0 and label.x1 <= frame.x1  # within the axes' width
    plt.close(fig)


def test_spacetime_symlog_shows_chaos_and_residual():
    # chaos (|x| ~ 0.7) before t = 50, a controlled residual (|x| ~ 0.05) after it
    rng = np.random.default_rng(0)
    x = np.hstack([rng.uniform(-0.7, 0.7, (30, 50)), rng.uniform(-0.05, 0.05, (30, 50))])
    x[0, 60], x[1, 60], x[2, 10] = 0.05, -0.05, 0.7
    fig = plot_spacetime(x, t_on=50, norm="symlog", label="z - z*")
    im = fig.axes[0].images[0]
    assert im.get_cmap().name == "RdBu_r"  # diverging, white at zero
    norm = im.norm
    assert np.isclose(norm.vmin, -norm.vmax) and np.isclose(norm(0.0), 0.5)
    assert np.isclose(norm.vmax, np.max(np.abs(x)))
    # the residual is far from the zero colour, and the chaos further still
    assert norm(0.05) > 0.75 and norm(-0.05) < 0.25 and norm(0.7) > norm(0.05) + 0.1
    linear = plot_spacetime(x + 0.74, vmin=0, vmax=1).axes[0].images[0].norm
    assert abs(linear(0.79) - linear(0.74)) < 0.06  # what 0-1 z scales showed


def test_spacetime_centered_and_explicit_norms():
    import matplotlib.colors as mcolors

    x = np.array([[-0.2, 0.1], [0.05, 0.0]])
    im = plot_spacetime(x, norm="centered").axes[0].images[0]
    assert (im.norm.vmin, im.norm.vmax) == (-0.2, 0.2)
    im = plot_spacetime(x, norm="symlog", vmax=1.0, linthresh=0.1).axes[0].images[0]
    assert im.norm.vmax == 1.0 and im.norm.linthresh == 0.1
    im = plot_spacetime(x, norm="centered", vmin=-0.5).axes[0].images[0]
    assert im.norm.vmax == 0.5
    own = mcolors.TwoSlopeNorm(0.0, -1.0, 2.0)
    assert plot_spacetime(x, norm=own).axes[0].images[0].norm is own
    assert plot_spacetime(np.zeros((2, 2)), norm="symlog").axes[0].images[0].norm.vmax == 1.0


def test_spacetime_accepts_colormap_objects_and_one_sided_limits():
    z = np.linspace(0.0, 1.0, 12).reshape(3, 4)
    fig = plot_spacetime(z, cmap=matplotlib.colormaps["magma"], vmin=0.5, colorbar=False)
    im = fig.axes[0].images[0]
    assert im.get_cmap().name == "magma" and im.get_clim() == (0.5, 1.0)
    assert plot_spacetime(z, cmap=None).axes[0].images[0].get_clim() == (0.0, 1.0)


def test_spacetime_time_axis_no_colorbar_and_nan():
    z = np.ones((3, 5))
    z[1, 2] = np.nan
    fig, ax = plt.subplots()
    out = plot_spacetime(z, t=np.arange(10, 20, 2), ax=ax, colorbar=False)
    assert out is fig and len(fig.axes) == 1 and not ax.get_lines()
    assert ax.images[0].get_extent() == [9.0, 19.0, -0.5, 2.5]


@pytest.mark.parametrize(
    "kwargs, exc, match",
    [
        (dict(z=np.zeros(5)), fpd.FPDDimensionError, r"\(L, T\)"),
        (dict(z=np.zeros((3, 0))), fpd.FPDDimensionError, "non-empty"),
        (dict(z=[["x"]]), fpd.FPDArgumentError, "real numbers"),
        (dict(t=np.arange(3)), fpd.FPDDimensionError, "t must have 4"),
        (dict(t_on="now"), fpd.FPDArgumentError, "t_on"),
        (dict(t_on=np.nan), fpd.FPDValueError, "t_on must be finite"),
        (dict(t="abcd"), fpd.FPDArgumentError, "t must be a 1-D array of real time points"),
        (dict(t=[0.0, np.nan, 2.0, 3.0]), fpd.FPDValueError, "t must be finite"),
        (dict(z=None), fpd.FPDArgumentError, "z must be an .* got None"),
        (dict(z=[["1", "2"], ["3", "4"]]), fpd.FPDArgumentError, "z must be .*real numbers"),
        (dict(z=[[1.0, 2.0], [3.0]]), fpd.FPDArgumentError, "z must be .*real numbers"),
        (dict(cmap="nonexistent"), fpd.FPDArgumentError, "cmap must be a matplotlib colour map"),
        (dict(cmap=5), fpd.FPDArgumentError, "cmap must be .* got 5"),
        (dict(vmin="x"), fpd.FPDArgumentError, "vmin must be None or a real number, got 'x'"),
        (dict(vmax=[1.0]), fpd.FPDArgumentError, "vmax must be None or a real number"),
        (dict(vmax=np.nan), fpd.FPDValueError, "vmax must be finite"),
        (dict(vmin=2.0, vmax=1.0), fpd.FPDValueError, "vmin must be <= vmax: vmin = 2 > vmax = 1"),
        (dict(vmin=2.0), fpd.FPDValueError, r"vmin = 2 > the data's maximum \(default vmax\) = 0"),
        (
            dict(norm="log"),
            fpd.FPDArgumentError,
            "norm must be one of 'linear', 'centered', 'symlog'",
        ),
        (dict(norm=3), fpd.FPDArgumentError, "norm must be one of"),
        (dict(linthresh=0.1), fpd.FPDArgumentError, "linthresh is only used with norm='symlog'"),
        (dict(norm="symlog", linthresh=2.0), fpd.FPDValueError, r"linthresh must be in \(0, vmax"),
        (dict(norm="symlog", linthresh="a"), fpd.FPDArgumentError, "linthresh must be None or"),
        (dict(norm="centered", vmin=-1.0, vmax=2.0), fpd.FPDValueError, "centred at 0"),
        (dict(norm="centered", vmax=-1.0), fpd.FPDValueError, "vmax must be positive"),
        (
            dict(norm=matplotlib.colors.Normalize(0, 1), vmax=2.0),
            fpd.FPDArgumentError,
            "must be None when norm is a matplotlib Normalize",
        ),
    ],
)
def test_spacetime_errors(kwargs, exc, match):
    args = dict(z=np.zeros((3, 4)))
    args.update(kwargs)
    with pytest.raises(exc, match=match):
        plot_spacetime(args.pop("z"), **args)


# ---------------------------------------------------------------------------------------------
# convergence


def test_convergence_dict():
    hist = {"residual": [1.0, 1e-2, 1e-5, 0.0], "spectral_radius": [1.2, 0.7, 0.65, 0.65]}
    fig = plot_convergence(hist, title="rounds")
    ax, bottom = fig.axes  # two panels, one x axis
    assert ax.get_yscale() == "log" and bottom.get_yscale() == "linear"
    assert ax.get_shared_x_axes().joined(ax, bottom)
    (res,) = data_lines(ax)
    np.testing.assert_array_equal(res.get_xdata(), [1, 2, 3, 4])
    np.testing.assert_array_equal(res.get_ydata()[:3], [1.0, 1e-2, 1e-5])
    assert np.isnan(res.get_ydata()[3])  # zero cannot be drawn on log
    rho, limit = data_lines(bottom)
    np.testing.assert_array_equal(rho.get_ydata(), hist["spectral_radius"])
    assert np.all(np.asarray(limit.get_ydata()) == 1.0)
    assert ax.get_title() == "rounds" and bottom.get_title(loc="left") == ""
    assert bottom.get_ylim()[0] == 0.0 and bottom.get_ylim()[1] > 1.2
    assert outside_right(fig, bottom, bottom.get_legend())


def test_convergence_rounds_without_rho():
    # large networks: only the last round's spectral radius is computed (nan before)
    hist = {"residual": [1.0, 0.1, 0.01], "spectral_radius": [np.nan, np.nan, 0.4]}
    fig = plot_convergence(hist)
    bottom = fig.axes[1]
    (rho, _) = data_lines(bottom)
    np.testing.assert_array_equal(rho.get_xdata(), [3])
    assert bottom.get_title(loc="left") == "ρ computed in 1 of 3 rounds"


def test_convergence_forms():
    list_of_dicts = [{"residual": 0.5, "spectral_radius": 0.9}, {"residual": 0.1}]
    fig = plot_convergence(list_of_dicts)
    assert len(fig.axes) == 2
    fig = plot_convergence([1.0, 0.1, 0.01])
    assert len(fig.axes) == 1 and len(data_lines(fig.axes[0])) == 1
    fig = plot_convergence(list_of_dicts, spectral_radius=False)
    assert len(fig.axes) == 1


def test_convergence_into_given_axes():
    hist = {"residual": [1.0, 0.1], "spectral_radius": [0.9, 0.8]}
    fig, axes = plt.subplots(2, 1)
    assert plot_convergence(hist, ax=axes) is fig
    _, ax = plt.subplots()
    with pytest.raises(fpd.FPDArgumentError, match="ax must be 2 Axes"):
        plot_convergence(hist, ax=ax)
    assert plot_convergence(hist, ax=ax, spectral_radius=False) is ax.figure


def test_convergence_of_a_fitted_distributed_design():
    A = fpd.cml_jacobian(5, 3.0, 0.33)
    subs = [
        fpd.Subsystem([0, 1, 2], np.ones((3, 1)), 0.1),
        fpd.Subsystem([2, 3, 4], np.ones((3, 1)), 0.1),
    ]
    dist = fpd.DistributedFPD(A, 1e-3, subs).fit(init="random", rng=0)
    fig = plot_convergence(dist)
    (res,) = data_lines(fig.axes[0])
    assert len(res.get_xdata()) == dist.n_iter_
    np.testing.assert_array_equal(res.get_ydata(), dist.history_["residual"])
    rho, _ = data_lines(fig.axes[1])
    assert rho.get_ydata()[-1] == pytest.approx(dist.spectral_radius())


@pytest.mark.parametrize(
    "history, exc, match",
    [
        ({"spectral_radius": [1.0]}, fpd.FPDArgumentError, "residual"),
        ({"residual": [1.0, 0.1], "spectral_radius": [1.0]}, fpd.FPDDimensionError, "2 residuals"),
        ({"residual": ["a"]}, fpd.FPDArgumentError, "numbers"),
        ({"residual": ["1", "2"]}, fpd.FPDArgumentError, r"history \(residuals\) must be numbers"),
        (
            {"residual": [1.0], "spectral_radius": ["1"]},
            fpd.FPDArgumentError,
            r"history \(spectral radii\) must be numbers",
        ),
        ({"residual": [[1.0, 2.0], [3.0]]}, fpd.FPDArgumentError, "numbers per round"),
        ([{"residual": [1, 2]}, 5], fpd.FPDArgumentError, r"history\[1\] must be a dict"),
        (
            [{"residual": 1.0}, {"rho": 0.5}],
            fpd.FPDArgumentError,
            r"history\[1\] has no 'residual' \(keys: \['rho'\]\)",
        ),
        (None, fpd.FPDArgumentError, "per-round residuals"),
    ],
)
def test_convergence_errors(history, exc, match):
    with pytest.raises(exc, match=match):
        plot_convergence(history)


def test_convergence_spectral_radius_flag_is_checked():
    with pytest.raises(fpd.FPDArgumentError, match="spectral_radius must be True or False"):
        plot_convergence([1.0], spectral_radius="yes")
