"""Tests of fpd_control.layout (windows, flat models, the message operator of eq 35) and of
fpd_control.subsystem.SubsystemTable."""

import numpy as np
import pytest
import scipy.sparse

import fpd_control as fpd
from fpd_control.layout import WindowLayout, graph_adjacency
from fpd_control.subsystem import SubsystemTable, offsets, ragged_arange


def line(n, a=0.5, c=0.2):
    """A path graph: a on the diagonal, c on the off-diagonals."""
    return (a * np.eye(n) + c * np.eye(n, k=1) + c * np.eye(n, k=-1))


def test_index_helpers():
    assert ragged_arange([3, 0, 2]).tolist() == [0, 1, 2, 0, 1]
    assert offsets([3, 0, 2]).tolist() == [0, 3, 3, 5]
    adj = graph_adjacency(scipy.sparse.csr_matrix(np.array([[1.0, 0, 2], [0, 1, 0], [3, 0, 0]])))
    assert adj.toarray().tolist() == [[0, 0, 1], [0, 0, 0], [1, 0, 0]]


def test_windows_and_flat_models_of_a_path():
    A = line(6)
    table = SubsystemTable.from_subsystems(
        [fpd.Subsystem([2, 1], np.ones((2, 1)), 1.0), fpd.Subsystem([4], [[1.0]], 1.0)])
    L = WindowLayout.build(A, table, halo=1)
    assert L.window(0).tolist() == [2, 1, 0, 3]          # own (given order), then sorted
    assert L.window(1).tolist() == [4, 3, 5]
    assert L.size.tolist() == [4, 3] and L.n_external.tolist() == [2, 2]
    W = L.window(0)
    np.testing.assert_array_equal(L.model(L.open_loop, 0), A[np.ix_(W, W)])
    # the groups stack subsystems of one shape, with their window-level B
    assert [g.subsystems.tolist() for g in L.groups] == [[1], [0]]
    np.testing.assert_array_equal(L.groups[1].B[0], [[1.0], [1.0], [0.0], [0.0]])
    # dropped couplings: node 2 of subsystem 0 reaches 3 (in its window), node 4 reaches 3, 5
    assert L.dropped_couplings(A)[0] == 0
    L0 = WindowLayout.build(A, table, halo=0)
    count, examples = L0.dropped_couplings(A)
    assert count == 3 and examples[0] == (0, 2, [3])


def _global_closed_loop(layout, A, K_flat):
    """Dense ``A - sum_i B_i K_i E_i`` from the flat gains (independently of the operator)."""
    n = A.shape[0]
    rows, cols, vals = layout.input_entries
    Bg = np.zeros((n, int(layout.input_ptr[-1])))
    Bg[rows, cols] = vals
    Kg = np.zeros((int(layout.input_ptr[-1]), n))
    Kg[layout.gain_rows, layout.gain_columns] = K_flat
    return A - Bg @ Kg


def test_message_operator_sends_true_closed_loop_rows_when_windows_nest():
    """Node 2 is owned by subsystems 0 and 1 and external to subsystem 2, whose window holds
    both senders' windows: its message must be the true global closed-loop row of node 2
    (the open-loop part once, both owners' control terms), and likewise for every other
    owned external node. Sending the whole row from the second owner counts A twice."""
    n = 7
    A = line(n) + 0.05 * np.eye(n, k=2) + 0.05 * np.eye(n, k=-2)
    subs = [fpd.Subsystem([0, 1, 2], np.array([[1.0], [0.5], [0.2]]), 1.0),
            fpd.Subsystem([2, 3], np.array([[0.3, 1.0], [1.0, 0.0]]), np.eye(2)),
            fpd.Subsystem([6], [[1.0]], 1.0, external=[0, 1, 2, 3, 4, 5])]
    L = WindowLayout.build(A, SubsystemTable.from_subsystems(subs), halo=2)
    rng = np.random.default_rng(0)
    K = rng.standard_normal(L.gain_ptr[-1])
    models = L.open_loop.copy()
    BK = np.zeros_like(models)
    for grp in L.groups:
        N, s, m = grp.subsystems.size, grp.size, grp.inputs
        BK[grp.model_index] = (grp.B @ K[grp.gain_index].reshape(N, m, s)).reshape(N, -1)
    msgs = L.messages(models - BK, -BK)
    received = np.full(models.size, np.nan)
    received[L.messages.rows] = msgs
    Acl = _global_closed_loop(L, A, K)
    W2 = L.window(2)
    got = L.model(received, 2)
    for p, node in enumerate(W2):
        if p == 0:
            continue                                      # own row of subsystem 2
        if node in (4, 5):                                # owned by nobody: no message
            assert np.all(np.isnan(got[p]))
            continue
        np.testing.assert_allclose(got[p], Acl[node, W2], rtol=0, atol=1e-15)
    # a receiver whose window does not contain the sender's drops the outside columns
    W0 = L.window(0)
    row3 = L.model(received, 0)[list(W0).index(3)]
    inside = np.isin(W0, L.window(1))
    np.testing.assert_allclose(row3[inside], Acl[3, W0[inside]], atol=1e-15)
    assert np.all(row3[~inside] == 0)


def test_external_nodes_nobody_owns_receive_no_message():
    A = line(5)
    L = WindowLayout.build(A, SubsystemTable.from_subsystems(
        [fpd.Subsystem([0, 1], np.ones((2, 1)), 1.0)]), halo=1)
    assert L.window(0).tolist() == [0, 1, 2] and L.messages.rows.size == 0


