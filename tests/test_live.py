"""The live view of furutagen run (issue 35 item 8): the status line on stderr (off with --quiet) and
the --live scope, served on 127.0.0.1 only, checked in headless Chromium while a run goes on, and
stopped with the run on every exit path (the end, a trip, SIGINT 130, SIGTERM 143).

The runs that a page or a signal meets are in-process (click's runner) on the simulated rig in
real time (--speed 1, with --miss-limit 100: a browser on the same loaded machine makes the loop
miss deadlines, which these tests are not about); a watcher thread waits for the scope's first
rows, then loads the page or sends the signal. Every address used is 127.0.0.1.
"""
from __future__ import annotations

import io
import json
import os
import re
import select
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from furutagen.cli import live_view
from furutagen.cli import main
from furutagen.model.conventions import get_convention
from furutagen.output.live_scope import HOST, LiveScope
from furutagen.rig.loop import Record
from furutagen.rig.telemetry import LiveFeed, Monitors

ROOT = Path(__file__).resolve().parent.parent
QUBE = ["--preset", "qube2", "--u-max", "5"]
STATUS = re.compile(r"^t \d+\.\d{3}/[\d.]+ s  (theta0|theta) [+-]\d+\.\d{3}  (theta1|alpha) [+-]\d+\.\d{3} rad  "
                    r"u [+-]\d+\.\d\d V  (\w+)  (.+)  missed (\d+)$")
CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync"]


def _record(rows):
    """A Record holding ``rows`` of (t, theta0, theta1, u, mode)."""
    r = Record()
    for t, a, p, u, mode in rows:
        r.t.append(t)
        r.q.append(np.array([a, p]))
        r.u.append(u)
        r.mode.append(mode)
        r.compute.append(1e-4)
        r.missed.append(0)
    return r


def _grow(record, t, a, p, u, mode, feed):
    record.t.append(t)
    record.q.append(np.array([a, p]))
    record.u.append(u)
    record.mode.append(mode)
    record.compute.append(1e-4)
    record.missed.append(0)
    feed(record)


# ------------------------------------------------------------------------------------- the feed

def test_feed_decimates_to_its_grid_and_keeps_the_end_row():
    feed, rec = LiveFeed(min_interval=0.01), Record()
    for k in range(500):                                      # 1 s at 500 Hz, jittered readings
        _grow(rec, k * 0.002 + 1e-4 * np.sin(k), 0.001 * k, np.pi, 0.5, "swing", feed)
    _grow(rec, rec.t[-1] + 1e-6, 0.5, np.pi, 0.0, "tripped", feed)  # within the last slot: fed all the same
    rows, missed = feed.rows_after(0)
    times = [r[1] for r in rows]
    assert missed == 0 and len(rows) == 101 and rows[-1][5] == "tripped"   # 100 slots of 10 ms, then the end
    assert [r[0] for r in rows] == list(range(1, 102)) and np.all(np.diff(times) > 0)
    assert rows[3][1:5] == (rec.t[15], rec.q[15][0], rec.q[15][1], 0.5)    # the first sample of each slot


def test_feed_never_waits_for_a_reader_and_loses_nothing_it_can_keep():
    feed = LiveFeed(capacity=50, min_interval=0.0)
    feed._lock.acquire()                          # a reader holding the lock ...
    try:
        done = threading.Event()

        def loop():
            for k in range(20):
                feed.push(k * 0.1, 0.0, 0.0, 0.0, "catch")
            done.set()

        threading.Thread(target=loop).start()
        assert done.wait(5), "the loop blocked on the reader's lock"     # ... does not hold up the loop
    finally:
        feed._lock.release()
    feed.push(2.0, 0.0, 0.0, 0.0, "catch")        # the next push takes the waiting rows in, in order
    rows, _ = feed.rows_after(0)
    assert [r[0] for r in rows] == list(range(1, 22))
    for k in range(100):                          # bounded: the oldest go, a late reader is told
        feed.push(3 + k, 0.0, 0.0, 0.0, "catch")
    rows, missed = feed.rows_after(5)
    assert len(rows) == 50 and rows[-1][0] == 121 and missed == 121 - 50 - 5
    assert feed.rows_after(121) == ([], 0)
    assert [r[0] for r in feed.rows_after(110)[0]] == list(range(111, 122))
    big = LiveFeed(capacity=200, min_interval=0.0)
    for k in range(150):
        big.push(float(k), 0.0, 0.0, 0.0, "catch")
    rows, missed = big.rows_after(10)                  # a long read (a page that just loaded)
    assert [r[0] for r in rows] == list(range(11, 151)) and missed == 0


