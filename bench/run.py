"""Benchmarks: a fair, paired comparison of the engines on the paper experiment.

    python bench/run.py [--quick] [--json FILE] [--md FILE] [--batch RUNS]

Baseline: scipy ``solve_ivp`` RK45 on a scalar right-hand side written as a competent user would
(``bench/fair_rk45.py``: floats, math.sin/cos, the 2x2 solve by hand); numba's version too when
numba is installed. Each engine runs at the loosest setting of a short sweep whose final-state
error is <= 1e-6 against DOP853 at 1e-13 (each engine's error is reported). Timing is paired
and interleaved: every round times the baseline, then the engine (A B A B ...); the ratio of each
pair is kept and the median, quartiles and range of the ratios are reported. Sub-millisecond
engines repeat inside one sample (a sample lasts >= 20 ms). The hand-written dense-output
DOPRI5 (``bench/dopri_dense.c``) and the generated ``furuta_simulate`` are also paired inside one
C process. Then whole-process wall time and peak RSS of a few commands (``/usr/bin/time -v``),
the cost of one forward-dynamics call, a phase portrait, and (``--batch``) a streaming batch.
Nothing here is asserted: the test suite only runs --quick as a smoke test.
"""
from __future__ import annotations

import argparse
import ctypes
import json
import math
import os
import platform
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
import timeit
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

import fair_rk45  # noqa: E402
from furutagen import codegen  # noqa: E402
from furutagen.model.params import PRESETS  # noqa: E402
from furutagen.sim.simulation import simulate  # noqa: E402

TARGET = 1e-6
P = PRESETS["paper"]
POINTS = 1001
SAMPLE_S = 0.02


# ---------------------------------------------------------------------------- engines
# each: setting -> (final state, seconds for ONE simulation, stats dict)

def fair_scipy(method="RK45"):
    def run(tol, reps=1):
        t0 = time.perf_counter()
        for _ in range(reps):
            _, _, xf, st = fair_rk45.simulate(tol, method=method)
        return xf, (time.perf_counter() - t0) / reps, st
    return run


def fair_numba():
    """solve_ivp RK45 on the same right-hand side compiled by numba (None if numba is missing)."""
    try:
        import numba
    except ImportError:
        return None
    jit_rhs = numba.njit(cache=False)(fair_rk45.rhs.__wrapped__ if hasattr(fair_rk45.rhs, "__wrapped__")
                                       else fair_rk45.rhs)
    saved = fair_rk45.rhs

    def run(tol, reps=1):
        fair_rk45.rhs = jit_rhs
        try:
            return fair_scipy()(tol, reps)
        finally:
            fair_rk45.rhs = saved
    return run


def furutagen_engine(engine, method=None):
    """furutagen.simulate; the time is its integration loop (result.wall_time)."""
    def run(setting, reps=1):
        kw = {"dt": setting} if method == "rk4" else {"rtol": setting, "atol": setting}
        walls = []
        for _ in range(reps):
            r = simulate(engine=engine, method=method, **kw)
            walls.append(r.wall_time)
        return r.final_state, sum(walls) / reps, r.stats
    return run


def ctypes_simulate(method):
    """One ctypes call of the generated furuta_simulate (the paper pulse, 1001 outputs)."""
    from furutagen.codegen.engine import C_METHODS, _Options, _Segment, _Stats, _Torque, load

    lib = load("paper", "torque")
    segs = (_Segment * 2)(_Segment(0.0, 0.2, 0.5, 0.0, 0.0), _Segment(0.2, math.inf, 0.0, 0.0, 0.0))
    torque = _Torque(2, segs)
    x0 = np.array([0.0, math.pi, 0.0, 0.0])
    p = np.array(P.vector())
    out = np.zeros((POINTS, 4))
    dbl = ctypes.POINTER(ctypes.c_double)
    err = ctypes.create_string_buffer(256)

    def run(setting, reps=1):
        opt = _Options(C_METHODS[method], setting, setting, setting if method == "rk4" else 1e-3, 10**7)
        st = _Stats()
        args = (x0.ctypes.data_as(dbl), p.ctypes.data_as(dbl), ctypes.byref(torque), 5.0, POINTS,
                ctypes.byref(opt), out.ctypes.data_as(dbl), ctypes.byref(st), err, len(err))
        t0 = time.perf_counter()
        for _ in range(reps):
            rc = lib.furuta_simulate(*args)
        wall = (time.perf_counter() - t0) / reps
        if rc:
            raise RuntimeError(err.value.decode())
        return out[-1].copy(), wall, {"steps": st.steps, "rhs_evals": st.rhs_evals}
    return run


