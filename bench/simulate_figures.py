"""Issue 27, target 4: `simulate --controller swingup` with its figures.

    python bench/simulate_figures.py [--runs 5] [--against DIR]

1. In process: `sim_files.render` of one closed-loop result with the fixed layouts (each figure
   drawn once) and the obvious alternative, every figure cropped tight (a measuring pass over
   every artist before the render: what they did before), interleaved, medians.
2. Whole process (warm caches), by /usr/bin/time, interleaved in each round: `simulate --preset
   qube2 --controller swingup --engine c` with the figures drawn by the drawer processes
   (`furutagen.output.figure_pool`, the default), with them drawn one after another in the
   command's process (``FURUTAGEN_FIGURE_PROCESSES=1``, the obvious way and what furutagen did
   before), with --no-plots, and on the default engine (idas) with figures; wall and user+sys CPU,
   the load average, and a fixed pure-Python loop timed in each round (this VM's speed moves by
   tens of percent from minute to minute: compare rows of one round). With ``--against DIR`` (a
   checkout of another commit, e.g. ``git worktree add /tmp/before HEAD~3``), each round also runs
   the same command on that tree (``PYTHONPATH=DIR``), interleaved: the change's effect, paired.

The processes run with their bytecode cached (PYTHONDONTWRITEBYTECODE unset, as in an installed
package): compiling furutagen's modules from source costs about 0.13 s per process.
"""
import argparse
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time


def render_pair(runs):
    from furutagen.model.plant import preset_plant
    from furutagen.output import plots, sim_files
    from furutagen.sim.simulation import simulate

    r = simulate(preset_plant("qube2"), controller="swingup", engine="c")
    sim_files.render(r, [])                      # warm: fonts, mathtext
    original = plots.png
    fixed, tight = [], []
    for _ in range(runs):
        for out, force in ((fixed, None), (tight, True)):
            plots.png = original if force is None else (lambda fig, tight=True: original(fig, True))
            c0 = time.process_time()
            sim_files.render(r, [])
            out.append(time.process_time() - c0)
    plots.png = original
    return statistics.median(fixed), statistics.median(tight), len(sim_files.figure_jobs(r, []))


def whole(args, env=None):
    load = os.getloadavg()[0]
    proc = subprocess.run(["/usr/bin/time", "-f", "TIME %e %U %S", *args], capture_output=True, text=True,
                          check=False, env=env)
    if proc.returncode != 0:
        raise RuntimeError(proc.stderr[-2000:])
    wall, user, sys_ = (float(v) for v in re.search(r"TIME ([\d.]+) ([\d.]+) ([\d.]+)", proc.stderr).groups())
    return wall, user + sys_, load


def probe() -> float:
    """Seconds of a fixed pure-Python loop: the machine's speed at this moment."""
    t0 = time.perf_counter()
    s = 0
    for i in range(2_000_000):
        s += i
    return time.perf_counter() - t0


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--against", metavar="DIR", help="also run the tree at DIR (PYTHONPATH), interleaved")
    a = ap.parse_args()
    fixed, tight, count = render_pair(3)
    print(f"render ({count} figures) in one process, CPU: fixed layouts {fixed:.2f} s, tight crops {tight:.2f} s "
          f"({tight / fixed:.2f}x)")
    tmp = tempfile.mkdtemp(prefix="sim-fig-")
    start = os.getcwd()
    # run from the scratch folder: ``python -m`` puts the working directory first on the path,
    # ahead of PYTHONPATH, and from a checkout that would be its furutagen for every row
    os.chdir(tmp)
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONDONTWRITEBYTECODE", "FURUTAGEN_FIGURE_PROCESSES")}
    serial = dict(env, FURUTAGEN_FIGURE_PROCESSES="1")
    cmd = [sys.executable, "-m", "furutagen.cli", "simulate", "--preset", "qube2", "--controller", "swingup",
           "--engine", "c", "--quiet"]
    whole([*cmd, "--out", f"{tmp}/w"], env)          # warm: the C library, bytecode, font cache
    idas = [c for c in cmd if c not in ("--engine", "c")]
    rows = {"figures, drawer processes": [], "figures, in the command's process": [], "no-plots": [],
            "idas engine, figures": []}
    probes, ratios = [], []
    if a.against:
        against = dict(env, PYTHONPATH=os.path.abspath(os.path.join(start, a.against)))
        rows[f"figures, the tree at {a.against}"] = []
        whole([*cmd, "--out", f"{tmp}/w"], against)        # warm its bytecode
    for i in range(a.runs):
        probes.append(probe())
        rows["figures, drawer processes"].append(whole([*cmd, "--out", f"{tmp}/f{i}"], env))
        if a.against:
            rows[f"figures, the tree at {a.against}"].append(whole([*cmd, "--out", f"{tmp}/a{i}"], against))
        rows["figures, in the command's process"].append(whole([*cmd, "--out", f"{tmp}/s{i}"], serial))
        ratios.append(rows["figures, in the command's process"][-1][0] / rows["figures, drawer processes"][-1][0])
        rows["no-plots"].append(whole([*cmd, "--no-plots", "--out", f"{tmp}/n{i}"], env))
        rows["idas engine, figures"].append(whole([*idas, "--out", f"{tmp}/i{i}"], env))
        print(f"round {i + 1}: probe {probes[-1]:.3f} s; " + "; ".join(
            f"{name} {rs[-1][0]:.2f} s" for name, rs in rows.items()), flush=True)
    for name, rs in rows.items():
        walls = [r[0] for r in rs]
        print(f"whole process, {name}: wall median {statistics.median(walls):.2f} s (min {min(walls):.2f}, "
              f"max {max(walls):.2f}), CPU {statistics.median(r[1] for r in rs):.2f} s, "
              f"load {statistics.median(r[2] for r in rs):.1f}")
    print(f"in-process / drawer processes, paired: median {statistics.median(ratios):.2f}x "
          f"(min {min(ratios):.2f}, max {max(ratios):.2f}); probe {min(probes):.3f}-{max(probes):.3f} s")


if __name__ == "__main__":
    main()