# ------------------------------------------------------------------------------ the status line

class Terminal(io.StringIO):
    def isatty(self):
        return True


def _statuses(stream_cls, monkeypatch, quiet=False, convention="furutagen"):
    monkeypatch.setattr(live_view, "TTY_EVERY", 0.0)
    monkeypatch.setattr(live_view, "PLAIN_EVERY", 0.0)
    monkeypatch.setenv("COLUMNS", "200")     # a terminal line is cut to the width: the test's is wide
    out = stream_cls()
    line = live_view.StatusLine(get_convention(convention), 2.0, 0.002, "V", stream=out, quiet=quiet)
    rec = _record([])
    for k in range(3):
        _grow(rec, 0.002 * k, 0.1 * k, np.pi - 0.2 * k, 0.5 * k, "swing", line)
    line.close("done", None)
    return out.getvalue()


def test_status_line_redraws_in_place_on_a_terminal(monkeypatch):
    text = _statuses(Terminal, monkeypatch)
    draws = text.split("\r")[1:]
    assert len(draws) == 4 and text.endswith("\n") and text.count("\n") == 1   # 3 samples + the end, one line
    assert all(d.rstrip("\n").endswith("\x1b[K") for d in draws)             # each erases the rest of the line
    last = draws[-1].rstrip("\n")[:-3]
    m = STATUS.match(last)
    assert m and m.group(3) == "done" and m.group(4) == "device", last
    assert "theta1 +2.742 rad" in last     # pi - 0.4, wrapped into (-pi, pi]: the angle from upright


def test_status_line_is_plain_lines_in_a_log_and_nothing_quiet(monkeypatch):
    text = _statuses(io.StringIO, monkeypatch)
    lines = text.splitlines()
    assert "\r" not in text and "\x1b" not in text and len(lines) == 4
    assert all(STATUS.match(x) for x in lines) and lines[-1].split()[-4] == "done"
    quanser = _statuses(io.StringIO, monkeypatch, convention="quanser").splitlines()
    assert quanser[-1].split()[3:7] == ["theta", "+0.200", "alpha", "-2.742"]   # alpha = -theta1
    assert _statuses(Terminal, monkeypatch, quiet=True) == ""


def test_status_line_is_rate_limited_by_the_wall_clock(monkeypatch):
    monkeypatch.setattr(live_view, "PLAIN_EVERY", 3600.0)
    out = io.StringIO()
    line = live_view.StatusLine(get_convention("furutagen"), 2.0, 0.002, "V", stream=out)
    rec = _record([])
    for k in range(1000):
        _grow(rec, 0.002 * k, 0.0, np.pi, 0.0, "swing", line)
    line.close("done")
    lines = out.getvalue().splitlines()
    assert len(lines) == 2 and lines[0].startswith("t 0.000/2 s") and lines[1].startswith("t 1.998/2 s")


def _lines(stderr):
    return [x for x in stderr.splitlines() if STATUS.match(x)]


