"""Robustness (issue 28): hangs, internal errors, devices and interrupts, one test per class.

1. Path kinds, for every command: every kind of ``--out``, and input files (``--params``,
   ``--urdf``, ``--torque csv:``, ``--data``) of kinds drawn by hypothesis (seeded): a regular
   file (valid content), a FIFO, a symbolic link to /dev/zero, a folder, a path under a regular
   file, a name over NAME_MAX and a path over PATH_MAX. A regular path (and a folder where the output is
   a folder) runs; every other kind exits 2 with one ``Error:`` line before opening anything:
   no hang (the ``time_limit`` fixture fails a test that blocks), no internal error, no
   traceback, nothing created, no temporary file left.
2. Internal errors that were: PATH_MAX, deep TOML nesting, a Zarr store under a file, a log
   sampled too coarsely for the fit.
3. Reading devices and huge files: refused or capped at `furutagen.core.files.READ_LIMITS`.
4. Work budgets: a run whose estimated work exceeds the budget is refused before it starts.
5. Interrupts (subprocesses): SIGINT exits 130, SIGTERM 143, one line, the output folder as it
   was, no temporary file; the same on a rerun.
"""
from __future__ import annotations

import contextlib
import os
import signal
import stat
import subprocess
import tempfile
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from conftest import interrupt_inside_the_solver, start_cli
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from furutagen.cli import main
from furutagen.core import files

ROOT = Path(__file__).resolve().parent.parent
pytestmark = pytest.mark.usefixtures("time_limit")   # a hang (a FIFO opened) fails the test

# --- 1. path kinds for every command ------------------------------------------------------

#: cheap arguments per command; ("--out", "file"|"folder"|"store") and the input options it reads
SIM = ["--engine", "scipy", "--t-final", "0.05", "--points", "3", "--no-plots", "--quiet"]
COMMANDS = {
    "derive": ([], "file", ["--params"]),
    "urdf": ([], "file", ["--params"]),
    "presets": ([], "file", []),
    "linearize": (["--k", "1"], "file", ["--params", "--urdf"]),
    "control lqr": ([], "file", ["--params", "--urdf"]),
    "control lqr.plots": ([], "folder", []),
    "control kalman": ([], "file", ["--params"]),
    "control place": (["--poles=-5,-6,-7,-8"], "file", ["--params"]),
    "control swingup": ([], None, ["--params"]),
    "check": (["--samples", "2", "--quiet"], "file", ["--params", "--urdf"]),
    "simulate": (SIM, "folder", ["--params", "--urdf", "--torque"]),
    "sweep": (["--grid", "theta1=3:3.1:2", "--t-final", "0.05", "--points", "3", "--quiet"], "file",
              ["--params", "--torque"]),
    "sweep.zarr": (["--grid", "theta1=3:3.1:2", "--t-final", "0.05", "--points", "3", "--quiet"], "store",
                   []),
    "phase": (["--t-final", "0.05", "--quiet"], "folder", ["--params"]),
    "codegen": ([], "folder", ["--params"]),
    "codegen.casadi": (["--out", "{work}/c"], "folder", []),
    "fmu": ([], "file", ["--params"]),
    "basin": (["--grid", "2", "--t-final", "0.05", "--no-plots", "--quiet"], "folder", ["--params"]),
    "montecarlo": (["--vary", "m1=normal:0.2866:0.001", "--runs", "2", "--t-final", "0.05", "--no-plots",
                    "--quiet"], "folder", ["--params"]),
    "identify": (["--free", "I1", "--quiet"], "file", ["--params", "--data"]),
    "identify.figure": (["--free", "I1", "--quiet"], "file", []),
    "excite": (["--amplitude", "0.01", "--duration", "0.1", "--quiet"], "file", ["--params"]),
    "reproduce": (["--quiet"], "folder", ["--params"]),
    "run": (["--device", "sim", "--controller", "lqr", "--duration", "0.02", "--no-plots", "--quiet"], "folder",
            ["--params"]),
    "rig": (["--pty"], None, ["--params"]),
    "firmware": (["--target", "host"], "folder", ["--params"]),
    "control trajopt": (["--u-max", "5", "--knots", "4", "--substeps", "1", "--no-plots", "--quiet"], "folder",
                        ["--params"]),
    "lyapunov": (["--t-final", "1", "--no-plots", "--quiet"], "folder", ["--params", "--urdf", "--torque"]),
    "poincare": (["--torque", "sine:0.05:1.5", "--orbits", "1", "--periods", "2", "--no-plots", "--quiet"], "folder",
                 ["--params", "--urdf"]),
    "longrun": (["--t-final", "0.5", "--samples", "3", "--no-plots", "--quiet"], "folder", ["--params", "--urdf"]),
    "chaosmap": (["--amplitudes", "0,0.1", "--frequencies", "1", "--periods", "100", "--no-plots", "--quiet"],
                 "folder", ["--params", "--urdf"]),
}
#: the option of a second output ("command.kind" in COMMANDS); else --out
OUT_OPTION = {"plots": "--plots", "casadi": "--casadi", "figure": "--figure"}
#: commands too slow to run for real here: only their refusals are drawn
REFUSALS_ONLY = {"reproduce", "rig", "firmware", "control trajopt"}   # rig serves until stopped; the others compile or optimise
KINDS = ["regular", "fifo", "device", "folder", "under_file", "long_name", "long_path"]
SUFFIX = {"--params": ".toml", "--urdf": ".urdf", "--torque": ".csv", "--data": ".csv"}


