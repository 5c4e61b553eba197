"""Round-4 reliability reproducers (issues 34.6-7, 42.1, 42.4-5, 43.1-2, 43.4-5): budgets before
the work, inputs that used to be internal errors or hangs, damaged stores, the Gym and FMU limits,
input files on every path, cache records and messages. Each test is an audit reproducer; each
failed (a hang, an internal error, a wrong result, an allocation) before its fix."""
from __future__ import annotations

import json
import os
import re
import resource
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from conftest import one_error
from furutagen.cli import main

ROOT = Path(__file__).resolve().parent.parent
QUBE_LOG = ROOT / "examples" / "qube2-log.csv"


def invoke(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


# --- 34.6 / 42.4: budgets counted before the work, --force past them -----------------------------

@pytest.mark.parametrize("args, fragments", [
    (["check", "--samples", "100000"], ["1e+05 random states", "--samples", "--force"]),
    (["basin", "--grid", "1_000", "--no-plots"], ["control intervals", "--grid", "--force"]),
    (["excite", "--rate", "1e6", "--amplitude", "0.1"], ["8e+06 samples", "--rate", "--force"]),
    (["phase", "--trajectories", "2000", "--t-final", "100"], ["trajectory points", "--trajectories", "--force"]),
    (["phase", "--trajectories", "1000000", "--t-final", "0.05"], ["trajectory points", "at least 1000 a trajectory"]),
], ids=["check", "basin", "excite", "phase", "phase-short"])
def test_a_command_over_its_budget_is_refused_before_the_work(tmp_path, args, fragments):
    """Each used to run for minutes (or fill memory): now exit 2 at once with the estimate."""
    out = tmp_path / ("e.csv" if args[0] == "excite" else "out")
    extra = ["--out", out] if args[0] in ("basin", "excite", "phase") else []
    one_error(invoke(*args, *extra), 2, *fragments)
    assert not out.exists()


def test_force_runs_past_a_budget(tmp_path, monkeypatch):
    from furutagen.core.errors import InputError
    from furutagen.sim import budget

    monkeypatch.setattr(budget, "CHECK_SAMPLES", 3)
    one_error(invoke("check", "--samples", "4"), 2, "more than the budget of 3 random states")
    r = invoke("check", "--samples", "4", "--force")
    assert r.exit_code == 0, r.output
    with pytest.raises(InputError, match="lower --x"):
        budget.check_work("w", 11, 10, "units", "--x")
    budget.check_work("w", 11, 10, "units", "--x", force=True)     # no refusal
    budget.check_work("w", 10, 10, "units", "--x")                 # at the budget: accepted


@pytest.mark.needs_cc
def test_a_sweep_of_many_idas_runs_is_refused_by_its_cpu_estimate(tmp_path):
    """10^5 IDAS runs of 0.5 s were within the old step budget (10^9 steps, right for rk4 only)
    and took 148 CPU-s, most of it the runs' setup: the estimate now counts a step and a run at
    the method's cost."""
    from furutagen.sim import budget

    out = tmp_path / "s.zarr"
    r = invoke("sweep", "--grid", "theta1=0:1:100000", "--t-final", "0.5", "--method", "idas", "--points", "5",
               "--keep", "final", "--out", out)
    one_error(r, 2, "CPU-s, more than the budget of 60 CPU-s", "idas took", "--grid", "--force")
    assert not out.exists()
    # the same runs on rk4 cost a 27th as much a step: estimated within the budget
    cpu = 10**5 * (0.5 / 1e-3 * budget.SWEEP_STEP_S["rk4"] + budget.SWEEP_RUN_S["rk4"])
    assert cpu < budget.SWEEP_CPU_S


@pytest.mark.needs_cc
def test_sweep_points_are_refused_before_any_allocation(tmp_path):
    """``sweep --points 2147483648`` allocated 16 GiB first: under a 3 GiB address-space limit it
    now refuses with exit 2 (before, numpy's MemoryError: 'out of memory', exit 1)."""
    limit = 3 * 2**30

    def cap():
        resource.setrlimit(resource.RLIMIT_AS, (limit, limit))

    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.run([sys.executable, "-m", "furutagen.cli", "sweep", "--grid", "theta1=3:3.2:2",
                           "--points", "2147483648", "--out", str(tmp_path / "s.npz")], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=120, preexec_fn=cap)
    assert proc.returncode == 2, proc.stderr
    assert "--points" in proc.stderr and "Traceback" not in proc.stderr
    assert not (tmp_path / "s.npz").exists()


@pytest.mark.needs_cc
@pytest.mark.parametrize("extra, fragment", [
    (["--t-final", "1e5"], "every run would fail"),
    (["--t-final", "1e5", "--method", "rk4"], "t-final / dt"),
    (["--grid", "dtheta0=0:1:1000", "--grid", "dtheta1=0:1:1000", "--keep", "final"], "--force"),
], ids=["adaptive", "rk4", "many-runs"])
def test_sweep_work_is_counted_before_the_runs(tmp_path, extra, fragment):
    one_error(invoke("sweep", "--grid", "theta1=3:3.2:2", *extra, "--out", tmp_path / "s.npz"), 2, fragment)
    assert not (tmp_path / "s.npz").exists()


def test_scipy_radau_long_run_is_refused_by_its_python_work(tmp_path):
    """34 CPU-s per simulated 5 s: the 80 s run went past 15 minutes; now refused after its probe."""
    one_error(invoke("simulate", "--engine", "scipy", "--method", "Radau", "--t-final", "80", "--no-plots",
                     "--out", tmp_path / "o"), 2, "Python-level solver calls", "--force")


def test_a_python_engine_closed_loop_is_counted_before_it_runs(tmp_path):
    """Found by bench/fuzz_round4.py: 80 s of LQR on pinocchio ran past the harness's 60 s."""
    one_error(invoke("simulate", "--engine", "pinocchio", "--t-final", "80", "--controller", "lqr", "--preset", "qube2",
                     "--no-plots", "--quiet", "--out", tmp_path / "o"), 2, "40000 sample intervals", "--force")


@pytest.mark.parametrize("engine", ["idas", "c", "scipy"])
def test_a_fast_start_is_probed_and_refused_within_seconds(tmp_path, engine):
    """``--x0 1e6,1e6,1e6,1e6 --t-final 0.5`` integrated for minutes (idas) before giving up."""
    if engine == "c" and shutil.which("gcc") is None:
        pytest.skip("gcc is not installed")
    one_error(invoke("simulate", "--x0", "1e6,1e6,1e6,1e6", "--t-final", "0.5", "--engine", engine,
                     "--no-plots", "--quiet", "--out", tmp_path / "o"), 2, "over the first 0.005 s")


def test_a_very_long_input_file_is_refused_by_its_segments(tmp_path):
    path = tmp_path / "v.csv"
    path.write_text("t,V\n" + "".join(f"{i * 1e-3!r},{0.1 if i % 2 else -0.1}\n" for i in range(200_002)))
    one_error(invoke("simulate", "--preset", "qube2", "--voltage", f"csv:{path}", "--no-plots", "--quiet",
                     "--out", tmp_path / "o"), 2, "input segments", "--force")


@pytest.mark.needs_cc
@pytest.mark.needs_sundials
def test_generated_furuta_sim_refuses_a_fast_start_within_seconds(tmp_path):
    """The committed generated/ program: it integrated --x0 1e6,1e6,1e6,1e6 for minutes."""
    shutil.copytree(ROOT / "generated", tmp_path / "gen")
    proc = subprocess.run(["make", "-s", "-C", str(tmp_path / "gen"), "furuta_sim"], capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stderr
    run = subprocess.run([str(tmp_path / "gen" / "furuta_sim"), "--x0", "1e6,1e6,1e6,1e6", "--t-final", "0.5"],
                         capture_output=True, text=True, timeout=60)
    assert run.returncode == 2 and "more than 100001 steps over the first 0.005 s" in run.stderr, run.stderr
    ok = subprocess.run([str(tmp_path / "gen" / "furuta_sim"), "--t-final", "1", "--points", "3"],
                        capture_output=True, text=True, timeout=60)
    assert ok.returncode == 0 and len(ok.stdout.splitlines()) == 4, ok.stderr


# --- 34.7: inputs that were internal errors --------------------------------------------------------

def test_arm_mass_1e300_in_params_is_one_error(tmp_path):
    path = tmp_path / "big.toml"
    path.write_text("[arm]\nmass = 1e300\nlength = 0.2\n")
    one_error(invoke("urdf", "--params", path, "--out", tmp_path / "u.urdf"), 2, "physical range")


def _prototype_urdf(tmp_path):
    r = invoke("urdf", "--out", tmp_path / "good.urdf")
    assert r.exit_code == 0, r.output
    return (tmp_path / "good.urdf").read_text()


def test_a_1e308_urdf_mass_is_one_error(tmp_path):
    text = re.sub(r'<mass value="[^"]*"', '<mass value="1e308"', _prototype_urdf(tmp_path), count=1)
    (tmp_path / "big.urdf").write_text(text)
    one_error(invoke("control", "lqr", "--urdf", tmp_path / "big.urdf"), 2, "mass 1e+308 kg", "physical range")


@pytest.mark.parametrize("kind", ["visual", "collision"])
def test_a_nan_visual_origin_is_refused_before_urdfdom_reads_it(tmp_path, kind):
    """It passed with urdfdom printing 'Error: Unable to parse component [nan]' on success."""
    text = _prototype_urdf(tmp_path)
    if kind == "collision":
        text = text.replace("<visual>", '<collision><origin xyz="0 0 0"/><geometry><box size="1 1 1"/></geometry>'
                                        "</collision><visual>", 1)
    text = re.sub(rf'(<{kind}>\s*<origin xyz=")[^"]*"', r'\1nan 0 0"', text, count=1)
    assert "nan 0 0" in text
    (tmp_path / "nan.urdf").write_text(text)
    r = invoke("check", "--urdf", tmp_path / "nan.urdf", "--samples", "2")
    one_error(r, 2, f"{kind} origin xyz must be 3 finite numbers")
    assert "urdfdom" not in r.output and "Unable to parse" not in r.output


@pytest.mark.parametrize("column", [1, 2, 3])
def test_identify_a_1e308_cell_is_one_error(tmp_path, column):
    rows = QUBE_LOG.read_text().splitlines()
    cells = rows[49].split(",")
    cells[column] = "1e308"
    rows[49] = ",".join(cells)
    (tmp_path / "log.csv").write_text("\n".join(rows) + "\n")
    one_error(invoke("identify", "--preset", "qube2", "--data", tmp_path / "log.csv", "--free", "b1",
                     "--out", tmp_path / "fit"), 2, "line 50", "1e+308")


@pytest.mark.needs_cc
def test_firmware_u_max_below_single_precision_is_one_error(tmp_path):
    """5e-324 failed the build with the compiler's 'floating constant truncated to zero'."""
    r = invoke("firmware", "--target", "host", "--u-max", "5e-324", "--out", tmp_path / "fw")
    one_error(r, 2, "u_max = 5e-324", "single precision")
    assert "cc1" not in r.output and not (tmp_path / "fw").exists()


# --- 42.1 / 34.7: a damaged store on --resume ----------------------------------------------------

SWEEP = ["sweep", "--grid", "theta1=0.1:3:24", "--t-final", "1", "--points", "11", "--chunk", "6",
         "--keep", "final", "--quiet"]


@pytest.fixture
def full_store(tmp_path):
    pytest.importorskip("zarr")
    if shutil.which("gcc") is None:
        pytest.skip("gcc is not installed")
    r = invoke(*SWEEP, "--out", tmp_path / "full.zarr")
    assert r.exit_code == 0, r.output
    return tmp_path / "full.zarr"


def _same_store(a, b):
    import zarr

    a, b = zarr.open_group(str(a), mode="r"), zarr.open_group(str(b), mode="r")
    return all(np.array_equal(a[n][:], b[n][:], equal_nan=True) for n in ("x", "energy", "stats", "failed", "done"))


@pytest.mark.parametrize("damage", ["chunk removed", "chunk truncated", "value changed"])
def test_resume_recomputes_a_chunk_that_does_not_verify(tmp_path, full_store, damage):
    """A removed chunk came back as NaN (fill values) and was taken as done: a wrong result."""
    import zarr

    part = tmp_path / "part.zarr"
    shutil.copytree(full_store, part)
    chunk = part / "x" / "c" / "2" / "0" / "0"
    if damage == "chunk removed":
        shutil.rmtree(part / "x" / "c" / "2")
    elif damage == "chunk truncated":
        chunk.write_bytes(chunk.read_bytes()[:20])
    else:
        g = zarr.open_group(str(part), mode="r+")
        g["x"][13, 0, 1] = 42.0
    if damage != "chunk truncated":          # (a truncated chunk cannot even be read for the comparison)
        assert not _same_store(full_store, part)
    r = CliRunner().invoke(main, [*SWEEP[:-1], "--out", str(part), "--resume"])
    assert r.exit_code == 0, r.output
    assert "1 chunk(s) marked done do not match their checksum" in r.output
    assert _same_store(full_store, part)


@pytest.mark.parametrize("damage", ["done removed", "x removed", "shape changed"])
def test_resume_refuses_a_store_whose_arrays_are_missing_or_reshaped(tmp_path, full_store, damage):
    import zarr

    part = tmp_path / "part.zarr"
    shutil.copytree(full_store, part)
    if damage == "shape changed":
        zarr.open_group(str(part), mode="r+")["x"].resize((30, 1, 4))
    else:
        shutil.rmtree(part / damage.split()[0])
    one_error(invoke(*SWEEP, "--out", part, "--resume"), 2, "is damaged", "remove the store")


# --- 42.5 / 43.5: Gymnasium and FMU limits --------------------------------------------------------

@pytest.mark.needs_cc
@pytest.mark.parametrize("stepper", ["cpython", "ctypes"])
def test_gym_step_after_the_end_raises_until_reset(stepper):
    gymnasium = pytest.importorskip("gymnasium")
    import furutagen.envs  # noqa: F401  (registers the ids)
    from gymnasium.error import ResetNeeded

    env = gymnasium.make("furutagen/QubeSwingup-v0", stepper=stepper).unwrapped
    env.reset(seed=0)
    push = np.array([3.0], dtype=np.float32)
    for _ in range(10_000):
        _, _, terminated, truncated, info = env.step(push)
        if terminated or truncated:
            break
    assert terminated and info["termination"] == "arm_limit"
    state = env.state.copy()
    with pytest.raises(ResetNeeded, match="reset"):
        env.step(push)
    assert np.array_equal(env.state, state)          # it did not integrate on
    env.reset(seed=1)
    env.step(push)                                   # a new episode steps again


def test_gym_limits_name_themselves():
    gymnasium = pytest.importorskip("gymnasium")
    import furutagen.envs  # noqa: F401

    with pytest.raises(ValueError, match="1e\\+06 Hz"):
        gymnasium.make("furutagen/QubeSwingup-v0", control_hz=1e9)
    with pytest.raises(ValueError, match="limit of 2147483646"):
        gymnasium.make("furutagen/QubeSwingup-v0", control_hz=1e6, max_episode_seconds=1e4)
    with pytest.raises(ValueError, match="limit of 1000000 copies"):
        gymnasium.make_vec("furutagen/QubeSwingup-v0", num_envs=10**9, vectorization_mode="vector_entry_point")


@pytest.mark.needs_cc
@pytest.mark.slow
def test_fmu_refuses_a_huge_step_and_a_step_below_its_own(tmp_path):
    """The closed-loop FMU never returned from doStep(0, 1e9); an output interval of 1e-9 s made
    an importer call doStep 1e9 times a simulated second."""
    fmpy = pytest.importorskip("fmpy")
    from fmpy import extract
    from fmpy.fmi1 import FMICallException
    from fmpy.fmi2 import FMU2Slave

    from furutagen.interop.fmu import controller_spec, write_fmu
    from furutagen.model.plant import preset_plant

    qube2 = preset_plant("qube2")
    for name, controller in (("plain", None), ("lqr", controller_spec(qube2, "lqr"))):
        path = tmp_path / f"{name}.fmu"
        write_fmu(path, qube2, kind="cs", controller=controller)
        md = fmpy.read_model_description(str(path))
        folder = extract(str(path), unzipdir=str(tmp_path / name))
        for h in (1e9, 1e-9):
            s = FMU2Slave(guid=md.guid, unzipDirectory=folder, modelIdentifier=md.coSimulation.modelIdentifier)
            s.instantiate()
            s.setupExperiment(startTime=0.0)
            s.enterInitializationMode()
            s.exitInitializationMode()
            with pytest.raises(FMICallException):
                s.doStep(0.0, h)
            s.freeInstance()


# --- 43.1: input files on every path ----------------------------------------------------------

def _trajectory(u):
    n = 4
    return {"t": [0.1 * i for i in range(n + 1)], "x": [[0.0, 3.14, 0.0, 0.0]] * (n + 1), "u": u,
            "solver": {"status": "ok", "success": True, "iterations": 1, "wall_time_s": 0.1},
            "objective": 1.0, "objective_kind": "time", "u_max": 1.0, "arm_limit": None,
            "transcription": {"substeps_per_interval": 2}, "effort_weight": 0.0,
            "plant": {"model": "paper", "actuator": "torque"}, "params": {}}


@pytest.mark.parametrize("kind, fragment", [
    ("fifo", "FIFO"), ("zero", "/dev/zero"), ("deep", "nested too deeply"), ("null", "u ()"),
    ("nonutf8", "not UTF-8")])
def test_a_trajectory_file_goes_through_the_input_checks(tmp_path, kind, fragment):
    path = tmp_path / "traj.json"
    if kind == "fifo":
        os.mkfifo(path)
    elif kind == "zero":
        os.symlink("/dev/zero", path)
    elif kind == "deep":
        path.write_text("[" * 100_000 + "]" * 100_000)
    elif kind == "null":
        path.write_text(json.dumps(_trajectory(None)))
    else:
        path.write_bytes(b"{\xff}")
    one_error(invoke("simulate", "--controller", "trajectory", "--trajectory", path, "--no-plots",
                     "--out", tmp_path / "o"), 2, fragment)


@pytest.mark.parametrize("kind, fragment", [
    ("fifo", "FIFO"), ("zero", "/dev/zero"), ("one field", "field larger than field limit"),
    ("header", "header"), ("nan", "must be finite")])
def test_run_input_goes_through_the_input_checks(tmp_path, kind, fragment):
    path = tmp_path / "in.csv"
    if kind == "fifo":
        os.mkfifo(path)
    elif kind == "zero":
        os.symlink("/dev/zero", path)
    elif kind == "one field":
        path.write_text("t,u\n" + "1" * (17 * 2**20) + "\n")
    elif kind == "header":
        path.write_text("a,b\n0,0\n1,0\n")
    else:
        path.write_text("t,u\n0,0\n1,nan\n")
    one_error(invoke("run", "--device", "sim", "--input", path, "--out", tmp_path / "r"), 2, "--input", fragment)
    assert not (tmp_path / "r").exists()


# --- 43.2: cache records ---------------------------------------------------------------------------

@pytest.mark.needs_cc
def test_cache_records_are_relative_and_a_copied_cache_works(tmp_path, monkeypatch):
    from furutagen.codegen import engine
    from furutagen.model import modelcache

    first = tmp_path / "cache-a"
    monkeypatch.setenv("FURUTAGEN_CACHE", str(first))
    engine.load.cache_clear()
    lib = engine.load("paper", "torque")
    assert lib is not None
    record = modelcache.c_record_path("paper", "torque")
    text = record.read_text()
    assert not os.path.isabs(text) and (first / text).is_file()
    # the cache copied to another place (user, machine), the original gone: the copy's record points at the copy
    second = tmp_path / "cache-b"
    shutil.copytree(first, second)
    shutil.rmtree(first)
    monkeypatch.setenv("FURUTAGEN_CACHE", str(second))
    assert modelcache.recorded_c_library("paper", "torque") == second / text
    engine.load.cache_clear()


def test_an_unreadable_cache_entry_is_not_an_error(tmp_path, monkeypatch):
    """A copied cache whose target cannot be read gave 'internal error: PermissionError'."""
    from furutagen.model import modelcache

    monkeypatch.setenv("FURUTAGEN_CACHE", str(tmp_path))
    target = tmp_path / "abc" / "libfuruta.so"
    target.parent.mkdir()
    target.write_bytes(b"x")
    record = modelcache.c_record_path("paper", "torque")
    record.parent.mkdir(parents=True)
    record.write_text("abc/libfuruta.so")
    assert modelcache.recorded_c_library("paper", "torque") == target
    real_is_file = Path.is_file

    def denied(self):
        if self == target:
            raise PermissionError(13, "Permission denied", str(self))
        return real_is_file(self)

    monkeypatch.setattr(Path, "is_file", denied)
    assert modelcache.recorded_c_library("paper", "torque") is None      # rebuilt, never raised
    built = []

    def build(folder):
        built.append(folder)
        (folder / "libfuruta.so").write_bytes(b"y")

    key = "k"
    final = tmp_path / __import__("hashlib").sha256(key.encode()).hexdigest()[:16]
    final.mkdir()
    (final / "libfuruta.so").write_bytes(b"old")
    monkeypatch.setattr(modelcache, "_usable", lambda p: p.parent != final and real_is_file(p))
    out = modelcache.cached_build(key, "libfuruta.so", build)
    assert built and out.read_bytes() == b"y" and out.parent != final    # built beside the unusable entry


# --- 43.4: messages --------------------------------------------------------------------------------

def test_error_lines_carry_no_errno_tags():
    from furutagen.core.errors import InputError, os_reason, without_errno

    assert without_errno("could not open port /x: [Errno 2] No such file or directory: '/x'") == \
        "could not open port /x: No such file or directory: '/x'"
    assert os_reason(FileNotFoundError(2, "No such file or directory", "/x")) == "No such file or directory: '/x'"
    from furutagen.cli.common import handle_errors

    @handle_errors
    def failing():
        raise InputError("cannot open serial device '/x': [Errno 21] Is a directory: '/x'")

    import click

    r = CliRunner().invoke(click.command()(failing))
    one_error(r, 2, "Is a directory: '/x'")
    assert "[Errno" not in r.output


@pytest.mark.parametrize("command", [["simulate", "--no-plots"], ["check"], ["control", "lqr"]])
def test_an_empty_urdf_is_refused_not_ignored(tmp_path, command):
    extra = ["--out", tmp_path / "o"] if command[0] == "simulate" else []
    one_error(invoke(*command, "--urdf", "", *extra), 2, "--urdf is empty")


@pytest.mark.needs_cc
@pytest.mark.slow
def test_firmware_out_starting_with_a_dash(tmp_path, monkeypatch):
    """``firmware --out -foo`` broke the size call (the name read as an option)."""
    monkeypatch.chdir(tmp_path)
    r = invoke("firmware", "--target", "host", "--out", "-foo")
    assert r.exit_code == 0, r.output
    size = json.loads((tmp_path / "-foo" / "SIZE.json").read_text())
    assert size["image"]["flash"] > 0 and all(not k.startswith("/") for k in size["board_objects"])
