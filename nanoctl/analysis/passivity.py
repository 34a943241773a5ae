"""Passivity indices of square LTI systems from KYP LMIs, re-verified in numpy and
cross-checked in the frequency domain.

Definitions (MATLAB's ``getPassiveIndex``; storage V(x) = x' P x with P >= 0):

- input-feedforward index nu: the largest nu with  int y'u >= nu int u'u,
  i.e. dV/dt <= u'y - nu u'u; for a stable G, nu = min over w of the smallest eigenvalue of
  He G(j w) = (G(j w) + G(j w)^H) / 2;
- output-feedback index rho: the largest rho with  int y'u >= rho int y'y,
  i.e. dV/dt <= u'y - rho y'y;
- G is passive iff it satisfies dV/dt <= u'y, i.e. iff nu >= 0 (equivalently rho >= 0).

Continuous-time KYP blocks (discrete time: A'P + PA -> A'PA - P and B'PB added to the
lower-right block), both linear in (P, index), required <= 0::

    nu:  [[A'P + PA,        PB - C'/2       ],
          [B'P - C/2,       nu I - (D + D')/2]]
    rho: [[A'P + PA + rho C'C, PB - C'/2 + rho C'D        ],
          [B'P - C/2 + rho D'C, rho D'D - (D + D')/2       ]]

Numerics (see the design notes): every problem is solved on the normalised system
(:func:`nanoctl.analysis.scaling.normalize` with one input and one output factor, which keeps
passivity and maps the indices exactly: nu = nu~ sy/su, rho = rho~ su/sy). With D = 0 in
continuous time the lower-right block of the passivity LMI is zero, so it has no strictly
feasible point: the zero block is eliminated (P B = C'/2 as an equality) instead. Only a
solver status "optimal" is used, and then only after the KYP block at the returned P has
been checked in numpy; nu is also recomputed in the frequency domain by a level-set
(Hamiltonian) algorithm and compared (for discrete systems on the exact bilinear image, the
unit circle mapped onto the imaginary axis, no grid). No LMI is solved where rho = -inf
can be proved from the matrices, where the LMI has no interior point and solvers fail: a
transmission zero outside the stability region, or a discrete system with D = 0 (see
:func:`_no_finite_rho`). The verdict ``is_passive`` is True only with a verified
KYP certificate, False only with a frequency where He G(j w) has a negative eigenvalue, and
None otherwise (never a guess).
"""

from __future__ import annotations

import enum
import functools
import warnings
from dataclasses import dataclass
from typing import Any

import cvxpy as cp
import numpy as np
from scipy.linalg import eig

from nanoctl._blas import with_single_threaded_blas
from nanoctl.analysis import _memo
from nanoctl.analysis._hermitian import min_hermitian_eigenvalue
from nanoctl.analysis._json import jsonable
from nanoctl.analysis._kyp_conic import solve_rho_eliminated
from nanoctl.analysis.lti import Realization, freqresp, matrices
from nanoctl.analysis.scaling import normalize_matrices
from nanoctl.errors import NanoctlValueError, NotStableError, SolverError

__all__ = [
    "KypCertificate",
    "PassivityIndices",
    "PassivityOptions",
    "PassivityStatus",
    "is_passive",
    "passivity_indices",
]


class PassivityStatus(enum.Enum):
    """Outcome of an index computation."""

    OPTIMAL = "optimal"
    """The index was computed and its KYP certificate verified in numpy."""
    INFEASIBLE = "infeasible"
    """No finite index exists (the LMI is infeasible for every value): index = -inf."""
    UNDETERMINED = "undetermined"
    """The solver or the verification could not decide; the index is nan."""


@dataclass(frozen=True, kw_only=True)
class PassivityOptions:
    """Options of :func:`passivity_indices` (keyword-only; an unknown option raises).

    Attributes
    ----------
    solver : str
        cvxpy solver name (default "CLARABEL").
    verify_tol : float
        Tolerance, relative to the size of the normalised system matrices, with which the KYP
        block at the solver's P must be negative semidefinite, and below which a negative
        eigenvalue of He G(j w) counts as a witness of non-passivity.
    frequency_check : bool
        Recompute nu in the frequency domain and require agreement with the LMI.
    """

    solver: str = "CLARABEL"
    verify_tol: float = 1e-7
    frequency_check: bool = True


@dataclass(frozen=True)
class KypCertificate:
    """A storage function V(x) = x' P x certifying a dissipation inequality.

    Attributes
    ----------
    storage_matrix : numpy.ndarray, shape (n, n)
        P in original units (V in units of input * output * s, e.g. J for force/velocity).
    storage_matrix_normalized : numpy.ndarray, shape (n, n)
        P of the normalised problem.
    kyp_min_eigenvalue : float
        Smallest eigenvalue of minus the KYP block at P (normalised units); >= -tol certifies.
    storage_min_eigenvalue : float
        Smallest eigenvalue of the normalised P (>= -tol: a nonnegative storage).
    index_value : float
        The index value (original units) at which the inequality is certified.
    """

    storage_matrix: np.ndarray
    storage_matrix_normalized: np.ndarray
    kyp_min_eigenvalue: float
    storage_min_eigenvalue: float
    index_value: float


