"""Identification against what a competent user writes instead: ``least_squares`` on a numba RK4.

The same synthetic log (the QUBE-Servo 2 with changed I0, I1, b1, fc0; an 8 s multisine at
1 kHz; angles quantised to 2048 counts), the same four free parameters plus the input delay
`identify` estimates by default and the initial state, the same model discretization (per
sample, input held: one RK4 step over the delay under the previous input, then
``shooting.SUBSTEPS`` steps over the rest, as `furutagen.identify.shooting.rk4_step_graph`), the
paper model (the baseline's equations; qube2's default is the rigid one), the same cost
1/2 sum((log - model) / sigma)^2 and the same starting point (the preset's parameters, a delay of
``DELAY_SCALE``, the log's first angles and differenced velocities). The baseline (issue 38.3):
the paper model's right-hand side written out by hand, the RK4 loop over the samples, both
compiled by ``numba.njit`` (warmed before timing: its
compilation is reported apart, as furutagen's first fit is), ``scipy.optimize.least_squares``
(trf, finite differences, x_scale="jac") - single shooting. Reported: wall and CPU time of each
(interleaved pairs), the final costs, the estimates' agreement; furutagen's first fit of the
process, a cold fit (the step library compiled into an empty cache), the IPOPT solver, six
parameters. (The pure-Python RK4 that earlier rounds compared against is no baseline any more.)

    python bench/identify_bench.py [--pairs 3] [--json bench/identify_results.json]
"""
from __future__ import annotations

import argparse
import json
import math
import os
import time

# one BLAS thread for both sides: a threaded BLAS on a shared 2-core machine only adds noise
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np

from furutagen.identify.excite import signal
from furutagen.identify.fit import identify
from furutagen.identify.free_set import DELAY_SCALE
from furutagen.identify.shooting import SUBSTEPS
from furutagen.identify.log import Log
from furutagen.model.plant import preset_plant
from furutagen.sim.simulation import simulate
from furutagen.sim.torque import held

COUNTS = 2048
Q = 2 * math.pi / COUNTS
SIGMA = Q / math.sqrt(12)
FREE = ("I0", "I1", "b1", "fc0")
#: The six-parameter case of issue 27 (adds the arm's viscous friction and the motor constant).
FREE6 = ("I0", "I1", "b0", "b1", "fc0", "km")


def cpu_now():
    """CPU seconds of this process and its finished children (the compiler's runs)."""
    import resource

    ch = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.process_time() + ch.ru_utime + ch.ru_stime


def timed_identify(base, log, free, **kw):
    """The whole `identify` call (its log checks included): (fit, wall s, CPU s)."""
    w0, c0 = time.perf_counter(), cpu_now()
    fit = identify(base, log, list(free), encoder_counts=COUNTS, **kw)
    return fit, time.perf_counter() - w0, cpu_now() - c0


def cost_of(fit, log):
    """1/2 sum((log - model) / sigma)^2 from the fit's rms residuals."""
    return 0.5 * log.n * (fit.rms_residual["theta0"] ** 2 + fit.rms_residual["theta1"] ** 2) / SIGMA ** 2


def make_log():
    base = preset_plant("qube2", "paper")      # the baseline's equations (qube2 defaults to rigid)
    p = base.params
    true = base.with_params(p.replace(I0=p.I0 * 0.8, I1=p.I1 * 1.3, b1=2e-4, fc0=4e-4))
    t, u = signal("multisine", 2.0, 8.0, 1000.0)
    r = simulate(true, x0=(0, math.pi, 0, 0), u=held(t, u), t_final=float(t[-1]), points=len(t),
                 engine="scipy", method="DOP853", rtol=1e-11, atol=1e-11)
    return base, true, Log("bench", r.t, np.round(r.x[:, :2] / Q) * Q, u)


#: The order of the baseline's parameter array.
NUMBA_PARAMS = ("g", "L0", "l1", "m1", "I0", "I1", "b0", "b1", "fc0", "fc1", "v_eps", "Rm", "km")


