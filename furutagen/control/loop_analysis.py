"""The numbers behind ``control lqr --plots``: the loop at the plant input, its closed-loop
response and poles (the figures themselves are `furutagen.output.control_plots.loop_figures`).

Loop broken at the input: ``L(s) = K (sI - A)^-1 B`` (continuous design) or
``L(z) = K (zI - Ad)^-1 Bd`` on ``z = exp(j w dt)`` up to the Nyquist frequency (discrete), for
the design's smooth linearization; the closed loop is ``A - B K`` (or ``Ad - Bd K``) from a 0.2 rad
tilt, the linear model's response.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class LoopAnalysis:
    """w : (F,) rad/s; L : (F,) complex loop gain; crossover_w : rad/s or None (|L| = 1);
    t : (N,) s; x : (N, 4) closed-loop states; u : (N,) input; poles : (4,) complex (z or s);
    discrete : bool; dt : s or None; margins : the design's margins dict."""

    w: np.ndarray
    L: np.ndarray
    crossover_w: float | None
    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    poles: np.ndarray
    discrete: bool
    dt: float | None
    margins: dict


def analyse(design, tilt: float = 0.2, t_final: float = 3.0, n_freq: int = 600) -> LoopAnalysis:
    from furutagen.control.lqr import zoh

    A, B, K = design.A, design.B, np.atleast_2d(design.K)
    dt = design.dt
    if dt is None:
        w = np.logspace(-2, 3, n_freq)
        L = np.array([(K @ np.linalg.solve(1j * wi * np.eye(4) - A, B)).item() for wi in w])
        Acl = A - B @ K
        t = np.linspace(0, t_final, 1501)
        from scipy.linalg import expm

        x0 = np.array([0, tilt, 0, 0.0])
        x = np.array([expm(Acl * ti) @ x0 for ti in t])
        poles = np.linalg.eigvals(Acl)
    else:
        Ad, Bd = zoh(A, B, dt)
        w = np.logspace(-2, np.log10(np.pi / dt), n_freq)
        L = np.array([(K @ np.linalg.solve(np.exp(1j * wi * dt) * np.eye(4) - Ad, Bd)).item() for wi in w])
        Acl = Ad - Bd @ K
        n = int(round(t_final / dt))
        t = np.arange(n + 1) * dt
        x = np.empty((n + 1, 4))
        x[0] = (0, tilt, 0, 0)
        for k in range(n):
            x[k + 1] = Acl @ x[k]
        poles = np.linalg.eigvals(Acl)
    mag = np.abs(L)
    cross = np.nonzero(np.diff(np.sign(mag - 1.0)))[0]
    crossover = float(w[cross[-1]]) if len(cross) else None
    u = -(x @ K.T).ravel()
    return LoopAnalysis(w, L, crossover, t, x, u, poles, dt is not None, dt, design.margins)
