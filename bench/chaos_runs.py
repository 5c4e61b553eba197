"""The full-size runs of docs/chaos.md: each command of the page at the page's size, its JSON kept.

The docs build runs the same commands at sizes of seconds (the page says which); the full-size
results, minutes of CPU, are this script's JSON, which the page renders (``furutagen-bench``):

    python bench/chaos_runs.py --json bench/chaos_runs.json            # every part, ~15 min CPU
    python bench/chaos_runs.py --parts longrun --json /tmp/longrun.json

Each run is the command line as a user types it (``python -m furutagen.cli ...`` in a fresh
folder), so the JSON holds what the command wrote and the last line it printed on stderr, with
the 1-minute load average before and after (the machine is shared) and the date.
"""
from __future__ import annotations

import argparse
import datetime
import json
import math
import os
import shlex
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOUBLE = "examples/chaos/double_pendulum_point.urdf"
#: the point-mass double pendulum's rest energy, J: -(m1 + m2) g l1 - m2 g l2 = -3 * 9.81
DOUBLE_REST = -29.43
#: energies above rest of the spectrum table, J
ENERGIES = [2, 5, 10, 20, 30, 40, 60, 80]

#: part -> [(name, command line after `furutagen`, its output JSON)]
PARTS = {
    "integrable": [("integrable", "lyapunov --t-final 1000 --no-plots --quiet", "lyapunov.json")],
    "energies": [(f"double_dE{dE}", f"lyapunov --urdf {DOUBLE} --x0 pi,0,0,0 --energy {DOUBLE_REST + dE:.2f} "
                                    "--t-final 200 --no-plots --quiet", "lyapunov.json") for dE in ENERGIES],
    "driven": [("driven", "lyapunov --torque sine:0.3:1 --t-final 200 --no-plots --quiet", "lyapunov.json")],
    "damped": [("damped", "lyapunov --set b0=1e-3 --set b1=2e-3 --x0 0,pi,0,6 --t-final 100 --no-plots --quiet",
                "lyapunov.json"),
               ("damped_off_hanging", "lyapunov --set b0=1e-3 --set b1=2e-3 --x0 0,3,0,8 --t-final 100 "
                                      "--no-plots --quiet", "lyapunov.json")],
    "poincare": [("stroboscopic", "poincare --torque sine:0.05:1.5 --orbits 64 --periods 300 --no-plots --quiet",
                  "poincare.json"),
                 ("section", f"poincare --urdf {DOUBLE} --energy -14.43 --orbits 16 --t-final 60 --no-plots --quiet",
                  "poincare.json")],
    "longrun": [("longrun", "longrun --t-final 10000 --samples 10001 --no-plots", "longrun.json")],
    "chaosmap": [("chaosmap", "chaosmap --amplitudes 0:0.4:21 --frequencies 0.5:3:26 --no-plots --quiet",
                  "chaosmap.json"),
                 ("chaosmap_peak_lyapunov", "lyapunov --torque sine:0.36:1.3 --x0 0,3,0,0 --t-final 769.23 --tau 1 "
                                            "--rtol 1e-8 --atol 1e-8 --no-plots --quiet", "lyapunov.json")],
}

#: lists longer than this are dropped from the kept JSON (time series, per-point arrays of sections)
KEEP_LIST = 600


def _trim(value):
    if isinstance(value, dict):
        return {k: _trim(v) for k, v in value.items()
                if not (isinstance(v, list) and len(v) > KEEP_LIST)}
    if isinstance(value, list):
        return [_trim(v) for v in value]
    return value


def run(command: str, json_name: str) -> dict:
    """``furutagen COMMAND --out DIR`` from the repository (the page's paths are the repository's),
    into a fresh folder: the JSON it wrote (trimmed), the last line it printed on stderr, the wall
    time and the load before and after."""
    with tempfile.TemporaryDirectory(prefix="furutagen-chaos-") as tmp:
        args = [sys.executable, "-m", "furutagen.cli", *shlex.split(command), "--out", str(Path(tmp) / "out")]
        load = os.getloadavg()[0]
        start = datetime.datetime.now(datetime.timezone.utc)
        done = subprocess.run(args, cwd=ROOT, capture_output=True, text=True,
                              env=dict(os.environ, PYTHONPATH=str(ROOT), MPLBACKEND="Agg"))
        seconds = (datetime.datetime.now(datetime.timezone.utc) - start).total_seconds()
        if done.returncode != 0:
            raise SystemExit(f"`furutagen {command}` exited {done.returncode}:\n{done.stderr[-3000:]}")
        data = json.loads((Path(tmp) / "out" / json_name).read_text())
    lines = [line.replace(str(Path(tmp) / "out"), "out") for line in done.stderr.splitlines() if line.strip()]
    return {"command": f"furutagen {command} --out out", "printed": lines[-1] if lines else "",
            "wall_s": seconds, "load_before": load, "load_after": os.getloadavg()[0], "result": _trim(data)}


