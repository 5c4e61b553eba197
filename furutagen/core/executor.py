"""Running deterministic chunks of work on threads or on a Dask cluster, merged in order.

A job (sweep, basin, Monte Carlo) splits its runs into chunks ``[start, stop)`` and describes
each as a small picklable task; ``fn(task)`` computes one chunk from the task alone (the
generated C library is built or loaded from the content-hash cache by whoever runs it, a thread
here or a Dask worker on another machine). Because every chunk is computed by the same code
from the same inputs and the results are put back by chunk index, the merged result does not
depend on where or in which order the chunks ran: a distributed run equals the threaded one bit
for bit (on workers with the same furutagen and compiler).

Schedulers: ``None`` — threads in this process (ctypes releases the GIL); ``"local"`` or
``"local:N"`` — a ``distributed.LocalCluster`` of N worker processes on 127.0.0.1 (dashboard
off); ``"tcp://HOST:PORT"`` — an existing scheduler. Dask retries a chunk whose worker died
(``retries``); a lost scheduler is a `SolverError` (exit 1) with the reason.
"""
from __future__ import annotations

import math
import os
import time
from concurrent.futures import ThreadPoolExecutor
from typing import Callable, Iterable

from furutagen.core.errors import InputError, SolverError, os_reason


def plan_chunks(runs: int, cost_per_run: float, chunk: int | None = None, target_s: float = 0.5) -> list:
    """``[start, stop)`` ranges: about ``target_s`` seconds of work each (``cost_per_run`` s),
    or ``chunk`` runs each when given."""
    if runs < 1:
        raise InputError("nothing to run: zero runs")
    if chunk is None:
        chunk = int(min(max(1, target_s / max(cost_per_run, 1e-9)), 100_000))
    if isinstance(chunk, bool) or not isinstance(chunk, int) or chunk < 1:
        raise InputError(f"--chunk must be an integer >= 1, got {chunk!r}")
    return [(a, min(a + chunk, runs)) for a in range(0, runs, chunk)]


def parse_scheduler(text: str | None):
    """``None`` | ``("local", N)`` | ``("address", "tcp://...")``."""
    if text is None:
        return None
    if text == "local" or text.startswith("local:"):
        n = text.partition(":")[2]
        try:
            workers = int(n) if n else (os.cpu_count() or 1)
        except ValueError:
            raise InputError(f"--scheduler local:N needs an integer N, got {text!r}") from None
        if not 1 <= workers <= 256:
            raise InputError(f"--scheduler local:N needs 1 <= N <= 256, got {workers}")
        return ("local", workers)
    if text.startswith(("tcp://", "tls://")):
        from urllib.parse import urlsplit

        parts = urlsplit(text)
        try:
            port = parts.port
        except ValueError:          # not a number, or beyond 65535
            port = None
        if not parts.hostname or port is None or port < 1 or parts.path not in ("", "/"):
            raise InputError(f"--scheduler {text!r}: expected tcp://HOST:PORT with PORT in 1-65535")
        return ("address", text)
    if text.startswith("inproc://") and len(text) > 9:
        return ("address", text)
    raise InputError(f"--scheduler expects tcp://HOST:PORT or local[:N], got {text!r}")


def run_tasks(fn: Callable, tasks: list, scheduler=None, jobs: int | None = None,
              progress: Callable[[int, int], None] | None = None, retries: int = 3,
              done: Iterable[int] = (), on_result: Callable[[int, object], None] | None = None,
              timeout: float = 10.0) -> list:
    """Run ``fn(task)`` for each task; return the results in task order.

    ``done`` are indices already computed (a resumed run): they are skipped and their slot is
    None. ``on_result(i, result)`` is called as each chunk arrives (to stream it to a store).
    """
    todo = [i for i in range(len(tasks)) if i not in set(done)]
    results: list = [None] * len(tasks)
    finished = len(tasks) - len(todo)

    def arrived(i, res):
        nonlocal finished
        results[i] = res
        finished += 1
        if on_result is not None:
            on_result(i, res)
        if progress is not None:
            progress(finished, len(tasks))

    sched = parse_scheduler(scheduler) if isinstance(scheduler, (str, type(None))) else scheduler
    if sched is None:
        jobs = (os.cpu_count() or 1) if jobs is None else int(jobs)
        if jobs < 1:
            raise InputError(f"--jobs must be >= 1, got {jobs}")
        if jobs == 1:
            for i in todo:
                arrived(i, fn(tasks[i]))
        else:
            pool = ThreadPoolExecutor(max_workers=jobs)
            try:
                for i, res in zip(todo, pool.map(lambda k: fn(tasks[k]), todo)):
                    arrived(i, res)
            except BaseException:
                # an interrupt (SIGINT, SIGTERM) or a failed chunk: the chunks not yet started are
                # dropped, only the running ones finish (map's iterator cancels them too when it
                # is dropped, but that is a side effect of when the frame lets go of it)
                pool.shutdown(wait=True, cancel_futures=True)
                raise
            pool.shutdown(wait=True)
        return results
    return _run_dask(fn, tasks, todo, sched, retries, arrived, timeout, results)


