"""A command's figures drawn in worker processes, while the command still computes.

For a quick command (``simulate``, ``basin``) matplotlib is most of the wait: its import takes
about 0.4 s and each figure 0.05-0.25 s to draw and encode, one after another on one core.
`FigurePool` forks one process when the command starts; it imports matplotlib (and loads its
font) while the command computes, then waits. When the figures are asked for it forks one
more drawer per core, which inherits the imported matplotlib, and the figures are drawn side by
side; their PNG bytes come back to the command, which writes them with its other files.
`reproduce` submits its simulation's figures and collects them at its end, so they are drawn
while its later sections compute.

The pool is an optimisation only. Without ``fork`` (Windows, macOS), on one core, with
``FURUTAGEN_FIGURE_PROCESSES=1`` or when a worker fails, the figures are drawn in the
command's own process (where a drawing error has its real traceback), to the same bytes.

A figure is a `FigureJob`: the name of a drawing function of `furutagen.output.plots` or
`furutagen.output.control_plots` (a name, so that the command never imports matplotlib to
describe a figure), picklable arguments (arrays, numbers, strings) and the crop of `plots.png`.
"""
from __future__ import annotations

import os
import signal
import sys
from dataclasses import dataclass, field

#: The modules whose functions a `FigureJob` may name.
MODULES = ("furutagen.output.plots", "furutagen.output.control_plots")


@dataclass(frozen=True)
class FigureJob:
    """One figure file: ``draw`` is ``"module:function"`` (a module of `MODULES`; ``plots`` by
    default), called with ``args``/``kwargs``; ``weight`` its rough cost, to share the work."""

    name: str
    draw: str
    args: tuple = ()
    kwargs: dict = field(default_factory=dict)
    tight: bool = False
    weight: float = 1.0


def draw(job: FigureJob) -> bytes:
    """The PNG bytes of one figure, drawn in this process."""
    import importlib

    from furutagen.output import plots

    module, _, function = job.draw.rpartition(":")
    module = module or MODULES[0]
    if module not in MODULES:
        raise ValueError(f"a figure is drawn by a function of {', '.join(MODULES)}, not {module!r}")
    fig = getattr(importlib.import_module(module), function)(*job.args, **job.kwargs)
    return plots.png(fig, tight=job.tight)


def draw_all(jobs) -> dict[str, bytes]:
    """File name -> PNG bytes of ``jobs``, drawn here one after another."""
    return {job.name: draw(job) for job in jobs}


def processes() -> int:
    """How many processes draw: ``FURUTAGEN_FIGURE_PROCESSES`` or the usable cores (at most 4),
    1 where ``fork`` is missing or unsafe."""
    import multiprocessing

    if sys.platform != "linux" or "fork" not in multiprocessing.get_all_start_methods():
        return 1       # macOS: forking after system frameworks load is unsafe; Windows: no fork
    text = os.environ.get("FURUTAGEN_FIGURE_PROCESSES")
    if text is not None:
        try:
            return max(1, int(text))
        except ValueError:
            return 1
    return max(1, min(4, len(os.sched_getaffinity(0))))


#: Blocked in the command while it forks the drawer, unblocked in the drawer once it has its own
#: handlers (`_drawer_signals`): a signal in between would otherwise run the command's handler in
#: the new process, which raises, and the exception would unwind the forked copy of the command's
#: stack before multiprocessing's bootstrap has it (a clone of the command, running on).
_FORK_SIGNALS = {signal.SIGINT, signal.SIGTERM}


def _die_with(parent: int) -> None:
    """Have Linux SIGKILL this drawer when ``parent``, the process that forked it, ends
    (``prctl(PR_SET_PDEATHSIG)``): a command killed outright, or a first drawer stopped while its
    helpers still draw, leaves no drawer drawing on. If ``parent`` ended before the request took
    effect, this process is already an orphan and ends now."""
    import ctypes

    try:
        ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGKILL), 0, 0, 0)   # 1: PR_SET_PDEATHSIG
    except (OSError, AttributeError):   # no prctl: the pipes' EOF still ends an idle drawer
        return
    if os.getppid() != parent:
        os._exit(0)