def furuta_sim(binary, method):
    """The furuta_sim process; per-simulation cost (T(1 + N) - T(1)) / N with --repeat."""
    def once(setting, repeat):
        args = [str(binary), "--method", method, "--repeat", str(repeat)]
        args += ["--dt", repr(setting)] if method == "rk4" else ["--rtol", repr(setting), "--atol", repr(setting)]
        t0 = time.perf_counter()
        proc = subprocess.run(args, capture_output=True, text=True, check=True)
        return proc, time.perf_counter() - t0

    def run(setting, reps=1):
        n = max(10, reps)
        proc, t1 = once(setting, 1)
        _, tn = once(setting, 1 + n)
        last = proc.stdout.strip().splitlines()[-1].split(",")
        words = proc.stderr.split()
        return (np.array([float(v) for v in last[1:5]]), max(tn - t1, 1e-9) / n,
                {"steps": int(words[1]), "rhs_evals": int(words[3])})
    return run


def hand_dopri(binary):
    """bench/dopri_dense.c, the hand-written dense-output DOPRI5 (its own in-process timing)."""
    def run(tol, reps=1):
        proc = subprocess.run([str(binary), repr(tol), "1", str(max(5, reps))], capture_output=True, text=True,
                              check=True)
        lines = proc.stdout.split("\n")
        hand = lines[1].split()
        return (np.array([float(v) for v in hand[2:6]]), float(lines[0].split()[0]) * 1e-9,
                {"steps": int(hand[1])})
    return run


# ---------------------------------------------------------------------------- helpers

def sweep(run, settings, reference):
    """Loosest setting meeting TARGET (settings ordered loose -> tight): (setting, error, stats)."""
    for s in settings:
        final, _, stats = run(s)
        err = float(np.max(np.abs(np.asarray(final) - reference)))
        if err <= TARGET:
            return s, err, stats
    return s, err, stats


def calibrate(run, setting):
    """Repetitions per sample so that one sample lasts about SAMPLE_S."""
    _, wall, _ = run(setting)
    return max(1, min(2000, int(SAMPLE_S / max(wall, 1e-7))))


def paired(base, engines, rounds):
    """Interleaved timing: per round, baseline then engine, for every engine; ratios per pair."""
    times = {label: [] for label, *_ in engines}
    ratios = {label: [] for label, *_ in engines}
    base_run, base_setting, base_reps = base
    for _ in range(rounds):
        for label, run, setting, reps in engines:
            tb = base_run(base_setting, base_reps)[1]
            te = run(setting, reps)[1]
            times[label].append(te)
            ratios[label].append(tb / te)
    return times, ratios


def spread(values):
    q = np.percentile(values, [0, 25, 50, 75, 100])
    return {"min": q[0], "q25": q[1], "median": q[2], "q75": q[3], "max": q[4]}


def build(build_dir: Path):
    codegen.write(build_dir, codegen.generate())
    subprocess.run(["make", "-s", "-C", str(build_dir)], check=True)
    libs = [*codegen.IDAS_LIBS.split(), "-lm"]
    flags = ["-O2", "-flto", "-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-I", str(build_dir)]
    for name in ("dopri_dense", "fd_loop"):
        subprocess.run(["gcc", *flags, str(ROOT / "bench" / f"{name}.c"), str(build_dir / "libfuruta.a"), "-o",
                        str(build_dir / name), *libs], check=True)


def dense_pair(build_dir, tol, rounds):
    """Hand-written vs generated dense DOPRI5, interleaved in one C process."""
    proc = subprocess.run([str(build_dir / "dopri_dense"), repr(tol), str(rounds), "50"], capture_output=True,
                          text=True, check=True)
    lines = proc.stdout.strip().split("\n")
    pairs = [tuple(float(v) for v in line.split()) for line in lines[:rounds]]
    hand, gen = lines[rounds].split(), lines[rounds + 1].split()
    return {"tol": tol, "rounds": rounds, "repeat": 50,
            "hand_us": spread([h / 1e3 for h, _ in pairs]), "generated_us": spread([g / 1e3 for _, g in pairs]),
            "generated_over_hand": spread([g / h for h, g in pairs]),
            "hand_steps": int(hand[1]), "generated_steps": int(gen[1]),
            "hand_final": [float(v) for v in hand[2:]], "generated_final": [float(v) for v in gen[2:]]}


