"""furutagen run --device serial through the virtual rig (furutagen rig --pty): the closed loop,
every frame accounted for, the device-side watchdog, resynchronisation after garbage, SIGINT.

Each test starts its own rig process on a pseudo-terminal and ends it by its pid (nothing listens
on a network address). The closed loop runs in lockstep (the rig's clock follows the host's READ
times, as fast as the two processes go): this machine is shared and loaded, so 500 Hz in real time
misses deadlines; the SIGINT and watchdog tests run on a scaled clock (device time = wall x speed).
"""
from __future__ import annotations

import json
import os
import re
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from furutagen.identify.log import read_log
from furutagen.rig import protocol

pytestmark = pytest.mark.needs_cc
serial = pytest.importorskip("serial")
ROOT = Path(__file__).resolve().parent.parent
QUBE = ["--preset", "qube2", "--u-max", "5"]


def _env():
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return env


class Rig:
    """A `furutagen rig --pty` process: its terminal's path, its stderr, ended by pid."""

    def __init__(self, tmp_path, *args):
        self.err_path = tmp_path / f"rig-{len(list(tmp_path.glob('rig-*')))}.err"
        self.err = self.err_path.open("w")
        self.proc = subprocess.Popen([sys.executable, "-m", "furutagen.cli", "rig", "--pty", *QUBE, *map(str, args)],
                                     stdout=subprocess.PIPE, stderr=self.err, env=_env(), text=True)
        ready, _, _ = select.select([self.proc.stdout], [], [], 600)   # a cold cache builds the C first
        assert ready, "the rig did not start"
        self.path = self.proc.stdout.readline().strip()
        assert self.path.startswith("/dev/"), (self.path, self.stderr())

    def stderr(self) -> str:
        self.err.flush()
        return self.err_path.read_text()

    def stop(self) -> str:
        if self.proc.poll() is None:
            os.kill(self.proc.pid, signal.SIGTERM)
            self.proc.wait(timeout=30)
        self.err.close()
        return self.err_path.read_text()


def rig_stats(text: str) -> dict:
    """The counts of the rig's last line before it exits ("rig: stopped by SIGTERM; ...")."""
    line = [x for x in text.splitlines() if x.startswith("rig: stopped")][-1]
    return dict(re.findall(r"(\w+) (\d+)", line))


@pytest.fixture
def rigs(tmp_path):
    started = []

    def start(*args):
        started.append(Rig(tmp_path, *args))
        return started[-1]

    yield start
    for r in started:
        r.stop()


class Client:
    """The host side spoken by hand (the test's own frames)."""

    def __init__(self, path):
        self.port = serial.Serial(path, 921600, timeout=0)
        self.parser = protocol.Parser()
        self.seq = 0

    def send(self, kind, body=b""):
        self.port.write(protocol.encode(self.seq, kind, body))
        self.seq += 1
        return self.seq - 1

    def wait(self, kind, seconds=5.0):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            r, _, _ = select.select([self.port.fileno()], [], [], max(0.0, end - time.monotonic()))
            if r:
                for f in self.parser.feed(os.read(self.port.fileno(), 4096)):
                    if f.kind == kind:
                        return f
        raise AssertionError(f"no frame of type {kind:#x} within {seconds} s")

    def state(self):
        seq = self.send(protocol.READ, protocol.read_body(0))
        while True:
            s = protocol.parse_state(self.wait(protocol.STATE).body)
            if s.echo == seq:
                return s

    def close(self):
        self.port.close()


def run_cli(*args):
    from click.testing import CliRunner

    from furutagen.cli import main

    return CliRunner().invoke(main, [str(a) for a in args])


