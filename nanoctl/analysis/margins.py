"""Classical stability margins: gain, phase, delay and stability margins with every crossing.

Conventions: the loop is closed by unit negative feedback, u = -y (closed loop 1 + L), as in
MATLAB's ``margin``/``allmargin`` and python-control's ``stability_margins``.

No frequency grid is used. The normalised loop (see :mod:`nanoctl.analysis.scaling`; a
discrete loop is first mapped exactly onto continuous time by the bilinear map) gives

- the gain crossovers (|L(j w)| = 1) as the imaginary-axis zeros of the Popov function
  1 - L(-s) L(s), i.e. the imaginary generalised eigenvalues of its extended Hamiltonian
  pencil;
- the phase crossovers (L(j w) real) as the imaginary-axis zeros of the odd part
  L(s) - L(-s), i.e. the transmission zeros of the realisation (diag(A, -A), [B; B], [C, C]).

Every candidate is refined by a bracketing root finder on the frequency response and kept
only if it satisfies its definition: ||L| - 1| <= 1e-8 at a gain crossover,
|Im L| <= 1e-8 |L| at a phase crossover (with Re L < 0: only the -180 degree crossings give a
gain margin). A lightly damped resonance cannot be stepped over, because no grid is stepped.

Margins of an unstable closed loop: the crossings and the derived numbers are still reported
(they are the gain and phase changes that put a closed-loop pole on the stability boundary),
but they are not distances to instability; ``closed_loop_stable`` says which case applies.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from nanoctl._blas import with_single_threaded_blas
from nanoctl.analysis import _memo, _scalar
from nanoctl.analysis._freqmap import ContinuousView, continuous_view
from nanoctl.analysis._json import jsonable
from nanoctl.analysis._levelset import (
    SingularPencilError,
    finite_pencil_eigenvalues,
    imaginary_axis_frequencies,
    popov_pencil_zeros,
)
from nanoctl.analysis._stability import pole_stability
from nanoctl.analysis.lti import Realization, close_other_loops, matrices
from nanoctl.analysis.norms import linf_norm_matrices
from nanoctl.analysis.scaling import normalize_matrices
from nanoctl.errors import NanoctlValueError

__all__ = [
    "GainCrossover",
    "Margins",
    "PhaseCrossover",
    "loop_margins",
    "margins",
]

_CHECK_TOL = 1e-8


@dataclass(frozen=True)
class GainCrossover:
    """A gain crossover, |L(j w)| = 1.

    Attributes
    ----------
    frequency_rad_s : float
        Crossover frequency in rad/s.
    phase_deg : float
        Phase of L there, in degrees, in (-180, 180].
    phase_margin_deg : float
        180 + phase, wrapped into (-180, 180] degrees.
    delay_margin_s : float
        Smallest delay tau >= 0 in s with L(j w) exp(-j w tau) = -1 (PM mod 360, in rad, over
        w). ``inf`` at w = 0.
    """

    frequency_rad_s: float
    phase_deg: float
    phase_margin_deg: float
    delay_margin_s: float


@dataclass(frozen=True)
class PhaseCrossover:
    """A -180 degree phase crossover, L(j w) real and negative.

    Attributes
    ----------
    frequency_rad_s : float
        Crossover frequency in rad/s (``inf`` for a negative high-frequency gain of a
        continuous loop; pi/dt at the Nyquist frequency of a discrete one).
    gain : float
        |L(j w)| there (dimensionless loop gain).
    gain_margin : float
        1 / gain: the factor on the loop gain that puts a closed-loop pole at j w.
    gain_margin_db : float
        20 log10(gain_margin).
    """

    frequency_rad_s: float
    gain: float
    gain_margin: float
    gain_margin_db: float


@dataclass(frozen=True)
class Margins:
    """Classical margins of a SISO loop under unit negative feedback.

    The headline values follow MATLAB's ``margin``: the gain margin closest to 0 dB and the
    phase margin smallest in magnitude (with their frequencies); ``delay_margin_s`` is the
    smallest delay margin over all gain crossovers. ``inf`` (and frequency ``nan``) when
    there is no crossing of the kind.

    Attributes
    ----------
    gain_margin, gain_margin_db : float
        Worst gain margin (factor, dB).
    phase_margin_deg : float
        Worst phase margin in degrees.
    delay_margin_s : float
        Smallest delay margin in s (discrete loops: also in s; see
        :attr:`delay_margin_samples`).
    gm_frequency_rad_s, pm_frequency_rad_s : float
        Frequencies of the worst gain and phase margins, rad/s.
    stability_margin : float
        min over w of |1 + L(j w)| (= 1 / ||S||_inf).
    sm_frequency_rad_s : float
        Frequency where it is attained, rad/s.
    gain_crossovers : tuple of GainCrossover
        Every gain crossover, by increasing frequency.
    phase_crossovers : tuple of PhaseCrossover
        Every -180 degree phase crossover, by increasing frequency.
    closed_loop_stable : bool or None
        Whether the closed loop (1 + L)^-1 is stable (internally, for this realisation);
        None when a closed-loop pole lies within its rounding error of the stability
        boundary, so that float64 cannot decide.
    dt : float or None
        Sample period in s of a discrete loop, None for continuous time.
    """

    gain_margin: float
    gain_margin_db: float
    phase_margin_deg: float
    delay_margin_s: float
    gm_frequency_rad_s: float
    pm_frequency_rad_s: float
    stability_margin: float
    sm_frequency_rad_s: float
    gain_crossovers: tuple[GainCrossover, ...]
    phase_crossovers: tuple[PhaseCrossover, ...]
    closed_loop_stable: bool | None
    dt: float | None

    @property
    def delay_margin_samples(self) -> float | None:
        """Delay margin in sample periods (discrete loops), None for continuous loops."""
        return None if self.dt is None else self.delay_margin_s / self.dt

    def __str__(self) -> str:
        lines = [
            f"gain margin {self.gain_margin:.6g} ({self.gain_margin_db:.3f} dB) at "
            f"{self.gm_frequency_rad_s:.6g} rad/s",
            f"phase margin {self.phase_margin_deg:.4f} deg at {self.pm_frequency_rad_s:.6g} rad/s",
            f"delay margin {self.delay_margin_s:.6g} s"
            + (f" ({self.delay_margin_samples:.4g} samples)" if self.dt is not None else ""),
            f"stability margin {self.stability_margin:.6g} at {self.sm_frequency_rad_s:.6g} rad/s",
            f"{len(self.gain_crossovers)} gain and {len(self.phase_crossovers)} phase "
            f"crossovers; closed loop "
            + {True: "stable", False: "UNSTABLE", None: "stability undetermined"}[
                self.closed_loop_stable
            ],
        ]
        return "\n".join(lines)

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable dict of the fields (strict JSON: non-finite floats as the strings
        ``"inf"``, ``"-inf"``, ``"nan"``; tuples and arrays as lists, enums as their value)."""
        return jsonable(self)


