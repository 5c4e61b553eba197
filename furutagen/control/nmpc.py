"""Nonlinear model predictive control: a receding-horizon swing-up and balance, solved every sample.

The problem at each sample (measured state ``x̂``), on the sampled plant (a rotary chain of n >= 1
links: ``x = (theta0, theta1 .. thetan, dtheta0 .. dthetan)``, nx = 2 (n + 1) numbers)::

    min  sum_{i<N} l(x_i, u_i) + V_N(x_N)
    s.t. x_0 = x̂,   x_{i+1} = Phi(x_i, u_i)   (RK4, ``substeps`` steps over ``dt``, u held),
         |u_i| <= u_max,   |theta0_i| <= arm_limit,
    l = q0 theta0^2 + q1 sum_k (sin^2 phi_k + (1 - cos phi_k)^2) + q2 dtheta0^2 + q3 sum_k dthetak^2 + r u^2

with ``phi_k = theta1 + ... + thetak`` link k's absolute angle from the upward vertical (for the
single pendulum ``phi_1 = theta1``; ``sin^2 + (1 - cos)^2 = 2 (1 - cos phi)``: periodic in each
link's angle, zero only with every link upright). Each further link repeats link 1's weights, as
the LQR's defaults do (`furutagen.control.lqr.default_weights`).

The terminal cost ``V_N`` is one of two (``NMPCSettings.terminal_cost``; `terminal_cost_for`
picks the plant's default):

- ``"stage"``: ``w_N l(x_N, 0)``, the single pendulum's (its swing-up from hanging was tuned on it);
- ``"riccati"``: ``x_N' P x_N``, P the discrete Riccati solution of the sampled plant linearised
  at the all-up point (the same RK4 map Phi) with the stage cost's own quadratic part
  (``Q = Hessian_x(l) / 2`` there, ``R = r``): the infinite-horizon LQR cost-to-go of this stage
  cost. Near the upright the short horizon then plans as if it were infinite, which is what
  holds an unstable chain: the stage terminal of the single pendulum's weights does not hold
  the double (measured, docs/chains-control.md). P is the nominal plant's, a number of the design.

With the Riccati terminal the QP's Hessian is the exact one unconvexified (``convexify =
"none"``): near the upright, where that terminal is meant to work, the stage cost and P make it
positive definite, and CasADi's block eigen-clip failed there on the double (its eigenvalue
iteration; the solver then returns its guess with 0 iterations, the plan runs open loop, and the
double, held to 0.1 degree at 2 s, was no longer solved for from 2.65 s and fell; "regularize"
lost it at once; measured). A
sample whose QP fails is counted (``solver_failures``) and applies the shifted plan's input.

Multiple shooting: the decision vector is ``w = (x_0, u_0, x_1, u_1, ..., x_{N-1}, u_{N-1}, x_N)``
((nx + 1) N + nx numbers: 5 N + 4 for the single pendulum), the constraints
``g = (x_0 - x̂, x_1 - Phi(x_0, u_0), ...)`` (nx (N + 1)).

Solver: CasADi's ``sqpmethod`` with the ``qrqp`` QP solver, at most ``max_iter`` SQP iterations
per sample (an iteration cap, not a tolerance, bounds the time: ``max_iter = 1`` is the
real-time iteration). Why these: both are CasADi's own C (no IPOPT, no external library), so
CasADi generates the whole solver as self-contained C with fixed work arrays
(`furutagen.codegen.nmpc`); qrqp is an active-set QP solver on sparse QR factorizations, exact
on the small banded QPs here and deterministic (the same iterations in Python and in C). The
Hessian is the exact one, convexified (eigenvalue clipping of each block, or regularization) so the QP stays convex.

Warm start (the same in Python and C): after each solve the primal and dual solutions are shifted
one stage (the last stage repeated). At the first sample the state blocks are the measured state
and the inputs ``kick * u_max`` — the hanging state at rest is a stationary point of the cost (its
gradient vanishes there), and a nonzero input guess breaks the symmetry.
"""
from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, replace
from functools import partial

import numpy as np

from furutagen.core.errors import InputError
from furutagen.core.signals import interrupt_from, raise_pending
from furutagen.sim import engines
from furutagen.sim.control_defaults import NMPC_CONTROL_DT, NMPC_HORIZON, NMPC_MAX_HORIZON, NMPC_MAX_ITER

#: The terminal costs (module docstring): the stage cost weighted by w_N, or the LQR's cost-to-go.
TERMINAL_COSTS = ("stage", "riccati")
#: CasADi sqpmethod's convexify strategies offered (module docstring).
CONVEXIFY = ("eigen-clip", "regularize", "none")
#: The largest horizon N (--nmpc-horizon): see `furutagen.sim.control_defaults.NMPC_MAX_HORIZON`.
MAX_HORIZON = NMPC_MAX_HORIZON


