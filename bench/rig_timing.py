"""Period jitter of `furutagen run --device serial` through the virtual rig, in (scaled) real time.

Starts `furutagen rig --pty --preset qube2 --u-max 5 --speed S` for each speed, runs the swing-up
through it for DURATION seconds of device time, ends the rig by its pid and prints the timing and
link counts of each run's summary.json (the table in docs/rig.md). Nothing listens on a network
address. Usage: python bench/rig_timing.py [DURATION] [SPEED ...]   (default: 2 s at 1, 0.25, 0.1)
"""
from __future__ import annotations

import json
import os
import select
import signal
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
QUBE = ["--preset", "qube2", "--u-max", "5"]


def measure(speed: float, duration: float, out: Path) -> dict:
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    cli = [sys.executable, "-m", "furutagen.cli"]
    rig = subprocess.Popen([*cli, "rig", "--pty", *QUBE, "--speed", str(speed)], stdout=subprocess.PIPE,
                           stderr=subprocess.DEVNULL, env=env, text=True)
    try:
        if not select.select([rig.stdout], [], [], 600)[0]:
            raise RuntimeError("the rig did not start")
        path = rig.stdout.readline().strip()
        subprocess.run([*cli, "run", *QUBE, "--device", f"serial:{path}", "--speed", str(speed), "--controller",
                        "swingup", "--duration", str(duration), "--out", str(out), "--no-plots", "--quiet"],
                       env=env, check=False)
    finally:
        os.kill(rig.pid, signal.SIGTERM)
        rig.wait(timeout=30)
    return json.loads((out / "summary.json").read_text())


def main() -> None:
    duration = float(sys.argv[1]) if len(sys.argv) > 1 else 2.0
    speeds = [float(s) for s in sys.argv[2:]] or [1.0, 0.25, 0.1]
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores; swing-up, {duration:g} s of device time")
    print("| speed | samples (of) | period jitter p50 / p99 / max | missed deadlines | frames lost |")
    print("|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for speed in speeds:
            s = measure(speed, duration, Path(tmp) / f"s{speed:g}")
            t, link, jit = s["timing"], s["link"], s["timing"]["period_jitter"]
            lost = link["device_seq_gaps"] + link["lost_host_frames"] + link["host_rejected"] + link["device_rejected"]
            print(f"| {speed:g} | {t['samples']} ({int(round(duration / t['dt'])) + 1}) | "
                  f"{jit['p50'] * 1e3:.3g} / {jit['p99'] * 1e3:.3g} / {jit['max'] * 1e3:.3g} ms | "
                  f"{t['missed_deadlines']} | {lost} |")


if __name__ == "__main__":
    main()
