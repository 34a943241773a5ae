"""Full-order H-infinity and H2 output feedback: SLICOT references (SB10AD through slycot,
SB10HD example and python-control's h2syn, SB10DD example), the bilinear map as a second
route for discrete time, singular plants, D22, infeasible plants."""

from __future__ import annotations

import control
import numpy as np
import pytest

from nanoctl.analysis import h2_norm, hinf_norm
from nanoctl.errors import NanoctlValueError
from nanoctl.synthesis import SynthesisStatus, controller_from_json, controller_to_json, h2, hinf

from ._plants import (
    bilinear_to_continuous,
    closed_loop,
    compleib,
    is_stable,
    msd_generalised,
    published_controller,
    slicot_example,
)

slycot = pytest.importorskip("slycot", reason="slycot (SLICOT) gives the reference gammas")


def _sb10ad_gamma(P: control.StateSpace, nmeas: int, ncon: int) -> float:
    """SLICOT SB10AD optimal gamma (python-control's hinfsyn calls it with gamma0 = 1e100,
    which takes seconds; the same routine from gamma0 = 1e3 is fast)."""
    n, m, p = P.nstates, P.ninputs, P.noutputs
    return float(slycot.sb10ad(n, m, p, ncon, nmeas, 1e3, P.A, P.B, P.C, P.D)[0])


def _h2(cl: control.StateSpace) -> float:
    """H2 norm of a loop formed by python-control, whose feedthrough carries rounding residue
    (1e-36) of an exact zero: entries below 1e-12 are set to zero."""
    D = np.asarray(cl.D, float)
    D = np.where(np.abs(D) < 1e-12, 0.0, D)
    return h2_norm(control.ss(cl.A, cl.B, cl.C, D, cl.dt))


def _check_controller(P, r, nmeas, ncon):
    """Independent checks: python-control's lft for the closed loop, its poles, its norm."""
    cl = closed_loop(P, r.controller, nmeas, ncon)
    assert is_stable(np.asarray(cl.A), P.dt)
    return cl


def test_hinf_matches_slicot_sb10ad_on_the_sb10hd_plant():
    P, nmeas, ncon, _ = slicot_example("SB10HD")
    n, m, p = P.nstates, P.ninputs, P.noutputs
    out = slycot.sb10ad(n, m, p, ncon, nmeas, 1e3, P.A, P.B, P.C, P.D)
    ref = float(out[0])
    # the reference is consistent: SLICOT's own controller achieves its gamma
    K_ref = control.ss(*out[1:5])
    assert hinf_norm(closed_loop(P, K_ref, nmeas, ncon)).value == pytest.approx(ref, rel=1e-4)
    r = hinf(P, nmeas, ncon)
    assert r.status == SynthesisStatus.OPTIMAL and r.verification.passed
    cl = _check_controller(P, r, nmeas, ncon)
    achieved = hinf_norm(cl).value
    assert r.gamma == pytest.approx(ref, rel=1e-3)
    assert achieved <= r.gamma * (1 + 1e-6)
    print(
        f"SB10HD plant: gamma {r.gamma:.8g}, achieved {achieved:.8g}, SLICOT SB10AD "
        f"{ref:.8g}, rel {r.gamma / ref - 1:+.2e}"
    )


def test_hinf_on_mass_spring_damper_is_bracketed():
    """A regular plant on which SLICOT SB10AD (and python-control's hinfsyn) return a gamma
    their own controller does not achieve (measured: 0.47 claimed, 5.46 achieved): the
    design is checked against the full-information lower bound instead."""
    from nanoctl.synthesis import hinf_state_feedback

    P = msd_generalised()
    r = hinf(P, 1, 1)
    achieved = hinf_norm(_check_controller(P, r, 1, 1)).value
    assert achieved <= r.gamma * (1 + 1e-6)
    A, B = np.asarray(P.A), np.asarray(P.B)
    full_info = hinf_state_feedback(control.ss(A, B, np.asarray(P.C)[:2], np.asarray(P.D)[:2]), 1)
    assert full_info.gamma <= r.gamma * (1 + 1e-6)
    print(
        f"msd: gamma {r.gamma:.8g}, achieved {achieved:.8g}, state-feedback bound "
        f"{full_info.gamma:.8g}"
    )


def test_h2_matches_slicot_sb10hd_example():
    """SB10HD example (D22 != 0): python-control's h2syn (SLICOT SB10HD) and the controller
    printed by SLICOT's example program (4 decimals) give the reference H2 norm."""
    P, nmeas, ncon, entry = slicot_example("SB10HD")
    ref_h2syn = _h2(closed_loop(P, control.h2syn(P, nmeas, ncon), nmeas, ncon))
    ref_printed = _h2(closed_loop(P, published_controller(entry), nmeas, ncon))
    assert ref_printed == pytest.approx(ref_h2syn, rel=1e-5)  # the reference is consistent
    r = h2(P, nmeas, ncon)
    cl = _check_controller(P, r, nmeas, ncon)
    achieved = _h2(cl)
    assert r.h2_cost == pytest.approx(ref_h2syn, rel=1e-3)
    assert achieved <= r.h2_cost * (1 + 1e-6)
    print(f"SB10HD H2: cost {r.h2_cost:.8g}, achieved {achieved:.8g}, h2syn {ref_h2syn:.8g}")


