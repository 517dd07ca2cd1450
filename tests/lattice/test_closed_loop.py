"""The nonlinear (and linearised) lattice under FPD feedback: both simulation paths, switching,
saturation, and capture of the chaotic lattice."""

import warnings

import control
import numpy as np
import pytest

import fpd_control as fpd
from fpd_control.design.simulation import noise_blocks
from fpd_control.lattice.closed_loop import LatticeSimulation, simulate_lattice

EPS = 0.33


def global_pinning(a=3.9, L=5, pins=(0, 4), noise=1e-3):
    A = fpd.cml_jacobian(L, a, EPS)
    B = fpd.pinning_matrix(L, pins)
    design = fpd.fpd_design(A, B, Sigma=noise * np.eye(L), Gamma=0.1 * np.eye(B.shape[1]))
    lat = fpd.coupled_map_lattice(L, a, EPS, noise_cov=noise, actuators=B)
    return lat, design


def distributed_ring(L=30, a=3.9, noise=1e-3, sparse=False):
    A = fpd.cml_jacobian(L, a, EPS, sparse=sparse)
    subs = [fpd.Subsystem([k, k + 1], np.ones((2, 1)), 0.1) for k in range(0, L, 2)]
    dist = fpd.DistributedFPD(A, noise, subs).fit(init="random", rng=0)
    lat = fpd.coupled_map_lattice(L, a, EPS, noise_cov=noise, actuators=dist.input_matrix())
    return lat, dist


@pytest.fixture(scope="module")
def ring():
    return distributed_ring()


# ---------------------------------------------------------------------------------------------
# the two paths agree


@pytest.mark.parametrize(
    "options, atol",
    [
        ({}, 1e-12),
        # |u| <= 0.05 does not capture the chaotic lattice: the two paths' rounding
        # differences grow with the chaos (about 10^0.2 per step, measured), to 2e-12 at
        # step 25
        ({"saturation": 0.05}, 1e-11),
        ({"capture_radius": 0.1, "t_on": 3}, 1e-12),
        ({"model": "linear"}, 1e-12),
        ({"model": "linear", "saturation": [0.1, 0.02]}, 1e-12),
    ],
)
def test_fast_equals_iosys_global(options, atol):
    lat, design = global_pinning()
    x0 = np.random.default_rng(0).uniform(-0.05, 0.05, (5, 2))  # one column per run
    fast = simulate_lattice(lat, design, x0, 25, rng=3, n_runs=2, **options)
    slow = simulate_lattice(lat, design, x0, 25, rng=3, n_runs=2, method="iosys", **options)
    # agreement to atol absolute, or relative where a saturated linear run grows large
    np.testing.assert_allclose(slow.x, fast.x, rtol=1e-12, atol=atol)
    np.testing.assert_allclose(slow.u, fast.u, rtol=1e-12, atol=atol)
    np.testing.assert_array_equal(slow.active, fast.active)
    assert np.all(np.isfinite(fast.x))
    assert fast.method == "fast" and slow.method == "iosys"


@pytest.mark.parametrize(
    "options", [{}, {"capture_radius": 0.3, "capture": "local", "saturation": 0.2, "t_on": 5}]
)
def test_fast_equals_iosys_distributed(ring, options):
    lat, dist = ring
    x0 = np.random.default_rng(1).uniform(-0.05, 0.05, 30)
    fast = simulate_lattice(lat, dist, x0, 20, rng=4, **options)
    slow = simulate_lattice(lat, dist, x0, 20, rng=4, method="iosys", **options)
    np.testing.assert_allclose(slow.x, fast.x, rtol=0, atol=1e-12)
    np.testing.assert_allclose(slow.u, fast.u, rtol=0, atol=1e-12)


def test_iosys_path_is_state_feedback_through_python_control():
    # the iosys path must not be a replay of precomputed inputs: different x0, same noise,
    # gives different inputs computed inside the loop
    lat, design = global_pinning(a=3.0)
    a = simulate_lattice(lat, design, 0.1, 5, rng=0, method="iosys")
    b = simulate_lattice(lat, design, 0.2, 5, rng=0, method="iosys")
    np.testing.assert_array_equal(a.controller_noise, b.controller_noise)
    np.testing.assert_allclose(b.u[0, :, 0] - a.u[0, :, 0], -design.K @ np.full(5, 0.1), atol=1e-14)


