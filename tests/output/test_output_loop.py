"""Tests of fpd_control.output.loop built on the package's one loop builder: labels that
clash, names, sampling times, estimator label templates."""

import control
import numpy as np
import pytest

import fpd_control as fpd

# 3 states, 2 inputs, 2 sensors
A = np.array([[1.05, 0.2, 0.0], [0.0, 0.9, 0.3], [0.1, 0.0, 0.8]])
B = np.array([[0.0, 1.0], [1.0, 0.0], [0.0, 0.5]])
C = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
COV = dict(Sigma=0.2 * np.eye(3), Gamma=0.5 * np.eye(2), QN=0.05 * np.eye(3), RN=0.01 * np.eye(2))


def plant(dt=0.2, **labels):
    return control.ss(A, B, C, 0, dt=dt, **labels)


@pytest.fixture(scope="module")
def design():
    return fpd.fpd_output_design(plant(), **COV)


@pytest.mark.parametrize(
    "labels, clash, what",
    [
        (dict(outputs=["y0", "v[1]"]), "v[1]", "the controller noise v and the plant's outputs"),
        (dict(states=["s0", "xhat[1]", "s2"]), "xhat[1]", "the plant's states"),
        (dict(inputs=["e[1]", "u1"]), "e[1]", "the measurement noise e and the plant's inputs"),
    ],
)
def test_plant_labels_that_name_a_loop_signal_are_refused(design, labels, clash, what):
    """python-control merged the duplicates: a controller whose label list was shorter than
    its inputs, or a loop that closed on the wrong signals, silently."""
    with pytest.raises(fpd.FPDArgumentError, match=rf"'{clash[:-3]}\[1\]' names {what}"):
        fpd.create_fpd_output_iosystem(plant(**labels), design)


def test_other_estimate_labels_close_the_designed_loop(design):
    """The way out for plant states named like the estimate: relabel the estimate."""
    sys = plant(states=["xhat[0]", "xhat[1]", "xhat[2]"])
    est = fpd.kalman_estimator(design, estimate_labels="est[{i}]")
    ctrl, clsys = fpd.create_fpd_output_iosystem(sys, design, estimator=est)
    assert clsys.output_labels[:6] == [
        "xhat[0]",
        "xhat[1]",
        "xhat[2]",
        "est[0]",
        "est[1]",
        "est[2]",
    ]
    loop = control.interconnect(
        [sys, ctrl], inplist=ctrl.input_labels[:5] + ["v[0]", "v[1]"], outlist=sys.output_labels
    )
    assert np.allclose(np.sort_complex(loop.poles()), np.sort_complex(design.poles))


@pytest.mark.parametrize("template", ["xh{j}", "xh{}", "xh{i"])
def test_estimate_label_templates_that_do_not_format_are_refused(design, template):
    """A template without ``{i}`` was a raw KeyError / IndexError / ValueError."""
    with pytest.raises(fpd.FPDValueError, match="estimate_labels must be a format string using"):
        fpd.kalman_estimator(design, estimate_labels=template)


def test_a_plant_on_another_sampling_time_than_the_design_says_both_and_what_to_do(design):
    with pytest.raises(
        fpd.FPDArgumentError,
        match=r"sys has dt = 0.4, design has dt = 0.2; design from this plant "
        r"\(fpd_output_design\(sys, ...\)\), or give sys the design's sampling time dt = 0.2",
    ):
        fpd.create_fpd_output_iosystem(plant(dt=0.4), design)
    est = fpd.kalman_estimator(design)
    with pytest.raises(fpd.FPDArgumentError, match="sys has dt = 0.4, estimator has dt = 0.2"):
        fpd.output_feedback_loop(plant(dt=0.4), design.K, design.controller_cov, est)


def test_a_plant_with_an_unspecified_step_keeps_its_labels(design):
    """``dt=True`` takes the design's step; the plant's labels and name stay (they were
    replaced by python-control's defaults)."""
    sys = plant(dt=True, inputs=["valve", "pump"], outputs=["level", "flow"], name="tank")
    ctrl, clsys = fpd.create_fpd_output_iosystem(sys, design)
    assert ctrl.input_labels[5:7] == ["level", "flow"] and ctrl.output_labels == ["valve", "pump"]
    assert clsys.dt == 0.2 and clsys.name == f"tank_{ctrl.name}"


def test_name_names_the_controller_as_in_python_control(design):
    ctrl, clsys = fpd.create_fpd_output_iosystem(plant(name="tank"), design, name="fb")
    assert (ctrl.name, clsys.name) == ("fb", "tank_fb")
    with pytest.warns(FutureWarning, match=r"ctrl_name=\.\.\.\) is deprecated"):
        ctrl, _ = fpd.create_fpd_output_iosystem(plant(), design, ctrl_name="old")
    assert ctrl.name == "old"