def test_h2_matches_h2syn_on_mass_spring_damper():
    P = msd_generalised()
    ref = _h2(closed_loop(P, control.h2syn(P, 1, 1), 1, 1))
    r = h2(P, 1, 1)
    assert r.h2_cost == pytest.approx(ref, rel=1e-3)
    assert _h2(_check_controller(P, r, 1, 1)) <= r.h2_cost * (1 + 1e-6)


def test_discrete_hinf_sb10dd_example_and_bilinear_route():
    """SB10DD example: SLICOT finds a controller for gamma = 111.294. The optimum is
    recomputed by mapping the plant to continuous time (z = (1 + s)/(1 - s) preserves
    H-infinity norms and the controller class) and running SB10AD there."""
    P, nmeas, ncon, entry = slicot_example("SB10DD")
    ref = _sb10ad_gamma(bilinear_to_continuous(P), nmeas, ncon)
    assert ref <= entry["gamma"]
    r = hinf(P, nmeas, ncon)
    assert r.verification.passed and r.closed_loop.dt == 1
    cl = _check_controller(P, r, nmeas, ncon)
    achieved = hinf_norm(cl).value
    assert r.gamma == pytest.approx(ref, rel=1e-3)
    assert r.gamma == pytest.approx(entry["gamma"], rel=1e-3)
    assert achieved <= r.gamma * (1 + 1e-6)
    print(
        f"SB10DD: gamma {r.gamma:.8g}, achieved {achieved:.8g}, bilinear+SB10AD {ref:.8g}, "
        f"SLICOT example gamma {entry['gamma']}"
    )


def test_discrete_h2_is_verified():
    P, nmeas, ncon, _ = slicot_example("SB10DD")
    r = h2(P, nmeas, ncon)
    cl = _check_controller(P, r, nmeas, ncon)
    assert _h2(cl) <= r.h2_cost * (1 + 1e-6)


@pytest.mark.parametrize("name", ["HE1", "AC4", "REA1", "NN4", "NN3"])
def test_singular_compleib_plants_are_solved(name):
    """Singular plants (rank-deficient D12 or D21, D21 = 0; NN3 has D12 = 0 and D21 = 0):
    SB10AD's assumptions fail;
    the LMI design returns a controller whose independently computed closed-loop norm is
    at most gamma (1 + 1e-6)."""
    P, nmeas, ncon = compleib(name)
    r = hinf(P, nmeas, ncon)
    cl = _check_controller(P, r, nmeas, ncon)
    achieved = hinf_norm(cl).value
    assert achieved <= r.gamma * (1 + 1e-6)
    print(f"{name}: gamma {r.gamma:.8g}, achieved {achieved:.8g}")


def test_measured_states_only_and_zero_d21():
    """D21 = 0 with the whole state measured (y = x): a singular problem; the full-order
    controller must do at least as well as the optimal static state feedback."""
    from nanoctl.synthesis import hinf_state_feedback

    A = np.array([[0.0, 1.0], [-2.0, -0.1]])
    B = np.array([[0.0], [1.0]])
    C1 = np.array([[1.0, 0.0], [0.0, 0.0]])
    D12 = np.array([[0.0], [1.0]])
    P = control.ss(
        A,
        np.hstack([B, B]),
        np.vstack([C1, np.eye(2)]),
        np.block([[np.zeros((2, 1)), D12], [np.zeros((2, 2))]]),
    )
    r = hinf(P, 2, 1)
    achieved = hinf_norm(_check_controller(P, r, 2, 1)).value
    assert achieved <= r.gamma * (1 + 1e-6)
    sf = hinf_state_feedback(
        control.ss(A, np.hstack([B, B]), C1, np.hstack([np.zeros((2, 1)), D12])), 1
    )
    assert r.gamma <= sf.gamma * (1 + 1e-3)


def test_d22_is_handled():
    P, nmeas, ncon, _ = slicot_example("SB10HD")  # D22 != 0
    assert np.any(np.asarray(P.D)[3:, 3:])
    r = hinf(P, nmeas, ncon)
    cl = _check_controller(P, r, nmeas, ncon)
    np.testing.assert_allclose(
        np.asarray(cl(1j * 0.7)), np.asarray(r.closed_loop(1j * 0.7)), rtol=1e-8, atol=1e-10
    )


