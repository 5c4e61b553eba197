"""Work budgets: what a simulation request implies, said and checked before the work starts.

A long run is not started blind. A run longer than `PROBE_ABOVE` seconds of simulated time is
first integrated over its first `PROBE_SPAN` second(s) with the same engine, tolerances and
input; the steps that took, scaled to the whole ``t_final``, are the run's estimated work (a
fixed-step method's work is exact: ``t_final / dt``). A shorter run is not probed: the
solver's limit per segment bounds it (exit 1 when spent). A run whose estimate exceeds the step
budget (``--max-steps``, default `furutagen.sim.simulation.DEFAULT_MAX_STEPS`) is refused with
exit 2 before it starts, saying the estimate and how to raise the budget; the solver's own
limit per segment stays the backstop for a run whose later motion is busier than its start.

May import: core, model, ``sim.results`` (not ``sim.simulation``, which calls this).
"""
from __future__ import annotations

import contextlib
import math
from collections.abc import Callable

import numpy as np

from furutagen.core.errors import InputError
from furutagen.sim.results import MAX_POINTS

#: Runs longer than this (s of simulated time) are probed before they start.
PROBE_ABOVE = 10.0
#: The probe integrates this much of the run's start (s).
PROBE_SPAN = 1.0
#: A run whose initial rates cover more half-turns than this (``max |rate| * t_final / pi``) is
#: probed whatever its length: a start at 1e6 rad/s needs millions of steps for half a second.
FAST_TURNS = 1e4
#: A probe may always take this many steps (a fraction of a second), so that its count, not only
#: "more than its share", is reported for a run far over budget.
PROBE_MIN_CAP = 100_000
#: The same for a Python-level engine (scipy, pinocchio): 2000 steps, at most 40,000 Python calls.
PYTHON_PROBE_MIN_CAP = 2_000

#: Output rows a command writes unless ``--max-points`` raises it (at most
#: `furutagen.sim.results.MAX_POINTS`); a trajectory.csv row is about `CSV_ROW_BYTES`.
DEFAULT_MAX_POINTS = 2_000_000
CSV_ROW_BYTES = 120

#: Called with one line saying the estimated work of a probed run (the CLI points it at
#: stderr); None says nothing.
announce: Callable[[str], None] | None = None


def probe_work(runner, pieces, x0, feedback=None) -> dict:
    """Solver steps and right-hand-side evaluations ``runner`` takes over ``pieces``
    [(a, b, segment)] from ``x0``, no output: ``{"steps": int, "rhs_evals": int}``."""
    state = np.array(x0, float)
    work = {"steps": 0, "rhs_evals": 0}
    for a, b, seg in pieces:
        if b - a <= 1e-12 * max(1.0, abs(a)):
            continue
        kwargs = {"feedback": feedback} if feedback is not None else {}
        _, state, stats = runner.integrate(state, a, b, seg, np.empty(0), **kwargs)
        for key in work:
            work[key] += int(stats.get(key, 0))
    return work


def probe_steps(runner, pieces, x0, feedback=None) -> int:
    """Solver steps ``runner`` takes over ``pieces`` [(a, b, segment)] from ``x0``, no output."""
    return probe_work(runner, pieces, x0, feedback)["steps"]


#: A Python-level engine's (scipy, pinocchio) work: solver steps plus right-hand-side evaluations,
#: each a Python call (an implicit method's step also solves a Newton system). Radau on the paper
#: preset takes about 7.8e3 of them per simulated second, at about 1 CPU-s; RK45 about 900.
PYTHON_WORK = 5e5
#: The fewest right-hand-side evaluations one accepted step of each scipy method takes (its stages;
#: an implicit method at least one Newton iteration per stage): a closed loop's lower bound.
MIN_EVALS_PER_STEP = {"RK45": 6, "RK23": 3, "DOP853": 12, "Radau": 3, "BDF": 1, "LSODA": 1}
#: ``--force`` given (set by `forcing`): `check_python_work` and the input-segment budget let
#: every run through.
forced = False


