"""Checks of a rig's log before a fit: the pendulum's zero, its direction, the arm's direction.

A log in the wrong convention does not fail loudly in the fit: IPOPT wanders (for minutes) or
ends on a bound. These checks read the physics off the log itself, by linear regression of the
smoothed accelerations (Savitzky-Golay derivatives) on the terms of the equations of motion,
and compare signs with the model's.

Pendulum row of the equations (paper and rigid models; ``c`` collects the inertia terms)::

    M11 ddtheta1 = m1 g l1 sin(theta1) - L0 l1 m1 cos(theta1) ddtheta0
                   + c sin(theta1) cos(theta1) dtheta0^2 - b1 dtheta1

so the coefficient of ``sin(theta1)`` is ``alpha = m1 g l1 / M11 > 0`` (gravity pulls away from
theta1 = 0, the upright) and that of ``cos(theta1) ddtheta0`` is ``beta = -L0 l1 m1 / M11 < 0``.
If the logged angle is ``s (theta1 - o)`` (``s = -1``: the opposite direction, ``o = pi``: zero
at hanging), the regression on the logged angle gives ``sign(alpha) = cos(o)`` and
``sign(beta) = -s cos(o)``: alpha says where the zero is, beta which way the angle turns.
The arm row gives the arm's direction: ``ddtheta0`` grows with the input ``u`` (its coefficient
is ``1/M00`` for a torque source, ``km / (Rm M00)`` for the DC motor).

A coefficient counts only when it is far from zero in its own standard error (`SIGNIFICANT`) and
of the model's size (`RELATIVE`); a log without the motion to tell says nothing.
"""
from __future__ import annotations

import math

import numpy as np

from furutagen.core.errors import InputError

#: |coefficient| / standard error needed before a sign is believed.
SIGNIFICANT = 8.0
#: |coefficient| relative to the model's value needed before a sign is believed.
RELATIVE = 0.2
#: Smoothing window of the Savitzky-Golay derivatives, s.
WINDOW_S = 0.05


def savgol(y, n: int, order: int, deriv: int, delta: float) -> np.ndarray:
    """Savitzky-Golay derivative of ``y`` (N,): the ``deriv``-th derivative of the polynomial of
    ``order`` fitted to the ``n`` (odd) samples around each one, spaced ``delta``; the first and
    last ``n // 2`` samples from the fit to the first and last ``n`` samples. The same numbers as
    ``scipy.signal.savgol_filter(y, n, order, deriv=deriv, delta=delta)`` (its ``interp`` mode,
    tested), without importing scipy.signal: that import alone costs about 1 s of CPU, more
    than a whole fit."""
    from numpy.polynomial import polynomial as P

    half = n // 2
    x = np.arange(-half, half + 1, dtype=float)
    fit = np.linalg.pinv(np.vander(x, order + 1, increasing=True))    # samples -> coefficients
    scale = math.factorial(deriv) / delta ** deriv
    out = np.empty(len(y))
    out[half:len(y) - half] = np.correlate(y, fit[deriv] * scale, mode="valid")
    for window, at, xs in ((y[:n], slice(0, half), x[:half]), (y[len(y) - n:], slice(len(y) - half, None),
                                                                x[half + 1:])):
        out[at] = P.polyval(xs, P.polyder(fit @ window, deriv)) / delta ** deriv
    return out


def _derivatives(t, y):
    """First and second derivatives of ``y`` (N,) on the mean sample time (Savitzky-Golay)."""
    h = float(np.median(np.diff(t)))
    n = max(7, int(round(WINDOW_S / h)))
    n = min(n, len(y) - 1)
    n -= 1 - n % 2                                  # odd
    if n < 5:
        return None, None
    dy = savgol(y, n, 3, deriv=1, delta=h)
    ddy = savgol(y, n, 3, deriv=2, delta=h)
    return dy, ddy


def _regress(y, X):
    """Least squares ``y ~ X c``: coefficients and their standard errors (both (k,))."""
    c, *_ = np.linalg.lstsq(X, y, rcond=None)
    r = y - X @ c
    dof = max(1, len(y) - X.shape[1])
    s2 = float(r @ r) / dof
    try:
        cov = s2 * np.linalg.inv(X.T @ X)
    except np.linalg.LinAlgError:
        return c, np.full(len(c), np.inf)
    return c, np.sqrt(np.maximum(np.diag(cov), 0.0))


def _believed(c, se, expected):
    """+1/-1: the sign of ``c`` relative to ``expected``, when significant and of its size; else 0."""
    if not (np.isfinite(se) and abs(c) > SIGNIFICANT * se and abs(c) > RELATIVE * abs(expected)):
        return 0
    return 1 if c * expected > 0 else -1


