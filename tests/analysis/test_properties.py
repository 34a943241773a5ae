"""Property tests of nanoctl.analysis on generated systems, against independent references.

The systems (``tests/analysis/_reference.py``, plain numpy seeds) are the families of issue
16: continuous and zero-order-hold sampled SISO systems and loops of order 1-12 with damping
down to 1e-4, integrators, right-half-plane zeros, D != 0; 2x2 and 3x3 (and 2x3, 3x2) MIMO;
positive-real systems by construction (A = -(R + J), C = B'; sums of positive-real terms
with nu = d exactly; discrete ones with storage x'x); SI mass-spring chains force ->
velocity damped only at the port (||G||inf = 1/b0, rho = b0 exactly), their zero-order-hold
sampled versions, and damped masses.
Each is checked as generated, under a diagonal state scaling with factors 10**U(-9, 9) and
under a random orthogonal change of coordinates (neither changes the transfer function), on
the public API, against references computed without nanoctl (40-digit mpmath polish of
dense float64 grids, refined Lyapunov solutions, exact formulas): see
``tests/analysis/_propcheck.py`` for every assertion and its tolerance (1e-6 relative plus
what the float64 rounding of the data implies; ``NANOCTL_PROPS_STRICT=1``: 1e-6 flat).

The default run checks about 250 generated systems (some 1560 test items with the
transformations, about 1.5 minutes on one core); ``NANOCTL_PROPS_FULL=1`` adds about four
times as many, marked ``slow``. The issue's reproducers are the named tests at the end.
"""

from __future__ import annotations

import dataclasses
import math
import os

import control
import numpy as np
import pytest

import nanoctl.analysis as na
from tests.analysis import _propcheck as P
from tests.analysis import _reference as R

FULL = bool(os.environ.get("NANOCTL_PROPS_FULL"))
"""``NANOCTL_PROPS_FULL=1``: also the slow seeds (about four times as many systems, marked
``slow``); without it they are not collected (``benchmarks/analysis.py --sections
generated`` runs them too, with the speed comparison)."""


def _params(function: str) -> list[object]:
    return [
        pytest.param(
            fam,
            seed,
            tr,
            id=f"{fam}-{seed}-{tr}",
            marks=[pytest.mark.slow] if slow else [],
        )
        for fam, seed, tr, slow in P.cases(function, slow=FULL)
    ]


def _assert_ok(out: P.Outcome) -> None:
    assert not out.failures, "\n".join(str(f) for f in out.failures)


@pytest.mark.parametrize(("family", "seed", "transform"), _params("hinf_norm"))
def test_hinf_norm(family: str, seed: int, transform: str) -> None:
    """hinf_norm equals the reference (exact 1/b0, 1/b for the SI families) and is attained
    at the reported frequency, in every coordinates."""
    _assert_ok(P.run("hinf_norm", family, seed, transform))


@pytest.mark.parametrize(("family", "seed", "transform"), _params("h2_norm"))
def test_h2_norm(family: str, seed: int, transform: str) -> None:
    """h2_norm equals the refined Lyapunov reference (exact 1/sqrt(2 m1 b0) for the SI
    families; inf for a continuous system with D != 0)."""
    _assert_ok(P.run("h2_norm", family, seed, transform))


@pytest.mark.parametrize(("family", "seed", "transform"), _params("margins"))
def test_margins(family: str, seed: int, transform: str) -> None:
    """margins finds every gain and phase crossover (count and frequencies), with the
    reference phase margins, gains, headline margins, stability margin (attained at its
    frequency) and closed-loop stability."""
    _assert_ok(P.run("margins", family, seed, transform))


@pytest.mark.parametrize(("family", "seed", "transform"), _params("disk_margin"))
def test_disk_margin(family: str, seed: int, transform: str) -> None:
    """disk_margin at skew 0: alpha = 1 / max |S - 1/2| (0 for an unstable closed loop),
    <= 2 for strictly proper continuous loops, attained at its frequency."""
    _assert_ok(P.run("disk_margin", family, seed, transform))


