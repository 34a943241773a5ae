"""The driver shared by every full-order output-feedback design (H-infinity, H2,
multi-objective, passivity): normalise, pose the SGC LMIs, solve, reconstruct, map back,
verify, and if verification fails back off the optimal bounds and re-solve for a central
certificate.

First solve: for H-infinity without a pole region and with Clarabel, the LMI is compiled
directly (:mod:`nanoctl.synthesis._conic`; cvxpy's compilation was 60-70 % of a small
design); otherwise, and for every later re-solve, through cvxpy. Plan: the normalised plant,
then the plant as given, each at the solver tolerance, and only then both at relaxed
tolerances (:attr:`SolverOptions.raw_fallback`, :attr:`SolverOptions.retry`).

Tight first (:attr:`SolverOptions.refine`, direct Clarabel solves at the solver tolerance):
the LMI is solved once at tighter tolerances; if its controller verifies and its norm is at
its bound (within :data:`TIGHT_BOUND_RTOL`), that is the design: one solve. Otherwise the
design at the requested tolerances runs as below, and the better verified controller is
kept. Clarabel's iterates do not depend on the tolerances (only its stopping does), so the
tight solve also tells, through a termination callback, whether the solve at the requested
tolerances would reach them: if it would not, that solve is skipped (it would fail at the
same iterate) and the plan moves on. Measured on the 70 plants of benchmarks/synthesis.py:
32 designs take a single solve (before: 11; most singular plants took two, the first solve
and a refinement), 130 direct Clarabel solves in all (before: 152), and every achieved norm
within 3e-6 of the earlier design's except NN3 (-0.66 %), HE7 (-1.6e-5), TF1 (+2.1e-4) and
NN11 (+1.6e-3, still 0.74 % below dkpy's).

The tight solve stops early when gamma stalls (:data:`TIGHT_STALL_WINDOW`): once the
requested tolerances are met, a fall of less than 1e-5 over 5 iterations ends it (status
"Stalled", the requested tolerances holding at that iterate). Its later iterations only push
the residuals down and, on singular plants, often end in a numerical failure or at an
ill-conditioned point whose controller fails verification, after which the standard solve
repeats the first iterations. Measured on the 70 plants (with the faer KKT solver): 37 designs
take a single solve (28 without the stall rule); gamma within 2e-4 of the design without
it on all but AC5 (+1.3 %), NN3 (+0.30 %), AC7 (+0.16 %), NN5 (+0.08 %), TF1 (+0.05 %),
HE2 (+0.02 %), all plants where no other tool of the benchmark succeeds, and
AC12 (optimum 0: 1.8e-5 -> 2.6e-5), NN11 (-0.25 %), BDT1 (-1.2 %), AC6, AC8 (-0.04 %).

Reconstruction ladder (numerically careful reconstruction): an interior-point solution at
the optimum sits on the boundary of the LMI set, where ``I - X Y`` is close to singular and
the variables can be large (for singular plants the infimum is only approached as they
grow). The controller is first reconstructed from the optimal solution; if it fails its
numpy verification (closed-loop norm above the bound, a pole outside the region, or a
certificate violated beyond the tolerance), the design is re-solved, in this order, keeping
the passing controller with the lowest verified norm and stopping at the first within
``10 backoff`` of the optimum:

0. after a direct Clarabel solve: the same problem through cvxpy (another point of the
   optimal face; measured on COMPleib AC4);
1. with the certificate's size limited, ``X, Y <= rho I`` and ``|[[K^, L^], [M^, N^]]|_F <=
   rho_t`` with rho, rho_t a third of the optimum's (the best bound at a bounded,
   better-conditioned point; one cvxpy problem with rho as Parameters);
2. the optimum again with a coupling margin of 1e-3 instead of
   :attr:`SolverOptions.coupling_margin` (``I - X Y`` kept further from singular; the margin
   is a cvxpy Parameter of the same problem); also for feasibility designs;
3. with every optimised bound b fixed to ``b (1 + 10 backoff)``, minimising kappa with
   ``X, Y <= kappa I`` and ``|Theta^|_F <= kappa`` (the smallest, most central certificate
   at that level); then the size limited to a tenth; then ``b (1 + 100 backoff)``.

Refinement (H-infinity, after the design at the requested tolerances when the tight solve
gave no verified controller): when the first certificate is large, the LMI is solved once
more at the tight tolerances with an iteration limit below the tight solve's (else it would
repeat it) and the better verified controller kept.

The reported bounds are those certified by the LMI solution the controller came from; the
optimum is kept in ``details`` (``gamma_optimal``, ``h2_cost_optimal``) with the relative
``backoff`` between them, and ``refined`` says whether the controller came from a solve at
the tight tolerances (the tight first solve or the refinement).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import NamedTuple

import control
import cvxpy as cp
import numpy as np

from nanoctl.errors import NanoctlValueError, SolverError
from nanoctl.synthesis import _sgc
from nanoctl.synthesis._common import (
    Timer,
    infeasible_result,
    normalised_region,
    region_blocks,
    region_numpy,
    relative_margin,
)
from nanoctl.synthesis._plant import (
    Partition,
    closed_loop_matrices,
    closed_loop_system,
    controller_system,
    pbh_reason,
    shift_d22,
    verify,
)
from nanoctl.synthesis.lmi import (
    NormalisedPlant,
    Solved,
    SolverOptions,
    SynthesisStatus,
    normalise_plant,
    raise_unless_usable,
    relaxations,
    solve,
    solve_attempts,
)
from nanoctl.synthesis.regions import Region
from nanoctl.synthesis.result import LmiCertificate, SynthesisResult, Verification

__all__ = ["Bounds", "Spec", "design", "project_feedthrough", "reasons"]


class Bounds(NamedTuple):
    """Certified closed-loop bounds in original units (None where not bounded)."""

    gamma: float | None
    h2_cost: float | None


@dataclass
class Spec:
    """What a design adds to the SGC variables.

    ``build(npl, v, blocks, margin)`` returns ``(bounds, constraints)``: ``bounds`` maps a
    name ("gamma" or "h2") to the cvxpy expression of that (normalised) bound, minimised as
    their weighted sum (``weights``); an empty dict makes a feasibility problem (kappa is
    minimised instead). ``certificate(npl, mats_n, P, bounds_n)`` returns the relative margin
    of the closed-loop certificate in numpy. ``to_original(bounds_n, scaling)`` maps the
    bounds back to ``(gamma, h2_cost)``. ``extra_verify(closed_loop)`` returns
    ``(ok, message, details)`` for checks beyond poles and norms (passivity).
    """

    method: str
    build: Callable
    certificate: Callable
    to_original: Callable
    weights: dict[str, float] = field(default_factory=dict)
    extra_verify: Callable | None = None
    inequality: str = ""
    certificate_kind: str = "hinf"
    recertify: Callable | None = None
    """``recertify(npl, mats_n, bounds_n, norm_n) -> (bounds_n, P, margin) | None``: a
    certificate of
    the reconstructed controller itself at its own (verified) norm, used when the LMI bound of
    the solver is slightly below the norm the controller achieves (single-objective designs
    without region)."""
    """Which :meth:`PlantScaling.lmi_factor` maps the certificate P to original units."""
    hinf_channel: tuple[list[int], list[int]] | None = None
    h2_channel: tuple[list[int], list[int]] | None = None
    infeasible_hint: str = ""
    conic: Callable | None = None
    """``conic(npl, margin, coupling_margin) -> (ConicProblem, VarLayout)``: the problem of
    ``build`` (without region) compiled directly for Clarabel, used for the first solve when
    the solver is Clarabel and there is no pole region (see :mod:`nanoctl.synthesis._conic`);
    the scalar variables named in ``conic_bounds`` are the bounds."""
    conic_bounds: tuple[str, ...] = ()
    zero_feedthrough: tuple[list[int], list[int]] | None = None
    """Channel (z rows, w columns) whose closed-loop feedthrough must vanish (continuous H2):
    Dk is projected onto ``D11 + D12 Dk D21 = 0`` there after the solve."""


def reasons(part: Partition, reg: Region | None, opts: SolverOptions, what: str) -> str:
    """Why an output-feedback LMI is infeasible: unstabilisable / undetectable modes (PBH)
    or the constraints themselves."""
    r1 = pbh_reason(part.A, part.B2, part.dt, reg)
    r2 = pbh_reason(part.A, part.C2, part.dt, reg, dual=True)
    r = "; ".join(x for x in (r1, r2) if x)
    return r or (
        f"no full-order controller satisfies the {what} constraints (the LMI is infeasible: "
        f"solver {opts.solver} returned a certificate of infeasibility)"
    )


def project_feedthrough(
    part: Partition, Dk: np.ndarray, channel: tuple[list[int], list[int]]
) -> np.ndarray:
    """Dk corrected by the least-norm step that makes ``D11 + D12 Dk D21`` vanish on the
    channel (the solver satisfies that equality only to its tolerance)."""
    rows, cols = channel
    D12, D21 = part.D12[rows, :], part.D21[:, cols]
    R = part.D11[np.ix_(rows, cols)] + D12 @ Dk @ D21
    if not np.any(R):
        return Dk
    return Dk - np.linalg.pinv(D12) @ R @ np.linalg.pinv(D21)


def _kappa_constraints(v: _sgc.SgcVariables, kappa: cp.Variable) -> list[cp.Constraint]:
    n = v.X.shape[0]
    I = np.eye(n)
    Theta = cp.bmat([[v.K, v.L], [v.M, v.N]])
    return [v.X << kappa * I, v.Y << kappa * I, cp.norm(Theta, "fro") <= kappa]


def design(
    part: Partition,
    spec: Spec,
    reg: Region | None,
    opts: SolverOptions,
    timer: Timer,
) -> SynthesisResult:
    """Run an output-feedback design (see the module docstring): on the normalised plant,
    then (``opts.raw_fallback``) on the plant as given if that fails. A plant with an
    unstabilisable or undetectable mode (outside the region) is infeasible without a solve
    (PBH rank test, smallest singular value below 1e-9 relative)."""
    certain = reasons(part, reg, opts, "")
    if "PBH" in certain:
        return infeasible_result(spec.method, certain, None, opts, timer)
    # plan: the normalised plant, then the plant as given, each at the solver tolerance; only
    # then the relaxed tolerances (10x, 100x), normalised and raw. Measured on COMPleib WEC3
    # and TG1: the normalised problem fails numerically at every tolerance while the raw
    # one solves at once, so relaxed retries before the raw plant only cost time.
    plan = [(opts.normalise, (1.0,))]
    if opts.normalise and opts.raw_fallback:
        plan.append((False, (1.0,)))
    relaxed = relaxations(opts)[1:]
    if relaxed:
        plan += [(norm, relaxed) for norm, _ in list(plan)]
    errors: list[str] = []
    for k, (normalise, relax) in enumerate(plan):
        try:
            return _design(part, spec, reg, opts, timer, normalise, relax)
        except SolverError as e:
            where = "normalised plant" if normalise else "plant as given"
            tol = "the solver tolerance" if relax == (1.0,) else "relaxed tolerances"
            errors.append(f"on the {where} at {tol}: {e}")
            if k == len(plan) - 1:
                raise SolverError("; ".join(errors)) from e
    raise AssertionError("unreachable")


def _design(
    part: Partition,
    spec: Spec,
    reg: Region | None,
    opts: SolverOptions,
    timer: Timer,
    normalise: bool,
    relax: tuple[float, ...],
) -> SynthesisResult:
    npl = normalise_plant(part.blocks(zero_d22=True), part.dt, normalise)
    nreg = normalised_region(reg, npl)
    conic_cache: dict[float, tuple] = {}
    solved_by_conic = spec.conic is not None and nreg is None and opts.solver == "CLARABEL"
    attempt = _attempt(part, npl, spec, reg, nreg, opts)
    tight: _Tight | None = None
    if solved_by_conic and opts.refine and relax == (1.0,):
        tight = _solve_tight(npl, spec, opts, attempt, conic_cache)
        if tight.out is not None and _bound_attained(tight.out, spec, npl):
            return _result(part, npl, spec, opts, timer, normalise, tight.candidate(), True)
    if tight is not None and tight.out is None and tight.standard_fails:
        raise SolverError(
            f"solver {opts.solver} stopped with status '{tight.status}' on the {spec.method} "
            "LMI before reaching the requested tolerances (the solve at those tolerances "
            "takes the same iterates); try SolverOptions(solver='SCS'), a looser tolerance, "
            "normalise=True, or a minimal realisation of the plant"
        )
    good = tight if tight is not None and tight.out is not None else None
    t_tight = tight.solver_time_s if tight is not None else 0.0
    try:
        # the refinement after the standard solve only if the tight solve gave no verified
        # controller (else it is the refined candidate), see _standard; it stops short of
        # a tight solve that ended by itself (it would repeat it), not of one stopped by
        # the stall rule (it runs on past it: measured on COMPleib AC8, raw plant: stalled
        # at 57 and 52 iterations destabilising, 94 verified, 1.61811)
        after = 0
        if tight is not None and tight.out is None:
            after = tight.iterations
            if tight.status == "Stalled":
                after = opts.max_iter + REFINE_SHORT_OF_TIGHT
        std = _standard(part, npl, spec, reg, nreg, opts, timer, relax, attempt, conic_cache, after)
    except SolverError:
        if good is not None:
            return _result(part, npl, spec, opts, timer, normalise, good.candidate(), True)
        raise
    if isinstance(std, SynthesisResult):  # infeasible at the default tolerances
        if good is not None:
            return _result(part, npl, spec, opts, timer, normalise, good.candidate(), True)
        return std
    t_all = std.solver_time_s + t_tight
    if good is not None and _norm_key(good.out) < _norm_key(std.out):
        return _result(part, npl, spec, opts, timer, normalise, good.candidate(t_all), True)
    return _result(
        part, npl, spec, opts, timer, normalise, std._replace(solver_time_s=t_all), std.refined
    )


class _Candidate(NamedTuple):
    """A verified design: the attempt, the optimal normalised bounds of its LMI, the solver
    time spent so far and the last solver status."""

    out: _Attempt
    opt_n: dict[str, float]
    solver_time_s: float
    status: str
    refined: bool = False


def _standard(
    part: Partition,
    npl: NormalisedPlant,
    spec: Spec,
    reg: Region | None,
    nreg: Region | None,
    opts: SolverOptions,
    timer: Timer,
    relax: tuple[float, ...],
    attempt: Callable[[_sgc.SgcValues, dict[str, float]], _Attempt],
    conic_cache: dict,
    refine_below: int,
) -> _Candidate | SynthesisResult:
    """The design at the solver tolerance (times ``relax``): first solve, reconstruction and
    the ladder if verification fails; then the refinement solve (:func:`_refine`, the better
    verified controller kept) if the first certificate is large and ``refine_below``, the
    iterations of a tight solve that gave no verified controller, is not 0 (none), and the
    refinement's limit (:func:`_refine_limit`, below ``refine_below``) exceeds the first
    solve's iterations. The refinement is the tight solve stopped earlier
    (Clarabel is deterministic): with a limit at or above the tight solve's iterations it
    would repeat it; stopped earlier it can end "almost solved" where the tight solve ran on
    to a worse point (measured: COMPleib AC8, raw plant, 91 iterations 1.61739, 100 not
    verified). An infeasible problem gives its SynthesisResult."""
    what = spec.method.replace("_", " ")
    cvx: _CvxProblem | None = None
    solved_by_conic = spec.conic is not None and nreg is None and opts.solver == "CLARABEL"
    if solved_by_conic:
        solved, values, opt_n, first_iterations = _solve_conic(npl, spec, opts, relax, conic_cache)
    else:
        cvx = _CvxProblem(npl, spec, nreg, opts)
        solved = solve(cvx.prob, opts, margin=cvx.margin, what=f"{spec.method} LMI", relax=relax)
        values, opt_n = (
            (cvx.values(), cvx.bounds_value())
            if solved.status == SynthesisStatus.OPTIMAL
            else (None, {})
        )
    if solved.status == SynthesisStatus.INFEASIBLE:
        why = reasons(part, reg, opts, what)
        if spec.infeasible_hint and "PBH" not in why:
            why = f"{why}; {spec.infeasible_hint}"
        return infeasible_result(spec.method, why, solved, opts, timer)
    if solved.status != SynthesisStatus.OPTIMAL:
        why = reasons(part, reg, opts, what)
        if "PBH" in why:
            return infeasible_result(spec.method, why, solved, opts, timer)
    try:
        raise_unless_usable(solved, opts, f"{spec.method} LMI")
    except SolverError as e:
        if spec.infeasible_hint:
            raise SolverError(f"{e}; note: {spec.infeasible_hint}") from e
        raise
    assert values is not None
    solver_time = solved.solver_time_s
    last_status = solved.cvxpy_status
    out = attempt(values, opt_n)
    if not out.ver.passed:
        if cvx is None:  # the ladder re-solves variants of the problem: pose it in cvxpy
            cvx = _CvxProblem(npl, spec, nreg, opts)
        out2, solver_time2, last_status2 = _ladder(
            cvx, values, opt_n, attempt, opts, spec, same=solved_by_conic
        )
        solver_time += solver_time2
        last_status = last_status2 or last_status
        out = out2 or out
    if not out.ver.passed:
        raise SolverError(
            f"{spec.method}: the controller from solver {opts.solver} failed its numpy "
            f"verification ({out.ver.message})"
            + (
                ", also after the reconstruction ladder (size limits, coupling margin, backed-off "
                "bounds)"
                if opt_n
                else ""
            )
            + "; try SolverOptions(tolerance=1e-9), coupling_margin=1e-2, or another solver"
        )
    refined = False
    if (
        solved_by_conic
        and _approached(values)
        and refine_below > 0
        and _refine_limit(opts, first_iterations, refine_below) > first_iterations
    ):
        ref = _refine(npl, spec, opts, attempt, conic_cache, first_iterations, opt_n, refine_below)
        if ref is not None:
            out_r, opt_r, solver_r = ref
            solver_time += solver_r
            if _norm_key(out_r) < _norm_key(out):
                out, opt_n, refined = out_r, opt_r, True
    return _Candidate(out, opt_n, solver_time, last_status, refined)


def _result(
    part: Partition,
    npl: NormalisedPlant,
    spec: Spec,
    opts: SolverOptions,
    timer: Timer,
    normalise: bool,
    c: _Candidate,
    refined: bool,
) -> SynthesisResult:
    """The SynthesisResult of a verified candidate (bounds and certificate in original
    units; the LMI optimum and the back-off from it in ``details``)."""
    out, opt_n = c.out, c.opt_n
    gamma, h2c = spec.to_original(out.bounds_n, npl.scaling)
    backoff = max(
        [0.0]
        + [out.bounds_n[k] / opt_n[k] - 1 for k in opt_n if opt_n[k] > 0 and k in out.bounds_n]
    )
    details = {
        "reconstruction_condition": out.cond,
        "backoff": backoff,
        "normalised": float(normalise),
        "refined": float(refined),
    }
    for k, val in spec.to_original(opt_n, npl.scaling)._asdict().items():
        if val is not None:
            details[f"{k}_optimal"] = val
    details.update(out.extra)
    return SynthesisResult(
        method=spec.method,
        status=SynthesisStatus.OPTIMAL,
        controller=out.K,
        gain=None,
        gamma=gamma,
        h2_cost=h2c,
        closed_loop=out.cl,
        closed_loop_poles=out.poles,
        verification=out.ver,
        certificate=LmiCertificate(
            inequality=spec.inequality,
            matrices={
                "P": npl.scaling.lyapunov_to_original(
                    out.P_n, npl.n, npl.scaling.lmi_factor(spec.certificate_kind)
                ),
                "P_normalised": out.P_n,
            },
        ),
        solve_time_s=timer.elapsed_s,
        solver_time_s=c.solver_time_s,
        solver=opts.solver,
        solver_status=c.status,
        details=details,
    )


def _conic_problem(
    npl: NormalisedPlant, spec: Spec, opts: SolverOptions, relax: float, cache: dict
) -> tuple:
    """``spec.conic`` at the strictness margin for ``relax``, built once per margin."""
    assert spec.conic is not None
    margin = opts.effective_strictness * relax
    if margin not in cache:
        cache[margin] = spec.conic(npl, margin, opts.coupling_margin)
    return cache[margin]


def _solve_conic(
    npl: NormalisedPlant,
    spec: Spec,
    opts: SolverOptions,
    relax: tuple[float, ...],
    cache: dict,
) -> tuple[Solved, _sgc.SgcValues | None, dict[str, float], int]:
    """The first solve compiled directly for Clarabel (:mod:`nanoctl.synthesis._conic`),
    with the retry logic of :func:`solve_attempts`."""
    assert spec.conic is not None
    last: dict[str, object] = {}

    def run(relax: float) -> tuple[str, float, str]:
        prob, lay = _conic_problem(npl, spec, opts, relax, cache)
        res = prob.solve(opts.clarabel_settings(relax))
        last.update(res=res, lay=lay)
        return res.status, res.solve_time_s, ""

    solved = solve_attempts(run, opts, relax)
    res, lay = last["res"], last["lay"]
    iterations = int(res.iterations)  # type: ignore[attr-defined]
    if solved.status != SynthesisStatus.OPTIMAL or res.x is None:  # type: ignore[attr-defined]
        return solved, None, {}, iterations
    x = res.x  # type: ignore[attr-defined]
    values = _sgc.conic_values(lay, x)
    opt_n = {k: float(lay.value(x, k)[0, 0]) for k in spec.conic_bounds}  # type: ignore[attr-defined]
    return solved, values, opt_n, iterations


TIGHT_MAX_ITER = 100
"""Iteration limit of the tight first solve (:func:`_solve_tight`); when it is reached,
Clarabel's reduced tolerances (the requested ones) decide. Measured on COMPleib: 20-60
iterations at the default tolerances, 30-90 at the tight ones; AC8 stalls without
converging for 355."""

TIGHT_STALL_WINDOW, TIGHT_STALL_RTOL = 5, 1e-5
"""The tight first solve stops once the requested tolerances are met and gamma has fallen
by less than 1e-5 (relative) over the last 5 iterations (:meth:`ConicProblem.solve`,
``stall``): the iterations after that only push the residuals down, and on singular plants
they end in numerical failure or at an ill-conditioned point. Measured on the COMPleib
plants with at most 12 states (iteration logs of the tight solve): 21 of 62 solves stop
earlier, 350 iterations fewer; gamma at the stop within 6e-4 of the solve's end (above it
on 16, below on 5); the verified designs are in benchmarks/synthesis.py."""

TIGHT_BOUND_RTOL = 1e-4
"""The tight controller alone is kept only if its verified norm is within this of the LMI
bound it came with (the bound is then the optimum the LMI can certify, and no other solve
can do better than its tolerance). A norm well below its bound means the bound says little
(optimum near zero, where the strictness margin bounds gamma from below, or a loose
face of the optimum): measured on COMPleib AC1 (norm 1.8e-7 tight against 1.4e-9 at the
default tolerances), UWV (2.3e-6 against 7.8e-7), AC5 (670.37 against 669.07); the
standard design then runs too and the better verified controller is kept."""


_FAILURES = ("NumericalError", "InsufficientProgress")
"""Clarabel statuses of a solve that stopped on a numerical failure (not a limit)."""


class _Tight(NamedTuple):
    """Outcome of :func:`_solve_tight`: the verified attempt (None if the solve was not
    optimal or the controller failed verification), its LMI optimum and the solver time."""

    out: _Attempt | None
    opt_n: dict[str, float]
    solver_time_s: float
    iterations: int
    standard_fails: bool
    """The solve at the default tolerances is known to fail (:func:`_solve_tight`)."""
    status: str
    """Clarabel's status of the tight solve."""

    def candidate(self, solver_time_s: float | None = None) -> _Candidate:
        assert self.out is not None
        t = self.solver_time_s if solver_time_s is None else solver_time_s
        return _Candidate(self.out, self.opt_n, t, "optimal")


