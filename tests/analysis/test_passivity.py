"""Tests of nanoctl.analysis.passivity: MATLAB / python-control references, the raw SI
cantilever, indices as the values where passivity flips, certificates re-checked in original
units, frequency-domain cross-checks on dense grids, MIMO, bad input, solver failure."""

from pathlib import Path

import control
import numpy as np
import pytest

from nanoctl.analysis import PassivityOptions, PassivityStatus, is_passive, passivity_indices
from nanoctl.errors import NanoctlValueError, NotStableError, SolverError

from ._systems import B_CANTILEVER, K_CANTILEVER, M_CANTILEVER, build, cantilever, load, response

DATA = load("passivity")


@pytest.mark.parametrize("case", DATA["indices"], ids=lambda c: c["name"][:30])
def test_reference_indices(case):
    r = passivity_indices(build(case["system"]))
    assert r.status == PassivityStatus.OPTIMAL
    assert r.input_feedforward == pytest.approx(
        case["input_feedforward"], abs=case["input_feedforward_atol"]
    )
    assert r.output_feedback == pytest.approx(
        case["output_feedback"], abs=case["output_feedback_atol"]
    )
    assert r.is_passive is case["is_passive"]


@pytest.mark.parametrize("case", DATA["verdicts"], ids=lambda c: c["source"][-40:])
def test_reference_verdicts(case):
    assert is_passive(build(case["system"])) is case["is_passive"]


def _ff(G, nu):
    return control.parallel(G, control.ss([], [], [], [[-nu]], G.dt))


@pytest.mark.parametrize("case", DATA["boundaries"], ids=lambda c: c["source"][-30:])
def test_indices_are_where_passivity_flips(case):
    G = control.ss(build(case["system"]))
    r = passivity_indices(G)
    d = case["delta"]
    nu, rho = r.input_feedforward, r.output_feedback
    assert is_passive(_ff(G, nu - d * 1e-3)) is True
    assert is_passive(_ff(G, nu + d)) is False
    assert is_passive(control.feedback(G, rho - d * 1e-3, sign=1)) is True
    assert is_passive(control.feedback(G, rho + d, sign=1)) is False


def test_nu_equals_the_frequency_domain_minimum():
    G = control.tf([1.0, 1.0, 5.0, 0.1], [1.0, 2.0, 3.0, 4.0])
    r = passivity_indices(G)
    w = np.concatenate([[0.0], np.logspace(-4, 4, 200001)])
    grid = np.min(response(G, w)[:, 0, 0].real)
    assert r.input_feedforward <= grid + 1e-12
    assert r.input_feedforward == pytest.approx(grid, abs=1e-8)
    assert r.frequency_domain_nu == pytest.approx(r.input_feedforward, abs=1e-8)


# -- the SI-scaled cantilever, raw matrices -------------------------------------------------


def test_cantilever_force_to_velocity_is_passive_with_rho_equal_to_b():
    # Re G(jw) = b |G(jw)|^2 for G = s/(m s^2 + b s + k): u'y = b y'y exactly, rho = b
    r = passivity_indices(cantilever("velocity"))
    assert r.is_passive is True
    assert r.output_feedback == pytest.approx(B_CANTILEVER, rel=1e-2)  # the issue asks 1 %
    assert r.output_feedback == pytest.approx(B_CANTILEVER, rel=1e-5)  # what it delivers
    assert r.input_feedforward == pytest.approx(0.0, abs=1e-6 / B_CANTILEVER * 1e-6)
    assert r.certificate is not None and r.certificate.kyp_min_eigenvalue >= -1e-7


def test_cantilever_force_to_displacement_is_not_passive():
    G = cantilever("displacement")
    r = passivity_indices(G)
    assert r.is_passive is False
    assert r.output_feedback == -np.inf
    assert r.output_feedback_status == PassivityStatus.INFEASIBLE
    # nu = min Re G(jw), just above the resonance: compare with a dense grid
    wr = np.sqrt(K_CANTILEVER / M_CANTILEVER)
    w = np.linspace(wr * 0.99, wr * 1.01, 400001)
    grid = np.min(response(G, w)[:, 0, 0].real)
    assert r.input_feedforward == pytest.approx(grid, rel=1e-6)
    assert r.nu_frequency_rad_s == pytest.approx(
        w[np.argmin(response(G, w)[:, 0, 0].real)], rel=1e-6
    )


