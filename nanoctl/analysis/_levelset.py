"""Private level-set machinery: imaginary-axis zeros of Popov functions (Hamiltonian
eigenvalues) and the Boyd-Balakrishnan / Bruinsma-Steinbuch quadratically convergent search
for the peak of a frequency function, without a frequency grid.

A Popov function of a realisation (A, B) with a quadratic form on (x, u),

    Phi(s) = [(sI - A)^-1 B; I]^~ [[Qx, Sx], [Sx', Rx]] [(sI - A)^-1 B; I],

is singular at s = j w exactly where its Hamiltonian

    H = [[A, 0], [-Qx, -A']] - [[B], [-Sx]] Rx^-1 [Sx', B']

has the eigenvalue j w (w not a pole). With (Qx, Sx, Rx) = (-C'C, -C'D, g^2 I - D'D) the
singular frequencies are those where g is a singular value of G(j w); with
(0, C'/2, (D + D')/2 - c I) those where c is an eigenvalue of He G(j w) = (G + G^*)/2.
"""

from __future__ import annotations

import functools
from collections.abc import Callable

import numpy as np
from numba import njit
from scipy.linalg import eig, get_lapack_funcs
from scipy.optimize import minimize_scalar

from nanoctl.analysis import _memo

_DGGEV = get_lapack_funcs("ggev", dtype=np.float64)

LocalMax = Callable[[float, float, float, float], "tuple[float, float] | None"]
"""``local_max(lo, hi, xatol, centre)``: (w, f(w)) of a local maximum of f on [lo, hi], or
None; ``centre`` is the best frequency so far (the search may measure its steps from it)."""

__all__ = [
    "SingularPencilError",
    "candidate_frequencies",
    "finite_pencil_eigenvalues",
    "hamiltonian_eigenvalues",
    "imaginary_axis_frequencies",
    "level_crossings",
    "maximize_over_frequency",
    "popov_pencil_zeros",
]


def _hamiltonian(
    A: np.ndarray, B: np.ndarray, Qx: np.ndarray, Sx: np.ndarray, Rx: np.ndarray
) -> np.ndarray:
    """The Hamiltonian of the Popov function (see the module docstring), shape (2n, 2n)."""
    n = A.shape[0]
    Ri_C = np.linalg.solve(Rx, np.hstack([Sx.T, B.T]))  # Rx^-1 [Sx', B']
    Bphi = np.vstack([B, -Sx])
    H = np.empty((2 * n, 2 * n))  # [[A, 0], [-Qx, -A']], filled in place (np.block is slow)
    H[:n, :n] = A
    H[:n, n:] = 0.0
    H[n:, :n] = -Qx
    H[n:, n:] = -A.T
    H -= Bphi @ Ri_C
    return H


def hamiltonian_eigenvalues(
    A: np.ndarray, B: np.ndarray, Qx: np.ndarray, Sx: np.ndarray, Rx: np.ndarray
) -> np.ndarray:
    """Eigenvalues of the Hamiltonian of the Popov function (see the module docstring)."""
    if A.shape[0] == 0:
        return np.zeros(0, dtype=complex)
    return np.linalg.eigvals(_hamiltonian(A, B, Qx, Sx, Rx))


class SingularPencilError(ArithmeticError):
    """The pencil is singular: the function whose zeros are sought vanishes identically."""


@functools.cache
def _ggev_workspace(n: int) -> int:
    """LAPACK dggev's optimal workspace for order n (the size query scipy's eig makes)."""
    Z = np.zeros((n, n))
    return int(_DGGEV(Z, Z, lwork=-1)[-2][0])


