"""Private: the minimum over frequency of the smallest eigenvalue of the Hermitian part
He G(j w) = (G(j w) + G(j w)^H) / 2 of a square system, without a frequency grid.

Used for the frequency-domain input-feedforward passivity index and for the sampled-data
passivity bound. The level-set search of :mod:`nanoctl.analysis._levelset` is driven by
the Hamiltonian of the Popov function He G - c I (Qx = 0, Sx = C'/2, Rx = (D + D')/2 - c I).
"""

from __future__ import annotations

import numpy as np

from nanoctl.analysis import _scalar
from nanoctl.analysis._freqmap import continuous_view
from nanoctl.analysis._levelset import (
    candidate_frequencies,
    level_crossings,
    maximize_over_frequency,
)
from nanoctl.analysis.lti import Realization, ResponseEvaluator

__all__ = ["min_hermitian_eigenvalue"]


def min_hermitian_eigenvalue(R: Realization) -> tuple[float, float]:
    """min over w of the smallest eigenvalue of He G(j w) (unit circle for discrete R) and a
    frequency, in the units of R's time (rad/s), where it is attained. R must have no pole
    on the imaginary axis (unit circle)."""
    view = continuous_view(R, io="none")
    Rc = view.R
    A, B, C, D = Rc.A, Rc.B, Rc.C, Rc.D
    m = B.shape[1]
    ev = ResponseEvaluator(A, B, C, D)
    Qx = np.zeros((A.shape[0], A.shape[0]))
    Sx = 0.5 * C.T

    local_max = None
    if m == 1:
        # SISO: He G = Re G (no eigensolver per point), and the peak's bounded polish
        # compiled (analysis._scalar; a linear solve per point instead of the modal sum)
        local_max = _scalar.local_max(_scalar.REAL, _scalar.siso(A, B, C, D, 1.0, None))

        def f(w: np.ndarray) -> np.ndarray:
            return -ev(1j * np.asarray(w, dtype=float))[:, 0, 0].real

    else:

        def f(w: np.ndarray) -> np.ndarray:
            G = ev(1j * np.asarray(w, dtype=float))
            H = 0.5 * (G + np.conj(np.swapaxes(G, 1, 2)))
            return -np.linalg.eigvalsh(H)[:, 0]

    def crossings(level: float) -> np.ndarray:
        Rx = 0.5 * (D + D.T) + level * np.eye(m)
        return level_crossings(A, B, Qx, Sx, Rx)

    f_inf = -float(np.linalg.eigvalsh(0.5 * (D + D.T))[0])
    value, w = maximize_over_frequency(
        f,
        crossings,
        candidate_frequencies(A),
        f_inf,
        rtol=1e-10,
        atol=1e-13,
        local_max=local_max,
    )
    return -value, float(view.to_rad_s(w))
