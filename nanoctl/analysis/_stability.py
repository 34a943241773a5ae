"""Private: stability of a state matrix as a proved verdict, not a threshold.

A pole's real part (continuous time) or modulus (discrete time) is decided only where it
clears the rounding error of the computed eigenvalue: first-order perturbation theory gives
|d lambda| <= kappa(lambda) ||E|| for a perturbation E of A, with the eigenvalue's condition
number kappa = ||y|| ||x|| / |y^H x| (x, y its right and left eigenvectors), and a backward
stable eigensolver on the balanced matrix has ||E|| about eps ||A||. A fixed relative
threshold gets both sides wrong: it calls a lightly damped SI mode "unstable" when its
damping ratio is 5e-14 but the eigenvalue is known to 1e-16 relative (measured: a
port-damped mass-spring chain force -> velocity, pole -7.85e-4 + 1.6e10 j), and calls a
pole "stable" whose sign rounding decides.

The verdict is invariant under diagonal state scalings (the matrix is balanced first, by
powers of two) and, up to rounding, under orthogonal changes of coordinates.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nanoctl.analysis import _memo
from nanoctl.analysis.scaling import _balance

__all__ = ["StabilityVerdict", "pole_stability"]

SAFETY = 100.0
"""Factor on the first-order rounding bound kappa eps ||A|| (covers the eigensolver's
backward error constant, which grows mildly with n, and the neglected second order)."""


@dataclass(frozen=True)
class StabilityVerdict:
    """Whether every pole is strictly inside the stability region.

    Attributes
    ----------
    stable : bool or None
        True: every pole is inside by more than its rounding error (proved to first order);
        False: some pole is outside (or on the boundary: a pole at exactly 0 or on the unit
        circle of a structurally marginal system counts as not stable) by more than its
        rounding error; None: some pole lies within its rounding error of the boundary.
    poles : numpy.ndarray of complex
        The computed poles (1/s in continuous time; z in discrete time).
    uncertainty : numpy.ndarray of float
        The rounding bound of each pole (same units).
    reason : str
        Which poles decided a False or a None, with their bounds.
    """

    stable: bool | None
    poles: np.ndarray
    uncertainty: np.ndarray
    reason: str


def _decide(A: np.ndarray, discrete: bool) -> StabilityVerdict:
    n = A.shape[0]
    empty = np.zeros(0)
    if n == 0:
        return StabilityVerdict(True, empty.astype(complex), empty, "")
    # balanced by powers of two (exact), so that ||Ab|| measures the eigensolver's
    # backward error; the left eigenvectors are the rows of V^-1 (kappa = inf when V is
    # numerically singular: a defective eigenvalue, decided only by a clear margin)
    t = _balance(A, np.zeros((n, 0)), np.zeros((0, n)), "none")[0]
    Ab = A * t[None, :] / t[:, None]
    lam, V = np.linalg.eig(Ab)
    if not np.all(np.isfinite(lam)):
        return StabilityVerdict(None, lam, np.full(n, np.inf), "non-finite eigenvalues")
    try:
        W = np.linalg.inv(V)
        kappa = np.linalg.norm(W, axis=1) * np.linalg.norm(V, axis=0)
    except np.linalg.LinAlgError:
        kappa = np.full(n, np.inf)
    kappa = np.where(np.isfinite(kappa), kappa, np.inf)
    delta = SAFETY * np.finfo(float).eps * float(np.linalg.norm(Ab)) * kappa
    margin = (1.0 - np.abs(lam)) if discrete else -lam.real
    inside = margin > delta
    outside = margin < -delta
    # exactly on the boundary (an integrator whose pole is computed exactly as 0): not
    # asymptotically stable, whatever the rounding bound
    on = margin == 0.0
    kind = "|z| >= 1" if discrete else "Re(p) >= 0"
    fmt = ", ".join
    if np.all(inside):
        return StabilityVerdict(True, lam, delta, "")
    if np.any(outside | on):
        bad = lam[outside | on]
        return StabilityVerdict(
            False, lam, delta, f"poles with {kind}: {fmt(f'{p:.6g}' for p in bad[:6])}"
        )
    near = ~inside
    return StabilityVerdict(
        None,
        lam,
        delta,
        "stability undetermined in float64: poles within their rounding error "
        f"of the {'unit circle' if discrete else 'imaginary axis'}: "
        + fmt(f"{p:.6g} (+- {d:.2g})" for p, d in zip(lam[near][:6], delta[near][:6], strict=True)),
    )


def pole_stability(A: np.ndarray, discrete: bool) -> StabilityVerdict:
    """The :class:`StabilityVerdict` of state matrix ``A`` (memoised on its bytes).

    Parameters
    ----------
    A : numpy.ndarray, shape (n, n)
        State matrix (1/s in continuous time).
    discrete : bool
        Discrete time (stability region |z| < 1) or continuous time (Re s < 0).
    """
    A = np.ascontiguousarray(A, dtype=float)
    return _memo.memo("stability", (A, discrete), lambda: _decide(A, discrete))
