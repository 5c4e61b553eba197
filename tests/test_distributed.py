"""Sweeps, basins and Monte Carlo on Dask: real schedulers and workers on 127.0.0.1, bit for bit."""
import json
import os
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from click.testing import CliRunner

from furutagen.cli import main
from furutagen.core.errors import SolverError

distributed = pytest.importorskip("distributed")
pytestmark = [pytest.mark.needs_cc, pytest.mark.slow]

GRID = ["--grid", "theta1=0.1:3:24", "--grid", "m1=0.2,0.3", "--t-final", "2", "--points", "201"]


def run(args):
    r = CliRunner().invoke(main, args)
    assert r.exit_code == 0, r.output
    return r


def same(a, b):
    a, b = np.load(a), np.load(b)
    assert sorted(a.files) == sorted(b.files)
    for k in a.files:
        assert np.array_equal(a[k], b[k], equal_nan=a[k].dtype.kind == "f"), k


@pytest.fixture
def cluster(tmp_path):
    """A `dask scheduler` and two `dask worker` processes on 127.0.0.1, dashboards off."""
    dask = shutil.which("dask", path=os.path.dirname(sys.executable)) or shutil.which("dask")
    if dask is None:
        pytest.skip("the dask command is not installed")
    sched_file = tmp_path / "scheduler.json"
    env = {**os.environ, "DASK_DISTRIBUTED__WORKER__DAEMON": "False"}
    procs = [subprocess.Popen([dask, "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                               "--scheduler-file", str(sched_file)], stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL, env=env, start_new_session=True)]
    try:
        deadline = time.monotonic() + 60
        while not sched_file.exists() or not sched_file.read_text().strip():
            if time.monotonic() > deadline:
                pytest.fail("the dask scheduler did not start")
            time.sleep(0.2)
        time.sleep(0.3)
        address = json.loads(sched_file.read_text())["address"]
        workers = [subprocess.Popen([dask, "worker", address, "--host", "127.0.0.1", "--nthreads", "1",
                                     "--nworkers", "1", "--no-dashboard", "--death-timeout", "60"],
                                    stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env,
                                    start_new_session=True) for _ in range(2)]
        procs += workers
        with distributed.Client(address, timeout=30) as client:
            client.wait_for_workers(2, timeout=60)
        yield address, workers
    finally:
        for p in reversed(procs):
            try:
                os.killpg(p.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            p.wait(timeout=30)


def test_sweep_on_a_local_cluster_equals_threads(tmp_path):
    run(["sweep", *GRID, "--out", str(tmp_path / "threads.npz"), "--quiet"])
    run(["sweep", *GRID, "--out", str(tmp_path / "dask.npz"), "--scheduler", "local:2", "--chunk", "5",
         "--quiet"])
    same(tmp_path / "threads.npz", tmp_path / "dask.npz")


def test_sweep_against_a_scheduler_with_a_worker_killed(tmp_path, cluster):
    from furutagen.sim.batch import simulate_batch

    address, workers = cluster
    run(["sweep", *GRID, "--out", str(tmp_path / "threads.npz"), "--quiet"])
    run(["sweep", *GRID, "--out", str(tmp_path / "hand.npz"), "--scheduler", address, "--chunk", "4", "--quiet"])
    same(tmp_path / "threads.npz", tmp_path / "hand.npz")
    # kill one worker while chunks are running: Dask reruns its chunk elsewhere, nothing is lost
    x0 = np.column_stack([np.zeros(40), np.linspace(0.1, 3, 40), np.zeros(40), np.zeros(40)])
    killed = []

    def kill_once(j, a, b, part):
        if not killed:
            os.killpg(workers[0].pid, signal.SIGKILL)
            killed.append(j)

    ref = simulate_batch(x0, t_final=3.0, points=301, method="idas", chunk_runs=2)
    got = simulate_batch(x0, t_final=3.0, points=301, method="idas", chunk_runs=2, scheduler=address,
                         on_chunk=kill_once)
    assert killed and workers[0].wait(timeout=30) is not None
    assert np.array_equal(ref.x, got.x) and np.array_equal(ref.energy, got.energy)


def test_zarr_sweep_resumes_only_missing_chunks(tmp_path):
    from furutagen import cli as cli_module

    full = tmp_path / "full.zarr"
    run(["sweep", *GRID, "--out", str(full), "--chunk", "6", "--keep", "final", "--quiet"])
    part = tmp_path / "part.zarr"
    calls = []
    original = cli_module.__dict__  # the store writes through SweepStore.write: interrupt after 3 chunks
    from furutagen.scale import store as store_module

    real_write = store_module.SweepStore.write

    def interrupted(self, j, a, b, chunk):
        if len(calls) == 3:
            raise KeyboardInterrupt
        calls.append(j)
        real_write(self, j, a, b, chunk)

    store_module.SweepStore.write = interrupted
    try:
        r = CliRunner().invoke(main, ["sweep", *GRID, "--out", str(part), "--chunk", "6", "--keep", "final",
                                      "--quiet", "--jobs", "1"])
        assert r.exit_code != 0
    finally:
        store_module.SweepStore.write = real_write
    import zarr

    assert zarr.open_group(str(part), mode="r")["done"][:].sum() == 3
    computed = []
    store_module.SweepStore.write = lambda self, j, a, b, c: (computed.append(j), real_write(self, j, a, b, c))
    try:
        run(["sweep", *GRID, "--out", str(part), "--chunk", "6", "--keep", "final", "--resume", "--quiet"])
    finally:
        store_module.SweepStore.write = real_write
    assert sorted(computed) == [j for j in range(8) if j not in calls]
    a, b = zarr.open_group(str(full), mode="r"), zarr.open_group(str(part), mode="r")
    for name in ("x", "energy", "stats", "failed", "done"):
        assert np.array_equal(a[name][:], b[name][:], equal_nan=True), name
    other = CliRunner().invoke(main, ["sweep", "--grid", "theta1=0.1:3:10", "--out", str(part), "--chunk", "6",
                                      "--keep", "final", "--resume"])
    assert other.exit_code == 2 and "different sweep" in other.output
    again = CliRunner().invoke(main, ["sweep", *GRID, "--out", str(full), "--keep", "final"])
    assert again.exit_code == 2 and "--resume" in again.output
    del original


def test_failed_runs_are_recorded_not_fatal(tmp_path):
    out = tmp_path / "f.npz"
    r = CliRunner().invoke(main, ["sweep", "--grid", "m1=0.2,0.3", "--torque", "pulse:1e300:0.2", "--t-final",
                                  "0.5", "--points", "11", "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert "2 runs failed" in r.output
    d = np.load(out)
    assert d["failed"].all() and all("non-finite" in f or "failed" in f for f in d["failure"])


def test_lost_or_absent_scheduler_exits_1(tmp_path):
    r = CliRunner().invoke(main, ["sweep", *GRID, "--out", str(tmp_path / "x.npz"), "--scheduler",
                                  "tcp://127.0.0.1:9"])
    assert r.exit_code == 1 and "Dask scheduler" in r.output
    bad = CliRunner().invoke(main, ["sweep", *GRID, "--out", str(tmp_path / "x.npz"), "--scheduler", "udp://x"])
    assert bad.exit_code == 2


def test_montecarlo_and_basin_on_a_local_cluster_equal_threads(tmp_path):
    args = ["montecarlo", "--preset", "qube2", "--u-max", "5", "--vary", "m1=normal:0.024:0.004", "--runs", "60",
            "--t-final", "2", "--no-plots", "--quiet"]
    run([*args, "--out", str(tmp_path / "a")])
    run([*args, "--out", str(tmp_path / "b"), "--scheduler", "local:2", "--chunk", "7"])
    same(tmp_path / "a" / "runs.npz", tmp_path / "b" / "runs.npz")
    summary = json.loads((tmp_path / "a" / "montecarlo.json").read_text())
    assert summary["runs"] == 60 and 0 <= summary["ci95"][0] <= summary["success_rate"] <= summary["ci95"][1]
    basin = ["basin", "--preset", "qube2", "--u-max", "5", "--grid", "9", "--t-final", "1", "--no-plots", "--quiet"]
    run([*basin, "--out", str(tmp_path / "c")])
    run([*basin, "--out", str(tmp_path / "d"), "--scheduler", "local:2", "--chunk", "10"])
    assert (json.loads((tmp_path / "c" / "basin.json").read_text())["captured"]
            == json.loads((tmp_path / "d" / "basin.json").read_text())["captured"])


def test_scheduler_errors_are_solver_errors():
    from furutagen.core.executor import run_tasks

    with pytest.raises(SolverError, match="cannot reach"):
        run_tasks(abs, [1], scheduler="tcp://127.0.0.1:9", timeout=2)