# -- crossings on the normalised continuous view -----------------------------------------


def _dedupe(ws: list[float]) -> list[float]:
    out: list[float] = []
    for w in sorted(ws):
        if not out or abs(w - out[-1]) > 1e-9 * max(abs(w), 1e-12):
            out.append(w)
    return out


class _Reference:
    """L at physical frequencies (rad/s) by a linear solve on the original realisation,
    scaled by powers of two only (exact): the definition every crossing is refined on and
    checked against. The normalised Schur/bilinear view only proposes candidates. The
    solves and the root searches on them are compiled (:mod:`nanoctl.analysis._scalar`)."""

    def __init__(self, R: Realization) -> None:
        Rn, _t, w0, _su, _sy = normalize_matrices(R, io="none")
        self._sys = _scalar.siso(Rn.A, Rn.B, Rn.C, Rn.D, w0, R.dt)

    def __call__(self, w: float) -> complex:
        return complex(_scalar.at(self._sys, float(w)))

    def responses(self, ws: np.ndarray) -> np.ndarray:
        """L at each physical frequency of ``ws`` (rad/s), complex."""
        return _scalar.responses(self._sys, np.ascontiguousarray(ws, dtype=float))

    def scan(self, ws: np.ndarray) -> np.ndarray:
        """L at each frequency of ``ws`` for the sign scan (plain solves, refined within 1e-2
        of a crossing; see :func:`nanoctl.analysis._scalar.responses_scan`)."""
        return _scalar.responses_scan(self._sys, np.ascontiguousarray(ws, dtype=float), 1e-2)

    def value(self, kind: int, w: float) -> float:
        """The frequency function ``kind`` of :mod:`nanoctl.analysis._scalar` at w."""
        return float(_scalar.value(kind, self._sys, w))

    def refine(self, kind: int, w: float) -> float | None:
        """A root of the frequency function ``kind`` near w, or None."""
        r, found = _scalar.refine_root(kind, self._sys, w)
        return float(r) if found else None

    def root(self, kind: int, a: float, b: float) -> float | None:
        """The root of the frequency function ``kind`` in a sign-changing [a, b], or None."""
        r, status = _scalar.brentq(kind, self._sys, a, b, 1e-15 * b, 1e-15, 200)
        return float(r) if status == 0 else None