@pytest.mark.slow
def test_swingup_at_500_hz_through_the_virtual_rig_every_frame_accounted_for(rigs, tmp_path):
    rig = rigs("--lockstep")
    out = tmp_path / "serial"
    r = run_cli("run", *QUBE, "--device", f"serial:{rig.path}", "--speed", "max", "--controller", "swingup",
                "--control-dt", 0.002, "--duration", 8, "--out", out, "--no-plots", "--quiet")
    assert r.exit_code == 0, r.output
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "done" and s["samples"] == 4001
    assert s["hold"]["held_from"] is not None and s["hold"]["held_from"] < 8.0
    link = s["link"]
    for key in ("host_rejected", "host_dropped_bytes", "device_seq_gaps", "lost_host_frames", "device_rejected",
                "unexpected_frames", "reply_timeouts"):
        assert link[key] == 0, (key, link)
    assert link["frames_received"] == 2 + 4001              # INFO, ARM's STATE, one STATE per sample
    assert s["timing"]["period_jitter"]["p99"] is not None
    import csv

    rows = list(csv.DictReader((out / "log.csv").open()))
    host = np.array([int(r["host_seq"]) for r in rows])
    dev = np.array([int(r["device_seq"]) for r in rows])
    assert np.all(np.diff(host) == 2) and np.all(np.diff(dev) == 1)     # READ + SET per sample; no loss
    assert read_log(out / "log.csv").n == 4001
    text = rig.stop()
    stats = rig_stats(text)
    assert stats["rejected"] == "0" and stats["seq_gaps"] == "0" and stats["watchdog_trips"] == "0"
    assert "Traceback" not in text


def _lockstep_counts(rig, together: bool) -> list:
    """Twenty 2 ms periods of a scripted input on a lockstep rig, each SET sent alone or in one write
    with the next READ (as a loaded host's frames arrive); the pendulum counts after each READ."""
    c = Client(rig.path)
    c.send(protocol.HELLO)
    c.wait(protocol.INFO)
    c.send(protocol.ARM)
    c.wait(protocol.STATE)
    counts = []
    for k in range(1, 21):
        u = 5.0 if k % 4 < 2 else -5.0
        set_frame = protocol.encode(c.seq, protocol.SET, protocol.set_body(u))
        read_frame = protocol.encode(c.seq + 1, protocol.READ, protocol.read_body(2000 * k))
        c.seq += 2
        if together:
            c.port.write(set_frame + read_frame)
        else:
            c.port.write(set_frame)
            time.sleep(0.02)                     # the rig reads the SET on its own first
            c.port.write(read_frame)
        while True:
            s = protocol.parse_state(c.wait(protocol.STATE).body)
            if s.echo == c.seq - 1:
                counts.append(tuple(s.counts))
                break
    c.close()
    return counts


def test_a_lockstep_rig_gives_the_same_plant_however_the_frames_are_chunked(rigs):
    """The lockstep clock promises the same trajectory whatever the machine's load: a SET that
    arrives in one read with the next READ acts from its own time, not a period late (it did: an
    NMPC on a loaded CI machine then held 1.3 s later than on an idle one)."""
    alone = _lockstep_counts(rigs("--lockstep", "--x0", "0,3.0,0,0"), together=False)
    together = _lockstep_counts(rigs("--lockstep", "--x0", "0,3.0,0,0"), together=True)
    assert len(set(alone)) > 5                   # the input moved the plant
    assert together == alone


