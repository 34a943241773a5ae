"""Plants and references shared by the synthesis tests."""

from __future__ import annotations

import json
from pathlib import Path

import control
import numpy as np

DATA = Path(__file__).parent / "data"


def slicot_example(name: str) -> tuple[control.StateSpace, int, int, dict]:
    """A SLICOT example plant (SB10HD or SB10DD) as (P, nmeas, ncon, entry); source in
    data/slicot_examples.json."""
    d = json.loads((DATA / "slicot_examples.json").read_text())[name]
    P = control.ss(np.array(d["A"]), np.array(d["B"]), np.array(d["C"]), np.array(d["D"]), d["dt"])
    return P, d["nmeas"], d["ncon"], d


def published_controller(entry: dict) -> control.StateSpace:
    c = entry["published_controller"]
    return control.ss(
        np.array(c["AK"]), np.array(c["BK"]), np.array(c["CK"]), np.array(c["DK"]), entry["dt"]
    )


def compleib(name: str) -> tuple[control.StateSpace, int, int]:
    """A COMPleib plant (shared benchmark data) partitioned as hinfsyn expects."""
    path = Path(__file__).resolve().parents[3] / "shared" / "benchmarks" / "compleib"
    if not path.exists():
        path = Path("/work/shared/benchmarks/compleib")
    p = json.loads((path / "problems.json").read_text())["problems"][name]
    nx, nw, nu, nz, ny = p["nx"], p["nw"], p["nu"], p["nz"], p["ny"]

    def m(k: str, r: int, c: int) -> np.ndarray:
        return np.array(p[k], dtype=float).reshape(r, c)

    P = control.ss(
        m("A", nx, nx),
        np.hstack([m("B1", nx, nw), m("B", nx, nu)]),
        np.vstack([m("C1", nz, nx), m("C", ny, nx)]),
        np.block([[m("D11", nz, nw), m("D12", nz, nu)], [m("D21", ny, nw), np.zeros((ny, nu))]]),
    )
    return P, ny, nu


def msd(k: float = 2.0, b: float = 0.1, m: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Mass-spring-damper (position, velocity), force input: (A, B)."""
    return np.array([[0.0, 1.0], [-k / m, -b / m]]), np.array([[0.0], [1.0 / m]])


def msd_generalised(noise: float = 0.1) -> control.StateSpace:
    """Mass-spring-damper with force disturbance f, sensor noise n, control force u;
    performance (position, u), measured position + noise."""
    A, B = msd()
    B1 = np.hstack([B, np.zeros((2, 1))])
    C1 = np.array([[1.0, 0.0], [0.0, 0.0]])
    D12 = np.array([[0.0], [1.0]])
    C2 = np.array([[1.0, 0.0]])
    D21 = np.array([[0.0, noise]])
    return control.ss(
        A,
        np.hstack([B1, B]),
        np.vstack([C1, C2]),
        np.block([[np.zeros((2, 2)), D12], [D21, np.zeros((1, 1))]]),
        inputs=["f", "n", "u"],
        outputs=["z_pos", "z_u", "y"],
    )


def bilinear_to_continuous(P: control.StateSpace) -> control.StateSpace:
    """The continuous system with the same H-infinity norms under z = (1 + s) / (1 - s)
    (unit circle onto the imaginary axis); an independent route for discrete designs."""
    A, B, C, D = (np.asarray(M, float) for M in (P.A, P.B, P.C, P.D))
    F = np.linalg.inv(A + np.eye(A.shape[0]))
    return control.ss(
        F @ (A - np.eye(A.shape[0])), np.sqrt(2) * F @ B, np.sqrt(2) * C @ F, D - C @ F @ B
    )


def closed_loop(P: control.StateSpace, K: control.StateSpace, nmeas: int, ncon: int):
    """Closed loop by python-control's lft (positive feedback), independent of nanoctl's.
    python-control refuses a high-gain controller (|Dk| ~ 1e11, COMPleib PAS) as "not
    well-posed to working precision" even when D22 = 0, where the interconnection needs no
    inversion; then the textbook formulas for D22 = 0 are used."""
    try:
        return P.lft(K, ncon, nmeas)
    except ValueError:
        A, B, C, D = (np.asarray(M, float) for M in (P.A, P.B, P.C, P.D))
        nw, nz = B.shape[1] - ncon, C.shape[0] - nmeas
        if np.any(D[nz:, nw:]):
            raise
        B1, B2, C1, C2 = B[:, :nw], B[:, nw:], C[:nz], C[nz:]
        D11, D12, D21 = D[:nz, :nw], D[:nz, nw:], D[nz:, :nw]
        Ak, Bk, Ck, Dk = (np.asarray(M, float) for M in (K.A, K.B, K.C, K.D))
        Acl = np.block([[A + B2 @ Dk @ C2, B2 @ Ck], [Bk @ C2, Ak]])
        Bcl = np.vstack([B1 + B2 @ Dk @ D21, Bk @ D21])
        Ccl = np.hstack([C1 + D12 @ Dk @ C2, D12 @ Ck])
        return control.ss(Acl, Bcl, Ccl, D11 + D12 @ Dk @ D21, P.dt)


def is_stable(A: np.ndarray, dt: float | None) -> bool:
    lam = np.linalg.eigvals(A)
    return bool(np.all(lam.real < 0)) if not dt else bool(np.all(np.abs(lam) < 1))
