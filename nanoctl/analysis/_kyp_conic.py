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
    ("psd", n) for the LMI), minimise ``q' x`` with x = (rho, upper triangle of P by rows).

    The entries are gathered from A, B and C by index tables (:func:`_gather`) with the
    arithmetic of :func:`_dense` (hence of cvxpy), term by term: the same numbers, bit for
    bit, without the dense (n(n+1)/2, n, n) products (measured 0.5 ms -> 0.05 ms for n = 8)."""
    n, m = B.shape
    g = _gather(n, m, psd)
    a = np.append(A.ravel(), 0.0)  # index n n: a term that is absent (0)
    h = g.lmi_half_scale
    data = np.empty(g.nnz)
    data[g.lmi_at] = (h * a[g.t1] + h * a[g.t2]) + (h * a[g.t3] + h * a[g.t4])
    CtC = C.T @ C
    CtC = 0.5 * (CtC + CtC.T)
    data[g.rho_at] = g.rho_scale * CtC[g.rho_i, g.rho_j]
    data[g.eq_at] = -B.ravel()[g.eq_src]
    data[g.psd_at] = g.psd_value
    Ac = sp.csc_matrix((data, g.indices, g.indptr), shape=g.shape)
    b = np.zeros(g.shape[0])
    b[: n * m] = 0.0 - 0.5 * C.T.reshape(n * m, order="F")  # +0.0 where C is 0, as cvxpy
    q = np.zeros(g.shape[1])
    q[0] = -1.0
    return Ac, b, q, g.cones


@dataclass(frozen=True)
class _Tables:
    """Where each structural nonzero of the constraint matrix (CSC order) comes from."""

    shape: tuple[int, int]
    nnz: int
    indices: np.ndarray
    indptr: np.ndarray
    cones: list[tuple[str, int]]
    lmi_at: np.ndarray  # LMI rows, P columns: (h a[t1] + h a[t2]) + (h a[t3] + h a[t4])
    t1: np.ndarray
    t2: np.ndarray
    t3: np.ndarray
    t4: np.ndarray
    lmi_half_scale: np.ndarray
    rho_at: np.ndarray  # LMI rows, rho column: scale * CtC[i, j]
    rho_i: np.ndarray
    rho_j: np.ndarray
    rho_scale: np.ndarray
    eq_at: np.ndarray  # equality rows: -B.ravel()[eq_src]
    eq_src: np.ndarray
    psd_at: np.ndarray  # P >= 0 rows: constants
    psd_value: np.ndarray


@functools.lru_cache(maxsize=16)
def _gather(n: int, m: int, psd: bool) -> _Tables:
    """Index tables of :func:`rho_problem_data`. With E[v] = e_k e_l' + e_l e_k' (or e_k e_k')
    every entry of A'E[v], E[v] A and E[v] B is a single entry of A or B, or an exact zero
    (the other products are 0 * x): so the entry of the LMI row of svec position (i, j) and
    variable v is (h t1 + h t2) + (h t3 + h t4) with t1 = (A'E)[i, j], t2 = (EA)[i, j],
    t3 = (A'E)[j, i], t4 = (EA)[j, i], as :func:`_dense` sums them."""
    rows, cols = _pattern(n, m, psd)
    k, l_, i, j, scale = _structure(n)
    nv, ns, neq = k.size, i.size, n * m
    absent = n * n

    def a_entry(cond1: np.ndarray, src1: np.ndarray, cond2: np.ndarray, src2: np.ndarray):
        return np.where(cond1, src1, np.where(cond2, src2, absent))

    cones: list[tuple[str, int]] = [("zero", neq)] + [("psd", n)] * (2 if psd else 1)
    lmi0 = neq + (ns if psd else 0)  # first LMI row
    is_lmi, is_eq = rows >= lmi0, rows < neq
    is_psd = ~is_lmi & ~is_eq
    at = np.arange(rows.size)
    # LMI rows, P columns
    sel = is_lmi & (cols > 0)
    s, v = rows[sel] - lmi0, cols[sel] - 1
    ks, ls, is_, js = k[v], l_[v], i[s], j[s]
    t1 = a_entry(js == ls, ks * n + is_, js == ks, ls * n + is_)  # A[k, i] or A[l, i]
    t2 = a_entry(is_ == ks, ls * n + js, is_ == ls, ks * n + js)  # A[l, j] or A[k, j]
    t3 = a_entry(is_ == ls, ks * n + js, is_ == ks, ls * n + js)  # A[k, j] or A[l, j]
    t4 = a_entry(js == ks, ls * n + is_, js == ls, ks * n + is_)  # A[l, i] or A[k, i]
    lmi_at, h = at[sel], 0.5 * scale[s]
    # LMI rows, rho column
    sel_r = is_lmi & (cols == 0)
    s_r = rows[sel_r] - lmi0
    # equality rows (vec column-major: row = q n + p): -(E[v] B)[p, q]
    p, qq, v = rows[is_eq] % n, rows[is_eq] // n, cols[is_eq] - 1
    eq_src = np.where(p == k[v], l_[v] * m + qq, k[v] * m + qq)  # B[l, q] or B[k, q]
    # P >= 0 rows: -scale of the svec entry
    psd_value = -scale[rows[is_psd] - neq]
    shape = (neq + ns * (2 if psd else 1), 1 + nv)
    indptr = np.searchsorted(cols, np.arange(shape[1] + 1)).astype(np.int64)
    return _Tables(
        shape, rows.size, rows.astype(np.int64), indptr, cones,
        lmi_at, t1, t2, t3, t4, h, at[sel_r], i[s_r], j[s_r], scale[s_r],
        at[is_eq], eq_src, at[is_psd], psd_value,
    )  # fmt: skip


@functools.lru_cache(maxsize=16)
def _pattern(n: int, m: int, psd: bool) -> tuple[np.ndarray, np.ndarray]:
    """Rows and columns of the structural nonzeros (column by column: the CSC order): the
    entries nonzero for all-ones data (no cancellation is possible there: every coefficient
    is a sum of products of data entries with positive weights). cvxpy's sparsity pattern,
    explicit zeros included (every entry that depends on A, B or C): Clarabel's KKT
    ordering, hence its rounding, follows the pattern."""
    M = _dense(np.ones((n, n)), np.ones((n, m)), np.ones((m, n)), psd)[0]
    r, c = np.nonzero(M.T)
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