def _solve_tight(
    npl: NormalisedPlant,
    spec: Spec,
    opts: SolverOptions,
    attempt: Callable[[_sgc.SgcValues, dict[str, float]], _Attempt],
    cache: dict,
) -> _Tight:
    """The first solve of :attr:`SolverOptions.refine`: the direct Clarabel problem at the
    tight tolerances of :meth:`SolverOptions.clarabel_settings` (``refine=True``),
    reconstructed and verified. A solve that stalls short of them (reduced tolerances met) or
    stops at :data:`TIGHT_MAX_ITER` gives a candidate too, but only if its controller passes
    the numpy verification (closed-loop norm and certificate checked independently of the
    solver's claim)."""
    prob, lay = _conic_problem(npl, spec, opts, 1.0, cache)
    settings = opts.clarabel_settings(refine=True)
    settings["max_iter"] = min(opts.max_iter, TIGHT_MAX_ITER)
    res = prob.solve(
        settings,
        almost_solved=True,
        watch=opts.clarabel_settings(),
        stall=(TIGHT_STALL_WINDOW, TIGHT_STALL_RTOL),
    )
    # a numerical failure before the default tolerances were ever met: the solve at those
    # tolerances follows the same iterates to the same failure (see ConicProblem.solve)
    doomed = res.clarabel_status in _FAILURES and res.watched_met_at is None
    if res.x is None:
        return _Tight(None, {}, res.solve_time_s, res.iterations, doomed, res.clarabel_status)
    opt_n = {k: float(lay.value(res.x, k)[0, 0]) for k in spec.conic_bounds}
    out = attempt(_sgc.conic_values(lay, res.x), opt_n)
    ok = out if out.ver.passed else None
    return _Tight(ok, opt_n, res.solve_time_s, res.iterations, doomed, res.clarabel_status)


