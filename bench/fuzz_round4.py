"""Fuzz harness of the round-4 reliability classes (issues 34, 42, 43): budgets, hostile input
files, damaged stores, huge and tiny numbers, names that look like options.

Each case is one command line drawn (seeded) from per-command pools of cheap valid values and of
the audit's hostile ones, run in-process through click's CliRunner in a fresh folder, and checked:

- **traceback**: the output holds "Traceback", or the run raised anything but SystemExit;
- **internal error**: the last-resort handler's "internal error", or "out of memory";
- **contract**: an exit code outside 0, 1, 2, or a failed run without exactly one ``Error:`` line;
- **hang**: the case used more than its CPU limit (``--limit``, default 60 CPU-s of the harness
  process, all its threads: the work budgets admit "about a minute of work on one core", and CPU
  time, unlike wall time, does not grow with the machine's load), or did not end within its wall
  limit (``--wall-limit``, default 600 s: a case that waits on something forever uses no CPU), or
  did not end within ``TERM_GRACE`` s of the SIGTERM that either limit sends (as a user would, through
  the command's own handler). With ``--force`` (a run beyond the work budget, asked for) a CPU
  overrun is only noted. Each case's CPU and wall time are in the report (``slowest``);
- **outside --out**: a file created, changed or removed in the case's folder (which holds its
  inputs) other than under the paths given to ``--out``;
- **orphan**: a child process of the harness still alive 3 s after the case.

Usage (the big run; about 10^4 cases, hours on a loaded 2-core machine)::

    PYTHONPATH=. nice python bench/fuzz_round4.py --cases 10000 --seed 1 --report fuzz_round4.json

``tests/test_fuzz_round4.py`` runs a small seeded sample of the same cases.
"""
from __future__ import annotations

import argparse
import json
import os
import random
import shutil
import signal
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
CLASSES = ("traceback", "internal error", "contract", "hang", "outside --out", "orphan")
#: recorded but not a finding (the run's exit code does not count them)
NOTED = ("forced long run",)


#: Seconds a case has to end after the SIGTERM its overrun sent, before it is unresponsive.
TERM_GRACE = 10.0


class Hang(BaseException):
    """Raised in the case that overran outside a command, or ignored its SIGTERM (a BaseException:
    no handler swallows it)."""


# --- shared input files (written once; a case never may change them) ------------------------

def make_inputs(folder: Path) -> dict:
    """The hostile and good input files the pools name by ``$key``."""
    folder.mkdir(parents=True, exist_ok=True)
    from click.testing import CliRunner

    from furutagen.cli import main

    f = {}
    CliRunner().invoke(main, ["urdf", "--out", str(folder / "good.urdf")])
    good = (folder / "good.urdf").read_text()
    import re

    texts = {
        "big_mass_urdf": re.sub(r'<mass value="[^"]*"', '<mass value="1e308"', good, count=1),
        "nan_urdf": re.sub(r'(<visual>\s*<origin xyz=")[^"]*"', r'\1nan 0 0"', good, count=1),
        "big_toml": "[arm]\nmass = 1e300\nlength = 0.2\n",
        "good_toml": "[parameters]\nm1 = 0.3\n",
        "deep_json": "[" * 100_000 + "]" * 100_000,
        "null_json": json.dumps({"t": [0, 0.1, 0.2], "x": [[0, 3.14, 0, 0]] * 3, "u": None}),
        "good_input": "t,u\n0,0\n0.1,0.5\n0.2,0\n",
        "header_input": "a,b\n0,0\n",
        "nan_input": "t,u\n0,0\n0.1,nan\n",
        "bigfield_csv": "t,u\n" + "1" * (17 * 2**20) + "\n",
        "long_csv": "t,V\n" + "".join(f"{i * 1e-3!r},{0.1 if i % 2 else -0.1}\n" for i in range(200_002)),
    }
    for name, text in texts.items():
        path = folder / name.replace("_", ".", 1)
        path.write_text(text)
        f[name] = path
    f["good_urdf"] = folder / "good.urdf"
    f["fifo"] = folder / "fifo"
    os.mkfifo(f["fifo"])
    f["zero"] = folder / "zero"
    os.symlink("/dev/zero", f["zero"])
    f["nonutf8"] = folder / "nonutf8.json"
    f["nonutf8"].write_bytes(b"{\xff\xfe}")
    rows = (ROOT / "examples" / "qube2-log.csv").read_text().splitlines()
    f["qube_log"] = ROOT / "examples" / "qube2-log.csv"
    for col in (1, 2, 3):
        cells = rows[49].split(",")
        cells[col] = "1e308"
        path = folder / f"big{col}.csv"
        path.write_text("\n".join(rows[:49] + [",".join(cells)] + rows[50:]) + "\n")
        f[f"big{col}_log"] = path
    f["missing"] = folder / "missing.file"
    return f


