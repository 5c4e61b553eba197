"""State estimators for the sampled loop: a steady-state Kalman filter and an extended one.

Both implement the estimator protocol of `furutagen.sim.closed_loop`: ``dt``, ``kind``,
``reset(q0)``, ``update(q, u_prev) -> x_hat`` (``q`` (2,) the measured angles, rad, ``u_prev``
the input applied over the last interval, in the actuator's unit; ``x_hat`` (4,) the estimate of
(theta0, theta1, dtheta0, dtheta1)) and ``describe()``. The loop's own ``diff`` estimate (a
filtered backward difference of the quantised angles) is the baseline they are measured against.

Noise model (stated, not tuned per run):

- measurement: the encoders' quantisation, uniform over one count, variance ``(2 pi / N)^2 / 12``
  per angle (``N`` counts per revolution), independent between the joints;
- process: a white acceleration disturbance of standard deviation ``sigma_a`` (rad/s^2, the
  ``--process-noise``, default `DEFAULT_PROCESS_NOISE`) on each joint, held over the sample:
  ``Qd = G sigma_a^2 G^T`` with ``G = [[dt^2/2, 0], [0, dt^2/2], [dt, 0], [0, dt]]``. It stands for
  what the model leaves out: the linearization's error away from the upright, unmodelled
  friction and the input's quantisation.

``kalman`` is the discrete steady-state filter on the ZOH linearization at the upright of the
smooth plant (the design model of `furutagen.control.friction`): predict
``x- = x_eq + Ad (x_hat - x_eq) + Bd u_prev``, correct ``x_hat = x- + L (q - C x-)`` with the
upright ``x_eq = (0, 2 pi k, 0, 0)`` nearest the estimate (theta0 is cyclic: A does not depend on
it). ``L = P- C^T (C P- C^T + R)^-1`` from the discrete Riccati equation (scipy). ``ekf`` runs the
same correction on the nonlinear model: the prediction integrates the plant's CasADi graph over
the sample with RK4 (four steps), its Jacobian (exact, CasADi AD) propagates the covariance.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from furutagen.core.errors import InputError, SolverError
from furutagen.sim import engines
from furutagen.sim.control_defaults import DEFAULT_PROCESS_NOISE  # noqa: F401 - sigma_a, see the docstring
ESTIMATORS = ("diff", "kalman", "ekf")
C_MEAS = np.array([[1.0, 0, 0, 0], [0, 1.0, 0, 0]])


def measurement_variance(counts: int) -> float:
    """Variance of a quantised angle, rad^2: uniform over one count of 2 pi / N."""
    return (2 * math.pi / counts) ** 2 / 12


def measurement_covariance(counts) -> np.ndarray:
    """(2, 2) covariance of the two quantised angles: ``counts`` one N for both or (N0, N1)."""
    n0, n1 = counts if isinstance(counts, (tuple, list)) else (counts, counts)
    return np.diag([measurement_variance(int(n0)), measurement_variance(int(n1))])


def process_covariance(dt: float, sigma_a: float) -> np.ndarray:
    """``Qd = G sigma_a^2 G^T`` (4, 4) of the held white acceleration disturbance."""
    G = np.array([[dt * dt / 2, 0], [0, dt * dt / 2], [dt, 0], [0, dt]])
    return sigma_a ** 2 * G @ G.T


def _check(dt, counts, sigma_a):
    if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
        raise InputError(f"--control-dt must be a sample time > 0, got {dt!r}")
    for n in (counts if isinstance(counts, (tuple, list)) else (counts,)):
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or not 4 <= n <= 10**9:
            raise InputError(f"a Kalman filter needs --encoder-counts (an integer in [4, 1e9]), got {counts!r}")
    if not (isinstance(sigma_a, (int, float)) and math.isfinite(sigma_a) and sigma_a > 0):
        raise InputError(f"--process-noise must be a standard deviation > 0 rad/s^2, got {sigma_a!r}")


@dataclass
class KalmanDesign:
    """A discrete steady-state Kalman filter for the sampled plant.

    Attributes
    ----------
    Ad : (4, 4), Bd : (4,) — ZOH model at the upright; C : (2, 4) the encoders' rows
    L : (4, 2) — the gain of the correction ``x_hat = x- + L (q - C x-)``
    Qd : (4, 4), R : (2, 2) — process and measurement covariances
    P_prior, P_post : (4, 4) — steady-state error covariances before and after a correction
    eigenvalues : (4,) complex — of the error dynamics ``(I - L C) Ad``
    dt : s;  counts : per revolution;  process_noise : sigma_a, rad/s^2
    """

    Ad: np.ndarray
    Bd: np.ndarray
    C: np.ndarray
    L: np.ndarray
    Qd: np.ndarray
    R: np.ndarray
    P_prior: np.ndarray
    P_post: np.ndarray
    eigenvalues: np.ndarray
    dt: float
    counts: int
    process_noise: float
    design_model: dict

    @property
    def predicted_rms(self) -> np.ndarray:
        """(4,) predicted steady-state RMS error of each state after a correction."""
        return np.sqrt(np.diag(self.P_post))

    def to_json(self, convention=None) -> dict:
        L, Ad, Bd = self.L, self.Ad, self.Bd
        if convention is not None:
            s = np.asarray(convention.signs, dtype=float)       # x_out = S x, S diagonal
            L = s[:, None] * L * s[:2][None, :]
            Ad = s[:, None] * Ad * s[None, :]
            Bd = s * Bd
        return {"kind": "kalman", "dt": self.dt, "encoder_counts": self.counts,
                "measurement_variance_rad2": float(self.R[0, 0]), "process_noise_rad_s2": self.process_noise,
                "noise_model": "quantisation (2 pi / N)^2 / 12 per angle; white acceleration sigma_a on each "
                               "joint held over the sample",
                "L": L.tolist(), "Ad": Ad.tolist(), "Bd": Bd.tolist(),
                "estimator_eigenvalues": [{"re": float(z.real), "im": float(z.imag)} for z in self.eigenvalues],
                "predicted_rms_error": dict(zip(("theta0", "theta1", "dtheta0", "dtheta1"),
                                                self.predicted_rms.tolist())),
                "design_model": self.design_model}


def design_kalman(plant, dt: float, counts: int, process_noise: float = DEFAULT_PROCESS_NOISE) -> KalmanDesign:
    """The steady-state Kalman filter of ``plant`` sampled at ``dt`` (see the module docstring)."""
    from scipy.linalg import solve_discrete_are

    from furutagen.analysis.linearization import linearize
    from furutagen.control.friction import design_model, design_plant
    from furutagen.control.lqr import zoh

    _check(dt, counts, process_noise)
    eq = linearize(design_plant(plant), None, [0])[0]
    Ad, Bd = zoh(eq.A, eq.B, dt)
    Qd = process_covariance(dt, process_noise)
    R = measurement_covariance(counts)
    try:
        P = solve_discrete_are(Ad.T, C_MEAS.T, Qd, R)     # the filter's Riccati equation is the dual
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise SolverError(f"the filter's Riccati equation has no stabilizing solution: {exc}") from None
    S = C_MEAS @ P @ C_MEAS.T + R
    L = P @ C_MEAS.T @ np.linalg.inv(S)
    P_post = (np.eye(4) - L @ C_MEAS) @ P
    eig = np.linalg.eigvals((np.eye(4) - L @ C_MEAS) @ Ad)
    if not np.all(np.abs(eig) < 1):
        raise SolverError("the Kalman filter's error dynamics are not stable")
    order = np.argsort(-np.abs(eig))
    return KalmanDesign(Ad, Bd.ravel(), C_MEAS.copy(), L, Qd, R, P, 0.5 * (P_post + P_post.T), eig[order],
                        float(dt), counts if isinstance(counts, int) else tuple(int(n) for n in counts),
                        float(process_noise), design_model(plant))


def lqg_eigenvalues(lqr, kalman: KalmanDesign):
    """The LQR + Kalman pair (separation principle): the controller's eigenvalues ``eig(Ad - Bd K)``,
    the estimator's ``eig((I - L C) Ad)`` and their union, each sorted by modulus."""
    K = np.atleast_2d(lqr.K)
    ctrl = np.linalg.eigvals(kalman.Ad - np.outer(kalman.Bd, K))
    est = kalman.eigenvalues
    union = np.concatenate([ctrl, est])
    return (ctrl[np.argsort(-np.abs(ctrl))], est[np.argsort(-np.abs(est))], union[np.argsort(-np.abs(union))])


