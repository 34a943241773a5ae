"""The direct Clarabel compilation of the H-infinity LMI (nanoctl.synthesis._conic) against
two independent constructions: the numpy blocks of the SGC change of variables (by
definition, at random points) and the same problem posed through cvxpy (same optimum).
And the refinement solve on a singular COMPleib plant (NN12, D21 = 0)."""

from __future__ import annotations

import control
import cvxpy as cp
import numpy as np
import pytest
import scipy.sparse as sp

from nanoctl.synthesis import SolverOptions, _sgc, hinf
from nanoctl.synthesis._plant import partition
from nanoctl.synthesis.lmi import normalise_plant

from ._plants import compleib, msd_generalised

MARGIN, COUPLING = 1e-7, 1e-6


def _svec(F: np.ndarray) -> np.ndarray:
    """Upper triangle, column-major, off-diagonal entries times sqrt 2 (Clarabel's PSD
    triangle convention, written out here independently)."""
    m = F.shape[0]
    return np.array(
        [F[i, j] * (1.0 if i == j else np.sqrt(2.0)) for j in range(m) for i in range(j + 1)]
    )


def _npl(P: control.StateSpace, nmeas: int, ncon: int):
    part = partition(P, nmeas, ncon)
    return normalise_plant(part.blocks(zero_d22=True), part.dt, True)


@pytest.mark.parametrize("dt", [0.0, 0.05])
def test_compiled_lmis_equal_the_numpy_blocks_at_random_points(dt):
    """svec(F(x)) = f0 + C x for every LMI of the problem, F from the numpy SGC blocks."""
    P = msd_generalised() if dt == 0 else control.c2d(msd_generalised(), dt)
    npl = _npl(P, 1, 1)
    prob, lay = _sgc.hinf_conic(npl, MARGIN, COUPLING)
    Acsc, b = sp.vstack(prob._A, format="csr"), np.concatenate(prob._b)
    n = npl.n
    rng = np.random.default_rng(3)
    for _ in range(3):
        x = rng.standard_normal(lay.size)
        s = _sgc.conic_values(lay, x)
        g = float(lay.value(x, "gamma")[0, 0])
        Ab, Bb, Cb, Db, Pb = _sgc.blocks(npl, s)
        F = _sgc.hinf_block(npl.dt, Ab, Bb, Cb, Db, Pb, g)
        F = 0.5 * (F + F.T)
        ns = Ab.shape[0] if npl.dt is None else 2 * Ab.shape[0]
        marg = np.diag(
            np.concatenate([np.full(ns, MARGIN), np.full(F.shape[0] - ns, MARGIN * (1 + g))])
        )
        # the cone slack s = b - A x must be svec(-(F + margin)) (continuous, F <= 0) or
        # svec(F - margin) (discrete, F >= 0)
        want_F = -(F + marg) if npl.dt is None else F - marg
        Y, X = s.Y, s.X
        want_G = np.block([[Y, np.eye(n)], [np.eye(n), (1 - COUPLING) * X]])
        want_H = Y - MARGIN * np.eye(n)
        want = np.concatenate([_svec(want_F), _svec(want_G), _svec(want_H)])
        np.testing.assert_allclose(b - Acsc @ x, want, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("name", ["AC17", "AC2", "REA2"])
def test_direct_clarabel_optimum_equals_the_cvxpy_one(name):
    """The same LMI through cvxpy (its own compilation) reaches the same gamma, to the
    duality-gap tolerance (1e-7; measured 1e-10 on these regular plants). Singular plants are
    left out on purpose: their optimum is only approached and where Clarabel stops depends on
    the last bits (measured on COMPleib HE2: a one-ulp change in two coefficients of the
    direct compilation moves its optimum by 2.7e-4, and so does the KKT solver)."""
    P, nmeas, ncon = compleib(name)
    npl = _npl(P, nmeas, ncon)
    prob, _ = _sgc.hinf_conic(npl, MARGIN, COUPLING)
    opts = SolverOptions()
    res = prob.solve(opts.clarabel_settings())
    assert res.status == "optimal"
    v = _sgc.variables(npl)
    g = cp.Variable()
    cons = _sgc.hinf_constraints(None, *_sgc.blocks(npl, v), g, MARGIN)
    cons += _sgc.coupling(v, COUPLING, MARGIN)
    ref = cp.Problem(cp.Minimize(g), cons)
    ref.solve(**opts.solver_kwargs())
    assert ref.status == "optimal"
    print(f"{name}: direct {res.objective:.10g}, cvxpy {ref.value:.10g}")
    assert res.objective == pytest.approx(ref.value, rel=1e-7)


def test_refinement_lowers_the_norm_on_a_singular_plant_and_never_raises_it():
    """COMPleib NN12 (D21 = 0): the optimum is only approached; the refinement solve at the
    tighter tolerance gives a lower verified norm (measured: 6.29303 against 6.29570), and the
    design with refinement is never worse than without (it keeps the better one)."""
    P, nmeas, ncon = compleib("NN12")
    r0 = hinf(P, nmeas, ncon, options=SolverOptions(refine=False))
    r1 = hinf(P, nmeas, ncon)
    n0, n1 = r0.verification.hinf_norm, r1.verification.hinf_norm
    print(f"NN12: {n0:.8g} without refinement, {n1:.8g} with")
    assert r1.verification.passed and n1 <= n0
    assert r1.details["refined"] == 1.0 and n1 < n0 * (1 - 1e-4)


@pytest.mark.parametrize("name", ["AC7", "HE5", "NN12"])
def test_watched_tolerances_say_where_the_default_solve_stops(name):
    """Clarabel's iterates do not depend on its tolerances, only its stopping does: the
    iteration at which a tight solve first meets the default tolerances (the termination
    callback of ConicProblem.solve) is where the solve at the default tolerances stops when
    it is solved, and never comes when that solve fails (measured: AC7 normalised stops on
    insufficient progress at iteration 26 for both)."""
    P, nmeas, ncon = compleib(name)
    prob, _ = _sgc.hinf_conic(_npl(P, nmeas, ncon), MARGIN, COUPLING)
    opts = SolverOptions()
    tight = opts.clarabel_settings(refine=True)
    tight["max_iter"] = 100
    t = prob.solve(tight, almost_solved=True, watch=opts.clarabel_settings())
    s = prob.solve(opts.clarabel_settings())
    print(
        f"{name}: tight {t.clarabel_status} at {t.iterations}, watched met at "
        f"{t.watched_met_at}; default {s.clarabel_status} at {s.iterations}"
    )
    if s.clarabel_status == "Solved":
        assert t.watched_met_at == s.iterations
    else:
        assert t.watched_met_at is None and t.clarabel_status != "Solved"


@pytest.mark.parametrize("name", ["AC1", "AC5"])
def test_tight_first_design_is_never_worse_than_the_default_tolerance_design(name):
    """The design solves at the tight tolerances first and keeps that controller alone only
    when its verified norm attains its bound; AC1 (optimum near 0) and AC5 have loose tight
    bounds (measured: AC1 1.8e-7 tight against 1.4e-9; AC5 670.37 against 669.07), so the
    default-tolerance design runs too and the better one is returned."""
    P, nmeas, ncon = compleib(name)
    r0 = hinf(P, nmeas, ncon, options=SolverOptions(refine=False))
    r1 = hinf(P, nmeas, ncon)
    n0, n1 = r0.verification.hinf_norm, r1.verification.hinf_norm
    print(f"{name}: {n0:.8g} at the default tolerances, {n1:.8g} tight first")
    assert r1.verification.passed and n1 <= n0 * (1 + 1e-9)
