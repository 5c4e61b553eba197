"""``furutagen.simulate``: a plant under an input, with a choice of engines.

The input ``u`` is in the actuator's unit (N m for a torque source, V for a DC motor) and is
either a SPEC (``zero``, ``pulse:AMP:WIDTH``, ``step:AMP:T0``, ``sine:AMP:FREQ_HZ``,
``csv:FILE``; see `furutagen.sim.torque`) or a callable ``u(t, x)`` (state feedback)::

    from furutagen.model.plant import preset_plant
    from furutagen.sim.simulation import simulate

    qube = preset_plant("qube2")
    r = simulate(qube, u="sine:2:1.3")                         # a voltage SPEC
    r = simulate(qube, x0=(0, 0.1, 0, 0),                      # state feedback, scipy engine
                 u=lambda t, x: -(2.0 * x[1] + 0.1 * x[3]))

Every engine saturates the input at ``u_max`` and restarts at the SPEC's breakpoints.

``idas``       SUNDIALS IDAS through CasADi, on the implicit model: states (q, v), algebraic
               accelerations a with ``M(q) a + C v + G + Ff - B tau = 0`` (index 1), exact
               Jacobians by CasADi's AD; the consistent initial accelerations ``M^-1 (B tau - h)``
               are computed exactly and given to IDAS (no IDACalcIC); error test on the states only.
``cvodes``     SUNDIALS CVODES (BDF, Newton) through CasADi on the explicit ODE.
``scipy``      ``scipy.integrate.solve_ivp`` (``method``: RK45, DOP853, Radau, LSODA, ...) on a
               numpy right-hand side: the baseline most users know.
``pinocchio``  Pinocchio's ABA on the plant's URDF, integrated by DOP853: the multibody reference
               (the role SimMechanics plays in the paper). Friction and motor as joint torques.
``c``          the generated C code (see `furutagen.codegen`).

A callable input needs an engine that calls Python at every step (``scipy``, ``pinocchio``); it
is the default for callables.

What the default tolerances guarantee, and no more: a final-state (and whole-trajectory) error
<= 1e-6 against DOP853 at 1e-13 on the paper's experiment (5 s) and on three held-out 3 s cases
(``tests/test_simulation.py``). They do not hold in general: on a free rigid state, cvodes is
2.2e-6 off at 5 s and most engines pass 1e-6 by 8 s, because the motion's sensitivity to its
initial state grows with time. ``accuracy=TOL`` asks for a final-state error instead (see
`simulate`): tolerances are tightened until two runs 10x apart agree to TOL
(``tests/test_accuracy.py`` checks the achieved error on held-out states up to 8 s).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from furutagen.core.errors import InputError, SolverError
from furutagen.model.params import PRESET_INFO, Params
from furutagen.sim.torque import Torque, parse_torque

ENGINES = ("idas", "cvodes", "scipy", "pinocchio", "c")
#: Engines that evaluate a Python callable input at every right-hand-side call.
CALLBACK_ENGINES = ("scipy", "pinocchio")
SCIPY_METHODS = ("RK45", "RK23", "DOP853", "Radau", "BDF", "LSODA")
C_METHODS = ("idas", "dopri", "rk4")
PAPER_X0 = (0.0, math.pi, 0.0, 0.0)
PAPER_TORQUE = "pulse:0.5:0.2"
STATE_NAMES = ("theta0", "theta1", "dtheta0", "dtheta1")

#: (rtol, atol) per engine: each meets a final-state error <= 1e-6 on the paper's experiment.
#: BDF methods (idas, cvodes) need tighter tolerances than Runge-Kutta for the same error.
DEFAULT_TOLERANCES = {
    "idas": (1e-11, 1e-11),           # error test on the states only (suppress_algebraic)
    "cvodes": (1e-11, 1e-11),
    "scipy": (1e-9, 1e-9),            # RK45, RK23, DOP853
    "scipy:Radau": (1e-10, 1e-10),
    "scipy:BDF": (1e-11, 1e-11),
    "scipy:LSODA": (1e-10, 1e-10),
    "pinocchio": (1e-9, 1e-9),
    "c": (1e-11, 1e-11),              # generated IDAS (its error test excludes accelerations)
    "c:idas": (1e-11, 1e-11),
    "c:dopri": (1e-9, 1e-9),
    "c:rk4": (1e-9, 1e-9),            # unused by rk4 (fixed 1 ms step)
}
CSV_HEADER = "t,theta0,theta1,dtheta0,dtheta1,u,tau,energy"
#: Output times closer than this (relative) to a breakpoint take the state at the breakpoint:
#: the state is continuous there, and no integrator can step across one ulp.
BREAKPOINT_SNAP = 1e-12


#: Step budget per input segment of every engine: enough for ``--t-final 5000`` of the paper
#: experiment (about 5e6 IDAS steps), still a bound on a run that stalls.
DEFAULT_MAX_STEPS = 10_000_000

def default_tolerances(engine: str, method: str | None = None) -> tuple[float, float]:
    """(rtol, atol) that meet a final-state error <= 1e-6 on the paper's experiment."""
    return DEFAULT_TOLERANCES.get(f"{engine}:{method}", DEFAULT_TOLERANCES.get(engine, (1e-9, 1e-9)))