def log_signs(plant, log) -> dict:
    """What the log says, each +1 (as the model), -1 (opposite) or 0 (the log cannot tell):
    ``zero`` (+1 upright, -1 hanging), ``pendulum`` (the pendulum's direction relative to the
    arm's), ``arm`` (the arm's direction relative to the input)."""
    p = plant.params
    t = log.t
    d0, dd0 = _derivatives(t, log.theta[:, 0])
    d1, dd1 = _derivatives(t, log.theta[:, 1])
    if dd1 is None:
        return {"zero": 0, "pendulum": 0, "arm": 0}
    th1 = log.theta[:, 1]
    m11 = p.I1 + p.m1 * p.l1 ** 2
    alpha0 = p.m1 * p.g * p.l1 / m11
    beta0 = -p.L0 * p.l1 * p.m1 / m11
    X = np.column_stack([np.sin(th1), np.cos(th1) * dd0, np.sin(th1) * np.cos(th1) * d0 ** 2, d1])
    c, se = _regress(dd1, X)
    zero = _believed(c[0], se[0], alpha0)
    pendulum = _believed(c[1], se[1], beta0 * zero) if zero else 0   # beta's sign under that zero
    m00 = p.I0 + p.L0 ** 2 * p.m1
    gain = (p.eta * p.Kg * p.km / p.Rm if plant.actuator == "dcmotor" else 1.0) / m00
    u = plant.saturate(log.u)
    Xa = np.column_stack([u, d0, np.cos(th1) * dd1, np.ones_like(u)])
    ca, sa = _regress(dd0, Xa)
    arm = _believed(ca[0], sa[0], gain) if np.ptp(u) > 0 else 0
    return {"zero": zero, "pendulum": pendulum, "arm": arm}


def check_log(plant, log, convention_name: str = "furutagen", pendulum_zero: str = "upright"):
    """Raise `InputError` in one line when the log contradicts the model's signs, naming the fix.

    ``convention_name`` and ``pendulum_zero`` are the options the log was read with (to name the
    other one in the message). Returns `log_signs` when nothing contradicts.
    """
    signs = log_signs(plant, log)
    if signs["zero"] == 0 and _reads_as_degrees(plant, log):
        raise InputError(f"log {log.path!r} looks like degrees: its pendulum's motion fits the model's "
                         "gravity only with its angles times pi/180 — give both angle columns in radians")
    fixes, wrong = [], []
    if signs["zero"] < 0:
        wrong.append("its pendulum angle is zero hanging, not upright (the swing accelerates "
                     "toward 0 the way gravity pulls toward hanging; a QUBE encoder reads 0 where "
                     "it was switched on)")
        fixes.append(f"--pendulum-zero {'hanging' if pendulum_zero == 'upright' else 'upright'}")
    arm, pendulum = signs["arm"], signs["pendulum"]
    if arm < 0 and pendulum < 0:       # the arm alone is mirrored: it flips both relations
        wrong.append("its arm turns against the input (a positive input turns theta0 positive)")
        fixes.append("the theta0 column negated")
    elif arm < 0:                      # both angles mirrored, i.e. the input's sign
        wrong.append("the input turns arm and pendulum the wrong way (a positive input turns "
                     "theta0 positive)")
        fixes.append("the u column negated")
    elif pendulum < 0:
        other = "quanser" if convention_name == "furutagen" else "furutagen"
        wrong.append("its pendulum angle turns the other way (the arm's acceleration swings it "
                     "opposite to the model's theta1)")
        fixes.append(f"--convention {other}")
    if wrong:
        raise InputError(f"log {log.path!r} does not match the model's signs: "
                         f"{'; '.join(wrong)} — give {' and '.join(fixes)}")
    return signs


def _reads_as_degrees(plant, log) -> bool:
    """Whether the log's pendulum tells gravity's sign (`log_signs`' ``zero``) once its angles are
    taken as degrees, where as radians it tells nothing: sin() of an angle 57 times too large is
    no pendulum's. A log that says nothing either way (no swing) is not called degrees."""
    from dataclasses import replace

    return log_signs(plant, replace(log, theta=np.asarray(log.theta, dtype=float) * (math.pi / 180)))["zero"] != 0


def shift_pendulum_zero(theta: np.ndarray) -> np.ndarray:
    """Angles (N, 2) of a pendulum zeroed hanging, as furutagen's (theta1 = pi hanging)."""
    out = np.array(theta, dtype=float)
    out[:, 1] += math.pi
    return out
