"""Parameters of a rig from its log: multiple shooting, solved by Gauss–Newton (or IPOPT).

The unknowns are the free parameters (scaled by their base values) and the state at shooting
nodes every ``node_every`` samples; between nodes the model is integrated sample by sample by
classic RK4 with the logged input held over each sample (zero-order hold), with exact
derivatives: the step's Jacobians in generated C for the Gauss–Newton of
`furutagen.identify.shooting` (the default), or the step inside a CasADi graph for its bundled
IPOPT (``solver="ipopt"``, and without a C compiler). The cost is the weighted sum of squared angle residuals
(weights ``1/sigma``: with ``encoder_counts`` the quantisation's ``sigma = (2 pi / N) / sqrt(12)``,
else 1 and sigma is estimated from the residuals); continuity at the nodes is a constraint.

Uncertainty is the Gauss–Newton covariance of the equality-constrained least squares: with the
residual Jacobian ``J`` and the constraint Jacobian ``A`` at the solution, ``Cov = sigma^2
Z (Z^T J^T J Z)^-1 Z^T`` (``Z`` a null-space basis of ``A``). When the free set cannot be seen
from the log, that matrix is singular: the fit exits 1 and names the combinations of parameters
that the log does determine.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from furutagen.core.errors import InputError, SolverError
from furutagen.identify.free_set import (  # noqa: F401  (re-exported: the fit's public names)
    DELAY,
    DELAY_SCALE,
    FITTABLE,
    MAX_STEP_RATE,
    ZERO_SCALE,
    _combinations,
    _indices,
    _not_identifiable,
    _velocity_guess,
    check_time_step,
    fastest_rate,
    parse_free,
)
from furutagen.model.params import PARAM_NAMES

#: Wall-clock bound of the IPOPT solve, s (`--max-time`).
DEFAULT_MAX_TIME = 300.0
#: Iteration cap of each solver (`--max-iter`).
DEFAULT_MAX_ITER = 200
#: A fit whose rms angle residual is more than this many times the encoder noise
#: ``(2 pi / N) / sqrt(12)`` is poor: the model or the fixed parameters do not describe the log.
POOR_FIT_RATIO = 10.0


@dataclass
class Fit:
    """The result of `identify` (keys of the JSON as in the contract)."""

    free: list
    estimates: dict
    std_errors: dict
    correlation: list
    rms_residual: dict
    converged: bool
    status: str
    iterations: int
    wall_time_s: float
    initial_state: list
    sigma: float
    params: object            # the fitted Params
    plant: object             # the fitted Plant
    samples: int
    notes: list = field(default_factory=list)
    #: with ``encoder_counts``: {"noise_rad", "rms_rad" (the larger angle's), "ratio", "limit",
    #: "poor"}; else None (the noise is not known, the fit is not judged)
    quality: dict | None = None
    #: the solver that produced the estimates ("Gauss-Newton" or "IPOPT")
    solver: str = "Gauss-Newton"
    #: {name: [low, high]}: 95 % confidence intervals (`furutagen.identify.uncertainty`)
    intervals: dict = field(default_factory=dict)
    #: `furutagen.identify.uncertainty.residual_tests` of the residuals
    residual_tests: dict = field(default_factory=dict)
    #: how the standard errors were computed, and the white-noise ones for comparison
    uncertainty: dict = field(default_factory=dict)
    #: the estimated input delay {"estimate_s", "std_error_s", "interval_95_s", "at_bound"} or None
    input_delay: dict | None = None
    #: the covariance's ingredients (K, r, P, scale, sigma2), not in the JSON
    pieces: dict = field(default_factory=dict, repr=False)

    @property
    def poor(self) -> bool:
        return bool(self.quality and self.quality["poor"])

    def to_json(self) -> dict:
        return {"free": self.free, "estimates": self.estimates, "std_errors": self.std_errors,
                "correlation": self.correlation, "rms_residual": self.rms_residual,
                "converged": self.converged, "status": self.status, "iterations": self.iterations,
                "wall_time_s": self.wall_time_s, "initial_state": self.initial_state,
                "sigma_rad": self.sigma, "samples": self.samples, "notes": self.notes,
                "quality": self.quality, "solver": self.solver, "confidence_intervals_95": self.intervals,
                "residual_tests": self.residual_tests, "uncertainty": self.uncertainty,
                "input_delay": self.input_delay}

    def poor_fit_message(self) -> str:
        q = self.quality
        return (f"poor fit: the rms residual {q['rms_rad']:.3g} rad is {q['ratio']:.0f}x the encoder "
                f"noise {q['noise_rad']:.3g} rad (limit {q['limit']:g}x): the fixed parameters or the "
                "model do not describe this log, and the estimates mean little — free the wrong "
                "ones, or check --preset/--params and the log's convention")


def check_encoder_counts(encoder_counts) -> None:
    """``--encoder-counts`` (the weights' resolution; identify and excite's design alike): None or
    an integer count per revolution in [4, 1e9]."""
    if encoder_counts is not None and not (isinstance(encoder_counts, int) and 4 <= encoder_counts <= 10**9):
        raise InputError(f"--encoder-counts must be an integer in [4, 1e9], got {encoder_counts!r}")


def _jit_options() -> dict:
    """CasADi's just-in-time compilation of the RK4 step (and of the derivative functions AD
    makes of it) with the system's C compiler: the multiple-shooting graph then calls native code
    for every step instead of interpreting it (about 6x less CPU in the solve, for about 2 s of
    gcc per fit). Empty (interpreted) without a compiler."""
    from furutagen.core.system import compiler_name, have

    if not have("gcc"):
        return {}
    cc = compiler_name()
    # CasADi writes the source and objects into the current folder unless told otherwise: a
    # user's folder would hold jit_tmp*.c files while the fit runs (and for ever after a kill)
    from furutagen.core.native import jit_options

    return jit_options(_jit_folder(), cc)


def _jit_folder() -> str:
    """A private temporary folder for CasADi's JIT files, removed when the process exits (not
    sooner: AD compiles the step's derivative functions there later, on first use)."""
    global _JIT_FOLDER
    if _JIT_FOLDER is None:
        import atexit
        import shutil
        import tempfile

        _JIT_FOLDER = tempfile.mkdtemp(prefix="furutagen-jit-")
        atexit.register(shutil.rmtree, _JIT_FOLDER, True)
    return _JIT_FOLDER


