"""``furutagen.simulate``: the pendulum under a torque profile, with a choice of engines.

Engines (all restart at the torque's breakpoints, integrating segment by segment):

``idas``       SUNDIALS IDAS through CasADi, on the implicit model: states (q, v), algebraic
               accelerations a with ``M(q) a + C v + G + D v - B tau = 0`` (index 1), exact
               Jacobians by CasADi's AD, consistent initial values by IDACalcIC, the error test on
               the states only (the accelerations follow from them). The default.
``cvodes``     SUNDIALS CVODES (BDF, Newton) through CasADi on the explicit ODE.
``scipy``      ``scipy.integrate.solve_ivp`` (``method``: RK45, DOP853, Radau, LSODA, ...) on a
               numpy right-hand side: the baseline most users know.
``pinocchio``  Pinocchio's ABA on the model's URDF, integrated by DOP853: the multibody reference
               (the role SimMechanics plays in the paper). Damping is added as a joint torque.
``c``          the generated C code (see `furutagen.codegen`), when available.

Default tolerances per engine are chosen so that the final state of the paper's experiment is
within 1e-6 of a very tight reference (``tests/test_simulation.py`` measures it).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from .errors import InputError, SolverError
from .params import PRESETS, Params
from .torque import Torque, parse_torque

ENGINES = ("idas", "cvodes", "scipy", "pinocchio", "c")
SCIPY_METHODS = ("RK45", "RK23", "DOP853", "Radau", "BDF", "LSODA")
PAPER_X0 = (0.0, math.pi, 0.0, 0.0)
PAPER_TORQUE = "pulse:0.5:0.2"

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


def default_tolerances(engine: str, method: str | None = None) -> tuple[float, float]:
    """(rtol, atol) that meet a final-state error <= 1e-6 on the paper's experiment."""
    return DEFAULT_TOLERANCES.get(f"{engine}:{method}", DEFAULT_TOLERANCES.get(engine, (1e-9, 1e-9)))
CSV_HEADER = "t,theta0,theta1,dtheta0,dtheta1,tau,energy"


@dataclass
class SimulationResult:
    """A trajectory on the output grid.

    Attributes
    ----------
    t : (N,) array, s
    x : (N, 4) array — (theta0, theta1, dtheta0, dtheta1), rad and rad/s, angles unwrapped
    tau : (N,) array, N m
    energy : (N,) array — T + U with U = m1 g l1 (cos theta1 - 1), J
    stats : dict — solver statistics summed over segments (steps, evaluations, Jacobians)
    """

    engine: str
    model: str
    params: Params
    x0: tuple
    torque: str
    t_final: float
    rtol: float
    atol: float
    method: str | None
    t: np.ndarray
    x: np.ndarray
    tau: np.ndarray
    energy: np.ndarray
    stats: dict
    wall_time: float
    breakpoints: list = field(default_factory=list)

    @property
    def final_state(self) -> np.ndarray:
        return self.x[-1]

    def to_csv(self) -> str:
        table = np.column_stack([self.t, self.x, self.tau, self.energy])
        rows = [",".join(f"{v:.17g}" for v in row) for row in table]
        return CSV_HEADER + "\n" + "\n".join(rows) + "\n"

    def summary(self) -> dict:
        return {
            "engine": self.engine, "method": self.method, "model": self.model,
            "parameters": self.params.as_dict(), "x0": list(self.x0), "torque": self.torque,
            "t_final": self.t_final, "points": len(self.t), "rtol": self.rtol, "atol": self.atol,
            "breakpoints": self.breakpoints, "stats": self.stats, "wall_time_s": self.wall_time,
            "final_state": dict(zip(("theta0", "theta1", "dtheta0", "dtheta1"),
                                    self.final_state.tolist())),
            "energy": {"initial": float(self.energy[0]), "final": float(self.energy[-1]),
                       "change": float(self.energy[-1] - self.energy[0]),
                       "max_abs_change": float(np.max(np.abs(self.energy - self.energy[0])))},
        }