def _bound_attained(out: _Attempt, spec: Spec, npl: NormalisedPlant) -> bool:
    """Whether the verified norm is within :data:`TIGHT_BOUND_RTOL` of the certified bound."""
    gamma = spec.to_original(out.bounds_n, npl.scaling).gamma
    norm = out.ver.hinf_norm
    return gamma is not None and norm is not None and norm >= gamma * (1 - TIGHT_BOUND_RTOL)


def _norm_key(out: _Attempt) -> float:
    """What a refinement or a ladder rung must improve: the verified closed-loop
    H-infinity norm (H2 for H2 designs; feasibility designs: all equal)."""
    v = out.ver.hinf_norm if out.ver.hinf_norm is not None else out.ver.h2_norm
    return float(v) if v is not None else float("inf")


REFINE_ITER_FACTOR = 3
"""Iteration limit of the refinement solve, relative to the first solve (+10); when it is
reached, Clarabel's reduced tolerances (the requested ones) decide. Measured on COMPleib
NN11: 31 iterations at the default tolerance (gamma 0.04844), 60 refined: 0.04671, 90:
0.04574; AC8 stalls without converging for 355."""

REFINE_MIN_SIZE = 300.0
"""Refine only when the certificate of the first solve is this large, max(|X|, |Y|) on the
normalised plant (order one): an optimum that is only approached as X or Y grow. Measured
on the COMPleib plants with at most 12 states: every refinement gain above 1e-5 had a size
of at least 477 (HE2, gain 1e-3); below 300 the gains were 1e-5 or less."""