def _drawer_signals():
    # the command answers SIGINT/SIGTERM and then stops this process; a drawer must neither
    # print a KeyboardInterrupt traceback nor run the command's SIGTERM handler
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, _FORK_SIGNALS)


def _draw_shared(jobs, counter) -> dict[str, bytes]:
    """Draw jobs off a shared list, heaviest first, until none is left: each drawer takes the
    next index from ``counter`` (a `multiprocessing.Value`), so none idles while another still
    has a queue (drawers forked later, with colder caches, simply take fewer)."""
    order = sorted(range(len(jobs)), key=lambda i: -jobs[i].weight)
    files = {}
    while True:
        with counter.get_lock():
            k = counter.value
            counter.value += 1
        if k >= len(order):
            return files
        job = jobs[order[k]]
        files[job.name] = draw(job)


def _reply(conn, work):
    """Send ("ok", work()) or ("error", why) down ``conn``."""
    try:
        reply = ("ok", work())
    except BaseException as exc:   # noqa: BLE001 - reported to the command, which redraws itself
        reply = ("error", f"{type(exc).__name__}: {exc}")
    try:
        conn.send(reply)
    except (OSError, EOFError):
        pass                          # the command has gone


def _helper(jobs, counter, conn, parent):
    _die_with(parent)
    _drawer_signals()
    _reply(conn, lambda: _draw_shared(jobs, counter))


def _import_drawing():
    """Import matplotlib and the drawing modules for a drawer, a process that only renders
    PNGs and exits, in about two thirds of the usual time:

    - matplotlib writes, as it defines each of its ~100 artist classes, the docstring of its
      ``set()`` (`matplotlib.artist.kwdoc`, an inspection of every property): about 0.11 s of
      its 0.37 s import. Nothing here reads a docstring, so `kwdoc` answers "" while the
      drawing modules are imported, and is put back after. It touches no drawing (the same
      bytes as the command's process, tested); were matplotlib to stop calling it, this would
      only stop saving time.
    - The cyclic garbage collector is off meanwhile, then everything imported is frozen:
      nothing of it is garbage, and a frozen object is never scanned again, so the drawers'
      own collections (figures are cycles of artists) look at their figures only. The import
      and the drawing each take about a tenth less.
    """
    import gc

    gc.disable()
    try:
        import matplotlib.artist as artist

        kwdoc, artist.kwdoc = artist.kwdoc, lambda _artist: ""
        try:
            import matplotlib.backends.backend_agg  # noqa: F401 - once here, not in every drawer
            import furutagen.output.control_plots  # noqa: F401
            import furutagen.output.plots  # noqa: F401
        finally:
            artist.kwdoc = kwdoc
    finally:
        gc.freeze()
        gc.enable()


def _warm_until(conn):
    """Import matplotlib, then draw throw-away figures of the common kind (title, ticks,
    legend, a curve) until the jobs arrive: every drawer forked from here starts with
    matplotlib's caches filled (fonts, glyphs, text layouts), and a cold figure costs about
    twice a warm one. The warm-up only fills time the drawer would wait anyway."""
    _import_drawing()
    import numpy as np

    from furutagen.output import plots

    t = np.linspace(0.0, 3.0, 301)
    for name in ("theta1", "dtheta1", "theta0"):
        if conn.poll():
            return
        plots.png(plots.state(t, np.sin(t), name, "warm-up", title="warm-up 0123456789"), tight=False)


def _first_drawer(conn, command_end, parts, parent):
    """The process forked at the start: warm up, wait for the jobs, fork ``parts - 1`` helpers
    that inherit them, draw with them off one shared list, send every file back."""
    import multiprocessing

    _die_with(parent)
    _drawer_signals()
    command_end.close()
    try:
        _warm_until(conn)
        jobs = conn.recv()
    except (EOFError, OSError, KeyboardInterrupt):
        return
    except BaseException as exc:   # noqa: BLE001
        conn.send(("error", f"{type(exc).__name__}: {exc}"))
        return
    ctx = multiprocessing.get_context("fork")
    counter = ctx.Value("i", 0)
    helpers = []
    for _ in range(min(parts, len(jobs)) - 1):
        receive, send = ctx.Pipe(duplex=False)
        p = ctx.Process(target=_helper, args=(jobs, counter, send, os.getpid()), name="furutagen-figures",
                        daemon=True)
        p.start()
        send.close()
        helpers.append((p, receive))

    def work():
        files = _draw_shared(jobs, counter)
        for p, receive in helpers:
            status, payload = receive.recv()
            if status != "ok":
                raise RuntimeError(payload)
            files.update(payload)
            p.join()
        return files

    _reply(conn, work)


