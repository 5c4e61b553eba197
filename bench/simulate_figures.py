"""Issue 27, target 4: `simulate --controller swingup` with its figures.

    python bench/simulate_figures.py [--runs 3]

1. In process: `sim_files.render` of one closed-loop result with the fixed layouts (each figure
   drawn once) and the obvious alternative, every figure cropped tight (a measuring pass over
   every artist before the render: what they did before), interleaved, medians.
2. Whole process (warm caches), by /usr/bin/time: `simulate --preset qube2 --controller swingup
   --engine c` with figures and with --no-plots, and on the default engine (idas, the loop in
   Python, one integration per sample) with figures; wall and user+sys CPU, with the load average.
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
    return statistics.median(fixed), statistics.median(tight)


def whole(args):
    load = os.getloadavg()[0]
    proc = subprocess.run(["/usr/bin/time", "-f", "TIME %e %U %S", *args], capture_output=True, text=True,
                          check=False)
    if proc.returncode != 0:
        raise RuntimeError(proc.stderr[-2000:])
    wall, user, sys_ = (float(v) for v in re.search(r"TIME ([\d.]+) ([\d.]+) ([\d.]+)", proc.stderr).groups())
    return wall, user + sys_, load


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=3)
    a = ap.parse_args()
    fixed, tight = render_pair(a.runs)
    print(f"render (7 figures), CPU: fixed layouts {fixed:.2f} s, tight crops {tight:.2f} s "
          f"({tight / fixed:.2f}x)")
    tmp = tempfile.mkdtemp(prefix="sim-fig-")
    cmd = [sys.executable, "-m", "furutagen.cli", "simulate", "--preset", "qube2", "--controller", "swingup",
           "--engine", "c", "--quiet"]
    whole([*cmd, "--out", f"{tmp}/w"])
    idas = [c for c in cmd if c not in ("--engine", "c")]
    rows = {"figures": [], "no-plots": [], "idas engine, figures": []}
    for i in range(a.runs):
        rows["figures"].append(whole([*cmd, "--out", f"{tmp}/f{i}"]))
        rows["no-plots"].append(whole([*cmd, "--no-plots", "--out", f"{tmp}/n{i}"]))
        rows["idas engine, figures"].append(whole([*idas, "--out", f"{tmp}/i{i}"]))
    for name, rs in rows.items():
        print(f"whole process, {name}: median wall {statistics.median(r[0] for r in rs):.2f} s, "
              f"CPU {statistics.median(r[1] for r in rs):.2f} s, load {statistics.median(r[2] for r in rs):.1f}")


if __name__ == "__main__":
    main()