_JIT_FOLDER = None


def _rk4_step(plant, t, jit: bool = True):
    import casadi as ca

    from furutagen.identify.shooting import rk4_step_graph, substeps_for

    x, u, up, p, h, d, xn = rk4_step_graph(plant, substeps_for(t))
    out = [xn]
    if jit and _jit_options():
        try:
            return ca.Function("rk4", [x, u, up, p, h, d], out, _jit_options())
        except RuntimeError:     # the compiler failed: interpret the step instead (same numbers)
            pass
    return ca.Function("rk4", [x, u, up, p, h, d], out)


#: The solvers of `identify`: Gauss–Newton on the condensed problem (the default; needs a C
#: compiler, else IPOPT is used) and IPOPT with its Gauss–Newton Hessian.
SOLVERS = ("gauss-newton", "ipopt")


def identify(plant, log, free: list[str], encoder_counts: int | None = None, node_every: int = 50,
             max_iter: int = DEFAULT_MAX_ITER, max_time: float = DEFAULT_MAX_TIME, check_signs: bool = True,
             jit: bool = True, solver: str = "gauss-newton", progress=None, fit_delay: bool = True) -> Fit:
    """Fit ``free`` parameters of ``plant`` to ``log`` (see the module docstring).

    ``check_signs`` first checks the log's pendulum zero and directions against the model
    (`furutagen.identify.sanity.check_log`, an `InputError` naming the fix); ``max_time`` bounds
    the solver's wall time (s; a `SolverError` when reached). ``solver``: ``"gauss-newton"``
    (`furutagen.identify.shooting`: the step and its sensitivities in generated C; IPOPT when
    there is no C compiler, or when it does not converge) or ``"ipopt"``. ``jit``: IPOPT's RK4
    step compiled with CasADi's JIT (`_jit_options`; interpreted when there is no compiler or
    False). Both solvers solve the same problem and agree to their tolerances. ``progress(it,
    cost, step)`` is called after each Gauss-Newton step. ``fit_delay``: an input delay of 0 to
    one sample (`DELAY`) is estimated with the parameters (reported as ``input_delay``).
    """
    if isinstance(max_time, bool) or not isinstance(max_time, (int, float)) or not (
            math.isfinite(max_time) and max_time > 0):
        raise InputError(f"--max-time must be a positive number of seconds, got {max_time!r}")
    if isinstance(max_iter, bool) or not isinstance(max_iter, int) or not 1 <= max_iter <= 100000:
        raise InputError(f"--max-iter must be an integer in [1, 100000], got {max_iter!r}")
    if solver not in SOLVERS:
        raise InputError(f"solver must be one of {', '.join(SOLVERS)}, got {solver!r}")
    if check_signs:
        from furutagen.identify.sanity import check_log

        check_log(plant, log)
    check_encoder_counts(encoder_counts)
    from furutagen.identify.log import MAX_SAMPLES, _decimation_hint

    if len(log.t) > MAX_SAMPLES:
        raise InputError(f"the log has {len(log.t)} samples; {_decimation_hint(log.path, len(log.t))}")
    check_time_step(plant, log)
    start = time.perf_counter()
    base = plant.params
    model_free = list(free)
    notes = []
    if fit_delay and np.all(log.u == log.u[0]) and log.u[0] == 0:
        fit_delay = False                 # an input that never acts has no delay to see
        notes.append("the input is 0 throughout: no input delay estimated")
    free = model_free + ([DELAY] if fit_delay else [])
    idx = _indices(free)
    scale = np.array([DELAY_SCALE if n == DELAY else getattr(base, n) if getattr(base, n) != 0
                      else ZERO_SCALE.get(n, 1.0) for n in free])
    n = len(log.t)
    nodes = list(range(0, n - 1, node_every)) + [n - 1]
    N = len(nodes) - 1
    sigma = (2 * math.pi / encoder_counts) / math.sqrt(12) if encoder_counts else 1.0
    lb_z = np.where([n in ("b0", "b1", "fc0", "fc1", "I1n", "I1r", DELAY) for n in free], 0.0,
                    1e-6 / np.maximum(scale, 1e-300))
    ub_z = np.inf * np.ones(len(free))
    if fit_delay:                     # the mean-input model holds for delays within a sample
        ub_z[-1] = float(np.min(np.diff(log.t))) / DELAY_SCALE
    if "eta" in free:
        ub_z[free.index("eta")] = 1.0 / scale[free.index("eta")]
    vel = _velocity_guess(log.t, log.theta)
    X0 = np.vstack([log.theta[nodes].T, vel[nodes].T])          # (4, N + 1)
    from furutagen.identify import shooting

    if solver == "gauss-newton" and shooting.compiler() is None:
        solver = "ipopt"
        notes.append("no C compiler: solved by IPOPT instead of the compiled Gauss-Newton")

    def flat(Z, F, z_now):
        """Raise when the fit is flat along a direction that moves the parameters."""
        evals, evecs = np.linalg.eigh(0.5 * (F + F.T))
        null = [Z @ evecs[:, k] for k in range(len(evals)) if evals[k] <= 1e-10 * evals.max()]
        # (a direction that moves only the input delay leaves the parameters determined)
        nm = len(model_free)
        null_params = [v[:len(free)] for v in null if np.linalg.norm(v[:nm]) > 1e-3 * np.linalg.norm(v)]
        if null_params:
            # directions in relative (log) changes of the parameters: d log p = d z / z
            raise SolverError(_not_identifiable(plant, free, z_now * scale, [v / z_now for v in null_params]))

    deadline = start + float(max_time)
    from furutagen.identify.initial import start as starting_point

    z0 = starting_point(plant, log, free, scale, lb_z, ub_z, solver, notes)
    result, best, first_try = None, None, ""
    if solver == "gauss-newton":
        result = _solve_gauss_newton(plant, log, free, idx, scale, nodes, sigma, lb_z, ub_z, X0, max_iter,
                                     deadline, flat, z0, progress)
        if not result["converged"]:
            best = result if "w" in result else None
            if result["status"] == "time limit":
                raise NotConverged(_time_out(max_time, "Gauss-Newton", result["iterations"]),
                                   _summary(plant, log, free, scale, sigma, best, encoder_counts))
            notes.append(f"Gauss-Newton stopped ({result['status']}) after {result['iterations']} iterations; "
                         "solved by IPOPT instead")
            first_try = f"Gauss-Newton {result['status']} after {result['iterations']} iterations, then "
            result = None
    if result is None:
        if progress is not None:
            progress(0, float("nan"), float("nan"))       # IPOPT reports no iterations on the way
        result = _solve_ipopt(plant, log, free, idx, scale, nodes, sigma, lb_z, ub_z, X0, max_iter,
                              max(deadline - time.perf_counter(), 1e-3), jit, z0)
    status, converged = result["status"], result["converged"]
    if not converged:
        for it in (result, best):     # a solver may wander along a flat direction: name it
            if it is not None and "Z" in it:
                flat(it["Z"], it["F"], it["w"][:len(free)])
        if best is None or ("w" in result and result["r"] @ result["r"] < best["r"] @ best["r"]):
            best = result if "w" in result else best
        if status == "Maximum_WallTime_Exceeded":
            why = _time_out(max_time, "IPOPT", result["iterations"])
        else:
            why = (f"the fit did not converge: {first_try}{result['solver']} {status} after "
                   f"{result['iterations']} iterations")
        raise NotConverged(why, _summary(plant, log, free, scale, sigma, best, encoder_counts))
    ws, rv, Z, F = result["w"], result["r"], result["Z"], result["F"]
    # (a free set the log cannot see is named here: the reason is then the useful message)
    flat(Z, F, ws[:len(free)])
    m = len(rv)
    dof = max(1, m - len(free) - 4)
    s2 = float(rv @ rv) / dof
    scale_s2 = 1.0 if encoder_counts else s2        # known quantisation noise, else estimated
    params_fitted = ws[:len(free)] * scale
    from furutagen.identify import uncertainty as unc

    K, P = result["K"], result["P"]
    C_white = unc.white_covariance(K, rv, P, scale_s2) * np.outer(scale, scale)
    C_block, t_dof = unc.block_covariance(K, rv, P)
    C_nw, bandwidth = unc.newey_west_covariance(K, rv, P)
    se_block = np.sqrt(np.maximum(np.diag(C_block), 0.0)) * scale
    se_nw = np.sqrt(np.maximum(np.diag(C_nw), 0.0)) * scale
    # the larger of the two robust estimates (why: `furutagen.identify.uncertainty`, measured by
    # bench/identify_coverage.py), intervals with t of the batch means' degrees of freedom
    se = np.maximum(se_block, se_nw)
    se_white = np.sqrt(np.maximum(np.diag(C_white), 0.0))
    d_nw = np.sqrt(np.maximum(np.diag(C_nw), 1e-300))
    corr = C_nw / np.outer(d_nw, d_nw)
    tq = unc.t_quantile(t_dof)
    ci = {k: [float(v - tq * e), float(v + tq * e)] for k, v, e in zip(free, params_fitted, se)}
    values = dict(zip(free, params_fitted.tolist()))
    delay = None
    if fit_delay:
        lo, hi = ci.pop(DELAY)           # the delay is bounded to [0, one sample]: so is its interval
        box = (lb_z[-1] * DELAY_SCALE, ub_z[-1] * DELAY_SCALE)
        delay = {"estimate_s": values.pop(DELAY), "std_error_s": float(se[-1]),
                 "interval_95_s": [max(lo, box[0]), min(hi, box[1])],
                 "at_bound": bool(ws[len(free) - 1] <= lb_z[-1] or ws[len(free) - 1] >= ub_z[-1])}
    fitted = base.replace(**values)
    Xsol = ws[len(free):].reshape(N + 1, 4)
    res = rv.reshape(-1) * sigma
    rms = {"theta0": float(np.sqrt(np.mean(res[0::2] ** 2))), "theta1": float(np.sqrt(np.mean(res[1::2] ** 2)))}
    tests = unc.residual_tests(res.reshape(-1, 2), log.u)
    if encoder_counts:
        notes.append(f"weights from the encoder resolution: sigma = (2 pi / {encoder_counts}) / sqrt(12) = "
                     f"{sigma:.3g} rad; residual variance ratio {s2:.3g} (1 means the residuals are the "
                     "quantisation alone)")
    else:
        notes.append(f"unit weights; sigma estimated from the residuals: {math.sqrt(s2):.3g} rad "
                     "(give --encoder-counts N to judge the fit against the encoder noise)")
    quality = None
    if encoder_counts:
        worst = max(rms.values())
        quality = {"noise_rad": sigma, "rms_rad": worst, "ratio": worst / sigma, "variance_ratio": s2,
                   "limit": POOR_FIT_RATIO, "good_limit": GOOD_FIT_RATIO,
                   "poor": bool(worst > POOR_FIT_RATIO * sigma)}
        quality["verdict"] = verdict(quality, tests)
    nm = len(model_free)
    uncertainty = {"method": "max(batch means, Newey-West)", "blocks": t_dof + 1, "t_dof": t_dof, "t_quantile": tq,
                   "newey_west_bandwidth": bandwidth,
                   "std_errors_batch_means": dict(zip(model_free, se_block.tolist())),
                   "std_errors_newey_west": dict(zip(model_free, se_nw.tolist())),
                   "std_errors_white": dict(zip(model_free, se_white.tolist())),
                   "inflation": {k: float(a / b) if b > 0 else None for k, a, b in zip(model_free, se, se_white)}}
    fit = Fit(model_free, values, dict(zip(model_free, se[:nm].tolist())), corr[:nm, :nm].tolist(), rms, converged,
              status,
              result["iterations"], time.perf_counter() - start, Xsol[0].tolist(),
              float(sigma if encoder_counts else math.sqrt(s2)), fitted, plant.with_params(fitted), n,
              notes, quality, result["solver"], ci, tests, uncertainty, delay)
    fit.pieces = {"K": K, "r": rv, "P": P[:nm], "scale": scale[:nm], "sigma2": scale_s2}
    return fit