def _pencil_candidates(view: ContinuousView, kind: str) -> np.ndarray:
    """Physical frequencies (rad/s) proposed by the pencil of the normalised view."""
    Rc = view.R
    A, B, C, D = Rc.A, Rc.B, Rc.C, Rc.D
    n = A.shape[0]
    if kind == "gain":
        try:
            z = popov_pencil_zeros(A, B, -C.T @ C, -C.T @ D, np.eye(1) - D.T @ D)
        except SingularPencilError:
            raise NanoctlValueError(
                "|L(jw)| = 1 at every frequency (an all-pass loop): gain crossovers are not "
                "isolated and the phase margin is not defined"
            ) from None
    else:
        if n == 0:
            return np.zeros(0)
        M = np.zeros((2 * n + 1, 2 * n + 1))  # [[A, 0, B], [0, -A, B], [C, C, 0]]
        M[:n, :n] = A
        M[n : 2 * n, n : 2 * n] = -A
        M[:n, 2 * n :] = B
        M[n : 2 * n, 2 * n :] = B
        M[2 * n :, :n] = C
        M[2 * n :, n : 2 * n] = C
        N = np.zeros_like(M)
        N[: 2 * n, : 2 * n] = np.eye(2 * n)
        try:
            z = finite_pencil_eigenvalues(M, N)
        except SingularPencilError:
            raise NanoctlValueError(
                "L(jw) is real at every frequency (L(s) = L(-s)): phase crossovers are not "
                "isolated and the gain margin is not defined"
            ) from None
    w = imaginary_axis_frequencies(z)
    w = w[w > 0]
    return np.asarray(view.to_rad_s(w), dtype=float)


PROBES_PER_DECADE = 8
"""Density of the log grid of the bracketing scan between the slowest and the fastest
pole or zero (:func:`_probe_frequencies`)."""


def _view_zeros(view: ContinuousView) -> np.ndarray:
    """Finite transmission zeros of the SISO view (the antiresonances of |L|)."""
    Rc = view.R
    n = Rc.n
    if n == 0:
        return np.zeros(0, dtype=complex)
    M = np.empty((n + 1, n + 1))
    M[:n, :n], M[:n, n:], M[n:, :n], M[n:, n:] = Rc.A, Rc.B, Rc.C, Rc.D
    N = np.zeros_like(M)
    N[:n, :n] = np.eye(n)
    try:
        return finite_pencil_eigenvalues(M, N)
    except (SingularPencilError, np.linalg.LinAlgError):
        return np.zeros(0, dtype=complex)


def _bandwidth_probes(roots: np.ndarray) -> np.ndarray:
    """Normalised frequencies around each lightly damped root r = -zeta wn + j wd: wd and wn,
    and wn (1 +- zeta 2^k) for k = 0, 1, ... while zeta 2^k < 1/2 (at least k = 0, 1).
    Near a resonance or an antiresonance |L| and the phase change over a band of relative
    width ~zeta; two crossings inside one such band would be between two probes of a
    coarser grid, with the same sign at both, and stay unseen."""
    wn = np.abs(roots)
    keep = np.isfinite(wn) & (wn > 0)
    roots, wn = roots[keep], wn[keep]
    wd = np.abs(roots.imag)
    out = [wn, wd]
    osc = wd > 0
    if np.any(osc):
        zeta = np.clip(np.abs(roots.real[osc]) / wn[osc], 1e-15, 1.0)
        kmax = int(max(np.ceil(np.log2(0.5 / zeta.min())), 1))
        d = np.minimum(zeta[:, None] * np.exp2(np.arange(kmax + 1))[None, :], 0.9)
        d = np.where(d <= np.maximum(0.5, 2.0 * zeta[:, None]), d, np.nan)
        w = wn[osc][:, None]
        out += [(w * (1.0 - d)).ravel(), (w * (1.0 + d)).ravel()]
    w = np.concatenate(out)
    return w[np.isfinite(w)]