def test_device_watchdog_zeroes_within_three_periods_when_the_host_stops(rigs):
    """Host frames at 500 Hz of device time, then none: the rig zeroes its output within 3 periods.
    Scaled clock (device = wall x 0.005: the 3 ms window is 0.6 s of wall time, the slack of the
    3-period bound 0.45 s) so that a loaded machine's scheduling delays (issue 34.8: load 10 on two
    cores) cannot stretch device time past the window."""
    period, speed = 0.002, 0.005
    rig = rigs("--speed", speed, "--watchdog-ms", 3)
    c = Client(rig.path)
    c.send(protocol.HELLO)
    c.wait(protocol.INFO)
    c.send(protocol.ARM)
    c.wait(protocol.STATE)
    for _ in range(10):
        c.send(protocol.SET, protocol.set_body(1.0))
        time.sleep(0.4 * period / speed)                    # well inside the 3 ms window
    assert c.state().u == 1.0                               # the last host frame: a READ
    time.sleep(10 * period / speed)                         # the host falls silent
    s = c.state()
    assert s.u == 0.0 and s.tripped and not s.armed
    m = re.search(r"output zeroed at t = [\d.]+ s, ([\d.]+) ms after the last host frame", rig.stderr())
    assert m, rig.stderr()
    assert float(m.group(1)) <= 3 * period * 1e3
    c.close()


def test_garbage_and_truncated_frames_resynchronise_without_a_traceback(rigs, rng):
    rig = rigs()
    c = Client(rig.path)
    c.send(protocol.HELLO)
    c.wait(protocol.INFO)
    for k in range(8):
        c.port.write(rng.integers(0, 256, int(rng.integers(5, 120)), dtype=np.uint8).tobytes())
        frame = protocol.encode(50000 + k, protocol.SET, protocol.set_body(0.5))
        c.port.write(frame[: int(rng.integers(1, len(frame)))])       # truncated
        s = c.state()                                                # answered once resynchronised
        assert s.echo == c.seq - 1
    c.close()
    text = rig.stop()
    stats = rig_stats(text)
    assert int(stats["rejected"]) > 0 and int(stats["dropped_bytes"]) > 0
    # its only error line is the signal policy's (SIGTERM: exit 143)
    assert "Traceback" not in text and text.lower().count("error") == 1 and rig.proc.returncode == 143


@pytest.mark.slow
def test_sigint_mid_run_zeroes_the_output_keeps_the_log_exits_130(rigs, tmp_path):
    speed = 0.1
    # a watchdog of 0.2 device-s (2 s of wall time): a machine loaded by the rest of the suite
    # must not trip the run before the signal this test is about
    rig = rigs("--speed", speed, "--watchdog-ms", 200)
    out, err = tmp_path / "sigint", tmp_path / "run.err"
    with err.open("w") as fh:
        proc = subprocess.Popen([sys.executable, "-m", "furutagen.cli", "run", *QUBE, "--device", f"serial:{rig.path}",
                                 "--speed", str(speed), "--miss-limit", "100", "--controller", "swingup", "--duration", "60", "--out", str(out),
                                 "--no-plots"], stderr=fh, env=_env())
        end = time.monotonic() + 600
        while "running swingup" not in err.read_text() and time.monotonic() < end and proc.poll() is None:
            time.sleep(0.1)
        time.sleep(3.0)
        assert proc.poll() is None, err.read_text()
        os.kill(proc.pid, signal.SIGINT)
        code = proc.wait(timeout=60)
    assert code == 130, err.read_text()
    assert "interrupted by SIGINT" in err.read_text() and "Traceback" not in err.read_text()
    assert (out / "summary.json").is_file(), (err.read_text(), rig.stderr())
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "interrupted" and s["exit_code"] == 130 and s["output_zeroed"], \
        (s["status"], s.get("reason"), err.read_text(), rig.stderr())
    log = read_log(out / "log.csv")
    text = (out / "log.csv").read_text()
    lines = text.splitlines()
    assert text.endswith("\n") and len({len(line.split(",")) for line in lines}) == 1
    assert log.n == s["samples"] and 20 <= log.n < 30000
    assert s["timing"]["period_jitter"]["p99"] is not None and s["timing"]["clock"] == f"real time x {speed:g}"
    # the device itself reports the zero: disarmed by the host's SAFE (not by its watchdog)
    c = Client(rig.path)
    c.send(protocol.HELLO)
    c.wait(protocol.INFO)
    st = c.state()
    assert st.u == 0.0 and not st.armed and not st.tripped
    c.close()