def _run_dask(fn, tasks, todo, sched, retries, arrived, timeout, results):
    try:
        from distributed import Client, LocalCluster, as_completed
    except ImportError:
        raise InputError("--scheduler needs the distributed extra: pip install 'furutagen[distributed]'") from None
    cluster = None
    try:
        if sched[0] == "local":
            cluster = LocalCluster(n_workers=sched[1], threads_per_worker=1, processes=True,
                                   host="127.0.0.1", dashboard_address=None, silence_logs=40)
            client = Client(cluster, timeout=timeout)
        else:
            _check_scheduler(sched[1], timeout)
            client = Client(sched[1], timeout=timeout)
    except (OSError, TimeoutError) as exc:
        if cluster is not None:
            cluster.close()
        raise SolverError(f"cannot reach the Dask scheduler {sched[1]}: {os_reason(exc)}") from None
    try:
        futures = {client.submit(fn, tasks[i], retries=retries, pure=False): i for i in todo}
        for fut in as_completed(futures):
            try:
                res = fut.result()
            except (OSError, TimeoutError) as exc:
                raise SolverError(f"lost the Dask scheduler: {os_reason(exc)}") from None
            arrived(futures[fut], res)
        return results
    except KeyboardInterrupt:
        raise
    except Exception as exc:            # distributed's own errors (e.g. KilledWorker after retries)
        if isinstance(exc, (InputError, SolverError)):
            raise
        raise SolverError(f"the distributed run failed: {type(exc).__name__}: {exc}") from None
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def _check_scheduler(address: str, timeout: float) -> None:
    """Connect to ``address`` and exchange distributed's handshake within ``timeout`` s.

    ``distributed.Client`` bounds the TCP connect but not the handshake that follows it: a port
    where something else listens (a web server) made it wait forever, and a service that answers
    with other bytes made it read them as a frame length (a MemoryError for exabytes). This
    probe bounds both and says what it found; a `SolverError` (exit 1) either way."""
    import asyncio

    from distributed.comm import connect

    async def handshake():
        # connect() gives up on the TCP connect itself after `timeout` (an OSError saying so);
        # the outer bound, a little later, catches a handshake that never comes
        comm = await asyncio.wait_for(connect(address, timeout=timeout), 1.5 * timeout + 1.0)
        await comm.close()

    try:
        asyncio.run(handshake())
    except TimeoutError:
        raise SolverError(f"cannot reach the Dask scheduler {address}: something listens there but sent "
                          f"no Dask handshake within {1.5 * timeout + 1.0:g} s") from None
    except OSError as exc:
        raise SolverError(f"cannot reach the Dask scheduler {address}: {os_reason(exc)}") from None
    except Exception as exc:        # garbage for a handshake: MemoryError, msgpack's errors, ...
        raise SolverError(f"{address} is not a Dask scheduler: its reply is not distributed's "
                          f"handshake ({type(exc).__name__})") from None


def throughput_note(runs: int, wall: float) -> str:
    rate = runs / wall if wall > 0 else math.inf
    return f"{runs} runs in {wall:.2f} s ({rate:.0f} runs/s)"


class Progress:
    """A one-line progress bar on a terminal: runs done, runs/s, ETA."""

    def __init__(self, total_runs: int, show: bool, echo):
        self.total, self.show, self.echo, self.start = total_runs, show, echo, time.perf_counter()

    def __call__(self, chunks_done: int, chunks_total: int) -> None:
        if not self.show:
            return
        frac = chunks_done / chunks_total
        runs = int(self.total * frac)
        wall = time.perf_counter() - self.start
        rate = runs / wall if wall > 0 else 0.0
        eta = (self.total - runs) / rate if rate > 0 else math.inf
        self.echo(f"\r  {runs}/{self.total} runs, {rate:.0f} runs/s, ETA {eta:.0f} s   ",
                  nl=chunks_done == chunks_total)
