"""Tests of nanoctl.analysis.margins: MATLAB / python-control reference cases, every crossing
checked by definition, the delay margin as a destabilising delay, lightly damped and 1 MHz
sampled loops against dense-grid references, MIMO loop-at-a-time, bad input."""

import control
import numpy as np
import pytest
from scipy.optimize import brentq

from nanoctl.analysis import loop_margins, margins
from nanoctl.errors import NanoctlValueError

from ._systems import K_CANTILEVER, M_CANTILEVER, build, dense_grid, load, response

CASES = load("margins")["cases"]
FIELDS = [
    "gain_margin",
    "gain_margin_db",
    "phase_margin_deg",
    "delay_margin_s",
    "gm_frequency_rad_s",
    "pm_frequency_rad_s",
    "stability_margin",
    "sm_frequency_rad_s",
]
NULL_FREQ = {"gain_margin": "gm_frequency_rad_s", "phase_margin_deg": "pm_frequency_rad_s"}


def _L(G, w):
    return response(G, np.atleast_1d(w))[:, 0, 0]


@pytest.mark.parametrize("case", CASES, ids=[c["name"] for c in CASES])
def test_reference_cases(case):
    G = build(case["system"])
    M = margins(G)
    for f in FIELDS:
        if f not in case:
            continue
        got = getattr(M, f)
        if case[f] is None:
            assert got == np.inf and np.isnan(getattr(M, NULL_FREQ[f]))
            continue
        if "rtol" in case:
            np.testing.assert_allclose(got, case[f], rtol=case["rtol"], err_msg=f)
        else:
            np.testing.assert_allclose(got, case[f], atol=case[f + "_atol"], err_msg=f)
    if "all_phase_margins_deg" in case:
        np.testing.assert_allclose(
            [c.phase_margin_deg for c in M.gain_crossovers],
            case["all_phase_margins_deg"],
            atol=1.5e-2,
        )
        np.testing.assert_allclose(
            [c.frequency_rad_s for c in M.gain_crossovers],
            case["all_gain_crossover_rad_s"],
            atol=case["all_gain_crossover_rad_s_atol"],
        )
    if "closed_loop_stable" in case:
        assert M.closed_loop_stable is case["closed_loop_stable"]
    if "exact" in case:
        ex = case["exact"]
        for f in FIELDS:
            if f in ex:
                np.testing.assert_allclose(getattr(M, f), ex[f], rtol=ex["rtol"], err_msg=f)
        if "all_phase_margins_deg" in ex:
            np.testing.assert_allclose(
                [c.phase_margin_deg for c in M.gain_crossovers],
                ex["all_phase_margins_deg"],
                rtol=ex["rtol"],
            )
            np.testing.assert_allclose(
                [c.frequency_rad_s for c in M.gain_crossovers],
                ex["all_gain_crossover_rad_s"],
                rtol=ex["rtol"],
            )
    _check_definitions(G, M)


def _check_definitions(G, M):
    """Every reported crossing satisfies its definition (independent evaluation)."""
    for c in M.gain_crossovers:
        Lw = _L(G, c.frequency_rad_s)[0]
        # discrete transfer functions with poles clustered near z = 1 are evaluated only to
        # ~1e-7 in floating point (measured on the gh-523 b case: |L| - 1 = +1.2e-8 in
        # floats and -8.1e-8 in 60-digit arithmetic on the same coefficients, at our
        # crossover, which is 3.8e-8 from the exact one)
        assert abs(abs(Lw) - 1.0) <= (1e-8 if not G.dt else 2e-7)
        # 1e-6 deg: discrete transfer functions with clustered poles are evaluated to ~1e-9
        assert c.phase_deg == pytest.approx(np.degrees(np.angle(Lw)), abs=1e-6)
        pm = (c.phase_deg + 360.0) % 360.0 - 180.0  # 180 + phase wrapped to [-180, 180)
        assert c.phase_margin_deg == pytest.approx(pm if pm != -180.0 else 180.0, abs=1e-9)
    for c in M.phase_crossovers:
        if np.isfinite(c.frequency_rad_s) and c.frequency_rad_s > 0:
            Lw = _L(G, c.frequency_rad_s)[0]
            assert abs(Lw.imag) <= 1e-8 * abs(Lw) and Lw.real < 0
            assert c.gain == pytest.approx(abs(Lw), rel=1e-8)