@dataclass(frozen=True)
class PassivityIndices:
    """Passivity indices of a square LTI system.

    Attributes
    ----------
    input_feedforward : float
        nu, units of output/input (nan if undetermined).
    output_feedback : float
        rho, units of input/output (-inf if no finite index exists, +inf if unbounded).
    is_passive : bool or None
        True with a verified certificate, False with a frequency witness, None otherwise.
    status : PassivityStatus
        OPTIMAL if both indices were determined (or proven not to exist), else UNDETERMINED.
    input_feedforward_status, output_feedback_status : PassivityStatus
        Status of each index.
    certificate : KypCertificate or None
        A storage function certifying passivity (index 0), when passive.
    input_feedforward_certificate, output_feedback_certificate : KypCertificate or None
        Certificates of each index at its value.
    frequency_domain_nu : float
        nu recomputed as min over w of the smallest eigenvalue of He G(j w) (level-set
        algorithm, no grid); nan when not applicable (poles on the stability boundary).
    nu_frequency_rad_s : float
        Frequency in rad/s where that minimum is attained.
    message : str
        What could not be decided, and what to try, when a status is not OPTIMAL.
    """

    input_feedforward: float
    output_feedback: float
    is_passive: bool | None
    status: PassivityStatus
    input_feedforward_status: PassivityStatus
    output_feedback_status: PassivityStatus
    certificate: KypCertificate | None
    input_feedforward_certificate: KypCertificate | None
    output_feedback_certificate: KypCertificate | None
    frequency_domain_nu: float
    nu_frequency_rad_s: float
    message: str = ""

    def __str__(self) -> str:
        verdict = {True: "passive", False: "NOT passive", None: "undetermined"}[self.is_passive]
        s = (
            f"{verdict}: input-feedforward index nu = {self.input_feedforward:.6g} "
            f"({self.input_feedforward_status.value}), output-feedback index rho = "
            f"{self.output_feedback:.6g} ({self.output_feedback_status.value})"
        )
        return s + (f"; {self.message}" if self.message else "")

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable dict of the fields (strict JSON: non-finite floats as the strings
        ``"inf"``, ``"-inf"``, ``"nan"``; tuples and arrays as lists, enums as their value)."""
        return jsonable(self)


# -- cvxpy problems, built once per structure ---------------------------------------------


@dataclass(frozen=True)
class _Lmi:
    problem: cp.Problem
    P: cp.Variable
    index: cp.Variable | None
    params: dict[str, cp.Parameter]


def _sym(X: cp.Expression) -> cp.Expression:
    return 0.5 * (X + X.T)


def _formulate(
    kind: str, mats: dict, n: int, m: int, discrete: bool, eliminate: bool, psd: bool
) -> tuple[cp.Problem, cp.Variable, cp.Variable | None]:
    """KYP problem for ``kind`` in {"nu", "rho", "passive"}; ``mats`` holds A, B, C,
    CtC = C'C, CtD = C'D, DtD = D'D, He = (D + D')/2 as cvxpy Parameters or numpy arrays.
    ``eliminate``: continuous time with D = 0, where the lower-right block is zero and
    P B = C'/2 is imposed as an equality."""
    A, B, C = mats["A"], mats["B"], mats["C"]
    CtC, CtD, DtD, He = mats["CtC"], mats["CtD"], mats["DtD"], mats["He"]
    P = cp.Variable((n, n), symmetric=True, name="P")
    idx = cp.Variable(name=kind) if kind != "passive" else None
    top = A.T @ P @ A - P if discrete else A.T @ P + P @ A
    cons = [P >> 0] if psd else []
    if kind == "rho":
        top = top + idx * CtC
    if eliminate:
        cons.append(P @ B == 0.5 * C.T)
        cons.append(_sym(top) << 0)
    else:
        off = (A.T @ P @ B if discrete else P @ B) - 0.5 * C.T
        low = (B.T @ P @ B - He) if discrete else -He + 0.0 * P[0, 0]
        if kind == "nu":
            low = low + idx * np.eye(m)
        elif kind == "rho":
            off = off + idx * CtD
            low = low + idx * DtD
        K = cp.bmat([[top, off], [off.T, low]])
        cons.append(_sym(K) << 0)
    obj = cp.Maximize(idx) if idx is not None else cp.Minimize(0)
    return cp.Problem(obj, cons), P, idx


@functools.lru_cache(maxsize=64)
def _build_parametric(kind: str, n: int, m: int, eliminate: bool, psd: bool) -> _Lmi:
    """Continuous-time problem built once per structure (DPP: re-solves skip compilation)."""
    params = {
        "A": cp.Parameter((n, n), name="A"),
        "B": cp.Parameter((n, m), name="B"),
        "C": cp.Parameter((m, n), name="C"),
        "CtC": cp.Parameter((n, n), name="CtC", symmetric=True),
        "CtD": cp.Parameter((n, m), name="CtD"),
        "DtD": cp.Parameter((m, m), name="DtD", symmetric=True),
        "He": cp.Parameter((m, m), name="He", symmetric=True),
    }
    prob, P, idx = _formulate(kind, params, n, m, False, eliminate, psd)
    return _Lmi(prob, P, idx, params)


