"""The multiple-shooting least squares of `furutagen.identify.fit` solved by Gauss–Newton.

The problem is the one `fit` hands IPOPT: unknowns ``w = (z, X_0 .. X_N)`` (scaled free
parameters, node states), weighted angle residuals ``r(w)`` at every sample, continuity gaps
``g_j = F_j(X_j, z) - X_{j+1} = 0`` (``F_j`` the RK4 steps of segment ``j``). Each iteration
linearizes both, ``min |r + J dw|^2`` subject to ``g + A dw = 0``, and *condenses* it: the
linearized gaps give every node's step from the first node's and the parameters',
``dX_{j+1} = g_j + S_j (dX_j, dz)`` with ``S_j`` the segment's sensitivity, so the step is a
small dense least squares in ``d = (dX_0, dz)`` (4 + free unknowns, one row per residual). Its
bounds are the parameters' (`scipy.optimize.lsq_linear`). A backtracking line search on the
l1 merit ``|r|^2 / 2 + mu |g|_1`` accepts the step (Nocedal & Wright, Numerical Optimization,
2nd ed., sections 15.4 and 18.3).

The trajectory and its sensitivities ``S = d x / d(X_j, z)`` come from one C call over all
segments (``shoot.c``: RK4 with forward sensitivities around CasADi's generated code of the model's
accelerations and their Jacobians), compiled once per model structure into the content-hash build
cache and loaded with ctypes.
"""
from __future__ import annotations

import ctypes
import math
import time
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from furutagen.core.children import run as run_child
from furutagen.core.errors import SolverError, ToolchainError
from furutagen.model.params import PARAM_NAMES

#: Flags of the step library's build (part of its cache key).
CFLAGS = ("-std=c99", "-O2", "-fPIC", "-fvisibility=hidden", "-shared")
#: Converged when the Gauss-Newton step moves no scaled parameter by more than STEP_TOL
#: (relative 1e-9 for a parameter at its base value), no node state by more than NODE_TOL (rad,
#: rad/s: far below an encoder count, and the states converge only linearly when the residuals
#: are not small), and every gap is below STEP_TOL. The rounding floor of the condensed solve is
#: about 1e-10 at 8000 samples.
STEP_TOL, NODE_TOL = 1e-9, 1e-6
#: Relative change of the cost below which a step changed nothing (with the parameters still).
STATIONARY = 1e-13
#: Armijo constant of the line search; the smallest step length tried.
ARMIJO, MIN_ALPHA = 1e-4, 2.0 ** -30
DRIVER = Path(__file__).with_name("shoot.c")


def compiler() -> str | None:
    """The C compiler (``$CC`` or gcc), or None when there is none."""
    from furutagen.core.system import compiler_name, have

    return compiler_name() if have("gcc") else None


#: RK4 steps per sample interval after the input delay's. One step at 1 kHz errs by about 1e-5
#: of the motion over an 8 s log (a 50 rad/s multisine, the friction's tanh at each reversal):
#: negligible beside an encoder count, but the fit determines m1 and I1 to 4e-5, so it biased
#: them by several of their standard errors (measured against continuous-time logs; 2 steps
#: cut the error 32-fold).
SUBSTEPS = 2
#: s: the longest RK4 step after the delay's (SUBSTEPS at 1 kHz). A coarser log gets more steps
#: per sample (`substeps_for`): at 500 Hz two steps of 1 ms put b0 and fc0 2-4 of their standard
#: errors off on simulated-rig logs (the arm friction's tanh at each reversal), four steps of
#: 0.5 ms brought them within 2, and eight gave the same estimates as four.
MAX_STEP = 0.5e-3


def substeps_for(t) -> int:
    """RK4 steps per sample interval of a log sampled at times ``t``: `SUBSTEPS`, more when its
    longest interval would make a step longer than `MAX_STEP`."""
    h = float(np.max(np.diff(np.asarray(t, dtype=float)))) if len(t) > 1 else 0.0
    return max(SUBSTEPS, math.ceil(h / MAX_STEP - 1e-9))


