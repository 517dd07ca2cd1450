"""The windows of a distributed design and the message operator between them (paper §III-B).

Subsystem ``i`` of a network ``x' = A x + sum_i B_i u_i + eta`` regulates its nodes
``own_i``, models the nodes ``ext_i`` of its neighbourhood as external observable variables
(the paper's ``y_{t;i}``), and designs its controller on the window ``W_i = own_i ∪ ext_i``
(its ``w_{t;i}``, eq 8). Everything the message passing needs about these windows is index
arithmetic, done once and held by a frozen :class:`WindowLayout`:

- the windows themselves (own nodes in the given order, then the external nodes sorted);
- one flat vector holding every window model ``A_i`` (row-major, subsystem after subsystem),
  and where each entry comes from in ``A`` (the open-loop model);
- :class:`WindowGroup`: subsystems whose windows have the same size, own-node count and
  number of inputs, so that their local design problems stack into arrays;
- :class:`MessageOperator`: the message exchange of eq (35) as one sparse matrix, from the
  closed-loop window models of the senders to the external rows of the receivers.
"""

import dataclasses
import typing

import numpy as np
import scipy.sparse

from .subsystem import SubsystemTable, offsets, ragged_arange

__all__ = ["WindowLayout", "WindowGroup", "MessageOperator", "graph_adjacency"]


def graph_adjacency(A):
    """Undirected, unweighted adjacency (CSR, no diagonal) of the graph of ``A``'s nonzeros.

    Examples
    --------
    >>> import numpy as np
    >>> graph_adjacency(np.array([[1.0, 2.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 3.0]])).toarray()
    array([[0., 1., 0.],
           [1., 0., 0.],
           [0., 0., 0.]])
    """
    n = A.shape[0]
    if scipy.sparse.issparse(A):
        coo = A.tocoo()
        r, c = coo.row, coo.col
        keep = coo.data != 0
        r, c = r[keep], c[keep]
    else:
        r, c = np.nonzero(A)
    off = r != c
    r, c = r[off], c[off]
    adj = scipy.sparse.csr_matrix((np.ones(2 * r.size), (np.r_[r, c], np.r_[c, r])), shape=(n, n))
    adj.sum_duplicates()
    adj.data[:] = 1.0
    return adj


class WindowGroup(typing.NamedTuple):
    """Subsystems with equal window size, own-node count and inputs: one stacked problem.

    Attributes
    ----------
    subsystems : (N,) ndarray of int
        The subsystems of the group, increasing.
    size, n_own, inputs : int
        Window size ``s = |W_i|``, own nodes ``n_i`` and inputs ``m_i`` of each of them.
    B : (N, s, m) ndarray
        Window input matrices ``B_i`` (zero on the external rows).
    model_index : (N, s * s) ndarray of int
        Where the entries of each window model are in the flat model vector.
    gain_index : (N, m * s) ndarray of int
        Where the entries of each gain ``K_i`` (m, s) are in the flat gain vector.
    """

    subsystems: np.ndarray
    size: int
    n_own: int
    inputs: int
    B: np.ndarray
    model_index: np.ndarray
    gain_index: np.ndarray


@dataclasses.dataclass(frozen=True, eq=False)
class MessageOperator:
    """The message exchange of eq (35) as one sparse operator.

    Subsystem ``i`` sends the closed-loop rows ``(A_i - B_i K_i)[node, :]`` of its own nodes
    (eq 34) to every subsystem ``j`` that models ``node`` as external; ``j`` reads the entries
    in its own window's columns (columns outside ``W_j`` are dropped). When several subsystems
    own ``node``, the open-loop part of the row is taken once, from the first owner, and every
    other owner adds only its control term ``-(B_o K_o)[node, :]``, so that the received row
    is the true closed-loop row whenever the windows nest.

    Attributes
    ----------
    rows : (R,) ndarray of int
        Entries of the flat model vector that receive messages: every entry of every external
        row whose node somebody owns (entries no sender covers receive 0).
    matrix : (R, 2 M) scipy.sparse.csr_matrix
        ``messages = matrix @ [closed_loop; control_term]`` with ``closed_loop`` the flat
        vector of all ``A_i - B_i K_i`` and ``control_term`` that of all ``-B_i K_i``.
    """

    rows: np.ndarray
    matrix: scipy.sparse.csr_matrix

    def __call__(self, closed_loop, control_term):
        """The messages (R,): values for ``rows`` (eq 35)."""
        return self.matrix @ np.concatenate([closed_loop, control_term])


