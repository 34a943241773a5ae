"""Disk margins (Seiler, Packard and Gahinet, "An introduction to disk margins", IEEE Control
Systems Magazine 40(5), 2020).

The loop L (unit negative feedback) is perturbed by a complex factor
F = (1 + (1 - sigma)/2 delta) / (1 - (1 + sigma)/2 delta), |delta| < alpha, a disk of the
complex plane containing F = 1 whose skew sigma biases it towards gain increase (sigma > 0)
or decrease (sigma < 0). The disk margin is the largest alpha that keeps the closed loop
stable:

- SISO, exactly: alpha = 1 / ||S + (sigma - 1)/2||_inf with S = 1 / (1 + L), the norm computed
  by the level-set algorithm of :mod:`nanoctl.analysis.norms` (no frequency grid). sigma = 0
  gives the balanced margin 1 / ||(S - T)/2||_inf, sigma = 1 the classical stability margin
  min |1 + L|.
- MIMO multiloop (independent factors F_i in every channel at the point where L is broken:
  L = K P for the plant input, L = P K for the plant output): alpha = 1 / sup_w mu(M(j w))
  for diagonal complex perturbations, M = (I + L)^-1 + (sigma - 1)/2 I. The value returned is a
  guaranteed lower bound, 1 / min_D ||D M D^-1||_inf over constant positive diagonal D
  (an exact H-infinity norm per D; convex in log D), with an upper bound from a lower bound of
  mu (a destabilising diagonal perturbation found by a phase search).
- MIMO loop-at-a-time: the SISO margin of each channel with the other loops closed.

A loop whose nominal closed loop is unstable has disk margin 0.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.optimize import minimize, minimize_scalar

from nanoctl._blas import with_single_threaded_blas
from nanoctl.analysis import _memo
from nanoctl.analysis._json import jsonable
from nanoctl.analysis.lti import Realization, ResponseEvaluator, close_other_loops, matrices
from nanoctl.analysis.norms import linf_norm_matrices
from nanoctl.errors import NanoctlValueError

__all__ = [
    "DiskMargin",
    "disk_margin",
    "disk_margin_from_alpha",
    "loop_disk_margins",
    "multiloop_disk_margin",
]


@dataclass(frozen=True)
class DiskMargin:
    """Disk-based margin of a feedback loop.

    Attributes
    ----------
    alpha : float
        Disk size (dimensionless). For a multiloop margin this is a guaranteed lower bound:
        the loop is stable for every perturbation of size < alpha (see
        ``alpha_is_lower_bound``).
    skew : float
        Skew sigma of the disk.
    gain_range : tuple of float
        (low, high) gain factors covered by the disk: stable for any real gain change in
        this range (low clipped at 0, high ``inf`` for an unbounded disk).
    gain_margin_db : tuple of float
        The same range in dB.
    phase_margin_deg : float
        Phase change (+/-, degrees) covered by the disk.
    frequency_rad_s : float
        Frequency in rad/s where the disk margin is attained.
    alpha_is_lower_bound : bool
        False for an exact (SISO, loop-at-a-time) margin, True for the multiloop bound.
    alpha_upper_bound : float
        A perturbation of this size destabilises the loop (equal to ``alpha`` when exact).
    """

    alpha: float
    skew: float
    gain_range: tuple[float, float]
    gain_margin_db: tuple[float, float]
    phase_margin_deg: float
    frequency_rad_s: float
    alpha_is_lower_bound: bool = False
    alpha_upper_bound: float = float("nan")

    def __str__(self) -> str:
        kind = "lower bound" if self.alpha_is_lower_bound else "exact"
        lo, hi = self.gain_range
        glo, ghi = self.gain_margin_db
        return (
            f"disk margin alpha {self.alpha:.6g} ({kind}; upper bound "
            f"{self.alpha_upper_bound:.6g}), skew {self.skew:g}, at "
            f"{self.frequency_rad_s:.6g} rad/s: gain [{lo:.4g}, {hi:.4g}] "
            f"([{glo:.3f}, {ghi:.3f}] dB), phase +/- {self.phase_margin_deg:.3f} deg"
        )

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable dict of the fields (strict JSON: non-finite floats as the strings
        ``"inf"``, ``"-inf"``, ``"nan"``; tuples and arrays as lists, enums as their value)."""
        return jsonable(self)


