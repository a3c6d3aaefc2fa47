"""The fast MPC solver for the 200 Hz loop (issue 4, part 3).

Same problem as :mod:`exotraj.control.problem` (and :mod:`exotraj.control.ipopt`), solved in the
condensed "net torque" variables ``z`` (``y = y_free + Phi_y z``, ``y' = v_free + Phi_v z``, both
joints at once as rows of (2, N) arrays, the same fixed matrices for both):

1. Unconstrained path (the usual case): minimise ``0.5 z'H_tr z + b'z + u(z)' Rbar u(z)`` with
   ``u(z) = z + C y'(z) + g sin(y(z)) + T_int``. Each iteration evaluates the EXACT gradient (the
   ``sin`` enters only through ``g cos(y) * ...`` terms, no matrix is built) and steps with a
   precomputed inverse Hessian ``(H_tr + 2 J'Rbar J)^{-1}``, ``J = I + C Phi_v + g c Phi_y``, taken
   from a table over ``c = cos(y_0)`` per joint. Because ``g dt^2/M`` is small the Hessian barely
   depends on the iterate, so this converges to the exact optimum (gradient zero) in a few steps
   from the warm start (the shifted previous solution); iteration stops when the largest step is
   below ``config.tol``.
2. If the converged torques or states leave their bounds, a Gauss-Newton SQP with DAQP on the
   condensed QP (torque hard bounds, state bounds soft with slacks, from the first state that
   depends on u) is run per joint until the step is below ``config.tol``; this path rebuilds the
   linearised matrices, and only runs while a bound is active.

Both paths converge to a KKT point of the same NLP as IPOPT (tested to <= 1e-3 N m).
"""

from __future__ import annotations

import math

import daqp
import numpy as np

from exotraj.control.problem import ANGLE_BOUNDED_FROM, VELOCITY_BOUNDED_FROM, MPCProblem

_INF = 1e30  # DAQP's infinity
_COS_GRID = 33  # table of precomputed inverse Hessians over (cos y0_l, cos y0_r) in [-1, 1]^2


def _kron(M: np.ndarray) -> np.ndarray:
    """Per-joint matrix acting on a time-major interleaved vector ``[x_0l, x_0r, x_1l, ...]``."""
    return np.kron(M, np.eye(2))


