"""Tip-sample interaction forces: van der Waals, contact, capillary meniscus, electrostatics.

Conventions
-----------
Gap ``D = x_tip - surface`` (m), positive in free space, negative when the tip indents the
sample beyond the contact gap ``a0``. The force acts on the tip, in newtons, positive AWAY from
the surface (attraction is negative). ``stiffness = dF/dD`` (N/m); a tip on a lever of
stiffness ``k`` is statically stable where ``k - dF/dD > 0``.

There is exactly one implementation of the force law, :func:`force_kernel` (numba, no
allocation), which takes a packed float64 parameter vector (layout below). The numpy API
(:class:`TipSample`) calls it element by element from compiled loops, so the simulator kernel
(which calls :func:`force_kernel` from its own ``@njit`` code) and the analysis code see the
same numbers bit for bit.

Force terms (each switchable by the ``*_enabled`` flags of :class:`TipSampleParams`)
-----------------------------------------------------------------------------------------
van der Waals, sphere on plane (Hamaker ``H``, tip radius ``R``)::

    F_vdw = -H R / (6 D^2)              D >= a0
    F_vdw = -H R / (6 a0^2)             D <  a0   (DMT: the adhesion keeps its contact value)

Contact, ``contact_model``:

``"dmt"`` (default), Derjaguin-Muller-Toporov: Hertz repulsion on top of the constant vdW
adhesion, ``F_c = (4/3) E* sqrt(R) (a0 - D)^(3/2)`` for ``D < a0``. Force continuous at a0, the
stiffness jumps there (from ``-2 E* sqrt(R) (a0-D)^(1/2) -> 0`` inside to ``H R / (3 a0^3)``
outside).

``"jkr"``, Johnson-Kendall-Roberts, with indentation ``delta = a0 - D`` and contact radius
``a`` on the stable branch (``da/d delta > 0``)::

    delta = a^2 / R - sqrt(2 pi W a / E*),      F = 4 E* a^3 / (3 R) - sqrt(8 pi W E* a^3)

The work of adhesion is ``W = H / (12 pi a0^2)``: the choice that makes the DMT adhesion
``2 pi W R`` equal to the vdW contact value ``H R / (6 a0^2)``, so both models share one
surface energy. The JKR law contains the adhesion: no separate vdW term is added where it
applies (``vdw_n = 0`` there, ``contact_n`` is the whole JKR force). The contact radius is
solved with ``u = sqrt(a)``: ``u^4 / R - c u - delta = 0`` (``c = sqrt(2 pi W / E*)``) is
convex in ``u``. ``u_up = (R max(delta, 0))^(1/4) + (c R)^(1/3)`` has a provably positive
residual, and so has one fixed-point step ``u0 = (R max(delta, 0) + c R u_up)^(1/4)``; Newton
from there converges monotonically to the stable root (4-5 steps).

*The JKR neck* (``D`` slightly above ``a0``): JKR keeps a tensile neck for ``delta`` down to
``delta_min = -(3/4) c u_n`` (``u_n^3 = c R / 4``), while the free-space vdW law gives
``-H R / (6 D^2)``. At ``D = a0`` the two differ (JKR: ``-(4/3) pi W R``, vdW:
``-2 pi W R``), so a single-valued continuous law needs a hand-over: the JKR branch is used up
to the first gap ``D_x`` in the neck (``a0 < D_x < a0 - delta_min``) where it meets the vdW
curve, and the vdW law beyond. The force is continuous at ``D_x`` (its stiffness jumps) and
there is no hidden state (no approach/retract hysteresis of the neck). Such a crossing exists
only when the neck is long compared with ``a0``, i.e. for a Tabor parameter
``mu = (R W^2 / (E*^2 a0^3))^(1/3)`` above about 0.34 (the JKR-to-Maugis regime). For smaller
``mu`` (stiff contacts, the DMT regime: the defaults give mu = 0.08) JKR is not applicable and
:class:`TipSample` raises :class:`~nanoctl.errors.NanoctlValueError`. The price of a
single-valued law: the hand-over comes before the neck reaches the JKR force minimum, so the
pull-off force (the minimum of F) is ``|F(D_x)|``, between 0.89 and 0.93 of the JKR value
``F_c = (3/2) pi W R`` (0.89 = 8/9 in the JKR limit mu >> 1, measured 0.93 at mu = 1).
With ``vdw_enabled`` false, ``W = 0`` and JKR reduces to Hertz (no neck, no adhesion). With
``contact_enabled`` false the vdW law (clamped at a0) is used.

``"lj"``, Lennard-Jones integrated over sphere and plane, for every ``D > 0``, replacing both
vdW and contact::

    F = -H R / (6 D^2) + H R sigma^6 / (180 D^8),      sigma = 30^(1/6) a0

(``F = 0`` where ``D^6 = sigma^6 / 30``, i.e. at ``D = a0``). The attractive part is reported
as ``vdw_n`` (switched by ``vdw_enabled``), the repulsive part as ``contact_n`` (switched by
``contact_enabled``). Gaps ``D <= 0`` are outside this law's domain.

Capillary meniscus, only while a meniscus exists (an explicit argument, never hidden state)::

    F_cap = -4 pi R gamma cos(theta) / (1 + max(D, 0) / d)        d = meniscus_height_m

The hysteresis rule is :func:`meniscus_kernel` / :meth:`TipSample.meniscus_next`: the meniscus
forms when ``D <= a0`` (contact), breaks when ``D > rupture_gap_m``, and is unchanged between.

Electrostatics, sphere of radius ``R_e = electrostatic_radius_m`` at bias ``V``::

    F_es = -pi eps0 R_e^2 V^2 / (D' (D' + R_e)),                 D' = max(D, a0)

plus, when ``cone_length_m = L > 0``, the cone term of Hudlet et al. (1998) with half-angle
``theta0``, ``h = R_e (1 - sin theta0)``, ``k_theta = 1 / ln(tan(theta0 / 2))``::

    F_cone = -pi eps0 V^2 k_theta^2 [ln(L/(D' + h)) - 1 + R_e cos^2(theta0)/sin(theta0)/(D' + h)]

S. Hudlet, M. Saint Jean, C. Guthmann, J. Berger, "Evaluation of the capacitive force between
an atomic force microscopy tip and a metallic surface", Eur. Phys. J. B 2, 5-10 (1998). The
paper's bibliographic data were verified; its text was not available to check the formula,
which is the widely quoted form, written from memory. It is valid for ``D' + h << L``
(the bracket changes sign near ``D' + h = L / e``, where the formula no longer applies).
Both terms are evaluated at ``max(D, a0)`` so they stay finite (and constant) in contact.

Packed parameter vector (float64, length ``PACKED_SIZE``)
--------------------------------------------------------
Flags are 0.0 / 1.0; the contact model is a code (``CONTACT_DMT = 0``, ``CONTACT_JKR = 1``,
``CONTACT_LJ = 2``). Derived coefficients are precomputed so the kernel does no setup work.

================================  ==============================================================
index                             content
================================  ==============================================================
``IDX_HAMAKER``                   H (J)
``IDX_RADIUS``                    R (m)
``IDX_A0``                        a0 (m)
``IDX_MODULUS``                   E* (Pa)
``IDX_CONTACT_MODEL``             0 dmt, 1 jkr, 2 lj
``IDX_VDW_ON``                    vdW flag
``IDX_CONTACT_ON``                contact flag
``IDX_CAPILLARY_ON``              capillary flag
``IDX_ELECTROSTATIC_ON``          electrostatic flag
``IDX_CONE_ON``                   1 when the electrostatic cone term is included (L > 0)
``IDX_VDW_COEF``                  H R / 6 (N m)
``IDX_DMT_COEF``                  (4/3) E* sqrt(R) (N m^-3/2)
``IDX_JKR_C``                     c = sqrt(2 pi W / E*) (m^1/2), 0 when vdW is off
``IDX_JKR_U0``                    (c R)^(1/3) (m^1/2)
``IDX_JKR_HANDOVER``              D_x, JKR branch below, vdW above (m); a0 for dmt and lj
``IDX_LJ_COEF``                   H R sigma^6 / 180 (N m^8)
``IDX_CAP_FORCE``                 4 pi R gamma cos(theta) (N)
``IDX_MENISCUS_HEIGHT``           d (m)
``IDX_RUPTURE_GAP``               rupture gap (m)
``IDX_ES_COEF``                   pi eps0 R_e^2 V^2 (N m^2)
``IDX_ES_RADIUS``                 R_e (m)
``IDX_CONE_COEF``                 pi eps0 V^2 k_theta^2 (N)
``IDX_CONE_LENGTH``               L (m)
``IDX_CONE_OFFSET``               h = R_e (1 - sin theta0) (m)
``IDX_CONE_APEX``                 R_e cos^2 theta0 / sin theta0 (m)
``IDX_VDW_CONTACT``               H R / (6 a0^2), the vdW contact adhesion (N)
``IDX_MENISCUS_INV_HEIGHT``       1 / d (1/m)
================================  ==============================================================
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numba import njit
from scipy.constants import R as _GAS_CONSTANT
from scipy.constants import epsilon_0 as _EPS0
from scipy.optimize import brentq

from ..errors import NanoctlValueError
from ..params import TipSampleParams

__all__ = [
    "CONTACT_DMT",
    "CONTACT_JKR",
    "CONTACT_LJ",
    "IDX_A0",
    "IDX_CAPILLARY_ON",
    "IDX_CAP_FORCE",
    "IDX_CONE_APEX",
    "IDX_CONE_COEF",
    "IDX_CONE_LENGTH",
    "IDX_CONE_OFFSET",
    "IDX_CONE_ON",
    "IDX_CONTACT_MODEL",
    "IDX_CONTACT_ON",
    "IDX_DMT_COEF",
    "IDX_ELECTROSTATIC_ON",
    "IDX_ES_COEF",
    "IDX_ES_RADIUS",
    "IDX_HAMAKER",
    "IDX_JKR_C",
    "IDX_JKR_HANDOVER",
    "IDX_JKR_U0",
    "IDX_LJ_COEF",
    "IDX_MENISCUS_HEIGHT",
    "IDX_MENISCUS_INV_HEIGHT",
    "IDX_MODULUS",
    "IDX_RADIUS",
    "IDX_RUPTURE_GAP",
    "IDX_VDW_COEF",
    "IDX_VDW_CONTACT",
    "IDX_VDW_ON",
    "PACKED_SIZE",
    "WATER_MOLAR_VOLUME_M3_PER_MOL",
    "WATER_SURFACE_TENSION_N_PER_M",
    "ForceComponents",
    "TipSample",
    "effective_modulus",
    "force_kernel",
    "kelvin_radius",
    "meniscus_kernel",
]

# --------------------------------------------------------------------------------------------
# Packed layout
# --------------------------------------------------------------------------------------------

IDX_HAMAKER = 0
IDX_RADIUS = 1
IDX_A0 = 2
IDX_MODULUS = 3
IDX_CONTACT_MODEL = 4
IDX_VDW_ON = 5
IDX_CONTACT_ON = 6
IDX_CAPILLARY_ON = 7
IDX_ELECTROSTATIC_ON = 8
IDX_CONE_ON = 9
IDX_VDW_COEF = 10
IDX_DMT_COEF = 11
IDX_JKR_C = 12
IDX_JKR_U0 = 13
IDX_JKR_HANDOVER = 14
IDX_LJ_COEF = 15
IDX_CAP_FORCE = 16
IDX_MENISCUS_HEIGHT = 17
IDX_RUPTURE_GAP = 18
IDX_ES_COEF = 19
IDX_ES_RADIUS = 20
IDX_CONE_COEF = 21
IDX_CONE_LENGTH = 22
IDX_CONE_OFFSET = 23
IDX_CONE_APEX = 24
IDX_VDW_CONTACT = 25
IDX_MENISCUS_INV_HEIGHT = 26
PACKED_SIZE = 27

CONTACT_DMT = 0
CONTACT_JKR = 1
CONTACT_LJ = 2
_CONTACT_CODES = {"dmt": CONTACT_DMT, "jkr": CONTACT_JKR, "lj": CONTACT_LJ}

#: Surface tension of water at 25 C (N/m); CRC Handbook of Chemistry and Physics
#: (71.97 mN/m), rounded as in ``TipSampleParams.surface_tension_n_per_m``.
WATER_SURFACE_TENSION_N_PER_M = 0.072
#: Molar volume of liquid water at 25 C (m^3/mol): M = 18.015 g/mol over rho = 0.99705 g/cm^3
#: (CRC Handbook of Chemistry and Physics).
WATER_MOLAR_VOLUME_M3_PER_MOL = 18.068e-6

# Newton on the JKR contact radius: relative step below which it stops, iteration cap.
_JKR_RTOL = 4.0 * np.finfo(float).eps
_JKR_MAXIT = 100


# --------------------------------------------------------------------------------------------
# The force law (compiled, the single implementation)
# --------------------------------------------------------------------------------------------


@njit(cache=True, inline="always", error_model="numpy")
def _jkr(delta: float, p: np.ndarray) -> tuple[float, float]:
    """JKR force and dF/dD at indentation delta = a0 - D, stable branch."""
    R = p[IDX_RADIUS]
    E = p[IDX_MODULUS]
    c = p[IDX_JKR_C]
    rd = R * max(delta, 0.0)
    # u_up = rd^(1/4) + (cR)^(1/3) has a positive residual; one fixed-point step
    # u <- (rd + c R u)^(1/4) keeps it an upper bound and makes it tighter.
    u = (rd + c * R * (rd**0.25 + p[IDX_JKR_U0])) ** 0.25
    for _ in range(_JKR_MAXIT):
        u3 = u * u * u
        w = 4.0 * u3 / R  # 4 u^3 / R
        fp = w - c
        du = (u3 * u / R - c * u - delta) / fp
        u -= du
        # Newton on a convex residual from above: the error after this step is about
        # (du/u)^2 * (u f''/(2 f')) * u with u f''/f' = 3 w / fp.
        q = du / u
        if du <= 0.0 or q * q * 3.0 * w <= _JKR_RTOL * fp:
            break
    u2 = u * u
    u3 = u2 * u
    w = 4.0 * u3 / R
    force = E * u3 * (w / 3.0 - 2.0 * c)
    # dF/du = 2 E u^2 (4 u^3/R - 3 c), d delta/du = 4 u^3/R - c, dF/dD = -dF/d delta
    stiff = -2.0 * E * u2 * (w - 3.0 * c) / (w - c)
    return force, stiff


@njit(cache=True, inline="always", error_model="numpy")
def _terms(
    gap: float, meniscus: bool, p: np.ndarray
) -> tuple[float, float, float, float, float, float, float, float]:
    """(F, dF/dD) of each term: vdW, contact, capillary, electrostatic."""
    a0 = p[IDX_A0]
    model = p[IDX_CONTACT_MODEL]
    fv = 0.0
    sv = 0.0
    fc = 0.0
    sc = 0.0
    if model == 2.0:  # Lennard-Jones, D > 0
        inv = 1.0 / gap
        i2 = inv * inv
        if p[IDX_VDW_ON] != 0.0:
            fv = -p[IDX_VDW_COEF] * i2
            sv = -2.0 * fv * inv
        if p[IDX_CONTACT_ON] != 0.0:
            i4 = i2 * i2
            fc = p[IDX_LJ_COEF] * (i4 * i4)
            sc = -8.0 * fc * inv
    elif model == 1.0 and p[IDX_CONTACT_ON] != 0.0 and gap < p[IDX_JKR_HANDOVER]:
        fc, sc = _jkr(a0 - gap, p)
    else:
        if p[IDX_VDW_ON] != 0.0:
            if gap >= a0:
                inv = 1.0 / gap
                fv = -p[IDX_VDW_COEF] * (inv * inv)
                sv = -2.0 * fv * inv
            else:
                fv = -p[IDX_VDW_CONTACT]
        if model == 0.0 and p[IDX_CONTACT_ON] != 0.0 and gap < a0:
            delta = a0 - gap
            sq = math.sqrt(delta)
            cd = p[IDX_DMT_COEF]
            fc = cd * delta * sq
            sc = -1.5 * cd * sq
    fcap = 0.0
    scap = 0.0
    if meniscus and p[IDX_CAPILLARY_ON] != 0.0:
        f0 = p[IDX_CAP_FORCE]
        if gap >= 0.0:
            invd = p[IDX_MENISCUS_INV_HEIGHT]
            ix = 1.0 / (1.0 + gap * invd)
            fcap = -f0 * ix
            scap = f0 * invd * (ix * ix)
        else:
            fcap = -f0
    fe = 0.0
    se = 0.0
    # (a zero tip-sample voltage without the cone adds exact zeros: skipped)
    if p[IDX_ELECTROSTATIC_ON] != 0.0 and (p[IDX_ES_COEF] != 0.0 or p[IDX_CONE_ON] != 0.0):
        ge = max(gap, a0)
        gr = ge + p[IDX_ES_RADIUS]
        ce = p[IDX_ES_COEF]
        iq = 1.0 / (ge * gr)
        fe = -ce * iq
        if gap >= a0:
            se = ce * (ge + gr) * (iq * iq)
        if p[IDX_CONE_ON] != 0.0:
            kc = p[IDX_CONE_COEF]
            iz = 1.0 / (ge + p[IDX_CONE_OFFSET])
            b = p[IDX_CONE_APEX]
            fe -= kc * (math.log(p[IDX_CONE_LENGTH] * iz) - 1.0 + b * iz)
            if gap >= a0:
                se += kc * iz * (1.0 + b * iz)
    return fv, sv, fc, sc, fcap, scap, fe, se


@njit(cache=True, error_model="numpy")
def force_kernel(gap: float, meniscus: bool, packed: np.ndarray) -> tuple[float, float]:
    """Tip-sample force and its gap derivative: the simulator's hot path.

    Parameters
    ----------
    gap : float
        Gap D = x_tip - surface (m). Not checked (NaN in, NaN out).
    meniscus : bool
        Whether a capillary meniscus exists.
    packed : ndarray of float64, shape (PACKED_SIZE,)
        Parameter vector from :meth:`TipSample.packed` (layout in the module docstring).

    Returns
    -------
    force : float
        Force on the tip (N), positive away from the surface.
    stiffness : float
        dF/dD (N/m).
    """
    fv, sv, fc, sc, fcap, scap, fe, se = _terms(gap, meniscus, packed)
    return ((fv + fc) + fcap) + fe, ((sv + sc) + scap) + se


@njit(cache=True, error_model="numpy")
def meniscus_kernel(gap: float, meniscus: bool, packed: np.ndarray) -> bool:
    """Meniscus state after the tip reached ``gap`` (m): forms on contact (gap <= a0), breaks
    beyond the rupture gap (gap > rupture_gap_m), otherwise keeps ``meniscus``."""
    if gap <= packed[IDX_A0]:
        return True
    if gap > packed[IDX_RUPTURE_GAP]:
        return False
    return meniscus


@njit(cache=True, error_model="numpy")
def _force_loop(gaps, men, p, out_f, out_s):  # pragma: no cover - compiled
    for i in range(gaps.shape[0]):
        out_f[i], out_s[i] = force_kernel(gaps[i], men[i], p)


@njit(cache=True, error_model="numpy")
def _terms_loop(gaps, men, p, out):  # pragma: no cover - compiled
    for i in range(gaps.shape[0]):
        t = _terms(gaps[i], men[i], p)
        for j in range(8):
            out[j, i] = t[j]


# the two splits g = P + Q (P non-decreasing, Q non-increasing) that TipSample searches:
# k - dF/dD for the folds, F for the zero-load gap
_SPLIT_FOLD, _SPLIT_ZERO = 0, 1


@njit(cache=True, inline="always", error_model="numpy")
def _split(kind, k, gap, men, p):  # pragma: no cover - compiled
    """(P, Q) of one split at one gap (the same sums, in the same order, as the vectorised
    ``parts`` of :meth:`TipSample.fold_gaps` and :meth:`TipSample.zero_load_gap`)."""
    t = _terms(gap, men, p)
    if kind == _SPLIT_FOLD:
        return k - ((t[1] + t[5]) + t[7]), -t[3]
    return (t[0] + t[4]) + t[6], t[2]


@njit(cache=True, error_model="numpy")
def _bisect_cells(kind, k, men, p, nodes, P, Q, w_min):  # pragma: no cover - compiled
    """The cells of :func:`_bracket_sign_changes` on one piece, compiled: the bisection
    down to ``w_min`` runs some 50 levels of one or two cells each, where numpy's per-call
    cost was most of the time. Each cell's fate depends on its end values only, so the depth-
    first order here finds the same cells; returns (a, b, g(a), g(b)) rows."""
    cap = nodes.shape[0] + 256
    stack = np.empty((cap, 6))
    sp = 0
    for i in range(nodes.shape[0] - 2, -1, -1):
        stack[sp, 0], stack[sp, 1] = nodes[i], nodes[i + 1]
        stack[sp, 2], stack[sp, 3], stack[sp, 4], stack[sp, 5] = P[i], Q[i], P[i + 1], Q[i + 1]
        sp += 1
    out = np.empty((16, 4))
    n_out = 0
    while sp > 0:
        sp -= 1
        a, b = stack[sp, 0], stack[sp, 1]
        pa, qa, pb, qb = stack[sp, 2], stack[sp, 3], stack[sp, 4], stack[sp, 5]
        ga, gb = pa + qa, pb + qb
        if pa + qb > 0.0 or pb + qa <= 0.0:
            continue  # no root, and no sign change, in [a, b]
        if pa == pb or qa == qb or b - a <= w_min:
            if (ga > 0.0) != (gb > 0.0):
                if n_out == out.shape[0]:
                    grown = np.empty((2 * n_out, 4))
                    grown[:n_out] = out
                    out = grown
                out[n_out, 0], out[n_out, 1], out[n_out, 2], out[n_out, 3] = a, b, ga, gb
                n_out += 1
            continue
        if sp + 2 > stack.shape[0]:
            grown = np.empty((2 * stack.shape[0], 6))
            grown[:sp] = stack[:sp]
            stack = grown
        m = 0.5 * (a + b)
        pm, qm = _split(kind, k, m, men, p)
        stack[sp, 0], stack[sp, 1], stack[sp, 2], stack[sp, 3] = m, b, pm, qm
        stack[sp, 4], stack[sp, 5] = pb, qb
        stack[sp + 1, 0], stack[sp + 1, 1], stack[sp + 1, 2] = a, m, pa
        stack[sp + 1, 3], stack[sp + 1, 4], stack[sp + 1, 5] = qa, pm, qm
        sp += 2
    return out[:n_out]


@njit(cache=True, error_model="numpy")
def _meniscus_loop(gaps, men, p, out):  # pragma: no cover - compiled
    for i in range(gaps.shape[0]):
        out[i] = meniscus_kernel(gaps[i], men[i], p)


# --------------------------------------------------------------------------------------------
# Helpers
# --------------------------------------------------------------------------------------------


def effective_modulus(E1: float, nu1: float, E2: float, nu2: float) -> float:
    """Effective contact modulus E*, with 1/E* = (1 - nu1^2)/E1 + (1 - nu2^2)/E2.

    Parameters
    ----------
    E1, E2 : float
        Young's moduli of tip and sample (Pa), positive.
    nu1, nu2 : float
        Poisson ratios (dimensionless), in (-1, 0.5].

    Returns
    -------
    float
        E* (Pa).
    """
    for name, e in (("E1", E1), ("E2", E2)):
        if not (isinstance(e, int | float) and math.isfinite(e) and e > 0):
            raise NanoctlValueError(
                f"effective_modulus: {name} = {e!r}: expected a positive "
                "finite Young's modulus in Pa"
            )
    for name, nu in (("nu1", nu1), ("nu2", nu2)):
        if not (isinstance(nu, int | float) and -1.0 < nu <= 0.5):
            raise NanoctlValueError(
                f"effective_modulus: {name} = {nu!r}: expected a Poisson ratio in (-1, 0.5]"
            )
    return 1.0 / ((1.0 - nu1 * nu1) / E1 + (1.0 - nu2 * nu2) / E2)


def kelvin_radius(
    relative_humidity: float | np.ndarray, temperature_k: float = 298.15
) -> float | np.ndarray:
    """Kelvin radius of a water meniscus, r_K = gamma V_m / (R T ln(1 / RH)).

    Uses gamma = ``WATER_SURFACE_TENSION_N_PER_M`` and V_m = ``WATER_MOLAR_VOLUME_M3_PER_MOL``
    (water at 25 C, CRC Handbook; held constant, the temperature enters through R T only);
    Kelvin equation as in Israelachvili, *Intermolecular and Surface Forces* (gamma V / (R T)
    is about 0.5 nm for water at room temperature).

    Parameters
    ----------
    relative_humidity : float or ndarray
        p / p_sat, strictly between 0 and 1 (dimensionless), any shape.
    temperature_k : float
        Temperature (K), positive.

    Returns
    -------
    float or ndarray
        r_K (m), same shape as ``relative_humidity``; 0.76 nm at 50 % and 25 C.
    """
    rh = np.asarray(relative_humidity, dtype=float)
    if not np.all((rh > 0.0) & (rh < 1.0)):
        raise NanoctlValueError(
            f"kelvin_radius: relative_humidity = {relative_humidity!r}: "
            "expected values strictly between 0 and 1"
        )
    if not (
        isinstance(temperature_k, int | float)
        and math.isfinite(temperature_k)
        and temperature_k > 0
    ):
        raise NanoctlValueError(
            f"kelvin_radius: temperature_k = {temperature_k!r}: expected "
            "a positive temperature in K"
        )
    r = (
        WATER_SURFACE_TENSION_N_PER_M
        * WATER_MOLAR_VOLUME_M3_PER_MOL
        / (_GAS_CONSTANT * temperature_k * np.log(1.0 / rh))
    )
    return float(r) if r.ndim == 0 else r


def _jkr_curve(u: float, p: np.ndarray) -> tuple[float, float]:
    """(gap, JKR force) at the contact-radius variable u = sqrt(a)."""
    R, E, c, a0 = p[IDX_RADIUS], p[IDX_MODULUS], p[IDX_JKR_C], p[IDX_A0]
    delta = u**4 / R - c * u
    return a0 - delta, E * u**3 * (4.0 * u**3 / (3.0 * R) - 2.0 * c)


def _jkr_handover(params: TipSampleParams, p: np.ndarray) -> float:
    """First gap in the JKR neck where the JKR branch meets the vdW law (see module doc)."""
    c, R = p[IDX_JKR_C], p[IDX_RADIUS]
    u_top = (c * R) ** (1.0 / 3.0)  # delta = 0
    u_neck = (c * R / 4.0) ** (1.0 / 3.0)  # end of the stable branch
    cv = p[IDX_VDW_COEF]

    def g(u: float) -> float:
        gap, f = _jkr_curve(u, p)
        return f + cv / (gap * gap)  # F_jkr - F_vdw

    us = np.linspace(u_top, u_neck, 2001)
    vals = np.array([g(u) for u in us])
    idx = np.nonzero(vals <= 0.0)[0]
    if idx.size == 0:
        W = params.hamaker_j / (12.0 * math.pi * params.interatomic_distance_m**2)
        mu = (
            params.tip_radius_m
            * W**2
            / (params.contact_modulus_pa**2 * params.interatomic_distance_m**3)
        ) ** (1 / 3)
        raise NanoctlValueError(
            f"tipsample.contact_model = 'jkr': the JKR neck never meets the van der Waals law "
            f"for these parameters (Tabor parameter mu = {mu:.3g}; a continuous JKR law needs "
            "mu above about 0.34, i.e. a more compliant or larger tip); expected 'dmt' (or "
            "'lj') in this regime"
        )
    i = int(idx[0])
    u_x = brentq(g, us[i], us[i - 1], xtol=1e-30, rtol=4 * np.finfo(float).eps)
    return _jkr_curve(u_x, p)[0]


def _pack(params: TipSampleParams) -> np.ndarray:
    p = np.zeros(PACKED_SIZE)
    H, R, a0, E = (
        params.hamaker_j,
        params.tip_radius_m,
        params.interatomic_distance_m,
        params.contact_modulus_pa,
    )
    model = _CONTACT_CODES[params.contact_model]
    p[IDX_HAMAKER], p[IDX_RADIUS], p[IDX_A0], p[IDX_MODULUS] = H, R, a0, E
    p[IDX_CONTACT_MODEL] = model
    p[IDX_VDW_ON] = float(params.vdw_enabled)
    p[IDX_CONTACT_ON] = float(params.contact_enabled)
    p[IDX_CAPILLARY_ON] = float(params.capillary_enabled)
    p[IDX_ELECTROSTATIC_ON] = float(params.electrostatic_enabled)
    p[IDX_VDW_COEF] = H * R / 6.0
    p[IDX_DMT_COEF] = 4.0 / 3.0 * E * math.sqrt(R)
    W = H / (12.0 * math.pi * a0**2) if params.vdw_enabled else 0.0
    p[IDX_JKR_C] = math.sqrt(2.0 * math.pi * W / E)
    p[IDX_JKR_U0] = (p[IDX_JKR_C] * R) ** (1.0 / 3.0)
    p[IDX_LJ_COEF] = H * R * 30.0 * a0**6 / 180.0
    p[IDX_CAP_FORCE] = (
        4.0 * math.pi * R * params.surface_tension_n_per_m * math.cos(params.contact_angle_rad)
    )
    p[IDX_MENISCUS_HEIGHT] = params.meniscus_height_m
    p[IDX_MENISCUS_INV_HEIGHT] = 1.0 / params.meniscus_height_m
    p[IDX_VDW_CONTACT] = H * R / (6.0 * a0**2)
    p[IDX_RUPTURE_GAP] = params.rupture_gap_m
    re, V, th = params.electrostatic_radius_m, params.voltage_v, params.cone_half_angle_rad
    p[IDX_ES_COEF] = math.pi * _EPS0 * re**2 * V**2
    p[IDX_ES_RADIUS] = re
    p[IDX_CONE_ON] = float(params.cone_length_m > 0.0)
    p[IDX_CONE_COEF] = math.pi * _EPS0 * V**2 / math.log(math.tan(th / 2.0)) ** 2
    p[IDX_CONE_LENGTH] = params.cone_length_m
    p[IDX_CONE_OFFSET] = re * (1.0 - math.sin(th))
    p[IDX_CONE_APEX] = re * math.cos(th) ** 2 / math.sin(th)
    p[IDX_JKR_HANDOVER] = a0
    if model == CONTACT_JKR and params.contact_enabled and params.vdw_enabled:
        p[IDX_JKR_HANDOVER] = _jkr_handover(params, p)
    return p


def _bracket_sign_changes(
    parts: Any,
    pieces: list[tuple[float, float]],
    w_min: float,
    n_init: int = 64,
    split: tuple[int, float, bool, np.ndarray] | None = None,
) -> list[tuple[float, float, float, float]]:
    """Cells [a, b] (with g(a), g(b)) where g = P + Q changes sign (g > 0 versus g <= 0).

    ``parts(x)`` returns arrays (P, Q) with P non-decreasing and Q non-increasing in x on each
    piece [l, r] (closed). On a cell [a, b] every value of g then lies in
    [P(a) + Q(b), P(b) + Q(a)]: a cell whose bound excludes 0 holds no root, a cell on which P or
    Q is constant is monotone (at most one root). Other cells are bisected down to ``w_min``;
    only a pair of roots closer than ``w_min`` (a tangency) can be missed.

    ``split = (kind, k, meniscus, packed)``: ``parts`` is that split of the force terms
    (:func:`_split`); the bisection then runs compiled (:func:`_bisect_cells`), same cells.
    """
    out: list[tuple[float, float, float, float]] = []
    for lo, hi in pieces:
        if hi <= lo:
            continue
        if lo > 0.0 and hi / lo > 10.0:
            nodes = np.geomspace(lo, hi, n_init + 1)
        else:
            nodes = np.linspace(lo, hi, n_init + 1)
        nodes[0], nodes[-1] = lo, hi
        P, Q = parts(nodes)
        if split is not None:
            kind, k, men, packed = split
            found = _bisect_cells(kind, k, men, packed, nodes, P, Q, w_min)
            out.extend((a, b, ga, gb) for a, b, ga, gb in found)
            continue
        cells = [(nodes[i], nodes[i + 1], P[i], Q[i], P[i + 1], Q[i + 1]) for i in range(n_init)]
        while cells:
            todo = []
            for a, b, pa, qa, pb, qb in cells:
                ga, gb = pa + qa, pb + qb
                if pa + qb > 0.0 or pb + qa <= 0.0:
                    continue  # no root, and no sign change, in [a, b]
                change = (ga > 0.0) != (gb > 0.0)
                if pa == pb or qa == qb or b - a <= w_min:
                    if change:
                        out.append((a, b, ga, gb))
                    continue
                todo.append((a, b, pa, qa, pb, qb))
            if not todo:
                break
            mids = np.array([0.5 * (c[0] + c[1]) for c in todo])
            Pm, Qm = parts(mids)
            cells = []
            for (a, b, pa, qa, pb, qb), m, pm, qm in zip(todo, mids, Pm, Qm, strict=True):
                cells.append((a, m, pa, qa, pm, qm))
                cells.append((m, b, pm, qm, pb, qb))
    return out


def _check_gap(gap: Any, where: str) -> np.ndarray:
    g = np.asarray(gap)
    if g.dtype.kind not in "fiu" or not np.all(np.isfinite(g)):
        raise NanoctlValueError(
            f"TipSample.{where}: gap = {gap!r}: expected finite real gap(s) in m"
        )
    return g.astype(float, copy=False)


def _check_meniscus(meniscus: Any, where: str) -> np.ndarray:
    m = np.asarray(meniscus)
    if m.dtype != np.bool_:
        raise NanoctlValueError(
            f"TipSample.{where}: meniscus = {meniscus!r}: expected a bool (or an array of bool)"
        )
    return m


def _scalar_meniscus(meniscus: Any, where: str) -> bool:
    m = _check_meniscus(meniscus, where)
    if m.ndim != 0:
        raise NanoctlValueError(
            f"TipSample.{where}: meniscus = {meniscus!r}: expected a single bool"
        )
    return bool(m)


# --------------------------------------------------------------------------------------------
# Public API
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ForceComponents:
    """Force on the tip split by term (N), arrays of the broadcast shape of gap and meniscus.

    In JKR the whole JKR law (adhesion included) is ``contact_n`` and ``vdw_n`` is 0 where it
    applies; in Lennard-Jones the attractive part is ``vdw_n``, the repulsive ``contact_n``.
    """

    vdw_n: np.ndarray
    contact_n: np.ndarray
    capillary_n: np.ndarray
    electrostatic_n: np.ndarray

    @property
    def total_n(self) -> np.ndarray:
        """Sum of the terms (N), added in the kernel's order."""
        return ((self.vdw_n + self.contact_n) + self.capillary_n) + self.electrostatic_n

    def __str__(self) -> str:
        def fmt(a: np.ndarray) -> str:
            return f"{float(a):.4e}" if a.ndim == 0 else f"array{a.shape}"

        return (
            f"ForceComponents(vdw {fmt(self.vdw_n)} N, contact {fmt(self.contact_n)} N, "
            f"capillary {fmt(self.capillary_n)} N, electrostatic "
            f"{fmt(self.electrostatic_n)} N)"
        )


