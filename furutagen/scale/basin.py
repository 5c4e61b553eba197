"""The region of attraction of a controller on the cylinder S¹×R, from batches on the generated C.

Every grid point (theta1, dtheta1), with the arm at rest at theta0 = 0, is one closed-loop run of
``t_final`` seconds (the controller sampled every ``dt``, the input held and clipped at u_max);
it is *captured* when at ``t_final`` the pendulum is within 2° of the upright and turns slower
than 0.5 rad/s (`furutagen.sim.closed_loop.captured`). theta1 is periodic, so the grid covers one
turn [-pi, pi) and the figures show the plane and the cylinder.

The runs are calls of the C library's ``furuta_closed_loop`` through ctypes from a thread pool
(ctypes releases the GIL; the C keeps no global state), RK4 at 1 ms by default: a captured flag
needs no tight tolerance, and the result does not depend on the number of threads.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from furutagen.core.errors import InputError


@dataclass
class BasinResult:
    """``captured[i][j]`` for theta1[i], dtheta1[j]; ``failed`` the runs the integrator gave up on."""

    theta1: np.ndarray
    dtheta1: np.ndarray
    captured: np.ndarray          # (n, m) bool
    failed: np.ndarray            # (n, m) bool (counted as not captured)
    final: np.ndarray             # (n, m, 4) final states
    controller: dict
    t_final: float
    method: str
    wall_time: float
    plant: object

    @property
    def fraction(self) -> float:
        return float(np.mean(self.captured))

    def to_json(self, convention=None) -> dict:
        sign = 1.0 if convention is None else float(convention.signs[1])
        K = self.controller["K"] if convention is None else list(convention.gain_out(self.controller["K"]))
        order = slice(None) if sign > 0 else slice(None, None, -1)
        return {
            "theta1": (sign * self.theta1[order]).tolist(), "dtheta1": (sign * self.dtheta1[order]).tolist(),
            "captured": self.captured[order, order].tolist(),
            "K": [float(k) for k in K], "dt": self.controller["dt"], "controller": self.controller["kind"],
            "u_max": None if math.isinf(self.plant.params.u_max) else self.plant.params.u_max,
            "t_final": self.t_final, "fraction": self.fraction,
            "failed_runs": int(np.sum(self.failed)), "method": self.method, "wall_time_s": self.wall_time,
            "criterion": "captured: |wrap(theta1)| < 2 deg and |dtheta1| < 0.5 rad/s at t_final, arm from "
                         "rest at theta0 = 0",
            "convention": "furutagen" if convention is None else convention.name,
            "plant": self.plant.describe(),
        }


def default_speed_range(plant) -> float:
    """2.5 times the small-oscillation frequency: beyond the separatrix (2 omega) at hanging."""
    from furutagen.control.swingup import pendulum_constants

    J1, mgl, _ = pendulum_constants(plant.params)
    return 2.5 * math.sqrt(mgl / J1)


def basin(plant, controller, grid: int | tuple = 51, theta1_range=(-math.pi, math.pi),
          dtheta1_range=None, t_final: float = 5.0, method: str = "rk4", rtol=None, atol=None,
          step: float = 1e-3, jobs: int | None = None, max_steps: int = 500_000,
          progress=None, scheduler=None, chunk: int | None = None) -> BasinResult:
    """Map where ``controller`` (a furutagen LQR or swing-up controller) catches the pendulum.

    ``scheduler``/``chunk`` as in `furutagen.core.executor` (threads by default, or Dask).
    """
    from furutagen.codegen.engine import C_METHODS
    from furutagen.scale.closed_loop import controller_task, run_closed_loop_chunk
    from furutagen.core.executor import plan_chunks, run_tasks
    from furutagen.sim.simulation import default_tolerances
    from furutagen.sim.closed_loop import Encoders, captured

    n, m = (grid, grid) if isinstance(grid, int) else grid
    for k in (n, m):
        if isinstance(k, bool) or not isinstance(k, int) or not 1 <= k <= 2001:
            raise InputError(f"--grid must be an integer in [1, 2001], got {k!r}")
    if not (isinstance(t_final, (int, float)) and math.isfinite(t_final) and 0 < t_final <= 1000):
        raise InputError(f"--t-final must be in (0, 1000] s, got {t_final!r}")
    if method not in C_METHODS:
        raise InputError(f"unknown method {method!r}; choose from {', '.join(C_METHODS)}")
    if not (math.isfinite(step) and 1e-6 <= step <= 0.1):
        raise InputError(f"the rk4 step must lie in [1e-6, 0.1] s, got {step!r}")
    lo, hi = (float(v) for v in theta1_range)
    w = default_speed_range(plant) if dtheta1_range is None else None
    vlo, vhi = (-w, w) if dtheta1_range is None else (float(v) for v in dtheta1_range)
    for a, b, what in ((lo, hi, "theta1"), (vlo, vhi, "dtheta1")):
        if not (math.isfinite(a) and math.isfinite(b) and b > a):
            raise InputError(f"the {what} range must be two finite numbers lo < hi, got ({a!r}, {b!r})")
    theta1 = np.linspace(lo, hi, n, endpoint=(n == 1 or hi - lo < 2 * math.pi - 1e-12))
    if n > 1 and hi - lo >= 2 * math.pi - 1e-12:   # one full turn: do not count -pi and pi twice
        theta1 = lo + (hi - lo) * np.arange(n) / n
    dtheta1 = np.linspace(vlo, vhi, m) if m > 1 else np.array([0.5 * (vlo + vhi)])
    d_rtol, d_atol = default_tolerances("c", method)
    th, dth = np.meshgrid(theta1, dtheta1, indexing="ij")
    X0 = np.column_stack([np.zeros(n * m), th.ravel(), np.zeros(n * m), dth.ravel()])
    samples = math.ceil(t_final / controller.dt)
    chunks = plan_chunks(n * m, cost_per_run=2e-7 * samples * 4, chunk=chunk)
    ctask = controller_task(controller, Encoders())
    base = {"model": plant.model, "actuator": plant.actuator, "controller": ctask, "t_final": float(t_final),
            "method": method, "rtol": d_rtol if rtol is None else float(rtol),
            "atol": d_atol if atol is None else float(atol), "step": min(step, controller.dt),
            "max_steps": max_steps, "P": np.array([plant.params.vector()])}
    tasks = [{**base, "X0": X0[a:b]} for a, b in chunks]
    start = time.perf_counter()
    report = None if progress is None else (lambda done, total: progress(done / total))
    parts = run_tasks(run_closed_loop_chunk, tasks, scheduler, jobs, report)
    wall = time.perf_counter() - start
    final = np.concatenate([p["final"] for p in parts]).reshape(n, m, 4)
    failed = (np.concatenate([p["rc"] for p in parts]) != 0).reshape(n, m)
    cap = np.array([[(not failed[i, j]) and captured(final[i, j]) for j in range(m)] for i in range(n)])
    return BasinResult(theta1, dtheta1, cap, failed, final, controller.describe(), float(t_final), method,
                       wall, plant)
