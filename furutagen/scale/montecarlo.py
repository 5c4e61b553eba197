"""Closed-loop robustness under parameter uncertainty (Monte Carlo), locally or on a cluster.

The controller is designed once for the nominal plant (what the rig runs); each run draws the
*plant's* parameters from the stated distributions (seeded), starts from the same state, and
runs the sampled closed loop on the generated C. A run succeeds when it ends captured (within 2°
and 0.5 rad/s of the upright). A drawn parameter set that is not physical (a negative mass from a
wide normal, say) is recorded as a failed run with its reason, not an error of the study.

Distributions: ``normal:MEAN:STD``, ``uniform:LO:HI``, ``lognormal:MEDIAN:SIGMA`` (sigma of the
log). The success rate comes with a 95 % Wilson score interval.

The optimal swing-ups (`SEQUENTIAL_KINDS`: the TVLQR of a trajectory, stepped from Python, and
the generated-C NMPC, whose warm start lives in its library's static memory) have no C loop that
a chunk of plain data can describe: each of their runs is the `furutagen.sim.closed_loop.closed_loop`
of ``simulate --engine c`` on the drawn plant, one run after another in this process, or on Dask
workers (each task rebuilds the controller; a worker process runs one NMPC at a time).
"""
from __future__ import annotations

import contextlib
import math
import pickle
import threading
import time
from dataclasses import dataclass

import numpy as np

from furutagen.core.errors import InputError
from furutagen.model.params import PARAM_NAMES, invalid_rows

KINDS = ("normal", "uniform", "lognormal")
#: controller kinds run through `furutagen.sim.closed_loop.closed_loop` run by run (see the module docstring)
SEQUENTIAL_KINDS = ("trajectory", "nmpc")


def parse_vary(items) -> dict:
    """``NAME=KIND:A:B`` (repeatable) -> name -> (kind, a, b)."""
    from furutagen.model.params import parse_number

    out = {}
    for item in items:
        name, sep, spec = item.partition("=")
        name = name.strip()
        parts = spec.split(":")
        if not sep or name not in PARAM_NAMES or len(parts) != 3 or parts[0] not in KINDS:
            raise InputError(f"--vary expects NAME=normal:MEAN:STD, NAME=uniform:LO:HI or "
                             f"NAME=lognormal:MEDIAN:SIGMA with NAME a parameter; got {item!r}")
        a, b = parse_number(parts[1], f"--vary {name}"), parse_number(parts[2], f"--vary {name}")
        if not (math.isfinite(a) and math.isfinite(b)):
            raise InputError(f"--vary {item!r}: the numbers must be finite")
        if parts[0] in ("normal", "lognormal") and b < 0:
            raise InputError(f"--vary {item!r}: the spread must be >= 0")
        if parts[0] == "uniform" and not b >= a:
            raise InputError(f"--vary {item!r}: uniform needs LO <= HI")
        if parts[0] == "lognormal" and not a > 0:
            raise InputError(f"--vary {item!r}: lognormal needs a median > 0")
        if name in out:
            raise InputError(f"--vary names {name} twice")
        out[name] = (parts[0], a, b)
    if not out:
        raise InputError("give at least one --vary NAME=KIND:A:B")
    return out


def draw(base_vector, vary: dict, runs: int, seed: int) -> np.ndarray:
    """(runs, 19) parameter vectors: the base with the varied entries drawn (seeded, in name order)."""
    rng = np.random.default_rng(seed)
    P = np.tile(np.asarray(base_vector, dtype=float), (runs, 1))
    for name in sorted(vary):
        kind, a, b = vary[name]
        i = PARAM_NAMES.index(name)
        if kind == "normal":
            P[:, i] = rng.normal(a, b, runs)
        elif kind == "uniform":
            P[:, i] = rng.uniform(a, b, runs)
        else:
            P[:, i] = a * np.exp(rng.normal(0.0, b, runs))
    return P