def test_controller_forms_agree():
    lat, design = global_pinning(a=3.0)
    ref = simulate_lattice(lat, design, 0.25, 15, rng=7)
    ctrl = fpd.FPDController(design, dt=1)
    pair = (design.K, design.controller_cov)
    for c in (ctrl, pair, control.ss([], [], [], ctrl.D, dt=1)):
        other = simulate_lattice(lat, c, 0.25, 15, rng=7)
        np.testing.assert_allclose(other.x, ref.x, rtol=0, atol=1e-15)


def test_distributed_noise_is_per_subsystem(ring):
    lat, dist = ring
    sim = simulate_lattice(lat, dist, 0.0, 3, rng=0, model="linear")
    assert sim.controller_noise.shape == (1, 15, 3)  # one standard normal per subsystem
    K = dist.global_gain()
    Lv = np.diag([np.sqrt(G[0, 0]) for G in dist.controller_covs_])
    u0 = -K @ sim.x[0, :, 0] + Lv @ sim.controller_noise[0, :, 0]
    np.testing.assert_allclose(sim.u[0, :, 0], u0, atol=1e-15)


def test_sparse_distributed_design(ring):
    lat, dist = ring
    lat_s, dist_s = distributed_ring(sparse=True)
    a = simulate_lattice(lat, dist, 0.03, 30, rng=2)
    b = simulate_lattice(lat_s, dist_s, 0.03, 30, rng=2)
    np.testing.assert_allclose(a.x, b.x, atol=1e-10)


# ---------------------------------------------------------------------------------------------
# the linear model and the mean response


def test_linear_noise_free_is_the_mean_closed_loop():
    lat, design = global_pinning(a=3.0)
    sim = simulate_lattice(lat, design, 0.25, 12, model="linear", noise=False)
    Acl = design.A - design.B @ design.K
    x = np.full(5, 0.25)
    for t in range(13):
        np.testing.assert_allclose(sim.x[0, :, t], x, rtol=0, atol=1e-14)
        x = Acl @ x
    assert not np.any(sim.process_noise) and not np.any(sim.controller_noise)


def test_process_noise_statistics():
    lat, design = global_pinning(a=3.0)
    sim = simulate_lattice(lat, design, 0.0, 200, rng=5, n_runs=50, model="linear")
    kappa = np.moveaxis(sim.process_noise, 1, 2).reshape(-1, 5)
    # 10000 samples per site: the sample variance is within 5 standard errors of 1e-3
    assert np.all(np.abs(kappa.var(axis=0) - 1e-3) < 5 * 1e-3 * np.sqrt(2 / kappa.shape[0]))
    v = np.moveaxis(sim.controller_noise, 1, 2).reshape(-1, 2)
    assert np.all(np.abs(v.var(axis=0) - 1.0) < 5 * np.sqrt(2 / v.shape[0]))


def test_full_noise_covariance():
    L = 4
    S = 1e-3 * (np.eye(L) + 0.5 * np.ones((L, L)))
    lat = fpd.coupled_map_lattice(L, 3.0, EPS, noise_cov=S, actuators=[0])
    A = fpd.cml_jacobian(L, 3.0, EPS)
    d = fpd.fpd_design(A, lat.actuators, Sigma=S, Gamma=[[0.1]])
    sim = simulate_lattice(lat, d, 0.0, 500, rng=0, n_runs=20, model="linear")
    C = np.cov(np.moveaxis(sim.process_noise, 1, 2).reshape(-1, L).T)
    np.testing.assert_allclose(C, S, atol=1e-4)  # 10000 samples: std error ~1.5e-5


def test_deterministic_for_a_seed():
    lat, design = global_pinning()
    a = simulate_lattice(lat, design, 0.01, 10, rng=11)
    b = simulate_lattice(lat, design, 0.01, 10, rng=np.random.default_rng(11))
    c = simulate_lattice(lat, design, 0.01, 10, rng=12)
    np.testing.assert_array_equal(a.x, b.x)
    assert not np.array_equal(a.x, c.x)


