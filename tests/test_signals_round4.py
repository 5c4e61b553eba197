"""One signal policy (issues 34.4, 42.1, 42.3, 43.4): SIGINT -> 130, SIGTERM -> 143 for every
long-running command, one ``Error:`` line and no traceback, no ``.furutagen-*`` staging left,
and a second signal does not change the exit. The signals while a child runs (``fmu``'s and the
firmware's compilers, ``firmware --pil``'s QEMU) and the check that none is left are in
tests/test_signals_children.py.

Each test starts the command line as a process and signals it at a moment it waits for (a line
on stderr, CPU time spent, a file written), never after a fixed sleep alone; the waits are
bounded generously (minutes) for a loaded two-core machine.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import start_cli

ROOT = Path(__file__).resolve().parents[1]
CODES = {signal.SIGINT: 130, signal.SIGTERM: 143}
BOUND = 300.0          # s: the longest any wait below may take (a cold build cache, a loaded machine)
#: The simulated rig's start for the LQR runs: exactly upright at rest. From the default 0.1 rad
#: the pendulum fell past the LQR's 0.6 rad on a loaded machine (the real-time device runs from
#: its start, the loop's first sample came late) and the run refused before any signal was sent.
UPRIGHT = "0,0,0,0"


def _stat(pid: int):
    """(parent pid, start time, state) of ``pid`` from /proc, or None when it is gone."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = text[text.rindex(")") + 2:].split()
    return int(fields[1]), int(fields[19]), fields[0]


def wait_for(predicate, what: str, proc):
    end = time.monotonic() + BOUND
    while time.monotonic() < end:
        value = predicate()
        if value:
            return value
        assert proc.poll() is None, f"the command ended before {what}: {proc.communicate()[1]}"
        time.sleep(0.02)
    raise AssertionError(f"no {what} within {BOUND} s")


def finish(proc, signum, tmp_path):
    """Signal ``proc``; check the code, the one line, no staging folder."""
    proc.send_signal(signum)
    try:
        err = proc.communicate(timeout=BOUND)[1]
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == CODES[signum], (proc.returncode, err)
    assert "Traceback" not in err and "internal error" not in err, err
    errors = [line for line in err.splitlines() if line.startswith("Error:")]
    assert len(errors) == 1 and signal.Signals(signum).name in errors[0], err
    staged = [p for p in tmp_path.rglob(".furutagen-*") if p.name != ".furutagen-files"]   # not the manifest
    assert not staged, staged
    return err


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of ``pid`` so far, s."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def test_the_child_runner_kills_the_whole_group_on_an_exception(tmp_path):
    from furutagen.core.children import run

    marker = tmp_path / "pid"
    script = f"sleep 60 & echo $! > {marker}; wait"

    def expire(signum, frame):
        raise KeyboardInterrupt

    old = signal.signal(signal.SIGALRM, expire)
    signal.setitimer(signal.ITIMER_REAL, 1.0)
    start = time.monotonic()
    try:
        with pytest.raises(KeyboardInterrupt):
            run(["sh", "-c", script], timeout=120)
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)
    # a runner that does not end the group waits for the grandchild (it holds the pipes) and
    # finds it gone after its minute: the interrupt must end the run well before
    assert time.monotonic() - start < 30.0, "the runner waited for the grandchild instead of ending it"
    grandchild = int(marker.read_text())
    end = time.monotonic() + 5.0
    while _stat(grandchild) is not None and _stat(grandchild)[2] != "Z" and time.monotonic() < end:
        time.sleep(0.02)
    st = _stat(grandchild)
    assert st is None or st[2] == "Z", "the grandchild (make's compiler) outlived the interrupt"


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_trajopt_ends_on_a_signal_during_ipopt(tmp_path, signum):
    proc = start_cli(["control", "trajopt", "--preset", "qube2", "--u-max", "5", "--out", "tj", "--no-plots"],
                     tmp_path)
    wait_for(lambda: "optimising" in proc.stderr.readline(), "'optimising' line", proc)
    time.sleep(1.0)                        # inside IPOPT (it iterates for seconds)
    assert proc.poll() is None
    finish(proc, signum, tmp_path)
    assert not (tmp_path / "tj").exists()


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_python_nmpc_ends_on_a_signal(tmp_path, signum):
    proc = start_cli(["simulate", "--preset", "qube2", "--controller", "nmpc", "--engine", "scipy",
                      "--t-final", "60", "--out", "nm", "--no-plots"], tmp_path)
    # it prints nothing until the end: wait until it has computed for a while (imports and the
    # NMPC's set-up take about 3 CPU-s; the 60 s run about 15 more)
    wait_for(lambda: cpu_seconds(proc.pid) > 6.0, "6 CPU-s of work", proc)
    assert proc.poll() is None
    finish(proc, signum, tmp_path)


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_run_exits_by_the_signal_and_keeps_its_log(tmp_path, signum):
    proc = start_cli(["run", "--preset", "qube2", "--device", "sim", "--speed", "1", "--miss-limit", "100", "--controller", "lqr",
                      "--sim-x0", UPRIGHT, "--duration", "600", "--out", "r", "--no-plots"], tmp_path)
    wait_for(lambda: (tmp_path / "r" / "log.csv.partial").is_file()
             and len((tmp_path / "r" / "log.csv.partial").read_text().splitlines()) > 20, "logged samples", proc)
    finish(proc, signum, tmp_path)
    rows = (tmp_path / "r" / "log.csv").read_text().splitlines()
    assert len(rows) > 20 and rows[-1].split(",")[6] == "interrupted"
    assert signal.Signals(signum).name in rows[-1]


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_rig_exits_by_the_signal(tmp_path, signum):
    proc = start_cli(["rig", "--pty", "--preset", "qube2"], tmp_path)
    wait_for(lambda: proc.stdout.readline().startswith("/dev/"), "the rig's terminal", proc)
    finish(proc, signum, tmp_path)