@pytest.mark.parametrize("skew", [-1.0, -0.5, 0.5, 1.0])
@pytest.mark.parametrize(
    ("family", "seed"), [("c_loop", s) for s in range(6)] + [("d_loop", s) for s in range(6)]
)
def test_disk_margin_skewed(family: str, seed: int, skew: float) -> None:
    """disk_margin with skew: alpha = 1 / ||S + (skew - 1)/2||inf (skew 1: the stability
    margin)."""
    _assert_ok(P.check_disk(R.generate(family, seed), "orig", skew))


@pytest.mark.parametrize(("family", "seed", "transform"), _params("passivity_indices"))
def test_passivity_indices(family: str, seed: int, transform: str) -> None:
    """passivity_indices: frequency-domain nu equal to the reference, LMI nu and rho on the
    safe side of it and close, verdict never contradicting the truth (None only with a
    message)."""
    _assert_ok(P.run("passivity_indices", family, seed, transform))


@pytest.mark.parametrize(("family", "seed", "transform"), _params("is_passive"))
def test_is_passive(family: str, seed: int, transform: str) -> None:
    """is_passive: True only for passive systems, False only for non-passive ones."""
    _assert_ok(P.run("is_passive", family, seed, transform))


# -- the references themselves, on exact cases -------------------------------------------


def _ss(name: str, A: list, B: list, C: list, D: list, dt: float | None = None) -> R.System:
    return R.System(name, "exact", 0, *(np.array(X, dtype=float) for X in (A, B, C, D)), dt)


@pytest.mark.parametrize("zeta", [0.5, 1e-2, 1e-4])
def test_reference_resonance(zeta: float) -> None:
    """The references on wn^2 / (s^2 + 2 zeta wn s + wn^2): peak 1 / (2 zeta sqrt(1 -
    zeta^2)) at wn sqrt(1 - 2 zeta^2), H2 = sqrt(wn / (4 zeta))."""
    wn = 7.0
    s = _ss(
        f"exact-res-{zeta}", [[0, 1], [-(wn**2), -2 * zeta * wn]], [[0], [wn**2]], [[1, 0]], [[0]]
    )
    h = R.hinf_reference(s)
    assert h.value == pytest.approx(1 / (2 * zeta * math.sqrt(1 - zeta**2)), rel=1e-14)
    assert h.frequency == pytest.approx(wn * math.sqrt(1 - 2 * zeta**2), rel=1e-9)
    assert R.h2_reference(s)[0] == pytest.approx(math.sqrt(wn / (4 * zeta)), rel=1e-14)


def test_reference_first_order() -> None:
    """1 / (s + 1): ||G||inf = 1 at DC, H2 = sqrt(1/2), nu = 0 (at inf), rho = 1; the loop
    25 / (s^3 + 10 s^2 + 10 s + 10): GM 3.6 at sqrt(10) rad/s (MATLAB allmargin)."""
    s = _ss("exact-first", [[-1]], [[1]], [[1]], [[0]])
    assert R.hinf_reference(s).value == pytest.approx(1.0, rel=1e-15)
    assert R.h2_reference(s)[0] == pytest.approx(math.sqrt(0.5), rel=1e-15)
    assert abs(R.nu_reference(s).value) < 1e-30
    assert R.rho_reference(s).value == pytest.approx(1.0, rel=1e-12)
    lr = R.loop_reference(R.from_tf("exact-allmargin", [25.0], [1, 10, 10, 10]))
    ((w, gain, *_),) = lr.phase_crossovers
    assert w == pytest.approx(math.sqrt(10), rel=1e-14) and 1 / gain == pytest.approx(
        3.6, rel=1e-14
    )


@pytest.mark.parametrize("seed", range(6))
def test_reference_chain_exact(seed: int) -> None:
    """The grid-and-polish references reproduce the exact values of the port-damped chains
    (|G| <= 1 / |b0 + j X(w)| <= 1/b0, equal where the lossless reactance X vanishes;
    Re(1/G) = b0; all energy 1/(2 m1) of an impulse dissipated in b0)."""
    s = R.generate("si_chain", seed)
    assert R.hinf_reference(s).value == pytest.approx(s.exact["hinf"], rel=1e-12)
    assert R.rho_reference(s).value == pytest.approx(s.exact["rho"], rel=1e-12)
    assert R.h2_reference(s)[0] == pytest.approx(s.exact["h2"], rel=1e-12)
    assert abs(R.nu_reference(s).value) <= 1e-12 * s.exact["hinf"]


