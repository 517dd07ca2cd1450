"""Every public callable fed malformed input: a project error or a finite answer, in time.

The rule of the package ("every number right or refused"): bad input gets an
:class:`fpd_control.FPDError` whose message names the argument, never a raw numpy, scipy,
slycot, python-control or OS exception, never a silent NaN, never a hang; and a request
whose size would exceed the memory budget is refused with :class:`fpd_control.SizeLimitError`
before anything is allocated.

:data:`CASES` holds one small working call of every public callable (the functions and
classes of ``fpd_control.__all__``, the main methods of its result and estimator classes,
``fpd_control.numerics.__all__``, ``fpd_control.lattice.networks`` and
``fpd_control.plotting``) and the kind of each argument. For each argument the test
substitutes every malformed value of its kind (:func:`corruptions`): complex, NaN and Inf
entries, wrong shapes (a row too few or too many, 1-D for 2-D, 3-D), empty arrays, strings,
``None`` where it is not a default, booleans for numbers, negative and zero sizes, huge
sizes (10**9 nodes or steps, which must be refused by the memory budget, not attempted),
unknown options. Each call must raise an ``FPDError`` or, for a substitute that is in fact
valid (a scalar covariance, a 1-D vector where a matrix is accepted), return a finite
result; each runs under an alarm (:data:`CALL_SECONDS`) and a cap on the address space
(:data:`HEADROOM`), so that a hang or an allocation the budget should have refused fails the
test instead of the machine. After the substitutes the valid call is repeated and must
return what it returned before (a failed call loses nothing). A hypothesis test then moves
the bad entry and the wrong shape around (:func:`test_bad_entries_anywhere`).
"""

import contextlib
import dataclasses
import functools
import inspect
import math
import numbers
import os
import signal
import tempfile
import types
import warnings

import control
import matplotlib
import numpy as np
import pytest
import scipy.sparse
from hypothesis import given, settings
from hypothesis import strategies as st

import fpd_control as fpd
import fpd_control.lattice.networks as networks
import fpd_control.numerics as numerics
import fpd_control.plotting as plotting

matplotlib.use("Agg")

#: Seconds a single call may take (the machine is shared; every valid call here takes
#: well under 0.5 s alone).
CALL_SECONDS = 8
#: Address space a call may add, in bytes: any allocation past it fails with a raw
#: ``MemoryError`` (a finding) instead of exhausting the machine.
HEADROOM = 3 * 2**30
#: Kinds of results: finite numbers, or for a case with ``inf_ok`` also ``inf`` (the KL
#: rate of an unstable loop), with ``nan_ok`` also NaN (documented "never happened").

A2 = np.array([[1.1, 0.2], [0.0, 0.9]])
B2 = np.array([[0.0], [1.0]])
S2 = 0.1 * np.eye(2)
G1 = np.array([[0.5]])
C1 = np.array([[1.0, 0.0]])


# ---------------------------------------------------------------------------------------------
# The malformed values of each kind of argument


@dataclasses.dataclass(frozen=True)
class Bad:
    """A malformed value: ``refuse`` (must raise an ``FPDError``; else it may be valid and
    must then give a finite result), ``size_limit`` (must raise ``SizeLimitError``)."""

    label: str
    value: object
    refuse: bool = True
    size_limit: bool = False


def _nan_at(V, index=0):
    W = np.array(V, dtype=float)
    W.flat[index] = np.nan
    return W


def _inf_at(V, index=-1):
    W = np.array(V, dtype=float)
    W.flat[index] = np.inf
    return W


def _array_bads(V):
    """Bad entries of any numeric array ``V`` (kept in its shape), and non-arrays."""
    V = np.asarray(V, dtype=float)
    return [
        Bad("complex", V + 1j),
        Bad("nan", _nan_at(V)),
        Bad("inf", _inf_at(V)),
        Bad("-inf", -_inf_at(V)),
        Bad("numeric strings", V.astype(str)),
        Bad("string", "abc"),
        Bad("None", None),
        Bad("object", object()),
        Bad("dict", {"a": 1}),
        Bad("ragged", [[1.0, 2.0], [3.0]]),
        Bad("empty", np.zeros((0, 0)), refuse=False),
        Bad("huge values", V * 1e300 + 1e300, refuse=False),
        Bad("booleans", V != 0, refuse=False),
    ]


def matrix(V):
    """A 2-D array argument: bad entries and every wrong shape (which may be valid)."""
    V = np.asarray(V, dtype=float)
    r, c = V.shape
    return _array_bads(V) + [
        Bad("row short", V[:-1], refuse=False),
        Bad("row extra", np.vstack([V, V[:1]]), refuse=False),
        Bad("column extra", np.hstack([V, V[:, :1]]), refuse=False),
        Bad("1-D", V.ravel(), refuse=False),
        Bad("3-D", np.stack([V, V]), refuse=False),
        Bad("scalar", 1.0, refuse=False),
        Bad("empty rows", np.zeros((0, c)), refuse=False),
        Bad("sparse nan", scipy.sparse.csr_matrix(_nan_at(V) + 0 * np.eye(r, c))),
    ]


def vector(V):
    """A 1-D array argument."""
    V = np.atleast_1d(np.asarray(V, dtype=float))
    return _array_bads(V) + [
        Bad("short", V[:-1], refuse=False),
        Bad("long", np.r_[V, V[:1]], refuse=False),
        Bad("2-D", np.vstack([V, V]), refuse=False),
        Bad("scalar", 0.5, refuse=False),
    ]


def stack(V):
    """A 3-D stack of matrices."""
    V = np.asarray(V, dtype=float)
    return _array_bads(V) + [
        Bad("stack short", V[:-1], refuse=False),
        Bad("2-D", V[0], refuse=False),
        Bad("4-D", V[None], refuse=False),
        Bad("rows short", V[:, :-1], refuse=False),
    ]


def sparse(V):
    """A sparse or dense matrix argument (a network)."""
    D = V.toarray() if scipy.sparse.issparse(V) else np.asarray(V, dtype=float)
    S = scipy.sparse.csr_matrix(D)
    cplx = S.astype(complex)
    cplx.data = cplx.data + 1j
    return matrix(D) + [
        Bad("sparse complex", cplx),
        Bad("sparse inf", scipy.sparse.csr_matrix(_inf_at(D, 0) + 0 * D)),
        Bad("sparse wrong shape", S[:-1], refuse=False),
        Bad("sparse empty", scipy.sparse.csr_matrix((0, 0)), refuse=False),
    ]