def _rk4(f, x, u, h):
    k1 = f(x, u)
    k2 = f(x + h / 2 * k1, u)
    k3 = f(x + h / 2 * k2, u)
    k4 = f(x + h * k3, u)
    return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def rk4_step_graph(plant, substeps: int | None = None):
    """One sample interval as CasADi SX: ``(x[4], u, u_prev, p[np], h, d, x+)``, the symbols and
    the state after ``h``. The input is held (zero-order hold) and reaches the plant ``d`` late
    (``0 <= d <= h``): one RK4 step of length ``d`` under the previous sample's input
    ``u_prev``, then ``substeps`` steps over the rest under ``u`` — exact hold timing, smooth in
    ``d``. The IPOPT path (`fit`) and the compiled step here share it (``substeps``: the log's
    `substeps_for`)."""
    import casadi as ca

    cm = plant.casadi
    x, u, up = ca.SX.sym("x", 4), ca.SX.sym("u"), ca.SX.sym("u_prev")
    p, h, d = ca.SX.sym("p", len(PARAM_NAMES)), ca.SX.sym("h"), ca.SX.sym("d")

    def f(xx, uu):
        return cm.fd(xx, uu, p)

    xn = _rk4(f, x, up, d)
    n = substeps or SUBSTEPS
    for _ in range(n):
        xn = _rk4(f, xn, u, (h - d) / n)
    return x, u, up, p, h, d, xn


def acceleration_functions(plant):
    """The model's accelerations and their Jacobians, SX Functions ``furuta_acc(x[4], u, p[np])
    -> a[2]`` and ``furuta_acc_jac(x, u, p) -> (a, da/dx (2x4), da/dp (2 x np))`` (dense): the
    stages of ``shoot.c``'s RK4, whose first two derivatives are the velocities x[2], x[3]
    (checked here on the graph)."""
    import casadi as ca

    fd = plant.casadi.fd
    x, u, p = ca.SX.sym("x", 4), ca.SX.sym("u"), ca.SX.sym("p", len(PARAM_NAMES))
    f = fd(x, u, p)
    if not (ca.is_equal(f[0], x[2], 2) and ca.is_equal(f[1], x[3], 2)):
        raise NotImplementedError("the identification step needs xdot = (dtheta0, dtheta1, accelerations)")
    a = f[2:]
    return (ca.Function("furuta_acc", [x, u, p], [a]),
            ca.Function("furuta_acc_jac", [x, u, p], [a, ca.densify(ca.jacobian(a, x)),
                                                      ca.densify(ca.jacobian(a, p))]))


def source(plant, substeps: int = SUBSTEPS) -> str:
    """The C source of the step library: CasADi's code of `acceleration_functions`, the number
    of RK4 steps per interval after the delay's (``substeps``) and ``shoot.c``. CasADi's part is
    kept per model graph (the code depends on ``plant.casadi.fd`` alone; generating it each call
    took a sixth of a warm fit's time)."""
    import casadi as ca

    key = plant.casadi.fd.serialize()
    if key not in _SOURCES:
        cg = ca.CodeGenerator("furuta_shoot.c", {"with_header": False, "verbose": False})
        for f in acceleration_functions(plant):
            cg.add(f)
        if len(_SOURCES) >= 8:
            _SOURCES.pop(next(iter(_SOURCES)))
        _SOURCES[key] = cg.dump()
    return _SOURCES[key] + f"\n#define FURUTA_SUBSTEPS {int(substeps)}\n" + DRIVER.read_text()


#: CasADi's code of each model graph seen (its ``fd`` serialized -> C), oldest first.
_SOURCES: dict[str, str] = {}


@lru_cache(maxsize=None)
def _load(path: str):
    lib = ctypes.CDLL(path)
    d, i = ctypes.POINTER(ctypes.c_double), ctypes.POINTER(ctypes.c_int)
    lib.furuta_shoot.argtypes = [ctypes.c_int] * 4 + [d, d, d, d, ctypes.c_double, d, i, d, d, d]
    lib.furuta_shoot.restype = ctypes.c_int
    return lib


def library(plant, t):
    """The compiled step library of ``plant``'s model structure for a log sampled at ``t`` (its
    `substeps_for`; built on first use, then from the cache: the key is the C source itself,
    which holds the model's graph and the step count, plus the CasADi version, the compiler and
    its flags). Loaded once per process and cache folder."""
    from furutagen.model.modelcache import cache_root

    cc = compiler()
    if cc is None:
        raise ToolchainError("the Gauss-Newton fit needs a C compiler (gcc)")
    return _library(cc, str(cache_root()), source(plant, substeps_for(t)))