def _kyp_block(R: Realization, P: np.ndarray, kind: str, value: float) -> np.ndarray:
    """The KYP block (should be <= 0) in numpy."""
    A, B, C, D = R.A, R.B, R.C, R.D
    m = B.shape[1]
    if R.dt is not None:
        top, off, low = A.T @ P @ A - P, A.T @ P @ B - C.T / 2, B.T @ P @ B - (D + D.T) / 2
    else:
        top, off, low = A.T @ P + P @ A, P @ B - C.T / 2, -(D + D.T) / 2
    if kind == "nu":
        low = low + value * np.eye(m)
    elif kind == "rho" and np.isfinite(value):
        top = top + value * C.T @ C
        off = off + value * C.T @ D
        low = low + value * D.T @ D
    K = np.block([[top, off], [off.T, low]])
    return 0.5 * (K + K.T)


_CLARABEL_RHO_SETTINGS: dict[str, float] = {
    "static_regularization_constant": 1e-7,
    "max_step_fraction": 0.95,
}
"""Clarabel settings of the rho KYP solves (defaults 1e-8 and 0.99). Measured on the rho LMI
of the sweep's user port (8 states, D = 0, eliminated) of analyses/robustness.toml: with the
defaults 70 % of the first solves end "reduced accuracy" and are re-solved with the other
P >= 0 choice (1.7 solves per point, 2 x 80 points); with these settings 156 of 160 end
"optimal" (1.03 solves per point). Against rho = min over w of Re 1/G(j w) (dense grid and
Brent, 997 points of the 500 committed samples) the verified rho is at most 4.8e-5
(relative) low, 23 points more than 1e-5 low, none above; with the defaults 1.6e-4 low,
380 points more than 1e-5 low. Either setting alone, or other values, measured worse (a
larger regularisation, 1e-6, reports "optimal" at a rho 1.5e-3 low). Every index is still
verified in numpy before it is used."""


@dataclass(frozen=True)
class _Solved:
    status: PassivityStatus
    value: float
    P: np.ndarray | None
    note: str


def _solve(
    R: Realization,
    kind: str,
    opts: PassivityOptions,
    eliminate: bool,
    psd: bool = True,
    direct: bool = False,
) -> _Solved:
    """Solve one KYP problem. ``psd=False`` drops the constraint P >= 0, which is implied
    by the upper-left block when A is strictly stable and the index term there is >= 0
    (nu problems; rho >= 0): the solver then copes better with a singular optimal P.
    ``direct``: the continuous rho problem with D = 0 (eliminated) goes to Clarabel as
    compiled by :mod:`nanoctl.analysis._kyp_conic` (the same conic problem as cvxpy's, bit
    for bit, without cvxpy's per-solve overhead); other problems go through cvxpy."""
    n, m = R.n, R.m
    clarabel = opts.solver.upper() == "CLARABEL"
    settings = _CLARABEL_RHO_SETTINGS if clarabel and kind == "rho" else {}
    if direct and clarabel and kind == "rho" and eliminate and R.dt is None:
        try:
            d = solve_rho_eliminated(R.A, R.B, R.C, psd, settings)
        except RuntimeError as e:
            raise _solver_failure(opts, kind, n, m, e) from e
        return _act_on(R, kind, opts, d.status, d.P, d.rho, True)
    CtC, DtD = R.C.T @ R.C, R.D.T @ R.D
    values = {
        "A": R.A,
        "B": R.B,
        "C": R.C,
        "CtC": 0.5 * (CtC + CtC.T),
        "CtD": R.C.T @ R.D,
        "DtD": 0.5 * (DtD + DtD.T),
        "He": 0.5 * (R.D + R.D.T),
    }
    if R.dt is None:
        lmi = _build_parametric(kind, n, m, eliminate, psd)
        for k, v in values.items():
            lmi.params[k].value = v
    else:  # A'PA is not DPP in A: formulate with constants
        prob, P, idx = _formulate(kind, values, n, m, True, eliminate, psd)
        lmi = _Lmi(prob, P, idx, {})
    try:
        with warnings.catch_warnings():
            # cvxpy warns on inaccurate solutions; the status is acted on below
            warnings.simplefilter("ignore", UserWarning)
            # no warm start: the parametrised problem is reused across calls, and a start
            # from the previous system's solution made the result depend on call history
            # (a sweep's table on its chunking)
            # clear values left by an earlier solve of the cached problem: only this
            # solve's storage matrix may serve as a certificate below
            lmi.P.value = None
            if lmi.index is not None:
                lmi.index.value = None
            lmi.problem.solve(solver=opts.solver, warm_start=False, **settings)
    except cp.error.SolverError as e:
        raise _solver_failure(opts, kind, n, m, e) from e
    return _act_on(
        R,
        kind,
        opts,
        lmi.problem.status,
        None if lmi.P.value is None else np.array(lmi.P.value),
        None if lmi.index is None or lmi.index.value is None else float(lmi.index.value),
        lmi.index is not None,
    )