def test_run_prints_the_status_line_unless_quiet(tmp_path):
    runner = CliRunner()
    args = ["run", *QUBE, "--device", "sim", "--controller", "lqr", "--duration", "0.4", "--no-plots"]
    r = runner.invoke(main, [*args, "--out", str(tmp_path / "a")])
    assert r.exit_code == 0, r.output
    lines = _lines(r.stderr)
    assert lines and lines[0].startswith("t 0.000/0.4 s") and lines[-1].startswith("t 0.400/0.4 s")
    m = STATUS.match(lines[-1])
    assert m.group(3) == "done" and m.group(4) == "sim" and m.group(5) == "0"
    # the line's angle is the log's last measured angle, wrapped
    log = np.genfromtxt(tmp_path / "a" / "log.csv", delimiter=",", names=True, dtype=None, encoding=None)
    assert f"theta1 {log['theta1'][-1]:+.3f} rad" in lines[-1]
    q = runner.invoke(main, [*args, "--out", str(tmp_path / "b"), "--quiet"])
    assert q.exit_code == 0 and not _lines(q.stderr) and "theta0" not in q.stderr


# ------------------------------------------------------------------------------------ the scope

def _get(url, host=None, timeout=5):
    req = urllib.request.Request(url, headers={"Host": host} if host else {})
    with urllib.request.urlopen(req, timeout=timeout) as resp:
        return resp.status, resp.read()


def _listeners(port):
    psutil = pytest.importorskip("psutil")
    return [c for c in psutil.Process().net_connections(kind="inet")
            if c.status == psutil.CONN_LISTEN and c.laddr.port == port]


def test_scope_listens_on_loopback_only_and_answers_only_its_host():
    feed = LiveFeed()
    feed.push(0.0, 0.1, float("nan"), 1.0, "tripped")
    with LiveScope(feed, {"L0": 0.085}, port=0) as scope:
        assert scope.url.startswith("http://127.0.0.1:") and scope.port > 0
        listening = _listeners(scope.port)
        assert [c.laddr.ip for c in listening] == [HOST]            # one socket, on 127.0.0.1, nothing else
        code, page = _get(scope.url)
        assert code == 200 and b"<canvas" in page and b"http" not in page.split(b"<script>")[1]  # nothing fetched elsewhere
        data = json.loads(_get(scope.url + "data.json?after=0")[1])
        assert data["rows"] == [[1, 0.0, 0.1, None, 1.0, "tripped"]] and data["status"] == "running"
        assert json.loads(_get(scope.url + "config.json")[1]) == {"L0": 0.085}
        for bad, code in ((f"evil.example:{scope.port}", 403),):
            with pytest.raises(urllib.error.HTTPError) as e:
                _get(scope.url, host=bad)
            assert e.value.code == code
        with pytest.raises(urllib.error.HTTPError) as e:
            _get(scope.url + "data.json?after=x")
        assert e.value.code == 400
        port = scope.port
        kept = socket.create_connection((HOST, port), timeout=5)     # a page's kept-alive connection ...
        kept.sendall(f"GET /config.json HTTP/1.1\r\nHost: {HOST}:{port}\r\n\r\n".encode())
        reply = b""
        while not reply.endswith(b'{"L0": 0.085}'):
            reply += kept.recv(4096)
        assert reply.startswith(b"HTTP/1.1 200") and b"Content-Length: 13" in reply
    assert kept.recv(4096) == b"" and not _server_threads()            # ... is ended with the server
    kept.close()
    assert not _listeners(port)
    with pytest.raises(OSError):
        socket.create_connection((HOST, port), timeout=2)


def _server_threads():
    return [t for t in threading.enumerate() if t.name.startswith("furutagen-live")]


def _free_port():
    with socket.socket() as s:
        s.bind((HOST, 0))
        return s.getsockname()[1]