# ---------------------------------------------------------------------------------------------
# switching and saturation


def test_saturation_bounds_the_input():
    lat, design = global_pinning()
    sim = simulate_lattice(lat, design, 0.2, 30, rng=0, saturation=0.03)
    assert np.max(np.abs(sim.u)) <= 0.03
    assert np.isclose(np.max(np.abs(sim.u)), 0.03)  # the limit is reached


def test_t_on_and_capture_radius_switch_the_input_off():
    lat, design = global_pinning()
    sim = simulate_lattice(lat, design, 0.02, 30, rng=0, t_on=5, capture_radius=0.1)
    assert not np.any(sim.u[:, :, :5]) and not np.any(sim.active[:, :, :5])
    inside = np.max(np.abs(sim.x[:, :, :-1]), axis=1) < 0.1
    on = sim.active[:, 0, :]
    np.testing.assert_array_equal(on[:, 5:], inside[:, 5:])
    assert np.all(sim.u[~sim.active] == 0)


def test_local_capture_watches_each_window(ring):
    lat, dist = ring
    x0 = np.zeros(30)
    x0[10] = 0.5  # far from z* at one site only
    sim = simulate_lattice(lat, dist, x0, 1, noise=False, capture_radius=0.2, capture="local")
    K = dist.global_gain()
    watching = K[:, 10] != 0
    np.testing.assert_array_equal(sim.active[0, :, 0], ~watching)
    assert 0 < watching.sum() < 15
    glob = simulate_lattice(lat, dist, x0, 1, noise=False, capture_radius=0.2)
    assert not np.any(glob.active)


def test_always_on_linear_control_fails_from_random_starts():
    # at a = 3.9, pins 1 and 5, always-on linear control from uniform random
    # starts captures (almost) nothing; measured 5.1 % of 1000 runs; saturation helps (82 %)
    lat, design = global_pinning()
    x0 = (np.random.default_rng(0).uniform(0, 1, (200, 5)) - lat.fixed_point).T
    always = simulate_lattice(lat, design, x0, 100, rng=1, n_runs=200)
    saturated = simulate_lattice(lat, design, x0, 100, rng=1, n_runs=200, saturation=0.2)
    assert always.captured().mean() < 0.15
    assert saturated.captured().mean() > 0.6


def test_chaotic_ring_is_captured_from_near_the_fixed_point(ring):
    # issue 4: a = 3.9, L = 30, blocks of 2 with one broadcast actuator each, DistributedFPD,
    # nonlinear lattice with noise variance 1e-3, 50 seeded runs from within +-0.05 of z*,
    # always-on feedback. Measured: 50/50 captured (max |x| < 0.3 over the last 10 of 100
    # steps; the noise band is max |x| ~ 0.14 median, 0.19 worst).
    lat, dist = ring
    x0 = np.random.default_rng(0).uniform(-0.05, 0.05, (50, 30)).T
    sim = simulate_lattice(lat, dist, x0, 100, rng=1, n_runs=50)
    fraction = sim.captured().mean()
    assert fraction >= 0.9
    # and without the feedback none are: the fixed point is unstable, the lattice chaotic
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # diverging runs must not warn
        uncontrolled = simulate_lattice(lat, dist, x0, 100, rng=1, n_runs=50, t_on=100)
    assert not np.any(uncontrolled.u)
    assert uncontrolled.captured().mean() == 0.0


def test_chaos_is_captured_by_saturated_feedback(ring):
    # from developed chaos (uncontrolled for 40 steps) the saturated feedback captures
    lat, dist = ring
    x0 = np.random.default_rng(0).uniform(-0.05, 0.05, (20, 30)).T
    lat4 = fpd.coupled_map_lattice(30, 3.9, EPS, noise_cov=1e-4, actuators=lat.actuators)
    sim = simulate_lattice(lat4, dist, x0, 100, rng=1, n_runs=20, t_on=40, saturation=0.2)
    assert np.all(np.max(np.abs(sim.x[:, :, 30:41]), axis=(1, 2)) > 0.4)  # chaotic before
    assert sim.captured().mean() >= 0.9