@dataclass
class SimulationResult:
    """A trajectory on the output grid.

    Attributes
    ----------
    t : (N,) array, s
    x : (N, 4) array — (theta0, theta1, dtheta0, dtheta1), rad and rad/s, angles unwrapped
    u : (N,) array — the applied input after saturation, in the actuator's unit (N m or V);
        at a breakpoint, the value from that time on
    tau : (N,) array — the actuator's torque on the arm, N m
    energy : (N,) array — T + U with U = m1 g l1 (cos theta1 - 1), J
    stats : dict — solver statistics summed over segments (steps, evaluations, Jacobians)
    """

    engine: str
    plant: object
    x0: tuple
    input: str
    t_final: float
    rtol: float
    atol: float
    method: str | None
    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    tau: np.ndarray
    energy: np.ndarray
    stats: dict
    wall_time: float
    breakpoints: list = field(default_factory=list)
    controller: dict | None = None
    mode: np.ndarray | None = None     # closed loop: the controller's mode at each row
    accuracy: dict | None = None       # with simulate(accuracy=TOL): target, rtol, estimate, runs
    encoder_counts: int | None = None  # open loop with encoder_counts: what the encoder log quantises to

    @property
    def model(self) -> str:
        return self.plant.model

    @property
    def params(self) -> Params:
        return self.plant.params

    @property
    def final_state(self) -> np.ndarray:
        return self.x[-1]

    def to_csv(self, convention=None) -> str:
        """``t,theta0,theta1,dtheta0,dtheta1,u,tau,energy`` rows (states in ``convention``)."""
        x = self.x if convention is None else convention.states_out(self.x)
        table = np.column_stack([self.t, x, self.u, self.tau, self.energy])
        rows = [",".join(f"{v:.17g}" for v in row) for row in table]
        return CSV_HEADER + "\n" + "\n".join(rows) + "\n"

    def summary(self, convention=None) -> dict:
        x0 = np.array(self.x0) if convention is None else convention.states_out(np.array(self.x0))
        fs = self.final_state if convention is None else convention.states_out(self.final_state)
        out = {
            "engine": self.engine, "method": self.method, "model": self.model,
            "plant": self.plant.describe(),
            "convention": "furutagen" if convention is None else convention.name,
            "parameters": self.params.as_json(), "x0": x0.tolist(), "input": self.input,
            "input_unit": self.plant.input_unit,
            "t_final": self.t_final, "points": len(self.t), "rtol": self.rtol, "atol": self.atol,
            "breakpoints": self.breakpoints, "stats": self.stats, "wall_time_s": self.wall_time,
            "final_state": dict(zip(STATE_NAMES, fs.tolist())),
            "energy": {"initial": float(self.energy[0]), "final": float(self.energy[-1]),
                       "change": float(self.energy[-1] - self.energy[0]),
                       "max_abs_change": float(np.max(np.abs(self.energy - self.energy[0])))},
            "input_range": {"min": float(np.min(self.u)), "max": float(np.max(self.u)),
                            "saturated_fraction": float(np.mean(np.abs(self.u) >= self.params.u_max))},
        }
        if self.plant.actuator == "torque":
            out["torque"] = self.input  # the paper-era key, kept for torque-driven plants
        if self.controller is not None:
            out["controller"] = dict(self.controller)
            if convention is not None and "K" in self.controller:     # u = -K x in the file's states
                out["controller"]["K"] = [float(k) for k in convention.gain_out(self.controller["K"])]
        if self.accuracy is not None:
            out["accuracy"] = self.accuracy
        if self.encoder_counts is not None:
            out["encoder_counts"] = self.encoder_counts
        return out

    def encoder_log(self, convention=None) -> str:
        """``t,theta0,theta1,u`` with the angles as ``encoder_counts``-count encoders read them
        (rounded to whole counts of ``2 pi / N``, in ``convention``): the log a rig records and
        `furutagen identify` reads. Only for a run with ``encoder_counts``."""
        if self.encoder_counts is None:
            raise InputError("an encoder log needs encoder_counts")
        x = self.x if convention is None else convention.states_out(self.x)
        step = 2 * math.pi / self.encoder_counts
        q = np.round(x[:, :2] / step) * step
        rows = [f"{t:.17g},{a:.17g},{b:.17g},{u:.17g}" for t, (a, b), u in zip(self.t, q, self.u)]
        return "t,theta0,theta1,u\n" + "\n".join(rows) + "\n"


