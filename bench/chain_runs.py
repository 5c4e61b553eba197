"""The full-size runs of docs/chains-control.md's basin and Monte Carlo sections, their JSON kept.

The docs build runs the same commands smaller (a 21 x 21 basin, 50 draws); the page renders the
full-size results from this script's JSON (``furutagen-bench``):

    python bench/chain_runs.py --json bench/chain_runs.json        # about a minute of CPU

Each run is the command line as a user types it, through bench/chaos_runs.py's runner (the JSON
the command wrote, its last stderr line, the wall time, the load before and after, the date).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from chaos_runs import emit, run_all  # noqa: E402  (the same runner as the chaos page's runs)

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
    emit(run_all("bench/chain_runs.py", [(name, *spec) for name, spec in RUNS.items()]), args.json)


if __name__ == "__main__":
    main()