def _approached(values: _sgc.SgcValues | None) -> bool:
    """Whether the first solution's certificate is large (see :data:`REFINE_MIN_SIZE`)."""
    if values is None:
        return False
    size = max(float(np.linalg.norm(values.X, 2)), float(np.linalg.norm(values.Y, 2)))
    return size >= REFINE_MIN_SIZE


REFINE_SHORT_OF_TIGHT = 5
"""The refinement stops at least this many iterations before the tight solve whose last
iterate failed verification (the same iterates, Clarabel being deterministic). Measured on
COMPleib NN12 (faer KKT solver): the tight solve ends "solved" at iteration 83 with gamma
6.29389 and a controller that destabilises the loop (reconstruction condition 2.4e10);
stopped at 45, 50, ..., 80 iterations it gives verified controllers, 6.29492 to 6.29394."""


def _refine_limit(opts: SolverOptions, first_iterations: int, tight_iterations: int) -> int:
    """Iteration limit of the refinement solve (see :data:`REFINE_ITER_FACTOR` and
    :data:`REFINE_SHORT_OF_TIGHT`)."""
    return min(
        opts.max_iter,
        REFINE_ITER_FACTOR * first_iterations + 10,
        tight_iterations - REFINE_SHORT_OF_TIGHT,
    )