def real(v, *, positive=False, nonnegative=False):
    """A real scalar; ``positive``/``nonnegative``: so must it be."""
    out = [
        Bad("complex", complex(v, 1.0)),
        Bad("nan", math.nan),
        Bad("inf", math.inf, refuse=False),
        Bad("-inf", -math.inf),
        Bad("string", "0.5"),
        Bad("None", None),
        Bad("bool", True),
        Bad("array", np.array([v, v]), refuse=False),
        Bad("object", object()),
        Bad("huge", 1e300, refuse=False),
        Bad("negative", -abs(v) - 1.0, refuse=positive or nonnegative),
        Bad("zero", 0.0, refuse=positive),
    ]
    return out


def count(v, *, budget=False, minimum=1):
    """An integer (a size, a number of steps, an index); ``budget``: a size whose memory
    the budget must bound (10**9 refused with ``SizeLimitError``)."""
    return [
        Bad("float", 2.5),
        Bad("integral float", float(v), refuse=False),
        Bad("string", "3"),
        Bad("None", None),
        Bad("bool", True),
        Bad("nan", math.nan),
        Bad("complex", 1j),
        Bad("negative", -1, refuse=minimum >= 0),
        Bad("zero", 0, refuse=minimum > 0),
        Bad("huge", 10**9, refuse=budget, size_limit=budget),
        Bad("overflow", 2**70, refuse=budget, size_limit=budget),
        Bad("array", np.array([v, v])),
    ]


def option(v):
    """A string option with a fixed set of choices."""
    return [
        Bad("unknown", "no-such-option"),
        Bad("int", 3),
        Bad("None", None),
        Bad("list", [v]),
        Bad("upper case", str(v).upper() if isinstance(v, str) else "X", refuse=False),
    ]


def flag(v):
    """A boolean switch: only ``True``/``False`` (a string ``"False"`` is truthy)."""
    return [
        Bad("string", "False"),
        Bad("None", None),
        Bad("int 2", 2),
        Bad("array", np.array([True, False])),
        Bad("numpy bool", np.bool_(v), refuse=False),
    ]


def rng(v):
    """A random source: ``None``, a non-negative int or a Generator."""
    return [
        Bad("string", "seed"),
        Bad("negative", -1),
        Bad("float", 1.5),
        Bad("object", object()),
        Bad("bool", True),
        Bad("legacy RandomState", np.random.RandomState(0), refuse=False),
    ]


def name(v):
    """A system name or a label string."""
    return [Bad("int", 3), Bad("list", ["a"]), Bad("bytes", b"x"), Bad("object", object())]


def labels(v):
    """Signal labels: a format string in ``{i}`` or a list of strings."""
    n = len(v) if isinstance(v, (list, tuple)) else 2
    return [
        Bad("int", 3),
        Bad("short list", ["a"] * max(n - 1, 0) if n > 1 else []),
        Bad("long list", [f"a{k}" for k in range(n + 1)]),
        Bad("bad format", "x[{j}]"),
        Bad("non-strings", list(range(n))),
        Bad("object", object()),
    ]


def dt(v):
    """A sampling time: positive, or ``True``."""
    return [
        Bad("zero", 0),
        Bad("negative", -1.0),
        Bad("nan", math.nan),
        Bad("inf", math.inf),
        Bad("string", "1"),
        Bad("False", False),
        Bad("complex", 1j),
        Bad("array", np.array([1.0, 1.0])),
    ]


def indices(v, size):
    """Node or site indices into ``0 .. size - 1``."""
    return [
        Bad("negative", [-1]),
        Bad("out of range", [size]),
        Bad("float", [0.5]),
        Bad("bool", [True]),
        Bad("2-D", [[0, 1]], refuse=False),
        Bad("string", "a"),
        Bad("None", None),
        Bad("empty", [], refuse=False),
        Bad("huge", [10**9]),
        Bad("nan", [math.nan]),
        Bad("repeated", [0, 0], refuse=False),
    ]


def obj(v):
    """An object argument (a design, a controller, a system, a fitted estimator)."""
    return [
        Bad("None", None),
        Bad("string", "abc"),
        Bad("float", 1.0),
        Bad("array", np.eye(2)),
        Bad("object", object()),
        Bad("continuous system", control.ss(-np.eye(2), np.ones((2, 1)), np.eye(2), 0)),
        Bad("transfer function", control.tf([1], [1, 0.5], True)),
    ]


def path(v):
    """A file path."""
    d = tempfile.mkdtemp(prefix="fpd-malformed-")
    garbage = os.path.join(d, "garbage.npz")
    with open(garbage, "wb") as f:
        f.write(b"not a design file")
    return [
        Bad("None", None),
        Bad("int", 3.5),
        Bad("missing folder", os.path.join(d, "no", "such", "file.npz")),
        Bad("directory", d),
        Bad("garbage file", garbage, refuse=False),
        Bad("empty string", ""),
        Bad("object", object()),
    ]


KINDS = {
    "matrix": matrix,
    "cov": matrix,
    "vector": vector,
    "stack": stack,
    "sparse": sparse,
    "real": real,
    "positive": functools.partial(real, positive=True),
    "nonnegative": functools.partial(real, nonnegative=True),
    "count": count,
    "index": functools.partial(count, minimum=0),
    "signed": functools.partial(count, minimum=-1),
    "size": functools.partial(count, budget=True),
    "steps": functools.partial(count, budget=True, minimum=0),
    "option": option,
    "flag": flag,
    "rng": rng,
    "name": name,
    "labels": labels,
    "dt": dt,
    "obj": obj,
    "path": path,
}


def corruptions(kind, valid, optional):
    """The malformed values of ``kind`` for an argument whose valid value is ``valid``;
    ``None`` is valid for an ``optional`` argument (its default)."""
    if kind.startswith("indices"):
        bads = indices(valid, int(kind.split(":")[1]))
    else:
        bads = KINDS[kind](valid)
    return [
        dataclasses.replace(b, refuse=False) if b.value is None and optional else b for b in bads
    ]


# ---------------------------------------------------------------------------------------------
# The valid objects the calls need, built once