def validate_x0(x0) -> tuple:
    try:
        values = tuple(float(v) for v in x0)
    except (TypeError, ValueError):
        raise InputError(f"x0 must be four numbers th0,th1,dth0,dth1, got {x0!r}") from None
    if len(values) != 4:
        raise InputError(f"x0 must have 4 values (theta0, theta1, dtheta0, dtheta1), got {len(values)}")
    if not all(math.isfinite(v) for v in values):
        raise InputError(f"x0 values must be finite, got {list(values)}")
    return values


C_METHODS = ("idas", "dopri", "rk4")


def _check_options(engine, method, t_final, points, rtol, atol):
    if engine not in ENGINES:
        raise InputError(f"unknown engine {engine!r}; known engines: {', '.join(ENGINES)}")
    if engine == "c" and method is not None and method not in C_METHODS:
        raise InputError(f"unknown method {method!r}; c engine methods: {', '.join(C_METHODS)}")
    if engine != "c" and method is not None and method not in SCIPY_METHODS:
        raise InputError(f"unknown method {method!r}; scipy methods: {', '.join(SCIPY_METHODS)}")
    if not (isinstance(t_final, (int, float)) and math.isfinite(t_final) and t_final > 0):
        raise InputError(f"t-final must be a finite time > 0, got {t_final!r}")
    if not isinstance(points, int) or points < 2:
        raise InputError(f"points must be an integer >= 2, got {points!r}")
    for name, tol in (("rtol", rtol), ("atol", atol)):
        if not (math.isfinite(tol) and 0 < tol < 1):
            raise InputError(f"{name} must lie in (0, 1), got {tol!r}")


# ----------------------------------------------------------------------------- engines

class _CasadiEngine:
    """IDAS (implicit, index-1 DAE) or CVODES (explicit ODE) through ``casadi.integrator``."""

    def __init__(self, cm, params: Params, plugin: str, rtol: float, atol: float, max_steps: int):
        import casadi as ca

        self.ca, self.plugin = ca, plugin
        t, u = ca.SX.sym("t"), ca.SX.sym("u", 3)                 # u = (offset, amp, freq)
        tau = u[0] + u[1] * ca.sin(2 * math.pi * u[2] * t)
        x, n = cm.x, cm.dynamics.n
        p_all = ca.vertcat(cm.p, u)
        if plugin == "idas":
            a = ca.SX.sym("a", n)
            E = cm.expressions
            alg = ca.mtimes(E["M"], a) + ca.mtimes(E["C"], x[n:]) + E["G"] \
                + ca.mtimes(E["D"], x[n:]) - E["B"] * cm.tau
            self.dae = {"x": x, "z": a, "p": p_all, "t": t, "ode": ca.vertcat(x[n:], a),
                        "alg": ca.substitute(alg, cm.tau, tau)}
        else:
            self.dae = {"x": x, "p": p_all, "t": t,
                        "ode": ca.substitute(cm.expressions["f"], cm.tau, tau)}
        self.accel = ca.Function("accel", [x, p_all, t], [ca.substitute(cm.expressions["accel"], cm.tau, tau)])
        self.p = list(params.vector())
        self.opts = {"abstol": atol, "reltol": rtol, "max_num_steps": max_steps}
        if plugin == "idas":  # the accelerations follow from the state: keep them out of the error test
            self.opts["suppress_algebraic"] = True

    def integrate(self, x, a, b, seg, times):
        ca = self.ca
        grid = list(times) if len(times) and times[-1] == b else list(times) + [b]
        p = self.p + [seg.offset, seg.amp, seg.freq]
        F = ca.integrator("F", self.plugin, self.dae, a, grid, self.opts)
        args = {"x0": x, "p": p}
        if self.plugin == "idas":
            args["z0"] = self.accel(x, p, a)  # consistent guess; IDACalcIC refines it
        try:
            out = F(**args)
        except RuntimeError as exc:
            raise SolverError(f"{self.plugin} failed between t = {a:g} and {b:g} s: "
                              f"{_solver_reason(str(exc))}") from None
        X = np.array(out["xf"]).T
        st = F.stats()
        stats = {"steps": st.get("nsteps", 0), "rhs_evals": st.get("nfevals", 0),
                 "jacobian_evals": st.get("nlinsetups", 0),
                 "error_test_failures": st.get("netfails", 0)}
        return X[: len(times)], X[-1], stats


