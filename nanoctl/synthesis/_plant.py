"""Private helpers of the synthesis package: plant partition and validation, closed loops,
the D22 loop shift, PBH tests for the reasons of infeasibility, and the numpy verification.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import control
import numpy as np
from scipy.linalg import matrix_balance

from nanoctl.analysis.lti import matrices
from nanoctl.analysis.norms import h2_norm, hinf_norm
from nanoctl.errors import NanoctlValueError, NotStableError
from nanoctl.synthesis.lmi import PlantBlocks
from nanoctl.synthesis.regions import Region, contains, region_margin
from nanoctl.synthesis.result import Verification

__all__ = [
    "Partition",
    "closed_loop_matrices",
    "partition",
    "pbh_reason",
    "shift_d22",
    "verify",
]

NORM_RTOL = 1e-6
"""Relative slack of the verified closed-loop norm over the certified bound."""


def _labels(sys: control.StateSpace, attr: str, idx: Sequence[int]) -> list[str]:
    labels = list(getattr(sys, attr))
    return [labels[i] for i in idx]


@dataclass(frozen=True)
class Partition(PlantBlocks):
    """A generalised plant ``P: (w, u) -> (z, y)`` split into blocks (SI units, see
    :class:`~nanoctl.synthesis.lmi.PlantBlocks`) with the signal names ``w_names``,
    ``u_names``, ``z_names``, ``y_names`` and ``state_names``."""

    w_names: tuple[str, ...]
    u_names: tuple[str, ...]
    z_names: tuple[str, ...]
    y_names: tuple[str, ...]
    state_names: tuple[str, ...]

    @property
    def sys_dt(self) -> float:
        """python-control ``dt`` (0 for continuous time)."""
        return 0.0 if self.dt is None else self.dt


def _check_count(name: str, v: object, upper: int, what: str) -> int:
    if isinstance(v, bool) or not isinstance(v, int | np.integer):
        raise NanoctlValueError(f"{name} = {v!r}; expected an int")
    k = int(v)
    if not 1 <= k <= upper:
        raise NanoctlValueError(f"{name} = {k}; expected 1 <= {name} <= {upper} ({what})")
    return k


def partition(P: object, nmeas: int, ncon: int, *, need_w: bool = True) -> Partition:
    """Split P as python-control's ``hinfsyn`` does: the last ``nmeas`` outputs are measured
    (y), the last ``ncon`` inputs are controlled (u).

    Parameters
    ----------
    P : control.StateSpace or control.TransferFunction
        Generalised plant, continuous or discrete, SI units.
    nmeas : int
        Number of measured outputs (0 allowed only through :func:`state_partition`).
    ncon : int
        Number of control inputs.
    need_w : bool
        Require at least one exogenous input and one performance output.
    """
    sysP = P if isinstance(P, control.StateSpace) else None
    R = matrices(P, "P")
    if sysP is None:
        sysP = control.ss(R.A, R.B, R.C, R.D, 0 if R.dt is None else R.dt)
    n, m, p = R.n, R.m, R.p
    ny = _check_count("nmeas", nmeas, p - (1 if need_w else 0), f"P has {p} outputs")
    nu = _check_count("ncon", ncon, m - (1 if need_w else 0), f"P has {m} inputs")
    if n == 0:
        raise NanoctlValueError("P has no states; expected a dynamic plant")
    nw, nz = m - nu, p - ny
    return Partition(
        A=R.A,
        B1=R.B[:, :nw],
        B2=R.B[:, nw:],
        C1=R.C[:nz, :],
        C2=R.C[nz:, :],
        D11=R.D[:nz, :nw],
        D12=R.D[:nz, nw:],
        D21=R.D[nz:, :nw],
        D22=R.D[nz:, nw:],
        dt=R.dt,
        w_names=tuple(_labels(sysP, "input_labels", range(nw))),
        u_names=tuple(_labels(sysP, "input_labels", range(nw, m))),
        z_names=tuple(_labels(sysP, "output_labels", range(nz))),
        y_names=tuple(_labels(sysP, "output_labels", range(nz, p))),
        state_names=tuple(sysP.state_labels),
    )


def state_partition(P: object, ncon: int | None) -> Partition:
    """Partition of a plant for state feedback: inputs ``(w, u)`` with the last ``ncon``
    controlled (None: all inputs controlled, no w), outputs all performance outputs z, the
    measurement being the whole state (``C2 = I``, ``D21 = 0``, ``D22 = 0``)."""
    sysP = P if isinstance(P, control.StateSpace) else None
    R = matrices(P, "sys")
    if sysP is None:
        sysP = control.ss(R.A, R.B, R.C, R.D, 0 if R.dt is None else R.dt)
    n, m, p = R.n, R.m, R.p
    if n == 0:
        raise NanoctlValueError("the plant has no states; state feedback needs n >= 1")
    nu = m if ncon is None else _check_count("ncon", ncon, m, f"the plant has {m} inputs")
    nw = m - nu
    states = tuple(sysP.state_labels)
    return Partition(
        A=R.A,
        B1=R.B[:, :nw],
        B2=R.B[:, nw:],
        C1=R.C,
        C2=np.eye(n),
        D11=R.D[:, :nw],
        D12=R.D[:, nw:],
        D21=np.zeros((n, nw)),
        D22=np.zeros((n, nu)),
        dt=R.dt,
        w_names=tuple(_labels(sysP, "input_labels", range(nw))),
        u_names=tuple(_labels(sysP, "input_labels", range(nw, m))),
        z_names=tuple(_labels(sysP, "output_labels", range(p))),
        y_names=states,
        state_names=states,
    )


def closed_loop_matrices(
    part: PlantBlocks, Ak: np.ndarray, Bk: np.ndarray, Ck: np.ndarray, Dk: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Closed loop ``w -> z`` of P with ``u = K y`` (any D22; K's realisation given).

    Raises
    ------
    NanoctlValueError
        If the loop is not well posed (I - Dk D22 singular).
    """
    n, _nw, nu, nz, _ny = part.dims
    nk = Ak.shape[0]
    Rm = np.eye(nu) - Dk @ part.D22
    if np.linalg.cond(Rm) > 1e12:
        raise NanoctlValueError("the loop is not well posed: I - Dk D22 is singular")
    Fu = np.linalg.solve(Rm, np.hstack([Dk @ part.C2, Ck]))
    Gu = np.linalg.solve(Rm, Dk @ part.D21)
    A0 = np.block([[part.A, np.zeros((n, nk))], [Bk @ part.C2, Ak]])
    Bu = np.vstack([part.B2, Bk @ part.D22])
    Acl = A0 + Bu @ Fu
    Bcl = np.vstack([part.B1, Bk @ part.D21]) + Bu @ Gu
    Ccl = np.hstack([part.C1, np.zeros((nz, nk))]) + part.D12 @ Fu
    Dcl = part.D11 + part.D12 @ Gu
    return Acl, Bcl, Ccl, Dcl