def test_a_second_signal_soon_after_the_first_keeps_the_first_ones_exit(tmp_path):
    proc = start_cli(["run", "--preset", "qube2", "--device", "sim", "--speed", "1", "--miss-limit", "100", "--controller", "lqr",
                      "--sim-x0", UPRIGHT, "--duration", "600", "--out", "r"], tmp_path)
    wait_for(lambda: (tmp_path / "r" / "log.csv.partial").is_file()
             and len((tmp_path / "r" / "log.csv.partial").read_text().splitlines()) > 20, "logged samples", proc)
    proc.send_signal(signal.SIGINT)
    time.sleep(0.07)
    proc.send_signal(signal.SIGTERM)
    err = proc.communicate(timeout=BOUND)[1]
    assert proc.returncode in (130, 143), (proc.returncode, err)    # never death by the signal (-15)
    assert "Traceback" not in err, err
    assert (tmp_path / "r" / "log.csv").is_file()


def test_ctrl_c_while_python_imports_is_one_line_and_130(tmp_path):
    """SIGINT before click runs: the console entry point's first statement holds the handler. The
    signal is sent the moment the command line's import starts (an import hook), so it lands
    while Python imports, deterministically."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    code = (
        "import os, signal, sys\n"
        "class Hook:\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name == 'furutagen.cli':\n"
        "            os.kill(os.getpid(), signal.SIGINT)\n"
        "        return None\n"
        "sys.meta_path.insert(0, Hook())\n"
        "sys.argv = ['furutagen', '--version']\n"
        "from furutagen.console import main\n"
        "main()\n")
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=BOUND)
    assert proc.returncode == 130, proc
    assert "Traceback" not in proc.stderr and proc.stderr.count("Error:") == 1, proc.stderr
    assert "furutagen" not in proc.stdout          # it never ran the command


def test_the_package_import_loads_no_numpy():
    """The console script imports the package before its first statement: that must be quick."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.run([sys.executable, "-c", "import sys, furutagen.console; print('numpy' in sys.modules)"],
                          env=env, capture_output=True, text=True, timeout=BOUND)
    assert proc.stdout.strip() == "False", proc


def test_a_signal_after_identifys_fit_leaves_both_previous_outputs(tmp_path, monkeypatch):
    """--out and --figure are replaced together once both are made: an interrupt while the
    figure is drawn (after the fit) leaves the previous parameter file as it was."""
    from click.testing import CliRunner

    from furutagen.cli import main

    def cli(*args):
        return CliRunner().invoke(main, [str(a) for a in args])

    ex, out = tmp_path / "ex.csv", tmp_path / "r"
    assert cli("excite", "--preset", "qube2", "--amplitude", "1", "--duration", "3", "--out", ex).exit_code == 0
    assert cli("run", "--preset", "qube2", "--device", "sim", "--input", ex, "--out", out, "--no-plots",
               "--quiet").exit_code == 0
    params, figure = tmp_path / "p.toml", tmp_path / "f.png"
    first = cli("identify", "--preset", "qube2", "--data", out / "log.csv", "--free", "b1", "--out", params,
                "--figure", figure, "--quiet")
    assert first.exit_code == 0, first.output
    before = params.read_bytes(), figure.read_bytes()

    def interrupted_drawing(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr("furutagen.output.identify_plots.fit_png", interrupted_drawing)
    second = cli("identify", "--preset", "qube2", "--data", out / "log.csv", "--free", "b1,b0", "--out", params,
                 "--figure", figure, "--quiet")
    assert second.exit_code == 130, second.output
    assert (params.read_bytes(), figure.read_bytes()) == before


def test_an_interrupt_while_runs_figures_are_drawn_keeps_the_whole_log(tmp_path, monkeypatch):
    """Issue 34.3: a SIGINT while the finished run's files were written (the figures) left no
    log.csv. The log is on disk before the figures are drawn; the summary too."""
    from click.testing import CliRunner

    from furutagen.cli import main

    def interrupted_drawing(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr("furutagen.output.sim_files.render", interrupted_drawing)
    out = tmp_path / "r3"
    r = CliRunner().invoke(main, ["run", "--preset", "qube2", "--device", "sim", "--controller", "lqr",
                                  "--duration", "0.5", "--out", str(out), "--quiet"])
    assert r.exit_code == 130, r.output
    rows = (out / "log.csv").read_text().splitlines()
    assert len(rows) == 1 + 251                      # the header, every sample of 0.5 s at 500 Hz
    assert (out / "summary.json").is_file() and not (out / "log.csv.partial").exists()