def _solver_failure(opts: PassivityOptions, kind: str, n: int, m: int, e: Exception) -> SolverError:
    """The error of a solver failure on a KYP LMI (direct Clarabel or through cvxpy)."""
    return SolverError(
        f"solver {opts.solver} failed on the {kind} KYP LMI ({n} states, {m} channels): "
        f"{e}; try PassivityOptions(solver='SCS') or check the system for huge or tiny "
        "entries after normalisation"
    )


def _act_on(
    R: Realization,
    kind: str,
    opts: PassivityOptions,
    st: str,
    P_value: np.ndarray | None,
    index_value: float | None,
    has_index: bool,
) -> _Solved:
    """The :class:`_Solved` of a solver outcome (cvxpy's status string, the storage matrix
    and index values when the solver left them)."""
    if st == cp.OPTIMAL:
        value = float(index_value) if has_index else 0.0  # type: ignore[arg-type]
        return _Solved(PassivityStatus.OPTIMAL, value, np.array(P_value), "")
    if st == cp.INFEASIBLE:
        return _Solved(PassivityStatus.INFEASIBLE, -np.inf, None, "")
    if st == cp.UNBOUNDED:
        return _Solved(PassivityStatus.OPTIMAL, np.inf, None, "")
    if (
        st == cp.OPTIMAL_INACCURATE
        and P_value is not None
        and (not has_index or index_value is not None)
    ):
        # reduced accuracy: keep the solution only as a proven bound, the index backed off
        # until the solver's storage matrix passes the numpy check (the LMI gets easier as
        # the index decreases, so a verified value is a lower bound on the true index)
        P = np.array(P_value)
        v0 = float(index_value) if has_index else 0.0  # type: ignore[arg-type]
        steps = (0.0, 1e-9, 1e-7, 1e-5, 1e-3) if has_index else (0.0,)
        for d in steps:
            v = v0 - d * max(abs(v0), 1.0)
            if _certificate(R, P, kind, v, opts.verify_tol)[2]:
                return _Solved(
                    PassivityStatus.OPTIMAL,
                    v,
                    P,
                    f"solver {opts.solver} reported reduced accuracy on the {kind} LMI; its "
                    f"storage matrix was verified in numpy at {kind} = {v:.9g} (normalised), "
                    "a proven lower bound"
                    + ("" if d == 0.0 else f" {d:g} (relative) below the solver's value"),
                )
    return _Solved(
        PassivityStatus.UNDETERMINED,
        np.nan,
        None,
        f"solver {opts.solver} returned status '{st}' on the {kind} LMI; try "
        "PassivityOptions(solver='SCS') or a minimal realisation",
    )


def _solve_robust(
    R: Realization,
    kind: str,
    opts: PassivityOptions,
    eliminate: bool,
    psd: bool,
    direct: bool = False,
) -> _Solved:
    """:func:`_solve`, retried with the other choice of the P >= 0 constraint when the
    solver fails or is inaccurate. Raises SolverError only if both attempts raise."""
    errors: list[str] = []
    first: _Solved | None = None
    bound: _Solved | None = None  # a verified bound from a reduced-accuracy solve
    for p in (psd, not psd):
        try:
            sol = _solve(R, kind, opts, eliminate, p, direct)
        except SolverError as e:
            errors.append(str(e))
            continue
        if sol.status == PassivityStatus.OPTIMAL and sol.note:
            if bound is None or sol.value > bound.value:
                bound = sol
            continue
        if sol.status != PassivityStatus.UNDETERMINED:
            return sol
        first = first or sol
    if bound is not None:
        return bound
    if first is not None:
        return first
    raise SolverError("; ".join(dict.fromkeys(errors)))


def _solve_nonfatal(
    R: Realization,
    kind: str,
    opts: PassivityOptions,
    eliminate: bool,
    psd: bool,
    errors: list[str],
    direct: bool = False,
) -> _Solved:
    """:func:`_solve_robust`, a solver failure recorded in ``errors`` and returned as an
    undetermined result (the caller raises if nothing at all could be decided)."""
    try:
        return _solve_robust(R, kind, opts, eliminate, psd, direct)
    except SolverError as e:
        errors.append(str(e))
        return _Solved(PassivityStatus.UNDETERMINED, np.nan, None, "")


def _scale(R: Realization) -> float:
    M = np.block([[R.A, R.B], [R.C, R.D]])
    return max(1.0, float(np.linalg.norm(M, 2))) if M.size else 1.0