def _probe_frequencies(view: ContinuousView) -> np.ndarray:
    """Frequencies (rad/s) of the bracketing scan that cross-checks the pencil's crossings:
    the signs of |L| - 1 and Im L are compared between neighbours, and a change with no
    crossing found between them is located by bracketing. The scan's density follows the
    poles' and zeros' bandwidths (:func:`_bandwidth_probes`), on a log grid of
    :data:`PROBES_PER_DECADE` per decade from two decades below the slowest pole or zero to
    two above the fastest, and one per decade out to four decades beyond (ten below with a
    pole at zero: |L| grows without bound there and a gain crossover may lie far below the
    other poles; measured: 3e-5 times the slowest nonzero pole of an AFM-EVM loop in free
    space)."""
    lam = _memo.eigvals(view.R.A) if view.R.n else np.zeros(0, dtype=complex)
    roots = np.concatenate([lam, _view_zeros(view)])
    roots = roots[np.isfinite(roots)]
    mods = np.abs(roots)
    big = float(np.max(mods)) if mods.size else 1.0
    nz = mods[mods > 1e-8 * max(1.0, big)]
    lo = float(nz.min()) if nz.size else 1.0
    hi = float(nz.max()) if nz.size else 1.0
    # dense between two decades beyond the roots, one per decade out to the far ends
    lo_far, hi_far = lo * (1e-10 if _has_pole_at_zero(view) else 1e-4), hi * 1e4
    lo, hi = lo * 1e-2, hi * 1e2
    k = max(int(np.ceil(np.log10(hi / lo) * PROBES_PER_DECADE)), 1)
    k_far = max(int(np.ceil(np.log10(lo / lo_far))), 1)
    parts = [
        np.logspace(np.log10(lo), np.log10(hi), k + 1),
        np.logspace(np.log10(lo_far), np.log10(lo), k_far + 1),
        np.logspace(np.log10(hi), np.log10(hi_far), 3),
    ]
    parts.append(_bandwidth_probes(roots[mods > 1e-8 * max(1.0, big)]))
    w = np.concatenate(parts)
    w = w[np.isfinite(w) & (w > 0)]
    if view.dt is not None:
        # the bilinear view's frequency w maps onto theta = 2 arctan(w): everything above
        # the fastest root lands just below Nyquist
        w = w[w < 1e12 * max(hi, 1.0)]
    wp = np.asarray(view.to_rad_s(w), dtype=float)
    if view.dt is not None:
        wp = np.minimum(wp, (1 - 1e-9) * np.pi / view.dt)
    return np.unique(wp[wp > 0])


def _crossings(
    view: ContinuousView,
    ref: _Reference,
    kind: str,
    probes: np.ndarray,
    probe_values: np.ndarray,
) -> list[float]:
    """Every crossing of the kind (rad/s), refined and checked on the reference;
    ``probes``: :func:`_probe_frequencies` of the view, ``probe_values`` L there."""
    k = _scalar.GAIN if kind == "gain" else _scalar.PHASE

    if kind == "gain":

        def ok(w: float) -> bool:
            v = ref(w)
            return bool(np.isfinite(v)) and abs(abs(v) - 1.0) <= _CHECK_TOL

    else:

        def ok(w: float) -> bool:
            v = ref(w)
            return bool(np.isfinite(v)) and abs(v) > 0 and abs(v.imag) <= _CHECK_TOL * abs(v)

    found: list[float] = []
    with np.errstate(all="ignore"):
        for w in _pencil_candidates(view, kind):
            r = ref.refine(k, float(w))
            if r is None:
                f0 = ref.value(k, float(w))
                if np.isfinite(f0) and abs(f0) < _CHECK_TOL:
                    r = float(w)  # tangential touch
            if r is not None and ok(r):
                found.append(r)
        found = _dedupe(found)
        # completion: a sign change of f between probes with no crossing found between
        # them reveals a missed crossing; locate it by bracketing
        # (each crossing found gets probes just beside it, so that a second crossing in
        # the same interval shows as a sign change of its own)
        fc = np.asarray(found, dtype=float)
        near = np.concatenate([fc * (1 - 1e-7), fc * (1 + 1e-7)])
        ws = np.concatenate([probes, near])
        lv = np.concatenate([probe_values, ref.responses(near)])
        order = np.argsort(ws, kind="stable")
        ws, lv = ws[order], lv[order]
        a_ = np.abs(lv)
        vals = np.log(a_) if kind == "gain" else lv.imag / a_
        fin = np.isfinite(vals)
        change = fin[:-1] & fin[1:] & (np.sign(vals[:-1]) != np.sign(vals[1:]))
        for i in np.flatnonzero(change):
            a, b = float(ws[i]), float(ws[i + 1])
            if np.any((fc > a) & (fc < b)):
                continue
            r = ref.root(k, a, b)
            if r is not None and ok(r):
                found.append(r)
    return _dedupe(found)


