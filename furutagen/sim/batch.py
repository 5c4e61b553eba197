"""``furutagen.simulate_batch``: many trajectories at once on the generated C engine.

Each chunk of runs is one call of the C library's ``furuta_simulate_many`` through ctypes
(``furuta_simulate`` per run; on rk4 four runs in lockstep, stage by stage, each bit for bit the
run alone). ctypes releases the GIL for the duration of a foreign call and the generated code
keeps no global state (CasADi work arrays on the stack, one IDAS context per call), so a thread
pool runs the chunks in parallel on every core. Results do not depend on the number of jobs.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass

import numpy as np

from furutagen.core.errors import InputError, SolverError
from furutagen.model.params import PARAM_NAMES, Params
from furutagen.sim import engines
from furutagen.sim.results import (C_METHODS, DEFAULT_MAX_STEPS, MAX_POINTS, MAX_STATE, default_tolerances,
                                   output_grid, validate_x0)
from furutagen.sim.torque import Torque, parse_torque


@dataclass
class BatchResult:
    """Runs on one shared grid, the samples that ``keep`` kept.

    Attributes
    ----------
    t : (K,) s — the kept times (K = N for keep="full", 1 for "final", ceil(N / n) for "every:n")
    x : (R, K, nx) — per run, the state in ``state_names`` order ((theta0, theta1, dtheta0, dtheta1)
        for the single pendulum, ``2 (n + 1)`` numbers for a rotary chain of n links)
    x0 : (R, nx) initial states;  params : (R, P) parameter vectors (``param_names`` order)
    u : (K,) the applied input (after saturation), N m or V;  energy : (R, K) J
    stats : (R, 4) int — steps, rhs evaluations, Jacobians, rejected steps
    keep : "full", "final" or "every:n"
    """

    t: np.ndarray
    x: np.ndarray
    x0: np.ndarray
    params: np.ndarray
    u: np.ndarray
    energy: np.ndarray
    stats: np.ndarray
    method: str
    torque: str
    rtol: float
    atol: float
    wall_time: float
    keep: str = "full"
    failure: list | None = None      # per run: None, or the reason it failed (on_failure="record")
    state_names: tuple = ("theta0", "theta1", "dtheta0", "dtheta1")
    param_names: tuple = PARAM_NAMES   # a rotary chain: `Params.names` (the further links' after these)

    def save_npz(self, path, extra_index: dict | None = None) -> None:
        """One NPZ with the trajectories and the index of the runs (x0 and parameters per run)."""
        import io

        from furutagen.core.files import write_file

        buf = io.BytesIO()
        index = dict(extra_index or {})
        np.savez_compressed(buf, t=self.t, x=self.x, u=self.u, energy=self.energy, x0=self.x0,
                            params=self.params, param_names=np.array(self.param_names),
                            state_names=np.array(self.state_names),
                            stats=self.stats, stats_names=np.array(["steps", "rhs_evals", "jac_evals",
                                                                    "rejected"]),
                            method=np.array(self.method), torque=np.array(self.torque),
                            keep=np.array(self.keep),
                            failed=np.array([f is not None for f in (self.failure or [None] * len(self.x))]),
                            failure=np.array([f or "" for f in (self.failure or [None] * len(self.x))]),
                            **{f"index_{k}": np.asarray(v) for k, v in index.items()})
        write_file(path, buf.getvalue())   # atomic; '-' or /dev/stdout: standard output


def _every(keep) -> int:
    """N of ``keep = "every:N"``; 0 for any other or a malformed value."""
    if isinstance(keep, str) and keep.startswith("every:"):
        try:
            return max(int(keep[6:]), 0)
        except ValueError:
            return 0
    return 0


def kept_rows(keep, points: int) -> np.ndarray:
    """Indices of the output rows that ``keep`` ("full", "final", "every:n") keeps."""
    if keep == "full":
        return np.arange(points)
    if keep == "final":
        return np.array([points - 1])
    if _every(keep):
        return np.arange(0, points, _every(keep))
    raise InputError(f"keep must be 'full', 'final' or 'every:N' (N >= 1), got {keep!r}")


def kept_count(keep, points: int) -> int:
    """``len(kept_rows(keep, points))``, without building the array (``points`` may be huge)."""
    if keep == "final":
        return 1
    if _every(keep):
        return -(-points // _every(keep))
    if keep == "full":
        return points
    return len(kept_rows(keep, 2))            # raises the message of a bad keep


def check_points_range(points) -> None:
    """``points`` an integer in [2, `MAX_POINTS`]: each run's output grid is built whole."""
    if isinstance(points, bool) or not isinstance(points, (int, np.integer)) or not 2 <= points <= MAX_POINTS:
        raise InputError(f"--points must be an integer in [2, {MAX_POINTS:.0e}] (each run's output grid is "
                         f"built whole), got {points!r}")