def _refine(
    npl: NormalisedPlant,
    spec: Spec,
    opts: SolverOptions,
    attempt: Callable[[_sgc.SgcValues, dict[str, float]], _Attempt],
    cache: dict,
    first_iterations: int,
    first_opt: dict[str, float],
    tight_iterations: int,
) -> tuple[_Attempt, dict[str, float], float] | None:
    """The refinement solve of :attr:`SolverOptions.refine`: the verified attempt from the
    LMI at the tighter tolerances, its bounds and the solver time; None if the solve is not
    optimal or the controller fails its verification (no ladder: the first design stands)."""
    prob, lay = _conic_problem(npl, spec, opts, 1.0, cache)
    settings = opts.clarabel_settings(refine=True)
    settings["max_iter"] = _refine_limit(opts, first_iterations, tight_iterations)
    res = prob.solve(settings, almost_solved=True)
    if res.status != "optimal" or res.x is None:
        return None
    opt_n = {k: float(lay.value(res.x, k)[0, 0]) for k in spec.conic_bounds}
    if all(opt_n[k] >= first_opt[k] * (1 - 1e-6) for k in opt_n):
        return None  # no lower bound: nothing to verify
    out = attempt(_sgc.conic_values(lay, res.x), opt_n)
    solver_s = res.solve_time_s
    return (out, opt_n, solver_s) if out.ver.passed else None