def validate_x0(x0) -> tuple:
    try:
        values = tuple(float(v) for v in x0)
    except (TypeError, ValueError):
        raise InputError(f"x0 must be four numbers th0,th1,dth0,dth1, got {x0!r}") from None
    if len(values) != 4:
        raise InputError(f"x0 must have 4 values (theta0, theta1, dtheta0, dtheta1), got {len(values)}")
    if not all(math.isfinite(v) for v in values):
        raise InputError(f"x0 values must be finite, got {list(values)}")
    if max(abs(v) for v in values) > 1e6:
        raise InputError(f"x0 values must be physically sensible (|value| <= 1e6 rad, rad/s), "
                         f"got {list(values)}")
    return values


MAX_POINTS = 20_000_000   # 4 states x 8 bytes x 2e7 = 640 MB for the trajectory alone


def _check_options(engine, method, t_final, points, rtol, atol):
    if engine not in ENGINES:
        raise InputError(f"unknown engine {engine!r}; known engines: {', '.join(ENGINES)}")
    if engine == "c" and method is not None and method not in C_METHODS:
        raise InputError(f"unknown method {method!r}; c engine methods: {', '.join(C_METHODS)}")
    if engine != "c" and method is not None and method not in SCIPY_METHODS:
        raise InputError(f"unknown method {method!r}; scipy methods: {', '.join(SCIPY_METHODS)}")
    if method is not None and engine not in ("scipy", "c"):
        raise InputError(f"--method applies to the scipy and c engines only, not {engine!r}")
    if isinstance(t_final, bool) or not (isinstance(t_final, (int, float)) and math.isfinite(t_final)
                                          and t_final > 0):
        raise InputError(f"t-final must be a finite time > 0, got {t_final!r}")
    if t_final > 1e6:
        raise InputError(f"t-final = {t_final:g} s is beyond what furutagen simulates (<= 1e6 s)")
    if isinstance(points, bool) or not isinstance(points, int) or points < 2:
        raise InputError(f"points must be an integer >= 2, got {points!r}")
    if points > MAX_POINTS:
        raise InputError(f"points = {points} would need {points * 56 / 2**30:.1f} GiB of output; "
                         f"at most {MAX_POINTS} points are written")
    for name, tol in (("rtol", rtol), ("atol", atol)):
        if not (math.isfinite(tol) and 1e-15 <= tol < 1):
            raise InputError(f"{name} must lie in [1e-15, 1), got {tol!r}")


# ----------------------------------------------------------------------------- engines

class _CasadiEngine:
    """IDAS (implicit, index-1 DAE) or CVODES (explicit ODE) through ``casadi.integrator``."""

    def __init__(self, plant, plugin: str, rtol: float, atol: float, max_steps: int):
        import casadi as ca

        cm = plant.casadi
        self.ca, self.plugin = ca, plugin
        t, w = ca.SX.sym("t"), ca.SX.sym("w", 3)                 # w = (offset, amp, freq)
        u = w[0] + w[1] * ca.sin(2 * math.pi * w[2] * t)
        x, n = cm.x, cm.dynamics.n
        p_all = ca.vertcat(cm.p, w)
        E = cm.expressions
        accel = ca.substitute(E["accel"], cm.u, u)
        if plugin == "idas":
            a = ca.SX.sym("a", n)
            alg = ca.mtimes(E["M"], a) + ca.mtimes(E["C"], x[n:]) + E["G"] + E["friction"] - E["B"] * E["tau"]
            self.dae = {"x": x, "z": a, "p": p_all, "t": t, "ode": ca.vertcat(x[n:], a),
                        "alg": ca.substitute(alg, cm.u, u)}
        else:
            self.dae = {"x": x, "p": p_all, "t": t, "ode": ca.vertcat(x[n:], accel)}
        self.accel = ca.Function("accel", [x, p_all, t], [accel])
        self.p = list(plant.params.vector())
        self.opts = {"abstol": atol, "reltol": rtol, "max_num_steps": max_steps}
        if plugin == "idas":
            # The accelerations follow from the state: keep them out of the error test, and
            # give IDAS the exact consistent values instead of asking IDACalcIC to search for
            # them (its line search fails on valid states, e.g. far from theta0 = 0).
            self.opts.update(suppress_algebraic=True, calc_ic=False)

    def integrate(self, x, a, b, seg, times):
        ca = self.ca
        grid = list(times) if len(times) and times[-1] == b else list(times) + [b]
        p = self.p + [seg.offset, seg.amp, seg.freq]
        opts = self.opts
        args = {"x0": x, "p": p}
        if self.plugin == "idas":
            accel = np.array(self.accel(x, p, a)).ravel()
            args["z0"] = accel
            n = len(accel)
            opts = {**opts, "init_xdot": [*x[n:], *accel]}   # consistent: xdot = (v, a)
        F = ca.integrator("F", self.plugin, self.dae, a, grid, opts)
        # SUNDIALS prints its own diagnostics to file descriptor 2 from C; catch them in a
        # temporary file during the call, so that a failure is one line that carries them.
        import os
        import sys
        import tempfile

        failure, said = None, ""
        with tempfile.TemporaryFile() as sink:
            try:
                sys.stderr.flush()
                saved = os.dup(2)
                os.dup2(sink.fileno(), 2)
            except (OSError, ValueError):  # no usable fd 2: nothing to catch
                saved = None
            try:
                out = F(**args)
            except RuntimeError as exc:
                failure = exc
            finally:
                if saved is not None:
                    os.dup2(saved, 2)
                    os.close(saved)
            sink.seek(0)
            said = sink.read().decode("utf-8", "replace")
        if failure is not None:
            raise SolverError(f"{self.plugin} failed between t = {a:g} and {b:g} s: "
                              f"{_solver_reason(str(failure), said)}") from None
        if said:  # a successful run's diagnostics are shown as SUNDIALS printed them
            sys.stderr.write(said)
        X = np.array(out["xf"]).T
        st = F.stats()
        stats = {"steps": st.get("nsteps", 0), "rhs_evals": st.get("nfevals", 0),
                 "jacobian_evals": st.get("nlinsetups", 0),
                 "error_test_failures": st.get("netfails", 0)}
        return X[: len(times)], X[-1], stats