def _equilibrated_max_eig(K):
    d = 1.0 / np.sqrt(np.maximum(np.max(np.abs(K), axis=1), 1e-300))
    return float(np.max(np.linalg.eigvalsh(d[:, None] * K * d[None, :])))


def test_certificate_holds_in_original_si_units():
    # dV/dt <= u'y - rho y'y with V = x' P x, P in SI units, rebuilt from the raw matrices.
    # With D = 0 the lower-right KYP block is zero, so the certificate has the eliminated
    # form: P B = C'/2 (to rounding) and A'P + PA + rho C'C <= 0 (checked after a diagonal
    # congruence, which keeps the inertia)
    G = cantilever("velocity")
    r = passivity_indices(G)
    P = r.output_feedback_certificate.storage_matrix
    rho = r.output_feedback_certificate.index_value
    A, B, C = (np.asarray(X, dtype=float) for X in (G.A, G.B, G.C))
    np.testing.assert_allclose(P @ B, C.T / 2, atol=1e-7 * np.max(np.abs(C)))
    assert _equilibrated_max_eig(A.T @ P + P @ A + rho * C.T @ C) <= 1e-6
    assert np.min(np.linalg.eigvalsh(P)) >= -1e-9 * np.max(np.abs(P))
    # the storage is the mechanical energy: V = (k x^2 + m v^2) / 2 for the velocity output
    np.testing.assert_allclose(np.diag(P), [K_CANTILEVER / 2, M_CANTILEVER / 2], rtol=1e-6)


def test_discrete_indices_against_the_unit_circle():
    G = control.sample_system(control.tf([1.0, 1.0, 5.0, 0.1], [1.0, 2.0, 3.0, 4.0]), 0.1)
    r = passivity_indices(G)
    th = np.linspace(0.0, np.pi, 200001)
    grid = np.min(response(G, th / 0.1)[:, 0, 0].real)
    assert r.input_feedforward == pytest.approx(grid, abs=1e-7)


def test_mimo_passive_by_construction():
    # A + A' < 0 and B = C': P = I certifies passivity; nu = min eig He G(jw)
    rng = np.random.default_rng(3)
    X = rng.normal(size=(5, 5))
    A = -(X @ X.T + 0.5 * np.eye(5)) + (X - X.T)
    C = rng.normal(size=(2, 5))
    D = np.array([[0.3, 0.1], [-0.1, 0.2]])
    G = control.ss(A, C.T, C, D)
    r = passivity_indices(G)
    assert r.is_passive is True
    w = np.concatenate([[0.0], np.logspace(-3, 3, 20001)])
    Gw = response(G, w)
    H = 0.5 * (Gw + np.conj(np.swapaxes(Gw, 1, 2)))
    grid = min(np.min(np.linalg.eigvalsh(H)[:, 0]), np.min(np.linalg.eigvalsh(0.5 * (D + D.T))))
    assert r.input_feedforward <= grid + 1e-9
    assert r.input_feedforward == pytest.approx(grid, abs=1e-6)


def test_static_gain():
    r = passivity_indices(control.ss([], [], [], [[2.0]]))
    assert r.input_feedforward == pytest.approx(2.0)
    assert r.output_feedback == pytest.approx(0.5)  # u'y = 2 u^2 = y^2 / 2
    assert r.is_passive


def test_bad_input():
    with pytest.raises(NanoctlValueError, match="square"):
        passivity_indices(control.rss(3, 2, 1))
    with pytest.raises(NotStableError):
        passivity_indices(control.tf([1.0], [1.0, -2.0]))
    with pytest.raises(NanoctlValueError, match="NaN"):
        passivity_indices(control.ss([[-1.0]], [[np.nan]], [[1.0]], [[0.0]]))
    with pytest.raises(NanoctlValueError, match="improper"):
        passivity_indices(control.tf([1.0, 0.0, 0.0], [1.0, 1.0]))
    with pytest.raises(TypeError):
        PassivityOptions(tolerance=1.0)  # unknown option