class FastMPC:
    """``solve(x0, reference) -> u`` (2, N); keeps the warm start between calls.

    Hot-path layout: all vectors are time-major and interleave the joints
    (``[z_0l, z_0r, z_1l, z_1r, ...]``), so the reference rows map on them without transposes;
    every matrix is a precomputed Kronecker ``M (x) I_2``. Per solve: one matmul builds all the
    data-dependent vectors from ``[x0, reference rows]`` (they are affine in it); per iteration:
    one matmul, one sin, one cos and a handful of vector operations.
    """

    def __init__(self, problem: MPCProblem) -> None:
        self.problem = problem
        c, cd, N = problem.config, problem.condensed, problem.N
        self.N = N
        self._c = c
        self._tol2 = c.tol**2
        self._lo, self._hi = c.torque_bounds
        self._ylo, self._yhi = c.angle_bounds
        self._vlo, self._vhi = c.velocity_bounds
        self._center_u = 0.5 * (self._lo + self._hi)
        self._half_u = 0.5 * (self._hi - self._lo)
        g = c.gravity
        PyN, PvN = cd.Phi_y[:N], cd.Phi_v[:N]
        Rb2 = 2.0 * cd.Rbar
        self._J0 = np.eye(N) + c.damping * PvN
        # bounded states, scaled so that each bound is [-1, 1]
        Sy, Sv = cd.Phi_y[ANGLE_BOUNDED_FROM:], cd.Phi_v[VELOCITY_BOUNDED_FROM:]
        ycen, yhalf = 0.5 * (self._ylo + self._yhi), 0.5 * (self._yhi - self._ylo)
        vcen, vhalf = 0.5 * (self._vlo + self._vhi), 0.5 * (self._vhi - self._vlo)
        Sscaled = np.vstack([Sy / yhalf, Sv / vhalf])
        self._ycen, self._yhalf, self._vcen, self._vhalf = ycen, yhalf, vcen, vhalf
        # u = J0 z + cu + g sin(y), so r = Rb2 u and the exact gradient is
        # grad = H_tr z + b + J0' r + Phi_y' (g cos(y) * r)
        H_JR = cd.H_tr + self._J0.T @ Rb2 @ self._J0
        blocks = [PyN, Rb2 @ self._J0, H_JR, Sscaled]
        self._sizes = np.cumsum([2 * b.shape[0] for b in blocks])
        self._Mbig = np.ascontiguousarray(np.hstack([_kron(b.T) for b in blocks]))
        # row-vector convention (x @ K(M.T) = M x): s @ gRR = [g Rb2 sin y, g J0' Rb2 sin y]
        self._gRR = np.ascontiguousarray(np.hstack([_kron((g * Rb2).T), _kron((g * self._J0.T @ Rb2).T)]))
        self._gPyN = _kron((g * PyN.T).T)
        self._damped = bool(c.damping)
        self._C = c.damping
        self._J0k = _kron(self._J0.T)
        self._Jeye = _kron(self._J0)  # column convention, for the active-set Jacobian
        self._PyNk = _kron(PyN)
        # constraint rows of the active-set path: [torques (2N); scaled bounded states]
        nst = 2 * Sscaled.shape[0]
        self._clo = np.r_[np.full(2 * N, self._lo), -np.ones(nst)]
        self._chi = np.r_[np.full(2 * N, self._hi), np.ones(nst)]
        self._Cbuf = np.vstack([np.zeros((2 * N, 2 * N)), _kron(Sscaled)])
        # multiplier of a scaled state row above which the soft bound's slack opens
        self._slack_price = np.r_[np.full(2 * Sy.shape[0], c.slack_linear * yhalf),
                                  np.full(2 * Sv.shape[0], c.slack_linear * vhalf)]
        # data-dependent vectors, affine in [x0, reference rows 0..N]: build by probing
        nin = 4 + 4 * (N + 1)
        f0 = self._setup_slow(np.zeros(nin))
        cols = [self._setup_slow(e) - f0 for e in np.eye(nin)]
        self._setup_M = np.ascontiguousarray(np.array(cols))
        self._setup_c = f0
        grid = np.linspace(-1.0, 1.0, _COS_GRID)
        Hinv = []
        for cg in grid:
            J = self._J0 + g * cg * PyN
            Hinv.append(np.linalg.inv(cd.H_tr + J.T @ Rb2 @ J))
        table = np.zeros((_COS_GRID, _COS_GRID, 2 * N, 2 * N))
        el, er = np.diag([1.0, 0.0]), np.diag([0.0, 1.0])
        for i in range(_COS_GRID):
            for j in range(_COS_GRID):
                table[i, j] = np.kron(Hinv[i], el) + np.kron(Hinv[j], er)
        self._Htab = table
        self._grid_scale = (_COS_GRID - 1) / 2.0
        self.reset()
        # the last solve's counts, for benchmarks and tests
        self.last_iterations = 0
        self.last_used_qp = False  # True when a bound was active (active-set or QP path)
        self.last_active = 0
        self.last_path = ""

    def _setup_slow(self, xin: np.ndarray) -> np.ndarray:
        """The per-solve vectors from ``[x0, reference rows 0..N]``, clearly (used to build the map once).

        ``[y_free(0..N-1), Rb2 cu, b + J0' Rb2 cu, cu, scaled free bounded states]``, interleaved.
        """
        p, cd, N = self.problem, self.problem.condensed, self.N
        x0, ref = xin[:4], xin[4:].reshape(N + 1, 4)
        yf, vf = p.free_response(x0)
        b = (yf - ref[:, :2].T) @ cd.Gy.T + (vf - ref[:, 2:].T) @ cd.Gv.T
        cu = p.interaction_torque(ref) + self._C * vf[:, :N]
        Rb2 = 2.0 * cd.Rbar
        bR = b + cu @ Rb2 @ self._J0  # row form of J0' Rb2 cu
        cuR = cu @ Rb2
        sy = (yf[:, ANGLE_BOUNDED_FROM:] - self._ycen) / self._yhalf
        sv = (vf[:, VELOCITY_BOUNDED_FROM:] - self._vcen) / self._vhalf
        il = lambda a: a.T.ravel()  # (2, n) -> time-major interleaved
        return np.r_[il(yf[:, :N]), il(cuR), il(bR), il(cu), il(sy), il(sv)]

    def reset(self) -> None:
        self._z = np.zeros(2 * self.N)

    def solve(self, x0: np.ndarray, reference: np.ndarray) -> np.ndarray:
        N = self.N
        n2 = 2 * N
        S = np.concatenate((x0, reference[: N + 1].ravel())) @ self._setup_M
        S += self._setup_c
        yfh, cRB, cu = S[:n2], S[n2 : 3 * n2], S[3 * n2 : 4 * n2]  # cRB = [Rb2 cu, b + J0'Rb2 cu]
        sfree = S[4 * n2 :]
        gs = self._grid_scale
        Hinv = self._Htab[int((math.cos(x0[0]) + 1.0) * gs + 0.5), int((math.cos(x0[1]) + 1.0) * gs + 0.5)]
        k1, k2, k3 = self._sizes[0], self._sizes[1], self._sizes[2]
        Mbig, gRR, gPyN = self._Mbig, self._gRR, self._gPyN
        z = self._z
        tol2 = self._tol2
        converged = False
        for it in range(1, self._c.max_iter + 1):
            A = z @ Mbig
            Y = yfh + A[:k1]
            s = np.sin(Y)
            # [r, grad - Phi_y' (g cos(y) r)] with r = Rb2 u, in one matmul and two adds
            RG = A[k1:k3] + cRB + s @ gRR
            grad = RG[n2:] + (np.cos(Y) * RG[:n2]) @ gPyN
            step = grad @ Hinv
            z = z - step
            if step @ step < tol2:
                converged = True
                break
        self.last_iterations = it
        # torque at the last evaluated iterate, moved to-first-order to the final one (J ~ J0)
        if self._damped:
            u = z @ self._J0k + cu + self._c.gravity * s
        else:
            u = z + cu + self._c.gravity * s
        st = sfree + A[k3:]
        if converged and np.abs(u - self._center_u).max() <= self._half_u and np.abs(st).max() <= 1.0:
            self.last_used_qp = False
            self.last_active = 0
            self.last_path = "newton"
            self._z = np.concatenate((z[2:], z[-2:]))  # warm start: the shifted solution
            return u.reshape(N, 2).T
        self.last_used_qp = True
        res = self._box_newton(z, yfh, cRB, cu, sfree, Hinv)
        if res is not None:
            self.last_path = "active-set"
            z, u = res
            self._z = np.concatenate((z[2:], z[-2:]))
            return u.reshape(N, 2).T
        # a state bound is active (or the active-set iteration failed): the general QP path
        self.last_path = "qp"
        zj = self._sqp(z.reshape(N, 2).T, x0, reference)
        z = zj.T.ravel()
        u = self.problem.torque_from_net(zj, x0, reference)
        np.clip(u, self._lo, self._hi, out=u)  # remove linearisation residue (<= tol)
        self._z = np.concatenate((z[2:], z[-2:]))
        return u

    # --- a bound active: primal-dual active-set Newton, both joints at once -----------------
    def _box_newton(self, z, yfh, cRB, cu, sfree, Hinv):
        """Active-set iteration for the bounds: torques hard, bounded states held at their bound.

        Constraint rows ``c(z) = [u(z); scaled bounded states]`` with Jacobian
        ``[J; S]``, ``J = I + g diag(cos y) Phi_y`` exact at the iterate (S is fixed). Each
        iteration takes the equality-constrained Newton step with the active rows held at their
        bounds, ``dz = -Hinv (grad + C_A' lam)``, ``(C_A Hinv C_A') lam = -(b_A + C_A Hinv grad)``;
        rows whose multiplier has the wrong sign leave the set, violated ones join. A soft state
        bound held with a multiplier below its linear slack price is exactly the soft problem's
        solution (zero slack); above that price the slack would open, which this path leaves to
        the QP (returns None), as it does when it does not settle.
        """
        n2 = 2 * self.N
        c, g = self._c, self._c.gravity
        k1, k3 = self._sizes[0], self._sizes[2]
        lo, hi = self._clo, self._chi
        nc = len(lo)
        up = np.zeros(nc, dtype=bool)
        low = np.zeros(nc, dtype=bool)
        lam = np.zeros(nc)
        C = self._Cbuf
        for it in range(c.max_iter):
            A = z @ self._Mbig
            Y = yfh + A[:k1]
            s = np.sin(Y)
            cosY = np.cos(Y)
            RG = A[k1:k3] + cRB + s @ self._gRR
            grad = RG[n2:] + (cosY * RG[:n2]) @ self._gPyN
            cv = np.concatenate(((z @ self._J0k if self._damped else z) + cu + g * s, sfree + A[k3:]))
            new_up = (up & (lam >= 0)) | (cv > hi)
            new_low = (low & (lam <= 0)) | (cv < lo)
            changed = it == 0 or (new_up != up).any() or (new_low != low).any()
            up, low = new_up, new_low
            act = up | low
            Hg = Hinv @ grad
            lam = np.zeros(nc)
            if act.any():
                idx = np.flatnonzero(act)
                C[:n2] = self._Jeye + (g * cosY)[:, None] * self._PyNk  # exact torque Jacobian
                CA = C[idx]
                HC = Hinv @ CA.T
                bA = np.where(up[idx], hi[idx], lo[idx]) - cv[idx]
                try:
                    lamA = np.linalg.solve(CA @ HC, -(bA + CA @ Hg))
                except np.linalg.LinAlgError:  # dependent active rows: leave it to the QP
                    return None
                dz = -(Hg + HC @ lamA)
                lam[idx] = lamA
            else:
                dz = -Hg
            z = z + dz
            if not changed and dz @ dz < self._tol2 and (lam[up] >= 0).all() and (lam[low] <= 0).all():
                if (np.abs(lam[n2:]) > self._slack_price).any():
                    return None  # a slack would open: the QP path handles it
                u = (z @ self._J0k if self._damped else z) + cu + g * np.sin(yfh + z @ self._Mbig[:, :k1])
                if u.max() > self._hi + 1e-6 or u.min() < self._lo - 1e-6:
                    continue
                self.last_iterations += it + 1
                self.last_active = int(act.sum())
                np.clip(u, self._lo, self._hi, out=u)  # linearisation residue of the held bounds (<= tol)
                return z, u
        return None

    # --- bounds active: Gauss-Newton SQP with DAQP, per joint --------------------------------
    def _sqp(self, z: np.ndarray, x0: np.ndarray, reference: np.ndarray) -> np.ndarray:
        """Per joint: Gauss-Newton SQP on the condensed QP with slacks, solved by DAQP."""
        p, c, cd, N, g = self.problem, self._c, self.problem.condensed, self.N, self._c.gravity
        yf, vf = p.free_response(x0)
        yr, vr = reference[: N + 1, :2].T, reference[: N + 1, 2:].T
        b = (yf - yr) @ cd.Gy.T + (vf - vr) @ cd.Gv.T
        cu = p.interaction_torque(reference) + self._C * vf[:, :N]
        Rb2 = 2.0 * cd.Rbar
        PyN = cd.Phi_y[:N]
        nsv, nsy = N + 1 - VELOCITY_BOUNDED_FROM, N + 1 - ANGLE_BOUNDED_FROM
        ns = nsv + nsy
        nx = N + ns
        Pv = cd.Phi_v[VELOCITY_BOUNDED_FROM:]
        Py = cd.Phi_y[ANGLE_BOUNDED_FROM:]
        A = np.zeros((N + 2 * ns, nx))
        # state rows: [Phi, +I] (lower bound with slack) and [Phi, -I] (upper bound with slack)
        A[N : N + nsv, :N] = Pv
        A[N : N + nsv, N : N + nsv] = np.eye(nsv)
        A[N + nsv : N + 2 * nsv, :N] = Pv
        A[N + nsv : N + 2 * nsv, N : N + nsv] = -np.eye(nsv)
        o = N + 2 * nsv
        A[o : o + nsy, :N] = Py
        A[o : o + nsy, N + nsv :] = np.eye(nsy)
        A[o + nsy :, :N] = Py
        A[o + nsy :, N + nsv :] = -np.eye(nsy)
        H = np.zeros((nx, nx))
        H[N:, N:] = 2.0 * c.slack_quadratic * np.eye(ns)
        f = np.zeros(nx)
        f[N:] = c.slack_linear
        bu_simple = np.full(nx, _INF)
        bl_simple = np.r_[np.full(N, -_INF), np.zeros(ns)]
        z = z.copy()
        for j in range(2):
            zj = z[j]
            for _ in range(c.max_iter):
                Yall = yf[j] + cd.Phi_y @ zj
                Vall = vf[j] + cd.Phi_v @ zj
                Yh = Yall[:N]
                u = zj + cu[j] + g * np.sin(Yh) + self._C * (Vall[:N] - vf[j, :N])
                J = self._J0 + (g * np.cos(Yh))[:, None] * PyN
                r = Rb2 @ u
                H[:N, :N] = cd.H_tr + J.T @ Rb2 @ J
                f[:N] = cd.H_tr @ zj + b[j] + J.T @ r
                A[:N, :N] = J
                Vb, Yb = Vall[VELOCITY_BOUNDED_FROM:], Yall[ANGLE_BOUNDED_FROM:]
                bupper = np.r_[bu_simple, self._hi - u,
                               np.full(nsv, _INF), self._vhi - Vb,
                               np.full(nsy, _INF), self._yhi - Yb]
                blower = np.r_[bl_simple, self._lo - u,
                               self._vlo - Vb, np.full(nsv, -_INF),
                               self._ylo - Yb, np.full(nsy, -_INF)]
                x, _, exitflag, _ = daqp.solve(H, f, A, bupper, blower)
                if exitflag < 0:
                    raise RuntimeError(f"DAQP failed on the MPC QP (exitflag {exitflag})")
                dz = np.asarray(x[:N])
                zj = zj + dz
                if np.abs(dz).max() < c.tol:
                    break
            z[j] = zj
        return z