def test_every_command_with_a_path_is_covered():
    """A new command with an --out or an input file must join COMMANDS."""
    names = set()
    for name, cmd in main.commands.items():
        subs = cmd.commands.items() if hasattr(cmd, "commands") else [(None, cmd)]
        for sub, c in subs:
            opts = {o for p in c.params for o in getattr(p, "opts", [])}
            full = f"{name} {sub}" if sub else name
            if opts & {"--out", "--params", "--urdf", "--data", "--torque"}:
                names.add(full)
            names |= {f"{full}.{k}" for k, o in OUT_OPTION.items() if o in opts}
    assert names <= set(COMMANDS), sorted(names - set(COMMANDS))


@pytest.fixture(scope="module")
def kinds_dir(tmp_path_factory):
    """The special files every case points at (never written: checked after each case)."""
    d = tmp_path_factory.mktemp("kinds")
    for suffix in ("", ".zarr"):               # a Zarr store is a folder named NAME.zarr
        os.mkfifo(d / f"fifo{suffix}")
        os.symlink("/dev/zero", d / f"zero{suffix}")
    (d / "folder").mkdir()
    (d / "afile").write_text("a regular file\n")
    good = {".toml": "[parameters]\nm1 = 0.2866\n", ".csv": "t,tau\n0,0.01\n0.02,0\n",
            ".urdf": (ROOT / "urdf" / "furuta_paper.urdf").read_text()}
    for suffix, text in good.items():
        (d / f"good{suffix}").write_text(text)
    # a log of the paper preset's free swing, 500 Hz (identify's regular --data)
    from furutagen.model.plant import preset_plant
    from furutagen.sim.simulation import simulate

    r = simulate(preset_plant("paper"), x0=(0, np.pi - 0.5, 0, 0), u="zero", t_final=1.0, points=501,
                 engine="scipy", rtol=1e-10, atol=1e-10)
    rows = "".join(f"{t!r},{x[0]!r},{x[1]!r},0\n" for t, x in zip(r.t.tolist(), r.x.tolist()))
    (d / "log.csv").write_text("t,theta0,theta1,u\n" + rows)
    return d


