"""Compiled hybrid integrator: a continuous LTI plant with one scalar tip-sample force, a
discrete LTI controller with zero-order hold, saturations, and located gap events.

Continuous part (between stops):
    x' = A x + bF F(gap, meniscus) + Bh uh + Bw w(t) + Bs sat(Cs x + Dsw w(t))
    gap = cg . x + dgh . uh + dgw . w(t) + g0
with w(t) piecewise linear (constant rate inside each stop interval) and uh held.
Discrete part (at sample stops, before integrating on):
    ys = clip(Cy x + Dyw w, ylo, yhi);  uh = clip(Cd z + Dd ys, ulo, uhi);  z <- Ad z + Bd ys

The continuous part is stepped three ways:
- free flight (gap above contact, saturations inactive), on stop intervals of the most
  frequent length: exponential collocation. The plant is linear except for the scalar tip
  force along bF, so the linear part is integrated exactly from precomputed exponential
  tables (for the interval length and its halvings) and only the force is interpolated (at
  five Lobatto nodes, stage forces by Newton on the scalar stage gaps). Steps span whole
  stop intervals, many lever periods when the ringing force they cannot resolve (the
  force's stiffness times the ringing amplitude) is negligible, and are halved where the
  error estimate asks;
- otherwise out of contact: Dormand-Prince 5(4), explicit (the lever's ringing needs the
  order to keep its phase);
- in contact: RODAS3 (Sandu et al., Atmos. Environ. 31, 1997), a four-stage L-stable,
  stiffly accurate Rosenbrock method of order 3 on the time-augmented system (one LU and
  three force evaluations per step): it takes large steps in the quasi-static phases where
  the stiff contact mode (the contact dissipation, ~4e6 1/s) is not excited.
Every crossing of a watched gap level is located by secant iteration on the step length and
becomes a stop, so the force law's discontinuities (meniscus formed or broken) are never
stepped over. Away from deep contact (the approach to a fold, the departure after a snap,
free flight) the classic steps run at rtol / 1000: a fold's escape amplifies local errors
into the snap time.

The loop (``run_hybrid``) and its helpers are compiled without reference counting, on
scratch arrays allocated by the caller (``scratch``): they pass many arrays per call, and the atomic
reference-count updates cost more than the arithmetic of these 8-state steps.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ..models.tipsample import force_kernel

__all__ = [
    "EV_CONTACT_LOST",
    "EV_CONTACT_MADE",
    "EV_MENISCUS_BROKEN",
    "EV_MENISCUS_FORMED",
    "EV_SATURATION_OFF",
    "EV_SATURATION_ON",
    "EV_SNAP_IN",
    "EV_SNAP_OFF",
    "STATUS_EVENT_OVERFLOW",
    "STATUS_OK",
    "STATUS_STEP_TOO_SMALL",
    "assemble_outputs",
    "run_hybrid",
    "scratch",
]

EV_CONTACT_MADE = 0
EV_CONTACT_LOST = 1
EV_MENISCUS_FORMED = 2
EV_MENISCUS_BROKEN = 3
EV_SNAP_IN = 4
EV_SNAP_OFF = 5
EV_SATURATION_ON = 6
EV_SATURATION_OFF = 7
# internal: crossings of the free-space fold; a snap-in is a downward crossing that ends in
# contact (a ringing lever crossing the fold and coming back is no snap-in)
EV_FOLD_DOWN = 8
EV_FOLD_UP = 9

STATUS_OK = 0
STATUS_STEP_TOO_SMALL = 1
STATUS_EVENT_OVERFLOW = 2


@njit(cache=True, _nrt=False)
def _lu_factor(M, piv):
    """In-place LU with partial pivoting of a small dense matrix."""
    n = M.shape[0]
    for k in range(n):
        p = k
        big = abs(M[k, k])
        for i in range(k + 1, n):
            if abs(M[i, k]) > big:
                big = abs(M[i, k])
                p = i
        piv[k] = p
        if p != k:
            for j in range(n):
                tmp = M[k, j]
                M[k, j] = M[p, j]
                M[p, j] = tmp
        d = M[k, k]
        if d == 0.0:
            continue
        for i in range(k + 1, n):
            M[i, k] /= d
            f = M[i, k]
            if f != 0.0:
                for j in range(k + 1, n):
                    M[i, j] -= f * M[k, j]


@njit(cache=True, _nrt=False)
def _lu_solve(M, piv, b):
    n = M.shape[0]
    for k in range(n):
        p = piv[k]
        if p != k:
            tmp = b[k]
            b[k] = b[p]
            b[p] = tmp
    for i in range(n):
        s = b[i]
        for j in range(i):
            s -= M[i, j] * b[j]
        b[i] = s
    for i in range(n - 1, -1, -1):
        s = b[i]
        for j in range(i + 1, n):
            s -= M[i, j] * b[j]
        b[i] = s / M[i, i]


@njit(cache=True)
def assemble_outputs(XW, men, CD, ig, surface, packed, c_damp, a0, cg_rate, iF, su, sy, slo, shi):
    """The stored signals in one pass over the output instants.

    ``XW`` (shape (n_out, n + n_inputs)): states, held and external inputs filled, the force
    and saturated-input columns zero; completed in place (tip force column ``iF``, saturated
    inputs ``su[k]`` = clip(row ``sy[k]`` of [C D], slo, shi)); ``men`` (shape (n_out,)):
    the meniscus (0/1). The tip force is the law plus the contact dissipation
    -c_damp d(gap)/dt (``cg_rate``: the gap rate's row) in contact, as the integrator applies
    it. Returns (gap, F): the gap (m) and the force (N); the outputs are [C D] XW' (one
    matrix product, by the caller).
    """
    n_out = XW.shape[0]
    m = XW.shape[1]
    gap = np.empty(n_out)
    F = np.empty(n_out)
    for r in range(n_out):
        s = 0.0
        for j in range(m):
            s += XW[r, j] * CD[ig, j]
        g = s - surface
        Fr, _d = force_kernel(g, men[r] > 0.5, packed)
        if c_damp > 0.0 and g < a0:
            rate = 0.0
            for j in range(m):
                rate += XW[r, j] * cg_rate[j]
            Fr = Fr - c_damp * rate
        XW[r, iF] = Fr
        for k in range(su.shape[0]):
            y = 0.0
            for j in range(m):
                y += XW[r, j] * CD[sy[k], j]
            XW[r, su[k]] = min(max(y, slo[k]), shi[k])
        gap[r] = g
        F[r] = Fr
    return gap, F


@njit(cache=True, _nrt=False)
def _gap(x, cg, g_const):
    s = g_const
    for i in range(x.shape[0]):
        s += cg[i] * x[i]
    return s


@njit(cache=True, _nrt=False)
def _gap_at(x, cg, g_const, dgw, w0, wd, tau):
    """The gap at state x with the external inputs on their ramps w0 + wd tau (tau: time
    since the stop, s)."""
    g = _gap(x, cg, g_const)
    for j in range(w0.shape[0]):
        g += dgw[j] * (w0[j] + wd[j] * tau)
    return g


@njit(cache=True, _nrt=False)
def _rhs(
    x,
    w,
    A,
    bF,
    cg,
    g_const,
    men,
    packed,
    Bs,
    Cs,
    Dsw,
    slo,
    shi,
    f_const,
    out,
    act,
    c_damp,
    a0,
    gdot_const,
):
    """out = f(x) for fixed held input and w; returns (F, dF/dgap, damping active).

    In contact (gap < a0) the tip-sample force includes the contact dissipation
    -c_damp * d(gap)/dt; the gap rate does not depend on the force (cg . bF = 0).
    """
    n = x.shape[0]
    gap = _gap(x, cg, g_const)
    F, dF = force_kernel(gap, men, packed)
    for i in range(n):
        s = f_const[i]
        for j in range(n):
            s += A[i, j] * x[j]
        out[i] = s
    damp = 0.0
    if c_damp > 0.0 and gap < a0:
        gdot = gdot_const
        for i in range(n):
            gdot += cg[i] * out[i]
        F -= c_damp * gdot
        damp = 1.0
    for i in range(n):
        out[i] += bF[i] * F
    for k in range(Cs.shape[0]):
        v = 0.0
        for j in range(n):
            v += Cs[k, j] * x[j]
        for j in range(w.shape[0]):
            v += Dsw[k, j] * w[j]
        if v < slo[k]:
            v = slo[k]
            act[k] = 0.0
        elif v > shi[k]:
            v = shi[k]
            act[k] = 0.0
        else:
            act[k] = 1.0
        for i in range(n):
            out[i] += Bs[i, k] * v
    return F, dF, damp


@njit(cache=True, _nrt=False)
def _inputs_at(ts, t_w0, w0, wd, gw, g_const, fc0, fcd, w, fc):
    """w(ts) and the constant part of the right-hand side at ts (written into w and fc);
    returns the gap's constant term at ts."""
    for j in range(w0.shape[0]):
        w[j] = w0[j] + wd[j] * (ts - t_w0)
    gc = g_const
    for j in range(w0.shape[0]):
        gc += gw[j] * w[j]
    for i in range(fc0.shape[0]):
        fc[i] = fc0[i] + fcd[i] * (ts - t_w0)
    return gc