@dataclasses.dataclass(frozen=True, eq=False)
class WindowLayout:
    """Windows, flat storage of the window models, stacked groups and the message operator.

    Built once by :meth:`build`; a distributed design round only gathers and scatters with
    these index arrays. Subsystem ``j``'s window is
    ``window_nodes[window_ptr[j]:window_ptr[j+1]]``; entry ``(p, q)`` of its window model
    ``A_j`` is ``model[model_ptr[j] + p * size[j] + q]``; entry ``(a, q)`` of its gain
    ``K_j`` (m_j, size_j) is ``gain[gain_ptr[j] + a * size[j] + q]``.

    Attributes
    ----------
    n : int
        Number of nodes.
    n_own, n_external, size, inputs : (count,) ndarray of int
        Own nodes, external nodes, window size and inputs of each subsystem.
    window_ptr, window_nodes : ndarray of int
        The windows, concatenated (own nodes first, in the given order, then the external
        nodes, sorted).
    window_subsystem, window_position : ndarray of int
        For each window slot: its subsystem and its position in that window.
    is_own : ndarray of bool
        For each window slot: whether it is an own node.
    model_ptr, gain_ptr, input_ptr : ndarray of int
        Offsets of each subsystem's window model, gain and inputs (in the global input vector).
    open_loop : (M,) ndarray
        The window models ``A[W_i, W_i]``, flat.
    own_row, own_column : (M,) ndarray of bool
        Whether each model entry is in an own node's row / column.
    gain_rows, gain_columns : ndarray of int
        Global position (input, node) of every gain entry: ``K = sum_i K_i E_i``.
    input_entries : tuple of three ndarrays
        (node, input, value) of every entry of the global input matrix.
    groups : tuple of WindowGroup
    messages : MessageOperator
    """

    n: int
    n_own: np.ndarray
    n_external: np.ndarray
    size: np.ndarray
    inputs: np.ndarray
    window_ptr: np.ndarray
    window_nodes: np.ndarray
    window_subsystem: np.ndarray
    window_position: np.ndarray
    is_own: np.ndarray
    model_ptr: np.ndarray
    gain_ptr: np.ndarray
    input_ptr: np.ndarray
    open_loop: np.ndarray
    own_row: np.ndarray
    own_column: np.ndarray
    gain_rows: np.ndarray
    gain_columns: np.ndarray
    input_entries: tuple
    groups: tuple
    messages: MessageOperator

    @property
    def count(self):
        """Number of subsystems."""
        return int(self.size.size)

    def window(self, j):
        """Window ``W_j``: own nodes (given order), then external nodes (sorted)."""
        return self.window_nodes[self.window_ptr[j] : self.window_ptr[j + 1]]

    def model(self, flat, j):
        """Window model ``A_j`` (size_j, size_j) as a view of the flat model vector."""
        s = int(self.size[j])
        return flat[self.model_ptr[j] : self.model_ptr[j + 1]].reshape(s, s)

    def gain(self, flat, j):
        """Gain ``K_j`` (m_j, size_j) as a view of the flat gain vector."""
        return flat[self.gain_ptr[j] : self.gain_ptr[j + 1]].reshape(
            int(self.inputs[j]), int(self.size[j])
        )

    # -- construction -----------------------------------------------------------------------

    @classmethod
    def build(cls, A, table: SubsystemTable, halo):
        """The layout of ``table``'s subsystems on the network ``A`` (dense or CSR).

        Default external nodes are those within graph distance ``halo`` of the own nodes;
        subsystems with explicit external nodes keep theirs.
        """
        n, ns = A.shape[0], table.count
        n_own, m = table.n_own, table.inputs
        own_sub = np.repeat(np.arange(ns), n_own)
        ext_sub, ext_cat = _external_nodes(A, own_sub, table.own_nodes, ns, halo, table)
        win = _windows(table.own_nodes, own_sub, ext_cat, ext_sub, n_own)
        s = win.size
        model_ptr = offsets(s * s)
        open_loop, own_row, own_column = _flat_models(A, win, model_ptr)
        messages = _message_operator(
            win.nodes, win.subsystem, win.ptr, win.position, win.is_own, s, model_ptr, n
        )
        # Gains: entry (j, a, q) of K_j at gain_ptr[j] + a s_j + q.
        input_ptr, gain_ptr = offsets(m), offsets(m * s)
        subK = np.repeat(np.arange(ns), m * s)
        tK = np.arange(gain_ptr[-1]) - gain_ptr[subK]
        gain_rows = input_ptr[subK] + tK // s[subK]
        gain_cols = win.nodes[win.ptr[subK] + tK % s[subK]]
        del subK, tK
        # Global input matrix entries (own node, input column, value).
        b = _input_entry_positions(table)
        input_entries = (
            table.own_nodes[table.own_ptr[b.subsystem] + b.row],
            input_ptr[b.subsystem] + b.column,
            table.B_flat,
        )
        groups = _groups(table, b, s, model_ptr, gain_ptr)
        layout = cls(
            n=n,
            n_own=n_own,
            n_external=win.n_external,
            size=s,
            inputs=m,
            window_ptr=win.ptr,
            window_nodes=win.nodes,
            window_subsystem=win.subsystem,
            window_position=win.position,
            is_own=win.is_own,
            model_ptr=model_ptr,
            gain_ptr=gain_ptr,
            input_ptr=input_ptr,
            open_loop=open_loop,
            own_row=own_row,
            own_column=own_column,
            gain_rows=gain_rows,
            gain_columns=gain_cols,
            input_entries=input_entries,
            groups=groups,
            messages=messages,
        )
        for f in dataclasses.fields(layout):
            value = getattr(layout, f.name)
            if isinstance(value, np.ndarray):
                value.flags.writeable = False
        return layout

    def dropped_couplings(self, A, limit=5):
        """Own nodes coupled by ``A`` to nodes outside their window: ``(count, examples)``.

        ``examples`` lists up to ``limit`` tuples ``(subsystem, node, outside nodes)``.
        """
        sparse = scipy.sparse.issparse(A)
        if sparse:  # nonzeros per row: a stored 0 is no coupling
            A = A.tocsr()
            stored_row = np.repeat(np.arange(A.shape[0]), np.diff(A.indptr))
            row_nnz = np.bincount(stored_row[A.data != 0], minlength=A.shape[0])
        else:
            row_nnz = np.count_nonzero(A, axis=1)
        s = self.size
        sub2 = np.repeat(np.arange(self.count), s * s)
        p = (np.arange(self.open_loop.size) - self.model_ptr[sub2]) // s[sub2]
        row_slot = self.window_ptr[sub2] + p
        captured = np.bincount(
            row_slot[(self.open_loop != 0) & self.own_row], minlength=self.window_nodes.size
        )
        own_slots = np.flatnonzero(self.is_own)
        bad = own_slots[captured[own_slots] < row_nnz[self.window_nodes[own_slots]]]
        examples = []
        for slot in bad[:limit]:
            j, node = int(self.window_subsystem[slot]), int(self.window_nodes[slot])
            if sparse:
                nbrs = A.indices[A.indptr[node] : A.indptr[node + 1]]
                nbrs = nbrs[A.data[A.indptr[node] : A.indptr[node + 1]] != 0]
            else:
                nbrs = np.flatnonzero(A[node])
            examples.append((j, node, np.setdiff1d(nbrs, self.window(j)).tolist()))
        return int(bad.size), examples


