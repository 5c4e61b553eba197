"""Property-based fuzzing of every command through click's `CliRunner`.

For each command, hypothesis draws option values from pools of valid, boundary and garbage
values (0, -1, nan, inf, 1e308, 1e-300, huge integers, empty strings, pi expressions, bad
SPECs, bad paths, unknown names, bad TOML, URDF and CSV files, non-UTF-8 files, ...) and
runs the command with cheap settings (short ``--t-final``, few ``--points``, ``--no-plots``,
``--samples`` of a few, small grids). Every run must keep the exit-code contract:

- the exit code is 0, 1 or 2; the run raised nothing but `SystemExit`; no "Traceback", no
  "internal error" (the last-resort handler's word for a bug) and no "out of memory" (no case
  here needs much memory: an unchecked size) in the output;
- a failed run prints exactly one line starting with ``Error:``;
- a failed run leaves its working folder exactly as it was (names, modes and bytes), which
  already holds a previous run's output folder and file, and creates no new folder;
- no run, failed or not, leaves a staging or temporary file (``.furutagen-*``) behind;
- no numpy RuntimeWarning escapes (they mean a garbage value reached the numerics).

Hypothesis is derandomized (a fixed seed): the same cases run every time. The default run
draws a few hundred cases in total (a few minutes on two cores). ``pytest --fuzz-long``
raises that to about 10^4 (hours); it is not run by default::

    pytest tests/test_cli_fuzz.py --fuzz-long

``reproduce`` is expensive, so its cases always carry at least one argument that must be
refused before any work (exit 2).
"""
from __future__ import annotations

import contextlib
import os
import re
import shutil
import stat
import string
import tempfile
import warnings
from pathlib import Path

import pytest
from click.testing import CliRunner
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from furutagen.cli import main

ROOT = Path(__file__).resolve().parent.parent
HUGE = str(10**30)

# --- pools of option values ($name is replaced by a path from the `fuzz_files` fixture) ---
# Each option has a pool of valid, cheap values and a pool of boundary and garbage values.

MODELS = (["paper", "rigid"], ["flexible", "", "Paper"])
PRESETS = (["paper", "qube2"], ["nosuch", "", "PAPER", "paper "])
SETS = (["g=9.81", "m1=0.3", "I1=pi/1000", "b0=0.01", "b1=0.001", "fc0=0.01", "u_max=1",
         "u_max=inf"],
        ["g=0", "g=-1", "m1=nan", "L0=1e308", "I0=1e-300", "Rm=0", "v_eps=1e-300", "km=inf",
         "nosuch=1", "g", "=1", "g=", "g=abc", "g=1/0", "g=pi**pi**pi", "L0=" + HUGE, "eta=-1",
         "Kg=0", "I1n=-1", "L1=0", "u_max=0", "u_max=-1", "g=9.81=1", "G=9.81"])
PARAMS = (["$good_toml", "$qube_toml"],
          ["$bad_toml", "$nonutf8", "$empty", "$unknown_toml", "$badbase_toml", "$str_toml",
           "$nan_toml", "$negmass_toml", "$dir", "$missing", "", "$urdf_good"])
URDFS = (["$urdf_good"], ["$urdf_garbage", "$nonutf8", "$empty", "$missing", "$dir", "$good_toml", ""])
CONVENTIONS = (["furutagen", "quanser"], ["nasa", ""])
X0S = (["0,pi,0,0", "0,0.1,0,0", "0,-pi/2,1,0", "pi,pi,pi,pi", "0 , 1 , 0 , 0"],
       ["nan,0,0,0", "inf,0,0,0", "0,0,0,1e308", "1,2,3", "1,2,3,4,5", "", "a,b,c,d", ",,,",
        "0,pi,0," + HUGE, "0,1e-300,0,0", "0,0,1e6,0"])
SPECS = (["zero", "pulse:0.5:0.2", "pulse:0.1:0.01", "step:0.1:0.02", "sine:0.1:2", "csv:$good_csv",
          "pulse:pi:pi/100"],
         ["pulse:nan:1", "pulse:1", "pulse:1:-1", "step:1:inf", "sine:1:1e308", "sine:1e308:1",
          "csv:$bad_csv", "csv:$garbage_csv", "csv:$nonutf8", "csv:$empty", "csv:$missing", "csv:$dir",
          "csv:", "", "foo:1:2", "pulse::", "zero:1", "step:1e300:0", "sine:1:1e-300", "pulse:1:0"])