#: The rms residual within this many times the encoder noise (and residual tests passed) is
#: a good fit; between it and `POOR_FIT_RATIO` the model describes the log only roughly.
GOOD_FIT_RATIO = 1.5


def verdict(quality: dict, tests: dict) -> str:
    """One word on the fit, never "good" beside a failed residual test or a large residual."""
    if quality["poor"]:
        return "POOR"
    if quality["ratio"] <= GOOD_FIT_RATIO and tests["pass"]:
        return "good"
    if quality["ratio"] > GOOD_FIT_RATIO:
        return "model error"              # residuals well above the noise: the model misses something
    return "coloured residuals"           # noise-sized but structured (e.g. quantisation of a slow angle)


class NotConverged(SolverError):
    """The fit stopped before converging; ``best`` is the best iterate (`_summary`) or None."""

    def __init__(self, message: str | Exception, best: dict | None):
        text = str(message)
        if best is not None and best.get("hint"):
            text += f"; {best['hint']}"
        super().__init__(text)
        self.best = best


def _summary(plant, log, free, scale, sigma, best, encoder_counts) -> dict | None:
    """The best iterate of a fit that did not converge: estimates, rms residual, a hint."""
    if best is None or "w" not in best:
        return None
    from furutagen.identify.plan import poorly_determined_hint

    ws, rv = best["w"], best["r"]
    values = dict(zip(free, (ws[:len(free)] * scale).tolist()))
    model_values = {k: v for k, v in values.items() if k != DELAY}
    res = rv.reshape(-1) * sigma
    rms = {"theta0": float(np.sqrt(np.mean(res[0::2] ** 2))), "theta1": float(np.sqrt(np.mean(res[1::2] ** 2)))}
    hint = None
    if best.get("K") is not None:
        hint = poorly_determined_hint(plant.with_params(plant.params.replace(**model_values)), free, best["K"],
                                      best["P"], scale, np.array(ws[:len(free)]))
    return {"free": [k for k in free if k != DELAY], "estimates": model_values, "rms_residual": rms,
            "input_delay_s": values.get(DELAY), "converged": False,
            "status": best.get("status"), "iterations": best.get("iterations"), "solver": best.get("solver"),
            "hint": hint, "sigma_rad": sigma if encoder_counts else None}


