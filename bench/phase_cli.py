"""Whole-process wall time of ``furutagen phase --trajectories N`` (issue 13), by /usr/bin/time -v.

    python bench/phase_cli.py [--runs 5] [--trajectories 2000]

One run warms the caches ($FURUTAGEN_CACHE), then --runs timed runs; prints each run, the
median, the spread (min to max) and the peak RSS. The load average before and after is
printed too: on a shared machine another job's load shows up in these numbers.
"""
import argparse
import os
import statistics
import sys
import tempfile

from warm_cli import measure


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--trajectories", type=int, default=2000)
    args = ap.parse_args()
    out = tempfile.mkdtemp(prefix="phase-cli-")
    cmd = [sys.executable, "-m", "furutagen.cli", "phase", "--trajectories", str(args.trajectories),
           "--quiet", "--out", f"{out}/p"]
    print(f"load average before: {' '.join(f'{v:.2f}' for v in os.getloadavg())}")
    measure(cmd)   # warm the caches
    runs = [measure(cmd) for _ in range(args.runs)]
    walls = [w for w, _ in runs]
    print(f"furutagen phase --trajectories {args.trajectories}, whole process, {args.runs} warm runs [s]: "
          + " ".join(f"{w:.2f}" for w in walls))
    print(f"median {statistics.median(walls):.2f} s, min {min(walls):.2f} s, max {max(walls):.2f} s, "
          f"max RSS {max(r for _, r in runs):.0f} MiB")
    print(f"load average after: {' '.join(f'{v:.2f}' for v in os.getloadavg())}")


if __name__ == "__main__":
    main()
