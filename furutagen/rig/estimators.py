"""Estimators the loop runs: the filtered difference here, the Kalman filter and the EKF of
`furutagen.control.estimators`.

The loop (`furutagen.rig.loop`) is written against the estimator protocol of issue 20:

- ``dt`` — the sample time, s;  ``kind`` — a name;
- ``reset(q0)`` — before the first sample, ``q0`` (2,) the first measured angles;
- ``update(q, u_prev) -> x_hat`` — ``q`` (2,) measured angles, ``u_prev`` the input applied over
  the last interval; returns ``x_hat`` (4,) = (theta0, theta1, dtheta0, dtheta1);
- ``describe() -> dict`` — the ``estimator`` block of summary.json.

``diff`` is the filtered backward difference of `furutagen.sim.closed_loop.Encoders` (same
formula, same start at rest), so a rig run and ``simulate --encoder-counts`` estimate the same
way; ``kalman`` and ``ekf`` come from `furutagen.control.estimators` (their noise model needs the
encoders' counts per revolution). The loop hands them the applied input less the controller's
friction feedforward, as the simulation's loop does.
"""
from __future__ import annotations

import math

import numpy as np

from furutagen.core.errors import InputError

DEFAULT_CUTOFF_HZ = 50.0


class DiffEstimator:
    """``v_k = v_{k-1} + a ((q_k - q_{k-1}) / dt - v_{k-1})``, ``a = dt / (dt + 1 / (2 pi f_c))``."""

    kind = "diff"

    def __init__(self, dt: float, cutoff_hz: float = DEFAULT_CUTOFF_HZ):
        if not (math.isfinite(cutoff_hz) and cutoff_hz > 0):
            raise InputError(f"the velocity filter's cutoff must be > 0 Hz, got {cutoff_hz!r}")
        self.dt, self.cutoff_hz = float(dt), float(cutoff_hz)
        self.a = self.dt / (self.dt + 1.0 / (2 * math.pi * self.cutoff_hz))
        self._last = np.zeros(2)
        self._v = np.zeros(2)

    def reset(self, q0) -> None:
        self._last = np.array(q0, dtype=float)
        self._v = np.zeros(2)

    def update(self, q, u_prev=0.0) -> np.ndarray:
        q = np.asarray(q, dtype=float)
        self._v = self._v + self.a * ((q - self._last) / self.dt - self._v)
        self._last = q
        return np.concatenate([q, self._v])

    def describe(self) -> dict:
        return {"kind": self.kind, "dt": self.dt, "cutoff_hz": self.cutoff_hz, "filter_gain": self.a,
                "velocity_estimate": "filtered backward difference of the measured angles",
                "source": "furutagen.rig.estimators (local stand-in for furutagen.control.estimators)"}


ESTIMATORS = ("diff", "kalman", "ekf")


def make_estimator(kind: str, plant, dt: float, counts: int | None = None, process_noise: float | None = None,
                   **options):
    """The estimator ``kind`` at sample time ``dt`` (``counts`` per revolution for kalman/ekf)."""
    if kind not in ESTIMATORS:
        raise InputError(f"unknown --estimator {kind!r}; known: {', '.join(ESTIMATORS)}")
    if kind == "diff":
        return DiffEstimator(dt, **options)
    from furutagen.control.estimators import make_estimator as control_estimator

    return control_estimator(plant, kind, dt, counts, process_noise)
