"""The full-size runs of docs/chains-control.md's basin and Monte Carlo sections, their JSON kept.

The docs build runs the same commands smaller (a 21 x 21 basin, 50 draws); the page renders the
full-size results from this script's JSON (``furutagen-bench``):

    python bench/chain_runs.py --json bench/chain_runs.json        # about a minute of CPU

Each run is the command line as a user types it, through bench/chaos_runs.py's runner (the JSON
the command wrote, its last stderr line, the wall time, the load before and after, the date).
"""
from __future__ import annotations

import argparse
import datetime
import json
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from chaos_runs import run  # noqa: E402  (the same runner as the chaos page's runs)

#: name -> (command line after `furutagen`, the JSON it writes)
RUNS = {
    "basin": ("basin --preset double --no-plots --quiet", "basin.json"),
    "montecarlo": ("montecarlo --preset double --vary m2=uniform:0.22928:0.34392 "
                   "--vary l2=uniform:0.123988:0.185982 --runs 200 --seed 1 --t-final 5 --no-plots --quiet",
                   "montecarlo.json"),
}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", default=None, help="write the results here (default: stdout)")
    args = parser.parse_args(argv)
    out = {"script": "bench/chain_runs.py", "date": datetime.datetime.now(datetime.timezone.utc).isoformat(
        timespec="seconds"), "cpus": os.cpu_count(), "runs": {}}
    for name, (command, json_name) in RUNS.items():
        print(f"{name}: furutagen {command}", file=sys.stderr, flush=True)
        out["runs"][name] = run(command, json_name)
        print(f"  {out['runs'][name]['printed']}", file=sys.stderr, flush=True)
    text = json.dumps(out, indent=1) + "\n"
    if args.json:
        Path(args.json).write_text(text)
    else:
        sys.stdout.write(text)


if __name__ == "__main__":
    main()
