"""Tests of nanoctl.analysis.disk: MATLAB dm2gm / diskmargin and python-control references,
definitions (skew 1 = classical stability margin; a destabilising disk perturbation of size
alpha exists), MIMO bounds, bad input."""

import control
import numpy as np
import pytest

from nanoctl.analysis import (
    disk_margin,
    disk_margin_from_alpha,
    hinf_norm,
    loop_disk_margins,
    margins,
    multiloop_disk_margin,
)
from nanoctl.errors import NanoctlValueError

from ._systems import K_CANTILEVER, M_CANTILEVER, build, dense_grid, load, response

DATA = load("disk_margins")


@pytest.mark.parametrize("case", DATA["from_alpha"], ids=lambda c: f"a{c['alpha']}s{c['skew']}")
def test_gain_and_phase_ranges_of_a_disk(case):
    d = disk_margin_from_alpha(case["alpha"], case["skew"])
    if "gain_low" in case:
        assert d.gain_range[0] == pytest.approx(case["gain_low"], abs=case["atol"])
    assert d.gain_range[1] == pytest.approx(case["gain_high"], abs=case["atol"])
    if "phase_margin_deg" in case:
        assert d.phase_margin_deg == pytest.approx(case["phase_margin_deg"], abs=case["atol"])


def test_disk_phase_margin_by_geometry():
    # zero skew: the phase margin is 2 arctan(alpha/2) (Seiler et al. 2020), also for
    # alpha > 2 where the 'disk' is the outside of a circle
    for a in (0.1, 0.5, 1.0, 1.9, 2.5, 4.0):
        d = disk_margin_from_alpha(a, 0.0)
        assert d.phase_margin_deg == pytest.approx(np.degrees(2 * np.arctan(a / 2)), abs=1e-10)


@pytest.mark.parametrize("case", DATA["siso"], ids=lambda c: f"skew{c['skew']}")
def test_siso_reference_cases(case):
    d = disk_margin(build(case["system"]), case["skew"])
    if "gain_low" in case:
        assert d.gain_range[0] == pytest.approx(case["gain_low"], abs=case["atol"])
        assert d.gain_range[1] == pytest.approx(case["gain_high"], abs=case["atol"])
    if "alpha" in case:
        assert d.alpha == pytest.approx(case["alpha"], abs=case["alpha_atol"])
        assert d.gain_margin_db[1] == pytest.approx(
            case["gain_margin_db_high"], abs=case["gain_margin_db_atol"]
        )
        assert d.phase_margin_deg == pytest.approx(
            case["phase_margin_deg"], abs=case["phase_margin_deg_atol"]
        )
        assert d.frequency_rad_s == pytest.approx(
            case["frequency_rad_s"], abs=case["frequency_rad_s_atol"]
        )
    assert not d.alpha_is_lower_bound and d.alpha_upper_bound == d.alpha


def test_exact_value_is_at_most_any_grid_value():
    # python-control's disk_margins works on a grid: its alpha can only be larger
    L = control.tf(25.0, [1.0, 10.0, 10.0, 10.0])
    exact = disk_margin(L, 0.0)
    grid_alpha = control.disk_margins(L, np.logspace(-1, 2, 1001), skew=0.0)[0]
    assert exact.alpha <= grid_alpha * (1 + 1e-12)
    np.testing.assert_allclose(exact.alpha, grid_alpha, rtol=5e-4)


@pytest.mark.parametrize(
    "L",
    [
        control.tf(25.0, [1.0, 10.0, 10.0, 10.0]),
        control.tf(1.0, [1.0, 2.0, 1.0, 0.0]),
        control.sample_system(control.tf(2.0, [1.0, 3.0, 3.0, 1.0]), 0.1),
    ],
)
def test_skew_one_is_the_classical_stability_margin(L):
    np.testing.assert_allclose(disk_margin(L, 1.0).alpha, margins(L).stability_margin, rtol=1e-9)


@pytest.mark.parametrize("skew", [-1.0, -0.5, 0.0, 0.5, 1.0, 2.0])
def test_a_perturbation_of_size_alpha_puts_a_pole_on_the_axis(skew):
    # definition: at the critical frequency some |delta| = alpha gives 1 + L F = 0 with
    # F = (1 + (1 - s)/2 delta)/(1 - (1 + s)/2 delta); solving for delta and checking |delta|
    L = control.tf(25.0, [1.0, 10.0, 10.0, 10.0])
    d = disk_margin(L, skew)
    Lw = response(L, [d.frequency_rad_s])[0, 0, 0]
    # 1 + L F = 0  <=>  delta = -(1 + L) / ((1 - skew)/2 L - (1 + skew)/2)
    delta = -(1 + Lw) / ((1 - skew) / 2 * Lw - (1 + skew) / 2)
    assert abs(delta) == pytest.approx(d.alpha, rel=1e-9)