@functools.cache
def fx():
    """Shared valid objects: designs, controllers, systems, fitted estimators, results."""
    ns = types.SimpleNamespace()
    ns.design = fpd.fpd_design(A2, B2, Sigma=S2, Gamma=G1)
    ns.ctrl = fpd.FPDController(ns.design)
    ns.plant = control.ss(A2, B2, np.eye(2), 0, dt=1)
    ns.plant_y = control.ss(A2, B2, C1, 0, dt=1)
    ns.ctrl_cl, ns.clsys = fpd.create_fpd_iosystem(A2, B2, S2, G1)
    ns.sim = fpd.simulate(ns.clsys, [1.0, -1.0], 10, n_runs=3, rng=0)
    ns.odesign = fpd.fpd_output_design(ns.plant_y, S2, G1, 0.1 * np.eye(2), [[0.05]])
    ns.octrl, ns.oclsys = fpd.create_fpd_output_iosystem(ns.plant_y, ns.odesign)
    ns.estimator = fpd.kalman_estimator(ns.odesign)
    ns.ring = fpd.cml_jacobian(6, 3.0, 0.33)
    ns.subs = [
        fpd.Subsystem([0, 1, 2], np.ones((3, 1)), 0.1),
        fpd.Subsystem([3, 4, 5], np.ones((3, 1)), 0.1),
    ]
    ns.dist = fpd.DistributedFPD(ns.ring, 1e-3, ns.subs).fit()
    ns.dout = fpd.distributed_output_design(ns.dist, np.eye(6), 1e-3)
    ns.lattice = fpd.coupled_map_lattice(5, 3.0, 0.33, noise_cov=1e-3, actuators=[0, 4])
    ns.lat_design = fpd.fpd_design(
        fpd.cml_jacobian(5, 3.0, 0.33),
        ns.lattice.actuators,
        Sigma=1e-3 * np.eye(5),
        Gamma=0.1 * np.eye(2),
    )
    ns.latsim = fpd.simulate_lattice(ns.lattice, ns.lat_design, 0.25, 20, rng=0, n_runs=2)
    ns.ring8 = fpd.cml_jacobian(8, 3.9, 0.33)
    ns.folder = tempfile.mkdtemp(prefix="fpd-malformed-")
    ns.design_file = os.path.join(ns.folder, "design.npz")
    ns.design.save(ns.design_file)
    Acl = ns.design.A - ns.design.B @ ns.design.K
    ns.Acl = Acl
    ns.stack_A = np.stack([A2, 0.5 * A2])
    ns.stack_B = np.stack([B2, B2])
    ns.stack_Q = np.stack([np.eye(2), 2 * np.eye(2)])
    ns.stack_R = np.stack([G1, G1])
    ns.P = fpd.dfpd(A2, B2, np.eye(2), np.eye(1))[1]
    ns.trace_weight = numerics.TraceWeight(
        scipy.sparse.identity(2, format="csr"),
        scipy.sparse.csr_matrix(ns.design.K),
        scipy.sparse.csr_matrix(np.eye(1)),
    )
    return ns


# ---------------------------------------------------------------------------------------------
# The table: one valid call per public callable, and the kind of each argument


@dataclasses.dataclass(frozen=True)
class Case:
    """``make()`` returns ``(callable, positional [(name, value)], keywords {name: value})``
    of a valid call; ``kinds`` maps each fuzzed argument to its kind."""

    make: object
    kinds: dict
    inf_ok: bool = False
    nan_ok: bool = False
    xfail: dict = dataclasses.field(default_factory=dict)  # argument -> reason ("*": all)
    #: Complex entries are valid (the building blocks of the circulant design).
    complex_ok: bool = False
    #: NaN/Inf entries are valid and documented to give a "not stable"/``inf`` answer.
    nonfinite_ok: bool = False
    #: argument -> labels of malformed values that are in fact valid for this callable.
    ok: dict = dataclasses.field(default_factory=dict)


def case(
    make,
    inf_ok=False,
    nan_ok=False,
    xfail=None,
    complex_ok=False,
    nonfinite_ok=False,
    ok=None,
    **kinds,
):
    return Case(make, kinds, inf_ok, nan_ok, xfail or {}, complex_ok, nonfinite_ok, ok or {})


_COMPLEX = {"complex", "sparse complex"}
_NONFINITE = {"nan", "inf", "-inf", "sparse nan", "sparse inf"}


def _allowed(c, arg, bads):
    """``bads`` with the values that are valid for case ``c`` marked so (not to be refused)."""
    valid = set(c.ok.get(arg, ()))
    valid |= _COMPLEX if c.complex_ok else set()
    valid |= _NONFINITE if c.nonfinite_ok else set()
    return [dataclasses.replace(b, refuse=False) if b.label in valid else b for b in bads]


def _kw(**kw):
    return kw


