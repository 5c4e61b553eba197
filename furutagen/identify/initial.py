"""A starting point for the fit that does not depend on the base values being close.

The equations of motion ``M(q) ddq + C(q, dq) dq + G(q) + F_f(dq) - B tau(u, dq) = 0`` are
*linear* in the inertial and friction parameters once the geometry (``L0``, ``l1``) and the
drive (``Rm, km, Kg, eta``) are fixed: every entry of ``M``, ``C``, ``G`` is a sum of ``m1``,
``I0``, ``I1``, ``I1n``, ``I1r`` times functions of the state, and the friction torques are
``b dq + fc tanh(dq / v_eps)``. With the velocities and accelerations from Savitzky-Golay
derivatives of the logged angles (`furutagen.identify.sanity.savgol`, the smoothing filters
the quantisation) those parameters follow from one linear least squares over every sample.
The model's own residual function (`CasadiModel.residual`) gives the regressors: it is affine
in these parameters, so its change for a unit change of one of them is that parameter's column.

The guess is only a start: the derivatives are filtered, the regression has errors in its
variables, and it ignores the parameters that enter nonlinearly (they stay at their base).
`furutagen.identify.fit` starts from whichever of the base and this guess predicts the log
better over its shooting segments.
"""
from __future__ import annotations

import numpy as np

#: The parameters the equations are linear in (geometry and drive fixed).
LINEAR = ("m1", "I0", "I1", "I1n", "I1r", "b0", "b1", "fc0", "fc1")
#: Smallest positive values a guess may take (masses, inertias); friction may be 0.
FLOOR = {"m1": 1e-6, "I0": 1e-12, "I1": 1e-12}


def linear_guess(plant, log, free) -> dict:
    """Values of the free parameters that are linear in the equations (a subset of ``free``).

    Returns {name: value}; empty when none of ``free`` is linear or the log is too short for the
    derivative filter. Values outside their physical range are left out (the base is kept).
    """
    from furutagen.identify.sanity import _derivatives
    from furutagen.model.params import PARAM_NAMES

    names = [n for n in free if n in LINEAR and not (n in ("I1n", "I1r") and plant.model == "paper")]
    if not names:
        return {}
    cols = [_derivatives(log.t, log.theta[:, i]) for i in range(2)]
    if any(c[0] is None for c in cols):
        return {}
    dq = np.column_stack([c[0] for c in cols])
    ddq = np.column_stack([c[1] for c in cols])
    # drop the filter's edges, where its derivatives are extrapolations
    edge = max(1, int(round(0.05 / float(np.median(np.diff(log.t))))))
    keep = slice(edge, len(log.t) - edge)
    x = np.column_stack([log.theta, dq])[keep]
    xdot = np.column_stack([dq, ddq])[keep]
    u = plant.saturate(log.u)[keep]
    if len(u) < 10 * len(names):
        return {}
    n = len(u)
    p0 = np.array(plant.params.vector(), float)
    idx = [PARAM_NAMES.index(k) for k in names]
    p_zero = p0.copy()
    p_zero[idx] = 0.0
    # the torque rows of the residual and their Jacobian in these parameters at every sample, in
    # one call (contiguous inputs: CasADi copies others element by element); the Jacobian is
    # each parameter's column exactly, because the residual is affine in them
    F = _torque_rows_and_jacobian(plant.casadi.residual, idx).map(n)
    res, jac = F(*(np.ascontiguousarray(a) for a in (x.T, xdot.T, u.reshape(1, -1),
                                                       np.repeat(p_zero[:, None], n, axis=1))))
    offset = res.full().T                                                    # (n, 2)
    A = jac.full().reshape(2, n, len(idx)).transpose(1, 0, 2)      # (n, 2, k): the torque residual per unit parameter
    # each joint's row scaled by its size at the base values (torques of different sizes)
    base_rows = offset + A @ p0[idx]
    w = 1.0 / np.maximum(np.sqrt(np.mean(base_rows ** 2, axis=0)), 1e-300)
    Aw = (A * w[None, :, None]).reshape(-1, len(idx))
    bw = (-offset * w[None, :]).reshape(-1)
    colnorm = np.linalg.norm(Aw, axis=0)
    if not np.all(colnorm > 0):
        return {}
    sol = np.linalg.lstsq(Aw / colnorm, bw, rcond=None)[0] / colnorm
    out = {}
    for k, v in zip(names, sol):
        if np.isfinite(v) and v >= FLOOR.get(k, 0.0):
            out[k] = float(v)
    return out


def _torque_rows_and_jacobian(residual, idx):
    """``(x, xdot, u, p) -> (F[2:], dF[2:]/dp[idx])`` of the model's residual Function (the
    torque rows; the Jacobian dense, 2 x len(idx))."""
    import casadi as ca

    args = [ca.SX.sym(residual.name_in(i), residual.sparsity_in(i)) for i in range(residual.n_in())]
    F = residual(*args)[2:]
    return ca.Function("torque_rows", args, [F, ca.densify(ca.jacobian(F, args[3][idx]))])


def start(plant, log, free, scale, lb_z, ub_z, solver, notes):
    """The scaled starting parameters: the base (ones), or the linear least-squares guess
    (`furutagen.identify.initial`) when it predicts the log better over the shooting segments."""
    z0 = np.ones(len(free))
    try:
        guess = linear_guess(plant, log, free)
    except (ValueError, np.linalg.LinAlgError, RuntimeError):
        return z0
    if not guess:
        return z0
    zg = z0.copy()
    for k, v in guess.items():
        zg[free.index(k)] = v / scale[free.index(k)]
    zg = np.clip(zg, lb_z, ub_z)
    cost = start_cost(plant, log, free, scale, [z0, zg]) if solver == "gauss-newton" else None
    if cost is None or not (cost[1] < cost[0]):
        return z0
    notes.append("started from the linear least-squares guess (" + ", ".join(
        f"{k} = {v:.4g}" for k, v in guess.items()) + f"): it predicts the log {cost[0] / cost[1]:.3g}x better "
        "than the base values over 50-sample segments")
    return zg


def start_cost(plant, log, free, scale, candidates):
    """|r|^2 of each candidate over short shooting segments started from the log (nodes every
    50 samples, velocities from filtered derivatives): how well each predicts the log."""
    from furutagen.identify import shooting
    from furutagen.identify.free_set import _indices, _velocity_guess

    idx = _indices(free)
    nodes = list(range(0, len(log.t) - 1, 50)) + [len(log.t) - 1]
    vel = _velocity_guess(log.t, log.theta)
    X0 = np.hstack([log.theta[nodes], vel[nodes]])
    prob = shooting.Problem(shooting.library(plant, log.t), plant.params.vector(), idx, scale, log.t, log.theta,
                            log.u, nodes, 1.0)
    out = []
    for z in candidates:
        r, _, _, _ = prob.evaluate(np.asarray(z, float), X0, sensitivities=False)
        out.append(float(r @ r) if np.all(np.isfinite(r)) else np.inf)
    return out