def test_solver_failure_names_the_solver():
    with pytest.raises(SolverError, match="NOSUCHSOLVER") as info:
        passivity_indices(
            control.tf([1.0], [1.0, 1.0]), options=PassivityOptions(solver="NOSUCHSOLVER")
        )
    msg = str(info.value)
    assert "not installed" in msg and "try PassivityOptions(solver=" in msg  # cause, remedy
    assert msg.count("on the nu KYP LMI") == 1  # each failure reported once


@pytest.mark.parametrize(
    ("num", "den", "expected"),
    [
        ([1.0], [1.0, 0.0], True),  # integrator: lossless
        ([1.0, 0.0], [1.0, 0.0, 1.0], True),  # undamped spring-mass, force -> velocity
        ([1.0], [1.0, 0.0, 1.0], False),  # same, force -> displacement
        ([1.0], [1.0, 0.0, 0.0], False),  # double integrator
    ],
)
def test_poles_on_the_imaginary_axis(num, den, expected):
    # no level-set minimum exists; the verdict comes from a certificate or a probed witness
    assert is_passive(control.tf(num, den)) is expected


def test_a_non_optimal_solver_status_is_never_a_verdict(monkeypatch):
    # every LMI comes back 'optimal_inaccurate': a passive system must then be reported as
    # undetermined (is_passive None), with the status named, never as passive
    import cvxpy as cp

    def inaccurate(self, *args, **kwargs):
        self._status = cp.OPTIMAL_INACCURATE
        return None

    monkeypatch.setattr(cp.Problem, "solve", inaccurate)
    r = passivity_indices(control.tf([1.0], [1.0, 1.0]))
    assert r.is_passive is None
    assert r.status == PassivityStatus.UNDETERMINED
    assert "optimal_inaccurate" in r.message and "try" in r.message


# -- discrete admittance port (admittance helper's bug report) ------------------------------

PORTS = load("admittance_port")


def _port(case):
    return build(case["system"])


@pytest.mark.parametrize("case", PORTS["cases"], ids=lambda c: c["name"])
def test_discrete_port_minimum_of_re_g_away_from_the_poles(case):
    # Re G(e^{jwT}) has its minimum at 781 Hz (642 Hz), far from every pole, while the
    # level-set search started from the Nyquist value reported that value as the minimum
    # (-8.1e-5 at 1000 Hz: before_fix) and the LMI, which had the right nu, was then
    # called undetermined. Reference: dense grid + bounded refinement (data file).
    G = _port(case)
    r = passivity_indices(G)
    ref, f_ref = case["min_re_g_m_per_s_per_n"], case["min_frequency_hz"]
    assert r.frequency_domain_nu == pytest.approx(ref, abs=1e-12)  # evaluation noise 6e-14
    assert r.nu_frequency_rad_s / (2 * np.pi) == pytest.approx(f_ref, rel=1e-6)
    assert r.frequency_domain_nu < case["re_g_at_nyquist_m_per_s_per_n"] - 5e-5
    # the LMI index (Clarabel's accuracy: ~1e-10 here) and its status
    assert r.input_feedforward_status == PassivityStatus.OPTIMAL
    assert r.input_feedforward == pytest.approx(ref, abs=1e-9)
    assert r.input_feedforward_certificate is not None
    # verdict by a witness, re-evaluated independently at the reported frequency
    assert r.is_passive is False
    w = np.array([r.nu_frequency_rad_s])
    assert response(G, w)[0, 0, 0].real == pytest.approx(ref, abs=1e-12)
    # the system has a transmission zero outside the unit circle: no storage P >= 0
    # exists for any rho (proof in passivity._unstable_zero), hence rho = -inf, decided
    assert r.output_feedback == -np.inf
    assert r.output_feedback_status == PassivityStatus.INFEASIBLE
    assert r.status == PassivityStatus.OPTIMAL
    assert "transmission zero" in r.message


