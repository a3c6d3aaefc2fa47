"""Compiled (numba) hot path of :class:`exotraj.control.fast.FastMPC`.

The same two algorithms as the class documents (the exact-gradient Newton on the condensed
problem, the active-set Newton on the bounds), written as loops on preallocated arrays and
compiled once (``cache=True``: later processes load the machine code from ``__pycache__``).
Compiled, a bound-active solve costs about as much as an unconstrained one in interpreted
numpy did: the active-set passes are small dense Cholesky solves that no longer pay a Python
call per operation.

The active-set kernel runs in slices of at most ``max_passes`` inner passes and keeps all its
state in the arrays it is given (iterate, sets, counters), so the caller can check a wall-clock
budget between slices and resume exactly where it stopped (the result does not depend on the
slicing).

Row-vector conventions as in ``fast.py``: vectors are time-major and interleave the joints.
"""

from __future__ import annotations

import numpy as np
from numba import njit

#: status codes of :func:`active_set_slice`
DONE, MORE, FAILED = 0, 1, 2


@njit(cache=True)
def _linearise(z, M, drow, gRR, gPyN, n2):
    """``[y, r_lin, g_lin] = z @ M + drow``, ``sin y``, ``cos y`` and the exact gradient at ``z``
    (shared by the Newton pass and the active-set linearisation)."""
    Ab = z @ M + drow
    Y = Ab[:n2]
    sv = np.sin(Y)
    cv = np.cos(Y)
    RGb = sv @ gRR + Ab[n2:3 * n2]
    grad = (cv * RGb[:n2]) @ gPyN + RGb[n2:]
    return Ab, sv, cv, grad


@njit(cache=True)
def newton(zv, M3, drow3, Hinv, gRR, gPyN, tol2, max_iter, n2):
    """Unconstrained Newton iterations on ``zv`` (updated in place); returns (iterations, converged, sv).

    ``[y, r_lin, g_lin] = zv @ M3 + drow3``; ``r = r_lin + g Rb2 sin y``;
    ``grad = g_lin + g J0' Rb2 sin y + Phi_y' (g cos y * r)``; ``step = grad @ Hinv``.
    ``sv`` is ``sin y`` at the last evaluated iterate (the caller's torque uses it).
    """
    sv = np.empty(n2)
    it = 0
    converged = False
    for it in range(1, max_iter + 1):
        Ab, sv, cv, grad = _linearise(zv, M3, drow3, gRR, gPyN, n2)
        step = grad @ Hinv
        zv -= step
        if step @ step < tol2:
            converged = True
            break
    return it, converged, sv


@njit(cache=True)
def newton_feasible(zv, sv, J0k, damped, cu, gravity, Sk, sfree, lo, hi, u_out):
    """Torque at ``zv`` (to first order from the last evaluated ``sin y``) into ``u_out``; True when it
    and the scaled bounded states lie within their bounds."""
    if damped:
        u = zv @ J0k
    else:
        u = zv.copy()
    u += cu
    u += gravity * sv
    u_out[:] = u
    if u.max() > hi or u.min() < lo:
        return False
    st = zv @ Sk + sfree
    return st.max() <= 1.0 and st.min() >= -1.0


@njit(cache=True)
def _chol_solve(K, b):
    """Solve ``K x = b`` (K SPD, overwritten by its Cholesky factor); (x, ok)."""
    n = K.shape[0]
    for j in range(n):
        s = K[j, j]
        for k in range(j):
            s -= K[j, k] * K[j, k]
        if not s > 0.0:
            return b, False
        d = np.sqrt(s)
        K[j, j] = d
        for i in range(j + 1, n):
            s = K[i, j]
            for k in range(j):
                s -= K[i, k] * K[j, k]
            K[i, j] = s / d
    x = b.copy()
    for i in range(n):
        s = x[i]
        for k in range(i):
            s -= K[i, k] * x[k]
        x[i] = s / K[i, i]
    for i in range(n - 1, -1, -1):
        s = x[i]
        for k in range(i + 1, n):
            s -= K[k, i] * x[k]
        x[i] = s / K[i, i]
    return x, True