def finite_pencil_eigenvalues(M: np.ndarray, N: np.ndarray) -> np.ndarray:
    """Finite generalised eigenvalues of the pencil M - s N (N singular allowed).

    Real pencils go straight to LAPACK's dggev with the workspace scipy's ``eig`` would
    query (the same routine and arguments, without its per-call checks and size query).

    Raises
    ------
    SingularPencilError
        If the pencil is singular (some eigenvalue is 0/0).
    """
    if M.shape[0] == 0:
        return np.zeros(0, dtype=complex)
    if M.dtype == np.float64 and N.dtype == np.float64 and np.all(np.isfinite(M)):
        ar, ai, beta, _vl, _vr, _work, info = _DGGEV(M, N, 0, 0, _ggev_workspace(M.shape[0]), 0, 0)
        if info != 0:
            raise np.linalg.LinAlgError(f"generalized eig algorithm (ggev) failed: info {info}")
        alpha = ar + 1j * ai
    else:
        alpha, beta = eig(M, N, right=False, homogeneous_eigvals=True)
    scale = max(1.0, float(np.abs(M).max()))
    tiny = 1e-13 * scale
    if np.any((np.abs(alpha) <= tiny) & (np.abs(beta) <= 1e-13)):
        raise SingularPencilError("singular pencil")
    fin = np.abs(beta) > 1e-12 * np.abs(alpha)
    return alpha[fin] / beta[fin]


def popov_pencil_zeros(
    A: np.ndarray, B: np.ndarray, Qx: np.ndarray, Sx: np.ndarray, Rx: np.ndarray
) -> np.ndarray:
    """Zeros of the Popov function from the extended (2n + m) pencil, which needs no
    inverse of Rx (Rx may be singular)."""
    n, m = B.shape
    M = np.zeros((2 * n + m, 2 * n + m))  # [[A, 0, B], [-Qx, -A', -Sx], [Sx', B', Rx]]
    M[:n, :n] = A
    M[:n, 2 * n :] = B
    M[n : 2 * n, :n] = -Qx
    M[n : 2 * n, n : 2 * n] = -A.T
    M[n : 2 * n, 2 * n :] = -Sx
    M[2 * n :, :n] = Sx.T
    M[2 * n :, n : 2 * n] = B.T
    M[2 * n :, 2 * n :] = Rx
    N = np.zeros_like(M)
    N[: 2 * n, : 2 * n] = np.eye(2 * n)
    return finite_pencil_eigenvalues(M, N)


RX_COND_MAX = 1e10
"""Above this condition number of Rx the Popov zeros come from the extended pencil, which
needs no inverse of Rx (the Hamiltonian would be built from a numerically singular Rx)."""


HAMILTONIAN_GROWTH_MAX = 1e8
"""Above this growth of the Hamiltonian over A (:func:`_hamiltonian_growth`) the Popov zeros
come from the extended pencil. A well-conditioned Rx can still be tiny against B and Sx: the
level of a Hermitian-part search next to its value at infinity, He D - c I -> 0 (the minimum
of Re G starts at the Nyquist frequency of a discrete system, mapped to s = inf). The
Hamiltonian then carries B Rx^-1 Sx' ~ 1e12 and its eigenvalues near the crossings are lost
to rounding (measured: the crossings of an 8-state admittance port at w ~ 8 were missed, the
minimum of Re G reported at Nyquist); the pencil needs no inverse of Rx."""


@njit(cache=True)
def _norm1(X: np.ndarray, r0: int, r1: int, c0: int, c1: int) -> float:  # pragma: no cover
    """1-norm (largest absolute column sum) of the block X[r0:r1, c0:c1]; 0 if empty."""
    best = 0.0
    for j in range(c0, c1):
        s = 0.0
        for i in range(r0, r1):
            s += abs(X[i, j])
        best = max(best, s)
    return best


def _hamiltonian_growth(A: np.ndarray, H: np.ndarray) -> float:
    """How much larger the Hamiltonian H is than A, invariant under the symplectic
    scaling diag(I, a I) (which trades the off-diagonal blocks against each other): the
    rounding error of its eigenvalues is eps times this growth, relative to the scale of A."""
    n = A.shape[0]
    m = 2 * n
    diag = max(_norm1(H, 0, n, 0, n), _norm1(H, n, m, n, m))
    off = np.sqrt(_norm1(H, 0, n, n, m) * _norm1(H, n, m, 0, n))
    scale = _norm1(A, 0, n, 0, n)
    if scale == 0.0:
        return 1.0 if diag == 0.0 and off == 0.0 else np.inf
    return max(diag, off) / scale


def _cond(Rx: np.ndarray) -> float:
    """``numpy.linalg.cond(Rx)``; for 1 x 1 without the SVD (1, or inf for 0: what the SVD
    gives, s / s)."""
    if Rx.shape == (1, 1):
        return 1.0 if Rx[0, 0] != 0.0 else np.inf
    return float(np.linalg.cond(Rx))


