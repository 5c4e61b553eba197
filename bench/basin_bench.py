"""Issue 27, target 1: `basin` with its shortcuts against the full-horizon brute force, one command.

    python bench/basin_bench.py [--grid 201] [--agreement-grid 101] [--pairs 1] [--singles 0] [--json FILE]

1. In this process (library API), the agreement grid (qube2, its default model and LQR, 5 s, RK4
   at 1 ms): the map with every cell run to t_final (``early_exit=False``, the brute force) and with
   the shortcuts (early exit and mirror pairs): cells that differ, how many of those are listed as
   uncertain, the decisions, and the C wall/CPU time of each (their ratio).
2. Whole process, ``furutagen basin --preset qube2 --grid G`` (figures included) and the same with
   ``--full-horizon``, interleaved pairs, by /usr/bin/time: wall, user+sys CPU (children included),
   the labels of the two compared cell by cell, and the 1-minute load average before each run
   (the machine is shared: on a loaded machine the CPU time is the steadier number).

3. With ``--singles N``: N more whole-process runs with the shortcuts, each beside one with the
   figures drawn in the command's own process (``FURUTAGEN_FIGURE_PROCESSES=1``) instead of by the
   drawer processes (`furutagen.output.figure_pool`): how many of the N stay under the target.

The processes run with their bytecode cached (PYTHONDONTWRITEBYTECODE unset, as an installed
package has it). The JSON goes to stdout (and to FILE with --json). About 1 minute on two idle
cores, plus about 10 s per single.
"""
import argparse
import datetime
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))     # this checkout's furutagen, in this process and in the children
TARGET_WALL_S = 5.0          # the target for the whole process at --grid 201
MAX_DIFFER_FRACTION = 1e-3   # the bound on cells whose label differs from the brute force


def agreement(grid):
    from furutagen.control.controllers import make_controller
    from furutagen.model.plant import preset_plant
    from furutagen.scale.basin import basin

    plant = preset_plant("qube2")
    ctrl = make_controller(plant, "lqr", 0.002)
    basin(plant, ctrl, grid=3)   # warm: the library is built and bound
    out = {}
    for name, early in (("full_horizon", False), ("shortcuts", True)):
        c0 = time.process_time()
        r = basin(plant, ctrl, grid=grid, early_exit=early)
        out[name] = {"c_wall_s": r.wall_time, "cpu_s": time.process_time() - c0, "result": r}
    full, fast = out["full_horizon"].pop("result"), out["shortcuts"].pop("result")
    differ = fast.captured != full.captured
    d = fast.decision
    return {"grid": grid, "model": plant.model, "cells": int(differ.size), "differ": int(differ.sum()),
            "differ_fraction": float(differ.mean()), "uncertain": int(fast.uncertain.sum()),
            "differ_not_uncertain": int((differ & ~fast.uncertain).sum()),
            "mirrored": int(fast.mirrored.sum()), "run": int((~fast.mirrored).sum()),
            "caught_early": int((d == 1).sum()), "fallen_early": int((d == 2).sum()),
            "saturated_early": int((d == 3).sum()), "ran_to_t_final": int((d == 0).sum()), "mean_stop_time_s": float(fast.t_stop.mean()),
            "full_horizon": out["full_horizon"], "shortcuts": out["shortcuts"],
            "c_wall_ratio": out["full_horizon"]["c_wall_s"] / out["shortcuts"]["c_wall_s"],
            "cpu_ratio": out["full_horizon"]["cpu_s"] / out["shortcuts"]["cpu_s"],
            "load_after": os.getloadavg()[0]}


def whole_process(args, **extra_env):
    load = os.getloadavg()[0]
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""), **extra_env}
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    proc = subprocess.run(["/usr/bin/time", "-f", "TIME %e %U %S", *args], capture_output=True, text=True,
                          check=False, env=env)
    if proc.returncode != 0:
        raise RuntimeError(proc.stderr[-2000:])
    wall, user, sys_ = (float(v) for v in re.search(r"TIME ([\d.]+) ([\d.]+) ([\d.]+)", proc.stderr).groups())
    return {"wall_s": wall, "cpu_s": user + sys_, "load_before": load}