def test_delay_margin_puts_a_closed_loop_pole_on_the_axis():
    # MATLAB allmargin example: with the delay margin as an exact delay, 1 + L e^{-s tau}
    # vanishes at j w_c; with a 12th-order Pade delay, the loop is stable just below and
    # unstable just above the delay margin
    L = control.tf(25.0, [1.0, 10.0, 10.0, 10.0])
    M = margins(L)
    tau, wc = M.delay_margin_s, M.pm_frequency_rad_s
    assert abs(1.0 + _L(L, wc)[0] * np.exp(-1j * wc * tau)) < 1e-10
    for factor, stable in ((0.98, True), (1.02, False)):
        num, den = control.pade(tau * factor, 12)
        cl = control.feedback(L * control.tf(num, den), 1)
        assert bool(np.all(np.real(control.poles(cl)) < 0)) is stable


def test_discrete_delay_margin_in_samples():
    case = next(c for c in CASES if c["name"].startswith("MATLAB margin example (discrete"))
    M = margins(build(case["system"]))
    assert M.delay_margin_samples == pytest.approx(M.delay_margin_s / 0.1)
    # a delay of exactly the delay margin puts the crossing on -1 (by definition)
    c = min(M.gain_crossovers, key=lambda g: g.delay_margin_s)
    Lw = _L(build(case["system"]), c.frequency_rad_s)[0]
    assert abs(1 + Lw * np.exp(-1j * c.frequency_rad_s * c.delay_margin_s)) < 1e-9


def _sample_delay(k: int, dt: float) -> control.StateSpace:
    """z^-k as a shift register (a state-space chain: no polynomial of degree k)."""
    A = np.eye(k, k, -1)
    B = np.zeros((k, 1))
    B[0, 0] = 1.0
    C = np.zeros((1, k))
    C[0, -1] = 1.0
    return control.ss(A, B, C, 0.0, dt)


DISCRETE_CASES = [c for c in CASES if "sample" in c["system"] or c["system"].get("dt")]


@pytest.mark.parametrize("case", DISCRETE_CASES, ids=[c["name"][:40] for c in DISCRETE_CASES])
def test_discrete_delay_margin_destabilises_as_a_sample_delay(case):
    # a delay of floor(DM) samples keeps the loop stable, one sample more destabilises it
    G = control.ss(build(case["system"]))
    M = margins(G)
    assert M.closed_loop_stable
    k = int(np.floor(M.delay_margin_samples))
    for delay, stable in ((k, True), (k + 1, False)):
        if delay == 0:
            continue
        cl = control.feedback(G * _sample_delay(delay, G.dt), 1)
        rho = np.max(np.abs(np.linalg.eigvals(np.asarray(cl.A))))
        assert bool(rho < 1) is stable, (delay, rho)


# -- lightly damped loops ------------------------------------------------------------------


def _resonant_loop(Q: float, ki_over_wr: float = 0.2) -> control.TransferFunction:
    """Integral control of a resonance at the cantilever frequency (raw SI rad/s):
    L = (ki/s) wr^2 / (s^2 + wr/Q s + wr^2). |L(j wr)| = ki Q / wr > 1 for these Q: the
    resonance adds two gain crossovers and a -180 degree crossing at wr."""
    wr = np.sqrt(K_CANTILEVER / M_CANTILEVER)
    ki = ki_over_wr * wr
    return control.tf([ki * wr**2], [1.0, wr / Q, wr**2, 0.0])


def _grid_reference(G, w):
    """Crossings on a dense grid, each refined by bracketing on the exact response."""
    Lw = _L(G, w)
    out = {}
    for key, fun in (
        ("gain", lambda x: abs(_L(G, x)[0]) - 1.0),
        ("phase", lambda x: _L(G, x)[0].imag),
    ):
        vals = np.abs(Lw) - 1.0 if key == "gain" else Lw.imag
        idx = np.nonzero(np.sign(vals[:-1]) * np.sign(vals[1:]) < 0)[0]
        roots = [brentq(fun, w[i], w[i + 1], xtol=1e-14 * w[i]) for i in idx]
        if key == "phase":
            roots = [r for r in roots if _L(G, r)[0].real < 0]
        out[key] = np.array(roots)
    return out