def _solver_reason(text: str, said: str = "") -> str:
    """The SUNDIALS return code out of CasADi's error text and SUNDIALS' own words, on one line.

    ``said`` is what SUNDIALS printed to stderr during the call (e.g. "At t = 0 and h = 1.9e-11,
    the error test failed repeatedly or with |h| = hmin."); its lines are joined, once each.
    """
    import re

    found = re.search(r'\w+ returned "?[\w-]+"?', text)
    if found:
        reason = found.group(0)
    else:
        lines = [line.strip() for line in text.strip().splitlines() if line.strip()]
        reason = lines[-1] if lines else "unknown error"
    details = []
    for line in said.splitlines():
        line = re.sub(r"(,\s*)+,", ",", " ".join(line.split()))  # "At t = 1, , mxstep" -> "At t = 1, mxstep"
        if line and line not in details:
            details.append(line)
    return f"{reason} (SUNDIALS: {' '.join(details)})" if details else reason


class _ScipyEngine:
    """``solve_ivp`` on an explicit right-hand side ``f(t, x) -> xdot``.

    ``accel(q, dq, tau)`` gives the accelerations under the actuator torque; ``plant`` turns the
    input into that torque (saturation, motor) and supplies friction via ``accel``.
    """

    def __init__(self, accel: Callable, plant, method: str, rtol: float, atol: float,
                 max_steps: int):
        self.accel, self.plant, self.method = accel, plant, method
        self.rtol, self.atol, self.max_steps = rtol, atol, max_steps

    def integrate(self, x, a, b, seg, times, feedback=None):
        import warnings

        from scipy.integrate import solve_ivp

        plant, n = self.plant, len(x) // 2
        calls = [0]
        budget = 20 * self.max_steps  # right-hand-side calls; solve_ivp itself has no step limit

        def rhs(t, y):
            calls[0] += 1
            if calls[0] > budget:
                raise _Budget()
            u = feedback(t, y) if feedback is not None else float(seg.value(t))
            if not math.isfinite(u):    # a NaN input would make the step control shrink for ever
                raise SolverError(f"the input u(t, x) is {float(u)} at t = {t:.6g} s")
            tau = plant.torque(plant.saturate(u), y[n])
            return np.concatenate([y[n:], self.accel(y[:n], y[n:], float(tau))])

        # Judge the result, not the warnings: an implicit method (Radau, BDF) tries Newton
        # iterates far from the solution, which may overflow in the right-hand side; the method
        # rejects that step and retries smaller. Such warnings are recorded, and only named in the
        # reason when the run does fail or its solution is not finite.
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", RuntimeWarning)
            try:
                with np.errstate(over="warn", invalid="warn", divide="warn"):
                    sol = solve_ivp(rhs, (a, b), x, method=self.method, rtol=self.rtol,
                                    atol=self.atol, dense_output=True)
            except _Budget:
                raise SolverError(f"scipy {self.method}: more than {budget} right-hand-side evaluations "
                                  f"between t = {a:g} and {b:g} s (raise --max-steps)") from None
            except (FloatingPointError, np.linalg.LinAlgError, ValueError) as exc:
                raise SolverError(f"scipy {self.method} failed between t = {a:g} and {b:g} s: "
                                  f"{str(exc).splitlines()[0] if str(exc) else type(exc).__name__}"
                                  f"{_warned(caught)}") from None
        if not sol.success:
            raise SolverError(f"scipy {self.method} failed between t = {a:g} and {b:g} s: "
                              f"{sol.message}{_warned(caught)}")
        if not np.all(np.isfinite(sol.y[:, -1])):
            raise SolverError(f"scipy {self.method}: the solution became non-finite between "
                              f"t = {a:g} and {b:g} s{_warned(caught)}")
        X = sol.sol(times).T if len(times) else np.empty((0, len(x)))
        if len(times) and times[-1] == b:
            X[-1] = sol.y[:, -1]
        stats = {"steps": len(sol.t) - 1, "rhs_evals": int(sol.nfev), "jacobian_evals": int(sol.njev),
                 "lu_decompositions": int(sol.nlu)}
        return X, sol.y[:, -1], stats