class _CvxProblem:
    """The design's cvxpy problem (margin and coupling margin as Parameters)."""

    def __init__(
        self, npl: NormalisedPlant, spec: Spec, nreg: Region | None, opts: SolverOptions
    ) -> None:
        self.n = npl.n
        self.v = v = _sgc.variables(npl)
        blk = _sgc.blocks(npl, v)
        self.margin = margin = cp.Parameter(nonneg=True, name="margin")
        self.bounds, cons = spec.build(npl, v, blk, margin)
        self.cpl = cp.Parameter(nonneg=True, name="coupling_margin", value=opts.coupling_margin)
        cons = cons + _sgc.coupling(v, self.cpl, margin)
        if nreg is not None:
            cons += region_blocks(nreg, blk[0], blk[4], margin)
        if self.bounds:
            self.obj = sum(spec.weights.get(k, 1.0) * e for k, e in self.bounds.items())
        else:
            kappa0 = cp.Variable(name="kappa")
            cons += _kappa_constraints(v, kappa0)
            self.obj = kappa0
        self.cons = cons
        self.prob = cp.Problem(cp.Minimize(self.obj), cons)

    def values(self) -> _sgc.SgcValues:
        return _sgc.values(self.v)

    def bounds_value(self) -> dict[str, float]:
        return {k: float(e.value) for k, e in self.bounds.items()}