def _certificate(
    R: Realization, P: np.ndarray, kind: str, value: float, tol: float
) -> tuple[float, float, bool]:
    """(min eig of -KYP, min eig of P, verified) in normalised units."""
    K = _kyp_block(R, P, kind, value)
    kmin = float(np.min(np.linalg.eigvalsh(-K)))
    # scale of the terms the block is made of (what its rounding and the solver's
    # accuracy are relative to); through the memo: one index computation checks the same
    # P and R several times (the rho certificate, then the passivity one at index 0)
    pmin, nP = _memo.memo("kyp_storage", (P,), lambda: _storage_terms(P))
    nA, nB, nC, nD = _memo.memo(
        "kyp_norms", (R.A, R.B, R.C, R.D), lambda: tuple(map(_norm2, (R.A, R.B, R.C, R.D)))
    )
    v = abs(value) if np.isfinite(value) else 0.0
    idx = v * (1.0 + (nC + nD) ** 2) if kind == "rho" else v
    sc = max(1.0, nP * (nA + 1.0) * (nA + nB + 1.0) + nC + nD + idx)
    return kmin, pmin, (kmin >= -tol * sc and pmin >= -tol * max(1.0, nP))


def _norm2(X: np.ndarray) -> float:
    """Spectral norm; for a single row or column (B, C and D of a SISO port) the Euclidean
    norm of its entries, the same number without an SVD."""
    if min(X.shape, default=0) <= 1:
        return float(np.linalg.norm(X))
    return float(np.linalg.norm(X, 2))


def _storage_terms(P: np.ndarray) -> tuple[float, float]:
    """(min eig of the symmetric part of P, 2-norm of P); (0, 0) for an empty P. The solvers'
    P are symmetric (assembled from one triangle), so the norm is the largest |eigenvalue|
    of the same eigvalsh; a P that is not symmetric gets its SVD."""
    if not P.size:
        return 0.0, 0.0
    lam = np.linalg.eigvalsh(0.5 * (P + P.T))
    nP = max(-float(lam[0]), float(lam[-1])) if np.array_equal(P, P.T) else _norm2(P)
    return float(lam[0]), nP


def _stability(R: Realization) -> tuple[bool, bool]:
    """(no pole strictly outside the stability region, some pole on its boundary)."""
    if R.n == 0:
        return True, False
    lam = _memo.eigvals(R.A)
    tol = 1e-10
    if R.dt is None:
        outside = lam.real > tol * np.maximum(1.0, np.abs(lam))
        boundary = np.abs(lam.real) <= tol * np.maximum(1.0, np.abs(lam))
    else:
        outside = np.abs(lam) > 1.0 + tol
        boundary = np.abs(np.abs(lam) - 1.0) <= tol
    if np.any(outside):
        raise NotStableError(
            "passivity indices need a system without unstable poles; unstable poles: "
            + ", ".join(f"{p:.6g}" for p in lam[outside][:6])
            + " (if these modes are uncontrollable or unobservable, pass a minimal "
            "realisation)"
        )
    return True, bool(np.any(boundary))


ZERO_MARGIN = 1e-6
"""Distance from the stability boundary (|z| - 1, or Re s / max(1, |s|)) beyond which a
transmission zero of the normalised system counts as unstable in :func:`_unstable_zero`."""


@dataclass(frozen=True)
class _UnstableZero:
    zero: complex
    residual: float


def _unstable_zero(R: Realization) -> _UnstableZero | None:
    """A transmission zero outside the stability region whose direction excludes every
    storage P >= 0 of the rho (and passivity) KYP inequality: proof that rho = -inf.

    At a zero z0 with (z0 I - A) x0 = B u0, C x0 + D u0 = 0 (u0 != 0 as z0 is not a pole)
    the output vanishes, so along v0 = [x0; u0] the KYP form of any (P, rho) is
    v0^H K v0 = (|z0|^2 - 1) x0^H P x0 (continuous: 2 Re z0 x0^H P x0). K <= 0 and P >= 0
    then give P x0 = 0 and K v0 = 0; with P x0 = 0 the first block row of K v0 reduces to
    -C' u0 / 2 (the P and rho terms cancel: P A x0 = -P B u0, C x0 + D u0 = 0). So if
    C' u0 != 0 no P >= 0 satisfies the inequality for any rho: rho = -inf, and G is not
    passive (an output-feedback passive system is minimum phase). The zero direction is
    re-checked by its residual.
    """
    n, m = R.n, R.m
    if n == 0:
        return None
    M = np.block([[R.A, R.B], [R.C, R.D]])
    N = np.zeros((n + m, n + m))
    N[:n, :n] = np.eye(n)
    try:
        # the zeros alone first (a third of the time of the zeros with their directions):
        # the stable zeros of the usual case need no direction
        alpha, beta = eig(M, N, right=False, homogeneous_eigvals=True)
        if not _unstable_candidates(alpha, beta, R.dt is not None).any():
            return None
        (alpha, beta), vr = eig(M, N, right=True, homogeneous_eigvals=True)
    except (np.linalg.LinAlgError, ValueError):
        return None
    scale = max(1.0, float(np.linalg.norm(M, 2)))
    for k in np.flatnonzero(_unstable_candidates(alpha, beta, R.dt is not None)):
        z = complex(alpha[k] / beta[k])
        v = vr[:, k] / np.linalg.norm(vr[:, k])
        u0 = v[n:]
        res = float(np.linalg.norm(M @ v - z * (N @ v))) / (scale * max(1.0, abs(z)))
        if res > 1e-10 or np.linalg.norm(u0) < 1e-8:
            continue
        if np.linalg.norm(R.C.T @ u0) > 1e-8 * max(1.0, float(np.linalg.norm(R.C, 2))):
            return _UnstableZero(z, res)
    return None