def test_unstabilisable_plant_is_infeasible_and_undetectable_too():
    A = np.diag([1.0, -2.0])
    P = control.ss(A, [[1.0, 0.0], [0.0, 1.0]], [[1.0, 0.0], [1.0, 1.0]], [[0, 1.0], [0.1, 0]])
    r = hinf(P, 1, 1)  # u enters the stable state only: the mode at 1 is uncontrollable
    assert r.status == SynthesisStatus.INFEASIBLE and r.controller is None
    assert "uncontrollable" in r.reason and "s = 1" in r.reason
    P2 = control.ss(A, [[1.0, 1.0], [0.0, 1.0]], [[1.0, 0.0], [0.0, 1.0]], [[0, 1.0], [0.1, 0]])
    r2 = h2(P2, 1, 1)  # y sees the stable state only
    assert r2.status == SynthesisStatus.INFEASIBLE and "unobservable" in r2.reason


def test_pbh_verdict_on_defective_and_weakly_controllable_modes():
    """An uncontrollable double pole at 0 (a Jordan block, hidden by a similarity so that its
    computed eigenvalues split to about +-1e-8) is infeasible; COMPleib PAS, whose double pole
    at 0 is controllable only through a B2 entry of -3.4e-7 against A entries of 2.7e5, is
    not: it gets a verified controller (dkpy's LMI controller stabilises it too)."""
    from nanoctl.synthesis._plant import pbh_reason

    rng = np.random.default_rng(7)
    A0 = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
    B0 = np.array([[0.0], [0.0], [1.0]])
    T = rng.standard_normal((3, 3)) + 3 * np.eye(3)
    A, B = np.linalg.solve(T, A0 @ T), np.linalg.solve(T, B0)
    assert np.max(np.abs(np.linalg.eigvals(A)[np.abs(np.linalg.eigvals(A)) < 0.5])) > 1e-10
    why = pbh_reason(A, B, None, None)
    assert "uncontrollable" in why and "s = 0;" in why
    P, nmeas, ncon = compleib("PAS")
    part_B2 = np.asarray(P.B)[:, -ncon:]
    assert pbh_reason(np.asarray(P.A), part_B2, None, None) == ""
    r = hinf(P, nmeas, ncon)
    _check_controller(P, r, nmeas, ncon)


def test_controller_json_reload_gives_the_same_closed_loop():
    P = msd_generalised()
    r = hinf(P, 1, 1)
    K = controller_from_json(controller_to_json(r.controller))
    for M in "ABCD":
        np.testing.assert_array_equal(
            np.asarray(getattr(K, M)), np.asarray(getattr(r.controller, M))
        )
    assert K.input_labels == ["y"] and K.output_labels == ["u"]


def test_bad_partition_raises():
    P = msd_generalised()
    with pytest.raises(NanoctlValueError, match="nmeas"):
        hinf(P, 3, 1)
    with pytest.raises(NanoctlValueError, match="ncon"):
        hinf(P, 1, 0)


def test_certificate_in_original_units_satisfies_the_bounded_real_lemma():
    """The returned P certifies the closed loop in SI units: the bounded-real matrix at
    (P, gamma) is negative semidefinite up to rounding, and P > 0 (definition of the
    certificate, checked on the SI cantilever the LMIs never saw unnormalised)."""
    m, k, b = 9.008e-12, 0.21, 2.255e-9
    A = np.array([[0.0, 1.0], [-k / m, -b / m]])
    B = np.array([[0.0], [1.0 / m]])
    P = control.ss(
        A,
        np.hstack([B, np.zeros((2, 1)), B]),
        [[1.0, 0.0], [0.0, 0.0], [1.0, 0.0]],
        [[0, 0, 0], [0, 0, 1.0 / k], [0, 1.0, 0]],
    )
    r = hinf(P, 1, 1)
    Pc = r.certificate.matrices["P"]
    Acl, Bcl, Ccl, Dcl = (
        np.asarray(M, float)
        for M in (r.closed_loop.A, r.closed_loop.B, r.closed_loop.C, r.closed_loop.D)
    )
    g = r.gamma
    nw, nz = Bcl.shape[1], Ccl.shape[0]
    F = np.block(
        [
            [Acl.T @ Pc + Pc @ Acl, Pc @ Bcl, Ccl.T],
            [Bcl.T @ Pc, -g * np.eye(nw), Dcl.T],
            [Ccl, Dcl, -g * np.eye(nz)],
        ]
    )
    # congruence by the state scaling keeps the sign: check on the balanced form
    s = np.concatenate([1 / np.sqrt(np.diag(Pc)), np.ones(nw + nz)])
    Fs = s[:, None] * F * s[None, :]
    assert np.max(np.linalg.eigvalsh(0.5 * (Fs + Fs.T))) <= 1e-6 * np.max(np.abs(Fs))
    assert np.min(np.linalg.eigvalsh(Pc)) > 0
    assert hinf_norm(r.closed_loop).value <= g * (1 + 1e-6)