def _ladder(
    cvx: _CvxProblem,
    s1: _sgc.SgcValues,
    opt_n: dict[str, float],
    attempt: Callable[[_sgc.SgcValues, dict[str, float]], _Attempt],
    opts: SolverOptions,
    spec: Spec,
    *,
    same: bool = False,
) -> tuple[_Attempt | None, float, str]:
    """The reconstruction ladder of the module docstring: the controller with the lowest
    verified norm among the rungs tried, stopping at the first that passes within
    ``10 backoff`` of the optimum (or None if none passes), the solver time spent and the
    last cvxpy status. ``same``: the first solve was the direct Clarabel one; the ladder
    then starts with the same problem posed by cvxpy (another point of the same optimal
    face, which Clarabel reaches through cvxpy's own problem scaling: measured on COMPleib
    AC4, where the direct solution reconstructs an unstable loop and cvxpy's a good one)."""
    v, bounds, obj, cons, margin = cvx.v, cvx.bounds, cvx.obj, cvx.cons, cvx.margin
    # 1) the same problem with the certificate's size limited (X, Y <= rho I,
    #    |Theta^| <= rho_t): the optimum at a bounded, better-conditioned point
    size_x = max(float(np.linalg.norm(s1.X, 2)), float(np.linalg.norm(s1.Y, 2)), 1.0)
    size_t = max(float(np.linalg.norm(np.block([[s1.K, s1.L], [s1.M, s1.N]]))), 1.0)
    rho = cp.Parameter(nonneg=True, name="rho")
    rho_t = cp.Parameter(nonneg=True, name="rho_theta")
    n = cvx.n
    Theta = cp.bmat([[v.K, v.L], [v.M, v.N]])
    limited = cp.Problem(
        cp.Minimize(obj),
        [*cons, v.X << rho * np.eye(n), v.Y << rho * np.eye(n), cp.norm(Theta, "fro") <= rho_t],
    )
    # 2) fixed, backed-off bounds with the smallest certificate (kappa)
    pars = {k: cp.Parameter(name=f"{k}_bound") for k in bounds}
    kappa = cp.Variable(name="kappa")
    central = cp.Problem(
        cp.Minimize(kappa),
        [*cons, *(bounds[k] <= pars[k] for k in bounds), *_kappa_constraints(v, kappa)],
    )
    ladder: list[tuple[str, float]] = [("same", 0.0)] if same else []
    ladder += [("limit", 3.0)] if bounds else []
    ladder += [("coupling", max(1e-3, opts.coupling_margin))]
    if bounds:  # bounded losses before the unbounded one of a tight size limit
        ladder += [("central", opts.backoff * 10), ("limit", 10.0), ("central", opts.backoff * 100)]
    good_enough = 10 * opts.backoff
    solver_time, last_status = 0.0, ""
    best: _Attempt | None = None
    for kind, f in ladder:
        if kind == "same":
            s2 = solve(cvx.prob, opts, margin=margin, what=f"{spec.method} LMI (cvxpy)")
        elif kind == "coupling":
            cvx.cpl.value = f
            s2 = solve(cvx.prob, opts, margin=margin, what=f"{spec.method} LMI (coupling margin)")
        elif kind == "limit":
            rho.value, rho_t.value = size_x / f, size_t / f
            s2 = solve(limited, opts, margin=margin, what=f"{spec.method} LMI (size-limited)")
        else:
            for name, p in pars.items():
                p.value = opt_n[name] * (1 + f) + 1e-12
            s2 = solve(central, opts, margin=margin, what=f"{spec.method} LMI (back-off)")
        solver_time += s2.solver_time_s
        last_status = s2.cvxpy_status
        if s2.status != SynthesisStatus.OPTIMAL:
            continue
        now = {k: float(e.value) for k, e in bounds.items()}
        if kind == "coupling" and not bounds:
            now = {}
        if kind == "central":
            now = {k: float(p.value) for k, p in pars.items()}
        out2 = attempt(_sgc.values(v), now)
        if not out2.ver.passed:
            continue
        if best is None or _norm_key(out2) < _norm_key(best):
            best = out2
        loss = max([0.0] + [out2.bounds_n[k] / opt_n[k] - 1 for k in opt_n if opt_n[k] > 0])
        if loss <= good_enough:
            break
    return best, solver_time, last_status


