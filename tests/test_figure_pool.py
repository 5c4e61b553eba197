"""The figures' drawer processes (furutagen.output.figure_pool, issue 27.4): the same bytes as
drawing in the command's process, errors that surface with their real traceback, and no process
left behind on any exit path (rendered, never asked, a lost drawer, an interrupt)."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from conftest import interrupt_inside_the_solver

from furutagen.cli import main
from furutagen.output import figure_pool
from furutagen.output.figure_pool import FigureJob, FigurePool

pytestmark = pytest.mark.skipif(sys.platform != "linux", reason="the drawer processes fork (Linux only)")


def _jobs():
    t = np.linspace(0.0, 2.0, 401)
    return [FigureJob("theta1.png", "state", (t, np.cos(3 * t), "theta1", "a run"), dict(title="Pendulum angle")),
            FigureJob("dtheta0.png", "state", (t, np.sin(t), "dtheta0", "a run")),
            FigureJob("input.png", "motor_input", (t, np.sign(np.sin(5 * t)), 0.01 * np.sin(5 * t)), weight=2.0),
            FigureJob("poses.png", "poses", (np.linspace(0, 2, 6), np.zeros((6, 4)), 0.085, 0.129), weight=1.5)]


def _children(pid: int) -> set[int]:
    """The live (not zombie) processes whose parent is ``pid``."""
    found = set()
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
            except OSError:
                continue
            fields = stat.rsplit(")", 1)[1].split()
            if int(fields[1]) == pid and fields[0] != "Z":
                found.add(int(entry.name))
    return found


@pytest.fixture
def no_new_children():
    """After the test, no process of this one that was not there before it (other tests' Dask
    clusters leave multiprocessing's resource tracker behind: that one is not ours)."""
    before = _children(os.getpid())
    yield
    assert _children(os.getpid()) <= before


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def test_the_pool_draws_the_same_bytes_as_this_process(no_new_children):
    jobs = _jobs()
    with FigurePool(parts=2) as pool:
        assert pool.enabled
        drawn = pool.render(jobs)
    assert pool.note is None
    here = figure_pool.draw_all(jobs)
    assert list(drawn) == [j.name for j in jobs]           # in the jobs' order
    assert drawn == here
    assert all(v.startswith(b"\x89PNG") for v in drawn.values())


def test_one_process_draws_here_without_forking(no_new_children):
    with FigurePool(parts=1) as pool:
        assert not pool.enabled and pool._proc is None
        drawn = pool.render(_jobs()[:1])
    assert list(drawn) == ["theta1.png"]


def test_a_drawing_error_is_raised_here_with_its_own_type(no_new_children):
    """A figure that fails in a drawer is drawn again here, where it raises for real."""
    bad = FigureJob("bad.png", "state", (np.zeros(3),))       # missing arguments
    with FigurePool(parts=2) as pool, pytest.raises(TypeError):
        pool.render([_jobs()[0], bad])
    assert "TypeError" in pool.note


def test_a_job_that_does_not_pickle_is_drawn_here(no_new_children):
    """An argument the drawers cannot receive (an object of a local class here; a CasADi Function
    in real life) costs the parallel drawing, not the figures."""
    class Local(np.ndarray):
        pass

    t = np.linspace(0.0, 1.0, 11)
    jobs = [FigureJob("theta1.png", "state", (t, t, "theta1", "a run"), {"title": "T"}),
            FigureJob("theta0.png", "state", (t.view(Local), t, "theta0", "b"), {"title": "T"})]
    with FigurePool(parts=2) as pool:
        drawn = pool.render(jobs)
    assert "could not be sent" in pool.note
    assert drawn == figure_pool.draw_all(jobs)


def test_no_process_to_be_had_draws_here(monkeypatch, no_new_children):
    """fork failing (a process limit, EAGAIN) costs the parallel drawing, not the command."""
    def refuse():
        raise BlockingIOError(11, "Resource temporarily unavailable")

    monkeypatch.setattr(os, "fork", refuse)
    jobs = _jobs()[:2]
    with FigurePool(parts=2) as pool:
        drawn = pool.render(jobs)
    assert "no drawer process" in pool.note
    monkeypatch.undo()
    assert drawn == figure_pool.draw_all(jobs)


def test_only_furutagen_figure_modules_can_be_named():
    with pytest.raises(ValueError, match="furutagen.output.plots"):
        figure_pool.draw(FigureJob("x.png", "os:getcwd"))


def test_a_lost_drawer_falls_back_to_this_process(no_new_children):
    jobs = _jobs()[:2]
    with FigurePool(parts=2) as pool:
        os.kill(pool._proc.pid, signal.SIGKILL)
        pool._proc.join()
        drawn = pool.render(jobs)
    assert "lost" in pool.note
    assert drawn == figure_pool.draw_all(jobs)


def test_a_reply_that_cannot_be_read_falls_back_to_this_process(no_new_children):
    """`submit` then `collect`, the command's files made in between; a reply that does not
    unpickle costs the parallel drawing, not the figures."""
    import pickle

    class Garbled:
        def __init__(self, conn):
            self.conn = conn

        def recv(self):
            self.conn.recv()
            raise pickle.UnpicklingError("truncated")

        def __getattr__(self, name):
            return getattr(self.conn, name)

    jobs = _jobs()[:2]
    with FigurePool(parts=2) as pool:
        pool.submit(jobs)
        pool._conn = Garbled(pool._conn)
        drawn = pool.collect()
    assert "could not be received (UnpicklingError: truncated)" in pool.note
    assert drawn == figure_pool.draw_all(jobs)


def test_leaving_without_figures_stops_the_drawer_at_once(no_new_children):
    """An error before the figures: the drawer (maybe still importing matplotlib) is stopped and
    reaped when the command leaves."""
    with FigurePool(parts=2) as pool:
        proc = pool._proc
        assert _alive(proc.pid)
    assert proc.exitcode is not None          # reaped by close(), not left to the interpreter
    assert not _alive(proc.pid)


def test_simulate_writes_the_same_figures_with_and_without_the_pool(tmp_path, monkeypatch, no_new_children):
    args = ["simulate", "--preset", "qube2", "--controller", "lqr", "--x0", "0,0.1,0,0", "--t-final", "0.5",
            "--quiet"]
    out = {}
    for n in ("1", "2"):
        monkeypatch.setenv("FURUTAGEN_FIGURE_PROCESSES", n)
        res = CliRunner().invoke(main, [*args, "--out", str(tmp_path / n)])
        assert res.exit_code == 0, res.output
        out[n] = {p.name: p.read_bytes() for p in (tmp_path / n).iterdir() if p.suffix == ".png"}
    assert set(out["1"]) == {"control.png", "theta0.png", "theta1.png", "dtheta0.png",
                             "dtheta1.png", "poses.png"}
    assert out["1"] == out["2"]


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_an_interrupted_simulate_leaves_no_drawer(tmp_path, signum):
    """The drawer is forked when the command starts; an interrupt during the run stops it too."""
    drawers = set()

    def record(proc):
        drawers.update(_children(proc.pid))

    code, rest = interrupt_inside_the_solver(["simulate", "--engine", "idas", "--t-final", "5000", "--out",
                                              tmp_path / "run"], tmp_path, signum, record,
                                             FURUTAGEN_FIGURE_PROCESSES="2")
    assert drawers, "no drawer process was started"
    assert code == 128 + signum, rest
    assert [x for x in rest.splitlines() if x.strip()] == [f"Error: interrupted by {signal.Signals(signum).name}"]
    deadline = time.time() + 10
    while any(_alive(p) for p in drawers) and time.time() < deadline:
        time.sleep(0.05)
    assert not any(_alive(p) for p in drawers)
    assert not (tmp_path / "run").exists()


def test_no_signal_reaches_a_drawer_before_its_own_handlers(tmp_path):
    """A command that raises on SIGTERM (the CLI does) starts and at once leaves a pool, many
    times: the drawer, killed right after the fork, must never run the command's handler (whose
    exception would unwind the forked copy of the command's stack: a clone running on)."""
    import subprocess

    script = tmp_path / "cycle.py"
    script.write_text(
        "import os, signal, sys\n"
        "from furutagen.output.figure_pool import FigurePool\n"
        "class Terminated(BaseException): pass\n"
        "def handler(signum, frame): raise Terminated()\n"
        "signal.signal(signal.SIGTERM, handler)\n"
        "for i in range(int(sys.argv[1])):\n"
        "    FigurePool(parts=2).__enter__().close()\n"
        "print('end', os.getpid(), flush=True)\n")
    root = Path(__file__).resolve().parents[1]
    proc = subprocess.run([sys.executable, str(script), "150"], capture_output=True, text=True, timeout=300,
                          env=dict(os.environ, PYTHONPATH=str(root)))
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.count("end") == 1, proc.stdout          # one process ended the loop: no clone
    assert "Terminated" not in proc.stderr, proc.stderr[-2000:]


def test_a_drawers_import_puts_matplotlib_back_as_it_was():
    """`_import_drawing` (run in a fresh process: it freezes that process's objects) skips the
    artists' ``set()`` docstrings while it imports, then puts `matplotlib.artist.kwdoc` back and
    the collector on; the figures it draws are the bytes of the command's process (above)."""
    code = ("import gc, furutagen.output.figure_pool as fp\n"
            "fp._import_drawing()\n"
            "import matplotlib.artist as a, matplotlib.lines as l\n"
            "print(a.kwdoc.__name__, gc.isenabled(), gc.get_freeze_count() > 0,\n"
            "      'markevery' in a.kwdoc(l.Line2D), 'markevery' in (l.Line2D.set.__doc__ or 'markevery'))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    # kwdoc is matplotlib's again and works; the docstring written during the import was skipped
    assert out == ["kwdoc", "True", "True", "True", "False"]


def test_reproduce_draws_its_first_batch_in_the_pool_and_adds_it_when_finished(tmp_path, no_new_children):
    """`report.Context.draw_later`: the first batch goes to the pool (drawn while later sections
    compute), a second is drawn here; `finish` adds both below their folders, the bytes of this
    process."""
    from furutagen.core.files import OutputFolder
    from furutagen.output.report import Context

    first, second = _jobs()[:2], _jobs()[2:3]
    with FigurePool(parts=2) as pool, OutputFolder(tmp_path / "res") as tx:
        ctx = Context(tx.staging, tx, None, lambda msg: None, pool)
        ctx.draw_later(first, under="simulation")
        assert pool._sent                      # the drawers have the first batch already
        ctx.draw_later(second, under="other")
        ctx.finish()
    assert pool.note is None
    for under, jobs in (("simulation", first), ("other", second)):
        for name, data in figure_pool.draw_all(jobs).items():
            assert (tmp_path / "res" / under / name).read_bytes() == data


def test_a_helper_dies_with_the_drawer_that_forked_it(no_new_children):
    """A first drawer stopped (SIGKILL) while its helper still draws: the helper ends at once
    (PR_SET_PDEATHSIG), instead of drawing its share for nobody."""
    t = np.linspace(0.0, 3.0, 1501)
    jobs = [FigureJob(f"f{i}.png", "state", (t, np.sin(t * (i + 1)), "theta1", "run"), {"title": "T"})
            for i in range(150)]                  # about 5 s of drawing each: they would draw on
    with FigurePool(parts=2) as pool:
        pool.submit(jobs)
        first = pool._proc.pid
        deadline = time.monotonic() + 30
        helpers = []
        while not helpers and time.monotonic() < deadline:     # the helper forks once the jobs arrive
            time.sleep(0.05)
            helpers = [int(p) for p in Path(f"/proc/{first}/task/{first}/children").read_text().split()]
        assert helpers
        os.kill(first, signal.SIGKILL)
        deadline = time.monotonic() + 2
        while any(_alive(p) for p in helpers) and time.monotonic() < deadline:
            time.sleep(0.05)
        alive = [p for p in helpers if _alive(p)]
        for p in alive:     # without the fix it would block for ever on a pipe nobody reads
            os.kill(p, signal.SIGKILL)
        assert not alive
        pool._proc.join()