def _time_out(max_time, solver, iterations):
    return SolverError(f"the fit did not finish within --max-time {max_time:g} s ({solver} stopped "
                       f"after {iterations} iterations): check the log's convention "
                       "and the fixed parameters, or allow more time")


def _solve_gauss_newton(plant, log, free, idx, scale, nodes, sigma, lb_z, ub_z, X0, max_iter, deadline,
                        flat, z0, progress=None) -> dict:
    """`furutagen.identify.shooting.gauss_newton` on the fit's problem. The null space of the
    continuity constraints is the condensing map's range ``[(0, I); M_0; ...; M_N]``; its
    orthonormal basis ``Q`` (from ``Zc = Q R``) and ``F = Q^T J^T J Q = R^-T Jc^T Jc R^-1``
    are what the covariance needs (as IPOPT's path gets them from ``A``)."""
    from furutagen.identify import shooting

    problem = shooting.Problem(shooting.library(plant, log.t), plant.params.vector(), idx, scale, log.t, log.theta,
                               log.u, nodes, sigma)
    nf = len(free)

    def basis(Jc, M):
        Zc = np.vstack([np.hstack([np.zeros((nf, 4)), np.eye(nf)]), M.reshape(-1, 4 + nf)])
        Q, R = np.linalg.qr(Zc)
        # Q^T J^T J Q = R^-T (Jc^T Jc) R^-1: the Gram matrix of the condensed Jacobian
        left = np.linalg.solve(R.T, Jc.T @ Jc)
        return Q, np.linalg.solve(R.T, left.T)

    def singular(Jc, M, z):
        # The condensed basis carries the node map M, which grows like the open-loop dynamics
        # over the whole log: on a log whose plant is unstable (a pendulum held upright by a
        # controller) it reaches 1e10 and more, and its Gram matrix is too ill-conditioned to
        # tell a flat direction from a stiff one. There, and whenever it looks flat, IPOPT's
        # path (the sparse constraint Jacobian, well conditioned) solves the fit and decides.
        if not np.max(np.abs(M)) < CONDENSED_LIMIT:
            raise _Condensing(f"the log's open-loop sensitivities reach {np.max(np.abs(M)):.1e}")
        try:
            flat(*basis(Jc, M), z)
        except SolverError:
            raise _Condensing("the condensed problem looks flat") from None

    try:
        out = shooting.gauss_newton(problem, z0, X0.T, lb_z, ub_z, max_iter, deadline, singular, progress)
    except _Condensing as why:
        return {"converged": False, "status": str(why), "iterations": 0}
    z = np.clip(out.z, lb_z, ub_z)
    P = np.hstack([np.zeros((nf, 4)), np.eye(nf)])       # d = (dX_0, dz): the parameters are d[4:]
    done = {"w": np.concatenate([z, out.X.ravel()]), "r": out.r, "K": out.Jc, "P": P, "status": out.status,
            "converged": out.converged, "iterations": out.iterations, "solver": "Gauss-Newton"}
    if not (np.all(np.isfinite(out.r)) and out.Jc is not None and np.all(np.isfinite(out.Jc))):
        done.pop("w")
        return done
    done["Z"], done["F"] = basis(out.Jc, out.M)
    return done


