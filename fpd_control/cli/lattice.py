"""``lattice``: distributed FPD of a large coupled map lattice and its nonlinear closed loop.

A large (by default chaotic, a = 3.9) ring controlled by ``DistributedFPD``: blocks of
``--block`` nodes with one broadcast actuator each, halo 1; the nonlinear lattice runs
uncontrolled for a third of the steps, then under the saturated feedback.
"""

import argparse
import dataclasses
import os
import sys
import time
import typing
import warnings

import numpy as np

from ..errors import FPDError, SizeLimitError
from .report import FORMATS, figure, fmt_time, print_table, save

__all__ = [
    "run_lattice",
    "lattice_run_name",
    "default_lattice_steps",
    "check_logistic",
    "MAX_CELLS",
]

#: Largest sites x time steps of one simulated trajectory (8 bytes each, several arrays).
MAX_CELLS = 10**8
#: A run counts as captured when max |z - z*| stays below this over its last 10 steps.
CAPTURE_TOL = 0.3
#: Largest number of sites drawn in the space-time picture.
SPACETIME_MAX_SITES = 1000


def default_lattice_steps(nodes):
    """Default ``lattice --steps``: 150, fewer for large lattices (at most ``MAX_CELLS``
    site-steps, at least 30 steps).

    Examples
    --------
    >>> default_lattice_steps(1000), default_lattice_steps(10**6)
    (150, 99)
    """
    return int(max(30, min(150, MAX_CELLS // nodes - 1)))


def run_lattice(
    nodes,
    a=None,
    a_range=None,
    eps=0.33,
    block=2,
    steps=None,
    seed=0,
    out="figures",
    noise=1e-4,
    gamma=0.1,
    saturation=0.2,
    capture_radius=None,
    progress=True,
    stream=None,
    fmt="png",
    dpi=300,
):
    """Distributed FPD of a large coupled map lattice and its nonlinear closed loop.

    Parameters
    ----------
    nodes : int
        Number of sites ``N``.
    a : float, optional
        Logistic parameter of every site (default 3.9).
    a_range : (float, float), optional
        Draw per-site ``a`` uniformly from this interval instead (seeded).
    eps : float
        Coupling strength.
    block : int
        Nodes per subsystem; each has one broadcast actuator ``[1, ..., 1]'`` on its nodes.
    steps : int, optional
        Time steps; feedback is switched on at ``steps // 3``. Default
        :func:`default_lattice_steps` (150 up to 662,251 sites, fewer above).
    seed : int
        Seed of ``a_range``, the initial state (uniform within +-0.05 of ``z*``) and the
        noise.
    out : str
        Folder for the two figures, named after the run's parameters
        (:func:`lattice_run_name`), e.g. ``lattice_N1000_a3.9_eps0.33_block2_seed0_spacetime.png``
        and ``..._convergence.png``.
    noise : float
        Process noise variance per site; also the ideal ``Sigma`` (as in the paper).
    gamma : float
        Ideal controller variance of every subsystem.
    saturation : float
        Actuator limit (0: none).
    capture_radius : float, optional
        Local OGY-style switching radius (see
        :func:`fpd_control.lattice.closed_loop.simulate_lattice`).
    progress : bool
        Progress bar of the message passing.
    stream : file, optional
        Where the summary goes (default ``sys.stdout``).
    fmt : {'png', 'pdf', 'svg'}
        File format of the figures.
    dpi : int
        Resolution of PNG files.

    Returns
    -------
    dict
        The numbers of the printed summary: ``rounds``, ``converged`` and ``stable`` (of
        the distributed design), ``spectral_radius`` (the certificate's radius, or its
        upper bound when there is no estimate), ``kl_rate``,
        ``ratio`` (``D_dist / D_central``, ``nan`` without an exact centralised reference),
        ``design_time``, ``kl_time``, ``central_time`` (seconds), ``final_deviation``
        (``max |z - z*|`` at the last step) and ``captured``; the written ``files`` and the
        two matplotlib ``figures`` (space-time picture, convergence).

    Raises
    ------
    argparse.ArgumentTypeError
        ``block`` larger than ``nodes``, a logistic parameter outside ``(0, 4]`` or an
        unknown ``fmt`` (the command line reports them as bad arguments).
    FPDError
        Values the library refuses, e.g. a ``noise`` or ``gamma`` that is not positive.

    Notes
    -----
    Why switching on with saturation: a linear feedback from the linearisation at ``z*``
    applied without limits to the chaotic lattice drives it far from ``z*``, where the
    linearisation is wrong, and the run diverges (see
    :func:`fpd_control.simulate_lattice`). Limiting ``|u|`` keeps the
    lattice in ``[0, 1]`` while the chaotic orbit is steered into the basin of the linear
    loop; at ``a = 3.9``, ``eps = 0.33``, blocks of 2, ``UMAX = 0.2`` captures typically
    within a few steps. A global capture radius (OGY) would wait for the whole lattice to come
    near ``z*`` at once, which practically never happens for many sites; the local one of
    ``capture_radius`` works per subsystem window.

    Examples
    --------
    A tiny ring (6 sites, 3 subsystems, 6 steps) into a temporary folder:

    >>> import io, os, tempfile
    >>> from fpd_control.cli import lattice_run_name, run_lattice
    >>> with tempfile.TemporaryDirectory() as out:
    ...     summary = run_lattice(6, steps=6, out=out, progress=False, dpi=10,
    ...                           stream=io.StringIO())
    ...     names = sorted(os.listdir(out))
    >>> names == [lattice_run_name(6) + "_convergence.png", lattice_run_name(6) + "_spacetime.png"]
    True
    >>> bool(summary["converged"] and summary["stable"] and summary["ratio"] >= 1)
    True
    """
    stream = sys.stdout if stream is None else stream
    N = nodes
    _check_lattice_options(N, block, a, a_range, fmt)
    os.makedirs(out, exist_ok=True)
    seeds = np.random.SeedSequence(seed).spawn(4)  # [a, x0, noise, init]
    steps = default_lattice_steps(N) if steps is None else steps
    model = _lattice_model(N, a, a_range, eps, block, seeds[0])
    sizes = f"{block}" if N % block == 0 else f"{block} (the last of {N % block})"
    print(
        f"lattice: N = {N}, {model.a_text}, eps = {eps:g}, {model.n_sub} subsystems of {sizes} "
        f"node(s), one broadcast actuator each, halo 1, noise variance {noise:g}",
        file=stream,
    )
    dist, t_design = _lattice_design(model, noise, gamma, progress, stream)
    ref = _lattice_reference(dist)
    response = _lattice_response(model, dist, noise, steps, saturation, capture_radius, seeds[1:3])
    written, figures = _lattice_figures(
        model,
        response,
        dist,
        saturation,
        out,
        fmt,
        dpi,
        lattice_run_name(N, a=a, a_range=a_range, eps=eps, block=block, seed=seed),
    )
    print_table(_lattice_rows(dist, ref, response, t_design, steps), ["quantity", "value"], stream)
    print("wrote " + ", ".join(written), file=stream)
    return {
        "rounds": dist.n_iter_,
        "converged": dist.converged_,
        "stable": dist.stable_,
        "spectral_radius": _certified_radius(dist),
        "kl_rate": ref.kl,
        "ratio": ref.ratio,
        "design_time": t_design,
        "kl_time": ref.kl_time,
        "central_time": ref.central_time,
        "final_deviation": response.final,
        "captured": response.captured,
        "files": written,
        "figures": figures,
    }


def _check_lattice_options(N, block, a, a_range, fmt):
    """The options of :func:`run_lattice` that argparse cannot check on its own."""
    if block > N:
        raise argparse.ArgumentTypeError(f"--block must be at most --nodes = {N}, got {block}")
    for value in ([] if a is None else [a]) + ([] if a_range is None else list(a_range)):
        check_logistic(value)
    if fmt not in FORMATS:
        raise argparse.ArgumentTypeError(f"format must be one of {', '.join(FORMATS)}, got {fmt!r}")


@dataclasses.dataclass(frozen=True)
class _LatticeModel:
    """The lattice of a ``lattice`` run: ``N`` sites, the logistic parameter per site
    (``a_sites``, as the summary writes it: ``a_text``), the coupling ``eps``, the sparse
    Jacobian ``A`` at the fixed point, and the ``labels`` of the ``n_sub`` subsystems of
    ``block`` consecutive sites."""

    N: int
    a_sites: object
    a_text: str
    eps: float
    A: object
    block: int
    labels: np.ndarray
    n_sub: int


def _lattice_model(N, a, a_range, eps, block, seed_a):
    """The lattice: ``a`` of every site (3.9 by default) or drawn from ``a_range``, the
    Jacobian at its fixed point, and blocks of ``block`` consecutive sites."""
    from ..lattice.cml import cml_jacobian, coupled_map_lattice

    if a_range is not None:
        a_sites = np.random.default_rng(seed_a).uniform(a_range[0], a_range[1], N)
        a_text = f"a ~ U({a_range[0]:g}, {a_range[1]:g}) per site"
    else:
        a_sites = 3.9 if a is None else a
        a_text = f"a = {a_sites:g}"
    lat0 = coupled_map_lattice(N, a_sites, eps)  # the fixed point, validated
    A = cml_jacobian(N, a_sites, eps, at=lat0.fixed_point, sparse=True)
    labels = np.arange(N) // block  # blocks of `block` sites
    return _LatticeModel(N, a_sites, a_text, eps, A, block, labels, int(labels[-1]) + 1)


def _lattice_design(model, noise, gamma, progress, stream):
    """The distributed design with the defaults (warnings printed to ``stream``) and the
    seconds it took (construction, fit and certificate)."""
    from ..distributed.estimator import DistributedFPD

    t0 = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        dist = DistributedFPD.from_partition(
            model.A, noise, model.labels, B="broadcast", Gamma=gamma
        )
        dist.fit(progress=progress)  # the defaults
    t_design = time.perf_counter() - t0
    for w in caught:
        if issubclass(w.category, UserWarning):
            print(f"warning: {w.message}", file=stream)
    return dist, t_design


def _certified_radius(dist):
    """The certified spectral radius of the global loop, or its upper bound."""
    cert = dist.certificate_
    return cert.radius if np.isfinite(cert.radius) else cert.upper


class _Reference(typing.NamedTuple):
    """The distributed design's KL rate, its ratio to the exact centralised design's
    (``nan`` with the reason in ``note`` when there is none) and the seconds each took."""

    kl: float
    kl_time: float
    ratio: float
    note: str
    central_time: float


def _lattice_reference(dist):
    """The KL rate of the distributed design against the exact centralised one: the circulant
    design of a homogeneous ring at any size, else the dense one up to 1500 sites."""
    t0 = time.perf_counter()
    kl = dist.kl_rate()
    t_kl = time.perf_counter() - t0
    t0 = time.perf_counter()
    try:
        try:  # the exact circulant design of a homogeneous ring, at any size (fast)
            central = dist.centralised_design(max_n=1)
        except SizeLimitError:  # otherwise dense, up to 1500 sites
            central = dist.centralised_design()
        ratio, note = kl / central.kl_rate, ""
    except FPDError as exc:
        ratio, note = float("nan"), type(exc).__name__
    return _Reference(kl, t_kl, ratio, note, time.perf_counter() - t0)


@dataclasses.dataclass(frozen=True)
class _LatticeResponse:
    """The nonlinear closed loop of a ``lattice`` run: ``x = z - z*`` (N, steps + 1), the
    switch-on step ``t_on``, the largest deviation before it (``chaos``) and at the end
    (``final``), whether it was captured, and the seconds the simulation took."""

    x: np.ndarray
    t_on: int
    chaos: float
    final: float
    captured: bool
    time: float


def _lattice_response(model, dist, noise, steps, saturation, capture_radius, seeds):
    """Simulate the nonlinear lattice from within +-0.05 of ``z*``, uncontrolled for a third
    of the steps, then under the saturated distributed feedback (``seeds``: initial state,
    noise)."""
    from ..lattice import closed_loop
    from ..lattice.cml import coupled_map_lattice

    N = model.N
    lat = coupled_map_lattice(
        N, model.a_sites, model.eps, noise_cov=noise, actuators=dist.input_matrix()
    )
    t_on = steps // 3
    x0 = np.random.default_rng(seeds[0]).uniform(-0.05, 0.05, N)
    t0 = time.perf_counter()
    sim = closed_loop.simulate_lattice(
        lat,
        dist,
        x0,
        steps,
        rng=np.random.default_rng(seeds[1]),
        t_on=t_on,
        saturation=saturation if saturation > 0 else None,
        capture_radius=capture_radius,
        capture="local",
    )
    t_sim = time.perf_counter() - t0
    x = sim.x[0]  # (N, steps + 1), time last
    final = float(np.max(np.abs(x[:, -1]))) if np.all(np.isfinite(x[:, -1])) else float("inf")
    captured = bool(sim.captured(tol=CAPTURE_TOL, last=min(10, steps - t_on))[0])
    chaos = float(np.nanmax(np.abs(x[:, max(t_on - 10, 0) : t_on + 1])))
    return _LatticeResponse(x, t_on, chaos, final, captured, t_sim)


def _lattice_rows(dist, ref, response, t_design, steps):
    """The rows of the ``lattice`` summary table."""
    certified = np.isfinite(dist.certificate_.radius)
    rho_what = (
        "spectral radius rho(A_cl)" if certified else "spectral radius rho(A_cl), upper bound"
    )
    t_on = response.t_on
    return [
        [
            "message-passing rounds",
            f"{dist.n_iter_}" + ("" if dist.converged_ else " (not converged)"),
        ],
        [
            rho_what,
            f"{_certified_radius(dist):.4f}" + ("" if dist.stable_ else " (NOT CERTIFIED STABLE)"),
        ],
        ["KL rate D_dist (nats/step)", f"{ref.kl:.4f}"],
        [
            "D_dist / D_central",
            f"{ref.ratio:.5f}"
            if np.isfinite(ref.ratio)
            else f"not computed ({ref.note or 'unstable'}: heterogeneous lattices above "
            f"1500 sites have no exact centralised reference)",
        ],
        ["design time (construction, fit, certificate)", fmt_time(t_design)],
        ["KL rate time", fmt_time(ref.kl_time)],
        ["centralised design time", fmt_time(ref.central_time)],
        ["simulation time", fmt_time(response.time)],
        [
            f"max |z - z*| before switch-on (t = {max(t_on - 10, 0)}..{t_on})",
            f"{response.chaos:.3f}",
        ],
        [f"final max |z - z*| (t = {steps})", f"{response.final:.4f}"],
        [
            f"captured (max |z - z*| < {CAPTURE_TOL:g} over the last 10 steps)",
            "yes" if response.captured else "no",
        ],
    ]


def lattice_run_name(nodes, *, a=None, a_range=None, eps=0.33, block=2, seed=0):
    """The stem of a ``lattice`` run's file names, made of the run's parameters.

    Runs on other lattices, blocks or seeds get other names; the other options (``steps``,
    ``noise``, ``gamma``, ``saturation``, ``capture_radius``) are not in the name, so runs
    that differ only in them write the same files.

    Parameters
    ----------
    nodes : int
        Number of sites ``N``.
    a : float, optional
        Logistic parameter of every site (default 3.9, as :func:`run_lattice`'s).
    a_range : (float, float), optional
        Interval of the per-site ``a``; the name then carries it instead of ``a``.
    eps : float
        Coupling strength.
    block : int
        Nodes per subsystem.
    seed : int
        Seed of the run.

    Returns
    -------
    str
        ``lattice_N{nodes}_a{a}_eps{eps}_block{block}_seed{seed}`` (``a{lo}-{hi}`` for
        ``a_range``), ``a`` and ``eps`` in ``%g`` form; :func:`run_lattice` appends
        ``_spacetime`` and ``_convergence`` and the format's extension.

    Examples
    --------
    >>> lattice_run_name(1000, a=3.9)
    'lattice_N1000_a3.9_eps0.33_block2_seed0'
    >>> lattice_run_name(20, a_range=(3.8, 3.95), seed=4)
    'lattice_N20_a3.8-3.95_eps0.33_block2_seed4'
    """
    a_tag = (
        f"a{a_range[0]:g}-{a_range[1]:g}"
        if a_range is not None
        else f"a{3.9 if a is None else a:g}"
    )
    return f"lattice_N{nodes}_{a_tag}_eps{eps:g}_block{block}_seed{seed}"


def _lattice_figures(model, response, dist, saturation, out, fmt, dpi, stem):
    """The space-time picture of ``x = z - z*`` (diverging, symmetric-log colours centred at
    0) and the message-passing convergence (residual and spectral radius in two panels)."""
    from .. import plotting

    x, t_on, N = response.x, response.t_on, model.N
    written = []
    shown = min(N, SPACETIME_MAX_SITES)
    fig, ax = figure(figsize=(10, 4.8))
    limit = f", |u| <= {saturation:g}" if saturation > 0 else ""
    with np.errstate(invalid="ignore"):
        shown_x = np.where(np.isfinite(x[:shown]), x[:shown], np.nan)
    plotting.plot_spacetime(
        shown_x,
        ax=ax[0, 0],
        t_on=t_on,
        norm="symlog",
        label="deviation $z - z^*$",
        title=(
            f"{model.a_text}, eps = {model.eps:g}, N = {N}"
            + (f" (sites 0-{shown - 1} shown)" if shown < N else "")
            + f": uncontrolled, then distributed FPD{limit} from t = {t_on}"
        ),
    )
    save(fig, out, f"{stem}_spacetime.{fmt}", written, dpi)
    conv, ax = figure(2, 1, figsize=(7.5, 5.6), sharex=True)
    plotting.plot_convergence(
        dist, ax=list(ax[:, 0]), title=f"message passing, N = {N}, blocks of {model.block}"
    )
    save(conv, out, f"{stem}_convergence.{fmt}", written, dpi)
    return written, [fig, conv]


def check_logistic(a):
    """``a`` inside the logistic map's invariant range, ``0 < a <= 4``."""
    if not 0 < a <= 4:
        raise argparse.ArgumentTypeError(
            f"a must be in (0, 4], got {a:g}: the logistic map f(z) = a z (1 - z) keeps "
            "[0, 1] invariant only for 0 <= a <= 4 (for a > 4 it sends part of [0, 1] outside "
            "and the lattice diverges), and a = 0 has no fixed point 1 - 1/a"
        )
    return a
