"""Coverage of identify's 95 % intervals, measured on synthetic rigs whose truth is known.

Each rig is the QUBE-Servo 2 (rigid model) with its own pendulum mass and inertia, arm damping,
pendulum damping and arm Coulomb friction, simulated in continuous time (DOP853, tight
tolerances) under the default excitation (`furutagen excite`'s multisine, 1 V, 8 s at 1 kHz),
with a small unmodelled input delay, its angles quantised to the encoder counts and disturbed by
coloured (AR(1)) noise of a drawn level. `identify` fits m1, I1, b0, b1, fc0 from the preset's
base values (as a user would). Reported per free parameter: the share of rigs whose stated
95 % interval holds the truth, for the intervals `identify` prints (batch-means sandwich, t with
B - 1 dof) and for the two alternatives it was chosen against (the white-noise Gauss-Newton
covariance, Newey-West), each with a Wilson 95 % interval of the share; convergence and wall
time; the median true relative error.

With ``--design d-optimal`` (or ``minimax``, optionally with ``--design-range NAME=LOW:HIGH``) every
rig is logged under `excite --design ...`'s signal instead,
designed once for the free set at the preset's base values (as a user would: the design comes
before the rig is known) with the default's peak, length and rate, its swing limit (excite's
default ``--max-swing`` 0.5 rad) and optionally ``--max-arm``; the rigs themselves (a seed's
draws) are the same as without it, so two runs of one seed compare the excitations.

    nice python bench/identify_coverage.py [--rigs 100] [--seed 1] [--json bench/identify_coverage.json]
                                           [--design d-optimal|minimax [--max-arm RAD]
                                            [--design-range NAME=LOW:HIGH]]
"""
from __future__ import annotations

import argparse
import json
import math
import os
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np

from furutagen.core.errors import SolverError
from furutagen.identify import uncertainty as unc
from furutagen.identify.design import CRITERIA
from furutagen.identify.excite import signal
from furutagen.identify.fit import identify
from furutagen.identify.log import Log
from furutagen.model.plant import preset_plant
from furutagen.sim.simulation import simulate
from furutagen.sim.torque import held

FREE = ("m1", "I1", "b0", "b1", "fc0")
#: The default excitation of this benchmark (and of the identify page's example).
EXCITATION = {"kind": "multisine", "amplitude": 1.0, "duration": 8.0, "rate": 1000.0}
#: excite's default --max-swing, the limit the designed signal is kept within (rad).
MAX_SWING = 0.5
#: The designed signal (t, u) when --design d-optimal is given (set once, before the workers fork).
DESIGNED = None


def excitation():
    """The input every rig is logged under: the designed signal if any, else the default multisine."""
    if DESIGNED is not None:
        return DESIGNED
    return signal(EXCITATION["kind"], EXCITATION["amplitude"], EXCITATION["duration"], EXCITATION["rate"])


def design_excitation(criterion, max_arm, ranges=None):
    """`excite --design CRITERION` for FREE at qube2's base values, the default's peak, length, rate
    and swing limit; returns the signal and a description for the results."""
    from furutagen.identify.design import designed_multisine

    base = preset_plant("qube2")
    w0 = time.perf_counter()
    made = designed_multisine(base, list(FREE), EXCITATION["amplitude"], EXCITATION["duration"],
                              EXCITATION["rate"], MAX_SWING, max_arm, None,
                              progress=lambda line: print(line, flush=True), criterion=criterion, ranges=ranges)
    top = np.argsort(made.powers)[::-1][:5]
    info = {"design": criterion, "design_ranges": ranges, "design_scenarios": made.scenarios,
            "max_swing": MAX_SWING, "max_arm": None if math.isinf(max_arm) else max_arm,
            "peak": float(np.max(np.abs(made.u))), "swing": made.swing, "arm_range": made.arm_range,
            "d_efficiency": made.d_efficiency, "evaluations": made.evaluations,
            "expected_se_design": made.design_se, "expected_se_default": made.default_se,
            "default_scale": made.default_scale, "default_arm_range": made.default_arm_range,
            "strongest_lines_hz": [made.frequencies[j] for j in top],
            "strongest_lines_power": [made.powers[j] for j in top], "design_wall_s": time.perf_counter() - w0}
    return (made.t, made.u), info