def _unstable_candidates(alpha: np.ndarray, beta: np.ndarray, discrete: bool) -> np.ndarray:
    """Which homogeneous eigenvalues (alpha, beta) of the zero pencil are finite and farther
    than ZERO_MARGIN outside the stability region (a boolean mask)."""
    finite = np.abs(beta) > 1e-12 * np.maximum(1.0, np.abs(alpha))
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.where(finite, alpha / np.where(finite, beta, 1.0), 0.0)
    dist = np.abs(z) - 1.0 if discrete else z.real / np.maximum(1.0, np.abs(z))
    return finite & (dist > ZERO_MARGIN)


def _no_finite_rho(Rn: Realization, w0: float) -> str:
    """Why no storage P >= 0 satisfies the rho KYP inequality for any rho (a proof from the
    matrices), or "" if none of these cases applies:

    - discrete time with D = 0 and C != 0: the lower-right block B'PB <= 0 with P >= 0 forces
      P B = 0, and then the off-diagonal block is -C'/2 != 0 (y_k does not depend on u_k:
      u_k y_k can be made arbitrarily negative);
    - a transmission zero outside the stability region (:func:`_unstable_zero`).

    ``w0`` (rad/s) maps a continuous zero of the normalised system back to 1/s."""
    if Rn.dt is not None and not np.any(Rn.D) and np.any(Rn.C):
        return "discrete-time system without feedthrough (D = 0): y_k does not depend on u_k"
    uz = _unstable_zero(Rn)
    if uz is None:
        return ""
    where = (
        f"z = {uz.zero:.6g} (outside the unit circle)"
        if Rn.dt is not None
        else f"s = {uz.zero * w0:.6g} 1/s (in the right half-plane)"
    )
    return (
        f"transmission zero at {where}: a non-minimum-phase system has no output-feedback "
        "passivity index"
    )


def _witness(Rn: Realization, f_nu: float, w_n: float, tol: float) -> bool:
    """Whether He G has an eigenvalue below -tol (relative to |G| there) at the normalised
    frequency w_n, by a direct evaluation on the normalised realisation: a proof that G is
    not passive."""
    if not np.isfinite(f_nu) or np.isnan(w_n):
        return False
    z = (1j * w_n if Rn.dt is None else np.exp(1j * w_n * Rn.dt)) if np.isfinite(w_n) else None
    if z is None:
        G = Rn.D.astype(complex)
    else:
        try:
            G = freqresp(Rn.A, Rn.B, Rn.C, Rn.D, np.array([z]))[0]
        except np.linalg.LinAlgError:
            return False
    H = 0.5 * (G + G.conj().T)
    lam = float(np.linalg.eigvalsh(H)[0])
    return lam < -tol * max(1.0, float(np.linalg.norm(G, 2)))


def _probes(Rn: Realization) -> np.ndarray:
    """Probe frequencies (normalised units; rad/s for discrete) away from the poles."""
    if Rn.dt is None:
        lam = np.abs(_memo.eigvals(Rn.A))
        w = np.concatenate([np.logspace(-3, 3, 61), 0.9 * lam[lam > 0], 1.1 * lam[lam > 0]])
    else:
        w = np.linspace(0.0, np.pi / Rn.dt, 65)[1:-1] + 0.37 * np.pi / Rn.dt / 64
    return w[w > 0]


def _validate(G: object) -> Realization:
    R = matrices(G, "G")
    if R.p != R.m:
        raise NanoctlValueError(
            f"passivity needs a square system (as many outputs as inputs); got {R.p} "
            f"outputs and {R.m} inputs"
        )
    return R