@dataclass(frozen=True)
class TipSample:
    """Tip-sample force law built from :class:`~nanoctl.params.TipSampleParams`.

    Parameters
    ----------
    params : TipSampleParams, optional
        Defaults to ``TipSampleParams()``.

    Raises
    ------
    NanoctlValueError
        ``contact_model = 'jkr'`` for parameters where the JKR neck cannot be joined
        continuously to the vdW law (DMT regime, see the module docstring).
    """

    params: TipSampleParams = field(default_factory=TipSampleParams)
    _p: np.ndarray = field(init=False, repr=False, compare=False)
    # fold and zero-load gaps already located, by their arguments: the named operating
    # points of one chain ask for the same ones several times (contact, adhesion limit)
    _found: dict[tuple[Any, ...], Any] = field(init=False, repr=False, compare=False)

    def __init__(self, params: TipSampleParams | None = None) -> None:
        params = TipSampleParams() if params is None else params
        if not isinstance(params, TipSampleParams):
            raise NanoctlValueError(f"TipSample: params = {params!r}: expected a TipSampleParams")
        object.__setattr__(self, "params", params)
        object.__setattr__(self, "_p", _pack(params))
        object.__setattr__(self, "_found", {})

    # -- evaluation ------------------------------------------------------------------------

    def _inputs(
        self, gap: Any, meniscus: Any, where: str, force_law: bool = True
    ) -> tuple[np.ndarray, np.ndarray, tuple[int, ...]]:
        """Checked, broadcast, flattened (gaps, meniscus states) and their common shape."""
        g = _check_gap(gap, where)
        m = _check_meniscus(meniscus, where)
        if force_law and self._p[IDX_CONTACT_MODEL] == CONTACT_LJ and np.any(g <= 0.0):
            raise NanoctlValueError(
                f"TipSample.{where}: gap = {gap!r}: the Lennard-Jones law needs gaps > 0 m"
            )
        gb, mb = np.broadcast_arrays(g, m)
        # copies: broadcast views are flagged read-only-to-be, which numba warns about
        gf = np.array(gb, dtype=float).ravel()
        mf = np.array(mb, dtype=np.bool_).ravel()
        return gf, mf, gb.shape

    def _eval(self, gap: Any, meniscus: Any, where: str) -> tuple[Any, Any]:
        if (
            isinstance(gap, float)
            and isinstance(meniscus, bool)
            and math.isfinite(gap)
            and (gap > 0.0 or self._p[IDX_CONTACT_MODEL] != CONTACT_LJ)
        ):
            return force_kernel(gap, meniscus, self._p)  # fast path for Python scalars
        gf, mf, shape = self._inputs(gap, meniscus, where)
        if not shape:
            return force_kernel(float(gf[0]), bool(mf[0]), self._p)
        f = np.empty(gf.shape[0])
        s = np.empty(gf.shape[0])
        _force_loop(gf, mf, self._p, f, s)
        return f.reshape(shape), s.reshape(shape)

    def force(self, gap: Any, meniscus: Any = False) -> float | np.ndarray:
        """Force on the tip (N), positive away from the surface.

        Parameters
        ----------
        gap : float or ndarray
            Gap D (m), finite; any shape (broadcast with ``meniscus``).
        meniscus : bool or ndarray of bool
            Whether a capillary meniscus exists.

        Returns
        -------
        float or ndarray
            F (N): a float for scalar inputs, else an array of the broadcast shape.
        """
        return self._eval(gap, meniscus, "force")[0]

    def stiffness(self, gap: Any, meniscus: Any = False) -> float | np.ndarray:
        """dF/dD (N/m), analytic; same arguments and shapes as :meth:`force`."""
        return self._eval(gap, meniscus, "stiffness")[1]

    def force_and_stiffness(self, gap: Any, meniscus: Any = False) -> tuple[Any, Any]:
        """(F in N, dF/dD in N/m) in one pass; same arguments and shapes as :meth:`force`."""
        return self._eval(gap, meniscus, "force_and_stiffness")

    def _terms(self, gap: Any, meniscus: Any, where: str) -> tuple[np.ndarray, tuple[int, ...]]:
        gf, mf, shape = self._inputs(gap, meniscus, where)
        out = np.empty((8, gf.shape[0]))
        _terms_loop(gf, mf, self._p, out)
        return out, shape

    def components(self, gap: Any, meniscus: Any = False) -> ForceComponents:
        """Force split by term (N); same arguments as :meth:`force`, arrays of the broadcast
        shape (0-d for scalar inputs)."""
        out, shape = self._terms(gap, meniscus, "components")
        return ForceComponents(
            vdw_n=out[0].reshape(shape),
            contact_n=out[2].reshape(shape),
            capillary_n=out[4].reshape(shape),
            electrostatic_n=out[6].reshape(shape),
        )

    def meniscus_next(self, gap: Any, meniscus: Any) -> bool | np.ndarray:
        """Meniscus state after the tip reached ``gap``: forms when gap <= a0 (contact),
        breaks when gap > rupture_gap_m, otherwise unchanged.

        Parameters
        ----------
        gap : float or ndarray
            Gap D (m), finite.
        meniscus : bool or ndarray of bool
            Current state; broadcast with ``gap``.

        Returns
        -------
        bool or ndarray of bool
        """
        gf, mf, shape = self._inputs(gap, meniscus, "meniscus_next", force_law=False)
        if not shape:
            return bool(meniscus_kernel(float(gf[0]), bool(mf[0]), self._p))
        out = np.empty(gf.shape[0], dtype=np.bool_)
        _meniscus_loop(gf, mf, self._p, out)
        return out.reshape(shape)

    def packed(self) -> np.ndarray:
        """Parameter vector for :func:`force_kernel` (float64, shape (PACKED_SIZE,)); a copy."""
        return self._p.copy()

    # -- structure -------------------------------------------------------------------------

    @property
    def jkr_handover_gap_m(self) -> float:
        """Gap D_x (m) where the JKR branch hands over to the vdW law (a0 for dmt and lj)."""
        return float(self._p[IDX_JKR_HANDOVER])

    def _default_bounds(self) -> tuple[float, float]:
        a0, R = self.params.interatomic_distance_m, self.params.tip_radius_m
        if self._p[IDX_CONTACT_MODEL] == CONTACT_LJ:
            return 0.5 * a0, 1e-6
        return a0 - 0.1 * R, 1e-6

    def _pieces(self, lo: float, hi: float) -> list[tuple[float, float]]:
        """Closed intervals on which every term is smooth (breakpoints 0, a0, D_x).

        Each piece ends one float below the next breakpoint: the law at a breakpoint b is the
        one of the piece that starts at b.
        """
        a0 = self.params.interatomic_distance_m
        br = sorted({b for b in (0.0, a0, self.jkr_handover_gap_m) if lo < b < hi})
        edges = [lo, *br]
        ends = [float(np.nextafter(b, -np.inf)) for b in br] + [hi]
        return list(zip(edges, ends, strict=True))

    def _bounds(self, gap_min_m: float | None, gap_max_m: float | None) -> tuple[float, float]:
        lo_d, hi_d = self._default_bounds()
        lo = lo_d if gap_min_m is None else gap_min_m
        hi = hi_d if gap_max_m is None else gap_max_m
        for name, v in (("gap_min_m", lo), ("gap_max_m", hi)):
            if not (isinstance(v, int | float) and math.isfinite(v)):
                raise NanoctlValueError(f"TipSample: {name} = {v!r}: expected a finite gap in m")
        if not lo < hi:
            raise NanoctlValueError(
                f"TipSample: gap_min_m = {lo!r}, gap_max_m = {hi!r}: expected gap_min_m < gap_max_m"
            )
        if self._p[IDX_CONTACT_MODEL] == CONTACT_LJ and lo <= 0.0:
            raise NanoctlValueError(
                f"TipSample: gap_min_m = {lo!r}: the Lennard-Jones law needs gaps > 0 m"
            )
        return float(lo), float(hi)

    def fold_gaps(
        self,
        spring_constant: float,
        meniscus: bool,
        gap_min_m: float | None = None,
        gap_max_m: float | None = None,
    ) -> tuple[float, ...]:
        """Every gap where ``k - dF/dD`` changes sign (stable <-> unstable), ascending.

        Parameters
        ----------
        spring_constant : float
            Lever stiffness k (N/m), non-negative.
        meniscus : bool
            Meniscus state (held fixed).
        gap_min_m, gap_max_m : float, optional
            Search range (m). Defaults: ``a0 - 0.1 R`` (deep indentation; ``a0 / 2`` for
            Lennard-Jones) to 1 um.

        Returns
        -------
        tuple of float
            Fold gaps (m), each located by ``brentq`` to 1e-18 m + 4 eps relative (well
            inside 1e-15 m). A fold at a kink of the law (e.g. D = a0 when the stiffness jumps
            across k) is returned at the kink.

        Notes
        -----
        Why no fold is missed: on each piece between the breakpoints 0, a0 and D_x the
        stiffness splits as ``S = S_inc + S_dec`` with ``S_inc`` (the contact term: DMT
        ``-2 E* sqrt(R) (a0-D)^(1/2)``, the JKR stable branch, the LJ repulsion ``-c / D^9``)
        non-decreasing in D and ``S_dec`` (vdW ``H R / (3 D^3)`` or 0, capillary
        ``F0 / (d (1 + D/d)^2)`` or 0, electrostatic sphere and cone, or 0 in contact)
        non-increasing. ``k - S`` on a cell is then bounded by its end values, so cells are
        discarded only when provably free of roots; where one part is constant ``k - S`` is
        monotone and holds at most one root; the rest is bisected to 1e-16 m. Free space
        (DMT, JKR beyond D_x) has no increasing part: ``k - S`` is increasing there and holds
        one fold at most. Sign changes across a breakpoint are folds at the breakpoint.
        """
        if not (
            isinstance(spring_constant, int | float)
            and math.isfinite(spring_constant)
            and spring_constant >= 0
        ):
            raise NanoctlValueError(
                f"TipSample.fold_gaps: spring_constant = "
                f"{spring_constant!r}: expected a non-negative stiffness "
                "in N/m"
            )
        men = _scalar_meniscus(meniscus, "fold_gaps")
        k = float(spring_constant)
        lo, hi = self._bounds(gap_min_m, gap_max_m)
        key = ("fold", k, men, lo, hi)
        if key in self._found:
            return self._found[key]
        p = self._p

        def parts(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            out = np.empty((8, x.shape[0]))
            _terms_loop(x, np.full(x.shape[0], men), p, out)
            return k - (out[1] + out[5] + out[7]), -out[3]

        def g(x: float) -> float:
            return k - force_kernel(x, men, p)[1]

        split = (_SPLIT_FOLD, k, men, p)
        found = tuple(r for r, _ in self._roots(parts, g, self._pieces(lo, hi), split))
        self._found[key] = found
        return found

    @staticmethod
    def _roots(
        parts: Any,
        g: Any,
        pieces: list[tuple[float, float]],
        split: tuple[int, float, bool, np.ndarray] | None = None,
    ) -> list[tuple[float, bool]]:
        """Sign changes of g on the pieces and across their joints: (root, g > 0 below)."""
        cells = _bracket_sign_changes(parts, pieces, w_min=1e-16, split=split)
        for (_l0, r0), (l1, _r1) in itertools.pairwise(pieces):
            ga, gb = g(r0), g(l1)
            if (ga > 0.0) != (gb > 0.0):
                cells.append((r0, l1, ga, gb))
        roots = []
        for a, b, ga, gb in cells:
            if ga == 0.0:
                r = a
            elif gb == 0.0 or np.nextafter(a, np.inf) >= b:
                r = b
            else:
                r = brentq(g, a, b, xtol=1e-18, rtol=4 * np.finfo(float).eps)
            roots.append((float(r), bool(ga > 0.0)))
        return sorted(set(roots))

    def zero_load_gap(self, meniscus: bool = True) -> float:
        """The contact gap where F = 0 (m): the rest gap of an unloaded tip in contact.

        Searched between the deep-indentation bound and a0 (2 a0 for dmt and lj); with several
        zeros, the largest one where F goes from repulsive to attractive is returned.

        Parameters
        ----------
        meniscus : bool
            Meniscus state (default: present, as after contact).

        Raises
        ------
        NanoctlValueError
            No zero-load gap (e.g. contact repulsion disabled).
        """
        men = _scalar_meniscus(meniscus, "zero_load_gap")
        if ("zero", men) in self._found:
            return self._found[("zero", men)]
        a0 = self.params.interatomic_distance_m
        lo, _ = self._default_bounds()
        hi = a0 if self._p[IDX_CONTACT_MODEL] == CONTACT_JKR else 2.0 * a0
        p = self._p

        # On [lo, hi] the contact force is non-increasing in D and every other term
        # non-decreasing (constant adhesion in contact, capillary and electrostatic clamps).
        def parts(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            out = np.empty((8, x.shape[0]))
            _terms_loop(x, np.full(x.shape[0], men), p, out)
            return out[0] + out[4] + out[6], out[2]

        def g(x: float) -> float:
            return force_kernel(x, men, p)[0]

        split = (_SPLIT_ZERO, 0.0, men, p)
        roots = [r for r, above in self._roots(parts, g, [(lo, hi)], split) if above]
        if not roots:
            raise NanoctlValueError(
                f"TipSample.zero_load_gap: no zero-load gap (repulsive-to-attractive zero of F) in "
                f"[{lo:.3e}, {hi:.3e}] m (meniscus={men}); expected contact repulsion "
                "(contact_enabled = true)"
            )
        self._found[("zero", men)] = roots[-1]
        return roots[-1]