CASES = {
    # -- global design ----------------------------------------------------------------------
    "dfpd": case(
        lambda: (fpd.dfpd, [("A", A2), ("B", B2)], _kw(Sigma=S2, Gamma=G1, method="scipy")),
        A="matrix",
        B="matrix",
        Sigma="cov",
        Gamma="cov",
        method="option",
    ),
    "dfpd(sys)": case(
        lambda: (fpd.dfpd, [("sys", fx().plant), ("Sigma", S2), ("Gamma", G1)], {}),
        sys="obj",
    ),
    "dfpd(ideal_gain)": case(
        lambda: (
            fpd.dfpd,
            [("A", A2), ("B", B2), ("Sigma", S2), ("Gamma", G1)],
            _kw(ideal_gain=np.array([[0.5, 0.0]]), integral_action=None),
        ),
        ideal_gain="matrix",
    ),
    "fpd_design": case(
        lambda: (
            fpd.fpd_design,
            [("A", A2), ("B", B2)],
            _kw(
                Sigma=S2,
                Gamma=G1,
                noise_cov=0.2 * np.eye(2),
                ideal_state=np.array([0.1, 0.0]),
                ideal_input=np.array([0.05]),
                method=None,
                memory_limit=2**30,
            ),
        ),
        A="matrix",
        B="matrix",
        Sigma="cov",
        Gamma="cov",
        noise_cov="cov",
        ideal_state="vector",
        ideal_input="vector",
        memory_limit="count",
    ),
    "fpd_design(horizon)": case(
        lambda: (
            fpd.fpd_design,
            [("A", A2), ("B", B2), ("Sigma", S2), ("Gamma", G1)],
            {"horizon": 5},
        ),
        nan_ok=True,  # kl_rate is documented nan for a finite horizon
        horizon="size",
    ),
    "fpd_design(integral_action)": case(
        lambda: (
            fpd.fpd_design,
            [("A", A2), ("B", B2), ("Sigma", 0.1), ("Gamma", 0.5)],
            _kw(integral_action=np.array([[1.0, 0.0]])),
        ),
        integral_action="matrix",
    ),
    "ideal_from_lqr": case(
        lambda: (
            fpd.ideal_from_lqr,
            [("Q", np.eye(2)), ("R", np.array([[2.0]])), ("N", np.array([[0.3], [0.1]]))],
            {},
        ),
        Q="cov",
        R="cov",
        N="matrix",
    ),
    "FPDDesign.save": case(
        lambda: (fx().design.save, [("path", os.path.join(fx().folder, "out.npz"))], {}),
        path="path",
    ),
    "FPDDesign.load": case(
        lambda: (fpd.FPDDesign.load, [("path", fx().design_file)], {}),
        path="path",
    ),
    # -- the randomised controller ------------------------------------------------------------
    "FPDController": case(
        lambda: (
            fpd.FPDController,
            [("design", fx().design)],
            _kw(dt=1, name="c", offset_input=False, reference=True, inputs=None, outputs=["u0"]),
        ),
        design="obj",
        dt="dt",
        name="name",
        offset_input="flag",
        reference="flag",
        outputs="labels",
    ),
    "FPDController.from_gain": case(
        lambda: (
            fpd.FPDController.from_gain,
            [("gain", np.array([[0.5, 0.1]])), ("controller_cov", np.array([[0.2]]))],
            _kw(offset=np.array([0.1]), dt=True, name=None),
        ),
        gain="matrix",
        controller_cov="cov",
        offset="vector",
        dt="dt",
    ),
    "FPDController.mean": case(
        lambda: (fx().ctrl.mean, [("x", np.array([1.0, -2.0]))], {}),
        x="vector",
    ),
    "FPDController.draw": case(
        lambda: (fx().ctrl.draw, [("x", np.ones((3, 2)))], _kw(rng=0)),
        x="matrix",
        rng="rng",
    ),
    "FPDController.logpdf": case(
        lambda: (fx().ctrl.logpdf, [("u", np.array([0.3])), ("x", np.array([1.0, -2.0]))], {}),
        inf_ok=True,  # the log density of a control 1e300 away underflows to -inf
        u="vector",
        x="vector",
    ),
    "fpd_controller": case(
        lambda: (
            fpd.fpd_controller,
            [("A", A2), ("B", B2), ("Sigma", S2), ("Gamma", G1)],
            _kw(name="c", dt=1),
        ),
        A="matrix",
        Sigma="cov",
        name="name",
        dt="dt",
    ),
    "create_fpd_iosystem": case(
        lambda: (
            fpd.create_fpd_iosystem,
            [("sys", fx().plant), ("Sigma", S2), ("Gamma", G1)],
            _kw(xd_labels="xd[{i}]", control_indices=None, name="c", feedfwd_pattern="trajgen"),
        ),
        sys="obj",
        Sigma="cov",
        Gamma="cov",
        xd_labels="labels",
        name="name",
        feedfwd_pattern="option",
    ),
    "create_fpd_iosystem(gain)": case(
        lambda: (
            fpd.create_fpd_iosystem,
            [("sys", fx().plant)],
            _kw(gain=fx().design.K, controller_cov=fx().design.controller_cov),
        ),
        gain="matrix",
        controller_cov="cov",
    ),
    "kl_rate": case(
        lambda: (
            fpd.kl_rate,
            [("A", A2), ("B", B2), ("K", fx().design.K), ("controller_cov", G1)],
            _kw(Sigma=S2, Gamma=G1, noise_cov=S2, k0=np.zeros(1), ideal_state=np.zeros(2)),
        ),
        inf_ok=True,
        A="matrix",
        B="matrix",
        K="matrix",
        controller_cov="cov",
        Sigma="cov",
        Gamma="cov",
        noise_cov="cov",
        k0="vector",
        ideal_state="vector",
    ),
    # -- simulation --------------------------------------------------------------------------
    "simulate": case(
        lambda: (
            fpd.simulate,
            [("system", fx().clsys), ("x0", np.array([1.0, -1.0])), ("steps", 10)],
            _kw(noise_cov=0.1 * np.eye(2), n_runs=3, rng=0, memory_limit=2**30, progress=False),
        ),
        system="obj",
        x0="vector",
        steps="size",
        noise_cov="cov",
        n_runs="size",
        rng="rng",
        memory_limit="count",
        progress="flag",
    ),
    "simulate(controller)": case(
        lambda: (
            fpd.simulate,
            [("system", (A2, B2)), ("x0", np.array([1.0, -1.0])), ("steps", 5)],
            _kw(controller=fx().design, rng=0),
        ),
        controller="obj",
    ),
    "SimulationResult.settling_step": case(
        lambda: (fx().sim.settling_step, [("tol", 0.02)], _kw(reference=1.0)),
        tol="positive",
        reference="positive",
    ),
    "SimulationResult.state_covariance": case(
        lambda: (fx().sim.state_covariance, [("step", -1)], {}),
        step="signed",
    ),
    # -- output feedback ---------------------------------------------------------------------
    "fpd_output_design": case(
        lambda: (
            fpd.fpd_output_design,
            [
                ("sys", fx().plant_y),
                ("Sigma", S2),
                ("Gamma", G1),
                ("QN", 0.1 * np.eye(2)),
                ("RN", np.array([[0.05]])),
            ],
            _kw(ideal_state=np.zeros(2), method=None),
        ),
        sys="obj",
        Sigma="cov",
        QN="cov",
        RN="cov",
        ideal_state="vector",
    ),
    "kalman_estimator": case(
        lambda: (
            fpd.kalman_estimator,
            [("design", fx().odesign)],
            _kw(form="filter", name="est", measurement_labels=["y[0]"]),
        ),
        design="obj",
        form="option",
        name="name",
        measurement_labels="labels",
    ),
    "create_fpd_output_iosystem": case(
        lambda: (
            fpd.create_fpd_output_iosystem,
            [("sys", fx().plant_y), ("design", fx().odesign)],
            _kw(estimator=fx().estimator, name="c"),
        ),
        sys="obj",
        design="obj",
        estimator="obj",
        name="name",
    ),
    "output_feedback_loop": case(
        lambda: (
            fpd.output_feedback_loop,
            [
                ("sys", fx().plant_y),
                ("K", fx().odesign.K),
                ("controller_cov", fx().odesign.controller_cov),
                ("estimator", fx().estimator),
            ],
            _kw(name="c"),
        ),
        sys="obj",
        K="matrix",
        controller_cov="cov",
        estimator="obj",
    ),
    "evaluate_output_feedback": case(
        lambda: (
            fpd.evaluate_output_feedback,
            [("sys", fx().plant_y), ("controller", fx().octrl)],
            _kw(
                Sigma=S2,
                Gamma=G1,
                QN=0.1 * np.eye(2),
                RN=np.array([[0.05]]),
                ideal_state=np.zeros(2),
                max_order=2000,
            ),
        ),
        inf_ok=True,
        sys="obj",
        controller="obj",
        Sigma="cov",
        QN="cov",
        RN="cov",
        ideal_state="vector",
        max_order="count",  # a cap on the loop's size, not an allocation
    ),
    "output_feedback_kl_rate": case(
        lambda: (
            fpd.output_feedback_kl_rate,
            [("sys", fx().plant_y), ("controller", fx().octrl)],
            _kw(Sigma=S2, Gamma=G1, QN=0.1 * np.eye(2), RN=np.array([[0.05]])),
        ),
        inf_ok=True,
        controller="obj",
        Gamma="cov",
        RN="cov",
    ),
    "simulate_output_feedback": case(
        lambda: (
            fpd.simulate_output_feedback,
            [("clsys", fx().oclsys), ("x0", np.array([1.0, -1.0, 0.0, 0.0])), ("steps", 10)],
            _kw(n_runs=2, rng=0, noise_cov=0.1 * np.eye(2)),
        ),
        clsys="obj",
        x0="vector",
        steps="size",
        n_runs="size",
        rng="rng",
        noise_cov="cov",
    ),
    # -- distributed design -------------------------------------------------------------------
    "Subsystem": case(
        lambda: (
            fpd.Subsystem,
            [("own", [0, 1, 2]), ("B", np.ones((3, 1))), ("Gamma", 0.1)],
            _kw(external=[3]),
        ),
        ok={"external": ("out of range", "huge")},  # the global size is not known yet
        own="indices:1000000000000",
        B="matrix",
        Gamma="positive",
        external="indices:1000000000000",
    ),
    "DistributedFPD": case(
        lambda: (
            fpd.DistributedFPD,
            [("A", fx().ring), ("Sigma", 1e-3), ("subsystems", fx().subs)],
            _kw(halo=1, external_weight=0.5, dt=1),
        ),
        A="sparse",
        Sigma="positive",
        subsystems="obj",
        halo="index",
        external_weight="nonnegative",
        dt="dt",
    ),
    "DistributedFPD.from_partition": case(
        lambda: (
            fpd.DistributedFPD.from_partition,
            [("A", fx().ring), ("Sigma", 1e-3), ("labels", np.array([0, 0, 0, 1, 1, 1]))],
            _kw(B="broadcast", Gamma=0.1, halo=1),
        ),
        A="sparse",
        Sigma="positive",
        labels="vector",
        B="option",
        Gamma="positive",
        halo="index",
    ),
    "DistributedFPD.fit": case(
        lambda: (
            fpd.DistributedFPD(fx().ring, 1e-3, fx().subs).fit,
            [],
            _kw(
                max_iter=50,
                tol=1e-8,
                damping=1.0,
                init="zero",
                rng=0,
                progress=False,
                solver="auto",
                adaptive=True,
                timeout=60.0,
                track_radius=200,
            ),
        ),
        ok={"timeout": ("None",)},  # no time limit
        max_iter="count",
        tol="positive",
        damping="positive",
        init="option",
        rng="rng",
        progress="flag",
        solver="option",
        adaptive="flag",
        timeout="positive",
        track_radius="index",
    ),
    "DistributedFPD.kl_rate": case(
        lambda: (fx().dist.kl_rate, [("noise_cov", 1e-3)], _kw(tol=1e-10, max_terms=10000)),
        inf_ok=True,
        noise_cov="positive",
        ok={"tol": ("zero",)},  # 0: the whole finite series
        tol="positive",
        max_terms="count",  # a cap on the terms, not an allocation
    ),
    "DistributedFPD.spectral_radius": case(
        lambda: (fx().dist.spectral_radius, [("method", "dense")], _kw(certificate=False)),
        method="option",
        certificate="flag",
    ),
    "DistributedFPD.certify": case(
        lambda: (fx().dist.certify, [("timeout", 5.0)], {}),
        timeout="positive",
    ),
    "DistributedFPD.closed_loop": case(
        lambda: (fx().dist.closed_loop, [], _kw(memory_limit=2**30)),
        memory_limit="count",
    ),
    "DistributedFPD.centralised_design": case(
        lambda: (fx().dist.centralised_design, [], _kw(noise_cov=1e-3, method=None, max_n=100)),
        noise_cov="positive",
        max_n="count",
    ),
    "DistributedFPD.window": case(
        lambda: (fx().dist.window, [("i", 0)], {}),
        i="index",
    ),
    "DistributedFPD.local_problem": case(
        lambda: (fx().dist.local_problem, [("i", 1)], _kw(model=fx().dist.local_models_[1])),
        i="index",
        model="matrix",
    ),
    "distributed_output_design": case(
        lambda: (
            fpd.distributed_output_design,
            [("dist", fx().dist), ("C", np.eye(6)), ("RN", 1e-3)],
            _kw(QN=1e-3, external_noise="estimation", max_iter=100, tol=1e-10, compare=False),
        ),
        inf_ok=True,  # kl_rate inf when the loop is not stable (stable=False)
        dist="obj",
        C="matrix",
        RN="positive",
        QN="positive",
        external_noise="option",
        max_iter="count",
        tol="positive",
        compare="flag",
    ),
    "partition": case(
        lambda: (fpd.partition, [("A", fx().ring8)], _kw(block_size=3, method="bfs")),
        A="sparse",
        block_size="count",
        method="option",
    ),
    "partition(n_parts)": case(
        lambda: (fpd.partition, [("A", fx().ring8)], _kw(n_parts=3)),
        n_parts="count",
    ),
    "circulant_design": case(
        lambda: (
            fpd.circulant_design,
            [
                ("A", fx().ring8),
                ("block", 2),
                ("B", np.ones((2, 1))),
                ("Sigma", 1e-3),
                ("Gamma", 0.1),
            ],
            _kw(noise_cov=1e-3, method=None),
        ),
        A="matrix",
        block="count",
        B="matrix",
        Sigma="positive",
        Gamma="positive",
        noise_cov="positive",
    ),
    # -- coupled map lattices ----------------------------------------------------------------
    "coupled_map_lattice": case(
        lambda: (
            fpd.coupled_map_lattice,
            [("L", 5), ("a", 3.9), ("eps", 0.33)],
            _kw(noise_cov=1e-3, actuators=[0, 4], name="lat", memory_limit=2**30),
        ),
        L="size",
        a="real",
        eps="nonnegative",
        noise_cov="nonnegative",
        actuators="indices:5",
        name="name",
        memory_limit="count",
    ),
    "coupled_map_lattice(a)": case(
        lambda: (
            fpd.coupled_map_lattice,
            [("L", 4), ("a", np.array([3.8, 3.9, 3.85, 3.95]))],
            {"eps": 0.33},
        ),
        a="vector",
    ),
    "cml_jacobian": case(
        lambda: (fpd.cml_jacobian, [("L", 5), ("a", 3.0), ("eps", 0.33)], _kw(sparse=False)),
        L="size",
        a="real",
        eps="nonnegative",
        sparse="flag",
    ),
    "cml_jacobian(at)": case(
        lambda: (
            fpd.cml_jacobian,
            [("L", 3), ("a", 3.0), ("eps", 0.33)],
            _kw(at=np.array([0.5, 0.6, 0.7])),
        ),
        at="vector",
    ),
    "cml_fixed_point": case(
        lambda: (fpd.cml_fixed_point, [("a", np.array([3.8, 3.9, 3.85, 3.95]))], _kw(eps=0.33)),
        a="vector",
        eps="nonnegative",
    ),
    "pinning_matrix": case(
        lambda: (fpd.pinning_matrix, [("L", 5), ("sites", [0, 4])], _kw(sparse=False)),
        L="size",
        sites="indices:5",
        sparse="flag",
    ),
    "simulate_lattice": case(
        lambda: (
            fpd.simulate_lattice,
            [
                ("lattice", fx().lattice),
                ("controller", fx().lat_design),
                ("x0", 0.25),
                ("steps", 20),
            ],
            _kw(
                rng=0,
                n_runs=2,
                saturation=1.0,
                capture_radius=0.5,
                capture="global",
                t_on=2,
                model="nonlinear",
                noise=True,
                method="fast",
                controller_cov=0.05,
            ),
        ),
        inf_ok=True,  # documented: the states of a diverged run stay non-finite
        nan_ok=True,
        lattice="obj",
        controller="obj",
        x0="real",
        steps="steps",
        rng="rng",
        n_runs="size",
        saturation="positive",
        capture_radius="positive",
        capture="option",
        t_on="index",
        model="option",
        noise="flag",
        method="option",
        controller_cov="positive",
    ),
    "simulate_lattice(x0)": case(
        lambda: (
            fpd.simulate_lattice,
            [
                ("lattice", fx().lattice),
                ("controller", fx().lat_design),
                ("x0", np.full(5, 0.25)),
                ("steps", 10),
            ],
            _kw(rng=0),
        ),
        inf_ok=True,
        nan_ok=True,
        x0="vector",
    ),
    "LatticeSimulation.settling_time": case(
        lambda: (fx().latsim.settling_time, [("tol", 0.05)], {}),
        nan_ok=True,
        tol="positive",
    ),
    "LatticeSimulation.captured": case(
        lambda: (fx().latsim.captured, [("tol", 0.3), ("last", 10)], {}),
        tol="positive",
        last="count",
    ),
    # -- numerics ----------------------------------------------------------------------------
    "numerics.network_kl_rate": case(
        lambda: (
            numerics.network_kl_rate,
            [
                ("Acl", scipy.sparse.csr_matrix(fx().Acl)),
                ("B", scipy.sparse.csr_matrix(B2)),
                ("K", scipy.sparse.csr_matrix(fx().design.K)),
                ("controller_cov", fx().design.controller_cov),
            ],
            _kw(Sigma=S2, Gamma=G1, tol=1e-10, max_terms=10000),
        ),
        Acl="sparse",
        B="sparse",
        K="sparse",
        controller_cov="cov",
        Sigma="cov",
        Gamma="cov",
        ok={"tol": ("zero",)},  # 0: the whole finite series
        tol="positive",
        max_terms="count",  # a cap on the terms, not an allocation
    ),
    "numerics.stationary_covariance": case(
        lambda: (numerics.stationary_covariance, [("Acl", fx().Acl), ("W", S2)], {}),
        inf_ok=True,  # documented: inf entries when it overflows (an unstable Acl)
        Acl="matrix",
        W="cov",
    ),
    "numerics.series_bound": case(
        lambda: (
            numerics.series_bound,
            [("Acl", scipy.sparse.csr_matrix(fx().Acl))],
            _kw(fill_budget=1e5, max_power=8),
        ),
        inf_ok=True,  # no contraction: c and gain inf, with the reason in note
        Acl="sparse",
        fill_budget="positive",
        max_power="count",
    ),
    "numerics.series_trace": case(
        lambda: (
            numerics.series_trace,
            [
                ("Acl", scipy.sparse.csr_matrix(fx().Acl)),
                ("F", scipy.sparse.identity(2, format="csr")),
                ("weight", fx().trace_weight),
                ("bound", numerics.series_bound(scipy.sparse.csr_matrix(fx().Acl))),
            ],
            _kw(tol=1e-10, max_terms=10000, memory_limit=2**30, time_limit=60.0),
        ),
        ok={"tol": ("zero",), "time_limit": ("None",)},
        Acl="sparse",
        F="sparse",
        weight="obj",
        bound="obj",
        tol="positive",
        max_terms="count",
        memory_limit="count",
        time_limit="positive",
    ),
    "numerics.check_stabilisable": case(
        lambda: (numerics.check_stabilisable, [("A", A2), ("B", B2)], {}),
        complex_ok=True,
        A="matrix",
        B="matrix",
    ),
    "numerics.is_schur_stable": case(
        lambda: (numerics.is_schur_stable, [("Acl", fx().Acl)], _kw(margin=1e-8)),
        complex_ok=True,
        nonfinite_ok=True,  # documented: (False, inf)
        inf_ok=True,
        Acl="matrix",
        margin="nonnegative",
    ),
    "numerics.riccati_residual": case(
        lambda: (
            numerics.riccati_residual,
            [("A", A2), ("B", B2), ("Q", np.eye(2)), ("R", np.eye(1)), ("P", fx().P)],
            {},
        ),
        complex_ok=True,
        nonfinite_ok=True,  # documented: residual inf
        inf_ok=True,
        A="matrix",
        B="matrix",
        Q="cov",
        R="cov",
        P="cov",
    ),
    "numerics.solve_riccati": case(
        lambda: (
            numerics.solve_riccati,
            [("A", A2), ("B", B2), ("Q", np.eye(2)), ("R", np.eye(1))],
            _kw(method="scipy", what="(A, B)"),
        ),
        complex_ok=True,
        A="matrix",
        B="matrix",
        Q="cov",
        R="cov",
        method="option",
        what="name",
    ),
    "numerics.solve_riccati_batched": case(
        lambda: (
            numerics.solve_riccati_batched,
            [("A", fx().stack_A), ("B", fx().stack_B), ("Q", fx().stack_Q), ("R", fx().stack_R)],
            _kw(tol=1e-12, max_iter=100, errors="raise", eigenvalues=True, names=["a", "b"]),
        ),
        complex_ok=True,
        A="stack",
        B="stack",
        Q="stack",
        R="stack",
        tol="positive",
        max_iter="count",
        errors="option",
        eigenvalues="flag",
        names="labels",
    ),
    "numerics.solve_stein_batched": case(
        lambda: (
            numerics.solve_stein_batched,
            [("A", 0.5 * fx().stack_A), ("W", fx().stack_Q)],
            _kw(tol=1e-14, max_iter=60),
        ),
        complex_ok=True,
        nan_ok=True,  # documented: NaN where the series did not converge (converged False)
        A="stack",
        W="stack",
        tol="positive",
        max_iter="count",
    ),
    "numerics.certify": case(
        lambda: (
            numerics.certify,
            [("A", fx().Acl)],
            _kw(timeout=5.0, margin=1e-8, fill_budget=1e6),
        ),
        nonfinite_ok=True,  # documented: a certificate "non-finite entries", not stable
        inf_ok=True,
        nan_ok=True,  # its residual: nan when there is no estimate
        A="sparse",
        timeout="positive",
        margin="nonnegative",
        fill_budget="positive",
    ),
    "numerics.spectral_radius": case(
        lambda: (
            numerics.spectral_radius,
            [("A", fx().Acl)],
            _kw(method="auto", margin=1e-8, tol=1e-6, maxiter=300, time_budget=5.0),
        ),
        nonfinite_ok=True,
        inf_ok=True,
        nan_ok=True,
        A="sparse",
        method="option",
        margin="nonnegative",
        tol="positive",
        maxiter="count",
        time_budget="positive",
    ),
    # -- networks ----------------------------------------------------------------------------
    "networks.grid_graph": case(
        lambda: (networks.grid_graph, [("rows", 3), ("cols", 4)], _kw(periodic=True)),
        rows="size",
        cols="size",
        periodic="flag",
    ),
    "networks.random_geometric_graph": case(
        lambda: (networks.random_geometric_graph, [("n", 50)], _kw(degree=6.0, rng=0)),
        n="size",
        degree="positive",
        rng="rng",
    ),
    "networks.scale_free_graph": case(
        lambda: (networks.scale_free_graph, [("n", 50)], _kw(m=2, rng=0)),
        n="size",
        m="count",
        rng="rng",
    ),
    "networks.coupled_map_network": case(
        lambda: (
            networks.coupled_map_network,
            [("adjacency", networks.grid_graph(3, 4))],
            _kw(a=3.9, eps=0.4),
        ),
        adjacency="sparse",
        a="real",
        eps="nonnegative",
    ),
    "networks.coupled_map_network(a)": case(
        lambda: (
            networks.coupled_map_network,
            [("adjacency", networks.grid_graph(2, 3))],
            _kw(a=np.linspace(3.6, 4.0, 6)),
        ),
        a="vector",
    ),
    # -- plotting ----------------------------------------------------------------------------
    "plotting.plot_trajectories": case(
        lambda: (
            plotting.plot_trajectories,
            [("t", np.arange(11.0)), ("states", fx().sim.states[:, 0])],
            _kw(
                inputs=fx().sim.inputs[2:3, 0],
                state_runs=np.moveaxis(fx().sim.states, 1, 0),
                band=(5, 95),
                title="x",
            ),
        ),
        nonfinite_ok=True,
        t="vector",
        states="matrix",
        inputs="matrix",
        state_runs="stack",
        band="vector",
        title="name",
    ),
    "plotting.plot_spacetime": case(
        lambda: (
            plotting.plot_spacetime,
            [("z", fx().latsim.x[0])],
            _kw(
                t=np.arange(21.0),
                t_on=2.0,
                norm="symlog",
                vmax=1.0,
                linthresh=0.01,
                colorbar=True,
            ),
        ),
        nonfinite_ok=True,  # a diverged run: its non-finite samples are drawn as gaps
        z="matrix",
        t="vector",
        t_on="real",
        norm="option",
        vmax="positive",
        linthresh="positive",
        colorbar="flag",
    ),
    "plotting.plot_convergence": case(
        lambda: (
            plotting.plot_convergence,
            [("history", np.array([1.0, 0.1, 0.01]))],
            _kw(title="fit", spectral_radius=True),
        ),
        nonfinite_ok=True,
        history="vector",
        spectral_radius="flag",
    ),
}