def _warned(caught) -> str:
    """``" (numpy warned: ...)"`` naming the distinct RuntimeWarnings of a failed run, or ""."""
    texts = []
    for w in caught:
        text = str(w.message).splitlines()[0] if str(w.message) else type(w.message).__name__
        if text not in texts:
            texts.append(text)
    return f" (numpy warned: {'; '.join(texts[:3])})" if texts else ""


class _Budget(Exception):
    """Raised inside solve_ivp's right-hand side when the evaluation budget is spent."""


def _numeric_accel(plant):
    """``accel(q, dq, tau)`` of the hand/URDF model: ``M^-1 (B tau - C dq - G - Ff)``."""
    num = plant.numeric
    if hasattr(num, "accel"):   # the cached CasADi model (`furutagen.model.numeric.CasadiNumeric`)
        return num.accel
    B = num.B

    def accel(q, dq, tau):
        rhs = B * tau - num.Cdq(q, dq) - num.G(q) - plant.friction(dq)
        return np.linalg.solve(num.M(q), rhs)

    return accel


def _pinocchio_accel(plant):
    """Pinocchio's ABA on the plant's URDF; friction and the motor torque as joint torques."""
    from furutagen.model.multibody import PinocchioModel

    pin = PinocchioModel(plant.urdf, plant.params.g)

    def accel(q, dq, tau):
        return pin.aba(q, dq, np.array([tau, 0.0]) - plant.friction(dq))

    return accel


def python_engine(plant, engine: str, method, rtol: float, atol: float, max_steps: int):
    """The runner of a Python-side engine: ``integrate(x, a, b, segment, times)``."""
    if engine in ("idas", "cvodes"):
        return _CasadiEngine(plant, engine, rtol, atol, max_steps)
    if engine == "scipy":
        return _ScipyEngine(_numeric_accel(plant), plant, method, rtol, atol, max_steps)
    if engine == "pinocchio":
        return _ScipyEngine(_pinocchio_accel(plant), plant, "DOP853", rtol, atol, max_steps)
    raise InputError(f"{engine!r} is not a Python engine (idas, cvodes, scipy, pinocchio)")


def sample_times(t_final: float, dt: float) -> np.ndarray:
    """A controller's samples ``t_k = min(k dt, t_final)``, k = 0 .. ceil(t_final / dt) (as the C)."""
    samples = math.ceil(t_final / dt - 1e-9)
    t = np.minimum(np.arange(samples + 1) * dt, t_final)
    t[-1] = t_final
    return t


def output_grid(t_final: float, points: int) -> np.ndarray:
    """Uniform grid ``t_i = t_final i / (points - 1)``, computed as the generated C does."""
    t = t_final * np.arange(points, dtype=float) / (points - 1)
    t[-1] = t_final
    return t


def resolve_input(plant, u=None, torque=None, voltage=None):
    """The input as a `Torque` profile (SPEC) or a callable ``u(t, x)``.

    ``torque``/``voltage`` are SPECs that must match the plant's actuator (the CLI's flags);
    ``u`` is either kind. Default: the preset's experiment.
    """
    given = [(k, v) for k, v in (("u", u), ("torque", torque), ("voltage", voltage)) if v is not None]
    if len(given) > 1:
        raise InputError(f"give one input, not {' and '.join(k for k, _ in given)}")
    if torque is not None and plant.actuator != "torque":
        raise InputError(f"this plant ({plant.preset}, {plant.actuator}) is driven by voltage: "
                         f"give --voltage SPEC (V), not --torque")
    if voltage is not None and plant.actuator != "dcmotor":
        raise InputError(f"this plant ({plant.preset}, torque source) is driven by torque: give "
                         f"--torque SPEC (N m), not --voltage (or use a preset with a motor, e.g. qube2)")
    value = given[0][1] if given else PRESET_INFO[plant.preset].input_spec
    if isinstance(value, str):
        return parse_torque(value, plant.input_word)
    if isinstance(value, Torque) or callable(value):
        return value
    raise InputError(f"the input must be a SPEC string or a callable u(t, x), got {value!r}")