@with_single_threaded_blas
def passivity_indices(
    G: object, *, options: PassivityOptions | None = None, _nu: bool = True
) -> PassivityIndices:
    """Input-feedforward and output-feedback passivity indices, with a verified verdict.

    Parameters
    ----------
    G : control.StateSpace or control.TransferFunction
        Square system (m inputs, m outputs), continuous or discrete, SI units; without poles
        in the open right half-plane (outside the unit circle); poles on the stability
        boundary are allowed (e.g. an integrator).
    options : PassivityOptions, optional
        Solver and tolerances.
    _nu : bool
        Private (the batch analysis of sweeps): False skips the nu LMIs when the verdict is
        decided without them (a frequency witness, or the rho certificate); nu is then NaN
        (undetermined), rho and the verdict are what the full computation gives. When the
        verdict needs them, the full computation is done. The rho LMI of a continuous
        system with D = 0 is then also solved without cvxpy (the same Clarabel problem,
        compiled by :mod:`nanoctl.analysis._kyp_conic`: the same result, bit for bit).

    Returns
    -------
    PassivityIndices
        nu (output/input units), rho (input/output units), verdict, statuses, certificates.

    Raises
    ------
    NanoctlValueError
        Non-square, NaN, improper or non-LTI input.
    NotStableError
        A pole in the open right half-plane (outside the unit circle).
    SolverError
        The solver failed outright (the message names it, with what to try).
    """
    opts = options if options is not None else PassivityOptions()
    if not isinstance(opts, PassivityOptions):
        raise NanoctlValueError(f"options must be a PassivityOptions, got {type(opts).__name__}")
    R = _validate(G)
    _, on_boundary = _stability(R)
    Rn, _t, w0, su, sy = normalize_matrices(R, io="scalar")
    su0, sy0 = float(su[0]), float(sy[0])
    tol = opts.verify_tol
    notes: list[str] = []
    solver_errors: list[str] = []

    def to_original_P(P: np.ndarray) -> np.ndarray:
        tinv = 1.0 / _t
        return tinv[:, None] * P * tinv[None, :] * (su0 * sy0 / w0)

    def checked(
        kind: str, status: PassivityStatus, value_n: float, P: np.ndarray | None, to_si: float
    ) -> tuple[PassivityStatus, float, KypCertificate | None]:
        """Re-verify an optimal index in numpy: (status, value, certificate)."""
        if status != PassivityStatus.OPTIMAL or P is None:
            return status, value_n, None
        kmin, pmin, ok = _certificate(Rn, P, kind, value_n, tol)  # once: check and record
        if ok:
            cert = KypCertificate(to_original_P(P), P, kmin, pmin, value_n * to_si)
            return status, value_n, cert
        notes.append(f"the {kind} KYP certificate failed the numpy check")
        return PassivityStatus.UNDETERMINED, np.nan, None

    if R.n == 0:
        return _static(Rn, su0, sy0, tol)

    eliminate = R.dt is None and not np.any(Rn.D)

    # --- input-feedforward index nu
    nu_status, nu_n, nu_P = PassivityStatus.UNDETERMINED, np.nan, None
    if not _nu:
        pass
    elif eliminate:
        feas = _solve_nonfatal(Rn, "passive", opts, True, True, solver_errors)
        if feas.status == PassivityStatus.OPTIMAL and feas.P is not None:
            ok = _certificate(Rn, feas.P, "nu", 0.0, tol)[2]
            if ok:
                nu_status, nu_n, nu_P = PassivityStatus.OPTIMAL, 0.0, feas.P
        if nu_status != PassivityStatus.OPTIMAL:
            sol = _solve_nonfatal(Rn, "nu", opts, False, on_boundary, solver_errors)
            nu_status, nu_n, nu_P = sol.status, sol.value, sol.P
            if sol.note:
                notes.append(sol.note)
            if nu_status == PassivityStatus.OPTIMAL and nu_n > 0:
                nu_n = 0.0  # strictly proper continuous: nu <= 0 (the gain vanishes at inf)
    else:
        sol = _solve_nonfatal(Rn, "nu", opts, False, on_boundary, solver_errors)
        nu_status, nu_n, nu_P = sol.status, sol.value, sol.P
        if sol.note:
            notes.append(sol.note)
    if nu_status == PassivityStatus.INFEASIBLE and not on_boundary:
        nu_status, nu_n = PassivityStatus.UNDETERMINED, np.nan
        notes.append(
            f"solver {opts.solver} called the nu LMI infeasible, impossible for a stable "
            "system; try PassivityOptions(solver='SCS')"
        )
    nu_status, nu_n, nu_cert = checked("nu", nu_status, nu_n, nu_P, sy0 / su0)

    # --- frequency-domain cross-check of nu
    f_nu, f_w = np.nan, np.nan
    if not on_boundary and (opts.frequency_check or nu_status != PassivityStatus.OPTIMAL):
        f_nu, f_w = min_hermitian_eigenvalue(Rn)
        f_w = f_w * w0 if R.dt is None else f_w
        if nu_status == PassivityStatus.OPTIMAL and abs(f_nu - nu_n) > 1e-5 * max(1.0, abs(f_nu)):
            notes.append(
                f"nu from the LMI ({nu_n:.8g}) and from the frequency domain ({f_nu:.8g}), "
                "normalised units, disagree"
            )
            nu_status, nu_n, nu_cert = PassivityStatus.UNDETERMINED, np.nan, None

    # --- output-feedback index rho
    no_rho = _no_finite_rho(Rn, w0)
    if no_rho:
        # proved in numpy (no LMI: it has no interior point there, and Clarabel fails on it)
        sol = _Solved(PassivityStatus.INFEASIBLE, -np.inf, None, "")
        notes.append(f"rho = -inf: {no_rho}")
    else:
        sol = _solve_nonfatal(
            Rn, "rho", opts, eliminate, on_boundary, solver_errors, direct=not _nu
        )
    if sol.status == PassivityStatus.OPTIMAL and not on_boundary and not sol.value >= 0.0:
        # a negative rho puts +|rho| y'y in the upper-left block: P >= 0 is no longer
        # implied, impose it (storage functions are nonnegative)
        sol = _solve_nonfatal(Rn, "rho", opts, eliminate, True, solver_errors, direct=not _nu)
    rho_status, rho_n, rho_P = sol.status, sol.value, sol.P
    if sol.note:
        notes.append(sol.note)
    rho_status, rho_n, rho_cert = checked("rho", rho_status, rho_n, rho_P, su0 / sy0)

    # --- verdict
    if not _nu and (on_boundary or not np.isfinite(f_nu)):
        return passivity_indices(G, options=options)
    certificate = None
    for P in (nu_P, rho_P):
        if P is not None and certificate is None:
            kmin, pmin, ok = _certificate(Rn, P, "nu", 0.0, tol)
            if ok:
                certificate = KypCertificate(to_original_P(P), P, kmin, pmin, 0.0)
    witness = _witness(Rn, f_nu, f_w / (w0 if R.dt is None else 1.0), tol)
    if not witness and on_boundary:
        # poles on the stability boundary: no level-set minimum; probe He G directly
        witness = any(_witness(Rn, -1.0, w, tol) for w in _probes(Rn))
    if witness:
        verdict: bool | None = False
    elif certificate is not None:
        verdict = True
    elif not _nu:
        return passivity_indices(G, options=options)
    else:
        verdict = None
        if not notes:
            notes.append("no verified certificate and no frequency witness (boundary case)")
    if verdict is None and solver_errors and PassivityStatus.OPTIMAL not in (nu_status, rho_status):
        raise SolverError("; ".join(dict.fromkeys(solver_errors)))
    notes.extend(solver_errors)
    overall = (
        PassivityStatus.OPTIMAL
        if PassivityStatus.UNDETERMINED not in (nu_status, rho_status)
        else PassivityStatus.UNDETERMINED
    )
    return PassivityIndices(
        input_feedforward=float(nu_n * sy0 / su0) if np.isfinite(nu_n) else float(nu_n),
        output_feedback=float(rho_n * su0 / sy0) if np.isfinite(rho_n) else float(rho_n),
        is_passive=verdict,
        status=overall,
        input_feedforward_status=nu_status,
        output_feedback_status=rho_status,
        certificate=certificate,
        input_feedforward_certificate=nu_cert,
        output_feedback_certificate=rho_cert,
        frequency_domain_nu=float(f_nu * sy0 / su0) if np.isfinite(f_nu) else float(f_nu),
        nu_frequency_rad_s=float(f_w),
        message="; ".join(notes),
    )