class _Windows(typing.NamedTuple):
    """The windows, concatenated: own nodes (given order) then external nodes (sorted).

    ``nodes``, ``subsystem``, ``position`` and ``is_own`` per window slot; per subsystem,
    ``ptr`` the offset of its window, ``size`` its length and ``n_external`` its external
    nodes.
    """

    nodes: np.ndarray
    subsystem: np.ndarray
    ptr: np.ndarray
    position: np.ndarray
    is_own: np.ndarray
    size: np.ndarray
    n_external: np.ndarray


def _windows(own_cat, own_sub, ext_cat, ext_sub, n_own):
    """The :class:`_Windows` of the own and external nodes (each with its subsystem)."""
    n_ext = np.bincount(ext_sub, minlength=n_own.size).astype(np.int64)
    s = n_own + n_ext
    part = np.r_[np.zeros(own_cat.size, np.int64), np.ones(ext_cat.size, np.int64)]
    subj = np.r_[own_sub, ext_sub]
    order = np.lexsort((np.arange(part.size), part, subj))
    nodes, sub = np.r_[own_cat, ext_cat][order], subj[order]
    ptr = offsets(s)
    return _Windows(
        nodes=nodes,
        subsystem=sub,
        ptr=ptr,
        position=np.arange(nodes.size) - ptr[sub],
        is_own=part[order] == 0,
        size=s,
        n_external=n_ext,
    )