class Watcher(threading.Thread):
    """While the run goes on in the main thread: wait for the scope's first rows, check the
    listening sockets, then ``act(url)`` (load the page, send a signal)."""

    def __init__(self, port, act):
        super().__init__(daemon=True)
        self.url, self.act = f"http://{HOST}:{port}/", act
        self.result, self.error, self.listening = None, None, None

    def run(self):
        try:
            end = time.monotonic() + 300         # a cold cache compiles the plant first
            while time.monotonic() < end:
                try:
                    data = json.loads(_get(self.url + "data.json?after=0", timeout=2)[1])
                    if data["rows"] and data["status"] == "running":
                        break
                except OSError:
                    pass
                time.sleep(0.1)
            else:
                raise AssertionError("the scope never served a row")
            self.listening = [c.laddr.ip for c in _listeners(int(self.url.rsplit(":", 1)[1].strip("/")))]
            self.result = self.act(self.url)
        except BaseException as exc:  # noqa: BLE001 - reported by the test
            self.error = exc


def _live_run(tmp_path, act, duration=60):
    """A real-time run of ``duration`` s on the simulated rig with the scope on a port of its own.
    It plays a gentle input (0.3 V at 1 Hz) rather than a controller: a browser starting on this
    2-core machine takes the loop's CPU for a second or two (see docs/rig.md), and a swing-up
    starved of it may trip, which would end the run before the test's signal."""
    port = _free_port()
    signal_file = tmp_path / "sine.csv"
    t = np.arange(0.0, duration + 0.01, 0.01)
    signal_file.write_text("t,u\n" + "".join(f"{a:.2f},{0.3 * np.sin(2 * np.pi * a):.6f}\n" for a in t))
    watcher = Watcher(port, act)
    watcher.start()
    r = CliRunner().invoke(main, ["run", *QUBE, "--device", "sim", "--speed", "1", "--miss-limit", "100", "--input", str(signal_file),
                                  "--no-plots", "--out", str(tmp_path / "run"), "--live", str(port)])
    watcher.join(60)
    assert watcher.error is None, (watcher.error, r.output)
    assert watcher.listening == [HOST], watcher.listening
    assert not _server_threads()                          # the server's thread and its connections' ended
    with pytest.raises(OSError):                                                     # nothing listens any more
        socket.create_connection((HOST, port), timeout=2)
    return r, watcher


def _interrupt(url, signum):
    """Signal this process, as a user ends the run, if the run is still going (the run's own
    handlers take it then; after the run it would end the test session)."""
    data = json.loads(_get(url + "data.json?after=0")[1])
    assert data["status"] == "running", f"the run ended before the signal: {data['status']} {data['reason']}"
    os.kill(os.getpid(), signum)


def _signal(signum):
    def act(url):
        _interrupt(url, signum)
    return act


