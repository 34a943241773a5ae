"""Private: the continuous-time rho KYP LMI with D = 0 compiled directly for Clarabel.

The output-feedback index of a strictly proper continuous system (the user port of the
chain: 8 states, D = 0) is the LMI problem of :mod:`nanoctl.analysis.passivity` with the zero
lower-right block eliminated::

    maximise rho  s.t.  P B = C'/2,  He(A'P) + rho C'C <= 0  (and P >= 0 when asked)

cvxpy spends more time per solve on it (its parametrised problem is re-evaluated, mapped to
cones and its solution unpacked: about 3 ms) than Clarabel does solving it (about 2.5 ms).
Here the same conic problem is assembled in numpy, as cvxpy 1.9 hands it to Clarabel: the
same variables in the same order (rho, then the upper triangle of P row by row), the same
cone rows (the equality, then P >= 0, then the LMI; PSD cones as upper triangles, column-major,
off-diagonal entries times sqrt 2) and the same coefficients; tests/test_sweep.py checks the
matrices against cvxpy's and the solutions against the cvxpy solve. Statuses are mapped as
cvxpy maps Clarabel's, so :func:`nanoctl.analysis.passivity._solve` acts on them unchanged.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from nanoctl._clarabel import CVXPY_STATUS, svec_layout

__all__ = ["RhoSolution", "rho_problem_data", "solve_rho_eliminated"]

_WITH_SOLUTION = ("optimal", "optimal_inaccurate", "user_limit")


@dataclass(frozen=True)
class RhoSolution:
    """Outcome of one solve: cvxpy's status string; rho and P when a solution is present
    (as cvxpy sets variable values: optimal, reduced accuracy, iteration limit)."""

    status: str
    rho: float | None
    P: np.ndarray | None


@functools.lru_cache(maxsize=16)
def _structure(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Index tables of size n: the (k, l) of each P variable (row-major upper triangle),
    the (i, j) of each svec entry (upper triangle, column-major) and its scale."""
    k, l_ = np.triu_indices(n)  # row-major upper triangle: cvxpy's order of P's entries
    i, j, scale = svec_layout(n)
    return k, l_, i, j, scale


def _dense(
    A: np.ndarray, B: np.ndarray, C: np.ndarray, psd: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[tuple[str, int]]]:
    """:func:`rho_problem_data` with the constraint matrix dense."""
    n, m = B.shape
    k, l_, i, j, scale = _structure(n)
    nv = k.size
    # E[v] = e_k e_l' + e_l e_k' (k != l) or e_k e_k': P = sum_v x_v E[v]
    E = np.zeros((nv, n, n))
    E[np.arange(nv), k, l_] = 1.0
    E[np.arange(nv), l_, k] = 1.0
    # equality P B - C'/2 = 0, vec column-major
    PB = E @ B  # (nv, n, m)
    A_eq = np.zeros((n * m, 1 + nv))
    A_eq[:, 1:] = -PB.transpose(2, 1, 0).reshape(n * m, nv)  # cvxpy: C'/2 - P B = 0
    b_eq = 0.0 - 0.5 * C.T.reshape(n * m, order="F")  # +0.0 where C is 0, as cvxpy
    # LMI He(A'P) + rho C'C <= 0: s = -svec(F) = b - A x with b = 0, A = svec coefficients
    # He(X) = X/2 + X'/2 with X = A'P + PA, each term scaled by the svec factor and 1/2
    # before the sums, as cvxpy sums them (measured bit for bit against its matrices)
    h = (0.5 * scale)[None, :]
    AtE, EA = np.swapaxes(A, 0, 1)[None] @ E, E @ A[None]
    F = (h * AtE[:, i, j] + h * EA[:, i, j]) + (h * AtE[:, j, i] + h * EA[:, j, i])
    CtC = C.T @ C
    CtC = 0.5 * (CtC + CtC.T)
    A_lmi = np.empty((i.size, 1 + nv))
    A_lmi[:, 0] = scale * CtC[i, j]
    A_lmi[:, 1:] = F.T
    blocks, rhs, cones = [A_eq], [b_eq], [("zero", n * m)]
    if psd:  # s = svec(P) = 0 - A x
        A_p = np.zeros((i.size, 1 + nv))
        var_of = np.zeros((n, n), dtype=int)
        var_of[k, l_] = np.arange(nv)
        var_of[l_, k] = np.arange(nv)
        A_p[np.arange(i.size), 1 + var_of[i, j]] = -scale
        blocks.append(A_p)
        rhs.append(np.zeros(i.size))
        cones.append(("psd", n))
    blocks.append(A_lmi)
    rhs.append(np.zeros(i.size))
    cones.append(("psd", n))
    q = np.zeros(1 + nv)
    q[0] = -1.0
    return np.vstack(blocks), np.concatenate(rhs), q, cones