@dataclass(frozen=True)
class NMPCSettings:
    """The NMPC problem and solver settings (see the module docstring)."""

    dt: float = NMPC_CONTROL_DT    # s: the sample time (100 Hz)
    horizon: int = NMPC_HORIZON    # N stages: dt * N = 0.2 s of look-ahead
    substeps: int = 2              # RK4 steps per stage
    q: tuple = (1.0, 10.0, 0.02, 0.01)  # theta0, pendulum (1 - cos), dtheta0, dtheta1
    r: float = 0.02                # per (input unit)^2
    terminal: float = 10.0         # w_N
    max_iter: int = NMPC_MAX_ITER  # SQP iterations per sample
    arm_limit: float = 2.5         # rad
    kick: float = 0.3              # the first guess of the input, as a fraction of u_max
    #: "stage" or "riccati" (module docstring); None: the plant's default (`terminal_cost_for`)
    terminal_cost: str | None = None
    #: how the QP's Hessian is made convex: "eigen-clip", "regularize" or "none"; None: none with
    #: the Riccati terminal, else eigen-clip (why: module docstring)
    convexify: str | None = None

    def validate(self) -> "NMPCSettings":
        if not (math.isfinite(self.dt) and 1e-4 <= self.dt <= 0.2):
            raise InputError(f"NMPC dt (--control-dt) must be in [1e-4, 0.2] s, got {self.dt!r}")
        # the command-line spelling too: simulate's --nmpc-horizon sets horizon
        for name, lo, hi, option in (("horizon", 2, MAX_HORIZON, " (--nmpc-horizon)"),
                                     ("substeps", 1, 20, ""), ("max_iter", 1, 200, " (--nmpc-max-iter)")):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
                raise InputError(f"NMPC {name}{option} must be an integer in [{lo}, {hi}], got {v!r}")
        if len(self.q) != 4 or not all(math.isfinite(v) and v >= 0 for v in self.q):
            raise InputError(f"NMPC q must be four weights >= 0, got {self.q!r}")
        if not (self.r > 0 and self.terminal >= 0 and self.arm_limit > 0):
            raise InputError("NMPC r must be > 0, terminal >= 0, arm_limit > 0")
        if self.convexify is not None and self.convexify not in CONVEXIFY:
            raise InputError(f"NMPC convexify must be one of {', '.join(CONVEXIFY)}, got {self.convexify!r}")
        if self.terminal_cost is not None and self.terminal_cost not in TERMINAL_COSTS:
            raise InputError(f"NMPC terminal_cost must be one of {', '.join(TERMINAL_COSTS)}, got "
                             f"{self.terminal_cost!r}")
        return self

    def to_json(self) -> dict:
        d = asdict(self)
        d["q"] = list(self.q)
        return d


@dataclass
class NMPCProblem:
    """The solver Function and the data its callers need (plain arrays; what codegen renders).

    ``solver`` : CasADi nlpsol Function (x0, p, lbx, ubx, lbg, ubg, lam_x0, lam_g0) -> (x, f, g, lam_x, lam_g, ...)
    ``lbx, ubx`` : ((nx+1)N+nx,) bounds of w;  ``lbg, ubg`` : (nx(N+1),) zeros; the NLP's parameter
    is ``p = (x̂ (nx), plant parameters (19 for one link, 8 more per further link))``, so one
    solver (and one generated C) serves every plant of the same structure and settings (the
    Riccati terminal's P, when chosen, is the nominal plant's and part of the design)
    """

    solver: object
    settings: NMPCSettings
    u_max: float
    lbx: np.ndarray
    ubx: np.ndarray
    lbg: np.ndarray
    ubg: np.ndarray
    params: np.ndarray      # the plant's parameter vector (clip disabled): the NLP's p = (x̂, params)
    nx: int = 4             # the plant's state size, 2 (n + 1)
    terminal_P: np.ndarray | None = None    # (nx, nx) the Riccati terminal's P, or None (the stage terminal)
    state_names: tuple = ("theta0", "theta1", "dtheta0", "dtheta1")    # the plant's, in the state's order
    #: None: the generated C is ``solver``'s; else the builder of the same NLP whose stage calls
    #: the dynamics (`nlp_solver`), for a plant whose inlined dynamics make too large a C
    build_c_solver: object = None

    def c_solver(self):
        """The solver Function the generated C is made of (`furutagen.codegen.nmpc`)."""
        if self.build_c_solver is None:
            return self.solver
        if getattr(self, "_c_solver", None) is None:
            self._c_solver = self.build_c_solver()
        return self._c_solver

    @property
    def stride(self) -> int:
        """Numbers per stage of w: the state and the input."""
        return self.nx + 1

    @property
    def nw(self) -> int:
        return len(self.lbx)

    @property
    def ng(self) -> int:
        return len(self.lbg)

    def describe_run(self, ctrl) -> dict:
        """summary.json's block for a controller (Python or C) that ran this problem."""
        return describe(ctrl)

    def first_guess(self, x) -> np.ndarray:
        """The first sample's primal guess: every state block ``x``, every input ``kick * u_max``."""
        N, nx, m = self.settings.horizon, self.nx, self.stride
        w = np.empty(self.nw)
        for i in range(N + 1):
            w[m * i:m * i + nx] = x
            if i < N:
                w[m * i + nx] = self.settings.kick * self.u_max
        return w