class FigurePool:
    """Drawers of a command's figures (see the module). Use as a context manager, entered when
    the command starts and left when it ends, whatever the exit; one batch of figures, by
    `submit` then `collect` (or `render`, both at once)."""

    def __init__(self, enabled: bool = True, parts: int | None = None):
        import threading

        self.parts = processes() if parts is None else parts
        # a forked drawer sets its signal handlers, which Python allows on the main thread only
        self.enabled = enabled and self.parts > 1 and threading.current_thread() is threading.main_thread()
        self._proc = None
        self._conn = None
        self._jobs = []             # submitted, not yet collected
        self._sent = False          # the drawers have them
        self.note = None            # why the figures were drawn in the command's process, if they were

    def __enter__(self):
        if self.enabled:
            import multiprocessing

            ctx = multiprocessing.get_context("fork")
            self._conn, child = ctx.Pipe()
            self._proc = ctx.Process(target=_first_drawer, args=(child, self._conn, self.parts, os.getpid()),
                                     name="furutagen-figures")
            previous = signal.pthread_sigmask(signal.SIG_BLOCK, _FORK_SIGNALS)
            try:
                self._proc.start()
            except OSError as exc:       # no process to be had (a process limit): draw here
                self._proc = None
                self._conn.close()
                self.note = f"no drawer process could be started ({exc})"
            finally:
                signal.pthread_sigmask(signal.SIG_SETMASK, previous)   # a signal held meanwhile arrives now
            child.close()
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    def close(self, finished: bool = False):
        """Reap the drawer: ``finished`` (it has replied) lets it exit by itself for a moment;
        otherwise it is stopped at once (it may still be importing matplotlib)."""
        if self._proc is None:
            return
        proc, self._proc = self._proc, None
        self._conn.close()
        if finished:
            proc.join(timeout=2.0)
        if proc.is_alive():
            proc.kill()        # it holds nothing to clean up; SIGKILL cannot be caught on the way
        proc.join()

    def submit(self, jobs) -> None:
        """Hand ``jobs`` to the drawers, which start at once; `collect` has the files. The
        command computes its other files in between (the drawers need only the jobs)."""
        self._jobs = list(jobs)
        self._sent = False
        if self._proc is None or not self._jobs:
            return
        try:
            self._conn.send(self._jobs)
            self._sent = True
        except (EOFError, OSError) as exc:
            self.note = f"the drawing process was lost ({exc})"
        except Exception as exc:    # noqa: BLE001 - a job that does not pickle: drawn here
            self.note = f"the figures could not be sent ({type(exc).__name__}: {exc})"
        if not self._sent:
            self.close()

    def collect(self) -> dict[str, bytes]:
        """File name -> PNG bytes of every submitted job, in the jobs' order; drawn here if the
        drawers could not (`note` says why)."""
        jobs, self._jobs = self._jobs, []
        if not jobs:
            self.close()
            return {}
        if self._sent:
            self._sent = False
            status = None
            try:
                status, payload = self._conn.recv()
            except (EOFError, OSError) as exc:
                status, payload = "error", f"the drawing process was lost ({exc})"
            except Exception as exc:    # noqa: BLE001 - a reply that does not unpickle: drawn here
                status, payload = "error", f"the figures could not be received ({type(exc).__name__}: {exc})"
            finally:
                self.close(finished=status == "ok")
            if status == "ok":
                return {job.name: payload[job.name] for job in jobs}
            self.note = payload
        return draw_all(jobs)

    def render(self, jobs) -> dict[str, bytes]:
        """File name -> PNG bytes of every job, in the jobs' order (`submit`, then `collect`)."""
        self.submit(jobs)
        return self.collect()
