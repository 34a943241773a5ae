"""Zero-order-hold discretisation by one block exponential (Van Loan, IEEE TAC 1978)."""

from __future__ import annotations

import numpy as np
from scipy.linalg import expm

__all__ = ["hold_ramp", "zoh"]


def zoh(A: np.ndarray, B: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact discretisation of x' = A x + B u with u held over h.

    Parameters
    ----------
    A : ndarray, shape (n, n)
    B : ndarray, shape (n, m)
    h : float
        Hold interval (s).

    Returns
    -------
    Phi, Gamma : ndarray
        exp(A h) and int_0^h exp(A s) ds B, from expm([[A, B], [0, 0]] h).
    """
    Phi, Gamma, _w0, _w1 = hold_ramp(A, B, np.zeros((B.shape[0], 0)), h)
    return Phi, Gamma


def hold_ramp(
    A: np.ndarray, B: np.ndarray, Bw: np.ndarray, h: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Exact transition over h of x' = A x + B u + Bw (w0 + w1 s), u, w0, w1 held.

    x(h) = Phi x(0) + Gamma u + Gw0 w0 + Gw1 w1, from one block exponential of
    [[A, B, Bw, 0], [0, 0, 0, 0], [0, 0, 0, I], [0, 0, 0, 0]] h (with no ramp inputs this is
    the matrix of :func:`zoh`).

    Parameters
    ----------
    A : ndarray, shape (n, n)
    B : ndarray, shape (n, m)
        Input matrix of the held inputs u.
    Bw : ndarray, shape (n, p)
        Input matrix of the ramp inputs w0 + w1 s (s the time since the hold, s).
    h : float
        Hold interval (s).

    Returns
    -------
    Phi, Gamma, Gw0, Gw1 : ndarray, shapes (n, n), (n, m), (n, p), (n, p)
    """
    n, m, p = B.shape[0], B.shape[1], Bw.shape[1]
    M = np.zeros((n + m + 2 * p, n + m + 2 * p))
    M[:n, :n] = A
    M[:n, n : n + m] = B
    M[:n, n + m : n + m + p] = Bw
    M[n + m : n + m + p, n + m + p :] = np.eye(p)
    X = expm(M * h)
    return X[:n, :n], X[:n, n : n + m], X[:n, n + m : n + m + p], X[:n, n + m + p :]