def terminal_cost_for(plant) -> str:
    """The plant's default terminal cost: the single pendulum's stage terminal (its numbers and
    swing-up are those it was tuned on), the Riccati cost-to-go for a chain (module docstring:
    the stage terminal does not hold the double)."""
    return "stage" if plant.n_links == 1 else "riccati"


#: The most instructions of the plant's forward dynamics that the NMPC's stage inlines (SX):
#: the single pendulum's are 84 (paper) and 111 (qube2); the double's 590, whose eight inlined
#: copies in the RK4 stage and their exact Hessian made 6.4 MB of solver C (9 minutes of gcc).
#: Larger dynamics are called as a Function (MX): its C and its derivatives' C appear once.
INLINE_DYNAMICS_MAX = 200


def inline_dynamics(plant) -> bool:
    """Whether the stage inlines ``plant``'s dynamics (`INLINE_DYNAMICS_MAX`)."""
    return plant.casadi.fd.n_instructions() <= INLINE_DYNAMICS_MAX


def stage_cost(plant, x, u, s: NMPCSettings):
    """The stage cost ``l(x, u)`` of the module docstring (CasADi symbols ``x`` (nx,), ``u``);
    for the single pendulum exactly the expression it always was."""
    import casadi as ca

    nq = plant.nq
    q0, q1, q2, q3 = s.q
    phi, angles = None, []
    for k in range(1, nq):            # link k's absolute angle, theta1 + ... + thetak
        phi = x[k] if phi is None else phi + x[k]
        angles.append(phi)
    cost = q0 * x[0] ** 2
    for a in angles:
        cost = cost + q1 * (ca.sin(a) ** 2 + (1 - ca.cos(a)) ** 2)
    cost = cost + q2 * x[nq] ** 2
    for k in range(nq + 1, 2 * nq):
        cost = cost + q3 * x[k] ** 2
    return cost + s.r * u ** 2


def riccati_terminal(plant, phi, s: NMPCSettings, params) -> np.ndarray:
    """P of the Riccati terminal: the discrete LQR cost-to-go of the stage cost's quadratic part
    on ``phi`` (the RK4 map over ``dt``) linearised at the all-up point of the nominal plant."""
    import casadi as ca
    from scipy.linalg import solve_discrete_are

    from furutagen.core.errors import SolverError

    x, u = ca.SX.sym("x", plant.nx), ca.SX.sym("u")
    nxt = phi(x, u, s.dt, ca.DM(params))
    lin = ca.Function("lin", [x, u], [ca.jacobian(nxt, x), ca.jacobian(nxt, u),
                                      ca.hessian(stage_cost(plant, x, u, s), x)[0]])
    A, B, H = (np.array(v) for v in lin(np.zeros(plant.nx), 0.0))
    try:
        P = solve_discrete_are(A, B, H / 2, np.array([[s.r]]))
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise SolverError(f"NMPC's Riccati terminal has no stabilizing solution: {exc}") from None
    if not np.all(np.isfinite(P)):
        raise SolverError("NMPC's Riccati terminal is not finite")
    return (P + P.T) / 2