CONDENSED_LIMIT = 1e8      # past this node-map entry the condensed Gram matrix is not trusted


class _Condensing(Exception):
    """Gauss-Newton's condensed problem cannot decide this log (the fit falls back to IPOPT)."""


def _solve_ipopt(plant, log, free, idx, scale, nodes, sigma, lb_z, ub_z, X0, max_iter, max_time_left, jit,
                 z0) -> dict:
    """IPOPT on the multiple-shooting NLP built in CasADi (exact derivatives through the graph)."""
    import casadi as ca

    base = plant.params
    step = _rk4_step(plant, log.t, jit)
    h = np.diff(log.t)
    N = len(nodes) - 1
    z = ca.MX.sym("z", len(free))
    X = ca.MX.sym("X", 4, N + 1)
    p_list = [ca.MX(v) for v in base.vector()]
    delay = ca.MX(0.0)
    for k, i in enumerate(idx):
        if i < 0:
            delay = z[k] * scale[k]
        else:
            p_list[i] = z[k] * scale[k]
    P = ca.vertcat(*p_list)
    # the input delay: each interval starts under the previous sample's input (0 before the log)
    up = np.concatenate([[0.0], log.u[:-1]])
    residuals, gaps = [X[:2, 0] - log.theta[0]], []
    accs: dict = {}
    for j in range(N):
        a, b = nodes[j], nodes[j + 1]
        L = b - a
        acc = accs.setdefault(L, step.mapaccum("acc", L))
        Xs = acc(X[:, j], log.u[a:b].reshape(1, -1), up[a:b].reshape(1, -1), ca.repmat(P, 1, L),
                 h[a:b].reshape(1, -1), ca.repmat(delay, 1, L))
        pred = ca.horzcat(Xs[:2, :-1], X[:2, j + 1])     # samples a+1 .. b (b from the node)
        residuals.append(ca.vec(pred - log.theta[a + 1:b + 1].T))
        gaps.append(Xs[:, -1] - X[:, j + 1])
    r = ca.vertcat(*residuals) / sigma
    g = ca.vertcat(*gaps)
    w = ca.vertcat(z, ca.vec(X))
    lbw = np.concatenate([lb_z, -np.inf * np.ones(4 * (N + 1))])
    ubw = np.concatenate([ub_z, np.inf * np.ones(4 * (N + 1))])
    w0 = np.concatenate([z0, X0.T.ravel()])
    nlp = {"x": w, "f": 0.5 * ca.sumsqr(r), "g": g}
    opts = {"ipopt": {"print_level": 0, "max_iter": max_iter, "tol": 1e-10, "acceptable_tol": 1e-8,
                      "sb": "yes", "max_wall_time": float(max_time_left)}, "print_time": False,
            # a NaN at a trial point is IPOPT's to back off from, not a line per evaluation on
            # stderr (a log in degrees printed 620 of them); the outcome is in the status
            "show_eval_warnings": False}
    # Gauss-Newton Hessian J^T J of the least squares (the residuals' and the continuity
    # constraints' second derivatives dropped): first derivatives only, so each IPOPT iteration
    # is cheap; it is exact at a zero-residual fit and quadratic near small-residual ones.
    Jr = ca.jacobian(r, w)
    lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", g.shape[0])
    opts["hess_lag"] = ca.Function("nlp_hess_l", [w, ca.MX.sym("p", 0), lam_f, lam_g],
                                   [lam_f * ca.triu(ca.mtimes(Jr.T, Jr))],
                                   ["x", "p", "lam_f", "lam_g"], ["hess_gamma_x_x"])
    solver = ca.nlpsol("fit", "ipopt", nlp, opts)
    try:
        sol = solver(x0=w0, lbx=lbw, ubx=ubw, lbg=0, ubg=0)
    except RuntimeError as exc:
        raise SolverError(f"IPOPT failed: {str(exc).splitlines()[-1]}") from None
    stats = solver.stats()
    status = stats.get("return_status", "unknown")
    # IPOPT may end a hair outside a bound (its bound_relax_factor): keep the bounds exactly
    ws = np.clip(np.array(sol["x"]).ravel(), lbw, ubw)
    J = ca.Function("J", [w], [Jr])(ws).sparse()          # scipy CSC: (residuals, unknowns)
    A = np.array(ca.Function("A", [w], [ca.jacobian(g, w)])(ws))
    rv = np.array(ca.Function("r", [w], [r])(ws)).ravel()
    finite = (np.all(np.isfinite(ws)) and np.all(np.isfinite(J.data)) and np.all(np.isfinite(A))
              and np.all(np.isfinite(rv)))
    if not finite and not stats.get("success", False):
        return {"status": status, "converged": False, "iterations": int(stats.get("iter_count", 0)),
                "solver": "IPOPT"}
    if not finite:
        raise SolverError(f"the fit diverged: IPOPT {status} ended at non-finite residuals or derivatives "
                          f"(the model integrated over the log {log.path!r} blew up)")
    # an orthonormal basis of A's null space from a QR factorisation of A^T: the continuity
    # constraints have full row rank (each gap holds -I on its node's state), so the last
    # columns of Q span it (an SVD gives the same space at many times the cost)
    Q, _ = np.linalg.qr(A.T, mode="complete")
    Z = Q[:, A.shape[0]:]
    K = np.asarray(J @ Z)                               # the residuals' Jacobian in the null space
    F = K.T @ K
    return {"w": ws, "r": rv, "Z": Z, "F": F, "K": K, "P": Z[:len(free)], "status": status, "converged": bool(stats.get("success", False)),
            "iterations": int(stats.get("iter_count", 0)), "solver": "IPOPT"}


def free_run(fit: Fit, log):
    """The fitted model run freely from its estimated initial state under the logged input.

    Returns (t (N,) s on the log's clock, logged angles (N, 2), simulated angles (N, 2)).
    """
    from furutagen.identify.validate import run_on_log

    delay = fit.input_delay["estimate_s"] if fit.input_delay else 0.0     # the fitted input delay
    return run_on_log(fit.plant, fit.initial_state, log, delay)