def numba_simulator():
    """``simulate(q, x0, t, u, out)``: RK4 per sample of the paper model (the equations written out by hand, as a user would),
    input held, angles into ``out`` (n, 2); q in `NUMBA_PARAMS` order. Compiled by numba."""
    import numba

    @numba.njit(cache=True)
    def rhs(q, x, u, out):
        g, L0, l1, m1, I0, I1, b0, b1, fc0, fc1, ve, Rm, km = (q[0], q[1], q[2], q[3], q[4], q[5], q[6],
                                                               q[7], q[8], q[9], q[10], q[11], q[12])
        v0, v1 = x[2], x[3]
        s, c = math.sin(x[1]), math.cos(x[1])
        m00 = I0 + m1 * L0 * L0 + m1 * l1 * l1 * s * s
        m01 = m1 * L0 * l1 * c
        m11 = I1 + m1 * l1 * l1
        tau = km * (u - km * v0) / Rm
        h0 = 2 * m1 * l1 * l1 * s * c * v0 * v1 - m1 * L0 * l1 * s * v1 * v1
        h1 = -m1 * l1 * l1 * s * c * v0 * v0 - m1 * g * l1 * s
        r0 = tau - h0 - b0 * v0 - fc0 * math.tanh(v0 / ve)
        r1 = -h1 - b1 * v1 - fc1 * math.tanh(v1 / ve)
        det = m00 * m11 - m01 * m01
        out[0] = v0
        out[1] = v1
        out[2] = (m11 * r0 - m01 * r1) / det
        out[3] = (m00 * r1 - m01 * r0) / det

    @numba.njit(cache=True)
    def rk4(q, x, uk, h, k1, k2, k3, k4, y):
        rhs(q, x, uk, k1)
        for i in range(4):
            y[i] = x[i] + h / 2 * k1[i]
        rhs(q, y, uk, k2)
        for i in range(4):
            y[i] = x[i] + h / 2 * k2[i]
        rhs(q, y, uk, k3)
        for i in range(4):
            y[i] = x[i] + h * k3[i]
        rhs(q, y, uk, k4)
        for i in range(4):
            x[i] += h / 6 * (k1[i] + 2 * k2[i] + 2 * k3[i] + k4[i])

    @numba.njit(cache=True)
    def simulate(q, delay, x0, t, u, out):
        x = x0.copy()
        k1, k2, k3, k4, y = np.empty(4), np.empty(4), np.empty(4), np.empty(4), np.empty(4)
        out[0, 0], out[0, 1] = x[0], x[1]
        for k in range(len(t) - 1):
            h = t[k + 1] - t[k]
            # the previous input acts for the delay, then this sample's (0 before the log)
            rk4(q, x, u[k - 1] if k > 0 else 0.0, delay, k1, k2, k3, k4, y)
            for _ in range(SUBSTEPS):
                rk4(q, x, u[k], (h - delay) / SUBSTEPS, k1, k2, k3, k4, y)
            out[k + 1, 0], out[k + 1, 1] = x[0], x[1]

    return simulate


def single_shooting(base, log, x_init, simulate_numba):
    from scipy.optimize import least_squares

    values = base.params.as_dict()
    scale = np.array([values[n] if values[n] else 1e-3 for n in FREE])
    t, u, y = log.t, np.ascontiguousarray(log.u, dtype=float), log.theta
    index = [NUMBA_PARAMS.index(n) for n in FREE]
    q0 = np.array([values[n] for n in NUMBA_PARAMS])
    out = np.empty((len(t), 2))
    nf = len(FREE) + 1                     # the parameters and the input delay (scaled as identify scales it)

    def residual(z):
        q = q0.copy()
        q[index] = z[:nf - 1] * scale
        simulate_numba(q, z[nf - 1] * DELAY_SCALE, np.ascontiguousarray(z[nf:]), t, u, out)
        return ((out - y) / SIGMA).ravel()

    z0 = np.concatenate([np.ones(nf), x_init])
    lower = np.concatenate([[1e-6, 1e-6, 0, 0, 0], -np.inf * np.ones(4)])
    upper = np.concatenate([np.inf * np.ones(nf - 1), [float(np.min(np.diff(t))) / DELAY_SCALE], np.inf * np.ones(4)])
    start = time.perf_counter()
    c0 = cpu_now()
    sol = least_squares(residual, z0, method="trf", x_scale="jac", bounds=(lower, upper), max_nfev=200)
    wall = time.perf_counter() - start
    cpu = cpu_now() - c0
    est = dict(zip(FREE, (sol.x[:nf - 1] * scale).tolist()))
    return {"wall_time_s": wall, "cpu_s": cpu, "cost": float(sol.cost), "nfev": int(sol.nfev), "estimates": est,
            "input_delay_s": float(sol.x[nf - 1] * DELAY_SCALE), "status": sol.message}