@lru_cache(maxsize=8)
def _library(cc: str, root: str, text: str):
    import casadi as ca

    from furutagen.model.modelcache import cached_build

    def build(folder: Path) -> None:
        src = folder / "furuta_shoot.c"
        src.write_text(text)
        proc = run_child([cc, *CFLAGS, "-o", str(folder / "libfuruta_shoot.so"), str(src), "-lm"])
        if proc.returncode != 0:
            raise ToolchainError(f"building the identification step failed:\n{proc.stderr.strip()[-2000:]}")

    key = "\0".join(("identify-shoot", ca.__version__, cc, " ".join(CFLAGS), text))
    return _load(str(cached_build(key, "libfuruta_shoot.so", build)))


def _ptr(a: np.ndarray, ctype=ctypes.c_double):
    return a.ctypes.data_as(ctypes.POINTER(ctype))


class Problem:
    """The multiple-shooting problem of one log (see the module docstring).

    Parameters
    ----------
    lib : the step library (`library`)
    p : (np,) the plant's parameter vector (the free entries are overwritten by ``z * scale``)
    idx : (nf,) indices of the free parameters in `PARAM_NAMES`; -1 (last) is the input delay, s
    scale : (nf,) parameter = z * scale
    t, theta, u : (n,), (n, 2), (n,) the log
    nodes : (N + 1,) sample indices of the shooting nodes (0 first, n - 1 last)
    sigma : the residuals' weight 1 / sigma
    """

    def __init__(self, lib, p, idx, scale, t, theta, u, nodes, sigma):
        self.lib, self.p, self.idx, self.scale = lib, np.array(p, float), np.asarray(idx, np.intc), scale
        self.theta, self.sigma, self.nodes = theta, sigma, np.asarray(nodes)
        self.nf, self.N = len(idx), len(nodes) - 1
        lengths = np.diff(self.nodes)
        self.L = int(lengths.max())
        # inputs and steps per segment, padded with h = 0 (an identity step) to the longest
        h = np.diff(t)
        steps = self.nodes[:-1, None] + np.arange(self.L)[None, :]      # (N, L) sample of each step
        real = np.arange(self.L)[None, :] < lengths[:, None]
        self.U = np.ascontiguousarray(np.where(real, u[np.minimum(steps, len(u) - 1)], 0.0))
        self.H = np.ascontiguousarray(np.where(real, h[np.minimum(steps, len(h) - 1)], 0.0))
        # the input before each step's (the delay holds it a little longer); 0 before the log
        up = np.concatenate([[0.0], u[:-1]])
        self.UP = np.ascontiguousarray(np.where(real, up[np.minimum(steps, len(up) - 1)], 0.0))
        # the samples strictly inside segments are predicted by integration: (segment, step)
        inner = real & (np.arange(self.L)[None, :] < lengths[:, None] - 1)
        self.inner_seg, self.inner_step = np.nonzero(inner)
        self.inner_sample = steps[inner] + 1

    def evaluate(self, z, X, sensitivities=True):
        """Residuals (2n,) in sample order (theta0, theta1 of each sample), gaps (N, 4), and the
        segments' states and sensitivities after each step ((N, L, 4), (N, L, 4, 4 + nf) or None).
        """
        p = self.p.copy()
        values = z * self.scale
        model = self.idx >= 0
        p[self.idx[model]] = values[model]
        delay = float(values[~model][0]) if not model.all() else 0.0
        m = 4 + self.nf
        xs = np.empty((self.N, self.L, 4))
        S = np.empty((self.N, self.L, 4, m)) if sensitivities else None
        X = np.ascontiguousarray(X, float)
        status = self.lib.furuta_shoot(self.N, self.L, len(p), self.nf, _ptr(X), _ptr(self.U), _ptr(self.H),
                                       _ptr(self.UP), delay, _ptr(p), _ptr(self.idx, ctypes.c_int), _ptr(np.ascontiguousarray(self.scale)),
                                       _ptr(xs), _ptr(S) if S is not None else None)
        if status != 0:
            raise SolverError(f"the identification step library failed (status {status})")
        pred = np.empty_like(self.theta)
        pred[self.nodes] = X[:, :2]
        pred[self.inner_sample] = xs[self.inner_seg, self.inner_step, :2]
        r = ((pred - self.theta) / self.sigma).ravel()
        gaps = xs[:, -1, :] - X[1:]
        return r, gaps, xs, S

    def condense(self, gaps, S):
        """The linearized problem in ``d = (dX_0, dz)``: residual offset (2n,) and Jacobian
        (2n, 4 + nf) of ``r + J dw`` along the steps that close the linearized gaps, and the map
        of ``d`` to the node steps: ``dX_j = c[j] + M[j] d`` ((N + 1, 4), (N + 1, 4, 4 + nf))."""
        m = 4 + self.nf
        c = np.zeros((self.N + 1, 4))
        M = np.zeros((self.N + 1, 4, m))
        M[0, :, :4] = np.eye(4)
        end = S[:, -1]
        Ex, Ez = end[:, :, :4], end[:, :, 4:]
        for j in range(self.N):                      # dX_{j+1} = g_j + Ex_j dX_j + Ez_j dz
            np.matmul(Ex[j], c[j], out=c[j + 1])
            c[j + 1] += gaps[j]
            np.matmul(Ex[j], M[j], out=M[j + 1])
            M[j + 1, :, 4:] += Ez[j]
        Mt = np.zeros((self.N, m, m))                # (dX_j, dz) = (c_j, 0) + Mt_j d
        Mt[:, :4] = M[:-1]
        Mt[:, 4:, 4:] = np.eye(self.nf)
        n2 = self.theta.size
        off = np.empty((n2 // 2, 2))
        J = np.empty((n2 // 2, 2, m))
        off[self.nodes] = c[:, :2]
        J[self.nodes] = M[:, :2]
        Sa = S[:, :, :2]                                               # (N, L, 2, m): the angles
        inner = (self.inner_seg, self.inner_step)
        off[self.inner_sample] = np.matmul(Sa[:, :, :, :4], c[:-1, None, :, None])[inner][..., 0]
        J[self.inner_sample] = np.matmul(Sa, Mt[:, None])[inner]
        return off.ravel() / self.sigma, J.reshape(n2, m) / self.sigma, c, M


def _step(G, b, lo_z, hi_z):
    """The minimizer ``d`` of ``|r + J d|^2`` given ``G = J^T J`` and ``b = J^T r``, with
    ``lo_z <= d[4:] <= hi_z``: unbounded when the free minimizer keeps to the bounds, else
    `scipy.optimize.lsq_linear` on the equivalent square system ``R d ~ rhs``
    (``R^T R = G``, ``R^T rhs = -b``; an eigen-decomposition, so that a flat ``G`` is no error)."""
    D = np.sqrt(np.diag(G))
    D[D == 0] = 1.0
    w, V = np.linalg.eigh(G / np.outer(D, D))
    keep = w > w.max() * 1e-15
    R = np.sqrt(w[keep])[:, None] * V[:, keep].T                     # in y = D d
    rhs = -(V[:, keep].T @ (b / D)) / np.sqrt(w[keep])
    d = np.linalg.lstsq(R, rhs, rcond=None)[0] / D
    if np.all(d[4:] >= lo_z) and np.all(d[4:] <= hi_z):
        return d
    from scipy.optimize import (
        lsq_linear,  # (only here: importing scipy.optimize costs 0.5 s)
    )

    lo = np.concatenate([-np.inf * np.ones(4), lo_z]) * D
    hi = np.concatenate([np.inf * np.ones(4), hi_z]) * D
    y = lsq_linear(R, rhs, bounds=(lo, hi), method="bvls", tol=1e-14).x
    d = y / D
    d[4:] = np.clip(d[4:], lo_z, hi_z)
    return d


@dataclass
class Result:
    """The end of `gauss_newton`: the unknowns, the residuals there, and the condensed Jacobian
    and node map there (`Problem.condense`)."""

    z: np.ndarray          # (nf,) scaled parameters
    X: np.ndarray          # (N + 1, 4) node states
    r: np.ndarray          # (2n,) weighted residuals
    Jc: np.ndarray         # (2n, 4 + nf)
    M: np.ndarray          # (N + 1, 4, 4 + nf)
    converged: bool
    status: str
    iterations: int


def gauss_newton(problem: Problem, z0, X0, lb, ub, max_iter: int, deadline: float, singular,
                 progress=None) -> Result:
    """Solve ``problem`` from ``(z0, X0)`` within the bounds ``lb <= z <= ub``.

    ``singular(Jc, M, z)`` is called with the condensed Jacobian, the node map and the
    parameters at every iterate; it raises when the free set cannot be seen (so that a flat
    problem stops at once). Past ``deadline`` (`time.perf_counter`) it stops with the status
    ``"time limit"``. ``progress(iteration, cost, step)``, if given, is called after every
    accepted step (cost ``|r|^2 / 2``, step the largest scaled parameter change).
    """
    z, X = np.array(z0, float), np.array(X0, float)
    r, gaps, _, S = problem.evaluate(z, X)
    mu, status, converged = 0.0, "maximum iterations reached", False
    flat_steps = 0
    off = Jc = M = None
    it = 0
    while True:
        if not (np.all(np.isfinite(r)) and np.all(np.isfinite(gaps)) and np.all(np.isfinite(S))):
            status = "non-finite residuals or sensitivities"
            break
        off, Jc, c, M = problem.condense(gaps, S)
        singular(Jc, M, z)
        if converged or it >= max_iter:
            break
        if time.perf_counter() > deadline:
            status = "time limit"
            break
        it += 1
        # the condensed least squares min |r + off + Jc d| from its normal equations, columns
        # scaled to unit norm (a tall QR costs 10-100x more through a threaded BLAS on a loaded
        # machine; a rounding error in the step only slows the iteration, whose fixed point
        # Jc^T (r + off) = 0 is evaluated directly)
        d = _step(Jc.T @ Jc, Jc.T @ (r + off), lb - z, ub - z)
        dX = c + M @ d
        dz = d[4:]
        if (np.max(np.abs(dz), initial=0.0) <= STEP_TOL and np.max(np.abs(dX)) <= NODE_TOL
                and np.max(np.abs(gaps)) <= STEP_TOL):
            # at the solution to rounding (the merit can no longer tell): take the step and stop
            z, X = z + dz, X + dX
            r, gaps, _, S = problem.evaluate(z, X)
            status, converged = "converged", True
            continue
        # l1 merit: the penalty mu keeps the step a descent direction (N & W eq. 18.36)
        s = off + Jc @ d                                # linearized change of r along the step
        g1 = float(np.abs(gaps).sum())
        slope_f = float(r @ s)
        if g1 > 0:
            mu = max(mu, (slope_f + 0.5 * float(s @ s)) / (0.5 * g1))
        phi0 = 0.5 * float(r @ r) + mu * g1
        slope = slope_f - mu * g1
        alpha = 1.0
        while alpha >= MIN_ALPHA:
            zt, Xt = z + alpha * dz, X + alpha * dX
            rt, gt, _, St = problem.evaluate(zt, Xt)
            phi = 0.5 * float(rt @ rt) + mu * float(np.abs(gt).sum())
            if np.isfinite(phi) and phi <= phi0 + ARMIJO * alpha * min(slope, 0.0):
                break
            alpha /= 2
        if alpha < MIN_ALPHA:
            status = "line search failed"
            break
        cost_before = 0.5 * float(r @ r)
        z, X, r, gaps, S = zt, Xt, rt, gt, St
        # at the rounding floor the node states may not settle to NODE_TOL (the line search then
        # halves ever smaller steps): the parameters still, the cost unchanged twice is converged
        flat_steps = flat_steps + 1 if (np.max(np.abs(alpha * dz), initial=0.0) <= STEP_TOL and abs(
            cost_before - 0.5 * float(r @ r)) <= STATIONARY * cost_before) else 0
        if flat_steps >= 2:
            status, converged = "converged (cost stationary)", True
        if progress is not None:
            progress(it, 0.5 * float(r @ r), float(np.max(np.abs(alpha * dz), initial=0.0)))
    return Result(z, X, r, Jc, M, converged, status, it)
