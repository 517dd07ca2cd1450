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


# ---------------------------------------------------------------------------------------------
# trajectories


def test_trajectories_states_and_inputs():
    t = np.arange(11)
    X = 0.25 * 0.5 ** t[:, None] * np.ones((1, 5))
    U = np.ones((10, 2))
    fig = plot_trajectories(t, X, U, title="(a) states")
    assert isinstance(fig, Figure)
    top, bottom = fig.axes
    assert len(data_lines(top)) == 5 and len(data_lines(bottom)) == 2
    np.testing.assert_array_equal(data_lines(top)[2].get_ydata(), X[:, 2])
    np.testing.assert_array_equal(data_lines(bottom)[0].get_xdata(), t[:10])
    assert top.get_title() == "(a) states"
    assert [t.get_text() for t in top.get_legend().get_texts()] == [f"x{k}" for k in range(5)]
    assert bottom.get_xlabel() == "time step t"


def test_trajectories_into_given_axes_and_labels():
    fig, ax = plt.subplots()
    out = plot_trajectories(np.arange(4), np.arange(4.0), ax=ax, state_labels=["z"],
                            state_ylabel="value")
    assert out is fig and len(fig.axes) == 1
    assert ax.get_ylabel() == "value"
    assert ax.get_legend().get_texts()[0].get_text() == "z"
    fig2, axes = plt.subplots(2, 1)
    assert plot_trajectories(np.arange(3), np.zeros((3, 2)), np.zeros((3, 1)), ax=axes) is fig2
    assert len(data_lines(axes[1])) == 1


def test_trajectories_many_series_no_legend():
    fig = plot_trajectories(np.arange(5), np.zeros((5, 30)))
    assert fig.axes[0].get_legend() is None and len(data_lines(fig.axes[0])) == 30


@pytest.mark.parametrize("kwargs, exc, match", [
    (dict(states=np.zeros((4, 2))), fpd.FPDDimensionError, "5 rows"),
    (dict(inputs=np.zeros((3, 1))), fpd.FPDDimensionError, "inputs must have 5 or 4 rows"),
    (dict(states=np.zeros((5, 2, 2))), fpd.FPDDimensionError, r"\(T,\) or \(T, k\)"),
    (dict(states=[["a"] * 2] * 5), fpd.FPDArgumentError, "real numbers"),
    (dict(state_labels=["a"]), fpd.FPDDimensionError, "state_labels must have 2"),
    (dict(ax="axes"), fpd.FPDArgumentError, "ax must be"),
    (dict(ax=[[object()], [object(), object()]]), fpd.FPDArgumentError, "ax must be an Axes"),
    (dict(t="abc"), fpd.FPDArgumentError, "t must be a 1-D array of real time points"),
    (dict(t=[str(k) for k in range(5)]), fpd.FPDArgumentError, "t must be .*real time points"),
    (dict(t=None), fpd.FPDArgumentError, "t must be .* got None"),
    (dict(t=[0.0, 1.0, np.nan, 3.0, 4.0]), fpd.FPDValueError, "t must be finite"),
    (dict(state_labels=5), fpd.FPDArgumentError, "state_labels must be a sequence of 2 str"),
    (dict(state_labels="ab"), fpd.FPDArgumentError, "state_labels .* single string 'ab'"),
    (dict(inputs=np.zeros((4, 1)), input_labels=5), fpd.FPDArgumentError,
     "input_labels must be a sequence of 1 str"),
    (dict(states=[["1", "2"]] * 5), fpd.FPDArgumentError, "states must be .*real numbers"),
    (dict(states=None), fpd.FPDArgumentError, "states must be an array of real numbers"),
    (dict(states=[[0.0, 1.0]] * 4 + [[0.0]]), fpd.FPDArgumentError, "states must be an array"),
])
def test_trajectories_errors(kwargs, exc, match):
    args = dict(t=np.arange(5), states=np.zeros((5, 2)))
    args.update(kwargs)
    with pytest.raises(exc, match=match):
        plot_trajectories(args.pop("t"), args.pop("states"), **args)