@pytest.mark.parametrize("case", PORTS["cases"], ids=lambda c: c["name"])
def test_discrete_port_passivity_flips_at_its_nu(case):
    # G - nu' is passive iff nu' <= nu: a KYP certificate above, a frequency witness below
    G = _port(case)
    nu = case["min_re_g_m_per_s_per_n"]
    shifted = control.ss(_ff(G, nu * 1.001))  # nu < 0: 0.1 % more feedthrough than needed
    above = passivity_indices(shifted)
    assert above.is_passive is True
    assert above.certificate is not None
    assert above.input_feedforward == pytest.approx(-nu * 1e-3, abs=1e-9)
    # the certificate in SI units: V(x) = x'Px with x'_{k+1} P x_{k+1} - x' P x <= u y
    A, B, C, D = (np.asarray(X, dtype=float) for X in (shifted.A, shifted.B, shifted.C, shifted.D))
    P = above.certificate.storage_matrix
    K = np.block([[A.T @ P @ A - P, A.T @ P @ B - C.T / 2], [B.T @ P @ A - C / 2, B.T @ P @ B - D]])
    assert _equilibrated_max_eig(0.5 * (K + K.T)) <= 1e-6
    assert np.min(np.linalg.eigvalsh(P)) >= -1e-9 * np.max(np.abs(P))
    assert passivity_indices(_ff(G, nu * 0.999)).is_passive is False


def test_non_minimum_phase_port_fails_dissipation_below_the_frequency_domain_rho():
    # Definition check of rho = -inf on the design port: Re(1/G) >= -12334 N s/m on the
    # unit circle (the value an LMI without P >= 0 returns), yet from rest the input that
    # minimises each step's supply u y + a y^2 (a = -rho) drives the unstable zero dynamics
    # (z = -1.05) and makes the accumulated supply negative: not dissipative at rho = -1e5
    case = next(c for c in PORTS["cases"] if c["name"] == "design")
    m = case["system"]["ss"]
    A, B, C, D = (np.array(m[k], dtype=float) for k in "ABCD")
    b, c, d = B[:, 0], C[0], float(D[0, 0])
    a = 1e5
    x, supply = np.zeros(A.shape[0]), []
    for k in range(400):
        cx = float(c @ x)
        u = 1.0 if k == 0 else -cx * (1 + 2 * a * d) / (2 * d * (1 + a * d))
        y = cx + d * u
        supply.append(u * y + a * y * y)
        x = A @ x + b * u
    assert supply[0] > 0 and np.cumsum(supply).min() < -1.0
    assert passivity_indices(_port(case)).output_feedback == -np.inf


def test_rho_is_minus_infinity_with_a_right_half_plane_zero_or_no_feedthrough():
    # (1 - s)/(s + 2): zero at s = 1. ZOH-sampled s/(s^2 + 0.2 s + 1): D = 0, y_k does not
    # depend on u_k. Both were 'undetermined' (solver failure / certificate rejected).
    for G, why in (
        (control.tf([-1.0, 1.0], [1.0, 2.0]), "right half-plane"),
        (control.c2d(control.tf([1.0, 0.0], [1.0, 0.2, 1.0]), 0.1, "zoh"), "D = 0"),
    ):
        r = passivity_indices(G)
        assert r.output_feedback == -np.inf, why
        assert r.output_feedback_status == PassivityStatus.INFEASIBLE
        assert r.is_passive is False and why in r.message
    # a minimum-phase system keeps its finite rho: (0.5 s + 4)/(s + 2), rho = min Re 1/G
    r = passivity_indices(control.tf([0.5, 4.0], [1.0, 2.0]))
    assert r.output_feedback == pytest.approx(0.5, abs=5e-6)


def test_level_crossings_next_to_the_value_at_infinity():
    # The root cause: at a level within 1e-12 of He D the Hamiltonian carries
    # B Rx^-1 Sx' ~ 1e12 and lost the crossings at w ~ 8 of the bilinear image of the port;
    # the extended pencil finds them. Checked against sign changes on a dense grid.
    from nanoctl.analysis._freqmap import continuous_view
    from nanoctl.analysis._levelset import level_crossings
    from nanoctl.analysis.lti import matrices

    case = next(c for c in PORTS["cases"] if c["name"] == "design")
    view = continuous_view(matrices(_port(case)))
    R = view.R
    he_d = float(R.D[0, 0])
    w = np.linspace(0.0, 40.0, 400001)
    re = response(control.ss(R.A, R.B, R.C, R.D), w)[:, 0, 0].real
    for eps in (1e-13, 4.6e-13, 1e-10):
        c = he_d - eps  # a level of Re G just below its value at infinity
        xs = level_crossings(R.A, R.B, np.zeros((R.n, R.n)), 0.5 * R.C.T, np.array([[he_d - c]]))
        grid = w[1:][np.diff(np.sign(re - c)) != 0]
        assert grid.size == 1  # one crossing in [0, 40]; the other at w ~ 1e5-1e6
        assert np.min(np.abs(np.abs(xs) - grid[0])) < 1e-3