T_FINAL = (["0.05", "0.1", "0.02"],
           ["0", "-1", "nan", "inf", "1e-300", "", "abc", "1e308", HUGE, "pi/50"])
POINTS = (["2", "5", "11"], ["1", "0", "-1", HUGE, "", "3.5", "nan", "x"])
TOLS = (["1e-8", "1e-6", "1e-10"], ["1e-15", "1e-16", "0", "-1", "nan", "inf", "1", "1e-300", "", "x"])
MAX_STEPS = (["2000", "2000", "50", "5"], ["0", "-1", HUGE, "", "x", "1"])
DT = (["1e-3", "0.01"], ["0", "-1", "nan", "inf", "1e-300", "1e308", ""])
SEEDS = (["0", "1", "12345"], ["-1", HUGE, "", "x", "2**32"])
SAMPLES = (["2", "3"], ["1", "0", "-1", HUGE, "", "x", "nan"])
FORMATS = {"presets": (["text", "json"], ["yaml", ""]),
           "derive": (["text", "latex", "json"], ["xml", ""]),
           "check": (["text", "json"], ["csv", ""]),
           "linearize": (["text", "json", "latex"], ["md", ""])}
# The fuzzer's earlier findings are in the pools (and pinned in test_rough_edges.py):
#   phase --t-final 1e308; phase --trajectories 10**21; sweep --grid theta1=0:1:10**12;
#   phase --preset qube2 --set b0=0.01 --set m1=0.3.
PHASE_SETS = (["g=9.81", "b0=0.01", "I1=pi/1000", "m1=0.3"], SETS[1])
PHASE_T_FINAL = (["0.05", "0.1"], ["0", "-1", "nan", "inf", "1e-300", "", "abc", "1e308", "1e9"])
TRAJECTORIES = (["0", "2"], ["-1", "", "x", "1.5", str(10**21), "100000000"])
GRIDS = (["theta1=0:1:2", "dtheta0=0:1:2", "g=9:10:2", "m1=0.2,0.3", "theta1=0,pi", "theta0=1"],
         ["foo=0:1:2", "theta1=0:1:0", "theta1=0:1:-1", "theta1=", "=0:1:2", "theta1=nan:1:2",
          "theta1=0:1:x", "theta1=0:inf:2", "g=-1:1:2", "theta1", "theta1=0:1:2:3", "L0=0,1e308",
          "g=0:1:2", "theta1=0:1:2.5", f"theta1=0:1:{10**12}"])
OUT_FILES = (["$prev_file", "$new_file", "$new_dir/deeper/x.txt", "-"],
             ["$prev_dir", "$prev_file/x", "", "/proc/nope/x", "x" * 300, "$dir", "/dev/null/x"])
# sweep's --out is an NPZ file or a Zarr store, named so (a .txt is refused)
SWEEP_OUTS = (["$new_dir/deeper/x.npz", "$new_dir/x.zarr", "-"], OUT_FILES[1] + ["$prev_file", "$new_dir/x.txt"])
OUT_DIRS = (["$prev_dir", "$new_dir", "$new_dir/deeper"],
            ["$prev_file", "$prev_file/sub", "", "/proc/nope", "y" * 300, ".", "/dev/null/x"])
FLAG = None


def opt(name, pools, always=False):
    return (name, pools, always)


MODEL_OPTS = [opt("--model", MODELS), opt("--preset", PRESETS), opt("--params", PARAMS),
              opt("--set", SETS)]
FIXED = {"simulate": ["--no-plots"]}