# ---------------------------------------------------------------------------------------------
# the package's simulation conventions


def test_x0_has_one_column_per_run_as_in_simulate():
    """x0 is (L, n_runs), the result's states[:, :, 0], as simulate's and python-control's
    X0 (it was (n_runs, L)); the other orientation is refused, saying to transpose."""
    lat, design = global_pinning(a=3.0, L=6, pins=(1, 4))
    x0 = np.random.default_rng(5).uniform(-0.05, 0.05, (6, 3))
    sim = simulate_lattice(lat, design, x0, 4, rng=0, n_runs=3)
    assert sim.states.shape == (6, 3, 5) and np.array_equal(sim.states[:, :, 0], x0)
    assert np.shares_memory(sim.states, sim.x) and np.array_equal(sim.x[2, :, 0], x0[:, 2])
    with pytest.raises(fpd.FPDDimensionError, match=r"got \(3, 6\), which reads as one row"):
        simulate_lattice(lat, design, x0.T, 4, rng=0, n_runs=3)


def test_the_noise_follows_the_one_seeding_rule():
    """The process noise then the controller noise, block by block of 64 steps, as simulate
    draws w then v (it was one draw of each whole array, in another order)."""
    lat, design = global_pinning(a=3.0, L=6, pins=(1, 4))
    sim = simulate_lattice(lat, design, 0.02, 90, rng=9, n_runs=3, model="linear")
    blocks = [
        [z.copy() for z in d] for _, _, d in noise_blocks(np.random.default_rng(9), [6, 2], 3, 90)
    ]
    zk, zv = (np.concatenate([blk[g] for blk in blocks]) for g in (0, 1))  # (time, signal, run)
    np.testing.assert_allclose(sim.process_noise, np.sqrt(1e-3) * zk.transpose(2, 1, 0))
    np.testing.assert_array_equal(sim.controller_noise, zv.transpose(2, 1, 0))
    quiet = fpd.coupled_map_lattice(6, 3.0, EPS, noise_cov=None, actuators=lat.actuators)
    alone = simulate_lattice(quiet, design, 0.02, 90, rng=9, n_runs=3, model="linear")
    _, _, (z0,) = next(noise_blocks(np.random.default_rng(9), [2], 3, 90))  # only v drawn
    np.testing.assert_array_equal(alone.controller_noise[:, :, :64], z0.transpose(2, 1, 0))
    assert not np.any(alone.process_noise)


# ---------------------------------------------------------------------------------------------
# the result object


def test_result_helpers():
    x = np.zeros((2, 3, 6))  # (runs, sites, time points): time last
    x[0, :, :3] = 0.5  # settles at step 3
    x[1, :, -1] = 1.0  # leaves the band at the end: never settles
    res = LatticeSimulation(
        t=np.arange(6),
        x=x,
        u=np.zeros((2, 1, 5)),
        active=np.ones((2, 1, 5), bool),
        fixed_point=np.full(3, 0.7),
        process_noise=np.zeros((2, 3, 5)),
        controller_noise=np.zeros((2, 1, 5)),
        model="nonlinear",
        method="fast",
    )
    np.testing.assert_array_equal(res.settling_time(0.05), [3.0, np.nan])
    np.testing.assert_array_equal(res.captured(tol=0.3, last=2), [True, False])
    np.testing.assert_array_equal(res.z[0, :, -1], [0.7, 0.7, 0.7])
    x[0, 1, 4] = 0.1  # one site leaves the band late: settles at step 5
    np.testing.assert_array_equal(res.settling_time(0.05), [5.0, np.nan])
    assert res.n_runs == 2
    x[0, 0, -1] = np.nan
    assert not res.captured(last=1)[0]
    with pytest.raises(fpd.FPDValueError, match="tol must be a positive"):
        res.settling_time(0)
    with pytest.raises(fpd.FPDArgumentError, match="tol must be a positive real number"):
        res.settling_time("a")
    with pytest.raises(fpd.FPDArgumentError, match="tol must be a positive real number"):
        res.captured(tol=None)
    with pytest.raises(fpd.FPDValueError, match="last must be an integer >= 1, got 0"):
        res.captured(last=0)
    with pytest.raises(fpd.FPDArgumentError, match="last must be an integer >= 1, got 2.0"):
        res.captured(last=2.0)


