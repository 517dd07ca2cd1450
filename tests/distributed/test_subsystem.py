"""Tests of fpd_control.distributed.subsystem: Subsystem and SubsystemTable (their validation
and layout).

The bulk of the subsystem tests live with the distributed design
(tests/distributed/test_distributed.py); this file holds the checks that a vectorised
declaration accepts and refuses the same covariances as the list of Subsystem objects it
stands for.
"""

import warnings

import numpy as np
import pytest

import fpd_control as fpd
from fpd_control.distributed.subsystem import SubsystemTable

LABELS = np.arange(4) // 2  # two blocks of two nodes, one input per node


def _stack(G):
    """A (2, 2, 2) Gamma stack whose second block is ``G`` (the first is the identity)."""
    return np.stack([np.eye(2), G])


@pytest.mark.parametrize(
    "G",
    [
        1e308 * np.array([[1.0, 0.5], [0.5, 1.0]]),  # sums of entries overflow
        1e-308 * np.eye(2),  # inverse entries near the float maximum
        6e-309 * np.eye(2),
        np.diag([1.0, 1e-15]),  # condition number just below 1/eps
    ],
)
def test_gamma_stack_near_the_float_range_equals_the_subsystem(G):
    """A Gamma stack of blocks at the edges of the float range gives the Gamma and inverse
    of fpd.Subsystem for the same block: finite, exactly symmetric, no overflow warning
    (the stack used to store Inf for the first three)."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        t = SubsystemTable.from_partition(LABELS, B="node", Gamma=_stack(G))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # spd_inverse's own fallback
        sub = fpd.Subsystem([2, 3], np.eye(2), G)
    G_t, Ginv_t = t.Gamma_flat[4:].reshape(2, 2), t.Gamma_inv_flat[4:].reshape(2, 2)
    assert np.isfinite(G_t).all() and np.isfinite(Ginv_t).all()
    np.testing.assert_array_equal(G_t, sub.Gamma)
    np.testing.assert_allclose(Ginv_t, sub._Gamma_inv, rtol=1e-14, atol=0)
    np.testing.assert_array_equal(Ginv_t, Ginv_t.T)


@pytest.mark.parametrize(
    ("G", "match"),
    [
        (
            np.diag([1.0, 1e-17]),
            r"^Gamma\[1\] is numerically singular: condition number 1e\+17 \(of the matrix\) "
            r"exceeds 1/eps",
        ),
        (5e-324 * np.eye(2), r"^Gamma\[1\] is too close to singular: its inverse overflows$"),
        (np.array([[1e308, 1e308], [-1e308, 1e308]]), r"^Gamma\[1\] must be symmetric$"),
    ],
)
def test_gamma_stack_refuses_what_the_subsystem_refuses(G, match):
    """A numerically singular block, one whose inverse overflows and a grossly asymmetric one
    of entries near the float maximum are refused, naming the block, as fpd.Subsystem
    refuses them (the stack used to accept all three, storing Inf or a 1e17 inverse)."""
    with pytest.raises(fpd.FPDValueError, match=match):
        SubsystemTable.from_partition(LABELS, B="node", Gamma=_stack(G))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        with pytest.raises(fpd.FPDValueError):
            fpd.Subsystem([2, 3], np.eye(2), G)


@pytest.mark.parametrize(
    ("kwargs", "exc", "match"),
    [
        (
            dict(own=[[0, 1], [2]]),
            fpd.FPDArgumentError,
            r"^own must be a sequence of integer node indices$",
        ),  # ragged: no array at all
        (
            dict(own=[[0, 1], [2, 3]]),
            fpd.FPDDimensionError,
            r"^own must be 1-D, got shape \(2, 2\)$",
        ),
        (
            dict(own=[], B=np.ones((0, 1))),
            fpd.FPDValueError,
            r"^own must contain at least one node, got none$",
        ),
        (
            dict(own=[0, 1, 1, 2]),
            fpd.FPDValueError,
            r"^own must not repeat nodes, got \[1\] more than once$",
        ),  # only the repeated one
        (
            dict(B=np.ones(2)),
            fpd.FPDDimensionError,
            r"^B must be \(2, m\), got a 1-D array of shape \(2,\); use np.reshape\(B, \(-1, 1\)\) "
            r"for one input$",
        ),
        (
            dict(external=[-1, 4]),
            fpd.FPDValueError,
            r"^external must hold non-negative node indices, got -1$",
        ),
    ],
)
def test_subsystem_validation_messages_are_exact(kwargs, exc, match):
    """A malformed declaration is refused with a message that names the argument and says
    exactly what is wrong with it (the offending value or shape)."""
    kw = dict(own=[0, 1], B=np.ones((len(kwargs.get("own", [0, 1])), 1)), Gamma=1.0)
    kw.update(kwargs)
    with pytest.raises(exc, match=match):
        fpd.Subsystem(**kw)


def test_one_node_takes_a_one_entry_actuator_vector():
    """With one own node, a 1-D B of one entry is that node's single actuator (1, 1): the
    "use np.reshape" refusal is only for several nodes, where a 1-D B is ambiguous."""
    sub = fpd.Subsystem([3], [2.0], 0.5)
    np.testing.assert_array_equal(sub.B, [[2.0]])
    assert sub.ninputs == 1


def test_subsystem_arrays_are_read_only():
    """A Subsystem is validated once, when it is made: its arrays cannot be changed later
    (a design built from it relies on that)."""
    sub = fpd.Subsystem([0, 1], np.ones((2, 1)), 1.0, external=[3])
    for arr in (sub.own, sub.B, sub.Gamma, sub._Gamma_inv, sub.external):
        assert not arr.flags.writeable
        with pytest.raises(ValueError, match="read-only"):
            arr[0] = 7


def test_stacked_covariances_are_checked_block_by_block_at_any_scale():
    """The stacked check of the blocks of a partition's covariances: the asymmetry
    tolerance (1e-10) is relative to each block, whatever the other blocks' sizes, and the
    condition number of a block near the float maximum is judged at its own scale: a
    block with condition number 1e16 or 1e17 (beyond 1/eps) is refused by name, also when
    its entries are of order 1e6 and its companions are well conditioned."""
    from fpd_control.distributed.subsystem import _stack_spd_inverse

    S, inv = _stack_spd_inverse(np.stack([np.eye(2), 1e-6 * np.eye(2)]), "Sigma")
    np.testing.assert_array_equal(inv, [1, 0, 0, 1, 1e6, 0, 0, 1e6])
    within = np.array([[1.0, 5e-11], [0.0, 1.0]])  # asymmetry 1e-10 of a sum of 2
    _stack_spd_inverse(np.stack([np.eye(2), within]), "Sigma")
    beyond = np.array([[1.0, 1.5e-10], [0.0, 1.0]])  # 3e-10 of 2: refused beside identities
    with pytest.raises(fpd.FPDValueError, match=r"^Sigma\[1\] must be symmetric$"):
        _stack_spd_inverse(np.stack([np.eye(2), beyond, np.eye(2)]), "Sigma")
    for c in (1e16, 1e17):
        blocks = np.stack([np.eye(2), 1e6 * np.diag([1.0, 1.0 / c])])
        with pytest.raises(fpd.FPDValueError, match=r"^Sigma\[1\] is numerically singular"):
            _stack_spd_inverse(blocks, "Sigma")


def test_from_partition_refuses_nan_actuators_boolean_and_empty_labels_in_words():
    """A block actuator matrix with NaN, boolean labels and labels that put no node in a
    block are refused with the message that says so."""
    A = fpd.cml_jacobian(6, 3.9, 0.33, sparse=True)
    with pytest.raises(fpd.FPDValueError, match=r"^B must be finite, got NaN or Inf entries$"):
        fpd.DistributedFPD.from_partition(
            A, 1e-3, np.arange(6) // 2, Gamma=0.1, B=np.array([[1.0], [np.nan]])
        )
    with pytest.raises(fpd.FPDArgumentError, match=r"^labels must be integers"):
        fpd.DistributedFPD.from_partition(A, 1e-3, np.array([True, False] * 3), Gamma=0.1)
    with pytest.raises(
        fpd.FPDValueError,
        match=r"^labels must assign at least one node to a block, got none \(all negative\)$",
    ):
        fpd.DistributedFPD.from_partition(A, 1e-3, -np.ones(6, dtype=int), Gamma=0.1)