def disk_margin_from_alpha(
    alpha: float,
    skew: float = 0.0,
    frequency_rad_s: float = float("nan"),
    *,
    alpha_is_lower_bound: bool = False,
    alpha_upper_bound: float | None = None,
) -> DiskMargin:
    """The gain and phase ranges of a disk of size ``alpha`` and skew ``skew``.

    Parameters
    ----------
    alpha : float
        Disk size, >= 0.
    skew : float
        Disk skew sigma.
    frequency_rad_s : float
        Frequency to record in the result, rad/s.
    """
    a, s = float(alpha), float(skew)
    if not a >= 0.0:
        raise NanoctlValueError(f"alpha = {alpha!r}; expected a number >= 0")
    if np.isinf(a):
        lo, hi, pm = 0.0, np.inf, 180.0
    else:
        lo = (2.0 - a * (1.0 - s)) / (2.0 + a * (1.0 + s))
        den = 2.0 - a * (1.0 + s)
        hi_raw = (2.0 + a * (1.0 - s)) / den if den != 0.0 else np.inf
        # phase: e^{j phi} in the disk iff cos(phi) >= (1 + lo*hi) / (lo + hi)
        if np.isinf(hi_raw):
            k = lo
        elif lo + hi_raw == 0.0:
            k = -np.inf
        else:
            k = (1.0 + lo * hi_raw) / (lo + hi_raw)
        pm = float(np.degrees(np.arccos(np.clip(k, -1.0, 1.0))))
        hi = hi_raw if (den > 0.0) else np.inf
        lo = max(lo, 0.0)
    with np.errstate(divide="ignore"):
        db = (float(20.0 * np.log10(lo)), float(20.0 * np.log10(hi)))
    return DiskMargin(
        alpha=a,
        skew=s,
        gain_range=(float(lo), float(hi)),
        gain_margin_db=db,
        phase_margin_deg=pm,
        frequency_rad_s=float(frequency_rad_s),
        alpha_is_lower_bound=alpha_is_lower_bound,
        alpha_upper_bound=float(a if alpha_upper_bound is None else alpha_upper_bound),
    )


def _check_skew(skew: float) -> float:
    s = float(skew)
    if not np.isfinite(s):
        raise NanoctlValueError(f"skew = {skew!r}; expected a finite number")
    return s


def _perturbation_system(R: Realization, skew: float) -> Realization | None:
    """M = (I + L)^-1 + (skew - 1)/2 I, or None if the nominal closed loop is unstable."""
    k = R.m
    E = np.eye(k) + R.D
    if k == 1:  # what cond and inv give for 1 x 1, without the SVD
        if E[0, 0] == 0.0:
            return None
        Ei = 1.0 / E
    else:
        if np.linalg.cond(E) > 1e12:
            return None
        Ei = np.linalg.inv(E)
    A = R.A - R.B @ Ei @ R.C
    if A.shape[0]:
        lam = _memo.eigvals(A)
        if R.dt is None:
            stable = np.all(lam.real < -1e-13 * np.maximum(1.0, np.abs(lam)))
        else:
            stable = np.all(np.abs(lam) < 1.0 - 1e-13)
        if not stable:
            return None
    return Realization(A, R.B @ Ei, -Ei @ R.C, Ei + 0.5 * (skew - 1.0) * np.eye(k), R.dt)


def _siso(R: Realization, skew: float) -> DiskMargin:
    M = _perturbation_system(R, skew)
    if M is None:
        return disk_margin_from_alpha(0.0, skew, np.nan)
    value, w = linf_norm_matrices(M)
    alpha = 1.0 / value if value > 0 else np.inf
    return disk_margin_from_alpha(alpha, skew, w)


