"""Tests of fpd_control.output.simulation: simulate_output_feedback on the package's one
simulation core (its result type, memory budget, x0 convention and seeding rule)."""

import types

import control
import numpy as np
import pytest

import fpd_control as fpd
from fpd_control.design.simulation import noise_blocks

# 3 states, 1 input, 2 sensors
A = np.array([[1.05, 0.2, 0.0], [0.0, 0.9, 0.3], [0.1, 0.0, 0.8]])
B = np.array([[0.0], [1.0], [0.5]])
C = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])


@pytest.fixture(scope="module")
def loop():
    sys = control.ss(A, B, C, 0, dt=0.5)
    d = fpd.fpd_output_design(sys, 0.2 * np.eye(3), [[0.5]], 0.05 * np.eye(3), 0.01 * np.eye(2))
    return fpd.create_fpd_output_iosystem(sys, d)[1]


def test_the_result_is_a_simulation_result_that_plots(loop):
    """python-control's plot() failed on it (no trace labels): TypeError."""
    res = fpd.simulate_output_feedback(loop, np.zeros(6), 15, n_runs=4, rng=0)
    assert isinstance(res, fpd.SimulationResult) and isinstance(res, control.TimeResponseData)
    assert res.n_runs == 4 and res.trace_labels == [f"run {r}" for r in range(4)]
    cplt = res.plot()
    assert cplt.axes.shape == (loop.noutputs, 1)
    assert res.w.shape == (3, 4, 16) and res.v.shape == (1, 4, 16)  # w[i] and v[j] by label


def test_the_result_converts_to_a_data_frame(loop, monkeypatch):
    """to_pandas() failed on it (TypeError on the missing trace labels). pandas is not a
    dependency: a stand-in DataFrame (a dict) receives python-control's columns."""
    monkeypatch.setitem(__import__("sys").modules, "pandas", types.SimpleNamespace(DataFrame=dict))
    monkeypatch.setattr(control.exception, "pandas_installed", True)
    res = fpd.simulate_output_feedback(loop, np.zeros(6), 9, n_runs=2, rng=1)
    frame = res.to_pandas()
    assert list(frame)[:2] == ["time", "trace"] and len(frame["time"]) == 2 * 10
    assert set(loop.output_labels) <= set(frame) and set(loop.input_labels) <= set(frame)
    assert np.array_equal(frame["u[0]"], res.outputs["u[0]"].reshape(-1))


def test_a_request_over_the_memory_budget_is_refused_before_allocating(loop):
    """It was numpy's raw MemoryError after trying to allocate."""
    with pytest.raises(
        fpd.SizeLimitError,
        match=r"simulate_output_feedback\(steps=100000, n_runs=100000\) of a loop with 6 "
        r"states, 10 inputs and 7 outputs needs about .* memory budget of 4 GiB",
    ) as info:
        fpd.simulate_output_feedback(loop, np.zeros(6), 10**5, n_runs=10**5, rng=0)
    assert isinstance(info.value, MemoryError)
    with pytest.raises(fpd.SizeLimitError, match="budget of 0.000977 GiB"):
        fpd.simulate_output_feedback(loop, np.zeros(6), 500, n_runs=10, memory_limit=2**20)
    ok = fpd.simulate_output_feedback(loop, np.zeros(6), 5, memory_limit=2**20, rng=0)
    assert ok.states.shape == (6, 1, 6)


def test_x0_has_one_column_per_run_as_in_simulate(loop):
    """x0 is (nstates, n_runs), python-control's X0 and the result's states[:, :, 0] (it was
    (n_runs, nstates), the transpose of simulate's)."""
    x0 = np.arange(18.0).reshape(6, 3)
    res = fpd.simulate_output_feedback(loop, x0, 4, rng=0)
    assert res.n_runs == 3 and np.array_equal(res.states[:, :, 0], x0)
    with pytest.raises(fpd.FPDDimensionError, match=r"got \(3, 6\), which reads as one row per"):
        fpd.simulate_output_feedback(loop, x0.T, 4, rng=0)
    square = np.arange(36.0).reshape(6, 6)
    res = fpd.simulate_output_feedback(loop, square, 2, rng=0)
    assert np.array_equal(res.states[:, 2, 0], square[:, 2])  # columns, as simulate reads it
    lin = fpd.simulate(loop, square, 2, noise=(res.w, res.v), noise_cov=np.eye(3))
    assert np.array_equal(lin.states[:, :, 0], res.states[:, :, 0])


def test_the_noise_follows_the_one_seeding_rule(loop):
    """Standard normals drawn block by block of 64 time points, times the Cholesky factor of
    noise_cov: a longer run starts with the shorter run's noise (it did not)."""
    short = fpd.simulate_output_feedback(loop, np.zeros(6), 50, n_runs=3, rng=7)
    long = fpd.simulate_output_feedback(loop, np.zeros(6), 100, n_runs=3, rng=7)
    assert np.array_equal(long.inputs[:, :, :51], short.inputs)
    assert np.array_equal(long.states[:, :, :51], short.states)
    _, _, (z,) = next(noise_blocks(np.random.default_rng(7), [6], 3, 51))
    F = np.linalg.cholesky(loop.noise_cov)
    np.testing.assert_allclose(short.inputs[4:], np.einsum("ij,kjr->irk", F, z), atol=0)