def test_halo_expansion_stops_when_windows_stop_growing():
    A = scipy.sparse.csr_matrix(line(6))
    table = SubsystemTable.from_subsystems([fpd.Subsystem([0], [[1.0]], 1.0)])
    L_big = WindowLayout.build(A, table, halo=10**6)
    L_5 = WindowLayout.build(A, table, halo=5)
    assert L_big.window(0).tolist() == L_5.window(0).tolist() == [0, 1, 2, 3, 4, 5]
    assert WindowLayout.build(A, table, halo=2).window(0).tolist() == [0, 1, 2]


def test_subsystem_table_round_trips_subsystems():
    subs = [fpd.Subsystem([3, 1], np.array([[1.0, 2.0], [0.5, 0.0]]), np.diag([0.1, 0.2])),
            fpd.Subsystem([0], [[2.0]], 0.3, external=[2, 1])]
    t = SubsystemTable.from_subsystems(subs)
    assert t.count == 2 and t.n_own.tolist() == [2, 1] and t.inputs.tolist() == [2, 1]
    for i, sub in enumerate(subs):
        back = t.subsystem(i)
        np.testing.assert_array_equal(back.own, sub.own)
        np.testing.assert_array_equal(back.B, sub.B)
        np.testing.assert_array_equal(back.Gamma, sub.Gamma)
        assert (back.external is None) == (sub.external is None)
    assert t.subsystem(1).external.tolist() == [1, 2]
    with pytest.raises(ValueError):
        t.own_nodes[0] = 5                                 # read-only


def test_partition_table_matches_the_list_form():
    labels = np.array([2, 2, 0, 0, 0, 7])
    t = SubsystemTable.from_partition(labels, B="node", Gamma=0.5)
    assert t.count == 3 and [t.own(i).tolist() for i in range(3)] == [[2, 3, 4], [0, 1], [5]]
    ref = SubsystemTable.from_subsystems(
        [fpd.Subsystem(t.own(i), np.eye(t.own(i).size), 0.5 * np.eye(t.own(i).size))
         for i in range(3)])
    for f in ("own_ptr", "own_nodes", "inputs", "B_ptr", "B_flat", "Gamma_ptr", "Gamma_flat",
              "Gamma_inv_flat"):
        np.testing.assert_array_equal(getattr(t, f), getattr(ref, f), err_msg=f)


def test_gain_is_the_documented_view_of_the_flat_gain():
    """``L.gain(K, j)`` is K_j (m_j, size_j), entry (a, q) at ``gain_ptr[j] + a size_j + q``,
    a view of the flat vector, and K_j's entries sit at the global (input, node) positions
    ``gain_rows, gain_columns`` (``K = sum_j K_j E_j``): input ``input_ptr[j] + a``, node
    ``window(j)[q]``."""
    A = line(7) + 0.05 * np.eye(7, k=2) + 0.05 * np.eye(7, k=-2)
    subs = [fpd.Subsystem([0, 1, 2], np.array([[1.0], [0.5], [0.2]]), 1.0),
            fpd.Subsystem([2, 3], np.array([[0.3, 1.0], [1.0, 0.0]]), np.eye(2)),
            fpd.Subsystem([6], [[1.0]], 1.0, external=[0, 1, 2, 3, 4, 5])]
    L = WindowLayout.build(A, SubsystemTable.from_subsystems(subs), halo=2)
    K = np.random.default_rng(1).standard_normal(L.gain_ptr[-1])
    K_global = np.zeros((4, 7))
    np.add.at(K_global, (L.gain_rows, L.gain_columns), K)
    for j in range(L.count):
        Kj, W, s = L.gain(K, j), L.window(j), int(L.size[j])
        assert Kj.shape == (int(L.inputs[j]), s) and np.shares_memory(Kj, K)
        for a in range(Kj.shape[0]):
            for q in range(s):
                assert Kj[a, q] == K[L.gain_ptr[j] + a * s + q]
        rows = slice(int(L.input_ptr[j]), int(L.input_ptr[j + 1]))   # inputs of j only
        np.testing.assert_array_equal(K_global[rows][:, W], Kj)


def test_explicit_zeros_and_a_single_stored_entry_of_a_sparse_network():
    """The graph of a sparse A is that of its nonzeros (a stored 0 is no edge), and window
    models read from CSR equal the dense ones, also for a network with one stored entry."""
    A = scipy.sparse.csr_matrix((np.array([0.5, 0.0, 0.7]),
                                 (np.array([0, 1, 2]), np.array([1, 2, 2]))), shape=(3, 3))
    assert graph_adjacency(A).toarray().tolist() == [[0, 1, 0], [1, 0, 0], [0, 0, 0]]
    one = scipy.sparse.csr_matrix((np.array([0.5]), (np.array([0]), np.array([1]))),
                                  shape=(3, 3))
    table = SubsystemTable.from_subsystems([fpd.Subsystem([0, 1], np.ones((2, 1)), 1.0),
                                            fpd.Subsystem([2], [[1.0]], 1.0, external=[0, 1])])
    L, Ld = WindowLayout.build(one, table, halo=1), WindowLayout.build(one.toarray(), table, 1)
    np.testing.assert_array_equal(L.open_loop, Ld.open_loop)
    W = L.window(1)
    np.testing.assert_array_equal(L.model(L.open_loop, 1), one.toarray()[np.ix_(W, W)])