def simulate(plant="paper", x0=None, u=None, t_final: float | None = None, points: int | None = None,
             engine: str | None = None, rtol: float | None = None, atol: float | None = None,
             method: str | None = None, *, params: Params | None = None, torque=None, voltage=None,
             progress: Callable[[float], None] | None = None, max_steps: int = DEFAULT_MAX_STEPS,
             dt: float = 1e-3, controller=None, control_dt: float | None = None,
             encoder_counts: int | None = None, accuracy: float | None = None) -> SimulationResult:
    """Simulate a plant.

    Parameters
    ----------
    plant : Plant, or a model name ("paper", "rigid") used with ``params`` (default the paper preset)
    x0 : 4 numbers — (theta0, theta1, dtheta0, dtheta1), rad and rad/s; default the preset's
    u : the input: a SPEC string, a `Torque` profile, or a callable ``u(t, x) -> float`` in the
        actuator's unit (see the module docstring); default the preset's experiment
    torque, voltage : a SPEC that must match the plant's actuator (what the CLI flags give)
    t_final : s, default the preset's (a ``csv:FILE`` input: its own length)
    points : output grid size (uniform, incl. 0 and t_final), default 1001; with a controller the
        rows are the sample times, and ``points``, if given, must equal their number
    engine : one of `ENGINES` (default idas, or scipy for a callable input)
    method : scipy method (engine "scipy", default RK45) or c method (idas, dopri, rk4)
    rtol, atol : default `DEFAULT_TOLERANCES[engine]`
    progress : called with the fraction of simulated time done
    max_steps : step budget per segment of every engine (scipy: 20x this in evaluations)
    dt : largest step of the c engine's rk4 method, s (closed loop: at most ``control_dt``)
    controller : "lqr", "swingup" (the default design for ``control_dt``), a furutagen controller
        (`furutagen.control.make_controller(plant, kind, dt, q=, r=, settings=)` for your own
        weights or swing-up settings) or any callable ``u(t, x)``, run sampled every
        ``control_dt`` s with zero-order hold (see `furutagen.control.loop`); the rows are then the
        sample times, ``points`` does not apply. ``x`` is what the controller measures: the true
        state (angles unwrapped), or with ``encoder_counts`` the quantised angles and their
        filtered velocity estimates; the result's ``controller`` dict is summary.json's block
    control_dt : sample time, s (default the controller's, else 0.002 s); a furutagen controller
        is refused at any other sample time than the one it was designed for
    encoder_counts : quantise the measured angles to 2 pi / N and estimate the velocities (with a
        controller); open loop, the result's `SimulationResult.encoder_log` is the log such
        encoders record
    accuracy : a target final-state error (max abs over the four states, rad and rad/s) instead
        of ``rtol``/``atol``: see `ACCURACY_START`. The result's ``accuracy`` says what was done.

    Returns
    -------
    SimulationResult
    """
    from furutagen.model.plant import as_plant

    plant = as_plant(plant, params)
    if accuracy is not None:
        return _with_accuracy(accuracy, rtol, atol, dict(
            plant=plant, x0=x0, u=u, t_final=t_final, points=points, engine=engine, method=method,
            torque=torque, voltage=voltage, progress=progress, max_steps=max_steps, dt=dt,
            controller=controller, control_dt=control_dt, encoder_counts=encoder_counts))
    preset = PRESET_INFO[plant.preset]
    if isinstance(max_steps, bool) or not isinstance(max_steps, int) or not 1 <= max_steps <= 10**9:
        raise InputError(f"max-steps must be an integer in [1, 1e9], got {max_steps!r}")
    if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
        raise InputError(f"dt must be a finite step > 0, got {dt!r}")
    if controller is not None:
        return _closed_loop(plant, controller, control_dt, encoder_counts, x0, u, torque, voltage,
                            t_final, engine, rtol, atol, method, max_steps, dt, progress, points)
    points = 1001 if points is None else points
    if encoder_counts is not None and (isinstance(encoder_counts, bool) or not isinstance(encoder_counts, int)
                                       or not 4 <= encoder_counts <= 10**9):
        raise InputError(f"--encoder-counts must be an integer in [4, 1e9], got {encoder_counts!r}")
    profile = resolve_input(plant, u, torque, voltage)
    feedback = None if isinstance(profile, Torque) else profile
    if engine is None:
        engine = "idas" if feedback is None else "scipy"
    if feedback is not None and engine not in CALLBACK_ENGINES:
        raise InputError(f"a callable input u(t, x) runs on the {' or '.join(CALLBACK_ENGINES)} "
                         f"engines, not {engine!r}")
    if engine == "scipy" and method is None:
        method = "RK45"
    if t_final is None:    # a recorded input (csv:FILE) runs to its end, else the preset's experiment
        recorded = getattr(profile, "duration", None)
        t_final = recorded if recorded else preset.t_final
    x0 = validate_x0(preset.x0 if x0 is None else x0)
    d_rtol, d_atol = default_tolerances(engine, method)
    rtol = d_rtol if rtol is None else float(rtol)
    atol = d_atol if atol is None else float(atol)
    _check_options(engine, method, t_final, points, rtol, atol)
    if engine == "c" and (method or "idas") == "rk4" and t_final / dt > 1e10:
        raise InputError(f"--dt {dt:g} s over {t_final:g} s is {t_final / dt:.3g} rk4 steps; "
                         "more than 1e10 is refused")

    if engine == "c":
        from furutagen.codegen.engine import CEngine

        if plant.urdf_text is not None:
            raise InputError("the c engine runs the generated paper/rigid models, not URDF mechanics")
        runner = CEngine(plant, rtol, atol, max_steps, method or "idas", dt)
    else:
        runner = python_engine(plant, engine, method, rtol, atol, max_steps)

    t = output_grid(float(t_final), points)
    X = np.empty((points, 4))
    X[0] = x0
    stats: dict = {}
    state = np.array(x0, float)
    start = time.perf_counter()
    pieces = [(0.0, float(t_final), None)] if feedback is not None else profile.pieces(float(t_final))
    for a, b, seg in pieces:
        idx = np.nonzero((t > a) & (t <= b))[0]
        snap = idx[t[idx] - a <= BREAKPOINT_SNAP * max(1.0, abs(a))]
        X[snap] = state                       # an output on top of the breakpoint
        idx = idx[len(snap):]
        if b - a <= BREAKPOINT_SNAP * max(1.0, abs(a)):
            continue                          # a segment too short to integrate: nothing moves
        if feedback is not None:
            Xs, state, st = runner.integrate(state, a, b, seg, t[idx], feedback=feedback)
        else:
            Xs, state, st = runner.integrate(state, a, b, seg, t[idx])
        X[idx] = Xs
        for k, v in st.items():
            stats[k] = stats.get(k, 0) + int(v)
        if progress:
            progress(b / t_final)
    wall = time.perf_counter() - start
    if not np.all(np.isfinite(X)):
        raise SolverError(f"{engine}: the solution became non-finite")
    if feedback is not None:
        u_raw = np.array([feedback(ti, xi) for ti, xi in zip(t, X)], dtype=float)
        spec = getattr(feedback, "__name__", type(feedback).__name__)
    else:
        u_raw = profile.value(t)
        spec = profile.spec
    u_applied = plant.saturate(u_raw)
    tau = plant.torque(u_applied, X[:, 2])
    energy = _energy(plant, runner, X)
    stats["segments"] = len(pieces)
    return SimulationResult(engine, plant, x0, spec, float(t_final), rtol, atol, method, t, X,
                            u_applied, tau, energy, stats, wall, [a for a, _, _ in pieces[1:]],
                            encoder_counts=encoder_counts)