def _wrap180(x: float) -> float:
    """Wrap degrees into (-180, 180]."""
    y = (x + 180.0) % 360.0 - 180.0
    return 180.0 if y == -180.0 else y


def _closed_loop_stable(R: Realization, discrete: bool) -> bool | None:
    """Whether (1 + L)^-1 is stable: proved True or False, or None when a closed-loop pole
    lies within its rounding error of the stability boundary (see
    :mod:`nanoctl.analysis._stability`)."""
    E = 1.0 + R.D[0, 0]
    if E == 0.0:
        return False
    Acl = R.A - R.B @ R.C / E
    if Acl.shape[0] == 0:
        return True
    return pole_stability(Acl, discrete).stable


def _stability_margin(R: Realization) -> tuple[float, float]:
    """min |1 + L| and its frequency (rad/s) via the L-infinity norm of S = (1 + L)^-1."""
    E = 1.0 + R.D[0, 0]
    if E == 0.0:
        return 0.0, (np.inf if R.dt is None else np.pi / R.dt)
    A = R.A - R.B @ R.C / E
    S = Realization(A, R.B / E, -R.C / E, np.array([[1.0 / E]]), R.dt)
    lam = _memo.eigvals(A) if A.shape[0] else np.zeros(0)
    on_boundary = (
        np.abs(np.abs(lam) - 1.0) < 1e-13
        if R.dt is not None
        else np.abs(lam.real) <= 1e-13 * np.maximum(1.0, np.abs(lam))
    )
    if np.any(on_boundary):
        p = lam[on_boundary][0]
        w = abs(np.angle(p)) / R.dt if R.dt is not None else abs(p.imag)
        return 0.0, float(w)
    value, w = linf_norm_matrices(S)
    return (1.0 / value if value > 0 else np.inf), w


def _phase_crossover(w_rad_s: float, gain: float) -> PhaseCrossover:
    return PhaseCrossover(w_rad_s, gain, 1.0 / gain, float(-20.0 * np.log10(gain)))


def _has_pole_at_zero(view: ContinuousView) -> bool:
    if view.R.n == 0:
        return False
    lam = np.abs(_memo.eigvals(view.R.A))
    return bool(np.any(lam <= 1e-9 * max(1.0, float(lam.max()))))


