"""Tests of nanoctl.analysis.scaling: round trips, exact maps of gains, indices and
frequencies, and the conditioning the normalisation delivers on the raw SI cantilever."""

import control
import numpy as np
import pytest

from nanoctl.analysis import hinf_norm, normalize
from nanoctl.errors import NanoctlValueError

from ._systems import B_CANTILEVER, K_CANTILEVER, M_CANTILEVER, cantilever, response


def test_round_trip_reconstructs_the_original_exactly():
    G = cantilever("velocity")
    S = normalize(G)
    R = S.to_original()
    # powers of two everywhere: the round trip is exact in floating point
    assert np.array_equal(np.asarray(R.A), np.asarray(G.A))
    assert np.array_equal(np.asarray(R.B), np.asarray(G.B))
    assert np.array_equal(np.asarray(R.C), np.asarray(G.C))


def test_cantilever_is_well_conditioned_after_normalisation():
    # raw SI: entries from 1 to 2.3e10; normalised: O(1), the resonance near 1 and Q kept
    G = cantilever("velocity")
    S = normalize(G)
    A = np.asarray(S.system.A)
    B = np.asarray(S.system.B)
    C = np.asarray(S.system.C)
    big = np.max(np.abs(np.concatenate([A.ravel(), B.ravel(), C.ravel()])))
    small = np.min(
        np.abs(np.concatenate([A.ravel(), B.ravel(), C.ravel()]))[
            np.concatenate([A.ravel(), B.ravel(), C.ravel()]) != 0
        ]
    )
    assert big < 4 and small > 1e-3  # the smallest entry is the damping term 1/(Q * 2^k)
    wr = np.sqrt(K_CANTILEVER / M_CANTILEVER)
    lam = np.linalg.eigvals(A) * S.time_scale_rad_s
    np.testing.assert_allclose(np.abs(lam), wr, rtol=1e-12)


def test_gain_and_frequency_maps_are_exact():
    G = cantilever("velocity")
    S = normalize(G)
    hn = hinf_norm(S.system)
    h = hinf_norm(G)
    np.testing.assert_allclose(S.gain_to_original(hn.value), h.value, rtol=1e-10)
    np.testing.assert_allclose(
        S.frequency_to_original(hn.peak_frequency_rad_s), h.peak_frequency_rad_s, rtol=1e-9
    )
    # the H-infinity norm of force -> velocity is 1/b
    np.testing.assert_allclose(h.value, 1.0 / B_CANTILEVER, rtol=1e-10)


def test_frequency_response_map_definition():
    # G~(j w~) = Sy^-1 G(j omega0 w~) Su at arbitrary frequencies
    G = control.rss(5, 2, 3, strictly_proper=False)
    S = normalize(G, io="diagonal")
    w = np.array([0.1, 1.0, 7.0])
    Gn = response(S.system, w)
    Go = response(G, S.frequency_to_original(w))
    expect = Go * S.input_scaling[None, None, :] / S.output_scaling[None, :, None]
    np.testing.assert_allclose(Gn, expect, rtol=1e-10, atol=1e-12)


def test_index_maps_follow_the_supply_rate():
    # u'y = su sy u~'y~ ; nu = nu~ sy/su ; rho = rho~ su/sy, and the two maps are inverse
    S = normalize(cantilever("velocity"))
    su, sy = S.input_scaling[0], S.output_scaling[0]
    assert S.input_feedforward_index_to_original(1.0) == pytest.approx(sy / su)
    assert S.output_feedback_index_to_original(1.0) == pytest.approx(su / sy)
    assert S.output_feedback_index_to_normalized(
        S.output_feedback_index_to_original(0.3)
    ) == pytest.approx(0.3)


def test_controller_map_closes_the_same_loop():
    # a static output feedback designed on the normalised system gives the same closed loop
    G = cantilever("displacement")
    S = normalize(G)
    Kn = control.ss([], [], [], [[0.7]])
    K = S.controller_to_original(Kn)
    cl_n = control.feedback(S.system, Kn)
    cl = control.feedback(G, K)
    np.testing.assert_allclose(
        np.sort_complex(np.linalg.eigvals(np.asarray(cl.A))),
        np.sort_complex(np.linalg.eigvals(np.asarray(cl_n.A)) * S.time_scale_rad_s),
        rtol=1e-10,
    )


def test_diagonal_scaling_refuses_scalar_maps():
    S = normalize(control.rss(3, 2, 2), io="diagonal")
    if np.ptp(S.input_scaling) or np.ptp(S.output_scaling):
        with pytest.raises(NanoctlValueError, match="io='scalar'"):
            S.gain_to_original(1.0)


@pytest.mark.parametrize("bad", [{"io": "full"}, {"time_scale_rad_s": -1.0}])
def test_bad_options(bad):
    with pytest.raises(NanoctlValueError):
        normalize(cantilever(), **bad)


def test_characteristic_frequency_reads_schur_forms_without_an_eigensolver():
    # the moduli of a real Schur form (and of its diagonal scalings) come from its 1 x 1
    # and 2 x 2 blocks; they must equal LAPACK's eigenvalue moduli to rounding, and any
    # matrix not of that form must be left to the eigensolver
    from scipy.linalg import schur

    from nanoctl.analysis.scaling import _quasi_triangular_moduli, characteristic_frequency

    rng = np.random.default_rng(3)
    for n in range(1, 13):
        for _ in range(20):
            A = rng.standard_normal((n, n)) * 10.0 ** rng.uniform(-3, 3)
            T = schur(A, output="real")[0]
            d = 2.0 ** rng.integers(-20, 20, n)
            for M in (T, T * d[None, :] / d[:, None]):
                got = np.sort(_quasi_triangular_moduli(M))
                ref = np.sort(np.abs(np.linalg.eigvals(M)))
                np.testing.assert_allclose(got, ref, rtol=0, atol=4e-15 * ref.max())
    full = rng.standard_normal((5, 5))
    assert _quasi_triangular_moduli(full).size == 0
    real_pair = np.array([[1.0, 2.0], [0.5, 3.0]])  # a 2 x 2 block with real eigenvalues
    assert _quasi_triangular_moduli(real_pair).size == 0
    lam = np.abs(np.linalg.eigvals(full))
    assert characteristic_frequency(full) == pytest.approx(np.sqrt(lam.min() * lam.max()))