@pytest.mark.parametrize("Q", [610.0, 10_000.0])
@pytest.mark.parametrize("dt", [None, 1e-6])
def test_lightly_damped_loop_against_dense_grid(Q, dt):
    L = _resonant_loop(Q)
    if dt is not None:
        L = control.c2d(L, dt, "zoh")
    M = margins(L)
    wr = np.sqrt(K_CANTILEVER / M_CANTILEVER)
    hi = 0.999 * np.pi / dt if dt else 1e8
    w = dense_grid([wr], 1e2, hi, width=20 / Q, n_log=40001, n_fine=400001)
    ref = _grid_reference(L, w)
    got_g = np.array([c.frequency_rad_s for c in M.gain_crossovers])
    got_p = np.array(
        [
            c.frequency_rad_s
            for c in M.phase_crossovers
            if np.isfinite(c.frequency_rad_s) and c.frequency_rad_s < hi
        ]
    )
    assert got_g.size == ref["gain"].size == 3
    np.testing.assert_allclose(got_g, ref["gain"], rtol=1e-9)
    assert got_p.size == ref["phase"].size >= 1
    np.testing.assert_allclose(got_p, ref["phase"], rtol=1e-9)
    # the resonance crossing sets the gain margin: 1/|L(j w)| there
    worst = min(M.phase_crossovers, key=lambda c: abs(np.log(c.gain_margin)))
    np.testing.assert_allclose(M.gain_margin, 1 / abs(_L(L, worst.frequency_rad_s)[0]), rtol=1e-9)
    if dt is None:  # continuous: the crossing is exactly at wr, gain ki Q / wr
        np.testing.assert_allclose(worst.frequency_rad_s, wr, rtol=1e-12)
        np.testing.assert_allclose(M.gain_margin, 1 / (0.2 * Q), rtol=1e-9)
    _check_definitions(L, M)
    assert not M.closed_loop_stable  # |L| = 0.2 Q > 1 at -180 deg: unstable, and flagged


@pytest.mark.parametrize("Q", [610.0, 10_000.0])
@pytest.mark.parametrize("dt", [None, 1e-6])
def test_stable_lightly_damped_loop_margins_match_the_grid(Q, dt):
    # same resonance, gain low enough that the resonance peak stays below 1; continuous
    # and sampled (ZOH) at 1 MHz
    L = _resonant_loop(Q, ki_over_wr=0.5 / Q)
    if dt is not None:
        L = control.c2d(L, dt, "zoh")
    M = margins(L)
    wr = np.sqrt(K_CANTILEVER / M_CANTILEVER)
    assert M.closed_loop_stable
    if dt is None:
        np.testing.assert_allclose(M.gain_margin, 2.0, rtol=1e-9)  # 1/(ki Q / wr)
        np.testing.assert_allclose(M.gm_frequency_rad_s, wr, rtol=1e-12)
    hi = 0.999 * np.pi / dt if dt else 1e7
    # every crossing by definition, and gain margin / crossings against the dense grid
    _check_definitions(L, M)
    w = dense_grid([wr, M.gm_frequency_rad_s, M.sm_frequency_rad_s], 1.0, hi, width=20 / Q)
    ref = _grid_reference(L, w)
    got_p = [c.frequency_rad_s for c in M.phase_crossovers if c.frequency_rad_s < hi]
    np.testing.assert_allclose(got_p, ref["phase"], rtol=1e-9)
    np.testing.assert_allclose(M.gain_margin, 1 / abs(_L(L, M.gm_frequency_rad_s)[0]), rtol=1e-9)
    got_g = [c.frequency_rad_s for c in M.gain_crossovers]
    np.testing.assert_allclose(got_g, ref["gain"], rtol=1e-9)
    # stability margin against a dense grid near the resonance
    grid = np.min(np.abs(1 + _L(L, w)))
    # the minimum is at most the grid's, to the refinement's accuracy: at Q = 10 000 sampled
    # at 1 MHz the peak is 15 rad/s wide at 1.5e5 rad/s and a full-suite run (other tests
    # first, shared caches) measured 1.6e-9 relative above the grid value
    assert M.stability_margin <= grid * (1 + 5e-9)
    np.testing.assert_allclose(M.stability_margin, grid, rtol=1e-7)


# -- MIMO ----------------------------------------------------------------------------------