#: Public classes whose constructors are records the package fills (results), not entry
#: points: they are covered through the functions that return them.
RECORDS = {
    "SeriesBound",
    "SeriesResult",
    "TraceWeight",
    "FPDDesign",
    "SimulationResult",
    "OutputFPDDesign",
    "OutputFeedbackEvaluation",
    "DistributedOutputDesign",
    "LocalFilter",
    "CirculantDesign",
    "LatticeSimulation",
    "StabilityCertificate",
}


# ---------------------------------------------------------------------------------------------
# Running one call: an alarm, a cap on the address space, the verdict


class CallTimeout(BaseException):
    """The call outlived :data:`CALL_SECONDS` (a ``BaseException``: no ``except Exception``
    in the library can swallow it)."""


@contextlib.contextmanager
def _alarm(seconds):
    if not hasattr(signal, "setitimer"):  # pragma: no cover - Windows: no alarm
        yield
        return

    def ring(signum, frame):
        raise CallTimeout(f"did not return within {seconds} s")

    old = signal.signal(signal.SIGALRM, ring)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def _address_space():
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[0]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError):  # pragma: no cover - not Linux
        return None


@contextlib.contextmanager
def _memory_cap(headroom):
    try:
        import resource
    except ImportError:  # pragma: no cover - Windows
        yield
        return
    used = _address_space()
    soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    if used is None or (hard != resource.RLIM_INFINITY and hard < used + headroom):
        yield
        return
    resource.setrlimit(resource.RLIMIT_AS, (used + headroom, hard))
    try:
        yield
    finally:
        resource.setrlimit(resource.RLIMIT_AS, (soft, hard))


