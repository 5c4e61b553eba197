"""What a log can identify, before fitting it (`identify --plan`), and what to excite when a
fit fails.

The Fisher information of the free parameters is ``F = K^T K / sigma^2`` with ``K`` the
sensitivity of the predicted angles at every sample to the initial state and the (scaled) free
parameters — the condensed Jacobian of `furutagen.identify.shooting` at the base values, which
is what the fit would see at its start. The initial state is a nuisance: the parameters' block
is its Schur complement ``F_pp - F_px F_xx^-1 F_xp``. In relative coordinates (each parameter
divided by its base value, or by `furutagen.identify.fit.ZERO_SCALE` when that is 0) its rank
and condition say how many parameters, or combinations, the log determines; its inverse gives
the expected standard errors under white encoder noise. Those are a floor: the residuals of a
real fit are coloured, and the fit's batch-means standard errors are larger (the coverage
benchmark measures by how much).
"""
from __future__ import annotations

import math

import numpy as np

#: An eigenvalue of the unit-diagonal Fisher matrix below this (relative to the largest) is a
#: direction the log does not see.
RANK_TOL = 1e-10
#: A parameter whose expected relative standard error exceeds this is poorly determined.
POOR_RELATIVE = 0.1
#: Arm parameters (what the arm's motion shows) and the pendulum's.
ARM = ("L0", "I0", "b0", "fc0", "Rm", "km", "Kg", "eta")
PENDULUM = ("l1", "m1", "I1", "I1n", "I1r", "b1", "fc1")


def natural_frequency(plant) -> float:
    """The pendulum's small-swing frequency about hanging, Hz."""
    p = plant.params
    return math.sqrt(p.m1 * p.g * p.l1 / (p.I1 + p.m1 * p.l1 ** 2)) / (2 * math.pi)


def advice(plant, names) -> str:
    """What to excite so that ``names`` are better determined (one clause)."""
    parts = []
    if any(n in ARM for n in names):
        parts.append("drive the arm harder and reverse it often (a larger --amplitude, or --kind prbs)")
    if any(n in PENDULUM for n in names):
        parts.append(f"swing the pendulum near its natural frequency {natural_frequency(plant):.2g} Hz and let "
                     "it ring down (a chirp through it, a longer log)")
    return "; ".join(parts) or "log a longer, richer experiment (furutagen excite)"


def relative_covariance(K, P, sigma2: float = 1.0):
    """``P (K^T K)^-1 P^T sigma2`` in the fit's scaled coordinates, and the unit-diagonal Fisher
    matrix of the parameters (the Schur complement of the initial state's block)."""
    from furutagen.identify.uncertainty import _pinv_sym

    Hi = _pinv_sym(K.T @ K)
    C = P @ Hi @ P.T * sigma2
    Fp = _pinv_sym(C / sigma2)
    return C, Fp


def poorly_determined_hint(plant, free, K, P, scale, z) -> str:
    """One clause naming the least determined parameters of an iterate and what to excite."""
    C, Fp = relative_covariance(K, P)
    d = np.sqrt(np.maximum(np.diag(Fp), 1e-300))
    w, V = np.linalg.eigh(Fp / np.outer(d, d))
    weakest = V[:, 0] / np.max(np.abs(V[:, 0]))
    names = [n for n, c in zip(free, weakest) if abs(c) > 0.3]
    return (f"hint: the least determined direction moves {', '.join(names)} (condition "
            f"{w[-1] / max(w[0], 1e-300):.2g}); fix some of them, or {advice(plant, names)}")


def reversals(t, theta) -> int:
    """Sign changes of a joint's filtered velocity beyond the Coulomb smoothing's scale."""
    from furutagen.identify.free_set import _velocity_guess

    v = _velocity_guess(t, np.column_stack([theta, theta]))[:, 0]
    s = np.sign(v[np.abs(v) > 0.05])
    return int(np.count_nonzero(np.diff(s)))


