"""Independent references for the property tests of :mod:`nanoctl.analysis`.

Nothing here imports nanoctl: the systems are generated with plain numpy (``default_rng``
seeded by family and seed), sampled with :func:`scipy.signal.cont2discrete`, and every
reference value is computed by a method of its own:

- a frequency grid evaluated in float64 (a plain batched ``numpy.linalg.solve`` on the
  realisation balanced by powers of two, which is exact) only *locates* the extrema and the
  sign changes: a log grid over the whole band plus, around every pole, zero and closed-loop
  pole, points spaced by a fraction of its real part (the resonance width);
- each candidate is polished in float64 (bounded Brent), then in 40-digit mpmath
  (:data:`MP`): Brent's minimiser on 40-digit values of the function, and an Illinois
  root finder for the crossings. A 40-digit value of G at a point is the solution of
  (z I - A) x = B refined iteratively with residuals computed in 40 digits (the float64 LU
  is only the preconditioner; :func:`mpmath.lu_solve` is the fallback), on the *original*
  matrices (the power-of-two balancing changes no bit of the transfer function);
- the H2 norm comes from a Lyapunov (Stein) equation solved in float64 (Kronecker form) and
  refined to 40 digits with residuals computed in mpmath;
- closed-loop stability from the closed-loop eigenvalues in float64 with a first-order
  error bound from the left and right eigenvectors, and mpmath eigenvalues where the bound
  does not decide;
- exact values where the physics gives them: 1 / b0 (H-infinity), b0 (rho), 0 (nu) and
  1 / sqrt(2 m1 b0) (H2) for a force -> velocity mass-spring chain damped only at its port;
  1 / b, b, 0 and 1 / sqrt(2 m b) for a damped mass 1 / (m s + b); nu = d for a sum of
  positive-real terms plus d, and nu = lambda_min((D + D') / 2) for A = -(R + J), C = B'.

Every reference value carries the absolute uncertainty that float64 data imply
(``unc_c``: each entry of A, B, C, D perturbed by one relative rounding, as a diagonal state
scaling does; ``unc_n``: the matrices perturbed by one rounding of their norm, as an
orthogonal change of coordinates computed in float64 does), in units of the machine
epsilon, so that a test can allow what no float64 algorithm can decide and nothing more
(see :func:`tolerance`).
"""

from __future__ import annotations

import itertools
import math
import os
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import mpmath
import numpy as np
import scipy.linalg as sla
from mpmath.libmp import from_float
from scipy.optimize import brentq, minimize_scalar
from scipy.signal import cont2discrete

MP = mpmath.MPContext()
"""The private 40-digit mpmath context of the references (the global ``mpmath.mp`` is left
alone)."""
MP.dps = 40

EPS = float(np.finfo(float).eps)
RTOL = 1e-6
"""The relative accuracy the tests require of nanoctl."""
FLOOR = 0.0 if os.environ.get("NANOCTL_PROPS_STRICT") else 4.0
"""Factor on n * eps * (float64 uncertainty of the data) allowed on top of :data:`RTOL`;
``NANOCTL_PROPS_STRICT=1`` sets it to 0 (a flat 1e-6)."""


# -- systems -------------------------------------------------------------------------------


@dataclass(frozen=True)
class System:
    """A generated (or reproducer) LTI system, as the float64 data the tests pass on.

    Attributes
    ----------
    name : str
        Unique key (``family-seed`` or ``family-seed-transform``).
    family : str
        Generator family.
    seed : int
        Generator seed.
    A, B, C, D : numpy.ndarray
        Realisation (the reference evaluates exactly these numbers).
    dt : float or None
        Sample period in s, None for continuous time.
    exact : dict
        Exact values known by construction: ``"hinf"``, ``"h2"``, ``"nu"``, ``"rho"``.
    integrator : bool
        A loop with a pole at s = 0 (z = 1) by construction.
    passive : bool or None
        Passive by construction (True), non-passive by construction (False), or unknown.
    tf : tuple of numpy.ndarray or None
        (num, den) coefficients when the system is given as a transfer function (the
        reference then evaluates the polynomials; A, B, C, D are a realisation of it).
    transform : str
        ``"orig"``, ``"diag"`` or ``"orth"``.
    """

    name: str
    family: str
    seed: int
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    dt: float | None = None
    exact: dict[str, float] = field(default_factory=dict)
    integrator: bool = False
    passive: bool | None = None
    tf: tuple[np.ndarray, np.ndarray] | None = None
    transform: str = "orig"

    @property
    def n(self) -> int:
        """Number of states."""
        return int(self.A.shape[0])

    @property
    def shape(self) -> tuple[int, int]:
        """(outputs, inputs)."""
        return int(self.D.shape[0]), int(self.D.shape[1])

    @property
    def siso(self) -> bool:
        """Whether the system has one input and one output."""
        return self.shape == (1, 1)

    def describe(self) -> dict[str, object]:
        """The data as JSON-ready lists (a reproducer)."""
        out: dict[str, object] = {"name": self.name, "dt": self.dt}
        if self.tf is not None:
            out["num"] = self.tf[0].tolist()
            out["den"] = self.tf[1].tolist()
        else:
            for k in "ABCD":
                out[k] = getattr(self, k).tolist()
        return out


_FAMILY_CODES = {
    "c_siso": 1,
    "c_loop": 2,
    "c_loop_int": 3,
    "d_siso": 4,
    "d_loop": 5,
    "c_mimo": 6,
    "d_mimo": 7,
    "pr_rj": 8,
    "pr_sum": 9,
    "pr_disc": 10,
    "si_chain": 11,
    "damped_mass": 12,
    "d_chain": 13,
}
FAMILIES = tuple(_FAMILY_CODES)


def rng_for(family: str, seed: int, salt: int = 0) -> np.random.Generator:
    """The generator of a family and seed (independent streams per family and salt)."""
    return np.random.default_rng([_FAMILY_CODES.get(family, 99), int(seed), int(salt)])