def test_checks_can_fail(monkeypatch: pytest.MonkeyPatch) -> None:
    """The checks detect a relative error of 1e-5 in a norm, a missed crossing and a wrong
    passivity verdict (a test that cannot fail proves nothing)."""
    s = R.generate("c_siso", 0)
    real = na.hinf_norm
    monkeypatch.setattr(
        na,
        "hinf_norm",
        lambda G, **k: na.HinfNorm(real(G).value * (1 + 1e-5), real(G).peak_frequency_rad_s),
    )
    assert P.check_hinf(s, "orig").failures
    monkeypatch.undo()
    loop = next(
        R.generate("c_loop", k)
        for k in range(50)
        if R.loop_reference(R.generate("c_loop", k)).gain_crossovers
    )
    real_m = na.margins
    monkeypatch.setattr(
        na,
        "margins",
        lambda L: dataclasses.replace(real_m(L), gain_crossovers=real_m(L).gain_crossovers[1:]),
    )
    assert any("missed" in f.quantity for f in P.check_margins(loop, "orig").failures)
    monkeypatch.undo()
    real_p = na.passivity_indices
    monkeypatch.setattr(
        na, "passivity_indices", lambda G, **k: dataclasses.replace(real_p(G), is_passive=True)
    )
    nonpassive = R.generate("pr_sum", 2)  # d < 0: nu = d exactly
    assert nonpassive.exact["nu"] < 0
    assert any("not passive" in f.note for f in P.check_passivity(nonpassive, "orig").failures)


# -- the reproducers of issue 16 ----------------------------------------------------------


def test_reproducer_1_si_two_mass_hinf() -> None:
    """G1, SI two-mass chain force -> velocity damped only at the port: ||G||inf = 1/b0 =
    7230342124.7389 exactly (b0 = -A[2, 2] / B[2])."""
    s = R.reproducer("G1")
    exact = s.exact["hinf"]
    assert exact == pytest.approx(7230342124.7, abs=0.05)  # the value
    h = na.hinf_norm(P.lti(s))
    assert h.value == pytest.approx(exact, rel=1e-6)
    _assert_ok(P.check_hinf(s, "orig"))
    _assert_ok(P.check_hinf(s, "diag"))


def test_reproducer_1_si_two_mass_passivity() -> None:
    """G1: rho = b0 exactly (never above), nu = 0, passive."""
    _assert_ok(P.check_passivity(R.reproducer("G1"), "orig"))
    _assert_ok(P.check_passivity(R.reproducer("G1"), "orig", verdict_function=True))


def test_reproducer_2_scaled_loop() -> None:
    """L2, scaled 3-state loop: gain crossovers at 0.3 and 3.32771184497 rad/s (|L| = 1 there,
    40 digits), stability margin 1, disk alpha 2 (both at w = inf)."""
    s = R.reproducer("L2")
    lr = R.loop_reference(s)
    assert [g.frequency for g in lr.gain_crossovers] == pytest.approx(
        [0.3, 3.32771184497], rel=1e-11
    )
    m = na.margins(P.lti(s))
    assert [c.frequency_rad_s for c in m.gain_crossovers] == pytest.approx(
        [0.3, 3.32771184497], rel=1e-6
    )
    assert m.stability_margin == pytest.approx(1.0, rel=1e-6)
    assert na.disk_margin(P.lti(s), 0.0).alpha == pytest.approx(2.0, rel=1e-6)
    _assert_ok(P.check_margins(s, "orig"))
    _assert_ok(P.check_disk(s, "orig"))


