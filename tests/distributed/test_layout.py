"""Tests of fpd_control.distributed.layout (windows, flat models, the message operator of eq 35)
and of fpd_control.distributed.subsystem.SubsystemTable."""

import numpy as np
import pytest
import scipy.sparse

import fpd_control as fpd
from fpd_control.distributed.layout import WindowLayout, graph_adjacency
from fpd_control.distributed.subsystem import SubsystemTable, offsets, ragged_arange


def line(n, a=0.5, c=0.2):
    """A path graph: a on the diagonal, c on the off-diagonals."""
    return a * np.eye(n) + c * np.eye(n, k=1) + c * np.eye(n, k=-1)


def test_index_helpers():
    assert ragged_arange([3, 0, 2]).tolist() == [0, 1, 2, 0, 1]
    assert offsets([3, 0, 2]).tolist() == [0, 3, 3, 5]
    adj = graph_adjacency(scipy.sparse.csr_matrix(np.array([[1.0, 0, 2], [0, 1, 0], [3, 0, 0]])))
    assert adj.toarray().tolist() == [[0, 0, 1], [0, 0, 0], [1, 0, 0]]


def test_windows_and_flat_models_of_a_path():
    A = line(6)
    table = SubsystemTable.from_subsystems(
        [fpd.Subsystem([2, 1], np.ones((2, 1)), 1.0), fpd.Subsystem([4], [[1.0]], 1.0)]
    )
    L = WindowLayout.build(A, table, halo=1)
    assert L.window(0).tolist() == [2, 1, 0, 3]  # own (given order), then sorted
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
    subs = [
        fpd.Subsystem([0, 1, 2], np.array([[1.0], [0.5], [0.2]]), 1.0),
        fpd.Subsystem([2, 3], np.array([[0.3, 1.0], [1.0, 0.0]]), np.eye(2)),
        fpd.Subsystem([6], [[1.0]], 1.0, external=[0, 1, 2, 3, 4, 5]),
    ]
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
            continue  # own row of subsystem 2
        if node in (4, 5):  # owned by nobody: no message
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
    L = WindowLayout.build(
        A, SubsystemTable.from_subsystems([fpd.Subsystem([0, 1], np.ones((2, 1)), 1.0)]), halo=1
    )
    assert L.window(0).tolist() == [0, 1, 2] and L.messages.rows.size == 0


def test_halo_expansion_stops_when_windows_stop_growing():
    A = scipy.sparse.csr_matrix(line(6))
    table = SubsystemTable.from_subsystems([fpd.Subsystem([0], [[1.0]], 1.0)])
    L_big = WindowLayout.build(A, table, halo=10**6)
    L_5 = WindowLayout.build(A, table, halo=5)
    assert L_big.window(0).tolist() == L_5.window(0).tolist() == [0, 1, 2, 3, 4, 5]
    assert WindowLayout.build(A, table, halo=2).window(0).tolist() == [0, 1, 2]


def test_subsystem_table_round_trips_subsystems():
    subs = [
        fpd.Subsystem([3, 1], np.array([[1.0, 2.0], [0.5, 0.0]]), np.diag([0.1, 0.2])),
        fpd.Subsystem([0], [[2.0]], 0.3, external=[2, 1]),
    ]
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
        t.own_nodes[0] = 5  # read-only


def test_partition_table_matches_the_list_form():
    labels = np.array([2, 2, 0, 0, 0, 7])
    t = SubsystemTable.from_partition(labels, B="node", Gamma=0.5)
    assert t.count == 3 and [t.own(i).tolist() for i in range(3)] == [[2, 3, 4], [0, 1], [5]]
    ref = SubsystemTable.from_subsystems(
        [
            fpd.Subsystem(t.own(i), np.eye(t.own(i).size), 0.5 * np.eye(t.own(i).size))
            for i in range(3)
        ]
    )
    for f in (
        "own_ptr",
        "own_nodes",
        "inputs",
        "B_ptr",
        "B_flat",
        "Gamma_ptr",
        "Gamma_flat",
        "Gamma_inv_flat",
    ):
        np.testing.assert_array_equal(getattr(t, f), getattr(ref, f), err_msg=f)


