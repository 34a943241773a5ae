"""Tests of the speed machinery of the analysis package, which must not change any result:
the compiled state-balancing sweep against the interpreted numpy algorithm it replaced (bit
for bit), and the byte-keyed memo (a hit returns exactly the fresh value, read-only; the
memory layout is part of the key)."""

import numpy as np
import pytest

from nanoctl.analysis import _memo, disk_margin, margins, scaling
from nanoctl.analysis.lti import matrices
from nanoctl.analysis.scaling import _balance, _pow2_step

from ._systems import cantilever


def _state_sweep_numpy(K, t, n):
    """The interpreted sweep the compiled one replaced (nanoctl before 2026-12-14): the
    reference. Same contract: K and t updated in place, returns whether anything changed."""
    changed = False
    for i in range(n):
        c = float(np.sqrt(K[:, i].sum()))
        r = float(np.sqrt(K[i, :].sum()))
        if c == 0.0 or r == 0.0:
            continue
        f = _pow2_step(c, r)
        if f != 1.0 and c * f + r / f < 0.95 * (c + r):
            K[:, i] *= f * f
            K[i, :] /= f * f
            t[i] *= f
            changed = True
    return changed


def _balance_reference(A, B, C, io, balance_states=True, sweeps=30):
    """The interpreted balancing the compiled sweeps replaced (state sweep before
    2026-12-14, input/output step before 2026-12-19): the reference, same contract as
    ``scaling._balance``."""
    pow2 = scaling._pow2
    n, m, p = A.shape[0], B.shape[1], C.shape[0]
    t, su, sy = np.ones(n), np.ones(m), np.ones(p)
    K = np.zeros((n + p, n + m))
    K[:n, :n] = A**2
    np.fill_diagonal(K[:n, :n], 0.0)
    K[:n, n:] = B**2
    K[n:, :n] = C**2
    for _ in range(sweeps):
        changed = _state_sweep_numpy(K, t, n) if (balance_states and n) else False
        if io != "none" and n:
            bc = np.sqrt(K[:n, n:].sum(axis=0))
            cr = np.sqrt(K[n:, :n].sum(axis=1))
            gu, gy = np.ones(m), np.ones(p)
            if io == "diagonal":
                gu[bc > 0] = pow2(1.0 / bc[bc > 0])
                gy[cr > 0] = pow2(cr[cr > 0])
            else:
                if np.any(bc > 0):
                    gu[:] = pow2(np.exp(-np.mean(np.log(bc[bc > 0]))))
                if np.any(cr > 0):
                    gy[:] = pow2(np.exp(np.mean(np.log(cr[cr > 0]))))
            if np.any(gu != 1.0) or np.any(gy != 1.0):
                K[:n, n:] *= gu[None, :] ** 2
                K[n:, :n] /= gy[:, None] ** 2
                su, sy = su * gu, sy * gy
                changed = True
        if not changed:
            break
    if n and balance_states and io != "none":
        g = float(pow2(np.exp(np.mean(np.log(t)))))
        t, su, sy = t / g, su / g, sy / g
    return t, su, sy


def test_compiled_balance_equals_the_numpy_algorithm_bit_for_bit():
    # badly scaled random systems (entries over 16 decades, 30 % zeros), sizes across numpy's
    # pairwise-summation regimes (< 8 terms, unrolled by 8, > 128 terms halved)
    rng = np.random.default_rng(7)
    sizes = [*rng.integers(1, 20, 150), 70, 140]
    for n in sizes:
        m, p = rng.integers(1, 12, 2)
        M = rng.standard_normal((n + p, n + m)) * 10.0 ** rng.uniform(-8, 8, (n + p, n + m))
        M[rng.random(M.shape) < 0.3] = 0.0
        A, B, C = M[:n, :n], M[:n, n:], M[n:, :n]
        for io in ("none", "scalar", "diagonal"):
            for states in (True, False):
                got = _balance(A, B, C, io, balance_states=states)
                ref = _balance_reference(A, B, C, io, balance_states=states)
                for g, r in zip(got, ref, strict=True):
                    assert np.array_equal(g, r), (n, m, p, io, states)


def test_compiled_balance_on_the_si_cantilever():
    R = matrices(cantilever("velocity"))
    for io in ("none", "scalar"):
        got = _balance(R.A / 2.0**17, R.B / 2.0**17, R.C, io)
        ref = _balance_reference(R.A / 2.0**17, R.B / 2.0**17, R.C, io)
        assert all(np.array_equal(g, r) for g, r in zip(got, ref, strict=True))
        assert np.ptp(np.log2(got[0])) > 10  # it did balance: the scalings span decades


def test_memo_hit_is_the_fresh_value_and_read_only():
    A = np.random.default_rng(1).standard_normal((6, 6))
    _memo.clear()
    first = _memo.eigvals(A)
    again = _memo.eigvals(A.copy())  # equal bytes: a hit
    assert again is first
    assert np.array_equal(first, np.linalg.eigvals(A))
    with pytest.raises(ValueError):
        first[0] = 0.0
    B = A.copy()
    B[0, 0] = np.nextafter(B[0, 0], np.inf)  # one ulp: another entry
    assert _memo.eigvals(B) is not first


def test_memo_keys_the_memory_layout():
    A = np.random.default_rng(2).standard_normal((5, 5))
    calls = []

    def compute():
        calls.append(1)
        return np.zeros(1)

    _memo.clear()
    _memo.memo("t", (A,), compute)
    _memo.memo("t", (np.asfortranarray(A),), compute)  # same bytes, other layout
    _memo.memo("t", (A.copy(),), compute)  # same bytes and layout: a hit
    assert len(calls) == 2


def test_memo_is_bounded():
    _memo.clear()
    for k in range(_memo.MEMO_SIZE + 10):
        _memo.memo("bound", (k,), lambda k=k: k)
    assert len(_memo._CACHE) == _memo.MEMO_SIZE


def test_results_do_not_depend_on_the_memo_state():
    # margins and disk margin of a loop, from a cold memo and from a warm one (the stability
    # margin's S = 1/(1+L) and the disk margin's S - 1/2 share their normalisation)
    import control

    L = control.ss(cantilever("displacement")) * 0.05
    _memo.clear()
    cold = (margins(L).to_dict(), disk_margin(L).to_dict())
    warm = (margins(L).to_dict(), disk_margin(L).to_dict())
    _memo.clear()
    d_first = disk_margin(L).to_dict()
    assert cold == warm
    assert d_first == cold[1]