def build_problem(plant, settings: NMPCSettings | None = None, name: str = "furuta_nmpc_solver") -> NMPCProblem:
    """The NMPC's NLP and its sqpmethod/qrqp solver for ``plant`` (input limit: ``plant.params.u_max``)."""
    from furutagen.control.transcription import optimisation_params, rk4_interval

    s = (settings or NMPCSettings()).validate()
    if s.terminal_cost is None:
        s = replace(s, terminal_cost=terminal_cost_for(plant))
    if s.convexify is None:
        s = replace(s, convexify="none" if s.terminal_cost == "riccati" else "eigen-clip")
    u_max = float(plant.params.u_max)
    if not math.isfinite(u_max):
        raise InputError("NMPC needs a finite input limit: give --u-max (codegen: --set u_max=U)")
    params = optimisation_params(plant)
    P = riccati_terminal(plant, rk4_interval(plant, s.substeps), s, params) if s.terminal_cost == "riccati" else None
    N, nx = s.horizon, plant.nx
    m = nx + 1                          # numbers per stage of w
    lbx = np.full(m * N + nx, -np.inf)
    ubx = np.full(m * N + nx, np.inf)
    for i in range(N + 1):
        lbx[m * i], ubx[m * i] = -s.arm_limit, s.arm_limit
        if i < N:
            lbx[m * i + nx], ubx[m * i + nx] = -u_max, u_max
    zeros = np.zeros(nx * (N + 1))
    problem = NMPCProblem(nlp_solver(plant, s, len(params), P, True, name), s, u_max, lbx, ubx, zeros,
                          zeros.copy(), params, nx, P, tuple(plant.state_names))
    if not inline_dynamics(plant):      # the generated C's form, built when codegen asks for it
        problem.build_c_solver = partial(nlp_solver, plant, s, len(params), P, False, name)
    return problem


def nlp_solver(plant, s: NMPCSettings, n_params: int, P, inline: bool, name: str):
    """The sqpmethod/qrqp solver of the NLP (module docstring) on ``plant`` with settings ``s``
    (terminal cost resolved; ``P`` the Riccati terminal's or None). ``inline``: the stage holds
    the dynamics inlined (SX: the fastest to evaluate, in Python); else it calls them (MX:
    the smallest generated C, `INLINE_DYNAMICS_MAX`). The two are the same function of w."""
    import casadi as ca

    from furutagen.control.transcription import rk4_interval, rk4_interval_calls

    phi = (rk4_interval if inline else rk4_interval_calls)(plant, s.substeps)
    pnum = ca.MX.sym("params", n_params)   # the plant's values, at run time
    N, nx = s.horizon, plant.nx
    m = nx + 1
    # MX with mapped stage Functions: the generated C holds one stage (and its derivatives), called
    # N times, instead of N inlined copies
    sym = ca.SX if inline else ca.MX
    xk, uk, pk = sym.sym("x", nx), sym.sym("u"), sym.sym("p", n_params)
    cost = stage_cost(plant, xk, uk, s)
    # p is data, never differentiated: without this CasADi's derivatives (and their C) cover p too
    stage = ca.Function("furuta_nmpc_stage", [xk, uk, pk], [cost, phi(xk, uk, s.dt, pk)], ["x", "u", "p"],
                        ["l", "x_next"], {"is_diff_in": [True, True, False], "cse": True})
    w = ca.MX.sym("w", m * N + nx)
    xhat = ca.MX.sym("xhat", nx)
    body = ca.reshape(w[: m * N], m, N)                 # column i = (x_i, u_i)
    X, U = body[:nx, :], body[nx, :]
    xN = w[m * N:]
    L, Xnext = stage.map(N)(X, U, pnum)
    if P is None:
        lN, _ = stage(xN, 0, pnum)
        f = ca.sum2(L) + s.terminal * lN
    else:
        f = ca.sum2(L) + ca.bilin(ca.DM(P), xN, xN)
    nxt = ca.horzcat(X[:, 1:], xN)
    g = ca.vertcat(X[:, 0] - xhat, ca.vec(nxt - Xnext))
    nlp = {"x": w, "p": ca.vertcat(xhat, pnum), "f": f, "g": g}
    opts = {"qpsol": "qrqp", "max_iter": s.max_iter, "print_header": False, "print_iteration": False,
            "print_status": False, "print_time": False, "error_on_fail": False,
            "convexify_strategy": s.convexify, "convexify_margin": 1e-7,
            "qpsol_options": {"print_iter": False, "print_header": False, "print_info": False,
                              "error_on_fail": False}}
    return ca.nlpsol(name, "sqpmethod", nlp, opts)