def _call(fn, pos, kw):
    """``fn(*pos, **kw)`` under the alarm and the memory cap, warnings silenced, figures
    closed."""
    import matplotlib.pyplot as plt

    try:
        with warnings.catch_warnings(), np.errstate(all="ignore"):
            warnings.simplefilter("ignore")
            with _memory_cap(HEADROOM), _alarm(CALL_SECONDS):
                return fn(*[v for _, v in pos], **kw)
    finally:
        plt.close("all")


#: Fields of a result that differ between two equal calls (timings).
_TIMINGS = ("seconds",)


def _parts(obj):
    """The sub-objects of a container result whose numbers count (``None``: a leaf)."""
    if isinstance(obj, control.TimeResponseData):
        return [obj.time, obj.states, obj.outputs, obj.inputs]
    if isinstance(obj, control.StateSpace):
        return [obj.A, obj.B, obj.C, obj.D]
    if isinstance(obj, (tuple, list)):
        return list(obj)
    if isinstance(obj, dict):
        return list(obj.values())
    if dataclasses.is_dataclass(obj):
        return [getattr(obj, f.name) for f in dataclasses.fields(obj) if f.name not in _TIMINGS]
    if isinstance(obj, fpd.DistributedFPD):
        return [getattr(obj, a, None) for a in ("gains_", "controller_covs_", "local_models_")]
    return []