def level_crossings(
    A: np.ndarray, B: np.ndarray, Qx: np.ndarray, Sx: np.ndarray, Rx: np.ndarray
) -> np.ndarray:
    """Sorted real frequencies w where the Popov function is singular at s = j w (candidates
    for the level crossings of the level-set search).

    The Hamiltonian route needs Rx invertible; when Rx is singular or ill conditioned (a
    level near zero whose square underflows, D = 0 with a level of 0: a system whose gain is
    zero, such as a closed loop the disturbance does not reach), the extended pencil is used.
    A singular pencil means the Popov function vanishes identically (for the callers: the
    frequency function is constant at the level), so there is no crossing to report.
    """
    if A.shape[0] == 0:
        return np.zeros(0)
    if np.all(np.isfinite(Rx)) and _cond(Rx) < RX_COND_MAX:
        H = _hamiltonian(A, B, Qx, Sx, Rx)
        if _hamiltonian_growth(A, H) < HAMILTONIAN_GROWTH_MAX:
            return imaginary_axis_frequencies(np.linalg.eigvals(H))
    try:
        return imaginary_axis_frequencies(popov_pencil_zeros(A, B, Qx, Sx, Rx))
    except SingularPencilError:
        return np.zeros(0)


def imaginary_axis_frequencies(eigs: np.ndarray, rtol: float = 1e-6) -> np.ndarray:
    """Sorted imaginary parts of the eigenvalues within ``rtol`` (relative to max(1, |l|))
    of the imaginary axis. Over-inclusion is harmless for the callers: every candidate is
    checked by evaluating the frequency response."""
    if eigs.size == 0:
        return np.zeros(0)
    sel = np.abs(eigs.real) <= rtol * np.maximum(1.0, np.abs(eigs))
    return np.sort(eigs.imag[sel])


def candidate_frequencies(A: np.ndarray) -> np.ndarray:
    """Initial test frequencies of the level-set search: 0 and, per pole, its imaginary
    part and modulus (the resonance of a lightly damped pair), both signs."""
    if A.shape[0] == 0:
        return np.zeros(1)
    lam = _memo.eigvals(A)
    w = np.concatenate([[0.0], np.abs(lam.imag), np.abs(lam)])
    w = np.unique(w[np.isfinite(w)])
    return np.concatenate([-w[w > 0], w])


def maximize_over_frequency(
    f: Callable[[np.ndarray], np.ndarray],
    crossings: Callable[[float], np.ndarray],
    candidates: np.ndarray,
    value_at_infinity: float,
    *,
    rtol: float = 1e-10,
    atol: float = 0.0,
    max_iter: int = 100,
    local_max: LocalMax | None = None,
) -> tuple[float, float]:
    """Supremum over real w of a continuous frequency function f(w).

    Parameters
    ----------
    f : callable
        Vectorised f(w) for real frequencies w (array in, array out).
    crossings : callable
        ``crossings(level)`` returns sorted real frequencies that include every w with
        f(w) = level (false positives allowed).
    candidates : numpy.ndarray, shape (k,)
        Initial test frequencies (e.g. 0 and the pole moduli).
    value_at_infinity : float
        lim f(w) for |w| -> infinity.
    rtol, atol : float
        The result is within ``rtol * |sup| + atol`` of the supremum.
    local_max : callable, optional
        ``local_max(lo, hi, xatol, centre) -> (w, f(w))``: a bounded local maximisation of f (the
        same function, e.g. compiled); default scipy's bounded ``minimize_scalar`` on f.

    Returns
    -------
    value, frequency : float
        The supremum and a frequency where it is attained (``inf`` when it is the limit at
        infinity). For real systems the frequency may be negative; callers take abs().
    """
    w = np.asarray(candidates, dtype=float)
    vals = f(w) if w.size else np.zeros(0)
    best, w_best = float(value_at_infinity), np.inf
    # the grid guards the search (see _completion_grid); with the candidates it gives the
    # starting peak, which is polished *before* the level-set steps: the first level then
    # lies above the true peak and one Hamiltonian eigenvalue problem proves it (three to
    # six when the steps start from a sampled value)
    grid = _completion_grid(w)
    with np.errstate(all="ignore"):
        gvals = np.asarray(f(grid), dtype=float) if grid.size else grid
    ws = np.concatenate([w, grid])
    fs = np.concatenate([np.asarray(vals, dtype=float), gvals])
    bracket: tuple[float, float] | None = None
    if fs.size and np.any(np.isfinite(fs)):
        k = int(np.nanargmax(fs))
        # beyond the search's own accuracy only: a sampled value that exceeds the limit at
        # infinity by rounding must not replace it
        if fs[k] > best + 10.0 * (rtol * abs(best) + atol) + 1e-300:
            best, w_best = float(fs[k]), float(ws[k])
            order = np.argsort(ws, kind="stable")
            pos = int(np.flatnonzero(order == k)[0])
            a, b = ws[order[max(pos - 1, 0)]], ws[order[min(pos + 1, ws.size - 1)]]
            if b > a:
                best, w_best = _polish(f, (float(a), float(b)), best, w_best, local_max)
    for _ in range(max_iter):
        level = best + 2.0 * (rtol * abs(best) + atol) + 1e-300
        xs = crossings(level)
        if xs.size < 2:
            break
        mids = 0.5 * (xs[:-1] + xs[1:])
        v = f(mids)
        j = int(np.argmax(v))
        if v[j] <= best:
            break
        best, w_best = float(v[j]), float(mids[j])
        bracket = (float(xs[j]), float(xs[j + 1]))
    if bracket is not None and np.isfinite(w_best) and bracket[1] > bracket[0]:
        best, w_best = _polish(f, bracket, best, w_best, local_max)
    return best, w_best