@with_single_threaded_blas
def disk_margin(L: object, skew: float = 0.0) -> DiskMargin:
    """Exact disk margin of a SISO loop under unit negative feedback.

    Parameters
    ----------
    L : control.StateSpace or control.TransferFunction
        SISO loop transfer, continuous or discrete.
    skew : float
        Disk skew sigma (0: balanced, 1: based on S, -1: based on T).

    Returns
    -------
    DiskMargin
        alpha = 1 / ||S + (sigma - 1)/2||_inf (0 if the closed loop is unstable), the
        gain and phase ranges and the critical frequency.
    """
    R = matrices(L, "L")
    if (R.p, R.m) != (1, 1):
        raise NanoctlValueError(
            f"disk_margin() needs a SISO loop, got {R.p} outputs and {R.m} inputs; use "
            "multiloop_disk_margin() or loop_disk_margins() for a MIMO loop"
        )
    return _siso(R, _check_skew(skew))


@with_single_threaded_blas
def loop_disk_margins(L: object, skew: float = 0.0) -> tuple[DiskMargin, ...]:
    """Loop-at-a-time disk margins of a square loop: channel i perturbed, the other
    channels closed.

    Parameters
    ----------
    L : control.StateSpace or control.TransferFunction
        Square loop transfer (k, k).
    skew : float
        Disk skew sigma.
    """
    R = matrices(L, "L")
    if R.p != R.m:
        raise NanoctlValueError(f"loop_disk_margins() needs a square loop, got {R.p}x{R.m}")
    s = _check_skew(skew)
    out = []
    for i in range(R.m):
        A, B, C, D = close_other_loops(R.A, R.B, R.C, R.D, i)
        out.append(_siso(Realization(A, B, C, D, R.dt), s))
    return tuple(out)


# -- multiloop: bounds on the structured singular value ----------------------------------


def _mu_lower(Mw: np.ndarray, rng: np.random.Generator) -> float:
    """Lower bound of mu of a complex matrix for diagonal complex perturbations:
    max over diagonal unitary Q of the spectral radius of Q M (a phase search)."""
    k = Mw.shape[0]

    def rho(th: np.ndarray) -> float:
        q = np.exp(1j * np.concatenate([[0.0], th]))
        return float(np.max(np.abs(np.linalg.eigvals(q[:, None] * Mw))))

    if k == 1:
        return float(abs(Mw[0, 0]))
    if k == 2:
        grid = np.linspace(-np.pi, np.pi, 73)
        vals = [rho(np.array([g])) for g in grid]
        i = int(np.argmax(vals))
        res = minimize_scalar(
            lambda x: -rho(np.array([x])),
            bounds=(grid[max(i - 1, 0)], grid[min(i + 1, 72)]),
            method="bounded",
            options={"xatol": 1e-10},
        )
        return max(max(vals), -float(res.fun))
    best = rho(np.zeros(k - 1))
    for _ in range(8):
        x0 = rng.uniform(-np.pi, np.pi, k - 1)
        res = minimize(lambda th: -rho(th), x0, method="Nelder-Mead", options={"xatol": 1e-8})
        best = max(best, -float(res.fun))
    return best


def _scaled(M: Realization, logd: np.ndarray) -> Realization:
    d = np.exp(np.concatenate([[0.0], logd]))
    return Realization(M.A, M.B / d[None, :], d[:, None] * M.C, d[:, None] * M.D / d[None, :], M.dt)


def _initial_scaling(Mw: np.ndarray) -> np.ndarray:
    """log D (first entry fixed) minimising the largest singular value of D M D^-1 at one
    frequency (convex in log D)."""
    k = Mw.shape[0]

    def f(x: np.ndarray) -> float:
        d = np.exp(np.concatenate([[0.0], x]))
        return float(np.linalg.norm(d[:, None] * Mw / d[None, :], 2))

    res = minimize(f, np.zeros(k - 1), method="Nelder-Mead", options={"xatol": 1e-6})
    return np.asarray(res.x, dtype=float)