COMMANDS = {
    "presets": [opt("--format", FORMATS["presets"]), opt("--out", OUT_FILES)],
    "derive": MODEL_OPTS + [opt("--format", FORMATS["derive"]), opt("--steps", FLAG),
                            opt("--out", OUT_FILES)],
    "urdf": MODEL_OPTS + [opt("--out", OUT_FILES)],
    "check": MODEL_OPTS + [opt("--urdf", URDFS), opt("--samples", SAMPLES, always=True),
                           opt("--seed", SEEDS), opt("--tol", (["1e-10", "1e-8"], TOLS[1] + ["1e308"])),
                           opt("--format", FORMATS["check"]), opt("--out", OUT_FILES)],
    "linearize": MODEL_OPTS + [opt("--urdf", URDFS), opt("--convention", CONVENTIONS),
                               opt("--k", (["0", "1", "-2..2", "0,1", " 1 , 2 "],
                                           ["", "a", "2..-2", "1..", "-1000..1000", HUGE, "0..2000",
                                            "1.5", "..", "1..2..3"])),
                               opt("--format", FORMATS["linearize"]), opt("--out", OUT_FILES)],
    "simulate": MODEL_OPTS + [
        opt("--urdf", URDFS), opt("--convention", CONVENTIONS), opt("--x0", X0S),
        opt("--torque|--voltage", SPECS), opt("--t-final", T_FINAL, always=True),
        opt("--points", POINTS, always=True),
        opt("*engine", ([("--engine", "scipy"), ("--engine", "scipy", "--method", "DOP853"),
                         ("--engine", "scipy", "--method", "Radau"), ("--engine", "idas"),
                         ("--engine", "cvodes"), ("--engine", "pinocchio"), ("--engine", "c"),
                         ("--engine", "c", "--method", "dopri"), ("--engine", "c", "--method", "rk4")],
                        [("--engine", "euler"), ("--engine", ""), ("--engine", "idas", "--method", "RK45"),
                         ("--method", "euler"), ("--engine", "scipy", "--method", ""),
                         ("--engine", "c", "--method", "LSODA"), ("--method", "rk4")])),
        opt("--rtol", TOLS), opt("--atol", TOLS), opt("--max-steps", MAX_STEPS, always=True),
        opt("--dt", DT),
        opt("--compare", (["paper", "rigid", "pinocchio", "pinocchio:rigid", "scipy", "cvodes"],
                          ["nosuch", "pinocchio:nosuch", "", "c:nosuch"])),
        opt("--quiet", FLAG), opt("--out", OUT_DIRS, always=True)],
    "phase": [opt("--model", MODELS), opt("--preset", PRESETS), opt("--set", PHASE_SETS),
              opt("--params", (["$good_toml"], PARAMS[1])),
              opt("--p0", (["0", "0.01", "-0.01"], ["nan", "inf", "1e308", "", "x"])),
              opt("--arm-locked", FLAG),
              opt("--range", (["-3pi,3pi", "-pi,pi", "0,1", "-2pi,2pi"],
                              ["0,0", "1,0", "nan,1", "-inf,inf", "a,b", "", "-1e308,1e308", "pi",
                               "-2pi,2pi,3", "-pi,", "--pi,pi", "1e-300,2e-300"])),
              opt("--t-final", PHASE_T_FINAL, always=True), opt("--trajectories", TRAJECTORIES),
              opt("--out", OUT_DIRS, always=True)],
    "codegen": MODEL_OPTS + [opt("--out", OUT_DIRS, always=True), opt("--float", FLAG),
                             opt("--check", FLAG)],
    "sweep": MODEL_OPTS + [
        opt("--grid", GRIDS), opt("--convention", CONVENTIONS), opt("--x0", X0S),
        opt("--torque|--voltage", SPECS), opt("--t-final", T_FINAL, always=True),
        opt("--points", (["2", "5"], ["1", "0", "-1", HUGE, "x"]), always=True),
        opt("--method", (["dopri", "idas", "rk4"], ["euler", ""])), opt("--rtol", TOLS),
        opt("--atol", TOLS), opt("--dt", DT), opt("--jobs", (["1", "2"], ["0", "-1", HUGE, "x"])),
        opt("--out", SWEEP_OUTS, always=True)],
}
# reproduce: always one argument that must be refused before any work (drawn last, so that no
# later option overrides it); the other options are valid.
REPRODUCE_BAD = [["--preset", "nosuch"], ["--set", "nosuch=1"], ["--set", "g=-1"], ["--set", "m1=nan"],
                 ["--model", "flexible"], ["--params", "$missing"], ["--params", "$bad_toml"],
                 ["--params", "$nonutf8"], ["--params", "$dir"], ["--out", "$prev_file"],
                 ["--out", "$prev_file/sub"], ["--out", "/proc/nope"], ["--out", ""], ["--nosuch"],
                 ["extra-argument"], ["--set", "g"], ["--quiet=yes"], ["--params", "$badbase_toml"]]
REPRODUCE_OTHER = [opt("--model", MODELS), opt("--preset", PRESETS), opt("--set", SETS),
                   opt("--params", PARAMS), opt("--out", OUT_DIRS), opt("--quiet", FLAG)]