def _scipy_local_max(
    f: Callable[[np.ndarray], np.ndarray],
) -> LocalMax:
    def local_max(lo: float, hi: float, xatol: float, centre: float) -> tuple[float, float] | None:
        # on the offset from the centre: scipy's tolerance sqrt(eps) |x| is then relative
        # to the distance from it (a peak narrower than 1.5e-8 relative is resolved)
        c = min(max(centre, lo), hi)
        res = minimize_scalar(
            lambda x: -float(f(np.array([c + x]))[0]),
            bounds=(lo - c, hi - c),
            method="bounded",
            options={"xatol": xatol},
        )
        return (float(c + res.x), float(-res.fun)) if res.success else None

    return local_max


def _polish(
    f: Callable[[np.ndarray], np.ndarray],
    bracket: tuple[float, float],
    best: float,
    w_best: float,
    local_max: LocalMax | None = None,
) -> tuple[float, float]:
    """The maximum of f in ``bracket`` by a bounded scalar search, kept only if it improves
    on ``best`` (attained at ``w_best``)."""
    search = local_max if local_max is not None else _scipy_local_max(f)
    found = search(bracket[0], bracket[1], 1e-15 * max(1.0, abs(w_best)), w_best)
    if found is not None and found[1] > best:
        return found[1], found[0]
    return best, w_best


GRID_POINTS_PER_DECADE = 40
"""Density of the starting grid of :func:`maximize_over_frequency` (:func:`_completion_grid`)."""


def _completion_grid(candidates: np.ndarray) -> np.ndarray:
    """Log grid spanning the candidates (a decade beyond each end, both signs) on which
    :func:`maximize_over_frequency` evaluates f before its level-set steps. It guards the
    search: where the Hamiltonian is ill conditioned its near-imaginary eigenvalues can
    leave the tolerance band around the axis, and a search started low then stopped at a
    lower local peak (measured: a flat |S - 1/2| maximum of an AFM-EVM loop missed by 3 %);
    started from the grid's best value, it ends at least there, refined between the grid
    neighbours. It also saves level-set steps (measured: 6 -> 3 Hamiltonian eigenvalue
    problems for the disk margin of a sampled haptic loop)."""
    wpos = np.abs(candidates[np.isfinite(candidates) & (candidates != 0)])
    if wpos.size == 0:
        return np.zeros(0)
    lo, hi = np.log10(wpos.min()) - 1.0, np.log10(wpos.max()) + 1.0
    g = np.logspace(lo, hi, max(int(np.ceil((hi - lo) * GRID_POINTS_PER_DECADE)), 2) + 1)
    return np.concatenate([-g[::-1], g])