# --- the pools: (valid, hostile) per option -------------------------------------------------------

def _pools():
    num = lambda *v: [str(x) for x in v]   # noqa: E731
    files = lambda *k: [f"${x}" for x in k]   # noqa: E731
    urdfs = (files("good_urdf"), files("big_mass_urdf", "nan_urdf", "fifo", "zero", "missing") + [""])
    return {
        "check": [("--samples", (num(2, 3), num(100000, "1_000_000", 0, -1, "1e3", "x")), True),
                  ("--urdf", urdfs, False), ("--force", None, False)],
        "basin": [("--grid", (num(3, 5), num("1_000", 2001, 0, 10**6, "x")), True),
                  ("--t-final", (num(0.1, 0.2), num(1e5, 1000, "nan", 0, -1)), True),
                  ("--no-plots", None, True), ("--out", (["$out/b"], ["$out/b", "-dash", ""]), True)],
        "excite": [("--rate", (num(100, 1000), num(1e6, 1e9, 0, "nan")), True),
                   ("--duration", (num(1, 2), num(3600, 1e308, 0)), True),
                   ("--amplitude", (num(0.01), num(1e308, 0, -1, "nan")), True),
                   ("--out", (["$out/e.csv"], ["$out/e.csv", "-e.csv", "$fifo"]), True)],
        "sweep": [("--grid", (["theta1=3:3.2:2", "m1=0.2,0.3"], ["theta1=0:1:100000", f"theta1=0:1:{10**12}",
                                                               "theta1=nan:1:2", "foo=1"]), True),
                  ("--points", (num(2, 5), num(2147483648, 10**12, 1, "1_0")), True),
                  ("--t-final", (num(0.1, 0.5), num(1e5, 1e9, 0, "inf")), True),
                  ("--method", (["dopri", "rk4"], ["idas", "euler"]), False),
                  ("--keep", (["final", "full"], ["every:0", "every:x"]), False),
                  ("--out", (["$out/s.npz", "$out/s.zarr"], ["$out/s.txt", "-s.npz", "$fifo"]), True)],
        "phase": [("--trajectories", (num(0, 2), num(2000, 10**6, -1)), True),
                  ("--t-final", (num(0.05, 0.1), num(100, 1e308, 0)), True),
                  ("--out", (["$out/p"], ["$out/p", "-p"]), True)],
        "simulate": [("--engine", (["c", "idas", "scipy"], ["pinocchio", "cvodes", "euler"]), False),
                     ("--method", (["dopri"], ["Radau", "rk4", "LSODA"]), False),
                     ("--x0", (["0,pi,0,0", "0,0.1,0,0"], ["1e6,1e6,1e6,1e6", "0,0,1e6,0", "nan,0,0,0"]), False),
                     ("--t-final", (num(0.05, 0.1), num(80, 1e5, 0.5)), True),
                     ("--urdf", urdfs, False),
                     ("--controller", (["lqr"], ["trajectory"]), False),
                     ("--trajectory", ([], files("deep_json", "null_json", "fifo", "zero", "nonutf8",
                                                 "missing")), False),
                     ("--voltage", ([], ["csv:$long_csv", "csv:$bigfield_csv", "csv:$fifo", "csv:$zero"]), False),
                     ("--preset", (["paper"], ["qube2"]), False),
                     ("--no-plots", None, True), ("--quiet", None, False), ("--force", None, False),
                     ("--out", (["$out/o"], ["$out/o", "-o"]), True)],
        "run": [("--device", (["sim"], ["sim", "serial:/nonexistent"]), True),
                ("--input", (files("good_input"), files("fifo", "zero", "bigfield_csv", "header_input",
                                                        "nan_input", "missing") + [""]), True),
                ("--out", (["$out/r"], ["$out/r", "-r"]), True)],
        "identify": [("--preset", (["qube2"], ["qube2"]), True),
                     ("--data", ([], files("big1_log", "big2_log", "big3_log", "fifo", "zero", "missing")), True),
                     ("--free", (["b1"], ["b1", "nosuch"]), True), ("--out", (["$out/fit"], ["$out/fit"]), True)],
        "urdf": [("--params", (files("good_toml"), files("big_toml", "fifo", "zero", "missing") + [""]), True),
                 ("--out", (["$out/u.urdf"], ["$out/u.urdf", "-u.urdf"]), True)],
        "control lqr": [("--urdf", urdfs, True)],
        "firmware": [("--u-max", ([], num(5e-324, 1e-45, 1e39, "nan", 0)), True),
                     ("--target", (["host"], ["host", "nosuch"]), True), ("--out", (["$out/fw"], ["-fw"]), True)],
    }