# ---------------------------------------------------------------------------------------------
# errors


def test_errors():
    lat, design = global_pinning()
    other = fpd.coupled_map_lattice(5, 3.9, EPS, actuators=[1, 3])
    cases = [
        (dict(lattice=control.ss(1, 1, 1, 0, dt=1)), fpd.FPDArgumentError, "coupled_map_lattice"),
        (dict(lattice=other), fpd.FPDValueError, "other actuators"),
        (
            dict(lattice=fpd.coupled_map_lattice(5, 3.9, EPS, actuators=[1])),
            fpd.FPDDimensionError,
            "controller has 2 inputs",
        ),
        (
            dict(
                lattice=fpd.coupled_map_lattice(
                    5, 3.9, EPS, actuators=np.ones((5, 2)), noise_cov=None
                )
            ),
            fpd.FPDValueError,
            "other actuators",
        ),
        (dict(controller="K"), fpd.FPDArgumentError, "controller must be"),
        (
            dict(
                controller=fpd.fpd_design(
                    design.A, design.B, Sigma=design.Sigma, Gamma=design.Gamma, horizon=3
                )
            ),
            fpd.FPDArgumentError,
            "stationary",
        ),
        (dict(controller=(np.ones((2, 4)), np.eye(2))), fpd.FPDDimensionError, "K"),
        (dict(x0=np.zeros(4)), fpd.FPDDimensionError, "x0"),
        (dict(x0=np.zeros((1, 1, 5))), fpd.FPDDimensionError, "x0"),
        (dict(x0=np.nan), fpd.FPDValueError, "x0 must be finite"),
        (dict(x0="ab"), fpd.FPDArgumentError, r"x0 must be a scalar, a \(5,\) or a \(5, 1\)"),
        (dict(x0="0.1"), fpd.FPDArgumentError, "x0 must be .*real numbers"),
        (dict(x0=["a"] * 5), fpd.FPDArgumentError, "x0 must be .*real numbers"),
        (
            dict(x0=[[0.0] * 5, [0.0] * 4], n_runs=2),
            fpd.FPDArgumentError,
            r"x0 must be an array of real numbers \(not ragged\)",
        ),
        (dict(x0=None), fpd.FPDArgumentError, "x0 must be .* got None"),
        (dict(x0=True), fpd.FPDArgumentError, "x0 must be .* got True"),
        (dict(x0=1j), fpd.FPDValueError, "x0 must be real"),
        (
            dict(x0=np.zeros((5, 3)), n_runs=2),
            fpd.FPDDimensionError,
            r"\(5, 2\), got shape \(5, 3\)",
        ),
        (dict(x0=np.zeros((2, 5)), n_runs=2), fpd.FPDDimensionError, r"one row per run: pass x0.T"),
        (dict(noise="no"), fpd.FPDArgumentError, "noise must be True or False"),
        (dict(saturation=True), fpd.FPDArgumentError, "saturation must be a positive number"),
        (dict(saturation="1"), fpd.FPDArgumentError, "saturation must be"),
        (dict(capture_radius="x"), fpd.FPDArgumentError, "capture_radius must be a positive"),
        (dict(steps=-1), fpd.FPDValueError, "steps must be an integer >= 0, got -1"),
        (dict(steps=2.5), fpd.FPDArgumentError, "steps"),
        (dict(n_runs=0), fpd.FPDValueError, "n_runs must be an integer >= 1, got 0"),
        (dict(method="slow"), fpd.FPDArgumentError, "method must be one of"),
        (dict(model="quadratic"), fpd.FPDArgumentError, "model must be one of"),
        (dict(capture="somewhere"), fpd.FPDArgumentError, "capture must be one of"),
        (dict(capture_radius=-1.0), fpd.FPDValueError, "capture_radius"),
        (dict(saturation=0.0), fpd.FPDValueError, "saturation must be positive"),
        (dict(saturation=[1.0, 2.0, 3.0]), fpd.FPDDimensionError, "saturation"),
        (dict(rng="seed"), fpd.FPDArgumentError, "rng"),
    ]
    for kwargs, exc, match in cases:
        args = dict(lattice=lat, controller=design, x0=0.0, steps=5)
        args.update(kwargs)
        with pytest.raises(exc, match=match):
            simulate_lattice(
                args.pop("lattice"),
                args.pop("controller"),
                args.pop("x0"),
                args.pop("steps"),
                **args,
            )