def _solver_reason(text: str) -> str:
    """The SUNDIALS return code out of CasADi's error text (e.g. 'IDASolve returned "IDA_TOO_MUCH_WORK"')."""
    import re

    found = re.search(r'\w+ returned "?[\w-]+"?', text)
    if found:
        return found.group(0)
    lines = [line.strip() for line in text.strip().splitlines() if line.strip()]
    return lines[-1] if lines else "unknown error"


class _ScipyEngine:
    """``solve_ivp`` on an explicit right-hand side ``f(t, x) -> xdot``."""

    def __init__(self, accel: Callable, method: str, rtol: float, atol: float):
        self.accel, self.method, self.rtol, self.atol = accel, method, rtol, atol

    def integrate(self, x, a, b, seg, times):
        from scipy.integrate import solve_ivp

        n = len(x) // 2

        def rhs(t, y):
            return np.concatenate([y[n:], self.accel(y[:n], y[n:], float(seg.value(t)))])

        sol = solve_ivp(rhs, (a, b), x, method=self.method, rtol=self.rtol, atol=self.atol,
                        dense_output=True)
        if not sol.success:
            raise SolverError(f"scipy {self.method} failed between t = {a:g} and {b:g} s: {sol.message}")
        X = sol.sol(times).T if len(times) else np.empty((0, len(x)))
        if len(times) and times[-1] == b:
            X[-1] = sol.y[:, -1]
        stats = {"steps": len(sol.t) - 1, "rhs_evals": int(sol.nfev), "jacobian_evals": int(sol.njev),
                 "lu_decompositions": int(sol.nlu)}
        return X, sol.y[:, -1], stats


def output_grid(t_final: float, points: int) -> np.ndarray:
    """Uniform grid ``t_i = t_final i / (points - 1)``, computed as the generated C does."""
    t = t_final * np.arange(points, dtype=float) / (points - 1)
    t[-1] = t_final
    return t