#: Relative frequency of each command (the valid runs of some take seconds).
WEIGHTS = {"check": 8, "basin": 8, "excite": 8, "sweep": 12, "phase": 6, "simulate": 24, "run": 8,
           "identify": 6, "urdf": 6, "control lqr": 6, "firmware": 4}


def draw(rng: random.Random, files: dict, out: Path, hostile: float = 0.5) -> list[str]:
    """One command line: each option taken (always, or with probability 1/2), its value from the
    hostile pool with probability ``hostile`` (when that pool is not empty)."""
    pools = _pools()
    command = rng.choices(list(WEIGHTS), weights=list(WEIGHTS.values()))[0]
    args = command.split()
    for name, pool, always in pools[command]:
        if not always and rng.random() < 0.5:
            continue
        if pool is None:
            args.append(name)
            continue
        valid, bad = pool
        choices = bad if (bad and (rng.random() < hostile or not valid)) else valid
        value = rng.choice(choices)
        value = value.replace("$out", str(out))
        for key in sorted(files, key=len, reverse=True):
            value = value.replace(f"${key}", str(files[key]))
        args += [name, value]
    return args


# --- one case -------------------------------------------------------------------------------------

def _snapshot(root: Path) -> dict:
    state = {}
    for dirpath, dirnames, filenames in os.walk(root):
        for name in dirnames + filenames:
            p = Path(dirpath, name)
            try:
                st = os.lstat(p)
            except OSError:
                continue
            state[str(p)] = (st.st_mode, st.st_size, st.st_mtime_ns)
    return state


def _outs(args: list[str], cwd: Path) -> list[str]:
    return [os.path.normpath(os.path.join(cwd, args[i + 1])) for i, a in enumerate(args[:-1])
            if a == "--out" and args[i + 1]]


