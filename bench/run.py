"""Benchmarks: every engine on the paper experiment at matched accuracy, against scipy RK45.

    python bench/run.py [--quick] [--json FILE]

For each engine a short tolerance sweep (step sweep for RK4) against a tight DOP853 reference
picks the loosest setting whose final-state error is <= 1e-6; at that setting the median wall
time of >= 5 runs, steps, function evaluations, achieved error and peak memory are measured,
and speed is reported as a ratio to scipy RK45 measured in the same run. Then the cost of one
forward-dynamics call (numpy, CasADi from Python, pin.aba, generated C in a C loop) and the
time of a phase portrait from 2,000 trajectories. Prints a Markdown table; writes JSON.
Nothing here is asserted: the test suite only runs --quick as a smoke test.
"""
from __future__ import annotations

import argparse
import json
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
import timeit
import tracemalloc
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from furutagen import codegen  # noqa: E402
from furutagen.params import PRESETS  # noqa: E402
from furutagen.simulation import simulate  # noqa: E402

TARGET = 1e-6
P = PRESETS["paper"]


def in_process(engine, method=None):
    def run(tol):
        kw = {"rtol": tol, "atol": tol} if tol is not None else {}
        r = simulate(engine=engine, method=method, **kw)
        return r.final_state, r.wall_time, r.stats
    return run


def c_engine(method):
    def run(setting):
        kw = {"dt": setting} if method == "rk4" else {"rtol": setting, "atol": setting}
        r = simulate(engine="c", method=method, **kw)
        return r.final_state, r.wall_time, r.stats
    return run


def furuta_sim(binary, method):
    def run(setting, repeat=1):
        args = [str(binary), "--method", method, "--repeat", str(repeat)]
        args += ["--dt", repr(setting)] if method == "rk4" else ["--rtol", repr(setting), "--atol", repr(setting)]
        t0 = time.perf_counter()
        proc = subprocess.run(args, capture_output=True, text=True, check=True)
        wall = time.perf_counter() - t0
        last = proc.stdout.strip().splitlines()[-1].split(",")
        words = proc.stderr.split()
        stats = {"steps": int(words[1]), "rhs_evals": int(words[3])}
        return np.array([float(v) for v in last[1:5]]), wall, stats
    return run


def sweep(run, settings, reference):
    """Loosest setting meeting TARGET (settings ordered loose -> tight)."""
    for s in settings:
        final, _, _ = run(s)
        err = float(np.max(np.abs(final - reference)))
        if err <= TARGET:
            return s, err
    return settings[-1], err


def peak_rss_kib(args, build_dir):
    """ru_maxrss of the command, measured from the small C parent bench/maxrss.c."""
    exe = build_dir / "maxrss"
    if not exe.exists():
        subprocess.run(["gcc", "-O2", "-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic",
                        str(ROOT / "bench" / "maxrss.c"), "-o", str(exe)], check=True)
    return int(subprocess.run([str(exe), *args], capture_output=True, text=True, check=True).stdout)


def fd_costs(build_dir, quick):
    from furutagen import casadi_model
    from furutagen.multibody import PinocchioModel
    from furutagen.derivation import derive
    from furutagen.numeric import NumericModel
    from furutagen.urdf import prototype_urdf

    dyn = derive("paper").dynamics
    num = NumericModel(dyn, P)
    cm = casadi_model.build(dyn)
    pin = PinocchioModel(prototype_urdf(P, "paper"), P.g)
    q, v, x, p = np.array([0.1, 3.0]), np.array([0.2, -0.3]), np.array([0.1, 3.0, 0.2, -0.3]), P.vector()
    n = 2000 if quick else 20000
    out = {
        "numpy (sympy lambdify)": timeit.timeit(lambda: num.forward(q, v, 0.1), number=n) / n * 1e9,
        "CasADi Function from Python": timeit.timeit(lambda: cm.fd(x, 0.1, p), number=n) / n * 1e9,
        "pinocchio.aba from Python": timeit.timeit(lambda: pin.forward(q, v, 0.1), number=n) / n * 1e9,
    }
    exe = build_dir / "fd_loop"
    # the generated Makefile's default flags (-O2 -flto), so the wrapper inlines into the loop
    subprocess.run(["gcc", "-O2", "-flto", "-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-I", str(build_dir),
                    str(ROOT / "bench" / "fd_loop.c"), str(build_dir / "libfuruta.a"), "-o", str(exe),
                    *codegen.IDAS_LIBS.split(), "-lm"], check=True)
    calls = 1_000_000 if quick else 20_000_000
    runs = [float(subprocess.run([str(exe), str(calls)], capture_output=True, text=True, check=True)
                  .stdout.split()[0]) for _ in range(3)]
    out["generated C, C loop"] = min(runs)
    return out