def test_gain_is_the_documented_view_of_the_flat_gain():
    """``L.gain(K, j)`` is K_j (m_j, size_j), entry (a, q) at ``gain_ptr[j] + a size_j + q``,
    a view of the flat vector, and K_j's entries sit at the global (input, node) positions
    ``gain_rows, gain_columns`` (``K = sum_j K_j E_j``): input ``input_ptr[j] + a``, node
    ``window(j)[q]``."""
    A = line(7) + 0.05 * np.eye(7, k=2) + 0.05 * np.eye(7, k=-2)
    subs = [
        fpd.Subsystem([0, 1, 2], np.array([[1.0], [0.5], [0.2]]), 1.0),
        fpd.Subsystem([2, 3], np.array([[0.3, 1.0], [1.0, 0.0]]), np.eye(2)),
        fpd.Subsystem([6], [[1.0]], 1.0, external=[0, 1, 2, 3, 4, 5]),
    ]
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
        rows = slice(int(L.input_ptr[j]), int(L.input_ptr[j + 1]))  # inputs of j only
        np.testing.assert_array_equal(K_global[rows][:, W], Kj)


def test_explicit_zeros_and_a_single_stored_entry_of_a_sparse_network():
    """The graph of a sparse A is that of its nonzeros (a stored 0 is no edge), and window
    models read from CSR equal the dense ones, also for a network with one stored entry."""
    A = scipy.sparse.csr_matrix(
        (np.array([0.5, 0.0, 0.7]), (np.array([0, 1, 2]), np.array([1, 2, 2]))), shape=(3, 3)
    )
    assert graph_adjacency(A).toarray().tolist() == [[0, 1, 0], [1, 0, 0], [0, 0, 0]]
    one = scipy.sparse.csr_matrix((np.array([0.5]), (np.array([0]), np.array([1]))), shape=(3, 3))
    table = SubsystemTable.from_subsystems(
        [
            fpd.Subsystem([0, 1], np.ones((2, 1)), 1.0),
            fpd.Subsystem([2], [[1.0]], 1.0, external=[0, 1]),
        ]
    )
    L, Ld = WindowLayout.build(one, table, halo=1), WindowLayout.build(one.toarray(), table, 1)
    np.testing.assert_array_equal(L.open_loop, Ld.open_loop)
    W = L.window(1)
    np.testing.assert_array_equal(L.model(L.open_loop, 1), one.toarray()[np.ix_(W, W)])


# ---------------------------------------------------------------------------------------------
# Mutation run 3 (evlay): sparse lookups, dropped couplings, groups, the documented attributes


def _network(n=12):
    """A path with unit diagonal (a_ii = 1), couplings 0.2, two long-range couplings (one of
    them 1.0) and a last node without dynamics (a zero row); dense, and CSR with two stored
    zeros besides."""
    A = np.eye(n) + 0.2 * np.eye(n, k=1) + 0.2 * np.eye(n, k=-1)
    A[2, 7], A[8, 1] = 1.0, 0.3
    A[n - 1, :] = 0.0
    coo = scipy.sparse.coo_matrix(A)
    rows, cols = np.r_[coo.row, 3, n - 1], np.r_[coo.col, 9, 5]  # two stored zeros
    S = scipy.sparse.csr_matrix((np.r_[coo.data, 0.0, 0.0], (rows, cols)), shape=(n, n))
    assert S.nnz == coo.nnz + 2
    return A, S


