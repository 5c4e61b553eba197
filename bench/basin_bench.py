"""Issue 27, target 1: `basin` with early exit against the full-horizon brute force.

    python bench/basin_bench.py [--pairs 1] [--grid 201] [--agreement-grid 101]

1. Label agreement on the agreement grid (qube2, LQR, 5 s, RK4 at 1 ms): the same map with
   every run to t_final and with early exit, in this process (library API): cells that differ,
   cells listed as uncertain, and the C wall/CPU time of each.
2. Whole process, ``furutagen basin --preset qube2 --grid G`` (early exit) and the same with
   ``--full-horizon``, interleaved pairs, by /usr/bin/time: wall, user+sys CPU, and the
   1-minute load average at the start of each (the machine is shared: CPU time is the steadier).
"""
import argparse
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np


def agreement(grid):
    from furutagen.control.controllers import make_controller
    from furutagen.model.plant import preset_plant
    from furutagen.scale.basin import basin

    plant = preset_plant("qube2")
    ctrl = make_controller(plant, "lqr", 0.002)
    basin(plant, ctrl, grid=3)   # warm: the library is built and bound
    out = {}
    for name, early in (("full_horizon", False), ("early_exit", True)):
        c0 = time.process_time()
        r = basin(plant, ctrl, grid=grid, early_exit=early)
        out[name] = {"wall_s": r.wall_time, "cpu_s": time.process_time() - c0, "fraction": r.fraction,
                     "result": r}
    full, fast = out["full_horizon"]["result"], out["early_exit"]["result"]
    differ = fast.captured != full.captured
    d = fast.decision
    return {"grid": grid, "cells": int(differ.size), "differ": int(differ.sum()),
            "differ_fraction": float(differ.mean()), "uncertain": int(fast.uncertain.sum()),
            "differ_and_uncertain": int((differ & fast.uncertain).sum()),
            "caught_early": int((d == 1).sum()), "fallen_early": int((d == 2).sum()),
            "ran_to_t_final": int((d == 0).sum()), "mean_stop_time_s": float(fast.t_stop.mean()),
            "full_horizon": {k: v for k, v in out["full_horizon"].items() if k != "result"},
            "early_exit": {k: v for k, v in out["early_exit"].items() if k != "result"},
            "load": os.getloadavg()[0]}


def whole_process(args):
    load = os.getloadavg()[0]
    proc = subprocess.run(["/usr/bin/time", "-f", "TIME %e %U %S", *args], capture_output=True, text=True,
                          check=False)
    if proc.returncode != 0:
        raise RuntimeError(proc.stderr[-2000:])
    wall, user, sys_ = (float(v) for v in re.search(r"TIME ([\d.]+) ([\d.]+) ([\d.]+)", proc.stderr).groups())
    return {"wall_s": wall, "cpu_s": user + sys_, "load": load}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--pairs", type=int, default=1)
    ap.add_argument("--grid", type=int, default=201)
    ap.add_argument("--agreement-grid", type=int, default=101)
    ap.add_argument("--json", help="write the results here")
    a = ap.parse_args()
    res = {"agreement": agreement(a.agreement_grid)}
    print(json.dumps(res["agreement"], indent=2), flush=True)
    tmp = tempfile.mkdtemp(prefix="basin-bench-")
    cmd = [sys.executable, "-m", "furutagen.cli", "basin", "--preset", "qube2", "--grid", str(a.grid), "--quiet"]
    whole_process([*cmd, "--grid", "5", "--out", f"{tmp}/warm"])   # warm caches
    pairs = []
    for i in range(a.pairs):    # A B A B: both see the same load
        fast = whole_process([*cmd, "--out", f"{tmp}/e{i}"])
        full = whole_process([*cmd, "--full-horizon", "--out", f"{tmp}/f{i}"])
        with open(f"{tmp}/e{i}/basin.json") as fe, open(f"{tmp}/f{i}/basin.json") as ff:
            e, f = json.load(fe), json.load(ff)
        differ = int(np.sum(np.array(e["captured"]) != np.array(f["captured"])))
        pairs.append({"early_exit": fast, "full_horizon": full, "wall_ratio": full["wall_s"] / fast["wall_s"],
                      "cpu_ratio": full["cpu_s"] / fast["cpu_s"], "cells_differ": differ,
                      "uncertain": len(e["uncertain"])})
        print(json.dumps(pairs[-1]), flush=True)
    def med(key, sub):
        return statistics.median(p[key][sub] for p in pairs)

    res["whole_process"] = {"grid": a.grid, "pairs": pairs,
                            "median": {"early_wall_s": med("early_exit", "wall_s"),
                                       "early_cpu_s": med("early_exit", "cpu_s"),
                                       "full_wall_s": med("full_horizon", "wall_s"),
                                       "full_cpu_s": med("full_horizon", "cpu_s"),
                                       "wall_ratio": statistics.median(p["wall_ratio"] for p in pairs),
                                       "cpu_ratio": statistics.median(p["cpu_ratio"] for p in pairs)}}
    print(json.dumps(res["whole_process"]["median"], indent=2))
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(res, fh, indent=2)


if __name__ == "__main__":
    main()