@njit(cache=True, _nrt=False)
def _rodas3_step(
    x,
    t,
    h,
    w0,
    wd,
    t_w0,
    A,
    bF,
    cg,
    gw,
    g_const,
    men,
    packed,
    Bs,
    Cs,
    Dsw,
    slo,
    shi,
    fc0,
    fcd,
    scale,
    rtol,
    M,
    piv,
    K4,
    f,
    xs,
    act,
    xnew,
    c_damp,
    a0,
    cgA,
    w,
    fc,
    ft,
):
    """One RODAS3 step of length h from (t, x); writes xnew, returns the scaled error norm.

    RODAS3 (Sandu, Verwer, Blom, Spee, Carmichael and Potra, Atmos. Environ. 31, 1997;
    coefficients as in KPP): four stages, order 3, L-stable and stiffly accurate, one LU and
    three force evaluations per step; the embedded second-order solution gives the error
    (the last stage). Stages: (I / (gamma h) - J) K_i = f(t + alpha_i h, x + sum a_ij K_j)
    + sum c_ij / h K_j + h gamma_i f_t, gamma = 1/2.
    """
    n = x.shape[0]
    nw = w0.shape[0]
    gc = _inputs_at(t, t_w0, w0, wd, gw, g_const, fc0, fcd, w, fc)
    gdc = 0.0
    for j in range(nw):
        gdc += gw[j] * wd[j]
    _F, dF, damp = _rhs(
        x, w, A, bF, cg, gc, men, packed, Bs, Cs, Dsw, slo, shi, fc, f, act, c_damp, a0, gdc
    )
    # Jacobian J = A + bF (dF cg - damp c cg A) + Bs diag(act) Cs; ft = fcd + bF dF gw.wd
    cd = damp * c_damp
    ig = 1.0 / (0.5 * h)
    for i in range(n):
        for j in range(n):
            Jij = A[i, j] + bF[i] * (dF * cg[j] - cd * cgA[j])
            for k in range(Cs.shape[0]):
                Jij += Bs[i, k] * act[k] * Cs[k, j]
            M[i, j] = -Jij
        M[i, i] += ig
    for i in range(n):
        s = fcd[i] + bF[i] * dF * gdc
        for k in range(Cs.shape[0]):
            sd = 0.0
            for j in range(nw):
                sd += Dsw[k, j] * wd[j]
            s += Bs[i, k] * act[k] * sd
        ft[i] = s
    _lu_factor(M, piv)
    # K1 (alpha 0, gamma_1 = 1/2) and K2 (a_2j = 0: the same f; c21 = 4, gamma_2 = 3/2)
    for i in range(n):
        K4[0, i] = f[i] + 0.5 * h * ft[i]
    _lu_solve(M, piv, K4[0])
    for i in range(n):
        K4[1, i] = f[i] + 4.0 / h * K4[0, i] + 1.5 * h * ft[i]
    _lu_solve(M, piv, K4[1])
    # K3 at x + 2 K1, t + h (c31 = 1, c32 = -1, gamma_3 = 0)
    gc = _inputs_at(t + h, t_w0, w0, wd, gw, g_const, fc0, fcd, w, fc)
    for i in range(n):
        xs[i] = x[i] + 2.0 * K4[0, i]
    _rhs(xs, w, A, bF, cg, gc, men, packed, Bs, Cs, Dsw, slo, shi, fc, f, act, c_damp, a0, gdc)
    for i in range(n):
        K4[2, i] = f[i] + (K4[0, i] - K4[1, i]) / h
    _lu_solve(M, piv, K4[2])
    # K4 at x + 2 K1 + K3, t + h (c41 = 1, c42 = -1, c43 = -8/3)
    for i in range(n):
        xs[i] = x[i] + 2.0 * K4[0, i] + K4[2, i]
    _rhs(xs, w, A, bF, cg, gc, men, packed, Bs, Cs, Dsw, slo, shi, fc, f, act, c_damp, a0, gdc)
    for i in range(n):
        K4[3, i] = f[i] + (K4[0, i] - K4[1, i] - 8.0 / 3.0 * K4[2, i]) / h
    _lu_solve(M, piv, K4[3])
    err = 0.0
    for i in range(n):
        xnew[i] = xs[i] + K4[3, i]
        tol = rtol * (scale[i] + abs(x[i]))
        err += (K4[3, i] / tol) ** 2
    return np.sqrt(err / n)