def _margins_siso(
    R: Realization, *, stability: bool = True, gain: bool = True, phase: bool = True
) -> Margins:
    """The margins of a SISO realisation. ``stability=False`` skips the stability margin
    (an H-infinity norm, about half the cost), ``gain=False`` the gain crossovers (phase and
    delay margins), ``phase=False`` the phase crossovers (gain margin): what is skipped is
    NaN (frequencies too) and its crossings are absent."""
    view: ContinuousView = continuous_view(R, io="none")
    ref = _Reference(R)
    gcs: list[GainCrossover] = []
    probes = _probe_frequencies(view) if (gain or phase) else np.zeros(0)
    with np.errstate(all="ignore"):
        lp = ref.scan(probes)
    for w in _crossings(view, ref, "gain", probes, lp) if gain else ():
        ph = float(np.degrees(np.angle(ref(w))))
        pm = _wrap180(180.0 + ph)
        dm = np.radians(pm % 360.0) / w if w > 0 else np.inf
        gcs.append(GainCrossover(float(w), ph, pm, float(dm)))
    pcs: list[PhaseCrossover] = []
    w_end = np.inf if R.dt is None else np.pi / R.dt
    ends = [w_end] if _has_pole_at_zero(view) else [0.0, w_end]
    for w in ends if phase else ():
        Lw = ref(w)
        if np.isfinite(Lw) and Lw.real < 0 and abs(Lw.imag) <= _CHECK_TOL * abs(Lw):
            pcs.append(_phase_crossover(float(w), abs(Lw)))
    for w in _crossings(view, ref, "phase", probes, lp) if phase else ():
        Lw = ref(w)
        if Lw.real < 0 and w < w_end * (1 - 1e-12):
            pcs.append(_phase_crossover(float(w), abs(Lw)))
    pcs.sort(key=lambda c: c.frequency_rad_s)
    gcs.sort(key=lambda c: c.frequency_rad_s)

    if pcs:
        worst_g = min(pcs, key=lambda c: abs(np.log(c.gain_margin)))
        gm, gm_db, wg = worst_g.gain_margin, worst_g.gain_margin_db, worst_g.frequency_rad_s
    elif phase:
        gm, gm_db, wg = np.inf, np.inf, np.nan
    else:
        gm, gm_db, wg = np.nan, np.nan, np.nan
    if not gain:
        pm, wp, dm = np.nan, np.nan, np.nan
    elif gcs:
        worst_p = min(gcs, key=lambda c: abs(c.phase_margin_deg))
        pm, wp = worst_p.phase_margin_deg, worst_p.frequency_rad_s
        dm = min(c.delay_margin_s for c in gcs)
    else:
        pm, wp, dm = np.inf, np.nan, np.inf
    sm, ws = _stability_margin(R) if stability else (np.nan, np.nan)
    return Margins(
        gain_margin=float(gm),
        gain_margin_db=float(gm_db),
        phase_margin_deg=float(pm),
        delay_margin_s=float(dm),
        gm_frequency_rad_s=float(wg),
        pm_frequency_rad_s=float(wp),
        stability_margin=float(sm),
        sm_frequency_rad_s=float(ws),
        gain_crossovers=tuple(gcs),
        phase_crossovers=tuple(pcs),
        closed_loop_stable=_closed_loop_stable(view.R, False),
        dt=R.dt,
    )


@with_single_threaded_blas
def margins(L: object) -> Margins:
    """Classical margins of a SISO loop transfer L under unit negative feedback.

    Parameters
    ----------
    L : control.StateSpace or control.TransferFunction
        SISO loop transfer (dimensionless), continuous or discrete.

    Returns
    -------
    Margins
        Worst gain, phase and delay margins, stability margin, every crossing and whether
        the closed loop is stable.

    Raises
    ------
    NanoctlValueError
        If L is not SISO (use :func:`loop_margins`), improper, has NaN entries, or is a
        degenerate loop whose crossings are not isolated.
    """
    R = matrices(L, "L")
    if (R.p, R.m) != (1, 1):
        raise NanoctlValueError(
            f"margins() needs a SISO loop, got {R.p} outputs and {R.m} inputs; use "
            "loop_margins() for loop-at-a-time margins of a square MIMO loop"
        )
    return _margins_siso(R)


@with_single_threaded_blas
def loop_margins(L: object) -> tuple[Margins, ...]:
    """Loop-at-a-time classical margins of a square loop transfer L (unit negative
    feedback on every channel): for each channel i, the margins of the SISO loop seen at
    channel i with every other channel closed.

    Parameters
    ----------
    L : control.StateSpace or control.TransferFunction
        Square loop transfer, shape (k, k), continuous or discrete.

    Returns
    -------
    tuple of Margins
        One per channel.
    """
    R = matrices(L, "L")
    if R.p != R.m:
        raise NanoctlValueError(
            f"loop_margins() needs a square loop, got {R.p} outputs and {R.m} inputs"
        )
    out = []
    for i in range(R.m):
        A, B, C, D = close_other_loops(R.A, R.B, R.C, R.D, i)
        out.append(_margins_siso(Realization(A, B, C, D, R.dt)))
    return tuple(out)