def whole_process(commands):
    """Wall time and peak RSS of each command, by /usr/bin/time -v (else getrusage of the child)."""
    gnu_time = shutil.which("time") if Path("/usr/bin/time").exists() else None
    rows = []
    for label, cmd in commands:
        if gnu_time:
            proc = subprocess.run(["/usr/bin/time", "-v", *cmd], capture_output=True, text=True)
            wall = re.search(r"Elapsed \(wall clock\) time \(h:mm:ss or m:ss\): (\S+)", proc.stderr).group(1)
            parts = [float(v) for v in wall.split(":")]
            seconds = sum(v * 60 ** i for i, v in enumerate(reversed(parts)))
            rss = int(re.search(r"Maximum resident set size \(kbytes\): (\d+)", proc.stderr).group(1))
            how = "/usr/bin/time -v"
        else:
            import resource
            t0 = time.perf_counter()
            proc = subprocess.run(cmd, capture_output=True, text=True)
            seconds = time.perf_counter() - t0
            rss = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss  # max over children so far
            how = "getrusage(RUSAGE_CHILDREN) from Python (an upper bound)"
        rows.append({"command": label, "wall_s": seconds, "max_rss_mib": rss / 1024, "exit": proc.returncode,
                     "how": how})
        print(f"  {label}: {seconds:.2f} s, {rss / 1024:.1f} MiB", file=sys.stderr)
    return rows


def fd_costs(build_dir, quick):
    from furutagen.model import casadi_model
    from furutagen.model.plant import as_plant
    from furutagen.model.derivation import derive
    from furutagen.model.multibody import PinocchioModel
    from furutagen.model.numeric import NumericModel
    from furutagen.model.urdf import prototype_urdf

    dyn = derive("paper").dynamics
    num = NumericModel(dyn, P)
    cm = casadi_model.build(as_plant(dyn))
    pin = PinocchioModel(prototype_urdf(P, "paper"), P.g)
    q, v, x, p = np.array([0.1, 3.0]), np.array([0.2, -0.3]), np.array([0.1, 3.0, 0.2, -0.3]), P.vector()
    n = 2000 if quick else 20000
    out = {
        "scalar Python (bench/fair_rk45.py)": timeit.timeit(lambda: fair_rk45.rhs(0.0, x, 0.1), number=n) / n * 1e9,
        "numpy (sympy lambdify)": timeit.timeit(lambda: num.forward(q, v, 0.1), number=n) / n * 1e9,
        "CasADi Function from Python": timeit.timeit(lambda: cm.fd(x, 0.1, p), number=n) / n * 1e9,
        "pinocchio.aba from Python": timeit.timeit(lambda: pin.forward(q, v, 0.1), number=n) / n * 1e9,
    }
    calls = 1_000_000 if quick else 20_000_000
    runs = [float(subprocess.run([str(build_dir / "fd_loop"), str(calls)], capture_output=True, text=True,
                                 check=True).stdout.split()[0]) for _ in range(3)]
    out["generated C, C loop"] = min(runs)
    return out


def phase_cost(trajectories):
    from furutagen.output import sim_files
    from furutagen.analysis.phase import phase_portrait

    phase_portrait(t_final=0.5)  # warm: derivation, CasADi, the C library
    t0 = time.perf_counter()
    pp = phase_portrait(extra_trajectories=trajectories, points_per_second=200)
    t1 = time.perf_counter()
    sim_files.render_phase(pp)
    t2 = time.perf_counter()
    return {"trajectories": len(pp.trajectories), "compute_s": t1 - t0, "figures_s": t2 - t1,
            "total_s": t2 - t0}