@njit(cache=True, _nrt=False)
def _dopri_step(
    x,
    t,
    h,
    w0,
    wd,
    t_w0,
    A,
    bF,
    cg,
    gw,
    g_const,
    men,
    packed,
    Bs,
    Cs,
    Dsw,
    slo,
    shi,
    fc0,
    fcd,
    scale,
    rtol,
    K7,
    xs,
    act,
    xnew,
    c_damp,
    a0,
    w,
    fc,
    f,
):
    """One Dormand-Prince 5(4) step (Hairer, Norsett and Wanner, DOPRI5 coefficients): used
    out of contact, where the plant is not stiff and the lever's ringing needs a high order
    to keep its phase."""
    n = x.shape[0]
    nw = w0.shape[0]
    cs = (0.0, 0.2, 0.3, 0.8, 8.0 / 9.0, 1.0, 1.0)
    for st in range(7):
        for i in range(n):
            v = x[i]
            if st == 1:
                v += h * (0.2 * K7[0, i])
            elif st == 2:
                v += h * (3.0 / 40.0 * K7[0, i] + 9.0 / 40.0 * K7[1, i])
            elif st == 3:
                v += h * (44.0 / 45.0 * K7[0, i] - 56.0 / 15.0 * K7[1, i] + 32.0 / 9.0 * K7[2, i])
            elif st == 4:
                v += h * (
                    19372.0 / 6561.0 * K7[0, i]
                    - 25360.0 / 2187.0 * K7[1, i]
                    + 64448.0 / 6561.0 * K7[2, i]
                    - 212.0 / 729.0 * K7[3, i]
                )
            elif st == 5:
                v += h * (
                    9017.0 / 3168.0 * K7[0, i]
                    - 355.0 / 33.0 * K7[1, i]
                    + 46732.0 / 5247.0 * K7[2, i]
                    + 49.0 / 176.0 * K7[3, i]
                    - 5103.0 / 18656.0 * K7[4, i]
                )
            elif st == 6:
                v += h * (
                    35.0 / 384.0 * K7[0, i]
                    + 500.0 / 1113.0 * K7[2, i]
                    + 125.0 / 192.0 * K7[3, i]
                    - 2187.0 / 6784.0 * K7[4, i]
                    + 11.0 / 84.0 * K7[5, i]
                )
            xs[i] = v
        ts = t + cs[st] * h
        gc = _inputs_at(ts, t_w0, w0, wd, gw, g_const, fc0, fcd, w, fc)
        gdc = 0.0
        for j in range(nw):
            gdc += gw[j] * wd[j]
        _rhs(xs, w, A, bF, cg, gc, men, packed, Bs, Cs, Dsw, slo, shi, fc, f, act, c_damp, a0, gdc)
        for i in range(n):
            K7[st, i] = f[i]
    err = 0.0
    for i in range(n):
        xnew[i] = xs[i]
        e = h * (
            71.0 / 57600.0 * K7[0, i]
            - 71.0 / 16695.0 * K7[2, i]
            + 71.0 / 1920.0 * K7[3, i]
            - 17253.0 / 339200.0 * K7[4, i]
            + 22.0 / 525.0 * K7[5, i]
            - 1.0 / 40.0 * K7[6, i]
        )
        tol = rtol * (scale[i] + abs(x[i]))
        err += (e / tol) ** 2
    return np.sqrt(err / n)


@njit(cache=True, _nrt=False)
def _step(
    use_dopri,
    x,
    t,
    h,
    w0,
    wd,
    t_w0,
    A,
    bF,
    cg,
    gw,
    g_const,
    men,
    packed,
    Bs,
    Cs,
    Dsw,
    slo,
    shi,
    fc0,
    fcd,
    scale,
    rtol,
    M,
    piv,
    K4,
    f,
    xs,
    act,
    xnew,
    c_damp,
    a0,
    cgA,
    K7,
    w,
    fc,
    ft,
):
    """One classic step: Dormand-Prince out of contact, RODAS3 in contact; returns the
    error norm and the order of the error estimate's local error (for the controller)."""
    if use_dopri:
        err = _dopri_step(
            x,
            t,
            h,
            w0,
            wd,
            t_w0,
            A,
            bF,
            cg,
            gw,
            g_const,
            men,
            packed,
            Bs,
            Cs,
            Dsw,
            slo,
            shi,
            fc0,
            fcd,
            scale,
            rtol,
            K7,
            xs,
            act,
            xnew,
            c_damp,
            a0,
            w,
            fc,
            f,
        )
        return err, 5.0
    err = _rodas3_step(
        x,
        t,
        h,
        w0,
        wd,
        t_w0,
        A,
        bF,
        cg,
        gw,
        g_const,
        men,
        packed,
        Bs,
        Cs,
        Dsw,
        slo,
        shi,
        fc0,
        fcd,
        scale,
        rtol,
        M,
        piv,
        K4,
        f,
        xs,
        act,
        xnew,
        c_damp,
        a0,
        cgA,
        w,
        fc,
        ft,
    )
    return err, 3.0