def test_trajectories_with_inputs_need_two_axes():
    _, ax = plt.subplots()
    with pytest.raises(fpd.FPDArgumentError, match="2 Axes"):
        plot_trajectories(np.arange(3), np.zeros(3), np.zeros(3), ax=ax)


# ---------------------------------------------------------------------------------------------
# space-time


def test_spacetime_image_colorbar_and_switch_line():
    z = np.random.default_rng(0).uniform(size=(40, 12))
    fig = plot_spacetime(z, t_on=20, title="chaos", vmin=0, vmax=1)
    ax = fig.axes[0]
    assert len(fig.axes) == 2                                   # image + colour bar
    (im,) = ax.images
    np.testing.assert_array_equal(im.get_array(), z.T)          # sites vertical, time across
    assert im.get_extent() == [-0.5, 39.5, -0.5, 11.5]
    assert im.get_clim() == (0, 1)
    vlines = [line for line in ax.get_lines() if line.get_label() == "control on"]
    assert len(vlines) == 1 and np.all(np.asarray(vlines[0].get_xdata()) == 20)
    assert ax.get_title() == "chaos" and ax.get_ylabel() == "site j"
    assert fig.axes[1].get_ylabel() == "z"


def test_spacetime_accepts_colormap_objects_and_one_sided_limits():
    z = np.linspace(0.0, 1.0, 12).reshape(4, 3)
    fig = plot_spacetime(z, cmap=matplotlib.colormaps["magma"], vmin=0.5, colorbar=False)
    im = fig.axes[0].images[0]
    assert im.get_cmap().name == "magma" and im.get_clim() == (0.5, 1.0)
    assert plot_spacetime(z, cmap=None).axes[0].images[0].get_clim() == (0.0, 1.0)


def test_spacetime_time_axis_no_colorbar_and_nan():
    z = np.ones((5, 3))
    z[2, 1] = np.nan
    fig, ax = plt.subplots()
    out = plot_spacetime(z, t=np.arange(10, 20, 2), ax=ax, colorbar=False)
    assert out is fig and len(fig.axes) == 1 and not ax.get_lines()
    assert ax.images[0].get_extent() == [9.0, 19.0, -0.5, 2.5]


@pytest.mark.parametrize("kwargs, exc, match", [
    (dict(z=np.zeros(5)), fpd.FPDDimensionError, r"\(T, L\)"),
    (dict(z=np.zeros((0, 3))), fpd.FPDDimensionError, "non-empty"),
    (dict(z=[["x"]]), fpd.FPDArgumentError, "real numbers"),
    (dict(t=np.arange(3)), fpd.FPDDimensionError, "t must have 4"),
    (dict(t_on="now"), fpd.FPDArgumentError, "t_on"),
    (dict(t_on=np.nan), fpd.FPDValueError, "t_on must be finite"),
    (dict(t="abcd"), fpd.FPDArgumentError, "t must be a 1-D array of real time points"),
    (dict(t=[0.0, np.nan, 2.0, 3.0]), fpd.FPDValueError, "t must be finite"),
    (dict(z=None), fpd.FPDArgumentError, "z must be a .* got None"),
    (dict(z=[["1", "2"], ["3", "4"]]), fpd.FPDArgumentError, "z must be .*real numbers"),
    (dict(z=[[1.0, 2.0], [3.0]]), fpd.FPDArgumentError, "z must be .*real numbers"),
    (dict(cmap="nonexistent"), fpd.FPDArgumentError, "cmap must be a matplotlib colour map"),
    (dict(cmap=5), fpd.FPDArgumentError, "cmap must be .* got 5"),
    (dict(vmin="x"), fpd.FPDArgumentError, "vmin must be None or a real number, got 'x'"),
    (dict(vmax=[1.0]), fpd.FPDArgumentError, "vmax must be None or a real number"),
    (dict(vmax=np.nan), fpd.FPDValueError, "vmax must be finite"),
    (dict(vmin=2.0, vmax=1.0), fpd.FPDValueError, "vmin must be <= vmax: vmin = 2 > vmax = 1"),
    (dict(vmin=2.0), fpd.FPDValueError, r"vmin = 2 > the data's maximum \(default vmax\) = 0"),
])
def test_spacetime_errors(kwargs, exc, match):
    args = dict(z=np.zeros((4, 3)))
    args.update(kwargs)
    with pytest.raises(exc, match=match):
        plot_spacetime(args.pop("z"), **args)