def run_case(args: list[str], case_dir: Path, limit: float = 60.0, inputs: Path | None = None,
             wall_limit: float = 600.0, term_grace: float = TERM_GRACE) -> list[tuple[str, str]]:
    """Run one command line in ``case_dir``; the list of (class, detail) it broke (empty: held).
    ``limit``: CPU-s of this process; ``wall_limit``: s (see the module docstring). ``inputs`` (the
    shared input files) is watched too: no case may change it. The last item is always
    ("cost", "CPU s, wall s"), which is no finding."""
    import psutil
    from click.testing import CliRunner

    from furutagen.cli import main

    found = []
    watched = [case_dir] + ([inputs] if inputs is not None else [])
    before = {k: v for w in watched for k, v in _snapshot(w).items()}
    # processes the host already had (a test runner's other fixtures: drawers, Dask workers)
    # are not this case's
    earlier = {c.pid for c in psutil.Process().children(recursive=True)}
    cwd = os.getcwd()
    os.chdir(case_dir)
    overrun = {}                      # why the case was stopped: "cpu" or "wall", and when

    def stop_timers():
        signal.setitimer(signal.ITIMER_PROF, 0)
        signal.setitimer(signal.ITIMER_REAL, 0)

    def alarm(signum, frame):
        if overrun:                   # the grace after our SIGTERM ran out: unresponsive
            stop_timers()
            raise Hang()
        overrun["why"] = "cpu" if signum == signal.SIGPROF else "wall"
        stop_timers()
        if callable(signal.getsignal(signal.SIGTERM)):
            # inside a command (furutagen's handler, `signals._raise_terminated`, or one the
            # command set): end it as a user would, by SIGTERM (an exception raised here inside a
            # CasADi call is lost there; furutagen's own handler records its signal). Without a
            # handler SIGTERM would end the harness itself: the case is stopped by Hang instead.
            signal.setitimer(signal.ITIMER_REAL, term_grace)
            overrun["term"] = time.perf_counter()
            os.kill(os.getpid(), signal.SIGTERM)
            return
        raise Hang()

    old = {s: signal.signal(s, alarm) for s in (signal.SIGALRM, signal.SIGPROF)}
    cpu0 = _cpu()
    signal.setitimer(signal.ITIMER_PROF, limit)
    signal.setitimer(signal.ITIMER_REAL, wall_limit)
    start = time.perf_counter()
    unresponsive = False
    try:
        result = CliRunner().invoke(main, args, catch_exceptions=True)
        output, code, exc = result.output, result.exit_code, result.exception
    except Hang:
        output, code, exc = "", None, None
        unresponsive = "term" in overrun
    finally:
        stop_timers()
        for s_, h in old.items():
            signal.signal(s_, h)
        os.chdir(cwd)
    wall, cpu = time.perf_counter() - start, _cpu() - cpu0
    if overrun:
        what = (f"more than {limit:g} CPU-s" if overrun["why"] == "cpu" else
                f"still running after {wall_limit:g} s of wall time")
        if unresponsive:
            found.append(("hang", f"{what}, and did not end within {term_grace:g} s of its SIGTERM"))
        elif overrun["why"] == "cpu" and "--force" in args:
            # the user's --force asked for a run beyond the work budget: long by request, not a hang
            found.append(("forced long run", f"{what} with --force"))
        else:
            # ended by its SIGTERM (exit 143), or by a KeyboardInterrupt a C call made of it (130):
            # the overrun is the finding, not a broken exit contract
            found.append(("hang", what + ("" if code is None else f" (ended by the SIGTERM: exit {code})")))
        code = None
    if code is not None:
        if "Traceback" in output or (exc is not None and not isinstance(exc, SystemExit)):
            found.append(("traceback", f"{type(exc).__name__}: {exc}"[:300] if exc else output[-300:]))
        if "internal error" in output or "out of memory" in output:
            found.append(("internal error", output.strip().splitlines()[-1][:300]))
        errors = [line for line in output.splitlines() if line.startswith("Error:")]
        if code not in (0, 1, 2) or (code != 0 and len(errors) != 1):
            found.append(("contract", f"exit {code}, {len(errors)} Error lines: {output.strip()[-200:]}"))
    after = {k: v for w in watched for k, v in _snapshot(w).items()}
    allowed = _outs(args, case_dir)
    touched = sorted(p for p in set(before) | set(after) if before.get(p) != after.get(p)
                     and not any(p == o or p.startswith(o.rstrip("/") + "/") or o.startswith(p + "/")
                                 for o in allowed))
    if touched:
        found.append(("outside --out", ", ".join(touched[:3])))
    me = psutil.Process()
    deadline = time.monotonic() + 3.0
    children = [c for c in me.children(recursive=True) if c.pid not in earlier]
    while children and time.monotonic() < deadline:
        time.sleep(0.1)
        children = [c for c in me.children(recursive=True)
                    if c.pid not in earlier and c.is_running() and c.status() != psutil.STATUS_ZOMBIE]
    if children:
        found.append(("orphan", ", ".join(f"{c.pid} {' '.join(c.cmdline())[:80]}" for c in children[:3])))
        for c in children:
            try:
                c.kill()
            except psutil.Error:
                pass
    return [(k, f"{d} [{cpu:.1f} CPU-s, {wall:.1f} s]") for k, d in found] + [("cost", f"{cpu:.3f},{wall:.3f}")]