# Lobatto nodes of the exponential collocation (5 nodes: the force is interpolated by a
# degree-4 polynomial); the embedded estimate drops the middle node (degree 3)
COLLOC_NODES = np.array([0.0, 0.5 - np.sqrt(21.0) / 14.0, 0.5, 0.5 + np.sqrt(21.0) / 14.0, 1.0])
COLLOC_EMBEDDED = (0, 1, 3, 4)

# The collocation's error estimate is the difference from the embedded four-node
# interpolant: the error of that lower-order solution. The accepted five-node Lobatto
# solution is superconvergent (the quadrature is exact to degree 7, so the interpolation
# error integrates to a far smaller state error: about (omega h)^3 / 6 of the estimate at the
# steps taken, omega h ~ 0.5); the estimate is scaled by 1/50 to measure the accepted
# solution. Measured on the snap-off window (benchmarks/simulate.py): RMS error against the
# reference unchanged within 2x at rtol 1e-6 and 1e-8 with 1/50, broken with 1/1000.
_CX_ERR_SCALE = 0.02
# Classic steps away from deep contact (static stiffness margin 1 - F'/k below 100) run at
# rtol / 1000, see run_hybrid
_TIGHT_MARGIN = 99.0


def _extrapolation(nodes: np.ndarray) -> np.ndarray:
    """X[i, j] = l_j(1 + c_i): the Lagrange basis of the nodes evaluated at the next step's
    nodes (the predictor of the stage forces from the previous step's)."""
    m = nodes.size
    X = np.ones((m, m))
    for i in range(m):
        s = 1.0 + nodes[i]
        for j in range(m):
            for k in range(m):
                if k != j:
                    X[i, j] *= (s - nodes[k]) / (nodes[j] - nodes[k])
    return X


_CX_EXTRAP = _extrapolation(COLLOC_NODES)
# Newton on the stage forces converges quadratically: the correction after a first one of
# size d is about kappa d^2 (kappa measured on the steps that iterate twice, relative to the
# force scale). A step may stop after one iteration when _CX_KAPPA_SAFETY kappa d^2 is
# below the tolerance; kappa is re-measured every _CX_KAPPA_REFRESH steps and whenever the
# stage gaps come closer to the surface than where it was measured.
_CX_KAPPA_SAFETY = 10.0
_CX_KAPPA_REFRESH = 8
_CX_OK = 0
_CX_REFINE = 1
_CX_LEAVE = 2
_CX_SHORTEN = 3