def nearest_upright(theta1: float) -> float:
    """The upright 2 pi k nearest ``theta1`` (the linear model is about it)."""
    return 2 * math.pi * math.floor(theta1 / (2 * math.pi) + 0.5)     # as the generated C rounds


class KalmanEstimator:
    """The steady-state filter of a `KalmanDesign` as a sampled estimator."""

    kind = "kalman"

    def __init__(self, design: KalmanDesign):
        self.design = design
        self.dt = design.dt
        self.x = np.zeros(4)

    def reset(self, q0) -> np.ndarray:
        self.x = np.array([q0[0], q0[1], 0.0, 0.0], dtype=float)
        return self.x.copy()

    def update(self, q, u_prev: float) -> np.ndarray:
        d = self.design
        up = nearest_upright(self.x[1])
        e = self.x - np.array([0.0, up, 0.0, 0.0])
        prior = d.Ad @ e + d.Bd * u_prev
        prior[1] += up
        self.x = prior + d.L @ (np.asarray(q, dtype=float) - prior[:2])
        return self.x.copy()

    def describe(self) -> dict:
        return self.design.to_json()


class EKFEstimator:
    """The extended Kalman filter on the smooth plant's CasADi graph (see the module docstring)."""

    kind = "ekf"
    SUBSTEPS = 4

    def __init__(self, plant, dt: float, counts: int, process_noise: float = DEFAULT_PROCESS_NOISE):
        import casadi as ca

        from furutagen.control.friction import design_model, design_plant

        _check(dt, counts, process_noise)
        smooth = design_plant(plant)
        self.dt, self.counts, self.process_noise = float(dt), counts, float(process_noise)
        self.Qd = process_covariance(dt, process_noise)
        self.R = measurement_covariance(counts)
        self._design_model = design_model(plant)
        fd = smooth.casadi.fd
        x, u = ca.SX.sym("x", 4), ca.SX.sym("u")
        p = ca.DM(smooth.params.vector())
        h = dt / self.SUBSTEPS
        xk = x
        for _ in range(self.SUBSTEPS):         # classic RK4 with the input held
            k1 = fd(xk, u, p)
            k2 = fd(xk + h / 2 * k1, u, p)
            k3 = fd(xk + h / 2 * k2, u, p)
            k4 = fd(xk + h * k3, u, p)
            xk = xk + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        self.step = ca.Function("ekf_predict", [x, u], [xk, ca.jacobian(xk, x)], ["x", "u"], ["x_next", "F"])
        self.x, self.P = np.zeros(4), np.eye(4)

    def reset(self, q0) -> np.ndarray:
        self.x = np.array([q0[0], q0[1], 0.0, 0.0], dtype=float)
        r0, r1 = np.diag(self.R)
        # the rates start unknown to within one count per sample
        self.P = np.diag([r0, r1, 12 * r0 / self.dt ** 2, 12 * r1 / self.dt ** 2])
        return self.x.copy()

    def update(self, q, u_prev: float) -> np.ndarray:
        xn, F = self.step(self.x, float(u_prev))
        prior, F = np.array(xn).ravel(), np.array(F)
        P = F @ self.P @ F.T + self.Qd
        S = P[:2, :2] + self.R
        L = P[:, :2] @ np.linalg.inv(S)
        self.x = prior + L @ (np.asarray(q, dtype=float) - prior[:2])
        self.P = (np.eye(4) - L @ C_MEAS) @ P
        self.P = 0.5 * (self.P + self.P.T)
        return self.x.copy()

    def describe(self) -> dict:
        return {"kind": "ekf", "dt": self.dt, "encoder_counts": self.counts,
                "measurement_variance_rad2": float(self.R[0, 0]), "process_noise_rad_s2": self.process_noise,
                "prediction": f"RK4, {self.SUBSTEPS} steps per sample, on the smooth plant's CasADi graph; "
                              "covariance through its exact Jacobian",
                "design_model": self._design_model}


def make_estimator(plant, kind: str, dt: float, counts: int | None, process_noise: float | None = None):
    """An estimator by name: "diff" (None: the loop's own filtered difference), "kalman", "ekf"."""
    if kind not in ESTIMATORS:
        raise InputError(f"unknown estimator {kind!r}; known estimators: {', '.join(ESTIMATORS)}")
    if kind == "diff":
        return None
    if counts is None:
        raise InputError(f"--estimator {kind} estimates from quantised angles: give --encoder-counts N")
    sigma = DEFAULT_PROCESS_NOISE if process_noise is None else process_noise
    if kind == "kalman":
        return KalmanEstimator(design_kalman(plant, dt, counts, sigma))
    return EKFEstimator(plant, dt, counts, sigma)


def _registered(kind):
    def make(plant, dt, counts, process_noise=None):
        return make_estimator(plant, kind, dt, counts, process_noise)
    return make


for _kind in ("kalman", "ekf"):
    engines.register("estimator", _kind, _registered(_kind))