def path_of(kind: str, kinds: Path, work: Path, role: str, suffix: str) -> str:
    """A path of ``kind`` for an option of ``role`` (file, folder, store or an input option)."""
    long = "x" * 300
    if kind == "regular":
        if role in ("file", "folder", "store"):
            return str(work / f"new-out{suffix}")
        return str(kinds / ("log.csv" if role == "--data" else f"good{SUFFIX[role]}"))
    if kind == "folder" and role in ("folder", "store"):
        (work / f"existing{suffix}").mkdir()    # written into: not the shared one
        return str(work / f"existing{suffix}")
    store = suffix if role == "store" else ""
    return {"fifo": str(kinds / f"fifo{store}"), "device": str(kinds / f"zero{store}"),
            "folder": str(kinds / "folder"),
            "under_file": str(kinds / "afile" / f"sub{suffix}"), "long_name": str(work / f"{long}{suffix}"),
            "long_path": str(work / "/".join(["y" * 250] * 17) / f"z{suffix}")}[kind]


def expected_exit(kind: str, role: str) -> int:
    if kind == "regular" or (kind == "folder" and role == "folder"):
        return 0
    if kind == "device" and role == "file":
        return 0            # a character device (here /dev/zero) is written through, never replaced
    return 2


def snapshot(folder: Path) -> dict:
    out = {}
    for path in sorted(folder.rglob("*")):
        mode = path.lstat().st_mode
        out[str(path.relative_to(folder))] = (stat.S_IFMT(mode), path.read_bytes() if stat.S_ISREG(mode) else b"")
    return out


def run_case(command: str, option: str, kind: str, kinds: Path):
    args, out_role, _ = COMMANDS[command]
    name = command.split(".")[0].split()
    suffix = {"file": ".npz" if command == "sweep" else ".txt", "store": ".zarr", "folder": ""}.get(out_role, "")
    if command == "fmu":
        suffix = ".fmu"
    if command == "identify":                      # its --out is a parameter file
        suffix = ".toml"
    base = Path(tempfile.mkdtemp(prefix="kind-", dir=kinds.parent))
    work = base / "work"
    work.mkdir()
    argv = [*name, *(a.format(work=work) for a in args)]
    out_opt = OUT_OPTION.get(command.partition(".")[2], "--out")
    if command.endswith(".figure"):
        suffix = ".png"
    role = out_role if option == "--out" else option
    given = COMMANDS[command][2] + (["--data"] if name[0] == "identify" else [])   # required
    for opt in sorted(set(given)) + (["--out"] if out_role else []):
        r = out_role if opt == "--out" else opt
        value = path_of(kind if opt == option else "regular", kinds, work, r, suffix)
        if opt == "--torque":
            argv += ["--torque", f"csv:{value}"]
        elif opt == "--out":
            argv += [out_opt, value]
        elif opt == option or opt == "--data":                 # --data always given
            argv += [opt, value]
    before, before_work = snapshot(kinds), snapshot(work)
    try:
        with contextlib.chdir(work):
            result = CliRunner().invoke(main, argv)
        after_work = snapshot(work)
    finally:
        import shutil

        shutil.rmtree(base, ignore_errors=True)
    shown = f"furutagen {' '.join(argv)}\n{result.output}"
    assert snapshot(kinds) == before, shown             # the special files untouched
    assert stat.S_ISFIFO((kinds / "fifo").lstat().st_mode), shown
    assert result.exception is None or isinstance(result.exception, SystemExit), (
        shown + f"\nraised {result.exception!r}")
    assert "Traceback" not in result.output and "internal error" not in result.output, shown
    assert "out of memory" not in result.output, shown
    assert not [n for n in after_work if ".furutagen-" in n and not n.endswith(".furutagen-files")], shown
    want = expected_exit(kind, role)
    assert result.exit_code == want, shown
    if want != 0:
        lines = [line for line in result.output.splitlines() if line.strip()]
        assert len([x for x in lines if x.startswith("Error: ")]) == 1, shown
        if not lines[0].startswith("Usage:"):             # click's usage errors add their usage lines
            assert len(lines) == 1, shown
        assert after_work == before_work, shown          # nothing created