@njit(cache=True, _nrt=False)
def _colloc_step(
    x,
    tau0,
    hl,
    lev,
    w0,
    wd,
    fc0,
    fcd,
    g_const,
    dgw,
    men,
    packed,
    Bs,
    Cs,
    Dsw,
    slo,
    shi,
    cx_E,
    cx_P1,
    cx_P2,
    cx_W,
    cx_D,
    cx_rE,
    cx_r1,
    cx_r2,
    cx_S,
    long_step,
    amp,
    a0,
    levels,
    level_men,
    soft_max,
    soft_tol,
    omega_lever,
    scale,
    rtol,
    c0,
    c1,
    wt,
    gst,
    Fst,
    dFst,
    Jm,
    pj,
    dl,
    xnew,
    stats,
    cxm,
):
    """One exponential-collocation step of length ``hl`` (table level ``lev``) in free flight.

    Between stops the free-flight plant is linear except for the scalar tip force along bF:
    x' = L x + bF F(gap) + c0 + c1 s with L = A + Bs Cs (saturations inactive). The linear
    part is integrated exactly (precomputed exponential tables); the force is interpolated
    at the Lobatto nodes, the stage forces solved by Newton on the stage gaps (scalars).

    Returns (code, err): ``_CX_OK`` (``xnew`` written), ``_CX_REFINE`` (retry shorter) or
    ``_CX_LEAVE`` (contact, a watched level or a saturation: the classic path takes over).
    ``cxm`` (float64, shape (5 + m,)) carries the Newton memory between steps: kappa (< 0:
    unknown), the gap where it was measured, the steps since, the level of the previous
    accepted step (< 0: none, the predictor off), the level kappa was measured at, and the
    previous step's stage forces.
    """
    n = x.shape[0]
    nw = w0.shape[0]
    m = cx_S.shape[1]
    ns = Cs.shape[0]
    for j in range(nw):
        wt[j] = w0[j] + wd[j] * tau0
    # inhomogeneous terms of the step, the unsaturated loop's inputs included
    for i in range(n):
        c0[i] = fc0[i] + fcd[i] * tau0
        c1[i] = fcd[i]
    for k in range(ns):
        v = 0.0
        vd = 0.0
        for j in range(nw):
            v += Dsw[k, j] * wt[j]
            vd += Dsw[k, j] * wd[j]
        u = v
        for j in range(n):
            u += Cs[k, j] * x[j]
        if not (u > slo[k] and u < shi[k]):
            return _CX_LEAVE, 0.0
        for i in range(n):
            c0[i] += Bs[i, k] * v
            c1[i] += Bs[i, k] * vd
    # stage gaps with the force part removed: gst[i] = base; then Newton on the stage forces
    for i in range(m):
        s = g_const
        for j in range(nw):
            s += dgw[j] * (wt[j] + wd[j] * COLLOC_NODES[i] * hl)
        for j in range(n):
            s += cx_rE[lev, i, j] * x[j] + cx_r1[lev, i, j] * c0[j] + cx_r2[lev, i, j] * c1[j]
        gst[i] = s
    if not (gst[0] > a0):
        return _CX_LEAVE, 0.0
    F0, dF0 = force_kernel(gst[0], men, packed)
    if cxm[3] == lev:
        # predictor: the previous step's force polynomial extrapolated (Newton corrects it)
        for i in range(1, m):
            s = 0.0
            for j in range(m):
                s += _CX_EXTRAP[i, j] * cxm[5 + j]
            Fst[i] = s
    else:
        for i in range(1, m):
            Fst[i] = F0
    Fst[0] = F0
    dFst[0] = dF0
    fmax = abs(F0)
    converged = False
    big_prev = 1.0
    big_first = 0.0
    kappa = cxm[0]
    gmin0 = np.inf
    for i in range(m):
        gmin0 = min(gmin0, gst[i])
    # one Newton iteration may do, from the quadratic rate measured before (see above)
    one_ok = kappa >= 0.0 and cxm[4] == lev and cxm[2] < _CX_KAPPA_REFRESH and gmin0 >= cxm[1]
    for _it in range(12):
        stats[1] += 1
        for i in range(1, m):
            g = gst[i]
            for j in range(m):
                g += cx_S[lev, i, j] * Fst[j]
            if not (g > a0):
                return _CX_REFINE, 0.0
            Fi, dFi = force_kernel(g, men, packed)
            dFst[i] = dFi
            dl[i - 1] = Fi - Fst[i]
            if abs(Fi) > fmax:
                fmax = abs(Fi)
            for j in range(1, m):
                Jm[i - 1, j - 1] = -dFi * cx_S[lev, i, j]
            Jm[i - 1, i - 1] += 1.0
        _lu_factor(Jm, pj)
        _lu_solve(Jm, pj, dl)
        big = 0.0
        for i in range(1, m):
            Fst[i] += dl[i - 1]
            if abs(dl[i - 1]) > big:
                big = abs(dl[i - 1])
        if not np.isfinite(big):
            return _CX_REFINE, 0.0
        # converged when the remaining error, estimated from the contraction of the Newton
        # corrections (Hairer and Wanner, Radau IIA), is far below the tolerance
        tol_f = 1e-3 * rtol * fmax + 1e-300
        if _it == 1 and big_first > 0.0:
            # the quadratic rate, relative to the force scale (an overestimate where the
            # second correction is at roundoff: safe)
            cxm[0] = big * fmax / (big_first * big_first)
            cxm[1] = gmin0
            cxm[2] = 0.0
            cxm[4] = lev
        if big <= tol_f:
            converged = True
            break
        if _it == 0:
            big_first = big
            if one_ok and _CX_KAPPA_SAFETY * kappa * big * big <= tol_f * fmax:
                cxm[2] += 1.0
                converged = True
                break
        if _it > 0:
            theta = big / big_prev
            if theta < 0.5 and theta / (1.0 - theta) * big <= tol_f:
                converged = True
                break
        big_prev = big
    if not converged:
        cxm[3] = -1.0
        return _CX_REFINE, 0.0
    # the stage gaps of the converged forces: free flight, no watched level crossed
    gmin = np.inf
    gmax = -np.inf
    for i in range(m):
        g = gst[i]
        for j in range(m):
            g += cx_S[lev, i, j] * Fst[j]
        gst[i] = g
        gmin = min(gmin, g)
        gmax = max(gmax, g)
    if not (gmin > a0):
        return _CX_LEAVE, 0.0
    for L in range(levels.shape[0]):
        if (level_men[L] == 0 and men) or (level_men[L] == 1 and not men):
            continue
        lv = levels[L]
        for i in range(1, m):
            if (gst[i - 1] - lv) * (gst[i] - lv) <= 0.0:
                return _CX_LEAVE, 0.0
    if long_step[lev]:
        # the step spans lever periods the nodes do not resolve: the ringing band must stay
        # clear of every level and the force soft across it
        lo = gmin - amp
        hi = gmax + amp
        if not (lo > a0):
            return _CX_SHORTEN, 0.0
        for L in range(levels.shape[0]):
            if (level_men[L] == 0 and men) or (level_men[L] == 1 and not men):
                continue
            if levels[L] >= lo and levels[L] <= hi:
                return _CX_SHORTEN, 0.0
        # the force's ringing part, |F'| amp, is not resolved: it would shift the lever's
        # phase by |F'| / (2 k) omega hl over the step (a slow force error |F'| amp for
        # steps under a radian); both stay below soft_tol (N), and |F'| below soft_max
        wfac = amp * max(1.0, 0.5 * omega_lever * hl)
        for i in range(m):
            if abs(dFst[i]) >= soft_max or abs(dFst[i]) * wfac > soft_tol:
                return _CX_SHORTEN, 0.0
        _F, dlo = force_kernel(lo, men, packed)
        _F, dhi = force_kernel(hi, men, packed)
        if max(abs(dlo), abs(dhi)) >= soft_max or max(abs(dlo), abs(dhi)) * wfac > soft_tol:
            return _CX_SHORTEN, 0.0
    err = 0.0
    for i in range(n):
        s = 0.0
        e = 0.0
        for j in range(n):
            s += cx_E[lev, i, j] * x[j] + cx_P1[lev, i, j] * c0[j] + cx_P2[lev, i, j] * c1[j]
        for j in range(m):
            s += cx_W[lev, j, i] * Fst[j]
            e += cx_D[lev, j, i] * Fst[j]
        xnew[i] = s
        tol = rtol * (scale[i] + max(abs(x[i]), abs(s)))
        err += (e / tol) ** 2
    err = np.sqrt(err / n) * _CX_ERR_SCALE
    if not (err <= 1.0):
        return _CX_REFINE, err
    for k in range(ns):
        u = 0.0
        for j in range(nw):
            u += Dsw[k, j] * (wt[j] + wd[j] * hl)
        for j in range(n):
            u += Cs[k, j] * xnew[j]
        if not (u > slo[k] and u < shi[k]):
            return _CX_LEAVE, 0.0
    cxm[3] = lev
    for j in range(m):
        cxm[5 + j] = Fst[j]
    return _CX_OK, err


