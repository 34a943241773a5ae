"""The LMI layer shared by every synthesis method: solver options, status, solving,
strictness and the normalisation of a generalised plant.

Numerics (see the design notes, "Numerics that bite"):

- **Status acted on.** cvxpy statuses map to :class:`SynthesisStatus`. Only ``OPTIMAL``
  results are used. ``INFEASIBLE`` becomes a :class:`~nanoctl.synthesis.result.SynthesisResult`
  with that status, no controller and the reason; every other status raises
  :class:`~nanoctl.errors.SolverError` naming the solver, the status and what to try. An
  inaccurate or failed solve is first retried with the tolerances and the strictness margin
  relaxed 10x, then 100x (the problem is built once with the margin as a cvxpy Parameter, so
  the retries re-use it); an infeasibility seen only on a relaxed retry is not accepted.
  Infeasible results say why: modes that no controller can move are found by a PBH rank
  test before any solve.
- **Strictness.** A strict LMI ``F < 0`` is posed as ``F <= -margin * S`` with ``margin``
  chosen ten times above the solver tolerance (:attr:`SolverOptions.effective_strictness`)
  and ``S`` a scale: in a bounded-real LMI ``I`` on the state blocks and ``(1 + gamma) I``
  on the w/z blocks (a gamma-relative margin on the state blocks distorts P when gamma is
  large: SLICOT's SB10DD example lost 6e-4 of gamma that way); region LMIs shrink the
  region relative to the Lyapunov matrix; pure feasibility problems use homogeneous forms
  (``Y >= I``, ``F <= -I``) instead. Every result is then checked in numpy.
- **Normalisation.** Every plant is normalised before an LMI is posed: states balanced and
  time scaled with :func:`nanoctl.analysis.scaling.normalize` (one scalar factor for the
  exogenous input w and one for the performance output z, which keeps gains and passivity
  exact), then one power-of-two factor per control input u and per measurement y (free, the
  controller absorbs them). The time scale is the power of two nearest to the largest pole
  modulus (not the analysis default, the geometric mean of the extreme poles: for synthesis
  the fastest dynamics must stay of order one, measured on COMPleib TF1 where the geometric
  mean made the optimal gamma 13 times too large). :class:`PlantScaling` maps controllers,
  gains, gamma, H2 costs and pole regions between the two coordinate systems.
"""

from __future__ import annotations

import dataclasses
import enum
import functools
import time
import warnings
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import control
import cvxpy as cp
import cvxpy.settings as cps
import numpy as np

from nanoctl.analysis.scaling import normalize
from nanoctl.errors import NanoctlValueError, SolverError

__all__ = [
    "NormalisedPlant",
    "PlantBlocks",
    "PlantScaling",
    "SolverOptions",
    "SynthesisStatus",
    "normalise_plant",
    "solve",
]

_SDP_SOLVERS = ("CLARABEL", "SCS", "MOSEK", "CVXOPT", "COPT", "SDPA")


@functools.cache
def _installed_solvers() -> frozenset[str]:
    """cvxpy's installed solvers (cached: the query imports and probes every solver, 8 ms)."""
    return frozenset(cp.installed_solvers())


class SynthesisStatus(enum.Enum):
    """Outcome of a synthesis problem (from the cvxpy status of the last solve)."""

    OPTIMAL = "optimal"
    """Solved to the requested tolerance; the result was re-verified in numpy."""
    INFEASIBLE = "infeasible"
    """The problem has no solution (solver certificate of infeasibility); no controller."""
    UNBOUNDED = "unbounded"
    """The objective is unbounded (a modelling error; never returned, raised)."""
    INACCURATE = "inaccurate"
    """The solver stopped short of the tolerance ('optimal_inaccurate' and the like)."""
    FAILED = "failed"
    """The solver failed or hit an iteration limit."""


_CVXPY_STATUS: dict[str, SynthesisStatus] = {
    cps.OPTIMAL: SynthesisStatus.OPTIMAL,
    cps.INFEASIBLE: SynthesisStatus.INFEASIBLE,
    cps.UNBOUNDED: SynthesisStatus.UNBOUNDED,
    cps.OPTIMAL_INACCURATE: SynthesisStatus.INACCURATE,
    cps.INFEASIBLE_INACCURATE: SynthesisStatus.INACCURATE,
    cps.UNBOUNDED_INACCURATE: SynthesisStatus.INACCURATE,
    cps.INFEASIBLE_OR_UNBOUNDED: SynthesisStatus.FAILED,
    cps.USER_LIMIT: SynthesisStatus.FAILED,
    cps.SOLVER_ERROR: SynthesisStatus.FAILED,
}


