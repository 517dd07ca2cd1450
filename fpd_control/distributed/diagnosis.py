"""Explaining how a distributed fit failed or ended (paper §III-B).

A message passing can go wrong in ways a user can act on, and the messages say which:

- a local design of the first round cannot be made (:func:`raise_local_failure`): the
  message names the subsystem, the nodes its uncontrollable mode lives on, and whether the
  mode is of its own nodes (actuators missing) or made by its model of the external rows
  (an unowned or truncated neighbourhood);
- the fit ends without meeting its tolerance, or with a global loop that is not certified
  stable (:func:`warn_fit_end`): a :class:`~fpd_control.ConvergenceWarning` saying why it
  stopped and which subsystems moved most (:func:`worst_subsystems`), a
  :class:`~fpd_control.StabilityWarning` with the certificate.
"""

import warnings

import numpy as np

from ..errors import ConvergenceWarning, DesignError, NotStabilizableError, StabilityWarning

__all__ = ["mode_nodes", "raise_local_failure", "worst_subsystems", "warn_fit_end"]


def mode_nodes(M, lam, window, n_own):
    """Where the mode of ``M`` (a window model, or its transpose for the left eigenvector)
    at the eigenvalue nearest ``lam`` lives: the own and external nodes of ``window`` (own
    nodes first, ``n_own`` of them) on which its eigenvector has at least a tenth of its
    largest modulus.

    Examples
    --------
    >>> import numpy as np
    >>> own, ext = mode_nodes(np.diag([0.5, 2.0, 0.1]), 2.0, np.array([7, 8, 9]), 1)
    >>> own.tolist(), ext.tolist()
    ([], [8])
    """
    vals, vecs = np.linalg.eig(M)
    v = np.abs(vecs[:, np.argmin(np.abs(vals - lam))])
    on = v >= 0.1 * v.max()
    return window[:n_own][on[:n_own]], window[n_own:][on[n_own:]]


def raise_local_failure(layout, models, failure, init):
    """Re-raise a first-round local failure naming the subsystem and why.

    Parameters
    ----------
    layout : WindowLayout
    models : (M,) ndarray
        The flat window models of the round.
    failure : LocalFailure
    init : str
        The fit's ``init`` (whether the external rows start open loop).

    Raises
    ------
    NotStabilizableError
        The local model has a mode its actuators cannot reach.
    DesignError
        Any other failure of the local DARE.
    """
    j, cls_name, message, eig = failure
    model = layout.model(models, j)
    window, n_own = layout.window(j), int(layout.n_own[j])
    if cls_name != "NotStabilizableError" or eig is None:
        raise DesignError(f"{message} (local window {window.tolist()})")
    own_nodes, ext_nodes = mode_nodes(model.T, eig, window, n_own)  # left eigenvector
    where = f"the mode lives on own nodes {own_nodes.tolist()}"
    # unless the start is open-loop, the external rows do not depend on the own nodes, so
    # the model is block upper triangular and an eigenvalue of the own block A_oo is a
    # mode of the own nodes (its left eigenvector still reaches the external nodes)
    own_eigs = np.linalg.eigvals(model[:n_own, :n_own])
    own_mode = init != "open-loop" and bool(
        np.min(np.abs(own_eigs - eig)) <= 1e-8 * max(1.0, abs(eig))
    )
    if ext_nodes.size == 0 or own_mode:
        why = (
            "; its actuators B cannot reach it (in the local model, where the external "
            "nodes are not yet regulated): add or move actuators"
        )
    else:
        why = _external_mode(ext_nodes, init)
    raise NotStabilizableError(f"{message}; {where}{why}", eigenvalue=eig)


def _external_mode(ext_nodes, init):
    """Why a mode on external nodes is unstable in the local model, and what to try."""
    # with a zero or random start the rows of owned external nodes do not depend on
    # the own nodes: the mode is made by the open-loop rows of unowned external nodes
    source = (
        "the open-loop start truncates the neighbours' rows (try init='zero')"
        if init == "open-loop"
        else "external nodes owned by no subsystem keep "
        "their open-loop rows, truncated to the window (give them an owner)"
    )
    return (
        f" and external nodes {ext_nodes.tolist()}: an unstable external mode it "
        f"cannot influence, made by its model of the external rows; {source}, or "
        f"use a larger halo or more actuators"
    )


def worst_subsystems(moved, layout, count=5):
    """The subsystems whose gains moved most (by ``max |dK|`` of the flat ``moved``),
    largest first, at most ``count``."""
    if moved.size == 0:
        return np.zeros(0, dtype=np.int64)
    sub = np.repeat(np.arange(layout.count), np.diff(layout.gain_ptr))
    per = np.zeros(layout.count)
    np.maximum.at(per, sub, np.nan_to_num(moved, nan=np.inf))
    order = np.argsort(per)[::-1][:count]
    return order[per[order] > 0]


def warn_fit_end(end, certificate, *, tol, stacklevel, fallback=None):
    """Warn when a fit did not converge or its global loop is not certified stable.

    Parameters
    ----------
    end : FitState
        How the message passing ended (:mod:`~fpd_control.distributed.fit`).
    certificate : StabilityCertificate
        The certificate of the design kept.
    tol : float
        The fit's tolerance.
    stacklevel : int
        The caller's own (the warnings name its caller at 2).
    fallback : FallbackResult, optional
        What the structured fallback did, if it ran: the warnings say so.
    """
    if not end.converged:
        why = end.stop or (
            f"max |dK| = {end.history['residual'][-1]:.3g} >= tol * damping = "
            f"{tol * end.damping:.3g} after {end.rounds} rounds"
        )
        moved = (
            f"; the gains of subsystems {end.worst.tolist()} moved most in the last round"
            if end.worst.size
            else ""
        )
        kept = (
            f"the structured fallback replaced its best iterate ({fallback.reason}; {certificate})"
            if fallback is not None and fallback.found
            else f"the design keeps the best iterate ({certificate})"
        )
        warnings.warn(
            f"DistributedFPD did not converge: {why}{moved}; {kept}. Try a larger halo, more "
            "or other actuators (e.g. one per node), another init, a smaller damping or more "
            "rounds",
            ConvergenceWarning,
            stacklevel=stacklevel + 1,
        )
    if certificate.stable and not certificate.proved:
        warnings.warn(
            f"the global closed loop A - sum_i B_i K_i E_i of this DistributedFPD is estimated "
            f"Schur stable, but no proof fitted in the time of the rounds ({certificate}): "
            f"stable_ = False. An estimate can miss a mode of a strongly non-normal loop; "
            f"dist.certify(timeout=...) tries a proof with a budget of its own",
            StabilityWarning,
            stacklevel=stacklevel + 1,
        )
    elif not certificate.stable:
        warnings.warn(
            f"the global closed loop A - sum_i B_i K_i E_i of this DistributedFPD is not "
            f"certified Schur stable ({certificate}): stable_ = False"
            + (
                "; the local designs converged, but they are stable only in their own models"
                if end.converged
                else ""
            )
            + (
                f"; the structured fallback found no stabilising controller with the windows' "
                f"sparsity: {fallback.reason}"
                if fallback is not None
                else ""
            ),
            StabilityWarning,
            stacklevel=stacklevel + 1,
        )