@pytest.mark.parametrize("Q", [610.0, 10_000.0])
@pytest.mark.parametrize("dt", [None, 1e-6])
def test_lightly_damped_loop_against_dense_grid(Q, dt):
    # integral control of a Q = 610 / 10 000 resonance at the cantilever frequency,
    # continuous and sampled (ZOH) at 1 MHz
    wr = np.sqrt(K_CANTILEVER / M_CANTILEVER)
    L = control.tf([0.5 / Q * wr * wr**2], [1.0, wr / Q, wr**2, 0.0])
    if dt is not None:
        L = control.c2d(L, dt, "zoh")
    d = disk_margin(L, 0.0)
    hi = 0.999 * np.pi / dt if dt else 1e8
    # the sampled loop's resonance peak sits a little off wr: centre the fine grid on it
    w = dense_grid([wr, d.frequency_rad_s], 1.0, hi, width=20 / Q)
    Lw = response(L, w)[:, 0, 0]
    grid = 1 / np.max(np.abs(0.5 * (1 - Lw) / (1 + Lw)))  # 1/||(S - T)/2||
    # the exact value is at most any grid value, to the level-set accuracy (rtol 1e-10) for
    # the continuous loops; the sampled loops' transfer function near z = 1 limits both the
    # grid evaluation and the realisation the level set works on (measured, Q = 10 000: the
    # 50-digit evaluation of the same rounded coefficients gives 0.66914267649, alpha is
    # 1.1e-9 above it and the float grid 1.7e-9 below it; Q = 610: 1.7e-11 above the grid)
    assert d.alpha <= grid * (1 + (1e-10 if dt is None else 5e-9))
    np.testing.assert_allclose(d.alpha, grid, rtol=1e-7)


def test_unstable_closed_loop_has_zero_disk_margin():
    L = control.tf(100.0, [1.0, 2.0, 1.0, 0.0])  # gain margin 0.02: unstable
    assert not margins(L).closed_loop_stable
    assert disk_margin(L).alpha == 0.0


def _satellite(case):
    P = build(case["plant"])
    K = control.ss([], [], [], np.array(case["controller"], dtype=float))
    return P, K


@pytest.mark.parametrize("case", DATA["mimo"], ids=lambda c: c["name"][:40])
def test_mimo_reference_cases(case):
    P, K = _satellite(case)
    loops = {"output": P * K, "input": K * P}
    for L in (loops[b] for b in case["break_points"]):
        mm = multiloop_disk_margin(L)
        assert mm.alpha_is_lower_bound
        assert mm.alpha <= mm.alpha_upper_bound
        # the bounds are tight here: the constant-D bound meets a destabilising perturbation
        assert mm.alpha_upper_bound == pytest.approx(mm.alpha, rel=1e-4)
        if "alpha" in case:
            assert mm.alpha == pytest.approx(case["alpha"], abs=case["alpha_atol"])
            assert mm.gain_margin_db[1] == pytest.approx(
                case["gain_margin_db_high"], abs=case["gain_margin_db_atol"]
            )
            assert mm.phase_margin_deg == pytest.approx(
                case["phase_margin_deg"], abs=case["phase_margin_deg_atol"]
            )
        else:  # MATLAB's own bracket [LowerBound, UpperBound] must meet ours
            tol = case["bound_atol"]
            assert mm.alpha <= case["matlab_upper_bound"] + tol
            assert mm.alpha_upper_bound >= case["matlab_lower_bound"] - tol
        for lm in loop_disk_margins(L):
            assert lm.alpha == pytest.approx(case["loop_alpha"], rel=1e-9)
            assert lm.phase_margin_deg == pytest.approx(case["loop_phase_margin_deg"], abs=1e-6)
            assert lm.gain_range == (0.0, np.inf)


def test_multiloop_bound_is_exact_for_a_decoupled_loop():
    L1 = control.tf(25.0, [1.0, 10.0, 10.0, 10.0])
    L2 = control.tf(1.0, [1.0, 2.0, 1.0, 0.0])
    L = control.ss(control.append(control.ss(L1), control.ss(L2)))
    mm = multiloop_disk_margin(L)
    expect = min(disk_margin(L1).alpha, disk_margin(L2).alpha)
    assert mm.alpha == pytest.approx(expect, rel=1e-7)
    assert mm.alpha_upper_bound == pytest.approx(expect, rel=1e-7)


def test_multiloop_lower_bound_certifies_by_small_gain():
    # alpha is 1 / ||D M D^-1||_inf for some diagonal D: recompute that norm independently
    P, K = _satellite(DATA["mimo"][0])
    L = control.ss(P * K)
    mm = multiloop_disk_margin(L)
    S = control.feedback(control.ss([], [], [], np.eye(2)), L)  # (I + L)^-1
    M = S - 0.5 * control.ss([], [], [], np.eye(2))
    # the unscaled norm is an upper bound on mu as well: alpha >= 1/||M||
    assert mm.alpha >= 1 / hinf_norm(M).value * (1 - 1e-9)


def test_bad_input():
    with pytest.raises(NanoctlValueError, match="multiloop"):
        disk_margin(control.rss(2, 2, 2))
    with pytest.raises(NanoctlValueError, match="square"):
        multiloop_disk_margin(control.rss(2, 2, 1))
    with pytest.raises(NanoctlValueError, match="skew"):
        disk_margin(control.tf(1.0, [1.0, 1.0]), np.nan)
    with pytest.raises(NanoctlValueError, match="alpha"):
        disk_margin_from_alpha(-1.0)