class NMPCController:
    """The NMPC through CasADi in Python (controller protocol of `furutagen.sim.closed_loop`).

    ``solve_times`` and ``iterations`` hold one entry per sample (s, SQP iterations).
    """

    kind = "nmpc"
    runs_in_engine = False
    backend = "python (CasADi)"

    def __init__(self, problem: NMPCProblem):
        self.problem = problem
        self.dt = problem.settings.dt
        self.mode = "nmpc"
        self.reset()

    def reset(self) -> None:
        n = self.problem
        self._w = None
        self._lam_x = np.zeros(n.nw)
        self._lam_g = np.zeros(n.ng)
        self.solve_times: list[float] = []
        self.iterations: list[int] = []
        self.failures = 0               # samples whose solve failed (the shifted guess applied)

    def step(self, t: float, x) -> float:
        """The input for the measured ``x`` (the horizon is shifted every call: one call per sample)."""
        return self(x)

    def __call__(self, x) -> float:
        n = self.problem
        x = np.asarray(x, dtype=float)
        if self._w is None:
            self._w = n.first_guess(x)
        start = time.perf_counter()
        try:
            sol = n.solver(x0=self._w, p=np.concatenate([x, n.params]), lbx=n.lbx, ubx=n.ubx, lbg=n.lbg,
                           ubg=n.ubg, lam_x0=self._lam_x, lam_g0=self._lam_g)
        except RuntimeError as exc:     # CasADi's report of a signal its poll saw: the signal
            interrupt = interrupt_from(str(exc))
            if interrupt is not None:
                raise interrupt from None
            raise
        raise_pending()                 # a signal the solver swallowed ends the run too
        self.solve_times.append(time.perf_counter() - start)
        stats = n.solver.stats()
        self.iterations.append(int(stats.get("iter_count", -1)))
        self.failures += not stats.get("success", True) and stats.get("return_status") != "Maximum_Iterations_Exceeded"
        self._w = np.array(sol["x"]).ravel()
        self._lam_x = np.array(sol["lam_x"]).ravel()
        self._lam_g = np.array(sol["lam_g"]).ravel()
        u = float(self._w[n.nx])
        shift(self.problem, self._w, self._lam_x, self._lam_g)
        return u

    def describe(self) -> dict:
        out = describe(self)
        out["solver_failures"] = int(self.failures)
        return out


def shift(problem: NMPCProblem, w, lam_x, lam_g) -> None:
    """The warm start of the next sample, in place: every stage moves one on, the last stays.

    w, lam_x : ((nx+1)N+nx,) — stage i at [m i, m i + m) (x_i, u_i), m = nx + 1, x_N at [m N, m N + nx);
    lam_g : (nx(N+1),).
    """
    N, nx, m = problem.settings.horizon, problem.nx, problem.stride
    for a in (w, lam_x):
        a[: m * N - 1] = a[m:m * N + nx].copy()     # (x_1, u_1, ..., x_N) to the front; u_{N-1}, x_N stay
    lam_g[: nx * N] = lam_g[nx:nx * (N + 1)].copy()


def describe(ctrl) -> dict:
    """The summary.json block of an NMPC controller (Python or C) after a run."""
    s = ctrl.problem.settings
    times = np.asarray(ctrl.solve_times, dtype=float)
    its = np.asarray(ctrl.iterations, dtype=float)
    out = {"kind": "nmpc", "backend": ctrl.backend, "dt": ctrl.dt, "settings": s.to_json(),
           "horizon_s": s.dt * s.horizon, "u_max": ctrl.problem.u_max,
           "solver": "CasADi sqpmethod + qrqp, exact Hessian "
                     + ("not convexified, " if s.convexify == "none" else f"convexified ({s.convexify}), ")
                     + f"at most {s.max_iter} SQP iterations per sample, warm-started by shifting",
           "solve_time_s": None if len(times) == 0 else {
               "median": float(np.median(times)), "max": float(np.max(times)), "mean": float(np.mean(times)),
               "per_sample": times.tolist()}}
    cpu = np.asarray(getattr(ctrl, "cpu_times", []), dtype=float)
    if len(cpu):
        out["solve_cpu_time_s"] = {"median": float(np.median(cpu)), "max": float(np.max(cpu)),
                                   "p99": float(np.percentile(cpu, 99)), "per_sample": cpu.tolist()}
    if len(times):
        out["solve_time_s"]["p99"] = float(np.percentile(times, 99))
    if len(its) and np.all(its >= 0):
        out["iterations"] = {"median": float(np.median(its)), "max": int(np.max(its)),
                             "at_cap_fraction": float(np.mean(its >= s.max_iter)),
                             "per_sample": [int(v) for v in its]}
    else:
        out["iterations"] = None
    return out


def make_nmpc(plant, dt: float | None = None, **options) -> NMPCController:
    """The default NMPC for ``plant`` at ``dt`` (default 0.01 s); options override `NMPCSettings`."""
    settings = NMPCSettings(**options) if options else NMPCSettings()
    if dt is not None:
        settings = replace(settings, dt=float(dt))
    return NMPCController(build_problem(plant, settings))


engines.register("controller", "nmpc", make_nmpc)