def batch_cost(runs):
    """A streaming batch keeping final states: wall time and peak RSS, in a fresh process."""
    code = ("import sys, time, resource, numpy as np; sys.path.insert(0, %r)\n"
            "from furutagen.sim.batch import simulate_batch\n"
            "n = %d; th = np.linspace(0.1, 6.2, n)\n"
            "x0 = np.column_stack([np.zeros(n), th, np.zeros(n), np.zeros(n)])\n"
            "simulate_batch(x0[:4], keep='final', t_final=5.0)\n"
            "t0 = time.perf_counter(); r = simulate_batch(x0, keep='final', t_final=5.0)\n"
            "w = time.perf_counter() - t0\n"
            "print(w, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, r.x.shape, r.stats[:, 0].sum())\n"
            % (str(ROOT), runs))
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    wall, rss, *rest = proc.stdout.split(maxsplit=2)
    return {"runs": runs, "t_final": 5.0, "keep": "final", "wall_s": float(wall),
            "peak_rss_mib": int(rss) / 1024, "detail": rest[0].strip(),
            "how": "one fresh Python process; ru_maxrss of that process (whole process, imports included)"}


# ---------------------------------------------------------------------------- main

def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer sweep points and rounds (smoke test)")
    ap.add_argument("--json", type=Path, help="write the results here")
    ap.add_argument("--md", type=Path, help="write the Markdown tables here")
    ap.add_argument("--batch", type=int, default=0, metavar="RUNS",
                    help="also time a streaming batch of RUNS runs (keep='final')")
    args = ap.parse_args(argv)
    quick = args.quick
    tols = [1e-7, 1e-9, 1e-11] if quick else [1e-6, 3e-7, 1e-7, 3e-8, 1e-8, 1e-9, 1e-10, 1e-11, 1e-12]
    dts = [2e-3, 1e-3] if quick else [5e-3, 2e-3, 1e-3, 5e-4]
    rounds = 3 if quick else 15

    ref = simulate(engine="scipy", method="DOP853", rtol=1e-13, atol=1e-13).final_state
    build_dir = Path(tempfile.mkdtemp(prefix="furuta_bench_"))
    build(build_dir)
    binary = build_dir / "furuta_sim"

    candidates = [
        ("scipy RK45", fair_scipy("RK45"), tols),   # the baseline: scalar Python right-hand side
        ("scipy RK45 + numba rhs", fair_numba(), tols),
        ("scipy RK45 (furutagen --engine scipy: CasADi accel)", furutagen_engine("scipy", "RK45"), tols),
        ("CasADi IDAS", furutagen_engine("idas"), tols),
        ("C IDAS (ctypes)", ctypes_simulate("idas"), tols),
        ("C IDAS (furuta_sim)", furuta_sim(binary, "idas"), tols),
        ("C DOPRI5 (ctypes)", ctypes_simulate("dopri"), tols),
        ("C DOPRI5 (--engine c)", furutagen_engine("c", "dopri"), tols),
        ("C DOPRI5 (furuta_sim)", furuta_sim(binary, "dopri"), tols),
        ("hand-written dense DOPRI5 (C)", hand_dopri(build_dir / "dopri_dense"), tols),
        ("C RK4 (ctypes)", ctypes_simulate("rk4"), dts),
    ]
    skipped = [label for label, run, _ in candidates if run is None]
    rows, timed = [], []
    for label, run, settings in candidates:
        if run is None:
            print(f"  {label}: skipped (numba is not installed)", file=sys.stderr)
            continue
        setting, err, stats = sweep(run, settings, ref)
        reps = calibrate(run, setting)
        rows.append({"engine": label, "setting": setting, "setting_kind": "dt" if settings is dts else "rtol=atol",
                     "final_state_error": err, "steps": int(stats.get("steps", 0)),
                     "evaluations": int(stats.get("rhs_evals", 0)), "repetitions_per_sample": reps})
        timed.append((label, run, setting, reps))
        print(f"  {label}: {setting:g} -> error {err:.2e} ({reps} per sample)", file=sys.stderr)
    base = timed[0][1:]
    times, ratios = paired(base, timed, rounds)
    for r in rows:
        r["median_wall_ms"] = statistics.median(times[r["engine"]]) * 1e3
        r["speedup_vs_scipy_RK45"] = spread(ratios[r["engine"]])
    gen = next(r for r in rows if r["engine"] == "C DOPRI5 (ctypes)")
    pair = dense_pair(build_dir, gen["setting"], 5 if quick else 30)

    def furutagen_cli(*a):
        return [sys.executable, "-m", "furutagen.cli", *a]
    tmp = Path(tempfile.mkdtemp(prefix="furuta_bench_out_"))
    commands = [
        ("furuta_sim --method dopri", [str(binary), "--method", "dopri"]),
        ("furuta_sim --method idas", [str(binary), "--method", "idas"]),
        ("python bench/fair_rk45.py 1e-7 (the scipy script)", [sys.executable, str(ROOT / "bench" / "fair_rk45.py"),
                                                               "1e-7"]),
        ("furutagen simulate --engine c --method dopri --no-plots",
         furutagen_cli("simulate", "--engine", "c", "--method", "dopri", "--no-plots", "--quiet", "--out",
                       str(tmp / "c"))),
        ("furutagen simulate --no-plots (CasADi IDAS)",
         furutagen_cli("simulate", "--no-plots", "--quiet", "--out", str(tmp / "idas"))),
    ]
    procs = whole_process(commands)
    fd = fd_costs(build_dir, quick)
    phase = phase_cost(200 if quick else 2000)
    batch = batch_cost(args.batch) if args.batch else None
    shutil.rmtree(build_dir, ignore_errors=True)
    shutil.rmtree(tmp, ignore_errors=True)

    lines = [f"Paper experiment (pulse 0.5 N m for 0.2 s, 5 s, {POINTS} points), each engine at the loosest "
             f"setting whose final-state error is <= {TARGET:g} (vs DOP853 at 1e-13); {rounds} interleaved rounds "
             f"(baseline, engine) per engine; {platform.machine()}, {os.cpu_count()} cores (shared), Python {platform.python_version()}" + (", --quick" if quick else ""), "",
             "| engine | setting | final-state error | median wall [ms] | speed-up vs scipy RK45 (median [q25–q75], "
             "min–max) | accepted steps | evaluations |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        s = r["speedup_vs_scipy_RK45"]
        lines.append(f"| {r['engine']} | {r['setting_kind']} {r['setting']:g} | {r['final_state_error']:.1e} | "
                     f"{r['median_wall_ms']:.3f} | {s['median']:.1f}x [{s['q25']:.1f}–{s['q75']:.1f}], "
                     f"{s['min']:.1f}–{s['max']:.1f} | {r['steps'] or '—'} | {r['evaluations'] or '—'} |")
    if skipped:
        lines.append(f"\nSkipped: {', '.join(skipped)} (numba is not installed).")
    g = pair["generated_over_hand"]
    lines += ["", f"Generated `furuta_simulate` vs the hand-written dense DOPRI5 (`bench/dopri_dense.c`), "
              f"rtol = atol = {pair['tol']:g}, {pair['rounds']} interleaved rounds of 50 runs in one C process: "
              f"generated / hand = {g['median']:.3f} (median; q25–q75 {g['q25']:.3f}–{g['q75']:.3f}, "
              f"range {g['min']:.3f}–{g['max']:.3f}); {pair['generated_us']['median']:.1f} µs vs "
              f"{pair['hand_us']['median']:.1f} µs per simulation; steps {pair['generated_steps']} vs "
              f"{pair['hand_steps']}."]
    lines += ["", "| whole process | wall [s] | max RSS [MiB] |", "|---|---|---|"]
    lines += [f"| `{p['command']}` | {p['wall_s']:.2f} | {p['max_rss_mib']:.1f} |" for p in procs]
    lines += [f"\n(measured with {procs[0]['how']})"]
    lines += ["", "| one forward-dynamics call | ns |", "|---|---|"]
    lines += [f"| {k} | {v:.1f} |" for k, v in fd.items()]
    lines += ["", f"Phase portrait from {phase['trajectories']} trajectories of 5 s: "
              f"{phase['compute_s']:.2f} s to simulate and classify, {phase['figures_s']:.2f} s for the three "
              f"figures, {phase['total_s']:.2f} s in all (in process, warm)."]
    if batch:
        lines += ["", f"Streaming batch: {batch['runs']} runs of 5 s, keep='final': {batch['wall_s']:.1f} s, "
                  f"peak RSS {batch['peak_rss_mib']:.0f} MiB ({batch['how']})."]
    table = "\n".join(lines)
    print(table)
    result = {"quick": quick, "rounds": rounds, "engines": rows, "dense_pair": pair, "whole_process": procs,
              "forward_dynamics_ns": fd, "phase_portrait": phase, "batch": batch, "skipped": skipped}
    if args.json:
        args.json.write_text(json.dumps(result, indent=2) + "\n")
    if args.md:
        args.md.write_text("# Benchmark results\n\nWritten by `python bench/run.py`; see its docstring for the "
                           "method.\n\n" + table + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