def _u(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(rng.uniform(lo, hi))


def _orthogonal(rng: np.random.Generator, n: int) -> np.ndarray:
    Q, R = np.linalg.qr(rng.normal(size=(n, n)))
    return Q * np.sign(np.diag(R))[None, :]


def _mixing(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    """A random well-conditioned T (condition number <= 10) and its inverse."""
    s = 10.0 ** rng.uniform(-0.5, 0.5, n)
    T = _orthogonal(rng, n) @ np.diag(s) @ _orthogonal(rng, n)
    return T, np.linalg.inv(T)


def _modal(
    rng: np.random.Generator, n: int, w_lo: float, w_hi: float, zeta_min: float = 1e-4
) -> np.ndarray:
    """Block-diagonal real modal matrix with n states: complex pairs of natural frequency
    10**U(log w_lo, log w_hi) and damping down to ``zeta_min`` (half of them below 1e-2),
    the rest real poles in the same band."""
    k_pairs = int(rng.integers(0, n // 2 + 1))
    if n >= 2 and k_pairs == 0 and rng.uniform() < 0.7:
        k_pairs = 1
    A = np.zeros((n, n))
    lw, hw = math.log10(w_lo), math.log10(w_hi)
    for i in range(k_pairs):
        wn = 10.0 ** _u(rng, lw, hw)
        if rng.uniform() < 0.5:
            zeta = 10.0 ** _u(rng, math.log10(zeta_min), -2.0)
        else:
            zeta = 10.0 ** _u(rng, -2.0, math.log10(0.9))
        sig, wd = -zeta * wn, wn * math.sqrt(1.0 - zeta * zeta)
        j = 2 * i
        A[j : j + 2, j : j + 2] = [[sig, wd], [-wd, sig]]
    for j in range(2 * k_pairs, n):
        A[j, j] = -(10.0 ** _u(rng, lw, hw))
    return A


def _band(rng: np.random.Generator) -> tuple[float, float]:
    wc = 10.0 ** _u(rng, -1.0, 2.0)
    span = 10.0 ** _u(rng, 0.0, 3.0)
    return wc / math.sqrt(span), wc * math.sqrt(span)


def _resp(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, s: complex) -> np.ndarray:
    return C @ np.linalg.solve(s * np.eye(A.shape[0]) - A, B.astype(complex)) + D


def _series(
    first: tuple[np.ndarray, ...], second: tuple[np.ndarray, ...]
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """second(first(u)): A = [[A1, 0], [B2 C1, A2]]."""
    A1, B1, C1, D1 = first
    A2, B2, C2, D2 = second
    n1, n2 = A1.shape[0], A2.shape[0]
    A = np.zeros((n1 + n2, n1 + n2))
    A[:n1, :n1] = A1
    A[n1:, :n1] = B2 @ C1
    A[n1:, n1:] = A2
    return A, np.vstack([B1, B2 @ D1]), np.hstack([D2 @ C1, C2]), D2 @ D1


def _random_plant(
    rng: np.random.Generator, n: int, p: int = 1, m: int = 1, *, rhp_zeros: bool = False
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float, float]:
    """A stable plant with n states (mixed by a well-conditioned similarity), optionally in
    series with first-order factors (s - z) / (s + q) (right-half-plane zeros); returns
    A, B, C, D (D = 0) and its band."""
    w_lo, w_hi = _band(rng)
    k_z = int(rng.integers(1, 3)) if (rhp_zeros and n >= 2) else 0
    k_z = min(k_z, n - 1)
    n0 = n - k_z
    A = _modal(rng, n0, w_lo, w_hi)
    B = rng.normal(size=(n0, m))
    C = rng.normal(size=(p, n0))
    sysm: tuple[np.ndarray, ...] = (A, B, C, np.zeros((p, m)))
    for _ in range(k_z):
        z = 10.0 ** _u(rng, math.log10(w_lo), math.log10(w_hi))
        q = 10.0 ** _u(rng, math.log10(w_lo), math.log10(w_hi))
        f = (np.array([[-q]]), np.array([[1.0]]), np.array([[-(z + q)]]), np.array([[1.0]]))
        sysm = _series(sysm, f)  # type: ignore[arg-type]
    A, B, C, D = sysm
    T, Ti = _mixing(rng, A.shape[0])
    return Ti @ A @ T, Ti @ B, C @ T, D, w_lo, w_hi


def _zoh(
    A: np.ndarray,
    B: np.ndarray,
    C: np.ndarray,
    D: np.ndarray,
    rng: np.random.Generator,
    stable: bool = True,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float]:
    """Zero-order-hold sampling with dt = 10**U(-3, 0.5) / (fastest pole): from poles near
    z = 1 (fast sampling of a slow mode) to poles beyond the Nyquist frequency; for a
    ``stable`` plant dt is redrawn until float64 decides the stability of the samples."""
    lam = np.abs(np.linalg.eigvals(A))
    wmax = float(lam.max()) if lam.size and lam.max() > 0 else 1.0
    for _attempt in range(50):
        dt = 10.0 ** _u(rng, -3.0, 0.5) / wmax
        Ad, Bd, Cd, Dd, _ = cont2discrete((A, B, C, D), dt, method="zoh")
        if not stable or decidably_stable(Ad, True):
            break
    return Ad, Bd, Cd, Dd, float(dt)


def _integrate(
    A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, k: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """k / s in series after a SISO plant (the integrator state exactly at s = 0)."""
    n = A.shape[0]
    Ai = np.zeros((n + 1, n + 1))
    Ai[:n, :n] = A
    Ai[n, :n] = C[0]
    Bi = np.vstack([B, D])
    Ci = np.zeros((1, n + 1))
    Ci[0, n] = k
    return Ai, Bi, Ci, np.zeros((1, 1))


def _loop(
    rng: np.random.Generator, integrator: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A SISO loop k G (or k G / s) with a gain crossover placed at a random frequency of the
    plant's band; 20 % with a negative gain (positive feedback), 30 % of the loops without
    an integrator with D != 0, 30 % with right-half-plane zeros."""
    n = int(rng.integers(1, 12 if integrator else 13))
    A, B, C, D, w_lo, w_hi = _random_plant(rng, n, rhp_zeros=rng.uniform() < 0.3)
    if not integrator and rng.uniform() < 0.3:
        D = np.array([[rng.normal() * abs(_resp(A, B, C, D, 1j * math.sqrt(w_lo * w_hi))[0, 0])]])
    wc = 10.0 ** _u(rng, math.log10(w_lo), math.log10(w_hi))
    g = abs(_resp(A, B, C, D, 1j * wc)[0, 0])
    if integrator:
        g /= wc
    k = (1.0 / g) * (-1.0 if rng.uniform() < 0.2 else 1.0)
    if integrator:
        return _integrate(A, B, C, D, k)
    return A, B, k * C, k * D


def _gen_c_siso(seed: int) -> System:
    rng = rng_for("c_siso", seed)
    n = int(rng.integers(1, 13))
    A, B, C, D, w_lo, w_hi = _random_plant(rng, n, rhp_zeros=rng.uniform() < 0.3)
    B = B * 10.0 ** _u(rng, -3.0, 3.0)
    if rng.uniform() < 0.5:
        D = np.array([[rng.normal() * abs(_resp(A, B, C, D, 1j * math.sqrt(w_lo * w_hi))[0, 0])]])
    return System(f"c_siso-{seed}", "c_siso", seed, A, B, C, D)


def _gen_d_siso(seed: int) -> System:
    rng = rng_for("d_siso", seed)
    n = int(rng.integers(1, 13))
    A, B, C, D, w_lo, w_hi = _random_plant(rng, n, rhp_zeros=rng.uniform() < 0.3)
    if rng.uniform() < 0.5:
        D = np.array([[rng.normal() * abs(_resp(A, B, C, D, 1j * math.sqrt(w_lo * w_hi))[0, 0])]])
    Ad, Bd, Cd, Dd, dt = _zoh(A, B, C, D, rng)
    return System(f"d_siso-{seed}", "d_siso", seed, Ad, Bd, Cd, Dd, dt)


def _gen_c_loop(seed: int) -> System:
    rng = rng_for("c_loop", seed)
    A, B, C, D = _loop(rng, integrator=False)
    return System(f"c_loop-{seed}", "c_loop", seed, A, B, C, D)


def _gen_c_loop_int(seed: int) -> System:
    rng = rng_for("c_loop_int", seed)
    A, B, C, D = _loop(rng, integrator=True)
    return System(f"c_loop_int-{seed}", "c_loop_int", seed, A, B, C, D, integrator=True)


def _gen_d_loop(seed: int) -> System:
    rng = rng_for("d_loop", seed)
    integ = seed % 2 == 1
    A, B, C, D = _loop(rng, integrator=integ)
    Ad, Bd, Cd, Dd, dt = _zoh(A, B, C, D, rng, stable=False)
    if integ:  # the integrator's column of exp(A dt) is e_n: keep the pole exactly at 1
        assert Ad[-1, -1] == 1.0 and not np.any(Ad[:-1, -1])
    return System(f"d_loop-{seed}", "d_loop", seed, Ad, Bd, Cd, Dd, dt, integrator=integ)


def _gen_mimo(seed: int, discrete: bool) -> System:
    fam = "d_mimo" if discrete else "c_mimo"
    rng = rng_for(fam, seed)
    p, m = [(2, 2), (3, 3), (2, 3), (3, 2)][seed % 4]
    n = int(rng.integers(2, 11))
    A, B, C, D, w_lo, w_hi = _random_plant(rng, n, p, m)
    if rng.uniform() < 0.5:
        g = np.linalg.norm(_resp(A, B, C, D, 1j * math.sqrt(w_lo * w_hi)), 2)
        D = rng.normal(size=(p, m)) * g
    if discrete:
        A, B, C, D, dt = _zoh(A, B, C, D, rng)
        return System(f"{fam}-{seed}", fam, seed, A, B, C, D, dt)
    return System(f"{fam}-{seed}", fam, seed, A, B, C, D)


def _gen_pr_rj(seed: int) -> System:
    """G = B' (s I + R + J)^-1 B + D0 with R > 0, J = -J', D0 >= 0 (positive real by
    construction: He G = B' M^-1 R M^-H B + He D0 >= He D0, M = j w I + R + J, with the
    infimum lambda_min(He D0) approached as w -> inf), in random coordinates."""
    rng = rng_for("pr_rj", seed)
    m = [1, 2, 3][seed % 3]
    n = int(rng.integers(1, 9))
    W = rng.normal(size=(n, n))
    R = 10.0 ** _u(rng, -2.0, 0.0) * W @ W.T / n + 10.0 ** _u(rng, -4.0, -2.0) * np.eye(n)
    K = rng.normal(size=(n, n)) * 10.0 ** _u(rng, 0.0, 2.0)
    w0 = 10.0 ** _u(rng, -2.0, 3.0)
    A = -w0 * (R + K - K.T)
    B = rng.normal(size=(n, m)) * math.sqrt(w0) * 10.0 ** _u(rng, -2.0, 2.0)
    case = (seed // 3) % 4
    if case == 0:
        D0 = np.zeros((m, m))
    elif case == 1:
        V = rng.normal(size=(m, m))
        D0 = V @ V.T * 10.0 ** _u(rng, -2.0, 0.0)
    elif case == 2:
        D0 = np.eye(m) * 10.0 ** _u(rng, -10.0, -6.0)
    else:  # singular, rank one: small integers times a power of two, every product exact
        v = rng.integers(1, 5, size=(m, 1)) * rng.choice([-1.0, 1.0], size=(m, 1))
        D0 = (v @ v.T) * 2.0 ** int(rng.integers(-10, 4)) if m > 1 else np.zeros((1, 1))
    nu = float(np.linalg.eigvalsh(0.5 * (D0 + D0.T)).min())
    if case == 3:
        nu = 0.0  # exactly (eigvalsh rounds it)
    C = B.T.copy()
    T, Ti = _mixing(rng, n)
    return System(
        f"pr_rj-{seed}",
        "pr_rj",
        seed,
        Ti @ A @ T,
        Ti @ B,
        C @ T,
        D0,
        exact={"nu": nu},
        passive=True,
    )


def _gen_pr_sum(seed: int) -> System:
    """d + sum r_i / (s + p_i) + sum c_k s / (s^2 + 2 zeta_k w_k s + w_k^2) (every term has a
    positive real part at every finite frequency, tending to 0 at infinity): nu = d exactly;
    d = 0, d > 0, and d = -1e-10 .. -1e-6 (not passive by that much) or -1e-3 .. -1e-1."""
    rng = rng_for("pr_sum", seed)
    wc = 10.0 ** _u(rng, -1.0, 3.0)
    blocks: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
    n_states = 0
    n_r = int(rng.integers(0, 4))
    n_c = int(rng.integers(0 if n_r else 1, 5))
    for _ in range(n_r):
        p, r = wc * 10.0 ** _u(rng, -1.5, 1.5), 10.0 ** _u(rng, -2.0, 2.0)
        blocks.append((np.array([[-p]]), np.array([[1.0]]), np.array([[r]])))
        n_states += 1
    for _ in range(n_c):
        w, c = wc * 10.0 ** _u(rng, -1.5, 1.5), 10.0 ** _u(rng, -2.0, 2.0) * wc
        zeta = 10.0 ** _u(rng, -4.0, -0.5)
        blocks.append(
            (
                np.array([[0.0, 1.0], [-w * w, -2.0 * zeta * w]]),
                np.array([[0.0], [1.0]]),
                np.array([[0.0, c]]),
            )
        )
        n_states += 2
    A = sla.block_diag(*[b[0] for b in blocks])
    B = np.vstack([b[1] for b in blocks])
    C = np.hstack([b[2] for b in blocks])
    g = float(np.max(np.abs(_resp(A, B, C, np.zeros((1, 1)), 1j * wc))))
    case = seed % 5
    d = {
        0: 0.0,
        1: 10.0 ** _u(rng, -3.0, 0.0) * g,
        2: -(10.0 ** _u(rng, -10.0, -6.0)) * g,
        3: 10.0 ** _u(rng, -10.0, -6.0) * g,
        4: -(10.0 ** _u(rng, -3.0, -1.0)) * g,
    }[case]
    T, Ti = _mixing(rng, n_states)
    return System(
        f"pr_sum-{seed}",
        "pr_sum",
        seed,
        Ti @ A @ T,
        Ti @ B,
        C @ T,
        np.array([[d]]),
        exact={"nu": d},
        passive=d >= 0.0,
    )


def _gen_pr_disc(seed: int) -> System:
    """Discrete, passive by construction with storage x'x: ||A|| < 1, C = 2 B'A and
    D = B'B + Delta, Delta >= 0 (the KYP block is diag(A'A - I, B'B - He D) <= 0); a quarter
    with Delta = -1e-10..-1e-6 I (passivity then decided by the reference's nu)."""
    rng = rng_for("pr_disc", seed)
    m = 1 + seed % 2
    n = int(rng.integers(1, 9))
    s = 1.0 - 10.0 ** rng.uniform(-4.0, -0.3, n)
    A = _orthogonal(rng, n) @ np.diag(s) @ _orthogonal(rng, n)
    B = rng.normal(size=(n, m)) * 0.5
    C = 2.0 * B.T @ A
    case = (seed // 2) % 4
    BB = B.T @ B
    if case == 0:
        Delta = np.zeros((m, m))
    elif case == 1:
        V = rng.normal(size=(m, m))
        Delta = V @ V.T * 10.0 ** _u(rng, -2.0, 0.0)
    elif case == 2:
        Delta = -(10.0 ** _u(rng, -10.0, -6.0)) * np.eye(m) * float(np.linalg.norm(BB))
    else:
        Delta = 10.0 ** _u(rng, -10.0, -6.0) * np.eye(m) * float(np.linalg.norm(BB))
    dt = 10.0 ** _u(rng, -4.0, -1.0)
    T, Ti = _mixing(rng, n)
    return System(
        f"pr_disc-{seed}",
        "pr_disc",
        seed,
        Ti @ A @ T,
        Ti @ B,
        C @ T,
        BB + Delta,
        dt,
        passive=True if case != 2 else None,
    )


def chain(
    masses: np.ndarray, couplings: np.ndarray, ground: np.ndarray, b0: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Force on mass 1 -> velocity of mass 1 of a mass-spring chain.

    Parameters
    ----------
    masses : numpy.ndarray
        Masses in kg.
    couplings : numpy.ndarray
        Springs between neighbours in N/m (one fewer than masses).
    ground : numpy.ndarray
        Springs to ground in N/m (0: none), one per mass.
    b0 : float
        The only damper, from mass 1 to ground, N s/m.

    Returns
    -------
    tuple of numpy.ndarray
        A, B, C, D; states: positions, then velocities.
    """
    N = masses.size
    K = np.diag(ground.astype(float))
    for i, k in enumerate(couplings):
        K[i, i] += k
        K[i + 1, i + 1] += k
        K[i, i + 1] -= k
        K[i + 1, i] -= k
    Minv = 1.0 / masses
    A = np.zeros((2 * N, 2 * N))
    A[:N, N:] = np.eye(N)
    A[N:, :N] = -Minv[:, None] * K
    A[N, N] = -b0 * Minv[0]
    B = np.zeros((2 * N, 1))
    B[N, 0] = Minv[0]
    C = np.zeros((1, 2 * N))
    C[0, N] = 1.0
    return A, B, C, np.zeros((1, 1))


def _gen_si_chain(seed: int) -> System:
    """SI chain of 1-6 masses (1e-12 .. 1 kg, springs 1e-2 .. 1e12 N/m, the last mass held by
    a spring to ground, others with probability 0.4), damped only at the port with damping
    ratio 1e-4 .. 1 at mass 1. Redrawn until every mode has a damping ratio >= 1e-7 and a
    stability float64 decides (:func:`decidably_stable`). Exact: ||G||inf = 1/b0,
    rho = b0, nu = 0, ||G||2 = 1/sqrt(2 m1 b0)."""
    rng = rng_for("si_chain", seed)
    for _attempt in range(50):
        N = int(rng.integers(1, 7))
        if seed % 3 == 0:  # independent SI values for every element
            m = 10.0 ** rng.uniform(-12.0, 0.0, N)
            kc = 10.0 ** rng.uniform(-2.0, 12.0, N - 1)
            kg = 10.0 ** rng.uniform(-2.0, 12.0, N)
        else:  # one SI scale per chain, elements within a factor 10 of it
            m0, k0 = 10.0 ** _u(rng, -12.0, 0.0), 10.0 ** _u(rng, -2.0, 12.0)
            m = m0 * 10.0 ** rng.uniform(-1.0, 1.0, N)
            kc = k0 * 10.0 ** rng.uniform(-1.0, 1.0, N - 1)
            kg = k0 * 10.0 ** rng.uniform(-1.0, 1.0, N)
        kg = np.where(rng.uniform(size=N) < 0.4, kg, 0.0)
        if kg[-1] == 0.0:
            kg[-1] = _ground_spring(rng, kc, kg)
        k1 = kg[0] + (kc[0] if N > 1 else 0.0)
        b0 = 2.0 * 10.0 ** _u(rng, -4.0, 0.0) * math.sqrt(k1 * m[0])
        A, B, C, D = chain(m, kc, kg, b0)
        lam = np.linalg.eigvals(sla.matrix_balance(A, permute=False)[0])
        zeta = -lam.real / np.abs(lam)
        if np.all(zeta >= 1e-7) and decidably_stable(A, False):
            break
    else:  # pragma: no cover - the draw above always succeeds for the seeds used
        raise RuntimeError(f"si_chain {seed}: no chain with decidable damping")
    return System(
        f"si_chain-{seed}", "si_chain", seed, A, B, C, D, exact=port_exact(A, B), passive=True
    )


def port_exact(A: np.ndarray, B: np.ndarray) -> dict[str, float]:
    """Exact values of a force -> velocity network damped only at its port.

    Parameters
    ----------
    A, B : numpy.ndarray
        The realisation of :func:`chain` as rounded (the port velocity is state N = n/2):
        m1 = 1 / B[N], b0 = -A[N, N] / B[N].

    Returns
    -------
    dict
        ``hinf`` = 1/b0, ``rho`` = b0, ``nu`` = 0, ``h2`` = 1/sqrt(2 m1 b0), each computed
        in 40 digits and rounded once.
    """
    N = A.shape[0] // 2
    a, b = MP.mpf(float(A[N, N])), MP.mpf(float(B[N, 0]))
    return {
        "hinf": float(b / -a),
        "rho": float(-a / b),
        "nu": 0.0,
        "h2": float(b / MP.sqrt(-2 * a)),
    }


def _ground_spring(rng: np.random.Generator, kc: np.ndarray, kg: np.ndarray) -> float:
    """A ground spring for the last mass, at the scale of the chain's other springs."""
    ks = np.concatenate([kc, kg[kg > 0]])
    k = float(np.exp(np.mean(np.log(ks)))) if ks.size else 10.0 ** _u(rng, -2.0, 12.0)
    return k * 10.0 ** _u(rng, -1.0, 1.0)


def _gen_damped_mass(seed: int) -> System:
    """F -> v of a mass on a damper, 1 / (m s + b): rho = b, nu = 0, ||G||inf = 1/b (at DC),
    ||G||2 = 1/sqrt(2 m b), all exactly."""
    rng = rng_for("damped_mass", seed)
    m = 10.0 ** _u(rng, -12.0, 0.0)
    b = m * 10.0 ** _u(rng, -3.0, 6.0)
    A, B, C, D = np.array([[-b / m]]), np.array([[1.0 / m]]), np.array([[1.0]]), np.zeros((1, 1))
    Ap = np.zeros((2, 2))  # port_exact reads the port state n/2: embed the one state there
    Ap[1, 1] = A[0, 0]
    exact = port_exact(Ap, np.array([[0.0], [B[0, 0]]]))
    return System(f"damped_mass-{seed}", "damped_mass", seed, A, B, C, D, exact=exact, passive=True)


def decidably_stable(A: np.ndarray, discrete: bool, factor: float = 10.0) -> bool:
    """Whether float64 data decide the stability of A (the generators redraw what they do
    not).

    Parameters
    ----------
    A : numpy.ndarray
        State matrix.
    discrete : bool
        Unit circle (True) or left half-plane (False).
    factor : float
        Required margin in units of the bound.

    Returns
    -------
    bool
        Every eigenvalue inside by more than ``factor`` times its first-order error bound
        n eps ||A_bal|| / s_i (s_i = |y_i' x_i| of unit left and right eigenvectors of the
        balanced matrix).
    """
    Ab = sla.matrix_balance(A, permute=False)[0]
    lam, vl, vr = sla.eig(Ab, left=True, right=True)
    sc = np.abs(np.sum(np.conj(vl) * vr, axis=0)) / (
        np.linalg.norm(vl, axis=0) * np.linalg.norm(vr, axis=0)
    )
    bound = A.shape[0] * EPS * np.linalg.norm(Ab, 2) / np.maximum(sc, 1e-300)
    margin = (1.0 - np.abs(lam)) if discrete else -lam.real
    return bool(np.all(margin > factor * bound))


def _gen_d_chain(seed: int) -> System:
    """The SI chain of the same seed sampled with a zero-order hold, dt = 10**U(-4, 0.3) /
    (fastest pole): SI-scaled discrete data, from poles near z = 1 to beyond Nyquist (dt
    redrawn until float64 decides the stability, see :func:`decidably_stable`)."""
    c = _gen_si_chain(seed)
    rng = rng_for("d_chain", seed)
    lam = np.abs(np.linalg.eigvals(sla.matrix_balance(c.A, permute=False)[0]))
    for _attempt in range(50):
        dt = 10.0 ** _u(rng, -4.0, 0.3) / float(lam.max())
        Ad, Bd, Cd, Dd, _ = cont2discrete((c.A, c.B, c.C, c.D), dt, method="zoh")
        if decidably_stable(Ad, True):
            break
    else:  # pragma: no cover - not reached for the seeds used
        raise RuntimeError(f"d_chain {seed}: no decidable sample period")
    return System(f"d_chain-{seed}", "d_chain", seed, Ad, Bd, Cd, Dd, float(dt))


_GENERATORS: dict[str, Callable[[int], System]] = {
    "c_siso": _gen_c_siso,
    "c_loop": _gen_c_loop,
    "c_loop_int": _gen_c_loop_int,
    "d_siso": _gen_d_siso,
    "d_loop": _gen_d_loop,
    "c_mimo": lambda s: _gen_mimo(s, False),
    "d_mimo": lambda s: _gen_mimo(s, True),
    "pr_rj": _gen_pr_rj,
    "pr_sum": _gen_pr_sum,
    "pr_disc": _gen_pr_disc,
    "si_chain": _gen_si_chain,
    "damped_mass": _gen_damped_mass,
    "d_chain": _gen_d_chain,
}

_SYSTEMS: dict[tuple[str, int], System] = {}


def generate(family: str, seed: int) -> System:
    """The system of a family and seed (memoised).

    Parameters
    ----------
    family : str
        One of :data:`FAMILIES`.
    seed : int
        Seed (``numpy.random.default_rng([family code, seed, 0])``).

    Returns
    -------
    System
        The generated data, with the exact values its construction gives.
    """
    key = (family, int(seed))
    if key not in _SYSTEMS:
        _SYSTEMS[key] = _GENERATORS[family](int(seed))
    return _SYSTEMS[key]


TRANSFORMS = ("orig", "diag", "orth")


def transformed(sys: System, transform: str) -> System:
    """The same transfer function in other state coordinates.

    Parameters
    ----------
    sys : System
        The original system.
    transform : str
        ``"orig"`` (unchanged), ``"diag"`` (T = diag(10**U(-9, 9))) or ``"orth"`` (a random
        orthogonal T); A_new = T A T^-1, B_new = T B, C_new = C T^-1, seeded by the system.

    Returns
    -------
    System
        The transformed data (each entry rounded once: the references stay those of the
        original data, the tolerances account for the rounding, :func:`tolerance`).
    """
    if transform == "orig":
        return sys
    rng = rng_for(sys.family, sys.seed, salt=1 + TRANSFORMS.index(transform))
    n = sys.n
    if transform == "diag":
        t = 10.0 ** rng.uniform(-9.0, 9.0, n)
        A = t[:, None] * sys.A / t[None, :]
        B = t[:, None] * sys.B
        C = sys.C / t[None, :]
    elif transform == "orth":
        Q = _orthogonal(rng, n)
        A, B, C = Q @ sys.A @ Q.T, Q @ sys.B, sys.C @ Q.T
    else:
        raise ValueError(transform)
    return replace(sys, name=f"{sys.name}-{transform}", A=A, B=B, C=C, tf=None, transform=transform)


def from_tf(
    name: str, num: list[float], den: list[float], dt: float | None = None, **kw: object
) -> System:
    """A system given by its transfer function.

    Parameters
    ----------
    name : str
        Unique name.
    num, den : list of float
        Coefficients, highest power first (the reference evaluates these exactly).
    dt : float, optional
        Sample period in s (None: continuous).
    **kw
        Further :class:`System` fields.

    Returns
    -------
    System
        With ``tf`` set; A, B, C, D is the controllable canonical realisation (float64, used
        only to place the grid).
    """
    num_a = np.atleast_1d(np.asarray(num, dtype=float))
    den_a = np.atleast_1d(np.asarray(den, dtype=float))
    nd = den_a.size - 1
    num_p = np.concatenate([np.zeros(den_a.size - num_a.size), num_a]) / den_a[0]
    den_p = den_a / den_a[0]
    d = num_p[0]
    r = num_p[1:] - d * den_p[1:]
    A = np.zeros((nd, nd))
    if nd:
        A[0, :] = -den_p[1:]
        A[1:, :-1] = np.eye(nd - 1)
    B = np.zeros((nd, 1))
    if nd:
        B[0, 0] = 1.0
    C = r.reshape(1, nd)
    return System(name, "reproducer", 0, A, B, C, np.array([[d]]), dt, tf=(num_a, den_a), **kw)  # type: ignore[arg-type]


# -- evaluation ------------------------------------------------------------------------------


def _to_mp(X: np.ndarray) -> np.ndarray:
    """Object array of 40-digit numbers, exactly the float64 (or complex128) values."""
    X = np.asarray(X)
    if np.iscomplexobj(X):
        mk = MP.make_mpc
        flat = [mk((from_float(float(v.real)), from_float(float(v.imag)))) for v in X.ravel()]
    else:
        mkf = MP.make_mpf
        flat = [mkf(from_float(float(v))) for v in X.ravel()]
    out = np.empty(X.shape, dtype=object)
    out.ravel()[:] = flat
    return out


def _horner(coeffs: list[object], z: object) -> object:
    """The polynomial with coefficients ``coeffs`` (highest power first) at z."""
    acc = MP.mpf(0)
    for c in coeffs:
        acc = acc * z + c
    return acc


def _to_c(X: np.ndarray) -> np.ndarray:
    return np.array([complex(v) for v in X.ravel()], dtype=complex).reshape(X.shape)


def _mp_maxabs(X: np.ndarray) -> object:
    return max((abs(v) for v in X.ravel()), default=MP.mpf(0))


class Evaluator:
    """G at physical frequencies (rad/s) or points of the complex plane: float64 batched on
    a grid, 40-digit at single points.

    Parameters
    ----------
    sys : System
        The system; the realisation is balanced by powers of two (exact) for the float64
        solves, the 40-digit values are those of the data to 40 digits.
    """

    def __init__(self, sys: System) -> None:
        self.sys = sys
        self.dt = sys.dt
        self.p, self.m = sys.shape
        self.n = sys.n
        if sys.tf is not None:
            self.num = [MP.mpf(float(c)) for c in sys.tf[0]]
            self.den = [MP.mpf(float(c)) for c in sys.tf[1]]
            self.num64, self.den64 = sys.tf
        if self.n:
            _, (scale, _perm) = sla.matrix_balance(sys.A, permute=False, separate=True)
        else:
            scale = np.ones(0)
        self.scale = scale
        self.Ab = sys.A * scale[None, :] / scale[:, None]
        self.Bb = sys.B / scale[:, None]
        self.Cb = sys.C * scale[None, :]
        self.D = sys.D
        self.Am, self.Bm, self.Cm, self.Dm = (_to_mp(X) for X in (self.Ab, self.Bb, self.Cb, sys.D))
        self.evals = 0

    # points
    def z64(self, w: np.ndarray) -> np.ndarray:
        """The complex points of frequencies w (rad/s), float64."""
        w = np.asarray(w, dtype=float)
        return 1j * w if self.dt is None else np.exp(1j * w * self.dt)

    def zmp(self, w: object) -> object:
        """The complex point of frequency w (rad/s), 40 digits."""
        wm = MP.mpf(w)
        return MP.mpc(0, wm) if self.dt is None else MP.expj(wm * MP.mpf(self.dt))

    # float64
    def response64(self, w: np.ndarray) -> np.ndarray:
        """G at the frequencies w, shape (k, p, m), float64."""
        return self.at64(self.z64(w))

    def at64(self, z: np.ndarray) -> np.ndarray:
        """G at the complex points z, shape (k, p, m), float64."""
        z = np.atleast_1d(np.asarray(z, dtype=complex))
        if self.sys.tf is not None:
            with np.errstate(all="ignore"):
                v = np.polyval(self.num64, z) / np.polyval(self.den64, z)
            return v.reshape(-1, 1, 1)
        if self.n == 0:
            return np.broadcast_to(self.D, (z.size, self.p, self.m)).astype(complex)
        out = np.empty((z.size, self.p, self.m), dtype=complex)
        eye = np.eye(self.n)
        with np.errstate(all="ignore"):
            for i in range(0, z.size, 4096):
                zz = z[i : i + 4096]
                M = zz[:, None, None] * eye - self.Ab
                try:
                    X = np.linalg.solve(M, np.broadcast_to(self.Bb, (zz.size, self.n, self.m)))
                except np.linalg.LinAlgError:
                    X = np.stack([np.linalg.lstsq(Mi, self.Bb, rcond=None)[0] for Mi in M])
                out[i : i + zz.size] = self.Cb @ X + self.D
        return out

    # 40 digits
    def response_mp(self, w: object) -> np.ndarray:
        """G at frequency w (rad/s), (p, m) object array of 40-digit complex numbers."""
        z = self.zmp(w)
        return self.at_mp(z)

    def at_mp(self, z: object) -> np.ndarray:
        """G at the complex point z (a 40-digit number), (p, m) object array."""
        self.evals += 1
        if self.sys.tf is not None:
            N = _horner(self.num, z)
            Dn = _horner(self.den, z)
            out = np.empty((1, 1), dtype=object)
            out[0, 0] = N / Dn
            return out
        if self.n == 0:
            return self.Dm.copy()
        z64 = complex(z)
        M64 = z64 * np.eye(self.n) - self.Ab
        X = None
        try:
            lu = sla.lu_factor(M64, check_finite=False)
            if np.all(np.isfinite(lu[0])) and np.min(np.abs(np.diag(lu[0]))) > 0:
                X = self._refine(z, lu)
        except (ValueError, np.linalg.LinAlgError):
            X = None
        if X is None:
            Mm = MP.matrix(self.n, self.n)
            for i in range(self.n):
                for j in range(self.n):
                    Mm[i, j] = (z if i == j else 0) - self.Am[i, j]
            X = np.empty((self.n, self.m), dtype=object)
            for j in range(self.m):
                try:
                    col = MP.lu_solve(Mm, MP.matrix([self.Bm[i, j] for i in range(self.n)]))
                except ZeroDivisionError:  # z is a pole: G is infinite there
                    out = np.empty((self.p, self.m), dtype=object)
                    out[...] = MP.mpc(MP.inf, 0)
                    return out
                for i in range(self.n):
                    X[i, j] = col[i]
        return self.Cm.dot(X) + self.Dm

    def _refine(self, z: object, lu: tuple[np.ndarray, np.ndarray]) -> np.ndarray | None:
        """(z I - A)^-1 B to 40 digits by iterative refinement, or None if it stalls."""
        X64 = sla.lu_solve(lu, self.Bb.astype(complex), check_finite=False)
        X = _to_mp(X64)
        prev = None
        for _ in range(30):
            R = self.Bm - (X * z - self.Am.dot(X))
            dX = sla.lu_solve(lu, _to_c(R), check_finite=False)
            if not np.all(np.isfinite(dX)):
                return None
            X = X + _to_mp(dX)
            X64 = X64 + dX
            size = float(np.max(np.abs(dX)))
            xs = float(np.max(np.abs(X64)))
            if xs == 0.0:
                return X
            q = size / prev if prev else 1e-3
            if q >= 0.5:
                return None
            if size * max(q, 1e-12) / (1.0 - q) <= 1e-36 * xs:
                return X
            prev = size
        return None

    # conditioning of the data
    def uncertainty(self, z: complex) -> tuple[float, float]:
        """Absolute perturbation of G(z) (2-norm) per unit relative perturbation of the data:
        componentwise (every entry of A, B, C, D by its own relative rounding, and z by
        its rounding) and normwise (each matrix by its norm). Multiply by eps."""
        if self.sys.tf is not None and np.isinf(z):
            u = float(abs(self.D[0, 0]))
            return u, u
        if self.sys.tf is not None:
            az = abs(z)
            N = np.polyval(self.num64, z)
            Dn = np.polyval(self.den64, z)
            sn = np.polyval(np.abs(self.num64), az)
            sd = np.polyval(np.abs(self.den64), az)
            g = abs(N / Dn)
            u = g * (sn / abs(N) if N != 0 else 0.0) + g * sd / abs(Dn)
            return float(u), float(u)
        if self.n == 0:
            u = float(np.linalg.norm(self.D, 2))
            return u, u
        if np.isinf(z):
            u = float(np.linalg.norm(np.abs(self.D), 2))
            return u, u
        A, B, C, D = self.sys.A, self.sys.B, self.sys.C, self.sys.D
        M = z * np.eye(self.n) - A
        with np.errstate(all="ignore"):
            X = np.linalg.solve(M, B.astype(complex))  # R B
            Y = np.linalg.solve(M.T, C.T.astype(complex)).T  # C R
        aX, aY = np.abs(X), np.abs(Y)
        comp = aY @ np.abs(A) @ aX + aY @ np.abs(B) + np.abs(C) @ aX + np.abs(D)
        if self.dt is not None:
            comp = comp + abs(z) * aY @ aX
        uc = float(np.linalg.norm(comp, 2))
        nX, nY = np.linalg.norm(X, 2), np.linalg.norm(Y, 2)
        un = (
            nY * np.linalg.norm(A, 2) * nX
            + nY * np.linalg.norm(B, 2)
            + np.linalg.norm(C, 2) * nX
            + np.linalg.norm(D, 2)
            + (abs(z) * nY * nX if self.dt is not None else 0.0)
        )
        return uc, float(un)

    def uncertainty_balanced(self, z: complex) -> float:
        """Absolute perturbation of G(z) per unit relative perturbation of each matrix of the
        balanced realisation by its norm (what an algorithm that balances and then mixes
        states, e.g. by a Schur form, cannot avoid; structural zeros are not kept). Multiply
        by eps."""
        if self.sys.tf is not None or self.n == 0 or np.isinf(z):
            return float(np.linalg.norm(self.D, 2))
        M = z * np.eye(self.n) - self.Ab
        with np.errstate(all="ignore"):
            X = np.linalg.solve(M, self.Bb.astype(complex))
            Y = np.linalg.solve(M.T, self.Cb.T.astype(complex)).T
        nX, nY = np.linalg.norm(X, 2), np.linalg.norm(Y, 2)
        return float(
            nY * np.linalg.norm(self.Ab, 2) * nX
            + nY * np.linalg.norm(self.Bb, 2)
            + np.linalg.norm(self.Cb, 2) * nX
            + np.linalg.norm(self.D, 2)
        )

    def derivative64(self, w: float) -> np.ndarray:
        """dG/dw at frequency w (rad/s), float64 (p, m)."""
        z = complex(self.z64(np.array([w]))[0])
        dz = 1j if self.dt is None else 1j * self.dt * z
        if self.sys.tf is not None:
            N, Dn = np.polyval(self.num64, z), np.polyval(self.den64, z)
            dN, dD = np.polyval(np.polyder(self.num64), z), np.polyval(np.polyder(self.den64), z)
            return np.array([[(dN * Dn - N * dD) / Dn**2 * dz]])
        if self.n == 0:
            return np.zeros((self.p, self.m), dtype=complex)
        M = z * np.eye(self.n) - self.Ab
        X = np.linalg.solve(M, self.Bb.astype(complex))
        Y = np.linalg.solve(M.T, self.Cb.T.astype(complex)).T
        return -(Y @ X) * dz

    # the features of the frequency axis
    def poles64(self) -> np.ndarray:
        """Poles (float64; only to place the grid)."""
        if self.sys.tf is not None:
            return np.roots(self.den64)
        return np.linalg.eigvals(self.Ab) if self.n else np.zeros(0)

    def zeros64(self) -> np.ndarray:
        """Transmission zeros of a SISO system (float64; only to place the grid)."""
        if self.sys.tf is not None:
            return np.roots(np.trim_zeros(self.num64, "f")) if np.any(self.num64) else np.zeros(0)
        if not self.sys.siso or self.n == 0:
            return np.zeros(0)
        n = self.n
        M = np.block([[self.Ab, self.Bb], [self.Cb, self.D]])
        N = np.zeros_like(M)
        N[:n, :n] = np.eye(n)
        with np.errstate(all="ignore"):
            z = sla.eigvals(M, N)
        return z[np.isfinite(z) & (np.abs(z) < 1e250)]

    def closed_loop_poles64(self) -> np.ndarray:
        """Poles of 1 / (1 + L) of a SISO loop (float64; only to place the grid)."""
        if self.sys.tf is not None:
            num = np.concatenate([np.zeros(self.den64.size - self.num64.size), self.num64])
            return np.roots(self.den64 + num)
        E = 1.0 + self.D[0, 0]
        if E == 0.0 or self.n == 0:
            return np.zeros(0)
        return np.linalg.eigvals(self.Ab - self.Bb @ self.Cb / E)


# -- the frequency grid ----------------------------------------------------------------------


def _s_plane(ev: Evaluator, pts: np.ndarray) -> np.ndarray:
    """Poles or zeros as s-plane points (a discrete point z as log(z) / dt)."""
    pts = np.asarray(pts, dtype=complex)
    pts = pts[np.isfinite(pts)]
    if ev.dt is None:
        return pts
    pts = pts[np.abs(pts) > 0]
    return np.log(pts) / ev.dt


def _dedupe(w: np.ndarray) -> np.ndarray:
    """Sorted, with points closer than 1e-12 relative merged (rounding-level duplicates
    would make noise look like local extrema with a bracket of one ulp)."""
    w = np.unique(w)
    if w.size < 2:
        return w
    keep = np.ones(w.size, dtype=bool)
    last = w[0]
    for i in range(1, w.size):
        if w[i] - last <= 1e-12 * abs(w[i]):
            keep[i] = False
        else:
            last = w[i]
    return w[keep]


def grid(ev: Evaluator, features: np.ndarray) -> np.ndarray:
    """Frequencies (rad/s, > 0, below pi/dt for a discrete system): 40 points per decade from
    1e-4 times the slowest to 1e4 times the fastest feature (the Nyquist frequency for a
    discrete system, where a linear grid of 2000 points is added), and around every feature
    s (|Im s| and |s|) points spaced by |Re s| / 4 within 8 |Re s| and log-spaced beyond."""
    s = _s_plane(ev, features)
    mags = np.abs(s)
    scale = float(mags.max()) if mags.size else 1.0
    big = mags[mags > 1e-12 * max(scale, 1e-300)]
    lo = 1e-4 * float(big.min()) if big.size else 1e-4
    hi = 1e4 * float(big.max()) if big.size else 1e4
    if ev.dt is not None:
        hi = math.pi / ev.dt
        lo = min(lo, 1e-6 * hi)
    parts = [np.logspace(math.log10(lo), math.log10(hi), int(40 * math.log10(hi / lo)) + 2)]
    if ev.dt is not None:
        parts.append(np.linspace(0.0, hi, 2001)[1:])
    t_in = np.linspace(-8.0, 8.0, 65)
    keep = (mags > 1e-12 * max(scale, 1e-300)) & (s.imag >= 0)  # one of each conjugate pair
    for p in s[keep]:
        r = abs(p.real)
        for c in {abs(p.imag), abs(p)}:
            if c <= 0.0:
                continue
            rr = max(r, 1e-15 * c)
            t_out = np.logspace(math.log10(8.0), math.log10(max(8.0, 0.9 * c / rr)), 40)
            parts.append(c + rr * np.concatenate([t_in, t_out, -t_out]))
    w = _dedupe(np.concatenate(parts))
    w = w[(w > 0) & (w >= lo * 0.999)]
    if ev.dt is not None:
        w = w[w < hi * (1 - 1e-12)]
    else:
        w = w[w <= hi]
    return w


# -- scalar frequency functions ------------------------------------------------------------


def _sigma64(G: np.ndarray) -> np.ndarray:
    if G.shape[1] == 1 or G.shape[2] == 1:
        return np.sqrt(np.sum(np.abs(G) ** 2, axis=(1, 2)))
    return np.linalg.svd(G, compute_uv=False)[:, 0]


def sigma_mp(G: np.ndarray) -> object:
    """The largest singular value of a (p, m) object array of 40-digit numbers."""
    if G.shape[0] == 1 or G.shape[1] == 1:
        return MP.sqrt(MP.fsum(abs(v) ** 2 for v in G.ravel()))
    H = MP.matrix(G.shape[1], G.shape[1])
    for i in range(G.shape[1]):
        for j in range(G.shape[1]):
            H[i, j] = MP.fsum(MP.conj(G[k, i]) * G[k, j] for k in range(G.shape[0]))
    ev = MP.eighe(H, eigvals_only=True)
    return MP.sqrt(max(max(ev), MP.mpf(0)))


def _nu64(G: np.ndarray) -> np.ndarray:
    if G.shape[1] == 1:
        return G[:, 0, 0].real
    H = 0.5 * (G + np.conj(np.swapaxes(G, 1, 2)))
    return np.linalg.eigvalsh(H)[:, 0]


def _nu_mp(G: np.ndarray) -> object:
    if G.shape[1] == 1:
        return MP.re(G[0, 0])
    m = G.shape[0]
    H = MP.matrix(m, m)
    for i in range(m):
        for j in range(m):
            H[i, j] = (G[i, j] + MP.conj(G[j, i])) / 2
    return min(MP.eighe(H, eigvals_only=True))


@dataclass(frozen=True)
class Kind:
    """A real function of the frequency response: float64 vectorised and 40-digit, and the
    derivative of its value with respect to G (for the uncertainty)."""

    f64: Callable[[np.ndarray], np.ndarray]
    fmp: Callable[[np.ndarray], object]
    sens: Callable[[complex], float]
    """|d phi / d G| at a SISO value G (MIMO: 1)."""


def frequency_function(name: str, skew: float = 0.0) -> Kind:
    """A real function of the frequency response.

    Parameters
    ----------
    name : str
        ``"sigma"`` (largest singular value), ``"nu"`` (lambda_min of He G), ``"rho"``
        (Re 1/G), ``"sm"`` (|1 + L|), ``"disk"`` (|1/(1 + L) + (skew - 1)/2|), ``"gain"``
        (log |L|) or ``"phase"`` (Im L / |L|).
    skew : float
        Disk skew (``"disk"`` only).

    Returns
    -------
    Kind
        Its float64 (vectorised) and 40-digit versions and its sensitivity to G.
    """
    c = 0.5 * (skew - 1.0)
    cm = MP.mpf(c)
    if name == "sigma":
        return Kind(_sigma64, sigma_mp, lambda g: 1.0)
    if name == "nu":
        return Kind(_nu64, _nu_mp, lambda g: 1.0)
    if name == "rho":
        return Kind(
            lambda G: (1.0 / G[:, 0, 0]).real,
            lambda G: MP.re(1 / G[0, 0]),
            lambda g: 1.0 / abs(g) ** 2 if g != 0 else math.inf,
        )
    if name == "sm":
        return Kind(lambda G: np.abs(1.0 + G[:, 0, 0]), lambda G: abs(1 + G[0, 0]), lambda g: 1.0)
    if name == "disk":
        return Kind(
            lambda G: np.abs(1.0 / (1.0 + G[:, 0, 0]) + c),
            lambda G: abs(1 / (1 + G[0, 0]) + cm),
            lambda g: 1.0 / abs(1.0 + g) ** 2 if g != -1 else math.inf,
        )
    if name == "gain":
        return Kind(
            lambda G: np.log(np.abs(G[:, 0, 0])),
            lambda G: MP.log(abs(G[0, 0])),
            lambda g: 1.0 / abs(g) if g != 0 else math.inf,
        )
    if name == "phase":
        return Kind(
            lambda G: G[:, 0, 0].imag / np.abs(G[:, 0, 0]),
            lambda G: MP.im(G[0, 0]) / abs(G[0, 0]),
            lambda g: 1.0 / abs(g) if g != 0 else math.inf,
        )
    raise ValueError(name)


# -- 1-D search in 40 digits ------------------------------------------------------------------


def _mp_brent_min(f: Callable[[object], object], a: object, b: object, xtol: object) -> object:
    """Brent's local minimiser (golden section and parabolic steps) on [a, b] in 40 digits;
    returns the abscissa."""
    cg = (3 - MP.sqrt(5)) / 2
    x = w = v = a + cg * (b - a)
    fx = fw = fv = f(x)
    d = e = MP.mpf(0)
    for _ in range(200):
        xm = (a + b) / 2
        tol = xtol
        t2 = 2 * tol
        if abs(x - xm) <= t2 - (b - a) / 2:
            break
        p = q = r = MP.mpf(0)
        if abs(e) > tol:
            r = (x - w) * (fx - fv)
            q = (x - v) * (fx - fw)
            p = (x - v) * q - (x - w) * r
            q = 2 * (q - r)
            if q > 0:
                p = -p
            else:
                q = -q
            r, e = e, d
        if abs(p) < abs(q * r / 2) and p > q * (a - x) and p < q * (b - x):
            d = p / q
            u = x + d
            if (u - a) < t2 or (b - u) < t2:
                d = tol if x < xm else -tol
        else:
            e = (b - x) if x < xm else (a - x)
            d = cg * e
        u = x + (d if abs(d) >= tol else (tol if d > 0 else -tol))
        fu = f(u)
        if fu <= fx:
            if u < x:
                b = x
            else:
                a = x
            v, fv, w, fw, x, fx = w, fw, x, fx, u, fu
        else:
            if u < x:
                a = u
            else:
                b = u
            if fu <= fw or w == x:
                v, fv, w, fw = w, fw, u, fu
            elif fu <= fv or v in (x, w):
                v, fv = u, fu
    return x


def _mp_polish_min(f: Callable[[object], object], x: float, a: float, b: float) -> object:
    """The minimiser of f near x (a float64 estimate) in [a, b], in 40 digits: a parabola
    through f(x - h), f(x), f(x + h) when f(x) is the smallest of the three (h = 1e-6 of the
    bracket), else Brent's method on brackets growing from +/- h to [a, b]."""
    am, bm, xm = MP.mpf(a), MP.mpf(b), MP.mpf(x)
    h = MP.mpf(max(1e-6 * (b - a), 1e-14 * abs(x)))
    if xm - h > am and xm + h < bm:
        f0, fl, fr = f(xm), f(xm - h), f(xm + h)
        if f0 <= fl and f0 <= fr:
            den = fr - 2 * f0 + fl
            if den > 0:
                u = xm - h * (fr - fl) / (2 * den)
                return u if f(u) <= f0 else xm
            return xm
    for _expand in range(8):
        lo, hi = max(xm - h, am), min(xm + h, bm)
        xtol = max((hi - lo) * MP.mpf(1e-6), MP.mpf(1e-17) * abs(xm))
        xr = _mp_brent_min(f, lo, hi, xtol)
        at_edge = (xr - lo < 4 * xtol and lo > am) or (hi - xr < 4 * xtol and hi < bm)
        if not at_edge:
            return xr
        xm, h = xr, h * 30
    return xr


def _mp_root(
    f: Callable[[object], object], a: object, b: object, fa: object, fb: object, xtol: object
) -> object:
    """Illinois (modified regula falsi) root of f in [a, b] with f(a) f(b) < 0, 40 digits."""
    side = 0
    for _ in range(200):
        if abs(b - a) <= xtol:
            break
        c = (a * fb - b * fa) / (fb - fa)
        fc = f(c)
        if fc == 0:
            return c
        if (fc > 0) == (fb > 0):
            b, fb = c, fc
            if side == -1:
                fa = fa / 2
            side = -1
        else:
            a, fa = c, fc
            if side == 1:
                fb = fb / 2
            side = 1
    return (a + b) / 2


# -- extrema and roots -------------------------------------------------------------------------


@dataclass(frozen=True)
class Extremum:
    """A polished extremum of a frequency function.

    Attributes
    ----------
    value : float
        The function's value there (40-digit, rounded).
    frequency : float
        rad/s (0, ``inf`` or pi/dt at the ends).
    unc_c, unc_n : float
        Its absolute uncertainty per unit eps (componentwise, normwise data perturbation).
    runner_up : float
        The best value of any other local extremum (for the uniqueness of the frequency).
    decided : bool
        False when the value is not determined by the float64 data even to within the
        uncertainty (e.g. rho of a system whose G(0) is zero to rounding: its sign, and
        with it Re(1/G) near w = 0, is the rounding's).
    """

    value: float
    frequency: float
    unc_c: float
    unc_n: float
    runner_up: float = float("nan")
    decided: bool = True


@dataclass(frozen=True)
class Root:
    """A polished crossing (root of a frequency function).

    Attributes
    ----------
    frequency : float
        rad/s.
    L : complex
        The response there (40-digit, rounded).
    w_unc_c, w_unc_n : float
        Absolute uncertainty of the frequency per unit eps (componentwise, normwise).
    L_unc_c, L_unc_n : float
        Absolute uncertainty of L there per unit eps.
    dlog_dw : complex
        d log L / d w there (for the uncertainty of quantities derived at the crossing).
    """

    frequency: float
    L: complex
    w_unc_c: float
    w_unc_n: float
    L_unc_c: float
    L_unc_n: float
    dlog_dw: complex


def _ends(ev: Evaluator, integrator: bool) -> list[tuple[float, object, complex]]:
    """The end points of the frequency axis as (w, z 40-digit, z float64)."""
    out: list[tuple[float, object, complex]] = []
    if ev.dt is None:
        if not integrator:
            out.append((0.0, MP.mpc(0), 0j))
        out.append((math.inf, None, complex(math.inf)))
    else:
        if not integrator:
            out.append((0.0, MP.mpc(1), 1 + 0j))
        out.append((math.pi / ev.dt, MP.mpc(-1), -1 + 0j))
    return out


def _value_at_end(ev: Evaluator, kind: Kind, zm: object) -> object:
    G = ev.Dm if zm is None else ev.at_mp(zm)
    return kind.fmp(G)


def _unc(ev: Evaluator, kind: Kind, z: complex) -> tuple[float, float]:
    uc, un = ev.uncertainty(z)
    if ev.sys.siso:
        g = complex(ev.D[0, 0]) if np.isinf(z) else complex(ev.at64(np.array([z]))[0, 0, 0])
        s = kind.sens(g)
        return uc * s, un * s
    return uc, un


def extremum(
    ev: Evaluator,
    kind: Kind,
    w: np.ndarray,
    *,
    sense: int,
    integrator: bool = False,
    ends: bool = True,
) -> Extremum:
    """The global maximum (``sense`` = 1) or minimum (-1) of the function over the
    frequency axis: grid, float64 polish of every local extremum, 40-digit Brent polish of
    the ones within 1e-4 of the best, and the end points evaluated in 40 digits."""
    with np.errstate(all="ignore"):
        v = sense * kind.f64(ev.response64(w))
    v = np.where(np.isfinite(v), v, -np.inf)
    cand: list[tuple[float, float, float, float]] = []  # (value64, x, a, b)
    k = v.size
    loc = [
        i
        for i in range(k)
        if (i == 0 or v[i] >= v[i - 1]) and (i == k - 1 or v[i] >= v[i + 1]) and np.isfinite(v[i])
    ]
    loc = sorted(loc, key=lambda i: -v[i])[:12]

    def f64(x: float) -> float:
        with np.errstate(all="ignore"):
            r = float(sense * kind.f64(ev.response64(np.array([x])))[0])
        return r if np.isfinite(r) else -np.inf

    for i in loc:
        a = w[max(i - 1, 0)]
        b = w[min(i + 1, k - 1)]
        if b > a:
            res = minimize_scalar(
                lambda x: -f64(x), bounds=(a, b), method="bounded", options={"xatol": 1e-14 * b}
            )
            x, fx = float(res.x), -float(res.fun)
            if fx < v[i]:
                x, fx = float(w[i]), float(v[i])
        else:
            x, fx = float(w[i]), float(v[i])
        cand.append((fx, x, float(a), float(b)))
    cand.sort(key=lambda c: -c[0])
    scale = max((abs(c[0]) for c in cand), default=1.0)
    best_val: object = None
    best_w = math.nan
    others: list[float] = []

    def fm(x: object) -> object:
        return -sense * kind.fmp(ev.response_mp(x))

    for j, (fx, x, a, b) in enumerate(cand):
        if j >= 4 or (j > 0 and fx < cand[0][0] - 1e-6 * max(scale, 1e-300)):
            others.append(fx * sense)
            continue
        xr = _mp_polish_min(fm, x, a, b)
        val = -fm(xr)
        if best_val is None or val > best_val:
            if best_val is not None:
                others.append(float(best_val) * sense)
            best_val, best_w = val, float(xr)
        else:
            others.append(float(val) * sense)
    if ends:
        for we, zm, _z64 in _ends(ev, integrator):
            val = sense * _value_at_end(ev, kind, zm)
            if not MP.isfinite(val):
                continue
            if best_val is None or val >= best_val:
                if best_val is not None:
                    others.append(float(best_val) * sense)
                best_val, best_w = val, we
            else:
                others.append(float(val) * sense)
    assert best_val is not None
    if np.isinf(best_w):
        zc = complex(math.inf)
    elif ev.dt is not None and best_w >= math.pi / ev.dt:
        zc = -1 + 0j
    else:
        zc = complex(ev.z64(np.array([best_w]))[0])
    uc, un = _unc(ev, kind, zc)
    runner = max(others) if sense > 0 and others else (min(others) if others else math.nan)
    return Extremum(float(best_val) * sense, best_w, uc, un, runner)


def roots(
    ev: Evaluator, kind: Kind, w: np.ndarray, *, ambiguous: list[str]
) -> list[tuple[float, object]]:
    """Every sign change of the function on the frequency axis, polished in 40 digits:
    (frequency, 40-digit frequency). Near-zero local extrema between grid points are
    polished first so that a pair of close crossings is not stepped over; an extremum whose
    sign float64 cannot decide is reported in ``ambiguous``."""
    with np.errstate(all="ignore"):
        f = kind.f64(ev.response64(w))
    ok = np.isfinite(f)
    w, f = w[ok], f[ok]
    pts: list[tuple[float, float]] = list(zip(w.tolist(), f.tolist(), strict=True))

    def f64(x: float) -> float:
        with np.errstate(all="ignore"):
            return float(kind.f64(ev.response64(np.array([x])))[0])

    def fm(x: object) -> object:
        return kind.fmp(ev.response_mp(x))

    extra: list[tuple[float, float]] = []
    k = f.size
    for i in range(1, k - 1):
        if not (np.sign(f[i - 1]) == np.sign(f[i]) == np.sign(f[i + 1])):
            continue
        if abs(f[i]) > 0.05:
            continue
        sgn = 1.0 if f[i] > 0 else -1.0
        if not (sgn * f[i] <= sgn * f[i - 1] and sgn * f[i] <= sgn * f[i + 1]):
            continue
        res = minimize_scalar(
            lambda x, s=sgn: s * f64(x),
            bounds=(w[i - 1], w[i + 1]),
            method="bounded",
            options={"xatol": 1e-14 * w[i + 1]},
        )
        x, v64 = float(res.x), sgn * float(res.fun)
        zc = complex(ev.z64(np.array([x]))[0])
        uc, _un = _unc(ev, kind, zc)
        thr = max(1e-8, 100 * max(ev.n, 1) * EPS * uc)
        if sgn * v64 > thr:
            continue  # the extremum keeps its sign by more than float64 can blur
        xm = _mp_polish_min(lambda t, s=sgn: s * fm(t), x, float(w[i - 1]), float(w[i + 1]))
        vm = fm(xm)
        if abs(vm) <= 100 * max(ev.n, 1) * EPS * uc:
            ambiguous.append(f"near-tangent extremum {float(vm):.3g} at {float(xm):.12g} rad/s")
        if sgn * vm < 0:
            extra.append((float(xm), float(vm)))
    pts = sorted(pts + extra)
    out: list[tuple[float, object]] = []
    for (a, fa), (b, fb) in itertools.pairwise(pts):
        if fa == 0.0:
            fa = f64(a)
        if not ((fa < 0 < fb) or (fb < 0 < fa)):
            continue
        try:
            r = brentq(f64, a, b, xtol=1e-300, rtol=4 * EPS, maxiter=200)
        except ValueError:
            r = 0.5 * (a + b)
        rm = MP.mpf(r)
        am_full, bm_full = MP.mpf(a), MP.mpf(b)
        d = MP.mpf(1e-13) * rm
        found = None
        for _ in range(12):
            lo, hi = max(rm - d, am_full), min(rm + d, bm_full)
            flo, fhi = fm(lo), fm(hi)
            if (flo < 0 < fhi) or (fhi < 0 < flo):
                found = _mp_root(fm, lo, hi, flo, fhi, MP.mpf(1e-6) * (hi - lo) + 1e-30 * rm)
                break
            if lo == am_full and hi == bm_full:
                break
            d *= 100
        if found is None:
            ambiguous.append(f"no 40-digit sign change around {r:.12g} rad/s")
            continue
        out.append((float(found), found))
    return out


# -- references --------------------------------------------------------------------------------


def tolerance(value: float, unc: float, n: int, rtol: float = RTOL) -> float:
    """The absolute tolerance of a compared value.

    Parameters
    ----------
    value : float
        The reference value.
    unc : float
        Its float64 uncertainty per eps (:class:`Extremum`).
    n : int
        Number of states.
    rtol : float
        Relative part.

    Returns
    -------
    float
        rtol |value| + FLOOR n eps unc.
    """
    return rtol * abs(value) + FLOOR * max(n, 1) * EPS * unc


@dataclass
class _Cache:
    ev: Evaluator
    grid: np.ndarray | None = None
    items: dict[str, object] = field(default_factory=dict)


_CACHES: dict[str, _Cache] = {}


def evaluator(sys: System) -> Evaluator:
    """The (memoised) :class:`Evaluator` of a system, shared by its references."""
    return _cache(sys).ev


def _cache(sys: System) -> _Cache:
    c = _CACHES.get(sys.name)
    if c is None:
        c = _Cache(Evaluator(sys))
        _CACHES[sys.name] = c
    return c


def _system_grid(sys: System, loop: bool) -> np.ndarray:
    c = _cache(sys)
    key = "grid-loop" if loop else "grid"
    if key not in c.items:
        ev = c.ev
        poles = ev.poles64()
        feats = [poles]
        others = [ev.zeros64()] if sys.siso else []
        if loop:
            others.append(ev.closed_loop_poles64())
        ps = np.abs(_s_plane(ev, poles))
        top = 1e6 * float(ps.max()) if ps.size and ps.max() > 0 else 1e12
        for z in others:  # a finite image of an infinite zero of the pencil is dropped
            zs = _s_plane(ev, z)
            feats.append(z[np.isfinite(z)][np.abs(zs) <= top] if zs.size else z)
        w = grid(ev, np.concatenate(feats))
        if loop and sys.integrator:
            # |L| grows without bound towards w = 0: extend down until |L| > 10 there
            lo = float(w[0])
            with np.errstate(all="ignore"):
                while abs(ev.response64(np.array([lo]))[0, 0, 0]) < 10.0 and lo > 1e-250:
                    lo *= 1e-2
            if lo < w[0]:
                w = _dedupe(np.concatenate([np.logspace(math.log10(lo), math.log10(w[0]), 200), w]))
        c.items[key] = w
    return c.items[key]  # type: ignore[return-value]


def hinf_reference(sys: System) -> Extremum:
    """The H-infinity norm of a stable system.

    Parameters
    ----------
    sys : System
        Stable, any shape.

    Returns
    -------
    Extremum
        sup over frequency (ends included) of the largest singular value, where, and its
        uncertainty.
    """
    c = _cache(sys)
    if "hinf" not in c.items:
        c.items["hinf"] = extremum(
            c.ev, frequency_function("sigma"), _system_grid(sys, False), sense=1
        )
    return c.items["hinf"]  # type: ignore[return-value]


def nu_reference(sys: System) -> Extremum:
    """The input-feedforward passivity index of a stable square system.

    Parameters
    ----------
    sys : System
        Stable and square.

    Returns
    -------
    Extremum
        inf over frequency (ends included) of lambda_min((G + G^H) / 2), where, and its
        uncertainty.
    """
    c = _cache(sys)
    if "nu" not in c.items:
        c.items["nu"] = extremum(c.ev, frequency_function("nu"), _system_grid(sys, False), sense=-1)
    return c.items["nu"]  # type: ignore[return-value]


def rho_reference(sys: System) -> Extremum:
    """The frequency-domain output-feedback index of a stable SISO system.

    Parameters
    ----------
    sys : System
        Stable SISO.

    Returns
    -------
    Extremum
        inf over frequency of Re(1 / G) (the largest rho with Re G >= rho |G|^2; the
        index itself for rho >= 0, an upper bound of it below 0), the limit at infinity
        from the Markov parameters (-inf for relative degree >= 2).
    """
    c = _cache(sys)
    if "rho" not in c.items:
        ev = c.ev
        ex = extremum(ev, frequency_function("rho"), _system_grid(sys, False), sense=-1, ends=False)
        # ends: w = 0 (or z = +-1) by value, w -> inf (continuous) by the expansion of 1 / G
        vals = [(ex.value, ex.frequency, ex.unc_c, ex.unc_n)]
        decided = True
        for we, zm, z64 in _ends(ev, False):
            if zm is None:
                d = ev.Dm[0, 0]
                if d != 0:
                    lim = MP.re(1 / d)
                else:
                    cb = ev.Cm.dot(ev.Bm)[0, 0]
                    if cb == 0:
                        lim = -MP.inf
                    else:
                        cab = ev.Cm.dot(ev.Am.dot(ev.Bm))[0, 0]
                        lim = -cab / cb**2
                vals.append((float(lim), we, 0.0, 0.0))
            else:
                G = ev.at_mp(zm)[0, 0]
                ga, _gn = ev.uncertainty(z64)
                # G at the end within what the rounding of the data allows (the tolerance
                # floor): the sign of 1/G there, and so rho, is not decided by the data
                if abs(G) > max(FLOOR, 1.0) * max(sys.n, 1) * EPS * ga:
                    uc, un = _unc(ev, frequency_function("rho"), z64)
                    vals.append((float(MP.re(1 / G)), we, uc, un))
                elif G != 0:  # an exact zero (structural) keeps its limit; noise does not
                    decided = False
        best = min(vals, key=lambda t: t[0])
        c.items["rho"] = Extremum(best[0], best[1], best[2], best[3], decided=decided)
    return c.items["rho"]  # type: ignore[return-value]


def h2_reference(sys: System) -> tuple[float, float, float]:
    """The H2 norm of a stable system.

    Parameters
    ----------
    sys : System
        Stable, any shape.

    Returns
    -------
    tuple of float
        sqrt(trace(C W C' (+ D D'))) with A W + W A' + B B' = 0 (A W A' - W + B B' = 0; W
        solved in float64, Kronecker form, and refined to 40 digits with residuals computed
        in mpmath; where that does not converge, the Schur method in 40 digits,
        :func:`_gramian_schur_mp`), ``inf`` for a continuous system with D != 0; and its
        uncertainty per eps, componentwise and normwise.
    """
    c = _cache(sys)
    if "h2" in c.items:
        return c.items["h2"]  # type: ignore[return-value]
    ev = c.ev
    if sys.dt is None and np.any(sys.D != 0.0):
        c.items["h2"] = (math.inf, 0.0, 0.0)
        return c.items["h2"]  # type: ignore[return-value]
    n = sys.n
    A, B, C = ev.Ab, ev.Bb, ev.Cb
    eye = np.eye(n)
    if sys.dt is None:
        K = np.kron(eye, A) + np.kron(A, eye)
    else:
        K = np.kron(A, A) - np.eye(n * n)
    lu = sla.lu_factor(K)
    Q = B @ B.T
    W64 = sla.lu_solve(lu, -Q.reshape(-1, order="F")).reshape((n, n), order="F")
    Wm = _to_mp(0.5 * (W64 + W64.T))
    Qm = ev.Bm.dot(ev.Bm.T)
    prev = None
    for _ in range(40):
        if sys.dt is None:
            R = ev.Am.dot(Wm) + Wm.dot(ev.Am.T) + Qm
        else:
            R = ev.Am.dot(Wm).dot(ev.Am.T) - Wm + Qm
        R64 = np.array([float(v) for v in R.ravel()]).reshape(n, n)
        E = sla.lu_solve(lu, -R64.reshape(-1, order="F")).reshape((n, n), order="F")
        E = 0.5 * (E + E.T)
        Wm = Wm + _to_mp(E)
        size = float(np.max(np.abs(E)))
        ws = float(_mp_maxabs(Wm))
        q = size / prev if prev else 1e-3
        if q >= 0.9 or not np.isfinite(size):
            Wm = _gramian_schur_mp(ev.Am, ev.Bm, sys.dt is not None)
            break
        if size * max(q, 1e-12) / (1.0 - q) <= 1e-34 * ws:
            break
        prev = size
    else:
        Wm = _gramian_schur_mp(ev.Am, ev.Bm, sys.dt is not None)
    tr = MP.fsum(ev.Cm.dot(Wm).dot(ev.Cm.T).diagonal())
    if sys.dt is not None:
        tr += MP.fsum(ev.Dm.dot(ev.Dm.T).diagonal())
    value = float(MP.sqrt(tr)) if tr > 0 else 0.0
    # uncertainty of H2^2 to first order, d(H2^2) = 2 tr(Y dA W) (+ B, C, D terms) with Y
    # the observability Gramian: componentwise (each entry perturbed relatively) and
    # normwise (each matrix by its norm), on the balanced realisation; halved for H2
    W = np.array([float(v) for v in Wm.ravel()]).reshape(n, n)
    if sys.dt is None:
        Kt = np.kron(eye, A.T) + np.kron(A.T, eye)
    else:
        Kt = np.kron(A.T, A.T) - np.eye(n * n)
    Y = np.linalg.solve(Kt, -(C.T @ C).reshape(-1, order="F")).reshape((n, n), order="F")
    D = sys.D
    WAY = (W @ A.T @ Y) if sys.dt is not None else (W @ Y)
    uc2 = (
        2 * np.sum(np.abs(A) * np.abs(WAY.T))
        + 2 * np.sum(np.abs(B) * np.abs(Y @ B))
        + 2 * np.sum(np.abs(C) * np.abs(C @ W))
        + (2 * np.sum(D * D) if sys.dt is not None else 0.0)
    )
    nA, nB, nC = (np.linalg.norm(X, 2) for X in (A, B, C))
    nW, nY = np.linalg.norm(W, 2), np.linalg.norm(Y, 2)
    un2 = 2 * nY * nA * nW * (nA if sys.dt is not None else 1) + 2 * nY * nB**2 + 2 * nC**2 * nW
    if sys.dt is not None:
        un2 += 2 * np.linalg.norm(D, 2) ** 2
    unc_c = 0.5 * uc2 / value if value > 0 else math.inf
    unc_n = 0.5 * un2 / value if value > 0 else math.inf
    c.items["h2"] = (value, float(unc_c), float(unc_n))
    return c.items["h2"]  # type: ignore[return-value]


def _gramian_schur_mp(Am: np.ndarray, Bm: np.ndarray, discrete: bool) -> np.ndarray:
    """The controllability Gramian entirely in 40 digits (Bartels-Stewart on the complex
    Schur form A = Q T Q^H: T Y + Y T^H = -F, or T Y T^H - Y = -F, F = Q^H B B' Q, solved
    entry by entry from the bottom right), for when the float64-preconditioned refinement
    does not converge."""
    n = Am.shape[0]
    Q, T = MP.schur(MP.matrix(Am.tolist()))
    Qa = np.array([[Q[i, j] for j in range(n)] for i in range(n)], dtype=object)
    Ta = np.array([[T[i, j] for j in range(n)] for i in range(n)], dtype=object)
    Qh = np.array([[MP.conj(Qa[j, i]) for j in range(n)] for i in range(n)], dtype=object)
    Bt = Qh.dot(Bm)
    F = Bt.dot(np.array([[MP.conj(v) for v in row] for row in Bt], dtype=object).T)
    Tc = np.array([[MP.conj(v) for v in row] for row in Ta], dtype=object)
    Y = np.empty((n, n), dtype=object)
    for i in range(n - 1, -1, -1):
        for j in range(n - 1, -1, -1):
            acc = -F[i, j]
            if discrete:
                for k in range(i, n):
                    for m in range(j, n):
                        if k == i and m == j:
                            continue
                        acc -= Ta[i, k] * Y[k, m] * Tc[j, m]
                Y[i, j] = acc / (Ta[i, i] * Tc[j, j] - 1)
            else:
                for k in range(i + 1, n):
                    acc -= Ta[i, k] * Y[k, j]
                for m in range(j + 1, n):
                    acc -= Y[i, m] * Tc[j, m]
                Y[i, j] = acc / (Ta[i, i] + Tc[j, j])
    W = Qa.dot(Y).dot(Qh)
    return np.array([[MP.re(W[i, j]) for j in range(n)] for i in range(n)], dtype=object)


@dataclass(frozen=True)
class LoopReference:
    """The classical margins of a SISO loop by definition (unit negative feedback).

    Attributes
    ----------
    gain_crossovers : list of Root
        Every |L| = 1 crossing, by frequency.
    phase_crossovers : list of tuple
        Every -180 degree crossing as (frequency, |L|, frequency uncertainty per eps
        (componentwise, normwise), gain uncertainty per eps (componentwise, normwise)),
        including the ends (w = 0 without integrator, inf, pi/dt) where L is real and
        negative.
    ambiguous : list of str
        Why a crossing count cannot be decided in float64 (empty when it can).
    stability_margin : Extremum
        min over w of |1 + L|.
    closed_loop_stable : bool or None
        From the closed-loop eigenvalues (None: not decidable).
    """

    gain_crossovers: list[Root]
    phase_crossovers: list[tuple[float, float, float, float, float, float]]
    ambiguous: list[str]
    stability_margin: Extremum
    closed_loop_stable: bool | None


def _root_info(ev: Evaluator, kind: Kind, wr: float, wm: object, phase: bool) -> Root:
    L = complex(ev.response_mp(wm)[0, 0])
    z = complex(ev.z64(np.array([wr]))[0])
    uc, un = ev.uncertainty(z)
    dL = complex(ev.derivative64(wr)[0, 0])
    dlog = dL / L
    slope = abs(dlog.imag) if phase else abs(dlog.real)
    luc, lun = uc, un
    if slope == 0.0:
        wuc = wun = math.inf
    else:
        wuc, wun = (uc / abs(L)) / slope, (un / abs(L)) / slope
    return Root(wr, L, wuc, wun, luc, lun, dlog)


def loop_reference(sys: System) -> LoopReference:
    """The classical margins of a SISO loop by definition.

    Parameters
    ----------
    sys : System
        SISO loop (unit negative feedback); ``integrator`` marks a pole at s = 0 (z = 1).

    Returns
    -------
    LoopReference
        Every crossover, the stability margin, closed-loop stability.
    """
    c = _cache(sys)
    if "loop" in c.items:
        return c.items["loop"]  # type: ignore[return-value]
    ev = c.ev
    w = _system_grid(sys, True)
    amb: list[str] = []
    gk, pk = frequency_function("gain"), frequency_function("phase")
    gcs = [_root_info(ev, gk, wr, wm, False) for wr, wm in roots(ev, gk, w, ambiguous=amb)]
    pcs: list[tuple[float, float, float, float, float, float]] = []
    for wr, wm in roots(ev, pk, w, ambiguous=amb):
        r = _root_info(ev, pk, wr, wm, True)
        if r.L.real < 0:
            gu_c = r.L_unc_c / abs(r.L) + abs(r.dlog_dw.real) * r.w_unc_c
            gu_n = r.L_unc_n / abs(r.L) + abs(r.dlog_dw.real) * r.w_unc_n
            pcs.append((wr, abs(r.L), r.w_unc_c, r.w_unc_n, gu_c * abs(r.L), gu_n * abs(r.L)))
    for we, zm, z64 in _ends(ev, sys.integrator):
        Lm = ev.Dm[0, 0] if zm is None else ev.at_mp(zm)[0, 0]
        Lc = complex(Lm)
        if Lc.real < 0:
            uc, un = ev.uncertainty(z64)
            pcs.append((we, abs(Lc), 0.0, 0.0, uc, un))
    pcs.sort(key=lambda t: t[0])
    sm = extremum(ev, frequency_function("sm"), w, sense=-1, integrator=sys.integrator)
    ref = LoopReference(gcs, pcs, amb, sm, closed_loop_stable(sys))
    c.items["loop"] = ref
    return ref


def disk_reference(sys: System, skew: float = 0.0) -> Extremum:
    """The exact disk margin of a SISO loop.

    Parameters
    ----------
    sys : System
        SISO loop (unit negative feedback).
    skew : float
        Disk skew sigma.

    Returns
    -------
    Extremum
        alpha = 1 / max over w of |S + (skew - 1) / 2| (0 for an unstable closed loop, nan
        if its stability is not decidable), the frequency of the maximum, the uncertainty of
        alpha.
    """
    c = _cache(sys)
    key = f"disk{skew!r}"
    if key not in c.items:
        cl = closed_loop_stable(sys)
        if cl is False:
            c.items[key] = Extremum(0.0, math.nan, 0.0, 0.0)
        elif cl is None:
            c.items[key] = Extremum(math.nan, math.nan, math.inf, math.inf)
        else:
            ex = extremum(
                c.ev,
                frequency_function("disk", skew),
                _system_grid(sys, True),
                sense=1,
                integrator=sys.integrator,
            )
            a = 1.0 / ex.value if ex.value > 0 else math.inf
            c.items[key] = Extremum(
                a, ex.frequency, ex.unc_c * a * a, ex.unc_n * a * a, 1.0 / ex.runner_up
            )
    return c.items[key]  # type: ignore[return-value]


def closed_loop_stable(sys: System) -> bool | None:
    """Stability of 1 / (1 + L) of a SISO loop (internal, for this realisation): the
    eigenvalues of A - B C / (1 + D) (A computed to 40 digits and rounded once) in float64
    with the first-order bound 10 n eps ||A|| / s_i (s_i = |y_i' x_i| of unit left and right
    eigenvectors) on their error; where the bound does not decide, mpmath eigenvalues.
    A transfer function: mpmath eigenvalues of the companion matrix of den + num.

    Parameters
    ----------
    sys : System
        SISO loop.

    Returns
    -------
    bool or None
        Stable, unstable, or None if not decidable.
    """
    c = _cache(sys)
    if "cl" in c.items:
        return c.items["cl"]  # type: ignore[return-value]
    ev = c.ev
    disc = sys.dt is not None

    def stable_of(lam: list[object], thr: float) -> bool | None:
        if disc:
            m = [1 - abs(x) for x in lam]
        else:
            m = [-MP.re(x) for x in lam]
        if all(v > thr for v in m):
            return True
        if any(v < -thr for v in m):
            return False
        return None

    if sys.tf is not None:
        num = [MP.mpf(0)] * (len(ev.den) - len(ev.num)) + ev.num
        poly = [a + b for a, b in zip(ev.den, num, strict=True)]
        k = len(poly) - 1
        comp = MP.matrix(k, k)  # companion matrix of the monic closed-loop polynomial
        for j in range(k):
            comp[0, j] = -poly[j + 1] / poly[0]
        for j in range(1, k):
            comp[j, j - 1] = 1
        lam = MP.eig(comp, left=False, right=False) if k else []
        res = stable_of(list(lam), 1e-30)
        c.items["cl"] = res
        return res
    E = 1 + ev.Dm[0, 0]
    if E == 0:
        c.items["cl"] = False
        return False
    Acl_m = ev.Am - ev.Bm.dot(ev.Cm) / E
    Acl = np.array([float(v) for v in Acl_m.ravel()]).reshape(sys.n, sys.n)
    lam, vl, vr = sla.eig(Acl, left=True, right=True)
    s = np.abs(np.sum(np.conj(vl) * vr, axis=0)) / (
        np.linalg.norm(vl, axis=0) * np.linalg.norm(vr, axis=0)
    )
    bound = 10 * sys.n * EPS * np.linalg.norm(Acl, 2) / np.maximum(s, 1e-300)
    margin = (1 - np.abs(lam)) if disc else -lam.real
    if np.all(margin > bound):
        res: bool | None = True
    elif np.any(margin < -bound):
        res = False
    else:
        Mm = MP.matrix(Acl_m.tolist())
        lam_m = MP.eig(Mm, left=False, right=False)
        res = stable_of(list(lam_m), 1e-25 * float(np.linalg.norm(Acl, 2)))
    c.items["cl"] = res
    return res


# -- reproducers of issue 16 -------------------------------------------------------------------


def reproducer(name: str) -> System:
    """A reproducer of issue 16.

    Parameters
    ----------
    name : str
        ``"G1"`` (SI two-mass chain), ``"L2"`` (scaled loop), ``"L3"`` (sampled loop, as its
        transfer function), ``"G4"`` (free two-mass chain).

    Returns
    -------
    System
        The issue's data (exact values where the construction gives them).
    """
    if name == "G1":
        A = np.array(
            [
                [0.0, 0.0, 1.0, 0.0],
                [0.0, 0.0, 0.0, 1.0],
                [-1939155077332.8733, 1935528103440.804, -4.395492718925265, 0.0],
                [955296080798.2703, -958396047981.0728, 0.0, 0.0],
            ]
        )
        B = np.array([[0.0], [0.0], [31780916164.628475], [0.0]])
        C = np.array([[0.0, 0.0, 1.0, 0.0]])
        return System(
            "reproducer-G1",
            "reproducer",
            1,
            A,
            B,
            C,
            np.zeros((1, 1)),
            exact=port_exact(A, B),
            passive=True,
        )
    if name == "L2":
        A = np.array(
            [
                [-0.07294354394474764, 8.225468231514137e-12, 3.684635622722717e-14],
                [-106356450038.55887, -0.05958016626501671, -0.0005257673001543452],
                [-76736797251.95422, 53.519479635051006, -0.8194417058117176],
            ]
        )
        B = np.array([[1.645085008177241e-07], [-17511.605514514624], [93152.48918610511]])
        C = np.array([[9403706.08243125, -8.46599347347495e-05, -2.70488447002624e-08]])
        return System("reproducer-L2", "reproducer", 2, A, B, C, np.zeros((1, 1)))
    if name == "L3":
        return from_tf(
            "reproducer-L3",
            [-0.006156350726171697, 0.012312296096072962, -0.006155945372013644],
            [1.0, -2.999923212466678, 2.999847319154197, -0.9999241066200455],
            0.009107641447732432,
        )
    if name == "G4":
        m1, m2, k, b = 0.3, 3.0, 1000.0, 1.0
        A = np.array(
            [
                [0, 0, 1, 0],
                [0, 0, 0, 1],
                [-k / m1, k / m1, -b / m1, b / m1],
                [k / m2, -k / m2, b / m2, -b / m2],
            ],
            dtype=float,
        )
        return System(
            "reproducer-G4",
            "reproducer",
            4,
            A,
            np.array([[0.0], [0.0], [1 / m1], [0.0]]),
            np.array([[0.0, 0.0, 1.0, 0.0]]),
            np.zeros((1, 1)),
            exact={"nu": 0.0, "rho": 0.0},
            passive=True,
        )
    raise ValueError(name)
