"""Tests of fpd_control.distributed.output: local Kalman filters in the distributed design."""

import dataclasses
import pathlib
import subprocess
import sys
import warnings

import control
import numpy as np
import pytest
import scipy.linalg
import scipy.sparse
from strategies import logpdf0, random_spd, random_stabilizable

import fpd_control as fpd
from fpd_control.lattice import networks
from fpd_control.output import kalman_gains


def ring_design(n, a=3.9, **fit):
    """The chaotic ring of paper eq (39), blocks of 2 with a broadcast actuator, Sigma 1e-3."""
    A = fpd.cml_jacobian(n, a, 0.33)
    subs = [fpd.Subsystem([k, k + 1], np.ones((2, 1)), 0.1) for k in range(0, n, 2)]
    return fpd.DistributedFPD(A, 1e-3, subs).fit(**fit)


def lattice_design(side=4, sparse=True):
    """2-D torus, blocks of 2 x 2 nodes with one actuator per node."""
    A = networks.coupled_map_network(networks.grid_graph(side, side), 3.9, 0.4)
    row, col = np.divmod(np.arange(side * side), side)
    labels = (row // 2) * (side // 2) + col // 2
    A = A if sparse else A.toarray()
    return fpd.DistributedFPD.from_partition(A, 1e-3, labels, B="node", Gamma=1e-3).fit()


def hidden_mode_design():
    """Node 0 (unstable, 1.2) drives no other node: only its own sensor can see it."""
    A = np.array(
        [[1.2, 0.3, 0.0, 0.0], [0.0, 0.5, 0.2, 0.0], [0.0, 0.2, 0.5, 0.2], [0.0, 0.0, 0.2, 0.9]]
    )
    subs = [fpd.Subsystem([0, 1], np.eye(2), 0.1), fpd.Subsystem([2, 3], np.eye(2), 0.1)]
    return fpd.DistributedFPD(A, 1e-3, subs).fit()


def independent_loop(res):
    """The true global loop written from the filter equations, not from the controller.

    State ``[x; xhat_1[k|k-1]; ...; xhat_N[k|k-1]]``, noise ``[w; e; v]``. Per subsystem
    (selectors ``E_i`` of the window, ``T_i`` of the sensors, ``J_i`` of its inputs):
    ``post_i = prior_i + M_i (T_i (C x + e) - C_i prior_i)``, ``u_i = -K_i post_i + L_i v_i``,
    ``prior_i' = A_i post_i + B_i u_i``, ``x' = A x + sum_i B J_i' u_i + w``.
    Returns ``Acl``, ``Bn`` (noise input matrix), ``Tu``, ``Du`` with
    ``u = Tu z + Du [w; e; v]``.
    """
    A, B, C = res.A, res.B, res.C
    (n, m), p = B.shape, C.shape[0]
    s = [f.window.size for f in res.filters]
    nz = n + sum(s)
    Ipost_z, Ipost_n, U_z, U_n = [], [], [], []
    off, inp = n, 0
    for f, si in zip(res.filters, s, strict=True):
        mi = f.K.shape[0]
        Ez = np.zeros((si, nz))
        Ez[:, off : off + si] = np.eye(si)  # prior_i
        T = np.eye(p)[f.sensors]  # y[S_i] = T y
        # post_i = (I - M C_i) prior_i + M T C x + M T e
        Pz = Ez - f.kalman_gain @ f.C @ Ez
        Pz[:, :n] += f.kalman_gain @ T @ C
        Pn = np.zeros((si, n + p + m))
        Pn[:, n : n + p] = f.kalman_gain @ T
        Lc = np.linalg.cholesky(f.controller_cov)
        Un = -f.K @ Pn
        Un[:, n + p + inp : n + p + inp + mi] += Lc
        Ipost_z.append(Pz), Ipost_n.append(Pn), U_z.append(-f.K @ Pz), U_n.append(Un)
        off, inp = off + si, inp + mi
    Tu, Du = np.vstack(U_z), np.vstack(U_n)
    Acl, Bn = np.zeros((nz, nz)), np.zeros((nz, n + p + m))
    Acl[:n] = np.hstack([A, np.zeros((n, nz - n))]) + B @ Tu
    Bn[:n] = B @ Du
    Bn[:n, :n] += np.eye(n)
    off, inp = n, 0
    for f, Pz, Pn, si in zip(res.filters, Ipost_z, Ipost_n, s, strict=True):
        mi = f.K.shape[0]
        Acl[off : off + si] = f.model @ Pz + f.B @ Tu[inp : inp + mi]
        Bn[off : off + si] = f.model @ Pn + f.B @ Du[inp : inp + mi]
        off, inp = off + si, inp + mi
    return Acl, Bn, Tu, Du


def independent_kl_rate(res):
    """docs/mathematics.rst: generalised to the dynamic controller, from a scipy Lyapunov solve."""
    Acl, Bn, Tu, Du = independent_loop(res)
    n, p, m = res.A.shape[0], res.C.shape[0], res.B.shape[1]
    W = scipy.linalg.block_diag(res.QN, res.RN, np.eye(m))
    Z = scipy.linalg.solve_discrete_lyapunov(Acl, Bn @ W @ Bn.T)
    G = scipy.linalg.block_diag(*[f.controller_cov for f in res.filters])
    Du_e = Du[:, n : n + p]
    Pmu = Tu @ Z @ Tu.T + Du_e @ res.RN @ Du_e.T  # Cov of the mean of u given d
    Si, Gi = np.linalg.inv(res.Sigma), np.linalg.inv(res.Gamma)
    ld = lambda M: np.linalg.slogdet(M)[1]  # noqa: E731
    state = 0.5 * (np.trace(Si @ res.QN) - n + ld(res.Sigma) - ld(res.QN)) + 0.5 * np.trace(
        Si @ (Z[:n, :n] - res.QN)
    )
    ctrl = 0.5 * (np.trace(Gi @ G) - m + ld(res.Gamma) - ld(G) + np.trace(Gi @ Pmu))
    return state + ctrl, np.max(np.abs(np.linalg.eigvals(Acl)))


# ---------------------------------------------------------------------------------------------
# Limits: exact measurements, and one subsystem owning everything


def test_exact_window_measurements_give_the_full_state_rate_at_first_order():
    dist = ring_design(8)
    D_fs = dist.kl_rate()  # noise_cov = Sigma = QN
    epss = 1e-3 * np.logspace(-2, -6, 5)
    gaps = []
    for eps in epss:
        res = fpd.distributed_output_design(dist, np.eye(8), eps, compare=False)
        assert res.stable and res.converged
        assert res.kl_rate_full_state == D_fs
        gaps.append(res.kl_rate - D_fs)
    gaps = np.array(gaps)
    assert np.all(gaps > 0)
    slopes = np.diff(np.log(gaps)) / np.diff(np.log(epss))
    assert np.allclose(slopes, 1.0, atol=0.01), slopes
    assert gaps[-1] < 1e-6 * D_fs
    # reading only the own sensors is not the full-state design: the external nodes are
    # then estimated, not measured, however exact the sensors
    own = fpd.distributed_output_design(dist, np.eye(8), epss[-1], sensors="own", compare=False)
    assert own.kl_rate > 1.05 * D_fs


@pytest.mark.parametrize("seed", range(3))
def test_one_subsystem_owning_every_node_is_the_centralised_output_design(seed):
    rng = np.random.default_rng(seed)
    n, m, p = 4, 2, 3
    A, B = random_stabilizable(rng, n, m)
    C = rng.standard_normal((p, n))
    Sigma, Gamma = random_spd(rng, n), random_spd(rng, m)
    QN, RN = random_spd(rng, n), random_spd(rng, p)
    perm = rng.permutation(n)  # own nodes in any order
    dist = fpd.DistributedFPD(A, Sigma, [fpd.Subsystem(perm, B[perm], Gamma)]).fit()
    res = fpd.distributed_output_design(dist, C, RN, QN=QN)
    d = fpd.fpd_output_design(A, B, C, Sigma, Gamma, QN, RN)
    assert res.stable and res.converged
    assert abs(res.kl_rate - d.kl_rate) <= 1e-9 * abs(d.kl_rate)
    assert abs(res.kl_ratio - 1) <= 1e-9
    (f,) = res.filters
    assert np.array_equal(f.window, perm) and np.array_equal(f.sensors, np.arange(p))
    scale = np.abs(d.kalman_gain).max()
    assert np.allclose(f.kalman_gain, d.kalman_gain[perm], rtol=0, atol=1e-9 * scale)
    assert np.allclose(f.QN, QN[np.ix_(perm, perm)])  # no neighbours: no added noise
    poles = np.linalg.eigvals(res.closed_loop().A)
    assert np.allclose(np.sort_complex(poles), np.sort_complex(d.poles), atol=1e-8)


# ---------------------------------------------------------------------------------------------
# The certificate: an independent dense computation and Monte Carlo


@pytest.mark.parametrize("case", ["ring, window", "ring, explicit", "lattice, own"])
def test_certificate_equals_an_independent_dense_loop(case):
    if case.startswith("ring"):
        dist = ring_design(8)
        C = np.vstack([np.eye(8), np.kron(np.eye(4), [[1.0, -1.0]])])  # nodes, differences
        sensors = "window" if case.endswith("window") else [[0, 8], [2, 9], [3, 4, 5, 10], [6, 11]]
        kw = dict(RN=np.diag(np.linspace(1e-3, 3e-3, 12)), sensors=sensors)
    else:
        dist = lattice_design(4)
        C, kw = np.eye(16), dict(RN=2e-3, sensors="own", QN=np.full(16, 2e-3))
    res = fpd.distributed_output_design(dist, C, **kw)
    D, rho = independent_kl_rate(res)
    assert res.stable and res.kl_ratio >= 1 - 1e-12
    assert abs(res.kl_rate - D) <= 1e-9 * D
    assert abs(res.spectral_radius - rho) <= 1e-10
    Acl, Bn, _, _ = independent_loop(res)
    cl = res.closed_loop()  # same states, same order
    assert np.allclose(cl.A, Acl, rtol=0, atol=1e-12) and np.allclose(cl.B, Bn, atol=1e-12)


def test_kl_rate_agrees_with_monte_carlo():
    """Log-likelihood-ratio estimate over simulated runs (as for the global design), with a
    power check against the full-state rate and the rate of another noise model."""
    dist = ring_design(8)
    res = fpd.distributed_output_design(dist, np.eye(8), 2e-3)
    cl = res.closed_loop()
    n, m = 8, 4
    runs, steps, burn = 1000, 100, 25
    sim = fpd.simulate_output_feedback(cl, np.zeros(cl.nstates), steps, n_runs=runs, rng=3)
    x_next, u = sim.outputs[:n, :, burn + 1 :], sim.outputs[n:, :, burn:-1]
    w, v = sim.inputs[:n, :, burn:-1], sim.inputs[-m:, :, burn:-1]
    G = scipy.linalg.block_diag(*[f.controller_cov for f in res.filters])
    eps = (np.linalg.cholesky(G) @ v.reshape(m, -1)).reshape(v.shape)  # u - its mean
    ell = logpdf0(w, res.QN) - logpdf0(x_next, res.Sigma) + logpdf0(eps, G) - logpdf0(u, res.Gamma)
    per_run = ell.mean(axis=1)
    mc, se = per_run.mean(), per_run.std(ddof=1) / np.sqrt(runs)
    assert abs(mc - res.kl_rate) <= 4 * se, (mc, se, res.kl_rate)
    assert se < 0.01 * res.kl_rate
    other = fpd.distributed_output_design(
        dist, np.eye(8), 2e-3, external_noise="none", compare=False
    )
    assert abs(mc - res.kl_rate_full_state) > 10 * se
    assert abs(mc - other.kl_rate) > 10 * se


# ---------------------------------------------------------------------------------------------
# The noise model of the local filters and its fixed point


def test_local_filters_are_kalman_filters_of_their_window_models():
    res = fpd.distributed_output_design(lattice_design(4), np.eye(16), 1e-3)
    for f in res.filters:  # the stacked solver == the single one
        g = kalman_gains(f.model, f.C, f.QN, f.RN)
        assert np.allclose(f.kalman_gain, g.kalman_gain, rtol=1e-9, atol=1e-12)
        assert np.allclose(f.posterior_cov, g.posterior_cov, rtol=1e-9, atol=1e-15)
        assert np.allclose(f.predictor_gain, f.model @ f.kalman_gain, atol=1e-12)
        assert np.max(np.abs(f.poles)) < 1


def test_the_estimation_noise_is_a_fixed_point_above_the_controller_noise():
    dist = ring_design(8)
    n = 8
    kw = dict(C=np.eye(n), RN=1e-3, sensors="own", compare=False)
    none = fpd.distributed_output_design(dist, external_noise="none", **kw)
    ctrl = fpd.distributed_output_design(dist, external_noise="controller", **kw)
    est = fpd.distributed_output_design(dist, **kw)
    assert est.external_noise == "estimation" and est.converged and est.residual <= 1e-10
    assert 2 < est.n_iter < 100 and ctrl.n_iter == none.n_iter == 1
    B = dist.input_matrix()
    ptr = np.cumsum([0] + [f.K.shape[0] for f in est.filters])

    def noise(X, i, W):
        Q = 1e-3 * np.eye(len(W))
        for j, Xj in enumerate(X):
            if j != i:
                Bj = B[:, ptr[j] : ptr[j + 1]]
                Q += (Bj @ Xj @ Bj.T)[np.ix_(W, W)]
        return Q

    X = [f.controller_cov + f.K @ f.posterior_cov @ f.K.T for f in est.filters]
    for i, (fn, fc, fe) in enumerate(zip(none.filters, ctrl.filters, est.filters, strict=True)):
        W = fe.window
        assert np.allclose(fn.QN, 1e-3 * np.eye(W.size))
        assert np.allclose(fc.QN, noise([f.controller_cov for f in ctrl.filters], i, W))
        # the fixed point of (L2): the filters' own errors reproduce the noise they assume
        assert np.allclose(fe.QN, noise(X, i, W), rtol=1e-8, atol=0)
        # each pass enlarges the noise: estimation >= controller >= none (PSD order)
        assert np.linalg.eigvalsh(fe.QN - fc.QN).min() >= -1e-15
        assert np.linalg.eigvalsh(fc.QN - fn.QN).min() >= -1e-15
    with pytest.warns(fpd.ConvergenceWarning, match="did not converge in 2 passes"):
        short = fpd.distributed_output_design(dist, max_iter=2, **kw)
    assert not short.converged and short.n_iter == 2 and short.residual > 1e-10


# ---------------------------------------------------------------------------------------------
# Failures are reported


def test_a_loop_the_estimators_destabilise_is_reported():
    dist = ring_design(6)
    assert dist.stable_
    with pytest.warns(
        fpd.StabilityWarning,
        match=r"not certified Schur stable: spectral "
        r"radius 1\.01.*estimation errors destabil",
    ):
        res = fpd.distributed_output_design(
            dist, np.eye(6), 1e-2, sensors="own", external_noise="controller"
        )
    assert not res.stable and res.spectral_radius > 1 and res.kl_rate == np.inf
    assert res.kl_ratio == np.inf and np.isfinite(res.central_kl_rate)
    assert "stable=False" in repr(res)
    with warnings.catch_warnings():
        warnings.simplefilter("error", fpd.FPDWarning)  # counting the estimation errors: stable
        fixed = fpd.distributed_output_design(dist, np.eye(6), 1e-2, sensors="own")
    assert fixed.stable and fixed.spectral_radius < 0.95


def test_an_unstable_full_state_design_is_reported_as_such():
    with pytest.warns(fpd.FPDWarning):
        dist = fpd.DistributedFPD(
            fpd.cml_jacobian(6, 3.9, 0.33),
            1e-3,
            [fpd.Subsystem([k, k + 1, k + 2], np.ones((3, 1)), 0.1) for k in (0, 3)],
        ).fit(max_iter=20)
    assert not dist.stable_
    with pytest.warns(fpd.StabilityWarning, match="full-state distributed loop is not stable"):
        res = fpd.distributed_output_design(dist, np.eye(6), 1e-3)
    assert not res.stable and res.kl_rate == np.inf


def test_a_mode_no_sensor_sees_names_the_subsystem_and_the_eigenvalue():
    dist = hidden_mode_design()
    with pytest.raises(
        fpd.NotStabilizableError,
        match=r"subsystem 0 .*not detectable: the eigenvalue 1\.2.*own nodes "
        r"\[0\] of the window \[0, 1, 2\]; its sensors are rows \[0, 1\]",
    ) as info:
        fpd.distributed_output_design(dist, np.eye(4)[1:], 1e-3)  # no sensor on node 0
    assert info.value.eigenvalue == 1.2
    with pytest.raises(
        fpd.NotStabilizableError,
        match=r"subsystem 0 has no sensors .* "
        r"eigenvalue 1\.2",
    ):
        fpd.distributed_output_design(dist, np.eye(4), 1e-3, sensors=[[], [2, 3]])
    res = fpd.distributed_output_design(dist, np.eye(4), 1e-3)  # measured: fine
    assert res.stable and res.kl_ratio >= 1 - 1e-12


# ---------------------------------------------------------------------------------------------
# The result and its systems


def test_result_is_immutable_and_labelled():
    dist = ring_design(6)
    res = fpd.distributed_output_design(dist, np.eye(6), 1e-3, compare=False)
    with pytest.raises(dataclasses.FrozenInstanceError):
        res.n_iter = 0
    with pytest.raises(ValueError, match="read-only"):
        res.filters[0].kalman_gain[0, 0] = 1.0
    with pytest.raises(ValueError, match="read-only"):
        res.QN[0, 0] = 1.0
    assert res.central is None and res.kl_ratio is None and "compare=False" in res.central_failure
    ctrl = res.controller
    assert ctrl.input_labels == [f"y[{k}]" for k in range(6)] + ["v[0]", "v[1]", "v[2]"]
    assert ctrl.output_labels == ["u[0]", "u[1]", "u[2]"] and ctrl.dt == 1
    assert ctrl.state_labels[:4] == ["xhat0[0]", "xhat0[1]", "xhat0[2]", "xhat0[5]"]
    assert [S.tolist() for S in res.sensors] == [[0, 1, 2, 5], [1, 2, 3, 4], [0, 3, 4, 5]]
    cl = res.closed_loop()
    assert cl.ninputs == 6 + 6 + 3 and cl.noutputs == 6 + 3
    assert np.allclose(cl.noise_cov, scipy.linalg.block_diag(res.QN, res.RN, np.eye(3)))
    assert (
        repr(res.filters[1]) == "LocalFilter(subsystem=1, window=[2, 3, 1, 4], "
        "sensors=[1, 2, 3, 4])"
    )


def test_sparse_and_dense_networks_give_the_same_design():
    sparse, dense = lattice_design(4, sparse=True), lattice_design(4, sparse=False)
    a = fpd.distributed_output_design(sparse, np.eye(16), 1e-3, compare=False)
    b = fpd.distributed_output_design(dense, np.eye(16), 1e-3, compare=False)
    assert a.kl_rate == pytest.approx(b.kl_rate, rel=1e-12)
    assert np.array_equal(a.controller.A, b.controller.A)


# ---------------------------------------------------------------------------------------------
# Errors name the argument


def test_dist_must_be_a_distributed_design_not_an_object_with_its_methods():
    """The check was by duck typing (five method names): an object with them and a gains_
    attribute passed it and failed later with a raw AttributeError; only a DistributedFPD
    (whose base class the check names) is accepted."""
    dist = ring_design(6)

    class Impostor:
        gains_ = dist.gains_
        local_problem = input_matrix = sigma_matrix = kl_rate = fit = staticmethod(print)

    with pytest.raises(
        fpd.FPDArgumentError, match="^dist must be a fitted DistributedFPD, got Impostor$"
    ):
        fpd.distributed_output_design(Impostor(), np.eye(6), 1e-3)


def test_errors_name_the_argument():
    dist = ring_design(6)
    I6 = np.eye(6)
    call = fpd.distributed_output_design
    with pytest.raises(
        fpd.FPDArgumentError, match="dist must be a fitted DistributedFPD, got ndarray"
    ):
        call(I6, I6, 1e-3)
    with pytest.raises(fpd.FPDValueError, match=r"dist is not fitted yet: call dist\.fit\(\)"):
        call(fpd.DistributedFPD(dist.A, 1e-3, list(dist.subsystems)), I6, 1e-3)
    with pytest.raises(fpd.FPDDimensionError, match=r"C must be \(\?, 6\), got \(6, 5\)"):
        call(dist, np.eye(6, 5), 1e-3)
    with pytest.raises(fpd.FPDDimensionError, match=r"RN must be \(6, 6\), got \(3, 3\)"):
        call(dist, I6, np.eye(3))
    with pytest.raises(fpd.FPDValueError, match="RN must be positive definite"):
        call(dist, I6, -1.0)
    with pytest.raises(fpd.FPDDimensionError, match=r"QN must be \(6, 6\), got \(2, 2\)"):
        call(dist, I6, 1e-3, QN=np.eye(2))
    with pytest.raises(fpd.FPDValueError, match="C must be finite"):
        call(dist, np.full((6, 6), np.nan), 1e-3)
    with pytest.raises(fpd.FPDArgumentError, match="sensors must be one of 'window', 'own'"):
        call(dist, I6, 1e-3, sensors="all")
    with pytest.raises(
        fpd.FPDDimensionError,
        match="sensors must list the rows of C of each of the 3 subsystems, got 2",
    ):
        call(dist, I6, 1e-3, sensors=[[0], [1]])
    with pytest.raises(fpd.FPDArgumentError, match="sensors must be 'window', 'own' or a sequence"):
        call(dist, I6, 1e-3, sensors=3)
    with pytest.raises(fpd.FPDValueError, match=r"sensors\[1\] must be in 0\.\.5, got \[6\]"):
        call(dist, I6, 1e-3, sensors=[[0], [6], [4]])
    with pytest.raises(
        fpd.FPDValueError,
        match=r"sensors\[0\] lists row 3 of C, which "
        r"measures nodes \[3\] outside the window "
        r"\[0, 1, 2, 5\] of subsystem 0",
    ):
        call(dist, I6, 1e-3, sensors=[[0, 3], [2], [4]])
    with pytest.raises(
        fpd.FPDArgumentError,
        match="external_noise must be one of 'estimation', 'controller', 'none'",
    ):
        call(dist, I6, 1e-3, external_noise="full")
    with pytest.raises(fpd.FPDValueError, match="max_iter must be a positive integer, got 0"):
        call(dist, I6, 1e-3, max_iter=0)
    with pytest.raises(fpd.FPDArgumentError, match="tol must be a positive real number"):
        call(dist, I6, 1e-3, tol="small")
    with pytest.raises(fpd.FPDValueError, match="tol must be positive and finite"):
        call(dist, I6, 1e-3, tol=-1.0)
    with pytest.raises(fpd.FPDArgumentError, match="compare must be True or False"):
        call(dist, I6, 1e-3, compare="yes")
    with pytest.raises(
        fpd.FPDDimensionError,
        match=r"n \+ sum \|W_i\| = 6 \+ 12 = 18 states"
        r".*max_order = 10.*max_order=18",
    ):
        call(dist, I6, 1e-3, max_order=10)
    with pytest.raises(fpd.FPDArgumentError, match="max_order must be a positive integer"):
        call(dist, I6, 1e-3, max_order=1.5)
    # a sensor measuring no node is read by nobody; the centralised design has the same sensors
    res = call(dist, np.vstack([I6, np.zeros((1, 6))]), 1e-3, compare=True)
    assert all(6 not in S for S in res.sensors) and res.central.C.shape == (6, 6)
    assert isinstance(res.controller, control.StateSpace)


# ---------------------------------------------------------------------------------------------
# The comparison table of the closing note


@pytest.mark.slow
def test_the_comparison_table_script_runs_and_orders_the_designs():
    root = pathlib.Path(__file__).resolve().parents[2]
    proc = subprocess.run(
        [sys.executable, str(root / "benchmarks" / "distributed_output_table.py"), "--quick"],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=root,
    )
    assert proc.returncode == 0, proc.stderr
    rows = [
        [c.strip() for c in line.split("|")[1:-1]]
        for line in proc.stdout.splitlines()
        if line.startswith(("| ring", "| torus"))
    ]
    assert len(rows) == 5
    for r in rows:
        assert r[3] == r[6] == "True" and r[-1] == "-"  # stable, no warnings
        fs_ratio, of_ratio = float(r[-3]), float(r[-2])
        assert 1 <= fs_ratio < 1.05 and of_ratio >= 1
        assert float(r[8]) > float(r[5])  # measuring costs KL
    by = {(r[0], r[1]): float(r[-2]) for r in rows}
    assert by["torus 4x4", "node, own"] > by["torus 4x4", "node, window"]