def _numbers(obj, depth=0):
    """The numeric arrays inside a result (arrays, sparse data, systems, records, tuples)."""
    if depth > 4 or obj is None or isinstance(obj, (str, bytes, bool, np.bool_, type)):
        return
    if isinstance(obj, numbers.Number):
        yield np.asarray(obj)
    elif isinstance(obj, np.ndarray):
        if obj.dtype.kind in "fciub":
            yield obj
    elif scipy.sparse.issparse(obj):
        yield obj.data
    else:
        for a in _parts(obj):
            yield from _numbers(a, depth + 1)


def _finite_problem(result, c):
    """Why ``result`` is not an acceptable answer (NaN, or Inf where not allowed), or
    ``None``."""
    for a in _numbers(result):
        if a.dtype.kind not in "fc":
            continue
        if np.isnan(a).any() and not c.nan_ok:
            return "returned NaN"
        if np.isinf(a).any() and not c.inf_ok:
            return "returned Inf"
    return None


def _fingerprint(result):
    return [np.array(a, copy=True) for a in _numbers(result)]


def _same(f1, f2):
    return len(f1) == len(f2) and all(
        a.shape == b.shape and np.array_equal(a, b, equal_nan=True)
        for a, b in zip(f1, f2, strict=True)
    )


def _verdict(c, fn, pos, kw, bad):
    """``None`` when the call with ``bad`` behaves, else what went wrong."""
    try:
        result = _call(fn, pos, kw)
    except CallTimeout as exc:
        return f"hang: {exc}"
    except fpd.FPDError as exc:
        if bad.size_limit and not isinstance(exc, fpd.SizeLimitError):
            return f"{type(exc).__name__} instead of SizeLimitError: {exc}"
        return None
    except Exception as exc:  # noqa: BLE001 - the point of the test
        return f"raw {type(exc).__module__}.{type(exc).__name__}: {str(exc)[:200]}"
    if bad.refuse:
        return f"accepted (returned {type(result).__name__})"
    return _finite_problem(result, c)