# ---------------------------------------------------------------------------------------------
# convergence


def test_convergence_dict():
    hist = {"residual": [1.0, 1e-2, 1e-5, 0.0], "spectral_radius": [1.2, 0.7, 0.65, 0.65]}
    fig = plot_convergence(hist, title="rounds")
    ax, twin = fig.axes
    assert ax.get_yscale() == "log" and twin.get_yscale() == "linear"
    (res,) = data_lines(ax)
    np.testing.assert_array_equal(res.get_xdata(), [1, 2, 3, 4])
    np.testing.assert_array_equal(res.get_ydata()[:3], [1.0, 1e-2, 1e-5])
    assert np.isnan(res.get_ydata()[3])                          # zero cannot be drawn on log
    rho = [line for line in twin.get_lines() if line.get_label().startswith("spectral")]
    np.testing.assert_array_equal(rho[0].get_ydata(), hist["spectral_radius"])
    assert ax.get_title() == "rounds"


def test_convergence_forms():
    list_of_dicts = [{"residual": 0.5, "spectral_radius": 0.9}, {"residual": 0.1}]
    fig = plot_convergence(list_of_dicts)
    assert len(fig.axes) == 2
    fig = plot_convergence([1.0, 0.1, 0.01])
    assert len(fig.axes) == 1 and len(data_lines(fig.axes[0])) == 1


def test_convergence_of_a_fitted_distributed_design():
    A = fpd.cml_jacobian(5, 3.0, 0.33)
    subs = [fpd.Subsystem([0, 1, 2], np.ones((3, 1)), 0.1),
            fpd.Subsystem([2, 3, 4], np.ones((3, 1)), 0.1)]
    dist = fpd.DistributedFPD(A, 1e-3, subs).fit(init="random", rng=0)
    fig = plot_convergence(dist)
    (res,) = data_lines(fig.axes[0])
    assert len(res.get_xdata()) == dist.n_iter_
    np.testing.assert_array_equal(res.get_ydata(), dist.history_["residual"])


@pytest.mark.parametrize("history, exc, match", [
    ({"spectral_radius": [1.0]}, fpd.FPDArgumentError, "residual"),
    ({"residual": [1.0, 0.1], "spectral_radius": [1.0]}, fpd.FPDDimensionError, "2 residuals"),
    ({"residual": ["a"]}, fpd.FPDArgumentError, "numbers"),
    ({"residual": ["1", "2"]}, fpd.FPDArgumentError, r"history \(residuals\) must be numbers"),
    ({"residual": [1.0], "spectral_radius": ["1"]}, fpd.FPDArgumentError,
     r"history \(spectral radii\) must be numbers"),
    ({"residual": [[1.0, 2.0], [3.0]]}, fpd.FPDArgumentError, "numbers per round"),
    ([{"residual": [1, 2]}, 5], fpd.FPDArgumentError, r"history\[1\] must be a dict"),
    ([{"residual": 1.0}, {"rho": 0.5}], fpd.FPDArgumentError,
     r"history\[1\] has no 'residual' \(keys: \['rho'\]\)"),
    (None, fpd.FPDArgumentError, "per-round residuals"),
])
def test_convergence_errors(history, exc, match):
    with pytest.raises(exc, match=match):
        plot_convergence(history)