def simulate(model: str = "paper", params: Params | None = None, x0=PAPER_X0,
             torque: str | Torque = PAPER_TORQUE, t_final: float = 5.0, points: int = 1001,
             engine: str = "idas", rtol: float | None = None, atol: float | None = None,
             method: str | None = None, dynamics=None,
             progress: Callable[[float], None] | None = None,
             max_steps: int = 500_000, dt: float = 1e-3) -> SimulationResult:
    """Simulate the pendulum.

    Parameters
    ----------
    model : {"paper", "rigid"}
    params : Params, default the paper preset
    x0 : 4 numbers — (theta0, theta1, dtheta0, dtheta1), rad and rad/s; default hanging at rest
    torque : SPEC string or `Torque`, default the paper's 0.5 N m pulse for 0.2 s
    t_final : s;  points : output grid size (uniform, including 0 and t_final)
    engine : one of `ENGINES`;  method : scipy method (engine "scipy", default RK45)
    rtol, atol : default `DEFAULT_TOLERANCES[engine]`
    dynamics : a `Dynamics` to use instead of the hand model (e.g. from a URDF)
    progress : called with the fraction of simulated time done
    max_steps : step budget per segment of the SUNDIALS engines (idas, cvodes, c)
    dt : fixed step of the c engine's rk4 method, s

    Returns
    -------
    SimulationResult
    """
    from .derivation import derive

    params = params or PRESETS["paper"]
    if engine == "scipy" and method is None:
        method = "RK45"
    d_rtol, d_atol = default_tolerances(engine, method)
    rtol = d_rtol if rtol is None else float(rtol)
    atol = d_atol if atol is None else float(atol)
    _check_options(engine, method, t_final, points, rtol, atol)
    if method is not None and engine not in ("scipy", "c"):
        raise InputError(f"--method applies to the scipy and c engines only, not {engine!r}")
    x0 = validate_x0(x0)
    if not isinstance(max_steps, int) or max_steps < 1:
        raise InputError(f"max-steps must be a positive integer, got {max_steps!r}")
    profile = parse_torque(torque) if isinstance(torque, str) else torque
    dyn = dynamics if dynamics is not None else derive(model).dynamics

    from . import casadi_model

    cm = casadi_model.build(dyn)
    if engine in ("idas", "cvodes"):
        runner = _CasadiEngine(cm, params, engine, rtol, atol, max_steps)
    elif engine == "scipy":
        from .numeric import NumericModel

        num = NumericModel(dyn, params)
        runner = _ScipyEngine(num.forward, method, rtol, atol)
    elif engine == "pinocchio":
        runner = _pinocchio_engine(model, params, dyn, rtol, atol)
    else:
        from .codegen.engine import CEngine

        if dynamics is not None:
            raise InputError("the c engine runs the generated paper/rigid models, not a custom Dynamics")
        if not (math.isfinite(dt) and dt > 0):
            raise InputError(f"dt must be > 0, got {dt!r}")
        runner = CEngine(params, model, rtol, atol, max_steps, method or "idas", dt)

    t = output_grid(float(t_final), points)
    X = np.empty((points, 4))
    X[0] = x0
    stats: dict = {}
    state = np.array(x0, float)
    start = time.perf_counter()
    pieces = profile.pieces(float(t_final))
    for a, b, seg in pieces:
        mask = (t > a) & (t <= b)
        idx = np.nonzero(mask)[0]
        Xs, state, st = runner.integrate(state, a, b, seg, t[idx])
        X[idx] = Xs
        for k, v in st.items():
            stats[k] = stats.get(k, 0) + int(v)
        if progress:
            progress(b / t_final)
    wall = time.perf_counter() - start
    if not np.all(np.isfinite(X)):
        raise SolverError(f"{engine}: the solution became non-finite")
    p = params.vector()
    energy = np.array(cm.energy.map(points)(X.T, p)).reshape(-1)
    stats["segments"] = len(pieces)
    return SimulationResult(engine, model, params, x0, profile.spec, float(t_final), rtol, atol,
                            method, t, X, profile.value(t), energy, stats, wall,
                            [a for a, _, _ in pieces[1:]])


def _pinocchio_engine(model: str, params: Params, dyn, rtol, atol):
    """Pinocchio's ABA on the URDF of ``model``, integrated by DOP853; damping as joint torque."""
    from .multibody import PinocchioModel
    from .urdf import prototype_urdf

    pin = PinocchioModel(prototype_urdf(params, model), params.g)
    damping = np.array([params.b0, params.b1])

    def accel(q, dq, tau):
        return pin.aba(q, dq, np.array([tau, 0.0]) - damping * dq)

    return _ScipyEngine(accel, "DOP853", rtol, atol)


def compare(a: SimulationResult, b: SimulationResult) -> dict:
    """Max abs difference per state (and torque, energy) between two runs on the same grid."""
    if a.t.shape != b.t.shape or np.max(np.abs(a.t - b.t)) > 1e-12:
        raise InputError("runs to compare must share the output grid")
    names = ("theta0", "theta1", "dtheta0", "dtheta1")
    err = {n: float(np.max(np.abs(a.x[:, i] - b.x[:, i]))) for i, n in enumerate(names)}
    final = {n: float(abs(a.x[-1, i] - b.x[-1, i])) for i, n in enumerate(names)}
    return {"a": _label(a), "b": _label(b), "max_abs_error": err, "final_abs_error": final,
            "max_abs_energy_difference": float(np.max(np.abs(a.energy - b.energy)))}


def _label(r: SimulationResult) -> str:
    return f"{r.model} ({r.engine}{'/' + r.method if r.method else ''})"