def plan(plant, log, free, encoder_counts: int | None, node_every: int = 50, fit_delay: bool = True) -> dict:
    """The identifiability of ``free`` from ``log`` at the plant's values (see the module docstring).

    Returns {"free", "sigma_rad", "rank", "condition", "eigenvalues", "directions" (unit-diagonal
    eigenvectors, weakest first), "expected_std_errors", "expected_relative_std_errors",
    "identifiable" {name: bool}, "warnings" [str]}. With ``fit_delay`` the input delay is a
    nuisance unknown, as in the fit (its default).
    """
    from furutagen.identify import shooting
    from furutagen.identify.free_set import DELAY_SCALE, ZERO_SCALE, _velocity_guess, check_time_step
    from furutagen.model.params import PARAM_NAMES

    check_time_step(plant, log)
    sigma = (2 * math.pi / encoder_counts) / math.sqrt(12) if encoder_counts else (2 * math.pi / 2048) / math.sqrt(12)
    idx = [PARAM_NAMES.index(n) for n in free]
    base = np.array([getattr(plant.params, n) for n in free])
    scale = np.where(base != 0, base, [ZERO_SCALE.get(n, 1.0) for n in free])
    n = len(log.t)
    nodes = list(range(0, n - 1, node_every)) + [n - 1]
    vel = _velocity_guess(log.t, log.theta)
    X = np.hstack([log.theta[nodes], vel[nodes]])
    nd = 1 if fit_delay else 0
    # the delay's sensitivity is taken at a tenth of a sample (at 0 the split step is degenerate)
    d0 = 0.1 * float(np.min(np.diff(log.t)))
    prob = shooting.Problem(shooting.library(plant, log.t), plant.params.vector(), idx + [-1] * nd,
                            np.concatenate([scale, [DELAY_SCALE] * nd]), log.t, log.theta, log.u, nodes, sigma)
    _, gaps, _, S = prob.evaluate(np.concatenate([np.ones(len(free)), [d0 / DELAY_SCALE] * nd]), X)
    _, K, _, M = prob.condense(gaps, S)
    warnings = []
    if not np.max(np.abs(M)) < 1e8:
        warnings.append(f"the log's open-loop sensitivities reach {np.max(np.abs(M)):.1e} (an unstable plant held "
                        "by a controller): this analysis is not reliable on such a log")
    P = np.hstack([np.zeros((len(free), 4)), np.eye(len(free)), np.zeros((len(free), nd))])
    C, Fp = relative_covariance(K, P)
    d = np.sqrt(np.maximum(np.diag(Fp), 1e-300))
    w, V = np.linalg.eigh(Fp / np.outer(d, d))
    rank = int(np.count_nonzero(w > RANK_TOL * w.max()))
    rel = np.sqrt(np.maximum(np.diag(C), 0.0))            # z = value / scale: relative to the scale
    se = rel * scale
    ident = {}
    for k, name in enumerate(free):
        in_null = any(abs(V[k, j]) > 0.1 for j in range(len(w)) if w[j] <= RANK_TOL * w.max())
        rel_k = rel[k] * scale[k] / abs(base[k]) if base[k] != 0 else rel[k]
        ident[name] = bool(not in_null and rel_k <= POOR_RELATIVE)
        if in_null:
            warnings.append(f"{name} is not identifiable from this log: it moves along a direction the "
                            "log does not see")
        elif rel_k > POOR_RELATIVE:
            warnings.append(f"{name} is poorly determined by this log: expected relative standard error "
                            f"{rel_k:.2g} even under white encoder noise; {advice(plant, [name])}")
    for name, joint in (("fc0", 0), ("fc1", 1)):
        if name in free and reversals(log.t, log.theta[:, joint]) == 0:
            warnings.append(f"{name}: the {'arm' if joint == 0 else 'pendulum'} never reverses in this log, so its "
                            "Coulomb friction acts as a constant torque, confounded with any input offset; "
                            f"{advice(plant, [name])}")
    if rank < len(free):
        from furutagen.identify.free_set import _not_identifiable

        null = [V[:, j] / d for j in range(len(w)) if w[j] <= RANK_TOL * w.max()]
        warnings.append(_not_identifiable(plant, free, base, null))
    return {"free": list(free), "samples": n, "sigma_rad": sigma, "encoder_counts": encoder_counts or 2048,
            "rank": rank, "condition": float(w.max() / max(w.min(), 1e-300)), "eigenvalues": w.tolist(),
            "directions": [dict(zip(free, (V[:, j] / np.max(np.abs(V[:, j]))).tolist())) for j in range(len(w))],
            "expected_std_errors": dict(zip(free, se.tolist())),
            "expected_relative_std_errors": {k: float(rel[i] * scale[i] / abs(base[i])) if base[i] != 0 else None
                                             for i, k in enumerate(free)},
            "identifiable": ident, "warnings": warnings, "input_delay_nuisance": fit_delay,
            "fisher_relative": Fp.tolist()}


def planned_log(plant, path: str, encoder_counts: int | None):
    """The log a planned input (a ``t,u`` CSV, as `excite` writes) would give on the plant:
    simulated from hanging at rest at the input's sample times, angles quantised to the
    encoder counts (2048 when not given)."""
    from furutagen.identify.log import Log
    from furutagen.sim.simulation import simulate
    from furutagen.sim.torque import parse_torque

    from furutagen.core.errors import InputError

    word = "torque" if plant.actuator == "torque" else "input"
    profile = parse_torque(f"csv:{path}", word)
    t = np.array([s.start for s in profile.segments if s.end > s.start and math.isfinite(s.start)])
    t = t[t >= 0]
    if len(t) < 20:
        raise InputError(f"--input {path!r}: {len(t)} samples; an experiment needs at least 20")
    u = profile.value(t)
    r = simulate(plant, x0=(0.0, math.pi, 0.0, 0.0), u=profile, t_final=float(t[-1]),
                 points=min(len(t), 50001), engine="cvodes")
    theta = np.column_stack([np.interp(t, r.t, r.x[:, i]) for i in range(2)])
    q = 2 * math.pi / (encoder_counts or 2048)
    return Log(path, t, np.round(theta / q) * q, u)
