"""Controllers as sampled systems, and the closed loop as the rig runs it.

Sampling (python-control's ``dt``, made explicit): at ``t_k = k dt`` the controller reads the
measurement, computes ``u_k`` and the plant holds it over ``[t_k, t_k+1)`` (zero-order hold);
the plant clips it at ``u_max``. The output rows are the sample times, each carrying the input
applied from that time on, so the plant can be re-simulated interval by interval from the log.

Measurement. By default the controller sees the true state. With ``encoder_counts = N`` both
angles are quantised to ``2 pi / N`` (as quadrature encoders are) and the velocities are
estimated from the quantised angles as on the rig: a backward difference through a first-order
low-pass filter, ``v_k = v_{k-1} + a ((q_k - q_{k-1}) / dt - v_{k-1})`` with
``a = dt / (dt + 1 / (2 pi f_c))`` (``f_c`` = ``velocity_cutoff_hz``, default 50 Hz); the filter
starts at rest (``v_0 = 0``).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from furutagen.core.errors import InputError

CAPTURE_ANGLE = math.radians(2.0)   # the basin's "captured": |wrap(theta1)| < 2 deg
CAPTURE_RATE = 0.5                  # and |dtheta1| < 0.5 rad/s


def wrap(angle):
    """Angle(s) into (-pi, pi]."""
    return math.pi - np.mod(math.pi - np.asarray(angle, dtype=float), 2 * math.pi)


class LQRController:
    """``u = -K (x - 0)`` with both angles wrapped to (-pi, pi] (the upright, any turn of the arm)."""

    kind = "lqr"

    def __init__(self, K, dt: float | None, design=None):
        self.K = np.asarray(K, dtype=float).ravel()
        self.dt = dt
        self.design = design
        self.mode = "catch"

    def reset(self) -> None:
        self.mode = "catch"

    def __call__(self, x) -> float:
        e = np.array([wrap(x[0]), wrap(x[1]), x[2], x[3]])
        return float(-self.K @ e)

    def describe(self) -> dict:
        return {"kind": self.kind, "K": self.K.tolist(), "dt": self.dt}


class SwingUpController:
    """Energy pumping plus arm centring, then the LQR inside the catch region (with hysteresis)."""

    kind = "swingup"

    def __init__(self, plant, K, dt: float | None, settings=None):
        from furutagen.control.swingup import default_settings, pendulum_constants

        self.settings = (settings or default_settings(plant)).validate()
        self.lqr = LQRController(K, dt)
        self.dt = dt
        self.J1, self.mgl, _ = pendulum_constants(plant.params)
        self.plant = plant
        self._p = plant.params.vector()
        self.mode = "swing"

    @property
    def K(self):
        return self.lqr.K

    def reset(self) -> None:
        self.mode = "swing"

    def energy(self, theta1, dtheta1) -> float:
        return 0.5 * self.J1 * dtheta1 ** 2 + self.mgl * (math.cos(theta1) - 1.0)

    def __call__(self, x) -> float:
        s = self.settings
        angle = float(wrap(x[1]))
        E = self.energy(x[1], x[3])
        near = abs(E - s.energy_ref) < s.catch_energy
        if self.mode == "swing" and abs(angle) < s.catch_angle and near:
            self.mode = "catch"
        elif self.mode == "catch" and abs(angle) > s.release_angle:
            self.mode = "swing"
        if self.mode == "catch":
            return self.lqr(x)
        pump = s.energy_gain * (s.energy_ref - E) * (-x[3] * math.cos(x[1]))
        centre = -s.centre_gain * float(wrap(x[0])) - s.centre_damping * x[2]
        accel = float(np.clip(pump + centre, -s.accel_limit, s.accel_limit))
        u = self.input_for_arm_acceleration(x, accel)
        return float(np.clip(u, -s.swing_limit, s.swing_limit))

    def input_for_arm_acceleration(self, x, accel: float) -> float:
        """The input that gives the arm the acceleration ``accel`` (collocated partial feedback
        linearization): the pendulum row of the model gives ddtheta1 for that arm acceleration,
        the arm row the torque, the actuator's inverse the input (motor: back-EMF added back)."""
        cm, p = self.plant.casadi, self._p
        M = np.array(cm.mass(x, p))
        h = np.array(cm.coriolis(x, p)) @ np.asarray(x[2:]) + np.array(cm.gravity(x, p)).ravel() \
            + self.plant.friction(np.asarray(x[2:]))
        dd1 = -(M[1, 0] * accel + h[1]) / M[1, 1]
        tau = M[0, 0] * accel + M[0, 1] * dd1 + h[0]
        q = self.plant.params
        if self.plant.actuator == "dcmotor":
            return tau * q.Rm / (q.eta * q.Kg * q.km) + q.Kg * q.km * x[2]
        return tau

    def describe(self) -> dict:
        return {"kind": self.kind, "K": self.K.tolist(), "dt": self.dt, "settings": self.settings.to_json()}