@dataclass
class _Attempt:
    K: control.StateSpace | None
    cl: control.StateSpace | None
    poles: np.ndarray
    ver: Verification
    bounds_n: dict[str, float]
    P_n: np.ndarray
    cond: float
    extra: dict[str, float]


def _failed(msg: str, bounds_n: dict[str, float], n: int) -> _Attempt:
    ver = Verification(False, np.nan, None, None, None, False, -np.inf, False, msg)
    return _Attempt(None, None, np.zeros(0, complex), ver, bounds_n, np.zeros((n, n)), np.inf, {})


def _attempt(
    part: Partition,
    npl: NormalisedPlant,
    spec: Spec,
    reg: Region | None,
    nreg: Region | None,
    opts: SolverOptions,
) -> Callable[[_sgc.SgcValues, dict[str, float]], _Attempt]:
    def run(s: _sgc.SgcValues, bounds_n: dict[str, float]) -> _Attempt:
        try:
            Ak, Bk, Ck, Dk, U, V, cond = _sgc.reconstruct(npl, s)
        except np.linalg.LinAlgError as e:
            return _failed(f"reconstruction failed: {e}", bounds_n, 2 * npl.n)
        if not np.all(np.isfinite(np.hstack([Ak.ravel(), Bk.ravel(), Ck.ravel(), Dk.ravel()]))):
            return _failed("reconstruction produced non-finite matrices", bounds_n, 2 * npl.n)
        # certificate in normalised coordinates: closed loop with the reconstructed controller
        mats_n = closed_loop_matrices(npl, Ak, Bk, Ck, Dk)
        Pcl = _sgc.closed_loop_lyapunov(s, U, V)
        marg = spec.certificate(npl, mats_n, Pcl, bounds_n)
        if nreg is not None:
            Acl = mats_n[0]
            neg = region_numpy(nreg, Pcl @ Acl, Pcl)
            marg = min(marg, relative_margin(neg, []))
        # original units, then the D22 loop shift
        Ao, Bo, Co, Do = npl.scaling.controller_to_original(Ak, Bk, Ck, Dk)
        if spec.zero_feedthrough is not None:
            Do = project_feedthrough(part, Do, spec.zero_feedthrough)
        try:
            Ao, Bo, Co, Do = shift_d22(part, Ao, Bo, Co, Do)
            mats = closed_loop_matrices(part, Ao, Bo, Co, Do)
        except NanoctlValueError as e:
            return _failed(str(e), bounds_n, 2 * npl.n)
        K = controller_system(part, Ao, Bo, Co, Do, name="K")
        cl = closed_loop_system(part, mats, name="closed_loop")
        gamma, h2c = spec.to_original(bounds_n, npl.scaling)
        ver, poles = verify(
            cl,
            part.dt,
            region=reg,
            gamma=gamma,
            h2_cost=h2c,
            certificate_margin=marg,
            certificate_tol=1e-6,
            hinf_channel=spec.hinf_channel,
            h2_channel=spec.h2_channel,
        )
        extra: dict[str, float] = {}
        if (
            not ver.passed
            and spec.recertify is not None
            and ver.stable
            and ver.poles_in_region is not False
            and ver.norms_within_bounds is False
            and nreg is None
        ):
            # the controller is good but the LMI bound from the solver is a hair too small:
            # certify this controller directly (Riccati / Lyapunov certificate at its norm)
            norm_n = ver.hinf_norm / npl.scaling.gain_factor if ver.hinf_norm else None
            rc = spec.recertify(npl, mats_n, bounds_n, norm_n)
            if rc is not None:
                bounds2, P2, marg2 = rc
                g2, h2c2 = spec.to_original(bounds2, npl.scaling)
                ver2, poles = verify(
                    cl,
                    part.dt,
                    gamma=g2,
                    h2_cost=h2c2,
                    certificate_margin=marg2,
                    certificate_tol=1e-6,
                    hinf_value=ver.hinf_norm if spec.hinf_channel is None else None,
                )
                if ver2.passed:
                    ver, bounds_n, Pcl = ver2, bounds2, P2
                    extra["recertified"] = 1.0
        if spec.extra_verify is not None and ver.stable:
            ok, msg, extra = spec.extra_verify(cl)
            if not ok:
                ver = Verification(
                    ver.stable,
                    ver.spectral_abscissa,
                    ver.poles_in_region,
                    ver.hinf_norm,
                    ver.h2_norm,
                    ver.norms_within_bounds,
                    ver.certificate_margin,
                    False,
                    "; ".join(x for x in (ver.message, msg) if x),
                )
        return _Attempt(K, cl, poles, ver, bounds_n, Pcl, cond, extra)

    return run