def rho_problem_data(
    A: np.ndarray, B: np.ndarray, C: np.ndarray, psd: bool
) -> tuple[sp.csc_matrix, np.ndarray, np.ndarray, list[tuple[str, int]]]:
    """Clarabel data ``(A_c, b, q, cones)`` of the eliminated rho LMI: ``A_c x + s = b``,
    ``s`` in the cones (("zero", n m), then ("psd", n) for P >= 0 if ``psd``, then
    ("psd", n) for the LMI), minimise ``q' x`` with x = (rho, upper triangle of P by rows)."""
    M, b, q, cones = _dense(A, B, C, psd)
    n, m = B.shape
    rows, cols = _pattern(n, m, psd)
    # cvxpy's sparsity pattern, explicit zeros included (every entry that depends on A, B
    # or C): Clarabel's KKT ordering, hence its rounding, follows the pattern
    Ac = sp.csc_matrix((M[rows, cols], (rows, cols)), shape=M.shape)
    return Ac, b, q, cones


@functools.lru_cache(maxsize=16)
def _pattern(n: int, m: int, psd: bool) -> tuple[np.ndarray, np.ndarray]:
    """Rows and columns of the structural nonzeros: the entries nonzero for all-ones data
    (no cancellation is possible there: every coefficient is a sum of products of data
    entries with positive weights)."""
    M = _dense(np.ones((n, n)), np.ones((n, m)), np.ones((m, n)), psd)[0]
    r, c = np.nonzero(M.T)  # column by column: the CSC order
    return c, r


def solve_rho_eliminated(
    A: np.ndarray,
    B: np.ndarray,
    C: np.ndarray,
    psd: bool,
    settings: dict[str, float] | None = None,
) -> RhoSolution:
    """Solve the eliminated rho LMI with Clarabel (``settings``: Clarabel settings, the
    rest at Clarabel's defaults, quiet).

    Raises
    ------
    RuntimeError
        When Clarabel fails outright (cvxpy raises its SolverError there).
    """
    import clarabel

    Ac, b, q, cones = rho_problem_data(A, B, C, psd)
    nx = q.size
    s = clarabel.DefaultSettings()
    s.verbose = False
    for key, v in (settings or {}).items():
        setattr(s, key, v)
    cl = [
        clarabel.ZeroConeT(d) if kind == "zero" else clarabel.PSDTriangleConeT(d)
        for kind, d in cones
    ]
    try:
        sol = clarabel.DefaultSolver(sp.csc_matrix((nx, nx)), q, Ac, b, cl, s).solve()
    except BaseException as e:  # a Rust panic surfaces as a PanicException
        if isinstance(e, KeyboardInterrupt | SystemExit):
            raise
        raise RuntimeError(f"Clarabel failed: {e}") from e
    status = CVXPY_STATUS.get(str(sol.status))
    if status is None:  # NumericalError, InsufficientProgress, Unsolved
        raise RuntimeError(f"Clarabel returned status {sol.status}")
    if status not in _WITH_SOLUTION:
        return RhoSolution(status, None, None)
    x = np.asarray(sol.x, dtype=float)
    n = B.shape[0]
    k, l_, *_ = _structure(n)
    P = np.zeros((n, n))
    P[k, l_] = x[1:]
    P[l_, k] = x[1:]
    return RhoSolution(status, float(x[0]), P)