def draw_rig(rng, base):
    """One rig: (true plant, its description). Ranges: m1, I1 +-15/25 %, b0 x 0.7-1.4 of the preset,
    b1 2e-5..3e-4 N m s/rad, fc0 1e-4..6e-4 N m; encoder 1024/2048/4096 counts; AR(1) noise with
    coefficient 0..0.9 and a level of 0..1 quantisation steps' rms; an input delay of 0..0.5 ms."""
    p = base.params
    truth = {"m1": p.m1 * rng.uniform(0.85, 1.15), "I1": p.I1 * rng.uniform(0.8, 1.25),
             "b0": p.b0 * rng.uniform(0.7, 1.4), "b1": rng.uniform(2e-5, 3e-4), "fc0": rng.uniform(1e-4, 6e-4)}
    rig = {"truth": truth, "counts": int(rng.choice([1024, 2048, 4096])), "ar": float(rng.uniform(0.0, 0.9)),
           "noise_steps": float(rng.uniform(0.0, 1.0)), "delay_s": float(rng.uniform(0.0, 5e-4))}
    return base.with_params(p.replace(**truth)), rig


def rig_log(true, rig, rng):
    """The rig's log: continuous-time simulation, delayed input, quantised, coloured noise."""
    t, u = excitation()
    # the plant sees the input delay_s late: the held samples start delay_s after their stamps
    applied = held(t + rig["delay_s"], u)
    # the generated C's Dormand-Prince 5(4) at tight tolerances (agrees with scipy's DOP853 at
    # 1e-10 to 1e-8 rad on this log, at a tenth of the CPU)
    r = simulate(true, x0=(0, math.pi, 0, 0), u=applied, t_final=float(t[-1]), points=len(t), engine="c",
                 method="dopri", rtol=1e-10, atol=1e-12)
    q = 2 * math.pi / rig["counts"]
    level = rig["noise_steps"] * q / math.sqrt(12)
    e = rng.normal(0.0, 1.0, r.x[:, :2].shape)
    a = rig["ar"]
    for k in range(1, len(e)):                          # unit-variance AR(1) noise
        e[k] = a * e[k - 1] + math.sqrt(1 - a * a) * e[k]
    theta = np.round(r.x[:, :2] / q) * q + level * e
    return Log("rig", r.t, theta, u)


def wilson(k, n, z=1.96):
    if n == 0:
        return [None, None]
    p = k / n
    c = (p + z * z / (2 * n)) / (1 + z * z / n)
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return [c - h, c + h]


def one_rig(job):
    """Draw, simulate and identify rig ``i`` of ``seed``: its row of the results."""
    seed, i = job
    base = preset_plant("qube2")
    rng = np.random.default_rng([seed, i])
    true, rig = draw_rig(rng, base)
    log = rig_log(true, rig, rng)
    w0 = time.perf_counter()
    row = {"rig": i, **rig}
    try:
        fit = identify(base, log, list(FREE), encoder_counts=rig["counts"], max_time=60.0)
    except SolverError as exc:
        row.update(converged=False, error=str(exc), wall_s=time.perf_counter() - w0)
        print(json.dumps({"rig": i, "converged": False, "error": str(exc)[:200]}), flush=True)
        return row
    pc = fit.pieces
    K, r, P, sc = pc["K"], pc["r"], pc["P"], pc["scale"]

    def se_of(C):
        return np.sqrt(np.maximum(np.diag(C), 0)) * sc

    C_nw, bw = unc.newey_west_covariance(K, r, P)
    C_b, dof = unc.block_covariance(K, r, P)
    se = {"block": se_of(C_b), "white": se_of(unc.white_covariance(K, r, P, pc["sigma2"])), "newey_west": se_of(C_nw)}
    se["max_block_white"] = np.maximum(se["block"], se["white"])
    se["max_block_newey_west"] = np.maximum(se["block"], se["newey_west"])
    se_nw = se["newey_west"]
    zq, tq = unc.t_quantile(None), unc.t_quantile(dof)
    quantile = {"block": tq, "white": zq, "newey_west": zq, "max_block_white": tq, "max_block_newey_west": tq}
    cover = {m: {} for m in se}
    for j, k in enumerate(FREE):
        err = fit.estimates[k] - rig["truth"][k]
        for m in se:
            cover[m][k] = bool(abs(err) <= quantile[m] * se[m][j])
    row.update(converged=True, wall_s=time.perf_counter() - w0, solver=fit.solver, iterations=fit.iterations,
               estimates=fit.estimates, std_errors=fit.std_errors, all_std_errors={m: v.tolist() for m, v in se.items()},
               std_errors_white=fit.uncertainty["std_errors_white"],
               std_errors_newey_west=dict(zip(FREE, se_nw.tolist())), newey_west_bandwidth=bw,
               relative_error={k: fit.estimates[k] / rig["truth"][k] - 1 for k in FREE},
               input_delay=fit.input_delay, verdict=(fit.quality or {}).get("verdict"),
               variance_ratio=(fit.quality or {}).get("variance_ratio"),
               residual_tests_pass=fit.residual_tests["pass"], cover=cover)
    print(json.dumps({"rig": i, "wall_s": round(row["wall_s"], 2), "delay": [rig["delay_s"], fit.input_delay["estimate_s"]],
                      "z_block": {k: round((fit.estimates[k] - rig["truth"][k]) / se["block"][j], 2)
                                  for j, k in enumerate(FREE)},
                      "z_white": {k: round((fit.estimates[k] - rig["truth"][k]) / se["white"][j], 2)
                                  for j, k in enumerate(FREE)}}), flush=True)
    return row