@pytest.mark.slow
@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_path_kinds(command, kinds_dir):
    """Every --out kind, and drawn input-file kinds, per command: runs, or one Error line, exit 2."""
    _, out_role, inputs = COMMANDS[command]
    kinds = [k for k in KINDS if not (command in REFUSALS_ONLY and k in ("regular", "folder"))]
    os.environ.setdefault("MPLBACKEND", "Agg")
    if out_role:
        for kind in kinds:                     # every kind of --out, each time
            run_case(command, "--out", kind, kinds_dir)
    if not inputs:
        return

    @settings(max_examples=5, deadline=None, derandomize=True, database=None,
              suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
    @given(option=st.sampled_from(inputs), kind=st.sampled_from(kinds))
    def case(option, kind):
        run_case(command, option, kind, kinds_dir)

    case()


# --- 2. what were internal errors -----------------------------------------------------------

def invoke(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def one_error_line(result) -> str:
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert "Traceback" not in result.output and "internal error" not in result.output, result.output
    assert len(lines) == 1 and lines[0].startswith("Error: "), result.output
    return lines[0]


@pytest.mark.parametrize("command", [["phase", "--t-final", "0.05"], ["codegen"],
                                     ["basin", "--grid", "2", "--t-final", "0.05"],
                                     ["montecarlo", "--vary", "m1=normal:0.3:0.01", "--runs", "2"],
                                     ["urdf"], ["simulate", *SIM]])
def test_path_over_path_max_exits_2(tmp_path, command):
    deep = tmp_path.joinpath(*["d" * 250] * 17)          # every name fits, the path does not
    r = invoke(*command, "--out", deep)
    assert r.exit_code == 2 and "longer than the file system allows" in one_error_line(r)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("command", [["simulate", *SIM], ["linearize", "--k", "0"]])
def test_deeply_nested_toml_exits_2(tmp_path, command):
    f = tmp_path / "deep.toml"
    f.write_text("[parameters]\nm1 = " + "[" * 5000 + "1" + "]" * 5000 + "\n")
    r = invoke(*command, "--params", f, "--out", tmp_path / "out")
    assert r.exit_code == 2 and "nested too deeply" in one_error_line(r) and str(f) in r.output


def test_zarr_store_under_a_regular_file_exits_2(tmp_path):
    blocker = tmp_path / "f"
    blocker.write_text("x")
    r = invoke("sweep", "--grid", "theta1=0:1:2", "--t-final", "0.05", "--points", "3",
               "--out", blocker / "sub.zarr")
    assert r.exit_code == 2 and "is not a folder" in one_error_line(r)
    assert blocker.read_text() == "x"


def test_identify_log_with_a_large_time_step_exits_2_naming_it(tmp_path):
    t = np.arange(0.0, 60.0, 2.0)
    log = tmp_path / "coarse.csv"
    log.write_text("t,theta0,theta1,u\n" + "".join(
        f"{a},{0.01 * np.sin(a)},{3.1 + 0.01 * np.cos(a)},{0.1 * np.sin(a)}\n" for a in t))
    r = invoke("identify", "--data", log, "--free", "I1")
    line = one_error_line(r)
    assert r.exit_code == 2 and str(log) in line and "time step of 2 s" in line


# --- 3. devices and huge input files -------------------------------------------------------

@pytest.mark.parametrize("option", ["--torque", "--data", "--urdf", "--params"])
def test_link_to_dev_zero_is_refused(tmp_path, option):
    link = tmp_path / "zero"
    os.symlink("/dev/zero", link)
    args = {"--torque": ["simulate", *SIM, "--torque", f"csv:{link}"],
            "--data": ["identify", "--free", "I1", "--data", link],
            "--urdf": ["check", "--samples", "2", "--urdf", link],
            "--params": ["linearize", "--params", link]}[option]
    r = invoke(*args, "--out", tmp_path / "out")
    line = one_error_line(r)
    assert r.exit_code == 2 and "character device" in line and "/dev/zero" in line


def test_bytes_read_are_capped(tmp_path, monkeypatch):
    f = tmp_path / "tau.csv"
    f.write_text("t,tau\n0,0\n" + "0.1,0\n" * 50)
    monkeypatch.setitem(files.READ_LIMITS, "torque file", 64)
    r = invoke("simulate", *SIM, "--torque", f"csv:{f}", "--out", tmp_path / "out")
    assert r.exit_code == 2 and "larger than 64 bytes" in one_error_line(r)
    assert files.read_input(tmp_path / "tau.csv", "torque file", limit=10**6).startswith(b"t,tau")


def test_identify_row_limit_names_a_decimation(tmp_path, monkeypatch):
    from furutagen.identify import log as log_module

    monkeypatch.setattr(log_module, "MAX_SAMPLES", 100)
    f = tmp_path / "long.csv"
    f.write_text("t,theta0,theta1,u\n" + "".join(f"{k * 1e-3},0,3.14,0\n" for k in range(250)))
    r = invoke("identify", "--data", f, "--free", "I1")
    line = one_error_line(r)
    assert r.exit_code == 2 and "250 samples" in line and "one sample in 3" in line
    assert "at most 100 samples" in line and "% 3 == 0" in line


def test_identify_log_over_the_byte_limit_names_a_decimation(tmp_path, monkeypatch):
    f = tmp_path / "huge.csv"
    f.write_text("t,theta0,theta1,u\n" + "".join(f"{k * 1e-3:.3f},0,3.14,0\n" for k in range(2000)))
    monkeypatch.setitem(files.READ_LIMITS, "log", 4096)
    line = one_error_line(invoke("identify", "--data", f, "--free", "I1"))
    assert "larger than 4096 bytes" in line and "about" in line and "decimate the log" in line


# --- 4. work budgets -----------------------------------------------------------------------

@pytest.mark.parametrize("engine", [["--engine", "idas"], ["--engine", "scipy"],
                                    ["--engine", "c", "--method", "rk4"]])
def test_simulate_long_t_final_is_refused_before_it_starts(tmp_path, engine):
    r = invoke("simulate", "--no-plots", "--quiet", "--t-final", "1e6", *engine, "--out", tmp_path / "o")
    line = one_error_line(r)
    assert r.exit_code == 2 and "implies about" in line and "--max-steps" in line
    assert list(tmp_path.iterdir()) == []


def test_the_estimate_is_the_probe_scaled(tmp_path):
    """The refusal's estimate is the probe's steps times t-final / 1 s, and the budget decides."""
    import re

    from furutagen.model.plant import preset_plant
    from furutagen.sim import budget
    from furutagen.sim.simulation import python_engine
    from furutagen.sim.torque import parse_torque

    plant = preset_plant("paper")
    runner = python_engine(plant, "cvodes", None, 1e-8, 1e-8, 10**7)
    steps = budget.probe_steps(runner, parse_torque("pulse:0.5:0.2").pieces(1.0), (0, np.pi, 0, 0))
    r = invoke("simulate", "--no-plots", "--quiet", "--engine", "cvodes", "--rtol", "1e-8", "--atol", "1e-8",
               "--t-final", "1000", "--max-steps", str(steps * 1000 - 1), "--out", tmp_path / "o")
    found = re.search(r"cvodes took (\d+) steps", one_error_line(r))
    assert r.exit_code == 2 and found and int(found.group(1)) == steps
    r = invoke("simulate", "--no-plots", "--quiet", "--engine", "cvodes", "--rtol", "1e-8", "--atol", "1e-8",
               "--t-final", "11", "--max-steps", str(steps * 11), "--out", tmp_path / "o")
    assert r.exit_code == 0, r.output                     # within its budget: it runs


def test_simulate_points_budget(tmp_path):
    r = invoke("simulate", *SIM[:4], "--no-plots", "--points", "20000000", "--out", tmp_path / "o")
    assert r.exit_code == 2 and "--max-points" in one_error_line(r)
    r = invoke("simulate", *SIM[:4], "--no-plots", "--points", "20", "--max-points", "20",
               "--out", tmp_path / "o")
    assert r.exit_code == 0, r.output


@pytest.mark.needs_cc
@pytest.mark.needs_sundials
def test_furuta_sim_budgets_and_input_kinds(tmp_path):
    from furutagen import codegen

    codegen.write(tmp_path / "gen", codegen.generate(None))
    proc = subprocess.run(["make", "-s", "-C", str(tmp_path / "gen"), "furuta_sim"], check=False, capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    os.mkfifo(tmp_path / "fifo")
    os.symlink("/dev/zero", tmp_path / "zero")

    def sim(*args):
        return subprocess.run([str(tmp_path / "gen" / "furuta_sim"), *args], check=False, capture_output=True, text=True,
                              timeout=120)

    for args, words in [(["--t-final", "1e6"], "implies about"), (["--t-final", "1e6", "--method", "rk4"], "1e+09"),
                        (["--t-final", "1e6", "--method", "dopri"], "--max-steps"),
                        (["--points", "20000000"], "--max-points"),
                        (["--torque", f"csv:{tmp_path / 'fifo'}"], "FIFO"),
                        (["--torque", f"csv:{tmp_path / 'zero'}"], "character device"),
                        (["--torque", f"csv:{tmp_path}"], "a folder")]:
        proc = sim(*args)
        lines = proc.stderr.strip().splitlines()
        assert proc.returncode == 2 and len(lines) == 1 and words in lines[0], (args, proc.stderr)
        assert proc.stdout == ""
    proc = sim("--points", "21", "--max-points", "21", "--t-final", "20", "--method", "dopri")
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr.startswith("furuta_sim: about ")     # the work, said before it runs
    assert len(proc.stdout.splitlines()) == 22


# --- 5. interrupts ---------------------------------------------------------------------------

@pytest.mark.slow
@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
@pytest.mark.parametrize("engine", ["idas", "scipy"])
def test_interrupt_exits_128_plus_the_signal_and_leaves_nothing(tmp_path, signum, engine):
    """SIGINT -> 130, SIGTERM -> 143, one line; the folder as it was, no temporary file, twice."""
    out = tmp_path / "run"
    first = start_cli(["simulate", "--no-plots", "--quiet", "--engine", "scipy", "--t-final", "0.05",
                       "--points", "3", "--out", out], tmp_path)
    assert first.wait(timeout=120) == 0, first.stderr.read()
    before = snapshot(tmp_path)
    for attempt in range(2):                   # the same after a rerun
        # --force: a 5000 s scipy run is over the Python-level work budget (that refusal is tested elsewhere)
        code, rest = interrupt_inside_the_solver(["simulate", "--no-plots", "--engine", engine, "--t-final", "5000",
                                                  "--force", "--out", out], tmp_path, signum)
        assert code == 128 + signum, rest
        lines = [x for x in rest.splitlines() if x.strip()]
        assert lines == [f"Error: interrupted by {signal.Signals(signum).name}"], rest
        assert snapshot(tmp_path) == before, attempt   # no new file, no staging folder


@pytest.mark.parametrize("raised, code, name", [(KeyboardInterrupt, 130, "SIGINT"),
                                                ("terminated", 143, "SIGTERM")])
def test_handle_errors_maps_interrupts_for_every_command(raised, code, name):
    """Every command is wrapped in handle_errors: an interrupt anywhere in it is one line."""
    import click

    from furutagen.cli import handle_errors
    from furutagen.core.signals import Terminated

    @click.command()
    @handle_errors
    def busy():
        raise Terminated if raised == "terminated" else raised

    r = CliRunner().invoke(busy, [])
    assert r.exit_code == code and r.output.splitlines() == [f"Error: interrupted by {name}"]
    unwrapped = [sub.name for c in main.commands.values()
                 for sub in (c.commands.values() if hasattr(c, "commands") else [c])
                 if getattr(sub.callback, "__wrapped__", None) is None]   # functools.wraps of handle_errors
    assert not unwrapped, unwrapped