def _energy(plant, runner, X):
    """T + U of every row of X (N, 4): the C library's ``furuta_energy_rows`` when the run has
    one (no CasADi import), else the plant's CasADi ``energy`` mapped over the rows."""
    lib = getattr(runner, "lib", None)
    if lib is not None:
        import ctypes

        dbl = ctypes.POINTER(ctypes.c_double)
        rows = np.ascontiguousarray(X, dtype=float)
        p = np.array(plant.params.vector(), dtype=float)
        e = np.empty(len(rows))
        lib.furuta_energy_rows(rows.ctypes.data_as(dbl), len(rows), p.ctypes.data_as(dbl),
                               e.ctypes.data_as(dbl))
        return e
    return np.array(plant.casadi.energy.map(len(X))(X.T, plant.params.vector())).reshape(-1)


#: ``accuracy=TOL``: the first rtol (= atol) tried, as TOL times this factor. From the measured
#: error per tolerance on the paper experiment (README, Performance): explicit Runge-Kutta lands
#: within about 6 rtol of the reference, the BDF codes (IDAS, CVODES, scipy BDF/Radau/LSODA)
#: about 1e4 rtol. The start only saves runs; the check below decides.
ACCURACY_START = {"rk": 0.1, "bdf": 1e-4}
#: The tightest rtol the loop tries (scipy clamps below 100 machine epsilons).
ACCURACY_FLOOR = 1e-14


def _accuracy_family(engine, method):
    if engine == "c":
        return "rk" if method == "dopri" else "bdf"
    if engine == "scipy" and (method or "RK45") in ("Radau", "BDF", "LSODA"):
        return "bdf"
    return "rk" if engine in ("scipy", "pinocchio") else "bdf"


