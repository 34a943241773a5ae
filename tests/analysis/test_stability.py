"""Stability verdicts (nanoctl.analysis._stability), the exact frequency response
(nanoctl.analysis._scalar) and the H2 norm of fast-sampled systems, against references that
do not come from the code under test: exact formulas and mpmath at 50 digits."""

from __future__ import annotations

import control
import mpmath as mp
import numpy as np
import pytest

import nanoctl.analysis as na
from nanoctl.analysis import _scalar
from nanoctl.analysis._stability import pole_stability
from nanoctl.analysis.lti import matrices
from nanoctl.errors import NotStableError


def _mp_response(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, z: object) -> object:
    """C (z I - A)^-1 B + D of a SISO realisation in mpmath (the float data taken exactly)."""
    n = A.shape[0]
    M = mp.matrix([[z * (i == j) - mp.mpf(float(A[i, j])) for j in range(n)] for i in range(n)])
    x = mp.lu_solve(M, mp.matrix([mp.mpf(float(v)) for v in B[:, 0]]))
    return sum(mp.mpf(float(C[0, i])) * x[i] for i in range(n)) + mp.mpf(float(D[0, 0]))


# -- stability verdicts ------------------------------------------------------------------


@pytest.mark.parametrize(
    ("A", "discrete", "expected"),
    [
        # a Jordan block at -1: kappa is infinite, the Lyapunov certificate decides
        (np.array([[-1.0, 1.0], [0.0, -1.0]]), False, True),
        (np.array([[1.0, 1.0], [0.0, 1.0]]), False, False),
        # a double integrator and a discrete double pole at z = 1: not asymptotically stable
        (np.array([[0.0, 1.0], [0.0, 0.0]]), False, False),
        (np.array([[1.0, 1e-3], [0.0, 1.0]]), True, False),
        (np.array([[0.5, 1.0], [0.0, 0.5]]), True, True),
        (np.array([[1.5, 1.0], [0.0, 1.5]]), True, False),
    ],
)
def test_defective_and_boundary_poles_get_a_proved_verdict(
    A: np.ndarray, discrete: bool, expected: bool
) -> None:
    assert pole_stability(A, discrete).stable is expected


def test_a_triple_pole_in_companion_form_is_stable() -> None:
    # 1/(s + 1)^3 as python-control realises it: a defective eigenvalue at -1
    A = np.asarray(control.ss(control.tf([1.0], [1.0, 3.0, 3.0, 1.0])).A, dtype=float)
    assert pole_stability(A, False).stable is True


def test_a_lightly_damped_si_mode_is_stable_when_its_eigenvalue_is_accurate() -> None:
    # pole -7.85e-4 +- 1.6e10 j (damping ratio 4.9e-14): a fixed relative threshold of
    # 1e-13 called it unstable, while its rounding error is ~1e-6
    wn, sigma = 1.6064620e10, 7.85e-4
    A = np.array([[-sigma, wn], [-wn, -sigma]])
    v = pole_stability(A, False)
    assert v.stable is True
    assert np.all(v.uncertainty < sigma)


def test_a_pole_within_rounding_of_the_axis_is_undetermined_with_its_bound() -> None:
    wn, sigma = 1e10, 1e-9  # |Re| far below eps * wn
    A = np.array([[-sigma, wn], [-wn, -sigma]])
    v = pole_stability(A, False)
    assert v.stable is None
    assert "undetermined" in v.reason and "+-" in v.reason
    with pytest.raises(NotStableError, match="undetermined"):
        na.hinf_norm(control.ss(A, [[1.0], [0.0]], [[1.0, 0.0]], [[0.0]]))


def test_the_verdict_is_invariant_under_diagonal_state_scaling() -> None:
    rng = np.random.default_rng(7)
    for _ in range(20):
        n = int(rng.integers(2, 9))
        A = np.asarray(control.rss(n, 1, 1).A, dtype=float)
        t = 10.0 ** rng.uniform(-9, 9, n)
        As = A * t[None, :] / t[:, None]
        assert pole_stability(A, False).stable == pole_stability(As, False).stable


# -- the exact response --------------------------------------------------------------------