def labels(folder):
    """(captured (n, m) bool, uncertain (n, m) bool) from a basin.json."""
    with open(Path(folder, "basin.json")) as fh:
        data = json.load(fh)
    cap = np.array(data["captured"], dtype=bool)
    row = {v: i for i, v in enumerate(data["theta1"])}
    col = {v: j for j, v in enumerate(data["dtheta1"])}
    unc = np.zeros(cap.shape, dtype=bool)
    for th, dth in data["uncertain"]:
        unc[row[th], col[dth]] = True
    return cap, unc


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--pairs", type=int, default=1)
    ap.add_argument("--grid", type=int, default=201)
    ap.add_argument("--agreement-grid", type=int, default=101)
    ap.add_argument("--singles", type=int, default=0,
                    help="whole-process runs with the shortcuts, drawer processes against in-process figures")
    ap.add_argument("--json", help="also write the results here")
    a = ap.parse_args()
    res = {"date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
           "cpus": os.cpu_count(), "load_at_start": os.getloadavg()[0],
           "agreement": agreement(a.agreement_grid)}
    print(json.dumps(res["agreement"], indent=2), file=sys.stderr, flush=True)
    tmp = tempfile.mkdtemp(prefix="basin-bench-")
    cmd = [sys.executable, "-m", "furutagen.cli", "basin", "--preset", "qube2", "--quiet"]
    whole_process([*cmd, "--grid", "5", "--out", f"{tmp}/warm"])   # warm caches
    pairs = []
    for i in range(a.pairs):    # A B A B: both see the same load
        fast = whole_process([*cmd, "--grid", str(a.grid), "--out", f"{tmp}/e{i}"])
        full = whole_process([*cmd, "--grid", str(a.grid), "--full-horizon", "--out", f"{tmp}/f{i}"])
        (cap_e, unc), (cap_f, _) = labels(f"{tmp}/e{i}"), labels(f"{tmp}/f{i}")
        differ = cap_e != cap_f
        pairs.append({"shortcuts": fast, "full_horizon": full, "wall_ratio": full["wall_s"] / fast["wall_s"],
                      "cpu_ratio": full["cpu_s"] / fast["cpu_s"], "cells": int(differ.size),
                      "cells_differ": int(differ.sum()), "differ_not_uncertain": int((differ & ~unc).sum()),
                      "uncertain": int(unc.sum())})
        print(json.dumps(pairs[-1]), file=sys.stderr, flush=True)

    def med(key, sub):
        return statistics.median(p[key][sub] for p in pairs)

    median = {"shortcuts_wall_s": med("shortcuts", "wall_s"), "shortcuts_cpu_s": med("shortcuts", "cpu_s"),
              "full_wall_s": med("full_horizon", "wall_s"), "full_cpu_s": med("full_horizon", "cpu_s"),
              "wall_ratio": statistics.median(p["wall_ratio"] for p in pairs),
              "cpu_ratio": statistics.median(p["cpu_ratio"] for p in pairs)}
    worst_differ = max(p["cells_differ"] for p in pairs)
    res["whole_process"] = {"grid": a.grid, "command": " ".join(cmd[2:] + ["--grid", str(a.grid)]),
                            "pairs": pairs, "median": median}
    res["verdict"] = {
        "target_wall_s": TARGET_WALL_S, "shortcuts_wall_s": median["shortcuts_wall_s"],
        "wall_target_met": median["shortcuts_wall_s"] <= TARGET_WALL_S,
        "labels_within_bound": all(p["cells_differ"] <= MAX_DIFFER_FRACTION * p["cells"]
                                   and p["differ_not_uncertain"] == 0 for p in pairs)
        and res["agreement"]["differ_fraction"] <= MAX_DIFFER_FRACTION
        and res["agreement"]["differ_not_uncertain"] == 0,
        "worst_cells_differ": worst_differ,
        "load_at_start": res["load_at_start"],
        "note": "the wall target is about an idle two-core machine: compare load_at_start and the runs' "
                "load_before with the core count"}
    singles = []
    for i in range(a.singles):
        pooled = whole_process([*cmd, "--grid", str(a.grid), "--out", f"{tmp}/p{i}"])
        here = whole_process([*cmd, "--grid", str(a.grid), "--out", f"{tmp}/h{i}"], FURUTAGEN_FIGURE_PROCESSES="1")
        singles.append({"drawer_processes": pooled, "in_process": here})
        print(json.dumps(singles[-1]), file=sys.stderr, flush=True)
    if singles:
        walls = [s_["drawer_processes"]["wall_s"] for s_ in singles]
        here = [s_["in_process"]["wall_s"] for s_ in singles]
        res["singles"] = {"runs": singles, "drawer_processes_wall_s": {"median": statistics.median(walls),
                                                                       "min": min(walls), "max": max(walls)},
                          "in_process_wall_s": {"median": statistics.median(here), "min": min(here), "max": max(here)},
                          "under_target": f"{sum(w <= TARGET_WALL_S for w in walls)} of {len(walls)}"}
    text = json.dumps(res, indent=2)
    print(text)
    if a.json:
        Path(a.json).write_text(text + "\n")


if __name__ == "__main__":
    main()