_KKT_SOLVERS = ("faer", "qdldl")
"""Clarabel direct KKT solvers offered by :attr:`SolverOptions.kkt_solver`."""


@dataclass(frozen=True, kw_only=True)
class SolverOptions:
    """Options of every synthesis function (keyword-only, frozen; an unknown option raises
    :class:`~nanoctl.errors.NanoctlValueError`).

    Attributes
    ----------
    solver : str
        cvxpy solver name for semidefinite programs ("CLARABEL", "SCS", "MOSEK", ...).
    tolerance : float
        Feasibility tolerance passed to the solver (dimensionless, on the normalised problem).
    gap_tolerance : float
        Relative (and absolute) duality-gap tolerance: the relative accuracy of an optimised
        bound such as gamma.
    max_iter : int
        Iteration limit of the solver.
    verbose : bool
        Print the solver log.
    strictness : float or None
        Margin of the strict LMIs, dimensionless; None: ten times ``tolerance``. Must exceed
        ``tolerance`` (a margin below the solver tolerance accepts an unstable A).
    normalise : bool
        Normalise the plant before posing the LMIs (see the module docstring). Only turn off
        for plants already scaled to order one.
    raw_fallback : bool
        If the design on the normalised plant fails (solver status or verification), try
        once more on the plant as given (measured: COMPleib AC5 and AC8 fail normalised and
        solve raw, TF1 the other way round). Every result is verified either way.
    backoff : float
        Relative back-off from the optimal bounds used by the last steps of the
        reconstruction ladder of output-feedback designs (``bound (1 + 10 backoff)``, then
        ``100 backoff``), see :mod:`nanoctl.synthesis._of`.
    coupling_margin : float
        Relative margin of the coupling ``X - Y^-1 >= coupling_margin X`` of output-feedback
        designs, which keeps ``I - X Y`` (inverted in the controller reconstruction)
        invertible. Measured on SLICOT's SB10HD example: 1e-3 costs 3e-4 of the optimal gamma,
        1e-6 costs 2e-5; ill-conditioned reconstructions are handled by the ladder instead.
    retry : bool
        Retry an inaccurate or failed solve with tolerances and strictness relaxed 10x, then
        100x.
    refine : bool
        Output-feedback H-infinity designs (without pole region, Clarabel): solve first at
        tighter tolerances (duality gap 100x and feasibility 10x below ``gap_tolerance`` and
        ``tolerance``; a solve that stalls short of them is accepted if it meets the
        requested ones) and keep that controller alone when it passes verification with its
        norm at its bound; otherwise also run the design at the requested tolerances
        (with the refinement solve of ``nanoctl.synthesis._of`` where that can differ) and
        keep the better verified controller. Singular plants (rank-deficient D12 or D21,
        most of COMPleib) have their optimum only approached as X or Y grow; there a solve
        at the default gap stops while gamma still falls (measured: COMPleib NN11 0.0484 at
        gap 1e-7, 0.0443 at 1e-9; NN12 6.2977 and 6.2930), and pushing further sometimes
        breaks the reconstruction (DIS4, AC8), hence the fallback. False: the requested
        tolerances only.
    kkt_solver : str
        Clarabel's direct linear solver for its KKT systems (``direct_solve_method``):
        "faer" (default; supernodal, run on one thread) or "qdldl". Clarabel's iterates do
        not depend on it (only the rounding), and the dense blocks that the semidefinite
        cones put in the KKT matrix are factorised faster by faer: measured on COMPleib HE3
        (44 iterations) 6.3 ms per iteration against 8.1 ms with qdldl, AC6 5.7 against
        7.0, with the same iterates and objective. Only used with ``solver="CLARABEL"``.
    """

    solver: str = "CLARABEL"
    tolerance: float = 1e-8
    gap_tolerance: float = 1e-7
    max_iter: int = 500
    verbose: bool = False
    strictness: float | None = None
    normalise: bool = True
    raw_fallback: bool = True
    backoff: float = 1e-4
    coupling_margin: float = 1e-6
    retry: bool = True
    refine: bool = True
    kkt_solver: str = "faer"

    def __new__(cls, *args: object, **kwargs: object) -> SolverOptions:
        if args:
            raise NanoctlValueError(
                f"SolverOptions takes keyword arguments only; got {len(args)} positional "
                f"argument(s) {args!r}"
            )
        valid = [f.name for f in dataclasses.fields(cls)]
        unknown = sorted(set(kwargs) - set(valid))
        if unknown:
            raise NanoctlValueError(
                f"unknown solver option(s) {', '.join(map(repr, unknown))}; valid options are "
                f"{', '.join(valid)}"
            )
        return super().__new__(cls)

    def __post_init__(self) -> None:
        if not isinstance(self.solver, str) or self.solver.upper() not in _SDP_SOLVERS:
            raise NanoctlValueError(
                f"solver = {self.solver!r} cannot solve semidefinite programs; expected one of "
                f"{', '.join(_SDP_SOLVERS)}"
            )
        object.__setattr__(self, "solver", self.solver.upper())
        if self.solver not in _installed_solvers():
            raise NanoctlValueError(
                f"solver {self.solver!r} is not installed; installed SDP solvers: "
                f"{', '.join(s for s in _SDP_SOLVERS if s in _installed_solvers())}"
            )
        for name in ("tolerance", "gap_tolerance", "backoff", "coupling_margin"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not 0 < v < 1:
                raise NanoctlValueError(f"{name} = {v!r}; expected a number in (0, 1)")
        if isinstance(self.max_iter, bool) or not isinstance(self.max_iter, int):
            raise NanoctlValueError(f"max_iter = {self.max_iter!r}; expected a positive int")
        if self.max_iter < 1:
            raise NanoctlValueError(f"max_iter = {self.max_iter!r}; expected a positive int")
        if self.strictness is not None:
            s = self.strictness
            if isinstance(s, bool) or not isinstance(s, int | float) or not 0 < s < 1:
                raise NanoctlValueError(f"strictness = {s!r}; expected None or a number in (0, 1)")
            if s <= self.tolerance:
                raise NanoctlValueError(
                    f"strictness = {s!r} is not above the solver tolerance {self.tolerance!r}: "
                    "a margin below the tolerance accepts infeasible points (e.g. an unstable "
                    "closed loop); choose strictness > tolerance (default 10x)"
                )
        if self.kkt_solver not in _KKT_SOLVERS:
            raise NanoctlValueError(
                f"kkt_solver = {self.kkt_solver!r}; expected one of {', '.join(_KKT_SOLVERS)}"
            )
        for name in ("verbose", "normalise", "raw_fallback", "retry", "refine"):
            if not isinstance(getattr(self, name), bool):
                raise NanoctlValueError(f"{name} = {getattr(self, name)!r}; expected a bool")

    @property
    def effective_strictness(self) -> float:
        """The strictness margin in use (ten times the tolerance unless set)."""
        return float(self.strictness) if self.strictness is not None else 10.0 * self.tolerance

    def clarabel_settings(self, relax: float = 1.0, *, refine: bool = False) -> dict[str, Any]:
        """Settings of a direct Clarabel solve (:mod:`nanoctl.synthesis._conic`) with the
        tolerances of :meth:`solver_kwargs` (only for ``solver="CLARABEL"``); ``refine``:
        gap tolerance / 100 and feasibility tolerance / 10, with this object's tolerances as
        Clarabel's reduced ("almost solved") ones (see :attr:`refine`)."""
        kw = self.solver_kwargs(relax)
        kw.pop("solver")
        if refine:
            tol, gap = self.tolerance * relax, self.gap_tolerance * relax
            kw.update(
                tol_gap_abs=gap / 100,
                tol_gap_rel=gap / 100,
                tol_feas=tol / 10,
                tol_infeas_abs=tol / 10,
                tol_infeas_rel=tol / 10,
                reduced_tol_gap_abs=gap,
                reduced_tol_gap_rel=gap,
                reduced_tol_feas=tol,
                reduced_tol_infeas_abs=tol,
                reduced_tol_infeas_rel=tol,
            )
        return kw

    def solver_kwargs(self, relax: float = 1.0) -> dict[str, Any]:
        """Keyword arguments of ``cvxpy.Problem.solve`` for this solver (tolerance x relax)."""
        tol = self.tolerance * relax
        gap = self.gap_tolerance * relax
        kw: dict[str, Any] = {"solver": self.solver, "verbose": self.verbose}
        if self.solver == "CLARABEL":
            kw.update(
                tol_gap_abs=gap,
                tol_gap_rel=gap,
                tol_feas=tol,
                tol_infeas_abs=tol,
                tol_infeas_rel=tol,
                max_iter=self.max_iter,
                direct_solve_method=self.kkt_solver,
                max_threads=1,  # one thread: the machine's cores go to parallel designs
            )
        elif self.solver == "SCS":
            kw.update(eps_abs=tol, eps_rel=gap, max_iters=max(self.max_iter, 10000))
        elif self.solver == "CVXOPT":
            kw.update(abstol=gap, reltol=gap, feastol=tol, maxiters=self.max_iter)
        return kw


# -- solving --------------------------------------------------------------------------------


@dataclass(frozen=True)
class Solved:
    """Outcome of :func:`solve` (private to the synthesis package).

    Attributes
    ----------
    status : SynthesisStatus
    cvxpy_status : str
    solve_time_s : float
        Wall time of the solve calls (compilation and solver), s.
    solver_time_s : float
        Time reported by the solver, s.
    relaxed : bool
        Whether the accepted solve used the relaxed tolerance.
    message : str
        Solver message on failure.
    """

    status: SynthesisStatus
    cvxpy_status: str
    solve_time_s: float
    solver_time_s: float
    relaxed: bool
    message: str = ""


def solve(
    problem: cp.Problem,
    options: SolverOptions,
    *,
    margin: cp.Parameter | None = None,
    what: str = "LMI",
    relax: tuple[float, ...] | None = None,
) -> Solved:
    """Solve ``problem``; if the status is inaccurate or failed and ``options.retry``, retry
    with tolerances and margin relaxed 10x, then 100x. An infeasibility found only on a
    relaxed retry (with its larger margin) is not accepted: it is reported as the first
    attempt's status.

    Parameters
    ----------
    problem : cvxpy.Problem
    options : SolverOptions
    margin : cvxpy.Parameter, optional
        The strictness margin used in the problem; set here to
        ``options.effective_strictness`` (x100 on the retry).
    what : str
        Description used in messages.
    relax : tuple of float, optional
        The relaxation factors to try (default :func:`relaxations` of the options).
    """

    def run(relax: float) -> tuple[str, float, str]:
        if margin is not None:
            margin.value = options.effective_strictness * relax
        try:
            with warnings.catch_warnings():
                # cvxpy warns about inaccurate solutions; the status is acted on below
                warnings.simplefilter("ignore", UserWarning)
                problem.solve(**options.solver_kwargs(relax))
            status, message = str(problem.status), ""
        except (cp.error.SolverError, ArithmeticError, np.linalg.LinAlgError) as e:
            status, message = cps.SOLVER_ERROR, str(e)
        stats = problem.solver_stats
        solver_s = float(stats.solve_time) if stats is not None and stats.solve_time else 0.0
        return status, solver_s, message

    return solve_attempts(run, options, relax)


def relaxations(options: SolverOptions) -> tuple[float, ...]:
    """The tolerance factors tried in turn: 1, then 10 and 100 if ``options.retry``."""
    return (1.0, 10.0, 100.0) if options.retry else (1.0,)


def solve_attempts(
    run: Callable[[float], tuple[str, float, str]],
    options: SolverOptions,
    relax: tuple[float, ...] | None = None,
) -> Solved:
    """The retry logic of :func:`solve` for any solve function ``run(relax) -> (cvxpy status
    string, solver time in s, message)`` that solves with tolerances and margin times relax;
    ``relax`` the factors to try (default :func:`relaxations`)."""
    t_total, s_total = 0.0, 0.0
    attempts = relaxations(options) if relax is None else relax
    st = SynthesisStatus.FAILED
    first: tuple[SynthesisStatus, str, str] | None = None
    for factor in attempts:
        t0 = time.perf_counter()
        cvx_status, solver_s, message = run(factor)
        t_total += time.perf_counter() - t0
        s_total += solver_s
        st = _CVXPY_STATUS.get(cvx_status, SynthesisStatus.FAILED)
        if st == SynthesisStatus.OPTIMAL or (st == SynthesisStatus.INFEASIBLE and factor == 1.0):
            return Solved(st, cvx_status, t_total, s_total, factor != 1.0, message)
        if st == SynthesisStatus.INFEASIBLE:  # only with a relaxed (larger) margin: not proof
            st = SynthesisStatus.FAILED
            message = message or f"infeasible only with the margin relaxed {factor:g}x"
        if first is None:
            first = (st, cvx_status, message)
        if st == SynthesisStatus.UNBOUNDED:
            break
    assert first is not None
    return Solved(first[0], first[1], t_total, s_total, False, first[2])


def raise_unless_usable(solved: Solved, options: SolverOptions, what: str) -> None:
    """Raise :class:`SolverError` unless the status is OPTIMAL or INFEASIBLE."""
    if solved.status in (SynthesisStatus.OPTIMAL, SynthesisStatus.INFEASIBLE):
        return
    other = "SCS" if options.solver != "SCS" else "CLARABEL"
    hint = {
        SynthesisStatus.UNBOUNDED: "the objective is unbounded below: check the plant "
        "partition (nmeas, ncon) and that z depends on the controlled signals",
        SynthesisStatus.INACCURATE: f"try SolverOptions(solver='{other}'), a looser "
        "tolerance (e.g. tolerance=1e-7), normalise=True, or a minimal realisation of the "
        "plant",
        SynthesisStatus.FAILED: f"try SolverOptions(solver='{other}'), max_iter=2000, "
        "normalise=True, or remove uncontrollable/unobservable modes from the plant",
    }[solved.status]
    tail = f" ({solved.message})" if solved.message else ""
    raise SolverError(
        f"solver {options.solver} returned status '{solved.cvxpy_status}' on the {what}"
        f"{tail}"
        + (", also on retries with 10x and 100x looser tolerances" if options.retry else "")
        + f"; {hint}"
    )


# -- normalisation ----------------------------------------------------------------------------


def _pow2(x: np.ndarray) -> np.ndarray:
    return np.exp2(np.round(np.log2(x)))


@dataclass(frozen=True)
class PlantScaling:
    """Scalings of a partitioned plant ``P: (w, u) -> (z, y)`` and their inverse maps.

    Conventions (original without tilde)::

        x = T x~,  w = sw w~,  u = Su u~,  z = sz z~,  y = Sy y~,  t = tau / omega0

    so that a normalised controller ``u~ = K~(s~) y~`` is ``u = Su K~(s / omega0) Sy^-1 y``
    and a closed-loop gain is ``gamma = gamma~ sz / sw``.

    Attributes
    ----------
    state_scaling : numpy.ndarray, shape (n,)
    time_scale_rad_s : float
        omega0 in rad/s (1.0 for discrete time or without normalisation).
    w_scaling, z_scaling : float
        sw, sz.
    u_scaling : numpy.ndarray, shape (ncon,)
    y_scaling : numpy.ndarray, shape (nmeas,)
    dt : float or None
        Sample period in s (None: continuous time).
    """

    state_scaling: np.ndarray
    time_scale_rad_s: float
    w_scaling: float
    z_scaling: float
    u_scaling: np.ndarray
    y_scaling: np.ndarray
    dt: float | None

    @property
    def gain_factor(self) -> float:
        """Factor from a normalised closed-loop gain to the original one: sz / sw."""
        return self.z_scaling / self.w_scaling

    @property
    def h2_factor(self) -> float:
        """Factor from a normalised closed-loop H2 norm to the original one."""
        w0 = 1.0 if self.dt is not None else self.time_scale_rad_s
        return self.gain_factor * float(np.sqrt(w0))

    def controller_to_original(
        self, Ak: np.ndarray, Bk: np.ndarray, Ck: np.ndarray, Dk: np.ndarray
    ) -> tuple[np.ndarray, ...]:
        """Controller matrices in original units and time (shapes kept)."""
        w0 = 1.0 if self.dt is not None else self.time_scale_rad_s
        su, sy = self.u_scaling, self.y_scaling
        return (
            w0 * Ak,
            w0 * Bk / sy[None, :],
            su[:, None] * Ck,
            su[:, None] * Dk / sy[None, :],
        )

    def gain_to_original(self, K: np.ndarray) -> np.ndarray:
        """State-feedback gain ``u = K x`` in original units from ``u~ = K~ x~``."""
        return self.u_scaling[:, None] * np.asarray(K) / self.state_scaling[None, :]

    def quadratic_form_to_original(self, P: np.ndarray) -> np.ndarray:
        """``P`` with ``x' P x = x~' P~ x~``."""
        tinv = 1.0 / self.state_scaling
        return tinv[:, None] * np.asarray(P) * tinv[None, :]

    def inverse_form_to_original(self, Y: np.ndarray, factor: float = 1.0) -> np.ndarray:
        """``factor T Y~ T``: an inverse Lyapunov matrix in original coordinates (``factor``
        from :meth:`lmi_factor` makes it satisfy the original, non-homogeneous LMI)."""
        t = self.state_scaling
        return factor * t[:, None] * np.asarray(Y) * t[None, :]

    def lyapunov_to_original(self, P: np.ndarray, n_plant: int, factor: float = 1.0) -> np.ndarray:
        """``factor S P~ S`` with ``S = blkdiag(T^-1, I)``: a closed-loop Lyapunov matrix
        (plant states first, controller states unscaled) in original coordinates."""
        s = np.ones(P.shape[0])
        s[:n_plant] = 1.0 / self.state_scaling
        return factor * s[:, None] * np.asarray(P) * s[None, :]

    def lmi_factor(self, kind: str) -> float:
        """Positive factor between normalised and original certificates: ``sw sz / omega0``
        for bounded-real and passivity certificates P (``kind="hinf"``), ``sw^2 / omega0`` for
        H2 certificates P = Q^-1 (``kind="h2"``); the inverse forms Y take the reciprocal."""
        w0 = 1.0 if self.dt is not None else self.time_scale_rad_s
        if kind == "h2":
            return self.w_scaling**2 / w0
        return self.w_scaling * self.z_scaling / w0

    @property
    def frequency_factor(self) -> float:
        """Factor from a normalised (continuous) frequency or eigenvalue to rad/s."""
        return 1.0 if self.dt is not None else self.time_scale_rad_s


@dataclass(frozen=True)
class PlantBlocks:
    """A partitioned plant ``P: (w, u) -> (z, y)`` as arrays: ``A (n, n)``, ``B1 (n, nw)``,
    ``B2 (n, nu)``, ``C1 (nz, n)``, ``C2 (ny, n)``, ``D11``, ``D12``, ``D21``, ``D22``;
    ``dt`` None for continuous time, else the sample period in s. The one definition of the
    blocks, extended by :class:`NormalisedPlant` (with its scaling) and by
    :class:`nanoctl.synthesis._plant.Partition` (with signal names)."""

    A: np.ndarray
    B1: np.ndarray
    B2: np.ndarray
    C1: np.ndarray
    C2: np.ndarray
    D11: np.ndarray
    D12: np.ndarray
    D21: np.ndarray
    D22: np.ndarray
    dt: float | None

    @property
    def n(self) -> int:
        return self.A.shape[0]

    @property
    def dims(self) -> tuple[int, int, int, int, int]:
        """(n, nw, nu, nz, ny)."""
        return (
            self.A.shape[0],
            self.B1.shape[1],
            self.B2.shape[1],
            self.C1.shape[0],
            self.C2.shape[0],
        )

    def blocks(self, *, zero_d22: bool = False) -> dict[str, np.ndarray]:
        """The blocks as a dict (``D22`` set to zero if ``zero_d22``)."""
        return {
            "A": self.A,
            "B1": self.B1,
            "B2": self.B2,
            "C1": self.C1,
            "C2": self.C2,
            "D11": self.D11,
            "D12": self.D12,
            "D21": self.D21,
            "D22": np.zeros_like(self.D22) if zero_d22 else self.D22,
        }


@dataclass(frozen=True)
class NormalisedPlant(PlantBlocks):
    """The blocks of a plant after :func:`normalise_plant` (or as given, with the identity
    scaling) and the scaling that maps results back."""

    scaling: PlantScaling = field(repr=False)


def _time_scale(A: np.ndarray, dt: float | None) -> float:
    if dt is not None or A.size == 0:
        return 1.0
    big = float(np.max(np.abs(np.linalg.eigvals(A))))
    if not np.isfinite(big):
        raise NanoctlValueError("the plant's A matrix has non-finite eigenvalues")
    if big == 0.0:
        big = float(np.linalg.norm(A, 2))
    return float(_pow2(np.array(big))) if big > 0 else 1.0


def normalise_plant(
    mats: Mapping[str, np.ndarray],
    dt: float | None,
    enabled: bool = True,
    reference: Callable[[], Mapping[str, np.ndarray]] | None = None,
) -> NormalisedPlant:
    """Normalise a partitioned plant given as arrays A, B1, B2, C1, C2, D11, D12, D21, D22.

    Parameters
    ----------
    mats : mapping of str to numpy.ndarray
        The plant blocks (SI units); ``C2``/``D21``/``D22`` may have zero rows (state feedback).
    dt : float or None
        Sample period in s, None for continuous time.
    enabled : bool
        False: identity scaling (the arrays are used as given).
    reference : callable, optional
        Returns the blocks of the plant whose scalings are computed (default ``mats``); used
        to apply one common scaling to every vertex of a polytope.
    """
    A = np.asarray(mats["A"], float)
    n = A.shape[0]
    nw, nu = mats["B1"].shape[1], mats["B2"].shape[1]
    nz, ny = mats["C1"].shape[0], mats["C2"].shape[0]
    if not enabled or n == 0:
        sc = PlantScaling(np.ones(n), 1.0, 1.0, 1.0, np.ones(nu), np.ones(ny), dt)
        return _apply(mats, sc)
    ref = reference() if reference is not None else mats
    rA = np.asarray(ref["A"], float)
    B = np.hstack([ref["B1"], ref["B2"]])
    C = np.vstack([ref["C1"], ref["C2"]])
    D = np.block([[ref["D11"], ref["D12"]], [ref["D21"], ref["D22"]]])
    G = control.ss(rA, B, C, D, dt if dt is not None else 0)
    w0 = _time_scale(rA, dt)
    S = normalize(G, time_scale_rad_s=w0 if dt is None else None, state=True, io="scalar")
    su_all, sy_all = float(S.input_scaling[0]), float(S.output_scaling[0])
    # per-channel power-of-two scaling of u and y on top of the scalar one
    Bn, Cn, Dn = np.asarray(S.system.B), np.asarray(S.system.C), np.asarray(S.system.D)
    cu = np.linalg.norm(np.vstack([Bn[:, nw:], Dn[:, nw:]]), axis=0)
    gu = np.ones(nu)
    gu[cu > 0] = _pow2(1.0 / cu[cu > 0])
    ry = np.linalg.norm(np.hstack([Cn[nz:, :], Dn[nz:, :nw]]), axis=1)
    gy = np.ones(ny)
    gy[ry > 0] = _pow2(ry[ry > 0])
    sc = PlantScaling(
        state_scaling=np.asarray(S.state_scaling, float),
        time_scale_rad_s=float(S.time_scale_rad_s) if dt is None else 1.0,
        w_scaling=su_all,
        z_scaling=sy_all,
        u_scaling=su_all * gu,
        y_scaling=sy_all * gy,
        dt=dt,
    )
    return _apply(mats, sc)


def _apply(mats: Mapping[str, np.ndarray], sc: PlantScaling) -> NormalisedPlant:
    """The normalised blocks for the scaling ``sc`` (exact for power-of-two factors)."""
    t = sc.state_scaling
    w0 = 1.0 if sc.dt is not None else sc.time_scale_rad_s
    sw, sz, su, sy = sc.w_scaling, sc.z_scaling, sc.u_scaling, sc.y_scaling
    f = {k: np.asarray(v, float) for k, v in mats.items()}
    return NormalisedPlant(
        A=f["A"] * t[None, :] / t[:, None] / w0,
        B1=f["B1"] * sw / t[:, None] / w0,
        B2=f["B2"] * su[None, :] / t[:, None] / w0,
        C1=f["C1"] * t[None, :] / sz,
        C2=f["C2"] * t[None, :] / sy[:, None],
        D11=f["D11"] * sw / sz,
        D12=f["D12"] * su[None, :] / sz,
        D21=f["D21"] * sw / sy[:, None],
        D22=f["D22"] * su[None, :] / sy[:, None],
        dt=sc.dt,
        scaling=sc,
    )


# -- small helpers on cvxpy expressions -------------------------------------------------------


def sym(M: cp.Expression) -> cp.Expression:
    """The symmetric part (M + M') / 2 (cvxpy needs it to accept an LMI)."""
    return 0.5 * (M + M.T)


def max_eig(M: np.ndarray) -> float:
    """Largest eigenvalue of the symmetric part of M (-inf for an empty matrix)."""
    if M.size == 0:
        return -np.inf
    return float(np.max(np.linalg.eigvalsh(0.5 * (M + M.T))))