def _static(Rn: Realization, su: float, sy: float, tol: float) -> PassivityIndices:
    """A static gain y = D u: nu = min eig He D, rho = inf over u of u'Du / |Du|^2."""
    D = Rn.D
    H = 0.5 * (D + D.T)
    nu = float(np.linalg.eigvalsh(H)[0]) if D.size else 0.0
    if not np.any(D):
        rho = np.inf
    else:
        # rho = max rho with He D - rho D'D >= 0
        DtD = D.T @ D
        lo, hi = -1e12, 1e12
        for _ in range(200):
            mid = 0.5 * (lo + hi)
            if np.linalg.eigvalsh(H - mid * DtD)[0] >= -1e-14:
                lo = mid
            else:
                hi = mid
        rho = lo if lo > -1e12 else -np.inf
    passive = nu >= -tol
    st = PassivityStatus.OPTIMAL
    return PassivityIndices(
        input_feedforward=nu * sy / su,
        output_feedback=rho * su / sy if np.isfinite(rho) else float(rho),
        is_passive=bool(passive),
        status=st,
        input_feedforward_status=st,
        output_feedback_status=st,
        certificate=None,
        input_feedforward_certificate=None,
        output_feedback_certificate=None,
        frequency_domain_nu=nu * sy / su,
        nu_frequency_rad_s=0.0,
    )


@with_single_threaded_blas
def is_passive(G: object, *, options: PassivityOptions | None = None) -> bool | None:
    """Whether G is passive: True (verified KYP certificate), False (a frequency where
    He G(j w) is not positive semidefinite, or a minimal unstable pole), None (undecided).

    Parameters
    ----------
    G : control.StateSpace or control.TransferFunction
        Square system.
    options : PassivityOptions, optional
        Solver and tolerances.
    """
    R = _validate(G)
    if R.n:
        lam = _memo.eigvals(R.A)
        bad = (
            (lam.real > 1e-10 * np.maximum(1.0, np.abs(lam)))
            if R.dt is None
            else (np.abs(lam) > 1.0 + 1e-10)
        )
        for p in lam[bad]:
            # PBH: an unstable mode that is controllable and observable excludes passivity
            M_c = np.hstack([R.A - p * np.eye(R.n), R.B])
            M_o = np.vstack([R.A - p * np.eye(R.n), R.C])
            if np.linalg.matrix_rank(M_c) == R.n and np.linalg.matrix_rank(M_o) == R.n:
                return False
        if np.any(bad):
            raise NotStableError(
                "G has unstable poles that are uncontrollable or unobservable; pass a "
                "minimal realisation to decide passivity"
            )
    return passivity_indices(G, options=options).is_passive