GARBAGE_ARGS = [["--nosuch"], ["stray"], ["--help=x"], ["--out"], ["--model"], ["--set"]]

EXAMPLES = {"presets": 8, "derive": 20, "urdf": 20, "check": 25, "linearize": 30, "simulate": 100,
            "phase": 20, "codegen": 20, "sweep": 40, "reproduce": 25}  # ~310 in all
LONG_TOTAL = 10_000


# --- the files the pools refer to ----------------------------------------------------------

@pytest.fixture(scope="module")
def fuzz_files(tmp_path_factory):
    """Input files (good and bad) shared by every case; never written by a case."""
    d = tmp_path_factory.mktemp("fuzz-inputs")
    texts = {
        "good_toml": "[parameters]\nm1 = 0.3\n",
        "bad_toml": "[parameters\ng = \n",
        "empty": "",
        "unknown_toml": "[parameters]\nfoo = 1\n",
        "badbase_toml": 'base = "nosuch"\n',
        "str_toml": '[parameters]\ng = "heavy"\n',
        "nan_toml": "[parameters]\ng = nan\nL0 = inf\n",
        "negmass_toml": "[arm]\nmass = -1\nlength = 0.2\n",
        "qube_toml": 'base = "qube2"\n[parameters]\nRm = 8.4\n',
        "urdf_garbage": "<robot name='x'><link name='a'><inertial>",
        "good_csv": "t,tau\n0,0.1\n0.03,0\n",
        "bad_csv": "t,tau\n1,0\n0,1\n",
        "garbage_csv": "time;torque\nx;y\n",
    }
    paths = {}
    for name, text in texts.items():
        paths[name] = d / (name.replace("_", ".") if "_" in name else name)
        paths[name].write_text(text)
    paths["nonutf8"] = d / "nonutf8.toml"
    paths["nonutf8"].write_bytes(b"\xff\xfe[parameters]\ng = 1\n\x80\x81")
    paths["urdf_good"] = d / "furuta_paper.urdf"
    shutil.copy(ROOT / "urdf" / "furuta_paper.urdf", paths["urdf_good"])
    paths["dir"] = d / "a-folder"
    paths["dir"].mkdir()
    paths["missing"] = d / "does-not-exist.toml"
    return {k: str(v) for k, v in paths.items()}


@pytest.fixture(scope="module")
def previous_runs(tmp_path_factory):
    """One previous run's output folder per folder command (its real files and manifest)."""
    d = tmp_path_factory.mktemp("fuzz-previous")
    runs = {
        "simulate": ["simulate", "--engine", "scipy", "--t-final", "0.05", "--points", "3", "--no-plots",
                     "--quiet", "--out"],
        "phase": ["phase", "--t-final", "0.05", "--out"],
        "codegen": ["codegen", "--out"],
    }
    out = {}
    for name, args in runs.items():
        folder = d / name
        result = CliRunner().invoke(main, args + [str(folder)])
        assert result.exit_code == 0, result.output
        (folder / "notes.txt").write_text("a file the user put here\n")
        out[name] = folder
    other = d / "other"
    other.mkdir()
    (other / "report.md").write_text("# an older report\n")
    (other / ".furutagen-files").write_text("report.md\n")
    out["other"] = other
    return out


# --- the property -------------------------------------------------------------------------

def snapshot(folder: Path) -> dict:
    """Relative path -> (mode, bytes or file type) of everything under ``folder``."""
    out = {}
    for path in sorted(folder.rglob("*")):
        st_ = path.lstat()
        content = path.read_bytes() if stat.S_ISREG(st_.st_mode) else stat.S_IFMT(st_.st_mode)
        out[str(path.relative_to(folder))] = (stat.S_IMODE(st_.st_mode), content)
    return out


