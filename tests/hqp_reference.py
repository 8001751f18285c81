"""Independent references for strict-priority stacks (test code only).

Written apart from :mod:`hqp.solvers`: no null-space elimination, no
shortcuts, no warm starts.

* :func:`lexicographic_least_squares`: equality stacks by the SVD null-space
  recursion (exact, min-norm).
* :func:`reference_cascade`: any stack, the textbook Kanoun et al. cascade in
  full coordinates, each level one QP in ``(x, w)`` solved by quadprog
  (Clarabel where it fails), previous optima
  kept as equality rows and shifted inequality rows, then ``min ||x||^2``.
"""

from __future__ import annotations

import warnings

import numpy as np
import qpsolvers
import scipy.linalg
import scipy.sparse

import hqp


def lexicographic_least_squares(stack: hqp.Stack, rcond: float = 1e-10) -> np.ndarray:
    """Exact min-norm lexicographic least-squares solution of an equality stack."""
    n = stack.n
    x = np.zeros(n)
    basis = np.eye(n)
    for level in stack.levels:
        if level.A.shape[0] == 0 or basis.shape[1] == 0:
            continue
        reduced = level.A @ basis
        x = x + basis @ (np.linalg.pinv(reduced, rcond=rcond) @ (level.b - level.A @ x))
        null = scipy.linalg.null_space(reduced, rcond=rcond)
        basis = basis @ null
    return x - basis @ (basis.T @ x)


def _independent_rows(E: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Orthonormal rows spanning E's row space, with the matching targets."""
    if E.shape[0] == 0:
        return E, f
    U, s, Vt = np.linalg.svd(E, full_matrices=False)
    keep = s > 1e-10 * max(1.0, s[0])
    return Vt[keep], (U[:, keep].T @ f) / s[keep]


def _qp(P, q, G, h, A, b, lb, ub) -> np.ndarray:
    """quadprog (exact dual active set), Clarabel (interior point) where it fails."""
    try:
        x = qpsolvers.solve_qp(P + 1e-10 * np.eye(q.size), q, G, h, A, b, lb, ub, solver="quadprog")
    except ValueError:  # quadprog raises on numerically inconsistent constraints
        x = None
    if x is None:
        sparse = scipy.sparse.csc_matrix
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # Clarabel's status chatter
            x = qpsolvers.solve_qp(
                sparse(P), q, None if G is None else sparse(G), h,
                None if A is None else sparse(A), b, lb, ub, solver="clarabel",
            )
    assert x is not None, "reference QP failed"
    return x


def reference_cascade(
    stack: hqp.Stack,
    equality_weights: list[float] | None = None,
    inequality_weights: list[np.ndarray] | None = None,
) -> np.ndarray:
    """Lexicographic optimum by a full-space cascade of Clarabel QPs.

    Args:
        stack: Any stack.
        equality_weights: Per level, the weight of ``||A x - b||^2`` (default 1).
        inequality_weights: Per level, one weight per inequality row on its
            squared violation (default 1); used to state DAQP's row
            normalisation.

    Returns:
        ``x``, shape (n,).
    """
    n = stack.n
    lb = stack.lb if stack.lb is not None else np.full(n, -np.inf)
    ub = stack.ub if stack.ub is not None else np.full(n, np.inf)
    E, f = np.zeros((0, n)), np.zeros(0)  # frozen equalities
    D, lo, hi = np.zeros((0, n)), np.zeros(0), np.zeros(0)  # frozen inequalities
    x = np.zeros(n)
    for k, level in enumerate(stack.levels):
        A, b, C = level.A, level.b, level.C
        lower, upper = level.lower, level.upper
        if A.shape[0] + C.shape[0] == 0:
            continue
        we = 1.0 if equality_weights is None else equality_weights[k]
        wi = np.ones(C.shape[0]) if inequality_weights is None else inequality_weights[k]
        m = C.shape[0]
        # variables (x, w); w scaled so that the weighted slack cost is ||w||^2
        P = np.zeros((n + m, n + m))
        P[:n, :n] = we * A.T @ A
        P[n:, n:] = np.diag(wi)
        q = np.zeros(n + m)
        q[:n] = -we * A.T @ b
        G_rows, h_rows = [], []
        E_rows, f_rows = [np.concatenate([E, np.zeros((E.shape[0], m))], axis=1)], [f]
        for rows, low, high, slack in ((D, lo, hi, False), (C, lower, upper, True)):
            full = np.zeros((rows.shape[0], n + m))
            full[:, :n] = rows
            if slack:
                full[:, n:] = -np.eye(m)
            # A row with l = u is an equality row (quadprog rejects the two
            # opposite inequalities as inconsistent).
            fixed = np.isfinite(low) & (low == high)
            up, down = np.isfinite(high) & ~fixed, np.isfinite(low) & ~fixed
            G_rows += [full[up], -full[down]]
            h_rows += [high[up], -low[down]]
            E_rows.append(full[fixed])
            f_rows.append(low[fixed])
        G = np.concatenate(G_rows)
        h = np.concatenate(h_rows)
        E_full, f_full = np.concatenate(E_rows), np.concatenate(f_rows)
        y = _qp(
            P + 1e-12 * np.eye(n + m),
            q,
            G if G.shape[0] else None,
            h if G.shape[0] else None,
            E_full if E_full.shape[0] else None,
            f_full if E_full.shape[0] else None,
            np.concatenate([lb, np.full(m, -np.inf)]),
            np.concatenate([ub, np.full(m, np.inf)]),
        )
        x, w = y[:n], y[n:]
        if A.shape[0]:
            E, f = _independent_rows(np.concatenate([E, A]), np.concatenate([E @ x, A @ x]))
        if m:
            w = C @ x - np.clip(C @ x, lower, upper)
            D = np.concatenate([D, C])
            lo = np.concatenate([lo, lower + w - 1e-9])
            hi = np.concatenate([hi, upper + w + 1e-9])
        # keep the frozen rows feasible at the new point despite round-off
        if D.shape[0]:
            lo = np.minimum(lo, D @ x - 1e-10)
            hi = np.maximum(hi, D @ x + 1e-10)
    # tie-break: min ||x||^2 over the last optimal set
    up, down = np.isfinite(hi), np.isfinite(lo)
    G = np.concatenate([D[up], -D[down]])
    h = np.concatenate([hi[up], -lo[down]])
    return _qp(
        np.eye(n),
        np.zeros(n),
        G if G.shape[0] else None,
        h if G.shape[0] else None,
        E if E.shape[0] else None,
        f if E.shape[0] else None,
        lb,
        ub,
    )