def shift_d22(
    part: Partition, Ak: np.ndarray, Bk: np.ndarray, Ck: np.ndarray, Dk: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Controller for the plant with its D22 from a controller designed with D22 = 0:
    ``K = K~ (I + D22 K~)^-1`` (the loop shift y~ = y - D22 u)."""
    D22 = part.D22
    if not np.any(D22):
        return Ak, Bk, Ck, Dk
    nu = Dk.shape[0]
    Zm = np.eye(nu) + Dk @ D22
    if np.linalg.cond(Zm) > 1e12:
        raise NanoctlValueError(
            "the controller makes the loop ill posed with the plant's D22 (I + Dk D22 singular)"
        )
    Z = np.linalg.inv(Zm)
    A = Ak - Bk @ D22 @ Z @ Ck
    B = Bk @ (np.eye(D22.shape[0]) - D22 @ Z @ Dk)
    return A, B, Z @ Ck, Z @ Dk


def controller_system(
    part: Partition, Ak: np.ndarray, Bk: np.ndarray, Ck: np.ndarray, Dk: np.ndarray, name: str
) -> control.StateSpace:
    """The controller as a named StateSpace (inputs y, outputs u)."""
    nk = Ak.shape[0]
    return control.ss(
        Ak,
        Bk,
        Ck,
        Dk,
        part.sys_dt,
        inputs=list(part.y_names),
        outputs=list(part.u_names),
        states=[f"xk[{i}]" for i in range(nk)],
        name=name,
    )


def closed_loop_system(
    part: Partition, mats: tuple[np.ndarray, ...], name: str
) -> control.StateSpace:
    """The closed loop w -> z as a named StateSpace."""
    Acl, Bcl, Ccl, Dcl = mats
    nk = Acl.shape[0] - part.A.shape[0]
    return control.ss(
        Acl,
        Bcl,
        Ccl,
        Dcl,
        part.sys_dt,
        inputs=list(part.w_names),
        outputs=list(part.z_names),
        states=list(part.state_names) + [f"xk[{i}]" for i in range(nk)],
        name=name,
    )


# -- reasons for infeasibility -----------------------------------------------------------------


def _balanced_pair(A: np.ndarray, B: np.ndarray, dual: bool) -> tuple[np.ndarray, np.ndarray]:
    """(T^-1 A T, T^-1 B) (or (T^-1 A T, B T) for ``dual``) with T diagonal balancing the
    compound matrix, so that the rank test's relative tolerance means something on SI data."""
    n = A.shape[0]
    m = B.shape[1] if not dual else B.shape[0]
    M = np.zeros((n + m, n + m))
    M[:n, :n] = A
    if dual:
        M[n:, :n] = B
    else:
        M[:n, n:] = B
    _, (sc, _) = matrix_balance(M, permute=False, separate=True)
    t = sc[:n]
    At = A * t[None, :] / t[:, None]
    return (At, B / t[:, None]) if not dual else (At, B * t[None, :])


def _cluster_means(lam: np.ndarray, tol: float) -> list[complex]:
    """The eigenvalues with each cluster (members within ``tol`` of the cluster's first)
    replaced by its mean, once."""
    out: list[complex] = []
    used = np.zeros(lam.size, bool)
    for i in range(lam.size):
        if used[i]:
            continue
        near = (np.abs(lam - lam[i]) <= tol) & ~used
        used |= near
        out.append(complex(np.mean(lam[near])))
    return out


def pbh_reason(
    A: np.ndarray,
    B: np.ndarray,
    dt: float | None,
    region: Region | None,
    *,
    what: str = "u",
    dual: bool = False,
    rtol: float = 1e-10,
) -> str:
    """A reason why no feedback can place the poles: modes of A outside the region (or
    unstable, if no region) that are uncontrollable from B (PBH rank test), or with
    ``dual=True`` unobservable from C = B (then pass B = C).

    Returns "" if there is none. The pair is first balanced (diagonal similarity); a mode
    counts as uncontrollable if the smallest singular value of ``[A - p I, B]`` is below
    ``rtol`` times the norm of ``[A, B]``. A repeated, defective eigenvalue is computed only
    to about ``eps^(1/k)`` (a double integrator's poles come out at +-1e-8), which would put
    a singular value of that size in the test; the mean of such a cluster is accurate to
    rounding, so the test is made at the cluster's mean (eigenvalues within 1e-6 relative of
    each other), where an uncontrollable mode gives a singular value at the rounding level.
    The tolerance is therefore tight (1e-10): the verdict "no controller can move them" is
    only given when it is certain; a weakly controllable mode goes to the LMI, whose result
    is verified. Measured on COMPleib PAS, whose double pole at 0 is controllable through a
    B2 entry of -3.4e-7 against A entries of 2.7e5: 5.8e-9 at the exact pole (the earlier
    test at 1e-8 called it uncontrollable; nanoctl's hinf then designs gamma 7.2e-5).
    """
    n = A.shape[0]
    if n == 0:
        return ""
    A, B = _balanced_pair(A, B, dual)
    lam = np.linalg.eigvals(A)
    M = np.hstack([A, B]) if not dual else np.vstack([A, B])
    scale = max(float(np.linalg.norm(M, 2)), 1e-300)
    bad: list[complex] = []
    # eigenvalues on the boundary count as outside, with a margin for the rounding of
    # repeated eigenvalues (a double integrator's poles come out at +-1e-8)
    eig_tol = 1e-6 * max(1.0, float(np.max(np.abs(lam))))
    for p in _cluster_means(lam, eig_tol):
        if region is not None:
            outside = bool(region_margin(region, p)[0] > -eig_tol)
        elif dt is None:
            outside = p.real >= -eig_tol
        else:
            outside = abs(p) >= 1 - eig_tol
        if not outside:
            continue
        Ms = np.hstack([A - p * np.eye(n), B]) if not dual else np.vstack([A - p * np.eye(n), B])
        smin = float(np.linalg.svd(Ms, compute_uv=False)[-1])
        if smin <= rtol * scale:
            # parts at the rounding level of the cluster mean are reported as 0
            re = p.real if abs(p.real) > eig_tol * 1e-3 else 0.0
            im = p.imag if abs(p.imag) > eig_tol * 1e-3 else 0.0
            bad.append(complex(re, im))
    if not bad:
        return ""
    where = f"outside the required pole region {region}" if region is not None else "unstable"
    kind = "unobservable from y" if dual else f"uncontrollable from {what}"
    plane = "z" if dt is not None else "s"
    return (
        f"the plant has mode(s) {kind} (PBH rank test) that are {where}: "
        + ", ".join(f"{plane} = {p.real if p.imag == 0 else p:.6g}" for p in bad)
        + "; no controller can move them"
    )


# -- verification ------------------------------------------------------------------------------


def _channel(
    cl: control.StateSpace, ch: tuple[Sequence[int], Sequence[int]] | None
) -> control.StateSpace:
    if ch is None:
        return cl
    rows, cols = list(ch[0]), list(ch[1])
    A, B, C, D = (np.asarray(M, float) for M in (cl.A, cl.B, cl.C, cl.D))
    return control.ss(A, B[:, cols], C[rows, :], D[np.ix_(rows, cols)], cl.dt)


def _hinf_value(G: control.StateSpace) -> float:
    """H-infinity norm by the analysis package's level-set algorithm; if that raises a
    LinAlgError (measured: a singular Hamiltonian pencil at a closed-loop norm near 0, COMPleib
    NN10, reported to the analysis owner), SLICOT's AB13DD through python-control's
    ``linfnorm`` when slycot is installed."""
    try:
        return hinf_norm(G).value
    except np.linalg.LinAlgError:
        try:
            import slycot  # noqa: F401
        except ImportError:
            raise
        return float(control.linfnorm(G)[0])


FEEDTHROUGH_RTOL = 1e-12
"""Closed-loop feedthrough entries below this, relative to the loop's size, count as the
rounding residue of an exact zero (continuous H2 needs D = 0 exactly)."""


def _zero_small_feedthrough(cl: control.StateSpace) -> control.StateSpace:
    D = np.asarray(cl.D, float)
    if cl.dt not in (0, None) or not np.any(D):
        return cl
    A, B, C = (np.asarray(M, float) for M in (cl.A, cl.B, cl.C))
    scale = max(1.0, float(np.linalg.norm(D)))
    if float(np.max(np.abs(D))) <= FEEDTHROUGH_RTOL * scale:
        return control.ss(A, B, C, np.zeros_like(D), cl.dt)
    return cl


def spectral_abscissa(poles: np.ndarray, dt: float | None) -> float:
    """max Re(p) (continuous) or max |p| (discrete); -inf / 0 for no poles."""
    if poles.size == 0:
        return -np.inf if dt is None else 0.0
    return float(np.max(poles.real)) if dt is None else float(np.max(np.abs(poles)))


def is_stable(poles: np.ndarray, dt: float | None) -> bool:
    """Strict stability with the analysis package's threshold (1e-13 relative)."""
    if poles.size == 0:
        return True
    if dt is None:
        return bool(np.all(poles.real < -1e-13 * np.maximum(1.0, np.abs(poles))))
    return bool(np.all(np.abs(poles) < 1.0 - 1e-13))


def verify(
    cl: control.StateSpace,
    dt: float | None,
    *,
    region: Region | None = None,
    gamma: float | None = None,
    h2_cost: float | None = None,
    certificate_margin: float = 0.0,
    certificate_tol: float = 0.0,
    hinf_channel: tuple[Sequence[int], Sequence[int]] | None = None,
    h2_channel: tuple[Sequence[int], Sequence[int]] | None = None,
    hinf_value: float | None = None,
) -> tuple[Verification, np.ndarray]:
    """Verify a closed loop independently: poles (stable, in the region), H-infinity and H2
    norms against their certified bounds (relative slack 1e-6), certificate margin. The
    norms are of the channel ``(z rows, w columns)`` when given, else of the whole loop;
    ``hinf_value``: that H-infinity norm when already computed by this function for the
    same loop (a re-check against another bound).

    Returns
    -------
    (Verification, numpy.ndarray)
        The verification and the closed-loop poles.
    """
    A = np.asarray(cl.A, dtype=float)
    poles = np.linalg.eigvals(A) if A.size else np.zeros(0, complex)
    stable = is_stable(poles, dt)
    msgs: list[str] = []
    if not stable:
        msgs.append(f"closed loop unstable (spectral abscissa {spectral_abscissa(poles, dt):.3g})")
    in_region = None if region is None else contains(region, poles)
    if in_region is False:
        msgs.append(f"a closed-loop pole is outside the region {region}")
    hn = h2n = None
    within: bool | None = None
    if stable and (gamma is not None or h2_cost is not None):
        within = True
        try:
            if gamma is not None:
                hn = (
                    hinf_value
                    if hinf_value is not None
                    else _hinf_value(_channel(cl, hinf_channel))
                )
                if not hn <= gamma * (1 + NORM_RTOL):
                    within = False
                    msgs.append(f"closed-loop H-inf norm {hn:.10g} exceeds gamma {gamma:.10g}")
            if h2_cost is not None:
                h2n = h2_norm(_zero_small_feedthrough(_channel(cl, h2_channel)))
                if not h2n <= h2_cost * (1 + NORM_RTOL):
                    within = False
                    msgs.append(f"closed-loop H2 norm {h2n:.10g} exceeds the bound {h2_cost:.10g}")
        except (NotStableError, np.linalg.LinAlgError) as e:
            # an unstable loop is caught above; a failing norm computation is a failed check
            within = False
            msgs.append(f"closed-loop norm computation failed: {e}")
    elif gamma is not None or h2_cost is not None:
        within = False
    cert_ok = certificate_margin >= -certificate_tol
    if not cert_ok:
        msgs.append(f"certificate margin {certificate_margin:.3g} below -{certificate_tol:.1g}")
    passed = stable and in_region is not False and within is not False and cert_ok
    v = Verification(
        stable=stable,
        spectral_abscissa=spectral_abscissa(poles, dt),
        poles_in_region=in_region,
        hinf_norm=hn,
        h2_norm=h2n,
        norms_within_bounds=within,
        certificate_margin=float(certificate_margin),
        passed=bool(passed),
        message="; ".join(msgs),
    )
    return v, poles