@pytest.mark.parametrize("signum, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_scope_stops_with_a_run_that_is_interrupted(tmp_path, signum, code):
    r, _ = _live_run(tmp_path, _signal(signum))
    assert r.exit_code == code, r.output
    assert f"live: http://{HOST}:" in r.stderr and "interrupted by SIG" in r.stderr
    assert json.loads((tmp_path / "run" / "summary.json").read_text())["status"] == "interrupted"


def test_scope_stops_with_a_run_that_trips_or_ends(tmp_path):
    # --live alone (before another option): a free port, printed also with --quiet; a trip ends
    # the run (exit 1) and the server with it
    r = CliRunner().invoke(main, ["run", *QUBE, "--device", "sim", "--controller", "swingup", "--arm-limit", "0.05",
                                  "--no-plots", "--out", str(tmp_path / "trip"), "--live", "--quiet"])
    assert r.exit_code == 1 and "safety trip" in r.stderr and not _lines(r.stderr), r.output
    port = int(re.search(rf"live: http://{HOST}:(\d+)/", r.stderr).group(1))
    assert "--speed 1 shows it in real time" in r.stderr           # a virtual clock is said
    assert not _server_threads()
    with pytest.raises(OSError):
        socket.create_connection((HOST, port), timeout=2)
    # a port that is taken is one Error line, exit 2, before anything runs
    with socket.socket() as taken:
        taken.bind((HOST, 0))
        taken.listen()
        busy = taken.getsockname()[1]
        r = CliRunner().invoke(main, ["run", *QUBE, "--device", "sim", "--controller", "lqr", "--no-plots",
                                      "--out", str(tmp_path / "busy"), "--live", str(busy)])
    assert r.exit_code == 2 and r.stderr.count("Error:") == 1 and f"--live {busy}" in r.stderr, r.output
    assert not (tmp_path / "busy" / "log.csv").exists()
    r = CliRunner().invoke(main, ["run", *QUBE, "--device", "sim", "--controller", "lqr", "--live", "70000"])
    assert r.exit_code == 2 and "70000" in r.output


def _chromium():
    path = shutil.which("chromium") or shutil.which("chromium-browser")
    if path is None:
        pytest.skip("chromium is not installed (Debian: apt-get install chromium; "
                    "scripts/install-system-deps.sh installs it as root)")
    return path


def _counters(dom: str) -> dict:
    return {k: v for k, v in re.findall(r'<b id="([\w-]+)">([^<]*)</b>', dom)}


def test_live_page_in_headless_chromium_shows_the_traces_updating(tmp_path):
    """Chromium loads the page during a real-time run; the page's own counters (read from its DOM
    after 2.5 s of the page's time) show that it polled, received rows more than once and that its
    last row is later than its first; then SIGINT ends the run and the server."""
    chromium = _chromium()

    def load(url):
        proc = subprocess.run([chromium, *CHROMIUM_FLAGS, f"--user-data-dir={tmp_path / 'profile'}",
                               "--virtual-time-budget=2500", "--dump-dom", url],
                              capture_output=True, text=True, timeout=120)
        _interrupt(url, signal.SIGINT)
        return proc

    r, watcher = _live_run(tmp_path, load)
    proc = watcher.result
    assert proc.returncode == 0, proc.stderr[-2000:]
    c = _counters(proc.stdout)
    assert int(c["polls"]) >= 2 and int(c["updates"]) >= 2 and int(c["rows"]) > 10, c
    assert float(c["t-last"]) > float(c["t-first"]) >= 0.0 and c["status"] == "running", c
    assert "on sim, qube2" in proc.stdout and "sine.csv" in proc.stdout    # the page read its config
    assert r.exit_code == 130, r.output


# ----------------------------------------------------------------------- through the virtual rig

@pytest.mark.needs_cc
def test_status_line_on_the_virtual_rig_reports_the_link(tmp_path):
    pytest.importorskip("serial")
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    rig = subprocess.Popen([sys.executable, "-m", "furutagen.cli", "rig", "--pty", *QUBE, "--lockstep"],
                           stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, env=env, text=True)
    try:
        ready, _, _ = select.select([rig.stdout], [], [], 600)
        assert ready, "the rig did not start"
        path = rig.stdout.readline().strip()
        r = CliRunner().invoke(main, ["run", *QUBE, "--device", f"serial:{path}", "--speed", "max",
                                      "--controller", "swingup", "--duration", "1", "--no-plots",
                                      "--out", str(tmp_path / "serial")])
    finally:
        rig.send_signal(signal.SIGTERM)
        rig.wait(timeout=30)
    assert r.exit_code == 0, r.output
    lines = _lines(r.stderr)
    assert lines and all(STATUS.match(x).group(4) == "link ok" for x in lines), lines
    assert STATUS.match(lines[-1]).group(3) == "done"


def test_monitors_fan_out_and_close():
    seen = []

    class View:
        def __call__(self, rec):
            seen.append(len(rec.t))

        def close(self, status, reason):
            seen.append((status, reason))

    m = Monitors(View(), None, View())
    m(_record([(0.0, 0.0, 0.0, 0.0, "catch")]))
    m.close("done", None)
    assert seen == [1, 1, ("done", None), ("done", None)] and not Monitors(None)