@contextlib.contextmanager
def forcing(flag: bool):
    """Within the block, the budgets `furutagen.sim.simulation.simulate` checks refuse nothing when
    ``flag`` (a command's --force)."""
    global forced
    before, forced = forced, bool(flag)
    try:
        yield
    finally:
        forced = before


def check_python_work(what: str, t_final: float, work: dict | None) -> None:
    """Refuse (`InputError`) a Python-engine run whose probed work, scaled to ``t_final``, exceeds
    `PYTHON_WORK` (``work`` is `probe_work` over `PROBE_SPAN`, None when the run was not probed)."""
    if forced or not work:
        return
    per_span = work["steps"] + work["rhs_evals"]
    span = work.get("span", PROBE_SPAN)
    estimate = per_span * t_final / span
    seen = (f"more than {work['rhs_evals']} right-hand-side evaluations" if work.get("capped") else
            f"{work['steps']} steps and {work['rhs_evals']} right-hand-side evaluations")
    if estimate > PYTHON_WORK:
        raise InputError(f"t-final {t_final:g} s on {what} implies about {estimate:.3g} Python-level solver calls "
                         f"({seen} over the first {span:g} s), more than the budget of {PYTHON_WORK:.3g}: shorten "
                         "--t-final, take the generated C (--engine c) or CasADi (--engine idas), or give --force")


def check_steps(what: str, t_final: float, max_steps: int, fixed_step: float | None = None,
                probe: Callable[[float, int], int | None] | None = None, fast_rate: float = 0.0) -> int | None:
    """Estimate a run's solver steps; refuse it (`InputError`) when that exceeds ``max_steps``.

    A run is probed when it is long (``t_final`` > `PROBE_ABOVE`: over its first `PROBE_SPAN`) or
    starts fast (``fast_rate * t_final / pi`` > `FAST_TURNS` half-turns: over its first hundredth).
    The probe may take at most its share of the budget (``max_steps * span / t_final``, plus one,
    and at least `PROBE_MIN_CAP`): once it needs more the run is over budget, so the probe itself
    never runs long.

    Parameters
    ----------
    what : the engine and method, for the messages ("idas", "scipy RK45", "c rk4")
    t_final : s;  max_steps : the step budget of the run
    fixed_step : s, the step of a fixed-step method (the work is then exact)
    probe : ``probe(span, cap) -> steps`` over ``[0, span]`` with at most ``cap`` steps, or
        ``-c`` when it needed more than the ``c <= cap`` it was allowed (adaptive methods)
    fast_rate : rad/s, the largest rate of the initial state

    Returns
    -------
    int or None — the estimated steps, or None when the run is not probed.
    """
    fast = math.isfinite(fast_rate) and fast_rate * t_final / math.pi > FAST_TURNS
    if (t_final <= PROBE_ABOVE and not fast) or (probe is None and fixed_step is None):
        return None                           # short: the solver's limit per segment suffices
    if fixed_step is not None:
        if t_final <= PROBE_ABOVE:
            return None                       # a fixed step's short run is bounded by its count
        estimate, how = math.ceil(t_final / fixed_step), f"t-final / dt = {t_final:g} / {fixed_step:g}"
    else:
        span = PROBE_SPAN if t_final > PROBE_ABOVE else t_final / 100
        cap = min(max_steps, max(math.ceil(max_steps * span / t_final) + 1, PROBE_MIN_CAP))
        steps = probe(span, cap)
        if steps < 0:                         # it needed more than -steps (the cap it ran with)
            estimate = math.ceil(-steps * t_final / span)
            how = f"{what} needed more than {-steps} steps over the first {span:g} s"
        else:
            estimate = math.ceil(max(steps, 1) * t_final / span)
            how = f"{what} took {steps} steps over the first {span:g} s"
    if estimate > max_steps:
        raise InputError(f"t-final {t_final:g} s implies about {estimate:.3g} solver steps ({how}), "
                         f"more than the step budget of {max_steps:.3g} (--max-steps): raise --max-steps "
                         f"(at most 1e9) to run it, or shorten --t-final")
    if announce is not None:
        announce(f"{what}: t-final {t_final:g} s, about {estimate:.3g} solver steps ({how}); "
                 f"budget {max_steps:.3g} (--max-steps)")
    return estimate