class CallableController:
    """Any ``u(t, x)`` run as a sampled controller."""

    kind = "callable"

    def __init__(self, fn, dt):
        self.fn, self.dt, self.t, self.mode = fn, dt, 0.0, "feedback"

    def reset(self) -> None:
        pass

    def __call__(self, x) -> float:
        return float(self.fn(self.t, np.asarray(x)))

    def describe(self) -> dict:
        return {"kind": self.kind, "name": getattr(self.fn, "__name__", type(self.fn).__name__),
                "dt": self.dt}


@dataclass
class Encoders:
    """What the controller measures (see the module docstring)."""

    counts: int | None = None
    cutoff_hz: float = 50.0
    _last: np.ndarray = field(default=None, repr=False)
    _v: np.ndarray = field(default=None, repr=False)

    def __post_init__(self):
        if self.counts is not None and (isinstance(self.counts, bool) or not isinstance(self.counts, int)
                                        or not 4 <= self.counts <= 10**9):
            raise InputError(f"--encoder-counts must be an integer in [4, 1e9], got {self.counts!r}")
        if not (math.isfinite(self.cutoff_hz) and self.cutoff_hz > 0):
            raise InputError(f"the velocity filter's cutoff must be > 0 Hz, got {self.cutoff_hz!r}")

    def describe(self) -> dict | None:
        if self.counts is None:
            return None
        return {"counts_per_rev": self.counts, "resolution_rad": 2 * math.pi / self.counts,
                "velocity_estimate": "filtered backward difference of the quantised angles",
                "cutoff_hz": self.cutoff_hz}

    def reset(self, x0) -> None:
        if self.counts is None:
            return
        self._last = self._quantise(np.asarray(x0[:2], dtype=float))
        self._v = np.zeros(2)

    def _quantise(self, q):
        step = 2 * math.pi / self.counts
        return np.round(q / step) * step

    def measure(self, x, dt: float) -> np.ndarray:
        if self.counts is None:
            return np.asarray(x, dtype=float)
        q = self._quantise(np.asarray(x[:2], dtype=float))
        a = dt / (dt + 1.0 / (2 * math.pi * self.cutoff_hz))
        self._v = self._v + a * ((q - self._last) / dt - self._v)
        self._last = q
        return np.concatenate([q, self._v])


def make_controller(plant, kind, dt, q=None, r=None, settings=None):
    """A furutagen controller by name ("lqr", "swingup") with the default or given design."""
    from furutagen.control.lqr import design_lqr

    if kind not in ("lqr", "swingup"):
        raise InputError(f"unknown controller {kind!r}; known controllers: lqr, swingup")
    design = design_lqr(plant, q, r, dt, dt_option="--control-dt")
    if kind == "lqr":
        return LQRController(design.K, dt, design)
    return SwingUpController(plant, design.K, dt, settings)