@with_single_threaded_blas
def multiloop_disk_margin(L: object, skew: float = 0.0) -> DiskMargin:
    """Multiloop disk margin of a square loop: independent disk perturbations in all
    channels at once (at the point where L is broken: L = K P for the plant input,
    L = P K for the plant output).

    Parameters
    ----------
    L : control.StateSpace or control.TransferFunction
        Square loop transfer (k, k), continuous or discrete.
    skew : float
        Disk skew sigma.

    Returns
    -------
    DiskMargin
        ``alpha`` is a guaranteed lower bound (``alpha_is_lower_bound=True``): stability
        holds for every perturbation of size < alpha. It is 1 / min_D ||D M D^-1||_inf over
        constant positive diagonal scalings D (exact H-infinity norms, no frequency grid).
        ``alpha_upper_bound`` comes from a lower bound of mu at the critical frequency and on
        a frequency sweep: a destabilising perturbation of that size exists.
    """
    R = matrices(L, "L")
    if R.p != R.m:
        raise NanoctlValueError(f"multiloop_disk_margin() needs a square loop, got {R.p}x{R.m}")
    s = _check_skew(skew)
    if R.m == 1:
        return _siso(R, s)
    M = _perturbation_system(R, s)
    if M is None:
        return disk_margin_from_alpha(
            0.0, s, np.nan, alpha_is_lower_bound=True, alpha_upper_bound=0.0
        )
    # frequency sweep (for the starting scaling and the mu lower bound)
    ev = ResponseEvaluator(M.A, M.B, M.C, M.D)
    lam = _memo.eigvals(M.A) if M.n else np.zeros(0)
    if M.dt is None:
        scale = np.abs(lam[np.abs(lam) > 0]) if lam.size else np.ones(1)
        lo = max(float(scale.min()) if scale.size else 1.0, 1e-300) * 1e-3
        hi = (float(scale.max()) if scale.size else 1.0) * 1e3
        w = np.concatenate(
            [[0.0], np.logspace(np.log10(lo), np.log10(hi), 200), np.abs(lam.imag), np.abs(lam)]
        )
        pts = 1j * w
    else:
        w = np.linspace(0.0, np.pi / M.dt, 400)
        pts = np.exp(1j * w * M.dt)
    Gw = ev(pts)
    sv = np.linalg.svd(Gw, compute_uv=False)[:, 0]
    i0 = int(np.nanargmax(sv))
    logd = _initial_scaling(Gw[i0])

    def obj(x: np.ndarray) -> float:
        return linf_norm_matrices(_scaled(M, x), rtol=1e-8)[0]

    res = minimize(
        obj,
        logd,
        method="Nelder-Mead",
        options={"xatol": 1e-5, "fatol": 1e-10 * max(obj(logd), 1e-300), "maxiter": 400},
    )
    best_x = res.x if res.fun <= obj(logd) else logd
    upper_mu, w_peak = linf_norm_matrices(_scaled(M, np.asarray(best_x)), rtol=1e-10)
    alpha_lb = 1.0 / upper_mu if upper_mu > 0 else np.inf
    # mu lower bound: at the peak of the scaled norm and over the sweep
    rng = np.random.default_rng(0)
    pk = 1j * w_peak if M.dt is None else np.exp(1j * w_peak * M.dt)
    if not np.isfinite(w_peak):
        Mpk = M.D
    else:
        Mpk = ev(np.array([pk]))[0]
    mu_lb = _mu_lower(Mpk, rng)
    order = np.argsort(sv)[::-1][:20]
    for j in order:
        mu_lb = max(mu_lb, _mu_lower(Gw[j], rng))
    alpha_ub = 1.0 / mu_lb if mu_lb > 0 else np.inf
    return disk_margin_from_alpha(
        alpha_lb, s, w_peak, alpha_is_lower_bound=True, alpha_upper_bound=max(alpha_ub, alpha_lb)
    )