def test_lattice_without_fixed_point():
    a = np.array([0.2, 2.1, 2.5, 0.1, 2.2])
    lat = fpd.coupled_map_lattice(5, a, 0.4, actuators=[0])
    with pytest.raises(fpd.FPDValueError, match="no fixed point"):
        simulate_lattice(lat, (np.zeros((1, 5)), np.eye(1)), 0.0, 3)


def test_public_names():
    assert fpd.simulate_lattice is simulate_lattice
    assert fpd.LatticeSimulation is LatticeSimulation


# ---------------------------------------------------------------------------------------------
# layout and the controller covariance override


def test_arrays_are_time_last():
    lat, design = global_pinning(a=3.0)
    sim = simulate_lattice(lat, design, 0.25, 7, rng=0, n_runs=3)
    assert sim.t.shape == (8,)
    assert sim.x.shape == (3, 5, 8) and sim.z.shape == (3, 5, 8)
    assert sim.u.shape == sim.active.shape == (3, 2, 7)
    assert sim.process_noise.shape == (3, 5, 7) and sim.controller_noise.shape == (3, 2, 7)
    np.testing.assert_array_equal(sim.x[:, :, 0], np.full((3, 5), 0.25))
    # x_{k+1} = A x_k + B u_k + kappa_k along the last axis (linear model)
    lin = simulate_lattice(lat, design, 0.25, 7, rng=0, model="linear")
    k = 3
    np.testing.assert_allclose(
        lin.x[0, :, k + 1],
        design.A @ lin.x[0, :, k] + design.B @ lin.u[0, :, k] + lin.process_noise[0, :, k],
        atol=1e-15,
    )


def test_controller_cov_override():
    lat, design = global_pinning(a=3.0)
    ref = simulate_lattice(lat, design, 0.1, 20, rng=4, n_runs=2)
    same = simulate_lattice(
        lat, design, 0.1, 20, rng=4, n_runs=2, controller_cov=design.controller_cov
    )
    np.testing.assert_allclose(same.x, ref.x, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(same.controller_noise, ref.controller_noise)
    # the ideal's Gamma = 0.1 I: the same v, scaled by sqrt(0.1) instead of the optimum's
    # smaller factor; scalar, per-input and matrix forms agree
    forms = [0.1, [0.1, 0.1], 0.1 * np.eye(2)]
    runs = [
        simulate_lattice(lat, design, 0.0, 1, rng=4, controller_cov=c, noise=True) for c in forms
    ]
    for r in runs:
        np.testing.assert_allclose(
            r.u[0, :, 0], np.sqrt(0.1) * r.controller_noise[0, :, 0], atol=1e-15
        )
    assert np.all(np.diag(design.controller_cov) < 0.1)


def test_controller_cov_override_distributed(ring):
    lat, dist = ring
    sim = simulate_lattice(lat, dist, 0.0, 1, rng=0, model="linear", controller_cov=0.1)
    np.testing.assert_allclose(
        sim.u[0, :, 0], np.sqrt(0.1) * sim.controller_noise[0, :, 0], atol=1e-15
    )


@pytest.mark.parametrize(
    "cov, exc, match",
    [
        (True, fpd.FPDArgumentError, "controller_cov must be a variance"),
        (np.eye(3), fpd.FPDDimensionError, "controller_cov"),
        ([[1.0, 2.0], [2.0, 1.0]], fpd.FPDValueError, "controller_cov"),
        (-0.1, fpd.FPDValueError, "controller_cov"),
        ("0.1", fpd.FPDArgumentError, "controller_cov"),
    ],
)
def test_controller_cov_errors(cov, exc, match):
    lat, design = global_pinning(a=3.0)
    with pytest.raises(exc, match=match):
        simulate_lattice(lat, design, 0.0, 3, controller_cov=cov)