def draw_args(data, command):
    """The argument list of one case.

    A case is "valid" (every value from the valid pools), "one bad" (exactly one option from
    its garbage pool) or "wild" (every value from either pool, perhaps a stray argument).
    """
    args = [command] + FIXED.get(command, [])
    table = REPRODUCE_OTHER if command == "reproduce" else COMMANDS[command]
    mode = data.draw(st.sampled_from(["valid", "valid", "one bad", "wild"]), label="mode")
    if command == "reproduce":
        mode = "valid"  # the refused argument comes last
    bad_one = data.draw(st.sampled_from([n for n, p, _ in table if p is not None]), label="bad option") \
        if mode == "one bad" else None
    for name, pools, always in table:
        if pools is None:  # a flag
            if data.draw(st.booleans(), label=name):
                args.append(name)
            continue
        valid, bad = pools
        pool = bad if name == bad_one else valid if mode != "wild" else valid + bad
        if name in ("--set", "--grid", "--compare", "--k"):  # repeatable
            low = 1 if name == bad_one or (command == "sweep" and name == "--grid") else 0
            values = data.draw(st.lists(st.sampled_from(pool), min_size=low, max_size=2), label=name)
        elif always or name == bad_one:
            values = [data.draw(st.sampled_from(pool), label=name)]
        else:
            values = data.draw(st.lists(st.sampled_from(pool), max_size=1), label=name)
        if "|" in name:  # one of several options taking the same values (--torque|--voltage)
            names = name.split("|")
            name = data.draw(st.sampled_from(names), label=name) if mode != "wild" else None
            for v in values:
                args += [name or data.draw(st.sampled_from(names)), v]
            continue
        for v in values:
            args += list(v) if name.startswith("*") else [name, v]  # "*": whole argument groups
    if command == "reproduce":
        args += data.draw(st.sampled_from(REPRODUCE_BAD), label="refused")
    elif mode == "wild" and data.draw(st.booleans(), label="stray?"):
        args += data.draw(st.sampled_from(GARBAGE_ARGS), label="stray")
    return args


def substitute(args, paths):
    return [string.Template(a).safe_substitute(paths) for a in args]


def run_case(args, fuzz_files, previous_runs):
    base = tempfile.mkdtemp(prefix="case-", dir=previous_runs["other"].parent)
    try:
        work = Path(base) / "work"
        work.mkdir()
        command = args[0]
        source = previous_runs.get(command, previous_runs["other"])
        shutil.copytree(source, work / "prev-out")
        (work / "prev-out.txt").write_text("a previous run's output\n")
        paths = dict(fuzz_files, prev_dir=str(work / "prev-out"), prev_file=str(work / "prev-out.txt"),
                     new_dir=str(work / "new-out"), new_file=str(work / "new-out.txt"))
        argv = substitute(args, paths)
        before = snapshot(work)
        with contextlib.chdir(work), warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", RuntimeWarning)
            result = CliRunner().invoke(main, argv)
        after = snapshot(work)
    finally:
        shutil.rmtree(base, ignore_errors=True)
    shown = f"furutagen {' '.join(map(repr, argv))}\n{result.output}"
    assert result.exit_code in (0, 1, 2), shown
    assert result.exception is None or isinstance(result.exception, SystemExit), (
        shown + f"\nraised {result.exception!r}")
    assert "Traceback" not in result.output, shown
    assert "internal error" not in result.output, shown
    assert "out of memory" not in result.output, shown  # nothing here needs much memory
    leaked = [w for w in caught if issubclass(w.category, RuntimeWarning)]
    assert not leaked, shown + f"\nRuntimeWarning: {leaked[0].message} ({leaked[0].filename}:{leaked[0].lineno})"
    staged = [name for name in after if re.search(r"(^|/)\.furutagen-(?!files$)", name)]
    assert not staged, shown + f"\nleft behind: {staged}"
    if result.exit_code != 0:
        errors = [line for line in result.output.splitlines() if line.startswith("Error:")]
        assert len(errors) == 1, shown
        assert before == after, shown + f"\nchanged: {sorted(set(before) ^ set(after)) or 'contents'}"
        assert not (work / "new-out").exists() and not (work / "new-out.txt").exists(), shown
    return result.exit_code, shown


@pytest.mark.slow
@pytest.mark.parametrize("command", sorted(EXAMPLES))
def test_cli_fuzz(command, fuzz_files, previous_runs, request):
    """Every command keeps the exit-code and output contract on drawn arguments."""
    n = EXAMPLES[command]
    if request.config.getoption("--fuzz-long"):
        n = max(n, round(LONG_TOTAL * n / sum(EXAMPLES.values())))

    @settings(max_examples=n, deadline=None, derandomize=True, database=None,
              suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
    @given(data=st.data())
    def case(data):
        code, shown = run_case(draw_args(data, command), fuzz_files, previous_runs)
        if command == "reproduce":
            assert code == 2, shown  # refused before any work

    os.environ.setdefault("MPLBACKEND", "Agg")
    case()