def _flat_models(A, win, model_ptr):
    """The open-loop window models ``A[W_j, W_j]``, flat (entry ``(j, p, q)`` at
    ``model_ptr[j] + p s_j + q``), and whether each entry is in an own row / column."""
    s = win.size
    sub2 = np.repeat(np.arange(s.size), s * s)
    t = np.arange(model_ptr[-1]) - model_ptr[sub2]
    s2 = s[sub2]
    row_slot, col_slot = win.ptr[sub2] + t // s2, win.ptr[sub2] + t % s2
    del sub2, t, s2
    open_loop = _entries(A, win.nodes[row_slot], win.nodes[col_slot])
    return open_loop, win.is_own[row_slot], win.is_own[col_slot]


class _InputEntries(typing.NamedTuple):
    """Per entry of ``SubsystemTable.B_flat``: its subsystem, own-node row and input column."""

    subsystem: np.ndarray
    row: np.ndarray
    column: np.ndarray


def _input_entry_positions(table):
    """The :class:`_InputEntries` of ``table``."""
    n_own, m = table.n_own, table.inputs
    sub = np.repeat(np.arange(table.count), n_own * m)
    t = np.arange(table.B_flat.size) - table.B_ptr[sub]
    return _InputEntries(subsystem=sub, row=t // m[sub], column=t % m[sub])


def _groups(table, b, s, model_ptr, gain_ptr):
    """The :class:`WindowGroup` of every (window size, own nodes, inputs), with stacked
    ``B_i`` built from the input entries ``b``."""
    n_own, m, ns = table.n_own, table.inputs, table.count
    key = (s * (n_own.max() + 1) + n_own) * (m.max() + 1) + m
    keys, inverse = np.unique(key, return_inverse=True)
    members = np.argsort(inverse, kind="stable")
    bounds = offsets(np.bincount(inverse, minlength=keys.size))
    groups = []
    for g in range(keys.size):
        J = members[bounds[g] : bounds[g + 1]]
        sg, ng, mg = int(s[J[0]]), int(n_own[J[0]]), int(m[J[0]])
        local = np.full(ns, -1)
        local[J] = np.arange(J.size)
        inJ = local[b.subsystem] >= 0
        Bst = np.zeros((J.size, sg, mg))
        Bst[local[b.subsystem][inJ], b.row[inJ], b.column[inJ]] = table.B_flat[inJ]
        Bst.flags.writeable = False
        groups.append(
            WindowGroup(
                subsystems=J,
                size=sg,
                n_own=ng,
                inputs=mg,
                B=Bst,
                model_index=model_ptr[J][:, None] + np.arange(sg * sg),
                gain_index=gain_ptr[J][:, None] + np.arange(mg * sg),
            )
        )
    return tuple(groups)


def _entries(A, rows, cols):
    """``A[rows[k], cols[k]]`` for all k, dense or CSR, without densifying."""
    if rows.size == 0:
        return np.zeros(0)
    if not scipy.sparse.issparse(A):
        return A[rows, cols]
    # CSR lookup: the position of each (row, col) among the sorted column indices of its row
    A = A.tocsr()
    if A.nnz == 0:  # no stored entry (A = 0): nothing to look up
        return np.zeros(rows.size)
    A.sort_indices()
    lo, hi = A.indptr[rows], A.indptr[rows + 1]
    keys = (
        A.indices.astype(np.int64)
        + np.repeat(np.arange(A.shape[0], dtype=np.int64), np.diff(A.indptr)) * A.shape[1]
    )
    want = rows.astype(np.int64) * A.shape[1] + cols
    pos = np.searchsorted(keys, want)
    pos = np.minimum(pos, max(keys.size - 1, 0))
    found = (keys.size > 0) & (pos >= lo) & (pos < hi)
    found &= keys[pos] == want
    out = np.zeros(rows.size)
    out[found] = A.data[pos[found]]
    return out


def _external_nodes(A, own_sub, own_cat, ns, halo, table):
    """Default external nodes (graph distance <= halo) unless given: (subsystem, node) sorted."""
    n = A.shape[0]
    S_own = scipy.sparse.csr_matrix((np.ones(own_cat.size), (own_sub, own_cat)), shape=(ns, n))
    S = S_own
    if halo > 0:
        adj = graph_adjacency(A)
        for _ in range(halo):  # one graph step per unit of halo
            grown = S + S @ adj
            grown.data[:] = 1.0
            if grown.nnz == S.nnz:  # the windows stopped growing: done
                break
            S = grown
    D = (S - S_own).tocsr()
    D.data[np.abs(D.data) < 0.5] = 0.0
    D.eliminate_zeros()
    D.sort_indices()
    ext_sub = np.repeat(np.arange(ns), np.diff(D.indptr))
    ext_cat = D.indices.astype(np.int64)
    explicit = table.explicit
    if explicit.any():
        keep = ~explicit[ext_sub]
        idx = np.flatnonzero(explicit)
        counts = np.diff(table.external_ptr)[idx]
        given_sub = np.repeat(idx, counts)
        given = np.concatenate(
            [table.external_nodes[table.external_ptr[j] : table.external_ptr[j + 1]] for j in idx]
        )
        ext_sub = np.concatenate([ext_sub[keep], given_sub])
        ext_cat = np.concatenate([ext_cat[keep], given])
        order = np.lexsort((ext_cat, ext_sub))
        ext_sub, ext_cat = ext_sub[order], ext_cat[order].astype(np.int64)
    return ext_sub, ext_cat


def _message_operator(win_nodes, win_sub, win_ptr, win_pos, is_own, s, model_ptr, n):
    """Eq (35) as a sparse operator: see :class:`MessageOperator`."""
    M = int(model_ptr[-1])
    # Owners of each node: own window slots sorted by node.
    own_slots = np.flatnonzero(is_own)
    by_node = own_slots[np.argsort(win_nodes[own_slots], kind="stable")]
    owner_nodes = win_nodes[by_node]
    ext_slots = np.flatnonzero(~is_own)
    e_nodes = win_nodes[ext_slots]
    lo = np.searchsorted(owner_nodes, e_nodes, "left")
    n_owners = np.searchsorted(owner_nodes, e_nodes, "right") - lo
    # Receiving entries: every column of every external row that somebody owns.
    owned_ext = ext_slots[n_owners > 0]
    rj = win_sub[owned_ext]
    rows = np.repeat(model_ptr[rj] + win_pos[owned_ext] * s[rj], s[rj]) + ragged_arange(s[rj])
    # (receiver's external slot, sender's own slot) pairs; the first owner is primary.
    pair_ext = np.repeat(ext_slots, n_owners)
    k = ragged_arange(n_owners)
    pair_own = by_node[np.repeat(lo, n_owners) + k]
    primary = np.repeat(k == 0, s[win_sub[pair_own]])
    # Each pair over the sender's window columns q: where column node q sits in W_receiver.
    sender = win_sub[pair_own]
    q = ragged_arange(s[sender])
    pe, po = np.repeat(pair_ext, s[sender]), np.repeat(pair_own, s[sender])
    i_sub, j_sub = win_sub[po], win_sub[pe]
    col_node = win_nodes[win_ptr[i_sub] + q]
    slot_keys = win_sub.astype(np.int64) * n + win_nodes
    korder = np.argsort(slot_keys, kind="stable")
    skeys = slot_keys[korder]
    want = j_sub.astype(np.int64) * n + col_node
    loc = np.minimum(np.searchsorted(skeys, want), skeys.size - 1)
    found = skeys[loc] == want
    pos_j = win_pos[korder[loc]]
    src = model_ptr[i_sub] + win_pos[po] * s[i_sub] + q  # sender's closed-loop entry
    src = np.where(primary, src, src + M)  # other owners: control term
    dst = model_ptr[j_sub] + win_pos[pe] * s[j_sub] + pos_j
    src, dst = src[found], dst[found]
    matrix = scipy.sparse.csr_matrix(
        (np.ones(src.size), (np.searchsorted(rows, dst), src)), shape=(rows.size, 2 * M)
    )
    return MessageOperator(rows=rows, matrix=matrix)