def _substitute(pos, kw, arg, value):
    pos = [(n, value if n == arg else v) for n, v in pos]
    kw = {k: (value if k == arg else v) for k, v in kw.items()}
    return pos, kw


def _optional(fn, arg):
    """Whether ``None`` is ``arg``'s default (so it is a valid value)."""
    try:
        p = inspect.signature(fn).parameters.get(arg)
    except (TypeError, ValueError):
        return False
    return p is not None and p.default is None


def _params():
    out = []
    for cid, c in CASES.items():
        for arg in c.kinds:
            reason = c.xfail.get(arg, c.xfail.get("*"))
            marks = [pytest.mark.xfail(strict=False, reason=reason)] if reason else []
            out.append(pytest.param(cid, arg, id=f"{cid}-{arg}", marks=marks))
    return out


# ---------------------------------------------------------------------------------------------
# The tests


def test_every_public_callable_is_in_the_table():
    """A new public function or class must get a row in :data:`CASES` (or be a record)."""
    covered = {cid.split("(")[0] for cid in CASES}
    missing = []
    for mod, prefix in [
        (fpd, ""),
        (numerics, "numerics."),
        (networks, "networks."),
        (plotting, "plotting."),
    ]:
        for nm in mod.__all__:
            o = getattr(mod, nm)
            if not callable(o) or (inspect.isclass(o) and issubclass(o, (Exception, Warning))):
                continue
            if nm in RECORDS or prefix + nm in covered or nm in covered:
                continue
            missing.append(prefix + nm)
    assert not missing, f"public callables without a malformed-input case: {missing}"


@pytest.mark.parametrize("cid, arg", _params())
def test_malformed_argument_is_refused_or_harmless(cid, arg):
    """Each malformed value of ``arg``: an ``FPDError``, or (when valid) a finite result,
    within the time limit; and the valid call afterwards returns what it did before."""
    c = CASES[cid]
    fn, pos, kw = c.make()
    assert arg in dict(pos) or arg in kw, f"{cid}: the valid call does not pass {arg}"
    first = _call(fn, pos, kw)
    assert _finite_problem(first, c) is None, f"{cid}: the valid call {_finite_problem(first, c)}"
    before = _fingerprint(first)
    valid = dict(pos).get(arg, kw.get(arg))
    problems = []
    for bad in _allowed(c, arg, corruptions(c.kinds[arg], valid, _optional(fn, arg))):
        p2, kw2 = _substitute(pos, kw, arg, bad.value)
        why = _verdict(c, fn, p2, kw2, bad)
        if why:
            problems.append(f"{arg}={bad.label}: {why}")
    again = _call(fn, pos, kw)
    if not _same(before, _fingerprint(again)):
        problems.append("the valid call returns something else after the malformed ones")
    assert not problems, f"{cid}:\n  " + "\n  ".join(problems)


# ---------------------------------------------------------------------------------------------
# The bad entry anywhere: a property test

#: Kinds of the array arguments whose entries the property test corrupts.
ARRAY_KINDS = ("matrix", "cov", "vector", "stack", "sparse")
#: The bad entries, and the cases for which each is valid.
ENTRIES = {"nan": np.nan, "inf": np.inf, "-inf": -np.inf, "complex": 1.0 + 1j}


def _array_arguments():
    """``(case id, argument)`` of every array argument of :data:`CASES` (sorted: the
    property test draws from a fixed list)."""
    return sorted(
        (cid, arg) for cid, c in CASES.items() for arg, k in c.kinds.items() if k in ARRAY_KINDS
    )


def _corrupt(valid, label, index, axis, change):
    """``valid`` with, with ``change``, one slice along ``axis`` dropped or repeated, then the
    entry ``index`` (modulo its size) set to ``ENTRIES[label]``."""
    sparse_in = scipy.sparse.issparse(valid)
    V = np.array(
        valid.toarray() if sparse_in else valid, dtype=complex if label == "complex" else float
    )
    if change and V.ndim and V.shape[axis % V.ndim] > 1:
        axis = axis % V.ndim
        V = (
            np.delete(V, -1, axis)
            if change == "drop"
            else np.concatenate([V, np.take(V, [0], axis)], axis)
        )
    V.flat[index % V.size] = ENTRIES[label]
    if sparse_in and V.ndim == 2:
        return scipy.sparse.csr_matrix(V)
    return V


@settings(max_examples=60, deadline=None, derandomize=True, database=None)
@given(
    target=st.sampled_from(_array_arguments()),
    label=st.sampled_from(sorted(ENTRIES)),
    index=st.integers(0, 10**6),
    axis=st.integers(0, 3),
    change=st.sampled_from([None, "drop", "repeat"]),
)
def test_bad_entries_anywhere(target, label, index, axis, change):
    """A NaN, an Inf or a complex entry anywhere in an array argument (in any position, and
    with a wrong shape on top) is refused with an ``FPDError``, never a raw exception or a
    hang; where the case documents it as valid, the answer is finite (or a documented
    ``inf``/``nan``)."""
    cid, arg = target
    c = CASES[cid]
    fn, pos, kw = c.make()
    valid = dict(pos).get(arg, kw.get(arg))
    if valid is None or np.size(valid.toarray() if scipy.sparse.issparse(valid) else valid) == 0:
        return
    allowed = (label == "complex" and c.complex_ok) or (label != "complex" and c.nonfinite_ok)
    bad = Bad(label, _corrupt(valid, label, index, axis, change), refuse=not allowed)
    p2, kw2 = _substitute(pos, kw, arg, bad.value)
    why = _verdict(c, fn, p2, kw2, bad)
    # a wrong shape may also be refused for its shape (still an FPDError: no problem), and a
    # valid-shaped call that is refused anyway is what the test asks for
    assert why is None, f"{cid}({arg} with {label} at {index}, {change or 'same'} shape): {why}"
