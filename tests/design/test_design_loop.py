"""Tests of fpd_control.design.loop: the one loop builder (labels, names, checks) and the
state-feedback loop of create_fpd_iosystem built with it."""

import re

import control
import numpy as np
import pytest

import fpd_control as fpd
from fpd_control.design.loop import check_signal_names, common_dt

# a 3-state plant with two control inputs and one disturbance input
A3 = np.array([[0.95, 0.3, 0.0], [0.0, 0.7, 0.4], [0.1, 0.0, 1.05]])
B3 = np.array([[1.0, 0.0, 0.5], [0.0, 0.0, 1.0], [0.2, 1.0, 0.0]])
SIGMA3 = np.diag([0.2, 0.1, 0.3])
GAMMA2 = np.array([[0.4, 0.1], [0.1, 0.3]])


def plant(inputs=("u[0]", "u[1]", "d"), outputs=("x[0]", "x[1]", "x[2]"), dt=0.5):
    return control.ss(A3, B3, np.eye(3), 0, dt=dt, inputs=list(inputs), outputs=list(outputs))


@pytest.mark.parametrize("disturbance", ["v[1]", "ud[0]", "xd[2]", "w[1]"])
def test_a_plant_input_named_like_a_loop_signal_is_refused_naming_it(disturbance):
    """A disturbance input called like the controller noise, a reference or the process
    noise would be driven by that signal: refused, naming the label (it was a raw
    ValueError from python-control, or for w an FPDValueError)."""
    sys = plant(inputs=("u[0]", "u[1]", disturbance))
    with pytest.raises(
        fpd.FPDArgumentError, match=rf"'{re.escape(disturbance)}' names .* the plant's"
    ):
        fpd.create_fpd_iosystem(sys, SIGMA3, GAMMA2, control_indices=[0, 1])
    with pytest.raises(control.ControlArgument, match="signal labels clash"):
        fpd.create_fpd_iosystem(sys, SIGMA3, GAMMA2, control_indices=[0, 1])


def test_a_plant_output_named_like_a_control_is_refused():
    """An output 'u[1]' would feed the control back into itself (python-control: a raw
    RuntimeError 'algebraic loop detected')."""
    sys = plant(outputs=("x[0]", "u[1]", "x[2]"))
    with pytest.raises(
        fpd.FPDArgumentError,
        match=r"'u\[1\]' names the plant's outputs \(sys.output_labels\) and the controls",
    ):
        fpd.create_fpd_iosystem(sys, SIGMA3, GAMMA2, control_indices=[0, 1])


def test_renamed_signals_close_the_designed_loop():
    """The way out the message gives: other labels; the disturbance is then its own input
    of the closed loop and the dynamics are the design's."""
    ctrl, clsys = fpd.create_fpd_iosystem(
        plant(), SIGMA3, GAMMA2, control_indices=[0, 1], xd_labels="r[{i}]"
    )
    assert clsys.input_labels[:3] == ["r[0]", "r[1]", "r[2]"] and clsys.input_labels[-1] == "d"
    assert np.allclose(clsys.B[:, -1], B3[:, 2])
    assert np.allclose(clsys.A, A3 - B3[:, :2] @ ctrl.gain)


def test_an_estimator_on_another_sampling_time_is_refused_listing_both():
    sys = plant(dt=0.5)
    est = control.ss(0.5 * np.eye(3), np.zeros((3, 6)), np.eye(3), 0, dt=0.25)
    with pytest.raises(
        fpd.FPDArgumentError,
        match=r"share one sampling time, but sys has dt = 0.5, estimator has dt = 0.25; "
        r"build estimator with dt = 0.5",
    ):
        fpd.create_fpd_iosystem(sys, SIGMA3, GAMMA2, control_indices=[0, 1], estimator=est)


def test_common_dt_takes_the_specified_step_and_refuses_two():
    assert common_dt([("a", True), ("b", None)]) is True
    assert common_dt([("a", True), ("b", 0.2), ("c", 0.2)]) == 0.2
    with pytest.raises(fpd.FPDArgumentError, match="a has dt = 0.1, b has dt = True, c has dt"):
        common_dt([("a", 0.1), ("b", True), ("c", 0.3)], hint="x")


def test_check_signal_names_lists_every_clash():
    with pytest.raises(fpd.FPDArgumentError) as info:
        check_signal_names(
            [("g1", ["a", "b"]), ("g2", ["b", "c"]), ("g3", ["c", "a"])], hint="rename"
        )
    msg = str(info.value)
    assert "'a' names g1 and g3" in msg and "'b' names g1 and g2" in msg
    assert "'c' names g2 and g3" in msg and msg.endswith("rename")
    check_signal_names([("g1", ["a"]), ("g2", ["b"])], hint="-")  # distinct: no error


def test_name_names_the_controller_and_the_loop_is_sys_underscore_name():
    named = control.ss(A3, B3, np.eye(3), 0, dt=1, name="tank")
    ctrl, clsys = fpd.create_fpd_iosystem(named, SIGMA3, GAMMA2, control_indices=[0, 1], name="fb")
    assert (ctrl.name, clsys.name) == ("fb", "tank_fb")