def summarise(rows, total_wall_s, excitation_info=None):
    """Coverage per method and parameter (with Wilson intervals), convergence, errors, verdicts.
    ``stated``: the intervals identify prints (its std_errors with t of the batch means' dof)."""
    ok = [r for r in rows if r["converged"]]
    tq = unc.t_quantile(unc.BLOCKS - 1)
    for r in ok:
        r["cover"]["stated"] = {k: bool(abs(r["estimates"][k] - r["truth"][k]) <= tq * r["std_errors"][k])
                                for k in FREE}
    summary = {"rigs": len(rows), "converged": len(ok), "excitation": excitation_info or EXCITATION, "free": list(FREE),
               "total_wall_s": total_wall_s,
               "fit_wall_s": {"median": float(np.median([r["wall_s"] for r in rows])),
                              "max": float(max(r["wall_s"] for r in rows))},
               "not_converged": [{"rig": r["rig"], "error": r["error"]} for r in rows if not r["converged"]],
               "coverage": {}, "median_abs_relative_error": {}}
    for method in ok[0]["cover"]:
        summary["coverage"][method] = {}
        for k in FREE:
            hits = sum(r["cover"][method][k] for r in ok)
            summary["coverage"][method][k] = {"share": hits / max(1, len(ok)), "wilson95": wilson(hits, len(ok))}
    for k in FREE:
        summary["median_abs_relative_error"][k] = float(np.median([abs(r["relative_error"][k]) for r in ok]))
    summary["verdicts"] = {v: sum(1 for r in ok if r["verdict"] == v) for v in {r["verdict"] for r in ok}}
    return summary


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rigs", type=int, default=100)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--json")
    ap.add_argument("--workers", type=int, default=1, help="processes (default 1)")
    ap.add_argument("--summarise", metavar="JSON", help="recompute the summary of a saved run (no fits)")
    ap.add_argument("--design", choices=["none", *CRITERIA], default="none",
                    help="log every rig under excite --design CRITERION's signal, designed once at the base values")
    ap.add_argument("--design-range", action="append", default=[], metavar="NAME=LOW:HIGH",
                    help="with --design: judge the design on the corners of this range too (excite --design-range)")
    ap.add_argument("--max-arm", type=float, default=None,
                    help="with --design: the arm travel the design may cause, rad (default: no limit)")
    args = ap.parse_args()
    if args.max_arm is not None and args.design == "none":
        ap.error("--max-arm shapes the designed signal: give --design")
    if args.max_arm is not None and not (args.max_arm > 0 and math.isfinite(args.max_arm)):
        ap.error(f"--max-arm must be a finite angle > 0 rad, got {args.max_arm!r}")
    if args.summarise:
        with open(args.summarise) as fh:
            saved = json.load(fh)
        saved["summary"] = summarise(saved["rigs"], saved["summary"]["total_wall_s"], saved["summary"]["excitation"])
        print(json.dumps(saved["summary"], indent=2))
        with open(args.json or args.summarise, "w") as fh:
            json.dump(saved, fh, indent=2)
        return
    start = time.perf_counter()
    info = None
    if args.design != "none":
        global DESIGNED
        from furutagen.identify.design import parse_ranges

        DESIGNED, design_info = design_excitation(args.design, math.inf if args.max_arm is None else args.max_arm,
                                                  parse_ranges(args.design_range, preset_plant("qube2")))
        info = {**EXCITATION, **design_info}
        print(json.dumps(info, default=float), flush=True)
    from multiprocessing import get_context

    with get_context("fork").Pool(args.workers) as pool:
        rows = pool.map(one_rig, [(args.seed, i) for i in range(args.rigs)], chunksize=1)
    summary = summarise(rows, time.perf_counter() - start, info)
    print(json.dumps(summary, indent=2, default=float))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"summary": summary, "rigs": rows}, fh, indent=2, default=float)


if __name__ == "__main__":
    main()