def test_loop_margins_of_a_decoupled_loop_equal_the_siso_margins():
    L1 = control.tf(25.0, [1.0, 10.0, 10.0, 10.0])
    L2 = control.tf(1.0, [1.0, 2.0, 1.0, 0.0])
    L = control.ss(control.append(control.ss(L1), control.ss(L2)))
    got = loop_margins(L)
    for g, ref in zip(got, (margins(L1), margins(L2)), strict=True):
        assert g.gain_margin == pytest.approx(ref.gain_margin, rel=1e-9)
        assert g.phase_margin_deg == pytest.approx(ref.phase_margin_deg, abs=1e-8)


def test_loop_margins_spinning_satellite():
    # MathWorks, 'MIMO Stability Margins for Spinning Satellite': each loop, the other closed,
    # has an infinite gain margin and a 90 degree phase margin
    P = control.ss(
        [[0.0, 10.0], [-10.0, 0.0]], np.eye(2), [[1.0, 10.0], [-10.0, 1.0]], np.zeros((2, 2))
    )
    for M in loop_margins(P):
        assert M.gain_margin == np.inf
        assert M.phase_margin_deg == pytest.approx(90.0, abs=1e-8)
        assert M.closed_loop_stable


def test_bad_input():
    P = control.rss(3, 2, 2)
    with pytest.raises(NanoctlValueError, match="loop_margins"):
        margins(P)
    with pytest.raises(NanoctlValueError, match="square"):
        loop_margins(control.rss(3, 2, 1))
    with pytest.raises(NanoctlValueError, match="all-pass"):
        margins(control.tf([1.0, -1.0], [1.0, 1.0]))
    with pytest.raises(NanoctlValueError, match="improper"):
        margins(control.tf([1.0, 0.0, 1.0], [1.0, 1.0]))
    with pytest.raises(NanoctlValueError, match="NaN"):
        margins(control.ss([[-1.0]], [[1.0]], [[np.nan]], [[0.0]]))


def test_marginal_loops():
    # an integrator: crossover at 1 rad/s, 90 degrees, delay margin pi/2 s
    M = margins(control.tf([1.0], [1.0, 0.0]))
    assert M.pm_frequency_rad_s == pytest.approx(1.0, rel=1e-12)
    assert M.phase_margin_deg == pytest.approx(90.0, abs=1e-10)
    assert M.delay_margin_s == pytest.approx(np.pi / 2, rel=1e-12)
    assert M.gain_margin == np.inf
    # a double integrator has L(jw) real at every frequency: refused with a clear message
    with pytest.raises(NanoctlValueError, match="real at every frequency"):
        margins(control.tf([2.0], [1.0, 0.0, 0.0]))


def test_sampled_crossover_far_below_the_poles_next_to_an_integrator():
    # a ZOH-sampled k / (s (s/100 + 1) (s^2/1e6 + 0.02 s/1e3 + 1)), k = 1e-3, dt = 0.5 ms:
    # one gain crossover at ~1e-3 rad/s, 1e-5 of the slowest nonzero pole, next to the pole
    # at z = 1. Found in session 3 on the free-space AFM-EVM loops of the robustness sweep
    # (crossover 3e-5 of the slowest pole), reported as "no crossover" (phase margin inf)
    # before the probes went below such crossovers. Reference: python-control's own
    # evaluation of the transfer function (omega T = 5e-7: the cancellation in z - 1 costs
    # ~eps / (omega T) = 2e-10 relative), crossing by brentq. The phases agree to 4e-5 deg
    # (7e-7 rad: both resolvents next to the pole at z = 1, condition ~1 / (omega T) = 2e6,
    # on different realisations); the analytic estimate 90 - atan(1e-5) - omega T / 2 rad
    # = 89.99941 deg sits between them.
    s = control.tf("s")
    dt = 5e-4
    L = control.c2d(1e-3 / (s * (s / 100 + 1) * (s**2 / 1e6 + 2e-5 * s + 1)), dt, "zoh")

    def ev(w):
        return complex(L(np.exp(1j * w * dt)))

    w = brentq(lambda x: np.log(abs(ev(x))), 1e-4, 1e-2, xtol=1e-16)
    M = margins(L)
    assert M.pm_frequency_rad_s == pytest.approx(w, rel=1e-6)
    assert M.phase_margin_deg == pytest.approx(180.0 + np.degrees(np.angle(ev(w))), abs=1e-4)