def captured(x) -> bool:
    """The basin's criterion at the end of a run: near the upright and nearly at rest."""
    return bool(abs(wrap(x[1])) < CAPTURE_ANGLE and abs(x[3]) < CAPTURE_RATE)


def settled_time(t, x):
    """First time from which the pendulum stays captured (`captured`) to the end, or None."""
    ok = (np.abs(wrap(x[:, 1])) < CAPTURE_ANGLE) & (np.abs(x[:, 3]) < CAPTURE_RATE)
    if not ok[-1]:
        return None
    bad = np.nonzero(~ok)[0]
    return float(t[bad[-1] + 1]) if len(bad) else float(t[0])


def closed_loop(plant, controller, x0, t_final: float, engine: str = "idas",
                encoders: Encoders | None = None, rtol=None, atol=None, method=None,
                max_steps: int = 500_000, progress=None, step: float = 1e-3):
    """Run ``controller`` sampled every ``controller.dt`` on ``plant`` (see the module docstring).

    ``engine`` is a Python engine (idas, cvodes, scipy, pinocchio: the loop runs here, one
    integration per sample interval) or ``c`` (the generated controller and loop,
    ``furuta_closed_loop``, method dopri by default; ``step`` is rk4's largest step, s, taken no
    longer than the sample time). Returns a
    `furutagen.sim.simulation.SimulationResult` whose rows are the sample times, with ``controller``
    (the summary block) and ``mode`` (per row) filled in.
    """
    from furutagen.sim.simulation import SimulationResult, _check_options, default_tolerances, sample_times, validate_x0

    dt = controller.dt
    if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
        raise InputError(f"--control-dt must be a sample time > 0, got {dt!r}")
    if engine not in ("idas", "cvodes", "scipy", "pinocchio", "c"):
        raise InputError(f"the sampled closed loop runs on the idas, cvodes, scipy, pinocchio and c "
                         f"engines, not {engine!r}")
    if method is None:
        method = {"scipy": "RK45", "c": "dopri"}.get(engine)
    d_rtol, d_atol = default_tolerances(engine, method)
    rtol = d_rtol if rtol is None else float(rtol)
    atol = d_atol if atol is None else float(atol)
    _check_options(engine, method if engine in ("scipy", "c") else None, t_final, 2, rtol, atol)
    samples = math.ceil(t_final / dt - 1e-9)     # the rows: one per sample, whatever --points says
    if samples > 5_000_000:
        raise InputError(f"{samples} control samples (t-final / control-dt) are more than 5e6")
    x0 = validate_x0(x0)
    encoders = encoders or Encoders()
    t = sample_times(t_final, dt)
    start = time.perf_counter()
    if engine == "c":
        X, U, modes, stats = _run_c(plant, controller, encoders, x0, t_final, method, rtol, atol, max_steps,
                                    step)
    else:
        X, U, modes, stats = _run_python(plant, controller, encoders, x0, t, engine, method, rtol, atol,
                                         max_steps, progress)
    wall = time.perf_counter() - start
    if not np.all(np.isfinite(X)):
        from furutagen.core.errors import SolverError
        raise SolverError(f"{engine}: the closed loop became non-finite")
    tau = plant.torque(U, X[:, 2])
    energy = np.array(plant.casadi.energy.map(len(t))(X.T, plant.params.vector())).reshape(-1)
    stats["samples"] = len(t) - 1
    summary = summarize(plant, controller, encoders, t, X, U, modes)
    result = SimulationResult(engine, plant, tuple(x0), f"controller:{controller.kind}", float(t_final),
                              rtol, atol, method, t, X, U, tau, energy, stats, wall, [], summary)
    result.mode = np.array(modes)
    return result


