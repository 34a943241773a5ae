"""What the direct Clarabel compilations share (:mod:`nanoctl.analysis._kyp_conic`,
:mod:`nanoctl.synthesis._conic`): Clarabel's layout of a PSD-triangle cone and its statuses
under cvxpy's names, so that the status logic written for cvxpy applies unchanged."""

from __future__ import annotations

import functools

import numpy as np

__all__ = ["CVXPY_STATUS", "svec_layout"]

CVXPY_STATUS: dict[str, str] = {
    "Solved": "optimal",
    "AlmostSolved": "optimal_inaccurate",
    "PrimalInfeasible": "infeasible",
    "AlmostPrimalInfeasible": "infeasible_inaccurate",
    "DualInfeasible": "unbounded",
    "AlmostDualInfeasible": "unbounded_inaccurate",
    "MaxIterations": "user_limit",
    "MaxTime": "user_limit",
}
"""Clarabel's status -> cvxpy's status string (as cvxpy's CLARABEL interface maps them)."""


@functools.lru_cache(maxsize=64)
def svec_layout(m: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(i, j, scale)`` of the entries of an m x m PSD-triangle cone in Clarabel's order:
    the upper triangle i <= j column-major, (0,0), (0,1), (1,1), (0,2), ..., off-diagonal
    entries scaled by sqrt 2 (read-only arrays, cached)."""
    j = np.repeat(np.arange(m), np.arange(1, m + 1))
    i = np.arange(j.size) - j * (j + 1) // 2
    scale = np.where(i == j, 1.0, float(np.sqrt(2.0)))
    for a in (i, j, scale):
        a.setflags(write=False)
    return i, j, scale