@pytest.mark.parametrize(("sample", "point"), [(3034, "contact"), (3004, "contact")])
def test_sweep_user_port_rho_is_the_frequency_domain_minimum(sample, point):
    # Independent second algorithm: for a SISO port, u y >= rho y^2 for all signals iff
    # Re G(jw) >= rho |G(jw)|^2, i.e. rho = min over w of Re 1/G(jw) (a dense log grid of
    # the normalised realisation, refined by Brent). Two user ports of the robustness
    # sweep (analyses/robustness.toml, samples 3034 and 3004 at contact: 8 states, D = 0)
    # whose rho LMIs ended "reduced accuracy" with Clarabel's default settings, both
    # solves: the verified rho was then 4.6e-4 and 5.0e-5 (relative) low. The verified rho
    # is a lower bound (certificate) within 1e-5 of the minimum.
    from scipy.optimize import minimize_scalar

    from nanoctl.analysis.chain import _on_continuous
    from nanoctl.analysis.lti import matrices
    from nanoctl.analysis.scaling import normalize_matrices
    from nanoctl.linearize import user_port
    from nanoctl.models.chain import DirectChain
    from nanoctl.sweeps import apply_sample, draw, load_spec

    spec = load_spec(Path(__file__).resolve().parents[2] / "analyses" / "robustness.toml")
    params = apply_sample(spec, draw(spec, sample))
    chain, chain_c = DirectChain(params), DirectChain(params, rtws="continuous")
    G = user_port(chain_c, _on_continuous(chain_c, chain.operating_point(point)))
    r = passivity_indices(G)
    assert r.output_feedback_status == PassivityStatus.OPTIMAL and r.is_passive is True

    Rn, _t, _w0, su, sy = normalize_matrices(matrices(G, "G"), io="scalar")

    def re_inverse(log_w: float) -> float:
        s = 1j * 10.0**log_w
        g = Rn.C @ np.linalg.solve(s * np.eye(Rn.n) - Rn.A, Rn.B) + Rn.D
        return float((1.0 / g[0, 0]).real)

    log_w = np.linspace(-6.0, 6.0, 12001)
    values = np.array([re_inverse(x) for x in log_w])
    k = int(np.argmin(values))
    assert 0 < k < log_w.size - 1  # an interior minimum
    best = minimize_scalar(re_inverse, bracket=(log_w[k - 1], log_w[k], log_w[k + 1]), tol=1e-12)
    rho_ref = min(best.fun, values[k]) * float(su[0] / sy[0])
    assert r.output_feedback <= rho_ref * (1.0 + 1e-9)
    assert r.output_feedback == pytest.approx(rho_ref, rel=1e-5)


@pytest.mark.parametrize("n, m", [(8, 1), (5, 2), (3, 3), (1, 1)])
@pytest.mark.parametrize("psd", [False, True])
def test_direct_rho_data_is_the_dense_assembly_bit_for_bit(n, m, psd):
    # the index tables of _kyp_conic gather each coefficient with the arithmetic of the dense
    # assembly (the one checked against cvxpy's matrices in tests/test_sweep.py): the same
    # numbers, signs of zeros included, and the same sparsity pattern
    import scipy.sparse as sp

    from nanoctl.analysis import _kyp_conic as kc

    rng = np.random.default_rng(n * 10 + m)
    A, B, C = rng.standard_normal((n, n)), rng.standard_normal((n, m)), rng.standard_normal((m, n))
    A[0, -1] = 0.0  # an exact zero among the data
    M, b, q, cones = kc._dense(A, B, C, psd)
    rows, cols = kc._pattern(n, m, psd)
    ref = sp.csc_matrix((M[rows, cols], (rows, cols)), shape=M.shape)
    Ac, b2, q2, cones2 = kc.rho_problem_data(A, B, C, psd)
    assert np.array_equal(Ac.indptr, ref.indptr) and np.array_equal(Ac.indices, ref.indices)
    assert np.array_equal(Ac.data, ref.data)
    assert np.array_equal(np.signbit(Ac.data), np.signbit(ref.data))
    assert np.array_equal(b2, b) and np.array_equal(q2, q) and cones2 == cones
