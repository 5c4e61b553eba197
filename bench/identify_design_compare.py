"""Compare the coverage benchmark's runs under the default and the designed excitations, rig by rig.

Reads the committed runs of ``bench/identify_coverage.py`` (the same seed draws the same rigs, so
rig k of each run of a seed is the same plant; each designed run is compared with the default
excitation's run of its seed, `DESIGNS`) and writes the comparisons docs/commands/identify.md quotes:

    python bench/identify_design_compare.py --json bench/identify_design_compare.json

Per designed run against the default: the ratio of the median true relative error of each
parameter, their geometric mean, the pooled median over every rig and parameter, the median of
each rig's worst relative error and which parameter it is, in how many rigs the designed log
gave the smaller error per parameter, the plan's expected standard errors designed / default,
the information determinant's ratio (D-efficiency to the power of the number of parameters) and
the median stated standard error relative to the truth. Seconds; nothing is simulated.
"""
from __future__ import annotations

import argparse
import datetime
import json
import math
from collections import Counter
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
DEFAULT = "identify_coverage.json"
#: key -> (the default excitation's run, the designed run over the same seed's rigs)
DESIGNS = {"d_optimal": (DEFAULT, "identify_coverage_design.json"),
           "d_optimal_arm2.5": (DEFAULT, "identify_coverage_design_arm2.5.json"),
           "d_optimal_seed4": ("identify_coverage_seed4_400.json", "identify_coverage_design_seed4_400.json"),
           "minimax_seed4": ("identify_coverage_seed4_400.json", "identify_coverage_minimax_seed4_400.json"),
           "minimax_fc0_seed4": ("identify_coverage_seed4_400.json", "identify_coverage_minimax_fc0_seed4_400.json"),
           "d_optimal_seed3": ("identify_coverage_seed3.json", "identify_coverage_design_seed3.json"),
           "minimax_fc0_seed3": ("identify_coverage_seed3.json", "identify_coverage_minimax_fc0_seed3.json")}


def _errors(run: dict, free: list) -> np.ndarray:
    """(rigs, parameters) |estimate / truth - 1| of the converged rigs (NaN where a rig failed)."""
    rows = []
    for rig in run["rigs"]:
        if not rig.get("converged"):
            rows.append([math.nan] * len(free))
        else:
            rows.append([abs(rig["relative_error"][p]) for p in free])
    return np.array(rows)


def _stated_relative(run: dict, name: str) -> float:
    """Median over converged rigs of the stated standard error of ``name`` relative to its truth."""
    values = [rig["std_errors"][name] / abs(rig["truth"][name]) for rig in run["rigs"] if rig.get("converged")]
    return float(np.median(values))


def summary(run: dict, free: list) -> dict:
    err = _errors(run, free)
    worst = np.nanargmax(err, axis=1)
    return {"pooled_median": float(np.nanmedian(err)), "median_worst": float(np.nanmedian(np.nanmax(err, axis=1))),
            "worst_parameter_counts": dict(Counter(free[i] for i in worst)),
            "median": {p: float(np.nanmedian(err[:, k])) for k, p in enumerate(free)},
            "stated_relative_se_median": {p: _stated_relative(run, p) for p in free}}


def compare(default: dict, design: dict, free: list) -> dict:
    a, b = _errors(default, free), _errors(design, free)
    ratios = {p: float(np.nanmedian(b[:, k]) / np.nanmedian(a[:, k])) for k, p in enumerate(free)}
    exc = design["summary"]["excitation"]
    return {"median_ratio": ratios,
            "geometric_mean_ratio": float(np.exp(np.mean(np.log(list(ratios.values()))))),
            "rigs_better": {p: int(np.sum(b[:, k] < a[:, k])) for k, p in enumerate(free)},
            "plan_se_ratio": {p: exc["expected_se_design"][p] / exc["expected_se_default"][p] for p in free},
            "information_ratio": exc["d_efficiency"] ** len(free),
            "summary": summary(design, free)}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", default=None, help="write here (default: stdout)")
    args = parser.parse_args(argv)
    default = json.loads((HERE / DEFAULT).read_text())
    free = default["summary"]["free"]
    out = {"script": "bench/identify_design_compare.py",
           "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
           "inputs": {"default": DEFAULT, **{k: list(v) for k, v in DESIGNS.items()}}, "free": free,
           "default": summary(default, free)}
    for key, (base_name, name) in DESIGNS.items():
        base = json.loads((HERE / base_name).read_text())
        design = json.loads((HERE / name).read_text())
        if design["summary"]["free"] != free or base["summary"]["free"] != free \
                or len(design["rigs"]) != len(base["rigs"]):
            raise SystemExit(f"{name} is not a run over {base_name}'s rigs and parameters")
        out[key] = compare(base, design, free)
    text = json.dumps(out, indent=1) + "\n"
    if args.json:
        Path(args.json).write_text(text)
    else:
        print(text, end="")


if __name__ == "__main__":
    main()