@njit(cache=True)
def active_set_slice(z, sg, op, ist, zbest, u_out, max_passes,
                     MS, drowS, Hinv, gRR, gPyN, J0k, damped, gravity, cu, C, Jeye, gPyNk,
                     price, kap2, cen, hw, hw_eps, dreg, dsoft, dprice, sym, l1_only,
                     lo, hi, tol2, max_iter, max_changes, n2, k3):
    """Up to ``max_passes`` inner passes of the active-set Newton (see ``FastMPC._active_set``).

    State, updated in place: ``z`` (the outer iterate), ``sg`` (+1 / -1 held at the upper / lower
    bound, 0 free), ``op`` (slack open), ``ist = [outer iterations done, inner passes in all,
    inner passes of the current outer iteration, settled outer steps]``. ``zbest`` receives each settled outer step's iterate (the best
    iterate of this solve so far, for a give-up). On DONE, ``z`` is the solution and ``u_out`` its
    torques (first order, clipped). Returns DONE, MORE (slice used up; call again) or FAILED (the
    sets did not settle, dependent held rows, the work budget spent, or an L1-only open slack).
    """
    nc = C.shape[0]
    outf = np.zeros(nc, dtype=np.bool_)
    passes = 0
    while ist[0] < max_iter:
        # linearise at z: exact gradient, exact torque Jacobian, constraint values
        Ab, sv, cv, grad = _linearise(z, MS, drowS, gRR, gPyN, n2)
        for i in range(n2):  # exact torque Jacobian at the iterate: J0 + g diag(cos y) Phi_y
            ci = cv[i]
            for j in range(n2):
                C[i, j] = ci * gPyNk[i, j] + Jeye[i, j]
        Hg = Hinv @ grad
        cvec = np.empty(nc)
        if damped:
            zu = z @ J0k
        else:
            zu = z
        for i in range(n2):
            cvec[i] = gravity * sv[i] + cu[i] + zu[i]
        cvec[n2:] = Ab[k3:]
        c0 = cvec - C @ Hg
        settled = False
        na = 0
        dzA = np.zeros(n2)
        cl = c0
        while ist[2] < max_iter:  # inner passes of this outer iteration (kept across slices)
            if passes >= max_passes:
                return MORE
            passes += 1
            ist[1] += 1
            ist[2] += 1
            if ist[1] > max_changes:
                return FAILED
            idx = np.nonzero(sg)[0]
            na = len(idx)
            wrong = False
            slamA = np.empty(na)
            if na:
                CA = C[idx]
                CHA = CA @ Hinv
                K = CHA @ CA.T
                rhs = np.empty(na)
                for a in range(na):
                    r = idx[a]
                    K[a, a] += dreg[r] + dsoft[r] * op[r]
                    bnd = cen[r] + sg[r] * hw[r] - dprice[r] * (sg[r] * op[r])
                    rhs[a] = c0[r] - bnd
                lamA, ok = _chol_solve(K, rhs)
                if not ok:
                    return FAILED  # dependent active rows
                dzA = lamA @ CHA
                cl = c0 - C @ dzA
                for a in range(na):
                    r = idx[a]
                    s = sg[r] * lamA[a]
                    slamA[a] = s
                    if op[r]:
                        if s < price[r]:
                            wrong = True
                    elif s < 0.0 or s > price[r]:
                        wrong = True
            else:
                cl = c0
            viol = False
            for r in range(nc):  # free rows violated beyond the tolerance (before any transition)
                d = cl[r] if sym else cl[r] - cen[r]
                outf[r] = sg[r] == 0.0 and abs(d) > hw_eps[r]
                if outf[r]:
                    viol = True
            if not (wrong or viol):
                settled = True
                break
            # transitions: first open the slacks whose multiplier passed the price
            opened = False
            for a in range(na):
                r = idx[a]
                if not op[r] and slamA[a] > price[r]:
                    op[r] = True
                    opened = True
            if opened:
                continue
            # wrong-signed held rows leave, open slacks whose multiplier fell below the price close
            for a in range(na):
                r = idx[a]
                if not op[r] and slamA[a] < 0.0:
                    sg[r] = 0.0
                elif op[r] and not slamA[a] > price[r]:
                    op[r] = False
            # violated free rows join (a far-violated soft row with its slack open)
            for r in range(nc):
                if outf[r]:
                    d = cl[r] - cen[r]
                    sg[r] = 1.0 if d > 0 else -1.0
                    if kap2[r] * (abs(d) - hw[r]) > price[r]:
                        op[r] = True
        if not settled:
            return FAILED  # the local QP's sets did not settle
        if l1_only:
            for r in range(nc):
                if op[r]:
                    return FAILED
        if na:
            dz = -(Hg + dzA)
        else:
            dz = -Hg
        ist[0] += 1
        ist[2] = 0
        if dz @ dz < tol2:
            z += dz
            for i in range(n2):
                v = cl[i]
                u_out[i] = lo if v < lo else (hi if v > hi else v)
            return DONE
        z += dz
        zbest[:] = z
        ist[3] += 1
    return FAILED