_L3_NUM = [-0.006156350726171697, 0.012312296096072962, -0.006155945372013644]
_L3_DEN = [1.0, -2.999923212466678, 2.999847319154197, -0.9999241066200455]
_L3_DT = 0.009107641447732432
# python-control's realisation of the transfer function when slycot is installed (TD04AD),
# the one the numbers are exact for: kept as data, since without slycot
# python-control realises the same coefficients differently, and at poles 2e-7 inside the
# unit circle one rounding of a coefficient moves the crossings by ~5e-6
_L3_SS = (
    [
        [2.999923212466677, 2.999847319154196, 0.999924106620047],
        [-1.0000000000000004, 6.303205841633105e-16, -2.225122654548769e-16],
        [0.0, -0.999999999999999, 3.3306690738754696e-16],
    ],
    [[1.0], [0.0], [0.0]],
    [[-0.006156350726171695, -0.012312296096072952, -0.006155945372013654]],
    [[0.0]],
)


def _l3() -> tuple[control.StateSpace, R.System]:
    A, B, C, D = (np.array(X, dtype=float) for X in _L3_SS)
    L3 = control.ss(A, B, C, D, _L3_DT)
    return L3, R.System("reproducer-L3-ss", "reproducer", 3, A, B, C, D, _L3_DT)


def test_reproducer_3_sampled_loop() -> None:
    """L3, sampled third-order loop: gain crossovers at 0.0161735739 rad/s (PM 92.69 deg) and
    0.6915290 rad/s, -180 degree crossings at w = 0 (|L| = 0.0313) and at 0.103822921 rad/s
    (L = -14361.5), closed loop unstable. The values are those of the realisation in _L3_SS
    (40 digits); the transfer function's own coefficients give 0.0161734951 rad/s and
    |L| = 14298.2, checked on whatever realisation python-control makes of them below."""
    L3, s = _l3()
    lr = R.loop_reference(s)
    assert [g.frequency for g in lr.gain_crossovers] == pytest.approx(
        [0.0161735739, 0.691529], rel=1e-6
    )
    pm = 180 + math.degrees(math.atan2(lr.gain_crossovers[0].L.imag, lr.gain_crossovers[0].L.real))
    assert pm == pytest.approx(92.69, abs=0.005)
    assert [p[0] for p in lr.phase_crossovers] == pytest.approx([0.0, 0.103822921], rel=1e-8)
    assert lr.phase_crossovers[1][1] == pytest.approx(14361.5, rel=1e-5)
    assert lr.closed_loop_stable is False
    m = na.margins(L3)
    assert len(m.gain_crossovers) == 2
    assert len(m.phase_crossovers) == 2
    _assert_ok(P.check_margins(s, "orig"))
    # the transfer function as given, realised by this python-control (with or without
    # slycot): every crossing against its own reference
    S = control.ss(control.tf(_L3_NUM, _L3_DEN, _L3_DT))
    A, B, C, D = (np.array(X, dtype=float) for X in (S.A, S.B, S.C, S.D))
    _assert_ok(
        P.check_margins(R.System("reproducer-L3-tf", "reproducer", 3, A, B, C, D, _L3_DT), "orig")
    )


def test_reproducer_4_free_two_mass_passive() -> None:
    """G4, free two-mass chain force -> velocity (a double eigenvalue at 0): passive, rho = 0
    and nu = 0 (at DC); not refused as unstable."""
    s = R.reproducer("G4")
    G = P.lti(s)
    assert na.is_passive(G) is True
    r = na.passivity_indices(G)
    assert r.is_passive is True
    b = 1.0  # the damper: the scale of Re Z, and of Re G near the resonance
    assert r.output_feedback <= 1e-12 * b
    assert r.output_feedback == pytest.approx(0.0, abs=1e-6 * b)
    assert r.input_feedforward == pytest.approx(0.0, abs=1e-6 / b)


def test_reproducer_5_nu_minus_1e8() -> None:
    """G5 = 1/(s + 1) - 1e-8: nu = -1e-8 exactly (Re G -> D = -1e-8 as w -> inf), not
    passive."""
    G5 = control.tf([1], [1, 1]) + control.tf([-1e-8], [1])
    assert na.is_passive(G5) is False
    r = na.passivity_indices(G5)
    assert r.is_passive is False
    assert r.frequency_domain_nu == pytest.approx(-1e-8, rel=1e-6)
    assert r.input_feedforward == pytest.approx(-1e-8, rel=1e-6)