def check_points(points, max_points: int | None = None) -> None:
    """Refuse (`InputError`) more output rows than the budget ``max_points`` (default
    `DEFAULT_MAX_POINTS`), saying the bytes they would take."""
    budget = DEFAULT_MAX_POINTS if max_points is None else max_points
    if isinstance(budget, bool) or not isinstance(budget, int) or not 2 <= budget <= MAX_POINTS:
        raise InputError(f"--max-points must be an integer in [2, {MAX_POINTS:.0e}], got {max_points!r}")
    if isinstance(points, int) and not isinstance(points, bool) and points > budget:
        raise InputError(f"--points {points} is about {points * CSV_ROW_BYTES:.3g} bytes of CSV "
                         f"({CSV_ROW_BYTES} a row), more than the budget of {budget} rows (--max-points): "
                         f"raise --max-points (at most {MAX_POINTS:.0e}) to write them")


# --- work budgets of the commands that scale with an option ------------------------------------
# Each budget is in the command's own unit of work, counted (never timed) before the work starts,
# so the same command line is accepted or refused on every machine. Each admits many times the
# command's default and about a minute of work on one core (measured on the project's 2-core
# machine under load, docs/robustness.md); ``--force`` runs past them.

#: check: random states, each evaluated by three backends (1000 took 1.4 CPU-s).
CHECK_SAMPLES = 20_000
#: basin: runs x control intervals of each run (40 x 40 runs of 2500 intervals: 0.13 s on two threads).
BASIN_INTERVALS = 2e8
#: basin --controller nmpc: runs x samples, each an NMPC solve (about 1 ms of CPU at N = 20, so the
#: default 51 x 51 grid of 5 s, 1.3e6 solves, is about 11 minutes on two threads; far more than
#: a minute, but a map of an NMPC is that costly).
BASIN_NMPC_SOLVES = 2e6
#: excite: samples of the signal, each a breakpoint of the simulation that checks the swing
#: (8e5 samples: more than 25 CPU-s; the default is 8001).
EXCITE_SAMPLES = 200_000
#: simulate: segments of the input (a csv: file's rows), each a restart of the solver
#: (10^4 of them: about 10 CPU-s on IDAS).
INPUT_SEGMENTS = 200_000
#: sweep: the generated C's CPU cost of one step and of one run's setup, per method (s), so that the
#: budget is the same length of work whatever the method: measured on the project's machine over
#: 200 runs from theta1 in [0, 1] rad of 0.5 s and 5 s (rk4 59-76 ns a step; dopri 337-398 ns;
#: IDAS 1.5-2.1 us a step and 0.6 ms a run to set up). A step budget alone (10^9 steps, right for
#: rk4) let 10^5 IDAS runs of 0.5 s through: 148 CPU-s, with most of it in the runs' setup.
SWEEP_STEP_S = {"rk4": 7.5e-8, "dopri": 4e-7, "idas": 2e-6}
SWEEP_RUN_S = {"rk4": 2e-5, "dopri": 2e-5, "idas": 6e-4}
#: sweep: the estimated CPU-s of its runs.
SWEEP_CPU_S = 60.0
#: phase: trajectories x output points of each (200 x 20001: 14 CPU-s, 0.86 GB).
PHASE_POINTS = 2e7
#: phase: the points a trajectory counts at least, whatever its length (20,000 trajectories of
#: 0.05 s took 10 s on the loaded 2-core machine; 10^6 of them were accepted and ran for minutes).
PHASE_MIN_POINTS = 1000


def check_work(what: str, amount: float, budget: float, unit: str, lower: str, force: bool = False) -> None:
    """Refuse (`InputError`) a command whose counted work ``amount`` exceeds ``budget``.

    Parameters
    ----------
    what : what the work is, for the message ("check --samples 100000")
    amount, budget : the work and its budget, in ``unit`` ("random states", "solver steps")
    lower : the options that lower the work, for the message ("--samples")
    force : run anyway (``--force``)
    """
    if force or not amount > budget:
        return
    raise InputError(f"{what} is about {amount:.3g} {unit}, more than the budget of {budget:.3g} {unit}: "
                     f"lower {lower}, or give --force to run it anyway")
