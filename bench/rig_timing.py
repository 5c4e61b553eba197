"""Which control rates hold in real time: `furutagen run` at each period, estimator and device.

For each device (``sim``: the generated C plant in the host's process; ``serial``: the virtual
rig `furutagen rig --pty` in its own process, a frame round trip per sample), each control period
and each estimator, runs the swing-up for DURATION seconds of device time at SPEED (1 = real
time) and prints the timing and link counts of the run's summary.json: the period jitter
p50 / p99 / max, the missed deadlines (skipped slots plus samples whose read-to-write took longer
than the period) and whether the run tripped. The table in docs/rig.md ("Real time") is this
script's output. Nothing listens on a network address.

Usage: python bench/rig_timing.py [--duration S] [--speed S] [--dt DT,...] [--estimator E,...]
                                  [--device sim,serial]
"""
from __future__ import annotations

import argparse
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
ENV = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
CLI = [sys.executable, "-m", "furutagen.cli"]


def run(device: str, speed: float, dt: float, estimator: str, duration: float, out: Path) -> dict:
    args = [*CLI, "run", *QUBE, "--speed", str(speed), "--control-dt", str(dt), "--estimator", estimator,
            "--controller", "swingup", "--duration", str(duration), "--out", str(out), "--no-plots", "--quiet"]
    if device == "sim":
        subprocess.run([*args, "--device", "sim"], env=ENV, check=False)
    else:
        rig = subprocess.Popen([*CLI, "rig", "--pty", *QUBE, "--speed", str(speed)], stdout=subprocess.PIPE,
                               stderr=subprocess.DEVNULL, env=ENV, text=True)
        try:
            if not select.select([rig.stdout], [], [], 600)[0]:
                raise RuntimeError("the rig did not start")
            path = rig.stdout.readline().strip()
            subprocess.run([*args, "--device", f"serial:{path}"], env=ENV, check=False)
        finally:
            os.kill(rig.pid, signal.SIGTERM)
            rig.wait(timeout=30)
    return json.loads((out / "summary.json").read_text())


def row(device: str, dt: float, estimator: str, duration: float, s: dict) -> str:
    t, jit = s["timing"], s["timing"]["period_jitter"]
    link = s.get("link") or {}
    lost = sum(int(link.get(k, 0)) for k in ("device_seq_gaps", "lost_host_frames", "host_rejected",
                                               "device_rejected"))
    ended, why = s.get("status", "?"), s.get("reason") or ""
    for words, short in (("could not keep", "missed deadlines"), ("watchdog", "the rig's watchdog"),
                         ("no reply", "no reply from the rig"), ("arm angle", "arm limit"), ("rate", "rate limit")):
        if ended != "done" and words in why:
            ended += f": {short} at {s['timing']['samples'] * dt:.3g} s"
            break
    return (f"| {device} | {1 / dt:g} Hz | {estimator} | {t['samples']} ({int(round(duration / dt)) + 1}) | "
            f"{jit['p50'] * 1e3:.3g} / {jit['p99'] * 1e3:.3g} / {jit['max'] * 1e3:.3g} ms | "
            f"{t['compute_wall']['p50'] * 1e3:.3g} / {t['compute_wall']['max'] * 1e3:.3g} ms | "
            f"{t['missed_deadlines']} | {lost if link else '-'} | {ended} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=4.0)
    ap.add_argument("--speed", type=float, default=1.0)
    ap.add_argument("--dt", default="0.001,0.002,0.004")
    ap.add_argument("--estimator", default="diff,ekf")
    ap.add_argument("--device", default="sim,serial")
    a = ap.parse_args()
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores at start; swing-up, "
          f"{a.duration:g} s of device time at speed {a.speed:g}")
    print("| device | rate | estimator | samples (of) | period jitter p50 / p99 / max | compute p50 / max | "
          "missed deadlines | frames lost | ended |")
    print("|---|---|---|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for device in a.device.split(","):
            for dt in (float(v) for v in a.dt.split(",")):
                for est in a.estimator.split(","):
                    s = run(device, a.speed, dt, est, a.duration, Path(tmp) / f"{device}-{dt:g}-{est}")
                    print(row(device, dt, est, a.duration, s), flush=True)
    print(f"load average {os.getloadavg()[0]:.2f} at end")


if __name__ == "__main__":
    main()