def phase_cost(trajectories):
    from furutagen import outputs
    from furutagen.phase import phase_portrait

    phase_portrait(t_final=0.5)  # warm: derivation, CasADi, the C library
    t0 = time.perf_counter()
    pp = phase_portrait(extra_trajectories=trajectories, points_per_second=200)
    t1 = time.perf_counter()
    outputs.render_phase(pp)
    t2 = time.perf_counter()
    return {"trajectories": len(pp.trajectories), "compute_s": t1 - t0, "figures_s": t2 - t1,
            "total_s": t2 - t0}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer sweep points and repetitions (smoke test)")
    ap.add_argument("--json", type=Path, help="write the results here")
    args = ap.parse_args(argv)
    quick = args.quick
    tols = [1e-7, 1e-9, 1e-11] if quick else [1e-6, 1e-7, 1e-8, 1e-9, 1e-10, 1e-11, 1e-12]
    dts = [2e-3, 1e-3] if quick else [5e-3, 2e-3, 1e-3, 5e-4]
    repeats = 5

    ref = simulate(engine="scipy", method="DOP853", rtol=1e-13, atol=1e-13).final_state
    build = Path(tempfile.mkdtemp(prefix="furuta_bench_"))
    codegen.write(build, codegen.generate())
    subprocess.run(["make", "-s", "-C", str(build)], check=True)
    binary = build / "furuta_sim"

    engines = [
        ("scipy RK45", in_process("scipy", "RK45"), tols, "py"),  # the baseline
        ("scipy DOP853", in_process("scipy", "DOP853"), tols, "py"),
        ("scipy Radau", in_process("scipy", "Radau"), tols, "py"),
        ("scipy LSODA", in_process("scipy", "LSODA"), tols, "py"),
        ("CasADi IDAS", in_process("idas"), tols, "py"),
        ("CasADi CVODES", in_process("cvodes"), tols, "py"),
        ("C IDAS (--engine c)", c_engine("idas"), tols, "py"),
        ("C DOPRI5 (--engine c)", c_engine("dopri"), tols, "py"),
        ("C RK4 (--engine c)", c_engine("rk4"), dts, "py"),
        ("C IDAS (furuta_sim)", furuta_sim(binary, "idas"), tols, "sim"),
        ("C DOPRI5 (furuta_sim)", furuta_sim(binary, "dopri"), tols, "sim"),
        ("C RK4 (furuta_sim)", furuta_sim(binary, "rk4"), dts, "sim"),
    ]
    rows = []
    for label, run, settings, kind in engines:
        setting, err = sweep(run, settings, ref)
        if kind == "sim":
            # per-simulation cost without process start-up: (T(N + 1) - T(1)) / N
            N = 20 if quick else 200
            one = statistics.median(run(setting, 1)[1] for _ in range(repeats))
            many = statistics.median(run(setting, N + 1)[1] for _ in range(repeats))
            wall = max(many - one, 0.0) / N
            _, _, stats = run(setting)
            flag = ["--dt", repr(setting)] if settings is dts else ["--rtol", repr(setting), "--atol", repr(setting)]
            method = label.split()[1].lower().replace("dopri5", "dopri")
            peak = peak_rss_kib([str(binary), "--method", method, *flag], build) / 1024
            memory = f"{peak:.1f} MiB max RSS"
            peak_mib = peak
        else:
            walls = []
            for _ in range(repeats):
                _, w, stats = run(setting)
                walls.append(w)
            wall = statistics.median(walls)
            tracemalloc.start()  # a separate run: tracing slows Python code down
            run(setting)
            peak_mib = tracemalloc.get_traced_memory()[1] / 2**20
            tracemalloc.stop()
            memory = f"{peak_mib:.2f} MiB Python heap"
        rows.append({"engine": label, "setting": setting, "setting_kind": "dt" if settings is dts else "rtol=atol",
                     "final_state_error": err, "median_wall_s": wall, "steps": int(stats.get("steps", 0)),
                     "evaluations": int(stats.get("rhs_evals", 0)), "peak_memory": memory,
                     "peak_memory_mib": peak_mib})
        print(f"  {label}: {setting:g} -> error {err:.2e}, {wall * 1e3:.3f} ms", file=sys.stderr)
    base = next(r for r in rows if r["engine"] == "scipy RK45")["median_wall_s"]
    for r in rows:
        r["speedup_vs_scipy_RK45"] = base / r["median_wall_s"] if r["median_wall_s"] > 0 else float("inf")
    fd = fd_costs(build, quick)
    phase = phase_cost(200 if quick else 2000)
    shutil.rmtree(build, ignore_errors=True)

    lines = [f"Paper experiment (pulse 0.5 N m for 0.2 s, 5 s, 1001 points), target final-state error "
             f"<= {TARGET:g}; {platform.processor() or platform.machine()}, Python {platform.python_version()}"
             + (", --quick" if quick else ""), "",
             "| engine | setting | final-state error | median wall [ms] | speed-up vs scipy RK45 | steps | "
             "evaluations | peak memory |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['engine']} | {r['setting_kind']} {r['setting']:g} | {r['final_state_error']:.1e} | "
                     f"{r['median_wall_s'] * 1e3:.3f} | {r['speedup_vs_scipy_RK45']:.1f}x | {r['steps']} | "
                     f"{r['evaluations']} | {r['peak_memory']} |")
    lines += ["", "| one forward-dynamics call | ns |", "|---|---|"]
    lines += [f"| {k} | {v:.1f} |" for k, v in fd.items()]
    lines += ["", f"Phase portrait from {phase['trajectories']} trajectories of 5 s: "
              f"{phase['compute_s']:.2f} s to simulate and classify, {phase['figures_s']:.2f} s for the three "
              f"figures, {phase['total_s']:.2f} s in all."]
    table = "\n".join(lines)
    print(table)
    if args.json:
        args.json.write_text(json.dumps({"quick": quick, "engines": rows, "forward_dynamics_ns": fd,
                                         "phase_portrait": phase}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