def _with_accuracy(target, rtol, atol, kwargs):
    """Tighten rtol = atol by 10x until two runs 10x apart agree to ``target`` at t_final.

    The tighter run is returned. Its error is about a tenth of the difference: measured on the
    held-out cases of ``tests/test_accuracy.py`` (rtol 1e-8 ... 1e-14, every engine), the final
    error falls by 6-10x per decade of rtol until round-off, so agreement to ``target`` leaves a
    margin of about 7x. (Agreement to target/10 would be safer still but is out of reach of the
    BDF codes for 1e-8 at 8 s even at rtol 1e-14.) Raises `SolverError` when `ACCURACY_FLOOR`
    is reached without agreement: the target cannot be certified for that run.
    """
    if rtol is not None or atol is not None:
        raise InputError("give --accuracy or --rtol/--atol, not both")
    if isinstance(target, bool) or not isinstance(target, (int, float)) or not (
            math.isfinite(target) and 1e-12 <= target < 1):
        raise InputError(f"accuracy must be a final-state error in [1e-12, 1), got {target!r}")
    engine, method = kwargs["engine"], kwargs["method"]
    if engine is None:
        engine = "scipy" if callable(kwargs["u"]) and not isinstance(kwargs["u"], (str, Torque)) else "idas"
        kwargs = {**kwargs, "engine": engine}
    if engine == "c" and (method or "idas") == "rk4":
        raise InputError("--accuracy picks tolerances; rk4 has a fixed step (--dt), not a tolerance")
    fam = _accuracy_family(engine, method)
    tol = min(default_tolerances(engine, method)[0], max(ACCURACY_FLOOR * 10, target * ACCURACY_START[fam]))
    tol = 10.0 ** math.floor(math.log10(tol) + 1e-9)      # a power of ten: readable summaries
    runs = []
    coarse = simulate(rtol=tol, atol=tol, **kwargs)
    runs.append({"rtol": tol})
    while True:
        fine_tol = tol / 10
        if fine_tol < ACCURACY_FLOOR * (1 - 1e-9):
            raise SolverError(f"--accuracy {target:g}: runs at rtol {tol:g} and tighter do not agree "
                              f"to {target:g} (last difference {runs[-1].get('difference', float('nan')):.3g}); "
                              "the motion is too sensitive for this horizon")
        fine = simulate(rtol=fine_tol, atol=fine_tol, **kwargs)
        diff = float(np.max(np.abs(fine.final_state - coarse.final_state)))
        runs.append({"rtol": fine_tol, "difference": diff})
        if diff <= target:
            fine.accuracy = {"target": float(target), "rtol": fine_tol, "atol": fine_tol,
                             "estimated_error": diff / 7, "difference": diff,
                             "rule": "the run at rtol = atol agrees with one at 10x the tolerance "
                                     "to the target at t_final (its error is about a tenth of that)",
                             "runs": runs}
            return fine
        tol, coarse = fine_tol, fine


def _closed_loop(plant, controller, control_dt, encoder_counts, x0, u, torque, voltage, t_final,
                 engine, rtol, atol, method, max_steps, dt, progress, points=None):
    """`simulate` with a controller: build it, then run the sampled loop on the chosen engine."""
    from furutagen.control.loop import CallableController, Encoders, closed_loop, make_controller
    from furutagen.control.lqr import DEFAULT_DT

    if any(v is not None for v in (u, torque, voltage)):
        raise InputError("give an open-loop input or a controller, not both")
    sample = control_dt if control_dt is not None else (getattr(controller, "dt", None) or DEFAULT_DT)
    if isinstance(controller, str):
        ctrl = make_controller(plant, controller, sample)
    elif hasattr(controller, "reset") and hasattr(controller, "kind"):
        ctrl = controller
        if control_dt is not None and control_dt != ctrl.dt:
            # its gain was designed for its own sample time: running it at another is a different
            # controller (make_controller designs one for the new dt)
            raise InputError(f"the {ctrl.kind} controller was designed for control-dt = {ctrl.dt!r} s, "
                             f"not {control_dt!r} s: make_controller(plant, {ctrl.kind!r}, {control_dt!r}) "
                             "designs one for that sample time")
    elif callable(controller):
        ctrl = CallableController(controller, sample)
    else:
        raise InputError(f"a controller is 'lqr', 'swingup', a furutagen controller or a callable "
                         f"u(t, x), got {controller!r}")
    preset = PRESET_INFO[plant.preset]
    x0 = preset.x0 if x0 is None else x0
    t_final = preset.t_final if t_final is None else t_final
    if points is not None and isinstance(t_final, (int, float)) and t_final > 0:
        rows = len(sample_times(float(t_final), ctrl.dt))
        if points != rows:   # the rows are the sample times: a matching count is no contradiction
            raise InputError(f"with a controller the rows are the {rows} sample times (t_final "
                             f"{t_final:g} s, control-dt {ctrl.dt:g} s): points (--points) must be {rows} or "
                             f"left out, got {points!r}")
    engine = engine or "idas"
    encoders = Encoders(encoder_counts)
    return closed_loop(plant, ctrl, x0, t_final, engine, encoders, rtol, atol, method, max_steps,
                       progress, step=dt)


def compare(a: SimulationResult, b: SimulationResult) -> dict:
    """Max abs difference per state (and energy) between two runs on the same grid."""
    if a.t.shape != b.t.shape or np.max(np.abs(a.t - b.t)) > 1e-12:
        raise InputError("runs to compare must share the output grid")
    err = {n: float(np.max(np.abs(a.x[:, i] - b.x[:, i]))) for i, n in enumerate(STATE_NAMES)}
    final = {n: float(abs(a.x[-1, i] - b.x[-1, i])) for i, n in enumerate(STATE_NAMES)}
    return {"a": _label(a), "b": _label(b), "max_abs_error": err, "final_abs_error": final,
            "max_abs_energy_difference": float(np.max(np.abs(a.energy - b.energy)))}


def _label(r: SimulationResult) -> str:
    return f"{r.model} ({r.engine}{'/' + r.method if r.method else ''})"
