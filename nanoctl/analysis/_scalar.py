"""Private: compiled scalar searches on the frequency response of a SISO realisation.

The margins refine every crossing by a bracketing root finder on L(j w), and the norms
polish every peak by a bounded scalar maximisation of |G(j w)|; each evaluation is one
small complex linear solve. Done by scipy's ``brentq`` and ``minimize_scalar`` through
Python callbacks, the interpreter overhead (~30 us per evaluation against ~1 us of
arithmetic) made these searches a third of a sweep sample's analysis. Here the same
algorithms run compiled: :func:`brentq` is scipy's ``brentq`` (Brent 1973, as in
scipy/optimize/Zeros/brentq.c) and :func:`fminbound` scipy's bounded Brent minimiser
(``_minimize_scalar_bounded``), step for step, on the response evaluated by Gaussian
elimination with partial pivoting (LAPACK's getrf/getrs order for one right-hand side).

Each function takes the realisation as one :data:`Siso` tuple (A, b, c, d, w0, dt) (built
by :func:`siso`) and a frequency function (``kind``) of the physical frequency w in rad/s,
evaluated at z = j w / w0 (continuous, ``dt <= 0``) or z = exp(j w dt) (discrete):

- ``GAIN`` (0): log |L(z)| (a gain crossover where it is 0);
- ``PHASE`` (1): Im L(z) / |L(z)| (a phase crossover where it is 0);
- ``NEG_ABS`` (2): -|L(z)| (minimised: the peak of the gain);
- ``REAL`` (3): Re L(z) (minimised: the passivity bound min Re G).

A singular (z I - A) gives an infinite response (as the callers' ``numpy.linalg.solve``
error did); a zero response gives NaN for ``PHASE`` (the callers skipped it).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numba import njit

__all__ = [
    "GAIN",
    "NEG_ABS",
    "PHASE",
    "REAL",
    "Siso",
    "at",
    "brentq",
    "fminbound",
    "local_max",
    "refine_root",
    "response",
    "siso",
    "value",
    "values",
]

GAIN, PHASE, NEG_ABS, REAL = 0, 1, 2, 3

Siso = tuple[np.ndarray, np.ndarray, np.ndarray, float, float, float]
"""A SISO realisation for the compiled functions: (A (n, n), b (n,), c (n,), d, w0, dt), with
the frequency points z = j w / w0 (continuous, ``dt <= 0``) or exp(j w dt) (discrete)."""


def siso(
    A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, w0: float, dt: float | None
) -> Siso:
    """The :data:`Siso` tuple of a realisation with one input and one output (arrays made
    contiguous float64, ``dt`` None -> -1: continuous)."""
    return (
        np.ascontiguousarray(A, dtype=float),
        np.ascontiguousarray(B[:, 0], dtype=float),
        np.ascontiguousarray(C[0], dtype=float),
        float(D[0, 0]),
        float(w0),
        -1.0 if dt is None else float(dt),
    )


_SQRT_EPS = float(np.sqrt(2.2e-16))  # as in scipy's _minimize_scalar_bounded
_GOLDEN = 0.5 * (3.0 - np.sqrt(5.0))


@njit(cache=True, error_model="numpy")
def response(A: np.ndarray, b: np.ndarray, c: np.ndarray, d: float, z: complex) -> complex:
    """c (z I - A)^-1 b + d for real A (n, n), b (n,), c (n,); ``inf`` if singular."""
    n = A.shape[0]
    M = np.empty((n, n), dtype=np.complex128)
    for i in range(n):
        for j in range(n):
            M[i, j] = -A[i, j]
        M[i, i] += z
    try:
        x = np.linalg.solve(M, b.astype(np.complex128))
    except Exception:  # singular: numba raises for an exactly zero pivot
        return complex(np.inf, 0.0)
    out = complex(d)
    for i in range(n):
        out += c[i] * x[i]
    return out


@njit(cache=True, error_model="numpy")
def at(sys: Siso, w: float) -> complex:
    """L at the physical frequency w (rad/s): d at w = inf or without states."""
    A, b, c, d, w0, dt = sys
    if np.isinf(w) or A.shape[0] == 0:
        return complex(d)
    if dt > 0.0:
        return response(A, b, c, d, np.exp(1j * w * dt))
    return response(A, b, c, d, 1j * w / w0)


@njit(cache=True, error_model="numpy")
def value(kind: int, sys: Siso, w: float) -> float:
    """The frequency function ``kind`` at the physical frequency w (rad/s)."""
    v = at(sys, w)
    a = abs(v)
    if kind == GAIN:
        return np.log(a)
    if kind == PHASE:
        return v.imag / a if a > 0.0 else np.nan
    if kind == REAL:
        return v.real
    return -a


@njit(cache=True, error_model="numpy")
def values(kind: int, sys: Siso, ws: np.ndarray) -> np.ndarray:
    """:func:`value` at each frequency of ``ws`` (rad/s)."""
    out = np.empty(ws.size)
    for i in range(ws.size):
        out[i] = value(kind, sys, ws[i])
    return out


@njit(cache=True, error_model="numpy")
def brentq(
    kind: int,
    sys: Siso,
    xa: float,
    xb: float,
    xtol: float,
    rtol: float,
    maxiter: int,
) -> tuple[float, int]:
    """Root of ``value(kind, ..., w)`` in [xa, xb]: (root, status) with status 0 converged,
    1 not converged in ``maxiter`` iterations (scipy: RuntimeError), 2 no sign change
    (scipy: ValueError)."""
    xpre, xcur = xa, xb
    xblk, fblk, spre, scur = 0.0, 0.0, 0.0, 0.0
    fpre = value(kind, sys, xpre)
    fcur = value(kind, sys, xcur)
    if fpre == 0.0:
        return xpre, 0
    if fcur == 0.0:
        return xcur, 0
    if np.signbit(fpre) == np.signbit(fcur):
        return np.nan, 2
    for _ in range(maxiter):
        if fpre != 0.0 and fcur != 0.0 and np.signbit(fpre) != np.signbit(fcur):
            xblk, fblk = xpre, fpre
            spre = scur = xcur - xpre
        if abs(fblk) < abs(fcur):
            xpre, xcur, xblk = xcur, xblk, xcur
            fpre, fcur, fblk = fcur, fblk, fcur
        delta = (xtol + rtol * abs(xcur)) / 2.0
        sbis = (xblk - xcur) / 2.0
        if fcur == 0.0 or abs(sbis) < delta:
            return xcur, 0
        if abs(spre) > delta and abs(fcur) < abs(fpre):
            if xpre == xblk:
                stry = -fcur * (xcur - xpre) / (fcur - fpre)  # interpolate
            else:
                dpre = (fpre - fcur) / (xpre - xcur)  # extrapolate
                dblk = (fblk - fcur) / (xblk - xcur)
                stry = -fcur * (fblk * dblk - fpre * dpre) / (dblk * dpre * (fblk - fpre))
            if 2.0 * abs(stry) < min(abs(spre), 3.0 * abs(sbis) - delta):
                spre, scur = scur, stry  # good short step
            else:
                spre, scur = sbis, sbis  # bisect
        else:
            spre, scur = sbis, sbis
        xpre, fpre = xcur, fcur
        if abs(scur) > delta:
            xcur += scur
        else:
            xcur += delta if sbis > 0.0 else -delta
        fcur = value(kind, sys, xcur)
    return xcur, 1


@njit(cache=True, error_model="numpy")
def refine_root(
    kind: int,
    sys: Siso,
    w: float,
) -> tuple[float, bool]:
    """A root of ``value(kind, ...)`` near w: a bracket grown from 1e-10 relative by
    decades up to 1e-3 on either side, then :func:`brentq` to 1e-15 (root, found)."""
    f0 = value(kind, sys, w)
    if f0 == 0.0:
        return w, True
    if np.isnan(f0):
        return np.nan, False
    scale = max(abs(w), 1e-300)
    delta = 1e-10
    while delta <= 1e-3:
        lo, hi = max(w - delta * scale, 0.0), w + delta * scale
        flo = value(kind, sys, lo)
        fhi = value(kind, sys, hi)
        if np.sign(flo) != np.sign(f0):
            r, st = brentq(kind, sys, lo, w, 1e-15 * scale, 1e-15, 200)
            return r, st == 0
        if np.sign(fhi) != np.sign(f0):
            r, st = brentq(kind, sys, w, hi, 1e-15 * scale, 1e-15, 200)
            return r, st == 0
        delta *= 10.0
    return np.nan, False


@njit(cache=True, error_model="numpy")
def fminbound(
    kind: int,
    sys: Siso,
    x1: float,
    x2: float,
    xatol: float,
    maxfun: int,
) -> tuple[float, float, int]:
    """Minimum of ``value(kind, ...)`` on [x1, x2] by scipy's bounded Brent method:
    (x, f(x), status) with status 0 converged, 1 ``maxfun`` reached, 2 NaN met."""
    a, bb = x1, x2
    fulc = a + _GOLDEN * (bb - a)
    nfc, xf = fulc, fulc
    rat = e = 0.0
    x = xf
    fx = value(kind, sys, x)
    num = 1
    fu = np.inf
    ffulc = fnfc = fx
    xm = 0.5 * (a + bb)
    tol1 = _SQRT_EPS * abs(xf) + xatol / 3.0
    tol2 = 2.0 * tol1
    flag = 0
    while abs(xf - xm) > (tol2 - 0.5 * (bb - a)):
        golden = True
        if abs(e) > tol1:  # parabolic fit
            golden = False
            r = (xf - nfc) * (fx - ffulc)
            q = (xf - fulc) * (fx - fnfc)
            p = (xf - fulc) * q - (xf - nfc) * r
            q = 2.0 * (q - r)
            if q > 0.0:
                p = -p
            q = abs(q)
            r = e
            e = rat
            if abs(p) < abs(0.5 * q * r) and p > q * (a - xf) and p < q * (bb - xf):
                rat = (p + 0.0) / q
                x = xf + rat
                if (x - a) < tol2 or (bb - x) < tol2:
                    si = np.sign(xm - xf) + (1.0 if (xm - xf) == 0 else 0.0)
                    rat = tol1 * si
            else:
                golden = True
        if golden:
            e = (a - xf) if xf >= xm else (bb - xf)
            rat = _GOLDEN * e
        si = np.sign(rat) + (1.0 if rat == 0 else 0.0)
        x = xf + si * max(abs(rat), tol1)
        fu = value(kind, sys, x)
        num += 1
        if fu <= fx:
            if x >= xf:
                a = xf
            else:
                bb = xf
            fulc, ffulc = nfc, fnfc
            nfc, fnfc = xf, fx
            xf, fx = x, fu
        else:
            if x < xf:
                a = x
            else:
                bb = x
            if fu <= fnfc or nfc == xf:
                fulc, ffulc = nfc, fnfc
                nfc, fnfc = x, fu
            elif fu <= ffulc or fulc == xf or fulc == nfc:
                fulc, ffulc = x, fu
        xm = 0.5 * (a + bb)
        tol1 = _SQRT_EPS * abs(xf) + xatol / 3.0
        tol2 = 2.0 * tol1
        if num >= maxfun:
            flag = 1
            break
    if np.isnan(xf) or np.isnan(fx) or np.isnan(fu):
        flag = 2
    return xf, fx, flag


def local_max(kind: int, sys: Siso) -> Callable[[float, float, float], tuple[float, float] | None]:
    """The bounded local maximisation of -``value(kind, sys, w)`` (|L| for ``NEG_ABS``,
    -Re L for ``REAL``) that :func:`nanoctl.analysis._levelset.maximize_over_frequency`
    takes as ``local_max``: (w, maximum) or None when the search did not converge."""

    def search(lo: float, hi: float, xatol: float) -> tuple[float, float] | None:
        x, fx, flag = fminbound(kind, sys, lo, hi, xatol, 500)
        return (float(x), float(-fx)) if flag == 0 and np.isfinite(fx) else None

    return search