def run_all(script: str, runs, **fields) -> dict:
    """Each (name, command, json_name) of ``runs`` by `run`, said on stderr as it goes, in one
    record with the script's name, the date and the core count (and ``fields``)."""
    out = {"script": script, "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
           "cpus": os.cpu_count(), **fields, "runs": {}}
    for name, command, json_name in runs:
        print(f"{name}: furutagen {command}", file=sys.stderr, flush=True)
        out["runs"][name] = run(command, json_name)
        print(f"  {out['runs'][name]['printed']}", file=sys.stderr, flush=True)
    return out


def emit(out: dict, path: str | None) -> None:
    """The record as JSON to ``path``, or to stdout without one."""
    text = json.dumps(out, indent=1) + "\n"
    if path:
        Path(path).write_text(text)
    else:
        sys.stdout.write(text)


def chaosmap_verdicts(result: dict) -> dict:
    """How the map's two verdicts compare, point by point: the counts the page quotes."""
    import numpy as np

    lam = np.array(result["largest_exponent"])
    err = np.array(result["largest_exponent_error"])
    k = np.array(result["k01"])
    bound = 2.5 * np.array(result["log_t_over_t"])[None, :]
    chaotic_k = k > result["k01_chaotic_above"]
    positive = (lam > 3 * err) & (lam > bound)
    i, j = np.unravel_index(int(lam.argmax()), lam.shape)
    return {"points": int(lam.size), "k_chaotic": int(chaotic_k.sum()),
            "both_chaotic": int((chaotic_k & positive).sum()), "both_regular": int((~chaotic_k & ~positive).sum()),
            "agree": int((chaotic_k == positive).sum()), "k_only": int((chaotic_k & ~positive).sum()),
            "exponent_only": int((~chaotic_k & positive).sum()),
            "peak": {"amplitude": result["amplitudes"][i], "frequency": result["frequencies"][j],
                     "exponent": float(lam[i, j]), "error": float(err[i, j])},
            "disagree": [{"amplitude": result["amplitudes"][a], "frequency": result["frequencies"][b],
                          "k": float(k[a, b]), "exponent": float(lam[a, b]), "error": float(err[a, b])}
                         for a, b in zip(*np.nonzero(chaotic_k != positive))],
            "zero_amplitude_max_abs_k": float(np.abs(k[0]).max()),
            "zero_amplitude_regular": bool(np.all(lam[0] < bound[0])),
            "cpu_s_per_step_us": 1e6 * result["cpu_time_s"] / result["rk4_steps"]}


def derive(out: dict) -> None:
    """The comparisons the page quotes, computed from the runs (``--rederive`` redoes only these)."""
    runs = out["runs"]
    if "chaosmap" in runs:
        out["chaosmap_verdicts"] = chaosmap_verdicts(runs["chaosmap"]["result"])
        if "chaosmap_peak_lyapunov" in runs:
            peak, ly = out["chaosmap_verdicts"]["peak"], runs["chaosmap_peak_lyapunov"]["result"]
            out["chaosmap_peak_against_lyapunov_sigma"] = abs(peak["exponent"] - ly["largest"]) / math.hypot(
                peak["error"], ly["largest_error"])
    if "integrable" in runs:
        t = runs["integrable"]["result"]["t_final"]
        out["integrable_log_t_over_t"] = math.log(t) / t
    for name in ("damped", "damped_off_hanging"):
        if name in runs:
            r = runs[name]["result"]
            out[f"{name}_sum_against_contraction"] = abs(r["sum"] - r["contraction"]) / abs(r["contraction"])
    if "stroboscopic" in runs:
        r = runs["stroboscopic"]["result"]
        simulated = 2 * r["orbits"] * r["t_final"]          # every orbit and its twin
        out["stroboscopic_ms_per_simulated_second"] = 1e3 * r["wall_time_s"] / simulated
    if "longrun" in runs:
        methods = {m["method"]: m for m in runs["longrun"]["result"]["methods"]}
        if "dopri5" in methods and "gauss" in methods:
            out["longrun_gauss_over_dopri5_wall"] = methods["gauss"]["wall_time_s"] / methods["dopri5"]["wall_time_s"]


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--parts", default=",".join(PARTS), help=f"comma list of {', '.join(PARTS)}")
    parser.add_argument("--json", default=None, help="write the results here (default: stdout)")
    parser.add_argument("--rederive", default=None, metavar="JSON",
                        help="recompute only the derived comparisons of an earlier run's JSON, in place")
    args = parser.parse_args(argv)
    if args.rederive:
        out = json.loads(Path(args.rederive).read_text())
        derive(out)
        Path(args.rederive).write_text(json.dumps(out, indent=1) + "\n")
        return
    parts = [p.strip() for p in args.parts.split(",") if p.strip()]
    unknown = sorted(set(parts) - set(PARTS))
    if unknown:
        parser.error(f"unknown parts {unknown}; known: {', '.join(PARTS)}")
    out = run_all("bench/chaos_runs.py", [run_ for part in parts for run_ in PARTS[part]],
                  double_rest_energy_J=DOUBLE_REST)
    derive(out)
    emit(out, args.json)


if __name__ == "__main__":
    main()