@njit(cache=True, _nrt=False)
def run_hybrid(
    x0,
    z0,
    uh0,
    men0,
    A,
    bF,
    Bh,
    Bw,
    cg,
    dgh,
    dgw,
    g0,
    Bs,
    Cs,
    Dsw,
    slo,
    shi,
    Cy,
    Dyw,
    ylo,
    yhi,
    Ad,
    Bd,
    Cd,
    Dd,
    ulo,
    uhi,
    packed,
    levels,
    level_dir,
    level_kind,
    level_men,
    a0_level,
    capillary_on,
    rupture_level,
    stops,
    is_sample,
    out_index,
    w_start,
    w_rate,
    scale,
    rtol,
    h_init,
    h_max,
    out_x,
    out_uh,
    out_men,
    ev_kind,
    ev_time,
    ev_gap,
    ev_force,
    ev_aux,
    cx_h,
    cx_E,
    cx_P1,
    cx_P2,
    cx_W,
    cx_D,
    cx_rE,
    cx_r1,
    cx_r2,
    cx_S,
    cx_long,
    soft_max,
    soft_tol,
    cdef,
    cdef_w,
    k_lever,
    omega_lever,
    c_damp,
    xe0,
    Cye,
    Ee_tab,
    Geh_tab,
    Gew0_tab,
    Gew1_tab,
    len_idx,
    out_xe,
    use_explicit,
    h_explicit,
    carry,
    sat_carry,
    n_ev0,
    js_first,
    js_last,
    last_chunk,
    stats,
    x,
    xe,
    xe_new,
    K7,
    z,
    uh,
    M,
    piv,
    K4,
    wst,
    fcs,
    fts,
    f,
    xs,
    xnew,
    xtry,
    act,
    fc0,
    fcd,
    ys,
    znew,
    sat_state,
    c0w,
    c1w,
    wt,
    gst,
    Fst,
    dFst,
    Jm,
    pj,
    dlw,
    cgA,
    cxm,
):
    """Integrate the hybrid system over the stop grid.

    Returns (status, n_events, t_fail, n_steps, n_rejected); ``stats`` (int64, shape (6,))
    accumulates the collocation attempts, Newton iterations, refinements, hand-overs to
    the classic path, and the Dormand-Prince and RODAS3 steps. See the module docstring for
    the equations; arrays are float64 (``is_sample``, ``out_index``, ``level_*`` int64).
    ``level_men``: -1 any meniscus state, 0 only without, 1 only with a meniscus. The
    arguments from ``x`` on are scratch arrays (:func:`scratch`). Compiled without reference
    counting (nothing is allocated inside): the hot helpers are called with many arrays, and
    the atomic reference-count updates cost more than the arithmetic.
    """
    n = x0.shape[0]
    nh = uh0.shape[0]
    for j in range(n):
        s = 0.0
        for i in range(n):
            s += cg[i] * A[i, j]
        cgA[j] = s
    nz = z0.shape[0]
    ny = Cy.shape[0]
    ne = xe0.shape[0]
    for i in range(n):
        x[i] = x0[i]
    for i in range(ne):
        xe[i] = xe0[i]
    for i in range(nz):
        z[i] = z0[i]
    for i in range(nh):
        uh[i] = uh0[i]
        sat_state[i] = sat_carry[i]
    # state carried between chunks of the stop grid (the caller reports progress between)
    n_ev = n_ev0
    max_ev = ev_kind.shape[0]
    men = carry[0] > 0.5
    h = carry[1] if carry[1] > 0.0 else h_init
    pending = carry[2] > 0.5
    pend_t = carry[3]
    pend_g = carry[4]
    pend_f = carry[5]
    cx_lev = int(carry[6])
    n_lev = cx_S.shape[0]
    nw = w_start.shape[1]
    n_steps = 0
    n_rej = 0
    nlev = levels.shape[0]
    n_stops = stops.shape[0]
    for js in range(js_first, js_last + 1):
        if js == js_last and not last_chunk:
            break
        t0 = stops[js]
        w0 = w_start[js]
        wd = w_rate[js]
        if is_sample[js] == 1:
            for i in range(ny):
                s = 0.0
                for j in range(n):
                    s += Cy[i, j] * x[j]
                for j in range(w0.shape[0]):
                    s += Dyw[i, j] * w0[j]
                for j in range(ne):
                    s += Cye[i, j] * xe[j]
                if s < ylo[i]:
                    s = ylo[i]
                elif s > yhi[i]:
                    s = yhi[i]
                ys[i] = s
            for i in range(nh):
                s = 0.0
                for j in range(nz):
                    s += Cd[i, j] * z[j]
                for j in range(ny):
                    s += Dd[i, j] * ys[j]
                sat = 0
                if s < ulo[i]:
                    s = ulo[i]
                    sat = 1
                elif s > uhi[i]:
                    s = uhi[i]
                    sat = 1
                if sat != sat_state[i] and n_ev < max_ev:
                    ev_kind[n_ev] = EV_SATURATION_ON if sat == 1 else EV_SATURATION_OFF
                    ev_time[n_ev] = t0
                    ev_gap[n_ev] = _gap(x, cg, g0)
                    ev_force[n_ev] = s
                    ev_aux[n_ev] = i
                    n_ev += 1
                sat_state[i] = sat
                uh[i] = s
            for i in range(nz):
                s = 0.0
                for j in range(nz):
                    s += Ad[i, j] * z[j]
                for j in range(ny):
                    s += Bd[i, j] * ys[j]
                znew[i] = s
            for i in range(nz):
                z[i] = znew[i]
        oi = out_index[js]
        if oi >= 0:
            for i in range(n):
                out_x[oi, i] = x[i]
            for i in range(nh):
                out_uh[oi, i] = uh[i]
            out_men[oi] = 1.0 if men else 0.0
            for i in range(ne):
                out_xe[oi, i] = xe[i]
        if js == n_stops - 1:
            break
        t1 = stops[js + 1]
        # the linear part decoupled from the tip force: exact over the interval (held uh,
        # w linear), from exp tables precomputed per distinct interval length
        if ne > 0:
            li = len_idx[js]
            for i in range(ne):
                s = 0.0
                for j in range(ne):
                    s += Ee_tab[li, i, j] * xe[j]
                for j in range(nh):
                    s += Geh_tab[li, i, j] * uh[j]
                for j in range(w0.shape[0]):
                    s += Gew0_tab[li, i, j] * w0[j] + Gew1_tab[li, i, j] * wd[j]
                xe_new[i] = s
            for i in range(ne):
                xe[i] = xe_new[i]
        # constant part of the right-hand side over this interval (held input, w(t))
        for i in range(n):
            s = 0.0
            sd = 0.0
            for j in range(nh):
                s += Bh[i, j] * uh[j]
            for j in range(w0.shape[0]):
                s += Bw[i, j] * w0[j]
                sd += Bw[i, j] * wd[j]
            fc0[i] = s
            fcd[i] = sd
        g_const = g0
        for j in range(nh):
            g_const += dgh[j] * uh[j]
        t = t0
        # Free flight: exponential collocation over the stop interval (tables for the
        # interval length h and its halvings h / 2^lev), refined where the error asks, left
        # to the classic path at contact, watched levels and saturations.
        # (in contact at the stop the collocation would hand over at once: not tried)
        gc0 = g_const
        for j in range(nw):
            gc0 += dgw[j] * w0[j]
        if cx_h > 0.0 and abs((t1 - t0) - cx_h) <= 1e-9 * cx_h and _gap(x, cg, gc0) > a0_level:
            amp = 0.0
            if cx_long[0]:
                # lever ringing amplitude sqrt(dev^2 + (v_rel / omega)^2) at the start (the
                # deflection force is F_can = cdef . x + cdef_w . w)
                FA, _dFA, _dm = _rhs(
                    x,
                    w0,
                    A,
                    bF,
                    cg,
                    gc0,
                    men,
                    packed,
                    Bs,
                    Cs,
                    Dsw,
                    slo,
                    shi,
                    fc0,
                    f,
                    act,
                    0.0,
                    a0_level,
                    0.0,
                )
                fdef = 0.0
                vdef = 0.0
                for i in range(n):
                    fdef += cdef[i] * x[i]
                    vdef += cdef[i] * f[i]
                for j in range(nw):
                    fdef += cdef_w[j] * w0[j]
                    vdef += cdef_w[j] * wd[j]
                dev = (fdef - FA) / k_lever
                amp = np.sqrt(dev * dev + (vdef / (k_lever * omega_lever)) ** 2)
            nfine = 1 << (n_lev - 1)
            du = cx_h / nfine
            pos = 0
            long_ok = True
            while pos < nfine:
                hl = cx_h / (1 << cx_lev)
                code, err = _colloc_step(
                    x,
                    pos * du,
                    hl,
                    cx_lev,
                    w0,
                    wd,
                    fc0,
                    fcd,
                    g_const,
                    dgw,
                    men,
                    packed,
                    Bs,
                    Cs,
                    Dsw,
                    slo,
                    shi,
                    cx_E,
                    cx_P1,
                    cx_P2,
                    cx_W,
                    cx_D,
                    cx_rE,
                    cx_r1,
                    cx_r2,
                    cx_S,
                    cx_long,
                    amp,
                    a0_level,
                    levels,
                    level_men,
                    soft_max,
                    soft_tol,
                    omega_lever,
                    scale,
                    rtol,
                    c0w,
                    c1w,
                    wt,
                    gst,
                    Fst,
                    dFst,
                    Jm,
                    pj,
                    dlw,
                    xnew,
                    stats,
                    cxm,
                )
                stats[0] += 1
                if code == _CX_LEAVE:
                    stats[3] += 1
                    break
                n_steps += 1
                if code == _CX_REFINE or code == _CX_SHORTEN:
                    n_rej += 1
                    stats[2] += 1
                    if cx_lev == n_lev - 1:
                        break
                    cx_lev += 1
                    if code == _CX_SHORTEN:
                        # no step spanning lever periods in this interval: the ringing
                        # (amplitude fixed at the stop) meets a stiff force or a level
                        long_ok = False
                        while cx_lev < n_lev - 1 and cx_long[cx_lev]:
                            cx_lev += 1
                    continue
                for i in range(n):
                    x[i] = xnew[i]
                pos += 1 << (n_lev - 1 - cx_lev)
                if (
                    cx_lev > 0
                    and err < 1.0 / 64.0
                    and pos % (1 << (n_lev - cx_lev)) == 0
                    and (long_ok or not cx_long[cx_lev - 1])
                ):
                    cx_lev -= 1
            t = t1 if pos == nfine else t0 + pos * du
        relaxed = False
        if t < t1:
            cxm[3] = -1.0  # the classic path runs: no collocation predictor after it
        while t < t1:
            hh = min(h, h_max, t1 - t)
            last = hh >= t1 - t
            gnow0 = _gap_at(x, cg, g_const, dgw, w0, wd, t - t0)
            # explicit out of contact (the lever's ringing), and in contact where the step
            # the accuracy asks for is within the explicit stability bound h_explicit (the
            # fast snap-off departure); RODAS3 in contact otherwise (stiff, quasi-static)
            use_dopri = use_explicit and (gnow0 > a0_level or hh <= h_explicit)
            # away from deep contact (static stiffness margin 1 - F'/k below 100: the
            # approach to the contact branch's fold, the snap-off departure, free flight) the
            # classic steps run at rtol / 1000: the fold's escape amplifies local errors into
            # the snap-off time (measured: at rtol only near the fold, the snap-off window's
            # error stalled at 1.4e-5 of range for rtol 1e-6 to 1e-8); the stop grid bounds
            # these steps anyway, so the cost is small. Floored at 1e-12, and relaxed to rtol
            # for the rest of the interval where even that underflows (roundoff at an impact).
            rtol_c = rtol
            _Fn, dFn = force_kernel(gnow0, men, packed)
            if dFn > -_TIGHT_MARGIN * k_lever and not relaxed:
                rtol_c = max(rtol * 1e-3, min(rtol, 1e-12))
            err, order = _step(
                use_dopri,
                x,
                t,
                hh,
                w0,
                wd,
                t0,
                A,
                bF,
                cg,
                dgw,
                g_const,
                men,
                packed,
                Bs,
                Cs,
                Dsw,
                slo,
                shi,
                fc0,
                fcd,
                scale,
                rtol_c,
                M,
                piv,
                K4,
                f,
                xs,
                act,
                xnew,
                c_damp,
                a0_level,
                cgA,
                K7,
                wst,
                fcs,
                fts,
            )
            n_steps += 1
            stats[4 if use_dopri else 5] += 1
            if not (err <= 1.0):
                n_rej += 1
                fac = 0.2 if not np.isfinite(err) else max(0.2, 0.9 * err ** (-1.0 / order))
                h = hh * fac
                if h < 1e-15 * max(1.0, abs(t)) + 1e-18:
                    if rtol_c < rtol:
                        # the tightened tolerance is below what roundoff allows here (an
                        # impact): the rest of this stop interval at rtol
                        relaxed = True
                        h = hh
                        continue
                    return STATUS_STEP_TOO_SMALL, n_ev, t, n_steps, n_rej
                continue
            # watched gap levels: locate the first crossing inside the accepted step
            ga = _gap_at(x, cg, g_const, dgw, w0, wd, t - t0)
            gb = _gap_at(xnew, cg, g_const, dgw, w0, wd, t + hh - t0)
            # of the levels crossed in this step, take the earliest (linear estimate)
            hit = -1
            theta_hit = 2.0
            for L in range(nlev):
                if level_men[L] == 0 and men:
                    continue
                if level_men[L] == 1 and not men:
                    continue
                lv = levels[L]
                crossed = (level_dir[L] <= 0 and ga > lv and gb <= lv) or (
                    level_dir[L] >= 0 and ga < lv and gb >= lv
                )
                if crossed:
                    theta = (ga - lv) / (ga - gb)
                    if theta < theta_hit:
                        theta_hit = theta
                        hit = L
            if hit < 0:
                for i in range(n):
                    x[i] = xnew[i]
                t += hh
                fac = 5.0 if err < 1e-10 else min(5.0, 0.9 * err ** (-1.0 / order))
                if not last:
                    h = hh * fac
                else:
                    h = max(h, hh * fac)
                continue
            # secant (Illinois) on the step length for gap(step(theta h)) = level
            lv = levels[hit]
            ta = 0.0
            fa = ga - lv
            tb = hh
            fb = gb - lv
            side = 0
            tc = tb
            for _it in range(60):
                tc = tb - fb * (tb - ta) / (fb - fa)
                if not (tc > 0.0 and tc < hh):
                    tc = 0.5 * (ta + tb)
                _step(
                    use_dopri,
                    x,
                    t,
                    tc,
                    w0,
                    wd,
                    t0,
                    A,
                    bF,
                    cg,
                    dgw,
                    g_const,
                    men,
                    packed,
                    Bs,
                    Cs,
                    Dsw,
                    slo,
                    shi,
                    fc0,
                    fcd,
                    scale,
                    rtol,
                    M,
                    piv,
                    K4,
                    f,
                    xs,
                    act,
                    xtry,
                    c_damp,
                    a0_level,
                    cgA,
                    K7,
                    wst,
                    fcs,
                    fts,
                )
                gc = _gap_at(xtry, cg, g_const, dgw, w0, wd, t + tc - t0)
                fcv = gc - lv
                if fcv * fb > 0.0:
                    tb = tc
                    fb = fcv
                    if side == 1:
                        fa *= 0.5
                    side = 1
                else:
                    ta = tc
                    fa = fcv
                    if side == -1:
                        fb *= 0.5
                    side = -1
                if fcv == 0.0 or (tb - ta) <= 1e-10 * hh + 1e-15:
                    break
            # advance to the side of the crossing (tb: level reached or passed)
            _step(
                use_dopri,
                x,
                t,
                tb,
                w0,
                wd,
                t0,
                A,
                bF,
                cg,
                dgw,
                g_const,
                men,
                packed,
                Bs,
                Cs,
                Dsw,
                slo,
                shi,
                fc0,
                fcd,
                scale,
                rtol,
                M,
                piv,
                K4,
                f,
                xs,
                act,
                xnew,
                c_damp,
                a0_level,
                cgA,
                K7,
                wst,
                fcs,
                fts,
            )
            for i in range(n):
                x[i] = xnew[i]
            t += tb
            n_steps += 1
            gnow = _gap_at(x, cg, g_const, dgw, w0, wd, t - t0)
            Fnow, _d = force_kernel(gnow, men, packed)
            kind = level_kind[hit]
            h = max(tb, 1e-9)
            if kind == EV_FOLD_DOWN:
                pend_t = t
                pend_g = gnow
                pend_f = Fnow
                pending = True
                continue
            if kind == EV_FOLD_UP:
                pending = False
                continue
            if kind == EV_CONTACT_MADE and pending and n_ev < max_ev:
                ev_kind[n_ev] = EV_SNAP_IN
                ev_time[n_ev] = pend_t
                ev_gap[n_ev] = pend_g
                ev_force[n_ev] = pend_f
                ev_aux[n_ev] = -1
                n_ev += 1
                pending = False
            if n_ev >= max_ev:
                return STATUS_EVENT_OVERFLOW, n_ev, t, n_steps, n_rej
            ev_kind[n_ev] = kind
            ev_time[n_ev] = t
            ev_gap[n_ev] = gnow
            ev_force[n_ev] = Fnow
            ev_aux[n_ev] = -1
            n_ev += 1
            if kind == EV_CONTACT_MADE and capillary_on and not men:
                men = True
                if n_ev < max_ev:
                    ev_kind[n_ev] = EV_MENISCUS_FORMED
                    ev_time[n_ev] = t
                    ev_gap[n_ev] = gnow
                    Fm, _d = force_kernel(gnow, men, packed)
                    ev_force[n_ev] = Fm
                    ev_aux[n_ev] = -1
                    n_ev += 1
            elif kind == EV_MENISCUS_BROKEN:
                men = False
    for i in range(n):
        x0[i] = x[i]
    for i in range(ne):
        xe0[i] = xe[i]
    for i in range(nz):
        z0[i] = z[i]
    for i in range(nh):
        uh0[i] = uh[i]
        sat_carry[i] = sat_state[i]
    carry[0] = 1.0 if men else 0.0
    carry[1] = h
    carry[2] = 1.0 if pending else 0.0
    carry[3] = pend_t
    carry[4] = pend_g
    carry[5] = pend_f
    carry[6] = cx_lev
    return STATUS_OK, n_ev, stops[js_last], n_steps, n_rej


def scratch(
    n: int, ne: int, nz: int, nh: int, nw: int, ny: int, ns: int, mcx: int
) -> tuple[np.ndarray, ...]:
    """The scratch arrays of :func:`run_hybrid`, in its argument order: for n integrated and
    ne exactly stepped states, nz controller states, nh held and nw external inputs, ny
    measured outputs, ns continuous saturations and mcx collocation nodes."""
    nj = max(mcx - 1, 1)
    e = np.empty
    return (
        *(e(k) for k in (n, ne, ne)),
        e((7, n)),
        e(nz),
        e(nh),
        e((n, n)),
        e(n, dtype=np.int64),
        e((4, n)),
        e(nw),
        *(e(n) for _ in range(6)),
        np.ones(max(ns, 1)),
        e(n),
        e(n),
        e(ny),
        e(nz),
        e(nh, dtype=np.int64),
        e(n),
        e(n),
        e(nw),
        *(e(mcx) for _ in range(3)),
        e((nj, nj)),
        e(nj, dtype=np.int64),
        e(nj),
        e(n),
        np.concatenate([[-1.0, 0.0, 0.0, -1.0, -1.0], np.zeros(mcx)]),
    )