L3_NUM = [-0.006156350726171697, 0.012312296096072962, -0.006155945372013644]
L3_DEN = [1.0, -2.999923212466678, 2.999847319154197, -0.9999241066200455]
L3_DT = 0.009107641447732432


@pytest.mark.parametrize("w", [0.0161735739, 0.103822921, 0.691529, 1.0, 100.0])
def test_the_response_of_an_ill_conditioned_companion_form_is_exact_to_rounding(w: float) -> None:
    # poles 2e-7 inside the unit circle: a plain LU solve was 0.6 % off at the resonance
    R = matrices(control.ss(control.tf(L3_NUM, L3_DEN, L3_DT)))
    sys = _scalar.siso(R.A, R.B, R.C, R.D, 1.0, R.dt)
    with mp.workdps(50):
        ref = complex(_mp_response(R.A, R.B, R.C, R.D, mp.exp(1j * mp.mpf(w) * mp.mpf(L3_DT))))
    # the point exp(j w dt) is formed from the rounded product w dt: 1e-13 of slack at the
    # resonance, where L changes by its own size over a relative frequency of ~1e-4
    assert abs(_scalar.at(sys, w) - ref) <= 1e-13 * abs(ref)


def test_the_mimo_response_matches_mpmath_entry_by_entry() -> None:
    G = control.rss(6, 3, 2, strictly_proper=False)
    R = matrices(G)
    sys = _scalar.siso(R.A, R.B, R.C, R.D, 1.0, None)
    w = 0.37
    Gw = _scalar.at_matrix(sys, w)
    with mp.workdps(40):
        for i in range(3):
            for j in range(2):
                ref = complex(
                    _mp_response(R.A, R.B[:, [j]], R.C[[i], :], R.D[[i]][:, [j]], 1j * mp.mpf(w))
                )
                assert abs(Gw[i, j] - ref) <= 1e-14 * max(abs(ref), 1e-300)


# -- H2 of fast-sampled systems ------------------------------------------------------------


@pytest.mark.parametrize("dt", [1e-6, 1e-5, 1e-3])
def test_h2_of_a_fast_sampled_first_order_system_is_the_exact_sum(dt: float) -> None:
    # b / (z - a): sum of squares of the impulse response b^2 / (1 - a^2), exactly
    a, b = float(np.exp(-0.3 * dt)), 0.5
    G = control.ss([[a]], [[1.0]], [[b]], [[0.0]], dt)
    with mp.workdps(50):
        ref = float(mp.mpf(b) / mp.sqrt(1 - mp.mpf(a) ** 2))
    assert na.h2_norm(G) == pytest.approx(ref, rel=1e-9)


def test_h2_of_a_fast_sampled_resonance_matches_mpmath() -> None:
    # the failure: scipy's Kronecker Stein solve gave a trace of -2.6e31 and the
    # clipped result 0.0 for such systems
    wn, zeta, dt = 2.0, 0.01, 1e-4
    Gc = control.ss([[0.0, 1.0], [-(wn**2), -2 * zeta * wn]], [[0.0], [wn**2]], [[1.0, 0.0]], 0)
    Gd = control.sample_system(Gc, dt, method="zoh")
    R = matrices(Gd)
    with mp.workdps(50):
        A = mp.matrix(R.A.tolist())
        n = R.n
        BB = mp.matrix(R.B.tolist()) * mp.matrix(R.B.tolist()).T
        # vec(W) = (I - A kron A)^-1 vec(B B')
        K = mp.matrix(n * n, n * n)
        for i in range(n):
            for j in range(n):
                for k in range(n):
                    for m in range(n):
                        K[i * n + k, j * n + m] = (i == j) * (k == m) - A[i, j] * A[k, m]
        w = mp.lu_solve(K, mp.matrix([BB[i, k] for i in range(n) for k in range(n)]))
        W = mp.matrix(n, n)
        for i in range(n):
            for k in range(n):
                W[i, k] = w[i * n + k]
        C = mp.matrix(R.C.tolist())
        ref = float(mp.sqrt((C * W * C.T)[0, 0] + mp.mpf(float(R.D[0, 0])) ** 2))
    assert na.h2_norm(Gd) == pytest.approx(ref, rel=1e-8)
