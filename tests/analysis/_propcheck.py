"""The property checks of :mod:`nanoctl.analysis` against the independent references of
:mod:`tests.analysis._reference`, shared by ``test_properties.py`` and
``benchmarks/analysis.py``.

Each ``check_*`` function takes a generated system and a state transformation
(``"orig"``, ``"diag"``, ``"orth"``), calls the public API on the transformed realisation and
returns the list of :class:`Failure` (empty when every assertion holds). The references
are always those of the original data; the tolerance of a value is
:func:`tests.analysis._reference.tolerance`: 1e-6 relative, plus what the float64 rounding
of the data implies at that point (``FLOOR`` n eps times its uncertainty, componentwise for
the original and the diagonally scaled data, normwise for the orthogonally transformed
data; ``NANOCTL_PROPS_STRICT=1``: 1e-6 flat).
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Callable
from dataclasses import asdict, dataclass, field

import control
import numpy as np

import nanoctl.analysis as na
from tests.analysis import _reference as ref
from tests.analysis._reference import EPS, FLOOR, MP, RTOL, System, tolerance

warnings.filterwarnings("ignore", module="control")


@dataclass
class Failure:
    """One assertion that does not hold.

    Attributes
    ----------
    function : str
        The nanoctl function.
    system : str
        System name (family-seed-transform).
    quantity : str
        What is compared.
    got, expected : float or str
        nanoctl's value and the reference.
    tol : float
        The absolute tolerance applied.
    note : str
        Explanation.
    """

    function: str
    system: str
    quantity: str
    got: object
    expected: object
    tol: float = math.nan
    note: str = ""

    def __str__(self) -> str:
        return (
            f"{self.function} {self.system}: {self.quantity} = {self.got!r}, expected "
            f"{self.expected!r} (tol {self.tol:.3g}){': ' + self.note if self.note else ''}"
        )


@dataclass
class Outcome:
    """Result of one check: failures, informational notes (undecided verdicts), time."""

    failures: list[Failure] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    seconds: float = 0.0


def lti(sys: System) -> control.LTI:
    """The python-control object handed to nanoctl."""
    dt = 0 if sys.dt is None else sys.dt
    if sys.tf is not None:
        return control.tf(sys.tf[0], sys.tf[1], dt)
    return control.ss(sys.A, sys.B, sys.C, sys.D, dt)


def _unc(transform: str, uc: float, un: float) -> float:
    return un if transform == "orth" else uc


def _close(got: float, expected: float, tol: float) -> bool:
    if math.isinf(expected) or math.isinf(got):
        return got == expected
    return bool(abs(got - expected) <= tol)


def _fnum(x: object) -> object:
    """A float for the JSON report (inf/nan as strings; booleans and None kept)."""
    if x is None or isinstance(x, bool | str):
        return x
    try:
        v = float(x)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return repr(x)
    return v if math.isfinite(v) else str(v)


class _Recorder:
    def __init__(self, function: str, sys: System) -> None:
        self.function = function
        self.sys = sys
        self.out = Outcome()

    def fail(
        self, quantity: str, got: object, expected: object, tol: float = math.nan, note: str = ""
    ) -> None:
        self.out.failures.append(
            Failure(self.function, self.sys.name, quantity, _fnum(got), _fnum(expected), tol, note)
        )

    def check(self, quantity: str, got: float, expected: float, tol: float, note: str = "") -> None:
        if not (np.isfinite(got) or np.isinf(got)) or not _close(got, expected, tol):
            self.fail(quantity, got, expected, tol, note)


def _call(rec: _Recorder, f: Callable[[], object]) -> object | None:
    try:
        return f()
    except Exception as e:  # a crash is a failure, reported with its message
        rec.fail("exception", f"{type(e).__name__}: {str(e)[:200]}", "a result")
        return None


def _sigma_at(sys: System, w: float) -> float:
    """The largest singular value of the original data at w (rad/s), 40 digits."""
    ev = ref.evaluator(sys)
    if math.isinf(w):
        G = ev.Dm
    elif sys.dt is not None and w >= math.pi / sys.dt * (1 - 1e-15):
        G = ev.at_mp(MP.mpc(-1))
    else:
        G = ev.response_mp(w)
    return float(ref.sigma_mp(G))


def _value_at(sys: System, kind: ref.Kind, w: float) -> float:
    ev = ref.evaluator(sys)
    if math.isinf(w):
        G = ev.Dm
    elif sys.dt is not None and w >= math.pi / sys.dt * (1 - 1e-15):
        G = ev.at_mp(MP.mpc(-1))
    else:
        G = ev.response_mp(w)
    return float(kind.fmp(G))


def _unc_at(sys: System, w: float, transform: str) -> float:
    ev = ref.evaluator(sys)
    if not math.isfinite(w):
        z = complex(math.inf)
    elif sys.dt is not None and w >= math.pi / sys.dt * (1 - 1e-15):
        z = -1 + 0j
    else:
        z = complex(ev.z64(np.array([w]))[0])
    return _unc(transform, *ev.uncertainty(z))


_MISSED = (
    "nanoctl's reported frequency gives a better value than the reference extremum: the "
    "reference missed it (a reference error, not a nanoctl one)"
)


def _unc_bal_at(sys: System, w: float) -> float:
    ev = ref.evaluator(sys)
    if math.isnan(w):
        return 0.0
    if not math.isfinite(w):
        z = complex(math.inf)
    elif sys.dt is not None and w >= math.pi / sys.dt * (1 - 1e-15):
        z = -1 + 0j
    else:
        z = complex(ev.z64(np.array([w]))[0])
    return ev.uncertainty_balanced(z)


# -- H-infinity and H2 ------------------------------------------------------------------------


def check_hinf(sys0: System, transform: str) -> Outcome:
    """``hinf_norm``: the value (exact or reference), and that the reported frequency
    attains it."""
    sys = ref.transformed(sys0, transform)
    rec = _Recorder("hinf_norm", sys)
    t = time.perf_counter()
    r = _call(rec, lambda: na.hinf_norm(lti(sys)))
    rec.out.seconds = time.perf_counter() - t
    if r is None:
        return rec.out
    if "hinf" in sys0.exact:
        value = sys0.exact["hinf"]
        w = r.peak_frequency_rad_s  # type: ignore[attr-defined]
        unc = _unc_at(sys0, w, transform) if math.isfinite(w) else 0.0
    else:
        e = ref.hinf_reference(sys0)
        value, unc = e.value, _unc(transform, e.unc_c, e.unc_n)
    tol = tolerance(value, unc, sys0.n)
    rec.check("value", r.value, value, tol)  # type: ignore[attr-defined]
    w = r.peak_frequency_rad_s  # type: ignore[attr-defined]
    if not (math.isinf(w) and sys0.dt is None) and not (0.0 <= w <= _wmax(sys0)):
        rec.fail("peak_frequency_rad_s", w, "a frequency in [0, pi/dt] (inf: continuous only)")
    else:
        at = _sigma_at(sys0, w)
        if at > value + tolerance(value, unc, sys0.n) + tolerance(
            at, _unc_at(sys0, w, transform), sys0.n
        ):
            rec.fail(
                "reference",
                at,
                value,
                note=_MISSED,
            )
            return rec.out
        if not _close(at, value, tol + tolerance(at, _unc_at(sys0, w, transform), sys0.n)):
            rec.fail(
                "sigma_max at peak_frequency_rad_s",
                at,
                value,
                tol,
                "the norm is not attained there",
            )
    return rec.out


def _wmax(sys: System) -> float:
    return math.inf if sys.dt is None else math.pi / sys.dt


def check_h2(sys0: System, transform: str) -> Outcome:
    """``h2_norm``: the value (exact or the refined Lyapunov solution)."""
    sys = ref.transformed(sys0, transform)
    rec = _Recorder("h2_norm", sys)
    t = time.perf_counter()
    r = _call(rec, lambda: na.h2_norm(lti(sys)))
    rec.out.seconds = time.perf_counter() - t
    if r is None:
        return rec.out
    value, uc, un = ref.h2_reference(sys0)
    if "h2" in sys0.exact:
        value = sys0.exact["h2"]
    tol = tolerance(value, _unc(transform, uc, un), sys0.n)
    rec.check("value", float(r), value, tol)  # type: ignore[arg-type]
    return rec.out


# -- margins ----------------------------------------------------------------------------------


def _wrap180(x: float) -> float:
    y = (x + 180.0) % 360.0 - 180.0
    return 180.0 if y == -180.0 else y


def _match(
    rec: _Recorder,
    what: str,
    got: list[float],
    want: list[float],
    tols: list[float],
) -> list[tuple[int, int]]:
    """Pairs (i_got, i_want) of crossings within tolerance; failures for the missed and the
    spurious ones."""
    pairs: list[tuple[int, int]] = []
    used: set[int] = set()
    for j, (w, tl) in enumerate(zip(want, tols, strict=True)):
        best = None
        for i, g in enumerate(got):
            if i in used:
                continue
            if (math.isinf(w) and math.isinf(g)) or abs(g - w) <= tl:
                best = i
                break
        if best is None:
            rec.fail(f"{what} (missed)", [_fnum(x) for x in got], w, tl, "a crossing is missed")
        else:
            used.add(best)
            pairs.append((best, j))
    for i, g in enumerate(got):
        if i not in used:
            rec.fail(f"{what} (spurious)", g, [_fnum(x) for x in want], math.nan, "not a crossing")
    return pairs


def check_margins(sys0: System, transform: str) -> Outcome:
    """``margins``: every gain and phase crossover (count, frequencies, phase margins,
    gains), the headline gain, phase and delay margins, the stability margin and its
    frequency, ``closed_loop_stable``."""
    sys = ref.transformed(sys0, transform)
    rec = _Recorder("margins", sys)
    t = time.perf_counter()
    r = _call(rec, lambda: na.margins(lti(sys)))
    rec.out.seconds = time.perf_counter() - t
    if r is None:
        return rec.out
    lr = ref.loop_reference(sys0)
    n = sys0.n
    k = FLOOR * max(n, 1) * EPS

    # gain crossovers
    want = [g.frequency for g in lr.gain_crossovers]
    wtol = [
        RTOL * g.frequency + k * _unc(transform, g.w_unc_c, g.w_unc_n) for g in lr.gain_crossovers
    ]
    got = [c.frequency_rad_s for c in r.gain_crossovers]  # type: ignore[attr-defined]
    if lr.ambiguous:
        rec.out.notes.append(f"{sys.name}: crossing count not decidable: {lr.ambiguous}")
    pairs = _match(rec, "gain crossover frequency", got, want, wtol)
    pm_ref: list[float] = []
    pm_tol: list[float] = []
    for g in lr.gain_crossovers:
        pm = _wrap180(180.0 + math.degrees(math.atan2(g.L.imag, g.L.real)))
        wu = _unc(transform, g.w_unc_c, g.w_unc_n)
        lu = _unc(transform, g.L_unc_c, g.L_unc_n)
        pm_ref.append(pm)
        pm_tol.append(
            RTOL * max(abs(pm), 1.0) + math.degrees(k * (lu / abs(g.L) + abs(g.dlog_dw.imag) * wu))
        )
    for i, j in pairs:
        c = r.gain_crossovers[i]  # type: ignore[attr-defined]
        rec.check(
            f"phase_margin_deg at {want[j]:.9g} rad/s", c.phase_margin_deg, pm_ref[j], pm_tol[j]
        )

    # phase crossovers (-180 degrees)
    pwant = [p[0] for p in lr.phase_crossovers]
    ptol = [
        (RTOL * p[0] if math.isfinite(p[0]) else 0.0) + k * _unc(transform, p[2], p[3])
        for p in lr.phase_crossovers
    ]
    pgot = [c.frequency_rad_s for c in r.phase_crossovers]  # type: ignore[attr-defined]
    ppairs = _match(rec, "phase crossover frequency", pgot, pwant, ptol)
    for i, j in ppairs:
        c = r.phase_crossovers[i]  # type: ignore[attr-defined]
        p = lr.phase_crossovers[j]
        rec.check(
            f"gain at phase crossover {pwant[j]:.9g} rad/s",
            c.gain,
            p[1],
            RTOL * p[1] + k * _unc(transform, p[4], p[5]),
        )

    # headline margins
    if lr.phase_crossovers:
        worst = min(lr.phase_crossovers, key=lambda p: abs(math.log(1.0 / p[1])))
        gm_ref, gm_tol = 1.0 / worst[1], (RTOL * worst[1] + k * _unc(transform, worst[4], worst[5]))
        gm_tol = gm_tol / worst[1] ** 2
        # the worst may be ambiguous between crossovers of nearly equal |log gm|
        alts = [
            1.0 / p[1]
            for p in lr.phase_crossovers
            if abs(abs(math.log(1.0 / p[1])) - abs(math.log(gm_ref))) <= 2 * gm_tol / gm_ref
        ]
        if not any(_close(r.gain_margin, a, gm_tol) for a in alts):  # type: ignore[attr-defined]
            rec.fail("gain_margin", r.gain_margin, gm_ref, gm_tol)  # type: ignore[attr-defined]
    elif not math.isinf(r.gain_margin):  # type: ignore[attr-defined]
        rec.fail("gain_margin", r.gain_margin, math.inf, 0.0, "no phase crossover")  # type: ignore[attr-defined]
    if lr.gain_crossovers:
        jw = min(range(len(pm_ref)), key=lambda j: abs(pm_ref[j]))
        alts = [
            pm_ref[j]
            for j in range(len(pm_ref))
            if abs(abs(pm_ref[j]) - abs(pm_ref[jw])) <= 2 * pm_tol[jw]
        ]
        if not any(_close(r.phase_margin_deg, a, pm_tol[jw]) for a in alts):  # type: ignore[attr-defined]
            rec.fail("phase_margin_deg", r.phase_margin_deg, pm_ref[jw], pm_tol[jw])  # type: ignore[attr-defined]
        dms = [
            (math.radians(pm % 360.0) / g.frequency, pm_tol[j] / g.frequency + 0.0)
            for j, (g, pm) in enumerate(zip(lr.gain_crossovers, pm_ref, strict=True))
        ]
        dm_ref, dm_tol = min(dms, key=lambda t: t[0])
        dm_tol = RTOL * dm_ref + math.radians(dm_tol)
        if not _close(r.delay_margin_s, dm_ref, dm_tol):  # type: ignore[attr-defined]
            rec.fail("delay_margin_s", r.delay_margin_s, dm_ref, dm_tol)  # type: ignore[attr-defined]
    elif not math.isinf(r.phase_margin_deg):  # type: ignore[attr-defined]
        rec.fail("phase_margin_deg", r.phase_margin_deg, math.inf, 0.0, "no gain crossover")  # type: ignore[attr-defined]

    # stability margin min |1 + L| and where it is attained
    sm = lr.stability_margin
    sm_tol = tolerance(sm.value, _unc(transform, sm.unc_c, sm.unc_n), n)
    rec.check("stability_margin", r.stability_margin, sm.value, sm_tol)  # type: ignore[attr-defined]
    ws = r.sm_frequency_rad_s  # type: ignore[attr-defined]
    if math.isnan(ws) or ws < 0 or ws > _wmax(sys0):
        rec.fail("sm_frequency_rad_s", ws, "a frequency")
    else:
        at = _value_at(sys0, ref.frequency_function("sm"), ws)
        if at < sm.value - sm_tol - tolerance(at, _unc_at(sys0, ws, transform), n):
            rec.fail(
                "reference",
                at,
                sm.value,
                note=_MISSED,
            )
        if not _close(at, sm.value, sm_tol + tolerance(at, _unc_at(sys0, ws, transform), n)):
            rec.fail("|1 + L| at sm_frequency_rad_s", at, sm.value, sm_tol, "not attained there")

    # closed-loop stability
    if lr.closed_loop_stable is None:
        rec.out.notes.append(f"{sys.name}: closed-loop stability not decidable in float64")
    elif r.closed_loop_stable != lr.closed_loop_stable:  # type: ignore[attr-defined]
        rec.fail("closed_loop_stable", r.closed_loop_stable, lr.closed_loop_stable)  # type: ignore[attr-defined]
    return rec.out


def check_disk(sys0: System, transform: str, skew: float = 0.0) -> Outcome:
    """``disk_margin``: alpha (0 for an unstable closed loop), alpha <= 2 at skew 0 for a
    strictly proper continuous loop, and that the reported frequency attains it."""
    sys = ref.transformed(sys0, transform)
    rec = _Recorder(f"disk_margin(skew={skew:g})", sys)
    t = time.perf_counter()
    r = _call(rec, lambda: na.disk_margin(lti(sys), skew))
    rec.out.seconds = time.perf_counter() - t
    if r is None:
        return rec.out
    e = ref.disk_reference(sys0, skew)
    if math.isnan(e.value):
        rec.out.notes.append(f"{sys.name}: closed-loop stability not decidable in float64")
        return rec.out
    a = r.alpha  # type: ignore[attr-defined]
    if skew == 0.0 and sys0.dt is None and not np.any(sys0.D) and a > 2.0 * (1 + 4 * EPS):
        rec.fail("alpha", a, "<= 2", 0.0, "impossible at skew 0 for a strictly proper loop")
    if e.value == 0.0:
        if a != 0.0:
            rec.fail("alpha", a, 0.0, 0.0, "the closed loop is unstable")
        return rec.out
    tol = tolerance(e.value, _unc(transform, e.unc_c, e.unc_n), sys0.n)
    rec.check("alpha", a, e.value, tol)
    w = r.frequency_rad_s  # type: ignore[attr-defined]
    if math.isnan(w) or w < 0 or w > _wmax(sys0):
        rec.fail("frequency_rad_s", w, "a frequency")
    elif math.isfinite(e.value):
        v = _value_at(sys0, ref.frequency_function("disk", skew), w)
        at = 1.0 / v if v > 0 else math.inf
        if at < e.value - tol - tolerance(at, _unc_at(sys0, w, transform) * at * at, sys0.n):
            rec.fail(
                "reference",
                at,
                e.value,
                note=_MISSED,
            )
        if not _close(
            at, e.value, tol + tolerance(at, _unc_at(sys0, w, transform) * at * at, sys0.n)
        ):
            rec.fail("alpha at frequency_rad_s", at, e.value, tol, "not attained there")
    return rec.out


# -- passivity --------------------------------------------------------------------------------


def _passive_truth(nu: float, unc_floor: float) -> str:
    """``"passive"`` or ``"nonpassive"`` when the sign of nu is decided by the float64 data
    (|nu| above 10 times the rounding floor at its frequency), else ``"boundary"``."""
    if abs(nu) <= 10.0 * unc_floor:
        return "boundary"
    return "passive" if nu > 0 else "nonpassive"


def check_passivity(sys0: System, transform: str, *, verdict_function: bool = False) -> Outcome:
    """``passivity_indices`` (and ``is_passive`` with ``verdict_function``): the frequency-
    domain nu (strict), the LMI nu (on the safe side, and within 1e-6 of max(|nu|,
    ||G||inf)), rho for SISO systems (never above the reference; for a reference rho >= 0,
    where the frequency-domain value is the index, within 1e-6 of max(|rho|,
    1/||G||inf)), and the verdict: True never for a system with nu < 0, False never for
    one with nu > 0 (signs decided by the data: |nu| above ten times its rounding floor);
    at the boundary (nu = 0 to rounding: port-damped chains, positive-real systems with
    D = 0 or singular), True, or False with a frequency where lambda_min(He G) < 0 holds
    in 40 digits; None only with a message."""
    sys = ref.transformed(sys0, transform)
    rec = _Recorder("is_passive" if verdict_function else "passivity_indices", sys)
    t = time.perf_counter()
    G = lti(sys)
    r = _call(rec, lambda: na.passivity_indices(G))
    v = _call(rec, lambda: na.is_passive(G)) if verdict_function else None
    rec.out.seconds = time.perf_counter() - t
    if r is None:
        return rec.out
    n = sys0.n
    k = FLOOR * max(n, 1) * EPS
    e = ref.nu_reference(sys0)
    nu_ref, nu_unc = e.value, _unc(transform, e.unc_c, e.unc_n)
    if "nu" in sys0.exact:
        nu_ref = sys0.exact["nu"]
    hinf = sys0.exact.get("hinf") or ref.hinf_reference(sys0).value
    wn = r.nu_frequency_rad_s  # type: ignore[attr-defined]
    nu_unc = max(nu_unc, _unc_bal_at(sys0, e.frequency))
    if not math.isnan(wn) and 0.0 <= wn <= _wmax(sys0):
        # nanoctl's value is computed at its own frequency (and in its own coordinates):
        # the rounding there counts too, at the balanced realisation's norms (an exact
        # structural zero of G, e.g. a grounded chain at DC, is not kept by a Schur form)
        nu_unc = max(nu_unc, _unc_at(sys0, wn, transform), _unc_bal_at(sys0, wn))
    nu_floor = k * nu_unc
    nu_tol = RTOL * abs(nu_ref) + nu_floor
    truth = _passive_truth(nu_ref, nu_floor)

    if not verdict_function:
        fd = r.frequency_domain_nu  # type: ignore[attr-defined]
        if not math.isnan(wn) and 0.0 <= wn <= _wmax(sys0):
            at = _value_at(sys0, ref.frequency_function("nu"), wn)
            if at < nu_ref - nu_tol - k * _unc_at(sys0, wn, transform):
                rec.fail(
                    "reference",
                    at,
                    nu_ref,
                    note=_MISSED,
                )
        rec.check("frequency_domain_nu", fd, nu_ref, nu_tol)
        nu = r.input_feedforward  # type: ignore[attr-defined]
        if math.isnan(nu):
            rec.fail(
                "input_feedforward",
                nu,
                nu_ref,
                nu_tol,
                f"undetermined ({r.input_feedforward_status.value}): {r.message[:160]}",  # type: ignore[attr-defined]
            )
        else:
            if nu > nu_ref + nu_floor + 1e-12 * abs(nu_ref):
                rec.fail("input_feedforward", nu, nu_ref, nu_floor, "above the true nu (unsafe)")
            rec.check(
                "input_feedforward",
                nu,
                nu_ref,
                RTOL * max(abs(nu_ref), hinf) + nu_floor,
                "LMI index, 1e-6 of max(|nu|, ||G||inf)",
            )
        if sys0.siso:
            er = ref.rho_reference(sys0)
            rho_ref, rho_unc = er.value, _unc(transform, er.unc_c, er.unc_n)
            if "rho" in sys0.exact:
                rho_ref = sys0.exact["rho"]
            rho = r.output_feedback  # type: ignore[attr-defined]
            rho_floor = k * rho_unc
            if math.isinf(rho_ref) and rho_ref < 0:
                if not (math.isinf(rho) and rho < 0):
                    rec.fail("output_feedback", rho, rho_ref, 0.0, "no finite rho exists")
            elif math.isnan(rho) and not er.decided:
                rec.out.notes.append(
                    f"{sys.name}: rho undetermined ({r.message[:80]}), and not decided by the "  # type: ignore[attr-defined]
                    "float64 data either (G = 0 to rounding at an end)"
                )
            elif math.isnan(rho):
                rec.fail(
                    "output_feedback",
                    rho,
                    rho_ref,
                    math.nan,
                    f"undetermined ({r.output_feedback_status.value}): {r.message[:160]}",  # type: ignore[attr-defined]
                )
            else:
                if rho > rho_ref + rho_floor + 1e-12 * abs(rho_ref):
                    rec.fail(
                        "output_feedback",
                        rho,
                        rho_ref,
                        rho_floor + 1e-12 * abs(rho_ref),
                        "above the true rho (unsafe)",
                    )
                if not er.decided:
                    rec.out.notes.append(
                        f"{sys.name}: rho not decided by the float64 data (G = 0 to rounding at "
                        f"an end); nanoctl {rho:.6g}, ideal {rho_ref:.6g}: only the safe side "
                        "is checked"
                    )
                elif rho_ref >= 0.0:
                    # for rho >= 0 the frequency-domain value is the index (the supply
                    # u'y - rho y'y after the input stops is <= 0); below 0 it is only an
                    # upper bound (the storage must stay >= 0), and -inf is possible
                    rec.check(
                        "output_feedback",
                        rho,
                        rho_ref,
                        RTOL * max(abs(rho_ref), 1.0 / hinf) + rho_floor,
                        "1e-6 of max(|rho|, 1/||G||inf)",
                    )
    verdicts = [("PassivityIndices.is_passive", r.is_passive)]  # type: ignore[attr-defined]
    if verdict_function:
        verdicts = [("is_passive()", v)]
    for label, ver in verdicts:
        if ver is None:
            if not r.message:  # type: ignore[attr-defined]
                rec.fail(label, None, truth, note="None without a reason message")
            else:
                rec.out.notes.append(f"{sys.name}: {label} None: {r.message[:120]}")  # type: ignore[attr-defined]
        elif truth == "passive" and ver is False:
            rec.fail(label, ver, truth, note=f"passive system (nu = {nu_ref:.6g})")
        elif truth == "nonpassive" and ver is True:
            rec.fail(label, ver, truth, note=f"not passive (nu = {nu_ref:.6g})")
        elif truth == "boundary" and ver is False and not _witness(sys0, r):
            rec.fail(
                label,
                ver,
                truth,
                note=f"nu = {nu_ref:.6g} at the boundary: False needs a frequency where "
                "lambda_min(He G) < 0 in 40 digits (frequency_domain_nu, nu_frequency_rad_s)",
            )
    return rec.out


def _witness(sys0: System, r: object) -> bool:
    """Whether the result carries a frequency where lambda_min(He G) < 0 holds on the data
    (40 digits)."""
    fd, wn = r.frequency_domain_nu, r.nu_frequency_rad_s  # type: ignore[attr-defined]
    if not (fd < 0) or math.isnan(wn) or not (0.0 <= wn <= _wmax(sys0)):
        return False
    try:
        return _value_at(sys0, ref.frequency_function("nu"), wn) < 0.0
    except Exception:  # a pole at the witness frequency is no witness
        return False


# -- the suites -------------------------------------------------------------------------------

SI_FAMILIES = ("si_chain", "damped_mass", "d_chain")


def transforms_for(family: str) -> tuple[str, ...]:
    """The state transformations a family is checked under (no orthogonal change of
    coordinates for SI-scaled data: rounding at the norm of a 1e24 matrix destroys the
    small entries, that is not a property of the system)."""
    return ("orig", "diag") if family in SI_FAMILIES else ref.TRANSFORMS


@dataclass(frozen=True)
class Suite:
    """A checked function with its families and seeds (default run, slow run)."""

    check: Callable[[System, str], Outcome]
    families: dict[str, tuple[int, int]]


SUITES: dict[str, Suite] = {
    "hinf_norm": Suite(
        check_hinf,
        {
            "c_siso": (30, 150),
            "d_siso": (25, 120),
            "c_mimo": (12, 60),
            "d_mimo": (10, 50),
            "pr_rj": (9, 45),
            "pr_sum": (10, 50),
            "si_chain": (24, 120),
            "damped_mass": (8, 40),
            "d_chain": (10, 50),
        },
    ),
    "h2_norm": Suite(
        check_h2,
        {
            "c_siso": (30, 150),
            "d_siso": (25, 120),
            "c_mimo": (12, 60),
            "d_mimo": (10, 50),
            "si_chain": (24, 120),
            "damped_mass": (8, 40),
            "d_chain": (10, 50),
        },
    ),
    "margins": Suite(
        check_margins, {"c_loop": (36, 180), "c_loop_int": (24, 120), "d_loop": (30, 150)}
    ),
    "disk_margin": Suite(
        check_disk, {"c_loop": (36, 180), "c_loop_int": (24, 120), "d_loop": (30, 150)}
    ),
    "passivity_indices": Suite(
        check_passivity,
        {
            "pr_rj": (15, 60),
            "pr_sum": (20, 100),
            "pr_disc": (10, 50),
            "si_chain": (12, 60),
            "damped_mass": (8, 40),
            "c_siso": (8, 40),
        },
    ),
    "is_passive": Suite(
        lambda s, t: check_passivity(s, t, verdict_function=True),
        {
            "pr_rj": (15, 60),
            "pr_sum": (20, 100),
            "pr_disc": (10, 50),
            "si_chain": (12, 60),
            "damped_mass": (8, 40),
            "c_siso": (8, 40),
        },
    ),
}


def cases(function: str, *, slow: bool) -> list[tuple[str, int, str, bool]]:
    """(family, seed, transform, is_slow) of a suite; ``slow`` includes the slow seeds.
    ``is_passive`` is checked on the original data only (the same computation as
    ``passivity_indices``, which covers the transformations)."""
    out = []
    for fam, (n_default, n_slow) in SUITES[function].families.items():
        trs = ("orig",) if function == "is_passive" else transforms_for(fam)
        for seed in range(n_slow if slow else n_default):
            for tr in trs:
                out.append((fam, seed, tr, seed >= n_default))
    return out


def run(function: str, family: str, seed: int, transform: str) -> Outcome:
    """One check; an error of the reference itself is reported as a failure too."""
    sys0 = ref.generate(family, seed)
    try:
        return SUITES[function].check(sys0, transform)
    except Exception as e:  # the reference failed: reported, never hidden
        out = Outcome()
        out.failures.append(
            Failure(
                function, f"{sys0.name}-{transform}", "reference", f"{type(e).__name__}: {e}", ""
            )
        )
        return out


def as_records(failures: list[Failure], family: str, seed: int, transform: str) -> list[dict]:
    """JSON-ready dicts of failures with the family, seed and transform."""
    return [dict(asdict(f), family=family, seed=seed, transform=transform) for f in failures]