def _subsystems(n=12):
    """Singles, pairs, a subsystem owning two non-adjacent nodes, one with 2 inputs, one
    with explicit external nodes that miss two of its neighbours."""
    return [
        fpd.Subsystem([0, 2], np.ones((2, 1)), 1.0),
        fpd.Subsystem([1], [[1.0]], 1.0),
        fpd.Subsystem([3, 4], np.array([[1.0, 0.0], [0.5, 1.0]]), np.eye(2)),
        fpd.Subsystem([5], [[1.0]], 1.0),
        fpd.Subsystem([6, 7], np.ones((2, 1)), 1.0),
        fpd.Subsystem([8], [[1.0]], 1.0, external=[9]),
        fpd.Subsystem([9, 10], np.ones((2, 1)), 1.0),
        fpd.Subsystem([n - 1], [[1.0]], 1.0),
    ]


def _brute_force_dropped(A, L):
    """(subsystem, own node, sorted outside neighbours) of every own node with a nonzero
    coupling outside its window, in subsystem and own-node order."""
    bad = []
    for j in range(L.count):
        W = L.window(j)
        for node in W[: L.n_own[j]]:
            outside = sorted(set(np.flatnonzero(A[node]).tolist()) - set(W.tolist()))
            if outside:
                bad.append((j, int(node), outside))
    return bad