def _run_python(plant, controller, encoders, x0, t, engine, method, rtol, atol, max_steps, progress):
    """The loop in Python: measure, control, hold, integrate one interval, for every sample."""
    from furutagen.sim.simulation import python_engine
    from furutagen.sim.torque import Segment

    runner = python_engine(plant, engine, method, rtol, atol, max_steps)
    dt, samples = controller.dt, len(t) - 1
    X = np.empty((samples + 1, 4))
    U = np.empty(samples + 1)
    modes = []
    state = np.array(x0, dtype=float)
    controller.reset()
    encoders.reset(state)
    stats: dict = {}
    for k in range(samples + 1):
        X[k] = state
        if isinstance(controller, CallableController):
            controller.t = t[k]
        U[k] = float(plant.saturate(controller(encoders.measure(state, dt))))
        if not math.isfinite(U[k]):
            from furutagen.core.errors import SolverError
            raise SolverError(f"the controller returned {float(U[k])} at t = {t[k]:.6g} s")
        modes.append(controller.mode)
        if k == samples:
            break
        a, b = t[k], t[k + 1]
        _, state, st = runner.integrate(state, a, b, Segment(a, b, U[k]), np.array([b]))
        for key, v in st.items():
            stats[key] = stats.get(key, 0) + int(v)
        if progress and k % 200 == 0:
            progress(b / t[-1])
    return X, U, modes, stats


def _run_c(plant, controller, encoders, x0, t_final, method, rtol, atol, max_steps, step):
    """The loop in the generated C (``furuta_closed_loop``): the same controller and semantics."""
    import ctypes

    from furutagen.codegen.engine import C_METHODS, _Options, _ptr, _Stats, _bind_control, c_controller, load
    from furutagen.core.errors import SolverError

    lib = _bind_control(load(plant.model, plant.actuator))
    c = c_controller(controller, encoders)
    opt = _Options(C_METHODS[method], rtol, atol, min(step, controller.dt), max_steps)
    n = int(lib.furuta_closed_loop_samples(float(t_final), float(controller.dt))) + 1
    X, U, xf = np.zeros((n, 4)), np.zeros(n), np.zeros(4)
    modes = (ctypes.c_int * n)()
    st, err = _Stats(), ctypes.create_string_buffer(512)
    x0a, p = np.array(x0, dtype=float), np.array(plant.params.vector(), dtype=float)
    rc = lib.furuta_closed_loop(_ptr(x0a), _ptr(p), ctypes.byref(c), float(t_final), ctypes.byref(opt),
                                _ptr(X), _ptr(U), modes, _ptr(xf), ctypes.byref(st), err, len(err))
    if rc != 0:
        raise SolverError(f"c engine closed loop: {err.value.decode(errors='replace')}")
    names = {0: "swing", 1: "catch"}
    mode = [names[m] for m in modes] if controller.kind == "swingup" else ["catch"] * n
    stats = {"steps": st.steps, "rhs_evals": st.rhs_evals, "jacobian_evals": st.jac_evals,
             "error_test_failures": st.rejected}
    return X, U, mode, stats


def summarize(plant, controller, encoders, t, X, U, modes) -> dict:
    """The ``controller`` block of summary.json."""
    catch = None
    if controller.kind == "swingup" and modes[-1] == "catch":
        swings = [i for i, m in enumerate(modes) if m == "swing"]
        catch = float(t[swings[-1] + 1]) if swings else float(t[0])
    u_max = plant.params.u_max
    return {**controller.describe(), "u_max": None if math.isinf(u_max) else u_max,
            "input_unit": plant.input_unit, "hold": "zero-order hold, input applied at the sample times",
            "catch_time": catch, "settled_time": settled_time(t, X),
            "captured_at_end": captured(X[-1]),
            "peak_u": float(np.max(np.abs(U))), "saturated_fraction": float(np.mean(np.abs(U) >= u_max)),
            "arm_excursion": float(np.max(np.abs(X[:, 0] - X[0, 0]))),
            "encoders": encoders.describe()}