def _cpu() -> float:
    """CPU-s of this process (all threads) and of its waited-for children (gcc, QEMU, the rig)."""
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def run(cases: int, seed: int, hostile: float = 0.5, limit: float = 60.0, report=None, progress=None,
        wall_limit: float = 600.0) -> dict:
    """Run ``cases`` seeded cases; returns {"cases", "counts" (per class), "examples", "slowest"
    (the 20 costliest cases by CPU: args, CPU-s, wall s), "wall_s"}."""
    rng = random.Random(seed)
    root = Path(tempfile.mkdtemp(prefix="fuzz-round4-"))
    os.environ.setdefault("MPLBACKEND", "Agg")
    counts = {k: 0 for k in CLASSES + NOTED}
    examples: dict = {k: [] for k in CLASSES + NOTED}
    by_command: dict = {}
    slowest: list = []
    start = time.perf_counter()
    try:
        files = make_inputs(root / "inputs")
        for i in range(cases):
            case_dir = root / f"case{i}"
            case_dir.mkdir()
            args = draw(rng, files, case_dir / "out", hostile)
            (case_dir / "out").mkdir()
            (case_dir / "out" / "keep.txt").write_text("a previous file\n")
            broken = run_case(args, case_dir, limit, root / "inputs", wall_limit)
            by_command[args[0]] = by_command.get(args[0], 0) + 1
            cpu, wall = (float(v) for v in broken.pop()[1].split(","))
            slowest = sorted(slowest + [{"args": args, "cpu_s": round(cpu, 2), "wall_s": round(wall, 2)}],
                             key=lambda c: -c["cpu_s"])[:20]
            for kind, detail in broken:
                counts[kind] += 1
                if len(examples[kind]) < 10:
                    examples[kind].append({"args": args, "detail": detail})
            shutil.rmtree(case_dir, ignore_errors=True)
            if progress is not None:
                progress(i + 1, counts)
            if report is not None and (i + 1) % 100 == 0:
                _write(report, i + 1, counts, examples, by_command, start, slowest)
    finally:
        shutil.rmtree(root, ignore_errors=True)
    out = _write(report, cases, counts, examples, by_command, start, slowest)
    return out


def _write(report, done, counts, examples, by_command, start, slowest) -> dict:
    data = {"cases": done, "counts": counts, "by_command": by_command, "examples": examples,
            "slowest": slowest, "wall_s": round(time.perf_counter() - start, 1)}
    if report is not None:
        Path(report).write_text(json.dumps(data, indent=2) + "\n")
    return data


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=10_000)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--hostile", type=float, default=0.5, help="probability of a hostile value per option")
    ap.add_argument("--limit", type=float, default=60.0, help="CPU-s a case may use before it is a hang")
    ap.add_argument("--wall-limit", type=float, default=600.0, help="s a case may run before it is a hang")
    ap.add_argument("--report", default="fuzz_round4.json")
    a = ap.parse_args(argv)

    def progress(i, counts):
        if i % 50 == 0:
            print(f"{i} cases: " + ", ".join(f"{k} {v}" for k, v in counts.items()), file=sys.stderr, flush=True)

    data = run(a.cases, a.seed, a.hostile, a.limit, a.report, progress, a.wall_limit)
    print(json.dumps({k: data[k] for k in ("cases", "counts", "wall_s")}))
    return 0 if not any(data["counts"][k] for k in CLASSES) else 1


if __name__ == "__main__":
    sys.exit(main())