def test_sparse_window_models_equal_the_dense_ones():
    """The window models read from CSR (sorted lookups, no densifying) equal A[W_i, W_i] of
    the dense network, stored zeros and the last stored entry included, and a one-node
    network has the one-entry model."""
    A, S = _network()
    table = SubsystemTable.from_subsystems(_subsystems())
    for halo in (0, 1, 2):
        L = WindowLayout.build(S, table, halo)
        for j in range(L.count):
            W = L.window(j)
            np.testing.assert_array_equal(L.model(L.open_loop, j), A[np.ix_(W, W)])
        np.testing.assert_array_equal(L.open_loop, WindowLayout.build(A, table, halo).open_loop)
    P = line(7, a=0.9)  # the last stored entry, (6, 6), is read
    pairs = SubsystemTable.from_partition(np.arange(7) // 2, B="node", Gamma=1.0)
    L = WindowLayout.build(scipy.sparse.csr_matrix(P), pairs, 1)
    np.testing.assert_array_equal(L.open_loop, WindowLayout.build(P, pairs, 1).open_loop)
    one = SubsystemTable.from_subsystems([fpd.Subsystem([0], [[1.0]], 1.0)])
    assert WindowLayout.build(scipy.sparse.csr_matrix([[0.7]]), one, 1).open_loop.tolist() == [0.7]


def test_a_sparse_network_without_couplings_is_designed_like_the_dense_one():
    """A = 0 given as a CSR matrix without stored entries (a network without dynamics) was an
    IndexError in the window-model lookup; its window models are zero and it is designed as
    the dense A = 0 is."""
    table3 = SubsystemTable.from_subsystems(
        [fpd.Subsystem([0], [[1.0]], 1.0), fpd.Subsystem([1, 2], np.ones((2, 1)), 1.0)]
    )
    L0 = WindowLayout.build(scipy.sparse.csr_matrix((3, 3)), table3, 1)
    assert L0.open_loop.tolist() == [0.0] * 5
    kw = dict(Sigma=1e-3, labels=np.arange(4) // 2, Gamma=0.1)
    sparse = fpd.DistributedFPD.from_partition(scipy.sparse.csr_matrix((4, 4)), **kw).fit()
    dense = fpd.DistributedFPD.from_partition(np.zeros((4, 4)), **kw).fit()
    assert sparse.kl_rate() == pytest.approx(dense.kl_rate(), rel=1e-12)


def test_dropped_couplings_lists_the_own_nodes_coupled_outside_their_windows():
    """dropped_couplings counts the own nodes with a nonzero coupling outside their window and
    gives up to ``limit`` of them (subsystem, node, outside nodes) in subsystem order, the
    same for the dense and the CSR network: against a brute force over the rows, with a unit
    diagonal, a subsystem owning two non-adjacent nodes, explicit external nodes and a last
    node without dynamics."""
    A, _ = _network()
    table = SubsystemTable.from_subsystems(_subsystems())
    for halo in (0, 1, 2):
        L = WindowLayout.build(A, table, halo)
        bad = _brute_force_dropped(A, L)
        assert len(bad) == {0: 11, 1: 1, 2: 1}[halo]
        for net in (A, scipy.sparse.csr_matrix(A)):
            count, examples = L.dropped_couplings(net)
            assert (count, examples) == (len(bad), bad[:5]), halo
            assert L.dropped_couplings(net, limit=20) == (len(bad), bad)


def test_groups_stack_every_subsystem_once_with_its_own_shape():
    """Each subsystem is in exactly one group; a group's members (increasing) all have the
    group's window size, own-node count and inputs, its B stacks their window input
    matrices, and its model and gain indices point at their flat models and gains: 38
    subsystems of 5 interleaved shapes on a ring and 2 with explicit external nodes."""
    n = 60
    A = 0.5 * np.eye(n) + 0.2 * np.eye(n, k=1) + 0.2 * np.eye(n, k=-1)
    A[0, n - 1] = A[n - 1, 0] = 0.2
    subs, node, k = [], 0, 0
    while node < n:
        size = [1, 2, 1, 2, 3][k % 5]
        own = list(range(node, min(node + size, n)))
        m = 2 if k % 5 == 3 else 1
        subs.append(
            fpd.Subsystem(own, np.arange(1.0, 1.0 + len(own) * m).reshape(-1, m), np.eye(m))
        )
        node, k = node + size, k + 1
    # (size 5, 1 own node) and (size 4, 3 own nodes): shapes an encoding can confuse
    subs += [
        fpd.Subsystem([10], [[1.0]], 1.0, external=[8, 9, 11, 12]),
        fpd.Subsystem([20, 21, 22], np.ones((3, 1)), 1.0, external=[23]),
    ]
    table = SubsystemTable.from_subsystems(subs)
    L = WindowLayout.build(A, table, halo=1)
    members = np.concatenate([g.subsystems for g in L.groups])
    assert sorted(members.tolist()) == list(range(len(subs))) and len(subs) >= 30
    for g in L.groups:
        assert np.all(np.diff(g.subsystems) > 0)
        for r, j in enumerate(g.subsystems):
            assert (g.size, g.n_own, g.inputs) == (L.size[j], L.n_own[j], L.inputs[j])
            np.testing.assert_array_equal(g.B[r, : g.n_own], subs[j].B)
            assert np.all(g.B[r, g.n_own :] == 0)
            np.testing.assert_array_equal(
                g.model_index[r], np.arange(L.model_ptr[j], L.model_ptr[j + 1])
            )
            np.testing.assert_array_equal(
                g.gain_index[r], np.arange(L.gain_ptr[j], L.gain_ptr[j + 1])
            )
    assert len({(g.size, g.n_own, g.inputs) for g in L.groups}) == len(L.groups)


def test_layout_index_arrays_are_the_documented_ones_and_read_only():
    """The documented attributes: ``n``, the own-node counts, each window slot's subsystem,
    position and ownership, and whether each model entry is in an own row / column; every
    array of the layout (and each group's B) is read-only, so a design round cannot change
    the layout it shares with the next."""
    A, S = _network()
    table = SubsystemTable.from_subsystems(_subsystems())
    L = WindowLayout.build(S, table, halo=1)
    assert L.n == 12 and L.n_own.tolist() == table.n_own.tolist()
    for j in range(L.count):
        slots = np.arange(L.window_ptr[j], L.window_ptr[j + 1])
        assert np.all(L.window_subsystem[slots] == j)
        assert L.window_position[slots].tolist() == list(range(slots.size))
        assert L.is_own[slots].tolist() == [p < L.n_own[j] for p in range(slots.size)]
        s = int(L.size[j])
        own = np.arange(s) < L.n_own[j]
        np.testing.assert_array_equal(L.model(L.own_row, j), np.repeat(own[:, None], s, 1))
        np.testing.assert_array_equal(L.model(L.own_column, j), np.repeat(own[None, :], s, 0))
    for name in ("open_loop", "window_nodes", "model_ptr", "gain_rows", "own_row", "is_own"):
        with pytest.raises(ValueError, match="read-only"):
            getattr(L, name)[0] = 1
    with pytest.raises(ValueError, match="read-only"):
        L.groups[0].B[0, 0, 0] = 1.0


def test_a_stored_zero_of_a_sparse_network_is_no_dropped_coupling():
    """The windows are built from the nonzeros of A (a stored 0 is no edge), and so are the
    dropped couplings: a CSR network with stored zeros outside the windows reported them as
    couplings missing from the local models (a spurious warning); it gives what the dense
    network gives."""
    A, S = _network()
    table = SubsystemTable.from_subsystems(_subsystems())
    for halo in (0, 1):
        L = WindowLayout.build(S, table, halo)
        assert L.dropped_couplings(S, limit=20) == L.dropped_couplings(A, limit=20)


def test_messages_of_overlapping_windows_take_the_open_loop_row_from_the_first_owner():
    """Blocks of 3 nodes sharing one node with the next block (the paper's example) on a
    path of 41 nodes with couplings to 2 nodes either side, listed in a shuffled order, with
    halo 0, and receivers with explicit external nodes around shared nodes: the owners'
    windows cover different parts of a shared node's row. Every received row is, per
    eq (35) as documented, the open-loop row of the node from its first owner (the
    lowest-numbered subsystem owning it) on that owner's window, minus each owner's control
    term on its window, read in the receiver's window."""
    n = 41
    A = line(n) + 0.05 * np.eye(n, k=2) + 0.05 * np.eye(n, k=-2)
    order = np.random.default_rng(3).permutation(20)
    subs = [
        fpd.Subsystem([2 * b, 2 * b + 1, 2 * b + 2], np.array([[1.0], [0.5], [0.2]]), 1.0)
        for b in order
    ]
    subs += [
        fpd.Subsystem(
            [2 * b + 1], [[1.0]], 1.0, external=[2 * b - 1, 2 * b, 2 * b + 2, 2 * b + 3, 2 * b + 4]
        )
        for b in (3, 8, 12)
    ]
    L = WindowLayout.build(A, SubsystemTable.from_subsystems(subs), halo=0)
    K = np.random.default_rng(4).standard_normal(L.gain_ptr[-1])
    BK = np.zeros_like(L.open_loop)
    for grp in L.groups:
        N, s, m = grp.subsystems.size, grp.size, grp.inputs
        BK[grp.model_index] = (grp.B @ K[grp.gain_index].reshape(N, m, s)).reshape(N, -1)
    received = np.full(L.open_loop.size, np.nan)
    received[L.messages.rows] = L.messages(L.open_loop - BK, -BK)
    owners = {}
    for i in range(L.count):
        for node in L.window(i)[: L.n_own[i]]:
            owners.setdefault(int(node), []).append(i)
    checked = 0
    for j in range(L.count):
        W, got = L.window(j), L.model(received, j)
        for p in range(int(L.n_own[j]), W.size):
            node = int(W[p])
            expected = np.zeros(W.size)
            for o in owners[node]:
                Wo = list(L.window(o))
                row = Wo.index(node)
                for q, c in enumerate(W):
                    if c in Wo:
                        k = Wo.index(c)
                        expected[q] -= L.model(BK, o)[row, k]
                        if o == min(owners[node]):
                            expected[q] += A[node, c]
            np.testing.assert_allclose(got[p], expected, rtol=0, atol=1e-14)
            checked += 1
    assert checked == int(L.n_external.sum()) == 15  # every node is owned: all receive