def main():
    import tempfile

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", help="write the results here")
    ap.add_argument("--pairs", type=int, default=3, help="interleaved pairs (furutagen, scipy), default 3")
    args = ap.parse_args()
    base, true, log = make_log()
    vel = np.gradient(log.theta, log.t, axis=0)[0]
    x_init = np.array([*log.theta[0], *vel])
    # the first fit of the process (loads the model's CasADi graph), then a cold one: the step
    # library compiled into an empty cache (gcc's CPU counted)
    _, first_wall, first_cpu = timed_identify(base, log, FREE)
    root = os.environ.get("FURUTAGEN_CACHE")
    with tempfile.TemporaryDirectory(prefix="furutagen-bench-cache-") as tmp:
        os.environ["FURUTAGEN_CACHE"] = tmp
        try:
            cold, cold_wall, cold_cpu = timed_identify(base, log, FREE)
        finally:
            if root is None:
                del os.environ["FURUTAGEN_CACHE"]
            else:
                os.environ["FURUTAGEN_CACHE"] = root
    w0, c0 = time.perf_counter(), cpu_now()
    simulate_numba = numba_simulator()
    single_shooting(base, log, x_init, simulate_numba)     # compiles (or loads numba's cache)
    numba_first = {"wall_time_s": time.perf_counter() - w0, "cpu_s": cpu_now() - c0}
    pairs = []
    for _ in range(args.pairs):          # A B A B: both see the same machine load
        load = os.getloadavg()[0]
        fit, wall, cpu = timed_identify(base, log, FREE)
        ss = single_shooting(base, log, x_init, simulate_numba)
        pairs.append({"furutagen_s": wall, "furutagen_cpu_s": cpu, "numba_scipy_s": ss["wall_time_s"],
                      "numba_scipy_cpu_s": ss["cpu_s"], "ratio": ss["wall_time_s"] / wall,
                      "cpu_ratio": ss["cpu_s"] / cpu, "load": load})
        print(json.dumps(pairs[-1]), flush=True)
    ipopt, ipopt_wall, ipopt_cpu = timed_identify(base, log, FREE, solver="ipopt")   # the previous solver
    six, six_wall, six_cpu = timed_identify(base, log, FREE6)
    ratios = [p["ratio"] for p in pairs]
    truth = {n: getattr(true.params, n) for n in FREE}
    agreement = {n: {"relative": abs(fit.estimates[n] / ss["estimates"][n] - 1),
                     "std_errors": abs(fit.estimates[n] - ss["estimates"][n]) / fit.std_errors[n]} for n in FREE}
    agreement["input_delay"] = {"furutagen_s": fit.input_delay["estimate_s"], "baseline_s": ss["input_delay_s"],
                                "std_errors": abs(fit.input_delay["estimate_s"] - ss["input_delay_s"])
                                / fit.input_delay["std_error_s"]}
    res = {"log": "qube2 (paper model), 8 s multisine at 1 kHz, 2048 counts", "free": list(FREE), "truth": truth,
           "furutagen_multiple_shooting": {"solver": fit.solver, "wall_time_s": pairs[-1]["furutagen_s"],
                                           "cpu_s": pairs[-1]["furutagen_cpu_s"], "cost": cost_of(fit, log),
                                           "iterations": fit.iterations, "estimates": fit.estimates,
                                           "std_errors": fit.std_errors},
           "first_fit_of_the_process": {"wall_time_s": first_wall, "cpu_s": first_cpu},
           "cold_fit_compiling": {"wall_time_s": cold_wall, "cpu_s": cold_cpu,
                                  "same_estimates": cold.estimates == fit.estimates},
           "furutagen_ipopt": {"wall_time_s": ipopt_wall, "cpu_s": ipopt_cpu, "cost": cost_of(ipopt, log),
                               "iterations": ipopt.iterations, "estimates": ipopt.estimates},
           "baseline": "scipy.optimize.least_squares (trf, finite differences) on a numba-jitted RK4 of the "
                       "same model, same cost, same start (single shooting)",
           "numba_least_squares_single_shooting": ss,
           "numba_first_fit_with_compilation": numba_first,
           "estimates_vs_baseline": agreement,
           "pairs": pairs,
           "speedup": {"median": float(np.median(ratios)), "min": min(ratios), "max": max(ratios)},
           "cpu_speedup_median": float(np.median([p["cpu_ratio"] for p in pairs])),
           "six_parameters": {"free": list(FREE6), "wall_time_s": six_wall, "cpu_s": six_cpu,
                              "iterations": six.iterations, "cost": cost_of(six, log),
                              "estimates": six.estimates, "std_errors": six.std_errors,
                              "truth": {n: getattr(true.params, n) for n in FREE6}},
           "load_average_end": os.getloadavg()[0]}
    print(json.dumps(res, indent=2))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(res, fh, indent=2)


if __name__ == "__main__":
    main()