def check_batch_bytes(runs: int, kept: int, with_energy: bool = True, nx: int = 4) -> None:
    """Refuse (`InputError`) a batch whose kept trajectories (``nx`` states a row, and the energy)
    exceed `MAX_BATCH_BYTES`, before any allocation."""
    need = runs * kept * 8 * (nx + 1 if with_energy else nx)
    if need > MAX_BATCH_BYTES:
        raise InputError(f"{runs} runs x {kept} kept points keep {need / 2**30:.3g} GiB of trajectories "
                         f"(limit {MAX_BATCH_BYTES / 2**30:g} GiB): fewer --points or runs, or --keep final|every:N")


#: Trajectory bytes one chunk of runs may hold at once (runs x points x 4 doubles).
CHUNK_BYTES = 32 * 2**20


def simulate_batch(x0s, params: Params | list | None = None, plant="paper", u=None,
                   t_final: float = 5.0, points: int = 1001,
                   method: str = "dopri", rtol: float | None = None, atol: float | None = None,
                   dt: float = 1e-3, jobs: int | None = None, max_steps: int = DEFAULT_MAX_STEPS,
                   with_energy: bool = True, *, torque=None, voltage=None,
                   progress=None, keep: str = "full", chunk_runs: int | None = None,
                   scheduler=None, on_failure: str = "raise", on_chunk=None, skip_chunks=()) -> BatchResult:
    """Simulate every initial state in ``x0s`` (R, 4) of ``plant`` on the generated C engine.

    The runs go in chunks of ``chunk_runs`` (default: what fits in `CHUNK_BYTES` of full
    trajectories); each chunk's trajectories are reduced to the ``keep`` rows and its energies
    evaluated (C ``furuta_energy_rows``) before the next chunk starts, so memory beyond the kept
    result stays bounded whatever the number of runs.

    Parameters
    ----------
    x0s : (R, 4) array-like of initial states, or one state broadcast to ``params``' length
    params : one `Params` for all runs or a list of R of them (default: the plant's)
    plant : Plant or model name; its model and actuator choose the generated library
    u, torque, voltage : the input SPEC (see `furutagen.sim.simulation.simulate`); default the
        preset's experiment
    method : "dopri" (default), "idas" or "rk4" (``dt``)
    jobs : threads (default: every core); results are identical for any value (and any chunk size)
    with_energy : also evaluate T + U at every kept sample (the generated C, per run)
    progress : called now and then with the fraction of runs finished (about)
    keep : "full" (every output row), "final" (the state at t_final) or "every:N" (rows 0, N, 2N, ...)
    chunk_runs : runs per chunk (default from `CHUNK_BYTES`, and at least four chunks per thread)
    scheduler : None (threads), "local[:N]" or "tcp://HOST:PORT" (Dask; see `furutagen.core.executor`)
    on_failure : "raise" (a failed run is a SolverError) or "record" (its reason in ``failure``)
    on_chunk : called as ``on_chunk(j, start, stop, part)`` when chunk j arrives (to stream it)
    skip_chunks : chunk indices already computed (a resumed sweep): not run, left empty
    """
    import time

    from furutagen.model.plant import as_plant
    from furutagen.sim.simulation import resolve_input

    plant = as_plant(plant)
    torque = resolve_input(plant, u, torque, voltage)
    if not isinstance(torque, Torque):
        raise InputError("simulate_batch takes an input SPEC, not a callable")

    if method not in C_METHODS:
        raise InputError(f"unknown method {method!r}; choose from {', '.join(C_METHODS)}")
    if not (isinstance(t_final, (int, float)) and math.isfinite(t_final) and t_final > 0):
        raise InputError(f"t-final must be > 0, got {t_final!r}")
    check_points_range(points)
    jobs = os.cpu_count() or 1 if jobs is None else int(jobs)
    if jobs < 1:
        raise InputError(f"--jobs must be >= 1, got {jobs}")
    if isinstance(params, np.ndarray):     # (R, 19) parameter vectors, checked by the caller
        plist = None
        P_given = np.atleast_2d(np.asarray(params, dtype=float))
    else:
        plist = [params or plant.params] if not isinstance(params, list) else params
        P_given = None
    nx = plant.nx
    X0 = np.atleast_2d(np.asarray(x0s, dtype=float))
    if X0.shape[1] != nx:
        raise InputError(f"x0s must have {nx} columns ({', '.join(plant.state_names)}), got {X0.shape}")
    n_params = len(P_given) if P_given is not None else len(plist)
    runs = max(len(X0), n_params)
    if len(X0) not in (1, runs) or n_params not in (1, runs):
        raise InputError(f"{len(X0)} initial states and {n_params} parameter sets do not match")
    check_batch_bytes(runs, kept_count(keep, points), with_energy, nx)   # before kept_rows allocates them
    rows = kept_rows(keep, points)
    chunk_runs_max = max(1, min(runs, CHUNK_BYTES // (len(rows) * (nx + 1) * 8)))
    if chunk_runs is not None and (isinstance(chunk_runs, bool) or not isinstance(chunk_runs, (int, np.integer))
                                   or chunk_runs < 1):
        raise InputError(f"chunk_runs must be an integer >= 1, got {chunk_runs!r}")
    if on_failure not in ("raise", "record"):
        raise InputError(f"on_failure must be 'raise' or 'record', got {on_failure!r}")
    bad = ~np.all(np.isfinite(X0) & (np.abs(X0) <= MAX_STATE), axis=1)
    if bad.any():
        validate_x0(X0[np.argmax(bad)])   # its message names the values
    X0 = np.broadcast_to(X0, (runs, nx)).copy()
    P = P_given if P_given is not None else np.array([p.vector() for p in plist], dtype=float)
    P = np.broadcast_to(P, (runs, len(plant.params.names()))).copy()
    d_rtol, d_atol = default_tolerances("c", method)
    rtol = d_rtol if rtol is None else float(rtol)
    atol = d_atol if atol is None else float(atol)
    for name, tol in (("rtol", rtol), ("atol", atol)):
        if not (math.isfinite(tol) and 1e-15 <= tol < 1):
            raise InputError(f"{name} must lie in [1e-15, 1), got {tol!r}")
    _check_steps(method, float(t_final), dt, max_steps)
    profile = parse_torque(torque) if isinstance(torque, str) else torque
    if chunk_runs is None and scheduler is None:   # enough chunks for every thread, none too big
        chunk_runs = max(1, min(chunk_runs_max, math.ceil(runs / (4 * jobs))))
    elif chunk_runs is None:
        chunk_runs = chunk_runs_max
    # keep="final" on dopri or rk4: the C computes only the grid (0, t_final). Their steps never
    # depend on the output times (dopri's outputs come from its continuous extension, rk4's step
    # count from dt alone) and the row at t_final is the state there, so the kept row is the
    # same bit for bit, without interpolating the other points - 2 rows of work per run.
    c_points, c_rows = (2, np.array([1])) if keep == "final" and method in ("dopri", "rk4") else (points, rows)
    base = {"model": plant.model, "actuator": plant.actuator, "n_links": plant.n_links,
            "segments": [(s.start, s.end, s.offset, s.amp, s.freq) for s in profile.segments],
            "t_final": float(t_final), "points": c_points, "method": method, "rtol": rtol, "atol": atol,
            "dt": float(dt), "max_steps": int(max_steps), "rows": c_rows, "with_energy": with_energy}
    chunks = [(a, min(runs, a + chunk_runs)) for a in range(0, runs, chunk_runs)]
    tasks = [{**base, "X0": X0[a:b], "P": P[a:b]} for a, b in chunks]
    x = np.zeros((runs, len(rows), nx))
    energy = np.full((runs, len(rows)), np.nan)
    stats = np.zeros((runs, 4), dtype=np.int64)
    failure: list = [None] * runs

    def store(j, part):  # put chunk j in its rows (and stream it on)
        a, b = chunks[j]
        x[a:b], energy[a:b], stats[a:b] = part["x"], part["energy"], part["stats"]
        failure[a:b] = part["failure"]
        if on_chunk is not None:
            on_chunk(j, a, b, part)

    from furutagen.core.executor import run_tasks

    run_chunk = engines.get("batch", "c")    # the generated C's many-run call (furutagen.codegen)
    start = time.perf_counter()
    report = None if progress is None else (lambda done, total: progress(done / total))
    run_tasks(run_chunk, tasks, scheduler, jobs, report, on_result=store, done=skip_chunks)
    wall = time.perf_counter() - start
    failed = [(i, msg) for i, msg in enumerate(failure) if msg]
    if failed and on_failure == "raise":
        i, msg = failed[0]
        raise SolverError(f"run {i} (x0 = {X0[i].tolist()}): {msg}")
    t = output_grid(float(t_final), points)[rows]
    result = BatchResult(t, x, X0, P, plant.saturate(profile.value(t)), energy, stats, method, profile.spec,
                         rtol, atol, wall, keep, state_names=tuple(plant.state_names),
                         param_names=tuple(plant.params.names()))
    result.failure = failure
    return result


def _check_steps(method: str, t_final: float, dt, max_steps) -> None:
    """The rk4 step ``dt`` and the step budget, with the bounds of `furutagen.sim.simulation.simulate`.

    ``max_steps`` goes to C as a ``long``: ctypes would wrap 2**63 to a negative budget silently.
    """
    if isinstance(max_steps, bool) or not isinstance(max_steps, (int, np.integer)) \
            or not 1 <= max_steps <= 10**9:
        raise InputError(f"max-steps must be an integer in [1, 1e9], got {max_steps!r}")
    if isinstance(dt, bool) or not isinstance(dt, (int, float, np.floating, np.integer)) \
            or not (math.isfinite(dt) and dt > 0):
        raise InputError(f"dt must be a finite step > 0, got {dt!r}")
    if method == "rk4" and t_final / dt > 1e10:
        raise InputError(f"--dt {dt:g} s over {t_final:g} s is {t_final / dt:.3g} rk4 steps; "
                         "more than 1e10 is refused")


#: Trajectories kept in memory by one batch (runs x points x 4 doubles, and the energies).
MAX_BATCH_BYTES = 4 * 2**30
#: Points per sweep axis, and runs per sweep: beyond these the index alone outgrows memory.
MAX_AXIS = 1_000_000
MAX_RUNS = 10_000_000


def parse_grid(items, names=("theta0", "theta1", "dtheta0", "dtheta1", *PARAM_NAMES)) -> dict[str, np.ndarray]:
    """``NAME=LO:HI:N`` (N evenly spaced values) or ``NAME=v1,v2,...``; NAME one of ``names``, the
    plant's states and parameters (default the single pendulum's)."""
    axes = {}
    for item in items:
        name, sep, spec = item.partition("=")
        if not sep or name not in names:
            raise InputError(f"--grid expects NAME=LO:HI:N or NAME=v1,v2 with NAME one of "
                             f"{', '.join(names)}; got {item!r}")
        try:
            if ":" in spec:
                lo, hi, n = spec.split(":")
                lo, hi, n = float(lo), float(hi), int(n)
            else:
                values = np.array([float(v) for v in spec.split(",")])
        except ValueError:
            raise InputError(f"--grid {item!r}: expected NAME=LO:HI:N (N >= 1) or NAME=v1,v2,...") from None
        if ":" in spec:
            if not 1 <= n <= MAX_AXIS:
                raise InputError(f"--grid {item!r}: N must be an integer in [1, {MAX_AXIS}]")
            values = np.linspace(lo, hi, n)
        if not np.all(np.isfinite(values)) or len(values) == 0:
            raise InputError(f"--grid {item!r}: values must be finite")
        axes[name] = values
    if not axes:
        raise InputError("give at least one --grid NAME=LO:HI:N")
    runs = int(np.prod([len(v) for v in axes.values()], dtype=float))
    if runs > MAX_RUNS:
        raise InputError(f"the grid has {runs:.3g} runs; at most {MAX_RUNS:.0e} fit in one sweep")
    return axes


def check_sweep_work(X0, P, plant, profile, t_final: float, method: str, rtol=None, atol=None,
                     dt: float = 1e-3, force: bool = False) -> None:
    """Refuse (`InputError`) a batch whose estimated CPU time (its steps and runs at
    `furutagen.sim.budget.SWEEP_STEP_S` and `SWEEP_RUN_S`) exceeds `SWEEP_CPU_S`, before it starts.

    The steps of one run are exact for rk4 (``t_final / dt``); for an adaptive method, the first
    run is integrated over its first `furutagen.sim.budget.PROBE_SPAN` s (the same method,
    tolerances, input) and its steps scaled to ``t_final``. A run whose estimate exceeds the solver's limit per run
    (`DEFAULT_MAX_STEPS`) would fail, so it is refused too (``force`` runs anyway).

    Parameters
    ----------
    X0 : (R, nx) initial states;  P : (R, P) parameter vectors (`Params.names` order)
    """
    from furutagen.sim import budget

    if force or not (math.isfinite(t_final) and t_final > 0):
        return                                 # simulate_batch refuses a bad t_final
    runs = len(X0)
    if method == "rk4":
        if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
            return
        per_run, how = t_final / dt, f"t-final / dt = {t_final:g} / {dt:g}"
    else:                                      # one run over a second: milliseconds on the C
        span = min(t_final, budget.PROBE_SPAN)
        probe = simulate_batch(X0[:1], P[:1], plant, profile, span, 2, method, rtol, atol, dt,
                               jobs=1, with_energy=False, keep="final", on_failure="record")
        steps = int(probe.stats[0, 0])
        per_run = max(steps, 1) * t_final / span
        how = f"{method} took {steps} steps over the first {span:g} s of the first run"
    if per_run > DEFAULT_MAX_STEPS:
        raise InputError(f"t-final {t_final:g} s implies about {per_run:.3g} solver steps a run ({how}), more "
                         f"than the solver's limit of {DEFAULT_MAX_STEPS:.3g} a run: every run would fail; "
                         "shorten --t-final (or give --force to record the failures)")
    cpu = runs * (per_run * budget.SWEEP_STEP_S[method] + budget.SWEEP_RUN_S[method])
    budget.check_work(f"sweep of {runs} runs of {t_final:g} s ({how}; {per_run:.3g} steps a run at "
                      f"{budget.SWEEP_STEP_S[method] * 1e9:g} ns a step)", cpu, budget.SWEEP_CPU_S,
                      "CPU-s", "--t-final or the --grid", force)