def wilson(successes: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """95 % Wilson score interval of a binomial proportion."""
    if n == 0:
        return (0.0, 1.0)
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    lo, hi = max(0.0, centre - half), min(1.0, centre + half)
    # at the ends the interval closes exactly on the observed proportion (no round-off below it)
    return (0.0 if successes == 0 else lo, 1.0 if successes == n else hi)


@dataclass
class MonteCarloResult:
    params: np.ndarray          # (R, 19) drawn
    success: np.ndarray         # (R,) bool
    catch_time: np.ndarray      # (R,) s, handover to the LQR (NMPC: entry into the balance region); NaN when
                                # none (not caught, LQR, failed)
    peak_u: np.ndarray          # (R,) in the input's unit, NaN on failure
    final: np.ndarray           # (R, 4) the state at t_final; NaN for a failed run (it has none)
    failure: list               # (R,) reason or None
    vary: dict
    controller: dict
    x0: tuple
    t_final: float
    seed: int
    wall_time: float
    plant: object

    def summary(self) -> dict:
        n = len(self.success)
        k = int(self.success.sum())
        lo, hi = wilson(k, n)
        ct = self.catch_time[self.success & np.isfinite(self.catch_time)]
        pu = self.peak_u[np.isfinite(self.peak_u)]

        def stats(v):
            if len(v) == 0:
                return None
            return {"mean": float(np.mean(v)), "median": float(np.median(v)), "p5": float(np.percentile(v, 5)),
                    "p95": float(np.percentile(v, 95)), "max": float(np.max(v))}

        reasons: dict = {}
        for r in self.failure:
            if r:
                key = r.split(",")[0]
                reasons[key] = reasons.get(key, 0) + 1
        return {"runs": n, "successes": k, "success_rate": k / n, "ci95": [lo, hi],
                "catch_time_s": stats(ct), "peak_u": stats(pu), "input_unit": self.plant.input_unit,
                "vary": {name: {"kind": v[0], "a": v[1], "b": v[2]} for name, v in self.vary.items()},
                "controller": self.controller, "x0": list(self.x0), "t_final": self.t_final, "seed": self.seed,
                "failed_runs": reasons, "wall_time_s": self.wall_time,
                "criterion": "success: |wrap(theta1)| < 2 deg and |dtheta1| < 0.5 rad/s at t_final"}


def montecarlo(plant, controller, vary: dict, runs: int, x0, t_final: float = 8.0, seed: int = 0,
               method: str = "rk4", step: float = 1e-3, scheduler=None, jobs=None, chunk=None,
               progress=None) -> MonteCarloResult:
    """Run the study (see the module docstring); ``scheduler`` as in `furutagen.core.executor`."""
    from furutagen.sim.closed_loop import Encoders, captured
    from furutagen.scale.closed_loop import controller_task, run_closed_loop_chunk
    from furutagen.core.executor import plan_chunks, run_tasks
    from furutagen.sim.simulation import default_tolerances, validate_x0

    if isinstance(runs, bool) or not isinstance(runs, int) or not 1 <= runs <= 10**8:
        raise InputError(f"--runs must be an integer in [1, 1e8], got {runs!r}")
    if not (math.isfinite(t_final) and 0 < t_final <= 1000):
        raise InputError(f"--t-final must be in (0, 1000] s, got {t_final!r}")
    x0 = validate_x0(x0)
    P = draw(plant.params.vector(), vary, runs, seed)
    reasons = invalid_rows(P, plant.actuator)
    ok = np.array([r is None for r in reasons])
    rtol, atol = default_tolerances("c", method)
    if getattr(controller, "kind", None) in SEQUENTIAL_KINDS:
        described, parts, wall = _run_sequential(plant, controller, P, ok, x0, t_final, method, rtol, atol, step,
                                                 scheduler, jobs, chunk, progress)
    else:
        described = controller.describe()
        samples = math.ceil(t_final / controller.dt)
        chunks = plan_chunks(runs, cost_per_run=2e-7 * samples * 4, chunk=chunk)
        ctask = controller_task(controller, Encoders())
        valid_p = np.where(ok[:, None], P, plant.params.vector())   # invalid rows run the nominal (discarded)
        tasks = [{"model": plant.model, "actuator": plant.actuator, "controller": ctask, "t_final": float(t_final),
                  "method": method, "rtol": rtol, "atol": atol, "step": min(step, controller.dt),
                  "max_steps": 500_000, "X0": np.array([x0]), "P": valid_p[a:b]} for a, b in chunks]
        start = time.perf_counter()
        parts = run_tasks(run_closed_loop_chunk, tasks, scheduler, jobs, progress)
        wall = time.perf_counter() - start
    final = np.concatenate([p["final"] for p in parts])
    peak = np.concatenate([p["peak_u"] for p in parts])
    catch = np.concatenate([p["catch_time"] for p in parts])
    rc = np.concatenate([p["rc"] for p in parts])
    errors = [e for p in parts for e in p.get("error", [None] * len(p["rc"]))]
    for i in np.nonzero((rc != 0) & ok)[0]:
        reasons[i] = errors[i] or f"the integrator failed (code {int(rc[i])})"
    ok &= rc == 0
    # a failed run (a draw that is not physical, or a run that stopped) has no final state: every
    # kind stores NaN there (the C chunks hand back the nominal run's or a partial state)
    final[~ok] = np.nan
    success = ok & np.array([captured(f) for f in final])
    peak[~ok] = np.nan
    catch[~ok] = np.nan
    return MonteCarloResult(P, success, catch, peak, final, reasons, vary, described, x0,
                            float(t_final), seed, wall, plant)


def check_sequential(kind: str, scheduler, jobs):
    """Refuse threads for a `SEQUENTIAL_KINDS` controller; returns the parsed ``scheduler``."""
    from furutagen.core.executor import parse_scheduler

    sched = parse_scheduler(scheduler) if isinstance(scheduler, (str, type(None))) else scheduler
    if sched is None and jobs not in (None, 1):
        # the C NMPC's warm start is one static copy per loaded library, and the TVLQR steps
        # from Python under the GIL: threads would give wrong results or no speed
        raise InputError(f"--controller {kind} runs one run after another in this process: --jobs must be 1 "
                         f"or left out, got {jobs} (--scheduler local:N runs the runs in N processes)")
    return sched


def _run_sequential(plant, controller, P, ok, x0, t_final, method, rtol, atol, step, scheduler, jobs, chunk,
                    progress):
    """The runs of a `SEQUENTIAL_KINDS` controller: ``(controller block, chunk results, wall s)``."""
    from furutagen.core.executor import plan_chunks, run_tasks

    sched = check_sequential(controller.kind, scheduler, jobs)
    described = controller.describe()       # before any run: the design and settings only
    recipe = controller
    if sched is not None:
        from furutagen.model.plant import DeferredDynamics

        # what a worker gets must pickle: the plant without its CasADi graph (the worker loads it
        # from the model cache), the TVLQR as its arrays, the NMPC as the recipe of its generated C
        if plant.hand_model:
            plant = plant.replace(dynamics=DeferredDynamics(plant.model))
        if controller.kind == "nmpc":
            if not hasattr(controller, "external_hooks"):
                raise InputError("the Python/CasADi NMPC runs in this process only; on Dask workers the NMPC "
                                 "is the generated C (furutagen.codegen.nmpc.CNMPCController)")
            recipe = {"nmpc": plant, "settings": controller.problem.settings}
    tasks = [{"plant": plant, "controller": recipe, "x0": tuple(x0), "t_final": float(t_final), "method": method,
              "rtol": rtol, "atol": atol, "step": float(step), "P": P[a:b], "ok": ok[a:b]}
             for a, b in plan_chunks(len(P), cost_per_run=1.0, chunk=chunk)]    # one run a chunk by default
    start = time.perf_counter()
    parts = run_tasks(run_sequential_chunk, tasks, scheduler, 1, progress)
    wall = time.perf_counter() - start
    if controller.kind == "nmpc":
        times = np.concatenate([p["solve_time_s"] for p in parts])
        its = np.concatenate([p["iterations"] for p in parts])
        described["solve_time_s"] = None if len(times) == 0 else {
            "median": float(np.median(times)), "p99": float(np.percentile(times, 99)), "max": float(np.max(times)),
            "samples": int(len(times)), "over": "every sample of every run that ran"}
        described["iterations"] = None if len(its) == 0 else {
            "median": float(np.median(its)), "max": int(np.max(its)),
            "at_cap_fraction": float(np.mean(its >= controller.problem.settings.max_iter))}
        described["solver_failures"] = int(sum(p["solver_failures"] for p in parts))
    described["runs_on"] = ("one run after another in this process" if sched is None else
                            "Dask worker processes" + (", one NMPC at a time per process" if controller.kind == "nmpc"
                                                       else ""))
    return described, parts, wall


_ONE_NMPC = threading.Lock()      # the generated NMPC's static memory: one run at a time per process
_BUILT: dict = {}                 # a worker's generated NMPC controllers, by recipe


def _task_controller(recipe):
    if not isinstance(recipe, dict):
        return recipe
    from furutagen.codegen.nmpc import CNMPCController
    from furutagen.control.nmpc import build_problem

    key = pickle.dumps((recipe["nmpc"], recipe["settings"]))
    if key not in _BUILT:
        _BUILT[key] = CNMPCController(build_problem(recipe["nmpc"], recipe["settings"]))
    return _BUILT[key]


def run_sequential_chunk(task: dict) -> dict:
    """``task``: plant (nominal), controller (the object, or an NMPC recipe), x0, t_final, method,
    rtol, atol, step, P (k, 19), ok (k,) — each row with ``ok`` run on the generated C as
    ``simulate(plant with row, x0, controller, t_final, engine="c", method, dt=step)`` runs it.

    Returns final (k, 4), peak_u (k,), catch_time (k,) (NaN when none), rc (k,) (0, or 1 when the
    run failed), error (k,) the failure's reason or None, and for the NMPC the solve times (s) and
    SQP iterations of every sample and the solver failures."""
    from furutagen.core.errors import SolverError
    from furutagen.model.params import PARAM_NAMES
    from furutagen.sim.closed_loop import Encoders, closed_loop

    plant, P, k = task["plant"], np.asarray(task["P"], dtype=float), len(task["P"])
    out = {"final": np.full((k, 4), np.nan), "peak_u": np.full(k, np.nan), "catch_time": np.full(k, np.nan),
           "rc": np.zeros(k, dtype=np.int32), "error": [None] * k, "solve_time_s": [], "iterations": [],
           "solver_failures": 0}
    nmpc = isinstance(task["controller"], dict) or task["controller"].kind == "nmpc"
    with _ONE_NMPC if nmpc else contextlib.nullcontext():
        ctrl = _task_controller(task["controller"])
        for i in range(k):
            if not task["ok"][i]:
                continue
            drawn = plant.with_params(plant.params.replace(**dict(zip(PARAM_NAMES, P[i]))))
            try:
                r = closed_loop(drawn, ctrl, task["x0"], task["t_final"], "c", Encoders(), task["rtol"],
                                task["atol"], task["method"], 500_000, None, task["step"])
            except SolverError as exc:
                out["rc"][i], out["error"][i] = 1, str(exc)
                continue
            c = r.controller
            out["final"][i] = r.x[-1]
            out["peak_u"][i] = c["peak_u"]
            out["catch_time"][i] = np.nan if c["catch_time"] is None else c["catch_time"]
            if ctrl.kind == "nmpc":
                out["solve_time_s"].extend(ctrl.solve_times)
                out["iterations"].extend(ctrl.iterations)
                out["solver_failures"] += int(c.get("solver_failures", 0))
    out["solve_time_s"] = np.asarray(out["solve_time_s"], dtype=float)
    out["iterations"] = np.asarray(out["iterations"], dtype=int)
    return out

